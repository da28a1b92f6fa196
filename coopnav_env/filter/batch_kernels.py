"""numba kernels over the rows of many envs' filters at once (a :class:`~coopnav_env.filter.filter_bank.FilterBank`).

The per-filter kernels of :mod:`coopnav_env.filter.kernels` walk one env's terms
serially; these thread across rows (``prange``) and keep each row's arithmetic in
the order those kernels and :meth:`CooperativeLocalizer.step
<coopnav_env.filter.localization.CooperativeLocalizer.step>` use, so a row's
numbers do not depend on which other rows (envs) share the call nor on the
thread count. Nothing here draws random numbers.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from coopnav_env.backend import threaded_twin
from coopnav_env.filter import kernels
from coopnav_env.filter.kernels import _LOG_2PI, _term_value, _wrap, prange
from coopnav_env.filter.likelihood import _LOG_2PI as _LOG_2PI_NUMPY
from coopnav_env.filter.likelihood import MeasurementModel


def kernel_parameters(model: MeasurementModel) -> tuple[np.ndarray, int]:
    """The likelihood kernels' ``params`` array and ``kind`` for ``model``."""
    params = np.array([
        model.range_sigma_m, model.bearing_sigma_rad, model.outlier_probability,
        -np.log(model.outlier_range_max_m) - _LOG_2PI_NUMPY, model.kappa_range, model.kappa_bearing, model.eta,
        model.min_error_range_m, model.min_error_bearing_rad,
    ])  # fmt: skip
    return params, kernels.KIND_PAPER if model.kind == "paper" else kernels.KIND_GAUSSIAN


def _group_sum(
    px: float, py: float, ptheta: float, k: int, end: int, anchors: np.ndarray, robot_observes: np.ndarray,
    measured_range: np.ndarray, measured_bearing: np.ndarray, var_r: np.ndarray, var_b: np.ndarray, norm: np.ndarray,
    params: np.ndarray, kind: int, pair_next: np.ndarray,
) -> float:
    # Terms k .. end at one particle, in order; the two directions of one observation are added together first.
    total = 0.0
    while k < end:
        pair = k + 1 < end and pair_next[k]
        dx = anchors[k, 0] - px
        dy = anchors[k, 1] - py
        direction = math.atan2(dy, dx)
        distance = math.sqrt(dx * dx + dy * dy)
        bearing = direction - ptheta if robot_observes[k] else direction + math.pi - anchors[k, 2]
        value = _term_value(
            measured_range[k] - distance, _wrap(measured_bearing[k] - bearing), var_r[k], var_b[k], norm[k], params, kind
        )
        if pair:
            k += 1
            bearing = direction - ptheta if robot_observes[k] else direction + math.pi - anchors[k, 2]
            value += _term_value(
                measured_range[k] - distance, _wrap(measured_bearing[k] - bearing), var_r[k], var_b[k], norm[k], params, kind
            )
        total += value
        k += 1
    return total


def _row_log_likelihood(
    particles: np.ndarray,
    rows: np.ndarray,
    starts: np.ndarray,
    splits: np.ndarray,
    anchors: np.ndarray,
    robot_observes: np.ndarray,
    measured_range: np.ndarray,
    measured_bearing: np.ndarray,
    extra_range_var: np.ndarray,
    extra_bearing_var: np.ndarray,
    params: np.ndarray,
    kind: int,
    pair_next: np.ndarray,
    out: np.ndarray,
) -> None:
    # Row rows[r] owns terms starts[r] .. starts[r + 1]: the first group (teammate terms) up to splits[r],
    # then the second (beacon terms). out = (0 + first sum) + second sum: the localizer's order of additions.
    n_terms, n_particles = anchors.shape[0], particles.shape[1]
    sigma_r, sigma_b = params[0], params[1]
    var_r = np.empty(n_terms)
    var_b = np.empty(n_terms)
    norm = np.empty(n_terms)
    for k in range(n_terms):
        var_r[k] = sigma_r * sigma_r + extra_range_var[k]
        var_b[k] = sigma_b * sigma_b + extra_bearing_var[k]
        norm[k] = -0.5 * (math.log(var_r[k]) + math.log(var_b[k])) - _LOG_2PI
    for r in prange(rows.shape[0]):
        b = rows[r]
        for m in range(n_particles):
            px, py, ptheta = particles[b, m, 0], particles[b, m, 1], particles[b, m, 2]
            first = _group_sum(px, py, ptheta, starts[r], splits[r], anchors, robot_observes, measured_range,
                               measured_bearing, var_r, var_b, norm, params, kind, pair_next)  # fmt: skip
            second = _group_sum(px, py, ptheta, splits[r], starts[r + 1], anchors, robot_observes, measured_range,
                                measured_bearing, var_r, var_b, norm, params, kind, pair_next)  # fmt: skip
            out[b, m] = (0.0 + first) + second


