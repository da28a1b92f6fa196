"""Teams on scenarios: per-episode env config plus each robot's reference path.

The paper's worlds (big_loop, short_loop, daisy, far_loop) come from
:mod:`coopnav_env.tasks.scenarios`; their random obstacles depend on the episode
seed, so a :class:`Scenario` here maps an episode seed to env kwargs.
``tiny_loop`` is built in so CI can train in seconds.

Teams (``team=``): ``single`` (one robot on the loop), ``convoy`` (n robots on
the loop, ``CONVOY_GAP_M`` apart, robot 0 leading; the learned team's default,
which lets a policy leapfrog by stopping some robots as beacons) and
``propagator`` (far_loop: robot 0 on the propagator ellipse near the beacon,
scouts on the loops).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from coopnav_env.nav.paths import Path, circle
from coopnav_env.tasks import scenarios as paper

CONVOY_GAP_M = 2.5  # arc length between consecutive convoy robots at the start [m]
TIME_LIMIT_FACTOR = 4.0  # max_cycles = factor * route length / max speed / dt: room for stop-and-go strategies


@dataclass(frozen=True)
class Scenario:
    """A named team: each robot's path, whether closing it is required, and a seed -> env kwargs layout."""

    name: str
    paths: tuple[Path, ...]
    required: tuple[bool, ...]
    layout: Any  # callable(seed) -> parallel_env kwargs; a module-level class so it pickles to subprocesses
    team: str = "single"
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_robots(self) -> int:
        return len(self.paths)

    def env_kwargs(self, seed: int) -> dict[str, Any]:
        return dict(self.layout(seed))


@dataclass(frozen=True)
class PaperLayout:
    """Env kwargs of a paper scenario for an episode seed (obstacles drawn from it)."""

    world: paper.Scenario
    start_poses: tuple[tuple[float, float, float], ...]
    max_cycles: int

    def __call__(self, seed: int) -> dict[str, Any]:
        return self.world.env_kwargs(seed, self.start_poses, max_cycles=self.max_cycles)


@dataclass(frozen=True)
class FixedLayout:
    """The same env kwargs for every seed."""

    kwargs: dict[str, Any]

    def __call__(self, seed: int) -> dict[str, Any]:
        return self.kwargs


def _pose_on(path: Path, s_m: float) -> tuple[float, float, float]:
    s = path.advance(0.0, s_m)
    x, y = path.point(s)
    return float(x), float(y), float(path.heading(s))


def tiny_loop(n_robots: int = 1) -> Scenario:
    """A 3 m circle around the beacon in an empty 12 x 12 m arena, 30 s: trains in seconds."""
    path = circle((6.0, 6.0), 3.0, start_angle_rad=math.pi)
    paths = tuple(path for _ in range(n_robots))
    starts = tuple(_pose_on(path, path.length * i / n_robots) for i in range(n_robots))
    kwargs = {
        "n_robots": n_robots,
        "max_cycles": 300,
        "start_poses": starts,
        "world": {"width_m": 12.0, "height_m": 12.0, "n_random_obstacles": 0},
        "beacon": {"position_m": (6.0, 6.0), "range_m": 2.5},
        "sensors": {"n_rays": 16},
        "filter": {"n_particles": 64},
    }
    return Scenario("tiny_loop", paths, (True,) * n_robots, FixedLayout(kwargs), "convoy" if n_robots > 1 else "single")


def _max_cycles(paths: Sequence[Path], dt_s: float = 0.1, max_speed_mps: float = 1.0) -> int:
    return math.ceil(TIME_LIMIT_FACTOR * max(p.length for p in paths) / max_speed_mps / dt_s)


def paper_team(name: str, team: str = "convoy", n_robots: int = 2, clockwise: bool = False) -> Scenario:
    """A team on one of the paper's worlds (see the module docstring for ``team``)."""
    world = paper.get_scenario(name, clockwise=clockwise)
    if team == "single":
        n_robots = 1
    if team in ("single", "convoy"):
        loop = world.path("loop")
        paths = tuple(loop for _ in range(n_robots))
        starts = tuple(_pose_on(loop, -CONVOY_GAP_M * i) for i in range(n_robots))
        required = (True,) * n_robots
    elif team == "propagator":
        roles = ["propagator", "loop", "scout_west"][: max(n_robots, 2)]
        paths = tuple(world.path(r) for r in roles)
        starts = tuple(_pose_on(p, 0.0) for p in paths)
        required = (False,) + (True,) * (len(paths) - 1)
    else:
        raise KeyError(f"unknown team {team!r}; teams: single, convoy, propagator")
    layout = PaperLayout(world, starts, _max_cycles([p for p, r in zip(paths, required, strict=True) if r]))
    return Scenario(name, paths, required, layout, team)


def get_scenario(name: str, n_robots: int | None = None, team: str | None = None) -> Scenario:
    """The scenario ``name`` with a team: ``tiny_loop`` or a paper world from :mod:`coopnav_env.tasks.scenarios`."""
    if name == "tiny_loop":
        return tiny_loop(n_robots or 1)
    if name not in paper.SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; available: {['tiny_loop', *sorted(paper.SCENARIOS)]}")
    team = team or ("convoy" if (n_robots or 1) > 1 else "single")
    return paper_team(name, team, n_robots or 2)
