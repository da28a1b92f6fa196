"""The numba kernel of :func:`coopnav_env.sim.raycast.cast_rays_batch`: first hits of all rays of E envs.

Compiled twice, serial and threaded over groups and rays (``numba.prange``; the threaded build
from a :func:`~coopnav_env.backend.threaded_twin`, so the two do not share a cache file);
without numba it runs as plain Python (slow, for tests of the numpy path only).
"""

from __future__ import annotations

import math

import numpy as np

from coopnav_env.backend import NUMBA_AVAILABLE, threaded_twin

if NUMBA_AVAILABLE:
    from numba import get_num_threads, prange
else:
    prange = range  # type: ignore[misc]

    def get_num_threads() -> int:
        return 1


__all__ = ["get_num_threads", "parallel_kernel", "serial_kernel"]


def cast_rays_kernel(
    origins: np.ndarray,
    angles: np.ndarray,
    max_range: np.ndarray,
    ray_env: np.ndarray,
    ray_group: np.ndarray,
    segments: np.ndarray,
    n_segments: np.ndarray,
    circles: np.ndarray,
    n_circles: np.ndarray,
    segment_mask: np.ndarray,
    group_center: np.ndarray,
    group_reach: np.ndarray,
    cull: bool,
    group_facing: np.ndarray,
    half_width: float,
    out: np.ndarray,
) -> None:
    # Same geometry as the numpy path of cast_rays: first hit along each ray, or its max range.
    n_groups = segment_mask.shape[0]
    group_env = np.zeros(n_groups, dtype=np.int64)
    for r in range(origins.shape[0]):
        group_env[ray_group[r]] = ray_env[r]
    # Pass 1, per group: the segments and circles its rays may hit. With ``cull`` those farther
    # than the group's reach from its centre are dropped: a ray's hit distance t is at least the
    # distance from its origin to the shape, so a dropped shape could never be the nearest hit
    # and the result is exactly the full scan's.
    # With a sector (group_facing given, half_width < pi/2: then the wedge is the meet of two half-planes) a shape
    # wholly outside one of the half-planes bounding the rays' directions is dropped as well, by the same argument.
    sector = cull and group_facing.shape[0] == n_groups and half_width < 0.5 * math.pi
    seg_list = np.empty((n_groups, segments.shape[1]), dtype=np.int64)
    circ_list = np.empty((n_groups, circles.shape[1]), dtype=np.int64)
    n_seg_list = np.zeros(n_groups, dtype=np.int64)
    n_circ_list = np.zeros(n_groups, dtype=np.int64)
    for g in prange(n_groups):
        e = group_env[g]
        px, py = group_center[g, 0], group_center[g, 1]
        limit = group_reach[g] + 1e-6
        # The sector's bounding directions: right (facing - half_width) and left; a point q (from the centre) lies
        # inside both half-planes when right x q >= 0 >= left x q.
        rx = ry = lx = ly = 0.0
        if sector:
            rx, ry = math.cos(group_facing[g] - half_width), math.sin(group_facing[g] - half_width)
            lx, ly = math.cos(group_facing[g] + half_width), math.sin(group_facing[g] + half_width)
        count = 0
        for k in range(n_segments[e]):
            if not segment_mask[g, k]:
                continue
            if cull:
                x0, y0 = segments[e, k, 0], segments[e, k, 1]
                ex, ey = segments[e, k, 2] - x0, segments[e, k, 3] - y0
                length2 = ex * ex + ey * ey
                along = ((px - x0) * ex + (py - y0) * ey) / length2 if length2 > 0 else 0.0
                along = min(max(along, 0.0), 1.0)
                if math.hypot(px - x0 - along * ex, py - y0 - along * ey) > limit:
                    continue
            if sector:
                ax, ay = segments[e, k, 0] - px, segments[e, k, 1] - py
                bx, by = segments[e, k, 2] - px, segments[e, k, 3] - py
                if rx * ay - ry * ax < -1e-6 and rx * by - ry * bx < -1e-6:
                    continue
                if lx * ay - ly * ax > 1e-6 and lx * by - ly * bx > 1e-6:
                    continue
            seg_list[g, count] = k
            count += 1
        n_seg_list[g] = count
        count = 0
        for k in range(n_circles[e]):
            if cull and math.hypot(circles[e, k, 0] - px, circles[e, k, 1] - py) - circles[e, k, 2] > limit:
                continue
            if sector:
                cx, cy, clear = circles[e, k, 0] - px, circles[e, k, 1] - py, circles[e, k, 2] + 1e-6
                if rx * cy - ry * cx < -clear or lx * cy - ly * cx > clear:
                    continue
            circ_list[g, count] = k
            count += 1
        n_circ_list[g] = count
    # Pass 2, per ray: the nearest hit among its group's shapes.
    for r in prange(origins.shape[0]):
        e = ray_env[r]
        g = ray_group[r]
        ox, oy = origins[r, 0], origins[r, 1]
        dx, dy = math.cos(angles[r]), math.sin(angles[r])
        best = max_range[r]
        for j in range(n_seg_list[g]):
            k = seg_list[g, j]
            ex = segments[e, k, 2] - segments[e, k, 0]
            ey = segments[e, k, 3] - segments[e, k, 1]
            ax = segments[e, k, 0] - ox
            ay = segments[e, k, 1] - oy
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
        for j in range(n_circ_list[g]):
            k = circ_list[g, j]
            cx = circles[e, k, 0] - ox
            cy = circles[e, k, 1] - oy
            along = cx * dx + cy * dy
            distance2 = cx * cx + cy * cy
            radius2 = circles[e, k, 2] * circles[e, k, 2]
            if distance2 <= radius2:
                best = 0.0
                continue
            chord2 = radius2 - (distance2 - along * along)
            if chord2 >= 0 and along >= 0:
                t = along - math.sqrt(chord2)
                if t < best:
                    best = t
        out[r] = best


serial_kernel = cast_rays_kernel
parallel_kernel = cast_rays_kernel

if NUMBA_AVAILABLE:
    import numba

    serial_kernel = numba.njit(cache=True)(cast_rays_kernel)
    parallel_kernel = numba.njit(cache=True, parallel=True)(threaded_twin(cast_rays_kernel))  # its own cache file
