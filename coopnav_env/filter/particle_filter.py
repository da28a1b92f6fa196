"""A generic, batched particle filter over planar poses (paper section 2).

``B`` independent filters of ``M`` particles each live in one array
``particles (B, M, 3)`` so one numpy call serves a whole team. Weights are kept
as normalized log weights: they are never NaN and never all zero (an update in
which every particle becomes impossible is rejected and counted in
:attr:`ParticleFilter.rejected_updates`).

Resamplers: :mod:`coopnav_env.filter.resampling`.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopnav_env.backend import resolve_backend
from coopnav_env.filter import kernels, resample_kernels
from coopnav_env.filter.kinematics import BicycleModel, FloatArray, MotionModel, UnicycleModel, wrap_angle
from coopnav_env.filter.resampling import (
    RESAMPLERS,
    IntArray,
    effective_sample_size,
    normalize_log_weights,
    systematic_resample,
)
from coopnav_env.filter.tempering import temper_rows


def weighted_pose_mean(
    particles: FloatArray, weights: FloatArray, min_weight: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """Estimate by paper eq. 4 with the belief covariance.

    Position: weighted mean over particles whose normalized weight exceeds
    ``min_weight`` (all particles if none does); heading: circular mean.

    Args:
        particles: ``(B, M, 3)`` poses.
        weights: ``(B, M)`` normalized weights.
        min_weight: ``w_min`` of eq. 4.

    Returns:
        ``mean (B, 3)`` and ``covariance (B, 3, 3)`` (heading residuals wrapped).
    """
    w = np.where(weights > min_weight, weights, 0.0) if min_weight > 0 else weights
    total = np.sum(w, axis=-1, keepdims=True)
    w = np.where(total > 0, w / np.where(total > 0, total, 1.0), weights)
    mean = np.empty((*particles.shape[:-2], 3), dtype=np.float64)
    mean[..., 0] = np.einsum("bm,bm->b", w, particles[..., 0])
    mean[..., 1] = np.einsum("bm,bm->b", w, particles[..., 1])
    mean[..., 2] = np.arctan2(
        np.einsum("bm,bm->b", w, np.sin(particles[..., 2])),
        np.einsum("bm,bm->b", w, np.cos(particles[..., 2])),
    )
    residual = particles - mean[..., None, :]
    residual[..., 2] = wrap_angle(residual[..., 2])
    # Same sum as einsum("bm,bmi,bmj->bij"), as one batched matmul: several times faster.
    covariance = np.matmul(np.swapaxes(w[..., None] * residual, -1, -2), residual)
    return mean, covariance


@functools.lru_cache(maxsize=64)
def _roughening_constants(n_particles: int, scale: float, min_std: tuple[float, ...]) -> tuple[float, float, float, FloatArray]:
    # ParticleFilter.roughening's constants, computed once per setting (read-only).
    log_uniform = -np.log(n_particles)
    uniform = float(np.exp(np.full(1, log_uniform))[0])  # 1/M as the weights' np.exp gives it
    factor = scale * regularization_bandwidth(n_particles) if scale > 0 else 0.0
    min_var = np.asarray(min_std, dtype=np.float64) ** 2
    min_var.setflags(write=False)
    return float(log_uniform), uniform, factor, min_var


def regularization_bandwidth(n_particles: int, dimension: int = 3) -> float:
    """Optimal Gaussian-kernel bandwidth factor of the regularized PF (Musso, Oudjane and Le Gland, 2001).

    ``h = (4 / (d + 2)) ** (1 / (d + 4)) * M ** (-1 / (d + 4))``: the kernel that
    minimizes the mean integrated squared error for a Gaussian posterior.
    """
    return float((4.0 / (dimension + 2)) ** (1.0 / (dimension + 4)) * n_particles ** (-1.0 / (dimension + 4)))


def roughening_jitter(
    particles: FloatArray,
    scale: float,
    min_std: FloatArray,
    rng: np.random.Generator | None,
    covariance: FloatArray | None = None,
    draws: FloatArray | None = None,
    shrink: float = 1.0,
) -> FloatArray:
    """Gaussian jitter ``(B, M, 3)`` shaped like each cloud's spread, for roughening after resampling.

    Each row gets ``scale * h * L z`` with ``L`` the Cholesky factor of the cloud's
    covariance (heading residuals wrapped) plus ``diag(min_std**2)``, so a cloud
    that collapsed to one point still regains diversity of at least ``min_std``.
    With ``shrink`` < 1 (Liu and West's ``a``, see :meth:`ParticleFilter.roughening_shrink`) the
    displacement also moves each particle to ``mean + shrink * (particle - mean)`` (heading offsets wrapped).

    Args:
        particles: ``(B, M, 3)`` resampled, equally weighted poses.
        scale: multiplies the optimal bandwidth ``h`` (1 = Musso et al.'s choice).
        min_std: ``(3,)`` floor of the kernel's std per axis ([m], [m], [rad]).
        rng: the filter's generator.
        covariance: ``(B, 3, 3)`` each cloud's covariance if the caller has it (e.g. from a
            kernel); None: computed here.
        draws: ``(B, M, 3)`` the standard normals ``z`` if the caller drew them (from each
            row's generator; ``rng`` is then unused); None: drawn from ``rng``.
    """
    n_rows, n_particles = particles.shape[:2]
    mean = None
    if covariance is None or shrink < 1.0:
        mean, own = weighted_pose_mean(particles, np.full((n_rows, n_particles), 1.0 / n_particles), 0.0)
        covariance = own if covariance is None else covariance
    covariance = covariance + np.diag(np.asarray(min_std, dtype=np.float64) ** 2)[None]
    factor = np.linalg.cholesky(covariance)
    if draws is None:
        if rng is None:
            raise ValueError("roughening_jitter needs rng or draws")
        draws = resample_kernels.standard_normal(rng, np.empty((n_rows, n_particles, 3)))
    # (L z) for every particle as one batched matmul: the same sum as einsum("bij,bmj->bmi"), ~8x faster.
    jitter = scale * regularization_bandwidth(n_particles) * (draws @ np.swapaxes(factor, -1, -2))
    if mean is not None and shrink < 1.0:
        offset = particles - mean[:, None, :]
        offset[..., 2] = wrap_angle(offset[..., 2])
        jitter += (shrink - 1.0) * offset
    return jitter


def jitter_particle_constants(
    constants: FloatArray, rows: IntArray, scale: float, prior_std: FloatArray, draws: FloatArray, shrink: float = 1.0
) -> None:
    """Roughening of per-particle constants ``constants[rows]`` (speed scales, steering offsets) by ``draws (R, M)``, in place.

    Each row's bandwidth times its constants' spread, floored at a tenth of its ``prior_std (R,)``
    (:meth:`ParticleFilter.roughen_speed_scale`, :meth:`ParticleFilter.roughen_steering_offset`); with
    ``shrink`` < 1 the constants first move towards their row's mean by that factor, as the poses do.
    """
    bandwidth = scale * regularization_bandwidth(constants.shape[1])
    if kernels.AVAILABLE and constants.dtype == np.float64 and constants.flags.c_contiguous:  # one pass, same bits
        resample_kernels.jitter_constant_rows(constants, np.asarray(rows, dtype=np.int64), bandwidth,
                                              np.ascontiguousarray(prior_std, dtype=np.float64),
                                              np.ascontiguousarray(draws, dtype=np.float64), float(shrink))  # fmt: skip
        return
    chosen = constants[rows]
    spread = np.maximum(chosen.std(axis=1, keepdims=True), 0.1 * prior_std[:, None])
    if shrink < 1.0:
        centre = chosen.mean(axis=1, keepdims=True)
        chosen = centre + shrink * (chosen - centre)
    constants[rows] = chosen + bandwidth * spread * draws


def fold_speed_scale(noise: FloatArray, speed_scale: FloatArray, controls: FloatArray, control_std: FloatArray) -> None:
    """Add each particle's speed scale error to its standard-normal speed draw ``noise (B, M, 2)``, in place.

    The predict step computes ``v + std * n``; ``n + (s - 1) v / std`` turns that into
    ``s v + std * n``. A robot at rest (``std = 0``) has no displacement to scale. The
    predict kernel does the same addition itself (``kernels._predict``, :func:`speed_scale_gain`).
    """
    noise[..., 0] += (speed_scale - 1.0) * speed_scale_gain(controls, control_std)[:, None]


def fold_steering_offset(noise: FloatArray, steering_offset: FloatArray, control_std: FloatArray) -> None:
    """Add each particle's steering offset [rad] to its standard-normal steering draw ``noise (B, M, 2)``, in place.

    The predict step computes ``delta + std * n``; ``n + b / std`` turns that into ``delta + b + std * n``
    (the steering stop then clips the sum, as it clips the true steering with its offset).
    """
    std = control_std[:, 1]
    noise[..., 1] += steering_offset / np.where(std > 0, std, 1.0)[:, None]


def speed_scale_gain(controls: FloatArray, control_std: FloatArray) -> FloatArray:
    """``v / std`` per row ``(B,)`` of :func:`fold_speed_scale` (0 for a robot at rest)."""
    std = control_std[:, 0]
    moving = std > 0
    return np.where(moving, controls[:, 0] / np.where(moving, std, 1.0), 0.0)


NO_SPEED_SCALE = np.zeros((0, 0))
"""The predict kernel's ``speed_scale`` for filters without speed scales."""


def _parallel(particles: FloatArray) -> bool:
    return int(particles.shape[0]) * int(particles.shape[1]) >= kernels.PARALLEL_MIN_PARTICLES


def kernel_motion(model: MotionModel) -> tuple[int, float] | None:
    """``(yaw mode, wheelbase [m])`` the predict kernel needs for ``model``; None for a model it has no form of."""
    if isinstance(model, BicycleModel):
        return kernels.YAW_FROM_STEERING, model.wheelbase_m
    if isinstance(model, UnicycleModel):
        return kernels.YAW_FROM_RATE, 1.0
    return None


def predict_kernel(particles: FloatArray) -> Any:
    """The serial or row-threaded predict kernel for ``particles (B, M, 3)`` (same results)."""
    return kernels.predict_parallel if _parallel(particles) else kernels.predict


def mean_kernel(particles: FloatArray) -> Any:
    """The serial or row-threaded estimate kernel for ``particles (B, M, 3)`` (same results)."""
    return kernels.weighted_pose_mean_parallel if _parallel(particles) else kernels.weighted_pose_mean


class ParticleFilter:
    """``B`` particle filters over poses ``(x, y, theta)``, updated in one call each.

    Args:
        n_filters: B, number of independent filters (one per robot).
        n_particles: M, particles per filter.
        rng: the only source of randomness (the env's generator).
        resampler: ``"systematic"``, ``"stratified"`` or ``"multinomial"``.
        backend: ``"auto"``, ``"numba"`` (fused kernels) or ``"numpy"``; both
            draw the same random numbers and agree to rounding.
    """

    def __init__(
        self,
        n_filters: int,
        n_particles: int,
        rng: np.random.Generator,
        resampler: str = "systematic",
        backend: str = "auto",
    ) -> None:
        if n_filters < 1 or n_particles < 1:
            raise ValueError(f"need n_filters >= 1 and n_particles >= 1, got {n_filters}, {n_particles}")
        if resampler not in RESAMPLERS:
            raise ValueError(f"unknown resampler {resampler!r}; valid: {sorted(RESAMPLERS)}")
        self.rng = rng
        self.backend = resolve_backend(backend)
        self.resample_fn = RESAMPLERS[resampler]
        self.particles: FloatArray = np.zeros((n_filters, n_particles, 3))
        self.log_weights: FloatArray = np.full((n_filters, n_particles), -np.log(n_particles))
        self.rejected_updates = np.zeros(n_filters, dtype=np.int64)
        # (B, M) each particle's hypothesis of the robot's constant odometry speed scale; None: exact odometry.
        self.speed_scale: FloatArray | None = None
        self.speed_scale_std = 0.0
        # (B, M) each particle's hypothesis of the robot's constant steering offset [rad]; None: exact steering.
        self.steering_offset: FloatArray | None = None
        self.steering_offset_std = 0.0
        # (rows, indexes) of the last resample that did something, for state that follows the particles.
        self.last_resample: tuple[IntArray, IntArray] | None = None
        # Each update's log likelihood is tempered to keep this share of the conditional ESS (filter.tempering; 0: off).
        self.tempering_min_ess = 0.0
        # Roughening keeps each cloud's covariance by Liu and West's shrinkage (roughening_shrink; False: inflates it).
        self.roughening_shrinkage = False
        self.last_exponents: FloatArray = np.ones(n_filters)  # each row's exponent in the last tempered update (1: whole)
        self._ess: FloatArray | None = None

    @property
    def n_filters(self) -> int:
        return int(self.particles.shape[0])

    @property
    def n_particles(self) -> int:
        return int(self.particles.shape[1])

    @property
    def weights(self) -> FloatArray:
        """Normalized weights ``(B, M)``."""
        return np.exp(self.log_weights)

    def initialize(self, mean: FloatArray, std: FloatArray) -> None:
        """Gaussian initial belief around ``mean (B, 3)`` with per-axis ``std (3,)`` or ``(B, 3)``."""
        mean = np.asarray(mean, dtype=np.float64).reshape(self.n_filters, 1, 3)
        std = np.broadcast_to(np.asarray(std, dtype=np.float64), (self.n_filters, 3))[:, None, :]
        self.particles = mean + std * self.rng.standard_normal(self.particles.shape)
        self.particles[..., 2] = wrap_angle(self.particles[..., 2])
        self.log_weights = np.full(self.log_weights.shape, -np.log(self.n_particles))
        self._ess = None

    def draw_speed_scale(self, std: float) -> None:
        """Give each particle a constant speed scale ``1 + N(0, std^2)`` (0: none).

        Odometry with a scale error (a wheel radius a few percent off) drifts along the
        track by a fraction of the distance, which white input noise averages away and so
        under-represents; a scale per particle, inherited through resampling, lets the
        measurements select it (augmented-state estimation of a constant parameter).
        """
        self.speed_scale_std = float(std)
        self.speed_scale = 1.0 + std * self.rng.standard_normal(self.log_weights.shape) if std > 0 else None

    def draw_steering_offset(self, std: float) -> None:
        """Give each particle a constant steering offset ``N(0, std^2)`` [rad] (0: none).

        A steering trim ``b`` turns a car at ``v tan(b) / L`` while it drives straight: its heading
        error grows with time and its lateral error with time squared, which white steering noise
        (growing with the square root of time) covers only by being too wide over short stretches.
        Like the speed scale, each particle's offset is inherited through resampling and selected
        by the measurements.
        """
        self.steering_offset_std = float(std)
        self.steering_offset = std * self.rng.standard_normal(self.log_weights.shape) if std > 0 else None

    def predict(
        self,
        model: MotionModel,
        controls: FloatArray,
        control_std: FloatArray,
        dt: float,
        second_limit: float | None = None,
        rows: IntArray | None = None,
    ) -> None:
        """Propagate every particle with its own noisy copy of the controls (eq. 7-8).

        Args:
            model: motion model.
            controls: ``(B, 2)`` inputs of each filter's robot (``(R, 2)`` with ``rows``).
            control_std: ``(B, 2)`` std of the Gaussian input noise per filter (``(R, 2)`` with ``rows``).
            dt: step [s].
            second_limit: clip each particle's noisy second input to ``[-limit, limit]``
                (the steering stop [rad] of a bicycle, which the true steering obeys); None: no clip.
            rows: ``(R,)`` distinct filters to propagate; the others keep their particles (and
                no noise is drawn for them). None: every filter.
        """
        controls = np.asarray(controls, dtype=np.float64)
        control_std = np.asarray(control_std, dtype=np.float64)
        limit = math.inf if second_limit is None else float(second_limit)
        motion = kernel_motion(model)
        if rows is not None:
            self._predict_rows(model, np.asarray(rows, dtype=np.int64), controls, control_std, dt, limit)
            return
        noise = resample_kernels.standard_normal(self.rng, np.empty((*self.particles.shape[:2], 2)))
        if self.steering_offset is not None:
            fold_steering_offset(noise, self.steering_offset, control_std)
        if self.backend == "numba" and motion is not None:
            scale = NO_SPEED_SCALE if self.speed_scale is None else self.speed_scale
            gain = speed_scale_gain(controls, control_std)
            predict_kernel(self.particles)(self.particles, controls, control_std, noise, scale, gain, *motion, dt, limit)
            return
        if self.speed_scale is not None:
            fold_speed_scale(noise, self.speed_scale, controls, control_std)
        u = controls[:, None, :] + noise * control_std[:, None, :]
        self.particles = model.step(self.particles, u[..., 0], np.clip(u[..., 1], -limit, limit), dt)

    def predict_estimate(
        self, model: MotionModel, controls: FloatArray, control_std: FloatArray, dt: float, rows: IntArray,
        mean: FloatArray, covariance: FloatArray, min_weight: float = 0.0,
    ) -> None:  # fmt: skip
        """:meth:`predict` of the filters ``rows``, then :meth:`estimate` of every filter into ``mean (B, 3)``
        and ``covariance (B, 3, 3)``: one kernel call (the same numbers as the two calls)."""
        motion = kernel_motion(model)
        if self.backend == "numba" and motion is not None and not _parallel(self.particles) and self.steering_offset is None:
            rows = np.asarray(rows, dtype=np.int64)
            kernels.predict_estimate(
                self.particles, self.weights, rows, controls, control_std, self.rng, *motion, dt, math.inf,
                float(min_weight), mean, covariance,
            )
            return
        self.predict(model, controls, control_std, dt, rows=rows)
        mean[...], covariance[...] = self.estimate(min_weight)

    def _predict_rows(
        self, model: MotionModel, rows: IntArray, controls: FloatArray, control_std: FloatArray, dt: float, limit: float
    ) -> None:
        """:meth:`predict` of the filters ``rows`` only (same draws per listed row as a full predict of R filters)."""
        motion = kernel_motion(model)
        if self.backend == "numba" and motion is not None and self.speed_scale is None and self.steering_offset is None:
            kernels.predict_rows_drawn(self.particles, rows, controls, control_std, self.rng, *motion, dt, limit)
            return
        noise = self.rng.standard_normal((rows.size, self.n_particles, 2))
        if self.speed_scale is not None:  # the scale enters through the drawn noise (fold_speed_scale)
            fold_speed_scale(noise, self.speed_scale[rows], controls, control_std)
        if self.steering_offset is not None:
            fold_steering_offset(noise, self.steering_offset[rows], control_std)
        u = controls[:, None, :] + noise * control_std[:, None, :]
        self.particles[rows] = model.step(self.particles[rows], u[..., 0], np.clip(u[..., 1], -limit, limit), dt)

    def update(
        self, log_likelihood: FloatArray, mask: NDArray[np.bool_] | None = None, temper: bool = True,
        untempered: FloatArray | None = None,
    ) -> None:
        """Multiply the weights of filters in ``mask`` by ``exp(log_likelihood)``.

        With :attr:`tempering_min_ess` > 0 and ``temper`` each row's log likelihood is first scaled by
        its :func:`~coopnav_env.filter.tempering.tempering_exponents` (the largest exponent <= 1 that
        keeps that share of the conditional ESS); ``untempered`` ``(B, M)``: the part of ``log_likelihood``
        exempt from it (see :func:`~coopnav_env.filter.tempering.temper_rows`).

        Args:
            log_likelihood: ``(B, M)``; ``-inf`` marks an impossible particle.
            mask: ``(B,)`` filters to update (default: all).

        Raises:
            ValueError: if the log likelihood has a NaN or the wrong shape.
        """
        log_likelihood = np.asarray(log_likelihood, dtype=np.float64)
        if log_likelihood.shape != self.log_weights.shape:
            raise ValueError(f"log_likelihood shape {log_likelihood.shape} != {self.log_weights.shape}")
        if np.isnan(log_likelihood).any():
            raise ValueError("log_likelihood contains NaN")
        update_mask = np.ones(self.n_filters, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if temper and self.tempering_min_ess > 0:
            log_likelihood = log_likelihood.copy()  # the caller's array stays as given
            rows = np.flatnonzero(update_mask)
            self.last_exponents = np.ones(self.n_filters)
            self.last_exponents[rows] = temper_rows(
                self.log_weights, log_likelihood, rows, self.tempering_min_ess, untempered
            )
        if self.backend == "numba":
            kernels.add_and_normalize(self.log_weights, log_likelihood, update_mask, self.rejected_updates)
        else:
            combined = self.log_weights + log_likelihood
            possible = np.isfinite(np.max(combined, axis=1))
            self.rejected_updates += (~possible & update_mask).astype(np.int64)
            possible &= update_mask
            self.log_weights[possible] = normalize_log_weights(combined[possible])
        self._ess = None

    def replace(self, row: int, indexes: IntArray, poses: FloatArray) -> None:
        """Replace particles ``indexes`` of filter ``row`` by ``poses``, each given the mean weight 1/M."""
        self.particles[row, indexes] = poses
        self.log_weights[row, indexes] = -np.log(self.n_particles)
        self.log_weights[row] = normalize_log_weights(self.log_weights[row][None, :])[0]
        self._ess = None

    def effective_sample_size(self) -> FloatArray:
        """ESS of each filter ``(B,)`` (eq. 2-3)."""
        if self._ess is None:
            self._ess = effective_sample_size(self.weights)
        return self._ess

    def weights_changed(self) -> None:
        """Say that :attr:`log_weights` was written in place (by a kernel): drops the cached ESS."""
        self._ess = None

    def resample(
        self, threshold_fraction: float, rows: NDArray[np.bool_] | None = None, ess: FloatArray | None = None
    ) -> NDArray[np.bool_]:
        """Resample the filters whose ESS is below ``threshold_fraction * M``.

        Args:
            threshold_fraction: ESS threshold as a share of M.
            rows: ``(B,)`` filters to consider (e.g. those just updated: the ESS of the
                others has not changed); None: all.
            ess: ``(B,)`` the ESS of every filter if the caller has it (a kernel's, ``inf`` for
                filters not to consider); overrides ``rows``.

        Returns:
            ``(B,)`` mask of the filters that were resampled (their weights reset to 1/M).
        """
        if ess is None and rows is None:
            ess = self.effective_sample_size()
        elif ess is None:
            ess = np.full(self.n_filters, np.inf)
            ess[rows] = effective_sample_size(np.exp(self.log_weights[rows]))
        needed = ess < threshold_fraction * self.n_particles
        if needed.any():
            chosen = np.flatnonzero(needed)
            weights = np.exp(self.log_weights[chosen])
            if self.backend == "numba":
                if self.resample_fn is systematic_resample:
                    # Same draws as systematic_resample: one uniform offset per row.
                    offsets = self.rng.random((len(chosen), 1))[:, 0]
                    indexes = np.empty((len(chosen), self.n_particles), dtype=np.int64)
                    resample_kernels.systematic_resample_rows(weights, offsets, indexes)
                else:
                    indexes = self.resample_fn(weights, self.rng)
                resample_kernels.gather_rows(self.particles, chosen, indexes)
            else:
                indexes = self.resample_fn(weights, self.rng)
                self.particles[chosen] = np.take_along_axis(self.particles[chosen], indexes[..., None], axis=1)
            self.gather_particle_constants(chosen, indexes)
            self.log_weights[chosen] = -np.log(self.n_particles)
            self._ess = None
            self.last_resample = (chosen, indexes)
        else:
            self.last_resample = None
        return needed

    def resample_and_roughen(
        self, threshold_fraction: float, scale: float, min_std: FloatArray, ess: FloatArray | None = None
    ) -> NDArray[np.bool_]:
        """:meth:`resample` then :meth:`roughen` of the resampled filters (by their clouds' covariance).

        One kernel call for the systematic resampler on the numba backend (its jitter equals the
        numpy one's to rounding); ``ess`` as in :meth:`resample`. Returns the resampled mask.
        """
        ess = self.effective_sample_size() if ess is None else ess
        threshold = threshold_fraction * self.n_particles
        if not self.fused_resampling():
            resampled = self.resample(threshold_fraction, ess=ess)
            if resampled.any() and scale > 0:
                # The numba backend's kernel computes the clouds' covariance itself: the estimate only serves numpy's.
                covariance = None if self.backend == "numba" else self.estimate(rows=np.flatnonzero(resampled))[1]
                self.roughen(resampled, scale, min_std, covariance)
        elif (resampled := ess < threshold).any():  # else no kernel call (passing the generator costs ~10 us)
            constants = self.roughening(scale, min_std)
            resample_kernels.resample_roughen(self.particles, self.log_weights, ess, threshold, self.rng, *constants, resampled)
            self._ess = None
        return resampled

    def fused_resampling(self) -> bool:
        """Whether :meth:`resample_and_roughen` runs as :func:`resample_kernels.resample_roughen` (which callers may fuse)."""
        return (
            self.backend == "numba" and self.resample_fn is systematic_resample and self.speed_scale is None
            and not self.roughening_shrinkage
            and self.steering_offset is None
        )  # fmt: skip

    def roughening(self, scale: float, min_std: FloatArray) -> tuple[float, float, float, FloatArray]:
        """:func:`resample_kernels.resample_roughen`'s constants: ``log 1/M``, ``1/M``, ``scale * h`` (0: none),
        ``min_std**2``."""
        return _roughening_constants(self.n_particles, float(scale), tuple(np.asarray(min_std, dtype=np.float64).tolist()))

    def roughening_shrink(self, scale: float) -> float:
        """Liu and West's shrinkage factor ``a = sqrt(1 - (scale h)^2)`` of a roughening at ``scale`` (1: none).

        Moving each particle to ``mean + a (particle - mean)`` before a jitter of covariance ``(scale h)^2 C`` keeps
        the cloud's mean and covariance ``C`` (Liu and West, 2001); without it every resampling inflates ``C`` by
        ``1 + (scale h)^2``, which near a beacon that triggers resampling at every step keeps the belief wider than
        its errors. 1 unless :attr:`roughening_shrinkage`.
        """
        if not self.roughening_shrinkage or scale <= 0:
            return 1.0
        bandwidth = scale * regularization_bandwidth(self.n_particles)
        if bandwidth >= 1.0:
            raise ValueError(f"roughening shrinkage needs scale * h < 1, got {bandwidth:.3f}")
        return float(np.sqrt(1.0 - bandwidth**2))

    def roughen(
        self, rows: NDArray[np.bool_], scale: float, min_std: FloatArray, covariance: FloatArray | None = None
    ) -> None:
        """Regularize the filters in ``rows`` (just resampled): jitter every particle by the cloud's kernel.

        See :func:`roughening_jitter` (``covariance`` ``(R, 3, 3)`` of the selected clouds, if
        known); a no-op when ``scale`` is 0 or no row is selected.
        """
        selected = np.flatnonzero(rows)
        if scale <= 0 or len(selected) == 0:
            return
        if self.backend == "numba":  # the clouds' covariance is the kernel's own (the same under equal weights)
            draws = resample_kernels.standard_normal(self.rng, np.empty((len(selected), 3 * self.n_particles)))
            _, uniform, factor, min_var = self.roughening(scale, min_std)
            shrink = self.roughening_shrink(scale)
            resample_kernels.roughen_rows(self.particles, selected, draws, factor, min_var, uniform, shrink)
        else:
            jitter = roughening_jitter(
                self.particles[selected], scale, min_std, self.rng, covariance, shrink=self.roughening_shrink(scale)
            )
            moved = self.particles[selected] + jitter
            moved[..., 2] = wrap_angle(moved[..., 2])
            self.particles[selected] = moved
        self.roughen_speed_scale(selected, scale)
        self.roughen_steering_offset(selected, scale)

    def gather_particle_constants(self, rows: IntArray, indexes: IntArray) -> None:
        """Resampling of the filters ``rows (R,)`` by ``indexes (R, M)``: each particle keeps its speed scale and offset.

        Both per-particle constants (speed scale, steering offset) follow their particles.
        """
        if self.speed_scale is not None:
            self.speed_scale[rows] = np.take_along_axis(self.speed_scale[rows], indexes, axis=1)
        self.gather_steering_offset(rows, indexes)

    def gather_steering_offset(self, rows: IntArray, indexes: IntArray) -> None:
        """Resampling of the filters ``rows (R,)`` by ``indexes (R, M)``: each particle keeps its steering offset."""
        if self.steering_offset is not None:
            self.steering_offset[rows] = np.take_along_axis(self.steering_offset[rows], indexes, axis=1)

    def roughen_steering_offset(self, rows: IntArray, scale: float) -> None:
        """Roughening of the filters ``rows (R,)``' steering offsets, after the speed scales (see :meth:`roughen_speed_scale`)."""
        if self.steering_offset is None or scale <= 0 or len(rows) == 0:
            return
        draws = resample_kernels.standard_normal(self.rng, np.empty((len(rows), self.n_particles)))
        jitter_particle_constants(self.steering_offset, rows, scale, np.full(len(rows), self.steering_offset_std), draws,
                                  self.roughening_shrink(scale))  # fmt: skip

    def roughen_speed_scale(self, rows: IntArray, scale: float) -> None:
        """Roughening of the filters ``rows (R,)``' speed scales, after their poses' (the same draws order everywhere).

        The pose kernel's bandwidth times the scales' spread, floored at a tenth of their prior std.
        """
        if self.speed_scale is None or scale <= 0 or len(rows) == 0:
            return
        draws = resample_kernels.standard_normal(self.rng, np.empty((len(rows), self.n_particles)))
        jitter_particle_constants(self.speed_scale, rows, scale, np.full(len(rows), self.speed_scale_std), draws,
                                  self.roughening_shrink(scale))  # fmt: skip

    def estimate(self, min_weight: float = 0.0, rows: IntArray | None = None) -> tuple[FloatArray, FloatArray]:
        """Pose estimate ``(B, 3)`` and covariance ``(B, 3, 3)`` (eq. 4); of filters ``rows (R,)`` only if given."""
        if rows is not None and self.backend == "numba":  # the rows in place, not a copy of their particles
            rows = np.asarray(rows, dtype=np.int64)
            mean, covariance = np.empty((rows.size, 3)), np.empty((rows.size, 3, 3))
            weights = np.exp(self.log_weights[rows])
            kernels.weighted_pose_mean_rows(self.particles, weights, rows, float(min_weight), mean, covariance)
            return mean, covariance
        particles = self.particles if rows is None else self.particles[rows]
        weights = np.exp(self.log_weights if rows is None else self.log_weights[rows])
        if self.backend == "numba":
            mean = np.empty((particles.shape[0], 3))
            covariance = np.empty((particles.shape[0], 3, 3))
            mean_kernel(particles)(particles, weights, float(min_weight), mean, covariance)
            return mean, covariance
        return weighted_pose_mean(particles, weights, min_weight)
