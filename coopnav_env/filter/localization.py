"""Cooperative localization: the paper's fusion rules over one particle filter per robot.

Fusion rules (which measurement terms reweight robot j's particles):

- ``"beacon_first"`` (eq. 24): if the beacon sees j or j sees the beacon, only
  those beacon terms; otherwise the product over teammates n of ``w_nj * w_jn``.
- ``"propagator"`` (eq. 25) and ``"beacon_only"``: beacon terms only.
- ``"scout"`` (eq. 26): beacon terms when available, else only the terms with
  the propagator robot.
- ``"all"``: every available term.
- ``"none"``: no term (pure dead reckoning, a reference).

Teammate terms use the teammate's *communicated estimate* (its last estimate
advanced by its own odometry), never its true pose. Both directions of every
observation count (eq. 14).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.config import FUSION_RULES, FilterConfig
from coopnav_env.filter.kinematics import FloatArray, MotionModel
from coopnav_env.filter.likelihood import MeasurementModel, accumulate_term_log_likelihood
from coopnav_env.filter.measurements import BEACON, Detections
from coopnav_env.filter.particle_filter import ParticleFilter
from coopnav_env.filter.recovery import LikelihoodMonitor, beacon_poses


@dataclass(frozen=True)
class Term:
    """One measurement used for a robot: the other entity and who observed whom."""

    anchor: int  # entity index: 0 beacon, n + 1 robot n (n + n_beacons with several beacons)
    robot_observes: bool  # True: the robot measured the anchor; False: the anchor measured the robot


def select_terms(
    visible: NDArray[np.bool_] | list[list[bool]], robot: int, rule: str, propagator: int | None = None, n_beacons: int = 1
) -> list[Term]:
    """The terms rule ``rule`` uses for robot ``robot`` given visibility flags ``V`` (K, K).

    Entities ``0 .. n_beacons - 1`` are fixed beacons (landmarks) and entity
    ``n_beacons + n`` is robot ``n``; ``V[a, b]`` is True when a measured b. With
    several beacons, "beacon terms" are the terms with any of them.

    Raises:
        ValueError: for an unknown rule, or ``"scout"`` without a propagator.
    """
    if rule not in FUSION_RULES:
        raise ValueError(f"unknown fusion rule {rule!r}; valid: {FUSION_RULES}")
    if rule == "none":
        return []
    # Python lists: this runs per robot and step on a handful of flags, where numpy indexing costs most.
    flags = visible.tolist() if isinstance(visible, np.ndarray) else visible
    me = robot + n_beacons
    beacon_terms = [Term(b, False) for b in range(n_beacons) if flags[b][me]]
    beacon_terms += [Term(b, True) for b in range(n_beacons) if flags[me][b]]
    if rule in ("beacon_only", "propagator"):
        return beacon_terms
    if rule == "scout":
        if propagator is None:
            raise ValueError("fusion rule 'scout' needs the propagator's robot index")
        teammates = [propagator + n_beacons] if propagator != robot else []
    else:
        teammates = [n for n in range(n_beacons, len(flags)) if n != me]
    teammate_terms = [Term(n, False) for n in teammates if flags[n][me]]
    teammate_terms += [Term(n, True) for n in teammates if flags[me][n]]
    if rule == "all":
        return beacon_terms + teammate_terms
    return beacon_terms if beacon_terms else teammate_terms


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
        self.fusion_rules: list[str] = [config.fusion] * n_robots
        self.propagators: list[int | None] = [None] * n_robots
        self.estimates: FloatArray = np.zeros((n_robots, 3))
        self.covariances: FloatArray = np.zeros((n_robots, 3, 3))
        self.terms_used: NDArray[np.int64] = np.zeros((n_robots, 2), dtype=np.int64)
        self.monitor = LikelihoodMonitor(n_robots, config.injection_alpha_slow, config.injection_alpha_fast)
        self.injected: NDArray[np.int64] = np.zeros(n_robots, dtype=np.int64)
        # Robots whose weights the last step's terms actually changed (after ``update_only_when_moving``).
        self.updated: NDArray[np.bool_] = np.zeros(n_robots, dtype=bool)

    @property
    def n_robots(self) -> int:
        return self.filter.n_filters

    def reset(self, start_poses: FloatArray) -> None:
        """Initial belief: Gaussian around the known start poses ``(N, 3)``."""
        std = np.array([self.config.init_position_std_m, self.config.init_position_std_m, self.config.init_heading_std_rad])
        self.filter.initialize(start_poses, std)
        self.estimates, self.covariances = self.filter.estimate(self.config.estimate_min_weight)
        self.terms_used[:] = 0
        self.monitor = LikelihoodMonitor(self.n_robots, self.config.injection_alpha_slow, self.config.injection_alpha_fast)
        self.injected[:] = 0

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

    def step(self, controls: FloatArray, dt: float, detections: Detections) -> None:
        """Predict with odometry ``controls (N, 2)`` over ``dt`` [s], then fuse ``detections``."""
        controls = np.asarray(controls, dtype=np.float64)
        self.filter.predict(self.motion_model, controls, self.control_std(controls), dt)
        robots, anchors, observes = [], [], []
        self.terms_used[:] = 0
        flags = detections.visible.tolist()
        for robot in range(self.n_robots):
            terms = select_terms(flags, robot, self.fusion_rules[robot], self.propagators[robot])
            # Adjacent directions of one observation share their geometry in the kernel.
            for term in sorted(terms, key=lambda t: (t.anchor, t.robot_observes)):
                robots.append(robot)
                anchors.append(term.anchor)
                observes.append(term.robot_observes)
                self.terms_used[robot, 0 if term.anchor == BEACON else 1] += 1
        moving = np.abs(controls[:, 0]) > 1e-9
        self.updated = np.zeros(self.n_robots, dtype=bool)
        if robots:
            robot_idx = np.asarray(robots)
            anchor_idx = np.asarray(anchors)
            robot_observes = np.asarray(observes, dtype=bool)
            anchor_poses = np.repeat(self.beacon_pose[None, :], len(anchor_idx), axis=0)
            anchor_covariances = np.zeros((len(anchor_idx), 3, 3))
            teammate = anchor_idx != BEACON
            if teammate.any():
                # What a teammate broadcasts: its last estimate advanced by its own odometry.
                communicated = self.motion_model.step(self.estimates, controls[:, 0], controls[:, 1], dt)
                anchor_poses[teammate] = communicated[anchor_idx[teammate] - 1]
                anchor_covariances[teammate] = self.covariances[anchor_idx[teammate] - 1]
            observer = np.where(robot_observes, robot_idx + 1, anchor_idx)
            target = np.where(robot_observes, anchor_idx, robot_idx + 1)
            total = accumulate_term_log_likelihood(
                self.measurement_model,
                self.filter.particles,
                robot_idx,
                anchor_poses,
                robot_observes,
                detections.ranges[observer, target],
                detections.bearings[observer, target],
                anchor_covariances if self.config.teammate_uncertainty else None,
                backend=self.filter.backend,
            )
            mask = np.zeros(self.n_robots, dtype=bool)
            mask[robot_idx] = True
            if self.config.update_only_when_moving:
                mask &= moving
            self.updated = mask
            if self.config.injection:
                self._observe_likelihood(total, mask)
            self.filter.update(total, mask)
            self.filter.resample(self.config.resample_threshold)
            if self.config.injection:
                self._inject(detections, mask)
        self.estimates, self.covariances = self.filter.estimate(self.config.estimate_min_weight)

    def _observe_likelihood(self, total: FloatArray, mask: NDArray[np.bool_]) -> None:
        # Per-term geometric mean, so one and two beacon terms give comparable averages.
        n_terms = np.maximum(self.terms_used.sum(axis=1), 1)
        peak = np.max(self.filter.log_weights + total, axis=1, keepdims=True)
        log_mean = (peak[:, 0] + np.log(np.sum(np.exp(self.filter.log_weights + total - peak), axis=1))) / n_terms
        self.monitor.observe(log_mean, mask & np.isfinite(log_mean))

    def _inject(self, detections: Detections, mask: NDArray[np.bool_]) -> None:
        fractions = np.minimum(self.monitor.injection_fraction(), self.config.injection_max_fraction)
        rng = self.filter.rng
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
