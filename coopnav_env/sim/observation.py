"""The observation layout and the function that fills it.

:func:`build_observations` takes only what a robot can know: its laser scan,
its detections, its own particle-filter belief, the estimates its teammates
communicate and its last command. It has no access to the world or to true
poses, which is what keeps ground truth out of every observation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.backend import resolve_backend
from coopnav_env.config import EnvConfig
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.filter.measurements import BEACON, Detections
from coopnav_env.sim.observation_kernel import fill_observations
from coopnav_env.sim.sensors import BatchDetections

Float32Array = NDArray[np.float32]

# Normalized estimated positions may leave [-1, 1] when a belief drifts out of the arena.
POSITION_BOUND = 2.0


@dataclass(frozen=True)
class ObservationView:
    """One observation decoded into named quantities with units (:meth:`ObservationLayout.decode`).

    The inverse of :func:`build_observations` up to float32 rounding and the clipping
    to bounds. Teammates (T = N - 1) are in agent order with the observer skipped.
    """

    ranges_m: FloatArray  # (n_rays,) laser ranges [m], front sector then rear
    pose: FloatArray  # (3,) belief mean x [m], y [m], heading [rad]
    position_std_m: float  # belief position std [m]
    heading_std_rad: float  # belief heading std [rad]
    ess_fraction: float  # effective sample size / M
    sees_beacon: bool
    beacon_range_m: float  # 0 when not seen
    beacon_bearing_rad: float  # in the robot frame; 0 when not seen
    seen_by_beacon: bool
    sees_teammate: NDArray[np.bool_]  # (T,)
    teammate_ranges_m: FloatArray  # (T,) 0 where not seen
    teammate_bearings_rad: FloatArray  # (T,) 0 where not seen
    seen_by_teammate: NDArray[np.bool_]  # (T,)
    teammate_offsets_m: FloatArray  # (T, 2) communicated position in my estimated frame [m]
    teammate_relative_headings_rad: FloatArray  # (T,)
    teammate_position_std_m: FloatArray  # (T,)
    last_command: FloatArray  # (2,) last clipped action
    extras: dict[str, Float32Array]  # parts appended by a task (e.g. route features), raw

    def detects(self, k: int, either: bool = True) -> bool:
        """Whether I detect teammate ``k`` (``either``: or it detects me)."""
        return bool(self.sees_teammate[k] or (either and self.seen_by_teammate[k]))

    def teammate_position_m(self, k: int) -> FloatArray:
        """World position [m] teammate ``k`` communicates, seen through my estimated pose."""
        c, s = math.cos(self.pose[2]), math.sin(self.pose[2])
        dx, dy = float(self.teammate_offsets_m[k, 0]), float(self.teammate_offsets_m[k, 1])
        return np.array([self.pose[0] + c * dx - s * dy, self.pose[1] + s * dx + c * dy])


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices of the flat observation vector, their bounds and the scales that decode them.

    ``width_m``, ``height_m`` (arena) and ``range_max_m`` (laser) are what
    :func:`build_observations` normalizes by; :meth:`decode` multiplies them back.
    """

    slices: dict[str, slice]
    low: Float32Array
    high: Float32Array
    width_m: float = 1.0
    height_m: float = 1.0
    range_max_m: float = 1.0

    @property
    def size(self) -> int:
        return int(self.low.shape[0])

    @property
    def diagonal_m(self) -> float:
        return float(np.hypot(self.width_m, self.height_m))

    @classmethod
    def for_config(cls, config: EnvConfig) -> ObservationLayout:
        """Layout for ``config``: every slice name with its bounds."""
        n_teammates = config.n_robots - 1
        parts: list[tuple[str, int, float, float]] = [
            ("laser", config.sensors.n_rays, 0.0, 1.0),
            ("belief_position", 2, -POSITION_BOUND, POSITION_BOUND),
            ("belief_heading", 2, -1.0, 1.0),
            ("belief_spread", 2, 0.0, 1.0),
            ("belief_ess", 1, 0.0, 1.0),
            ("beacon_detection", 4, -1.0, 1.0),
            ("teammate_detections", 4 * n_teammates, -1.0, 1.0),
            ("teammate_estimates", 5 * n_teammates, -1.0, 1.0),
            ("last_command", 2, -1.0, 1.0),
        ]
        empty = cls({}, np.zeros(0, np.float32), np.zeros(0, np.float32), config.world.width_m, config.world.height_m,
                    config.sensors.range_max_m)
        return empty.extended(parts)

    def extended(self, parts: list[tuple[str, int, float, float]]) -> ObservationLayout:
        """This layout with ``(name, width, low, high)`` parts appended (a task's extra features)."""
        slices = dict(self.slices)
        lows, highs = [self.low], [self.high]
        start = self.size
        for name, width, low, high in parts:
            if name in slices:
                raise ValueError(f"observation part {name!r} exists already")
            slices[name] = slice(start, start + width)
            lows.append(np.full(width, low, dtype=np.float32))
            highs.append(np.full(width, high, dtype=np.float32))
            start += width
        return ObservationLayout(slices, np.concatenate(lows), np.concatenate(highs), self.width_m, self.height_m,
                                 self.range_max_m)

    def split(self, observation: Float32Array) -> dict[str, Float32Array]:
        """The named parts of one observation."""
        return {name: observation[part] for name, part in self.slices.items()}

    def decode(self, observation: Float32Array) -> ObservationView:
        """The typed view of one observation (inverse of :func:`build_observations`).

        Raises:
            ValueError: if ``observation`` does not have this layout's size.
        """
        if np.shape(observation) != (self.size,):
            raise ValueError(f"observation must have shape ({self.size},), got {np.shape(observation)}")
        part = self.split(observation)
        # Scalar float32 arithmetic, as the scripted baselines always decoded poses (bit-identical runs).
        bx, by = part["belief_position"]
        c, s = part["belief_heading"]
        pose = np.array([(bx + 1.0) * self.width_m / 2.0, (by + 1.0) * self.height_m / 2.0, math.atan2(s, c)])
        diagonal = self.diagonal_m
        beacon = part["beacon_detection"]
        detections = part["teammate_detections"].reshape(-1, 4).astype(np.float64)
        estimates = part["teammate_estimates"].reshape(-1, 5).astype(np.float64)
        return ObservationView(
            ranges_m=np.asarray(part["laser"], dtype=np.float64) * self.range_max_m,
            pose=pose,
            position_std_m=float(part["belief_spread"][0]) * diagonal,
            heading_std_rad=float(part["belief_spread"][1]) * math.pi,
            ess_fraction=float(part["belief_ess"][0]),
            sees_beacon=bool(beacon[0] > 0.5),
            beacon_range_m=float(beacon[1]) * self.range_max_m,
            beacon_bearing_rad=float(beacon[2]) * math.pi,
            seen_by_beacon=bool(beacon[3] > 0.5),
            sees_teammate=detections[:, 0] > 0.5,
            teammate_ranges_m=detections[:, 1] * self.range_max_m,
            teammate_bearings_rad=detections[:, 2] * math.pi,
            seen_by_teammate=detections[:, 3] > 0.5,
            teammate_offsets_m=estimates[:, :2] * diagonal,
            teammate_relative_headings_rad=np.arctan2(estimates[:, 3], estimates[:, 2]),
            teammate_position_std_m=estimates[:, 4] * diagonal,
            last_command=np.asarray(part["last_command"], dtype=np.float64),
            extras={name: value for name, value in part.items() if name not in BASE_PARTS},
        )


