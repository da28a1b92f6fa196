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
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from coopnav_env.config import EnvConfig
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.filter.localization import CooperativeLocalizer
from coopnav_env.nav.progress import ProgressTracker
from coopnav_env.sim.env import INFO_KEYS, CoopNavEnv
from coopnav_env.sim.observation import ObservationLayout
from coopnav_env.sim.rendering import ReferencePaths
from coopnav_env.tasks.guided import (
    GUIDED_MODES,
    HOLD_THRESHOLD,
    MIN_HOLD_S,
    N_ROUTE_FEATURES,
    OBSERVATION_VERSION,
    GuidedController,
    action_space_for,
    broadcast_rows,
    task_parts,
)
from coopnav_env.tasks.scenarios import Scenario, get_scenario
from coopnav_env.tasks.teams import Team, make_team

ACTION_MODES = ("direct", *GUIDED_MODES)
DERIVED_SEEDS = (2**30, 2**31)  # episode seeds drawn after an explicit reset seed (disjoint from small seeds)
LAP_FRACTION = 0.95  # credited progress that closes a lap: leaves room for detours around obstacles
ROUTE_CORRIDOR_M = 2.5  # progress counts within this distance of the route [m]
CROSS_TRACK_SCALE_M = 3.0  # the cross-track feature saturates at this distance [m]
TASK_INFO_KEYS = (*INFO_KEYS, "route_laps", "loop_time_s")  # the env's info plus the route's
__all__ = ["ACTION_MODES", "N_ROUTE_FEATURES", "OBSERVATION_VERSION", "TASK_INFO_KEYS", "CoopNavTaskEnv", "RewardConfig",
           "action_space_for", "task_parts"]
