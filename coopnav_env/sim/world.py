"""The pymunk world: arena walls, static obstacles, the beacon and car-like robots.

A new :class:`World` (and ``pymunk.Space``) is built on every reset: a rewound
space keeps cached contact impulses, so runs would not repeat. Robots are
dynamic boxes whose velocity is set from the bicycle model at every physics
substep; pymunk resolves contacts, so a blocked robot really stops or slides
while its odometry still reports the commanded motion.

:class:`BatchWorld` drives E such worlds (one space each) in one tight loop:
velocities are written and poses read through :mod:`coopnav_env.sim.bodies`
(one bulk call per space instead of an attribute write per body). A single
:class:`World` runs the same code as a batch of one.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import pymunk
from numpy.typing import NDArray

from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.config import CircleObstacle, EnvConfig, Obstacle
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.sim import bodies
from coopnav_env.sim.arena import default_start_poses as default_start_poses  # re-exported: the env and tasks import them here
from coopnav_env.sim.arena import obstacle_bounding_circle as obstacle_bounding_circle
from coopnav_env.sim.arena import random_obstacles
from coopnav_env.sim.bodies import MOTION_FIELDS, POSE_FIELDS, BodyRecords, drive_controls, poses_from_records
from coopnav_env.sim.raycast import RayGeometry

ROBOT_COLLISION_TYPE = 1


def _count_collision(arbiter: pymunk.Arbiter, space: pymunk.Space, counts: NDArray[np.int64]) -> None:
    for shape in arbiter.shapes:
        body = shape.body
        if shape.collision_type == ROBOT_COLLISION_TYPE and body is not None and body.body_type == pymunk.Body.DYNAMIC:
            counts[shape.robot_index] += 1  # type: ignore[attr-defined]


def _box_segments_kernel(poses: FloatArray, half: FloatArray, out: FloatArray) -> None:
    # The numpy formula of World.robot_box_segments, term for term (so bit for bit), into
    # out (E, 4N, 4): corner j of robot i starts edge 4i + j and ends edge 4i + j - 1.
    for e in range(poses.shape[0]):
        for i in range(poses.shape[1]):
            c, s = math.cos(poses[e, i, 2]), math.sin(poses[e, i, 2])
            for j in range(4):
                x = poses[e, i, 0] + c * half[j, 0] - s * half[j, 1]
                y = poses[e, i, 1] + s * half[j, 0] + c * half[j, 1]
                out[e, 4 * i + j, 0] = x
                out[e, 4 * i + j, 1] = y
                out[e, 4 * i + (j + 3) % 4, 2] = x
                out[e, 4 * i + (j + 3) % 4, 3] = y


if NUMBA_AVAILABLE:
    import numba

    _box_segments_kernel = numba.njit(cache=True)(_box_segments_kernel)


class World:
    """Physics and geometry of one episode.

    Args:
        config: the environment configuration.
        start_poses: ``(N, 3)`` initial robot poses [m, rad].
        rng: the env's generator (random obstacles).
    """

    def __init__(self, config: EnvConfig, start_poses: FloatArray, rng: np.random.Generator) -> None:
        self.config = config
        world = config.world
        beacon_xy = np.asarray(config.beacon.position_m, dtype=np.float64)
        keep_free = np.vstack([beacon_xy[None, :], start_poses[:, :2]])
        self.obstacles: tuple[Obstacle, ...] = world.obstacles + random_obstacles(world, keep_free, rng)
        self.beacon_xy = beacon_xy
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.collision_counts: NDArray[np.int64] = np.zeros(len(start_poses), dtype=np.int64)
        self.space.on_collision(ROBOT_COLLISION_TYPE, None, begin=_count_collision, data=self.collision_counts)
        self._add_static_geometry()
        self.controls: list[pymunk.Body] = []
        self.bodies = [self._add_robot(i, pose) for i, pose in enumerate(start_poses)]
        self._check_start_free(start_poses)
        self._build_static_arrays()
        self._attach_records()
        self.batch = BatchWorld([self])
        """This world as a batch of one (what :mod:`coopnav_env.sim.sensors` works on)."""

    def _attach_records(self) -> None:
        self._motion = BodyRecords(self.space, MOTION_FIELDS)
        self._pose_records = BodyRecords(self.space, POSE_FIELDS)
        self._robot_rows = self._motion.rows(self.bodies)
        self._control_rows = self._motion.rows(self.controls)
        self._pose_rows = self._pose_records.rows(self.bodies)
        self._native_handles = (self._motion.native_handle(), self._pose_records.native_handle())

    def __getstate__(self) -> dict[str, object]:
        state = self.__dict__.copy()
        del state["_motion"], state["_pose_records"]  # views on pymunk's native buffers: rebuilt on load
        del state["_native_handles"]  # their addresses, likewise
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._attach_records()

    def _add_static_geometry(self) -> None:
        w, h = self.config.world.width_m, self.config.world.height_m
        static = self.space.static_body
        corners = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]
        shapes: list[pymunk.Shape] = [pymunk.Segment(static, corners[i], corners[(i + 1) % 4], 0.0) for i in range(4)]
        for obstacle in self.obstacles:
            if isinstance(obstacle, CircleObstacle):
                shapes.append(pymunk.Circle(static, obstacle.radius_m, obstacle.center_m))
            else:
                shapes.append(pymunk.Poly(static, list(obstacle.vertices_m)))
        shapes.append(pymunk.Circle(static, self.config.beacon.radius_m, tuple(self.beacon_xy)))
        for shape in shapes:
            shape.friction = 0.5
            shape.elasticity = 0.0
        self.space.add(*shapes)

    def _add_robot(self, index: int, pose: FloatArray) -> pymunk.Body:
        robot = self.config.robot
        body = pymunk.Body(1.0, pymunk.moment_for_box(1.0, (robot.length_m, robot.width_m)))
        body.position = (float(pose[0]), float(pose[1]))
        body.angle = float(pose[2])
        shape = pymunk.Poly.create_box(body, (robot.length_m, robot.width_m))
        shape.collision_type = ROBOT_COLLISION_TYPE
        shape.robot_index = index  # type: ignore[attr-defined]
        shape.friction = 0.5
        shape.elasticity = 0.0
        # A kinematic control body drags the robot through force-limited joints (pymunk's
        # "tank" pattern): contacts, which are not force limited, win, so a robot pushing
        # an obstacle stops instead of tunnelling through it.
        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        control.position = body.position
        pivot = pymunk.PivotJoint(control, body, (0, 0), (0, 0))
        pivot.max_bias = 0.0
        pivot.max_force = 50.0
        gear = pymunk.GearJoint(control, body, 0.0, 1.0)
        gear.error_bias = 0.0
        gear.max_bias = 0.0
        gear.max_force = 50.0
        self.space.add(body, shape, control, pivot, gear)
        self.controls.append(control)
        return body

    def _check_start_free(self, start_poses: FloatArray) -> None:
        for index, body in enumerate(self.bodies):
            for shape in body.shapes:
                hits = [hit for hit in self.space.shape_query(shape) if hit.shape is not None and hit.shape.body is not body]
                if hits:
                    raise ValueError(f"start pose {start_poses[index].tolist()} of robot_{index} overlaps an obstacle or robot")

    def _build_static_arrays(self) -> None:
        """Segments ``(S, 4)`` and circles ``(C, 3)`` of walls, obstacles and beacon."""
        w, h = self.config.world.width_m, self.config.world.height_m
        corners = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
        segments = [np.hstack([corners, np.roll(corners, -1, axis=0)])]
        circles = []
        for obstacle in self.obstacles:
            if isinstance(obstacle, CircleObstacle):
                circles.append([*obstacle.center_m, obstacle.radius_m])
            else:
                vertices = np.asarray(obstacle.vertices_m, dtype=np.float64)
                segments.append(np.hstack([vertices, np.roll(vertices, -1, axis=0)]))
        self.obstacle_segments: FloatArray = np.vstack(segments)
        self.obstacle_circles: FloatArray = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
        self.beacon_circle: FloatArray = np.array([[*self.beacon_xy, self.config.beacon.radius_m]])
        robot = self.config.robot
        self._box_corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64) * [
            robot.length_m / 2,
            robot.width_m / 2,
        ]

    @property
    def n_robots(self) -> int:
        return len(self.bodies)

    def robot_poses(self) -> FloatArray:
        """True poses ``(N, 3)`` [m, rad] (ground truth: never for observations)."""
        return read_poses([self])[0]

    def collisions(self) -> NDArray[np.int64]:
        """Collisions begun so far per robot ``(N,)``."""
        return self.collision_counts.copy()

    def advance(self, speed: FloatArray, steering: FloatArray, dt: float) -> None:
        """Drive every robot with true inputs ``speed (N,)`` [m/s], ``steering (N,)`` [rad] for ``dt`` [s]."""
        advance_worlds([self], np.asarray(speed)[None], np.asarray(steering)[None], dt)

    def robot_box_segments(self, poses: FloatArray) -> FloatArray:
        """Edges ``(..., 4N, 4)`` of the robot boxes at ``poses (..., N, 3)``, robot by robot (edges 4i..4i+3 are robot i's)."""
        half = self._box_corners
        cos, sin = np.cos(poses[..., 2:3]), np.sin(poses[..., 2:3])
        segments = np.empty((*poses.shape[:-1], 4, 4))
        segments[..., 0] = poses[..., 0:1] + cos * half[:, 0] - sin * half[:, 1]
        segments[..., 1] = poses[..., 1:2] + sin * half[:, 0] + cos * half[:, 1]
        segments[..., 2:] = segments[..., [1, 2, 3, 0], :2]  # each edge ends where the next begins
        return segments.reshape(*poses.shape[:-2], -1, 4)

    def write_box_segments(self, poses: FloatArray, out: FloatArray) -> None:
        """:meth:`robot_box_segments` of ``poses (E, N, 3)`` written into ``out (E, 4N, 4)`` (numba when installed)."""
        _box_segments_kernel(poses, self._box_corners, out)


@dataclasses.dataclass(frozen=True)
class NativeWorlds:
    """E worlds' native handles (:meth:`BodyRecords.native_handle`) and body rows, for the compiled loops."""

    motion: NDArray[np.uint64]  # (E, 3) the motion records' space, data and float array addresses
    poses: NDArray[np.uint64]  # (E, 3) the pose records'
    robot_rows: NDArray[np.int64]  # (E, N) each robot's row in the motion records
    control_rows: NDArray[np.int64]  # (E, N) its control body's
    pose_rows: NDArray[np.int64]  # (E, N) each robot's row in the pose records


def native_worlds(worlds: Sequence[World]) -> NativeWorlds:
    """:class:`NativeWorlds` of ``worlds`` (valid while they live)."""
    return NativeWorlds(
        np.array([w._native_handles[0] for w in worlds], dtype=np.uint64).reshape(-1, 3),
        np.array([w._native_handles[1] for w in worlds], dtype=np.uint64).reshape(-1, 3),
        np.array([w._robot_rows for w in worlds], dtype=np.int64),
        np.array([w._control_rows for w in worlds], dtype=np.int64),
        np.array([w._pose_rows for w in worlds], dtype=np.int64),
    )


def advance_worlds(
    worlds: Sequence[World], speed: FloatArray, steering: FloatArray, dt: float, natives: NativeWorlds | None = None
) -> None:
    """Drive E worlds' robots (same config) with ``speed (E, N)`` [m/s], ``steering (E, N)`` [rad] for ``dt`` [s].

    Each world's space is stepped ``physics_substeps`` times; before every substep
    each control body gets its robot's speed along the robot's current heading and
    the bicycle model's yaw rate, written for all bodies of the space in one call.
    With numba the whole loop is one compiled call (``natives``: the worlds' :func:`native_worlds`,
    built here when None).
    """
    if len(worlds) == 0:
        return
    config = worlds[0].config
    substeps = config.world.physics_substeps
    h = dt / substeps
    speed = np.asarray(speed, dtype=np.float64)
    yaw_rate = speed * np.tan(steering) / config.robot.wheelbase_m
    if speed.shape != (len(worlds), worlds[0].n_robots) or yaw_rate.shape != speed.shape:
        raise ValueError(
            f"speed and steering must have shape (n_envs, n_robots) = {(len(worlds), worlds[0].n_robots)}, "
            f"got {speed.shape} and {np.shape(steering)}"
        )
    if bodies.advance_spaces is not None:
        natives = native_worlds(worlds) if natives is None else natives
        bodies.advance_spaces(natives.motion, worlds[0]._motion.width, natives.robot_rows, natives.control_rows,
                              np.ascontiguousarray(speed), np.ascontiguousarray(yaw_rate), substeps, h,
                              bodies.NATIVE_FUNCTIONS)  # fmt: skip
        return
    for world, v, omega in zip(worlds, speed, yaw_rate):
        motion, robots, controls = world._motion, world._robot_rows, world._control_rows
        for _ in range(substeps):
            drive_controls(motion.read(), robots, controls, v, omega)
            motion.write()
            motion.step(h)


def read_poses(worlds: Sequence[World], out: FloatArray | None = None, natives: NativeWorlds | None = None) -> FloatArray:
    """True poses ``(E, N, 3)`` [m, rad] of E worlds' robots, headings in (-pi, pi] (ground truth)."""
    if out is None:
        out = np.empty((len(worlds), worlds[0].n_robots if worlds else 0, 3))
    if bodies.read_spaces is not None and len(worlds):
        natives = native_worlds(worlds) if natives is None else natives
        bodies.read_spaces(natives.poses, worlds[0]._pose_records.width, natives.pose_rows, bodies.NATIVE_FUNCTIONS, out)
        return out
    for world, poses in zip(worlds, out):
        poses_from_records(world._pose_records.read(), world._pose_rows, poses)
    return out


def same_but_obstacles(a: EnvConfig, b: EnvConfig) -> bool:
    """Whether configs ``a`` and ``b`` agree in everything but ``world.obstacles`` (per-env layouts of a task)."""
    if a is b:
        return True
    return dataclasses.replace(a, world=dataclasses.replace(a.world, obstacles=b.world.obstacles)) == b


class BatchWorld:
    """E worlds of one configuration (one ``pymunk.Space`` each), driven and read together.

    Args:
        worlds: the E worlds (same ``config`` but for the obstacles, which a task draws per episode).

    Raises:
        ValueError: when ``worlds`` is empty or their configurations differ.
    """

    def __init__(self, worlds: Sequence[World]) -> None:
        if len(worlds) == 0:
            raise ValueError("a BatchWorld needs at least one world")
        config = worlds[0].config
        if any(not same_but_obstacles(w.config, config) for w in worlds):
            raise ValueError("every world of a BatchWorld must share one EnvConfig (obstacles may differ)")
        self.config = config
        self.worlds: list[World] = list(worlds)
        self.version = 0
        """Counts :meth:`replace` calls: sensors rebuild their per-env geometry when it changes."""
        self._poses = np.empty((len(worlds), worlds[0].n_robots, 3))
        self._natives: NativeWorlds | None = None
        self._build_geometry()

    def __getstate__(self) -> dict[str, object]:
        state = self.__dict__.copy()
        state["_natives"] = None  # native addresses: rebuilt after a load
        return state

    @property
    def natives(self) -> NativeWorlds:
        """The worlds' native handles and body rows (:func:`native_worlds`), kept until :meth:`replace_many`."""
        if self._natives is None:
            self._natives = native_worlds(self.worlds)
        return self._natives

    def _build_geometry(self) -> None:
        self.beacon_xy: FloatArray = np.stack([w.beacon_xy for w in self.worlds])
        """``(E, 2)`` beacon positions [m]."""
        self.los_geometry = RayGeometry.stack(
            [w.obstacle_segments for w in self.worlds], [w.obstacle_circles for w in self.worlds]
        )
        """Obstacles and walls of every env: what blocks a line of sight."""

    def replace(self, e: int, world: World) -> None:
        """Put a new episode's ``world`` in slot ``e`` (a reset of env e; the others run on).

        Raises:
            ValueError: when ``world`` has another configuration or ``e`` is out of range.
        """
        self.replace_many([e], [world])

    def replace_many(self, envs: Sequence[int], worlds: Sequence[World]) -> None:
        """:meth:`replace` for several envs at once (the geometry is restacked once)."""
        for e, world in zip(envs, worlds, strict=True):
            if not same_but_obstacles(world.config, self.config):
                raise ValueError("the new world must share the batch's EnvConfig (obstacles may differ)")
            if not 0 <= e < self.n_envs:
                raise ValueError(f"env index {e} out of range for {self.n_envs} envs")
            self.worlds[e] = world
        self._build_geometry()
        self._natives = None
        self.version += 1

    @classmethod
    def build(cls, config: EnvConfig, start_poses: FloatArray, rngs: Sequence[np.random.Generator]) -> BatchWorld:
        """One world per generator in ``rngs``, from ``start_poses (N, 3)`` or ``(E, N, 3)`` [m, rad]."""
        starts = np.broadcast_to(np.asarray(start_poses, dtype=np.float64), (len(rngs), config.n_robots, 3))
        return cls([World(config, starts[e], rng) for e, rng in enumerate(rngs)])

    @property
    def n_envs(self) -> int:
        return len(self.worlds)

    @property
    def n_robots(self) -> int:
        return self.worlds[0].n_robots

    def advance(self, speed: FloatArray, steering: FloatArray, dt: float) -> None:
        """Drive all robots with true inputs ``speed (E, N)`` [m/s], ``steering (E, N)`` [rad] for ``dt`` [s]."""
        advance_worlds(self.worlds, speed, steering, dt, self.natives)

    def robot_poses(self) -> FloatArray:
        """True poses ``(E, N, 3)`` [m, rad] (ground truth: never for observations)."""
        return read_poses(self.worlds, self._poses, self.natives).copy()

    def collisions(self) -> NDArray[np.int64]:
        """Collisions begun so far ``(E, N)`` per env and robot."""
        return np.stack([w.collision_counts for w in self.worlds])

    def robot_box_segments(self, poses: FloatArray) -> FloatArray:
        """Edges ``(E, 4N, 4)`` of the robot boxes at ``poses (E, N, 3)``."""
        return self.worlds[0].robot_box_segments(poses)
