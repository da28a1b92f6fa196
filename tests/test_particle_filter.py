"""Properties of the particle filter (hypothesis) and the paper's eq. 2-4 on hand cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from coopnav_env.filter import kernels, resample_kernels
from coopnav_env.filter.kinematics import BicycleModel, UnicycleModel, wrap_angle
from coopnav_env.filter.particle_filter import ParticleFilter, regularization_bandwidth, weighted_pose_mean
from coopnav_env.filter.resampling import (
    effective_sample_size,
    multinomial_resample,
    normalize_log_weights,
    stratified_resample,
    systematic_resample,
)

log_likelihoods = arrays(np.float64, (2, 64), elements=st.floats(-1e6, 50.0, allow_nan=False))


@settings(max_examples=60, deadline=None)
@given(log_likelihoods, st.sampled_from(["numpy", "numba"]))
def test_update_keeps_weights_normalized_and_finite(log_likelihood: np.ndarray, backend: str) -> None:
    pf = ParticleFilter(2, 64, np.random.default_rng(0), backend=backend)
    pf.initialize(np.zeros((2, 3)), np.ones(3))
    for _ in range(3):
        pf.update(log_likelihood)
        weights = pf.weights
        assert np.all(np.isfinite(weights)) and np.all(weights >= 0)
        np.testing.assert_allclose(weights.sum(axis=1), 1.0, rtol=1e-9)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_impossible_update_is_rejected_not_zeroed(backend: str) -> None:
    pf = ParticleFilter(2, 16, np.random.default_rng(0), backend=backend)
    pf.initialize(np.zeros((2, 3)), np.ones(3))
    before = pf.log_weights.copy()
    impossible = np.full((2, 16), -np.inf)
    impossible[1, 3] = 0.0  # filter 1 keeps one possible particle
    pf.update(impossible)
    np.testing.assert_array_equal(pf.log_weights[0], before[0])
    assert pf.rejected_updates.tolist() == [1, 0]
    np.testing.assert_allclose(pf.weights[1, 3], 1.0)
    with pytest.raises(ValueError, match="NaN"):
        pf.update(np.full((2, 16), np.nan))
    with pytest.raises(ValueError, match="shape"):
        pf.update(np.zeros((2, 15)))


def test_masked_update_leaves_other_filters_alone() -> None:
    pf = ParticleFilter(3, 8, np.random.default_rng(0))
    ll = np.tile(np.arange(8.0), (3, 1))
    pf.update(ll, mask=np.array([True, False, True]))
    assert np.allclose(pf.weights[1], 1 / 8)
    assert pf.weights[0, 7] > pf.weights[0, 0]


def test_ess_formula_of_eq_2_3_on_hand_cases() -> None:
    m = 4
    assert effective_sample_size(np.full(m, 1 / m)) == pytest.approx(m)
    assert effective_sample_size(np.array([1.0, 0, 0, 0])) == pytest.approx(1.0)
    # w = (0.5, 0.5, 0, 0): cv^2 = ((2-1)^2 * 2 + 1 + 1) / 4 = 1, ESS = 4 / 2 = 2
    assert effective_sample_size(np.array([0.5, 0.5, 0, 0])) == pytest.approx(2.0)


@pytest.mark.parametrize("shape", [(3, 1024), (192, 256), (5, 7), (2, 129), (4, 4096), (6, 1000)])
def test_the_compiled_ess_is_numpys_expression_bit_for_bit(shape: tuple[int, int]) -> None:
    # The resampling decision can sit on tempering's bound to the last bit: the compiled rows loop must give
    # the numpy expression's numbers (M / (1 + mean((M w - 1)^2)), numpy's pairwise sums), not close ones.
    rng = np.random.default_rng(shape[1])
    weights = np.exp(3.0 * rng.standard_normal(shape))
    weights /= weights.sum(axis=1, keepdims=True)
    m = shape[1]
    expected = m / (1.0 + np.mean(np.square(weights * m - 1.0), axis=1))
    assert np.array_equal(effective_sample_size(weights), expected)
    assert np.array_equal(effective_sample_size(weights[0]), expected[0])  # 1-d: the numpy path


@given(arrays(np.float64, 50, elements=st.floats(0.0, 1.0)).filter(lambda w: w.sum() > 1e-6))
def test_ess_equals_inverse_sum_of_squares_and_is_bounded(raw: np.ndarray) -> None:
    w = raw / raw.sum()
    ess = effective_sample_size(w)
    assert 1.0 - 1e-9 <= ess <= 50 + 1e-9
    assert ess == pytest.approx(1.0 / np.sum(w**2), rel=1e-9)


@pytest.mark.parametrize("resampler", [systematic_resample, stratified_resample, multinomial_resample])
@settings(max_examples=25, deadline=None)
@given(arrays(np.float64, (3, 40), elements=st.floats(0.0, 1.0)).filter(lambda w: np.all(w.sum(axis=1) > 1e-3)))
def test_resamplers_keep_m_and_only_draw_weighted_particles(resampler, raw: np.ndarray) -> None:
    w = raw / raw.sum(axis=1, keepdims=True)
    indexes = resampler(w, np.random.default_rng(1))
    assert indexes.shape == (3, 40)
    assert indexes.min() >= 0 and indexes.max() < 40
    assert np.all(np.take_along_axis(w, indexes, axis=1) > 0)


@pytest.mark.parametrize("resampler", [systematic_resample, stratified_resample, multinomial_resample])
def test_resamplers_are_unbiased(resampler) -> None:
    rng = np.random.default_rng(2)
    w = rng.dirichlet(np.ones(10), size=1)
    counts = np.zeros(10)
    trials = 4000
    for _ in range(trials):
        counts += np.bincount(resampler(w, rng)[0], minlength=10)
    np.testing.assert_allclose(counts / (trials * 10), w[0], atol=0.01)


def test_systematic_resample_survives_cumsum_rounding() -> None:
    # Weights whose float cumsum ends below 1: without the guard the last pointer has no index.
    w = np.full((1, 10), 0.1 - 1e-17)
    indexes = systematic_resample(w, np.random.default_rng(0))
    assert indexes.max() <= 9 and len(np.unique(indexes)) == 10


def test_systematic_numba_kernel_matches_numpy() -> None:
    rng = np.random.default_rng(3)
    for trial in range(50):
        w = rng.dirichlet(np.ones(30) * rng.uniform(0.05, 2), size=3)
        a = systematic_resample(w, np.random.default_rng(trial))
        offsets = np.random.default_rng(trial).random((3, 1))[:, 0]
        b = np.empty((3, 30), dtype=np.int64)
        resample_kernels.systematic_resample_rows(w, offsets, b)
        np.testing.assert_array_equal(a, b)


def _merge_walk(weights: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    # The textbook walk: pointer m takes the first j whose running sum exceeds (m + offset) / M.
    n_rows, m_count = weights.shape
    indexes = np.empty((n_rows, m_count), dtype=np.int64)
    for b in range(n_rows):
        cumulative, j = weights[b, 0], 0
        for m in range(m_count):
            while cumulative <= (m + offsets[b]) / m_count and j < m_count - 1:
                j += 1
                cumulative += weights[b, j]
            indexes[b, m] = j
    return indexes


@pytest.mark.parametrize("n_particles", [1, 2, 7, 64, 100, 256])
def test_branch_free_systematic_kernel_is_the_merge_walk(n_particles: int) -> None:
    # The kernel counts pointers below each running sum instead of walking: ties, zero weights, one-hot rows,
    # a zero offset and sums that round below 1 must all land on the walk's indexes.
    rng = np.random.default_rng(17)
    for trial in range(60):
        kind = trial % 5
        shape = (3, n_particles)
        if kind == 0:
            w = rng.gamma(0.3, size=shape)
        elif kind == 1:
            w = np.where(rng.random(shape) < 0.9, 0.0, rng.random(shape))
            w[:, rng.integers(n_particles)] += 1e-3
        elif kind == 2:
            w = np.ones(shape)
        elif kind == 3:
            w = np.zeros(shape)
            w[np.arange(3), rng.integers(0, n_particles, 3)] = 1.0
        else:
            w = np.full(shape, 1.0 / n_particles - 1e-17)
        w = w / w.sum(axis=1, keepdims=True) if kind != 4 else w
        offsets = rng.random(3) if trial % 3 else np.zeros(3)
        out = np.empty(shape, dtype=np.int64)
        resample_kernels.systematic_resample_rows(w, offsets, out)
        np.testing.assert_array_equal(out, _merge_walk(w, offsets))


def test_resample_triggers_below_threshold_only() -> None:
    pf = ParticleFilter(2, 100, np.random.default_rng(0))
    pf.initialize(np.zeros((2, 3)), np.ones(3))
    ll = np.zeros((2, 100))
    ll[0, :10] = 30.0  # filter 0: ESS ~ 10 < 50, the other 90 particles are negligible
    pf.update(ll)
    heavy = pf.particles[0, :10, 0].copy()
    untouched = pf.particles[1].copy()
    done = pf.resample(0.5)
    assert done.tolist() == [True, False]
    assert np.allclose(pf.weights, 1 / 100)
    assert np.all(np.isin(pf.particles[0, :, 0], heavy))
    np.testing.assert_array_equal(pf.particles[1], untouched)


def test_estimate_eq_4_on_a_hand_case_with_circular_heading() -> None:
    particles = np.array([[[0.0, 0.0, np.pi - 0.1], [2.0, 4.0, -np.pi + 0.1], [100.0, 100.0, 0.0]]])
    weights = np.array([[0.5, 0.4, 0.1]])
    mean, _ = weighted_pose_mean(particles, weights, min_weight=0.2)  # the third particle is below w_min
    np.testing.assert_allclose(mean[0, :2], [0.8 / 0.9, 1.6 / 0.9])
    assert abs(abs(mean[0, 2]) - np.pi) < 0.02  # circular mean near pi, not near 0
    mean_all, cov = weighted_pose_mean(particles, weights)
    np.testing.assert_allclose(mean_all[0, :2], [10.8, 11.6])
    assert np.all(np.linalg.eigvalsh(cov[0]) >= -1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.0, 0.01), st.booleans())
def test_numba_and_numpy_backends_agree(seed: int, min_weight: float, bicycle: bool) -> None:
    filters = {}
    for backend in ("numpy", "numba"):
        pf = ParticleFilter(3, 200, np.random.default_rng(seed), backend=backend)
        pf.initialize(np.array([[0, 0, 0], [1, 2, 3], [5, 5, -3]], dtype=float), np.array([0.3, 0.3, 0.2]))
        model = BicycleModel(0.5) if bicycle else UnicycleModel()
        controls = np.array([[1.0, 0.2], [0.0, -0.4], [-0.5, 0.45]])
        for _ in range(5):
            pf.predict(model, controls, np.abs(controls) * 0.1 + 0.01, 0.1)
            pf.update(-0.5 * np.sum(pf.particles[..., :2] ** 2, axis=-1))
            pf.resample(0.5)
        filters[backend] = pf
    a, b = filters["numpy"], filters["numba"]
    np.testing.assert_allclose(a.particles, b.particles, atol=1e-9)
    np.testing.assert_allclose(a.log_weights, b.log_weights, atol=1e-9)
    for got, want in zip(a.estimate(min_weight), b.estimate(min_weight)):
        np.testing.assert_allclose(got, want, atol=1e-9)


def test_normalize_log_weights_handles_huge_values() -> None:
    lw = normalize_log_weights(np.array([[1e300, 1e300 - 1.0, -1e300]]))
    np.testing.assert_allclose(np.exp(lw).sum(), 1.0)
    assert np.isfinite(lw[0, :2]).all()


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_roughening_restores_diversity_of_a_collapsed_cloud(backend: str) -> None:
    rng = np.random.default_rng(3)
    pf = ParticleFilter(2, 400, rng, backend=backend)
    pf.particles[:] = np.array([1.0, 2.0, 0.5])  # every particle on one pose
    pf.roughen(np.array([True, False]), scale=1.0, min_std=np.array([0.05, 0.05, 0.01]))
    spread = pf.particles[0].std(axis=0)
    h = regularization_bandwidth(400)
    np.testing.assert_allclose(spread, h * np.array([0.05, 0.05, 0.01]), rtol=0.15)
    np.testing.assert_allclose(pf.particles[0].mean(axis=0), [1.0, 2.0, 0.5], atol=0.01)
    assert np.all(pf.particles[1] == np.array([1.0, 2.0, 0.5])), "rows not selected stay untouched"


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_roughening_follows_the_cloud_shape(backend: str) -> None:
    rng = np.random.default_rng(4)
    pf = ParticleFilter(1, 4000, rng, backend=backend)
    pf.initialize(np.zeros((1, 3)), np.array([2.0, 0.1, 0.01]))
    before = pf.particles.copy()
    pf.roughen(np.array([True]), scale=1.0, min_std=np.zeros(3))
    jitter = pf.particles - before
    ratio = jitter[0].std(axis=0) / before[0].std(axis=0)
    np.testing.assert_allclose(ratio, regularization_bandwidth(4000), rtol=0.1)


def test_the_roughening_kernel_equals_the_numpy_jitter_to_rounding() -> None:
    # The numba backend's roughen (resample_kernels.roughen_rows: its own covariance, a written-out Cholesky factor)
    # against the numpy one's (weighted_pose_mean, LAPACK, BLAS): the same draws, the same cloud, headings across +-pi.
    clouds = np.random.default_rng(5).normal(size=(4, 300, 3)) * np.array([0.3, 0.1, 0.6])
    clouds[..., 2] = wrap_angle(clouds[..., 2] + np.pi)  # a cloud straddling the wrap
    rows, min_std = np.array([True, False, True, True]), np.array([0.01, 0.02, 0.005])
    numpy_pf, numba_pf = ParticleFilter(4, 300, np.random.default_rng(6), backend="numpy"), ParticleFilter(
        4, 300, np.random.default_rng(6), backend="numba"
    )
    numpy_pf.particles[:], numba_pf.particles[:] = clouds, clouds
    numpy_pf.roughen(rows, 0.7, min_std)
    numba_pf.roughen(rows, 0.7, min_std)
    assert np.abs(numba_pf.particles - clouds).max() > 1e-3, "the rows moved"
    difference = numba_pf.particles - numpy_pf.particles
    difference[..., 2] = wrap_angle(difference[..., 2])
    np.testing.assert_allclose(difference, 0.0, atol=1e-12)
    assert np.array_equal(numba_pf.particles[1], clouds[1]), "a row not selected stays untouched"
    assert numba_pf.rng.random() == numpy_pf.rng.random(), "the same draws"


def test_regularization_bandwidth_matches_the_formula() -> None:
    assert regularization_bandwidth(1000, 3) == pytest.approx((4 / 5) ** (1 / 7) * 1000 ** (-1 / 7))


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_predict_spread_matches_eq_7_8(backend: str) -> None:
    # One step straight ahead: distance v dt + xi_v dt, heading change v dt tan(xi_phi) / l (eq. 5, 7, 8).
    speed, speed_std, steer_std, wheelbase, dt, m = 1.0, 0.2, 0.05, 0.5, 0.1, 40_000
    pf = ParticleFilter(1, m, np.random.default_rng(1), backend=backend)
    pf.initialize(np.zeros((1, 3)), np.zeros(3))
    pf.predict(BicycleModel(wheelbase), np.array([[speed, 0.0]]), np.array([[speed_std, steer_std]]), dt)
    x, theta = pf.particles[0, :, 0], pf.particles[0, :, 2]
    assert np.mean(x) == pytest.approx(speed * dt, rel=1e-2)
    assert np.std(x) == pytest.approx(speed_std * dt, rel=3e-2)
    assert np.std(theta) == pytest.approx(speed * dt * np.tan(steer_std) / wheelbase, rel=3e-2)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_particle_steering_is_clipped_like_the_true_one(backend: str) -> None:
    wheelbase, dt, limit = 0.5, 0.1, 0.5
    pf = ParticleFilter(1, 2000, np.random.default_rng(2), backend=backend)
    pf.initialize(np.zeros((1, 3)), np.zeros(3))
    controls, std = np.array([[1.0, limit]]), np.array([[0.0, 0.2]])
    pf.predict(BicycleModel(wheelbase), controls, std, dt, second_limit=limit)
    turn = pf.particles[0, :, 2]
    assert turn.max() <= dt * np.tan(limit) / wheelbase + 1e-12
    pf.initialize(np.zeros((1, 3)), np.zeros(3))
    pf.predict(BicycleModel(wheelbase), controls, std, dt)
    assert pf.particles[0, :, 2].max() > dt * np.tan(limit) / wheelbase + 1e-3  # without the limit they turn further


@pytest.mark.skipif(not kernels.AVAILABLE, reason="numba kernels")
@pytest.mark.parametrize("shape", [(3, 1024, 2), (5, 7), (4, 256, 3)])
def test_compiled_normal_draws_are_numpys_stream(shape: tuple[int, ...]) -> None:
    # Large draws go through numba's generator, small ones through NumPy's: both give rng.standard_normal's numbers.
    assert (np.prod(shape) >= resample_kernels.FILL_MIN_DRAWS) == (shape[0] != 5)
    ours, theirs = np.random.default_rng(3), np.random.default_rng(3)
    for _ in range(3):
        drawn = resample_kernels.standard_normal(ours, np.empty(shape))
        np.testing.assert_array_equal(drawn, theirs.standard_normal(shape))
    assert ours.random() == theirs.random()  # both generators left in the same state
    with pytest.raises(ValueError, match="contiguous"):  # as NumPy's out=, never a silent fill of a copy
        resample_kernels.standard_normal(ours, np.zeros((4096, 2))[:, 0])


@pytest.mark.skipif(not kernels.AVAILABLE, reason="numba kernels")
def test_normal_blocks_of_many_generators_are_each_generators_stream() -> None:
    # Generator g fills its rows of the first block, then of the second: rng.standard_normal(out=...) on each,
    # in that order (values and the generators' states after), across a million draws (the ziggurat's tails).
    # PCG64s are stepped inline (their 128-bit words), other bit generators through their own functions.
    bounds = np.array([0, 2, 2, 5, 6, 7])
    first, second = np.empty((7, 200_000)), np.empty((7, 7))

    def generators() -> list[np.random.Generator]:
        return [np.random.default_rng(seed) for seed in range(3)] + [np.random.Generator(np.random.MT19937(3)),
                                                                     np.random.Generator(np.random.PCG64DXSM(4))]

    ours, theirs = generators(), generators()
    for rng in (ours[0], theirs[0]):
        rng.integers(0, 10, dtype=np.uint32)  # a buffered 32-bit half that next_uint64 does not touch
    inline = resample_kernels.handles_for(ours)[:, 3] != 0
    assert inline.tolist() == [True, True, True, False, False]
    resample_kernels.fill_normal_blocks(resample_kernels.handles_for(ours), bounds, first, second)
    for g, rng in enumerate(theirs):
        part = slice(bounds[g], bounds[g + 1])
        np.testing.assert_array_equal(first[part], rng.standard_normal((bounds[g + 1] - bounds[g], 200_000)))
        np.testing.assert_array_equal(second[part], rng.standard_normal((bounds[g + 1] - bounds[g], 7)))
    assert [rng.random() for rng in ours] == [rng.random() for rng in theirs]
    assert [rng.integers(0, 2**31, dtype=np.uint32) for rng in ours] == [rng.integers(0, 2**31, dtype=np.uint32)
                                                                        for rng in theirs]
    assert resample_kernels.handles_for(ours) is resample_kernels.handles_for(list(ours))  # kept per generators
    with pytest.raises(ValueError, match="C-contiguous"):  # never a silent fill of a copy
        resample_kernels.fill_normal_blocks(resample_kernels.handles_for(ours), bounds, np.zeros((6, 8))[:, ::2])
    with pytest.raises(ValueError, match="one entry per generator"):
        resample_kernels.fill_normal_blocks(resample_kernels.handles_for(ours), bounds[:-1], first)


@pytest.mark.skipif(not kernels.AVAILABLE, reason="numba kernels")
def test_uniform_blocks_of_many_generators_are_each_generators_random_draws() -> None:
    # The resampling offsets of many envs in one call: generator g's entries are rng.random(k), and its state after.
    bounds = np.array([0, 3, 3, 4, 9])
    ours = [np.random.default_rng(seed) for seed in range(3)] + [np.random.Generator(np.random.MT19937(3))]
    theirs = [np.random.default_rng(seed) for seed in range(3)] + [np.random.Generator(np.random.MT19937(3))]
    out = np.full(9, np.nan)
    resample_kernels.fill_uniform_blocks(resample_kernels.handles_for(ours), bounds, out)
    expected = np.concatenate([rng.random((bounds[g + 1] - bounds[g], 1))[:, 0] for g, rng in enumerate(theirs)])
    np.testing.assert_array_equal(out, expected)
    assert [rng.standard_normal() for rng in ours] == [rng.standard_normal() for rng in theirs]
    with pytest.raises(ValueError, match="C-contiguous 1-d float64"):
        resample_kernels.fill_uniform_blocks(resample_kernels.handles_for(ours), bounds, np.zeros((9, 1)))
    with pytest.raises(ValueError, match="one entry per generator"):
        resample_kernels.fill_uniform_blocks(resample_kernels.handles_for(ours), bounds[:-1], out)


@pytest.mark.skipif(not kernels.AVAILABLE, reason="numba kernels")
@pytest.mark.parametrize("threaded", [False, True])
def test_predict_kernel_folds_speed_scales_as_fold_speed_scale(threaded: bool) -> None:
    # The kernel adds (s - 1) v / std to each speed draw itself; the reference folds the draws first.
    from coopnav_env.filter.particle_filter import NO_SPEED_SCALE, fold_speed_scale, speed_scale_gain

    rng = np.random.default_rng(4)
    rows = 24 if threaded else 3
    particles = rng.normal(size=(rows, 1024, 3))
    controls = rng.uniform(-1.0, 1.0, (rows, 2))
    controls[0, 0] = 0.0  # a robot at rest: no displacement to scale
    control_std = np.abs(controls) * 0.1 + np.array([0.0, 0.05])
    noise, scale = rng.standard_normal((rows, 1024, 2)), 1.0 + 0.02 * rng.standard_normal((rows, 1024))
    kernel = kernels.predict_parallel if threaded else kernels.predict
    fused, reference = particles.copy(), particles.copy()
    kernel(fused, controls, control_std, noise, scale, speed_scale_gain(controls, control_std), 0, 0.3, 0.1, 0.5)
    folded = noise.copy()
    fold_speed_scale(folded, scale, controls, control_std)
    kernel(reference, controls, control_std, folded, NO_SPEED_SCALE, np.zeros(rows), 0, 0.3, 0.1, 0.5)
    np.testing.assert_array_equal(fused, reference)
    assert not np.array_equal(folded, noise)  # the scales did change the draws


@pytest.mark.skipif(not kernels.AVAILABLE, reason="numba kernels")
@pytest.mark.parametrize("threaded", [False, True])
def test_row_predict_is_the_one_particle_arc_bit_for_bit(threaded: bool) -> None:
    # The row kernel takes every particle's sin(h)/h from its series first and recomputes it exactly only where
    # |h| >= 0.05: each particle must still get the one-particle step's bits, in both regimes.
    from coopnav_env.filter.particle_filter import NO_SPEED_SCALE

    rng = np.random.default_rng(8)
    rows, m_count, wheelbase, dt, limit = 24 if threaded else 4, 64, 0.5, 0.1, 0.5
    particles = rng.uniform(-2.0, 2.0, (rows, m_count, 3))
    controls = np.column_stack([rng.uniform(-1.2, 1.2, rows), rng.uniform(-0.6, 0.6, rows)])
    control_std = np.tile([0.05, 0.03], (rows, 1))
    noise = 3.0 * rng.standard_normal((rows, m_count, 2))
    expected = particles.copy()
    halves = []
    for b in range(rows):
        for m in range(m_count):
            speed = controls[b, 0] + control_std[b, 0] * noise[b, m, 0]
            second = controls[b, 1] + control_std[b, 1] * noise[b, m, 1]
            halves.append(0.5 * speed * np.tan(np.clip(second, -limit, limit)) / wheelbase * dt)
            kernels._advance(expected, b, m, speed, second, kernels.YAW_FROM_STEERING, wheelbase, dt, limit)
    kernel = kernels.predict_parallel if threaded else kernels.predict
    kernel(particles, controls, control_std, noise, NO_SPEED_SCALE, np.zeros(rows), kernels.YAW_FROM_STEERING, wheelbase,
           dt, limit)  # fmt: skip
    np.testing.assert_array_equal(particles, expected)
    wide = np.abs(halves) >= 0.05
    assert 0.05 < wide.mean() < 0.95  # both regimes are exercised


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_roughening_with_shrinkage_keeps_the_clouds_covariance(backend: str) -> None:
    # Liu and West: shrinking towards the mean by a = sqrt(1 - (scale h)^2) before the jitter keeps the cloud's
    # mean and covariance; without it, k roughenings inflate the covariance by (1 + (scale h)^2)^k.
    spreads = {}
    for shrinkage in (False, True):
        pf = ParticleFilter(1, 4000, np.random.default_rng(7), backend=backend)
        pf.roughening_shrinkage = shrinkage
        pf.initialize(np.array([[1.0, -2.0, 3.0]]), np.array([0.3, 0.1, 0.05]))  # heading near +pi: the wrap
        centre = np.array([1.0, -2.0, 3.0])
        start = pf.particles[0] - centre
        start[:, 2] = wrap_angle(start[:, 2])
        for _ in range(20):
            pf.roughen(np.array([True]), 1.0, np.zeros(3))
        offset = pf.particles[0] - centre
        offset[:, 2] = wrap_angle(offset[:, 2])
        spreads[shrinkage] = offset.std(axis=0) / start.std(axis=0)
        np.testing.assert_allclose(offset.mean(axis=0), 0.0, atol=0.02)
    h = regularization_bandwidth(4000)
    np.testing.assert_allclose(spreads[False], np.sqrt((1 + h**2) ** 20), rtol=0.05)
    np.testing.assert_allclose(spreads[True], 1.0, rtol=0.05)


def test_shrinkage_in_the_kernel_equals_the_numpy_jitter_and_the_default_is_without_it() -> None:
    clouds = np.random.default_rng(8).normal(size=(2, 500, 3)) * np.array([0.2, 0.4, 0.5])
    clouds[..., 2] = wrap_angle(clouds[..., 2] - np.pi)
    results = []
    for backend in ("numpy", "numba"):
        pf = ParticleFilter(2, 500, np.random.default_rng(9), backend=backend)
        assert not pf.roughening_shrinkage and pf.roughening_shrink(0.5) == 1.0
        pf.roughening_shrinkage = True
        assert pf.roughening_shrink(0.5) == pytest.approx(np.sqrt(1 - (0.5 * regularization_bandwidth(500)) ** 2))
        pf.particles[:] = clouds
        pf.roughen(np.array([True, True]), 0.5, np.array([0.01, 0.01, 0.005]))
        results.append(pf.particles.copy())
    difference = results[0] - results[1]
    difference[..., 2] = wrap_angle(difference[..., 2])
    np.testing.assert_allclose(difference, 0.0, atol=1e-12)


@pytest.mark.skipif(not kernels.AVAILABLE, reason="the compiled jitter needs numba")
@pytest.mark.parametrize("shrink", [1.0, 0.93])
@pytest.mark.parametrize("n_particles", [300, 1024])
def test_the_compiled_constant_jitter_is_the_numpy_expression_bit_for_bit(shrink: float, n_particles: int) -> None:
    from coopnav_env.filter.particle_filter import jitter_particle_constants

    rng = np.random.default_rng(n_particles)
    constants = 1.0 + 0.05 * rng.standard_normal((5, n_particles))
    constants[3] = 1.02  # a collapsed row: the floor of a tenth of the prior std takes over
    rows, prior_std = np.array([0, 3, 4]), np.array([0.05, 0.04, 0.2])
    draws = rng.standard_normal((3, n_particles))
    chosen = constants[rows]  # the numpy expression, operation by operation
    spread = np.maximum(chosen.std(axis=1, keepdims=True), 0.1 * prior_std[:, None])
    bandwidth = 0.4 * regularization_bandwidth(n_particles)
    if shrink < 1.0:
        centre = chosen.mean(axis=1, keepdims=True)
        chosen = centre + shrink * (chosen - centre)
    expected = constants.copy()
    expected[rows] = chosen + bandwidth * spread * draws
    jitter_particle_constants(constants, rows, 0.4, prior_std, draws, shrink)
    assert np.array_equal(constants, expected)


@pytest.mark.skipif(not kernels.AVAILABLE, reason="the compiled resampling needs numba")
def test_finishing_a_resampling_is_the_numpy_steps_bit_for_bit() -> None:
    rng = np.random.default_rng(8)
    n_rows, m = 4, 512
    particles, speed_scale = rng.standard_normal((n_rows, m, 3)), 1.0 + 0.1 * rng.standard_normal((n_rows, m))
    log_weights = np.log(rng.dirichlet(np.ones(m), n_rows))
    weights, ess = np.exp(log_weights), effective_sample_size(np.exp(log_weights))
    rows, indexes = np.array([1, 3]), rng.integers(0, m, (2, m))
    expected = [array.copy() for array in (particles, speed_scale, log_weights, weights, ess)]
    expected[0][rows] = np.take_along_axis(particles[rows], indexes[..., None], axis=1)
    expected[1][rows] = np.take_along_axis(speed_scale[rows], indexes, axis=1)
    expected[2][rows] = -np.log(m)
    expected[3][rows] = np.exp(expected[2][rows])
    expected[4][rows] = effective_sample_size(expected[3][rows])
    log_uniform, uniform, _, _ = ParticleFilter(n_rows, m, np.random.default_rng(0)).roughening(0.0, np.zeros(3))
    resample_kernels.finish_resampling(particles, log_weights, weights, ess, speed_scale, rows, indexes, log_uniform, uniform)
    for got, want in zip((particles, speed_scale, log_weights, weights, ess), expected, strict=True):
        assert np.array_equal(got, want)
