"""Teams: who drives which path from where, which loops must close, fusion roles, time budget.

A :class:`Team` is the one description of a team on a scenario, shared by the
scripted baselines, the task environments, training and the arena.
``make_team(name, scenario, n_robots)`` builds the bundled ones:

- learned layouts: ``single`` (one robot on the loop) and ``convoy`` (n robots on
  the loop, ``CONVOY_GAP_M`` apart, robot 0 leading), every loop required, the
  filter's default fusion rule, ``LEARNED_BUDGET_FACTOR`` x the full-speed loop time;
- the scripted strategies' teams (paper section 4): ``single_robot`` (beacon only),
  ``dead_reckoning`` (no fusion), ``random``, ``opposite_directions``,
  ``master_slaves_2`` / ``master_slaves_3`` (filters update only while moving) and
  ``propagator`` (far_loop: a propagator near the beacon fusing beacon terms only,
  two scouts fusing it; only the scouts must close their loops).

Time budgets use the robot's real ``max_speed_mps`` from the scenario's robot section.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from coopnav_env.config import EnvConfig, RobotConfig
from coopnav_env.nav.navigation import NavigationGains
from coopnav_env.nav.paths import Path
from coopnav_env.tasks.scenarios import Scenario

Pose = tuple[float, float, float]
Role = tuple[str, int | None]
CONVOY_GAP_M = 2.5  # arc length between consecutive convoy robots at the start [m]
LEARNED_BUDGET_FACTOR = 4.0  # learned teams: this many full-speed loop times, room for stop-and-go strategies
# tiny_loop trains in seconds: 30 s, so a robot at half speed cannot close its loop in time.
BUDGET_FACTOR_BY_SCENARIO = {"tiny_loop": 1.6}
RANDOM_BUDGET_S = 120.0  # random motion never closes a loop: a fixed, short budget [s]
MASTER_SLAVES_GAP_M = 1.6  # arc length between master and slaves at the start [m]
OPPOSITE_GAP_M = 1.5  # the second robot of opposite_directions starts this far behind the first [m]
PROPAGATOR_ROLES = ("propagator", "loop", "scout_west")


@dataclass(frozen=True)
class Team:
    """A team on a scenario.

    Args:
        name: the team's name (a strategy's label for the scripted teams).
        scenario: world, beacon, obstacles and named paths.
        paths: each robot's closed reference path, in its direction of travel.
        start_poses: each robot's start pose (x [m], y [m], heading [rad]).
        required: whether each robot must close its loop (the task ends when all required did).
        fusion_roles: per robot ``(rule, propagator)`` for the filter; None: ``filter.fusion`` for all.
        filter: filter config entries the team needs (e.g. ``update_only_when_moving``).
        time_budget_s: simulated time after which the episode is truncated [s].
        measure_loop: which loop the paper's metrics cover (far_loop's scouts: the second).
    """

    name: str
    scenario: Scenario
    paths: tuple[Path, ...]
    start_poses: tuple[Pose, ...]
    required: tuple[bool, ...]
    time_budget_s: float
    fusion_roles: tuple[Role, ...] | None = None
    filter: Mapping[str, Any] = field(default_factory=dict)
    measure_loop: int = 1

    def __post_init__(self) -> None:
        n = len(self.paths)
        if not (len(self.start_poses) == len(self.required) == n) or n == 0:
            raise ValueError(
                f"team {self.name!r}: {n} paths, {len(self.start_poses)} start poses, {len(self.required)} required flags"
            )
        if self.fusion_roles is not None and len(self.fusion_roles) != n:
            raise ValueError(f"team {self.name!r}: {len(self.fusion_roles)} fusion roles for {n} robots")
        if not (math.isfinite(self.time_budget_s) and self.time_budget_s > 0):
            raise ValueError(f"team {self.name!r}: time_budget_s must be > 0 [s], got {self.time_budget_s!r}")

    @property
    def n_robots(self) -> int:
        return len(self.paths)

    def env_kwargs(self, seed: int, **overrides: Any) -> dict[str, Any]:
        """``coopnav_env.parallel_env`` kwargs: the scenario (obstacles drawn from ``seed``) with this team.

        ``overrides`` are env config entries; sections given as dicts merge over the team's.
        ``max_cycles`` defaults to the time budget.
        """
        overrides = dict(overrides)
        filter_section = {**self.filter, **overrides.pop("filter", {})}
        kwargs = self.scenario.env_kwargs(seed, self.start_poses, filter=filter_section, **overrides)
        dt_s = kwargs.get("dt_s", EnvConfig.dt_s)
        kwargs.setdefault("max_cycles", math.ceil(self.time_budget_s / dt_s))
        if self.fusion_roles is not None:
            kwargs.setdefault("fusion_roles", self.fusion_roles)
        return kwargs


def max_speed_mps(scenario: Scenario) -> float:
    """The robots' top speed [m/s] in ``scenario`` (its robot section over the config default)."""
    return float(scenario.robot.get("max_speed_mps", RobotConfig.max_speed_mps))


