"""Named scenarios of the paper's experiments (section 5): world, beacon, obstacles, paths.

A :class:`Scenario` holds the arena, the fixed beacon, obstacles placed on or
near the reference paths, and the paths themselves (anti-clockwise as defined,
reversed when ``clockwise=True``). Random obstacles are drawn from the seed and
kept out of a corridor around every path, the beacon and the start poses, so
every layout stays feasible. :meth:`Scenario.env_kwargs` gives the keyword
arguments of ``coopnav_env.parallel_env``.

Bundled (``get_scenario(name, clockwise=...)``):

- ``big_loop``: a ~100 m loop that leaves the beacon range and returns to it.
- ``short_loop``: a ~40 m loop, mostly out of beacon range.
- ``daisy``: three petals (~105 m in all) that come back near the beacon three times.
- ``far_loop``: ~50 m loops that never enter beacon range (east ``loop``,
  west ``scout_west``), and a ``propagator`` ellipse around the beacon whose
  ends come within laser range of the loops' tips (Figs. 16-17);
  ``get_scenario("far_loop", stretch=1.5)`` scales the east loop to ~80 m.

A user-defined scenario in a few lines::

    from coopnav_env.nav.paths import catmull_rom_closed
    from coopnav_env.tasks.scenarios import Scenario
    loop = catmull_rom_closed([(8, 10), (15, 5), (25, 8), (24, 15), (14, 16)])
    mine = Scenario("mine", width_m=30, height_m=20, beacon_xy=(6, 10), paths={"loop": loop})
    kwargs = mine.env_kwargs(seed=0, start_poses=[mine.start_pose("loop")])
    env = coopnav_env.parallel_env(**kwargs)
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coopnav_env.config import CircleObstacle, Obstacle, WorldConfig
from coopnav_env.nav.paths import Path, catmull_rom_closed, circle, ellipse
from coopnav_env.sim.arena import random_obstacles

# Odometry bias per episode makes dead reckoning drift the way a real car's does
# (a slightly wrong wheel radius and steering trim); the filter does not know it.
DEFAULT_ROBOT: dict[str, Any] = {"speed_bias_std_frac": 0.02, "steering_bias_std_rad": 0.001, "steering_noise_std_rad": 0.02}
DEFAULT_FILTER: dict[str, Any] = {"n_particles": 256}
# An 8 m laser (the default is 6 m) lets scouts with metres of drift still find the propagator.
DEFAULT_SENSORS: dict[str, Any] = {"range_max_m": 8.0}


@dataclass(frozen=True)
class Scenario:
    """A world with a beacon, obstacles and reference paths.

    Args:
        name: identifier (also seeds the random obstacle layout with the run seed).
        width_m, height_m: arena [m].
        beacon_xy: fixed beacon position [m].
        paths: role -> closed path, anti-clockwise as given (``"loop"`` is the main one).
        beacon_range_m: detection range of the beacon [m].
        obstacles: fixed obstacles (on or near the paths).
        n_random_obstacles: extra obstacles drawn from the seed, outside the corridor.
        corridor_m: half-width [m] of the band around every path kept free of random obstacles.
        clockwise: traverse every path clockwise instead.
        robot, filter, sensors: env config sections merged over the defaults.
    """

    name: str
    width_m: float
    height_m: float
    beacon_xy: tuple[float, float]
    paths: Mapping[str, Path]
    beacon_range_m: float = 8.0
    obstacles: tuple[Obstacle, ...] = ()
    n_random_obstacles: int = 0
    corridor_m: float = 3.0
    clockwise: bool = False
    robot: Mapping[str, Any] = field(default_factory=lambda: dict(DEFAULT_ROBOT))
    filter: Mapping[str, Any] = field(default_factory=lambda: dict(DEFAULT_FILTER))
    sensors: Mapping[str, Any] = field(default_factory=lambda: dict(DEFAULT_SENSORS))

    def path(self, role: str = "loop") -> Path:
        """The reference path of ``role`` in this scenario's direction."""
        if role not in self.paths:
            raise KeyError(f"scenario {self.name!r} has no path {role!r}; roles: {sorted(self.paths)}")
        path = self.paths[role]
        return path.reversed() if self.clockwise else path

    def start_pose(self, role: str = "loop", s_m: float = 0.0, reverse: bool = False) -> tuple[float, float, float]:
        """Pose on the path of ``role`` at arc length ``s_m`` [m], facing along it (or against it)."""
        path = self.path(role)
        s = path.advance(0.0, s_m)
        x, y = path.point(s)
        heading = float(path.heading(s)) + (math.pi if reverse else 0.0)
        return float(x), float(y), math.atan2(math.sin(heading), math.cos(heading))

    def random_obstacles(self, seed: int, keep_free: Sequence[Sequence[float]] = ()) -> tuple[Obstacle, ...]:
        """Circles drawn from ``seed``, clear of the path corridors, beacon, ``keep_free`` points.

        Placed by the world's placer (:func:`coopnav_env.sim.world.random_obstacles`).

        Raises:
            ValueError: when the obstacles do not fit (never silently fewer).
        """
        rng = np.random.default_rng([seed, zlib.crc32(self.name.encode())])
        free = np.asarray([self.beacon_xy, *keep_free], dtype=np.float64).reshape(-1, 2)
        world = WorldConfig(
            width_m=self.width_m, height_m=self.height_m, obstacles=self.obstacles, n_random_obstacles=self.n_random_obstacles,
            random_obstacle_size_m=(0.5, 1.5), start_clearance_m=3.0,
        )

        def in_corridor(center: np.ndarray, radius: float) -> bool:
            return min(float(p.distance_to(center)[0]) for p in self.paths.values()) < self.corridor_m + radius

        return random_obstacles(world, free, rng, keep_out=in_corridor, circles_only=True)

    def env_kwargs(self, seed: int, start_poses: Sequence[Sequence[float]], **overrides: Any) -> dict[str, Any]:
        """Keyword arguments of ``coopnav_env.parallel_env`` for a team at ``start_poses``."""
        obstacles = self.obstacles + self.random_obstacles(seed, [p[:2] for p in start_poses])
        kwargs: dict[str, Any] = {
            "n_robots": len(start_poses),
            "start_poses": tuple(tuple(float(v) for v in p) for p in start_poses),
            "world": {"width_m": self.width_m, "height_m": self.height_m, "obstacles": obstacles, "n_random_obstacles": 0},
            "beacon": {"position_m": self.beacon_xy, "range_m": self.beacon_range_m},
            "robot": dict(self.robot),
            "filter": dict(self.filter),
            "sensors": dict(self.sensors),
        }
        for key, value in overrides.items():
            if isinstance(value, Mapping) and isinstance(kwargs.get(key), dict):
                kwargs[key] = {**kwargs[key], **value}
            else:
                kwargs[key] = value
        return kwargs


