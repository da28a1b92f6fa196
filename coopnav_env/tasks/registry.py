"""The task modules' entry points and their registration with PettingZoo and Gymnasium.

Each bundled scenario is a task module ``coopnav_env.tasks.<scenario>_v0`` with
``parallel_env``, ``env`` (AEC) and ``raw_env``, as PettingZoo's own environments, and
``vector_env(n_envs, **kwargs)`` (E copies as arrays, :mod:`coopnav_env.tasks.task_vector_env`).
Importing :mod:`coopnav_env.tasks` (or :mod:`coopnav_env`) registers:

- PettingZoo: ``pettingzoo.make("parallel", "coopnav/<scenario>_v0")`` and ``"aec"``;
  the id's name equals ``metadata["name"]``. PettingZoo 1.27 has no import-on-make,
  so a fresh process must ``import coopnav_env`` first.
- Gymnasium (single-agent form, one learner with scripted teammates):
  ``gymnasium.make("coopnav/<Scenario>-v0")``, or in a fresh process
  ``gymnasium.make("coopnav_env.tasks:coopnav/<Scenario>-v0")`` (Gymnasium imports the module).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium
from pettingzoo.utils import parallel_to_aec, wrappers
from pettingzoo.utils.env import AECEnv

from coopnav_env.sim.sharded import ShardedVectorEnv, vector_env_of
from coopnav_env.tasks.task_env import CoopNavTaskEnv
from coopnav_env.tasks.task_vector_env import VectorCoopNavTaskEnv

TASKS = ("big_loop", "short_loop", "daisy", "far_loop", "tiny_loop")
NAMESPACE = "coopnav"


def gymnasium_id(scenario: str) -> str:
    """``coopnav/ShortLoop-v0`` for ``short_loop``."""
    return f"{NAMESPACE}/{''.join(part.title() for part in scenario.split('_'))}-v0"


def pettingzoo_id(scenario: str) -> str:
    """``coopnav/short_loop_v0`` for ``short_loop`` (the module's and ``metadata["name"]``'s name)."""
    return f"{NAMESPACE}/{scenario}_v0"


def task_api(scenario: str) -> tuple[Callable[..., CoopNavTaskEnv], Callable[..., AECEnv], Callable[..., AECEnv]]:
    """``parallel_env``, ``raw_env`` and ``env`` of the task on ``scenario``."""
    name = f"{scenario}_v0"

    def parallel_env(**kwargs: Any) -> CoopNavTaskEnv:
        """The parallel task env; kwargs as :class:`CoopNavTaskEnv` (team, n_robots, action_mode, sections)."""
        return CoopNavTaskEnv(scenario, name=name, **kwargs)

    def raw_env(**kwargs: Any) -> AECEnv:
        """The AEC form, without PettingZoo's order enforcing."""
        return parallel_to_aec(parallel_env(**kwargs))

    def env(**kwargs: Any) -> AECEnv:
        """The AEC form, wrapped in PettingZoo's order enforcing."""
        return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))

    return parallel_env, raw_env, env


def task_vector_api(scenario: str) -> Callable[..., VectorCoopNavTaskEnv | ShardedVectorEnv]:
    """``vector_env(n_envs, workers=1, **kwargs)`` of the task on ``scenario``: E copies stepped together."""
    name = f"{scenario}_v0"

    def vector_env(n_envs: int, workers: int = 1, **kwargs: Any) -> VectorCoopNavTaskEnv | ShardedVectorEnv:
        """E copies of the task as arrays; kwargs as ``parallel_env`` (see :mod:`coopnav_env.tasks.task_vector_env`).

        ``workers`` > 1 splits the copies across that many processes (:mod:`coopnav_env.sim.sharded`): the
        same numbers, on more cores.
        """
        return vector_env_of(VectorCoopNavTaskEnv, n_envs, workers, scenario=scenario, name=name, **kwargs)  # type: ignore[no-any-return]

    return vector_env


def register_all() -> None:
    """Register every task (idempotent)."""
    from pettingzoo.env_registry import registration

    for scenario in TASKS:
        module = f"coopnav_env.tasks.{scenario}_v0"
        pz_id = pettingzoo_id(scenario)
        if pz_id not in registration.parallel_registry:
            registration.register("parallel", pz_id, entry_point=f"{module}:parallel_env")
            registration.register("aec", pz_id, entry_point=f"{module}:env")
        gym_id = gymnasium_id(scenario)
        if gym_id not in gymnasium.registry:
            gymnasium.register(gym_id, entry_point="coopnav_env.tasks.single_agent:SingleAgentTaskEnv",
                               kwargs={"scenario": scenario})
