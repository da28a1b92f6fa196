"""Scripted baselines: the paper's navigation strategies as policies over ``coopnav_env``.

``make_policy(name, scenario, **options)`` builds one; see :mod:`baselines.policy`
for the interface and :mod:`baselines.runner` to run an episode.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from baselines.master_slaves import MasterSlaves
from baselines.policy import ScriptedPolicy
from baselines.propagator import CertaintyPropagator
from baselines.strategies import DeadReckoning, OppositeDirections, RandomPolicy, SingleRobot
from coopnav_env import Scenario

POLICIES: dict[str, type[ScriptedPolicy]] = {
    "single_robot": SingleRobot,
    "dead_reckoning": DeadReckoning,
    "random": RandomPolicy,
    "opposite_directions": OppositeDirections,
    "master_slaves": MasterSlaves,
    "propagator": CertaintyPropagator,
}

__all__ = ["POLICIES", "CertaintyPropagator", "DeadReckoning", "MasterSlaves", "OppositeDirections", "RandomPolicy",
           "ScriptedPolicy", "SingleRobot", "make_policy"]


def make_policy(name: str, scenario: Scenario, seed: int = 0, **options: Any) -> ScriptedPolicy:
    """The baseline ``name`` for ``scenario`` (``options`` go to its constructor; ``seed`` feeds ``random``)."""
    if name not in POLICIES:
        raise KeyError(f"unknown policy {name!r}; available: {sorted(POLICIES)}")
    if name == "random":
        return RandomPolicy(scenario, rng=np.random.default_rng(seed), **options)
    return POLICIES[name](scenario, **options)
