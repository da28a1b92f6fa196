"""The competition's per-robot logic for E envs at once: guided commands, route progress, rewards, features.

:class:`BatchTask` holds what a task adds to the env for E envs x N robots as arrays:
each robot's path follower and hold timer (:mod:`coopnav_env.tasks.guided`), its route
progress tracker on the true pose (the reward's), loop times, collisions and broadcasts.
The per-robot work runs in compiled loops (:mod:`coopnav_env.nav.nav_kernels`), robot by
robot, so env k of a batch gets the numbers a batch of one gets, bit for bit.
:class:`~coopnav_env.tasks.task_env.CoopNavTaskEnv` is its E = 1 user and
:class:`~coopnav_env.tasks.task_vector_env.VectorCoopNavTaskEnv` its batched one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.config import EnvConfig
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.nav.nav_kernels import (
    P_LOOKAHEAD,
    P_WINDOW,
    S_PROGRESS,
    S_TOTAL,
    PackedPaths,
    follow,
    heading,
    nearest,
    point,
    track,
    track_batch,
    wrap_s,
)
from coopnav_env.nav.navigation import FollowerRays, NavigationGains, follower_params
from coopnav_env.nav.paths import Path
from coopnav_env.sim.observation import Float32Array, ObservationLayout
from coopnav_env.sim.sensors import laser_ray_angles
from coopnav_env.tasks.guided import ACTION_SIZES, BROADCAST_SIZE, N_ROUTE_FEATURES, STOP_FRACTION

MODE_CODES = {"direct": 0, "guided": 1, "guided_stop": 2, "guided_hold": 3}
MAX_ACTION = max(ACTION_SIZES.values())
LAP_FRACTION = 0.95  # credited progress that closes a lap: leaves room for detours around obstacles
ROUTE_CORRIDOR_M = 2.5  # progress counts within this distance of the route [m]
CROSS_TRACK_SCALE_M = 3.0  # the cross-track feature saturates at this distance [m]
MAX_OFFSET_M = 1.0  # default lateral offset at a_offset = 1 [m] (the task's max_offset_m)
# After a longest standstill W a robot drives at full speed for RELEASE_FRACTION * W: a policy that stops whenever
# it may still drives a quarter of the time, one loop in the budget of four loop times (tasks.teams).
RELEASE_FRACTION = 1.0 / 3.0


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the competition reward (see :mod:`coopnav_env.tasks.task_env`).

    ``error_reference_m`` [m] is for training rewards only (the competition's is 0): the error term becomes
    ``-error_weight_per_m * (error - error_reference_m)``. Summed over an episode of T steps that is
    ``-w * T * (mean error - reference)``, so a larger weight no longer pays for finishing sooner (with a reference of
    0 every step costs error, and a faster team saves steps, not error); near the team's typical error the term ranks
    episodes by their mean error.
    """

    error_weight_per_m: float = 0.1  # per step and metre of position error
    error_reference_m: float = 0.0  # error the error term is measured from [m]
    progress_weight_per_m: float = 1.0  # per metre of route progress
    loop_bonus: float = 20.0  # once per robot, when it closes its route
    unfinished_weight_per_m: float = 5.0  # at truncation, per metre of required route left undone
    collision_penalty: float = 1.0  # per new collision
    laps_required: int = 1

    def __post_init__(self) -> None:
        for name in ("error_weight_per_m", "error_reference_m", "progress_weight_per_m", "loop_bonus",
                     "unfinished_weight_per_m", "collision_penalty"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"RewardConfig.{name} must be finite and >= 0, got {value!r}")
        if self.laps_required < 1:
            raise ValueError(f"RewardConfig.laps_required must be >= 1, got {self.laps_required!r}")


def _decode_pose(row: Float32Array, pos: int, head: int, half_w: np.float32, half_h: np.float32) -> tuple[float, float, float]:
    # ObservationLayout.decode's pose: float32 arithmetic on the scaled position, atan2 of the heading's cos, sin.
    one = np.float32(1.0)
    x = (row[pos] + one) * half_w
    y = (row[pos + 1] + one) * half_h
    return float(x), float(y), math.atan2(float(row[head + 1]), float(row[head]))


