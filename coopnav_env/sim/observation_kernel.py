"""The numba kernel that fills E envs' observations in one pass.

It repeats :func:`coopnav_env.sim.observation.build_observations`' numpy formulas
term for term (same operations in the same order, ``math.cos``/``math.sin`` give
``np.cos``/``np.sin``'s bits on the supported platforms), so both give the same
float32 bits (tested); the numpy path stays the reference and the fallback.
"""

from __future__ import annotations

import math

import numpy as np

from coopnav_env.backend import NUMBA_AVAILABLE


def fill_observations(
    scan: np.ndarray,
    visible: np.ndarray,
    ranges: np.ndarray,
    bearings: np.ndarray,
    estimates: np.ndarray,
    covariances: np.ndarray,
    ess_fraction: np.ndarray,
    last_actions: np.ndarray,
    starts: np.ndarray,
    scales: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    out: np.ndarray,
) -> None:
    """Write observations ``(E, N, D)`` float32 into ``out`` (zero-filled by the caller for any extra columns).

    ``starts``: first column of laser, belief_position, belief_heading, belief_spread, belief_ess,
    beacon_detection, teammate_detections, teammate_estimates, last_command.
    ``scales``: arena width [m], height [m], diagonal [m], laser range_max [m].
    """
    n_envs, n, n_rays = scan.shape
    width, height, diagonal, range_max = scales[0], scales[1], scales[2], scales[3]
    row = np.empty(out.shape[2])
    for e in range(n_envs):
        for i in range(n):
            row[:] = 0.0
            for r in range(n_rays):
                row[starts[0] + r] = scan[e, i, r] / range_max
            row[starts[1]] = 2 * estimates[e, i, 0] / width - 1
            row[starts[1] + 1] = 2 * estimates[e, i, 1] / height - 1
            row[starts[2]] = math.cos(estimates[e, i, 2])
            row[starts[2] + 1] = math.sin(estimates[e, i, 2])
            position_std = math.sqrt(max(0.5 * (covariances[e, i, 0, 0] + covariances[e, i, 1, 1]), 0.0))
            row[starts[3]] = position_std / diagonal
            row[starts[3] + 1] = math.sqrt(max(covariances[e, i, 2, 2], 0.0)) / math.pi
            row[starts[4]] = ess_fraction[e, i]
            c = starts[5]
            if visible[e, i + 1, 0]:
                row[c] = 1.0
                row[c + 1] = ranges[e, i + 1, 0] / range_max
                row[c + 2] = bearings[e, i + 1, 0] / math.pi
            row[c + 3] = 1.0 if visible[e, 0, i + 1] else 0.0
            t = 0
            cos, sin = math.cos(estimates[e, i, 2]), math.sin(estimates[e, i, 2])
            for j in range(n):
                if j == i:
                    continue
                c = starts[6] + 4 * t
                if visible[e, i + 1, j + 1]:
                    row[c] = 1.0
                    row[c + 1] = ranges[e, i + 1, j + 1] / range_max
                    row[c + 2] = bearings[e, i + 1, j + 1] / math.pi
                row[c + 3] = 1.0 if visible[e, j + 1, i + 1] else 0.0
                c = starts[7] + 5 * t
                dx = estimates[e, j, 0] - estimates[e, i, 0]
                dy = estimates[e, j, 1] - estimates[e, i, 1]
                relative_heading = estimates[e, j, 2] - estimates[e, i, 2]
                row[c] = (cos * dx + sin * dy) / diagonal
                row[c + 1] = (-sin * dx + cos * dy) / diagonal
                row[c + 2] = math.cos(relative_heading)
                row[c + 3] = math.sin(relative_heading)
                mate_std = math.sqrt(max(0.5 * (covariances[e, j, 0, 0] + covariances[e, j, 1, 1]), 0.0))
                row[c + 4] = mate_std / diagonal
                t += 1
            row[starts[8]] = last_actions[e, i, 0]
            row[starts[8] + 1] = last_actions[e, i, 1]
            for d in range(row.shape[0]):
                out[e, i, d] = min(max(row[d], low[d]), high[d])


if NUMBA_AVAILABLE:
    import numba

    fill_observations = numba.njit(cache=True)(fill_observations)
