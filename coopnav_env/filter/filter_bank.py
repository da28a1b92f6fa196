"""E envs' particle filters in one particle array: one kernel call per batched stage.

Each env keeps its own :class:`~coopnav_env.filter.particle_filter.ParticleFilter`
(its own generator, used by its :class:`~coopnav_env.filter.localization.CooperativeLocalizer`),
but the filters' ``particles`` and ``log_weights`` are views on rows ``e*B .. (e+1)*B`` of
one ``(E*B, M, 3)`` array. Predict and estimate then run once for all E*B rows: env e's
noise is drawn from env e's generator in the order its own ``predict`` draws it (bulk
draws, outside the threaded kernel), so env e's numbers are those of a filter alone,
for any thread count. A filter that replaced its arrays (``initialize``, the numpy
backend's ``predict``) is re-adopted by :meth:`FilterBank.sync`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from coopnav_env.filter.kinematics import FloatArray, MotionModel
from coopnav_env.filter.particle_filter import ParticleFilter, fold_speed_scale, kernel_motion, mean_kernel, predict_kernel


class FilterBank:
    """Rows of E filters of ``B`` rows and ``M`` particles each, stored together.

    Args:
        n_envs: E.
        n_filters: B, rows per env (robots).
        n_particles: M.
    """

    def __init__(self, n_envs: int, n_filters: int, n_particles: int) -> None:
        self.n_filters = n_filters
        self.particles: FloatArray = np.zeros((n_envs * n_filters, n_particles, 3))
        self.log_weights: FloatArray = np.full((n_envs * n_filters, n_particles), -np.log(n_particles))
        self._noise = np.empty((n_envs * n_filters, n_particles, 2))

    def _rows(self, e: int) -> slice:
        return slice(e * self.n_filters, (e + 1) * self.n_filters)

    def sync(self, filters: Sequence[ParticleFilter]) -> None:
        """Make every filter's arrays views on the bank again (copying in any it replaced)."""
        for e, pf in enumerate(filters):
            rows = self._rows(e)
            if pf.particles.base is not self.particles:
                self.particles[rows] = pf.particles
                pf.particles = self.particles[rows]
            if pf.log_weights.base is not self.log_weights:
                self.log_weights[rows] = pf.log_weights
                pf.log_weights = self.log_weights[rows]

    def predict(
        self,
        filters: Sequence[ParticleFilter],
        model: MotionModel,
        controls: FloatArray,
        control_std: FloatArray,
        dt: float,
        second_limit: float | None = None,
    ) -> None:
        """:meth:`ParticleFilter.predict` of every filter, ``controls`` and ``control_std`` as ``(E*B, 2)``."""
        self.sync(filters)
        motion = kernel_motion(model)
        if motion is None or not all(pf.backend == "numba" for pf in filters):  # the numpy reference, filter by filter
            for e, pf in enumerate(filters):
                rows = self._rows(e)
                pf.predict(model, controls[rows], control_std[rows], dt, second_limit)
            self.sync(filters)
            return
        for e, pf in enumerate(filters):
            rows = self._rows(e)
            pf.rng.standard_normal(out=self._noise[rows])
            if pf.speed_scale is not None:
                fold_speed_scale(self._noise[rows], pf.speed_scale, controls[rows], control_std[rows])
        limit = math.inf if second_limit is None else float(second_limit)
        predict_kernel(self.particles)(
            self.particles, np.ascontiguousarray(controls, dtype=np.float64),
            np.ascontiguousarray(control_std, dtype=np.float64), self._noise, *motion, dt, limit,
        )  # fmt: skip

    def estimate(self, filters: Sequence[ParticleFilter], min_weight: float = 0.0) -> tuple[FloatArray, FloatArray]:
        """Means ``(E*B, 3)`` and covariances ``(E*B, 3, 3)`` of every filter (eq. 4), one kernel call."""
        self.sync(filters)
        if not all(pf.backend == "numba" for pf in filters):
            parts = [pf.estimate(min_weight) for pf in filters]
            return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        n_rows = self.particles.shape[0]
        mean, covariance = np.empty((n_rows, 3)), np.empty((n_rows, 3, 3))
        mean_kernel(self.particles)(self.particles, np.exp(self.log_weights), float(min_weight), mean, covariance)
        return mean, covariance
