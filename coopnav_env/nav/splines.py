"""Curvature-constrained paths from a pose to a goal pose (the slaves' paths, strategy 2).

The paper uses beta-splines; :func:`plan_to_pose` uses the equivalent smooth
cubic Bezier (its tangent at both ends equals the start and goal headings) and
searches the handle length for the lowest peak curvature. When no Bezier meets
``max_curvature`` (a goal behind the robot, say) it falls back to the shortest
Dubins path, which meets the bound by construction.
"""

from __future__ import annotations

import math

import numpy as np

from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.nav.paths import Path, resample


def bezier(start: FloatArray, goal: FloatArray, handle_m: float, n: int = 200) -> FloatArray:
    """Points of the cubic Bezier from pose ``start`` to pose ``goal`` with equal handles [m]."""
    p0, p3 = np.asarray(start[:2], dtype=np.float64), np.asarray(goal[:2], dtype=np.float64)
    p1 = p0 + handle_m * np.array([math.cos(start[2]), math.sin(start[2])])
    p2 = p3 - handle_m * np.array([math.cos(goal[2]), math.sin(goal[2])])
    t = np.linspace(0.0, 1.0, n)[:, None]
    return np.asarray((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3)


def max_abs_curvature(points: FloatArray) -> float:
    """Peak |curvature| [1/m] of a sampled open curve (finite differences)."""
    d1 = np.gradient(points, axis=0)
    d2 = np.gradient(d1, axis=0)
    num = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    den = np.maximum(np.sum(d1**2, axis=1) ** 1.5, 1e-12)
    return float(np.max(num / den))


def _dubins_words(alpha: float, beta: float, d: float) -> list[tuple[str, tuple[float, float, float]]]:
    """Normalized segment lengths of the six Dubins words (radius 1), where feasible."""
    sa, sb, ca, cb = math.sin(alpha), math.sin(beta), math.cos(alpha), math.cos(beta)
    cab = math.cos(alpha - beta)
    out: list[tuple[str, tuple[float, float, float]]] = []
    p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
    if p2 >= 0:
        tmp = math.atan2(cb - ca, d + sa - sb)
        out.append(("LSL", ((-alpha + tmp) % (2 * math.pi), math.sqrt(p2), (beta - tmp) % (2 * math.pi))))
    p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
    if p2 >= 0:
        tmp = math.atan2(ca - cb, d - sa + sb)
        out.append(("RSR", ((alpha - tmp) % (2 * math.pi), math.sqrt(p2), (-beta + tmp) % (2 * math.pi))))
    p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
    if p2 >= 0:
        p = math.sqrt(p2)
        tmp = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        out.append(("LSR", ((-alpha + tmp) % (2 * math.pi), p, (-beta + tmp) % (2 * math.pi))))
    p2 = d * d - 2 + 2 * cab - 2 * d * (sa + sb)
    if p2 >= 0:
        p = math.sqrt(p2)
        tmp = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        out.append(("RSL", ((alpha - tmp) % (2 * math.pi), p, (beta - tmp) % (2 * math.pi))))
    tmp = (6.0 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8.0
    if abs(tmp) <= 1:
        p = (2 * math.pi - math.acos(tmp)) % (2 * math.pi)
        t = (alpha - math.atan2(ca - cb, d - sa + sb) + p / 2) % (2 * math.pi)
        out.append(("RLR", (t, p, (alpha - beta - t + p) % (2 * math.pi))))
    tmp = (6.0 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8.0
    if abs(tmp) <= 1:
        p = (2 * math.pi - math.acos(tmp)) % (2 * math.pi)
        t = (-alpha + math.atan2(-ca + cb, d + sa - sb) + p / 2) % (2 * math.pi)
        out.append(("LRL", (t, p, (-alpha + beta - t + p) % (2 * math.pi))))
    return out


def dubins(start: FloatArray, goal: FloatArray, radius_m: float, step_m: float = 0.05) -> FloatArray:
    """Points of the shortest Dubins path (turn radius ``radius_m`` [m]) from ``start`` to ``goal``."""
    dx, dy = goal[0] - start[0], goal[1] - start[1]
    d = math.hypot(dx, dy) / radius_m
    theta = math.atan2(dy, dx) if d > 1e-9 else 0.0
    alpha, beta = (start[2] - theta) % (2 * math.pi), (goal[2] - theta) % (2 * math.pi)
    words = _dubins_words(alpha, beta, d)
    word, lengths = min(words, key=lambda w: sum(w[1]))
    x, y, h = float(start[0]), float(start[1]), float(start[2])
    pts = [(x, y)]
    for kind, seg in zip(word, lengths, strict=True):
        n = max(int(seg * radius_m / step_m), 1)
        ds = seg * radius_m / n
        for _ in range(n):
            if kind == "S":
                x, y = x + ds * math.cos(h), y + ds * math.sin(h)
            else:
                turn = ds / radius_m * (1 if kind == "L" else -1)
                chord = 2 * radius_m * math.sin(abs(turn) / 2)
                x, y = x + chord * math.cos(h + turn / 2), y + chord * math.sin(h + turn / 2)
                h += turn
            pts.append((x, y))
    return np.asarray(pts)


def plan_to_pose(start: FloatArray, goal: FloatArray, max_curvature: float, margin: float = 0.8) -> Path:
    """An open path from pose ``start`` to pose ``goal`` with |curvature| <= ``margin * max_curvature``.

    Args:
        start, goal: ``(x [m], y [m], theta [rad])``.
        max_curvature: ``tan(phi_max) / l`` [1/m] of the robot.
        margin: fraction of the bound used, leaving steering for tracking errors.
    """
    bound = margin * max_curvature
    dist = math.hypot(goal[0] - start[0], goal[1] - start[1])
    best: FloatArray | None = None
    best_k = math.inf
    for frac in np.linspace(0.15, 1.2, 15):
        pts = bezier(start, goal, float(frac * max(dist, 1e-3)))
        k = max_abs_curvature(pts)
        if k < best_k:
            best, best_k = pts, k
    if best is None or best_k > bound:
        best = dubins(start, goal, 1.0 / bound)
    return Path(resample(best, False), False)
