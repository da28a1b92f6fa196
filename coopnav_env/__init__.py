"""coopnav_env: PettingZoo environments for cooperative localization of car-like robots.

- ``coopnav_env.parallel_env(**config)``: the plain env (sensors, filters, reward ``-error``), and
  ``env(**config)`` its AEC form; ``vector_env(n_envs, **config)``: E of them stepped together as
  arrays (``SlotVectorEnv`` makes that a ``gymnasium.vector.VectorEnv``).
- ``from coopnav_env.tasks import short_loop_v0``: the competition tasks (routes, competition
  reward, termination at loop closure, guided actions, ``state()``), one module per scenario.

Importing the package registers the plain env (``pettingzoo.make("parallel", "coopnav/coopnav_v0")``)
and every task with PettingZoo and Gymnasium (see :mod:`coopnav_env.tasks.registry`).
``baselines/`` and ``training/`` use only the names re-exported here.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import parallel_to_aec, wrappers
from pettingzoo.utils.env import AECEnv

from coopnav_env import stats
from coopnav_env.command_line import make_parser
from coopnav_env.config import FILTER_PRESETS, CircleObstacle, ConfigError, EnvConfig, PolygonObstacle, build_config
from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.nav.navigation import NavigationGains, PathFollower
from coopnav_env.nav.paths import Path, catmull_rom_closed, circle, ellipse, resample
from coopnav_env.nav.progress import ProgressTracker
from coopnav_env.nav.splines import plan_to_pose
from coopnav_env.sim.env import INFO_KEYS, CoopNavEnv
from coopnav_env.sim.gym_vector import SlotVectorEnv
from coopnav_env.sim.observation import ObservationLayout, ObservationView
from coopnav_env.sim.recording import record_episode
from coopnav_env.sim.rendering import Polyline, ReferencePaths
from coopnav_env.sim.sensors import laser_ray_angles
from coopnav_env.sim.sharded import ShardedVectorEnv, vector_env_of
from coopnav_env.sim.vector_env import VectorCoopNavEnv, env_seed
from coopnav_env.tasks import registry as _task_registry
from coopnav_env.tasks.episode import Controller, Trace, load_obstacles, run_episode
from coopnav_env.tasks.registry import TASKS
from coopnav_env.tasks.relay import Relay, relay_actions
from coopnav_env.tasks.scenarios import SCENARIOS, Scenario, get_scenario
from coopnav_env.tasks.single_agent import ConstantController, InsideFollower, SingleAgentTaskEnv, route_follower, still
from coopnav_env.tasks.task_env import ACTION_MODES, TASK_INFO_KEYS, CoopNavTaskEnv, RewardConfig
from coopnav_env.tasks.teams import PROPAGATOR_ROLES, TEAMS, Team, make_team

__all__ = [
    "ACTION_MODES",
    "FILTER_PRESETS",
    "INFO_KEYS",
    "PROPAGATOR_ROLES",
    "SCENARIOS",
    "TASKS",
    "TASK_INFO_KEYS",
    "TEAMS",
    "CircleObstacle",
    "ConfigError",
    "ConstantController",
    "Controller",
    "CoopNavEnv",
    "CoopNavTaskEnv",
    "EnvConfig",
    "FloatArray",
    "InsideFollower",
    "NavigationGains",
    "ObservationLayout",
    "ObservationView",
    "Path",
    "PathFollower",
    "PolygonObstacle",
    "Polyline",
    "ProgressTracker",
    "ReferencePaths",
    "Relay",
    "RewardConfig",
    "Scenario",
    "ShardedVectorEnv",
    "SingleAgentTaskEnv",
    "SlotVectorEnv",
    "Team",
    "Trace",
    "VectorCoopNavEnv",
    "build_config",
    "catmull_rom_closed",
    "circle",
    "ellipse",
    "env",
    "env_seed",
    "get_scenario",
    "laser_ray_angles",
    "load_obstacles",
    "make_parser",
    "make_task_env",
    "make_team",
    "parallel_env",
    "plan_to_pose",
    "raw_env",
    "record_episode",
    "relay_actions",
    "resample",
    "route_follower",
    "run_episode",
    "stats",
    "still",
    "vector_env",
    "wrap_angle",
]
__version__ = "0.1.0"
PLAIN_ENV_ID = "coopnav/coopnav_v0"  # equals CoopNavEnv.metadata["name"] after the namespace


def parallel_env(**config: Any) -> CoopNavEnv:
    """The plain parallel environment; keyword arguments as in :class:`EnvConfig`."""
    return CoopNavEnv(**config)


def vector_env(n_envs: int, workers: int = 1, **config: Any) -> VectorCoopNavEnv | ShardedVectorEnv:
    """E = ``n_envs`` plain envs stepped together as arrays (:mod:`coopnav_env.sim.vector_env`); config as ``parallel_env``.

    ``workers`` > 1 splits the envs across that many processes (:mod:`coopnav_env.sim.sharded`): the same
    numbers, on more cores.
    """
    return vector_env_of(VectorCoopNavEnv, n_envs, workers, **config)  # type: ignore[no-any-return]


def raw_env(**config: Any) -> AECEnv:
    """The AEC form of the environment, without PettingZoo's order enforcing."""
    return parallel_to_aec(CoopNavEnv(**config))


def env(**config: Any) -> AECEnv:
    """The AEC form of the environment, wrapped in PettingZoo's order enforcing."""
    return wrappers.OrderEnforcingWrapper(raw_env(**config))


def make_task_env(scenario: str, **kwargs: Any) -> CoopNavTaskEnv:
    """The task env of ``scenario`` (as ``coopnav_env.tasks.<scenario>_v0.parallel_env(**kwargs)``)."""
    if scenario not in _task_registry.TASKS:
        raise KeyError(f"no task for scenario {scenario!r}; tasks: {list(_task_registry.TASKS)}")
    return CoopNavTaskEnv(scenario, name=f"{scenario}_v0", **kwargs)


def _register() -> None:
    from pettingzoo.env_registry import registration

    if PLAIN_ENV_ID not in registration.parallel_registry:
        registration.register("parallel", PLAIN_ENV_ID, entry_point="coopnav_env:parallel_env")
        registration.register("aec", PLAIN_ENV_ID, entry_point="coopnav_env:env")


_register()
