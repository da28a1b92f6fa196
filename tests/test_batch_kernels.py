"""The batched measurement stage (filter.batch_kernels via FilterBank) has the per-env reference's bits."""

from __future__ import annotations

import numpy as np
import pytest

import coopnav_env
from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.filter import batch_kernels, kernels, tempering
from coopnav_env.filter.filter_bank import FilterBank
from coopnav_env.filter.localization import CooperativeLocalizer
from coopnav_env.filter.particle_filter import ParticleFilter

pytestmark = pytest.mark.skipif(not NUMBA_AVAILABLE, reason="the batched stage runs numba kernels")

# Every robot fuses beacon and teammate terms; "adaptive" intersects once beliefs share information,
# injection draws after roughening: all phases of CooperativeLocalizer.step run. 256 particles x 3
# robots x 24 envs crosses PARALLEL_MIN_PARTICLES, so the threaded kernels run too. A full-circle
# scanner: the robots start side by side, outside each other's front and rear sectors.
CONFIG = {
    "n_robots": 3, "max_cycles": 40, "sensors": {"n_rays": 8, "full_circle": True},
    "filter": {"n_particles": 256, "fusion": "all", "teammate_combination": "adaptive", "injection": True,
               "injection_trigger": "likelihood"},
}  # fmt: skip


# Four robots in a square that drive apart: every robot always intersects (up to three teammates, a
# round each), and the envs' round counts differ within a step.
SQUARE = {
    "n_robots": 4, "max_cycles": 40, "start_poses": [[5.0, 5.0, 0.0], [6.5, 5.0, 1.5], [5.0, 6.5, -1.5], [6.5, 6.5, 3.0]],
    "sensors": {"n_rays": 8, "full_circle": True, "range_max_m": 3.0},
    "filter": {"n_particles": 256, "fusion": "all", "teammate_combination": "intersection", "injection": True,
               "injection_trigger": "likelihood"},
}  # fmt: skip


def run(
    n_envs: int, steps: int, batched: bool, monkeypatch: pytest.MonkeyPatch, config: dict = CONFIG, slowest: float = -0.3,
    standing: bool = False,
) -> list[np.ndarray]:
    if not batched:  # the engine then evaluates and updates env by env, through the localizer's own phases
        monkeypatch.setattr(FilterBank, "can_batch", lambda self, filters: False)
    env = coopnav_env.vector_env(n_envs, **config)
    env.reset(seed=11)
    # Slow, converging drives (by default): the robots stay in each other's range and see each other often.
    actions = np.random.default_rng(2).uniform(slowest, 0.6, (steps, n_envs, config["n_robots"], 2))
    if standing:  # robot 1 stands: its teammates fuse it through anchor sessions
        actions[:, :, 1, 0] = 0.0
    out = []
    teammate_terms = 0
    for t in range(steps):
        obs, reward, _, _, infos = env.step(actions[t])
        teammate_terms += int(infos["teammate_terms"].sum())
        out += [obs, reward, infos["estimate"], infos["covariance"], infos["ess"], infos["injected"]]
    monkeypatch.undo()
    assert teammate_terms > 0, "the run must exercise teammate terms"
    return out


# The sensors' own sigma against 256 particles: the likelihood is tempered in most updates.
TEMPERED = {"range_sigma_m": 0.05, "bearing_sigma_rad": 0.02, "tempering_min_ess": 0.5}  # the consistent preset's
UNTEMPERED = {"range_sigma_m": 0.1, "bearing_sigma_rad": 0.04, "tempering_min_ess": 0.0}  # the preset until round 16


