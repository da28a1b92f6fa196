"""The PettingZoo parallel environment: orchestration of world, sensors and filters."""

from __future__ import annotations

import warnings
from collections import deque
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from coopnav_env.config import EnvConfig, build_config
from coopnav_env.filter.kinematics import BicycleModel, FloatArray, wrap_angle
from coopnav_env.filter.localization import CooperativeLocalizer
from coopnav_env.filter.measurements import BEACON, Detections
from coopnav_env.sim.observation import ObservationLayout, build_observations
from coopnav_env.sim.rendering import ExtraRender, render_fps
from coopnav_env.sim.sensors import LaserScanner, detect
from coopnav_env.sim.world import World, default_start_poses

# Every key of each agent's info dict (documented in docs/env.md, checked by tests/test_docs.py).
INFO_KEYS = (
    "true_pose", "estimate", "covariance", "position_error", "heading_error", "nees", "ess", "sees_beacon",
    "seen_by_beacon", "sees_teammates", "beacon_terms", "teammate_terms", "injected", "collisions",
)


class CoopNavEnv(ParallelEnv):  # type: ignore[misc]
    """Cooperative localization of car-like robots without GPS or map.

    ## Description

    N car-like robots (kinematic bicycle model) drive in a pymunk 2D arena with
    walls, static obstacles and one fixed active beacon. Each robot has a laser
    scanner with a front and a rear sector that measures ranges to obstacles and
    detects the beacon and teammates (identity, range, bearing). No GPS, no map:
    each robot localizes itself with a particle filter that fuses its odometry
    (the commanded input) with beacon and teammate detections, using the
    cooperative rules of Vale & Ribeiro's navigation strategies paper. The
    teammate terms use the teammate's communicated estimate, never its true pose.

    ## Action Space

    Per agent ``Box(-1, 1, (2,), float32)``: ``[speed, steering]``, mapped to
    ``speed * robot.max_speed_mps`` [m/s] (negative reverses) and
    ``steering * robot.max_steering_rad`` [rad]. Values outside [-1, 1] are
    clipped, with one warning per env; NaN, inf or a wrong shape raise
    ``ValueError``.

    ## Observation Space

    Per agent a flat ``Box`` of float32; ``env.observation_layout.slices`` names
    the parts (T = N - 1 teammates, in agent order with the agent itself skipped):

    | slice | size | content | bounds |
    |---|---|---|---|
    | laser | n_rays | measured range / range_max (front sector, then rear) | [0, 1] |
    | belief_position | 2 | estimated x, y scaled to [-1, 1] over the arena | [-2, 2] |
    | belief_heading | 2 | cos, sin of estimated heading | [-1, 1] |
    | belief_spread | 2 | position std / arena diagonal, heading std / pi | [0, 1] |
    | belief_ess | 1 | effective sample size / M | [0, 1] |
    | beacon_detection | 4 | sees beacon, range / range_max, bearing / pi, beacon sees me | [-1, 1] |
    | teammate_detections | 4 T | per teammate: sees it, range / range_max, bearing / pi, it sees me | [-1, 1] |
    | teammate_estimates | 5 T | communicated estimate in my estimated frame: dx, dy / diagonal, | [-1, 1] |
    | | | cos, sin of relative heading, its position std / diagonal | |
    | last_command | 2 | last (clipped) action | [-1, 1] |

    Ranges and bearings of undetected entities are 0. Every value is clipped to
    its bounds. Nothing is computed from ground truth.

    ## Rewards

    Per agent and step: ``-error_reward_weight * |estimated position - true
    position|`` [m] ``- collision_penalty * new collisions``. Defaults: 0.1 per
    metre of error per step, 1.0 per collision.

    ## Starting State

    Robots start in a row ``start_offset_m`` beside the beacon, facing away
    from it (or at ``start_poses``); each filter starts as a Gaussian around
    the known start pose (``filter.init_position_std_m``,
    ``filter.init_heading_std_rad``). ``world.n_random_obstacles`` obstacles
    are drawn from the seed, clear of the beacon and start area.

    ## Episode End

    No termination: the task is continuing. Every agent is truncated after
    ``max_cycles`` steps (default 1000, i.e. 100 s at ``dt_s=0.1``).

    ## Arguments

    ``coopnav_env.parallel_env(**config)``: keys of :class:`EnvConfig`
    (``n_robots``, ``dt_s``, ``max_cycles``, ``start_poses``, rewards,
    ``render_mode``, ...) and sections ``robot``, ``sensors``, ``beacon``,
    ``world``, ``filter`` as dicts, e.g.
    ``parallel_env(n_robots=2, filter={"n_particles": 256, "fusion": "all"})``.
    Unknown keys and impossible values raise :class:`ConfigError`. ``info``
    per agent holds metrics, including ground truth under ``true_pose``.

    ## Version History

    - v0: initial release.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012 (render_fps is set per instance from dt_s)
        "name": "coopnav_v0",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, config: EnvConfig | None = None, **overrides: Any) -> None:
        self.config: EnvConfig = build_config(config, **overrides)
        self.render_mode = self.config.render_mode
        self.metadata = {**self.metadata, "render_fps": render_fps(self.config)}  # follows dt_s
        n = self.config.n_robots
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.observation_layout = ObservationLayout.for_config(self.config)
        layout = self.observation_layout
        self._observation_space = gymnasium.spaces.Box(layout.low, layout.high, dtype=np.float32)
        self._action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_spaces = {a: self._observation_space for a in self.possible_agents}
        self.action_spaces = {a: self._action_space for a in self.possible_agents}
        self.motion_model = BicycleModel(self.config.robot.wheelbase_m)
        self.np_random, self.np_random_seed = seeding.np_random(None)
        self._warned_clip = False
        self._renderer: Any = None
        self.world: World | None = None
        # VMAS-style hook: callable env -> [Polyline] drawn over every frame; the env never reads it.
        self.extra_render: ExtraRender | None = None

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.action_spaces[agent]

    @property
    def localizer(self) -> CooperativeLocalizer:
        """The team's particle filters (built by ``reset``).

        Raises:
            RuntimeError: before the first ``reset``.
        """
        localizer: CooperativeLocalizer | None = self.__dict__.get("_localizer")
        if localizer is None:
            raise RuntimeError("env.localizer exists after reset(); call env.reset() first")
        return localizer

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        if seed is not None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        self._apply_options(options or {})
        config = self.config
        rng = self.np_random
        start_poses = default_start_poses(config)
        self.world = World(config, start_poses, rng)
        self.laser = LaserScanner(config, self.world)
        robot = config.robot
        self._speed_scale = 1.0 + robot.speed_bias_std_frac * rng.standard_normal(config.n_robots)
        self._steering_offset = robot.steering_bias_std_rad * rng.standard_normal(config.n_robots)
        self._localizer = CooperativeLocalizer(
            config.filter,
            self.world.beacon_xy,
            config.n_robots,
            self.motion_model,
            rng,
            outlier_range_max_m=max(config.sensors.range_max_m, config.beacon.range_m),
            backend=config.backend,
        )
        for index, (rule, propagator) in enumerate(config.fusion_roles or ()):
            self._localizer.set_fusion_rule(index, rule, propagator)
        self._localizer.reset(start_poses)
        self.agents = list(self.possible_agents)
        self.num_cycles = 0
        self._last_actions = np.zeros((config.n_robots, 2))
        self._collisions = np.zeros(config.n_robots, dtype=np.int64)
        poses = self.world.robot_poses()
        self._sense(poses)
        # Trails for render() only, bounded so a long (continuing) episode keeps constant memory.
        self.true_paths: deque[FloatArray] = deque([poses[:, :2].copy()], maxlen=config.render_trail_steps)
        self.estimated_paths: deque[FloatArray] = deque(
            [self._localizer.estimates[:, :2].copy()], maxlen=config.render_trail_steps
        )
        return self._observations(), self._infos(poses)

    def _apply_options(self, options: dict[str, Any]) -> None:
        """``reset(options=...)``: ``fusion_roles`` replaces the config's (kept for later resets too).

        Other keys are ignored, as PettingZoo's API test requires (it passes arbitrary options).
        """
        if "fusion_roles" in options:
            self.config = build_config(self.config, fusion_roles=options["fusion_roles"])

    def _sense(self, poses: FloatArray) -> None:
        assert self.world is not None
        self.last_scan = self.laser.scan(poses, self.np_random)
        self.last_detections: Detections = detect(self.config, self.world, poses, self.np_random)

    def _parse_actions(self, actions: dict[str, Any]) -> FloatArray:
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ValueError(f"actions for unknown or finished agents {sorted(unknown)}; live agents: {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing actions for agents {missing}")
        try:
            parsed = np.array([actions[agent] for agent in self.possible_agents], dtype=np.float64)
        except ValueError:  # ragged: some action has another shape
            parsed = np.zeros((0,))
        if parsed.shape != (self.config.n_robots, 2):
            for agent in self.possible_agents:
                shape = np.shape(actions[agent])
                if shape != (2,):
                    raise ValueError(f"action of {agent} must have shape (2,), got {shape}")
        finite = np.isfinite(parsed).all(axis=1)
        if not finite.all():
            agent = self.possible_agents[int(np.argmin(finite))]
            raise ValueError(f"action of {agent} is not finite: {parsed[int(np.argmin(finite))].tolist()}")
        if np.any(np.abs(parsed) > 1.0):
            if not self._warned_clip:
                warnings.warn("actions outside [-1, 1] are clipped (warned once per env)", stacklevel=3)
                self._warned_clip = True
            parsed = np.clip(parsed, -1.0, 1.0)
        return parsed

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[dict[str, Any], dict[str, float], dict[str, bool], dict[str, bool], dict[str, Any]]:
        if not self.agents or self.world is None:
            raise RuntimeError("step() called without reset() or after the episode ended; call reset()")
        parsed = self._parse_actions(actions)
        config, rng = self.config, self.np_random
        commands = parsed * [config.robot.max_speed_mps, config.robot.max_steering_rad]
        noise = rng.standard_normal((config.n_robots, 2))
        true_speed = commands[:, 0] * (self._speed_scale + config.robot.speed_noise_frac * noise[:, 0])
        true_steering = np.clip(
            commands[:, 1] + self._steering_offset + config.robot.steering_noise_std_rad * noise[:, 1],
            -config.robot.max_steering_rad,
            config.robot.max_steering_rad,
        )
        self.world.advance(true_speed, true_steering, config.dt_s)
        poses = self.world.robot_poses()
        self._sense(poses)
        self._localizer.step(commands, config.dt_s, self.last_detections)
        self._last_actions = parsed
        self.num_cycles += 1
        self.true_paths.append(poses[:, :2].copy())
        self.estimated_paths.append(self._localizer.estimates[:, :2].copy())
        collisions = self.world.collisions()
        new_collisions = collisions - self._collisions
        self._collisions = collisions
        errors = np.linalg.norm(self._localizer.estimates[:, :2] - poses[:, :2], axis=1)
        reward = -config.error_reward_weight * errors - config.collision_penalty * new_collisions
        observations = self._observations()
        infos = self._infos(poses)
        agents = self.agents
        rewards = {a: float(reward[i]) for i, a in enumerate(agents)}
        terminations = dict.fromkeys(agents, False)
        truncated = self.num_cycles >= config.max_cycles
        truncations = dict.fromkeys(agents, truncated)
        if truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _observations(self) -> dict[str, Any]:
        localizer = self._localizer
        obs = build_observations(
            self.config,
            self.observation_layout,
            self.last_scan,
            self.last_detections,
            localizer.estimates,
            localizer.covariances,
            localizer.filter.effective_sample_size() / localizer.filter.n_particles,
            self._last_actions,
        )
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def _infos(self, poses: FloatArray) -> dict[str, Any]:
        localizer = self._localizer
        estimates = localizer.estimates
        errors = np.linalg.norm(estimates[:, :2] - poses[:, :2], axis=1)
        heading_errors = np.abs(wrap_angle(estimates[:, 2] - poses[:, 2]))
        ess = localizer.filter.effective_sample_size()
        visible = self.last_detections.visible
        residuals = poses - estimates
        residuals[:, 2] = wrap_angle(residuals[:, 2])
        # NEES: residual' P^-1 residual; the jitter keeps a collapsed cloud's P invertible.
        solved = np.linalg.solve(localizer.covariances + 1e-9 * np.eye(3), residuals[..., None])[..., 0]
        nees = np.einsum("ni,ni->n", residuals, solved)
        # Terms that reweighted the particles: none for a robot the filter did not update (e.g. stopped).
        applied = localizer.terms_used * localizer.updated[:, None]
        infos = {}
        for i, agent in enumerate(self.possible_agents):
            infos[agent] = {
                "true_pose": poses[i].copy(),
                "estimate": estimates[i].copy(),
                "covariance": localizer.covariances[i].copy(),
                "position_error": float(errors[i]),
                "heading_error": float(heading_errors[i]),
                "nees": float(nees[i]),
                "ess": float(ess[i]),
                "sees_beacon": bool(visible[i + 1, BEACON]),
                "seen_by_beacon": bool(visible[BEACON, i + 1]),
                "sees_teammates": [a for j, a in enumerate(self.possible_agents) if j != i and visible[i + 1, j + 1]],
                "beacon_terms": int(applied[i, 0]),
                "teammate_terms": int(applied[i, 1]),
                "injected": int(localizer.injected[i]),
                "collisions": int(self._collisions[i]),
            }
        return infos

    def render(self) -> np.ndarray | None:
        """An ``(H, W, 3)`` uint8 frame (``rgb_array``), or draw a window (``human``)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array' or 'human'")
            return None
        if self.world is None:
            raise RuntimeError("render() before reset()")
        if self._renderer is None:
            from coopnav_env.sim.rendering import Renderer

            self._renderer = Renderer(self.config, self.render_mode)
        return self._renderer.draw(self)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None  # a pygame surface does not pickle; it is rebuilt on demand
        return state