def _commands(raw: Float32Array, actions: FloatArray, modes: NDArray[np.int64], active: NDArray[np.bool_],
              state: FloatArray, hold_left: NDArray[np.int64], wait: NDArray[np.int64], release_left: NDArray[np.int64],
              path_index: NDArray[np.int64], points: FloatArray,
              seg: FloatArray, seg_len: FloatArray, cum: FloatArray, n_seg: NDArray[np.int64], length: FloatArray,
              closed: NDArray[np.bool_], params: FloatArray, cos_a: FloatArray, sin_a: FloatArray, forward: FloatArray,
              front: NDArray[np.bool_], layout: NDArray[np.int64], half_w: np.float32, half_h: np.float32,
              range_max: float, min_hold_steps: int, hold_threshold: float, max_wait_steps: int,
              release_steps: int, max_offset: float, direct: FloatArray) -> None:
    # Guided actions of the active robots -> direct [speed, steering] (see tasks.guided); direct mode passes through.
    # max_wait_steps > 0 caps a standstill (hold or stop): after that many steps the robot drives at full speed
    # for release_steps (release_left), whatever it asks, and may then stop again.
    n_rays, pos, head = layout[0], layout[1], layout[2]
    ranges = np.empty(n_rays)
    for e in range(raw.shape[0]):
        for i in range(raw.shape[1]):
            if not active[e, i]:
                continue
            mode = modes[i]
            if mode == 0:
                direct[e, i, 0], direct[e, i, 1] = actions[e, i, 0], actions[e, i, 1]
                continue
            a0 = min(max(actions[e, i, 0], -1.0), 1.0)
            a1 = min(max(actions[e, i, 1], -1.0), 1.0)
            if mode == 3:
                hold_left[e, i] = max(hold_left[e, i] - 1, 0)
                if hold_left[e, i] == 0 and release_left[e, i] == 0 and min(max(actions[e, i, 2], -1.0), 1.0) > hold_threshold:
                    hold_left[e, i] = min_hold_steps
            speed = min(max(a0, 0.0), 1.0) if mode == 2 else min(max((a0 + 1.0) / 2.0, 0.0), 1.0)
            if hold_left[e, i] > 0:
                speed = 0.0
            if release_left[e, i] > 0:  # no hold starts while released; one under way ends
                release_left[e, i] -= 1
                hold_left[e, i] = 0
                speed = 1.0
            if max_wait_steps > 0:
                wait[e, i] = wait[e, i] + 1 if speed < STOP_FRACTION else 0
                if wait[e, i] >= max_wait_steps:  # the longest standstill: this step is its last
                    wait[e, i] = 0
                    release_left[e, i] = release_steps
            offset = a1 * max_offset
            row = raw[e, i]
            x, y, theta = _decode_pose(row, pos, head, half_w, half_h)
            for j in range(n_rays):
                ranges[j] = float(row[j]) * range_max
            p = path_index[i]
            robot = state[e, i]
            h = heading(seg[p], cum[p], n_seg[p], length[p], closed[p], robot[S_PROGRESS])
            # The offset shifts the pose the follower sees by -offset along the path normal.
            sx, sy = x - offset * -math.sin(h), y - offset * math.cos(h)
            v, steer = follow(points[p], seg[p], seg_len[p], cum[p], n_seg[p], length[p], closed[p], sx, sy, theta, ranges,
                              speed, params, cos_a, sin_a, forward, front, robot)
            # The follower's command is float32, as a scripted controller's action.
            direct[e, i, 0] = 0.0 if speed < STOP_FRACTION else float(np.float32(v))
            direct[e, i, 1] = float(np.float32(steer))


