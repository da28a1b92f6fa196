"""The competition task: env + scenario routes + action mode + the competition reward.

Competition reward (the same for scripted and learned policies), per robot i
and step t:

    r_i = - error_weight * e_i(t)                  # localization error [m] (ground truth, metrics only)
          + progress_weight * ds_i(t)              # signed progress along its own route [m], true pose
          + loop_bonus * [robot i closes its route this step]
          - collision_penalty * new collisions
          - unfinished_weight * (metres of its route left undone)   # only at truncation

Progress is paid only up to ``laps_required`` laps (credited only inside a
corridor around the route, see :mod:`training.routes`), so circling forever or
cutting across earns nothing. The episode *terminates* when every robot with a
required route has closed it and is *truncated* at the env's ``max_cycles``. A
team that stands still near the beacon keeps its error small but forgoes
``(progress_weight + unfinished_weight) * route length + loop_bonus`` per robot,
far more than the error it saves on any bundled scenario. ``max_cycles`` leaves
4x the full-speed loop time (:mod:`training.scenarios`), so stop-and-go
strategies can finish.
Robots whose route is not required (a propagator) are scored on error and collisions only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np

import coopnav_env
from coopnav_env.sim.env import CoopNavEnv
from training.guided import GuidedController, decode_pose
from training.routes import LAP_FRACTION, ProgressTracker
from training.scenarios import Scenario

StepResult = tuple[dict[str, np.ndarray], dict[str, float], dict[str, bool], dict[str, bool], dict[str, Any]]
DERIVED_SEEDS = (2**30, 2**31)  # episode seeds drawn after an explicit reset seed
ACTION_MODES = ("direct", "guided", "guided_stop")
N_TASK_FEATURES = 5  # time fraction, position along route, cos/sin of bearing to route target, cross-track distance


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the competition reward (see the module docstring)."""

    error_weight_per_m: float = 0.1  # per step and metre of position error
    progress_weight_per_m: float = 1.0  # per metre of route progress
    loop_bonus: float = 20.0  # once per robot, when it closes its route
    unfinished_weight_per_m: float = 5.0  # at truncation, per metre of required route left undone
    collision_penalty: float = 1.0  # per new collision
    laps_required: int = 1


