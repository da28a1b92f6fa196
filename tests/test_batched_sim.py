"""The batched simulation: E envs at once equal E single envs bit for bit, for any numba thread count."""

from __future__ import annotations

import importlib.util
import pickle
from pathlib import Path

import numpy as np
import pymunk
import pytest

from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.config import build_config
from coopnav_env.sim.raycast import PARALLEL_MIN_RAYS, RayGeometry, cast_rays_batch
from coopnav_env.sim.sensors import BatchLaserScanner, LaserScanner, detect, detect_batch
from coopnav_env.sim.world import BatchWorld, World, default_start_poses

DATA = Path(__file__).parent / "data"
CROWDED = {"n_robots": 4, "world": {"n_random_obstacles": 12}}


def load_recorder():
    spec = importlib.util.spec_from_file_location("make_sim_trajectory", DATA / "make_sim_trajectory.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_single_env_reproduces_the_trajectory_recorded_before_batching() -> None:
    recorder = load_recorder()
    recorded = np.load(DATA / "sim_trajectory.npz")
    for seed, (name, overrides) in enumerate(recorder.CASES.items()):
        replay = recorder.record(name, overrides, seed)
        assert replay.keys() == {k for k in recorded.files if k.startswith(f"{name}_")}
        for key, value in replay.items():
            if value.dtype.kind == "f":  # NumPy builds' vectorized atan2 may differ in the last ulp
                np.testing.assert_allclose(value, recorded[key], rtol=0, atol=1e-12, err_msg=key)
            else:
                np.testing.assert_array_equal(value, recorded[key], err_msg=key)
    assert recorded["default_collisions"][-1].sum() > 0  # the trajectory does exercise contacts


def drive_inputs(config, n_envs: int, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    shape = (steps, n_envs, config.n_robots)
    return rng.uniform(0.3, 1.0, shape), rng.uniform(-0.5, 0.5, shape)


@pytest.mark.parametrize("overrides", [{}, CROWDED], ids=["default", "crowded"])
def test_batch_of_envs_equals_separate_single_envs_bitwise(overrides: dict) -> None:
    config = build_config(**overrides)
    n_envs, steps = 5, 80
    batch_rngs = [np.random.default_rng([7, e]) for e in range(n_envs)]
    single_rngs = [np.random.default_rng([7, e]) for e in range(n_envs)]
    batch = BatchWorld.build(config, default_start_poses(config), batch_rngs)
    singles = [World(config, default_start_poses(config), rng) for rng in single_rngs]
    assert len(set(batch.los_geometry.n_segments.tolist())) > 1  # envs differ: the padding is exercised
    laser = BatchLaserScanner(config, batch)
    lasers = [LaserScanner(config, w) for w in singles]
    speed, steering = drive_inputs(config, n_envs, steps, seed=1)
    for k in range(steps):
        batch.advance(speed[k], steering[k], config.dt_s)
        poses = batch.robot_poses()
        scans = laser.scan(poses, batch_rngs)
        detections = detect_batch(config, batch, poses, batch_rngs)
        for e, (world, single_laser, rng) in enumerate(zip(singles, lasers, single_rngs)):
            world.advance(speed[k, e], steering[k, e], config.dt_s)
            pose = world.robot_poses()
            np.testing.assert_array_equal(poses[e], pose)
            np.testing.assert_array_equal(scans[e], single_laser.scan(pose, rng))
            d = detect(config, world, pose, rng)
            np.testing.assert_array_equal(detections.visible[e], d.visible)
            np.testing.assert_array_equal(detections.ranges[e], d.ranges)
            np.testing.assert_array_equal(detections.bearings[e], d.bearings)
    np.testing.assert_array_equal(batch.collisions(), np.stack([w.collisions() for w in singles]))
    assert batch.collisions().shape == (n_envs, config.n_robots) and batch.collisions().sum() > 0
    assert detections.visible.any()
    for a, b in zip(batch_rngs, single_rngs):  # every env drew exactly what its single twin drew
        assert a.bit_generator.state == b.bit_generator.state


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba threads")
def test_ray_casts_are_identical_for_one_and_two_threads_and_match_the_numpy_reference() -> None:
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread on this machine")
    config = build_config(**CROWDED)
    rngs = [np.random.default_rng([3, e]) for e in range(16)]
    batch = BatchWorld.build(config, default_start_poses(config), rngs)
    laser = BatchLaserScanner(config, batch)
    poses = batch.robot_poses()
    assert laser._ray_env.size >= PARALLEL_MIN_RAYS  # auto mode takes the threaded kernel with 2 threads
    before = numba.get_num_threads()
    try:
        results = {}
        for threads in (1, 2):
            numba.set_num_threads(threads)
            results[threads] = laser.true_ranges(poses)
            results[(threads, "forced")] = cast_rays_batch(
                np.repeat(poses[..., :2], 64, axis=1).reshape(-1, 2),
                (poses[..., 2:3] + laser.relative_angles).reshape(-1),
                config.sensors.range_max_m,
                laser._ray_env,
                laser.geometry,
                laser._segment_mask,
                laser._ray_group,
                parallel=True,
            )
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(results[1], results[2])
    np.testing.assert_array_equal(results[(1, "forced")], results[(2, "forced")])
    np.testing.assert_array_equal(results[(2, "forced")], results[2].reshape(-1))
    reference = BatchLaserScanner(build_config(**CROWDED, backend="numpy"), batch).true_ranges(poses)
    np.testing.assert_allclose(results[1], reference, rtol=0, atol=1e-9)
    assert (results[1] < config.sensors.range_max_m).mean() > 0.05  # rays do hit things


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="the culling is the compiled kernel's")
@pytest.mark.parametrize("half_width", [0.3, np.pi / 3, np.pi / 2 - 1e-9])
def test_sector_culling_changes_no_range(half_width: float) -> None:
    # Groups of rays fanning out from their centre over [facing - half_width, facing + half_width], the edges
    # included, among shapes all around: dropping the shapes outside the wedge leaves every range's bits.
    rng = np.random.default_rng(11)
    n_groups, per_group = 40, 33
    starts = rng.uniform(-6, 6, (60, 2))
    segments = np.hstack([starts, starts + rng.uniform(-2, 2, (60, 2))])
    circles = np.column_stack([rng.uniform(-6, 6, (30, 2)), rng.uniform(0.05, 0.8, 30)])
    geometry = RayGeometry.stack([segments], [circles])
    centres = rng.uniform(-3, 3, (n_groups, 2))
    facing = rng.uniform(-np.pi, np.pi, n_groups)
    fan = np.linspace(-half_width, half_width, per_group)
    angles = (facing[:, None] + fan).reshape(-1)
    origins = np.repeat(centres, per_group, axis=0)
    group = np.repeat(np.arange(n_groups), per_group)
    mask = np.ones((n_groups, len(segments)), dtype=bool)
    rays = (origins, angles, 5.0, np.zeros(len(angles), dtype=np.int64), geometry, mask, group)
    plain = cast_rays_batch(*rays)
    culled = cast_rays_batch(*rays, group_center=centres, group_reach=5.0, group_facing=facing, half_width=half_width)
    np.testing.assert_array_equal(culled, plain)
    assert 0.2 < (plain < 5.0).mean() < 0.95  # rays hit things, and miss others
    np.testing.assert_allclose(plain, cast_rays_batch(*rays, backend="numpy"), rtol=0, atol=1e-9)
    # The kernel sorts rays by group: groups interleaved in any order give each ray the same bits.
    shuffle = rng.permutation(len(angles))
    shuffled = cast_rays_batch(origins[shuffle], angles[shuffle], 5.0, rays[3], geometry, mask, group[shuffle],
                               group_center=centres, group_reach=5.0, group_facing=facing, half_width=half_width)
    np.testing.assert_array_equal(shuffled, culled[shuffle])
    with pytest.raises(ValueError, match="group_facing needs group_center"):
        cast_rays_batch(*rays, group_facing=facing, half_width=half_width)


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="the compiled physics loop needs numba")
def test_the_compiled_physics_loop_is_the_python_loop_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    from coopnav_env.sim import bodies

    config = build_config(**CROWDED)

    def drive(compiled: bool) -> tuple[np.ndarray, np.ndarray]:
        if not compiled:
            monkeypatch.setattr(bodies, "advance_spaces", None)
            monkeypatch.setattr(bodies, "read_spaces", None)
        batch = BatchWorld.build(config, default_start_poses(config), [np.random.default_rng([5, e]) for e in range(6)])
        rng = np.random.default_rng(1)
        trail = []
        for _ in range(120):  # fast enough to crash into walls, obstacles and each other
            batch.advance(rng.uniform(-2.0, 3.0, (6, 4)), rng.uniform(-0.6, 0.6, (6, 4)), config.dt_s)
            trail.append(batch.robot_poses())
        monkeypatch.undo()
        return np.array(trail), batch.collisions()

    compiled, python = drive(True), drive(False)
    np.testing.assert_array_equal(compiled[0], python[0])
    np.testing.assert_array_equal(compiled[1], python[1])
    assert compiled[1].sum() > 0  # the contacts were part of it


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_padded_geometry_is_ignored(backend: str) -> None:
    # Env 1 has no circles; its padding row (a zero-radius circle at the origin) must not stop a ray from (0, 0).
    geometry = RayGeometry.stack(
        [np.array([[5.0, -1.0, 5.0, 1.0]]), np.zeros((0, 4))],
        [np.array([[2.0, 3.0, 0.5], [4.0, 4.0, 1.0]]), np.zeros((0, 3))],
    )
    assert geometry.circles.shape == (2, 2, 3) and geometry.n_circles.tolist() == [2, 0]
    origins = np.zeros((4, 2))
    angles = np.array([0.0, np.arctan2(3.0, 2.0), 0.0, np.arctan2(3.0, 2.0)])
    env = np.array([0, 0, 1, 1])
    ranges = cast_rays_batch(origins, angles, 10.0, env, geometry, backend=backend)
    np.testing.assert_allclose(ranges, [5.0, np.hypot(2.0, 3.0) - 0.5, 10.0, 10.0])


