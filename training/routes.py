"""Closed reference routes and arc-length progress along them.

A route is a closed polyline ``(K, 2)`` [m], traversed in point order. Progress
is tracked by projecting a position onto the route *near the last projection*
(a window of arc length ahead and behind), so a self-intersecting route such as
the Daisy path, or one passing close to itself, cannot be short-cut by a jump to
a far-away segment.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Route:
    """A closed polyline route [m]; the last point connects back to the first."""

    points: FloatArray

    def __post_init__(self) -> None:
        points = np.asarray(self.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 3:
            raise ValueError(f"route points must have shape (K >= 3, 2), got {points.shape}")
        if np.allclose(points[0], points[-1]):
            points = points[:-1]  # closure is implicit
        object.__setattr__(self, "points", points)

    @property
    def segments(self) -> tuple[FloatArray, FloatArray]:
        """Segment starts ``(K, 2)`` and vectors ``(K, 2)`` [m]."""
        return self.points, np.roll(self.points, -1, axis=0) - self.points

    @property
    def cumulative_m(self) -> FloatArray:
        """Arc length at each point ``(K,)`` [m], starting at 0."""
        _, vectors = self.segments
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(vectors, axis=1))[:-1]])

    @property
    def length_m(self) -> float:
        _, vectors = self.segments
        return float(np.linalg.norm(vectors, axis=1).sum())

    def project(self, xy: FloatArray, near_s: float | None = None, window_m: float = 3.0) -> tuple[float, float]:
        """Arc length [m] of the nearest route point to ``xy`` and the distance to it [m].

        With ``near_s``, only segments within ``window_m`` of arc length of it are searched.
        """
        starts, vectors = self.segments
        lengths2 = np.maximum((vectors**2).sum(axis=1), 1e-12)
        t = np.clip(((np.asarray(xy) - starts) * vectors).sum(axis=1) / lengths2, 0.0, 1.0)
        closest = starts + t[:, None] * vectors
        distance = np.linalg.norm(closest - xy, axis=1)
        s = self.cumulative_m + t * np.sqrt(lengths2)
        if near_s is not None:
            length = self.length_m
            gap = np.abs((s - near_s + length / 2) % length - length / 2)
            distance = np.where(gap <= window_m, distance, np.inf)
        best = int(np.argmin(distance))
        return float(s[best]), float(distance[best])

    def point_at(self, s: float) -> tuple[FloatArray, FloatArray]:
        """Point [m] and unit tangent at arc length ``s`` [m] (wrapped)."""
        starts, vectors = self.segments
        s = s % self.length_m
        index = int(np.searchsorted(self.cumulative_m, s, side="right") - 1)
        seg_len = max(float(np.linalg.norm(vectors[index])), 1e-12)
        frac = (s - self.cumulative_m[index]) / seg_len
        return starts[index] + frac * vectors[index], vectors[index] / seg_len

    def reversed(self) -> Route:
        return Route(self.points[::-1].copy())


def circle_route(center: tuple[float, float], radius_m: float, n_points: int = 64, clockwise: bool = False) -> Route:
    """A circular route; starts at the angle pi (left of ``center``)."""
    angles = np.pi + np.linspace(0.0, 2 * np.pi, n_points, endpoint=False) * (-1.0 if clockwise else 1.0)
    return Route(np.stack([center[0] + radius_m * np.cos(angles), center[1] + radius_m * np.sin(angles)], axis=1))


@dataclass
class ProgressTracker:
    """Signed progress [m] of one robot along its route, unwrapped across laps.

    ``step`` returns this step's progress, clipped to ``max_step_m`` so a
    projection glitch cannot pay out a large jump.
    """

    route: Route
    max_step_m: float
    s_m: float = 0.0  # arc length of the last projection on the route [m]
    total_m: float = 0.0  # unwrapped progress since reset [m]
    _started: bool = field(default=False, repr=False)

    def reset(self, xy: FloatArray) -> None:
        self.s_m, _ = self.route.project(xy)
        self.total_m = 0.0
        self._started = True

    def step(self, xy: FloatArray) -> float:
        if not self._started:
            raise RuntimeError("ProgressTracker.step before reset")
        s, _ = self.route.project(xy, near_s=self.s_m, window_m=max(3.0, 4 * self.max_step_m))
        length = self.route.length_m
        delta = (s - self.s_m + length / 2) % length - length / 2
        delta = float(np.clip(delta, -self.max_step_m, self.max_step_m))
        self.s_m = s
        self.total_m += delta
        return delta

    @property
    def laps(self) -> float:
        """Completed fraction of laps (may be negative when driving backwards)."""
        return self.total_m / self.route.length_m
