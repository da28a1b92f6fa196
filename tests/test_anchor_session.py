"""Anchor sessions (a stationary teammate's error counted once) and the per-particle odometry scale."""

from __future__ import annotations

import numpy as np
import pytest

from coopnav_env.config import ConfigError, FilterConfig
from coopnav_env.filter.anchor_session import (
    SESSION_PRIOR_WEIGHT,
    AnchorSessions,
    StationaryAnchors,
    anchor_jacobian,
    version_beliefs,
)
from coopnav_env.filter.kinematics import BicycleModel, wrap_angle
from coopnav_env.filter.likelihood import simulated_range_bearing
from coopnav_env.filter.localization import CooperativeLocalizer
from coopnav_env.filter.measurements import Detections
from coopnav_env.filter.particle_filter import ParticleFilter


def test_anchor_jacobian_matches_finite_differences() -> None:
    poses = np.array([[0.3, -0.2, 0.4], [1.0, 2.0, -2.5]])
    anchors = np.array([[4.0, 1.0, 0.7], [-1.0, 3.5, 2.0]])
    observes = np.array([True, False])
    jacobian = anchor_jacobian(poses, anchors, observes)
    step = 1e-6
    for axis in range(3):
        shifted = anchors.copy()
        shifted[:, axis] += step
        r1, b1 = simulated_range_bearing(poses[:, None, :], shifted, observes)
        r0, b0 = simulated_range_bearing(poses[:, None, :], anchors, observes)
        np.testing.assert_allclose(jacobian[:, 0, axis], (r1 - r0)[:, 0] / step, atol=1e-5)
        np.testing.assert_allclose(jacobian[:, 1, axis], wrap_angle(b1 - b0)[:, 0] / step, atol=1e-5)


@pytest.mark.parametrize("second_order", [False, True])
def test_a_session_is_the_joint_gaussian_of_its_measurements_with_one_anchor_error(second_order: bool) -> None:
    """Summed increments = log N(nu; -H e0, R (x) I + H S H^T) of each particle's stacked innovations.

    Each particle linearizes about its own anchor error ``e0`` (its offset from the cloud's mean
    position when the session opened), with ``H`` at its own pose: the Gaussian, its
    log-determinant included, is per particle, up to one shared constant. With the curvature
    term, each step's bearing noise is ``R_b + s^2 / r^4`` (``s`` the anchor's mean position
    variance, ``r`` the measured range).
    """
    rng = np.random.default_rng(4)
    anchor = np.array([5.0, 1.0, 0.3])
    anchor_cov = np.diag([0.2, 0.1, 0.02])
    noise = np.array([0.15**2, 0.06**2])
    sessions = AnchorSessions(second_order)
    step_noise: list[np.ndarray] = []
    particles = np.array([[0.0, 0.0, 0.1], [0.2, -0.1, 0.05], [-0.1, 0.3, 0.15]])
    offsets = np.zeros((3, 3))
    innovations, jacobians, total = [], [], np.zeros(3)
    for step in range(4):
        particles = particles + np.array([0.3, 0.05, 0.01])  # the robot drives on; the anchor stands
        if step == 0:
            offsets[:, :2] = particles[:, :2] - particles[:, :2].mean(axis=0)
        observes = np.array([True, False]) if step % 2 == 0 else np.array([True])
        k = len(observes)
        ranges = 5.0 - 0.3 * step + 0.1 * rng.standard_normal(k)
        bearings = 0.2 * rng.standard_normal(k)
        total += sessions.increment(0, 1, 7, particles, anchor, anchor_cov, observes, ranges, bearings, noise)
        curvature = 0.15**2 / ranges**4 if second_order else np.zeros(k)
        step_noise += [noise + np.array([0.0, c]) for c in curvature]
        linearized = np.repeat((anchor + offsets)[None], k, axis=0)  # (k, M, 3)
        r, b = simulated_range_bearing(np.repeat(particles[None], k, axis=0), linearized, observes)
        innovations.append(np.stack([ranges[:, None] - r, wrap_angle(bearings[:, None] - b)], axis=-1))  # (k, M, 2)
        jacobians.append(np.stack([
            anchor_jacobian(np.repeat(particles[i][None], k, axis=0), linearized[:, i], observes) for i in range(3)
        ]))  # (M, k, 2, 3)
    nu = np.concatenate([i.transpose(1, 0, 2).reshape(3, -1) for i in innovations], axis=1)  # (M, 2K)
    h = np.concatenate([j.reshape(3, -1, 3) for j in jacobians], axis=1)  # (M, 2K, 3)
    exact = np.empty(3)
    for i in range(3):
        covariance = np.diag(np.concatenate(step_noise)) + h[i] @ anchor_cov @ h[i].T
        centred = nu[i] + h[i] @ offsets[i]
        exact[i] = -0.5 * (centred @ np.linalg.solve(covariance, centred) + np.linalg.slogdet(covariance)[1])
    np.testing.assert_allclose(total - total[0], exact - exact[0], rtol=1e-7, atol=1e-9)


