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

With numba, :func:`advance_spaces` and :func:`read_spaces` run a batch's whole substep loop and
pose read in one compiled call each: the same native functions (``cpSpaceEachBody`` with the
batched iterators, ``cpSpaceStep``), called through their addresses in the same order, so the
bodies move to the same bits (0.79 against 0.32 ms a step for 64 worlds of three robots).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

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

    def native_handle(self) -> tuple[int, int, int]:
        """Addresses of the space, the batched-data struct and its float array, for :func:`advance_spaces`.

        Valid while these records live (the world keeps them; a pickled world builds new ones).
        """
        return tuple(int(ffi.cast("uintptr_t", pointer)) for pointer in (self._space, self._data, self._buffer._float_arr))  # type: ignore[return-value]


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


NATIVE_FUNCTIONS = np.array([int(ffi.cast("uintptr_t", f)) for f in (_GET, _SET, ffi.addressof(lib, "cpSpaceEachBody"),
                                                                 ffi.addressof(lib, "cpSpaceStep"))]
                            + [ffi.offsetof("pmFloatArray", "num"), ffi.offsetof("pmFloatArray", "arr")], dtype=np.uint64)
"""Addresses of the get and set iterators, ``cpSpaceEachBody`` and ``cpSpaceStep`` (the compiled loops' calls),
then the offsets of pymunk's float array's count and values: passed as an argument, not read as globals, which
numba would freeze into its cache (a pymunk upgrade does not invalidate it)."""
assert ffi.sizeof(ffi.typeof("pmFloatArray").fields[0][1].type) == 4 and ffi.sizeof("cpFloat") == 8


def _advance_spaces(
    handles: np.ndarray, width: int, robot_rows: np.ndarray, control_rows: np.ndarray, speed: np.ndarray,
    yaw_rate: np.ndarray, substeps: int, h: float, functions: np.ndarray,
) -> None:
    # advance_worlds' loop in compiled code: for each space e (handles[e]: space, data, float array) and substep,
    # the records read, drive_controls on them, written back, then cpSpaceStep: the same native calls in the same
    # order as the Python loop, and the same arithmetic, so the same bits.
    get, put, each_body, step, count_at, values_at = (functions[0], functions[1], functions[2], functions[3],
                                                      functions[4], functions[5])
    for e in range(handles.shape[0]):
        space, data, array = handles[e, 0], handles[e, 1], handles[e, 2]
        count_of = numba.carray(_int32_at(array + count_at), 1)
        for _ in range(substeps):
            count_of[0] = 0
            _call_three(each_body, space, get, data)
            count = count_of[0]
            records = numba.carray(_double_at(_load_word(array + values_at, 0)), (count // width, width))
            drive_controls(records, robot_rows[e], control_rows[e], speed[e], yaw_rate[e])
            count_of[0] = 0
            _call_three(each_body, space, put, data)
            count_of[0] = count
            _call_step(step, space, h)


def _read_spaces(handles: np.ndarray, width: int, robot_rows: np.ndarray, functions: np.ndarray, out: np.ndarray) -> None:
    # read_poses' loop in compiled code: each space's pose records, then poses_from_records on them.
    get, each_body, count_at, values_at = functions[0], functions[2], functions[4], functions[5]
    for e in range(handles.shape[0]):
        space, data, array = handles[e, 0], handles[e, 1], handles[e, 2]
        count_of = numba.carray(_int32_at(array + count_at), 1)
        count_of[0] = 0
        _call_three(each_body, space, get, data)
        count = count_of[0]
        records = numba.carray(_double_at(_load_word(array + values_at, 0)), (count // width, width))
        poses_from_records(records, robot_rows[e], out[e])


advance_spaces: Any = None
"""The compiled :func:`_advance_spaces` (None without numba: the worlds then loop in Python)."""
read_spaces: Any = None
"""The compiled :func:`_read_spaces` (None without numba)."""

if NUMBA_AVAILABLE:
    import numba
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic

    from coopnav_env.filter.resample_kernels import _load_word  # the uint64 at an address (the values' pointer)

    def _pointer_intrinsic(element: types.Type) -> Any:
        @intrinsic
        def cast(typingctx: object, address: types.Type) -> object:
            # The uint64 address as a typed pointer (for numba.carray).
            def codegen(context: Any, builder: ir.IRBuilder, signature: object, args: list[ir.Value]) -> ir.Value:
                return builder.inttoptr(args[0], context.get_value_type(types.CPointer(element)))

            return types.CPointer(element)(types.uint64), codegen

        return cast

    @intrinsic
    def _call_three_intrinsic(typingctx: object, function: types.Type, a: types.Type, b: types.Type, c: types.Type) -> object:
        # void function(void *, void *, void *) at address ``function`` (cpSpaceEachBody).
        def codegen(context: Any, builder: ir.IRBuilder, signature: object, args: list[ir.Value]) -> ir.Value:
            void_ptr = ir.IntType(8).as_pointer()
            kind = ir.FunctionType(ir.VoidType(), [void_ptr, void_ptr, void_ptr])
            builder.call(builder.inttoptr(args[0], kind.as_pointer()), [builder.inttoptr(x, void_ptr) for x in args[1:]])
            return context.get_dummy_value()

        return types.none(types.uint64, types.uint64, types.uint64, types.uint64), codegen

    @intrinsic
    def _call_step_intrinsic(typingctx: object, function: types.Type, space: types.Type, h: types.Type) -> object:
        # void function(void *, double) at address ``function`` (cpSpaceStep).
        def codegen(context: Any, builder: ir.IRBuilder, signature: object, args: list[ir.Value]) -> ir.Value:
            void_ptr = ir.IntType(8).as_pointer()
            kind = ir.FunctionType(ir.VoidType(), [void_ptr, ir.DoubleType()])
            builder.call(builder.inttoptr(args[0], kind.as_pointer()), [builder.inttoptr(args[1], void_ptr), args[2]])
            return context.get_dummy_value()

        return types.none(types.uint64, types.uint64, types.float64), codegen

    _int32_at: Any = _pointer_intrinsic(types.int32)
    _double_at: Any = _pointer_intrinsic(types.float64)
    _call_three: Any = _call_three_intrinsic
    _call_step: Any = _call_step_intrinsic
    drive_controls = numba.njit(cache=True)(drive_controls)
    poses_from_records = numba.njit(cache=True)(poses_from_records)
    advance_spaces = numba.njit(cache=True)(_advance_spaces)
    read_spaces = numba.njit(cache=True)(_read_spaces)