def obstacle_near_path(path: Path, fraction: float, offset_m: float, radius_m: float) -> CircleObstacle:
    """A circle at ``fraction`` of the path's length, ``offset_m`` [m] to its left (negative: right)."""
    s = fraction * path.length
    x, y = path.point(s)
    h = float(path.heading(s))
    return CircleObstacle((float(x - offset_m * math.sin(h)), float(y + offset_m * math.cos(h))), radius_m)


def _daisy(center: tuple[float, float]) -> Path:
    cx, cy = center
    pts = []
    for k in range(3):
        a = math.radians(120 * k)
        for r, da in ((6.5, -75), (6.5, -45), (10, -28), (15, -12), (16.5, 0), (15, 12), (10, 28)):
            pts.append((cx + r * math.cos(a + math.radians(da)), cy + r * math.sin(a + math.radians(da))))
    return catmull_rom_closed(pts)


def big_loop(clockwise: bool = False) -> Scenario:
    loop = catmull_rom_closed([(23, 18), (32, 12), (44, 8), (54, 14), (55, 26), (45, 33), (33, 30), (24, 23)])
    obstacles = (obstacle_near_path(loop, 0.3, 0.3, 0.7), obstacle_near_path(loop, 0.62, -0.3, 0.8))
    return Scenario("big_loop", 60, 40, (20, 20), {"loop": loop}, obstacles=obstacles, n_random_obstacles=6, clockwise=clockwise)