def test_advance_writes_no_body_attributes(monkeypatch: pytest.MonkeyPatch) -> None:
    writes = []
    for name in ("velocity", "angular_velocity", "position", "angle"):
        prop = getattr(pymunk.Body, name)
        monkeypatch.setattr(pymunk.Body, name, property(prop.fget, lambda b, v, n=name, s=prop.fset: (writes.append(n), s(b, v))))
    config = build_config()
    batch = BatchWorld.build(config, default_start_poses(config), [np.random.default_rng(e) for e in range(3)])
    writes.clear()  # building sets the start poses
    batch.advance(np.full((3, 3), 0.5), np.zeros((3, 3)), config.dt_s)
    assert writes == []
    assert np.all(batch.robot_poses()[..., 0] > default_start_poses(config)[:, 0])  # yet the robots moved


def test_batch_world_rejects_bad_input() -> None:
    config = build_config()
    with pytest.raises(ValueError, match="at least one world"):
        BatchWorld([])
    other = build_config(n_robots=2)
    worlds = [World(c, default_start_poses(c), np.random.default_rng(0)) for c in (config, other)]
    with pytest.raises(ValueError, match="share one EnvConfig"):
        BatchWorld(worlds)
    batch = BatchWorld(worlds[:1])
    with pytest.raises(ValueError, match=r"shape \(n_envs, n_robots\) = \(1, 3\)"):
        batch.advance(np.zeros((2, 3)), np.zeros((2, 3)), 0.1)
    with pytest.raises(ValueError, match="both or neither"):
        cast_rays_batch(np.zeros((1, 2)), np.zeros(1), 1.0, np.zeros(1, np.int64), batch.los_geometry, np.ones((1, 4), bool))
    with pytest.raises(ValueError, match="both or neither"):
        cast_rays_batch(np.zeros((1, 2)), np.zeros(1), 1.0, np.zeros(1, np.int64), batch.los_geometry, group_reach=np.ones(1))


