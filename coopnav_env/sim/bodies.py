"""Bulk reads and writes of the bodies of one ``pymunk.Space`` (pymunk.batch).

One call per space reads the angle, velocity and angular velocity of every body
into a float64 record array, and one call writes them back, instead of a
Python attribute access per body and field. The records follow the space's
native body order (dynamic and kinematic bodies in insertion order, then the
static body); :class:`BodyRecords` finds each body's row by id once.

``pymunk.batch.get_space_bodies`` / ``set_space_bodies`` allocate a cffi struct
on every call, which cost as much as the attribute writes they replace (4.6 us
against 5.6 us per substep of three robots); here the struct is built once and
the same native iterators are called directly (1.9 us). The record array is a
numpy view on pymunk's own buffer, rebuilt if pymunk ever moves that buffer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pymunk
import pymunk.batch as pmbatch
from numpy.typing import NDArray
from pymunk._chipmunk_cffi import ffi, lib

from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.filter.kinematics import FloatArray

MOTION_FIELDS = pmbatch.BodyFields.ANGLE | pmbatch.BodyFields.VELOCITY | pmbatch.BodyFields.ANGULAR_VELOCITY
"""Record columns ``angle [rad], vx, vy [m/s], angular velocity [rad/s]``."""
POSE_FIELDS = pmbatch.BodyFields.ANGLE | pmbatch.BodyFields.POSITION
"""Record columns ``angle [rad], x, y [m]``."""
_GET = ffi.addressof(lib, "pmSpaceBodyGetIteratorFuncBatched")
_SET = ffi.addressof(lib, "pmSpaceBodySetIteratorFuncBatched")


class BodyRecords:
    """The bodies of one space as a ``(n_bodies, width)`` float64 array, read and written in bulk.

    Args:
        space: the space (its bodies must not be added or removed afterwards).
        fields: which ``pymunk.batch.BodyFields`` the columns hold (packing order of pymunk).
    """

    def __init__(self, space: pymunk.Space, fields: pmbatch.BodyFields) -> None:
        self._space = space._space
        self._buffer = pmbatch.Buffer()
        self._data = ffi.new("pmBatchedData *")
        self._data.fields = fields.value
        self._data.floatArray = self._buffer._float_arr
        self._data.intArray = self._buffer._int_arr
        self.width = pmbatch.get_body_layout(fields).float_stride
        ids = pmbatch.Buffer()
        pmbatch.get_space_bodies(space, pmbatch.BodyFields.BODY_ID, ids)
        self.body_ids: NDArray[np.uintp] = np.frombuffer(ids.int_buf(), dtype=np.uintp).copy()
        self._pointer = None
        self._view: FloatArray = np.empty((0, self.width))
        self.read()

    def rows(self, bodies: Sequence[pymunk.Body]) -> NDArray[np.int64]:
        """Record rows of ``bodies``, in their order.

        Raises:
            ValueError: when a body is not in the space.
        """
        where = {int(body_id): row for row, body_id in enumerate(self.body_ids)}
        missing = [b for b in bodies if b.id not in where]
        if missing:
            raise ValueError(f"{len(missing)} bodies are not in the space of these records")
        return np.array([where[b.id] for b in bodies], dtype=np.int64)

    def read(self) -> FloatArray:
        """Fresh records ``(n_bodies, width)`` (a view, valid until the next ``read``)."""
        array = self._buffer._float_arr
        array.num = 0
        lib.cpSpaceEachBody(self._space, _GET, self._data)
        if array.arr != self._pointer:  # pymunk grew (moved) its buffer: view it anew
            self._pointer = array.arr
            raw = ffi.buffer(array.arr, ffi.sizeof("cpFloat") * array.num)
            self._view = np.frombuffer(raw, dtype=np.float64).reshape(-1, self.width)
        return self._view

    def step(self, dt: float) -> None:
        """Step the space by ``dt`` [s] with one native call.

        ``pymunk.Space.step`` adds Python bookkeeping around ``cpSpaceStep`` for
        shapes added or removed inside callbacks and post-step callbacks; the
        world registers neither (its begin handler only counts), so the native
        step alone does the same.
        """
        lib.cpSpaceStep(self._space, dt)

    def write(self) -> None:
        """Apply the records (as last read and then edited) to the bodies."""
        array = self._buffer._float_arr
        count = array.num
        array.num = 0
        lib.cpSpaceEachBody(self._space, _SET, self._data)
        array.num = count


def drive_controls(
    records: FloatArray, robot_rows: NDArray[np.int64], control_rows: NDArray[np.int64], speed: FloatArray, yaw_rate: FloatArray
) -> None:
    # Each control body moves at the robot's speed along the robot's current heading
    # (motion records: angle, vx, vy, angular velocity); math.cos is libm, as before batching.
    for i in range(robot_rows.shape[0]):
        angle = records[robot_rows[i], 0]
        row = control_rows[i]
        records[row, 1] = speed[i] * math.cos(angle)
        records[row, 2] = speed[i] * math.sin(angle)
        records[row, 3] = yaw_rate[i]


def poses_from_records(records: FloatArray, robot_rows: NDArray[np.int64], out: FloatArray) -> None:
    # Pose records: angle, x, y. Headings wrapped to (-pi, pi] by libm atan2 (as before batching).
    for i in range(robot_rows.shape[0]):
        row = robot_rows[i]
        angle = records[row, 0]
        out[i, 0] = records[row, 1]
        out[i, 1] = records[row, 2]
        out[i, 2] = math.atan2(math.sin(angle), math.cos(angle))


if NUMBA_AVAILABLE:
    import numba

    drive_controls = numba.njit(cache=True)(drive_controls)
    poses_from_records = numba.njit(cache=True)(poses_from_records)