@dataclass(frozen=True)
class RewardConfig:
    """Weights of the competition reward (see the module docstring)."""

    error_weight_per_m: float = 0.1  # per step and metre of position error
    progress_weight_per_m: float = 1.0  # per metre of route progress
    loop_bonus: float = 20.0  # once per robot, when it closes its route
    unfinished_weight_per_m: float = 5.0  # at truncation, per metre of required route left undone
    collision_penalty: float = 1.0  # per new collision
    laps_required: int = 1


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
        observation_version: 1 (default) adds the robot's hold and its teammates' broadcasts;
            0 is the layout of models trained before (agent id and route features only).
        min_hold_s: shortest beacon hold in ``guided_hold`` [s].
        hold_threshold: ``a_hold`` above this starts a hold.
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
        **overrides: Any,
    ) -> None:
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        world = get_scenario(scenario, clockwise=clockwise) if isinstance(scenario, str) else scenario
        self.team = team if isinstance(team, Team) else make_team(team, world, n_robots)
        if n_robots is not None and n_robots != self.team.n_robots:
            raise ValueError(f"team {self.team.name!r} has {self.team.n_robots} robots, got n_robots={n_robots}")
        self.metadata = {**self.metadata, "name": name or f"{world.name}_v0"}
        self.action_mode = action_mode
        self.observation_version = observation_version
        self._hold = (min_hold_s, hold_threshold)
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
        config = self.env.config
        max_step = 2.0 * config.robot.max_speed_mps * config.dt_s
        self._trackers = [
            ProgressTracker(p, window_m=max(3.0, 4 * max_step), max_step_m=max_step, corridor_m=ROUTE_CORRIDOR_M)
            for p in self.team.paths
        ]
        min_hold_s, threshold = self._hold
        self._guides = [GuidedController(p, config, min_hold_s=min_hold_s, hold_threshold=threshold) for p in self.team.paths]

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
            episode_seed = int(self._seed_stream.integers(*DERIVED_SEEDS))
        if options and "fusion_roles" in options:
            self._overrides["fusion_roles"] = options["fusion_roles"]
        self.episode_seed = episode_seed
        self._build(episode_seed)
        obs, infos = self.env.reset(seed=episode_seed, options=options)
        self.agents = list(self.possible_agents)
        self.t = 0
        self.loop_time_s = np.full(len(self.possible_agents), np.nan)
        self._collisions = np.zeros(len(self.possible_agents), dtype=np.int64)
        layout = self.env.observation_layout
        for i, agent in enumerate(self.possible_agents):
            self._trackers[i].reset(infos[agent]["true_pose"][:2])
            pose = layout.decode(obs[agent]).pose
            self._guides[i].reset(pose)
            self._guides[i].follower.update_progress(pose)
        self._broadcast = np.array([g.broadcast(np.zeros(2)) for g in self._guides])
        self._raw_obs = obs
        self._last_infos = infos
        return self._features(obs), self._task_infos(infos)

    def to_direct(self, index: int, action: Any, mode: str | None = None) -> FloatArray:
        """The direct action of robot ``index`` for ``action`` in ``mode`` (default: the task's).

        Once per robot and step: a guided mode advances the robot's hold timer.
        """
        mode = mode or self.action_mode
        if mode == "direct":
            return np.asarray(action, dtype=np.float64)
        view = self.env.observation_layout.decode(self._raw_obs[self.possible_agents[index]])
        return self._guides[index].command(view, action, mode)

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[dict[str, Any], dict[str, float], dict[str, bool], dict[str, bool], dict[str, Any]]:
        if not self.agents:
            raise RuntimeError("step() without reset() or after the episode ended; call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing actions for agents {missing}")
        direct = {a: self.to_direct(i, actions[a]) for i, a in enumerate(self.possible_agents)}
        # Communicated with this step's commands, read by teammates from the next observation on.
        self._broadcast = np.array([g.broadcast(direct[a]) for g, a in zip(self._guides, self.possible_agents, strict=True)])
        obs, _, _, env_truncations, infos = self.env.step(direct)
        self.t += 1
        rewards = self._rewards(infos)
        required = self.team.required
        done = all(not req or not math.isnan(self.loop_time_s[i]) for i, req in enumerate(required))
        truncated = any(env_truncations.values()) and not done
        if truncated:  # charge the part of every required route left undone
            for i, agent in enumerate(self.possible_agents):
                if required[i]:
                    remaining = max(self._cap_m(i) - self._trackers[i].total_m, 0.0)
                    rewards[agent] -= self.reward.unfinished_weight_per_m * remaining
        terminations = dict.fromkeys(self.agents, done)
        truncations = dict.fromkeys(self.agents, truncated)
        if done or truncated:
            self.agents = []
        self._raw_obs = obs
        self._last_infos = infos
        return self._features(obs), rewards, terminations, truncations, self._task_infos(infos)

    def _cap_m(self, index: int) -> float:
        return self.reward.laps_required * LAP_FRACTION * self._trackers[index].path.length

    def _rewards(self, infos: dict[str, Any]) -> dict[str, float]:
        w = self.reward
        rewards: dict[str, float] = {}
        for i, agent in enumerate(self.possible_agents):
            info = infos[agent]
            new_collisions = info["collisions"] - self._collisions[i]
            self._collisions[i] = info["collisions"]
            r = -w.error_weight_per_m * info["position_error"] - w.collision_penalty * new_collisions
            tracker, cap = self._trackers[i], self._cap_m(i)
            before = min(tracker.total_m, cap)
            tracker.step(info["true_pose"][:2])
            if self.team.required[i]:
                r += w.progress_weight_per_m * (min(tracker.total_m, cap) - before)
                if math.isnan(self.loop_time_s[i]) and tracker.total_m >= cap:
                    self.loop_time_s[i] = self.t * self.env.config.dt_s
                    r += w.loop_bonus
            rewards[agent] = float(r)
        return rewards

    def _task_infos(self, infos: dict[str, Any]) -> dict[str, Any]:
        for i, agent in enumerate(self.possible_agents):
            infos[agent]["route_laps"] = self._trackers[i].total_m / (LAP_FRACTION * self._trackers[i].path.length)
            closed = not math.isnan(self.loop_time_s[i])  # None, not NaN: NaN != NaN breaks determinism checks
            infos[agent]["loop_time_s"] = float(self.loop_time_s[i]) if closed else None
        return infos

    def _features(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Raw observation + agent one-hot + route features (from the estimate only) + (version 1) own hold
        and teammates' broadcasts (communicated commands and hold flags, never ground truth)."""
        out = {}
        n = len(self.possible_agents)
        layout = self.env.observation_layout
        teammates = broadcast_rows(self._broadcast)
        for i, agent in enumerate(self.possible_agents):
            agent_id = np.zeros(n, dtype=np.float32)
            agent_id[i] = 1.0
            guide = self._guides[i]
            pose = layout.decode(observations[agent]).pose
            # Idempotent for the same pose; in the direct mode this keeps the estimated progress current.
            guide.follower.update_progress(pose)
            path, s = guide.path, guide.s_m
            target = path.point(path.advance(s, guide.follower.gains.lookahead_m)) - pose[:2]
            bearing = math.atan2(target[1], target[0]) - pose[2]
            cross = float(np.linalg.norm(path.point(s) - pose[:2]))
            route = [2.0 * self.t / self.max_cycles - 1.0, 2 * s / path.length - 1, math.cos(bearing), math.sin(bearing),
                     min(cross / CROSS_TRACK_SCALE_M, 1.0)]
            parts = [observations[agent], agent_id, np.asarray(route, dtype=np.float32)]
            if self.observation_version >= 1:
                parts += [self._broadcast[i, 2:4].astype(np.float32), teammates[i].astype(np.float32)]
            full = np.concatenate(parts)
            out[agent] = np.clip(full, self._observation_space.low, self._observation_space.high).astype(np.float32)
        return out

    def state(self) -> np.ndarray:
        """Privileged global state for centralized critics (true poses, errors, route progress): never for actors.

        Per robot: true x, y scaled to [-1, 1], cos, sin of true heading; estimated x, y (as in the
        observation), cos, sin; position error / arena diagonal; credited route progress / cap; loop
        closed (0/1). Then the time fraction in [-1, 1].
        """
        if not hasattr(self, "_last_infos"):
            raise RuntimeError("state() before reset()")
        w, h = self.env.config.world.width_m, self.env.config.world.height_m
        diagonal = math.hypot(w, h)
        rows = []
        for i, agent in enumerate(self.possible_agents):
            info = self._last_infos[agent]
            true, est = info["true_pose"], info["estimate"]
            rows.append([2 * true[0] / w - 1, 2 * true[1] / h - 1, math.cos(true[2]), math.sin(true[2]),
                         2 * est[0] / w - 1, 2 * est[1] / h - 1, math.cos(est[2]), math.sin(est[2]),
                         info["position_error"] / diagonal, self._trackers[i].total_m / self._cap_m(i),
                         float(not math.isnan(self.loop_time_s[i]))])
        state = np.append(np.asarray(rows).ravel(), 2.0 * self.t / self.max_cycles - 1.0)
        return np.clip(state, self.state_space.low, self.state_space.high).astype(np.float32)

    def render(self) -> np.ndarray | None:
        return self.env.render()

    def close(self) -> None:
        self.env.close()
