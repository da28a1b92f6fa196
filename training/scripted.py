"""Adapter from the scripted baselines (:mod:`baselines`) to the arena's task scenarios.

Every strategy gets its own team (start poses, paths, fusion rules, filter
options and time budget, all from the baseline); the task then scores it with
the competition reward. A strategy that does not apply to a world (the
propagator needs far_loop's three paths) raises ``KeyError`` and is skipped.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

from baselines import make_policy
from baselines.policy import ScriptedPolicy
from coopnav_env.tasks import scenarios as paper
from training.scenarios import Scenario


@dataclass(frozen=True)
class PolicyLayout:
    """Env kwargs of a baseline's team for an episode seed."""

    policy: ScriptedPolicy

    def __call__(self, seed: int) -> dict[str, Any]:
        return self.policy.env_kwargs(seed)


def scenario_from_policy(scenario_name: str, policy: ScriptedPolicy) -> Scenario:
    """The task scenario of ``policy``'s team; its tracked robots must close their loops."""
    paths = tuple(policy.reference_paths())
    tracked = set(policy.tracked)
    required = tuple(i in tracked for i in range(len(paths)))
    return Scenario(scenario_name, paths, required, PolicyLayout(policy), team=policy.name)


def _build(strategy: str, scenario_name: str, **options: Any) -> ScriptedPolicy:
    if scenario_name not in paper.SCENARIOS:
        raise KeyError(f"scripted strategies run on the paper's scenarios, not {scenario_name!r}")
    return make_policy(strategy, paper.get_scenario(scenario_name), **options)


FACTORIES: dict[str, Any] = {
    "single_robot": functools.partial(_build, "single_robot"),
    "dead_reckoning": functools.partial(_build, "dead_reckoning"),
    "random": functools.partial(_build, "random"),
    "opposite_directions": functools.partial(_build, "opposite_directions"),
    "master_slaves_2": functools.partial(_build, "master_slaves", n_robots=2),
    "master_slaves_3": functools.partial(_build, "master_slaves", n_robots=3),
    "propagator": functools.partial(_build, "propagator"),
}