def short_loop(clockwise: bool = False) -> Scenario:
    loop = catmull_rom_closed([(23, 18), (29, 13), (36, 15), (37, 23), (30, 27), (24, 23)])
    obstacles = (obstacle_near_path(loop, 0.45, 0.3, 0.7),)
    return Scenario(
        "short_loop", 60, 40, (20, 20), {"loop": loop}, obstacles=obstacles, n_random_obstacles=6, clockwise=clockwise
    )


def daisy(clockwise: bool = False) -> Scenario:
    loop = _daisy((20, 20))
    obstacles = tuple(obstacle_near_path(loop, f, 0.3 * (-1) ** i, 0.7) for i, f in enumerate((0.22, 0.55, 0.88)))
    return Scenario("daisy", 60, 40, (20, 20), {"loop": loop}, obstacles=obstacles, n_random_obstacles=6, clockwise=clockwise)


def far_loop(clockwise: bool = False, stretch: float = 1.0) -> Scenario:
    """Figs. 16-17's far path; ``stretch`` >= 1 scales the east loop about its start (the tip nearest the beacon).

    With ``stretch`` 1.5 the east loop is ~80 m instead of ~53 m, still never closer than 9.5 m to the beacon, and
    the first strategy's robots first meet after ~40 m each instead of ~27 m (the arena widens to 75 m to hold it;
    the west scouts' loop and the propagator's ellipse are unchanged). docs/experiments.md, round 20, measures it.

    Raises:
        ValueError: for a stretch below 1 or not finite.
    """
    if not (math.isfinite(stretch) and stretch >= 1.0):
        raise ValueError(f"far_loop's stretch must be a finite number >= 1, got {stretch!r}")
    start = (39.5, 20.0)
    shape = [(39.5, 20), (42, 16), (49, 11), (55, 14), (55, 26), (49, 29), (42, 24)]
    east = catmull_rom_closed([(start[0] + stretch * (x - start[0]), start[1] + stretch * (y - start[1])) for x, y in shape])
    width = 60.0 if stretch == 1.0 else math.ceil(float(east.points[:, 0].max())) + 10.0
    west = catmull_rom_closed([(20.5, 20), (18, 24), (11, 29), (5, 26), (5, 14), (11, 11), (18, 16)])
    propagator = ellipse((30, 20), 6.0, 3.0, start_angle_rad=-math.pi / 2)
    obstacles = (obstacle_near_path(east, 0.4, 0.3, 0.7), obstacle_near_path(west, 0.6, -0.3, 0.7))
    return Scenario(
        "far_loop", width, 40, (30, 20), {"loop": east, "scout_west": west, "propagator": propagator},
        obstacles=obstacles, n_random_obstacles=6, clockwise=clockwise,
    )


SCENARIOS: dict[str, Callable[..., Scenario]] = {
    "big_loop": big_loop,
    "short_loop": short_loop,
    "daisy": daisy,
    "far_loop": far_loop,
}


def get_scenario(name: str, clockwise: bool = False, **options: Any) -> Scenario:
    """A bundled scenario by name (see the module docstring); ``options`` go to its builder (``far_loop``: ``stretch``).

    Raises:
        KeyError: for an unknown name.
        TypeError: for an option the scenario does not take.
    """
    if name not in SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; bundled: {sorted(SCENARIOS)}")
    return SCENARIOS[name](clockwise, **options)


def tiny_loop(clockwise: bool = False) -> Scenario:
    """A 3 m circle around the beacon in an empty 12 x 12 m arena: trains in seconds (CI)."""
    loop = circle((6.0, 6.0), 3.0, start_angle_rad=math.pi)
    return Scenario(
        "tiny_loop", 12, 12, (6.0, 6.0), {"loop": loop}, beacon_range_m=2.5, clockwise=clockwise,
        robot={}, filter={"n_particles": 64}, sensors={"n_rays": 16},
    )


SCENARIOS["tiny_loop"] = tiny_loop
