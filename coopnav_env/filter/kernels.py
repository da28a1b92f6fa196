"""numba kernels for the particle filter's hot loops, fused over particles.

Each kernel does in one pass what the numpy reference functions in
``kinematics``, ``likelihood`` and ``particle_filter`` do in several array
passes; tests check both agree. The per-particle sin, cos, tan, atan2, exp and
angle wrap come from :mod:`.fast_math` (branch-free, so the particle loops
vectorize), which agree with NumPy's to ~1e-13 but not to the last bit: the two
backends' numbers agree to rounding, not bit for bit. Random draws use the caller's
``np.random.Generator`` in the same order as the numpy code (numba's Generator
reproduces NumPy's stream), so both backends follow one random sequence.

``AVAILABLE`` is False when numba cannot be imported; callers then use numpy.
"""

from __future__ import annotations

import math

import numpy as np

from coopnav_env.backend import threaded_twin
from coopnav_env.filter import fast_math

try:
    import numba

    AVAILABLE = True
    prange = numba.prange
except ImportError:  # pragma: no cover - numba is a core dependency; this keeps numpy usable without it
    AVAILABLE = False
    prange = range  # type: ignore[assignment,misc]

# Rows x particles from which the ``*_parallel`` kernels (rows threaded with prange) pay off. They
# draw nothing at random and rows are independent, so results do not depend on the thread count.
PARALLEL_MIN_PARTICLES = 16384

_LOG_2PI = math.log(2.0 * math.pi)
_LOG_2 = math.log(2.0)

YAW_FROM_STEERING = 0  # bicycle: yaw rate = v tan(u1) / l
YAW_FROM_RATE = 1  # unicycle: yaw rate = u1

KIND_GAUSSIAN = 0
KIND_PAPER = 1


def _wrap(angle: float) -> float:
    # fast_math.wrap: NumPy's wrap_angle bits wherever pi - angle is in [-2 pi, 4 pi), branch-free.
    return fast_math.wrap(angle)


def _predict(
    particles: np.ndarray,
    controls: np.ndarray,
    control_std: np.ndarray,
    noise: np.ndarray,
    speed_scale: np.ndarray,
    scale_gain: np.ndarray,
    yaw_mode: int,
    wheelbase: float,
    dt: float,
    second_limit: float,
) -> None:
    # noise (B, M, 2): standard normals drawn by the caller from each filter's generator (bulk
    # draws give the stream per-particle draws would, and leave the threaded rows free of RNG state).
    # speed_scale (B, M), scale_gain (B,): each particle's speed scale, folded into its speed draw as
    # particle_filter.fold_speed_scale does (speed_scale (0, 0): none). second_limit: |u1| is clipped to it
    # (the steering stop; math.inf for none).
    for b in prange(particles.shape[0]):
        _advance_row(particles, b, controls, control_std, noise, speed_scale, scale_gain, b, yaw_mode, wheelbase, dt,
                     second_limit)  # fmt: skip


def _predict_rows_drawn(
    particles: np.ndarray,
    rows: np.ndarray,
    controls: np.ndarray,
    control_std: np.ndarray,
    rng: np.random.Generator,
    yaw_mode: int,
    wheelbase: float,
    dt: float,
    second_limit: float,
) -> None:
    # _predict_rows drawing its noise from ``rng`` in the order of rng.standard_normal((R, M, 2)) (numba's
    # Generator reproduces NumPy's stream): same bits, without the noise array and its allocation.
    for r in range(rows.shape[0]):
        b = rows[r]
        for m in range(particles.shape[1]):
            speed = controls[r, 0] + control_std[r, 0] * rng.standard_normal()
            second = controls[r, 1] + control_std[r, 1] * rng.standard_normal()
            _advance(particles, b, m, speed, second, yaw_mode, wheelbase, dt, second_limit)


