"""Replay the project's particle filter over an MRCLAM dataset (all five robots at once).

One :class:`~coopnav_env.filter.particle_filter.ParticleFilter` with ``B = 5`` rows,
the unicycle motion model, the 15 landmarks as fixed beacons at their surveyed
positions and, in the cooperative modes, robot-to-robot detections fused by the
paper's rules (:func:`~coopnav_env.filter.terms.select_terms`) against the
teammate's *estimate* (never its ground truth). See ``docs/real-data.md`` for the
noise argument behind :class:`ReplayConfig`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from coopnav_env.filter.kinematics import FloatArray, UnicycleModel, wrap_angle
from coopnav_env.filter.likelihood import MeasurementModel
from coopnav_env.filter.particle_filter import ParticleFilter
from coopnav_env.mrclam.fusion import Fuser, Move
from coopnav_env.mrclam.loader import MrclamDataset
from coopnav_env.mrclam.schedule import OdometryIntegral, Schedule, build_schedule
from coopnav_env.mrclam.terms import TermPlan, plan_terms

MODES: dict[str, str] = {"landmarks": "beacon_only", "cooperative": "all", "beacon_first": "beacon_first"}
"""Replay mode -> fusion rule of :func:`select_terms`."""


@dataclass(frozen=True)
class ReplayConfig:
    """Motion and sensor model of the MRCLAM robots (argued in ``docs/real-data.md``).

    Odometry noise follows the classic proportional model: the std of the speed
    error is ``sqrt((a1 |v|)^2 + (a2 |omega|)^2)``, of the yaw-rate error
    ``sqrt((a3 |v|)^2 + (a4 |omega|)^2)``, zero when the robot stands still. The
    errors are correlated over ``noise_correlation_s``: over a step of ``dt`` the
    integrated input gets a Gaussian error of that std times ``sqrt(tau dt)``, so the
    drift variance grows with elapsed time, not with the number of steps.
    """

    n_particles: int = 500
    odometry_delay_s: float = 0.2  # commanded velocity leads the motion
    speed_scale: float = 0.93  # actual / commanded speed
    turn_scale: float = 0.93  # actual / commanded yaw rate: the robots turn less than commanded
    speed_noise_per_speed: float = 0.15  # a1 [-]
    speed_noise_per_turn_m: float = 0.1  # a2 [m/rad]
    turn_noise_per_speed_radpm: float = 0.3  # a3 [rad/m]
    turn_noise_per_turn: float = 0.12  # a4 [-]
    noise_correlation_s: float = 1.0  # tau [s]
    odometry_hold_s: float = 1.0  # a command is trusted this long without a newer record (D6's longest gap: 1.03 s)
    gap_speed_std_mps: float = 0.05  # speed uncertainty where odometry is missing: commands span +-0.086 m/s
    gap_turn_std_radps: float = 0.3  # yaw-rate uncertainty there: commands span +-0.57 rad/s
    range_is_depth: bool = True  # the camera's "range" is the depth along its optical axis: range = depth / cos(bearing)
    range_scale: float = 1.04  # measured / true depth (the camera's size-to-range calibration)
    range_sigma_m: float = 0.02  # range noise at zero range [m]
    range_sigma_per_m: float = 0.04  # range noise growth [m per m of range]
    bearing_sigma_rad: float = 0.03
    outlier_probability: float = 0.03
    outlier_range_max_m: float = 10.0
    init_position_std_m: float = 0.02
    init_heading_std_rad: float = 0.02
    teammate_uncertainty: bool = True  # widen teammate terms by the teammate's belief covariance
    teammate_extra_std_m: float = 0.15  # added to the communicated position std: PF spread underestimates error
    teammate_extra_heading_std_rad: float = 0.05
    gate_probability: float = 1e-3  # a term no particle explains at this 2-dof tail probability is not fused
    injection: bool = True  # augmented-MCL recovery from landmark detections
    injection_alpha_slow: float = 0.01  # rate of the slow likelihood average (the env's default)
    injection_alpha_fast: float = 0.2  # rate of the fast likelihood average (the env's default)
    injection_min_fraction: float = 0.8  # inject only once 1 - w_fast / w_slow reaches this (many misfits in a row)
    injection_near_share: float = 0.5  # of the draws, this share on the arc toward the current estimate...
    injection_near_std_rad: float = 0.5  # ... spread over this angle; the rest anywhere on the circle
    injection_max_fraction: float = 0.25  # at most this share of a robot's particles replaced per step
    roughening_scale: float = 0.5  # times the Musso et al. bandwidth; 0 disables roughening
    roughening_min_std: tuple[float, float, float] = (0.005, 0.005, 0.002)  # kernel floor [m], [m], [rad]
    resample_threshold: float = 0.5
    resampler: str = "systematic"
    batch_window_s: float = 0.05
    estimate_period_s: float = 0.2

    def measurement_model(self) -> MeasurementModel:
        """Gaussian range-bearing likelihood with a uniform outlier mixture."""
        return MeasurementModel(
            kind="gaussian",
            range_sigma_m=self.range_sigma_m,
            bearing_sigma_rad=self.bearing_sigma_rad,
            outlier_probability=self.outlier_probability,
            outlier_range_max_m=self.outlier_range_max_m,
        )


@dataclass(frozen=True)
class ReplayResult:
    """Estimates on the grid, with what is needed to score them.

    Attributes:
        mode: replay mode.
        times: ``(T,)`` estimate times [s] (dataset time).
        estimates: ``(T, B, 3)`` PF pose estimates.
        covariances: ``(T, B, 3, 3)`` PF belief covariances.
        dead_reckoning: ``(T, B, 3)`` the same motion model without measurements.
        terms_used: ``(B, 2)`` terms fused: landmark, teammate.
        gated: ``(B,)`` terms no particle explained (not fused).
        injected: ``(B,)`` particles replaced by recovery draws.
        runtime_s: wall time of the replay, schedule and term plan included [s].
        cpu_s: CPU time of this process over the same span [s] (robust to a busy machine).
    """

    mode: str
    times: FloatArray
    estimates: FloatArray
    covariances: FloatArray
    dead_reckoning: FloatArray
    terms_used: np.ndarray
    gated: np.ndarray
    injected: np.ndarray
    runtime_s: float
    cpu_s: float


def euclidean_ranges(measured_range: FloatArray, measured_bearing: FloatArray, config: ReplayConfig) -> FloatArray:
    """The distance [m] to what was seen, from the camera's range [m] and bearing [rad].

    The camera infers range from the tube's apparent height, which is set by its
    depth along the optical axis, ``distance * cos(bearing)``, not by its distance:
    a sighting at the edge of the field of view reads ~10% short.
    """
    depth = measured_range / config.range_scale
    return depth / np.cos(measured_bearing) if config.range_is_depth else depth


def with_euclidean_ranges(dataset: MrclamDataset, config: ReplayConfig) -> MrclamDataset:
    """``dataset`` with every measurement's range replaced by :func:`euclidean_ranges`."""
    robots = tuple(
        replace(log, meas_range=euclidean_ranges(log.meas_range, log.meas_bearing, config)) for log in dataset.robots
    )
    return replace(dataset, robots=robots)


