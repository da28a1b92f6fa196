"""Batched ray casting against segments and circles (the laser and line of sight).

``cast_rays`` finds the first hit of every ray against one scene: a numpy
reference as ``(R, S)`` and ``(R, C)`` arrays, and a numba kernel in one
compiled loop (tests check both against pymunk's ``segment_query_first``).
``cast_rays_batch`` casts the rays of E scenes (envs) in one kernel call, each
ray against its own env's geometry (:class:`RayGeometry`, padded to common
counts), optionally threaded over ray groups with ``numba.prange``. Every ray is
independent and draws nothing at random, so results do not depend on the
thread count; the single-scene numba path is the batch kernel with E = 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.sim.ray_kernel import get_num_threads, parallel_kernel, serial_kernel

PARALLEL_MIN_RAYS = 4096
"""Rays below which the threaded kernel does not pay (thread start-up; measured in docs/benchmarks.md)."""


@dataclass(frozen=True)
class RayGeometry:
    """Segments and circles of E scenes, each padded to the largest count.

    Attributes:
        segments: ``(E, S, 4)`` as ``x0, y0, x1, y1`` [m]; env e uses its first ``n_segments[e]``.
        n_segments: ``(E,)`` segments in use per env.
        circles: ``(E, C, 3)`` as ``x, y, radius`` [m]; env e uses its first ``n_circles[e]``.
        n_circles: ``(E,)`` circles in use per env.
    """

    segments: FloatArray
    n_segments: NDArray[np.int64]
    circles: FloatArray
    n_circles: NDArray[np.int64]

    @classmethod
    def stack(cls, segments: Sequence[FloatArray], circles: Sequence[FloatArray], lead_segments: int = 0) -> RayGeometry:
        """Pad per-env ``segments (S_e, 4)`` and ``circles (C_e, 3)`` into one geometry.

        ``lead_segments`` slots at the front of every env's segments are left for
        geometry that moves (robot boxes), written there before each cast.
        """
        if len(segments) != len(circles):
            raise ValueError(f"segments for {len(segments)} envs but circles for {len(circles)}")
        n_seg = np.array([len(s) for s in segments], dtype=np.int64) + lead_segments
        n_circ = np.array([len(c) for c in circles], dtype=np.int64)
        padded_segments = np.zeros((len(segments), int(n_seg.max(initial=0)), 4))
        padded_circles = np.zeros((len(circles), int(n_circ.max(initial=0)), 3))
        for e, (seg, circ) in enumerate(zip(segments, circles)):
            padded_segments[e, lead_segments : n_seg[e]] = np.asarray(seg).reshape(-1, 4)
            padded_circles[e, : n_circ[e]] = np.asarray(circ).reshape(-1, 3)
        return cls(padded_segments, n_seg, padded_circles, n_circ)


def _contiguous(array: np.ndarray, dtype: type) -> np.ndarray:
    # The kernel's argument as given when it already fits (np.ascontiguousarray costs
    # a microsecond even then, and a step passes a dozen arrays).
    if type(array) is np.ndarray and array.dtype == dtype and array.flags.c_contiguous:
        return array
    return np.ascontiguousarray(array, dtype=dtype)


_FILLED: dict[tuple[float, int], FloatArray] = {}  # read-only (n,) arrays of one value: a laser's range, every step


def _per_item(value: FloatArray | float, n: int, name: str) -> FloatArray:
    """A scalar or ``(n,)`` array as a contiguous float64 ``(n,)`` array (a scalar's: read-only, shared)."""
    if isinstance(value, (float, int)) or (value.ndim if isinstance(value, np.ndarray) else np.ndim(value)) == 0:
        key = (float(value), n)  # type: ignore[arg-type]
        filled = _FILLED.get(key)
        if filled is None:
            if len(_FILLED) >= 64:
                _FILLED.clear()
            filled = _FILLED[key] = np.full(n, key[0])
            filled.setflags(write=False)
        return filled
    array = _contiguous(np.asarray(value), np.float64)
    if array.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got {array.shape}")
    return array


def cast_rays_batch(
    origins: FloatArray,
    angles: FloatArray,
    max_range: FloatArray | float,
    ray_env: NDArray[np.int64],
    geometry: RayGeometry,
    segment_mask: NDArray[np.bool_] | None = None,
    ray_group: NDArray[np.int64] | None = None,
    group_center: FloatArray | None = None,
    group_reach: FloatArray | float | None = None,
    group_facing: FloatArray | None = None,
    half_width: float = math.pi,
    backend: str = "numba",
    parallel: bool | None = None,
) -> FloatArray:
    """Distance [m] to the first hit of each ray of E envs, ``max_range`` where nothing is hit.

    Rays come in groups (all rays of a group in one env): a group shares a row of
    ``segment_mask`` and, when ``group_center`` and ``group_reach`` are given, the
    kernel tests only the shapes within ``group_reach`` of ``group_center`` (a
    laser's rays, which start at the robot and end within its range). The result
    is the same as without that culling.

    Args:
        origins: ``(T, 2)`` ray starts [m] of all envs' rays.
        angles: ``(T,)`` world-frame directions [rad].
        max_range: scalar or ``(T,)`` [m].
        ray_env: ``(T,)`` env index of each ray (into ``geometry``).
        geometry: the E envs' segments and circles.
        segment_mask: ``(G, S)``, False where the rays of group g must ignore segment s
            (their own robot); None: one group per env, nothing ignored.
        ray_group: ``(T,)`` group of each ray (required with a mask).
        group_center: ``(G, 2)`` [m], a point every ray of the group starts within reach of.
        group_reach: ``(G,)`` [m], bounds every ray's ``max_range`` plus its origin's distance to the centre.
        group_facing: ``(G,)`` [rad], with ``half_width`` [rad] below pi / 2 and the culling: every ray of group g
            starts at its centre and points within ``half_width`` of ``group_facing[g]`` (a laser's sector), so
            shapes outside that wedge are dropped too (the same result again). None: no sector.
        backend: ``"numba"`` (one kernel call) or ``"numpy"`` (the reference, env by env, no culling).
        parallel: thread over ray groups (``numba.prange``); None: when there are at
            least ``PARALLEL_MIN_RAYS`` rays and numba has more than one thread.
    """
    n_rays = len(angles)
    ranges = _per_item(max_range, n_rays, "max_range")
    if (segment_mask is None) != (ray_group is None):
        raise ValueError("segment_mask and ray_group go together: give both or neither")
    if (group_center is None) != (group_reach is None):
        raise ValueError("group_center and group_reach go together: give both or neither")
    if segment_mask is None or ray_group is None:
        segment_mask = np.ones((len(geometry.n_segments), geometry.segments.shape[1]), dtype=bool)
        ray_group = ray_env
    if backend == "numpy":
        out = np.empty(n_rays)
        for e in range(len(geometry.n_segments)):
            rays = np.flatnonzero(ray_env == e)
            n_seg, n_circ = geometry.n_segments[e], geometry.n_circles[e]
            out[rays] = cast_rays(
                origins[rays],
                angles[rays],
                ranges[rays],
                geometry.segments[e, :n_seg],
                geometry.circles[e, :n_circ],
                segment_mask[ray_group[rays], :n_seg],
            )
        return out
    cull = group_center is not None
    if group_center is None or group_reach is None:
        group_center = np.zeros((len(segment_mask), 2))
        group_reach = np.zeros(len(segment_mask))
    if group_facing is None:
        group_facing = np.zeros(0)
    elif np.asarray(group_facing).shape != (len(segment_mask),) or not cull:
        raise ValueError(f"group_facing needs group_center and group_reach and shape ({len(segment_mask)},), "
                         f"got {np.shape(group_facing)}")
    if parallel is None:
        parallel = n_rays >= PARALLEL_MIN_RAYS and get_num_threads() > 1
    out = np.empty(n_rays)
    kernel = parallel_kernel if parallel else serial_kernel
    kernel(
        _contiguous(origins, np.float64),
        _contiguous(angles, np.float64),
        ranges,
        _contiguous(ray_env, np.int64),
        _contiguous(ray_group, np.int64),
        geometry.segments,
        geometry.n_segments,
        geometry.circles,
        geometry.n_circles,
        _contiguous(segment_mask, np.bool_),
        _contiguous(group_center, np.float64),
        _per_item(group_reach, len(segment_mask), "group_reach"),
        cull,
        _contiguous(group_facing, np.float64),
        float(half_width),
        out,
    )
    return out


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
        geometry = RayGeometry.stack([segments], [circles])
        rays = np.arange(len(angles), dtype=np.int64)
        group = None if segment_mask is None else rays
        return cast_rays_batch(origins, angles, max_range, np.zeros_like(rays), geometry, segment_mask, group, parallel=False)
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
