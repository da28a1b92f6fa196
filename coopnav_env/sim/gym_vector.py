"""A batched env as a ``gymnasium.vector.VectorEnv`` of agent slots (parameter sharing).

Slot ``k * N + i`` is agent i of env k: ``num_envs = E * N``, observations ``(E * N, D)``,
actions ``(E * N, 2)``, rewards, terminations and truncations ``(E * N,)``. Every info
array ``(E, N, ...)`` is flattened to ``(E * N, ...)`` with Gymnasium's ``_key`` mask (all
True). Autoreset is Gymnasium's ``AutoresetMode.SAME_STEP``: on a step where env k ended,
its slots already hold the next episode's first observation, and ``infos["final_obs"]``
``(E * N, D)`` and ``infos["final_info"]`` (a flattened info dict) hold the ended episode's
last step where ``infos["_final_obs"]`` / ``infos["_final_info"]`` are True.
"""

from __future__ import annotations

from typing import Any, Protocol

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from coopnav_env.sim.vector_env import StepResult


class BatchedEnv(Protocol):
    """What :class:`SlotVectorEnv` needs: the vector API of :class:`~coopnav_env.sim.vector_env.VectorCoopNavEnv`."""

    n_envs: int
    n_agents: int
    single_observation_space: gymnasium.spaces.Box
    single_action_space: gymnasium.spaces.Box

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]: ...

    def step(self, actions: Any) -> StepResult: ...

    def close(self) -> None: ...


def flatten_infos(infos: dict[str, Any], n_slots: int) -> dict[str, Any]:
    """``(E, N, ...)`` info arrays as ``(E * N, ...)``, each with its all-True ``_key`` mask (views, no copies)."""
    mask = np.ones(n_slots, dtype=bool)
    flat: dict[str, Any] = {}
    for key, value in infos.items():
        if isinstance(value, np.ndarray) and value.ndim >= 2:
            flat[key] = value.reshape(n_slots, *value.shape[2:])
            flat[f"_{key}"] = mask
    return flat


class SlotVectorEnv(VectorEnv):  # type: ignore[misc]
    """Gymnasium ``VectorEnv`` over a batched env's agent slots (see the module docstring).

    Args:
        env: a batched env such as ``coopnav_env.vector_env(E)`` or a task's ``vector_env(E)``.
    """

    def __init__(self, env: BatchedEnv) -> None:
        self.env = env
        self.n_agents = env.n_agents
        self.num_envs = env.n_envs * env.n_agents
        self.single_observation_space = env.single_observation_space
        self.single_action_space = env.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}
        self.render_mode = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env (``seed`` as the batched env's: env k from ``(seed, k)``)."""
        observations, infos = self.env.reset(seed=seed, options=options)
        return observations.reshape(self.num_envs, -1), flatten_infos(infos, self.num_envs)

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        actions = np.asarray(actions).reshape(self.env.n_envs, self.n_agents, -1)
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        n = self.num_envs
        flat = flatten_infos(infos, n)
        if "final_observation" in infos:
            ended = np.repeat(np.asarray(infos["_final"]), self.n_agents)
            flat["final_obs"] = infos["final_observation"].reshape(n, -1)
            flat["_final_obs"] = ended
            flat["final_info"] = flatten_infos(infos["final_info"], n)
            flat["_final_info"] = ended
        return (observations.reshape(n, -1), rewards.reshape(n), terminations.reshape(n), truncations.reshape(n), flat)

    def close_extras(self, **kwargs: Any) -> None:
        self.env.close()
