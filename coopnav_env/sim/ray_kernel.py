"""The numba kernel of :func:`coopnav_env.sim.raycast.cast_rays_batch`: first hits of all rays of E envs.

Compiled twice, serial and threaded over ray groups (``numba.prange``; the threaded build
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
    # The segments as columns (x0, y0, ex, ey per env), so that the loops below read them contiguously.
    n_envs, max_segments = segments.shape[0], segments.shape[1]
    seg_x0 = np.empty((n_envs, max_segments))
    seg_y0 = np.empty((n_envs, max_segments))
    seg_ex = np.empty((n_envs, max_segments))
    seg_ey = np.empty((n_envs, max_segments))
    for e in range(n_envs):
        for k in range(n_segments[e]):
            seg_x0[e, k], seg_y0[e, k] = segments[e, k, 0], segments[e, k, 1]
            seg_ex[e, k], seg_ey[e, k] = segments[e, k, 2] - segments[e, k, 0], segments[e, k, 3] - segments[e, k, 1]
    # Pass 1, per group: the segments and circles its rays may hit. With ``cull`` those farther
    # than the group's reach from its centre are dropped: a ray's hit distance t is at least the
    # distance from its origin to the shape, so a dropped shape could never be the nearest hit
    # and the result is exactly the full scan's.
    # With a sector (group_facing given, half_width < pi/2: then the wedge is the meet of two half-planes) a shape
    # wholly outside one of the half-planes bounding the rays' directions is dropped as well, by the same argument.
    sector = cull and group_facing.shape[0] == n_groups and half_width < 0.5 * math.pi
    seg_list = np.empty((n_groups, max_segments), dtype=np.int64)
    circ_list = np.empty((n_groups, circles.shape[1]), dtype=np.int64)
    n_seg_list = np.zeros(n_groups, dtype=np.int64)
    n_circ_list = np.zeros(n_groups, dtype=np.int64)
    for g in prange(n_groups):
        e = group_env[g]
        px, py = group_center[g, 0], group_center[g, 1]
        limit = group_reach[g] + 1e-6
        limit2 = limit * limit
        # The sector's bounding directions: right (facing - half_width) and left; a point q (from the centre) lies
        # inside both half-planes when right x q >= 0 >= left x q.
        rx = ry = lx = ly = 0.0
        if sector:
            rx, ry = math.cos(group_facing[g] - half_width), math.sin(group_facing[g] - half_width)
            lx, ly = math.cos(group_facing[g] + half_width), math.sin(group_facing[g] + half_width)
        keep = seg_list[g]  # flags first (a loop without branches), then compacted in place
        x0s, y0s, exs, eys, mask = seg_x0[e], seg_y0[e], seg_ex[e], seg_ey[e], segment_mask[g]
        for k in range(n_segments[e]):
            ax, ay = x0s[k] - px, y0s[k] - py
            ex, ey = exs[k], eys[k]
            bx, by = ax + ex, ay + ey
            # Squared distance from the centre to the segment, without a division: the nearer end when the
            # centre projects outside the segment, else the perpendicular distance (cross^2 / length^2).
            dot = -(ax * ex + ay * ey)
            length2 = ex * ex + ey * ey
            cross = ax * ey - ay * ex
            end2 = min(ax * ax + ay * ay, bx * bx + by * by)
            inside = (dot > 0) & (dot < length2)
            far = (cross * cross > limit2 * length2) if inside else (end2 > limit2)
            out_right = (rx * ay - ry * ax < -1e-6) & (rx * by - ry * bx < -1e-6)
            out_left = (lx * ay - ly * ax > 1e-6) & (lx * by - ly * bx > 1e-6)
            dropped = (cull and far) or (sector and (out_right or out_left))
            keep[k] = mask[k] and not dropped
        count = 0
        for k in range(n_segments[e]):
            if keep[k]:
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
    # Pass 2, group by group: each shape against all the group's rays at once (an inner loop over
    # contiguous rays that the compiler vectorizes). The nearest hit is a minimum, so visiting the shapes
    # shape-major instead of ray-major gives every ray the same range to the bit.
    n_rays = origins.shape[0]
    order = np.empty(n_rays, dtype=np.int64)  # the rays sorted by group (stable: the identity for a laser)
    first = np.zeros(n_groups + 1, dtype=np.int64)
    for r in range(n_rays):
        first[ray_group[r] + 1] += 1
    for g in range(n_groups):
        first[g + 1] += first[g]
    fill = first[:n_groups].copy()
    for r in range(n_rays):
        order[fill[ray_group[r]]] = r
        fill[ray_group[r]] += 1
    sox = np.empty(n_rays)
    soy = np.empty(n_rays)
    sdx = np.empty(n_rays)
    sdy = np.empty(n_rays)
    best = np.empty(n_rays)
    for i in range(n_rays):
        r = order[i]
        sox[i], soy[i] = origins[r, 0], origins[r, 1]
        sdx[i], sdy[i] = math.cos(angles[r]), math.sin(angles[r])
        best[i] = max_range[r]
    for g in prange(n_groups):
        lo, hi = first[g], first[g + 1]
        e = group_env[g]
        gox, goy, gdx, gdy, gbest = sox[lo:hi], soy[lo:hi], sdx[lo:hi], sdy[lo:hi], best[lo:hi]
        count = hi - lo
        for j in range(n_seg_list[g]):
            k = seg_list[g, j]
            x0, y0, ex, ey = seg_x0[e, k], seg_y0[e, k], seg_ex[e, k], seg_ey[e, k]
            for i in range(count):
                ax = x0 - gox[i]
                ay = y0 - goy[i]
                denom = gdx[i] * ey - gdy[i] * ex
                sign = 1.0 if denom > 0 else -1.0
                magnitude = denom * sign
                t_num = (ax * ey - ay * ex) * sign
                u_num = (ax * gdy[i] - ay * gdx[i]) * sign
                t = t_num / magnitude if magnitude > 1e-12 else math.inf
                hit = (t_num >= 0) & (u_num >= 0) & (u_num <= magnitude) & (t < gbest[i])
                gbest[i] = t if hit else gbest[i]
        for j in range(n_circ_list[g]):
            k = circ_list[g, j]
            x, y, radius = circles[e, k, 0], circles[e, k, 1], circles[e, k, 2]
            radius2 = radius * radius
            for i in range(count):
                cx = x - gox[i]
                cy = y - goy[i]
                along = cx * gdx[i] + cy * gdy[i]
                distance2 = cx * cx + cy * cy
                chord2 = radius2 - (distance2 - along * along)
                t = along - math.sqrt(max(chord2, 0.0))
                hit = (chord2 >= 0) & (along >= 0) & (t < gbest[i])
                nearest = t if hit else gbest[i]
                gbest[i] = 0.0 if distance2 <= radius2 else nearest
    for i in range(n_rays):
        out[order[i]] = best[i]


serial_kernel = cast_rays_kernel
parallel_kernel = cast_rays_kernel

if NUMBA_AVAILABLE:
    import numba

    # error_model="numpy": no zero-division checks, whose branches would keep the inner loops scalar (the
    # kernel's divisions are guarded or their lanes discarded).
    serial_kernel = numba.njit(cache=True, error_model="numpy")(cast_rays_kernel)
    parallel_kernel = numba.njit(cache=True, parallel=True, error_model="numpy")(  # its own cache file
        threaded_twin(cast_rays_kernel)
    )
