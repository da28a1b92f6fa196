"""One measurement step of the replay: gate, update, resample, roughen, recover.

For every term of the step (:class:`~coopnav_env.mrclam.terms.TermPlan`) the
mixture log likelihood of every particle is evaluated once. Then:

1. **Gating.** A term whose best particle is further than the gate (squared
   Mahalanobis distance ``-2 ln(gate_probability)``, the 2-dof chi-square tail) is
   explained by no particle: a misread barcode, an occluded tube, or a lost
   belief. It is not fused, so one bad frame cannot drag a good belief away.
2. **Update** with the Gaussian-plus-uniform mixture of the surviving terms,
   resampling when the ESS is low, and **roughening** of the resampled rows
   (:meth:`~coopnav_env.filter.particle_filter.ParticleFilter.roughen`), which keeps
   the cloud from collapsing onto a few copies between sightings.
3. **Recovery** (augmented MCL, Thrun et al. table 8.3, with sensor resetting).
   Per robot, slow and fast running averages of the per-term likelihood of its
   landmark terms (:class:`~coopnav_env.filter.recovery.LikelihoodMonitor`; a gated
   term counts with its best particle's value) measure whether the recent sightings
   fit the belief. When a landmark term was gated *and* ``1 - w_fast / w_slow`` has reached
   ``injection_min_fraction`` (many unexplained sightings in a row, not one), a
   share ``min(1 - w_fast / w_slow, injection_max_fraction)`` of the robot's
   particles is replaced by poses drawn from this step's unexplained landmark
   detections (:func:`~coopnav_env.filter.recovery.landmark_poses`). Both
   conditions are needed: a gated term alone is usually an outlier, and injecting
   on every outlier scatters a good belief over a ring. The new particles are not
   weighed by the detections they were drawn from (that would count the evidence
   twice and hand the whole weight to the ring); the next sightings decide.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from coopnav_env.filter import kernels, resample_kernels
from coopnav_env.filter.kinematics import FloatArray, UnicycleModel
from coopnav_env.filter.likelihood import extra_variances
from coopnav_env.filter.particle_filter import ParticleFilter, weighted_pose_mean
from coopnav_env.filter.recovery import LikelihoodMonitor, landmark_poses
from coopnav_env.mrclam.terms import TermPlan

if TYPE_CHECKING:
    from coopnav_env.mrclam.replay import ReplayConfig

_LOG_2PI = float(np.log(2.0 * np.pi))

Move = tuple[np.ndarray, np.ndarray, np.ndarray]
"""A lazy predict's ``(rows (R,), integrated inputs (R, 2), their std (R, 2))``."""


# Columns of the term table the step kernel reads, one row per term (Fuser.table).
ROBOT, OBSERVES, LANDMARK, ANCHOR, RANGE, BEARING, EXTRA_RANGE_VAR, EXTRA_BEARING_VAR, GATE = 0, 1, 2, 3, 6, 7, 8, 9, 10
N_COLUMNS = 11


