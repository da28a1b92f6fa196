"""The PettingZoo parallel environment: orchestration of world, sensors and filters."""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from coopnav_env.config import EnvConfig, build_config
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.filter.localization import CooperativeLocalizer
from coopnav_env.filter.measurements import Detections
from coopnav_env.sim.engine import INFO_KEYS as INFO_KEYS  # re-exported: docs, tasks and tests import it here
from coopnav_env.sim.engine import BatchEngine, check_actions, per_agent_infos
from coopnav_env.sim.observation import ObservationLayout
from coopnav_env.sim.rendering import ExtraRender, render_fps
from coopnav_env.sim.world import World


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

    - v0: initial release (not yet published; the `consistent` preset's fusion changed during
      development, see CHANGELOG.md).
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
        engine: BatchEngine | None = self.__dict__.get("_engine")
        if engine is None or not engine.localizers:
            raise RuntimeError("env.localizer exists after reset(); call env.reset() first")
        return engine.localizers[0]

    @property
    def engine(self) -> BatchEngine:
        """The batch of one this env is a view on (built by ``reset``)."""
        engine: BatchEngine | None = self.__dict__.get("_engine")
        if engine is None:
            raise RuntimeError("env.engine exists after reset(); call env.reset() first")
        return engine

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        if seed is not None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        self._apply_options(options or {})
        config = self.config
        engine: BatchEngine | None = self.__dict__.get("_engine")
        if engine is None or engine.config is not config:
            engine = self._engine = BatchEngine(config, 1)
        engine.reset_env(0, self.np_random)
        self.world = engine.worlds[0]
        self.agents = list(self.possible_agents)
        self._sync()
        poses = engine.poses[0]
        # Trails for render() only, bounded so a long (continuing) episode keeps constant memory.
        self.true_paths: deque[FloatArray] = deque([poses[:, :2].copy()], maxlen=config.render_trail_steps)
        self.estimated_paths: deque[FloatArray] = deque(
            [engine.estimates[0, :, :2].copy()], maxlen=config.render_trail_steps
        )
        return self._observations(), self._infos(poses)

    def _sync(self) -> None:
        """This env's view of the engine's state after a reset or step."""
        engine = self._engine
        self.num_cycles = int(engine.num_cycles[0])
        self.last_scan: FloatArray = engine.scan[0]
        self.last_detections: Detections = engine.env_detections(0)

    def _apply_options(self, options: dict[str, Any]) -> None:
        """``reset(options=...)``: ``fusion_roles`` replaces the config's (kept for later resets too).

        Other keys are ignored, as PettingZoo's API test requires (it passes arbitrary options).
        """
        if "fusion_roles" in options:
            self.config = build_config(self.config, fusion_roles=options["fusion_roles"])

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
        parsed, self._warned_clip = check_actions(parsed, self.possible_agents, self._warned_clip)
        return parsed

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[dict[str, Any], dict[str, float], dict[str, bool], dict[str, bool], dict[str, Any]]:
        if not self.agents or self.world is None:
            raise RuntimeError("step() called without reset() or after the episode ended; call reset()")
        parsed = self._parse_actions(actions)
        engine = self._engine
        reward = engine.step(parsed[None])[0]
        self._sync()
        self.true_paths.append(engine.poses[0, :, :2].copy())
        self.estimated_paths.append(engine.estimates[0, :, :2].copy())
        observations = self._observations()
        infos = self._infos(engine.poses[0])
        agents = self.agents
        rewards = dict(zip(agents, reward.tolist()))
        terminations = dict.fromkeys(agents, False)
        truncated = self.num_cycles >= self.config.max_cycles
        truncations = dict.fromkeys(agents, truncated)
        if truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _observations(self) -> dict[str, Any]:
        return dict(zip(self.possible_agents, self._engine.observations()[0]))

    def _infos(self, poses: FloatArray) -> dict[str, Any]:
        """Infos per agent at true ``poses (N, 3)`` (the engine's; tests wrap this method to corrupt them)."""
        return per_agent_infos(self._engine.info_arrays(), 0, self.possible_agents)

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