def learned_budget_s(scenario: Scenario, paths: tuple[Path, ...]) -> float:
    """Learned teams: a factor times the longest loop at full speed [s]."""
    factor = BUDGET_FACTOR_BY_SCENARIO.get(scenario.name, LEARNED_BUDGET_FACTOR)
    return factor * max(p.length for p in paths) / max_speed_mps(scenario)


def scripted_budget_s(scenario: Scenario, paths: tuple[Path, ...], measure_loop: int, cruise_frac: float) -> float:
    """Scripted teams: three times the measured loops (plus half a loop) at cruise speed [s]."""
    return 3.0 * (measure_loop + 0.5) * max(p.length for p in paths) / (cruise_frac * max_speed_mps(scenario))


def _measure_loop(scenario: Scenario) -> int:
    # far_loop's scouts start out of beacon range: the paper's metrics cover their second loop.
    return 2 if scenario.name == "far_loop" else 1


def _fixed_size(name: str, n_robots: int | None, size: int) -> None:
    if n_robots is not None and n_robots != size:
        raise ValueError(f"team {name!r} has {size} robot(s), got n_robots={n_robots}")


def single(scenario: Scenario, n_robots: int | None = None, cruise_frac: float | None = None) -> Team:
    """One robot on the loop (learned layout)."""
    _fixed_size("single", n_robots, 1)
    paths = (scenario.path("loop"),)
    return Team("single", scenario, paths, (scenario.start_pose("loop"),), (True,), learned_budget_s(scenario, paths))


def convoy(scenario: Scenario, n_robots: int | None = None, cruise_frac: float | None = None) -> Team:
    """``n_robots`` (default 3) on the loop, ``CONVOY_GAP_M`` apart, robot 0 leading (learned layout)."""
    n = 3 if n_robots is None else n_robots
    loop = scenario.path("loop")
    paths = (loop,) * n
    starts = tuple(scenario.start_pose("loop", -CONVOY_GAP_M * i) for i in range(n))
    return Team("convoy", scenario, paths, starts, (True,) * n, learned_budget_s(scenario, paths))


def _one_robot(name: str, rule: str) -> Callable[..., Team]:
    def build(scenario: Scenario, n_robots: int | None = None, cruise_frac: float | None = None) -> Team:
        _fixed_size(name, n_robots, 1)
        paths = (scenario.path("loop"),)
        measure = _measure_loop(scenario)
        cruise = NavigationGains.speed_frac if cruise_frac is None else cruise_frac
        budget = RANDOM_BUDGET_S if name == "random" else scripted_budget_s(scenario, paths, measure, cruise)
        starts = (scenario.start_pose("loop"),)
        return Team(name, scenario, paths, starts, (True,), budget, ((rule, None),), measure_loop=measure)

    build.__doc__ = f"Strategy {name!r}: one robot on the loop, fusion rule {rule!r}."
    return build


