"""Recovery from a lost belief: poses drawn from the beacon's detections replace particles.

With no map there is nothing to draw uniform poses from, but the beacon fixes the position
(beacon sees robot) and the heading (robot sees beacon): sensor resetting.

When is a belief lost? The default trigger, :class:`InnovationMonitor` (the ``consistent``
preset's since round 18), asks whether this step's beacon measurements are possible under the
belief at all: their normalized innovation squared against the belief's predicted measurement
distribution (:func:`beacon_innovation_nis`), a chi-square test that does not depend on the
range; a few failures in a row declare the belief lost.

The other, :class:`LikelihoodMonitor`, is augmented MCL (Thrun, Burgard & Fox, *Probabilistic
Robotics*, table 8.3): a slow and a fast running average of the measurement likelihood per robot;
when the fast one falls below the slow one, a fraction ``1 - w_fast / w_slow`` of the particles
is replaced. The two averages move with the geometry as well as with a lost belief (a beacon
term's density falls with the range; a teammate term's is lower than a beacon term's), so the
share they ask for is seldom zero (docs/experiments.md, round 17).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter import fast_math, kernels
from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.filter.likelihood import simulated_range_bearing
from coopnav_env.filter.measurements import BEACON, Detections


class LikelihoodMonitor:
    """Slow and fast running averages of each robot's per-term measurement likelihood.

    Args:
        n_robots: team size.
        alpha_slow: rate of the slow average (0 < alpha_slow < alpha_fast <= 1).
        alpha_fast: rate of the fast average.
    """

    def __init__(self, n_robots: int, alpha_slow: float, alpha_fast: float) -> None:
        if not 0 < alpha_slow < alpha_fast <= 1:
            raise ValueError(f"need 0 < alpha_slow < alpha_fast <= 1, got {alpha_slow}, {alpha_fast}")
        self.alpha_slow, self.alpha_fast = alpha_slow, alpha_fast
        self.log_slow = np.full(n_robots, np.nan)
        self.log_fast = np.full(n_robots, np.nan)
        # log(1 - a), log(a) of the slow, then the fast average (a kernel may update the averages with them).
        self.rates = np.array([np.log1p(-alpha_slow), np.log(alpha_slow), np.log1p(-alpha_fast), np.log(alpha_fast)])
        self._averages = [(self.log_slow, *self.rates[:2].tolist()), (self.log_fast, *self.rates[2:].tolist())]

    def observe(self, log_mean_likelihood: FloatArray, mask: NDArray[np.bool_]) -> None:
        """Fold in ``log(sum_i w_i p(z | x_i))`` per term for the robots in ``mask``."""
        # Python floats for a handful of robots: np.logaddexp's arithmetic without its per-call overhead.
        values, robots = log_mean_likelihood.tolist(), np.flatnonzero(mask).tolist()
        for averages, log_keep, log_alpha in self._averages:
            for b in robots:
                previous = float(averages[b])
                # A running average of likelihoods, kept in log space: log((1 - a) e^s + a e^x).
                fresh = previous != previous  # NaN: the first measurement
                averages[b] = values[b] if fresh else kernels.logaddexp_python(log_keep + previous, log_alpha + values[b])

    def injection_fraction(self) -> FloatArray:
        """``max(0, 1 - w_fast / w_slow)`` per robot (0 before any measurement)."""
        ratio = np.exp(np.nan_to_num(self.log_fast - self.log_slow, nan=0.0))
        return np.clip(1.0 - ratio, 0.0, 1.0)


def beacon_innovation_nis(
    particles: FloatArray,
    weights: FloatArray,
    beacon_pose: FloatArray,
    robot_observes: NDArray[np.bool_],
    ranges: FloatArray,
    bearings: FloatArray,
    range_sigma: float,
    bearing_sigma: float,
) -> float:
    """Normalized innovation squared of one robot's ``k`` beacon terms under its belief (``2 k`` degrees of freedom).

    The belief's predicted measurements are its particles' ``(M, 3)`` (weights ``(M,)``, normalized), so the
    prediction keeps the range-bearing geometry's curvature: innovation ``nu = z - E[h(x)]``, covariance
    ``Cov[h(x)] + R`` with ``R`` the likelihood's ``range_sigma`` [m] and ``bearing_sigma`` [rad]. Bearings
    are differenced on the circle against the measured ones, so a cloud around +-pi is one cloud.

    Args:
        robot_observes: ``(k,)`` True where the robot measures the beacon, False where the beacon measures it.
        ranges, bearings: ``(k,)`` the measurements [m], [rad] (the beacon's bearings in its frame).
    """
    k = len(robot_observes)
    if kernels.AVAILABLE:  # compiled loops: the numpy moments below cost ~130 us a sighting at 1024 particles
        as_float = np.ascontiguousarray(particles, dtype=np.float64), np.ascontiguousarray(weights, dtype=np.float64)
        return float(_nis_kernel(*as_float, np.asarray(beacon_pose, dtype=np.float64), np.asarray(robot_observes, dtype=np.bool_),
                                 np.asarray(ranges, dtype=np.float64), np.asarray(bearings, dtype=np.float64),
                                 float(range_sigma) ** 2, float(bearing_sigma) ** 2))  # fmt: skip
    mean, covariance = innovation_moments(particles, weights, beacon_pose, robot_observes, ranges, bearings)
    covariance[np.diag_indices(2 * k)] += np.tile([range_sigma**2, bearing_sigma**2], k)
    return float(mean @ np.linalg.solve(covariance, mean))


def innovation_moments(
    particles: FloatArray, weights: FloatArray, beacon_pose: FloatArray, robot_observes: NDArray[np.bool_],
    ranges: FloatArray, bearings: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Weighted mean ``(2 k,)`` and covariance ``(2 k, 2 k)`` of the particles' residuals ``h(x) - z``, range then bearing
    per term (the numpy reference of the compiled kernel that :func:`beacon_innovation_nis` runs)."""
    k = len(robot_observes)
    predicted_ranges, predicted_bearings = simulated_range_bearing(
        np.broadcast_to(particles, (k, *particles.shape)), np.broadcast_to(beacon_pose, (k, 3)), robot_observes
    )
    residuals = np.empty((particles.shape[0], 2 * k))
    residuals[:, 0::2] = (predicted_ranges - ranges[:, None]).T
    residuals[:, 1::2] = wrap_angle(predicted_bearings - bearings[:, None]).T
    mean = weights @ residuals
    centred = residuals - mean
    return mean, (weights[:, None] * centred).T @ centred


def _moments(residuals: np.ndarray, weights: np.ndarray, mean: np.ndarray, covariance: np.ndarray) -> None:
    # The weighted mean (size,) and covariance (size, size) of residuals (size, M): two passes (the mean, then
    # centred products) keep the covariance accurate. Compiled with reassociation (see _SUMS).
    size, n_particles = residuals.shape
    for a in range(size):
        total = 0.0
        row = residuals[a]
        for m in range(n_particles):
            total += weights[m] * row[m]
        mean[a] = total
    for a in range(size):
        row_a = residuals[a]
        for b in range(a, size):
            row_b = residuals[b]
            total = 0.0
            for m in range(n_particles):
                total += weights[m] * (row_a[m] - mean[a]) * (row_b[m] - mean[b])
            covariance[a, b] = total
            covariance[b, a] = total


def _moments_of_two(residuals: np.ndarray, weights: np.ndarray, mean: np.ndarray, covariance: np.ndarray) -> None:
    # _moments of one sighting's (range, bearing): every sum in one loop, so their chains of additions overlap
    # instead of waiting on each other.
    r0, r1 = residuals[0], residuals[1]
    m0 = m1 = 0.0
    for m in range(r0.shape[0]):
        w = weights[m]
        m0 += w * r0[m]
        m1 += w * r1[m]
    c00 = c01 = c11 = 0.0
    for m in range(r0.shape[0]):
        w = weights[m]
        d0, d1 = r0[m] - m0, r1[m] - m1
        c00 += w * d0 * d0
        c01 += w * d0 * d1
        c11 += w * d1 * d1
    mean[0], mean[1] = m0, m1
    covariance[0, 0], covariance[0, 1], covariance[1, 0], covariance[1, 1] = c00, c01, c01, c11


def _moments_of_four(residuals: np.ndarray, weights: np.ndarray, mean: np.ndarray, covariance: np.ndarray) -> None:
    # _moments of two sightings (the robot's of the beacon and the beacon's of the robot), as _moments_of_two.
    r0, r1, r2, r3 = residuals[0], residuals[1], residuals[2], residuals[3]
    m0 = m1 = m2 = m3 = 0.0
    for m in range(r0.shape[0]):
        w = weights[m]
        m0 += w * r0[m]
        m1 += w * r1[m]
        m2 += w * r2[m]
        m3 += w * r3[m]
    c00 = c01 = c02 = c03 = c11 = c12 = c13 = c22 = c23 = c33 = 0.0
    for m in range(r0.shape[0]):
        w = weights[m]
        d0, d1, d2, d3 = r0[m] - m0, r1[m] - m1, r2[m] - m2, r3[m] - m3
        c00 += w * d0 * d0
        c01 += w * d0 * d1
        c02 += w * d0 * d2
        c03 += w * d0 * d3
        c11 += w * d1 * d1
        c12 += w * d1 * d2
        c13 += w * d1 * d3
        c22 += w * d2 * d2
        c23 += w * d2 * d3
        c33 += w * d3 * d3
    mean[0], mean[1], mean[2], mean[3] = m0, m1, m2, m3
    sums = ((c00, c01, c02, c03), (c01, c11, c12, c13), (c02, c12, c22, c23), (c03, c13, c23, c33))
    for a in range(4):
        for b in range(4):
            covariance[a, b] = sums[a][b]


def _innovation_nis_loops(
    particles: np.ndarray, weights: np.ndarray, beacon: np.ndarray, robot_observes: np.ndarray, ranges: np.ndarray,
    bearings: np.ndarray, range_variance: float, bearing_variance: float,
) -> float:
    # beacon_innovation_nis in loops over contiguous buffers (the particles' columns copied out first), so the
    # compiler vectorizes them; two passes (the mean, then centred products) keep the covariance accurate.
    n_particles, k = particles.shape[0], robot_observes.shape[0]
    size = 2 * k
    distance, direction, heading = np.empty(n_particles), np.empty(n_particles), np.empty(n_particles)
    for m in range(n_particles):
        distance[m] = beacon[0] - particles[m, 0]  # dx, until the next loop
        direction[m] = beacon[1] - particles[m, 1]  # dy
        heading[m] = particles[m, 2]
    for m in range(n_particles):  # every term measures the same pair: one range and direction per particle
        dx, dy = distance[m], direction[m]
        distance[m] = math.sqrt(dx * dx + dy * dy)
        direction[m] = fast_math.atan2(dy, dx)
    residuals = np.empty((size, n_particles))
    for j in range(k):
        ranges_j, bearings_j = residuals[2 * j], residuals[2 * j + 1]
        for m in range(n_particles):
            ranges_j[m] = distance[m] - ranges[j]
        if robot_observes[j]:  # the robot's bearing to the beacon, in the robot's frame
            for m in range(n_particles):
                bearings_j[m] = fast_math.wrap(direction[m] - heading[m] - bearings[j])
        else:  # the beacon's bearing to the robot, in the beacon's frame
            offset = math.pi - beacon[2] - bearings[j]
            for m in range(n_particles):
                bearings_j[m] = fast_math.wrap(direction[m] + offset)
    mean, covariance = np.zeros(size), np.zeros((size, size))
    if size == 2:
        _moments_of_two(residuals, weights, mean, covariance)
    elif size == 4:
        _moments_of_four(residuals, weights, mean, covariance)
    else:
        _moments(residuals, weights, mean, covariance)
    for a in range(size):
        covariance[a, a] += range_variance if a % 2 == 0 else bearing_variance
    # mean' C^-1 mean by Cholesky, C = L L': the squared norm of L^-1 mean.
    lower = np.zeros((size, size))
    nis = 0.0
    solved = np.zeros(size)
    for a in range(size):
        for b in range(a + 1):
            total = covariance[a, b]
            for c in range(b):
                total -= lower[a, c] * lower[b, c]
            lower[a, b] = math.sqrt(total) if a == b else total / lower[b, b]
        total = mean[a]
        for c in range(a):
            total -= lower[a, c] * solved[c]
        solved[a] = total / lower[a, a]
        nis += solved[a] * solved[a]
    return nis


def _innovation_nis_rows(
    particles: np.ndarray, log_weights: np.ndarray, robots: np.ndarray, beacon: np.ndarray, robot_observes: np.ndarray,
    ranges: np.ndarray, bearings: np.ndarray, range_variance: float, bearing_variance: float, nis: np.ndarray,
    dof: np.ndarray,
) -> None:
    # The NIS and degrees of freedom of every row with terms, into nis[row] and dof[row]: the terms (T,) sorted by
    # their row robots, a row's terms a slice, not a mask (no copies). One call for every robot of a team, or of a
    # bank of teams. Each row's weights are exp of its log weights by fast_math (NumPy's to rounding: the NIS only
    # meets a chi-square quantile).
    weights = np.empty(log_weights.shape[1])
    first = 0
    while first < robots.shape[0]:
        row, end = robots[first], first + 1
        while end < robots.shape[0] and robots[end] == row:
            end += 1
        for m in range(weights.shape[0]):
            weights[m] = fast_math.exp(log_weights[row, m])
        dof[row] = 2 * (end - first)
        nis[row] = _nis_kernel(particles[row], weights, beacon, robot_observes[first:end], ranges[first:end],
                               bearings[first:end], range_variance, bearing_variance)  # fmt: skip
        first = end


def _fold_failures(nis: np.ndarray, dof: np.ndarray, thresholds: np.ndarray, failures: np.ndarray) -> bool:
    # InnovationMonitor.observe's counts, in place; False (and nothing changed) when a needed quantile is missing.
    for row in range(dof.shape[0]):
        if dof[row] > 0 and (dof[row] >= thresholds.shape[0] or thresholds[dof[row]] != thresholds[dof[row]]):
            return False
    for row in range(dof.shape[0]):
        if dof[row] > 0:
            failures[row] = failures[row] + 1 if nis[row] > thresholds[dof[row]] else 0
    return True


_nis_kernel: Any = _innovation_nis_loops
_nis_rows_kernel: Any = _innovation_nis_rows
_fold_failures_kernel: Any = _fold_failures  # a few robots or a bank of teams: one compiled loop either way
if kernels.AVAILABLE:
    import numba

    # error_model="numpy": a division is free of side effects, so the particle loops vectorize (see kernels).
    # The moments' sums may be reassociated, so they vectorize too (a third of the test's time at 1024 particles):
    # the NIS then depends on the vector width in its last bits, and it only meets a chi-square quantile, so no
    # decision moves (the trajectories' bits did not). Not inlined: the flags stay on the sums, off fast_math's
    # ordered polynomials in the caller.
    _SUMS = {"reassoc", "contract"}
    _moments = numba.njit(cache=True, error_model="numpy", fastmath=_SUMS)(_moments)
    _moments_of_two = numba.njit(cache=True, error_model="numpy", fastmath=_SUMS)(_moments_of_two)
    _moments_of_four = numba.njit(cache=True, error_model="numpy", fastmath=_SUMS)(_moments_of_four)
    _nis_kernel = numba.njit(cache=True, error_model="numpy")(_innovation_nis_loops)
    _nis_rows_kernel = numba.njit(cache=True, error_model="numpy")(_innovation_nis_rows)
    _fold_failures_kernel = numba.njit(cache=True)(_fold_failures)


def beacon_innovations(
    particles: FloatArray,
    log_weights: FloatArray,
    beacon_pose: FloatArray,
    robots: NDArray[np.int64],
    robot_observes: NDArray[np.bool_],
    ranges: FloatArray,
    bearings: FloatArray,
    range_sigma: float,
    bearing_sigma: float,
) -> tuple[FloatArray, NDArray[np.int64]]:
    """:func:`beacon_innovation_nis` of every row with beacon terms at once: ``nis (B,)`` and degrees of freedom ``(B,)``.

    One call serves a team's filters or a bank of teams' (rows ``e * N + robot``).

    Args:
        particles: ``(B, M, 3)``; log_weights: ``(B, M)`` normalized in log space (only the tested rows' are
            exponentiated).
        beacon_pose: ``(3,)`` (a bank's envs share their beacon).
        robots: ``(T,)`` the row each beacon term belongs to; the other arrays ``(T,)`` as in
            :func:`beacon_innovation_nis`. A row without a term gets 0 degrees of freedom (and NIS 0).
    """
    n_rows = particles.shape[0]
    nis, dof = np.zeros(n_rows), np.zeros(n_rows, dtype=np.int64)
    robots = np.asarray(robots, dtype=np.int64)
    if not len(robots):
        return nis, dof
    beacon = np.asarray(beacon_pose, dtype=np.float64)
    # Each row's terms adjacent, in their order: the sums of beacon_innovation_nis over the row's masked terms.
    if not bool((robots[1:] >= robots[:-1]).all()):  # a team's and a bank's terms come sorted: no sort to pay
        order = np.argsort(robots, kind="stable")
        robots, robot_observes = robots[order], np.asarray(robot_observes)[order]
        ranges, bearings = np.asarray(ranges)[order], np.asarray(bearings)[order]
    if kernels.AVAILABLE:  # the whole test in one compiled call
        _nis_rows_kernel(np.ascontiguousarray(particles, dtype=np.float64), np.ascontiguousarray(log_weights, dtype=np.float64),
                         robots, beacon, np.asarray(robot_observes, dtype=np.bool_), np.asarray(ranges, dtype=np.float64),
                         np.asarray(bearings, dtype=np.float64), float(range_sigma) ** 2, float(bearing_sigma) ** 2,
                         nis, dof)  # fmt: skip
        return nis, dof
    starts = np.flatnonzero(np.concatenate(([True], robots[1:] != robots[:-1])))
    rows, counts = robots[starts], np.diff(np.append(starts, len(robots)))
    dof[rows] = 2 * counts
    weights = np.exp(log_weights[rows])
    for i, (row, first, count) in enumerate(zip(rows.tolist(), starts.tolist(), counts.tolist(), strict=True)):
        terms = slice(first, first + count)
        nis[row] = beacon_innovation_nis(particles[row], weights[i], beacon, robot_observes[terms], ranges[terms],
                                         bearings[terms], range_sigma, bearing_sigma)  # fmt: skip
    return nis, dof


class InnovationMonitor:
    """Per robot, how many beacon sightings in a row were impossible under the belief (:func:`beacon_innovation_nis`).

    A sighting is impossible when its normalized innovation squared exceeds the chi-square quantile
    ``1 - alpha`` of its degrees of freedom; a sighting that passes resets the count, a step without
    one leaves it. A consistent filter fails one test in ``1 / alpha``; ``steps`` in a row, by chance,
    about one in ``alpha ** -steps``.

    Args:
        n_robots: team size.
        alpha: the test's false-alarm probability per sighting, in (0, 1).
        steps: failed sightings in a row that declare a belief lost (>= 1).
    """

    def __init__(self, n_robots: int, alpha: float, steps: int) -> None:
        if not 0 < alpha < 1 or steps < 1:
            raise ValueError(f"need 0 < alpha < 1 and steps >= 1, got {alpha}, {steps}")
        self.alpha, self.steps = alpha, steps
        self.thresholds = np.zeros(0)  # chi-square quantile by degrees of freedom (NaN: not computed yet)
        self.failures = np.zeros(n_robots, dtype=np.int64)

    def observe(self, nis: FloatArray, dof: NDArray[np.int64]) -> None:
        """Fold in each robot's sighting: its normalized innovation squared ``nis (N,)`` with ``dof (N,)`` degrees of
        freedom (0: no sighting this step, the count stays)."""
        if not _fold_failures_kernel(nis, dof, self.thresholds, self.failures):  # a quantile not computed yet
            self._add_thresholds(dof[dof > 0])
            _fold_failures_kernel(nis, dof, self.thresholds, self.failures)

    def _add_thresholds(self, degrees: NDArray[np.int64]) -> None:
        from scipy.stats import chi2  # here, not at the top: scipy.stats takes about 0.5 s to import

        table = np.full(max(len(self.thresholds), int(degrees.max()) + 1), np.nan)
        table[: len(self.thresholds)] = self.thresholds
        for degree in np.unique(degrees).tolist():
            table[degree] = float(chi2.ppf(1 - self.alpha, degree))
        self.thresholds = table

    def adopt(self, failures: NDArray[np.int64]) -> None:
        """Keep the counts in ``failures (N,)`` from now on (a view on a bank's counts, which one call updates)."""
        failures[:] = self.failures
        self.failures = failures

    def lost(self) -> NDArray[np.bool_]:
        """``(N,)`` the robots whose last ``steps`` sightings all failed."""
        return self.failures >= self.steps


def beacon_poses(
    robot: int,
    detections: Detections,
    beacon_pose: FloatArray,
    headings: FloatArray,
    range_std: float,
    bearing_std: float,
    rng: np.random.Generator,
) -> FloatArray | None:
    """Poses ``(len(headings), 3)`` consistent with this step's beacon detections, or None.

    ``headings`` are the headings [rad] to use where the robot's own detection of
    the beacon is missing (taken from existing particles). Range [m] and bearing
    [rad] noise of the draws follow the sensor noise.
    """
    me = robot + 1
    beacon_sees, robot_sees = detections.visible[BEACON, me], detections.visible[me, BEACON]
    if not (beacon_sees or robot_sees):
        return None
    n = len(headings)
    poses = np.empty((n, 3))
    poses[:, 2] = headings
    if beacon_sees:
        distance = detections.ranges[BEACON, me] + range_std * rng.standard_normal(n)
        direction = beacon_pose[2] + detections.bearings[BEACON, me] + bearing_std * rng.standard_normal(n)
        poses[:, 0] = beacon_pose[0] + distance * np.cos(direction)
        poses[:, 1] = beacon_pose[1] + distance * np.sin(direction)
        if robot_sees:
            to_beacon = np.arctan2(beacon_pose[1] - poses[:, 1], beacon_pose[0] - poses[:, 0])
            poses[:, 2] = wrap_angle(to_beacon - detections.bearings[me, BEACON] + bearing_std * rng.standard_normal(n))
        return poses
    distance = detections.ranges[me, BEACON] + range_std * rng.standard_normal(n)
    direction = poses[:, 2] + detections.bearings[me, BEACON] + bearing_std * rng.standard_normal(n)
    poses[:, 0] = beacon_pose[0] - distance * np.cos(direction)
    poses[:, 1] = beacon_pose[1] - distance * np.sin(direction)
    return poses


def landmark_poses(
    landmark_xy: FloatArray,
    measured_range: float,
    measured_bearing: float,
    n: int,
    range_std: float,
    bearing_std: float,
    rng: np.random.Generator,
    around: FloatArray | None = None,
) -> FloatArray:
    """Poses ``(n, 3)`` of a robot that measured a known landmark at this range [m] and bearing [rad].

    One range-bearing detection of a point landmark leaves one degree of freedom:
    the robot is somewhere on the circle of radius ``range`` around the landmark,
    and wherever it is, its heading is the direction to the landmark minus the
    bearing. ``around`` ``(n,)`` gives the angles [rad] on the circle (direction from
    the landmark to the robot); by default they are uniform (a lost belief says
    nothing about them). Range and bearing get the sensor's noise. This is
    :func:`beacon_poses`' robot-sees-beacon case without a heading prior.
    """
    if around is None:
        around = rng.uniform(-np.pi, np.pi, n)
    distance = np.maximum(measured_range + range_std * rng.standard_normal(n), 0.0)
    poses = np.empty((n, 3))
    poses[:, 0] = landmark_xy[0] + distance * np.cos(around)
    poses[:, 1] = landmark_xy[1] + distance * np.sin(around)
    # From the robot the landmark lies in direction around + pi.
    poses[:, 2] = wrap_angle(around + np.pi - measured_bearing - bearing_std * rng.standard_normal(n))
    return poses
