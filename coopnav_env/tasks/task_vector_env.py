"""E copies of a competition task stepped together: ``coopnav_env.tasks.<name>_v0.vector_env(n_envs, **kwargs)``.

The conventions of :class:`coopnav_env.sim.vector_env.VectorCoopNavEnv` (Gymnasium's
vector API, ``autoreset_mode`` *same-step*), with the task's observations, reward and ends:

- ``reset(seed=s)`` starts env k as ``parallel_env().reset(seed=env_seed(s, k))`` would:
  obstacles drawn from that seed, every draw from its generator; later episodes of env k
  take their seeds from its own stream (as the single task's ``reset()`` does).
- ``step(actions (E, N, A))`` (A: the action mode's size) returns observations
  ``(E, N, D)`` float32 (raw + agent id + route features + broadcasts), the competition
  reward ``(E, N)``, terminations (every required loop closed) and truncations (time
  budget) ``(E, N)`` bool, and infos as ``(E, N, ...)`` arrays (the env's
  :data:`~coopnav_env.sim.engine.INFO_KEYS` plus ``route_laps`` and ``loop_time_s``, NaN
  before a loop closes).
- An env that ends is reset in the same step; ``infos["final_observation"]``,
  ``infos["final_info"]`` and ``infos["_final"] (E,)`` as for the plain vector env.
- ``with_state=True``: ``infos["privileged_state"] (E, S)``, each env's
  :meth:`~coopnav_env.CoopNavTaskEnv.state` (ground truth, for centralized critics only), after
  every reset and step (``final_info`` holds the ended episodes' last ones).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding

from coopnav_env.config import EnvConfig, build_config
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.sim.engine import BatchEngine, check_actions, check_batch_range, parse_batch_actions
from coopnav_env.sim.observation import Float32Array
from coopnav_env.sim.vector_env import AUTORESET_MODE, env_seed
from coopnav_env.tasks.batch_task import BatchTask
from coopnav_env.tasks.task_env import CoopNavTaskEnv, next_episode_seed

StepResult = tuple[Float32Array, FloatArray, np.ndarray, np.ndarray, dict[str, Any]]


class VectorCoopNavTaskEnv:
    """E copies of :class:`~coopnav_env.tasks.task_env.CoopNavTaskEnv` as one batched env (see the module docstring).

    Args:
        n_envs: E.
        scenario, **task_kwargs: as for :class:`CoopNavTaskEnv` (``team``, ``n_robots``, ``action_mode``,
            ``reward``, env sections; ``render_mode`` is not supported).
        first_env_index: env k is seeded as env ``first_env_index + k`` of a larger batch (a worker's shard
            of :class:`~coopnav_env.sim.sharded.ShardedVectorEnv`).
        with_state: add ``infos["privileged_state"]`` (see the module docstring).

    Attributes ``n_envs``, ``n_agents``, ``possible_agents``, ``team``, ``action_mode``, ``max_cycles``,
    ``single_observation_space``, ``single_action_space``, ``single_state_space``, ``observation_layout``.
    """

    metadata: dict[str, Any] = {"name": "coopnav_task_vector_v0", "autoreset_mode": AUTORESET_MODE}  # noqa: RUF012

    def __init__(self, n_envs: int, scenario: str = "short_loop", first_env_index: int = 0, with_state: bool = False,
                 **task_kwargs: Any) -> None:
        check_batch_range(n_envs, first_env_index)
        self.first_env_index = first_env_index
        self.with_state = with_state
        if task_kwargs.get("render_mode") is not None:
            raise ValueError("the task vector env does not render; use parallel_env(render_mode=...) for videos")
        # The single task builds the team, spaces and per-episode configs: one place for all of them.
        self.template = CoopNavTaskEnv(scenario, **task_kwargs)
        template = self.template
        self.metadata = {**self.metadata, "name": template.metadata["name"].replace("_v0", "_vector_v0")}
        self.n_envs = n_envs
        self.team = template.team
        self.action_mode = template.action_mode
        self.clips_actions = self.action_mode == "direct"
        """Direct actions are clipped with one warning; guided commands are only checked to be finite."""
        self.possible_agents = list(template.possible_agents)
        self.n_agents = len(self.possible_agents)
        self.observation_layout = template.observation_layout
        self.single_observation_space = template.observation_space(self.possible_agents[0])
        self.single_action_space = template.action_space(self.possible_agents[0])
        self.single_state_space = template.state_space
        self.max_cycles = template.max_cycles
        self._config: EnvConfig = template.config
        self.engine = BatchEngine(self._config, n_envs)
        self.core = BatchTask(self.team.paths, self.team.required, self._config, template.env.observation_layout, n_envs,
                              template.reward, template.observation_version, *template._guided_options)
        self._low: Float32Array = self.single_observation_space.low.astype(np.float32)
        self._high: Float32Array = self.single_observation_space.high.astype(np.float32)
        self._seed_streams = [np.random.default_rng() for _ in range(n_envs)]
        self.episode_seeds: list[int] = [0] * n_envs
        """The seed of each env's current episode (its obstacle layout and generator)."""
        self._modes = [self.action_mode] * self.n_agents
        self._raw: Float32Array | None = None
        self._warned_clip = False

    def _start(self, e: int, episode_seed: int) -> None:
        """Env ``e``'s episode from ``episode_seed``, as :meth:`CoopNavTaskEnv.reset` builds and starts it."""
        self.episode_seeds[e] = episode_seed
        config = build_config(None, **self.team.env_kwargs(episode_seed, **self.template._overrides))
        self.engine.reset_env(e, seeding.np_random(episode_seed)[0], config)

    def _observe(self, ended: np.ndarray | None = None, observations: Float32Array | None = None) -> Float32Array:
        """The task's observations after a step; with ``ended``, the restarted envs' rows of ``observations`` replaced."""
        raw = self.engine.observations()
        self._raw = raw
        if ended is None or observations is None:
            if ended is not None:
                for e in np.flatnonzero(ended):
                    self.core.reset_env(int(e), raw[e], self.engine.poses[e, :, :2])
            return self.core.features(raw, self._low, self._high)
        rows = np.flatnonzero(ended)
        for e in rows:
            self.core.reset_env(int(e), raw[e], self.engine.poses[e, :, :2])
        observations = observations.copy()
        observations[rows] = self.core.features(raw, self._low, self._high, rows)
        return observations

    def _infos(self) -> dict[str, Any]:
        return self._with_task_infos(self.engine.info_arrays())

    def _with_task_infos(self, infos: dict[str, Any]) -> dict[str, Any]:
        """The engine's ``infos`` with the task's keys added (``route_laps``, ``loop_time_s``, the state if asked)."""
        infos["route_laps"] = self.core.route_laps()
        infos["loop_time_s"] = self.core.loop_time_s.copy()
        if self.with_state:
            infos["privileged_state"] = self.states()
        return infos

    def states(self) -> Float32Array:
        """Every env's privileged state ``(E, S)`` now (:meth:`~coopnav_env.CoopNavTaskEnv.state`): critics only."""
        engine, world, space = self.engine, self._config.world, self.single_state_space
        return self.core.states(engine.poses, engine.estimates, engine.position_error, world.width_m, world.height_m,
                                space.low, space.high)  # fmt: skip

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Float32Array, dict[str, Any]]:
        """Start a new episode in every env (``options`` are not supported)."""
        if options:
            raise ValueError(f"the task vector env takes no reset options, got {sorted(options)}")
        for e in range(self.n_envs):
            if seed is not None:
                episode_seed = env_seed(seed, self.first_env_index + e)
                self._seed_streams[e] = np.random.default_rng(episode_seed)
            else:
                episode_seed = next_episode_seed(self._seed_streams[e])
            self._start(e, episode_seed)
        observations = self._observe(np.ones(self.n_envs, dtype=bool))
        return observations, self._infos()

    def _parse(self, actions: Any) -> FloatArray:
        parsed, self._warned_clip = parse_batch_actions(actions, self.n_envs, self.possible_agents,
                                                        self.single_action_space.shape[0], self.clips_actions,
                                                        self._warned_clip, stacklevel=4)
        return parsed

    def step(self, actions: Any) -> StepResult:
        """One step of every env with ``actions (E, N, A)`` in the task's action mode."""
        if self._raw is None:
            raise RuntimeError("step() before reset(); call reset() first")
        engine, core = self.engine, self.core
        parsed = self._parse(actions)
        direct = parsed if self.action_mode == "direct" else core.commands(self._raw, parsed, self._modes)
        direct, self._warned_clip = check_actions(direct, self.possible_agents, self._warned_clip, stacklevel=4)
        engine.step(direct)
        core.set_broadcast(direct)
        infos: dict[str, Any] = engine.info_arrays()
        rewards, done, truncated = core.rewards(infos["position_error"], engine.poses[..., :2], infos["collisions"],
                                                engine.num_cycles >= self.max_cycles)
        infos = self._with_task_infos(infos)
        ended = done | truncated
        observations = self._observe()
        shape = (self.n_envs, self.n_agents)
        terminations = np.broadcast_to(done[:, None], shape).copy()
        truncations = np.broadcast_to(truncated[:, None], shape).copy()
        if ended.any():
            final_observation, final_info = observations, infos
            for e in np.flatnonzero(ended):
                self._start(int(e), next_episode_seed(self._seed_streams[e]))
            observations = self._observe(ended, observations)
            infos = {**self._infos(), "final_observation": final_observation, "final_info": final_info}
        infos["_final"] = ended
        return observations, rewards, terminations, truncations, infos

    render_mode: str | None = None
    render_env = 0

    def render(self) -> None:
        """The task vector env does not render (``None``); record videos with ``parallel_env(render_mode=...)``."""
        gymnasium.logger.warn("the task vector env does not render; use parallel_env(render_mode='rgb_array')")

    def close(self) -> None:
        """Nothing to release (no renderer)."""