def _add_and_normalize_rows(log_weights: np.ndarray, log_likelihood: np.ndarray, rows: np.ndarray, rejected: np.ndarray) -> None:
    # kernels.add_and_normalize for the listed rows, threaded: the same arithmetic per row.
    n_particles = log_weights.shape[1]
    for r in prange(rows.shape[0]):
        b = rows[r]
        peak = -math.inf
        for m in range(n_particles):
            value = log_weights[b, m] + log_likelihood[b, m]
            if value > peak:
                peak = value
        if not math.isfinite(peak):
            rejected[b] += 1
            continue
        total = 0.0
        for m in range(n_particles):
            total += math.exp(log_weights[b, m] + log_likelihood[b, m] - peak)
        shift = peak + math.log(total)
        for m in range(n_particles):
            log_weights[b, m] = log_weights[b, m] + log_likelihood[b, m] - shift


_row_log_likelihood_serial: Any = _row_log_likelihood
_row_log_likelihood_parallel: Any = _row_log_likelihood
_add_and_normalize_rows_serial: Any = _add_and_normalize_rows
_add_and_normalize_rows_parallel: Any = _add_and_normalize_rows
if kernels.AVAILABLE:  # the njit dispatchers replace the plain functions (the plain ones serve without numba)
    import numba

    _group_sum = numba.njit(cache=True, inline="always")(_group_sum)
    _row_log_likelihood_serial = numba.njit(cache=True)(_row_log_likelihood)
    _row_log_likelihood_parallel = numba.njit(cache=True, parallel=True)(threaded_twin(_row_log_likelihood))
    _add_and_normalize_rows_serial = numba.njit(cache=True)(_add_and_normalize_rows)
    _add_and_normalize_rows_parallel = numba.njit(cache=True, parallel=True)(threaded_twin(_add_and_normalize_rows))


def _threaded(n_rows: int, n_particles: int) -> bool:
    # Below this size a thread pool's start costs more than it saves (kernels.PARALLEL_MIN_PARTICLES).
    return n_rows * n_particles >= kernels.PARALLEL_MIN_PARTICLES


def row_log_likelihood(particles: np.ndarray, rows: np.ndarray, *args: Any) -> None:
    """Log likelihood of each listed row's terms, written to ``out[rows]`` (the last argument); see ``_row_log_likelihood``."""
    kernel = _row_log_likelihood_parallel if _threaded(len(rows), particles.shape[1]) else _row_log_likelihood_serial
    kernel(particles, rows, *args)


def add_and_normalize_rows(log_weights: np.ndarray, log_likelihood: np.ndarray, rows: np.ndarray, rejected: np.ndarray) -> None:
    """``kernels.add_and_normalize`` of the listed ``rows`` (a row whose every particle became impossible is counted)."""
    kernel = _add_and_normalize_rows_parallel if _threaded(len(rows), log_weights.shape[1]) else _add_and_normalize_rows_serial
    kernel(log_weights, log_likelihood, rows, rejected)