def test_a_moving_robot_beside_a_standing_teammate_is_no_surer_than_the_teammate() -> None:
    """The session alone, over a grid of positions: the robot's variance stays the anchor's.

    Positions enter only through ``anchor + e - x``: a robot localized from a teammate alone
    is exactly as uncertain in position as the teammate. Linearizing every particle about the
    anchor's mean (the first version) let a robot driving past shrink to 0.6-0.7 of it.
    """
    covariance = np.diag([0.36, 0.36, 0.0025])
    noise = np.array([0.15**2, 0.06**2])
    anchor = np.array([3.0, 4.0, -np.pi / 2])
    grid = np.linspace(-2.5, 2.5, 81)
    x, y = (a.ravel() for a in np.meshgrid(grid, grid, indexing="ij"))
    sessions, total = AnchorSessions(), np.zeros(x.size)
    observes = np.array([True, False])
    for step in range(60):
        shift = 0.05 * step
        particles = np.stack([x + shift, y, np.zeros_like(x)], axis=1)
        truth = np.repeat(np.array([[[shift, 0.0, 0.0]]]), 2, axis=0)
        ranges, bearings = simulated_range_bearing(truth, np.repeat(anchor[None], 2, axis=0), observes)
        total += sessions.increment(0, 1, 1, particles, anchor, covariance, observes, ranges[:, 0], bearings[:, 0], noise)
    weights = np.exp(total - total.max())
    weights /= weights.sum()
    for axis in (x, y):
        variance = weights @ (axis - weights @ axis) ** 2
        assert variance == pytest.approx(0.36, rel=0.05)


def test_a_session_closes_when_the_teammates_belief_changes() -> None:
    sessions = AnchorSessions()
    particles = np.zeros((4, 3))
    args = (np.array([3.0, 0.0, np.pi]), np.eye(3) * 0.1, np.array([True]), np.array([3.0]), np.array([0.0]), np.ones(2))
    sessions.increment(0, 1, 5, particles, *args)
    assert sessions.is_open(0, 1, 5)
    sessions.close_changed(np.array([0, 6]))
    assert not sessions.is_open(0, 1, 5)


def _mutual_detections(truth: np.ndarray) -> Detections:
    """Robots 0 and 1 at ``truth (2, 3)`` see each other, exactly (no noise): range [m] and bearing [rad]."""
    visible = np.zeros((3, 3), dtype=bool)
    visible[1, 2] = visible[2, 1] = True
    ranges, bearings = np.zeros((3, 3)), np.zeros((3, 3))
    for observer, target in ((0, 1), (1, 0)):
        d = truth[target, :2] - truth[observer, :2]
        ranges[observer + 1, target + 1] = np.hypot(*d)
        bearings[observer + 1, target + 1] = wrap_angle(np.arctan2(d[1], d[0]) - truth[observer, 2])
    return Detections(visible, ranges, bearings)


def _drive_past_a_standing_teammate(
    combination: str, steps: int = 60, roughening: float = 0.0, seed: int = 1, follow: bool = False
) -> tuple[float, float, float]:
    """Robot 0 drives along x while robot 1 stands 4 m off its path; exact detections both ways.

    Returns robot 0's and robot 1's position variance (trace) [m^2] and robot 0's position error [m] at the end.
    """
    config = FilterConfig(
        n_particles=2000, init_position_std_m=0.6, roughening_scale=roughening, update_only_when_moving=True,
        teammate_combination=combination, speed_scale_std_frac=0.0, session_follows_moves=follow,
    )  # fmt: skip
    loc = CooperativeLocalizer(config, np.array([100.0, 100.0]), 2, BicycleModel(0.5), np.random.default_rng(seed), 10.0)
    truth = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, -np.pi / 2]])
    loc.reset(truth)
    controls = np.array([[0.5, 0.0], [0.0, 0.0]])
    for _ in range(steps):
        truth[0] = [truth[0, 0] + 0.05, 0.0, 0.0]
        loc.step(controls, 0.1, _mutual_detections(truth))
    error = float(np.linalg.norm(loc.estimates[0, :2] - truth[0, :2]))
    return float(np.trace(loc.covariances[0][:2, :2])), float(np.trace(loc.covariances[1][:2, :2])), error