def initial_poses(dataset: MrclamDataset, t: float = 0.0) -> FloatArray:
    """Ground-truth poses ``(B, 3)`` interpolated at time ``t`` [s] (the known start pose)."""
    poses = np.empty((len(dataset.robots), 3))
    for b, log in enumerate(dataset.robots):
        gt = log.groundtruth
        poses[b, 0] = np.interp(t, gt[:, 0], gt[:, 1])
        poses[b, 1] = np.interp(t, gt[:, 0], gt[:, 2])
        poses[b, 2] = np.interp(t, gt[:, 0], np.unwrap(gt[:, 3]))
    return poses


def control_std(config: ReplayConfig, schedule: Schedule) -> FloatArray:
    """``(S, B, 2)`` std of the integrated-input error of every step.

    The variance is ``tau`` times the time integral of the rate-dependent variance
    (``(a1 v)^2 + (a2 omega)^2`` for speed, ``(a3 v)^2 + (a4 omega)^2`` for yaw rate)
    over the move, plus ``tau`` times the gap variance per second of uncovered time,
    so it does not depend on how the schedule cuts the time: one move over an
    interval has the variance of many short moves over it.
    """
    v2, w2 = schedule.squared[..., 0], schedule.squared[..., 1]
    variance = np.empty(schedule.squared.shape)
    variance[..., 0] = config.speed_noise_per_speed**2 * v2 + config.speed_noise_per_turn_m**2 * w2
    variance[..., 1] = config.turn_noise_per_speed_radpm**2 * v2 + config.turn_noise_per_turn**2 * w2
    # Where the log has a hole the command is unknown: an input error of the commands' spread, correlated
    # over the same tau, so its variance too is additive in time (one hole cut in pieces keeps its variance).
    gap = np.array([config.gap_speed_std_mps, config.gap_turn_std_radps]) ** 2 * schedule.uncovered[..., None]
    return np.sqrt(config.noise_correlation_s * (variance + gap))


