"""Continuous reference paths: densely sampled curves with arc-length lookup.

A :class:`Path` is a polyline sampled every few centimetres from a smooth curve
(a closed centripetal Catmull-Rom spline, a circle, a Bezier or Dubins curve).
Positions along it are arc lengths ``s`` [m]; a closed path wraps ``s`` modulo
its length. Nearest-point queries can be restricted to a window around the
previous progress, so self-approaching paths (the Daisy) never make the
follower jump to another petal.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from coopnav_env.filter.kinematics import FloatArray, wrap_angle

SAMPLE_SPACING_M = 0.05


class Path:
    """A polyline with arc-length parameterization.

    Args:
        points: ``(K, 2)`` samples [m], densely spaced (a few cm).
        closed: whether the last point connects back to the first.
    """

    def __init__(self, points: FloatArray | Sequence[Sequence[float]], closed: bool) -> None:
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise ValueError(f"path points must be (K>=2, 2), got {pts.shape}")
        if closed and np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]
        self.points = pts
        self.closed = closed
        ring = np.vstack([pts, pts[:1]]) if closed else pts
        seg = np.diff(ring, axis=0)
        self._seg = seg
        self._seg_len = np.maximum(np.hypot(seg[:, 0], seg[:, 1]), 1e-12)
        self._s = np.concatenate([[0.0], np.cumsum(self._seg_len)])  # arc length at each vertex of ring
        self.length = float(self._s[-1])

    def _wrap(self, s: float | FloatArray) -> FloatArray:
        s = np.asarray(s, dtype=np.float64)
        return np.mod(s, self.length) if self.closed else np.clip(s, 0.0, self.length)

    def point(self, s: float | FloatArray) -> FloatArray:
        """Position(s) [m] at arc length(s) ``s`` [m]."""
        s = self._wrap(s)
        i = np.clip(np.searchsorted(self._s, s, side="right") - 1, 0, len(self._seg) - 1)
        frac = np.asarray((s - self._s[i]) / self._seg_len[i])
        return np.asarray(self.points[i] + frac[..., None] * self._seg[i])

    def heading(self, s: float | FloatArray) -> FloatArray:
        """Tangent direction(s) [rad] at arc length(s) ``s`` [m]."""
        s = self._wrap(s)
        i = np.clip(np.searchsorted(self._s, s, side="right") - 1, 0, len(self._seg) - 1)
        return np.arctan2(self._seg[i, 1], self._seg[i, 0])

    def nearest(self, xy: FloatArray | Sequence[float], hint_s: float | None = None, window_m: float = 5.0) -> float:
        """Arc length [m] of the path point nearest to ``xy`` [m].

        With ``hint_s``, only ``[hint_s - window_m, hint_s + window_m]`` is searched
        (the follower's local progress); otherwise the whole path.
        """
        p = np.asarray(xy, dtype=np.float64)
        n = len(self._seg)
        if hint_s is None or window_m * 2 >= self.length:
            idx = np.arange(n)
        else:
            lo = np.searchsorted(self._s, self._wrap(hint_s - window_m) if self.closed else max(hint_s - window_m, 0.0))
            count = int(np.ceil(2 * window_m / SAMPLE_SPACING_M)) + 2
            idx = (int(lo) + np.arange(count)) % n if self.closed else np.arange(max(int(lo) - 1, 0), min(int(lo) + count, n))
        a = self.points[idx]
        d = self._seg[idx]
        t = np.clip(np.einsum("ij,ij->i", p - a, d) / self._seg_len[idx] ** 2, 0.0, 1.0)
        proj = a + t[:, None] * d
        k = int(np.argmin(np.sum((proj - p) ** 2, axis=1)))
        return float(self._s[idx[k]] + t[k] * self._seg_len[idx[k]])

    def advance(self, s: float, ds: float) -> float:
        """Arc length ``ds`` [m] after ``s`` (wrapped on a closed path, clamped on an open one)."""
        return float(self._wrap(s + ds))

    def progress_delta(self, s_old: float, s_new: float) -> float:
        """Signed distance [m] moved along the path from ``s_old`` to ``s_new`` (shortest on a ring)."""
        d = s_new - s_old
        if self.closed:
            d = (d + self.length / 2) % self.length - self.length / 2
        return float(d)

    def reversed(self) -> Path:
        """The same curve traversed the other way (clockwise <-> anti-clockwise)."""
        return Path(self.points[::-1].copy(), self.closed)

    def shifted(self, s0: float) -> Path:
        """A closed path starting at arc length ``s0`` [m] of this one."""
        if not self.closed:
            raise ValueError("only a closed path can be shifted")
        k = int(np.searchsorted(self._s, self._wrap(s0)))
        return Path(np.roll(self.points, -k, axis=0), True)

    def signed_area(self) -> float:
        """Shoelace area [m^2]: positive for an anti-clockwise closed path."""
        x, y = self.points[:, 0], self.points[:, 1]
        return float(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))

    def curvature(self) -> FloatArray:
        """Discrete curvature [1/m] at each sample (turning angle / mean segment length)."""
        ring = np.vstack([self.points[-1:], self.points, self.points[:1]]) if self.closed else self.points
        h = np.arctan2(np.diff(ring[:, 1]), np.diff(ring[:, 0]))
        dh = wrap_angle(np.diff(h))
        seg = np.hypot(np.diff(ring[:, 0]), np.diff(ring[:, 1]))
        return np.asarray(dh / np.maximum(0.5 * (seg[:-1] + seg[1:]), 1e-12))

    def distance_to(self, xy: FloatArray) -> FloatArray:
        """Distance [m] from each point of ``xy (P, 2)`` to the path."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        a, d = self.points[: len(self._seg)], self._seg
        rel = pts[:, None, :] - a[None, :, :]
        t = np.clip(np.einsum("pij,ij->pi", rel, d) / self._seg_len**2, 0.0, 1.0)
        diff = rel - t[..., None] * d[None]
        return np.asarray(np.sqrt(np.min(np.sum(diff**2, axis=-1), axis=1)))


def resample(points: FloatArray, closed: bool, spacing_m: float = SAMPLE_SPACING_M) -> FloatArray:
    """Points ``spacing_m`` [m] apart along the polyline ``points``."""
    raw = Path(points, closed)
    n = max(int(np.ceil(raw.length / spacing_m)), 4)
    s = np.linspace(0.0, raw.length, n, endpoint=not closed)
    return raw.point(s)


def catmull_rom_closed(control: Sequence[Sequence[float]], spacing_m: float = SAMPLE_SPACING_M) -> Path:
    """A closed centripetal Catmull-Rom spline through ``control`` points [m] (C1, no cusps)."""
    c = np.asarray(control, dtype=np.float64)
    n = len(c)
    if n < 3:
        raise ValueError("a closed spline needs at least 3 control points")
    chunks = []
    for i in range(n):
        p0, p1, p2, p3 = c[(i - 1) % n], c[i], c[(i + 1) % n], c[(i + 2) % n]
        t0 = 0.0
        t1 = t0 + np.linalg.norm(p1 - p0) ** 0.5
        t2 = t1 + np.linalg.norm(p2 - p1) ** 0.5
        t3 = t2 + np.linalg.norm(p3 - p2) ** 0.5
        t = np.linspace(t1, t2, 60, endpoint=False)[:, None]
        a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
        a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
        a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
        b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
        b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
        chunks.append((t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2)
    return Path(resample(np.vstack(chunks), True, spacing_m), True)


def circle(center: Sequence[float], radius_m: float, start_angle_rad: float = 0.0, spacing_m: float = SAMPLE_SPACING_M) -> Path:
    """An anti-clockwise circle of ``radius_m`` [m] starting at ``start_angle_rad``."""
    n = max(int(np.ceil(2 * np.pi * radius_m / spacing_m)), 16)
    a = start_angle_rad + np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return Path(np.stack([center[0] + radius_m * np.cos(a), center[1] + radius_m * np.sin(a)], axis=1), True)


def ellipse(center: Sequence[float], a_m: float, b_m: float, start_angle_rad: float = 0.0) -> Path:
    """An anti-clockwise axis-aligned ellipse with semi-axes ``a_m``, ``b_m`` [m]."""
    t = start_angle_rad + np.linspace(0.0, 2 * np.pi, 2000, endpoint=False)
    pts = np.stack([center[0] + a_m * np.cos(t), center[1] + b_m * np.sin(t)], axis=1)
    return Path(resample(pts, True), True)
