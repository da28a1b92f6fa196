"""The observation layout and the function that fills it.

:func:`build_observations` takes only what a robot can know: its laser scan,
its detections, its own particle-filter belief, the estimates its teammates
communicate and its last command. It has no access to the world or to true
poses, which is what keeps ground truth out of every observation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.config import EnvConfig
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.filter.measurements import BEACON, Detections

Float32Array = NDArray[np.float32]

# Normalized estimated positions may leave [-1, 1] when a belief drifts out of the arena.
POSITION_BOUND = 2.0


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices of the flat observation vector and their bounds."""

    slices: dict[str, slice]
    low: Float32Array
    high: Float32Array

    @property
    def size(self) -> int:
        return int(self.low.shape[0])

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
        slices: dict[str, slice] = {}
        lows: list[float] = []
        highs: list[float] = []
        start = 0
        for name, width, low, high in parts:
            slices[name] = slice(start, start + width)
            lows += [low] * width
            highs += [high] * width
            start += width
        return cls(slices=slices, low=np.asarray(lows, dtype=np.float32), high=np.asarray(highs, dtype=np.float32))

    def split(self, observation: Float32Array) -> dict[str, Float32Array]:
        """The named parts of one observation."""
        return {name: observation[part] for name, part in self.slices.items()}


def build_observations(
    config: EnvConfig,
    layout: ObservationLayout,
    scan: FloatArray,
    detections: Detections,
    estimates: FloatArray,
    covariances: FloatArray,
    ess_fraction: FloatArray,
    last_actions: FloatArray,
) -> Float32Array:
    """Observations ``(N, layout.size)`` from sensor readings and beliefs only.

    Args:
        scan: ``(N, n_rays)`` measured ranges [m].
        detections: this step's detections.
        estimates: ``(N, 3)`` belief means (robot n's own, and what it communicates).
        covariances: ``(N, 3, 3)`` belief covariances.
        ess_fraction: ``(N,)`` ESS / M.
        last_actions: ``(N, 2)`` last normalized (clipped) actions.
    """
    n = config.n_robots
    width, height = config.world.width_m, config.world.height_m
    diagonal = float(np.hypot(width, height))
    range_max = config.sensors.range_max_m
    obs = np.zeros((n, layout.size), dtype=np.float64)
    s = {name: part.start for name, part in layout.slices.items()}
    obs[:, layout.slices["laser"]] = scan / range_max
    obs[:, s["belief_position"]] = 2 * estimates[:, 0] / width - 1
    obs[:, s["belief_position"] + 1] = 2 * estimates[:, 1] / height - 1
    obs[:, s["belief_heading"]] = np.cos(estimates[:, 2])
    obs[:, s["belief_heading"] + 1] = np.sin(estimates[:, 2])
    position_std = np.sqrt(np.maximum(0.5 * (covariances[:, 0, 0] + covariances[:, 1, 1]), 0.0))
    obs[:, s["belief_spread"]] = position_std / diagonal
    obs[:, s["belief_spread"] + 1] = np.sqrt(np.maximum(covariances[:, 2, 2], 0.0)) / np.pi
    obs[:, s["belief_ess"]] = ess_fraction
    visible = detections.visible
    robots = np.arange(1, n + 1)
    sees_beacon = visible[robots, BEACON]
    column = s["beacon_detection"]
    obs[:, column] = sees_beacon
    obs[:, column + 1] = np.where(sees_beacon, detections.ranges[robots, BEACON] / range_max, 0.0)
    obs[:, column + 2] = np.where(sees_beacon, detections.bearings[robots, BEACON] / np.pi, 0.0)
    obs[:, column + 3] = visible[BEACON, robots]
    if n > 1:
        me, other = np.nonzero(~np.eye(n, dtype=bool))  # row-major: teammates in index order, self skipped
        sees = visible[me + 1, other + 1]
        part = np.empty((n * (n - 1), 4))
        part[:, 0] = sees
        part[:, 1] = np.where(sees, detections.ranges[me + 1, other + 1] / range_max, 0.0)
        part[:, 2] = np.where(sees, detections.bearings[me + 1, other + 1] / np.pi, 0.0)
        part[:, 3] = visible[other + 1, me + 1]
        obs[:, layout.slices["teammate_detections"]] = part.reshape(n, -1)
        delta = estimates[other, :2] - estimates[me, :2]
        cos, sin = np.cos(estimates[me, 2]), np.sin(estimates[me, 2])
        relative_heading = estimates[other, 2] - estimates[me, 2]
        part = np.empty((n * (n - 1), 5))
        part[:, 0] = (cos * delta[:, 0] + sin * delta[:, 1]) / diagonal
        part[:, 1] = (-sin * delta[:, 0] + cos * delta[:, 1]) / diagonal
        part[:, 2] = np.cos(relative_heading)
        part[:, 3] = np.sin(relative_heading)
        part[:, 4] = position_std[other] / diagonal
        obs[:, layout.slices["teammate_estimates"]] = part.reshape(n, -1)
    obs[:, layout.slices["last_command"]] = last_actions
    return np.clip(obs, layout.low, layout.high).astype(np.float32)
