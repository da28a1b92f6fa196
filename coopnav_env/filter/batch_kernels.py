"""numba kernels over the rows of many envs' filters at once (a :class:`~coopnav_env.filter.filter_bank.FilterBank`).

The per-filter kernels of :mod:`coopnav_env.filter.kernels` walk one env's terms
serially; these thread across rows (``prange``) and keep each row's arithmetic in
the order those kernels and :meth:`CooperativeLocalizer.step
<coopnav_env.filter.localization.CooperativeLocalizer.step>` use, so a row's
numbers do not depend on which other rows (envs) share the call nor on the
thread count. Nothing here draws random numbers.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from coopnav_env.backend import threaded_twin
from coopnav_env.filter import fast_math, kernels
from coopnav_env.filter.kernels import _LOG_2PI, _term_value, prange
from coopnav_env.filter.likelihood import _LOG_2PI as _LOG_2PI_NUMPY
from coopnav_env.filter.likelihood import MeasurementModel


@functools.lru_cache(maxsize=16)
def kernel_parameters(model: MeasurementModel) -> tuple[np.ndarray, int]:
    """The likelihood kernels' ``params`` array and ``kind`` for ``model`` (cached: callers must not write to it)."""
    params = np.array([
        model.range_sigma_m, model.bearing_sigma_rad, model.outlier_probability,
        -np.log(model.outlier_range_max_m) - _LOG_2PI_NUMPY, model.kappa_range, model.kappa_bearing, model.eta,
        model.min_error_range_m, model.min_error_bearing_rad,
    ])  # fmt: skip
    return params, kernels.KIND_PAPER if model.kind == "paper" else kernels.KIND_GAUSSIAN


def _add_group(
    pose: np.ndarray, k: int, end: int, anchors: np.ndarray, robot_observes: np.ndarray,
    measured_range: np.ndarray, measured_bearing: np.ndarray, var_r: np.ndarray, var_b: np.ndarray, norm: np.ndarray,
    params: np.ndarray, kind: int, pair_next: np.ndarray, acc: np.ndarray, buffers: np.ndarray,
) -> None:
    # acc (M,) += the log likelihood of a row's terms k .. end, term after term; the two directions of one
    # observation are added together first. Term-major, in loops over contiguous buffers that the compiler
    # vectorizes (fast_math's atan2 included). pose (3, M): the row's particles' x, y, heading;
    # buffers (4, M): directions, wrapped bearing errors, the pair's two values.
    n_particles = pose.shape[1]
    plain = kind == kernels.KIND_GAUSSIAN and params[2] <= 0.0  # the default: no outlier mixture, no logs
    xs, ys = pose[0], pose[1]
    direction, first, second = buffers[0], buffers[2], buffers[3]
    while k < end:
        pair = k + 1 < end and pair_next[k]
        ax, ay = anchors[k, 0], anchors[k, 1]
        for m in range(n_particles):
            direction[m] = fast_math.atan2(ay - ys[m], ax - xs[m])
        _term_values(pose, k, ax, ay, anchors, robot_observes, measured_range, measured_bearing, var_r, var_b,
                     norm, params, kind, plain, buffers, first)  # fmt: skip
        if pair:
            _term_values(pose, k + 1, ax, ay, anchors, robot_observes, measured_range, measured_bearing, var_r,
                         var_b, norm, params, kind, plain, buffers, second)  # fmt: skip
            for m in range(n_particles):
                acc[m] += first[m] + second[m]
            k += 2
        else:
            for m in range(n_particles):
                acc[m] += first[m]
            k += 1


