"""Validated, frozen configuration of the environment.

Every section is a frozen dataclass whose fields carry their unit in the name
(``_m`` metres, ``_s`` seconds, ``_rad`` radians, ``_mps`` metres per second).
:func:`build_config` turns keyword arguments (nested sections as dicts or
dataclass instances) into an :class:`EnvConfig`, rejecting unknown keys by
name and impossible values with a precise message.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

LIKELIHOODS = ("gaussian", "paper")
FUSION_RULES = ("beacon_first", "all", "beacon_only", "propagator", "scout", "none")
RESAMPLERS = ("systematic", "stratified", "multinomial")
TEAMMATE_FUSIONS = ("point", "belief")
TEAMMATE_COMBINATIONS = ("product", "intersection", "adaptive", "session")
INJECTION_TRIGGERS = ("likelihood", "innovation")
BACKENDS = ("auto", "numba", "numpy")


class ConfigError(ValueError):
    """Raised for an unknown configuration key or an impossible value."""


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


def _is_number(value: Any) -> bool:
    """A real number, not a bool (``True`` is an int to Python, never a count or a length here)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _positive(name: str, value: float) -> None:
    _require(_is_number(value) and math.isfinite(value) and value > 0, f"{name} must be a finite number > 0, got {value!r}")


def _non_negative(name: str, value: float) -> None:
    _require(_is_number(value) and math.isfinite(value) and value >= 0, f"{name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class RobotConfig:
    """Car-like robot: kinematic bicycle model (paper eq. 5) and actuation noise.

    The true motion uses the commanded input plus actuation noise; odometry (what
    the particle filter is given) is the commanded input, so dead reckoning drifts.
    """

    wheelbase_m: float = 0.5
    length_m: float = 0.7
    width_m: float = 0.4
    max_speed_mps: float = 1.0
    max_steering_rad: float = 0.5
    speed_noise_frac: float = 0.05  # std of true speed error, fraction of |v| per step
    steering_noise_std_rad: float = 0.03  # std of true steering error per step
    speed_bias_std_frac: float = 0.0  # std of a per-episode speed scale error
    steering_bias_std_rad: float = 0.0  # std of a per-episode steering offset

    def __post_init__(self) -> None:
        for name in ("wheelbase_m", "length_m", "width_m", "max_speed_mps", "max_steering_rad"):
            _positive(f"robot.{name}", getattr(self, name))
        for name in ("speed_noise_frac", "steering_noise_std_rad", "speed_bias_std_frac", "steering_bias_std_rad"):
            _non_negative(f"robot.{name}", getattr(self, name))
        _require(self.max_steering_rad < math.pi / 2, "robot.max_steering_rad must be < pi/2 [rad]")


@dataclass(frozen=True)
class SensorConfig:
    """Laser scanner with front and rear sectors of width 2*sector_half_width_rad.

    The same scanner detects the beacon and teammates (identity, range, bearing)
    within ``range_max_m``, the sectors and line of sight.
    """

    n_rays: int = 64
    range_max_m: float = 6.0
    sector_half_width_rad: float = math.pi / 3
    full_circle: bool = False  # True: one 360 deg sector instead of front and rear
    range_noise_std_m: float = 0.02
    detection_range_noise_std_m: float = 0.05
    detection_bearing_noise_std_rad: float = 0.02

    def __post_init__(self) -> None:
        _require(_is_int(self.n_rays) and self.n_rays >= 2, f"sensors.n_rays must be an int >= 2, got {self.n_rays!r}")
        _require(
            self.full_circle or self.n_rays % 2 == 0,
            f"sensors.n_rays must be even with front and rear sectors, got {self.n_rays}",
        )
        _positive("sensors.range_max_m", self.range_max_m)
        _require(
            0 < self.sector_half_width_rad <= math.pi / 2,
            f"sensors.sector_half_width_rad must be in (0, pi/2] [rad], got {self.sector_half_width_rad!r}",
        )
        for name in ("range_noise_std_m", "detection_range_noise_std_m", "detection_bearing_noise_std_rad"):
            _non_negative(f"sensors.{name}", getattr(self, name))


@dataclass(frozen=True)
class BeaconConfig:
    """The fixed active beacon: 360 deg detection of robots within ``range_m``."""

    position_m: tuple[float, float] = (5.0, 10.0)
    range_m: float = 8.0
    radius_m: float = 0.2  # physical size: robots collide with it and the laser sees it
    range_noise_std_m: float = 0.05
    bearing_noise_std_rad: float = 0.02

    def __post_init__(self) -> None:
        _require(len(self.position_m) == 2, f"beacon.position_m must be (x, y) [m], got {self.position_m!r}")
        _positive("beacon.range_m", self.range_m)
        _positive("beacon.radius_m", self.radius_m)
        _non_negative("beacon.range_noise_std_m", self.range_noise_std_m)
        _non_negative("beacon.bearing_noise_std_rad", self.bearing_noise_std_rad)


@dataclass(frozen=True)
class CircleObstacle:
    """A static circular obstacle."""

    center_m: tuple[float, float]
    radius_m: float

    def __post_init__(self) -> None:
        _require(len(self.center_m) == 2, f"obstacle center_m must be (x, y), got {self.center_m!r}")
        _positive("obstacle radius_m", self.radius_m)


@dataclass(frozen=True)
class PolygonObstacle:
    """A static convex polygon obstacle, vertices counter-clockwise [m]."""

    vertices_m: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        _require(len(self.vertices_m) >= 3, "polygon obstacle needs at least 3 vertices")
        xs = [v[0] for v in self.vertices_m]
        ys = [v[1] for v in self.vertices_m]
        n = len(xs)
        crosses = [
            (xs[(i + 1) % n] - xs[i]) * (ys[(i + 2) % n] - ys[(i + 1) % n])
            - (ys[(i + 1) % n] - ys[i]) * (xs[(i + 2) % n] - xs[(i + 1) % n])
            for i in range(n)
        ]
        _require(all(c > 0 for c in crosses), f"polygon obstacle must be convex and counter-clockwise: {self.vertices_m!r}")


Obstacle = CircleObstacle | PolygonObstacle


@dataclass(frozen=True)
class WorldConfig:
    """Rectangular arena [0, width] x [0, height] with walls and static obstacles."""

    width_m: float = 30.0
    height_m: float = 20.0
    obstacles: tuple[Obstacle, ...] = ()
    n_random_obstacles: int = 6  # drawn from the reset seed, in addition to ``obstacles``
    random_obstacle_size_m: tuple[float, float] = (0.5, 1.5)  # radius range of random obstacles
    start_clearance_m: float = 4.0  # random obstacles keep this distance from beacon and starts
    physics_substeps: int = 4

    def __post_init__(self) -> None:
        _positive("world.width_m", self.width_m)
        _positive("world.height_m", self.height_m)
        _require(
            _is_int(self.n_random_obstacles) and self.n_random_obstacles >= 0,
            f"world.n_random_obstacles must be an int >= 0, got {self.n_random_obstacles!r}",
        )
        low, high = self.random_obstacle_size_m
        _require(
            0 < low <= high,
            f"world.random_obstacle_size_m must satisfy 0 < low <= high, got {self.random_obstacle_size_m!r}",
        )
        _non_negative("world.start_clearance_m", self.start_clearance_m)
        _require(
            _is_int(self.physics_substeps) and self.physics_substeps >= 1,
            f"world.physics_substeps must be an int >= 1, got {self.physics_substeps!r}",
        )
        for obstacle in self.obstacles:
            _require(
                isinstance(obstacle, (CircleObstacle, PolygonObstacle)),
                f"world.obstacles entries must be CircleObstacle or PolygonObstacle, got {obstacle!r}",
            )


@dataclass(frozen=True)
class FilterConfig:
    """Particle filter and cooperative fusion (paper sections 2, 3.2, 4.1).

    ``resample_threshold`` is a fraction of M: resample when ESS falls *below*
    it (the paper's text says "greater than", a typo).

    ``preset`` names a set of fusion settings (:data:`FILTER_PRESETS`):
    ``"consistent"`` (the defaults below) or ``"paper"`` (what the paper ran). It is
    applied by :func:`build_config` (and ``parallel_env``) and by
    :meth:`from_preset`, under any key given explicitly; constructing the
    dataclass directly takes every field as given.
    """

    preset: str = "consistent"
    n_particles: int = 1024
    init_position_std_m: float = 0.1
    init_heading_std_rad: float = 0.05
    speed_noise_frac: float = 0.05  # xi_v std, fraction of |v| (eq. 7); paper preset 0.1
    steering_noise_std_rad: float = 0.03  # xi_phi std (eq. 8); paper preset 0.05
    speed_scale_std_frac: float = 0.02  # prior std of each particle's constant odometry scale error (0: none)
    steering_offset_std_rad: float = 0.0  # prior std of each particle's constant steering offset [rad] (0: none)
    steering_limit_rad: float = RobotConfig.max_steering_rad  # particle steering clipped like the true one; 0: no clip
    likelihood: str = "gaussian"  # "gaussian" or "paper" (eq. 11-13)
    range_sigma_m: float = 0.05  # Gaussian likelihood std of range [m] (the sensors' own)
    bearing_sigma_rad: float = 0.02  # Gaussian likelihood std of bearing [rad] (the sensors' own)
    outlier_probability: float = 0.0  # Gaussian + uniform mixture weight of outliers
    paper_kappa_range: float = 1.0  # kappa_rho of eq. 11
    paper_kappa_bearing: float = 1.0  # kappa_phi of eq. 12
    paper_min_error_range_m: float = 0.01  # guards the division of eq. 11
    paper_min_error_bearing_rad: float = 0.005  # guards the division of eq. 12
    fusion: str = "beacon_first"  # default rule for every robot (eq. 24)
    teammate_fusion: str = "point"  # "point": teammate's communicated estimate (eq. 22-23); "belief": its particle density
    # "product": terms times the prior (eq. 13); "intersection": covariance intersection with it; "adaptive":
    # the product while the two beliefs share no information, CI once they do; "session": "adaptive", but a
    # stationary teammate's error is marginalized once per session (filter.anchor_session; see filter.localization)
    teammate_combination: str = "session"
    # "session" (no effect under the others): particles moved outside the motion model (roughening, widening) take
    # their session sums along as a rigid motion of their path and anchor hypothesis (filter.anchor_session);
    # False keeps the parent's
    session_follows_moves: bool = True
    # "adaptive"/"session" (no effect under the others): a link between two beliefs also fades with the independent
    # (beacon-only) updates of either robot, not only with the growth of their spreads (filter.provenance; round 14)
    links_fade_with_updates: bool = True
    # "session" (no effect under the others): a session on a teammate whose belief shares no information with the
    # robot's multiplies (no intersection with the prior), the exact rule for independent beliefs (filter.anchor_session)
    unlinked_sessions_multiply: bool = True
    teammate_samples: int = 32  # "belief": teammate particles drawn by weight as kernel centres
    teammate_reuse_distance_m: float = 0.0  # same pair fused again only after this much travel (0: every step)
    teammate_reuse_decay: float = 1.0  # "belief": fusing a mate that absorbed my belief k times: decay**k (1: none)
    teammate_uncertainty: bool = True  # widen teammate-term noise by the teammate's covariance (its Gaussian density)
    # and by its second-order (curvature) term in the bearings (filter.likelihood.bearing_curvature_variance)
    teammate_second_order: bool = False
    update_only_when_moving: bool = False  # paper 4.1: reweight only while the robot moves
    resample_threshold: float = 0.5
    # each update's log likelihood times the largest exponent <= 1 that keeps this share of the conditional ESS,
    # so a likelihood sharp against the cloud cannot collapse it (filter.tempering; `consistent` 0.5; 0: off, `paper`)
    tempering_min_ess: float = 0.5
    resampler: str = "systematic"
    roughening_scale: float = 0.5  # jitter after resampling, times Musso's bandwidth (0: off)
    roughening_min_std_m: float = 0.01  # floor of the roughening kernel's position std
    roughening_min_std_rad: float = 0.005  # floor of the roughening kernel's heading std
    # Liu and West's shrinkage: before the jitter each particle moves towards its cloud's mean by
    # a = sqrt(1 - (roughening_scale h)^2), so roughening keeps the cloud's covariance instead of inflating it by
    # 1 + (roughening_scale h)^2 at every resampling (option of round 19, measured, not in the presets)
    roughening_shrinkage: bool = False
    estimate_min_weight: float = 0.0  # w_min of eq. 4, on normalized weights
    injection: bool = True  # recovery: inject poses drawn from beacon detections when lost (injection_trigger: when)
    injection_alpha_slow: float = 0.01  # rate of the slow likelihood average
    injection_alpha_fast: float = 0.2  # rate of the fast likelihood average
    injection_max_fraction: float = 0.25  # at most this share of particles replaced per step
    # inject only once 1 - w_fast / w_slow reaches this (0: whenever the fast average is below the slow one, Thrun
    # et al.'s rule, which also trickles beacon poses into a well-localized belief; round 17)
    injection_min_fraction: float = 0.0
    # "likelihood": the share 1 - w_fast / w_slow above; "innovation": the whole injection_max_fraction once
    # injection_innovation_steps beacon sightings in a row fail a chi-square test of their innovation at
    # injection_innovation_alpha (filter.recovery.InnovationMonitor; round 18)
    injection_trigger: str = "innovation"
    injection_innovation_alpha: float = 0.001
    injection_innovation_steps: int = 3

    @classmethod
    def from_preset(cls, preset: str, **overrides: Any) -> FilterConfig:
        """The preset's settings with ``overrides`` on top.

        Raises:
            ConfigError: for an unknown preset or key, or an impossible value.
        """
        return _from_mapping(cls, {"preset": preset, **overrides}, "filter")

    def __post_init__(self) -> None:
        _require(self.preset in FILTER_PRESETS, f"filter.preset must be one of {tuple(FILTER_PRESETS)}, got {self.preset!r}")
        _require(
            isinstance(self.n_particles, int) and self.n_particles >= 1,
            f"filter.n_particles must be an int >= 1, got {self.n_particles!r}",
        )
        for name in (
            "init_position_std_m",
            "init_heading_std_rad",
            "speed_noise_frac",
            "steering_noise_std_rad",
            "speed_scale_std_frac",
            "steering_offset_std_rad",
            "steering_limit_rad",
            "teammate_reuse_distance_m",
            "roughening_scale",
            "roughening_min_std_m",
            "roughening_min_std_rad",
        ):
            _non_negative(f"filter.{name}", getattr(self, name))
        for name in (
            "range_sigma_m",
            "bearing_sigma_rad",
            "paper_kappa_range",
            "paper_kappa_bearing",
            "paper_min_error_range_m",
            "paper_min_error_bearing_rad",
        ):
            _positive(f"filter.{name}", getattr(self, name))
        flags = ("teammate_uncertainty", "teammate_second_order", "update_only_when_moving", "injection", "session_follows_moves",
                 "links_fade_with_updates", "unlinked_sessions_multiply", "roughening_shrinkage")
        for name in flags:
            _require(isinstance(getattr(self, name), bool), f"filter.{name} must be a bool, got {getattr(self, name)!r}")
        _require(self.likelihood in LIKELIHOODS, f"filter.likelihood must be one of {LIKELIHOODS}, got {self.likelihood!r}")
        _require(self.fusion in FUSION_RULES, f"filter.fusion must be one of {FUSION_RULES}, got {self.fusion!r}")
        _require(
            0 < self.teammate_reuse_decay <= 1,
            f"filter.teammate_reuse_decay must be in (0, 1], got {self.teammate_reuse_decay!r}",
        )
        _require(
            isinstance(self.teammate_samples, int) and self.teammate_samples >= 1,
            f"filter.teammate_samples must be an int >= 1, got {self.teammate_samples!r}",
        )
        _require(
            self.teammate_fusion in TEAMMATE_FUSIONS,
            f"filter.teammate_fusion must be one of {TEAMMATE_FUSIONS}, got {self.teammate_fusion!r}",
        )
        _require(
            self.teammate_combination in TEAMMATE_COMBINATIONS,
            f"filter.teammate_combination must be one of {TEAMMATE_COMBINATIONS}, got {self.teammate_combination!r}",
        )
        _require(
            self.teammate_combination == "product" or self.teammate_fusion == "point",
            f"filter.teammate_combination={self.teammate_combination!r} splits the communicated estimate's covariance from"
            f" the measurement noise and needs teammate_fusion='point', got {self.teammate_fusion!r}",
        )
        _require(self.resampler in RESAMPLERS, f"filter.resampler must be one of {RESAMPLERS}, got {self.resampler!r}")
        _require(
            0 < self.injection_alpha_slow < self.injection_alpha_fast <= 1,
            "filter.injection_alpha_slow and injection_alpha_fast must satisfy 0 < slow < fast <= 1",
        )
        _require(0 <= self.injection_max_fraction <= 1, "filter.injection_max_fraction must be in [0, 1]")
        _require(
            _is_number(self.injection_min_fraction) and 0 <= self.injection_min_fraction < 1,
            f"filter.injection_min_fraction must be in [0, 1), got {self.injection_min_fraction!r}",
        )
        _require(
            self.injection_trigger in INJECTION_TRIGGERS,
            f"filter.injection_trigger must be one of {INJECTION_TRIGGERS}, got {self.injection_trigger!r}",
        )
        _require(
            _is_number(self.injection_innovation_alpha) and 0 < self.injection_innovation_alpha < 1,
            f"filter.injection_innovation_alpha must be in (0, 1), got {self.injection_innovation_alpha!r}",
        )
        _require(
            _is_int(self.injection_innovation_steps) and self.injection_innovation_steps >= 1,
            f"filter.injection_innovation_steps must be an int >= 1, got {self.injection_innovation_steps!r}",
        )
        _require(
            not (self.injection and self.injection_trigger == "likelihood" and self.likelihood == "paper"),
            "filter.injection_trigger='likelihood' needs likelihood='gaussian': the paper's likelihood is not a density",
        )
        _require(
            self.teammate_combination != "session" or self.likelihood == "gaussian",
            "filter.teammate_combination='session' marginalizes a Gaussian error and needs likelihood='gaussian',"
            f" got {self.likelihood!r} (with the paper's likelihood use teammate_combination='adaptive' or 'product')",
        )
        _require(
            self.speed_scale_std_frac == 0 or self.speed_noise_frac > 0,
            "filter.speed_scale_std_frac > 0 scales each particle's speed through its speed noise and needs"
            f" speed_noise_frac > 0, got {self.speed_noise_frac!r}",
        )
        _require(
            self.steering_offset_std_rad == 0 or self.steering_noise_std_rad > 0,
            "filter.steering_offset_std_rad > 0 offsets each particle's steering through its steering noise and needs"
            f" steering_noise_std_rad > 0, got {self.steering_noise_std_rad!r}",
        )
        for name, value, low, high in (
            ("speed_scale_std_frac", self.speed_scale_std_frac, 0.0, 0.5),
            ("steering_offset_std_rad", self.steering_offset_std_rad, 0.0, 0.2),
            ("outlier_probability", self.outlier_probability, 0.0, 1.0),
            ("resample_threshold", self.resample_threshold, 0.0, 1.0 + 1e-12),
            ("tempering_min_ess", self.tempering_min_ess, 0.0, 1.0 + 1e-12),
            ("estimate_min_weight", self.estimate_min_weight, 0.0, 1.0),
        ):
            _require(low <= value < high, f"filter.{name} must be in [{low}, {high:.0f}), got {value!r}")


# Fusion and noise settings of each preset; every other FilterConfig key keeps its default.
# "paper": the teammate's point estimate as exact (eq. 22-23) at every step, the inverse-error
# likelihood (eq. 11-13), updates only while moving (4.1), no roughening, the filter noise of the
# first rounds (2x the robots' speed noise, 2.5x their steering noise).
# "consistent": the teammate's communicated estimate with its covariance, multiplied while the beliefs are
# independent, split-covariance-intersected once they share information (links fading with either robot's
# beacon-only updates), a stationary teammate's error marginalized once per session (multiplied when unlinked,
# following the particles' moves); each particle's own odometry scale error; Gaussian likelihood at the sensors'
# own noise, each product update tempered to keep half the conditional ESS (Musso, Oudjane and Le Gland's
# progressive correction, one stage a step); roughening after resampling (Musso et al. 2001); input noise 1x
# (speed: each particle's scale state covers the bias) and 1.5x (steering) the robots' own. Chosen on development
# seeds 0-5 and blocks 8600-8619 and 8700-8719 at the experiments' 2048 particles (docs/experiments.md, rounds
# 14-16). Since round 18 a belief that three beacon sightings in a row contradict (chi-square test of their
# innovation) gets a quarter of its particles from the beacon's detections. See filter.localization.
FILTER_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {
        "likelihood": "paper",
        "teammate_fusion": "point",
        "teammate_combination": "product",
        "teammate_reuse_distance_m": 0.0,
        "teammate_reuse_decay": 1.0,
        "teammate_uncertainty": False,
        "update_only_when_moving": True,
        "roughening_scale": 0.0,
        "speed_scale_std_frac": 0.0,
        "steering_offset_std_rad": 0.0,
        "speed_noise_frac": 0.1,
        "steering_noise_std_rad": 0.05,
        "range_sigma_m": 0.1,
        "bearing_sigma_rad": 0.04,
        "session_follows_moves": False,
        "links_fade_with_updates": False,
        "unlinked_sessions_multiply": False,
        "tempering_min_ess": 0.0,
        "injection": False,
    },
    "consistent": {
        "likelihood": "gaussian",
        "teammate_fusion": "point",
        "teammate_combination": "session",
        "teammate_reuse_distance_m": 0.0,
        "teammate_reuse_decay": 1.0,
        "teammate_uncertainty": True,
        "update_only_when_moving": False,
        "roughening_scale": 0.5,
        "speed_scale_std_frac": 0.02,
        "speed_noise_frac": 0.05,
        "steering_noise_std_rad": 0.03,
        "range_sigma_m": 0.05,
        "bearing_sigma_rad": 0.02,
        "session_follows_moves": True,
        "links_fade_with_updates": True,
        "unlinked_sessions_multiply": True,
        "tempering_min_ess": 0.5,
        "injection": True,
        "injection_trigger": "innovation",
    },
}