def _wide_mover_past_a_standing_teammate(combination: str, follow: bool, seed: int) -> tuple[float, float]:
    """As :func:`_drive_past_a_standing_teammate`, from a 1.4 m mover cloud and a 1.0 m anchor, roughened.

    Returns the exact product's bound on the mover's position variance (trace, ``P0 P1 / (P0 + P1)``
    of the two independent beliefs) and the smallest variance the mover reached over 30 steps [m^2].
    """
    config = FilterConfig(
        n_particles=2000, init_position_std_m=1.0, roughening_scale=0.5, update_only_when_moving=True,
        teammate_combination=combination, speed_scale_std_frac=0.0, session_follows_moves=follow,
        unlinked_sessions_multiply=combination == "session",
    )  # fmt: skip
    loc = CooperativeLocalizer(config, np.array([100.0, 100.0]), 2, BicycleModel(0.5), np.random.default_rng(seed), 10.0)
    truth = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, -np.pi / 2]])
    loc.reset(truth)
    loc.filter.particles[0, :, :2] = np.random.default_rng(seed + 100).normal(truth[0, :2], 1.4, (2000, 2))
    loc.estimates, loc.covariances = loc.filter.estimate(0.0)
    mover, anchor = (np.trace(loc.covariances[k][:2, :2]) for k in (0, 1))
    controls = np.array([[0.5, 0.0], [0.0, 0.0]])
    smallest = np.inf
    for _ in range(30):
        truth[0] = [truth[0, 0] + 0.05, 0.0, 0.0]
        loc.step(controls, 0.1, _mutual_detections(truth))
        smallest = min(smallest, float(np.trace(loc.covariances[0][:2, :2])))
    return float(mover * anchor / (mover + anchor)), smallest


@pytest.mark.parametrize("follow", [True, False])
def test_a_multiplied_session_keeps_a_wide_mover_no_surer_than_the_exact_product(follow: bool) -> None:
    """Round 14's traced collapse: a session multiplied into a wider cloud, with resampling and roughening.

    Two independent beliefs fused exactly leave the mover at ``P0 P1 / (P0 + P1)`` at best, however many
    exact measurements follow; the session counts the anchor's error once, so the mover never goes below
    it (it settles at 1.2 times it), where the product, which counts it at every step, falls to 0.07 of it.
    """
    for seed in range(2):
        bound, smallest = _wide_mover_past_a_standing_teammate("session", follow, seed)
        assert smallest > 0.95 * bound
    bound, smallest = _wide_mover_past_a_standing_teammate("product", False, 0)
    assert smallest < 0.2 * bound


def test_a_standing_teammates_error_is_counted_once_not_at_every_step() -> None:
    """Two independent beliefs of equal spread: exact fusion halves the variance, no more.

    The mover's prior and the anchor's belief start independent with variance P each, so
    whatever the number of measurements the mover's variance cannot fall below P / 2 (the
    relative measurements are exact). The product counts the anchor's error at every step.
    """
    mover, anchor, _ = _drive_past_a_standing_teammate("session")
    bound = anchor / 2
    assert mover > 0.9 * bound
    product_mover, _, _ = _drive_past_a_standing_teammate("product")
    assert product_mover < 0.1 * bound


