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
   Per robot, slow and fast running averages of the per-term likelihood
   (:class:`~coopnav_env.filter.recovery.LikelihoodMonitor`; a gated term counts
   with its best particle's value) measure whether the recent sightings fit the
   belief. When a landmark term was gated *and* ``1 - w_fast / w_slow`` has reached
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

from typing import TYPE_CHECKING

import numpy as np

from coopnav_env.filter.kinematics import FloatArray, UnicycleModel
from coopnav_env.filter.likelihood import accumulate_term_log_likelihood, extra_variances
from coopnav_env.filter.particle_filter import ParticleFilter, weighted_pose_mean
from coopnav_env.filter.recovery import LikelihoodMonitor, landmark_poses
from coopnav_env.mrclam.terms import TermPlan

if TYPE_CHECKING:
    from coopnav_env.mrclam.replay import ReplayConfig

_LOG_2PI = float(np.log(2.0 * np.pi))


class Fuser:
    """Applies the planned terms of measurement steps to the batched filter; counts what it did.

    Attributes:
        terms_used: ``(B, 2)`` terms fused per robot: landmark, teammate.
        gated: ``(B,)`` terms rejected by the gate.
        injected: ``(B,)`` particles replaced by recovery draws.
    """

    def __init__(
        self, plan: TermPlan, landmark_xy: FloatArray, config: ReplayConfig, n_robots: int
    ) -> None:
        self.plan = plan
        self.config = config
        self.landmark_poses = np.column_stack([landmark_xy, np.zeros(len(landmark_xy))])
        self.model = config.measurement_model()
        self.log_inlier = float(np.log1p(-config.outlier_probability))
        self.log_outlier = float(np.log(config.outlier_probability) - np.log(config.outlier_range_max_m) - _LOG_2PI)
        self.gate = -2.0 * float(np.log(config.gate_probability))
        self.monitor = LikelihoodMonitor(n_robots, config.injection_alpha_slow, config.injection_alpha_fast)
        self.terms_used = np.zeros((n_robots, 2), dtype=np.int64)
        self.gated = np.zeros(n_robots, dtype=np.int64)
        self.injected = np.zeros(n_robots, dtype=np.int64)
        self.min_std = np.asarray(config.roughening_min_std, dtype=np.float64)

    def apply(self, pf: ParticleFilter, step: int) -> None:
        """Fuse the terms of ``step`` (each robot's clock is at its measurement time)."""
        rows = slice(int(self.plan.offsets[step]), int(self.plan.offsets[step + 1]))
        if rows.start == rows.stop:
            return
        plan = self.plan
        robot = plan.robot[rows]
        landmark = plan.is_landmark(rows)
        anchors = np.empty((robot.size, 3))
        anchors[landmark] = self.landmark_poses[plan.anchor[rows][landmark]]
        covariances = None
        if not landmark.all():
            covariances = np.zeros((robot.size, 3, 3))
            teammates = plan.anchor[rows][~landmark] - plan.n_landmarks
            moves = plan.teammate_move[rows][~landmark]
            anchors[~landmark], covariances[~landmark] = self._communicated(pf, teammates, moves)
            if not self.config.teammate_uncertainty:
                covariances = None
        measured_range = plan.measured_range[rows]
        growth = (self.config.range_sigma_per_m * measured_range) ** 2
        range_var, bearing_var = extra_variances(robot.size, plan.robot_observes[rows], measured_range, covariances, growth)
        range_var += self.config.range_sigma_m**2
        bearing_var += self.config.bearing_sigma_rad**2
        args = (anchors, plan.robot_observes[rows], measured_range, plan.measured_bearing[rows], covariances)
        mixture, best, gated = self._evaluate(pf, robot, args, range_var, bearing_var)
        keep = ~gated
        self.gated += np.bincount(robot[gated], minlength=pf.n_filters)
        # Per robot: log of the weighted mean likelihood of its fused terms (the update's normalizer)...
        log_mean = np.zeros(pf.n_filters)
        if keep.any():
            kinds = 2 * robot[keep] + (~landmark[keep]).astype(np.int64)  # terms_used[robot, kind] as a flat index
            self.terms_used += np.bincount(kinds, minlength=self.terms_used.size).reshape(self.terms_used.shape)
            total = np.zeros(pf.log_weights.shape)
            np.add.at(total, robot[keep], mixture[keep])  # not a one-hot matmul: 0 * -inf would be NaN
            mask = np.zeros(pf.n_filters, dtype=bool)
            mask[robot[keep]] = True
            before = pf.log_weights[:, 0].copy()
            pf.update(total, mask)
            log_mean = np.where(mask, before + total[:, 0] - pf.log_weights[:, 0], 0.0)
            resampled = pf.resample(self.config.resample_threshold)
            pf.roughen(resampled, self.config.roughening_scale, self.min_std)
        if self.config.injection:
            # ... plus, for each gated term, its best particle's likelihood (an upper bound of the mean).
            log_mean += np.bincount(robot[gated], weights=best[gated], minlength=pf.n_filters)
            counts = np.bincount(robot, minlength=pf.n_filters)
            self.monitor.observe(log_mean / np.maximum(counts, 1), counts > 0)
            suspicious = np.unique(robot[landmark & gated])
            if suspicious.size:
                fractions = self.monitor.injection_fraction()
                lost = suspicious[fractions[suspicious] >= self.config.injection_min_fraction]
                self._inject(pf, lost, fractions, robot, landmark & gated, anchors, args, range_var, bearing_var)

    def _evaluate(
        self, pf: ParticleFilter, robot: np.ndarray, args: tuple, range_var: FloatArray, bearing_var: FloatArray
    ) -> tuple[FloatArray, FloatArray, np.ndarray]:
        """Mixture log likelihood ``(K, M)`` of each term, its best value ``(K,)``, and the gated terms ``(K,)``."""
        anchors, observes, measured_range, measured_bearing, covariances = args
        mixture = accumulate_term_log_likelihood(
            self.model,
            pf.particles[robot],
            np.arange(robot.size),
            anchors,
            observes,
            measured_range,
            measured_bearing,
            covariances,
            backend=pf.backend,
            extra_range_var=(self.config.range_sigma_per_m * measured_range) ** 2,
        )
        # The mixture is increasing in the Gaussian density, so the gate on the best particle's
        # Mahalanobis distance is a threshold on its mixture value.
        norm = -0.5 * (np.log(range_var) + np.log(bearing_var)) - _LOG_2PI
        threshold = np.logaddexp(self.log_inlier + norm - 0.5 * self.gate, self.log_outlier)
        best = mixture.max(axis=1)
        return mixture, best, best < threshold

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
        measured_range, measured_bearing = args[2], args[3]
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
        mean, covariance = pf.estimate()
        extra = np.diag([self.config.teammate_extra_std_m**2] * 2 + [self.config.teammate_extra_heading_std_rad**2])
        return UnicycleModel().step(mean[teammates], moves[:, 0], moves[:, 1], 1.0), covariance[teammates] + extra