def _route(raw: Float32Array, state: FloatArray, path_index: NDArray[np.int64], points: FloatArray, seg: FloatArray,
           seg_len: FloatArray, cum: FloatArray, n_seg: NDArray[np.int64], length: FloatArray, closed: NDArray[np.bool_],
           params: FloatArray, layout: NDArray[np.int64], half_w: np.float32, half_h: np.float32, time: FloatArray,
           envs: NDArray[np.int64], out: FloatArray) -> None:
    # Route features of envs[r] (out row r) from the estimate: time, route position, bearing to the lookahead
    # point, cross-track distance.
    pos, head = layout[1], layout[2]
    for r in range(envs.shape[0]):
        e = envs[r]
        for i in range(raw.shape[1]):
            x, y, theta = _decode_pose(raw[e, i], pos, head, half_w, half_h)
            p = path_index[i]
            robot = state[e, i]
            s, delta = track(points[p], seg[p], seg_len[p], cum[p], n_seg[p], length[p], closed[p], x, y,
                             robot[S_PROGRESS], params[P_WINDOW], math.inf, math.inf)
            robot[S_PROGRESS] = s
            robot[S_TOTAL] += delta
            tx, ty = point(points[p], seg[p], seg_len[p], cum[p], n_seg[p], length[p], closed[p],
                           wrap_s(length[p], closed[p], s + params[P_LOOKAHEAD]))
            bearing = math.atan2(ty - y, tx - x) - theta
            cx, cy = point(points[p], seg[p], seg_len[p], cum[p], n_seg[p], length[p], closed[p], s)
            out[r, i, 0] = time[e]
            out[r, i, 1] = 2 * s / length[p] - 1
            out[r, i, 2] = math.cos(bearing)
            out[r, i, 3] = math.sin(bearing)
            out[r, i, 4] = min(math.hypot(cx - x, cy - y) / CROSS_TRACK_SCALE_M, 1.0)


def _nearest_rows(xy: FloatArray, path_index: NDArray[np.int64], points: FloatArray, seg: FloatArray, seg_len: FloatArray,
                  cum: FloatArray, n_seg: NDArray[np.int64], length: FloatArray, closed: NDArray[np.bool_],
                  out: FloatArray) -> None:
    for i in range(xy.shape[0]):
        p = path_index[i]
        out[i] = nearest(points[p], seg[p], seg_len[p], cum[p], n_seg[p], length[p], closed[p], xy[i, 0], xy[i, 1],
                         0.0, 0.0, False)


if NUMBA_AVAILABLE:
    import numba

    _decode_pose = numba.njit(cache=True, inline="always")(_decode_pose)
    _commands = numba.njit(cache=True)(_commands)
    _route = numba.njit(cache=True)(_route)
    _nearest_rows = numba.njit(cache=True)(_nearest_rows)


