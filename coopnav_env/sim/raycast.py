"""Batched ray casting against segments and circles (the laser and line of sight).

``cast_rays`` finds the first hit of every ray at once: a numpy reference as
``(R, S)`` and ``(R, C)`` arrays, and a numba kernel in one compiled loop
(tests check both against pymunk's ``segment_query_first``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.filter.kinematics import FloatArray


def _cast_rays_kernel(
    origins: np.ndarray,
    angles: np.ndarray,
    max_range: np.ndarray,
    segments: np.ndarray,
    circles: np.ndarray,
    segment_mask: np.ndarray,
    out: np.ndarray,
) -> None:
    # Same geometry as world.cast_rays: first hit along each ray, or its max range.
    for r in range(origins.shape[0]):
        ox, oy = origins[r, 0], origins[r, 1]
        dx, dy = math.cos(angles[r]), math.sin(angles[r])
        best = max_range[r]
        for k in range(segments.shape[0]):
            if not segment_mask[r, k]:
                continue
            ex = segments[k, 2] - segments[k, 0]
            ey = segments[k, 3] - segments[k, 1]
            ax = segments[k, 0] - ox
            ay = segments[k, 1] - oy
            denom = dx * ey - dy * ex
            sign = 1.0 if denom > 0 else -1.0
            magnitude = denom * sign
            if magnitude <= 1e-12:
                continue
            t_num = (ax * ey - ay * ex) * sign
            u_num = (ax * dy - ay * dx) * sign
            if t_num >= 0 and 0 <= u_num <= magnitude:
                t = t_num / magnitude
                if t < best:
                    best = t
        for k in range(circles.shape[0]):
            cx = circles[k, 0] - ox
            cy = circles[k, 1] - oy
            along = cx * dx + cy * dy
            distance2 = cx * cx + cy * cy
            radius2 = circles[k, 2] * circles[k, 2]
            if distance2 <= radius2:
                best = 0.0
                continue
            chord2 = radius2 - (distance2 - along * along)
            if chord2 >= 0 and along >= 0:
                t = along - math.sqrt(chord2)
                if t < best:
                    best = t
        out[r] = best


def cast_rays(
    origins: FloatArray,
    angles: FloatArray,
    max_range: FloatArray | float,
    segments: FloatArray,
    circles: FloatArray,
    segment_mask: NDArray[np.bool_] | None = None,
    backend: str = "numpy",
) -> FloatArray:
    """Distance [m] to the first hit of each ray, ``max_range`` where nothing is hit.

    All rays against all segments and circles at once: ``backend="numpy"`` as
    ``(R, S)`` and ``(R, C)`` arrays, ``"numba"`` in one compiled loop (faster
    for the scanner's hundreds of rays; both agree to rounding).

    Args:
        origins: ``(R, 2)`` ray starts [m].
        angles: ``(R,)`` world-frame directions [rad].
        max_range: scalar or ``(R,)`` [m].
        segments: ``(S, 4)`` as ``x0, y0, x1, y1`` [m].
        circles: ``(C, 3)`` as ``x, y, radius`` [m].
        segment_mask: ``(R, S)``, False where a ray must ignore a segment (its own robot).
        backend: ``"numpy"`` or ``"numba"``.
    """
    if backend == "numba":
        out = np.empty(len(angles))
        mask = np.ones((len(angles), len(segments)), dtype=bool) if segment_mask is None else segment_mask
        ranges = np.ascontiguousarray(np.broadcast_to(np.asarray(max_range, dtype=np.float64), np.shape(angles)))
        _cast_rays_kernel(origins, angles, ranges, segments, circles.reshape(-1, 3), mask, out)
        return out
    best = np.array(np.broadcast_to(np.asarray(max_range, dtype=np.float64), angles.shape))
    dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
    ox, oy = origins[:, 0:1], origins[:, 1:2]
    if len(segments):
        ex = segments[:, 2] - segments[:, 0]
        ey = segments[:, 3] - segments[:, 1]
        ax = segments[:, 0] - ox
        ay = segments[:, 1] - oy
        denom = dx * ey - dy * ex
        # Compare numerators against |denom| instead of dividing: no 0/0 and one division only.
        sign = np.sign(denom)
        t_num = (ax * ey - ay * ex) * sign
        u_num = (ax * dy - ay * dx) * sign
        magnitude = denom * sign
        hit = (magnitude > 1e-12) & (t_num >= 0) & (u_num >= 0) & (u_num <= magnitude)
        if segment_mask is not None:
            hit &= segment_mask
        t = np.divide(t_num, magnitude, out=np.full(denom.shape, np.inf), where=hit)
        np.minimum(best, t.min(axis=1), out=best)
    if len(circles):
        cx = circles[:, 0] - ox
        cy = circles[:, 1] - oy
        along = cx * dx + cy * dy
        distance2 = cx * cx + cy * cy
        radius2 = circles[:, 2] ** 2
        chord2 = radius2 - (distance2 - along * along)
        hit = (chord2 >= 0) & ((along >= 0) | (distance2 <= radius2))
        t = np.full(along.shape, np.inf)
        np.subtract(along, np.sqrt(np.maximum(chord2, 0.0)), out=t, where=hit)
        t[distance2 <= radius2] = 0.0  # a ray starting inside a circle hits at once
        np.minimum(best, t.min(axis=1), out=best)
    return best


if NUMBA_AVAILABLE:
    import numba

    _cast_rays_kernel = numba.njit(cache=True)(_cast_rays_kernel)
