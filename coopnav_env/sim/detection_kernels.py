"""Numba kernels of the detection geometry (range, bearing, field of view, lines of sight to cast).

They repeat :func:`coopnav_env.sim.sensors.detect_batch`'s numpy path term for
term, so both give the same bits (a test checks it): ``math.hypot`` and Python's
float ``%`` are what ``np.hypot`` and ``np.mod`` compute. The world-frame
directions come in from ``np.arctan2``, whose last bit differs from libm's
``atan2`` on some CPUs. One call replaces some forty numpy calls on ``(E, K, K)``
arrays, which is what a single env's step pays for.
"""

from __future__ import annotations

import math

import numpy as np

from coopnav_env.backend import NUMBA_AVAILABLE


def _wrap(angle: float) -> float:
    # filter.kinematics.wrap_angle for one value: to (-pi, pi].
    return math.pi - ((math.pi - angle) % (2.0 * math.pi))


def detection_geometry(
    positions: np.ndarray,
    headings: np.ndarray,
    directions: np.ndarray,
    max_range: np.ndarray,
    half_width: float,
    full_circle: bool,
    true_range: np.ndarray,
    true_bearing: np.ndarray,
    candidate: np.ndarray,
    los: np.ndarray,
) -> int:
    """Fill ``true_range``, ``true_bearing``, ``candidate`` ``(E, K, K)`` and the lines of sight to cast.

    Args:
        positions: ``(E, K, 2)`` beacon then robots [m].
        headings: ``(E, K)`` [rad] (the beacon's is 0).
        directions: ``(E, K, K)`` world-frame direction from a to b [rad] (``np.arctan2``).
        max_range: ``(K,)`` detection range of each observer [m].
        half_width: sector half width [rad]; robots (not the beacon) see within it, front or rear.
        full_circle: robots see all around.
        los: ``(E * K * K, 6)`` out: env, observer, target, origin x, origin y [m], distance [m]
            of every candidate, in ``np.nonzero`` order.

    Returns:
        The number of candidates (rows of ``los`` filled).
    """
    n_envs, n_entities = headings.shape
    count = 0
    for e in range(n_envs):
        for a in range(n_entities):
            for b in range(n_entities):
                dx = positions[e, b, 0] - positions[e, a, 0]
                dy = positions[e, b, 1] - positions[e, a, 1]
                distance = math.hypot(dx, dy)
                bearing = _wrap(directions[e, a, b] - headings[e, a])
                true_range[e, a, b] = distance
                true_bearing[e, a, b] = bearing
                seen = distance <= max_range[a] and a != b
                if seen and a > 0 and not full_circle:
                    seen = abs(bearing) <= half_width or abs(_wrap(bearing - math.pi)) <= half_width
                candidate[e, a, b] = seen
                if seen:
                    los[count, 0] = e
                    los[count, 1] = a
                    los[count, 2] = b
                    los[count, 3] = positions[e, a, 0]
                    los[count, 4] = positions[e, a, 1]
                    los[count, 5] = distance
                    count += 1
    return count


def noisy_detections(
    true_range: np.ndarray,
    true_bearing: np.ndarray,
    range_std: np.ndarray,
    bearing_std: np.ndarray,
    noise: np.ndarray,
    ranges: np.ndarray,
    bearings: np.ndarray,
) -> None:
    """Measured ``ranges`` (>= 0) [m] and ``bearings`` [rad] ``(E, K, K)``.

    From ``noise (E, 2, K, K)`` standard normals scaled by each observer's std ``(K,)``.
    """
    n_envs, n_entities = true_range.shape[:2]
    for e in range(n_envs):
        for a in range(n_entities):
            for b in range(n_entities):
                value = true_range[e, a, b] + range_std[a] * noise[e, 0, a, b]
                ranges[e, a, b] = value if value >= 0.0 else 0.0
                bearings[e, a, b] = _wrap(true_bearing[e, a, b] + bearing_std[a] * noise[e, 1, a, b])


if NUMBA_AVAILABLE:
    import numba

    _wrap = numba.njit(cache=True, inline="always")(_wrap)
    detection_geometry = numba.njit(cache=True)(detection_geometry)
    noisy_detections = numba.njit(cache=True)(noisy_detections)
