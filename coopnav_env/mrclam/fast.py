"""A numba-compiled drop-in for :class:`~coopnav_env.kinematics.UnicycleModel`.

Same exact-arc integration and angle wrapping (equal to rounding), fused into one loop:
profiling the replay showed the numpy version's temporaries (sinc, wrap, the
broadcast output) to be the largest single cost. Without numba the plain model
is used.
"""

from __future__ import annotations

import math

import numpy as np

from coopnav_env.kinematics import FloatArray, MotionModel, UnicycleModel

try:
    import numba
except ImportError:  # numba is the optional "fast" extra
    numba = None  # type: ignore[assignment]


def _arc_kernel(poses: FloatArray, speed: FloatArray, yaw_rate: FloatArray, dt: float, out: FloatArray) -> None:
    for i in range(poses.shape[0]):
        theta = poses[i, 2]
        dtheta = yaw_rate[i] * dt
        half = 0.5 * dtheta
        chord = speed[i] * dt * (math.sin(half) / half if half != 0.0 else 1.0)
        mid = theta + half
        out[i, 0] = poses[i, 0] + chord * math.cos(mid)
        out[i, 1] = poses[i, 1] + chord * math.sin(mid)
        heading = theta + dtheta
        # Poses arrive wrapped and |dtheta| < pi per step, so one shift reaches (-pi, pi]; mod is the fallback.
        if heading > math.pi:
            heading -= 2.0 * math.pi
        elif heading <= -math.pi:
            heading += 2.0 * math.pi
        if not -math.pi < heading <= math.pi:
            heading = math.pi - np.mod(math.pi - heading, 2.0 * math.pi)
        out[i, 2] = heading


_compiled = numba.njit(cache=True)(_arc_kernel) if numba is not None else None


class FastUnicycleModel:
    """Differential drive, u0 = speed v [m/s], u1 = yaw rate omega [rad/s] (numba when available)."""

    def __init__(self) -> None:
        self._fallback: MotionModel = UnicycleModel()

    @property
    def compiled(self) -> bool:
        """Whether the numba kernel is in use."""
        return _compiled is not None

    def step(self, poses: FloatArray, u0: FloatArray, u1: FloatArray, dt: float) -> FloatArray:
        """Advance ``poses (..., 3)`` by ``dt`` [s] under inputs broadcast to ``poses.shape[:-1]``."""
        if _compiled is None:
            return self._fallback.step(poses, u0, u1, dt)
        poses = np.asarray(poses, dtype=np.float64)
        speed = np.asarray(u0, dtype=np.float64)
        yaw_rate = np.asarray(u1, dtype=np.float64)
        shape = poses.shape[:-1]
        # Broadcasting costs more than the kernel for 2500 particles, so only when shapes differ.
        if speed.shape != shape or yaw_rate.shape != shape:
            shape = np.broadcast_shapes(shape, speed.shape, yaw_rate.shape)
            poses = np.broadcast_to(poses, (*shape, 3))
            speed = np.broadcast_to(speed, shape)
            yaw_rate = np.broadcast_to(yaw_rate, shape)
        flat = poses.reshape(-1, 3)
        out = np.empty((flat.shape[0], 3))
        _compiled(flat, speed.reshape(-1), yaw_rate.reshape(-1), float(dt), out)
        return out.reshape((*shape, 3))
