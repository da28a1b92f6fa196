"""Single-agent Gymnasium form of a task: one learner, scripted teammates.

The learner is robot ``learner``; its observation and reward are its own in the
task env (raw observation + agent id + route features; the competition reward).
Teammates act through a :class:`~coopnav_env.tasks.episode.Controller` (default:
:class:`RouteFollower`, which follows its route at full speed in the guided mode);
each robot's action is turned into a direct one in its own mode, so learner and
teammates may speak different action modes.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from coopnav_env.tasks.episode import Controller
from coopnav_env.tasks.relay import inside_signs
from coopnav_env.tasks.task_env import CoopNavTaskEnv, action_space_for


class ConstantController:
    """The same action for every robot, e.g. guided ``[1, 0]`` (follow the route at full speed)."""

    def __init__(self, name: str, action: tuple[float, float], action_mode: str) -> None:
        self.name, self.action_mode = name, action_mode
        self._action = np.asarray(action, dtype=np.float64)

    def reset(self, env: Any, seed: int, observations: dict[str, np.ndarray]) -> None:
        pass

    def act(self, env: Any, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: self._action.copy() for a in env.agents}


class InsideFollower:
    """Every robot at full speed along its route, ``offset_m`` [m] towards the inside of its loop (guided mode).

    A reference for learned teams whose task allows offsets beyond 1 m (``max_offset_m``, which
    :attr:`task_kwargs` asks the arena for): how much of their accuracy the shorter, beacon-side line gives by
    itself. The inside is the left of the direction of travel on an anti-clockwise route, the right on a
    clockwise one (each robot's own route).
    """

    action_mode = "guided"

    def __init__(self, offset_m: float) -> None:
        self.name = f"inside_follower:{offset_m:g}"
        self.task_kwargs = {"max_offset_m": float(offset_m)}
        self._sides: dict[str, float] = {}

    def reset(self, env: Any, seed: int, observations: dict[str, np.ndarray]) -> None:
        self._sides = dict(zip(env.possible_agents, inside_signs(env.team.paths).tolist(), strict=True))

    def act(self, env: Any, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: np.array([1.0, self._sides[a]]) for a in env.agents}


def route_follower() -> ConstantController:
    """Guided ``[1, 0]``: full speed along the route, no offset."""
    return ConstantController("route_follower", (1.0, 0.0), "guided")


def still() -> ConstantController:
    """Direct ``[0, 0]``: never moves."""
    return ConstantController("still", (0.0, 0.0), "direct")


class SingleAgentTaskEnv(gymnasium.Env):  # type: ignore[misc]
    """One learning robot in a scripted team (see the module docstring).

    Args:
        learner: index of the learning robot.
        action_mode: the learner's action mode (``guided_hold``: a 3-component action).
        teammates: controller of the other robots (default: :func:`route_follower`).
        **task_kwargs: arguments of :class:`CoopNavTaskEnv` (``scenario``, ``team``, ``n_robots``, sections).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}  # noqa: RUF012 (gymnasium's instance attr)

    def __init__(self, learner: int = 0, action_mode: str = "guided", teammates: Controller | None = None,
                 **task_kwargs: Any) -> None:
        self.task = CoopNavTaskEnv(action_mode="direct", **task_kwargs)
        n = len(self.task.possible_agents)
        if not 0 <= learner < n:
            raise ValueError(f"learner must be in [0, {n}), got {learner}")
        self.render_mode = self.task.render_mode
        self.metadata = {**self.metadata, "render_fps": self.task.metadata["render_fps"]}
        self.learner_mode = action_mode
        self.learner = self.task.possible_agents[learner]
        self._index = learner
        self.teammates = teammates or route_follower()
        self.observation_space = self.task.observation_space(self.learner)
        self.action_space = action_space_for(action_mode)
        self._obs: dict[str, np.ndarray] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._obs, infos = self.task.reset(seed=seed, options=options)
        self.teammates.reset(self.task, self.task.episode_seed, self._obs)
        return self._obs[self.learner], infos[self.learner]

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        team = self.teammates.act(self.task, self._obs) if len(self.task.possible_agents) > 1 else {}
        actions = {}
        for i, agent in enumerate(self.task.possible_agents):
            if agent == self.learner:
                actions[agent] = self.task.to_direct(i, action, self.learner_mode)
            else:
                actions[agent] = self.task.to_direct(i, team[agent], self.teammates.action_mode)
        self._obs, rewards, terminations, truncations, infos = self.task.step(actions)
        a = self.learner
        return self._obs[a], rewards[a], terminations[a], truncations[a], infos[a]

    def render(self) -> np.ndarray | None:
        return self.task.render()

    def close(self) -> None:
        self.task.close()