def _gated_update(
    particles: np.ndarray, log_weights: np.ndarray, table: np.ndarray, params: np.ndarray,
    best: np.ndarray, keep: np.ndarray, log_mean: np.ndarray, ess: np.ndarray, rejected: np.ndarray,
) -> None:
    # Fuser.apply's filter work in one pass per robot. table (K, N_COLUMNS): the step's terms, listed by robot:
    # robot, robot_observes (1/0), landmark anchor (1/0), anchor pose (3), measured range and bearing, extra range
    # and bearing variance (as extra_variances gives them) and the gate: the mixture value of a particle at the
    # gate. Out: best (K,) mixture of each term's best particle, keep (K,) best >= gate; per robot log_mean (B,)
    # the log normalizer of its kept landmark terms (0 if none) and the ESS (B,) after the update (inf where no
    # term was kept). The arithmetic is that of the numpy steps it replaces (a term's likelihood as
    # accumulate_log_likelihood's, add_and_normalize, np.logaddexp.reduce; a robot's terms summed in order).
    n_terms, n_particles = table.shape[0], particles.shape[1]
    log_inlier, log_outlier = kernels._mixture_logs(params)
    mixture, total, watched = np.empty((n_terms, n_particles)), np.empty(n_particles), np.empty(n_particles)
    anchors, observes = table[:, ANCHOR : ANCHOR + 3], table[:, OBSERVES]
    kept_landmark = kept_teammate = False
    for k in range(n_terms):
        kernels._term_row(particles, int(table[k, ROBOT]), anchors, k, observes, table[:, RANGE], table[:, BEARING],
                          table[:, EXTRA_RANGE_VAR], table[:, EXTRA_BEARING_VAR], params, log_inlier, log_outlier,
                          mixture[k])  # fmt: skip
        peak = mixture[k, 0]
        for m in range(1, n_particles):
            if mixture[k, m] > peak or math.isnan(mixture[k, m]):
                peak = mixture[k, m]
        best[k] = peak
        keep[k] = peak >= table[k, GATE]
        kept_landmark |= keep[k] and table[k, LANDMARK] > 0.0
        kept_teammate |= keep[k] and table[k, LANDMARK] == 0.0
    mixed = kept_landmark and kept_teammate
    k = 0
    for b in range(log_weights.shape[0]):
        log_mean[b], ess[b] = 0.0, math.inf
        n_kept = n_watched = 0
        while k < n_terms and int(table[k, ROBOT]) == b:
            if keep[k]:
                for m in range(n_particles):
                    total[m] = mixture[k, m] if n_kept == 0 else total[m] + mixture[k, m]
                n_kept += 1
                if mixed and table[k, LANDMARK] > 0.0:
                    for m in range(n_particles):
                        watched[m] = mixture[k, m] if n_watched == 0 else watched[m] + mixture[k, m]
                    n_watched += 1
            k += 1
        if n_kept == 0:
            continue
        for m in range(n_particles):
            if math.isnan(total[m]):
                raise ValueError("log_likelihood contains NaN")
        if mixed and n_watched > 0:  # teammate terms fused too: the landmark terms' own normalizer
            acc = log_weights[b, 0] + watched[0]
            for m in range(1, n_particles):
                acc = kernels.logaddexp(acc, log_weights[b, m] + watched[m])
            log_mean[b] = acc
        before = log_weights[b, 0] + total[0]
        if not kernels._normalize_row(log_weights, b, total):
            rejected[b] += 1
        if not mixed:  # the update's normalizer
            log_mean[b] = before - log_weights[b, 0]
        spread = 0.0
        for m in range(n_particles):
            spread += (n_particles * math.exp(log_weights[b, m]) - 1.0) ** 2
        ess[b] = n_particles / (1.0 + spread / n_particles)


def _fuse_step(
    particles: np.ndarray, log_weights: np.ndarray, rows: np.ndarray, inputs: np.ndarray, input_std: np.ndarray,
    rng: np.random.Generator, table: np.ndarray, params: np.ndarray,
    resample_below: float, log_uniform: float, uniform: float, factor: float, min_var: np.ndarray,
    watch: bool, slow: np.ndarray, fast: np.ndarray, rates: np.ndarray, counts: np.ndarray,
    best: np.ndarray, keep: np.ndarray, log_mean: np.ndarray, ess: np.ndarray, resampled: np.ndarray, rejected: np.ndarray,
) -> bool:
    # A whole measurement step, in Fuser.apply's order: the replay's predict of the filters rows (unicycle,
    # integrated inputs: dt = 1; none if rows is empty), gated_update, resample_kernels.resample_roughen (ESS below
    # resample_below; its constants as ParticleFilter.roughening gives them), and with watch, the recovery
    # monitor's update (LikelihoodMonitor.observe's arithmetic on its averages slow, fast (B,) and rates (4,);
    # counts (B,): the step's landmark terms per robot). Returns whether a landmark term was gated (then the
    # caller decides on injection). Flat arguments: numba types tuple arguments in Python, on every call.
    kernels.predict_rows_drawn(particles, rows, inputs, input_std, rng, kernels.YAW_FROM_RATE, 1.0, 1.0, math.inf)
    gated_update(particles, log_weights, table, params, best, keep, log_mean, ess, rejected)
    resampled[:] = False
    if keep.any():
        constants = (log_uniform, uniform, factor, min_var)
        resample_kernels.resample_roughen(particles, log_weights, ess, resample_below, rng, *constants, resampled)
    if not watch:
        return False
    # ... plus, for each gated one, its best particle's likelihood (an upper bound of the mean).
    unexplained = np.zeros(log_mean.shape[0])
    any_unexplained = False
    for k in range(table.shape[0]):
        if table[k, LANDMARK] > 0.0 and not keep[k]:
            unexplained[int(table[k, ROBOT])] += best[k]
            any_unexplained = True
    for b in range(log_mean.shape[0]):
        if any_unexplained:
            log_mean[b] = log_mean[b] + unexplained[b]
        if counts[b] > 0:
            value = log_mean[b] / max(counts[b], 1)
            slow[b] = value if math.isnan(slow[b]) else kernels.logaddexp(rates[0] + slow[b], rates[1] + value)
            fast[b] = value if math.isnan(fast[b]) else kernels.logaddexp(rates[2] + fast[b], rates[3] + value)
    return any_unexplained


