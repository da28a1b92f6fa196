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
from numpy.typing import NDArray

from coopnav_env.filter import batch_kernels, kernels, resample_kernels
from coopnav_env.filter.intersection import widen_for_round
from coopnav_env.filter.kinematics import FloatArray, MotionModel
from coopnav_env.filter.likelihood import MeasurementModel, extra_variances
from coopnav_env.filter.localization import PendingUpdate
from coopnav_env.filter.measurements import BEACON
from coopnav_env.filter.particle_filter import (
    NO_SPEED_SCALE,
    ParticleFilter,
    fold_speed_scale,
    fold_steering_offset,
    jitter_particle_constants,
    kernel_motion,
    mean_kernel,
    predict_kernel,
    speed_scale_gain,
)
from coopnav_env.filter.resampling import effective_sample_size, systematic_resample
from coopnav_env.filter.tempering import temper_rows
from coopnav_env.filter.terms import TermBatch

Rounds = list[tuple[TermBatch, FloatArray, FloatArray]]
"""One env's intersection rounds (:meth:`CooperativeLocalizer.intersection_rounds`)."""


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
        self.rejected_updates = np.zeros(n_envs * n_filters, dtype=np.int64)
        # Each filter's per-particle speed scales (ParticleFilter.speed_scale), when it has them.
        self.speed_scale: FloatArray = np.ones((n_envs * n_filters, n_particles))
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
            if pf.rejected_updates.base is not self.rejected_updates:
                self.rejected_updates[rows] = pf.rejected_updates
                pf.rejected_updates = self.rejected_updates[rows]
            if pf.speed_scale is not None and pf.speed_scale.base is not self.speed_scale:
                self.speed_scale[rows] = pf.speed_scale
                pf.speed_scale = self.speed_scale[rows]

    def _handles(self, filters: Sequence[ParticleFilter]) -> NDArray[np.uint64]:
        """The filters' generators as :func:`.resample_kernels.generator_handles`."""
        return resample_kernels.handles_for([pf.rng for pf in filters])

    def _scaled(self, filters: Sequence[ParticleFilter]) -> bool:
        """Whether every filter has speed scales, as views on :attr:`speed_scale` (after :meth:`sync`)."""
        return all(pf.speed_scale is not None and pf.speed_scale.base is self.speed_scale for pf in filters)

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
        envs = np.arange(len(filters) + 1)  # env e's draws fill its rows of the noise, in order
        resample_kernels.fill_normal_blocks(self._handles(filters), envs, self._noise.reshape(len(filters), -1))
        scale = NO_SPEED_SCALE
        if self._scaled(filters):  # the kernel folds the speed scales into the draws
            scale = self.speed_scale
        elif any(pf.speed_scale is not None for pf in filters):
            for e, pf in enumerate(filters):
                if pf.speed_scale is not None:
                    rows = self._rows(e)
                    fold_speed_scale(self._noise[rows], pf.speed_scale, controls[rows], control_std[rows])
        for e, pf in enumerate(filters):  # the steering offsets enter through the drawn noise as well
            if pf.steering_offset is not None:
                rows = self._rows(e)
                fold_steering_offset(self._noise[rows], pf.steering_offset, control_std[rows])
        controls = np.ascontiguousarray(controls, dtype=np.float64)
        control_std = np.ascontiguousarray(control_std, dtype=np.float64)
        limit = math.inf if second_limit is None else float(second_limit)
        predict_kernel(self.particles)(
            self.particles, controls, control_std, self._noise, scale, speed_scale_gain(controls, control_std), *motion,
            dt, limit,
        )  # fmt: skip

    def estimate(
        self, filters: Sequence[ParticleFilter], min_weight: float = 0.0,
        known: tuple[FloatArray, FloatArray] | None = None,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Means ``(E*B, 3)``, covariances ``(E*B, 3, 3)`` (eq. 4, one kernel call) and ESS ``(E*B,)`` of every filter.

        ``known``: :attr:`weights_after_update`, when no weight changed since (the caller knows: no injection).
        """
        self.sync(filters)
        if known is None:
            weights = np.exp(self.log_weights)  # once for both
            ess = effective_sample_size(weights)
        else:
            weights, ess = known
        if not all(pf.backend == "numba" for pf in filters):
            parts = [pf.estimate(min_weight) for pf in filters]
            return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]), ess
        n_rows = self.particles.shape[0]
        mean, covariance = np.empty((n_rows, 3)), np.empty((n_rows, 3, 3))
        mean_kernel(self.particles)(self.particles, weights, float(min_weight), mean, covariance)
        return mean, covariance, ess

    def can_batch(self, filters: Sequence[ParticleFilter]) -> bool:
        """Whether the batched kernels serve ``filters`` (numba available, every filter on the numba backend)."""
        return kernels.AVAILABLE and all(pf.backend == "numba" for pf in filters)

    def intersect(self, filters: Sequence[ParticleFilter], model: MeasurementModel, rounds: Sequence[Rounds]) -> None:
        """Every env's :meth:`CooperativeLocalizer._intersect` of its ``rounds[e]``, round by round for all envs at once.

        Round r of every env that has one is one call each of the pose mean, the intersection weight,
        the widening, the likelihood kernel and the update: each env's rows and terms keep their order
        and every step is row by row (or term by term), so env e's numbers are those of its own
        ``_intersect``. Call with the filters on the numba backend (:meth:`can_batch`).
        """
        self.sync(filters)
        n = self.n_filters
        noise = np.array([model.range_sigma_m**2, model.bearing_sigma_rad**2])
        for r in range(max((len(each) for each in rounds), default=0)):
            envs = [e for e, each in enumerate(rounds) if len(each) > r]
            parts = [rounds[e][r] for e in envs]
            robots = np.concatenate([terms.robots + e * n for e, (terms, _, _) in zip(envs, parts, strict=True)])
            observes = np.concatenate([terms.robot_observes for terms, _, _ in parts])
            ranges = np.concatenate([terms.ranges for terms, _, _ in parts])
            bearings = np.concatenate([terms.bearings for terms, _, _ in parts])
            anchors = np.concatenate([poses for _, poses, _ in parts])
            covariances = np.concatenate([covs for *_, covs in parts])
            rows, term_rows = np.unique(robots, return_inverse=True)
            used, inflated = widen_for_round(
                self.particles, np.exp(self.log_weights[rows]), rows, term_rows.ravel(), anchors, observes, ranges,
                covariances, noise, model.teammate_second_order,
            )  # fmt: skip
            if used.any():
                self._update_rows(model, robots[used], anchors[used], observes[used], ranges[used], bearings[used], inflated)
        for pf in filters:
            pf.weights_changed()

    def _update_rows(
        self, model: MeasurementModel, robots: NDArray[np.int64], anchors: FloatArray, observes: NDArray[np.bool_],
        ranges: FloatArray, bearings: FloatArray, covariances: FloatArray,
    ) -> None:
        """The rows' ``ParticleFilter.update`` by their terms (sorted by row, a row's pairs adjacent), one kernel call each."""
        range_var, bearing_var = extra_variances(
            len(robots), observes, ranges, covariances, second_order=model.teammate_second_order
        )
        rows, starts = np.unique(robots, return_index=True)
        bounds = np.append(starts, len(robots)).astype(np.int64)
        pair_next = np.zeros(len(robots), dtype=np.bool_)
        pair_next[:-1] = (robots[:-1] == robots[1:]) & np.all(anchors[:-1] == anchors[1:], axis=1)
        total = np.empty(self.log_weights.shape)  # only the listed rows are written and read
        params, kind = batch_kernels.kernel_parameters(model)
        rows = rows.astype(np.int64)
        batch_kernels.row_log_likelihood(
            self.particles, rows, bounds, bounds[1:], np.ascontiguousarray(anchors), np.ascontiguousarray(observes), ranges,
            bearings, range_var, bearing_var, params, kind, pair_next, total,
        )  # fmt: skip
        if np.isnan(total[rows]).any():
            raise ValueError("log_likelihood contains NaN")
        # Not tempered (ParticleFilter.update(temper=False)): the widening made room for the whole likelihood.
        batch_kernels.add_and_normalize_rows(self.log_weights, total, rows, self.rejected_updates)

    def product_log_likelihood(
        self, filters: Sequence[ParticleFilter], model: MeasurementModel, pendings: Sequence[PendingUpdate | None],
        anchor_uncertainty: bool,
    ) -> FloatArray:
        """Every env's :meth:`CooperativeLocalizer.product_log_likelihood` as ``(E*B, M)``, one kernel call.

        ``pendings[e]``: env e's terms (None: none); ``anchor_uncertainty``: widen each term by its
        anchor's covariance (``teammate_uncertainty``). Rows without terms are 0.
        """
        self.sync(filters)
        total = np.zeros(self.log_weights.shape)
        groups = [(e, group, poses, covs) for e, p in enumerate(pendings) if p is not None
                  for group, poses, covs in zip(p.groups, p.poses, p.covariances, strict=True)]  # fmt: skip
        if not groups:
            return self._add_sessions(total, pendings)
        # Terms ordered by row, then group (teammate products first), then their order within the env.
        row_of = np.concatenate([group.robots + e * self.n_filters for e, group, _, _ in groups])
        anchors = np.concatenate([poses for _, _, poses, _ in groups])
        observes = np.concatenate([group.robot_observes for _, group, _, _ in groups])
        ranges = np.concatenate([group.ranges for _, group, _, _ in groups])
        bearings = np.concatenate([group.bearings for _, group, _, _ in groups])
        beacon_only = all(group.anchors[0] == BEACON for _, group, _, _ in groups)
        runs = batch_kernels.sorted_runs(row_of) if beacon_only else None
        if runs is not None:
            # The common step: beacon terms alone, already in row order (what the sort would leave), one group,
            # every anchor the beacon's pose: no sort, no gathers, no teammate products before a row's terms.
            # The beacon's pose is exact (zero covariance): extra_variances would add +0.0 to every term.
            bounds, rows, pair_next = runs
            splits = bounds[:-1]
            range_var = bearing_var = np.zeros(len(row_of))  # one array for both: the kernel only reads them
        else:
            covariances = np.concatenate([covs for *_, covs in groups]) if anchor_uncertainty else None
            group_of = np.concatenate([np.full(len(group.robots), int(group.anchors[0] == BEACON)) for _, group, _, _ in groups])
            order = np.lexsort((group_of, row_of))
            row_of, group_of = row_of[order], group_of[order]
            anchors, observes, ranges, bearings = anchors[order], observes[order], ranges[order], bearings[order]
            covariances = covariances[order] if covariances is not None else None
            runs = batch_kernels.sorted_runs(row_of)
            assert runs is not None  # row_of is sorted now
            bounds, rows, _ = runs
            starts = bounds[:-1]
            # A row's first-group terms end where its second group (beacon terms) begins.
            splits = starts + np.add.reduceat(group_of == 0, starts)
            pair_next = np.zeros(len(row_of), dtype=np.bool_)
            same_group = (row_of[:-1] == row_of[1:]) & (group_of[:-1] == group_of[1:])
            pair_next[:-1] = same_group & np.all(anchors[:-1] == anchors[1:], axis=1)
            range_var, bearing_var = extra_variances(
                len(row_of), observes, ranges, covariances, second_order=model.teammate_second_order
            )
        params, kind = batch_kernels.kernel_parameters(model)
        batch_kernels.row_log_likelihood(
            self.particles, np.asarray(rows, dtype=np.int64), np.asarray(bounds, dtype=np.int64),
            np.asarray(splits, dtype=np.int64), anchors,
            observes, ranges, bearings, range_var, bearing_var, params, kind, pair_next, total,
        )  # fmt: skip
        return self._add_sessions(total, pendings)

    def _add_sessions(self, total: FloatArray, pendings: Sequence[PendingUpdate | None]) -> FloatArray:
        """Each env's anchor-session increments added after its products, as the localizer sums them."""
        for e, pending in enumerate(pendings):
            if pending is not None and pending.sessions is not None:
                total[self._rows(e)] += pending.sessions
        return total

    weights_after_update: tuple[FloatArray, FloatArray] | None = None
    """After the batched :meth:`update_and_resample`: every row's ``exp(log_weights)`` ``(E*B, M)`` and ESS
    ``(E*B,)`` as they stand at its end, for :meth:`estimate` to reuse (None: not computed this step)."""

    exponents: FloatArray | None = None
    """After :meth:`update_and_resample`: every row's tempering exponent ``(E*B,)`` (1: the whole likelihood)."""

    roughened: tuple[NDArray[np.int64], FloatArray] | None = None
    """After :meth:`update_and_resample`: the roughened rows ``(R,)`` and their particles before the jitter
    ``(R, M, 3)`` (None: nothing roughened), for state that follows the particles' moves."""

    def update_and_resample(
        self,
        filters: Sequence[ParticleFilter],
        total: FloatArray,
        mask: NDArray[np.bool_],
        threshold_fraction: float,
        roughening_scale: float,
        min_std: FloatArray,
        keep_roughened: bool = False,
        untempered: FloatArray | None = None,
    ) -> list[tuple[NDArray[np.int64], NDArray[np.int64]] | None]:
        """Each filter's ``update(total, mask)``, ``resample`` and ``roughen``, batched over all rows.

        Returns per env the ``(rows, indexes)`` of its resampling (rows of its own filter; None:
        none), for state that follows the particles (the localizer's anchor sessions). Particles'
        speed scales and steering offsets are gathered and roughened here, after the poses, as the filter's own
        calls do.

        ``total (E*B, M)``, ``mask (E*B,)``. Env e draws its resampling offsets, then its
        roughening noise, from its own generator: the draws of its own three calls. Call after
        :meth:`predict` in the same step. ``keep_roughened``: record :attr:`roughened`. ``untempered (E*B, M)``:
        the part of ``total`` exempt from tempering (the anchor sessions' increments; None: none).
        """
        n_particles = self.particles.shape[1]
        self.roughened = None
        self.weights_after_update = None
        if not self.can_batch(filters) or any(pf.resample_fn is not systematic_resample for pf in filters):
            followed: list[tuple[NDArray[np.int64], NDArray[np.int64]] | None] = []
            moved_rows, moved_from = [], []
            self.exponents = np.ones(len(total))
            for e, pf in enumerate(filters):
                rows = self._rows(e)
                pf.update(total[rows], mask[rows], untempered=None if untempered is None else untempered[rows])
                self.exponents[rows] = pf.last_exponents
                resampled = pf.resample(threshold_fraction)
                followed.append(pf.last_resample)
                if keep_roughened:
                    moved_rows.append(np.flatnonzero(resampled) + e * self.n_filters)
                    moved_from.append(pf.particles[resampled])  # a boolean mask: a copy
                pf.roughen(resampled, roughening_scale, min_std)
            self.sync(filters)
            if keep_roughened and roughening_scale > 0:
                self.roughened = (np.concatenate(moved_rows), np.concatenate(moved_from))
            return followed
        if np.isnan(np.min(total)):  # a minimum is NaN when any entry is: no (E*B, M) mask to allocate
            raise ValueError("log_likelihood contains NaN")
        updated = np.flatnonzero(mask)
        tempering = _shared([pf.tempering_min_ess for pf in filters], "temper their likelihoods", 0.0)
        self.exponents = np.ones(len(total))
        if tempering > 0:
            total = total.copy()  # the caller's array stays as given
            self.exponents[updated] = temper_rows(self.log_weights, total, updated, tempering, untempered)
        batch_kernels.add_and_normalize_rows(self.log_weights, total, updated, self.rejected_updates)
        weights = np.exp(self.log_weights)
        ess = effective_sample_size(weights)
        chosen = np.flatnonzero(ess < threshold_fraction * n_particles)
        for pf in filters:
            pf.weights_changed()
        self.weights_after_update = (weights, ess)
        if len(chosen) == 0:
            return [None] * len(filters)
        env_of = chosen // self.n_filters  # sorted, as chosen
        firsts = np.flatnonzero(env_of[1:] != env_of[:-1]) + 1
        envs, bounds = env_of[np.append(0, firsts)], np.concatenate(([0], firsts, [len(chosen)]))
        offsets = np.empty(len(chosen))  # env e's draws of rng.random((k, 1)) for its k rows, in one call
        handles = self._handles(filters)[envs]
        resample_kernels.fill_uniform_blocks(handles, bounds, offsets)
        indexes = np.empty((len(chosen), n_particles), dtype=np.int64)
        resample_kernels.systematic_resample_rows(weights[chosen], offsets, indexes)  # the update's weights
        # The resampled rows' particles and speed scales gathered, their weights and ESS afresh: 1/M as the
        # elementwise np.exp gives it and the ESS of equal weights, so estimate's numbers do not change.
        scaled = self._scaled(filters)
        log_uniform, uniform, factor, min_var = filters[0].roughening(roughening_scale, min_std)
        resample_kernels.finish_resampling(self.particles, self.log_weights, weights, ess,
                                           self.speed_scale if scaled else _NO_ROWS, chosen, indexes, log_uniform,
                                           uniform)  # fmt: skip
        followed = [None] * len(filters)
        for i, e in enumerate(envs.tolist()):
            part = slice(bounds[i], bounds[i + 1])
            own_rows, own_indexes = chosen[part] - e * self.n_filters, indexes[part]
            followed[e] = (own_rows, own_indexes)
            if not scaled:
                filters[e].gather_particle_constants(own_rows, own_indexes)
            else:
                filters[e].gather_steering_offset(own_rows, own_indexes)
        if roughening_scale <= 0:
            return followed
        if keep_roughened:
            self.roughened = (chosen, self.particles[chosen])  # an index array: a copy
        # After its offsets, env e draws its roughening noise, then its speed scales' (its own calls' order);
        # the rest is row by row, so one call for all rows.
        draws = np.empty((len(chosen), n_particles, 3))
        scale_draws = np.empty((len(chosen), n_particles if scaled else 0))
        if scaled or all(pf.speed_scale is None for pf in filters):  # one call: no filter draws in between
            resample_kernels.fill_normal_blocks(handles, bounds, draws.reshape(len(chosen), -1), scale_draws)
        else:
            for i, e in enumerate(envs.tolist()):
                part = slice(bounds[i], bounds[i + 1])
                resample_kernels.standard_normal(filters[e].rng, draws[part])
                filters[e].roughen_speed_scale(chosen[part] - e * self.n_filters, roughening_scale)
        shrink = _shared([pf.roughening_shrink(roughening_scale) for pf in filters], "shrink their roughening", 1.0)
        resample_kernels.roughen_rows(self.particles, chosen, draws.reshape(len(chosen), -1), factor, min_var, uniform, shrink)
        if scaled:
            prior_std = np.array([filters[e].speed_scale_std for e in env_of.tolist()])
            jitter_particle_constants(self.speed_scale, chosen, roughening_scale, prior_std, scale_draws, shrink)
        for i, e in enumerate(envs.tolist()):  # each env's steering offsets last, as the filter's own roughen draws them
            if filters[e].steering_offset is not None:
                filters[e].roughen_steering_offset(chosen[bounds[i] : bounds[i + 1]] - e * self.n_filters, roughening_scale)
        return followed


_NO_ROWS = np.zeros((0, 0))  # finish_resampling's speed scales where the filters have none


def _shared(values: Sequence[float], what: str, default: float) -> float:
    """The filters' one value of a setting (``default`` for no filter), refused when they differ (one config per bank)."""
    distinct = set(values)
    if len(distinct) > 1:
        raise ValueError(f"the bank's filters {what} differently: {sorted(distinct)}")
    return distinct.pop() if distinct else default