class BatchTask:
    """A task's state for E envs of one team (see the module docstring).

    Args:
        paths: each robot's route.
        required: whether each robot must close its route.
        config: the env config (robot, laser, ``dt_s``, ``max_cycles``; obstacles may differ per env).
        layout: the env's observation layout (the raw observation the task extends).
        n_envs: E.
        reward: competition reward weights.
        observation_version: 0, 1 or 2 (:func:`coopnav_env.tasks.guided.task_parts`).
        min_hold_s: shortest beacon hold in ``guided_hold`` [s].
        hold_threshold: ``a_hold`` above this starts a hold.
        max_wait_s: longest standstill of a robot in a guided mode [s] (a hold, its extensions and speeds below
            ``STOP_FRACTION`` alike); then it drives at full speed for a third of it (``RELEASE_FRACTION``)
            before it may stop again. None: no limit.
    """

    def __init__(self, paths: Sequence[Path], required: Sequence[bool], config: EnvConfig, layout: ObservationLayout,
                 n_envs: int, reward: RewardConfig, observation_version: int, min_hold_s: float, hold_threshold: float,
                 max_wait_s: float | None = None, max_offset_m: float = MAX_OFFSET_M) -> None:
        if not (math.isfinite(min_hold_s) and min_hold_s > 0):
            raise ValueError(f"min_hold_s must be > 0 [s], got {min_hold_s!r}")
        if max_wait_s is not None and not (math.isfinite(max_wait_s) and max_wait_s >= min_hold_s):
            raise ValueError(f"max_wait_s must be None or a finite time >= min_hold_s ({min_hold_s} s) [s], "
                             f"got {max_wait_s!r}")
        if not -1.0 <= hold_threshold < 1.0:
            raise ValueError(f"hold_threshold must be in [-1, 1), got {hold_threshold!r}")
        if not (math.isfinite(max_offset_m) and 0.0 < max_offset_m < ROUTE_CORRIDOR_M):
            raise ValueError(f"max_offset_m must be in (0, {ROUTE_CORRIDOR_M}) [m] (progress counts only inside the "
                             f"route's corridor), got {max_offset_m!r}")
        n = len(paths)
        unique: list[Path] = []
        for path in paths:
            if all(path is not other for other in unique):
                unique.append(path)
        self.paths = list(paths)
        self.path_index = np.array([next(k for k, u in enumerate(unique) if u is p) for p in paths], dtype=np.int64)
        self._packed = PackedPaths.pack(unique).arrays()
        self.lengths = np.array([p.length for p in paths])
        self.required = np.asarray(required, dtype=bool)
        self.reward = reward
        self.dt_s, self.max_cycles = config.dt_s, config.max_cycles
        self.observation_version = observation_version
        gains = NavigationGains()
        angles = laser_ray_angles(config.sensors)
        self._rays = FollowerRays.build(angles, config.robot, gains)
        self._params = follower_params(gains, config.robot, config.sensors.range_max_m)
        self._layout = np.array([config.sensors.n_rays, layout.slices["belief_position"].start,
                                 layout.slices["belief_heading"].start], dtype=np.int64)
        self._half = (np.float32(layout.width_m) / np.float32(2.0), np.float32(layout.height_m) / np.float32(2.0))
        self._range_max = float(layout.range_max_m)
        max_step = 2.0 * config.robot.max_speed_mps * config.dt_s
        self.tracker_window_m, self.tracker_max_step_m = max(3.0, 4 * max_step), max_step
        self.min_hold_steps = max(math.ceil(min_hold_s / config.dt_s - 1e-9), 1)
        self.hold_threshold = hold_threshold
        self.max_wait_steps = 0 if max_wait_s is None else max(math.ceil(max_wait_s / config.dt_s - 1e-9), 1)
        self.release_steps = math.ceil(RELEASE_FRACTION * self.max_wait_steps - 1e-9)
        self.max_offset_m = float(max_offset_m)
        self.cap_m = reward.laps_required * LAP_FRACTION * self.lengths
        self.n_envs = n_envs
        shape = (n_envs, n)
        self.follower = np.zeros((*shape, 7))
        self.hold_left = np.zeros(shape, dtype=np.int64)
        self.wait = np.zeros(shape, dtype=np.int64)  # steps of the current standstill (with max_wait_s)
        self.release_left = np.zeros(shape, dtype=np.int64)  # steps of forced driving after a longest standstill
        self.track_s, self.track_total = np.zeros(shape), np.zeros(shape)
        self.loop_time_s = np.full(shape, np.nan)
        self.collisions = np.zeros(shape, dtype=np.int64)
        self.t = np.zeros(n_envs, dtype=np.int64)
        self.broadcast = np.zeros((*shape, BROADCAST_SIZE))
        self._agent_id = np.eye(n, dtype=np.float32)
        _, self._other = np.nonzero(~np.eye(n, dtype=bool))  # row-major: teammates in index order, self skipped

    # -- episodes ------------------------------------------------------------
    def reset_env(self, e: int, raw: Float32Array, true_xy: FloatArray) -> None:
        """Start env ``e``'s episode from its first raw observations ``(N, D)`` and true positions ``(N, 2)`` [m]."""
        n = len(self.paths)
        self.follower[e] = 0.0
        self.follower[e, :, 6] = 1.0
        starts = np.empty(n)
        _nearest_rows(np.ascontiguousarray(true_xy, dtype=np.float64), self.path_index, *self._packed, starts)
        self.track_s[e], self.track_total[e] = starts, 0.0
        decoded = self.decoded_xy(raw[None])[0]
        _nearest_rows(decoded, self.path_index, *self._packed, starts)
        self.follower[e, :, S_PROGRESS] = starts
        self.hold_left[e] = 0
        self.wait[e] = 0
        self.release_left[e] = 0
        self.loop_time_s[e] = np.nan
        self.collisions[e] = 0
        self.t[e] = 0
        self.broadcast[e] = 0.0
        self.broadcast[e, :, 4] = 2.0 * self.follower[e, :, S_PROGRESS] / self.lengths - 1.0

    def decoded_xy(self, raw: Float32Array) -> FloatArray:
        """Estimated positions ``(E, N, 2)`` [m] decoded from raw observations as the robots decode them."""
        pos = int(self._layout[1])
        half = np.array(self._half, dtype=np.float32)
        return ((raw[..., pos : pos + 2] + np.float32(1.0)) * half).astype(np.float64)

    # -- a step ----------------------------------------------------------------
    def commands(self, raw: Float32Array, actions: FloatArray, modes: Sequence[str],
                 active: NDArray[np.bool_] | None = None) -> FloatArray:
        """Direct actions ``(E, N, 2)`` for ``actions (E, N, A)`` in each robot's mode (``modes``, per robot).

        Only ``active (E, N)`` robots are commanded (their hold timers advance); other rows are 0.
        """
        n_envs, n = raw.shape[:2]
        padded = np.zeros((n_envs, n, MAX_ACTION))
        width = actions.shape[-1]
        padded[..., :width] = actions
        codes = np.array([MODE_CODES[m] for m in modes], dtype=np.int64)
        mask = np.ones((n_envs, n), dtype=bool) if active is None else active
        direct = np.zeros((n_envs, n, 2))
        _commands(np.ascontiguousarray(raw), padded, codes, mask, self.follower, self.hold_left, self.wait, self.release_left,
                  self.path_index,
                  *self._packed, self._params, self._rays.cos, self._rays.sin, self._rays.forward, self._rays.front,
                  self._layout, self._half[0], self._half[1], self._range_max, self.min_hold_steps, self.hold_threshold,
                  self.max_wait_steps, self.release_steps, self.max_offset_m, direct)
        return direct

    def set_broadcast(self, direct: FloatArray) -> None:
        """What each robot tells its teammates after commanding ``direct (E, N, 2)``.

        Per robot (:func:`~coopnav_env.tasks.guided.broadcast_rows`): speed, steering, holding, hold left, route position.
        """
        b = self.broadcast
        b[..., :2] = np.clip(direct[..., :2], -1.0, 1.0)
        holding = self.hold_left > 0
        b[..., 2] = holding
        b[..., 3] = np.where(holding, (self.hold_left - 1) / self.min_hold_steps, 0.0)
        b[..., 4] = 2.0 * self.follower[..., S_PROGRESS] / self.lengths - 1.0

    def rewards(self, position_error: FloatArray, true_xy: FloatArray, collisions: NDArray[np.int64],
                env_truncated: NDArray[np.bool_]) -> tuple[FloatArray, NDArray[np.bool_], NDArray[np.bool_]]:
        """The competition reward ``(E, N)`` of the step just taken, and whether each env terminates / truncates ``(E,)``.

        ``position_error`` [m], ``true_xy`` [m] and ``collisions`` (so far) are ground truth from the env's infos.
        """
        w = self.reward
        self.t += 1
        new_collisions = collisions - self.collisions
        self.collisions = np.array(collisions, dtype=np.int64)
        r = -w.error_weight_per_m * (position_error - w.error_reference_m) - w.collision_penalty * new_collisions
        before = np.minimum(self.track_total, self.cap_m)
        delta = np.empty(self.track_s.size)
        track_batch(np.ascontiguousarray(true_xy, dtype=np.float64).reshape(-1, 2), self.track_s.reshape(-1),
                    self.track_total.reshape(-1), np.tile(self.path_index, self.n_envs), *self._packed,
                    self.tracker_window_m, self.tracker_max_step_m, ROUTE_CORRIDOR_M, delta)
        required = self.required
        r = np.where(required, r + w.progress_weight_per_m * (np.minimum(self.track_total, self.cap_m) - before), r)
        closing = required & np.isnan(self.loop_time_s) & (self.track_total >= self.cap_m)
        self.loop_time_s = np.where(closing, (self.t * self.dt_s)[:, None], self.loop_time_s)
        r = np.where(closing, r + w.loop_bonus, r)
        done = (~required | ~np.isnan(self.loop_time_s)).all(axis=1)
        truncated = np.asarray(env_truncated, dtype=bool) & ~done
        unfinished = w.unfinished_weight_per_m * np.maximum(self.cap_m - self.track_total, 0.0)
        r = np.where(truncated[:, None] & required, r - unfinished, r)
        return r, done, truncated

    def features(self, raw: Float32Array, low: Float32Array, high: Float32Array,
                 envs: NDArray[np.int64] | None = None) -> Float32Array:
        """The task's observations ``(len(envs), N, D')`` of ``envs`` (default all) from raw ones ``(E, N, D)``:
        raw + agent id + route + (version 1) hold and teammates' broadcasts + (version 2) estimated laps, own and
        teammates' (:meth:`estimated_laps`).

        Updates each follower's progress from the estimate (once per observation: a second call moves it again).
        """
        rows = np.arange(raw.shape[0]) if envs is None else np.asarray(envs, dtype=np.int64)
        n = raw.shape[1]
        route = np.empty((len(rows), n, N_ROUTE_FEATURES))
        time = self.time_fraction()
        _route(np.ascontiguousarray(raw), self.follower, self.path_index, *self._packed, self._params, self._layout,
               self._half[0], self._half[1], time, rows, route)
        parts = [raw[rows], np.broadcast_to(self._agent_id, (len(rows), n, n)), route.astype(np.float32)]
        if self.observation_version >= 1:
            broadcast = self.broadcast[rows]
            teammates = broadcast[:, self._other].reshape(len(rows), n, -1)  # broadcast_rows of every env
            parts += [broadcast[..., 2:4].astype(np.float32), teammates.astype(np.float32)]
        if self.observation_version >= 2:
            laps = self.estimated_laps()[rows]
            parts += [laps[..., None].astype(np.float32), laps[:, self._other].reshape(len(rows), n, -1).astype(np.float32)]
        return np.clip(np.concatenate(parts, axis=-1), low, high).astype(np.float32)

    def time_fraction(self) -> FloatArray:
        """Each env's elapsed share of its time budget, scaled to [-1, 1] ``(E,)`` (route features and states)."""
        return 2.0 * self.t / self.max_cycles - 1.0

    def estimated_laps(self) -> FloatArray:
        """Each robot's estimated laps ``(E, N)`` in [0, 1]: how far its *estimate* has advanced along its route
        (the follower's progress, never ground truth) over the route's length times the laps required."""
        return np.clip(self.follower[..., S_TOTAL] / (self.reward.laps_required * self.lengths), 0.0, 1.0)

    def route_laps(self) -> FloatArray:
        """Credited laps ``(E, N)`` of each robot's route (true pose)."""
        return self.track_total / (LAP_FRACTION * self.lengths)

    def states(self, true_poses: FloatArray, estimates: FloatArray, errors: FloatArray, width_m: float, height_m: float,
               low: Float32Array, high: Float32Array) -> Float32Array:
        """Privileged global states ``(E, 11 N + 1)`` for centralized critics, never for actors.

        Per robot: true x, y scaled to [-1, 1] over the arena ``width_m`` x ``height_m`` [m], cos, sin of the
        true heading; the estimate's x, y, cos, sin as well; position error / arena diagonal; credited route
        progress / its cap; loop closed (0/1). Then the episode's time fraction in [-1, 1]. Clipped to
        ``[low, high]`` (the task's ``state_space``), float32.

        Args:
            true_poses, estimates: ``(E, N, 3)`` [m, m, rad]; errors: ``(E, N)`` position errors [m].
        """
        scale = np.array([2.0 / width_m, 2.0 / height_m])
        columns = np.concatenate([
            true_poses[..., :2] * scale - 1.0, np.cos(true_poses[..., 2:]), np.sin(true_poses[..., 2:]),
            estimates[..., :2] * scale - 1.0, np.cos(estimates[..., 2:]), np.sin(estimates[..., 2:]),
            (errors / math.hypot(width_m, height_m))[..., None], (self.track_total / self.cap_m)[..., None],
            (~np.isnan(self.loop_time_s))[..., None].astype(np.float64),
        ], axis=-1)  # fmt: skip
        time = self.time_fraction()
        state = np.concatenate([columns.reshape(len(columns), -1), time[:, None]], axis=1)
        return np.clip(state, low, high).astype(np.float32)