def opposite_directions(scenario: Scenario, n_robots: int | None = None, cruise_frac: float | None = None) -> Team:
    """First strategy (4.2.1): two robots on the loop in opposite directions, both eq. 24."""
    _fixed_size("opposite_directions", n_robots, 2)
    loop = scenario.path("loop")
    paths = (loop, loop.reversed())
    starts = (scenario.start_pose("loop"), scenario.start_pose("loop", -OPPOSITE_GAP_M, reverse=True))
    measure = _measure_loop(scenario)
    cruise = NavigationGains.speed_frac if cruise_frac is None else cruise_frac
    budget = scripted_budget_s(scenario, paths, measure, cruise)
    return Team("opposite_directions", scenario, paths, starts, (True, True), budget, measure_loop=measure)


def master_slaves(scenario: Scenario, n_robots: int | None = None, cruise_frac: float | None = None) -> Team:
    """Second strategy (4.2.2): a master (robot 0, required) and 1-2 slaves; filters update only while moving."""
    n = 3 if n_robots is None else n_robots
    if n not in (2, 3):
        raise ValueError(f"master_slaves needs 2 or 3 robots, got {n}")
    loop = scenario.path("loop")
    paths = (loop,) * n
    starts = tuple(scenario.start_pose("loop", -MASTER_SLAVES_GAP_M * i) for i in range(n))
    measure = _measure_loop(scenario)
    cruise = NavigationGains.speed_frac if cruise_frac is None else cruise_frac
    # One robot moves at a time: the budget grows with the team.
    budget = (2.5 + 2.5 * (n - 1)) * scripted_budget_s(scenario, paths, measure, cruise) / 3.0 * 1.6
    required = (True,) + (False,) * (n - 1)
    return Team(f"master_slaves_{n}", scenario, paths, starts, required, budget,
                filter={"update_only_when_moving": True}, measure_loop=measure)


def propagator(scenario: Scenario, n_robots: int | None = None, cruise_frac: float | None = None) -> Team:
    """Third strategy (4.2.3): a propagator (beacon terms only) and two scouts (eq. 26 with it)."""
    _fixed_size("propagator", n_robots, 3)
    paths = tuple(scenario.path(role) for role in PROPAGATOR_ROLES)  # KeyError names a missing path
    starts = tuple(scenario.start_pose(role) for role in PROPAGATOR_ROLES)
    measure = _measure_loop(scenario)
    cruise = NavigationGains.speed_frac if cruise_frac is None else cruise_frac
    budget = scripted_budget_s(scenario, paths, measure, cruise)
    roles: tuple[Role, ...] = (("propagator", None), ("scout", 0), ("scout", 0))
    return Team("propagator", scenario, paths, starts, (False, True, True), budget, roles, measure_loop=measure)


TEAMS: dict[str, Callable[..., Team]] = {
    "single": single,
    "convoy": convoy,
    "single_robot": _one_robot("single_robot", "beacon_only"),
    "dead_reckoning": _one_robot("dead_reckoning", "none"),
    "random": _one_robot("random", "beacon_only"),
    "opposite_directions": opposite_directions,
    "master_slaves": master_slaves,
    "master_slaves_2": lambda scenario, n_robots=None, cruise_frac=None: master_slaves(scenario, n_robots or 2, cruise_frac),
    "master_slaves_3": lambda scenario, n_robots=None, cruise_frac=None: master_slaves(scenario, n_robots or 3, cruise_frac),
    "propagator": propagator,
}
"""Team name -> ``builder(scenario, n_robots=None, cruise_frac=None)``."""


def make_team(name: str, scenario: Scenario, n_robots: int | None = None, cruise_frac: float | None = None) -> Team:
    """The bundled team ``name`` on ``scenario`` (see the module docstring).

    Args:
        n_robots: team size where the team allows a choice (``convoy``, ``master_slaves``).
        cruise_frac: scripted teams' cruise speed as a fraction of the top speed (time budget).

    Raises:
        KeyError: for an unknown team, or a scenario without a path the team needs.
        ValueError: for a team size the team does not allow.
    """
    if name not in TEAMS:
        raise KeyError(f"unknown team {name!r}; teams: {sorted(TEAMS)}")
    return TEAMS[name](scenario, n_robots, cruise_frac)
