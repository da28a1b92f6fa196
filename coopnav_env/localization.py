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
from coopnav_env.kinematics import FloatArray, MotionModel
from coopnav_env.likelihood import MeasurementModel, term_log_likelihood
from coopnav_env.particle_filter import ParticleFilter
from coopnav_env.sensors import BEACON, Detections


@dataclass(frozen=True)
class Term:
    """One measurement used for a robot: the other entity and who observed whom."""

    anchor: int  # entity index: 0 beacon, n + 1 robot n
    robot_observes: bool  # True: the robot measured the anchor; False: the anchor measured the robot


def select_terms(visible: NDArray[np.bool_], robot: int, rule: str, propagator: int | None = None) -> list[Term]:
    """The terms rule ``rule`` uses for robot ``robot`` given visibility flags ``V`` (K, K).

    Raises:
        ValueError: for an unknown rule, or ``"scout"`` without a propagator.
    """
    if rule not in FUSION_RULES:
        raise ValueError(f"unknown fusion rule {rule!r}; valid: {FUSION_RULES}")
    if rule == "none":
        return []
    me = robot + 1
    beacon_terms = [Term(BEACON, False)] if visible[BEACON, me] else []
    if visible[me, BEACON]:
        beacon_terms.append(Term(BEACON, True))
    if rule in ("beacon_only", "propagator"):
        return beacon_terms
    if rule == "scout":
        if propagator is None:
            raise ValueError("fusion rule 'scout' needs the propagator's robot index")
        teammates = [propagator + 1] if propagator != robot else []
    else:
        teammates = [n for n in range(1, visible.shape[0]) if n != me]
    teammate_terms = [Term(n, False) for n in teammates if visible[n, me]]
    teammate_terms += [Term(n, True) for n in teammates if visible[me, n]]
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
    """

    def __init__(
        self,
        config: FilterConfig,
        beacon_xy: FloatArray,
        n_robots: int,
        motion_model: MotionModel,
        rng: np.random.Generator,
        outlier_range_max_m: float,
    ) -> None:
        self.config = config
        self.beacon_pose = np.array([beacon_xy[0], beacon_xy[1], 0.0])
        self.motion_model = motion_model
        self.measurement_model = MeasurementModel.from_filter_config(config, outlier_range_max_m)
        self.filter = ParticleFilter(n_robots, config.n_particles, rng, config.resampler)
        self.fusion_rules: list[str] = [config.fusion] * n_robots
        self.propagators: list[int | None] = [None] * n_robots
        self.estimates: FloatArray = np.zeros((n_robots, 3))
        self.covariances: FloatArray = np.zeros((n_robots, 3, 3))
        self.terms_used: NDArray[np.int64] = np.zeros((n_robots, 2), dtype=np.int64)

    @property
    def n_robots(self) -> int:
        return self.filter.n_filters

    def reset(self, start_poses: FloatArray) -> None:
        """Initial belief: Gaussian around the known start poses ``(N, 3)``."""
        std = np.array([self.config.init_position_std_m, self.config.init_position_std_m, self.config.init_heading_std_rad])
        self.filter.initialize(start_poses, std)
        self.estimates, self.covariances = self.filter.estimate(self.config.estimate_min_weight)
        self.terms_used[:] = 0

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
        communicated = self.motion_model.step(self.estimates, controls[:, 0], controls[:, 1], dt)
        anchors_all = np.vstack([self.beacon_pose[None, :], communicated])
        covariances_all = np.concatenate([np.zeros((1, 3, 3)), self.covariances])
        robots, anchors, observes = [], [], []
        self.terms_used[:] = 0
        for robot in range(self.n_robots):
            for term in select_terms(detections.visible, robot, self.fusion_rules[robot], self.propagators[robot]):
                robots.append(robot)
                anchors.append(term.anchor)
                observes.append(term.robot_observes)
                self.terms_used[robot, 0 if term.anchor == BEACON else 1] += 1
        moving = np.abs(controls[:, 0]) > 1e-9
        if robots:
            robot_idx = np.asarray(robots)
            anchor_idx = np.asarray(anchors)
            robot_observes = np.asarray(observes, dtype=bool)
            observer = np.where(robot_observes, robot_idx + 1, anchor_idx)
            target = np.where(robot_observes, anchor_idx, robot_idx + 1)
            log_likelihood = term_log_likelihood(
                self.measurement_model,
                self.filter.particles[robot_idx],
                anchors_all[anchor_idx],
                robot_observes,
                detections.ranges[observer, target],
                detections.bearings[observer, target],
                covariances_all[anchor_idx] if self.config.teammate_uncertainty else None,
            )
            total = np.zeros(self.filter.log_weights.shape)
            np.add.at(total, robot_idx, log_likelihood)
            mask = np.zeros(self.n_robots, dtype=bool)
            mask[robot_idx] = True
            if self.config.update_only_when_moving:
                mask &= moving
            self.filter.update(total, mask)
            self.filter.resample(self.config.resample_threshold)
        self.estimates, self.covariances = self.filter.estimate(self.config.estimate_min_weight)
