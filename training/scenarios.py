"""Scenarios for training and the arena: env config plus one route per robot.

The paper's scenarios (big_loop, short_loop, daisy, far_loop) come from
``coopnav_env.scenarios`` (issue 3) once it exists; ``tiny_loop`` is built in
here so CI can train in seconds without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from training.routes import Route, circle_route


@dataclass(frozen=True)
class Scenario:
    """A named task: env keyword config and each robot's route (None: no route, e.g. a propagator)."""

    name: str
    env_config: dict[str, Any]
    routes: tuple[Route | None, ...]
    strategies: tuple[str, ...] = ()  # scripted strategies meaningful here
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_robots(self) -> int:
        return len(self.routes)


def tiny_loop(n_robots: int = 1) -> Scenario:
    """A 3 m circle around the beacon in an empty 12 x 12 m arena, 30 s: trains in seconds."""
    center = (6.0, 6.0)
    routes = []
    starts = []
    for i in range(n_robots):
        route = circle_route(center, 3.0, clockwise=bool(i % 2))
        routes.append(route)
        point, tangent = route.point_at(0.0)
        starts.append((float(point[0]), float(point[1]), float(math.atan2(tangent[1], tangent[0]))))
    if n_robots > 1:
        # Second robot starts half a lap further, so the two do not collide at the start.
        for i in range(1, n_robots):
            point, tangent = routes[i].point_at(routes[i].length_m * i / n_robots)
            starts[i] = (float(point[0]), float(point[1]), float(math.atan2(tangent[1], tangent[0])))
    config = {
        "n_robots": n_robots,
        "max_cycles": 300,
        "start_poses": tuple(starts),
        "world": {"width_m": 12.0, "height_m": 12.0, "n_random_obstacles": 0},
        "beacon": {"position_m": center, "range_m": 2.5},
        "sensors": {"n_rays": 16},
        "filter": {"n_particles": 64},
    }
    return Scenario("tiny_loop", config, tuple(routes), ("single_robot", "random"))


BUILTIN = {"tiny_loop": tiny_loop}


def get_scenario(name: str, n_robots: int | None = None, strategy: str | None = None) -> Scenario:
    """The scenario ``name``; paper scenarios are looked up in ``coopnav_env.scenarios``."""
    if name in BUILTIN:
        return BUILTIN[name](n_robots or 1)
    try:
        from training import _paper_scenarios
    except ImportError as error:  # issue 3 not merged yet
        raise KeyError(f"unknown scenario {name!r}; built in: {sorted(BUILTIN)} ({error})") from error
    return _paper_scenarios.load(name, n_robots=n_robots, strategy=strategy)


def route_from_points(points: Any) -> Route:
    return Route(np.asarray(points, dtype=np.float64))
