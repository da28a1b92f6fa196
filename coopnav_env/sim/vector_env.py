"""E independent envs stepped together, everything as arrays: ``coopnav_env.vector_env(n_envs, **config)``.

Conventions (Gymnasium's vector API, ``autoreset_mode`` *same-step*):

- ``reset(seed=s)`` starts env k from the integer seed :func:`env_seed` ``(s, k)``
  (``SeedSequence(s, spawn_key=(k,))``), so ``parallel_env().reset(seed=env_seed(s, k))``
  replays env k exactly; ``reset()`` without a seed starts a new episode in every env from
  its own generator's stream (as a single env's ``reset()``).
- ``step(actions (E, N, 2))`` returns observations ``(E, N, D)`` float32, rewards ``(E, N)``,
  terminations and truncations ``(E, N)`` bool and infos as a dict of ``(E, N, ...)`` arrays
  (:meth:`coopnav_env.sim.engine.BatchEngine.info_arrays`).
- An env that ends (truncated after ``max_cycles``; the plain env never terminates) is reset
  in the same step: its row of the observations is the new episode's first one and its
  infos are the new episode's. On such steps ``infos["final_observation"] (E, N, D)`` and
  ``infos["final_info"]`` (the infos dict before the resets) hold the last step of the
  ended episodes, in the rows where ``infos["_final"] (E,)`` is True (other rows: the
  current step). The reset continues the env's own generator, so env k equals a single
  env reset with ``env_seed(s, k)`` and then reset without a seed at each episode end.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding

from coopnav_env.config import EnvConfig, build_config
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.filter.localization import CooperativeLocalizer
from coopnav_env.filter.measurements import Detections
from coopnav_env.sim.engine import BatchEngine, check_batch_range, parse_batch_actions
from coopnav_env.sim.observation import Float32Array, ObservationLayout
from coopnav_env.sim.rendering import ExtraRender, render_fps
from coopnav_env.sim.world import World

AUTORESET_MODE = "same_step"


def env_seed(seed: int, k: int) -> int:
    """The integer seed of env ``k`` in a batch reset with ``seed`` (a 64-bit draw of ``SeedSequence(seed, spawn_key=(k,))``)."""
    if seed < 0 or k < 0:
        raise ValueError(f"seed and env index must be >= 0, got seed={seed}, k={k}")
    return int(np.random.SeedSequence(seed, spawn_key=(k,)).generate_state(1, np.uint64)[0])


StepResult = tuple[Float32Array, FloatArray, np.ndarray, np.ndarray, dict[str, Any]]


@dataclass
class RenderedEnv:
    """What the renderer reads of one env of the batch (the single env's attributes of the same names)."""

    config: EnvConfig
    metadata: dict[str, Any]
    trail_steps: int
    world: World | None = None
    localizer: CooperativeLocalizer | None = None
    last_detections: Detections | None = None
    num_cycles: int = 0
    extra_render: ExtraRender | None = None
    true_paths: deque[FloatArray] = field(default_factory=deque)
    estimated_paths: deque[FloatArray] = field(default_factory=deque)

    def follow(self, engine: BatchEngine, e: int, new_episode: bool) -> None:
        """Take env ``e``'s state after a step (``new_episode``: after its reset, the trails restart)."""
        self.world, self.localizer = engine.worlds[e], engine.localizers[e]
        self.last_detections, self.num_cycles = engine.env_detections(e), int(engine.num_cycles[e])
        if new_episode:
            self.true_paths = deque(maxlen=self.trail_steps)
            self.estimated_paths = deque(maxlen=self.trail_steps)
        self.true_paths.append(engine.poses[e, :, :2].copy())
        self.estimated_paths.append(engine.estimates[e, :, :2].copy())


class VectorCoopNavEnv:
    """E copies of :class:`~coopnav_env.sim.env.CoopNavEnv` as one batched env (see the module docstring).

    Args:
        n_envs: E.
        config: base configuration; ``overrides`` as for ``coopnav_env.parallel_env``.
        render_env: the env that ``render()`` draws.
        first_env_index: env k is seeded as env ``first_env_index + k`` of a larger batch (a worker's shard
            of :class:`~coopnav_env.sim.sharded.ShardedVectorEnv`).

    Attributes ``n_envs``, ``n_agents``, ``possible_agents``, ``single_observation_space``
    (``Box (D,)``), ``single_action_space`` (``Box (2,)``), ``observation_space``
    (``(E, N, D)``), ``action_space`` (``(E, N, 2)``), ``observation_layout``.
    """

    metadata: dict[str, Any] = {"name": "coopnav_vector_v0", "autoreset_mode": AUTORESET_MODE}  # noqa: RUF012

    clips_actions = True
    """Out-of-range actions are clipped with one warning (read by :class:`~coopnav_env.sim.sharded.ShardedVectorEnv`)."""

    def __init__(self, n_envs: int, config: EnvConfig | None = None, render_env: int = 0, first_env_index: int = 0,
                 **overrides: Any) -> None:
        self.config: EnvConfig = build_config(config, **overrides)
        check_batch_range(n_envs, first_env_index)
        if self.config.render_mode not in (None, "rgb_array"):
            raise ValueError(f"the vector env renders 'rgb_array' only, got render_mode={self.config.render_mode!r}")
        self.first_env_index = first_env_index
        if not 0 <= render_env < n_envs:
            raise ValueError(f"render_env must be in [0, {n_envs}), got {render_env}")
        self.render_mode = self.config.render_mode
        self.render_env = render_env
        self.metadata = {**self.metadata, "render_modes": ["rgb_array"], "render_fps": render_fps(self.config)}
        self._rendered = RenderedEnv(self.config, self.metadata, self.config.render_trail_steps)
        self._renderer: Any = None
        self.n_envs = n_envs
        self.n_agents = self.config.n_robots
        self.possible_agents = [f"robot_{i}" for i in range(self.n_agents)]
        self.engine = BatchEngine(self.config, n_envs)
        self.observation_layout: ObservationLayout = self.engine.layout
        layout = self.observation_layout
        self.single_observation_space = gymnasium.spaces.Box(layout.low, layout.high, dtype=np.float32)
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        shape = (n_envs, self.n_agents)
        self.observation_space = gymnasium.spaces.Box(
            np.broadcast_to(layout.low, (*shape, layout.size)), np.broadcast_to(layout.high, (*shape, layout.size)),
            dtype=np.float32,
        )
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (*shape, 2), dtype=np.float32)
        self.env_seeds: list[int | None] = [None] * n_envs
        """The integer seed each env was last reset with explicitly (None: drawn by the OS)."""
        self._started = False
        self._warned_clip = False

    @property
    def rngs(self) -> list[np.random.Generator]:
        """Each env's generator (all of its randomness)."""
        return self.engine.rngs

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Float32Array, dict[str, Any]]:
        """Start a new episode in every env; ``options={"fusion_roles": ...}`` as for the single env."""
        if options and "fusion_roles" in options:
            self.config = build_config(self.config, fusion_roles=options["fusion_roles"])
            self.engine = BatchEngine(self.config, self.n_envs)
            self._started = False
        if seed is not None:
            self.env_seeds = [env_seed(seed, self.first_env_index + k) for k in range(self.n_envs)]
            rngs = [seeding.np_random(s)[0] for s in self.env_seeds]
        elif not self._started:
            rngs = [seeding.np_random(None)[0] for _ in range(self.n_envs)]
        else:
            rngs = list(self.engine.rngs)
        for e, rng in enumerate(rngs):
            self.engine.reset_env(e, rng)
        self._started = True
        if self.render_mode is not None:
            self._rendered.follow(self.engine, self.render_env, new_episode=True)
        return self.engine.observations(), self.engine.info_arrays()

    def _parse(self, actions: Any) -> FloatArray:
        parsed, self._warned_clip = parse_batch_actions(actions, self.n_envs, self.possible_agents, 2, True,
                                                        self._warned_clip, stacklevel=4)
        return parsed

    def step(self, actions: Any) -> StepResult:
        """One step of every env with ``actions (E, N, 2)`` in [-1, 1] (outside: clipped, one warning)."""
        if not self._started:
            raise RuntimeError("step() before reset(); call reset() first")
        engine = self.engine
        rewards = engine.step(self._parse(actions))
        observations = engine.observations()
        infos: dict[str, Any] = dict(engine.info_arrays())
        ended = engine.num_cycles >= self.config.max_cycles
        shape = (self.n_envs, self.n_agents)
        terminations = np.zeros(shape, dtype=bool)
        truncations = np.repeat(ended[:, None], self.n_agents, axis=1)
        if ended.any():
            final_observation, final_info = observations, infos
            for e in np.flatnonzero(ended):
                engine.reset_env(int(e), engine.rngs[e])
            observations = engine.observations()
            infos = {**engine.info_arrays(), "final_observation": final_observation}
            infos["final_info"] = final_info
        infos["_final"] = ended
        if self.render_mode is not None:
            self._rendered.follow(engine, self.render_env, new_episode=bool(ended[self.render_env]))
        return observations, rewards, terminations, truncations, infos

    @property
    def extra_render(self) -> ExtraRender | None:
        """VMAS-style hook drawn over the rendered env's frames (as ``CoopNavEnv.extra_render``)."""
        return self._rendered.extra_render

    @extra_render.setter
    def extra_render(self, hook: ExtraRender | None) -> None:
        self._rendered.extra_render = hook

    def render(self) -> np.ndarray | None:
        """An ``(H, W, 3)`` uint8 frame of env ``render_env`` (``None`` without ``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        if self._rendered.world is None:
            raise RuntimeError("render() before reset()")
        if self._renderer is None:
            from coopnav_env.sim.rendering import Renderer

            self._renderer = Renderer(self.config, self.render_mode)
        return self._renderer.draw(self._rendered)  # type: ignore[no-any-return]

    def close(self) -> None:
        """Release the renderer, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