if kernels.AVAILABLE:
    import numba

    gated_update = numba.njit(cache=True)(_gated_update)
    fuse_step = numba.njit(cache=True)(_fuse_step)
else:  # pragma: no cover
    gated_update = _gated_update  # type: ignore[assignment]
    fuse_step = _fuse_step  # type: ignore[assignment]


class Fuser:
    """Applies the planned terms of measurement steps to the batched filter; counts what it did.

    Everything about a landmark term that does not depend on the filter (anchor pose,
    noise variances, gate threshold) is worked out once for the whole plan; a step
    only slices it and fills in its teammate terms.

    Attributes:
        injected: ``(B,)`` particles replaced by recovery draws.
    """

    def __init__(
        self, plan: TermPlan, landmark_xy: FloatArray, config: ReplayConfig, n_robots: int
    ) -> None:
        self.plan = plan
        self.config = config
        self.n_robots = n_robots
        self.landmark_poses = np.column_stack([landmark_xy, np.zeros(len(landmark_xy))])
        self.model = config.measurement_model()
        self.log_inlier = float(np.log1p(-config.outlier_probability))
        self.log_outlier = float(np.log(config.outlier_probability) - np.log(config.outlier_range_max_m) - _LOG_2PI)
        self.gate = -2.0 * float(np.log(config.gate_probability))
        self.monitor = LikelihoodMonitor(n_robots, config.injection_alpha_slow, config.injection_alpha_fast)
        self.injected = np.zeros(n_robots, dtype=np.int64)
        self.min_std = np.asarray(config.roughening_min_std, dtype=np.float64)
        self.landmark = plan.anchor < plan.n_landmarks
        self.anchors = np.zeros((plan.anchor.size, 3))
        self.anchors[self.landmark] = self.landmark_poses[plan.anchor[self.landmark]]
        self.growth = (config.range_sigma_per_m * plan.measured_range) ** 2  # range noise grows with range
        self.range_var = config.range_sigma_m**2 + self.growth
        self.bearing_var = np.full(plan.anchor.size, config.bearing_sigma_rad**2)
        self.threshold = self._threshold(self.range_var, self.bearing_var)
        self.fused = np.zeros(plan.anchor.size, dtype=bool)
        self.applied = np.zeros(plan.anchor.size, dtype=bool)
        self.table = np.zeros((plan.anchor.size, N_COLUMNS))
        self.table[:, ROBOT], self.table[:, OBSERVES], self.table[:, LANDMARK] = plan.robot, plan.robot_observes, self.landmark
        self.table[:, ANCHOR : ANCHOR + 3] = self.anchors
        self.table[:, RANGE], self.table[:, BEARING] = plan.measured_range, plan.measured_bearing
        self.table[:, EXTRA_RANGE_VAR], self.table[:, GATE] = self.growth, self.threshold
        steps = np.repeat(np.arange(plan.offsets.size - 1), np.diff(plan.offsets))
        if np.any((np.diff(steps) == 0) & (np.diff(plan.robot) < 0)):
            raise ValueError("the term plan must list each step's terms by robot")
        # Per step, as Python values (the loop reads them once per step): term range, teammate terms, landmark terms.
        self.offsets: list[int] = plan.offsets.tolist()
        teammates = np.bincount(steps[~self.landmark], minlength=plan.offsets.size - 1)
        self.has_teammate: list[bool] = (teammates > 0).tolist()
        self.has_landmark: list[bool] = (np.diff(plan.offsets) > teammates).tolist()
        self.landmark_counts = np.zeros((plan.offsets.size - 1, n_robots), dtype=np.int64)
        np.add.at(self.landmark_counts, (steps[self.landmark], plan.robot[self.landmark]), 1)
        self.no_move: Move = (np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros((0, 2)))
        self.roughening: tuple[float, float, float, FloatArray] | None = None  # the filter's, at the first step
        self.teammate_extra = np.diag([config.teammate_extra_std_m**2] * 2 + [config.teammate_extra_heading_std_rad**2])
        # The kernel's measurement model: the Gaussian-uniform mixture of config.measurement_model().
        self.params = np.array(
            [self.model.range_sigma_m, self.model.bearing_sigma_rad, self.model.outlier_probability,
             -np.log(self.model.outlier_range_max_m) - _LOG_2PI, 0.0, 0.0, 0.0, 0.0, 0.0]
        )

    @property
    def terms_used(self) -> np.ndarray:
        """``(B, 2)`` terms fused per robot: landmark, teammate."""
        kinds = 2 * self.plan.robot + (~self.landmark).astype(np.int64)
        return np.bincount(kinds[self.fused], minlength=2 * self.n_robots).reshape(self.n_robots, 2)

    @property
    def gated(self) -> np.ndarray:
        """``(B,)`` terms rejected by the gate (of the steps applied so far)."""
        return np.bincount(self.plan.robot[self.applied & ~self.fused], minlength=self.n_robots)

    def apply(self, pf: ParticleFilter, step: int, move: Move | None = None) -> None:
        """Fuse the terms of ``step`` (each robot's clock is at its measurement time).

        ``move`` ``(rows (R,), inputs (R, 2), input std (R, 2))``: first advance those filters under
        the unicycle model with ``dt = 1`` (integrated inputs), in the same kernel call where possible.
        """
        start, stop = self.offsets[step], self.offsets[step + 1]
        if move is not None and (start == stop or self.has_teammate[step]):
            # Teammate anchors are the teammates' estimates after this move: predict first, on its own.
            pf.predict(UnicycleModel(), move[1], move[2], 1.0, rows=move[0])
            move = None
        if start == stop:
            return
        plan, rows = self.plan, slice(start, stop)
        landmark, table = self.landmark[rows], self.table[rows]
        range_var, bearing_var = self.range_var[rows], self.bearing_var[rows]
        if self.has_teammate[step]:
            observes, measured_range = plan.robot_observes[rows], plan.measured_range[rows]
            team = ~landmark
            table = table.copy()
            table[team, ANCHOR : ANCHOR + 3], team_covariance = self._communicated(
                pf, plan.anchor[rows][team] - plan.n_landmarks, plan.teammate_move[rows][team]
            )
            if self.config.teammate_uncertainty:
                covariances = np.zeros((landmark.size, 3, 3))
                covariances[team] = team_covariance
                n_team = int(team.sum())
                extra_range, extra_bearing = extra_variances(n_team, observes[team], measured_range[team], team_covariance)
                range_var, bearing_var = range_var.copy(), bearing_var.copy()
                range_var[team] += extra_range
                bearing_var[team] += extra_bearing
                table[:, GATE] = self._threshold(range_var, bearing_var)
                table[:, EXTRA_RANGE_VAR], table[:, EXTRA_BEARING_VAR] = extra_variances(
                    landmark.size, observes, measured_range, covariances, self.growth[rows]
                )
        # One kernel evaluates every term, gates it, updates each robot with its kept terms and gives the
        # normalizer recovery watches and the ESS resampling needs. The mixture is increasing in the Gaussian
        # density, so the gate on the best particle's Mahalanobis distance is a threshold on its mixture value.
        # Recovery watches the landmark terms only: it judges the belief against the map, and densities of terms
        # with other noise (a teammate anchor's covariance) are not comparable with them. log_mean, per robot:
        # log of the weighted mean likelihood of its fused landmark terms...
        best, keep = np.empty(landmark.size), np.empty(landmark.size, dtype=np.bool_)
        log_mean, ess, resampled = np.empty(pf.n_filters), np.empty(pf.n_filters), np.empty(pf.n_filters, dtype=np.bool_)
        fused = pf.fused_resampling()
        resample_below = self.config.resample_threshold * pf.n_particles if fused else -math.inf
        watch = self.config.injection and self.has_landmark[step]
        monitor = self.monitor
        if self.roughening is None:
            self.roughening = pf.roughening(self.config.roughening_scale, self.min_std)
        log_uniform, uniform, factor, min_var = self.roughening
        rows_moved, inputs, input_std = move or self.no_move
        any_unexplained = fuse_step(
            pf.particles, pf.log_weights, rows_moved, inputs, input_std, pf.rng, table, self.params,
            resample_below, log_uniform, uniform, factor, min_var, watch, monitor.log_slow, monitor.log_fast, monitor.rates,
            self.landmark_counts[step], best, keep, log_mean, ess, resampled, pf.rejected_updates,
        )  # fmt: skip
        pf.weights_changed()
        self.fused[rows], self.applied[rows] = keep, True
        if not fused and keep.any():
            pf.resample_and_roughen(self.config.resample_threshold, self.config.roughening_scale, self.min_std, ess)
        if any_unexplained:
            robot = plan.robot[rows]
            unexplained = landmark & ~keep
            suspicious = np.unique(robot[unexplained])
            fractions = self.monitor.injection_fraction()
            lost = suspicious[fractions[suspicious] >= self.config.injection_min_fraction]
            args = (plan.measured_range[rows], plan.measured_bearing[rows])
            self._inject(pf, lost, fractions, robot, unexplained, table[:, ANCHOR : ANCHOR + 3], args, range_var, bearing_var)

    def _threshold(self, range_var: FloatArray, bearing_var: FloatArray) -> FloatArray:
        """``(K,)`` the mixture log likelihood of a particle exactly at the gate of each term."""
        norm = -0.5 * (np.log(range_var) + np.log(bearing_var)) - _LOG_2PI
        return np.logaddexp(self.log_inlier + norm - 0.5 * self.gate, self.log_outlier)

    def _inject(
        self,
        pf: ParticleFilter,
        lost: np.ndarray,
        fractions: FloatArray,
        robot: np.ndarray,
        sources: np.ndarray,
        anchors: FloatArray,
        args: tuple,
        range_var: FloatArray,
        bearing_var: FloatArray,
    ) -> None:
        """Replace a share of each lost robot's particles by poses drawn from its gated landmark detections."""
        fractions = np.minimum(fractions, self.config.injection_max_fraction)
        measured_range, measured_bearing = args
        rng = pf.rng
        for b in lost.tolist():
            count = int(rng.binomial(pf.n_particles, fractions[b]))
            if count == 0:
                continue
            indexes = rng.choice(pf.n_particles, size=count, replace=False)
            terms = np.flatnonzero(sources & (robot == b))
            # Split the draws evenly over this step's unexplained landmark detections.
            shares = np.diff(np.linspace(0, count, terms.size + 1).round().astype(np.int64))
            mean = weighted_pose_mean(pf.particles[b : b + 1], pf.weights[b : b + 1])[0][0]
            poses = np.concatenate(
                [
                    landmark_poses(
                        anchors[k, :2], measured_range[k], measured_bearing[k], int(n),
                        float(np.sqrt(range_var[k])), float(np.sqrt(bearing_var[k])), rng,
                        self._ring_angles(anchors[k, :2], mean, int(n), rng),
                    )
                    for k, n in zip(terms.tolist(), shares.tolist(), strict=True)
                ]
            )
            pf.replace(b, indexes, poses)
            self.injected[b] += count

    def _ring_angles(self, landmark: FloatArray, estimate: FloatArray, n: int, rng: np.random.Generator) -> FloatArray:
        """Angles on a landmark's circle: a share near the current estimate (drift), the rest uniform (kidnap)."""
        toward = float(np.arctan2(estimate[1] - landmark[1], estimate[0] - landmark[0]))
        near = rng.random(n) < self.config.injection_near_share
        angles = rng.uniform(-np.pi, np.pi, n)
        angles[near] = toward + self.config.injection_near_std_rad * rng.standard_normal(int(near.sum()))
        return angles

    def _communicated(self, pf: ParticleFilter, teammates: np.ndarray, moves: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Teammates' broadcast estimates, advanced by their own odometry ``moves (K, 2)`` to the measurement times."""
        listed = teammates.tolist()
        robots = sorted(set(listed))  # np.unique's result, without its overhead on a few entries
        mean, covariance = pf.estimate(rows=np.array(robots, dtype=np.int64))
        if len(robots) > 1:
            which = [robots.index(n) for n in listed]
            mean, covariance = mean[which], covariance[which]
        elif len(listed) > 1:
            mean, covariance = np.repeat(mean, len(listed), axis=0), np.repeat(covariance, len(listed), axis=0)
        return UnicycleModel().step(mean, moves[:, 0], moves[:, 1], 1.0), covariance + self.teammate_extra