# The env's own parts; a task's extras come after them.
BASE_PARTS = ("laser", "belief_position", "belief_heading", "belief_spread", "belief_ess", "beacon_detection",
              "teammate_detections", "teammate_estimates", "last_command")


def build_observations(
    config: EnvConfig,
    layout: ObservationLayout,
    scan: FloatArray,
    detections: Detections | BatchDetections,
    estimates: FloatArray,
    covariances: FloatArray,
    ess_fraction: FloatArray,
    last_actions: FloatArray,
) -> Float32Array:
    """Observations ``(..., N, layout.size)`` from sensor readings and beliefs only.

    Every argument may carry a leading env axis E (then the result is ``(E, N, size)``);
    each env's rows are computed by the same element-wise formulas, so env e of a batch
    gets the bits a batch of one gets.

    Args:
        scan: ``([E,] N, n_rays)`` measured ranges [m].
        detections: this step's detections (``visible``, ``ranges`` [m], ``bearings`` [rad] as ``([E,] K, K)``).
        estimates: ``([E,] N, 3)`` belief means (robot n's own, and what it communicates).
        covariances: ``([E,] N, 3, 3)`` belief covariances.
        ess_fraction: ``([E,] N)`` ESS / M.
        last_actions: ``([E,] N, 2)`` last normalized (clipped) actions.
    """
    batched = (scan.ndim if isinstance(scan, np.ndarray) else np.ndim(scan)) == 3
    if not batched:
        scan, estimates, covariances = scan[None], estimates[None], covariances[None]
        ess_fraction, last_actions = np.asarray(ess_fraction)[None], last_actions[None]
    lead = (...,) if batched else (None,)
    visible = np.asarray(detections.visible, dtype=bool)[lead]
    ranges = np.asarray(detections.ranges, dtype=np.float64)[lead]
    bearings = np.asarray(detections.bearings, dtype=np.float64)[lead]
    n_envs, n = scan.shape[:2]
    width, height = config.world.width_m, config.world.height_m
    diagonal = float(np.hypot(width, height))
    range_max = config.sensors.range_max_m
    if resolve_backend(config.backend) == "numba":  # the same bits as the numpy lines below, in one pass
        out = np.zeros((n_envs, n, layout.size), dtype=np.float32)
        starts = np.array([layout.slices[name].start for name in BASE_PARTS])
        fill_observations(
            np.asarray(scan, dtype=np.float64), visible, ranges, bearings, np.asarray(estimates, dtype=np.float64),
            np.asarray(covariances, dtype=np.float64), np.asarray(ess_fraction, dtype=np.float64),
            np.asarray(last_actions, dtype=np.float64), starts, np.array([width, height, diagonal, range_max]),
            layout.low, layout.high, out,
        )  # fmt: skip
        return out if batched else out[0]
    obs = np.zeros((n_envs, n, layout.size))
    s = {name: part.start for name, part in layout.slices.items()}
    obs[..., layout.slices["laser"]] = scan / range_max
    obs[..., s["belief_position"]] = 2 * estimates[..., 0] / width - 1
    obs[..., s["belief_position"] + 1] = 2 * estimates[..., 1] / height - 1
    obs[..., s["belief_heading"]] = np.cos(estimates[..., 2])
    obs[..., s["belief_heading"] + 1] = np.sin(estimates[..., 2])
    position_std = np.sqrt(np.maximum(0.5 * (covariances[..., 0, 0] + covariances[..., 1, 1]), 0.0))
    obs[..., s["belief_spread"]] = position_std / diagonal
    obs[..., s["belief_spread"] + 1] = np.sqrt(np.maximum(covariances[..., 2, 2], 0.0)) / np.pi
    obs[..., s["belief_ess"]] = ess_fraction
    sees_beacon = visible[:, 1:, BEACON]
    column = s["beacon_detection"]
    obs[..., column] = sees_beacon
    obs[..., column + 1] = np.where(sees_beacon, ranges[:, 1:, BEACON] / range_max, 0.0)
    obs[..., column + 2] = np.where(sees_beacon, bearings[:, 1:, BEACON] / np.pi, 0.0)
    obs[..., column + 3] = visible[:, BEACON, 1:]
    if n > 1:
        me, other = _pairs(n)  # row-major: teammates in index order, self skipped
        sees = visible[:, me + 1, other + 1]
        part = np.empty((n_envs, n * (n - 1), 4))
        part[..., 0] = sees
        part[..., 1] = np.where(sees, ranges[:, me + 1, other + 1] / range_max, 0.0)
        part[..., 2] = np.where(sees, bearings[:, me + 1, other + 1] / np.pi, 0.0)
        part[..., 3] = visible[:, other + 1, me + 1]
        obs[..., layout.slices["teammate_detections"]] = part.reshape(n_envs, n, -1)
        delta = estimates[:, other, :2] - estimates[:, me, :2]
        cos, sin = np.cos(estimates[:, me, 2]), np.sin(estimates[:, me, 2])
        relative_heading = estimates[:, other, 2] - estimates[:, me, 2]
        part = np.empty((n_envs, n * (n - 1), 5))
        part[..., 0] = (cos * delta[..., 0] + sin * delta[..., 1]) / diagonal
        part[..., 1] = (-sin * delta[..., 0] + cos * delta[..., 1]) / diagonal
        part[..., 2] = np.cos(relative_heading)
        part[..., 3] = np.sin(relative_heading)
        part[..., 4] = position_std[:, other] / diagonal
        obs[..., layout.slices["teammate_estimates"]] = part.reshape(n_envs, n, -1)
    obs[..., layout.slices["last_command"]] = last_actions
    np.clip(obs, layout.low, layout.high, out=obs)
    result = obs.astype(np.float32)
    return result if batched else result[0]


_PAIRS: dict[int, tuple[NDArray[np.intp], ...]] = {}


def _pairs(n: int) -> tuple[NDArray[np.intp], ...]:
    """``(me, other)`` over every ordered pair of distinct robots, row-major (cached per team size)."""
    if n not in _PAIRS:
        _PAIRS[n] = np.nonzero(~np.eye(n, dtype=bool))
    return _PAIRS[n]
