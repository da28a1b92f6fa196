"""Gymnasium single-agent view of the task: one learner, teammates driven by a controller.

The learner is robot ``learner``; its observation is the task features
(raw observation + role + route features), its reward the competition reward
of that robot. Teammates act through any :class:`training.policies.Controller`
(default: follow their routes at full speed in the guided mode); guided
actions are turned into direct ones robot by robot, so learner and teammates
may speak different action modes.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from training.policies import ConstantController, Controller
from training.scenarios import Scenario
from training.task import CoopNavTask, RewardConfig


class SingleAgentEnv(gymnasium.Env):  # type: ignore[misc]
    """One learning robot in a scripted team (see the module docstring)."""

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium declares it as an instance attribute)

    def __init__(
        self,
        scenario: Scenario,
        action_mode: str = "guided",
        learner: int = 0,
        teammates: Controller | None = None,
        reward: RewardConfig | None = None,
    ) -> None:
        self.task = CoopNavTask(scenario, "direct", reward)
        if not 0 <= learner < self.task.n_agents:
            raise ValueError(f"learner must be in [0, {self.task.n_agents}), got {learner}")
        self.learner_mode = action_mode
        self.learner = self.task.possible_agents[learner]
        self._index = learner
        self.teammates = teammates or ConstantController("route_follower", (1.0, 0.0), "guided")
        self.observation_space = self.task.feature_space
        self.action_space = self.task.action_space
        self._obs: dict[str, np.ndarray] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._obs, infos = self.task.reset(seed=seed)
        self.teammates.reset(self.task, self.task.episode_seed, self._obs)
        return self.task.features(self._obs)[self.learner], infos[self.learner]

    def _direct(self, index: int, action: Any, mode: str) -> np.ndarray:
        if mode == "direct":
            return np.asarray(action, dtype=np.float64)
        return self.task.guided_to_direct(index, action, mode)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        team = self.teammates.act(self.task, self._obs) if self.task.n_agents > 1 else {}
        actions = {}
        for i, agent in enumerate(self.task.possible_agents):
            if agent == self.learner:
                actions[agent] = self._direct(i, action, self.learner_mode)
            else:
                actions[agent] = self._direct(i, team[agent], self.teammates.action_mode)
        self._obs, rewards, terminations, truncations, infos = self.task.step(actions)
        obs = self.task.features(self._obs)[self.learner]
        return obs, rewards[self.learner], terminations[self.learner], truncations[self.learner], infos[self.learner]