def count_tempered(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Spy on filter.tempering's kernel: appends, per call, how many rows got an exponent below 1."""
    counts: list[int] = []
    kernel = tempering._temper_kernel

    def spy(*args: np.ndarray) -> None:
        kernel(*args)
        counts.append(int((args[-1] < 1).sum()))  # the exponents it wrote

    monkeypatch.setattr(tempering, "_temper_kernel", spy)
    return counts


@pytest.mark.parametrize(
    "injection, tempered, combination",
    [(True, False, "adaptive"), (False, False, "adaptive"), (False, True, "adaptive"), (False, True, "session")],
)
def test_batched_stage_equals_the_per_env_reference_bitwise(
    monkeypatch: pytest.MonkeyPatch, injection: bool, tempered: bool, combination: str
) -> None:
    # Without injection the batched estimate reuses the update's weights and ESS (FilterBank.weights_after_update)
    # where the reference computes them afresh: the same bits. "session": a standing robot's anchor sessions,
    # whose increments are exempt from tempering.
    n_envs = 24
    assert n_envs * 3 * 256 >= kernels.PARALLEL_MIN_PARTICLES
    standing = combination == "session"  # a standing robot that is not updated keeps its belief: sessions open on it
    config = {**CONFIG, "filter": {**CONFIG["filter"], "injection": injection, "teammate_combination": combination,
                                   "update_only_when_moving": standing, **(TEMPERED if tempered else UNTEMPERED)}}  # fmt: skip
    sessions: list[int] = []
    if standing:
        session_log_likelihood = CooperativeLocalizer.session_log_likelihood

        def spy(self: CooperativeLocalizer, *args: object) -> np.ndarray:
            sessions.append(1)
            return session_log_likelihood(self, *args)  # type: ignore[arg-type]

        monkeypatch.setattr(CooperativeLocalizer, "session_log_likelihood", spy)
    batched_counts = count_tempered(monkeypatch)  # run() undoes the spy with its own patch
    batched = run(n_envs, 60, True, monkeypatch, config, standing=standing)
    assert (len(sessions) > 100) if standing else not sessions, len(sessions)
    reference_counts = count_tempered(monkeypatch)
    reference = run(n_envs, 60, False, monkeypatch, config, standing=standing)
    if tempered:
        assert sum(batched_counts) > 100 and sum(reference_counts) == sum(batched_counts)
    else:
        assert not batched_counts and not reference_counts
    for k, (a, b) in enumerate(zip(batched, reference, strict=True)):
        np.testing.assert_array_equal(a, b, err_msg=f"output {k % 6} of step {k // 6}")


@pytest.mark.parametrize("tempered", [False, True])
def test_batched_intersection_equals_the_per_env_reference_bitwise(monkeypatch: pytest.MonkeyPatch, tempered: bool) -> None:
    # FilterBank.intersect runs every env's round r in one call (16 x 4 x 256 particles: a full round threads);
    # the reference is each localizer's own _intersect.
    # Tempered: the beacon's products are, the intersection rounds are not (their widening made room for the whole
    # likelihood; tempering it would leave the cloud widened, and it grew without bound on the far loop).
    rounds: list[list[int]] = []
    widened: list[int] = []
    tempered_inside: list[int] = []
    intersect, own_intersect = FilterBank.intersect, CooperativeLocalizer._intersect

    def spy(self: FilterBank, filters: list, model: object, env_rounds: list) -> None:
        rounds.append([len(each) for each in env_rounds])
        before, calls = self.particles.copy(), len(counts)
        intersect(self, filters, model, env_rounds)  # type: ignore[arg-type]
        widened.append(int((self.particles != before).any(axis=(1, 2)).sum()))
        tempered_inside.append(len(counts) - calls)

    def own_spy(self: CooperativeLocalizer, *args: object) -> None:
        calls = len(counts)
        own_intersect(self, *args)  # type: ignore[arg-type]
        tempered_inside.append(len(counts) - calls)

    config = {**SQUARE, "filter": {**SQUARE["filter"], **(TEMPERED if tempered else UNTEMPERED)}}
    monkeypatch.setattr(FilterBank, "intersect", spy)
    counts = batched_counts = count_tempered(monkeypatch)
    batched = run(16, 60, True, monkeypatch, config, slowest=-1.0)
    counts_of_rounds = np.array(rounds)
    assert counts_of_rounds.max() == 3 and sum(len(set(step)) > 1 for step in counts_of_rounds) >= 5, (
        "envs must differ in round counts"
    )
    assert sum(widened) >= 100, "the rounds must widen and reweight particles"
    batched_rounds = len(tempered_inside)
    monkeypatch.setattr(CooperativeLocalizer, "_intersect", own_spy)
    counts = reference_counts = count_tempered(monkeypatch)
    reference = run(16, 60, False, monkeypatch, config, slowest=-1.0)
    assert sum(reference_counts) == sum(batched_counts) and (sum(batched_counts) > 100) == tempered
    assert len(tempered_inside) > batched_rounds > 0 and not any(tempered_inside)
    for k, (a, b) in enumerate(zip(batched, reference, strict=True)):
        np.testing.assert_array_equal(a, b, err_msg=f"output {k % 6} of step {k // 6}")


def test_row_log_likelihood_sums_groups_and_pairs_per_row() -> None:
    rng = np.random.default_rng(0)
    particles = rng.normal(size=(4, 50, 3))
    # Row 1: a teammate pair (same anchor, both directions), then one beacon term; row 3: one beacon term.
    rows = np.array([1, 3])
    starts = np.array([0, 3, 4])
    splits = np.array([2, 3])
    anchors = np.array([[1.0, 2.0, 0.3], [1.0, 2.0, 0.3], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    observes = np.array([True, False, True, False])
    ranges = np.array([2.0, 2.1, 1.5, 0.8])
    bearings = np.array([0.4, -2.0, 0.1, 1.0])
    extra = np.zeros(4)
    model = coopnav_env.filter.likelihood.MeasurementModel(range_sigma_m=0.2, bearing_sigma_rad=0.1)
    params, kind = batch_kernels.kernel_parameters(model)
    pair_next = np.array([True, False, False, False])
    out = np.zeros((4, 50))
    batch_kernels.row_log_likelihood(particles, rows, starts, splits, anchors, observes, ranges, bearings, extra, extra,
                                     params, kind, pair_next, out)  # fmt: skip
    from coopnav_env.filter.likelihood import term_log_likelihood

    each = term_log_likelihood(model, particles[[1, 1, 1, 3]], anchors, observes, ranges, bearings)
    np.testing.assert_allclose(out[1], (each[0] + each[1]) + each[2], rtol=1e-12)
    np.testing.assert_allclose(out[3], each[3], rtol=1e-12)
    assert not out[[0, 2]].any()  # rows without terms are left alone


def test_serial_and_threaded_builds_keep_their_own_cache_files() -> None:
    # numba names cache files by function, not by compile options: a shared file makes the serial
    # dispatcher load the threaded build (threads on every small call).
    from coopnav_env.filter import kernels
    from coopnav_env.sim import ray_kernel

    pairs = [
        (batch_kernels._row_log_likelihood_serial, batch_kernels._row_log_likelihood_parallel),
        (batch_kernels._add_and_normalize_rows_serial, batch_kernels._add_and_normalize_rows_parallel),
        (ray_kernel.serial_kernel, ray_kernel.parallel_kernel),
        (kernels.predict, kernels.predict_parallel),
        (kernels.weighted_pose_mean, kernels.weighted_pose_mean_parallel),
    ]
    for serial, threaded in pairs:
        names = [getattr(getattr(d._cache, "_cache_file", None), "_index_name", None) for d in (serial, threaded)]
        if None in names:
            pytest.skip("this numba version names its cache files differently")
        assert names[0] != names[1]


def _reference_row_log_likelihood(particles, rows, starts, splits, anchors, observes, ranges, bearings, extra_r, extra_b,
                                  params, kind, pair_next, out):  # fmt: skip
    # The particle-major kernel the term-major one replaced, term by term through kernels._term_value (numba),
    # with the kernels' atan2 (fast_math's, not libm's).
    import math

    from coopnav_env.filter import fast_math

    sigma_r, sigma_b = params[0], params[1]
    var_r = sigma_r * sigma_r + extra_r
    var_b = sigma_b * sigma_b + extra_b
    norm = np.array([-0.5 * (math.log(a) + math.log(b)) - kernels._LOG_2PI for a, b in zip(var_r, var_b)])

    def group(px: float, py: float, pt: float, k: int, end: int) -> float:
        total = 0.0
        while k < end:
            pair = k + 1 < end and pair_next[k]
            dx, dy = anchors[k, 0] - px, anchors[k, 1] - py
            direction, distance = fast_math.atan2(dy, dx), math.sqrt(dx * dx + dy * dy)
            value = 0.0
            for j in (k, k + 1) if pair else (k,):
                bearing = direction - pt if observes[j] else direction + math.pi - anchors[j, 2]
                term = kernels._term_value(ranges[j] - distance, kernels._wrap(bearings[j] - bearing), var_r[j], var_b[j],
                                           norm[j], params, kind)  # fmt: skip
                value = term if j == k else value + term
            total += value
            k += 2 if pair else 1
        return total

    for r, b in enumerate(rows):
        for m in range(particles.shape[1]):
            px, py, pt = particles[b, m]
            out[b, m] = (0.0 + group(px, py, pt, starts[r], splits[r])) + group(px, py, pt, splits[r], starts[r + 1])


@pytest.mark.parametrize("kind", ["gaussian", "paper", "outliers"])
def test_term_major_likelihood_has_the_particle_major_bits(kind: str) -> None:
    # Headings and measured bearings far outside [-pi, pi) reach _wrap's fmod path as well as its selects.
    rng = np.random.default_rng(1)
    particles = rng.normal(0.0, 3.0, size=(5, 300, 3))
    particles[..., 2] = rng.uniform(-9.0, 9.0, size=(5, 300))
    rows, starts, splits = np.array([0, 2, 4]), np.array([0, 3, 5, 9]), np.array([2, 3, 7])
    anchors = rng.normal(0.0, 3.0, size=(9, 3))
    pair_next = np.array([True, False, False, True, False, True, False, False, False])
    anchors[1], anchors[4], anchors[6] = anchors[0], anchors[3], anchors[5]
    observes = np.array([True, False, True, False, True, True, False, True, False])
    ranges, bearings = rng.uniform(0.0, 5.0, 9), rng.uniform(-8.0, 8.0, 9)
    extra_r, extra_b = rng.uniform(0.0, 0.1, 9), rng.uniform(0.0, 0.01, 9)
    model = coopnav_env.filter.likelihood.MeasurementModel(
        kind="paper" if kind == "paper" else "gaussian", outlier_probability=0.1 if kind == "outliers" else 0.0,
        outlier_range_max_m=8.0,
    )  # fmt: skip
    params, kernel_kind = batch_kernels.kernel_parameters(model)
    out, expected = np.full((5, 300), 7.0), np.full((5, 300), 7.0)
    args = (rows, starts, splits, anchors, observes, ranges, bearings, extra_r, extra_b, params, kernel_kind, pair_next)
    batch_kernels.row_log_likelihood(particles, *args, out)
    _reference_row_log_likelihood(particles, *args, expected)
    np.testing.assert_array_equal(out, expected)
    assert (out[[1, 3]] == 7.0).all()  # rows without terms are left alone


def test_threaded_kernels_leave_no_spinning_worker_behind() -> None:
    # After a threaded kernel, an idle libgomp worker would spin while Python runs the rest of the step.
    import os
    import subprocess
    import sys

    code = (
        "import os, time, numpy as np\n"
        "from coopnav_env.filter import kernels\n"
        "p = np.zeros((32, 1024, 3)); w = np.full((32, 1024), 1 / 1024)\n"
        "kernels.weighted_pose_mean_parallel(p, w, 0.0, np.empty((32, 3)), np.empty((32, 3, 3)))\n"
        "start = time.process_time(); time.sleep(0.3)\n"
        "print(os.environ['OMP_WAIT_POLICY'], time.process_time() - start)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    policy, idle_cpu = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                      check=True).stdout.split()  # fmt: skip
    assert policy == "PASSIVE"
    assert float(idle_cpu) < 1e-3  # libgomp's default spin after a kernel takes ~4 ms of CPU here (0.04 ms passive)
    chosen = subprocess.run([sys.executable, "-c", code], env={**env, "OMP_WAIT_POLICY": "ACTIVE"}, capture_output=True,
                            text=True, check=True).stdout.split()[0]  # fmt: skip
    assert chosen == "ACTIVE"  # the user's choice wins


def test_the_batched_update_refuses_a_nan_likelihood_among_impossible_particles() -> None:
    filters = [ParticleFilter(2, 64, np.random.default_rng(e), backend="numba") for e in range(2)]
    bank = FilterBank(2, 2, 64)
    bank.sync(filters)
    total = np.zeros((4, 64))
    total[1, :5] = -np.inf  # impossible particles are allowed
    bank.update_and_resample(filters, total, np.ones(4, dtype=bool), 0.5, 0.0, np.zeros(3))
    total[3, 7] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        bank.update_and_resample(filters, total, np.ones(4, dtype=bool), 0.5, 0.0, np.zeros(3))


@pytest.mark.parametrize("keys", [[], [4], [0, 0, 1, 3, 3, 3, 7], [2, 2, 2], [0, 1, 2, 3]])
def test_sorted_runs_are_the_numpy_runs(keys: list[int]) -> None:
    # One compiled call for the runs of a nondecreasing key array: bounds, keys and "my successor shares my key".
    array = np.asarray(keys, dtype=np.int64)
    runs = batch_kernels.sorted_runs(array)
    assert runs is not None
    bounds, run_keys, pair_next = runs
    starts = np.flatnonzero(np.concatenate(([True], array[1:] != array[:-1]))) if len(array) else np.zeros(0, np.int64)
    np.testing.assert_array_equal(bounds, np.append(starts, len(array)))
    np.testing.assert_array_equal(run_keys, array[starts])
    np.testing.assert_array_equal(pair_next, np.append(array[:-1] == array[1:], False)[: len(array)])


def test_sorted_runs_refuse_keys_out_of_order() -> None:
    assert batch_kernels.sorted_runs(np.array([0, 2, 1, 3], dtype=np.int64)) is None
