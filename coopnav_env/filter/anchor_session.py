"""Measurements of a stationary teammate, marginalized over its error once (Rao-Blackwellized anchor).

While a teammate stands still and its belief does not change, its pose error
``e ~ N(0, S)`` is the same at every step: the measurements ``z_t = h(x_t, a + e) +
v_t`` of a session share one ``e`` and independent noise ``v_t ~ N(0, R)``.

Each particle linearizes ``h`` in ``e`` about its own point ``e0``: its offset from the
cloud's mean position when the session opened. Positions enter ``h`` only through
``a + e - x``, so a particle ``d`` away from the mean explains the measurements with an
anchor error ``d``, and about ``e0 = d`` every particle sees the mean's geometry, where the
linear model holds. With ``H_t`` the measurement differentiated by the anchor's pose at the
particle's pose and ``nu_t = z_t - h(x_t, a + e0)``, the innovations of one particle's
path are jointly Gaussian, ``N(-H e0, R (x) I + H S H^T)``, and by the Woodbury identity
and the determinant lemma their log likelihood is, up to one shared constant,

``-1/2 [ sum_t nu_t^T R^-1 nu_t + e0^T S^-1 e0 - c^T (S^-1 + G)^-1 c + log det(S^-1 + G) ]``,
``c = b - S^-1 e0``, ``b = sum_t H_t^T R^-1 nu_t``, ``G = sum_t H_t^T R^-1 H_t``.

So each particle carries running sums (a scalar, ``b``, ``G``) and its ``e0``; the weight
increment of a step is the change of that log likelihood, and the sums follow the
particles through resampling (:meth:`AnchorSessions.permute`). With
``FilterConfig.session_follows_moves`` (the `consistent` preset) they also follow moves outside the motion model
(roughening, a prior widened for an intersection: :meth:`AnchorSessions.move`). Without it
(the preset of rounds 8-15) a moved particle keeps sums accumulated along its parent's path, so every later
measurement charges the move again against the whole session's evidence (which the parent's
weight already holds): an attraction back to the parent that grows with the session
(docs/experiments.md, round 10). The measurements depend only on the robot's pose relative to
the anchor, so a followed particle's past path and anchor hypothesis move with it as one rigid
motion: the sums stay valid (the Jacobians rotate) and the move costs once, what the anchor
error it implies costs under ``S``. Injected particles keep the sums of the slot they replace.

The teammate's error is counted once however long the session lasts, while the
measurement noise averages out: what neither the point-estimate product (counts ``S``
every step) nor covariance intersection (discounts the averaging) achieves. One linearization about the anchor's
mean for every particle (the first version) mis-modelled a particle 0.6 m off the mean by
~15 % in ``H``, the same mismatch at every step, counted as independent noise every step:
a robot driving past a standing teammate, localized from it alone, shrank to 0.6-0.7 of
the teammate's variance, and long leapfrog chains grew overconfident hop after hop.

:class:`StationaryAnchors` decides which terms form sessions (the teammate stood still
and its belief did not change since the last step; any change ends its sessions) and
combines a session with the robot's prior by covariance intersection
(:data:`SESSION_PRIOR_WEIGHT`), two sessions on teammates that share information at 1/2
each.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter.intersection import spread_about_mean
from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.filter.likelihood import bearing_curvature_variance, range_bearing_jacobian, simulated_range_bearing
from coopnav_env.filter.particle_filter import weighted_pose_mean

_JITTER = np.diag([1e-8, 1e-8, 1e-10])  # keeps a collapsed teammate covariance invertible [m^2, m^2, rad^2]

SESSION_PRIOR_WEIGHT = 0.5
"""Covariance-intersection weight of a robot's prior against its session on a stationary teammate.