def _advance_row(
    particles: np.ndarray,
    b: int,
    controls: np.ndarray,
    control_std: np.ndarray,
    noise: np.ndarray,
    speed_scale: np.ndarray,
    scale_gain: np.ndarray,
    r: int,
    yaw_mode: int,
    wheelbase: float,
    dt: float,
    second_limit: float,
) -> None:
    # Filter b's particles under input row r of controls, control_std, noise and the speed scales (see _predict):
    # _advance's arithmetic in three passes over contiguous row buffers. The compiler vectorizes fast_math's
    # polynomials only on contiguous operands (read from the interleaved noise or particles they stay scalar).
    n_particles = particles.shape[1]
    buffers = np.empty((5, n_particles))
    speed, second, theta, dx, dy = buffers[0], buffers[1], buffers[2], buffers[3], buffers[4]
    if speed_scale.shape[0] > 0:  # two loops, not a select: speed_scale (0, 0) must not be read
        for m in range(n_particles):
            speed[m] = controls[r, 0] + control_std[r, 0] * (noise[r, m, 0] + (speed_scale[r, m] - 1.0) * scale_gain[r])
    else:
        for m in range(n_particles):
            speed[m] = controls[r, 0] + control_std[r, 0] * noise[r, m, 0]
    for m in range(n_particles):
        second[m] = controls[r, 1] + control_std[r, 1] * noise[r, m, 1]
        theta[m] = particles[b, m, 2]
    # _arc's two cases apart: the series for every particle first, then sin(h) / h only where |h| >= 0.05
    # (rare: a fast, sharp turn), so the loop does not evaluate a sine it discards. second then holds h, dx the chord.
    turn, chord = second, dx
    wide = 0
    for m in range(n_particles):
        half = _half_turn(speed[m], second[m], yaw_mode, wheelbase, dt, second_limit)
        turn[m] = half
        chord[m] = speed[m] * dt * _sinc_series(half)
        wide += not abs(half) < 0.05
    if wide:
        for m in range(n_particles):
            if not abs(turn[m]) < 0.05:
                chord[m] = speed[m] * dt * (fast_math.sin(turn[m]) / turn[m])
    for m in range(n_particles):
        sin_heading, cos_heading = fast_math.sin_cos(theta[m] + turn[m])
        length = chord[m]
        dx[m], dy[m] = length * cos_heading, length * sin_heading
        theta[m] = fast_math.wrap(theta[m] + 2.0 * turn[m])
    for m in range(n_particles):
        particles[b, m, 0] += dx[m]
        particles[b, m, 1] += dy[m]
        particles[b, m, 2] = theta[m]


def _half_turn(speed: float, second: float, yaw_mode: int, wheelbase: float, dt: float, second_limit: float) -> float:
    # Half the heading change [rad] of one particle's step under noisy inputs (speed, second), second clipped.
    second = min(max(second, -second_limit), second_limit)
    yaw_rate = speed * fast_math.tan(second) / wheelbase if yaw_mode == YAW_FROM_STEERING else second
    return 0.5 * yaw_rate * dt


def _sinc_series(half: float) -> float:
    # sin(h)/h by its Taylor series, exact to 1e-12 for |h| < 0.05.
    h2 = half * half
    return 1.0 - h2 / 6.0 * (1.0 - h2 / 20.0)


def _arc(speed: float, second: float, yaw_mode: int, wheelbase: float, dt: float, second_limit: float) -> tuple[float, float]:
    # Half the heading change [rad] and the chord [m] of one particle's exact arc under noisy inputs (speed, second).
    # fast_math's branch-free functions instead of libm's, so that the particle loops around this vectorize.
    half = _half_turn(speed, second, yaw_mode, wheelbase, dt, second_limit)
    sinc = _sinc_series(half) if abs(half) < 0.05 else fast_math.sin(half) / half
    return half, speed * dt * sinc


