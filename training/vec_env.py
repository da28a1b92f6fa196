"""SB3 ``VecEnv`` over the multi-agent task: one slot per agent, parameters shared.

``num_envs = n_copies * n_agents``; slot ``k * n_agents + i`` is agent i of
copy k, and its observation carries the agent's role (one-hot), so one shared
policy can act differently per robot. All agents of a copy end together (the
task ends for the whole team), and the copy is reset automatically:

- ``dones[slot]`` is True at termination *or* truncation;
- ``infos[slot]["TimeLimit.truncated"]`` is True only for truncation at
  ``max_cycles`` (SB3 then bootstraps the value), never for termination;
- ``infos[slot]["terminal_observation"]`` is the last observation before the reset.

With ``team_reward`` (default) every slot of a copy gets the team's mean
reward: the task is cooperative. ``seed(s)`` (called by SB3) seeds copy k with ``s + k`` at the next ``reset``.
Copies run in-process, or in subprocesses with ``subprocess=True``.

With ``central_state=True`` the observation is a ``Dict``: ``"obs"`` the robot's own observation and
``"state"`` the task's privileged :meth:`~coopnav_env.CoopNavTaskEnv.state` (the same for every slot of
a copy), for a centralized critic (:mod:`training.central_critic`); the actor must read ``"obs"`` only.

When a copy's team episode ends, its first slot's info holds ``"team_episode"``: the team's
metrics (:class:`training.metrics.EpisodeStats`, *training* reward), once per team episode.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn, tile_images

from coopnav_env import CoopNavTaskEnv
from training.metrics import TEAM_EPISODE_KEY, EpisodeStats

Observation = np.ndarray | dict[str, np.ndarray]
INFO_KEYS = ("position_error", "collisions", "route_laps", "loop_time_s")


class TaskRunner:
    """One task copy as arrays: ``(n_agents, D)`` observations, auto-reset on episode end.

    Args:
        task_kwargs: arguments of :class:`coopnav_env.CoopNavTaskEnv` (``scenario``, ``team``,
            ``n_robots``, ``action_mode``, ``reward``, env sections); a plain dict so it pickles.
        team_reward: every slot gets the team's mean reward (cooperative).
        central_state: observations are ``{"obs": (n_agents, D), "state": (n_agents, S)}``.
    """

    def __init__(self, task_kwargs: dict[str, Any], team_reward: bool = True, central_state: bool = False) -> None:
        self.task = CoopNavTaskEnv(**task_kwargs)
        self.team_reward = team_reward
        self.central_state = central_state
        self.agents = self.task.possible_agents
        self.stats = EpisodeStats(len(self.agents))

    def _observe(self, obs: dict[str, np.ndarray]) -> Observation:
        stacked = np.stack([obs[a] for a in self.agents])
        if not self.central_state:
            return stacked
        return {"obs": stacked, "state": np.tile(self.task.state(), (len(self.agents), 1))}

    def reset(self, seed: int | None) -> Observation:
        obs, _ = self.task.reset(seed=seed)
        self.stats.reset()
        return self._observe(obs)

    def step(self, actions: np.ndarray) -> tuple[Observation, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, rewards, terminations, truncations, infos = self.task.step({a: actions[i] for i, a in enumerate(self.agents)})
        observed = self._observe(obs)
        done = bool(any(terminations.values()) or any(truncations.values()))
        truncated = bool(any(truncations.values()))
        self.stats.add([infos[a]["position_error"] for a in self.agents], [rewards[a] for a in self.agents])
        slot_infos: list[dict[str, Any]] = []
        for i, agent in enumerate(self.agents):
            info = {key: infos[agent][key] for key in INFO_KEYS}
            if done:
                info["TimeLimit.truncated"] = truncated
                info["terminal_observation"] = _slot(observed, i)
            slot_infos.append(info)
        if done:
            slot_infos[0][TEAM_EPISODE_KEY] = self.stats.result(infos, self.agents, self.task.team.required)
            observed = self.reset(None)  # continues the copy's own RNG stream: reproducible from the first seed
        reward = np.array([rewards[a] for a in self.agents], dtype=np.float32)
        if self.team_reward:  # cooperative: a robot that stops to serve as a beacon shares the others' gain
            reward[:] = reward.mean()
        return observed, reward, np.full(len(self.agents), done), slot_infos


def _slot(observed: Observation, i: int) -> Observation:
    """Slot ``i``'s observation of a copy's stacked ones."""
    return {key: value[i] for key, value in observed.items()} if isinstance(observed, dict) else observed[i]


def _concat(parts: list[Observation]) -> Observation:
    """The copies' stacked observations as one batch (float32)."""
    if isinstance(parts[0], dict):
        return {key: np.concatenate([p[key] for p in parts]).astype(np.float32) for key in parts[0]}  # type: ignore[index]
    return np.concatenate(parts).astype(np.float32)  # type: ignore[arg-type]


def _worker(remote: Any, args: tuple[dict[str, Any], bool, bool]) -> None:
    import torch

    torch.set_num_threads(1)
    runner = TaskRunner(*args)
    while True:
        command, data = remote.recv()
        try:
            if command == "reset":
                remote.send(runner.reset(data))
            elif command == "step":
                remote.send(runner.step(data))
            elif command == "getattr":
                remote.send(getattr(runner.task, data))
            elif command == "render":
                remote.send(runner.task.render())
            elif command == "close":
                remote.close()
                return
            else:  # answer every command: a parent waiting on recv() must never hang
                remote.send(ValueError(f"unknown VecEnv worker command {command!r}"))
        except Exception as error:
            remote.send(error)