def test_each_particle_carries_a_speed_scale_that_the_measurements_select() -> None:
    """A robot whose odometry under-reads by 6% drives away from a beacon it keeps ranging."""
    pf_config = FilterConfig(n_particles=3000, speed_scale_std_frac=0.05, roughening_scale=0.5)
    loc = CooperativeLocalizer(pf_config, np.array([0.0, 0.0]), 1, BicycleModel(0.5), np.random.default_rng(2), 20.0)
    truth = np.array([[0.5, 0.0, 0.0]])
    loc.reset(truth)
    assert loc.filter.speed_scale is not None
    assert abs(loc.filter.speed_scale.std() - 0.05) < 0.005
    for _ in range(150):
        truth[0, 0] += 1.06 * 0.5 * 0.1
        visible = np.zeros((2, 2), dtype=bool)
        visible[0, 1] = True  # the beacon sees the robot (range and bearing in the beacon's frame)
        ranges, bearings = np.zeros((2, 2)), np.zeros((2, 2))
        ranges[0, 1] = truth[0, 0]
        loc.step(np.array([[0.5, 0.0]]), 0.1, Detections(visible, ranges, bearings))
    scale = float(np.sum(loc.filter.weights[0] * loc.filter.speed_scale[0]))
    assert abs(scale - 1.06) < 0.015
    assert abs(loc.estimates[0, 0] - truth[0, 0]) < 0.1


def test_the_speed_scale_moves_the_particles_through_the_noise_channel() -> None:
    pf = ParticleFilter(1, 4, np.random.default_rng(0), backend="numpy")
    pf.initialize(np.zeros((1, 3)), np.zeros(3))
    pf.draw_speed_scale(0.1)
    assert pf.speed_scale is not None
    pf.speed_scale[:] = [[0.9, 1.0, 1.1, 1.2]]
    tiny = 1e-12  # white noise negligible: the displacement is the scale times v dt
    pf.predict(BicycleModel(0.5), np.array([[1.0, 0.0]]), np.array([[tiny, 0.0]]), 0.1)
    np.testing.assert_allclose(pf.particles[0, :, 0], [0.09, 0.10, 0.11, 0.12], atol=1e-9)
    pf.draw_speed_scale(0.0)
    assert pf.speed_scale is None


def test_the_speed_scale_needs_a_speed_noise_channel() -> None:
    with pytest.raises(ConfigError, match=r"speed_scale_std_frac.*speed_noise_frac"):
        FilterConfig(speed_noise_frac=0.0)
    assert FilterConfig(speed_noise_frac=0.0, speed_scale_std_frac=0.0).speed_noise_frac == 0.0


@pytest.mark.parametrize("n_terms", [1, 2, 3])
def test_a_steps_sums_repeat_the_einsum_bits(n_terms: int) -> None:
    """The session's per-step sums add in ``np.einsum``'s order: the experiment tables' bits."""
    from coopnav_env.filter.anchor_session import _step_sums

    rng = np.random.default_rng(n_terms)
    jacobian = rng.normal(size=(n_terms, 257, 2, 3))
    innovation = rng.normal(size=(n_terms, 257, 2))
    precision = np.array([1 / 0.15**2, 1 / 0.06**2])
    weighted = jacobian * precision[None, None, :, None]
    squares, projections, gram = _step_sums(innovation, precision, weighted, jacobian)
    assert np.array_equal(squares, np.einsum("kma,a->m", innovation**2, precision))
    assert np.array_equal(projections, np.einsum("kmai,kma->mi", weighted, innovation))
    assert np.array_equal(gram, np.einsum("kmai,kmaj->mij", weighted, jacobian))


def _session_along(path: list[np.ndarray], anchor: np.ndarray, covariance: np.ndarray) -> tuple[AnchorSessions, np.ndarray]:
    """A session over ``path`` (a list of ``(M, 3)`` particle poses), each step one range-bearing pair both ways."""
    sessions = AnchorSessions()
    observes, noise = np.array([True, False]), np.array([0.1**2, 0.03**2])
    total = np.zeros(len(path[0]))
    for step, particles in enumerate(path):
        ranges, bearings = np.array([3.0 - 0.1 * step, 3.1]), np.array([0.4, -0.2 + 0.05 * step])
        total += sessions.increment(0, 1, 0, particles, anchor, covariance, observes, ranges, bearings, noise)
    return sessions, total


