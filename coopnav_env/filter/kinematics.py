"""Angle helpers and motion models, vectorized over any leading shape.

Poses are arrays ``(..., 3)`` of ``(x [m], y [m], theta [rad])``. Both models
integrate constant inputs over ``dt`` exactly (motion on a circular arc), so
no step size bias enters the particle filter.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles [rad] to the interval (-pi, pi]."""
    a = np.asarray(angle, dtype=np.float64)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def _arc_step(poses: FloatArray, speed: FloatArray, yaw_rate: FloatArray, dt: float) -> FloatArray:
    theta = poses[..., 2]
    dtheta = yaw_rate * dt
    distance = speed * dt
    # sin(th + d) - sin(th) = 2 cos(th + d/2) sin(d/2): the sinc form has no 0/0 at d = 0.
    chord = distance * np.sinc(dtheta / (2.0 * np.pi))
    mid = theta + 0.5 * dtheta
    out = np.empty(np.broadcast_shapes(poses.shape, (*np.shape(dtheta), 3)), dtype=np.float64)
    out[..., 0] = poses[..., 0] + chord * np.cos(mid)
    out[..., 1] = poses[..., 1] + chord * np.sin(mid)
    out[..., 2] = wrap_angle(theta + dtheta)
    return out


class MotionModel(Protocol):
    """A motion model maps poses and two control inputs to new poses."""

    def step(self, poses: FloatArray, u0: FloatArray, u1: FloatArray, dt: float) -> FloatArray:
        """Advance ``poses`` by ``dt`` [s] under inputs ``u0``, ``u1`` (broadcast)."""
        ...


@dataclass(frozen=True)
class BicycleModel:
    """Kinematic bicycle (paper eq. 5): u0 = speed v [m/s], u1 = steering phi [rad].

    ``x' = v cos(theta)``, ``y' = v sin(theta)``, ``theta' = v tan(phi) / l``.
    """

    wheelbase_m: float

    def step(self, poses: FloatArray, u0: FloatArray, u1: FloatArray, dt: float) -> FloatArray:
        speed = np.asarray(u0, dtype=np.float64)
        yaw_rate = speed * np.tan(np.asarray(u1, dtype=np.float64)) / self.wheelbase_m
        return _arc_step(poses, speed, yaw_rate, dt)


@dataclass(frozen=True)
class UnicycleModel:
    """Differential drive: u0 = speed v [m/s], u1 = yaw rate omega [rad/s]."""

    def step(self, poses: FloatArray, u0: FloatArray, u1: FloatArray, dt: float) -> FloatArray:
        return _arc_step(poses, np.asarray(u0, dtype=np.float64), np.asarray(u1, dtype=np.float64), dt)