@dataclass(frozen=True)
class EnvConfig:
    """Top-level configuration of :class:`coopnav_env.sim.env.CoopNavEnv`."""

    n_robots: int = 3
    dt_s: float = 0.1  # control period; the world runs world.physics_substeps per period
    max_cycles: int = 1000  # truncation after this many steps
    # (x [m], y [m], theta [rad]) per robot; None: a row beside the beacon
    start_poses: tuple[tuple[float, float, float], ...] | None = None
    start_offset_m: float = 2.0  # default starts: distance of the row from the beacon
    start_spacing_m: float = 1.5  # default starts: lateral spacing
    error_reward_weight: float = 0.1  # reward -= weight * position error [m] each step
    collision_penalty: float = 1.0  # reward -= penalty for each new collision
    render_mode: str | None = None
    render_size_px: int = 800  # width of the rendered image; height follows the arena
    backend: str = "auto"  # hot loops: "numba" kernels or "numpy" reference; "auto": numba when installed
    # Per robot (rule, propagator index or None), e.g. (("propagator", None), ("scout", 0)); None: filter.fusion
    # for every robot. Applied at every reset, so roles survive resets; a bare rule name stands for (rule, None).
    fusion_roles: tuple[tuple[str, int | None], ...] | None = None
    render_trail_steps: int = 2000  # true and estimated trails kept for render() [steps]; older points are dropped
    robot: RobotConfig = field(default_factory=RobotConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    beacon: BeaconConfig = field(default_factory=BeaconConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)

    def __post_init__(self) -> None:
        _require(
            _is_int(self.n_robots) and 1 <= self.n_robots <= 16,
            f"n_robots must be an int in [1, 16], got {self.n_robots!r}",
        )
        _positive("dt_s", self.dt_s)
        _require(
            _is_int(self.max_cycles) and self.max_cycles >= 1, f"max_cycles must be an int >= 1, got {self.max_cycles!r}"
        )
        _positive("start_offset_m", self.start_offset_m)
        _positive("start_spacing_m", self.start_spacing_m)
        _non_negative("error_reward_weight", self.error_reward_weight)
        _non_negative("collision_penalty", self.collision_penalty)
        _require(
            self.render_mode in (None, "rgb_array", "human"),
            f"render_mode must be None, 'rgb_array' or 'human', got {self.render_mode!r}",
        )
        _require(self.backend in BACKENDS, f"backend must be one of {BACKENDS}, got {self.backend!r}")
        _require(_is_int(self.render_size_px) and self.render_size_px >= 64, "render_size_px must be an int >= 64")
        if self.start_poses is not None:
            _require(
                len(self.start_poses) == self.n_robots,
                f"start_poses has {len(self.start_poses)} poses for n_robots={self.n_robots}",
            )
            for pose in self.start_poses:
                _require(len(pose) == 3, f"each start pose must be (x, y, theta), got {pose!r}")
                self._require_inside(pose[0], pose[1], f"start pose {pose!r}")
        else:
            row = (self.n_robots - 1) * self.start_spacing_m + self.robot.length_m
            _require(
                row <= self.world.height_m - 2 * self.robot.length_m,
                f"n_robots={self.n_robots} with start_spacing_m={self.start_spacing_m} needs a {row:.1f} m row, "
                f"more than fits in world.height_m={self.world.height_m}",
            )
        bx, by = self.beacon.position_m
        self._require_inside(bx, by, "beacon.position_m")
        _require(
            _is_int(self.render_trail_steps) and self.render_trail_steps >= 2,
            f"render_trail_steps must be an int >= 2, got {self.render_trail_steps!r}",
        )
        if self.fusion_roles is not None:
            object.__setattr__(self, "fusion_roles", _fusion_roles(self.fusion_roles, self.n_robots))

    def _require_inside(self, x: float, y: float, what: str) -> None:
        margin = self.robot.length_m / 2
        _require(
            margin <= x <= self.world.width_m - margin and margin <= y <= self.world.height_m - margin,
            f"{what} lies outside the arena [0, {self.world.width_m}] x [0, {self.world.height_m}] [m]",
        )


def _fusion_roles(roles: Any, n_robots: int) -> tuple[tuple[str, int | None], ...]:
    """``roles`` as one validated ``(rule, propagator)`` pair per robot."""
    _require(
        isinstance(roles, (tuple, list)) and len(roles) == n_robots,
        f"fusion_roles needs one entry per robot ({n_robots}), got {roles!r}",
    )
    out: list[tuple[str, int | None]] = []
    for robot, entry in enumerate(roles):
        pair = (entry, None) if isinstance(entry, str) else entry
        _require(
            isinstance(pair, (tuple, list)) and len(pair) == 2,
            f"fusion_roles[{robot}] must be a rule name or (rule, propagator), got {entry!r}",
        )
        rule, propagator = pair
        _require(rule in FUSION_RULES, f"fusion_roles[{robot}]: rule must be one of {FUSION_RULES}, got {rule!r}")
        if rule == "scout":
            _require(
                isinstance(propagator, int) and not isinstance(propagator, bool) and 0 <= propagator < n_robots
                and propagator != robot,
                f"fusion_roles[{robot}]: 'scout' needs another robot's index as propagator, got {propagator!r}",
            )
        else:
            _require(propagator is None, f"fusion_roles[{robot}]: only 'scout' takes a propagator, got {propagator!r}")
        out.append((rule, propagator))
    return tuple(out)


ConfigT = TypeVar("ConfigT")


def _from_mapping(cls: type[ConfigT], values: Mapping[str, Any], path: str) -> ConfigT:
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - set(fields))
    if unknown:
        where = f" in section {path!r}" if path else ""
        raise ConfigError(f"unknown config key(s) {unknown}{where}; valid keys: {sorted(fields)}")
    if cls is FilterConfig and "preset" in values:
        preset = values["preset"]
        _require(preset in FILTER_PRESETS, f"filter.preset must be one of {tuple(FILTER_PRESETS)}, got {preset!r}")
        values = {**FILTER_PRESETS[preset], **values}
    kwargs: dict[str, Any] = {}
    for name, value in values.items():
        factory = fields[name].default_factory
        section_cls = type(factory()) if callable(factory) else None
        if section_cls is not None and dataclasses.is_dataclass(section_cls) and isinstance(value, Mapping):
            kwargs[name] = _from_mapping(section_cls, value, f"{path}.{name}" if path else name)
        else:
            kwargs[name] = _freeze(value)
    try:
        return cls(**kwargs)
    except TypeError as error:  # a value of the wrong type deep in a check (e.g. None where a number belongs)
        where = f"section {path!r}" if path else "config"
        raise ConfigError(f"invalid value in {where}: {error}") from error