def test_a_pickled_world_continues_bitwise() -> None:
    config = build_config()
    world = World(config, default_start_poses(config), np.random.default_rng(2))
    speed, steering = drive_inputs(config, 1, 30, seed=2)
    for k in range(10):
        world.advance(speed[k, 0], steering[k, 0], config.dt_s)
    clone = pickle.loads(pickle.dumps(world))
    for k in range(10, 30):
        world.advance(speed[k, 0], steering[k, 0], config.dt_s)
        clone.advance(speed[k, 0], steering[k, 0], config.dt_s)
    np.testing.assert_array_equal(world.robot_poses(), clone.robot_poses())
    np.testing.assert_array_equal(world.collisions(), clone.collisions())


def test_box_segment_kernel_equals_the_numpy_formula_bitwise() -> None:
    config = build_config()
    world = World(config, default_start_poses(config), np.random.default_rng(0))
    rng = np.random.default_rng(5)
    poses = np.concatenate([rng.uniform(0, 30, (4, 3, 2)), rng.uniform(-10, 10, (4, 3, 1))], axis=2)
    out = np.full((4, 20, 4), np.nan)
    world.write_box_segments(poses, out[:, 2:14])  # a strided slot, as in the laser's geometry
    np.testing.assert_array_equal(out[:, 2:14], world.robot_box_segments(poses))
    assert np.isnan(out[:, :2]).all() and np.isnan(out[:, 14:]).all()


