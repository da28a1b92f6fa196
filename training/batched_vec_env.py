"""SB3 ``VecEnv`` over a batched env (``coopnav_env.vector_env``): one slot per agent, parameters shared.

``num_envs = E * N``; slot ``k * N + i`` is agent i of env k. The conventions are
:class:`training.vec_env.MultiAgentVecEnv`'s, computed on arrays (no dict per step
except SB3's list of info dicts, built from ``.tolist()`` rows):

- ``dones[slot]`` is True at termination *or* truncation; the env is reset in the same
  step (the batched env's same-step autoreset);
- ``infos[slot]["TimeLimit.truncated"]`` is True only for truncation (SB3 then bootstraps);
- ``infos[slot]["terminal_observation"]`` is the last observation before the reset.

With ``team_reward`` every slot of an env gets the team's mean reward. ``seed(s)`` makes
the next :meth:`reset` seed env k from ``(s, k)`` (:func:`coopnav_env.env_seed`).

With ``central_state`` (a task vector env built with ``with_state=True``) the observation is
:class:`training.vec_env.MultiAgentVecEnv`'s ``Dict``: ``"obs"`` the robot's own observation and
``"state"`` its env's privileged state (the same for every slot of an env), for
:class:`training.central_critic.CentralCriticPolicy`, whose actor reads ``"obs"`` only.

Over a task vector env (``coopnav_env.tasks.<name>_v0.vector_env``, what ``coopnav train
--batched`` uses) it is :class:`training.vec_env.MultiAgentVecEnv`'s drop-in: the task's
info keys, and the team's metrics under ``"team_episode"`` in the first slot of an env
whose episode ended (:class:`training.metrics.EpisodeStats`, *training* reward).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from coopnav_env import ShardedVectorEnv, VectorCoopNavEnv
from coopnav_env.tasks.task_vector_env import VectorCoopNavTaskEnv
from training.metrics import TEAM_EPISODE_KEY, EpisodeStats

INFO_KEYS = ("position_error", "collisions")  # per slot and step (more cost more list work)
TASK_INFO_KEYS = ("position_error", "collisions", "route_laps", "loop_time_s")  # training.vec_env's


class BatchedVecEnv(VecEnv):  # type: ignore[misc]
    """Parameter-sharing VecEnv over ``env`` (see the module docstring).

    Args:
        env: a batched env, e.g. ``coopnav_env.vector_env(16, n_robots=3)`` (``workers=W``: sharded across processes).
        team_reward: every slot of an env gets the team's mean reward (cooperative).
        info_keys: info arrays copied into each slot's dict every step.
        central_state: ``Dict`` observations with the privileged ``"state"`` (see the module docstring).

    Raises:
        ValueError: ``central_state`` over an env without ``infos["privileged_state"]`` (a plain env, or a task
            vector env without ``with_state=True``).
    """

    def __init__(self, env: VectorCoopNavEnv | VectorCoopNavTaskEnv | ShardedVectorEnv, team_reward: bool = True,
                 info_keys: Sequence[str] | None = None, central_state: bool = False) -> None:
        self.env = env
        self.n_agents = env.n_agents
        self.team_reward = team_reward
        self.is_task = getattr(env, "team", None) is not None  # a task vector env, in one process or sharded
        self.info_keys = tuple(info_keys if info_keys is not None else TASK_INFO_KEYS if self.is_task else INFO_KEYS)
        self._stats = [EpisodeStats(env.n_agents) for _ in range(env.n_envs)] if self.is_task else []
        self.central_state = central_state
        space: gymnasium.spaces.Space[Any] = env.single_observation_space
        if central_state:
            state_space = getattr(env, "single_state_space", None)
            if state_space is None:
                raise ValueError("central_state needs a task vector env (its privileged state); this env has none")
            space = gymnasium.spaces.Dict({"obs": space, "state": state_space})
        super().__init__(env.n_envs * env.n_agents, space, env.single_action_space)
        self._seed: int | None = None
        self._actions: np.ndarray | None = None

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """The next :meth:`reset` seeds env k from ``(seed, k)``; returns the seed per slot."""
        self._seed = seed
        if seed is None:
            return [None] * self.num_envs
        from coopnav_env import env_seed

        return [env_seed(seed, k) for k in range(self.env.n_envs) for _ in range(self.n_agents)]

    def reset(self) -> np.ndarray | dict[str, np.ndarray]:
        seed, self._seed = self._seed, None
        observations, infos = self.env.reset(seed=seed)
        for stats in self._stats:
            stats.reset()
        self._reset_seeds()
        return self._observations(observations, infos)

    def _observations(self, observations: np.ndarray, infos: dict[str, Any]) -> np.ndarray | dict[str, np.ndarray]:
        """The slots' observations ``(E * N, D)``; with ``central_state`` the ``Dict`` with each env's state per slot."""
        flat = observations.reshape(self.num_envs, -1)
        if not self.central_state:
            return flat
        if "privileged_state" not in infos:
            raise ValueError("central_state needs infos['privileged_state']: build the task vector env with with_state=True")
        return {"obs": flat, "state": np.repeat(infos["privileged_state"], self.n_agents, axis=0)}

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.env.n_envs, self.n_agents, -1)

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None, "step_wait without step_async"
        observations, rewards, terminations, truncations, infos = self.env.step(self._actions)
        n = self.num_envs
        team_episodes = self._team_episodes(rewards, infos) if self.is_task else {}
        if self.team_reward:  # cooperative: a robot that stops to serve as a beacon shares the others' gain
            rewards = np.repeat(rewards.astype(np.float32).mean(axis=1), self.n_agents)  # as training.vec_env (float32)
        dones = (terminations | truncations).reshape(n)
        columns = {key: np.asarray(infos[key]).reshape(n).tolist() for key in self.info_keys}
        slot_infos: list[dict[str, Any]] = [dict(zip(columns, row)) for row in zip(*columns.values())] \
            if columns else [{} for _ in range(n)]
        if dones.any():
            ended = "final_observation" in infos
            final = self._observations(infos["final_observation"] if ended else observations,
                                       infos["final_info"] if ended else infos)  # fmt: skip
            truncated = truncations.reshape(n) & ~terminations.reshape(n)
            for slot in np.flatnonzero(dones):
                slot_infos[slot]["TimeLimit.truncated"] = bool(truncated[slot])
                slot_infos[slot]["terminal_observation"] = (
                    {key: value[slot] for key, value in final.items()} if isinstance(final, dict) else final[slot]
                )
        for e, episode in team_episodes.items():
            slot_infos[e * self.n_agents][TEAM_EPISODE_KEY] = episode
        return self._observations(observations, infos), np.asarray(rewards, dtype=np.float32).reshape(n), dones, slot_infos

    def _team_episodes(self, rewards: np.ndarray, infos: dict[str, Any]) -> dict[int, dict[str, float]]:
        """Add the step to every env's team metrics; the metrics of the envs whose episode ended."""
        final = infos["_final"]
        step = infos["final_info"] if final.any() else infos  # this step's infos, before any reset
        errors = step["position_error"]
        ended: dict[int, dict[str, float]] = {}
        assert not isinstance(self.env, VectorCoopNavEnv), "team metrics need a task vector env"
        agents, required = self.env.possible_agents, self.env.team.required
        for e, stats in enumerate(self._stats):
            stats.add(errors[e], rewards[e])
            if final[e]:
                loop_times, collisions = step["loop_time_s"][e].tolist(), step["collisions"][e].tolist()
                last = {a: {"loop_time_s": None if np.isnan(t) else t, "collisions": c}
                        for a, t, c in zip(agents, loop_times, collisions, strict=True)}
                ended[e] = stats.result(last, agents, required)
                stats.reset()
        return ended

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.env, attr_name) for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """The batched env renders one env (``render_env``): its frame for that env's slots, None for the others."""
        frame = self.env.render()
        return [frame if slot // self.n_agents == self.env.render_env else None for slot in range(self.num_envs)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """The rendered env's frame (SB3's ``VecVideoRecorder`` records it)."""
        if (mode or self.render_mode) != "rgb_array":
            return super().render(mode)  # type: ignore[no-any-return]
        return self.env.render()

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise NotImplementedError("BatchedVecEnv does not set attributes on its envs")

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any) -> list[Any]:
        raise NotImplementedError("BatchedVecEnv's envs are one batched engine: call methods on .env")

    def env_is_wrapped(self, wrapper_class: type[gymnasium.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
