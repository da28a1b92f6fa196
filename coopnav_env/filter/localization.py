"""Cooperative localization: the paper's fusion rules over one particle filter per robot.

Fusion rules: :mod:`coopnav_env.filter.terms` (which terms reweight whom).

Teammate terms never use the teammate's true pose. ``teammate_fusion="point"``
(the paper, eq. 22-23) uses its *communicated estimate* (its last estimate
advanced by its own odometry): as if it were exact, or, with
``teammate_uncertainty``, as a Gaussian of the communicated covariance, linearized
into the measurement noise (both directions of one observation share the
teammate's error, so each carries it times the number of the pair's terms).

How a teammate term meets the prior, ``teammate_combination``:

- ``"product"``: multiplied in (eq. 13), exact only if the two beliefs are independent.
- ``"intersection"``: split covariance intersection (:mod:`~coopnav_env.filter.intersection`):
  the prior and the teammate's covariance discounted as possibly correlated, the
  measurement noise not; consistent for any correlation, at the price of gaining
  little from two independent estimates of equal spread.
- ``"adaptive"``: the product while the two beliefs
  share no information, intersection once they do
  (:class:`~coopnav_env.filter.provenance.SharedInformation`). Intersection makes
  re-fusing at every step safe, so the preset needs no re-use guard.
- ``"session"`` (the ``consistent`` preset): as ``"adaptive"``, except for terms against
  a teammate standing still whose belief has not changed since the last step: they form an
  anchor session (:mod:`~coopnav_env.filter.anchor_session`) that counts the teammate's
  error once however long it lasts, while the measurement noise averages out, combined with
  the robot's prior by covariance intersection. What a leapfrogging team needs: intersection
  alone cannot average a stationary teammate's measurements, the product counts its error
  at every step.

``teammate_fusion="belief"`` (Fox, Burgard, Kruppa and Thrun, 2000) and the re-use guard
of the product: :mod:`coopnav_env.filter.belief_fusion`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.config import FUSION_RULES, FilterConfig
from coopnav_env.filter.anchor_session import StationaryAnchors
from coopnav_env.filter.belief_fusion import belief_log_likelihood
from coopnav_env.filter.intersection import widen_for_round
from coopnav_env.filter.kinematics import FloatArray, MotionModel
from coopnav_env.filter.likelihood import (
    MeasurementModel,
    accumulate_term_log_likelihood,
)
from coopnav_env.filter.measurements import BEACON, Detections
from coopnav_env.filter.particle_filter import ParticleFilter
from coopnav_env.filter.provenance import SharedInformation, position_spread
from coopnav_env.filter.recovery import InnovationMonitor, LikelihoodMonitor, beacon_innovations, beacon_poses
from coopnav_env.filter.terms import (
    NO_TERMS,
    Term,
    TermBatch,
    TermLayout,
    TermSelection,
    select_team_terms,
    select_terms,
    subset_terms,
)

__all__ = ["CooperativeLocalizer", "PendingUpdate", "Term", "TermBatch", "select_terms"]


@dataclass
class PendingUpdate:
    """A step's multiplied terms, selected but not yet evaluated (see :meth:`CooperativeLocalizer.prepare_update`).

    ``robots``, ``anchors``: every term fused this step (intersected ones too); ``mask (N,)``: the
    robots they update. ``groups``: the multiplied terms in summation order (teammate, then
    beacon), with their anchor ``poses (K, 3)`` and ``covariances (K, 3, 3)``. ``belief``: the
    teammate terms' ``(N, M)`` log likelihood when ``teammate_fusion="belief"`` (already drawn);
    ``sessions``: the anchor sessions' ``(N, M)`` log-likelihood increments (evaluated here, or by
    the caller with ``defer_intersection``, which leaves it the ``intersected`` and ``in_session`` terms).
    """

    robots: NDArray[np.int64]
    anchors: NDArray[np.int64]
    mask: NDArray[np.bool_]
    groups: list[TermBatch]
    poses: list[FloatArray]
    covariances: list[FloatArray]
    belief: FloatArray | None
    sessions: FloatArray | None = None
    intersected: TermBatch | None = None  # with ``defer_intersection``: the terms left to the caller
    in_session: TermBatch | None = None
    # (K,) terms whose likelihood is tempered (filter.tempering): the multiplied ones; None: every term
    tempered: NDArray[np.bool_] | None = None
    any_teammate: bool = True  # False: beacon terms only (no teammate bookkeeping to do)


class CooperativeLocalizer:
    """One particle filter per robot, reweighted by the paper's fusion rules.

    Args:
        config: filter settings.
        beacon_xy: fixed beacon position [m].
        n_robots: team size N.
        motion_model: model for particles (odometry inputs).
        rng: the env's generator.
        outlier_range_max_m: support of the uniform outlier density [m].
        backend: ``"auto"``, ``"numba"`` or ``"numpy"`` (see :class:`ParticleFilter`).
    """

    def __init__(
        self,
        config: FilterConfig,
        beacon_xy: FloatArray,
        n_robots: int,
        motion_model: MotionModel,
        rng: np.random.Generator,
        outlier_range_max_m: float,
        backend: str = "auto",
    ) -> None:
        self.config = config
        self.beacon_pose = np.array([beacon_xy[0], beacon_xy[1], 0.0])
        self.motion_model = motion_model
        self.measurement_model = MeasurementModel.from_filter_config(config, outlier_range_max_m)
        self.filter = ParticleFilter(n_robots, config.n_particles, rng, config.resampler, backend)
        self.filter.tempering_min_ess = config.tempering_min_ess
        self.filter.roughening_shrinkage = config.roughening_shrinkage
        self.fusion_rules: list[str] = [config.fusion] * n_robots
        self.propagators: list[int | None] = [None] * n_robots
        self.estimates: FloatArray = np.zeros((n_robots, 3))
        self.covariances: FloatArray = np.zeros((n_robots, 3, 3))
        self.terms_used: NDArray[np.int64] = np.zeros((n_robots, 2), dtype=np.int64)
        self.monitor = LikelihoodMonitor(n_robots, config.injection_alpha_slow, config.injection_alpha_fast)
        self.innovations = InnovationMonitor(n_robots, config.injection_innovation_alpha, config.injection_innovation_steps)
        self.injected: NDArray[np.int64] = np.zeros(n_robots, dtype=np.int64)
        # Robots whose weights the last step's terms actually changed (after ``update_only_when_moving``).
        self.updated: NDArray[np.bool_] = np.zeros(n_robots, dtype=bool)
        self.odometer: FloatArray = np.zeros(n_robots)  # distance travelled by odometry [m]
        # odometer[j] + odometer[n] when j last fused n (-inf: never), for the re-use guard.
        self.fused_at: FloatArray = np.full((n_robots, n_robots), -np.inf)
        # echoes[j, n]: how often n absorbed j's belief, see the module docstring (tempering exponent).
        self.echoes: NDArray[np.int64] = np.zeros((n_robots, n_robots), dtype=np.int64)
        self.shared_information = SharedInformation(n_robots, config.links_fade_with_updates)
        self.stationary = StationaryAnchors(n_robots, config.session_follows_moves, config.teammate_second_order,
                                            config.unlinked_sessions_multiply)
        # links_fade_with_updates: the robots whose last update was beacon-only, and their predicted position spreads.
        self._independent_updates: tuple[NDArray[np.int64], FloatArray] = (np.zeros(0, dtype=np.int64), np.zeros(0))
        self._beacon_anchor_cache: dict[int, tuple[FloatArray, FloatArray]] = {}
        self._everyone = np.ones(n_robots, dtype=bool)
        self._everyone.setflags(write=False)

    @property
    def n_robots(self) -> int:
        return self.filter.n_filters

    def reset(self, start_poses: FloatArray) -> None:
        """Initial belief: Gaussian around the known start poses ``(N, 3)``."""
        std = np.array([self.config.init_position_std_m, self.config.init_position_std_m, self.config.init_heading_std_rad])
        self.filter.initialize(start_poses, std)
        self.filter.draw_speed_scale(self.config.speed_scale_std_frac)
        self.filter.draw_steering_offset(self.config.steering_offset_std_rad)
        self.estimates, self.covariances = self.filter.estimate(self.config.estimate_min_weight)
        self.terms_used[:] = 0
        self.monitor = LikelihoodMonitor(self.n_robots, self.config.injection_alpha_slow, self.config.injection_alpha_fast)
        self.innovations.failures[:] = 0
        self.injected[:] = 0
        self.odometer[:] = 0.0
        self.fused_at[:] = -np.inf
        self.echoes[:] = 0
        self.shared_information.reset()
        self.stationary.reset()
        self._independent_updates = (np.zeros(0, dtype=np.int64), np.zeros(0))

    def set_fusion_rule(self, robot: int, rule: str, propagator: int | None = None) -> None:
        """Set robot ``robot``'s fusion rule (``propagator`` is needed for ``"scout"``)."""
        if rule not in FUSION_RULES:
            raise ValueError(f"unknown fusion rule {rule!r}; valid: {FUSION_RULES}")
        if rule == "scout" and (propagator is None or not 0 <= propagator < self.n_robots or propagator == robot):
            raise ValueError(f"fusion rule 'scout' for robot {robot} needs another robot as propagator, got {propagator!r}")
        self.fusion_rules[robot] = rule
        self.propagators[robot] = propagator

    def control_std(self, controls: FloatArray) -> FloatArray:
        """Odometry noise std ``(N, 2)`` of eq. 7-8 for ``controls (N, 2)``."""
        std = np.empty_like(controls)
        std[:, 0] = self.config.speed_noise_frac * np.abs(controls[:, 0])
        std[:, 1] = self.config.steering_noise_std_rad
        return std

    @property
    def steering_limit(self) -> float | None:
        """The predict step's clip of each particle's noisy steering [rad] (None: no clip)."""
        return self.config.steering_limit_rad if self.config.steering_limit_rad > 0 else None

    def step(
        self, controls: FloatArray, dt: float, detections: Detections, predicted: bool = False, estimate: bool = True
    ) -> None:
        """Predict with odometry ``controls (N, 2)`` over ``dt`` [s], then fuse ``detections``.

        ``terms_used`` counts the beacon and teammate terms actually fused this step.
        ``predicted``: the caller already ran this predict (a batched engine, one kernel call for
        many envs); ``estimate=False``: the caller sets ``estimates`` and ``covariances`` afterwards.
        The phases (:meth:`prepare_update`, :meth:`product_log_likelihood`, :meth:`record_update`,
        the filter's update, :meth:`record_links`, resample (:meth:`follow_resampling`) and roughen, :meth:`inject`,
        :meth:`finish_step`) are public so that a batched
        engine can run the middle ones for many envs in one kernel call each.
        """
        config = self.config
        pending = self.prepare_update(controls, dt, detections, predicted)
        if pending is not None:
            total = self.product_log_likelihood(pending)
            self.record_update(pending, total)
            self.filter.update(total, pending.mask, untempered=pending.sessions)
            self.record_links(pending, self.filter.last_exponents)
            resampled = self.filter.resample(config.resample_threshold)
            if self.filter.last_resample is not None:
                self.follow_resampling(*self.filter.last_resample)
            rows = np.flatnonzero(resampled)
            before = self.filter.particles[rows] if self.has_sessions(rows) else None  # an index array: a copy
            self.filter.roughen(resampled, config.roughening_scale, self.roughening_min_std)
            if before is not None:
                self.follow_moves(rows, before)
            self.inject(detections, pending.mask)
        self.finish_step(controls)
        if estimate:
            self.estimates, self.covariances = self.filter.estimate(config.estimate_min_weight)

    @property
    def roughening_min_std(self) -> FloatArray:
        """Floor of the roughening kernel's std per axis ([m], [m], [rad])."""
        config = self.config
        return np.array([config.roughening_min_std_m, config.roughening_min_std_m, config.roughening_min_std_rad])

    def prepare_update(
        self, controls: FloatArray, dt: float, detections: Detections, predicted: bool = False, defer_intersection: bool = False
    ) -> PendingUpdate | None:
        """Predict (unless ``predicted``), select this step's terms and intersect; None when no term applies.

        The multiplied terms come back unevaluated (:class:`PendingUpdate`): their log
        likelihood is :meth:`product_log_likelihood`, or a batched engine's one kernel call.
        ``defer_intersection``: leave the intersection (:meth:`intersection_rounds`), then
        :meth:`session_log_likelihood`, to a batched engine (belief fusion, a product only, has neither).
        """
        config = self.config
        controls = np.asarray(controls, dtype=np.float64)
        if not predicted:
            self.filter.predict(self.motion_model, controls, self.control_std(controls), dt, self.steering_limit)
        speeds = np.abs(controls[:, 0])
        self.odometer += speeds * dt
        if config.links_fade_with_updates:
            self._credit_independent_updates()
        updating = speeds > 1e-9 if config.update_only_when_moving else self._everyone
        selection, layout = self._select(detections.visible, updating)
        robot_idx, anchor_idx, robot_observes, teammate, terms_used = selection
        self.terms_used[:] = terms_used
        if config.links_fade_with_updates and len(robot_idx) and np.count_nonzero(self.shared_information.links):
            self._note_independent_updates(robot_idx, robot_idx[teammate])
        if not len(robot_idx):
            self.updated = np.zeros(self.n_robots, dtype=bool)
            return None
        batch = TermBatch(robot_idx, anchor_idx, robot_observes, detections.ranges.ravel()[layout.measured],
                          detections.bearings.ravel()[layout.measured])  # fmt: skip
        if not layout.any_teammate:  # beacon terms only (the common step): one multiplied group, the beacon's anchors
            self._forget_links()
            beacon_poses, beacon_covariances = self._beacon_anchors(len(robot_idx))
            self.updated = mask = layout.mask.copy()
            empty = NO_TERMS if defer_intersection else None
            return PendingUpdate(robot_idx, anchor_idx, mask, [batch], [beacon_poses], [beacon_covariances], None, None,
                                 intersected=empty, in_session=empty, any_teammate=False)  # fmt: skip
        # Intersected terms update the weights themselves, a teammate at a time, and session terms are
        # evaluated here (or by a batched caller, ``defer_intersection``); the rest multiply.
        fusing, mates = robot_idx[teammate], anchor_idx[teammate] - 1
        self.fused_at[fusing, mates] = self.odometer[fusing] + self.odometer[mates]
        session = np.zeros(len(robot_idx), dtype=bool)
        session[teammate] = self._in_session(anchor_idx[teammate] - 1, controls)
        shared = np.zeros(len(robot_idx), dtype=bool)
        rest = teammate & ~session
        shared[rest] = self._intersected(robot_idx[rest], anchor_idx[rest] - 1)
        multiplied = rest & ~shared
        intersected, in_session, sessions = subset_terms(batch, shared), subset_terms(batch, session), None
        if not defer_intersection:
            if np.count_nonzero(shared):
                self._intersect(intersected, controls, dt)
            sessions = self.session_log_likelihood(in_session, controls, dt) if np.count_nonzero(session) else None
        groups: list[TermBatch] = []
        poses: list[FloatArray] = []
        covariances: list[FloatArray] = []
        belief = None
        if np.count_nonzero(multiplied) and config.teammate_fusion == "belief":
            belief_terms = batch.select(multiplied)
            belief = self._belief_log_likelihood(belief_terms.robots, belief_terms.anchors - 1, belief_terms.robot_observes,
                                                 belief_terms.ranges, belief_terms.bearings)  # fmt: skip
        for chosen in ((multiplied if belief is None else None), layout.beacon):  # teammate products first, as summed
            if chosen is not None and np.count_nonzero(chosen):
                group = subset_terms(batch, chosen)
                pose, covariance = self._anchor_poses(group.robots, group.anchors, controls, dt)
                groups.append(group)
                poses.append(pose)
                covariances.append(covariance)
        mask = layout.mask.copy()
        self.updated = mask
        return PendingUpdate(robot_idx, anchor_idx, mask, groups, poses, covariances, belief, sessions,
                             intersected=intersected if defer_intersection else None,
                             in_session=in_session if defer_intersection else None,
                             tempered=~(shared | session))  # fmt: skip

    def _select(self, visible: NDArray[np.bool_], updating: NDArray[np.bool_]) -> tuple[TermSelection, TermLayout]:
        """This step's terms by the fusion rules and, if set, the re-use guard (:func:`.terms.select_team_terms`)."""
        may_fuse = self._may_fuse if self.config.teammate_reuse_distance_m > 0 else None
        return select_team_terms(visible, updating, self.fusion_rules, self.propagators, may_fuse)

    def product_log_likelihood(self, pending: PendingUpdate) -> FloatArray:
        """The terms' log likelihood ``(N, M)``: teammate products, then beacon terms, then the sessions' increments."""
        total = np.zeros(self.filter.log_weights.shape)
        if pending.belief is not None:
            total = total + pending.belief
        for group, poses, covariances in zip(pending.groups, pending.poses, pending.covariances, strict=True):
            total = total + accumulate_term_log_likelihood(
                self.measurement_model, self.filter.particles, group.robots, poses, group.robot_observes,
                group.ranges, group.bearings, covariances if self.config.teammate_uncertainty else None,
                backend=self.filter.backend,
            )  # fmt: skip
        if pending.sessions is not None:
            total = total + pending.sessions
        return total

    def record_update(self, pending: PendingUpdate, total: FloatArray, test_innovations: bool = True) -> None:
        """Book-keeping of a step's fusions before its ``total (N, M)`` reweights the particles.

        ``test_innovations=False``: the caller runs the recovery's innovation test of :meth:`innovation_terms`
        (a batched engine, one call for many envs, into counts this localizer's monitor :meth:`~.InnovationMonitor.adopt`-ed).
        """
        self._count_fusions(pending.robots, pending.anchors, pending.any_teammate)
        if self.tests_innovations:
            if test_innovations:
                self._test_beacon_innovations(pending)
        elif self.config.injection:
            # The recovery monitor watches the multiplied terms (beacon ones above all): an intersected
            # term is a discounted mix of prior and teammate, no evidence of being lost.
            self._observe_likelihood(total, pending.mask)

    def record_links(self, pending: PendingUpdate, exponents: FloatArray) -> None:
        """After the update: the step's teammate fusions link the beliefs (:class:`.SharedInformation`).

        ``exponents (N,)``: each robot's tempering exponent in the update (1: the whole likelihood). A term
        fused at exponent ``lambda`` adds ``lambda`` of the teammate's belief; the link (and with it the switch
        to intersection) comes once the pair's sum reaches 1, so a tempered first meeting multiplies the
        teammate's belief in, over several steps, once in all. Intersected and session terms (never tempered)
        link at once.
        """
        if not pending.any_teammate:
            return
        robot_idx, anchor_idx = pending.robots, pending.anchors
        teammate = anchor_idx != BEACON
        if not np.count_nonzero(teammate):
            return
        exposures = np.ones(len(robot_idx))
        if pending.tempered is not None:
            exposures[pending.tempered] = exponents[robot_idx[pending.tempered]]
        self.shared_information.record(robot_idx[teammate], anchor_idx[teammate] - 1, self.covariances, exposures[teammate])

    def follow_resampling(self, rows: NDArray[np.int64], indexes: NDArray[np.int64]) -> None:
        """After resampling robots ``rows (R,)`` by ``indexes (R, M)``: the anchor sessions' sums follow the particles."""
        self.stationary.sessions.permute(rows, indexes)

    def has_sessions(self, rows: NDArray[np.int64]) -> bool:
        """Whether any of robots ``rows`` has an open anchor session whose sums follow its particles' moves."""
        if not self.config.session_follows_moves:
            return False
        owners = self.stationary.sessions.owners()
        return bool(owners) and any(row in owners for row in rows.tolist())

    def follow_moves(self, rows: NDArray[np.int64], before: FloatArray) -> None:
        """Robots ``rows (R,)`` moved outside the motion model from ``before (R, M, 3)`` (roughening, widening).

        Their open anchor sessions follow each particle's move (:meth:`.AnchorSessions.move`).
        """
        sessions = self.stationary.sessions
        owners = sessions.owners()
        for row, start in zip(rows.tolist(), before, strict=True):
            if row in owners:
                sessions.move(row, start, self.filter.particles[row])

    def inject(self, detections: Detections, mask: NDArray[np.bool_]) -> int:
        """After resampling: the recovery's injection of beacon poses into the lost robots in ``mask`` (if enabled).

        Returns the particles replaced in this call (0: the weights are the update's).
        """
        return self._inject(detections, mask) if self.config.injection else 0

    def finish_step(self, controls: FloatArray, versioned: bool = False) -> None:
        """Last phase of every step, with or without terms: version the beliefs (ends sessions on changed ones).

        ``versioned``: the caller has versioned them (:func:`.anchor_session.version_beliefs` on a batch's arrays,
        which this localizer's sessions :meth:`~.StationaryAnchors.adopt`-ed); only the sessions on changed ones end.
        """
        if versioned:
            self.stationary.close_changed()
        else:
            self.stationary.track(np.asarray(controls, dtype=np.float64), self.updated, self.injected)

    def intersection_rounds(
        self, terms: TermBatch, controls: FloatArray, dt: float
    ) -> list[tuple[TermBatch, FloatArray, FloatArray]]:
        """Intersected ``terms`` by round (one teammate per robot a round), each with its anchor poses and covariances."""
        pair = terms.robots * (self.n_robots + 1) + terms.anchors
        unique_pairs, pair_of_term = np.unique(pair, return_inverse=True)
        pair_robot = unique_pairs // (self.n_robots + 1)
        first_of_robot = np.searchsorted(pair_robot, pair_robot)  # pairs are sorted by robot
        round_of_term = (np.arange(len(unique_pairs)) - first_of_robot)[pair_of_term.ravel()]
        # A pair's terms share a round, so anchor covariances counted over all terms are those of each round.
        anchors, covariances = self._anchor_poses(terms.robots, terms.anchors, controls, dt)
        rounds = [round_of_term == r for r in range(int(round_of_term.max(initial=-1)) + 1)]
        return [(terms.select(chosen), anchors[chosen], covariances[chosen]) for chosen in rounds]

    def _intersect(self, terms: TermBatch, controls: FloatArray, dt: float) -> None:
        """Split-covariance-intersect each robot's belief with its teammate terms, one teammate a round.

        See :mod:`.intersection`. One teammate per round: two teammates' terms multiplied into one
        would be overconfident whenever their beliefs share information (one fused the other), and
        a consistent belief intersected with a consistent term stays consistent, round after round.
        Each round widens the particles of robots with omega < 1 by ``1 / sqrt(omega)`` and weights
        them by the terms with the teammate's covariance inflated by ``1 / (1 - omega)``.
        """
        model = self.measurement_model
        noise = np.array([model.range_sigma_m**2, model.bearing_sigma_rad**2])
        for this_round, anchors, covariances in self.intersection_rounds(terms, controls, dt):
            rows, term_rows = np.unique(this_round.robots, return_inverse=True)
            before = self.filter.particles[rows] if self.has_sessions(rows) else None  # an index array: a copy
            used, inflated = widen_for_round(
                self.filter.particles, self.filter.weights[rows], rows, term_rows.ravel(), anchors,
                this_round.robot_observes, this_round.ranges, covariances, noise, model.teammate_second_order,
            )  # fmt: skip
            if before is not None:
                self.follow_moves(rows, before)
            if not used.any():
                continue
            log_likelihood = accumulate_term_log_likelihood(
                model, self.filter.particles, this_round.robots[used], anchors[used], this_round.robot_observes[used],
                this_round.ranges[used], this_round.bearings[used], inflated, backend=self.filter.backend,
            )  # fmt: skip
            # Not tempered: the widening made room for the whole likelihood; a tempered one would leave it widened.
            self.filter.update(log_likelihood, np.isin(np.arange(self.n_robots), this_round.robots[used]), temper=False)

    def _in_session(self, mates: NDArray[np.int64], controls: FloatArray) -> NDArray[np.bool_]:
        """Teammate terms ``(K,)`` fused by an anchor session (``teammate_combination="session"``)."""
        if self.config.teammate_combination != "session":
            return np.zeros(len(mates), dtype=bool)
        return self.stationary.in_session(mates, controls)

    def session_log_likelihood(self, terms: TermBatch, controls: FloatArray, dt: float) -> FloatArray:
        """Terms ``(N, M)`` against stationary teammates, each one's error marginalized once (:mod:`.anchor_session`)."""
        anchors, _ = self._anchor_poses(terms.robots, terms.anchors, controls, dt)
        model = self.measurement_model
        return self.stationary.log_likelihood(
            self.filter.particles, self.filter.weights,
            (terms.robots, terms.anchors - 1, terms.robot_observes, terms.ranges, terms.bearings), anchors,
            self.covariances, np.array([model.range_sigma_m**2, model.bearing_sigma_rad**2]),
            lambda a, b: self.shared_information.shared(a, b, self.covariances),
        )  # fmt: skip

    def _intersected(self, robot_idx: NDArray[np.int64], mates: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Which teammate terms ``(K,)`` are covariance-intersected rather than multiplied, by ``teammate_combination``."""
        combination = self.config.teammate_combination
        if combination not in ("adaptive", "session"):
            return np.full(len(robot_idx), combination == "intersection")
        return self.shared_information.shared(robot_idx, mates, self.covariances)

    def _note_independent_updates(self, robots: NDArray[np.int64], fusing: NDArray[np.int64]) -> None:
        """Before this step's update: the robots updated by beacon terms alone, and their predicted position spreads."""
        beacon_only = np.setdiff1d(robots, fusing)
        if len(beacon_only):
            _, predicted = self.filter.estimate(self.config.estimate_min_weight, rows=beacon_only)
            self._independent_updates = (beacon_only, position_spread(predicted))

    def _credit_independent_updates(self) -> None:
        """After the last step's estimate: its beacon-only updates fade the links of their robots (:mod:`.provenance`)."""
        robots, predicted = self._independent_updates
        if len(robots):
            self.shared_information.add_independent_update(robots, predicted, position_spread(self.covariances[robots]))
            self._independent_updates = (np.zeros(0, dtype=np.int64), np.zeros(0))

    def _forget_links(self) -> None:
        """The forgetting of expired links that :meth:`_intersected` does on every step, without terms to ask about."""
        # count_nonzero: a fraction of ndarray.any()'s cost on a handful of entries (every step of every env).
        if self.config.teammate_combination in ("adaptive", "session") and np.count_nonzero(self.shared_information.links):
            empty = np.zeros(0, dtype=np.int64)
            self.shared_information.shared(empty, empty, self.covariances)

    def _count_fusions(self, robot_idx: NDArray[np.int64], anchor_idx: NDArray[np.int64], any_teammate: bool = True) -> None:
        teammate = anchor_idx != BEACON if any_teammate else None
        if teammate is None or not np.count_nonzero(teammate):  # beacon terms only: their robots start afresh
            if not np.count_nonzero(self.echoes):  # already afresh (no teammate fused yet)
                return
            independent = robot_idx
            self.echoes[independent, :] = 0
            self.echoes[:, independent] = 0
            return
        fused = np.zeros((self.n_robots, self.n_robots), dtype=bool)
        fused[robot_idx[teammate], anchor_idx[teammate] - 1] = True
        mutual = fused & fused.T
        # One-way (j fused n, n did not fuse j): what n held of j is now counted, the chain starts afresh.
        # Mutual: each fusion feeds straight back, so the count keeps growing and the weights decay geometrically.
        self.echoes[fused & ~mutual] = 0
        self.echoes += fused.T.astype(np.int64)  # j fused n: j's belief now echoes n's
        independent = robot_idx[~teammate]  # repeated rows are set twice: the same
        self.echoes[independent, :] = 0
        self.echoes[:, independent] = 0

    def _may_fuse(self, robot: int, mate: int) -> bool:
        """Re-use guard: robot and mate travelled ``teammate_reuse_distance_m`` since robot last fused mate."""
        travelled = self.odometer[robot] + self.odometer[mate] - self.fused_at[robot, mate]
        return bool(travelled >= self.config.teammate_reuse_distance_m)

    def _anchor_poses(
        self, robot_idx: NDArray[np.int64], anchor_idx: NDArray[np.int64], controls: FloatArray, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """Anchor poses ``(K, 3)`` (beacon, or a teammate's communicated estimate) and covariances ``(K, 3, 3)``.

        Both directions of one observation (robot sees mate, mate sees robot) share the
        mate's error: each term gets the mate's covariance times the number of the pair's
        terms, so the two together carry its uncertainty once rather than halve it.
        """
        teammate = anchor_idx != BEACON
        if not np.count_nonzero(teammate):
            return self._beacon_anchors(len(anchor_idx))
        mates = anchor_idx[teammate] - 1
        poses = np.repeat(self.beacon_pose[None, :], len(anchor_idx), axis=0)
        covariances = np.zeros((len(anchor_idx), 3, 3))
        if np.count_nonzero(teammate):
            # What a teammate broadcasts: its last estimate advanced by its own odometry.
            communicated = self.motion_model.step(self.estimates, controls[:, 0], controls[:, 1], dt)
            poses[teammate] = communicated[mates]
            pair = robot_idx[teammate] * self.n_robots + mates
            counts = np.bincount(pair, minlength=self.n_robots * self.n_robots)[pair]  # each term's pair's term count
            covariances[teammate] = self.covariances[mates] * counts[:, None, None]
        return poses, covariances

    def _beacon_anchors(self, count: int) -> tuple[FloatArray, FloatArray]:
        """:meth:`_anchor_poses` of ``count`` beacon terms (read-only, kept: the beacon does not move)."""
        known = self._beacon_anchor_cache.get(count)
        if known is None:
            known = (np.repeat(self.beacon_pose[None, :], count, axis=0), np.zeros((count, 3, 3)))
            for array in known:
                array.setflags(write=False)
            self._beacon_anchor_cache[count] = known
        return known

    def _belief_log_likelihood(
        self,
        robot_idx: NDArray[np.int64],
        mates: NDArray[np.int64],
        robot_observes: NDArray[np.bool_],
        ranges: FloatArray,
        bearings: FloatArray,
    ) -> FloatArray:
        """Teammate terms against the teammates' beliefs ``(N, M)`` (:func:`.belief_fusion.belief_log_likelihood`)."""
        config = self.config
        return belief_log_likelihood(
            self.measurement_model, self.filter, self.estimates, self.covariances, (robot_idx, mates, robot_observes, ranges,
            bearings), config.teammate_samples, np.asarray(config.teammate_reuse_decay**self.echoes, dtype=np.float64),
        )  # fmt: skip

    def _observe_likelihood(self, total: FloatArray, mask: NDArray[np.bool_]) -> None:
        # Per-term geometric mean, so one and two beacon terms give comparable averages.
        n_terms = np.maximum(self.terms_used.sum(axis=1), 1)
        peak = np.max(self.filter.log_weights + total, axis=1, keepdims=True)
        log_mean = (peak[:, 0] + np.log(np.sum(np.exp(self.filter.log_weights + total - peak), axis=1))) / n_terms
        self.monitor.observe(log_mean, mask & np.isfinite(log_mean))

    @property
    def tests_innovations(self) -> bool:
        """Whether the recovery tests each step's beacon sightings (:meth:`record_update`) for a lost belief."""
        return self.config.injection and self.config.injection_trigger == "innovation"

    def innovation_terms(self, pending: PendingUpdate) -> TermBatch | None:
        """This step's beacon terms that the recovery's innovation test takes (None: none, or no test)."""
        # Before the update: the predicted belief against this step's beacon terms (the last multiplied group).
        if not pending.groups or not self.tests_innovations:
            return None
        beacon = pending.groups[-1]
        return beacon if not pending.any_teammate or bool(np.all(beacon.anchors == BEACON)) else None

    def _test_beacon_innovations(self, pending: PendingUpdate) -> None:
        beacon = self.innovation_terms(pending)
        if beacon is None:
            return
        nis, dof = beacon_innovations(
            self.filter.particles, self.filter.log_weights, self.beacon_pose, beacon.robots, beacon.robot_observes,
            beacon.ranges, beacon.bearings, self.config.range_sigma_m, self.config.bearing_sigma_rad,
        )  # fmt: skip
        self.innovations.observe(nis, dof)

    def _inject(self, detections: Detections, mask: NDArray[np.bool_]) -> int:
        if self.config.injection_trigger == "innovation":
            lost = self.innovations.lost()
            if not lost.any():  # the common step: no array work
                return 0
            fractions = np.where(lost, self.config.injection_max_fraction, 0.0)
        else:
            fractions = self.monitor.injection_fraction()
            lost = fractions >= self.config.injection_min_fraction
            fractions = np.where(lost, np.minimum(fractions, self.config.injection_max_fraction), 0.0)
        rng = self.filter.rng
        replaced = 0
        for robot in np.flatnonzero(mask & (fractions > 0)):
            count = int(rng.binomial(self.filter.n_particles, fractions[robot]))
            if count == 0:
                continue
            indexes = rng.choice(self.filter.n_particles, size=count, replace=False)
            headings = self.filter.particles[robot, indexes, 2]
            poses = beacon_poses(
                int(robot), detections, self.beacon_pose, headings, self.config.range_sigma_m, self.config.bearing_sigma_rad, rng
            )
            if poses is not None:
                self.filter.replace(int(robot), indexes, poses)
                self.injected[robot] += count
                replaced += count
        return replaced
