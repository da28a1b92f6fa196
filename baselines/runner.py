"""Run one episode of a scripted policy: the shared runner (:func:`coopnav_env.run_episode`) on its team.

The policy gets observations only; ground truth from ``info`` goes into the
:class:`~coopnav_env.Trace` for metrics and figures, never back to the policy.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import coopnav_env
from baselines.policy import ScriptedPolicy
from coopnav_env import Trace

__all__ = ["PolicyController", "Trace", "run_episode"]


class PolicyController:
    """A scripted policy as a :class:`coopnav_env.Controller` (direct actions), for any env or task env."""

    action_mode = "direct"

    def __init__(self, policy: ScriptedPolicy) -> None:
        self.policy = policy
        self.name = policy.name

    def reset(self, env: Any, seed: int, observations: dict[str, np.ndarray]) -> None:
        self.policy.bind(env)
        self.policy.reset(observations)

    def act(self, env: Any, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return self.policy.act(observations)

    @property
    def done(self) -> bool:
        return self.policy.done


def run_episode(
    policy: ScriptedPolicy,
    seed: int,
    extra_s: float = 10.0,
    snapshot_every: int = 0,
    max_steps: int | None = None,
    **env_overrides: Any,
) -> Trace:
    """Run ``policy`` on its team's plain env with ``seed`` until it reports done (+ ``extra_s``) or time runs out.

    Args:
        snapshot_every: keep 60 particles per robot every this many steps (0: none).
        max_steps: cap on steps (default: the env's ``max_cycles``).
        env_overrides: env config entries over the team's (sections merge).
    """
    env = coopnav_env.parallel_env(**policy.env_kwargs(seed, **env_overrides))
    try:
        return coopnav_env.run_episode(env, PolicyController(policy), seed, extra_s, snapshot_every, max_steps)
    finally:
        env.close()