def needed_robots(schedule: Schedule, plan: TermPlan) -> np.ndarray:
    """``(S, B)`` robots a step must advance: those its terms reweight and the teammates they anchor on."""
    needed = np.zeros(schedule.target.shape, dtype=bool)
    steps = np.repeat(np.arange(schedule.target.shape[0]), np.diff(plan.offsets))
    needed[steps, plan.robot] = True
    teammate = plan.anchor >= plan.n_landmarks
    needed[steps[teammate], plan.anchor[teammate] - plan.n_landmarks] = True
    return needed


def dead_reckoning(start: FloatArray, displacement: FloatArray) -> FloatArray:
    """Poses ``(S, B, 3)`` after each step from ``start (B, 3)``: the filter's motion model, noise free.

    Closed form of chained exact arcs: headings are a cumulative sum, positions a cumulative sum of chords.
    """
    dtheta = displacement[..., 1]
    before = start[:, 2] + np.cumsum(dtheta, axis=0) - dtheta
    chord = displacement[..., 0] * np.sinc(dtheta / (2.0 * np.pi))
    mid = before + 0.5 * dtheta
    poses = np.empty((*displacement.shape[:-1], 3))
    poses[..., 0] = start[:, 0] + np.cumsum(chord * np.cos(mid), axis=0)
    poses[..., 1] = start[:, 1] + np.cumsum(chord * np.sin(mid), axis=0)
    poses[..., 2] = wrap_angle(before + dtheta)
    return poses


@dataclass(frozen=True)
class Kidnap:
    """Teleport one robot's belief mid-run (a recovery test): every particle is moved by ``offset``.

    Attributes:
        time_s: the first step at or after this time [s] applies it.
        robot: robot index (0-based).
        offset: ``(dx [m], dy [m], dtheta [rad])`` added to every particle.
    """

    time_s: float
    robot: int
    offset: tuple[float, float, float]


def load_kernels(config: ReplayConfig) -> None:
    """Run every kernel a replay calls once, on a toy filter and term plan (two robots, one landmark).

    Loading a kernel from numba's cache (or compiling it) is paid once per process at its first
    call; this pays it outside the replay's timing. The toy arrays have the replay's types.
    """
    pf = ParticleFilter(2, 4, np.random.default_rng(0), config.resampler)
    pf.initialize(np.zeros((2, 3)), np.ones(3))
    rows, inputs = np.arange(2), np.zeros((2, 2))
    pf.predict_estimate(UnicycleModel(), inputs, inputs, 1.0, rows, np.empty((2, 3)), np.empty((2, 3, 3)))
    # Step 0: robot 0 sees the landmark (predict fused with the update); step 1: robot 0 sees it and robot 1.
    plan = TermPlan(
        offsets=np.array([0, 1, 3]),
        robot=np.array([0, 0, 0]),
        anchor=np.array([0, 0, 2]),
        robot_observes=np.ones(3, dtype=bool),
        observer=np.zeros(3, dtype=np.int64),
        measured_range=np.ones(3),
        measured_bearing=np.zeros(3),
        teammate_move=np.zeros((3, 2)),
        n_landmarks=1,
    )
    fuser = Fuser(plan, np.array([[1.0, 0.0]]), config, 2)
    for step in range(2):
        fuser.apply(pf, step, (rows, inputs, inputs))
    pf.resample_and_roughen(2.0, 1.0, np.ones(3), np.zeros(2))  # every ESS is below 2 M