def test_replacing_one_env_resets_it_and_leaves_the_others_running() -> None:
    config = build_config(**CROWDED)
    seeds = [[11, e] for e in range(3)]
    batch_rngs = [np.random.default_rng(s) for s in seeds]
    batch = BatchWorld.build(config, default_start_poses(config), batch_rngs)
    laser = BatchLaserScanner(config, batch)
    single_rngs = [np.random.default_rng(s) for s in seeds]
    singles = [World(config, default_start_poses(config), r) for r in single_rngs]
    speed, steering = drive_inputs(config, 3, 20, seed=3)
    for k in range(20):
        if k == 10:  # env 1 starts a new episode from a new generator
            batch_rngs[1] = np.random.default_rng(99)
            single_rngs[1] = np.random.default_rng(99)
            batch.replace(1, World(config, default_start_poses(config), batch_rngs[1]))
            singles[1] = World(config, default_start_poses(config), single_rngs[1])
        batch.advance(speed[k], steering[k], config.dt_s)
        poses = batch.robot_poses()
        scans = laser.scan(poses, batch_rngs)
        detections = detect_batch(config, batch, poses, batch_rngs)
        for e, world in enumerate(singles):
            world.advance(speed[k, e], steering[k, e], config.dt_s)
            np.testing.assert_array_equal(poses[e], world.robot_poses())
            np.testing.assert_array_equal(scans[e], LaserScanner(config, world).scan(world.robot_poses(), single_rngs[e]))
            d = detect(config, world, world.robot_poses(), single_rngs[e])
            np.testing.assert_array_equal(detections.bearings[e], d.bearings)
    assert batch.worlds[1].obstacles == singles[1].obstacles != singles[0].obstacles
    with pytest.raises(ValueError, match="out of range"):
        batch.replace(3, singles[0])


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="numba kernels")
@pytest.mark.parametrize("full_circle", [False, True])
def test_detection_kernels_equal_the_numpy_path_bitwise(full_circle: bool) -> None:
    overrides = {**CROWDED, "sensors": {"full_circle": full_circle, "n_rays": 16, "range_max_m": 9.0}}
    fast, reference = build_config(**overrides, backend="numba"), build_config(**overrides, backend="numpy")
    batch = BatchWorld.build(fast, default_start_poses(fast), [np.random.default_rng([4, e]) for e in range(6)])
    rng = np.random.default_rng(8)
    poses = np.concatenate([rng.uniform(1, 19, (6, 4, 2)), rng.uniform(-np.pi, np.pi, (6, 4, 1))], axis=2)
    poses[..., 0] += rng.uniform(0, 10, (6, 4))
    got = detect_batch(fast, batch, poses, [np.random.default_rng([9, e]) for e in range(6)])
    expected = detect_batch(reference, batch, poses, [np.random.default_rng([9, e]) for e in range(6)])
    np.testing.assert_array_equal(got.visible, expected.visible)
    np.testing.assert_array_equal(got.ranges, expected.ranges)
    np.testing.assert_array_equal(got.bearings, expected.bearings)
    assert 0 < got.visible.sum() < got.visible.size - 6 * 5  # some seen, some out of range, sector or sight


def test_sensors_reject_poses_or_generators_that_do_not_fit_the_batch() -> None:
    config = build_config()
    batch = BatchWorld.build(config, default_start_poses(config), [np.random.default_rng(e) for e in range(2)])
    laser = BatchLaserScanner(config, batch)
    poses = batch.robot_poses()
    with pytest.raises(ValueError, match="one generator per env"):
        laser.scan(poses, [np.random.default_rng(0)])
    with pytest.raises(ValueError, match="one generator per env"):
        detect_batch(config, batch, poses, [np.random.default_rng(0)] * 3)
    with pytest.raises(ValueError, match=r"shape \(n_envs, n_robots, 3\) = \(2, 3, 3\)"):
        laser.true_ranges(poses[:1])


@pytest.mark.skipif(not NUMBA_AVAILABLE, reason="the metrics kernel needs numba")
def test_the_metrics_kernel_is_the_numpy_nees_and_heading_error() -> None:
    from coopnav_env.filter.kinematics import wrap_angle
    from coopnav_env.sim.metrics_kernel import fill_metrics

    rng = np.random.default_rng(3)
    poses = np.concatenate([rng.uniform(0, 20, (7, 3, 2)), rng.uniform(-np.pi, np.pi, (7, 3, 1))], axis=2)
    estimates = poses + 0.3 * rng.standard_normal((7, 3, 3))
    estimates[..., 2] = wrap_angle(estimates[..., 2])  # some residuals cross +-pi
    factors = rng.standard_normal((7, 3, 3, 3)) * np.array([0.2, 0.2, 0.05])
    covariances = factors @ np.swapaxes(factors, -1, -2)
    covariances[0, 0] = 0.0  # a collapsed cloud: the jitter alone
    residuals = poses - estimates
    residuals[..., 2] = wrap_angle(residuals[..., 2])
    jitter = 1e-9
    solved = np.linalg.solve(covariances + jitter * np.eye(3), residuals[..., None])[..., 0]
    expected = np.einsum("...i,...i->...", residuals, solved)
    nees, heading_error = np.empty((7, 3)), np.empty((7, 3))
    fill_metrics(poses, estimates, covariances, jitter, nees, heading_error)
    np.testing.assert_allclose(nees, expected, rtol=1e-9)
    assert np.array_equal(heading_error, np.abs(wrap_angle(estimates[..., 2] - poses[..., 2])))