The session and the prior are two estimates of unknown correlation (the teammate's belief
may hold the robot's own); ``prior ** w * session ** (1 - w)`` is consistent for any
weight. The determinant criterion cannot choose it when the session opens (the session is
weak then and grows with every step); choosing it with the anchor's covariance as the
session's limit widened priors up to 3.2x and doubled the errors of long leapfrogs
(docs/experiments.md), so the symmetric weight is used.
"""


def anchor_jacobian(poses: FloatArray, anchors: FloatArray, robot_observes: NDArray[np.bool_]) -> FloatArray:
    """Range [m] and bearing [rad] of each term differentiated by the *anchor's* pose, ``(K, 2, 3)``.

    As :func:`~coopnav_env.filter.likelihood.range_bearing_jacobian` but by the anchor's x
    [m], y [m] and heading [rad]: the position columns change sign, and the anchor's heading
    enters only the bearings the anchor measures.
    """
    jacobian = -range_bearing_jacobian(poses, anchors, robot_observes)
    jacobian[:, 0, 2] = 0.0
    jacobian[:, 1, 2] = np.where(robot_observes, 0.0, -1.0)
    return jacobian


@dataclass
class _Session:
    anchor: FloatArray  # (3,) the teammate's estimate at the session's start
    anchor_information: FloatArray  # (3, 3) inverse of its covariance
    anchor_position_var: float  # mean of its covariance's position variances [m^2]
    version: int  # the teammate's belief version the session belongs to
    offsets: FloatArray  # (M, 3) each particle's linearization point of the anchor's error
    squares: FloatArray  # (M,) sum of nu^T R^-1 nu
    projections: FloatArray  # (M, 3) sum of H^T R^-1 nu
    gram: FloatArray  # (M, 3, 3) sum of H^T R^-1 H, H at each particle's pose
    last: FloatArray  # (M,) the session's log likelihood after the previous step


class AnchorSessions:
    """Open sessions ``(robot, teammate)``: a robot measuring a teammate whose belief has not changed."""

    def __init__(self, second_order: bool = False) -> None:
        self.sessions: dict[tuple[int, int], _Session] = {}
        self.second_order = second_order  # bearings widened by the anchor's curvature term (bearing_curvature_variance)

    def reset(self) -> None:
        self.sessions.clear()

    def is_open(self, robot: int, mate: int, version: int) -> bool:
        """Whether ``robot`` has a session with ``mate`` at the mate's belief ``version``."""
        session = self.sessions.get((robot, mate))
        return session is not None and session.version == version

    def increment(
        self,
        robot: int,
        mate: int,
        version: int,
        particles: FloatArray,
        anchor: FloatArray,
        anchor_covariance: FloatArray,
        robot_observes: NDArray[np.bool_],
        ranges: FloatArray,
        bearings: FloatArray,
        noise_variance: FloatArray,
    ) -> FloatArray:
        """Log weight increment ``(M,)`` of this step's terms of one pair, opening a session if needed.

        Args:
            particles: ``(M, 3)`` the robot's particles.
            anchor, anchor_covariance: the teammate's estimate ``(3,)`` and covariance ``(3, 3)``
                (used when the session opens; fixed for its duration).
            robot_observes, ranges, bearings: ``(k,)`` this step's terms of the pair.
            noise_variance: ``(2,)`` range [m^2] and bearing [rad^2] measurement noise.
        """
        session = self.sessions.get((robot, mate))
        n_particles = len(particles)
        if session is None or session.version != version:
            session = _Session(
                anchor=np.asarray(anchor, dtype=np.float64).copy(),
                anchor_information=np.linalg.inv(np.asarray(anchor_covariance, dtype=np.float64) + _JITTER).astype(np.float64),
                anchor_position_var=0.5 * float(anchor_covariance[0, 0] + anchor_covariance[1, 1]),
                version=version,
                offsets=_linearization_points(particles),
                squares=np.zeros(n_particles),
                projections=np.zeros((n_particles, 3)),
                gram=np.zeros((n_particles, 3, 3)),
                last=np.zeros(n_particles),
            )
            self.sessions[(robot, mate)] = session
        k = len(ranges)
        anchors = np.broadcast_to(session.anchor + session.offsets, (k, n_particles, 3))  # (k, M, 3)
        repeated = np.broadcast_to(particles, (k, n_particles, 3))
        simulated_range, simulated_bearing = simulated_range_bearing(repeated, anchors, robot_observes)
        innovation = np.stack([ranges[:, None] - simulated_range, wrap_angle(bearings[:, None] - simulated_bearing)], axis=-1)
        variance: FloatArray = np.broadcast_to(np.asarray(noise_variance, dtype=np.float64), (k, 2))
        if self.second_order:  # the session's linear model of h in e leaves out its curvature: per-step noise
            curvature = bearing_curvature_variance(np.full(k, session.anchor_position_var), ranges)
            variance = variance + np.stack([np.zeros(k), curvature], axis=1)
        precision = (1.0 / variance)[:, None, :]  # (k, 1, 2)
        jacobian = anchor_jacobian(
            repeated.reshape(-1, 3), anchors.reshape(-1, 3), np.repeat(robot_observes, n_particles)
        ).reshape(k, n_particles, 2, 3)
        weighted = jacobian * precision[..., None]  # R^-1 H
        squares, projections, gram = _step_sums(innovation, precision, weighted, jacobian)
        session.squares += squares
        session.projections += projections
        session.gram += gram
        log_likelihood = _marginal_log_likelihood(session)
        increment = log_likelihood - session.last
        session.last = log_likelihood
        return increment

    def permute(self, rows: NDArray[np.int64], indexes: NDArray[np.int64]) -> None:
        """Resampling of the robots ``rows (R,)`` by ``indexes (R, M)``: their sessions' running sums follow the particles."""
        if not self.sessions:  # the common step: nothing follows
            return
        for row, row_indexes in zip(rows.tolist(), indexes, strict=True):
            for (owner, _), session in self.sessions.items():
                if owner == row:
                    session.squares = session.squares[row_indexes]
                    session.projections = session.projections[row_indexes]
                    session.gram = session.gram[row_indexes]
                    session.offsets = session.offsets[row_indexes]
                    session.last = session.last[row_indexes]

    def move(self, row: int, before: FloatArray, after: FloatArray) -> None:
        """Robot ``row``'s particles moved outside the motion model, ``before`` -> ``after`` ``(M, 3)``: its sessions follow.

        See :func:`follow_rigid_motion`. The sessions' last log likelihood is kept, so the next
        increment charges each particle once for the anchor error its move implies.
        """
        for (owner, _), session in self.sessions.items():
            if owner == row:
                follow_rigid_motion(session, before, after)

    def owners(self) -> set[int]:
        """Robots with an open session."""
        return {owner for owner, _ in self.sessions}

    def close_changed(self, versions: NDArray[np.int64]) -> None:
        """Close the sessions whose teammate's belief changed (its version moved on)."""
        if self.sessions:  # most steps of most envs have none: no new dict
            self.sessions = {pair: s for pair, s in self.sessions.items() if s.version == versions[pair[1]]}


def _step_sums(
    innovation: FloatArray, precision: FloatArray, weighted: FloatArray, jacobian: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One step's ``nu^T R^-1 nu (M,)``, ``H^T R^-1 nu (M, 3)`` and ``H^T R^-1 H (M, 3, 3)``, summed over its terms.

    ``innovation (k, M, 2)``, ``precision`` ``R^-1`` ``(2,)`` or per term ``(k, 1, 2)``, ``weighted = R^-1 H``
    and ``jacobian = H`` ``(k, M, 2, 3)``. The
    additions run in the order ``np.einsum`` makes them (the same bits, tested), at a fraction
    of its cost on these shapes.
    """
    squared = innovation * innovation * precision  # (k, M, 2)
    squares = projections = gram = None
    for term in range(innovation.shape[0]):
        square = squared[term, :, 0] + squared[term, :, 1]
        squares = square if squares is None else squares + square
        for axis in range(2):
            row = weighted[term, :, axis]
            projection = row * innovation[term, :, axis, None]
            outer = row[:, :, None] * jacobian[term, :, axis, None, :]
            projections = projection if projections is None else projections + projection
            gram = outer if gram is None else gram + outer
    assert squares is not None and projections is not None and gram is not None
    return squares, projections, gram


def _linearization_points(particles: FloatArray) -> FloatArray:
    """Each particle's anchor error ``e0 (M, 3)`` to linearize about: its own offset from the cloud's mean position.

    The measurements depend on positions only through ``anchor + e - x``: a particle off the
    mean by ``d`` explains them with an anchor error ``d``, so linearizing there keeps every
    particle's geometry that of the mean, where the linear model is accurate.
    """
    offsets = np.zeros_like(particles)
    offsets[:, :2] = particles[:, :2] - particles[:, :2].mean(axis=0)
    return offsets


def follow_rigid_motion(session: _Session, before: FloatArray, after: FloatArray) -> None:
    """Re-express a session's sums for particles moved ``before`` -> ``after`` ``(M, 3)`` by one rigid motion each.

    The motion turns the particle's past path and its anchor hypothesis ``anchor + e0`` about
    that hypothesis by the heading change, then translates both onto ``after``. Ranges and
    bearings depend only on relative poses, so every past innovation is unchanged and each
    past Jacobian by the anchor's pose turns with the frame: ``b -> T b``, ``G -> T G T^T``,
    ``T = diag(R(turn), 1)``; the linearization point moves with the anchor hypothesis (its
    heading by the turn). The session's last log likelihood is left as it was (the caller's
    next increment charges the move).
    """
    turn = wrap_angle(after[:, 2] - before[:, 2])
    cos, sin = np.cos(turn), np.sin(turn)
    centre = session.anchor[:2] + session.offsets[:, :2]
    relative = before[:, :2] - centre
    turned = centre + np.stack([cos * relative[:, 0] - sin * relative[:, 1], sin * relative[:, 0] + cos * relative[:, 1]], axis=1)
    session.offsets[:, :2] += after[:, :2] - turned
    session.offsets[:, 2] += turn
    frame = np.zeros((len(turn), 3, 3))
    frame[:, 0, 0] = frame[:, 1, 1] = cos
    frame[:, 0, 1] = -sin
    frame[:, 1, 0] = sin
    frame[:, 2, 2] = 1.0
    session.projections = np.einsum("mij,mj->mi", frame, session.projections)
    session.gram = frame @ session.gram @ np.transpose(frame, (0, 2, 1))


def _marginal_log_likelihood(session: _Session) -> FloatArray:
    """The session's log likelihood ``(M,)`` with the anchor's error ``e = e0 + eps`` integrated out.

    ``-1/2 [a + e0^T S^-1 e0 - c^T (S^-1 + G)^-1 c + log det(S^-1 + G)]``, ``c = b - S^-1 e0``.
    """
    information = session.anchor_information[None] + session.gram  # (M, 3, 3)
    pulled = session.offsets @ session.anchor_information  # (M, 3): S^-1 e0 (S symmetric)
    centred = session.projections - pulled
    solved = np.linalg.solve(information, centred[..., None])[..., 0]
    _, log_det = np.linalg.slogdet(information)
    prior = np.einsum("mi,mi->m", session.offsets, pulled)
    return -0.5 * (session.squares + prior - np.einsum("mi,mi->m", centred, solved) + log_det)


class StationaryAnchors:
    """The team's anchor sessions: which teammates stand still with an unchanged belief, and the robots' sessions on them.

    A belief *changes* in a step when its robot moved, was reweighted or got injected
    particles; each change bumps the robot's belief version, which ends every session on it.
    """

    def __init__(self, n_robots: int, follow_moves: bool = False, second_order: bool = False,
                 multiply_unlinked: bool = False) -> None:
        self.sessions = AnchorSessions(second_order)
        self.follow_moves = follow_moves  # sessions follow the spread of a prior when another session opens
        # A session that opens on a teammate sharing no information with the robot multiplies (prior weight 1).
        self.multiply_unlinked = multiply_unlinked
        self._multiplied: set[tuple[int, int]] = set()  # open sessions that multiply
        self.belief_version: NDArray[np.int64] = np.zeros(n_robots, dtype=np.int64)
        self.belief_changed: NDArray[np.bool_] = np.ones(n_robots, dtype=bool)
        self._injected_before: NDArray[np.int64] = np.zeros(n_robots, dtype=np.int64)

    def reset(self) -> None:
        self.sessions.reset()
        self._multiplied.clear()
        self.belief_version[:] = 0
        self.belief_changed[:] = True
        self._injected_before[:] = 0

    def in_session(self, mates: NDArray[np.int64], controls: FloatArray) -> NDArray[np.bool_]:
        """Terms ``(K,)`` against teammates ``mates`` that stand still with a belief unchanged since the last step."""
        still = np.abs(controls[:, 0]) <= 1e-9
        return still[mates] & ~self.belief_changed[mates]

    def log_likelihood(
        self,
        particles: FloatArray,
        weights: FloatArray,
        terms: TermArrays,
        anchors: FloatArray,
        covariances: FloatArray,
        noise_variance: FloatArray,
        linked: Callable[[NDArray[np.int64], NDArray[np.int64]], NDArray[np.bool_]],
    ) -> FloatArray:
        """The session terms' log-likelihood increments ``(N, M)``; widens the priors of sessions that open.

        The robot's prior and a session are combined by covariance intersection with the
        symmetric weight :data:`SESSION_PRIOR_WEIGHT`: the prior, ``particles (N, M, 3)`` of
        ``weights (N, M)``, widened by ``1 / sqrt(w)`` when the session opens (in place), the
        session's log likelihood scaled by ``1 - w``; consistent whatever their correlation. In
        a leapfrog the stationary teammate's belief was built from the robot's own; treating the
        first session of two independent beliefs as independent too (the product, exact there)
        measured worse with the first, mean-point linearization: median NEES while fusing 9.9 /
        7.6 / 12.0 against 5.8 / 5.0 / 10.7 (big loop 2 and 3 robots, far loop; development
        seeds 0-9); not re-measured since.

        Args:
            terms: ``(robots, mates, robot_observes, ranges, bearings)``, ``(K,)`` each.
            anchors: ``(K, 3)`` each term's anchor pose (the mate's communicated estimate).
            covariances: ``(N, 3, 3)`` the beliefs' covariances.
            noise_variance: ``(2,)`` range [m^2] and bearing [rad^2] noise.
            linked: whether robots ``a[k]`` and ``b[k]`` share information (:mod:`.provenance`).
        """
        robots, mates, robot_observes, ranges, bearings = terms
        total = np.zeros(weights.shape)
        pairs = sorted(set(zip(robots.tolist(), mates.tolist(), strict=True)))
        weight = _session_weights(pairs, len(weights), linked)
        for robot, mate in pairs:
            pick = (robots == robot) & (mates == mate)
            version = int(self.belief_version[mate])
            if not self.sessions.is_open(robot, mate, version):
                independent = self.multiply_unlinked and not linked(np.array([robot]), np.array([mate]))[0]
                if independent:  # the product is exact for independent beliefs: no intersection, no widening
                    self._multiplied.add((robot, mate))
                else:
                    self._multiplied.discard((robot, mate))
                    rows = np.array([robot])
                    mean, _ = weighted_pose_mean(particles[rows], weights[rows])
                    before = particles[robot].copy() if self.follow_moves else None
                    particles[rows] = spread_about_mean(particles[rows], mean,
                                                        np.array([1.0 / np.sqrt(SESSION_PRIOR_WEIGHT)]))
                    if before is not None:  # the robot's other open sessions follow the spread
                        self.sessions.move(robot, before, particles[robot])
            share = 1.0 if (robot, mate) in self._multiplied else 1.0 - SESSION_PRIOR_WEIGHT
            # The mate's covariance once per pair: the session counts its error once, whatever the number of terms.
            total[robot] += weight[robot] * share * self.sessions.increment(
                robot, mate, version, particles[robot], anchors[pick][0], covariances[mate],
                robot_observes[pick], ranges[pick], bearings[pick], noise_variance,
            )  # fmt: skip
        return total

    def track(self, controls: FloatArray, updated: NDArray[np.bool_], injected: NDArray[np.int64]) -> None:
        """End of a step: version the beliefs that changed (moved, reweighted, injected) and end sessions on them."""
        version_beliefs(self.belief_version, self.belief_changed, self._injected_before, controls[:, 0], updated, injected)
        self.close_changed()

    def close_changed(self) -> None:
        """End the sessions on beliefs whose version moved on (after :func:`version_beliefs`)."""
        self.sessions.close_changed(self.belief_version)

    def adopt(self, versions: NDArray[np.int64], changed: NDArray[np.bool_], injected_before: NDArray[np.int64]) -> None:
        """Keep the versions in these ``(N,)`` arrays from now on (views on a batch's, which one call updates)."""
        for mine, theirs in ((self.belief_version, versions), (self.belief_changed, changed),
                             (self._injected_before, injected_before)):  # fmt: skip
            theirs[:] = mine
        self.belief_version, self.belief_changed, self._injected_before = versions, changed, injected_before


def version_beliefs(
    versions: NDArray[np.int64], changed: NDArray[np.bool_], injected_before: NDArray[np.int64], speeds: FloatArray,
    updated: NDArray[np.bool_], injected: NDArray[np.int64],
) -> None:
    """In place, for ``(..., N)`` arrays (a team, or a batch of teams): which beliefs changed this step, and their versions.

    A belief changed when its robot moved (odometry ``speeds``), was reweighted (``updated``) or got injected
    particles (``injected``, the running count, against ``injected_before``); each change bumps its version.
    """
    np.greater(np.abs(speeds), 1e-9, out=changed)
    changed |= updated
    changed |= injected != injected_before
    injected_before[...] = injected
    versions += changed


TermArrays = tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_], FloatArray, FloatArray]


def _session_weights(
    pairs: list[tuple[int, int]], n_robots: int, linked: Callable[[NDArray[np.int64], NDArray[np.int64]], NDArray[np.bool_]]
) -> FloatArray:
    """Exponent ``(N,)`` of each robot's sessions: ``1 / k`` when its k stationary teammates share information.

    Two stationary teammates of which one fused the other carry one error between them;
    multiplying both sessions would count it twice. Equal weights summing to one are the
    covariance intersection of the k sessions, consistent however correlated they are.
    """
    weight = np.ones(n_robots)
    for robot in {r for r, _ in pairs}:
        mates = np.array([m for r, m in pairs if r == robot])
        if len(mates) < 2:
            continue
        first, second = np.triu_indices(len(mates), k=1)
        if linked(mates[first], mates[second]).any():
            weight[robot] = 1.0 / len(mates)
    return weight