def _freeze(value: Any) -> Any:
    """Lists become tuples so the frozen config is hashable and pickles the same."""
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


def build_config(config: EnvConfig | None = None, **overrides: Any) -> EnvConfig:
    """Build an :class:`EnvConfig` from keyword overrides.

    Nested sections may be given as dicts (``filter={"n_particles": 256}``) or
    as dataclass instances. With ``config``, overrides replace its fields.

    Raises:
        ConfigError: for an unknown key (listing the valid ones) or an impossible value.
    """
    if config is None:
        return _from_mapping(EnvConfig, overrides, "")
    merged: dict[str, Any] = {}
    for name, value in overrides.items():
        current = getattr(config, name, None)
        if dataclasses.is_dataclass(current) and isinstance(value, Mapping):
            section = {f.name: getattr(current, f.name) for f in dataclasses.fields(current)}
            if isinstance(current, FilterConfig) and value.get("preset", current.preset) != current.preset:
                section.update(FILTER_PRESETS[value["preset"]])  # a new preset replaces the old one's settings
            section.update(value)
            merged[name] = section
        else:
            merged[name] = value
    base = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    unknown = sorted(set(merged) - set(base))
    if unknown:
        raise ConfigError(f"unknown config key(s) {unknown}; valid keys: {sorted(base)}")
    base.update(merged)
    return _from_mapping(EnvConfig, base, "")
