"""coopnav_env: PettingZoo environment for cooperative localization of car-like robots.

``parallel_env(**config)`` builds the parallel environment, ``env(**config)`` its
AEC form. Both register with PettingZoo's registry where the installed version
has one (``pettingzoo.make("parallel", "coopnav/CoopNav-v0")``).
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import parallel_to_aec, wrappers
from pettingzoo.utils.env import AECEnv

from coopnav_env.config import ConfigError, EnvConfig, build_config
from coopnav_env.sim.env import CoopNavEnv

__all__ = ["ConfigError", "CoopNavEnv", "EnvConfig", "build_config", "env", "parallel_env", "raw_env"]
__version__ = "0.1.0"


def parallel_env(**config: Any) -> CoopNavEnv:
    """The parallel environment; keyword arguments as in :class:`EnvConfig`."""
    return CoopNavEnv(**config)


def raw_env(**config: Any) -> AECEnv:
    """The AEC form of the environment, without PettingZoo's order enforcing."""
    return parallel_to_aec(CoopNavEnv(**config))


def env(**config: Any) -> AECEnv:
    """The AEC form of the environment, wrapped in PettingZoo's order enforcing."""
    return wrappers.OrderEnforcingWrapper(raw_env(**config))


def _register() -> None:
    try:
        from pettingzoo.env_registry import registration
    except ImportError:  # pettingzoo without a registry
        return
    if "coopnav/CoopNav-v0" not in registration.parallel_registry:
        registration.register("parallel", "coopnav/CoopNav-v0", entry_point="coopnav_env:parallel_env")
        registration.register("aec", "coopnav/CoopNav-v0", entry_point="coopnav_env:env")


_register()
