"""The competition as a PettingZoo ``ParallelEnv``: a scenario, a team, routes and the competition reward.

Competition reward per robot i and step t (the same for scripted and learned policies):

    r_i = - error_weight * e_i(t)                  # localization error [m] (ground truth, never observed)
          + progress_weight * ds_i(t)              # credited progress along its own route [m], true pose
          + loop_bonus * [robot i closes its route this step]
          - collision_penalty * new collisions
          - unfinished_weight * (metres of its route left undone)   # only at truncation

Progress and the loop bonus count only for robots whose loop is required, up to
``laps_required`` laps, credited inside a corridor around the route
(:class:`coopnav_env.nav.progress.ProgressTracker`), so circling forever or cutting
across earns nothing. The episode *terminates* when every required robot has closed
its loop and is *truncated* at the team's time budget. A team that stands still keeps
its error small but forgoes ``(progress_weight + unfinished_weight) * route length +
loop_bonus`` per required robot, far more than the error it saves.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from coopnav_env.config import EnvConfig
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.filter.localization import CooperativeLocalizer
from coopnav_env.sim.env import INFO_KEYS, CoopNavEnv
from coopnav_env.sim.observation import ObservationLayout
from coopnav_env.sim.rendering import ReferencePaths
from coopnav_env.tasks.batch_task import MAX_OFFSET_M, BatchTask, RewardConfig
from coopnav_env.tasks.guided import (
    GUIDED_MODES,
    HOLD_THRESHOLD,
    MIN_HOLD_S,
    N_ROUTE_FEATURES,
    OBSERVATION_VERSION,
    action_space_for,
    task_parts,
)
from coopnav_env.tasks.scenarios import Scenario, get_scenario
from coopnav_env.tasks.teams import Team, make_team

ACTION_MODES = ("direct", *GUIDED_MODES)
DERIVED_SEEDS = (2**30, 2**31)  # episode seeds drawn after an explicit reset seed (disjoint from small seeds)
TASK_INFO_KEYS = (*INFO_KEYS, "route_laps", "loop_time_s")  # the env's info plus the route's


def next_episode_seed(stream: np.random.Generator) -> int:
    """The seed of the next episode after an explicit reset seed (in ``DERIVED_SEEDS``)."""
    return int(stream.integers(*DERIVED_SEEDS))


__all__ = ["ACTION_MODES", "N_ROUTE_FEATURES", "OBSERVATION_VERSION", "TASK_INFO_KEYS", "CoopNavTaskEnv", "RewardConfig",
           "action_space_for", "task_parts"]


class CoopNavTaskEnv(ParallelEnv):  # type: ignore[misc]
    """A competition task (see the module docstring and docs/tasks.md).

    Args:
        scenario: a bundled scenario name or a :class:`Scenario`.
        team: a :func:`make_team` name (learned layouts, every scripted strategy's team) or a :class:`Team`.
        n_robots: team size where the team allows a choice.
        action_mode: ``direct`` (env actions), ``guided``, ``guided_stop`` or ``guided_hold``
            (:mod:`coopnav_env.tasks.guided`).
        render_mode: None, ``rgb_array`` or ``human``.
        reward: competition reward weights.
        clockwise: drive the scenario's paths clockwise.
        name: ``metadata["name"]`` (the task module's name).
        observation_version: 2 (default) adds the estimated laps of the robot and its teammates to version 1,
            which adds the robot's hold and its teammates' broadcasts to version 0 (agent id and route features
            only); the older layouts are those of models trained before.
        min_hold_s: shortest beacon hold in ``guided_hold`` [s].
        hold_threshold: ``a_hold`` above this starts a hold.
        max_wait_s: guided modes: longest standstill of a robot [s] (hold or stop), then it drives at full
            speed for a third of it (``batch_task.RELEASE_FRACTION``); None (default): no limit.
        max_offset_m: guided modes: the lateral offset from the route at ``a_offset = 1`` [m] (default 1),
            below the route corridor's 2.5 m.
        **overrides: env config entries and sections (``filter={...}``, ``dt_s``, ...) over the team's.
    """

    metadata: dict[str, Any] = {**CoopNavEnv.metadata, "name": "coopnav_task_v0"}  # noqa: RUF012 (set per task)

    def __init__(
        self,
        scenario: str | Scenario = "short_loop",
        team: str | Team = "convoy",
        n_robots: int | None = None,
        action_mode: str = "guided",
        render_mode: str | None = None,
        reward: RewardConfig | None = None,
        clockwise: bool = False,
        name: str | None = None,
        observation_version: int = OBSERVATION_VERSION,
        min_hold_s: float = MIN_HOLD_S,
        hold_threshold: float = HOLD_THRESHOLD,
        max_wait_s: float | None = None,
        max_offset_m: float = MAX_OFFSET_M,
        **overrides: Any,
    ) -> None:
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        world = get_scenario(scenario, clockwise=clockwise) if isinstance(scenario, str) else scenario
        if isinstance(team, Team) and clockwise and not team.scenario.clockwise:
            raise ValueError(f"clockwise=True with team {team.name!r}, whose paths were built anti-clockwise: pass the "
                             "team's name, or build the Team on get_scenario(..., clockwise=True)")
        self.team = team if isinstance(team, Team) else make_team(team, world, n_robots)
        if n_robots is not None and n_robots != self.team.n_robots:
            raise ValueError(f"team {self.team.name!r} has {self.team.n_robots} robots, got n_robots={n_robots}")
        self.metadata = {**self.metadata, "name": name or f"{world.name}_v0"}
        self.action_mode = action_mode
        self.observation_version = observation_version
        self._guided_options = (min_hold_s, hold_threshold, max_wait_s, max_offset_m)
        self.reward = reward or RewardConfig()
        self.render_mode = render_mode
        self._overrides = {**overrides, "render_mode": render_mode}
        self._seed_stream = np.random.default_rng()
        self.np_random, self.np_random_seed = seeding.np_random(None)
        self._build(DERIVED_SEEDS[0])  # spaces and agents are the same for every layout
        self.possible_agents = list(self.env.possible_agents)
        self.agents: list[str] = []
        n = len(self.possible_agents)
        self.observation_layout: ObservationLayout = self.env.observation_layout.extended(task_parts(observation_version, n))
        layout = self.observation_layout
        self._observation_space = gymnasium.spaces.Box(layout.low, layout.high, dtype=np.float32)
        self.observation_spaces = {a: self._observation_space for a in self.possible_agents}
        self.action_spaces = {a: action_space_for(action_mode) for a in self.possible_agents}
        # Privileged (true poses and errors), for centralized critics only; see :meth:`state`.
        low = np.append(np.tile([-1, -1, -1, -1, -2, -2, -1, -1, 0, -1, 0], n), -1.0).astype(np.float32)
        high = np.append(np.tile([1, 1, 1, 1, 2, 2, 1, 1, 2, 1, 1], n), 1.0).astype(np.float32)
        self.state_space = gymnasium.spaces.Box(low, high, dtype=np.float32)

    # -- spaces and what lies beneath --------------------------------------
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.action_spaces[agent]

    @property
    def config(self) -> EnvConfig:
        """The env config of the current episode (obstacles drawn from its seed)."""
        return self.env.config

    @property
    def world(self) -> Any:
        return self.env.world

    @property
    def localizer(self) -> CooperativeLocalizer:
        return self.env.localizer

    @property
    def max_cycles(self) -> int:
        """Steps before truncation (the team's time budget unless overridden)."""
        return self.env.config.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        """Truncate after ``value`` steps from the next ``reset`` on (as PettingZoo's own envs)."""
        self._overrides["max_cycles"] = value

    def _build(self, seed: int) -> None:
        old = getattr(self, "env", None)
        self.env = CoopNavEnv(**self.team.env_kwargs(seed, **self._overrides))
        self.env.extra_render = ReferencePaths([p.points for p in self.team.paths])
        if old is not None:  # the arena is the same for every seed: keep the window or surface
            self.env._renderer, old._renderer = old._renderer, None
        self.core = BatchTask(self.team.paths, self.team.required, self.env.config, self.env.observation_layout, 1,
                              self.reward, self.observation_version, *self._guided_options)
        """The task's arrays: this env is the batch of one of the vector task env's logic."""

    # -- episode -----------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        """Reset; ``seed`` fixes the obstacle layout and every RNG. Without it, the episode seed is
        drawn from the stream of the last explicit seed (in ``DERIVED_SEEDS``). ``options`` as for
        :meth:`CoopNavEnv.reset` (``fusion_roles``; kept for later resets)."""
        if seed is not None:
            self._seed_stream = np.random.default_rng(seed)
            self.np_random, self.np_random_seed = seeding.np_random(seed)
            episode_seed = seed
        else:
            episode_seed = next_episode_seed(self._seed_stream)
        if options and "fusion_roles" in options:
            self._overrides["fusion_roles"] = options["fusion_roles"]
        self.episode_seed = episode_seed
        self._build(episode_seed)
        obs, infos = self.env.reset(seed=episode_seed, options=options)
        self.agents = list(self.possible_agents)
        self._raw = self._stack(obs)
        self.core.reset_env(0, self._raw[0], np.array([infos[a]["true_pose"][:2] for a in self.possible_agents]))
        self._last_infos = infos
        return self._features(), self._task_infos(infos)

    @property
    def t(self) -> int:
        """Steps taken in this episode."""
        return int(self.core.t[0])

    @property
    def loop_time_s(self) -> FloatArray:
        """Each robot's loop closing time [s] (NaN: not closed yet)."""
        return self.core.loop_time_s[0]

    def _stack(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.stack([obs[a] for a in self.possible_agents])[None]

    def to_direct(self, index: int, action: Any, mode: str | None = None) -> FloatArray:
        """The direct action of robot ``index`` for ``action`` in ``mode`` (default: the task's).

        Once per robot and step: a guided mode advances the robot's hold timer.

        Raises:
            ValueError: for an unknown mode or an action of the wrong size.
        """
        mode = mode or self.action_mode
        if mode == "direct":
            return np.asarray(action, dtype=np.float64)
        parsed = self._parse_guided(action, mode)
        n = len(self.possible_agents)
        actions = np.zeros((1, n, len(parsed)))
        actions[0, index] = parsed
        active = np.zeros((1, n), dtype=bool)
        active[0, index] = True
        return self.core.commands(self._raw, actions, [mode] * n, active)[0, index]

    @staticmethod
    def _parse_guided(action: Any, mode: str) -> FloatArray:
        if mode not in GUIDED_MODES:
            raise ValueError(f"guided mode must be one of {GUIDED_MODES}, got {mode!r}")
        parsed = np.asarray(action, dtype=np.float64).ravel()
        size = action_space_for(mode).shape[0]
        if parsed.shape != (size,):
            raise ValueError(f"mode {mode!r} takes {size} action components, got shape {parsed.shape}")
        return parsed

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[dict[str, Any], dict[str, float], dict[str, bool], dict[str, bool], dict[str, Any]]:
        if not self.agents:
            raise RuntimeError("step() without reset() or after the episode ended; call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing actions for agents {missing}")
        agents = self.possible_agents
        if self.action_mode == "direct":
            direct = {a: np.asarray(actions[a], dtype=np.float64) for a in agents}
        else:  # every robot's guided command in one kernel call
            parsed = np.stack([self._parse_guided(actions[a], self.action_mode) for a in agents])
            direct = dict(zip(agents, self.core.commands(self._raw, parsed[None], [self.action_mode] * len(agents))[0]))
        obs, _, _, env_truncations, infos = self.env.step(direct)
        # Communicated with this step's commands, read by teammates from the next observation on.
        self.core.set_broadcast(np.stack([direct[a][:2] for a in agents])[None])
        self._raw = self._stack(obs)
        reward, done, truncated = self.core.rewards(
            np.array([[infos[a]["position_error"] for a in agents]]),
            np.array([[infos[a]["true_pose"][:2] for a in agents]]),
            np.array([[infos[a]["collisions"] for a in agents]]),
            np.array([any(env_truncations.values())]),
        )
        rewards = dict(zip(agents, reward[0].tolist()))
        terminations = dict.fromkeys(self.agents, bool(done[0]))
        truncations = dict.fromkeys(self.agents, bool(truncated[0]))
        if done[0] or truncated[0]:
            self.agents = []
        self._last_infos = infos
        return self._features(), rewards, terminations, truncations, self._task_infos(infos)

    def _task_infos(self, infos: dict[str, Any]) -> dict[str, Any]:
        laps = self.core.route_laps()[0].tolist()
        for i, agent in enumerate(self.possible_agents):
            infos[agent]["route_laps"] = laps[i]
            closed = not math.isnan(self.loop_time_s[i])  # None, not NaN: NaN != NaN breaks determinism checks
            infos[agent]["loop_time_s"] = float(self.loop_time_s[i]) if closed else None
        return infos

    def _features(self) -> dict[str, np.ndarray]:
        """Raw observation + agent one-hot + route features (from the estimate only) + (version 1) own hold
        and teammates' broadcasts (communicated commands and hold flags, never ground truth) + (version 2) own
        and teammates' estimated laps."""
        space = self._observation_space
        features = self.core.features(self._raw, space.low, space.high)[0]
        return dict(zip(self.possible_agents, features))

    def state(self) -> np.ndarray:
        """Privileged global state for centralized critics (true poses, errors, route progress): never for actors.

        Per robot: true x, y scaled to [-1, 1], cos, sin of true heading; estimated x, y (as in the
        observation), cos, sin; position error / arena diagonal; credited route progress / cap; loop
        closed (0/1). Then the time fraction in [-1, 1] (:meth:`.BatchTask.states`, which the task vector
        env computes for all its envs).
        """
        if not hasattr(self, "_last_infos"):
            raise RuntimeError("state() before reset()")
        infos, agents, world = self._last_infos, self.possible_agents, self.env.config.world
        true = np.array([[infos[a]["true_pose"] for a in agents]])
        estimates = np.array([[infos[a]["estimate"] for a in agents]])
        errors = np.array([[infos[a]["position_error"] for a in agents]])
        space = self.state_space
        return self.core.states(true, estimates, errors, world.width_m, world.height_m, space.low, space.high)[0]

    def render(self) -> np.ndarray | None:
        return self.env.render()

    def close(self) -> None:
        self.env.close()