def replay(
    dataset: MrclamDataset,
    mode: str,
    rng: np.random.Generator,
    config: ReplayConfig | None = None,
    end_time_s: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    kidnap: Kidnap | None = None,
) -> ReplayResult:
    """Run the particle filter over ``dataset`` in ``mode`` (see :data:`MODES`).

    The initial belief is a tight Gaussian around the ground-truth pose at
    ``t = 0`` (the first odometry record): the paper's robots also start at a
    known pose. ``end_time_s`` stops early [s]; ``progress(done, total)`` is
    called every 1000 steps and at the end; ``kidnap`` teleports one belief.

    Raises:
        ValueError: for an unknown mode.
    """
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; valid: {sorted(MODES)}")
    config = config or ReplayConfig()
    load_kernels(config)
    started, cpu_started = time.perf_counter(), time.process_time()
    odometry = OdometryIntegral(
        dataset, config.odometry_delay_s, config.speed_scale, config.turn_scale, config.odometry_hold_s
    )
    schedule = build_schedule(dataset, odometry, config.batch_window_s, config.estimate_period_s)
    plan = plan_terms(with_euclidean_ranges(dataset, config), schedule, MODES[mode], odometry)
    # A robot nobody measures at a step is not advanced there: its motion joins its next move.
    schedule = schedule.restricted(needed_robots(schedule, plan), odometry)
    n_steps = schedule.target.shape[0]
    if end_time_s is not None:
        n_steps = int(np.searchsorted(schedule.target[:, 0], end_time_s, side="right"))
    # The active (step, robot) moves as flat rows, step after step: a step's rows are one slice.
    active_step, active_robot = np.nonzero(schedule.active)
    moves = schedule.displacement[active_step, active_robot]
    stds = control_std(config, schedule)[active_step, active_robot]
    bounds = np.searchsorted(active_step, np.arange(n_steps + 1)).tolist()
    is_estimate = schedule.is_estimate.tolist()
    model = UnicycleModel()  # the filter's numba backend runs it as a fused kernel
    pf = ParticleFilter(len(dataset.robots), config.n_particles, rng, config.resampler)
    start = initial_poses(dataset)
    pf.initialize(start, np.array([config.init_position_std_m, config.init_position_std_m, config.init_heading_std_rad]))
    fuser = Fuser(plan, dataset.landmark_xy, config, len(dataset.robots))
    kidnap_step = n_steps if kidnap is None else int(np.searchsorted(schedule.target[:, kidnap.robot], kidnap.time_s))
    estimate_steps = np.flatnonzero(schedule.is_estimate[:n_steps])
    means = np.empty((estimate_steps.size, pf.n_filters, 3))
    covs = np.empty((estimate_steps.size, pf.n_filters, 3, 3))
    instant = 0
    for step in range(n_steps):
        # Inputs are integrals over the move, so dt = 1 lets each robot cover its own duration.
        rows = slice(bounds[step], bounds[step + 1])
        robots, inputs, input_std = active_robot[rows], moves[rows], stds[rows]
        move: Move | None = (robots, inputs, input_std)
        if step == kidnap_step and kidnap is not None:
            pf.predict(model, inputs, input_std, 1.0, rows=robots)
            pf.particles[kidnap.robot] += np.asarray(kidnap.offset)
            pf.particles[kidnap.robot, :, 2] = wrap_angle(pf.particles[kidnap.robot, :, 2])
            move = None
        if is_estimate[step]:
            if move is None:
                means[instant], covs[instant] = pf.estimate()
            else:
                pf.predict_estimate(model, inputs, input_std, 1.0, robots, means[instant], covs[instant])
            instant += 1
        else:
            fuser.apply(pf, step, move)
        if progress is not None and step % 1000 == 999:
            progress(step + 1, n_steps)
    runtime, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    if progress is not None:
        progress(n_steps, n_steps)
    return ReplayResult(
        mode=mode,
        times=schedule.target[estimate_steps, 0],
        estimates=means,
        covariances=covs,
        dead_reckoning=dead_reckoning(start, schedule.displacement[:n_steps])[schedule.is_estimate[:n_steps]],
        terms_used=fuser.terms_used,
        gated=fuser.gated,
        injected=fuser.injected,
        runtime_s=runtime,
        cpu_s=cpu,
    )