def _advance(
    particles: np.ndarray,
    b: int,
    m: int,
    speed: float,
    second: float,
    yaw_mode: int,
    wheelbase: float,
    dt: float,
    second_limit: float,
) -> None:
    # One particle's exact arc under its noisy inputs (speed, second): _advance_row's arithmetic for one particle.
    half, chord = _arc(speed, second, yaw_mode, wheelbase, dt, second_limit)
    theta = particles[b, m, 2]
    sin_heading, cos_heading = fast_math.sin_cos(theta + half)
    particles[b, m, 0] += chord * cos_heading
    particles[b, m, 1] += chord * sin_heading
    particles[b, m, 2] = fast_math.wrap(theta + 2.0 * half)


def _term_value(
    range_error: float, bearing_error: float, var_r: float, var_b: float, norm: float, params: np.ndarray, kind: int
) -> float:
    # params: sigma_r, sigma_b, outlier_p, log_uniform, kappa_r, kappa_b, eta, min_err_r, min_err_b.
    log_inlier, log_outlier = _mixture_logs(params)
    return _term_log_value(range_error, bearing_error, var_r, var_b, norm, params, kind, log_inlier, log_outlier)


def _term_log_value(
    range_error: float,
    bearing_error: float,
    var_r: float,
    var_b: float,
    norm: float,
    params: np.ndarray,
    kind: int,
    log_inlier: float,
    log_outlier: float,
) -> float:
    # _term_value with log_inlier = log(1 - outlier_p), log_outlier = log(outlier_p) + log_uniform given (worked out
    # once per kernel call instead of per particle).
    if kind == KIND_PAPER:
        return (
            math.log(params[6])
            - math.log(params[4] * max(abs(range_error), params[7]))
            - math.log(params[5] * max(abs(bearing_error), params[8]))
        )
    value = norm - 0.5 * (range_error * range_error / var_r + bearing_error * bearing_error / var_b)
    if params[2] > 0.0:
        # log(e^inlier + e^outlier) about the larger one, whose exp(0) = 1 needs no call: same bits, one exp fewer.
        inlier = log_inlier + value
        if inlier >= log_outlier:
            value = inlier + math.log(1.0 + math.exp(log_outlier - inlier))
        else:
            value = log_outlier + math.log(math.exp(inlier - log_outlier) + 1.0)
    return value


def _geometry(particles: np.ndarray, b: int, m: int, ax: float, ay: float) -> tuple[float, float]:
    # Direction [rad] and distance [m] from particle (b, m) to the anchor position (ax, ay).
    dx = ax - particles[b, m, 0]
    dy = ay - particles[b, m, 1]
    return fast_math.atan2(dy, dx), math.sqrt(dx * dx + dy * dy)


def _bearing(direction: float, theta: float, anchor_theta: float, robot_observes: bool) -> float:
    # The simulated bearing [rad] (unwrapped): in the particle's frame, or in the anchor's (the anchor observes).
    return direction - theta if robot_observes else direction + math.pi - anchor_theta


def _variances(params: np.ndarray, extra_range_var: float, extra_bearing_var: float) -> tuple[float, float, float]:
    # A term's range [m^2] and bearing [rad^2] variance and the log normalizer of its Gaussian.
    var_r = params[0] * params[0] + extra_range_var
    var_b = params[1] * params[1] + extra_bearing_var
    return var_r, var_b, -0.5 * (math.log(var_r) + math.log(var_b)) - _LOG_2PI


def _mixture_logs(params: np.ndarray) -> tuple[float, float]:
    # (log(1 - outlier_p), log(outlier_p) + log_uniform) of the Gaussian-uniform mixture; unused when outlier_p = 0.
    outlier_p = params[2]
    if outlier_p <= 0.0:
        return 0.0, 0.0
    return math.log1p(-outlier_p), math.log(outlier_p) + params[3]