def test_a_moved_particles_session_is_that_of_its_path_moved_rigidly() -> None:
    """After ``move`` the sums are exactly those of the particle's past path and anchor hypothesis moved rigidly.

    The rigid motion turns about the particle's anchor hypothesis by the heading change and then
    translates onto the moved pose: a session rebuilt along that moved path, with the moved
    linearization points, has the same sums.
    """
    rng = np.random.default_rng(3)
    anchor, covariance = np.array([1.0, 2.0, 0.3]), np.diag([0.04, 0.03, 0.01])
    path = [rng.normal([4.0, 1.0, 1.0], 0.3, size=(6, 3))]
    for step in range(5):
        path.append(path[-1] + np.array([0.3, 0.1 * step, 0.05]))
    sessions, _ = _session_along(path, anchor, covariance)
    session = sessions.sessions[(0, 1)]
    start_offsets = session.offsets.copy()
    turn, shift = rng.normal(0.0, 0.1, 6), rng.normal(0.0, 0.2, (6, 2))
    before, after = path[-1], path[-1] + np.column_stack([shift, turn])
    sessions.move(0, before, after)

    centre = anchor[:2] + start_offsets[:, :2]
    cos, sin = np.cos(turn), np.sin(turn)

    def turned(points: np.ndarray) -> np.ndarray:
        relative = points - centre
        x, y = relative[:, 0], relative[:, 1]
        return centre + np.column_stack([cos * x - sin * y, sin * x + cos * y])

    translation = after[:, :2] - turned(before[:, :2])
    moved_path = [np.column_stack([turned(x[:, :2]) + translation, x[:, 2] + turn]) for x in path]
    rebuilt = AnchorSessions()
    rebuilt.increment(0, 1, 0, moved_path[0], anchor, covariance, np.array([True]), np.array([3.0]), np.array([0.0]), np.ones(2))
    reference = rebuilt.sessions[(0, 1)]
    reference.offsets[:] = session.offsets  # the moved linearization points, then the moved path's sums from scratch
    reference.squares[:] = 0.0
    reference.projections[:] = 0.0
    reference.gram[:] = 0.0
    observes, noise = np.array([True, False]), np.array([0.1**2, 0.03**2])
    for step, particles in enumerate(moved_path):
        ranges, bearings = np.array([3.0 - 0.1 * step, 3.1]), np.array([0.4, -0.2 + 0.05 * step])
        rebuilt.increment(0, 1, 0, particles, anchor, covariance, observes, ranges, bearings, noise)
    np.testing.assert_allclose(session.squares, reference.squares, rtol=1e-9)
    np.testing.assert_allclose(session.projections, reference.projections, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(session.gram, reference.gram, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(session.offsets[:, 2], turn)


def test_a_move_is_charged_once_for_its_anchor_error_not_again_at_every_step() -> None:
    """Against an anchor of unknown position a translated particle scores the next steps as its parent does.

    The session's measurements say where the robot is relative to the anchor, not where the anchor
    is: moving a particle and its anchor hypothesis together leaves the evidence unchanged. Without
    following the move, the particle's old sums and its new pose disagree by the shift, and every
    later measurement charges it again, the harder the longer the session has run.
    """
    rng = np.random.default_rng(5)
    anchor, vague = np.array([1.0, 2.0, 0.3]), np.diag([1e6, 1e6, 0.01])
    path = [rng.normal([4.0, 1.0, 1.0], 0.3, size=(8, 3))]
    for step in range(20):
        path.append(path[-1] + np.array([0.2, 0.02 * step, 0.0]))
    shift = np.column_stack([rng.normal(0.0, 0.3, (8, 2)), np.zeros(8)])
    later = [path[-1] + np.array([0.2 * k, 0.0, 0.0]) for k in range(1, 6)]

    def later_increments(moved: bool, follow: bool) -> np.ndarray:
        sessions, _ = _session_along(path, anchor, vague)
        if moved and follow:
            sessions.move(0, path[-1], path[-1] + shift)
        observes, noise = np.array([True, False]), np.array([0.1**2, 0.03**2])
        total = np.zeros(8)
        for k, particles in enumerate(later):
            poses = particles + shift if moved else particles
            ranges, bearings = np.array([2.5 - 0.1 * k, 2.6]), np.array([0.3, -0.1])
            total += sessions.increment(0, 1, 0, poses, anchor, vague, observes, ranges, bearings, noise)
        return total

    parent = later_increments(moved=False, follow=False)
    np.testing.assert_allclose(later_increments(moved=True, follow=True), parent, atol=1e-3)
    stale = later_increments(moved=True, follow=False)
    assert np.max(np.abs(stale - parent)) > 10.0


def test_roughening_inside_a_followed_session_does_not_pull_the_robot_off_its_teammate() -> None:
    """Robot 0 drives past a standing teammate with roughening on: its estimate stays where the measurements put it.

    With ``session_follows_moves`` the sessions follow the jitter (:meth:`AnchorSessions.move`);
    without it (the presets' setting) every later step charges each jittered particle against the
    session's old sums, and at full roughening the mover ends 0.05-0.33 m off (mean 0.22 m over
    these seeds), where without roughening it is 0.03 m off.
    """
    followed = [_drive_past_a_standing_teammate("session", 120, 1.0, seed, follow=True)[2] for seed in range(3)]
    assert np.mean(followed) < 0.1
    stale = [_drive_past_a_standing_teammate("session", 120, 1.0, seed, follow=False)[2] for seed in range(3)]
    assert np.mean(stale) > 0.15


@pytest.mark.parametrize(("multiply_unlinked", "linked", "multiplied"),
                         [(True, False, True), (True, True, False), (False, False, False)])
def test_a_session_on_an_independent_teammate_multiplies_with_unlinked_sessions_multiply(
        multiply_unlinked: bool, linked: bool, multiplied: bool) -> None:
    """Independent beliefs: the session times the prior (exact); linked ones, or the option off: intersection."""
    rng = np.random.default_rng(4)
    particles = np.concatenate([rng.normal([0.0, 0.0, 0.0], [0.3, 0.3, 0.05], (1, 200, 3)),
                                rng.normal([3.0, 0.0, 0.0], [0.2, 0.2, 0.05], (1, 200, 3))])
    weights = np.full((2, 200), 1.0 / 200)
    covariance = np.array([np.diag([0.09, 0.09, 0.0025]), np.diag([0.04, 0.04, 0.0025])])
    noise = np.array([0.1**2, 0.04**2])
    anchor = np.array([3.0, 0.0, 0.0])
    observes = np.array([True])
    ranges, bearings = simulated_range_bearing(np.zeros((1, 3)), anchor[None], observes)
    terms = (np.array([0]), np.array([1]), observes, ranges.ravel(), bearings.ravel())
    anchors = StationaryAnchors(2, multiply_unlinked=multiply_unlinked)
    prior = particles.copy()
    total = anchors.log_likelihood(particles, weights, terms, anchor[None], covariance, noise,
                                   lambda a, b: np.full(len(a), linked))
    alone = AnchorSessions().increment(0, 1, 0, particles[0], anchor, covariance[1], observes, ranges.ravel(),
                                       bearings.ravel(), noise)
    if multiplied:
        np.testing.assert_array_equal(particles, prior)  # no widened prior
        np.testing.assert_allclose(total[0], alone, rtol=1e-12)
    else:
        spread, before = np.std(particles[0, :, :2], axis=0), np.std(prior[0, :, :2], axis=0)
        np.testing.assert_allclose(spread, before * np.sqrt(2.0), rtol=1e-9)  # the prior widened by 1 / sqrt(w)
        np.testing.assert_allclose(total[0], (1.0 - SESSION_PRIOR_WEIGHT) * alone, rtol=1e-12)


def test_a_batch_versions_its_beliefs_as_each_team_alone() -> None:
    # version_beliefs on (E, N) arrays (the engine's one call) against each team's own StationaryAnchors.track.
    rng = np.random.default_rng(4)
    n_envs, n_robots = 5, 3
    teams = [StationaryAnchors(n_robots) for _ in range(n_envs)]
    batch = (np.zeros((n_envs, n_robots), dtype=np.int64), np.ones((n_envs, n_robots), dtype=bool),
             np.zeros((n_envs, n_robots), dtype=np.int64))  # fmt: skip
    alone = [StationaryAnchors(n_robots) for _ in range(n_envs)]
    for e, team in enumerate(teams):
        team.adopt(*(array[e] for array in batch))
    injected = np.zeros((n_envs, n_robots), dtype=np.int64)
    for _ in range(30):
        controls = rng.uniform(-1, 1, (n_envs, n_robots, 2)) * (rng.random((n_envs, n_robots, 1)) < 0.5)
        updated = rng.random((n_envs, n_robots)) < 0.4
        injected = injected + (rng.random((n_envs, n_robots)) < 0.1)
        version_beliefs(*batch, controls[..., 0], updated, injected)
        for e in range(n_envs):
            alone[e].track(controls[e], updated[e], injected[e])
            teams[e].close_changed()
            assert np.array_equal(teams[e].belief_version, alone[e].belief_version)
            assert np.array_equal(teams[e].belief_changed, alone[e].belief_changed)
    assert np.shares_memory(teams[2].belief_version, batch[0])
    assert batch[0].min() > 0 and batch[0].max() < 30  # every belief changed sometimes, none always