class CoopNavTask:
    """PettingZoo-style parallel task around :class:`CoopNavEnv` for one scenario.

    ``step`` takes actions in ``action_mode`` ("direct": env actions; "guided":
    see :mod:`training.guided`) and returns the *raw* env observations, so
    scripted baselines see exactly the env; :meth:`features` appends the
    learned policies' extras (agent role one-hot and route features, all from
    estimates).
    """

    def __init__(self, scenario: Scenario, action_mode: str = "direct", reward: RewardConfig | None = None) -> None:
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        self.scenario = scenario
        self.action_mode = action_mode
        self.reward = reward or RewardConfig()
        self._rng = np.random.default_rng()
        self._build(DERIVED_SEEDS[0])  # spaces and agents are the same for every layout
        self.render_mode = self.env.render_mode
        self.possible_agents = list(self.env.possible_agents)
        self.agents: list[str] = []
        self.n_agents = len(self.possible_agents)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        raw = self.env.observation_layout
        extra = self.n_agents + N_TASK_FEATURES
        low = np.concatenate([raw.low, -np.ones(extra, dtype=np.float32)])
        high = np.concatenate([raw.high, np.ones(extra, dtype=np.float32)])
        self.feature_space = gymnasium.spaces.Box(low, high, dtype=np.float32)

    def _build(self, seed: int) -> None:
        self.env: CoopNavEnv = coopnav_env.parallel_env(**self.scenario.env_kwargs(seed))
        config = self.env.config
        if config.n_robots != self.scenario.n_robots:
            raise ValueError(f"scenario {self.scenario.name} has {self.scenario.n_robots} paths for {config.n_robots} robots")
        max_step = 2.0 * config.robot.max_speed_mps * config.dt_s
        self._trackers = [ProgressTracker(p, max_step_m=max_step) for p in self.scenario.paths]
        self._guides = [GuidedController(p, config) for p in self.scenario.paths]

    @property
    def max_cycles(self) -> int:
        return self.env.config.max_cycles

    def reset(self, seed: int | None = None) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Reset; ``seed`` fixes the obstacle layout and every RNG. Without it, the episode seed
        is drawn from the stream of the last explicit seed, in ``DERIVED_SEEDS`` (disjoint from the
        small explicit seeds used for training and evaluation)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            episode_seed = seed
        else:
            episode_seed = int(self._rng.integers(*DERIVED_SEEDS))
        self.episode_seed = episode_seed
        self._build(episode_seed)
        obs, infos = self.env.reset(seed=episode_seed)
        self.agents = list(self.possible_agents)
        self.t = 0
        self.loop_time_s = np.full(self.n_agents, np.nan)
        self._collisions = np.zeros(self.n_agents, dtype=np.int64)
        for i, agent in enumerate(self.possible_agents):
            self._trackers[i].reset(infos[agent]["true_pose"][:2])
            self._guides[i].reset(self._estimate(obs[agent]))
        self._last_obs = obs
        return obs, self._task_infos(infos)

    def _estimate(self, observation: np.ndarray) -> np.ndarray:
        return decode_pose(observation, self.env.observation_layout, self.env.config)

    def to_env_actions(self, actions: dict[str, Any]) -> dict[str, np.ndarray]:
        """Env (direct) actions for ``actions`` given in this task's action mode."""
        if self.action_mode == "direct":
            return {a: np.asarray(actions[a], dtype=np.float64) for a in self.agents}
        return {a: self.guided_to_direct(i, actions[a]) for i, a in enumerate(self.possible_agents)}

    def guided_to_direct(self, index: int, action: Any, mode: str | None = None) -> np.ndarray:
        """The direct action of robot ``index`` for an action in guided ``mode`` (default: the task's)."""
        stop_half = (mode or self.action_mode) == "guided_stop"
        agent = self.possible_agents[index]
        obs = self._last_obs[agent]
        ranges = obs[self.env.observation_layout.slices["laser"]] * self.env.config.sensors.range_max_m
        clipped = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return self._guides[index].command(self._estimate(obs), ranges, clipped, stop_half=stop_half)

    def step(self, actions: dict[str, Any]) -> StepResult:
        if not self.agents:
            raise RuntimeError("step() without reset() or after the episode ended")
        obs, _, _, env_truncations, infos = self.env.step(self.to_env_actions(actions))
        self.t += 1
        w = self.reward
        rewards: dict[str, float] = {}
        caps = [w.laps_required * LAP_FRACTION * tracker.path.length for tracker in self._trackers]
        for i, agent in enumerate(self.possible_agents):
            info = infos[agent]
            r = -w.error_weight_per_m * info["position_error"]
            new_collisions = info["collisions"] - self._collisions[i]
            self._collisions[i] = info["collisions"]
            r -= w.collision_penalty * new_collisions
            tracker = self._trackers[i]
            before = min(tracker.total_m, caps[i])
            tracker.step(info["true_pose"][:2])
            if self.scenario.required[i]:
                r += w.progress_weight_per_m * (min(tracker.total_m, caps[i]) - before)
                if math.isnan(self.loop_time_s[i]) and tracker.laps >= w.laps_required:
                    self.loop_time_s[i] = self.t * self.env.config.dt_s
                    r += w.loop_bonus
            rewards[agent] = float(r)
        done = all(not req or not math.isnan(self.loop_time_s[i]) for i, req in enumerate(self.scenario.required))
        truncated = any(env_truncations.values()) and not done
        if truncated:  # charge the part of every required route left undone
            for i, agent in enumerate(self.possible_agents):
                if self.scenario.required[i]:
                    remaining = max(caps[i] - self._trackers[i].total_m, 0.0)
                    rewards[agent] -= w.unfinished_weight_per_m * remaining
        terminations = dict.fromkeys(self.agents, done)
        truncations = dict.fromkeys(self.agents, truncated)
        if done or truncated:
            self.agents = []
        self._last_obs = obs
        return obs, rewards, terminations, truncations, self._task_infos(infos)

    def _task_infos(self, infos: dict[str, Any]) -> dict[str, Any]:
        for i, agent in enumerate(self.possible_agents):
            infos[agent]["route_laps"] = self._trackers[i].laps
            closed = not math.isnan(self.loop_time_s[i])  # None, not NaN: NaN != NaN breaks determinism checks
            infos[agent]["loop_time_s"] = float(self.loop_time_s[i]) if closed else None
        return infos

    def features(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Observations for learned policies: raw obs + role one-hot + route features (estimates only)."""
        out = {}
        for i, agent in enumerate(self.possible_agents):
            role = np.zeros(self.n_agents, dtype=np.float32)
            role[i] = 1.0
            extra = np.zeros(N_TASK_FEATURES, dtype=np.float32)
            extra[0] = 2.0 * self.t / self.max_cycles - 1.0
            guide = self._guides[i]
            pose = self._estimate(observations[agent])
            # Idempotent for the same pose; in the direct mode this is what keeps the estimated progress current.
            guide.follower.update_progress(pose)
            path, s = guide.path, guide.s_m
            target = path.point(path.advance(s, guide.follower.gains.lookahead_m)) - pose[:2]
            bearing = math.atan2(target[1], target[0]) - pose[2]
            cross = float(np.linalg.norm(path.point(s) - pose[:2]))
            extra[1:] = [2 * s / path.length - 1, math.cos(bearing), math.sin(bearing), min(cross / 3.0, 1.0)]
            space = self.feature_space
            out[agent] = np.clip(np.concatenate([observations[agent], role, extra]), space.low, space.high)
        return out