def _accumulate_log_likelihood(
    particles: np.ndarray,
    robot_index: np.ndarray,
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
    # anchors (K, A, 3): A = 1 (one anchor pose per term) or A = M (one per particle, a teammate's drawn particle).
    n_terms, n_particles = robot_index.shape[0], particles.shape[1]
    per_particle = anchors.shape[1] > 1
    log_inlier, log_outlier = _mixture_logs(params)
    k = 0
    while k < n_terms:
        b = robot_index[k]
        # Both directions of one observation (eq. 14) share the geometry: evaluate them in one pass.
        pair = k + 1 < n_terms and pair_next[k]
        last = k + 1 if pair else k
        var_r0, var_b0, norm0 = _variances(params, extra_range_var[k], extra_bearing_var[k])
        var_r1, var_b1, norm1 = _variances(params, extra_range_var[last], extra_bearing_var[last])
        for m in range(n_particles):
            a = m if per_particle else 0
            direction, distance = _geometry(particles, b, m, anchors[k, a, 0], anchors[k, a, 1])
            bearing = _bearing(direction, particles[b, m, 2], anchors[k, a, 2], robot_observes[k])
            error_b, error_r = _wrap(measured_bearing[k] - bearing), measured_range[k] - distance
            value = _term_log_value(error_r, error_b, var_r0, var_b0, norm0, params, kind, log_inlier, log_outlier)
            if pair:
                bearing = _bearing(direction, particles[b, m, 2], anchors[k, a, 2], robot_observes[last])
                error_b, error_r = _wrap(measured_bearing[last] - bearing), measured_range[last] - distance
                value += _term_log_value(error_r, error_b, var_r1, var_b1, norm1, params, kind, log_inlier, log_outlier)
            out[b, m] += value
        k = last + 1


def _add_and_normalize(log_weights: np.ndarray, log_likelihood: np.ndarray, mask: np.ndarray, rejected: np.ndarray) -> None:
    # Rows whose every particle becomes impossible keep their weights and are counted.
    for b in range(log_weights.shape[0]):
        if mask[b] and not _normalize_row(log_weights, b, log_likelihood[b]):
            rejected[b] += 1


def _normalize_row(log_weights: np.ndarray, b: int, log_likelihood: np.ndarray) -> bool:
    # log_weights[b] += log_likelihood (M,), renormalized; False (row untouched) when every particle is impossible.
    n_particles = log_weights.shape[1]
    peak = -math.inf
    for m in range(n_particles):
        value = log_weights[b, m] + log_likelihood[m]
        if value > peak:
            peak = value
    if not math.isfinite(peak):
        return False
    # The exponentials in a loop of their own (vectorized, fast_math's exp), then summed in order.
    scaled = np.empty(n_particles)
    for m in range(n_particles):
        scaled[m] = fast_math.exp(log_weights[b, m] + log_likelihood[m] - peak)
    total = 0.0
    for m in range(n_particles):
        total += scaled[m]
    shift = peak + math.log(total)
    for m in range(n_particles):
        log_weights[b, m] = log_weights[b, m] + log_likelihood[m] - shift
    return True


def _term_row(
    particles: np.ndarray, b: int, anchors: np.ndarray, k: int, observes: np.ndarray, measured_range: np.ndarray,
    measured_bearing: np.ndarray, extra_range_var: np.ndarray, extra_bearing_var: np.ndarray, params: np.ndarray,
    log_inlier: float, log_outlier: float, out: np.ndarray,
) -> None:
    # The Gaussian-mixture log likelihood of term k over filter b's particles, into out (M,).
    var_r, var_b, norm = _variances(params, extra_range_var[k], extra_bearing_var[k])
    for m in range(particles.shape[1]):
        direction, distance = _geometry(particles, b, m, anchors[k, 0], anchors[k, 1])
        error_b = _wrap(measured_bearing[k] - _bearing(direction, particles[b, m, 2], anchors[k, 2], observes[k]))
        out[m] = _term_log_value(
            measured_range[k] - distance, error_b, var_r, var_b, norm, params, KIND_GAUSSIAN, log_inlier, log_outlier
        )


def logaddexp(x: float, y: float) -> float:
    # np.logaddexp's formula on two floats, for the same bits (libm's exp and log1p, as numpy's loop calls them).
    if x == y:
        return x + _LOG_2
    tmp = x - y
    if tmp > 0:
        return x + math.log1p(math.exp(-tmp))
    if tmp <= 0:
        return y + math.log1p(math.exp(tmp))
    return tmp


def _weighted_pose_mean(particles: np.ndarray, weights: np.ndarray, min_weight: float, mean: np.ndarray, cov: np.ndarray) -> None:
    for b in prange(particles.shape[0]):
        _pose_mean_row(particles, b, weights, b, min_weight, mean, cov, b)


def _weighted_pose_mean_rows(
    particles: np.ndarray, weights: np.ndarray, rows: np.ndarray, min_weight: float, mean: np.ndarray, cov: np.ndarray
) -> None:
    # weighted_pose_mean of the filters rows (R,) under weights (R, M), into mean (R, 3), cov (R, 3, 3): no copy.
    for r in range(rows.shape[0]):
        _pose_mean_row(particles, rows[r], weights, r, min_weight, mean, cov, r)


def _pose_mean_row(
    particles: np.ndarray, b: int, weights: np.ndarray, r: int, min_weight: float, mean: np.ndarray, cov: np.ndarray, out: int
) -> None:
    # Filter b's estimate under the weights of row r, into mean[out], cov[out]. Everything per particle (sines,
    # cosines, wrapped residuals, offsets, weights over their total) in loops of their own over contiguous buffers
    # (vectorized); the loops that remain are the sums, in order, as their chains of additions allow.
    n_particles = particles.shape[1]
    buffers = np.empty((6, n_particles))
    xs, ys, heading, sines, cosines, share = buffers[0], buffers[1], buffers[2], buffers[3], buffers[4], buffers[5]
    for m in range(n_particles):
        xs[m], ys[m], heading[m] = particles[b, m, 0], particles[b, m, 1], particles[b, m, 2]
    for m in range(n_particles):
        sines[m], cosines[m] = fast_math.sin_cos(heading[m])
    row = weights[r]
    total = 0.0
    for m in range(n_particles):
        if row[m] > min_weight:
            total += row[m]
    # Eq. 4 keeps the weights above w_min; when none is above, every particle counts (weights sum to 1).
    threshold = min_weight if total > 0.0 else -1.0
    if total <= 0.0:
        total = 1.0
    sx = sy = ss = sc = 0.0
    for m in range(n_particles):
        w = row[m]
        if w > threshold:
            sx += w * xs[m]
            sy += w * ys[m]
            ss += w * sines[m]
            sc += w * cosines[m]
    mx, my, mtheta = sx / total, sy / total, math.atan2(ss, sc)
    mean[out, 0], mean[out, 1], mean[out, 2] = mx, my, mtheta
    for m in range(n_particles):  # the residuals over the positions' and sines' buffers, the weights' shares
        xs[m] = xs[m] - mx
        ys[m] = ys[m] - my
        sines[m] = fast_math.wrap(heading[m] - mtheta)
        share[m] = row[m] / total
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for m in range(n_particles):
        if row[m] > threshold:
            w, r0, r1, r2 = share[m], xs[m], ys[m], sines[m]
            c00 += w * r0 * r0
            c01 += w * r0 * r1
            c02 += w * r0 * r2
            c11 += w * r1 * r1
            c12 += w * r1 * r2
            c22 += w * r2 * r2
    cov[out, 0, 0], cov[out, 0, 1], cov[out, 0, 2] = c00, c01, c02
    cov[out, 1, 0], cov[out, 1, 1], cov[out, 1, 2] = c01, c11, c12
    cov[out, 2, 0], cov[out, 2, 1], cov[out, 2, 2] = c02, c12, c22


def _predict_estimate(
    particles: np.ndarray, weights: np.ndarray, rows: np.ndarray, controls: np.ndarray, control_std: np.ndarray,
    rng: np.random.Generator, yaw_mode: int, wheelbase: float, dt: float, second_limit: float, min_weight: float,
    mean: np.ndarray, cov: np.ndarray,
) -> None:
    # predict_rows_drawn then weighted_pose_mean of every filter: one call per estimate instant (weights: exp of
    # the log weights, which a predict leaves alone). Flat arguments: numba types a tuple in Python, per call.
    predict_rows_drawn(particles, rows, controls, control_std, rng, yaw_mode, wheelbase, dt, second_limit)
    weighted_pose_mean(particles, weights, min_weight, mean, cov)


# The plain function, for Python callers (a dispatcher's call costs more than its arithmetic here).
logaddexp_python = logaddexp

# The njit dispatchers replace the plain functions; mypy sees the plain signatures.
if AVAILABLE:
    # error_model="numpy": a float division by zero gives inf or NaN instead of raising, so a division is free of
    # side effects and the particle loops around fast_math's functions can vectorize. No fast-math flags.
    _wrap = numba.njit(cache=True, inline="always", error_model="numpy")(_wrap)
    _term_log_value = numba.njit(cache=True, inline="always", error_model="numpy")(_term_log_value)
    _term_value = numba.njit(cache=True, inline="always", error_model="numpy")(_term_value)
    _mixture_logs = numba.njit(cache=True, inline="always", error_model="numpy")(_mixture_logs)
    _geometry = numba.njit(cache=True, inline="always", error_model="numpy")(_geometry)
    _variances = numba.njit(cache=True, inline="always", error_model="numpy")(_variances)
    _bearing = numba.njit(cache=True, inline="always", error_model="numpy")(_bearing)
    _half_turn = numba.njit(cache=True, inline="always", error_model="numpy")(_half_turn)
    _sinc_series = numba.njit(cache=True, inline="always", error_model="numpy")(_sinc_series)
    _arc = numba.njit(cache=True, inline="always", error_model="numpy")(_arc)
    _advance = numba.njit(cache=True, inline="always", error_model="numpy")(_advance)
    _advance_row = numba.njit(cache=True, inline="always", error_model="numpy")(_advance_row)
    predict = numba.njit(cache=True, error_model="numpy")(_predict)
    predict_rows_drawn = numba.njit(cache=True, error_model="numpy")(_predict_rows_drawn)
    predict_parallel = numba.njit(cache=True, parallel=True, error_model="numpy")(threaded_twin(_predict))  # its own cache file
    accumulate_log_likelihood = numba.njit(cache=True, error_model="numpy")(_accumulate_log_likelihood)
    _pose_mean_row = numba.njit(cache=True, inline="always", error_model="numpy")(_pose_mean_row)
    weighted_pose_mean = numba.njit(cache=True, error_model="numpy")(_weighted_pose_mean)
    weighted_pose_mean_rows = numba.njit(cache=True, error_model="numpy")(_weighted_pose_mean_rows)
    weighted_pose_mean_parallel = numba.njit(cache=True, parallel=True, error_model="numpy")(threaded_twin(_weighted_pose_mean))
    _normalize_row = numba.njit(cache=True, inline="always", error_model="numpy")(_normalize_row)
    _term_row = numba.njit(cache=True, inline="always", error_model="numpy")(_term_row)
    logaddexp = numba.njit(cache=True, error_model="numpy")(logaddexp)
    add_and_normalize = numba.njit(cache=True, error_model="numpy")(_add_and_normalize)
    predict_estimate = numba.njit(cache=True, error_model="numpy")(_predict_estimate)
else:  # pragma: no cover
    weighted_pose_mean_rows = _weighted_pose_mean_rows  # type: ignore[assignment]
    predict = predict_parallel = _predict  # type: ignore[assignment]
    predict_rows_drawn = _predict_rows_drawn  # type: ignore[assignment]
    accumulate_log_likelihood = _accumulate_log_likelihood  # type: ignore[assignment]
    weighted_pose_mean = weighted_pose_mean_parallel = _weighted_pose_mean  # type: ignore[assignment]
    add_and_normalize = _add_and_normalize  # type: ignore[assignment]
    predict_estimate = _predict_estimate  # type: ignore[assignment]
