"""Single-robot references and the first strategy (paper sections 3 and 4.2.1)."""

from __future__ import annotations

import numpy as np

from baselines.policy import Actions, Observations, ScriptedPolicy
from coopnav_env.nav.navigation import NavigationGains
from coopnav_env.nav.paths import Path
from coopnav_env.tasks.scenarios import Scenario


class SingleRobot(ScriptedPolicy):
    """Section 3: one robot follows the loop, localized by the fixed beacon only."""

    name = "single_robot"
    rule = "beacon_only"

    def start_poses(self) -> list[tuple[float, float, float]]:
        return [self.scenario.start_pose("loop")]

    def reference_paths(self) -> list[Path]:
        return [self.scenario.path("loop")]

    def fusion_rules(self) -> list[tuple[str, int | None]]:
        return [(self.rule, None)]

    def decide(self, observations: Observations) -> Actions:
        return {agent: self.follow(observations, agent) for agent in self.agents}


class DeadReckoning(SingleRobot):
    """No cooperation and no beacon: the filter only predicts (fusion ``"none"``)."""

    name = "dead_reckoning"
    rule = "none"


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

    def time_budget_s(self) -> float:
        return 120.0  # random motion never closes a loop: a fixed, short budget


class OppositeDirections(ScriptedPolicy):
    """First strategy (4.2.1): two robots on the same loop in opposite directions.

    Both use eq. 24 (beacon terms when available, else the teammate terms). The
    second robot starts 1.5 m behind the first, facing the other way.
    """

    name = "opposite_directions"

    def start_poses(self) -> list[tuple[float, float, float]]:
        return [self.scenario.start_pose("loop"), self.scenario.start_pose("loop", -1.5, reverse=True)]

    def reference_paths(self) -> list[Path]:
        loop = self.scenario.path("loop")
        return [loop, loop.reversed()]

    @property
    def tracked(self) -> list[int]:
        return [0, 1]

    def decide(self, observations: Observations) -> Actions:
        return {agent: self.follow(observations, agent) for agent in self.agents}