def _term_values(
    pose: np.ndarray, k: int, ax: float, ay: float, anchors: np.ndarray, robot_observes: np.ndarray,
    measured_range: np.ndarray, measured_bearing: np.ndarray, var_r: np.ndarray, var_b: np.ndarray, norm: np.ndarray,
    params: np.ndarray, kind: int, plain: bool, buffers: np.ndarray, out: np.ndarray,
) -> None:
    # Term k's log likelihood at every particle of the row (pose (3, M)) into out (M,), given buffers[0] = the
    # directions to its anchor at (ax, ay).
    n_particles = pose.shape[1]
    xs, ys, headings = pose[0], pose[1], pose[2]
    direction, wrapped = buffers[0], buffers[1]
    observes, measured, reference = robot_observes[k], measured_range[k], measured_bearing[k]
    anchor_theta = anchors[k, 2]
    for m in range(n_particles):
        bearing = direction[m] - headings[m] if observes else direction[m] + math.pi - anchor_theta
        wrapped[m] = fast_math.wrap(reference - bearing)
    vr, vb, nk = var_r[k], var_b[k], norm[k]
    if plain:  # two loops, so that the plain one has no libm call in it
        for m in range(n_particles):
            dx = ax - xs[m]
            dy = ay - ys[m]
            error_r = measured - math.sqrt(dx * dx + dy * dy)
            out[m] = nk - 0.5 * (error_r * error_r / vr + wrapped[m] * wrapped[m] / vb)
    else:
        for m in range(n_particles):
            dx = ax - xs[m]
            dy = ay - ys[m]
            out[m] = _term_value(measured - math.sqrt(dx * dx + dy * dy), wrapped[m], vr, vb, nk, params, kind)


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
        first = np.zeros(n_particles)
        second = np.zeros(n_particles)
        buffers = np.empty((4, n_particles))
        pose = np.empty((3, n_particles))  # the row's particles, de-interleaved once for all its terms
        for m in range(n_particles):
            pose[0, m], pose[1, m], pose[2, m] = particles[b, m, 0], particles[b, m, 1], particles[b, m, 2]
        _add_group(pose, starts[r], splits[r], anchors, robot_observes, measured_range, measured_bearing, var_r,
                   var_b, norm, params, kind, pair_next, first, buffers)  # fmt: skip
        _add_group(pose, splits[r], starts[r + 1], anchors, robot_observes, measured_range, measured_bearing,
                   var_r, var_b, norm, params, kind, pair_next, second, buffers)  # fmt: skip
        for m in range(n_particles):
            out[b, m] = (0.0 + first[m]) + second[m]


def _add_and_normalize_rows(log_weights: np.ndarray, log_likelihood: np.ndarray, rows: np.ndarray, rejected: np.ndarray) -> None:
    # kernels.add_and_normalize for the listed rows, threaded: the same arithmetic per row.
    for r in prange(rows.shape[0]):
        b = rows[r]
        if not kernels._normalize_row(log_weights, b, log_likelihood[b]):
            rejected[b] += 1


def _sorted_runs(keys: np.ndarray, starts: np.ndarray, run_keys: np.ndarray, pair_next: np.ndarray) -> int:
    # keys (K,): where each run of equal keys starts (starts[:R], and starts[R] = K), its key (run_keys[:R]) and
    # whether entry k's successor has its key (pair_next); returns R, or -1 as soon as a key is below its predecessor.
    n_keys = keys.shape[0]
    count = 0
    for k in range(n_keys):
        if k > 0 and keys[k] < keys[k - 1]:
            return -1
        if k == 0 or keys[k] != keys[k - 1]:
            starts[count] = k
            run_keys[count] = keys[k]
            count += 1
        pair_next[k] = k + 1 < n_keys and keys[k + 1] == keys[k]
    starts[count] = n_keys
    return count


def sorted_runs(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The runs of equal entries of ``keys (K,)`` int64, when it is nondecreasing (else None), in one compiled call.

    Returns:
        ``bounds (R + 1,)``: run r is ``keys[bounds[r]:bounds[r + 1]]``; ``run_keys (R,)``: their keys;
        ``pair_next (K,)``: whether entry k and entry k + 1 share a key.
    """
    starts, run_keys = np.empty(len(keys) + 1, dtype=np.int64), np.empty(len(keys), dtype=np.int64)
    pair_next = np.empty(len(keys), dtype=np.bool_)
    count = _sorted_runs_kernel(keys, starts, run_keys, pair_next)
    return None if count < 0 else (starts[: count + 1], run_keys[:count], pair_next)


_sorted_runs_kernel: Any = _sorted_runs
_row_log_likelihood_serial: Any = _row_log_likelihood
_row_log_likelihood_parallel: Any = _row_log_likelihood
_add_and_normalize_rows_serial: Any = _add_and_normalize_rows
_add_and_normalize_rows_parallel: Any = _add_and_normalize_rows
if kernels.AVAILABLE:  # the njit dispatchers replace the plain functions (the plain ones serve without numba)
    import numba

    # error_model="numpy" (divisions free of side effects): the particle loops vectorize (see kernels).
    _add_group = numba.njit(cache=True, inline="always", error_model="numpy")(_add_group)
    _term_values = numba.njit(cache=True, inline="always", error_model="numpy")(_term_values)
    _sorted_runs_kernel = numba.njit(cache=True)(_sorted_runs)
    _row_log_likelihood_serial = numba.njit(cache=True, error_model="numpy")(_row_log_likelihood)
    _row_log_likelihood_parallel = numba.njit(cache=True, parallel=True, error_model="numpy")(threaded_twin(_row_log_likelihood))
    _add_and_normalize_rows_serial = numba.njit(cache=True, error_model="numpy")(_add_and_normalize_rows)
    _add_and_normalize_rows_parallel = numba.njit(cache=True, parallel=True, error_model="numpy")(
        threaded_twin(_add_and_normalize_rows)
    )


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