class MultiAgentVecEnv(VecEnv):
    """Parameter-sharing VecEnv: ``n_copies`` task copies x ``n_agents`` slots (see the module docstring)."""

    def __init__(
        self, task_kwargs: dict[str, Any], n_copies: int = 1, subprocess: bool = False, team_reward: bool = True,
        central_state: bool = False,
    ) -> None:
        self.n_copies = n_copies
        self.subprocess = subprocess
        self.central_state = central_state
        self.task_kwargs = dict(task_kwargs)
        args = (self.task_kwargs, team_reward, central_state)
        if subprocess:
            ctx: Any = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
            self._remotes, self._processes = [], []
            for _ in range(n_copies):
                parent, child = ctx.Pipe()
                process = ctx.Process(target=_worker, args=(child, args), daemon=True)
                process.start()
                child.close()
                self._remotes.append(parent)
                self._processes.append(process)
            self._runners: list[TaskRunner] = []
        else:
            self._runners = [TaskRunner(*args) for _ in range(n_copies)]
        probe = self._runners[0].task if self._runners else CoopNavTaskEnv(**self.task_kwargs)
        self.n_agents = len(probe.possible_agents)
        self.team = probe.team
        self.action_mode = probe.action_mode
        self.max_cycles = probe.max_cycles
        agent = probe.possible_agents[0]
        space: gymnasium.spaces.Space = probe.observation_space(agent)
        if central_state:
            space = gymnasium.spaces.Dict({"obs": space, "state": probe.state_space})
        super().__init__(n_copies * self.n_agents, space, probe.action_space(agent))
        self._copy_seeds: list[int | None] = [None] * n_copies
        self._actions: np.ndarray | None = None

    def _ask(self, k: int, command: str, data: Any) -> Any:
        """Send ``command`` to worker ``k`` and return its answer."""
        self._remotes[k].send((command, data))
        return self._answer(self._remotes[k])

    @staticmethod
    def _answer(remote: Any) -> Any:
        """A worker's answer; an error it sent back is raised here."""
        answer = remote.recv()
        if isinstance(answer, Exception):
            raise answer
        return answer

    def _copy_frames(self) -> list[np.ndarray]:
        """One ``rgb_array`` frame per task copy (the team's arena)."""
        if self.subprocess:
            for remote in self._remotes:
                remote.send(("render", None))
            frames = [self._answer(remote) for remote in self._remotes]
        else:
            frames = [runner.task.render() for runner in self._runners]
        if any(frame is None for frame in frames):
            raise ValueError(f"rendering needs task_kwargs render_mode='rgb_array', got {self.render_mode!r}")
        return frames

    def get_images(self) -> Sequence[np.ndarray | None]:
        """The frame of each slot: every agent of a copy shares its team's frame."""
        frames = self._copy_frames()
        return [frames[slot // self.n_agents] for slot in range(self.num_envs)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """The copies' frames tiled (one per copy, not per slot), as SB3's ``VecVideoRecorder`` records them."""
        if (mode or self.render_mode) != "rgb_array":
            return super().render(mode)
        return tile_images(self._copy_frames())  # type: ignore[arg-type]

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Copy k is reset with ``seed + k`` at the next :meth:`reset`; returns the seed per slot."""
        self._copy_seeds = [None if seed is None else seed + k for k in range(self.n_copies)]
        return [s for s in self._copy_seeds for _ in range(self.n_agents)]

    def reset(self) -> Observation:  # type: ignore[override]
        seeds, self._copy_seeds = self._copy_seeds, [None] * self.n_copies
        if self.subprocess:
            for remote, seed in zip(self._remotes, seeds, strict=True):
                remote.send(("reset", seed))
            parts = [self._answer(remote) for remote in self._remotes]
        else:
            parts = [runner.reset(seed) for runner, seed in zip(self._runners, seeds, strict=True)]
        self._reset_seeds()
        return _concat(parts)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.n_copies, self.n_agents, -1)

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None, "step_wait without step_async"
        if self.subprocess:
            for remote, action in zip(self._remotes, self._actions, strict=True):
                remote.send(("step", action))
            results = [self._answer(remote) for remote in self._remotes]
        else:
            results = [runner.step(action) for runner, action in zip(self._runners, self._actions, strict=True)]
        obs = _concat([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [info for r in results for info in r[3]]
        return obs, rewards, dones, infos

    def close(self) -> None:
        if self.subprocess:
            for remote in self._remotes:
                remote.send(("close", None))
            for process in self._processes:
                process.join(timeout=5)

    def _copy_of(self, indices: VecEnvIndices) -> list[int]:
        return [i // self.n_agents for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if self.subprocess:
            return [self._ask(k, "getattr", attr_name) for k in self._copy_of(indices)]
        return [getattr(self._runners[k].task, attr_name) for k in self._copy_of(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise NotImplementedError("MultiAgentVecEnv does not set attributes on its tasks")

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any) -> list[Any]:
        if self.subprocess:
            raise NotImplementedError("env_method is only available in-process")
        return [getattr(self._runners[k].task, method_name)(*method_args, **method_kwargs) for k in self._copy_of(indices)]

    def env_is_wrapped(self, wrapper_class: type[gymnasium.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
