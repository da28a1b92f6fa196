"""Single-robot references and the first strategy (paper sections 3 and 4.2.1)."""

from __future__ import annotations

import numpy as np

from baselines.policy import Actions, Observations, ScriptedPolicy
from coopnav_env import NavigationGains, Scenario


class SingleRobot(ScriptedPolicy):
    """Section 3: one robot follows the loop, localized by the fixed beacon only (fusion ``"beacon_only"``)."""

    name = "single_robot"

    def decide(self, observations: Observations) -> Actions:
        return {agent: self.follow(observations, agent) for agent in self.agents}


class DeadReckoning(SingleRobot):
    """No cooperation and no beacon: the filter only predicts (fusion ``"none"``)."""

    name = "dead_reckoning"


class RandomPolicy(SingleRobot):
    """Uniform random actions from a seeded generator: the floor any policy must beat.

    Args:
        scenario: as for every policy.
        rng: the generator (``np.random.default_rng(seed)``); never the global RNG.
        gains: unused, for a uniform signature.
    """

    name = "random"

    def __init__(self, scenario: Scenario, rng: np.random.Generator | None = None, gains: NavigationGains | None = None) -> None:
        super().__init__(scenario, gains)
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def decide(self, observations: Observations) -> Actions:
        for agent in self.agents:
            self.followers[agent].update_progress(self.pose(observations, agent))
        return {agent: self.rng.uniform(-1.0, 1.0, 2).astype(np.float32) for agent in self.agents}


class OppositeDirections(ScriptedPolicy):
    """First strategy (4.2.1): two robots on the same loop in opposite directions.

    Both use eq. 24 (beacon terms when available, else the teammate terms). The
    second robot starts 1.5 m behind the first, facing the other way (team
    ``opposite_directions`` of :mod:`coopnav_env.tasks.teams`).
    """

    name = "opposite_directions"

    def decide(self, observations: Observations) -> Actions:
        return {agent: self.follow(observations, agent) for agent in self.agents}
