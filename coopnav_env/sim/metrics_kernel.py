"""The numba kernel of the infos' ground-truth metrics: E envs' NEES and heading errors in one pass.

:meth:`coopnav_env.sim.engine.BatchEngine.info_arrays` reports, per robot, the normalized
estimation error squared ``NEES = r' (P + 1e-9 I)^-1 r`` of the residual ``r = true pose -
estimate`` (heading wrapped) and ``|wrap(estimate heading - true heading)|`` [rad]. The numpy
path (the reference and the fallback) takes a batched LAPACK solve and several array passes; here
one loop does both per robot. The headings wrap as ``wrap_angle`` does (``fast_math.wrap``: its bits
for these differences); the 3 x 3 solve is Gaussian elimination with partial pivoting, so the NEES
agrees with LAPACK's to rounding, not to the bit. These are metrics: nothing a policy sees or
the filter uses comes from them.
"""

from __future__ import annotations

import math

import numpy as np

from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.filter import fast_math


def _solve_quadratic_form(matrix: np.ndarray, vector: np.ndarray) -> float:
    # v' A^-1 v for a 3 x 3 A (copied), by elimination with partial pivoting: x = A^-1 v, then v . x.
    a = matrix.copy()
    b = vector.copy()
    for column in range(3):
        pivot = column
        for row in range(column + 1, 3):
            if abs(a[row, column]) > abs(a[pivot, column]):
                pivot = row
        if pivot != column:
            for k in range(3):
                a[column, k], a[pivot, k] = a[pivot, k], a[column, k]
            b[column], b[pivot] = b[pivot], b[column]
        for row in range(column + 1, 3):
            factor = a[row, column] / a[column, column]
            for k in range(column, 3):
                a[row, k] -= factor * a[column, k]
            b[row] -= factor * b[column]
    solution = np.empty(3)
    for row in range(2, -1, -1):
        total = b[row]
        for k in range(row + 1, 3):
            total -= a[row, k] * solution[k]
        solution[row] = total / a[row, row]
    return vector[0] * solution[0] + vector[1] * solution[1] + vector[2] * solution[2]


def fill_metrics(
    poses: np.ndarray, estimates: np.ndarray, covariances: np.ndarray, jitter: float, nees: np.ndarray,
    heading_error: np.ndarray,
) -> None:
    """``nees`` and ``heading_error`` ``(E, N)`` of true ``poses`` and ``estimates`` ``(E, N, 3)``, ``covariances (E, N, 3, 3)``.

    ``jitter`` [-] is added to each covariance's diagonal (a collapsed cloud stays invertible).
    """
    residual, matrix = np.empty(3), np.empty((3, 3))
    for e in range(poses.shape[0]):
        for i in range(poses.shape[1]):
            residual[0] = poses[e, i, 0] - estimates[e, i, 0]
            residual[1] = poses[e, i, 1] - estimates[e, i, 1]
            residual[2] = fast_math.wrap(poses[e, i, 2] - estimates[e, i, 2])
            for a in range(3):
                for b in range(3):
                    matrix[a, b] = covariances[e, i, a, b] + (jitter if a == b else 0.0)
            nees[e, i] = _solve_quadratic_form(matrix, residual)
            heading_error[e, i] = math.fabs(fast_math.wrap(estimates[e, i, 2] - poses[e, i, 2]))


if NUMBA_AVAILABLE:
    import numba

    _solve_quadratic_form = numba.njit(cache=True)(_solve_quadratic_form)
    fill_metrics = numba.njit(cache=True)(fill_metrics)
