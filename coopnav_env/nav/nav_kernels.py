"""Compiled per-robot navigation: path lookups, progress tracking and the path follower's command.

The scalar functions here are what :class:`~coopnav_env.nav.paths.Path` (numpy reference),
:class:`~coopnav_env.nav.progress.ProgressTracker` and
:class:`~coopnav_env.nav.navigation.PathFollower` compute, written per point so a batch of
E x N robots runs in one compiled loop (``numba.njit``; plain Python without numba). A
robot's result depends on its own inputs and state only, so a robot in a batch of E envs
gets the numbers it gets alone, bit for bit. Paths are packed into padded arrays
(:class:`PackedPaths`); robot r follows path ``path_index[r]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.nav.paths import SAMPLE_SPACING_M, Path

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PackedPaths:
    """P paths as padded arrays: ``points, seg (P, K, 2)``, ``seg_len (P, K)``, ``cum (P, K + 1)`` [m].

    Path p uses its first ``n_seg[p]`` segments; ``length (P,)`` [m], ``closed (P,)``.
    """

    points: FloatArray
    seg: FloatArray
    seg_len: FloatArray
    cum: FloatArray
    n_seg: NDArray[np.int64]
    length: FloatArray
    closed: NDArray[np.bool_]

    @classmethod
    def pack(cls, paths: Sequence[Path]) -> PackedPaths:
        if not paths:
            raise ValueError("PackedPaths needs at least one path")
        k = max(len(p._seg) for p in paths)
        points, seg = np.zeros((len(paths), k, 2)), np.zeros((len(paths), k, 2))
        seg_len, cum = np.ones((len(paths), k)), np.full((len(paths), k + 1), np.inf)
        for i, p in enumerate(paths):
            n = len(p._seg)
            points[i, :n], seg[i, :n], seg_len[i, :n], cum[i, : n + 1] = p.points[:n], p._seg, p._seg_len, p._s
        n_seg = np.array([len(p._seg) for p in paths], dtype=np.int64)
        return cls(points, seg, seg_len, cum, n_seg, np.array([p.length for p in paths]),
                   np.array([p.closed for p in paths], dtype=np.bool_))

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.int64], FloatArray, NDArray[np.bool_]]:
        """The kernel arguments, in the order the kernels take them."""
        return self.points, self.seg, self.seg_len, self.cum, self.n_seg, self.length, self.closed


PathArgs = tuple[FloatArray, FloatArray, FloatArray, FloatArray, int, float, bool]
_PACKED: dict[int, tuple[Path, PathArgs]] = {}


def packed_path(path: Path) -> PathArgs:
    """One path's leading kernel arguments ``(points, seg, seg_len, cum, n, length, closed)`` (cached per path)."""
    cached = _PACKED.get(id(path))
    if cached is not None and cached[0] is path:
        return cached[1]
    n = len(path._seg)
    args: PathArgs = (np.ascontiguousarray(path.points[:n]), path._seg, path._seg_len, path._s, n, path.length, path.closed)
    if len(_PACKED) > 256:
        _PACKED.clear()
    _PACKED[id(path)] = (path, args)
    return args


def wrap_s(length: float, closed: bool, s: float) -> float:
    """Arc length ``s`` [m] wrapped (closed path) or clamped (open path) to the path."""
    if closed:
        return s % length
    return min(max(s, 0.0), length)


def _segment(cum: FloatArray, n: int, s: float) -> int:
    # np.searchsorted(cum, s, side="right") - 1, clipped to a segment index.
    i = int(np.searchsorted(cum[: n + 1], s, side="right")) - 1
    return min(max(i, 0), n - 1)


def point(points: FloatArray, seg: FloatArray, seg_len: FloatArray, cum: FloatArray, n: int, length: float,
          closed: bool, s: float) -> tuple[float, float]:
    """Position [m] at arc length ``s`` [m] of one packed path (``Path.point``)."""
    s = wrap_s(length, closed, s)
    i = _segment(cum, n, s)
    frac = (s - cum[i]) / seg_len[i]
    return points[i, 0] + frac * seg[i, 0], points[i, 1] + frac * seg[i, 1]


def heading(seg: FloatArray, cum: FloatArray, n: int, length: float, closed: bool, s: float) -> float:
    """Tangent direction [rad] at arc length ``s`` [m] (``Path.heading``)."""
    i = _segment(cum, n, wrap_s(length, closed, s))
    return math.atan2(seg[i, 1], seg[i, 0])


def nearest(points: FloatArray, seg: FloatArray, seg_len: FloatArray, cum: FloatArray, n: int, length: float,
            closed: bool, x: float, y: float, hint: float, window: float, use_hint: bool) -> float:
    """Arc length [m] of the path point nearest ``(x, y)`` [m], within ``window`` [m] of ``hint`` if ``use_hint``."""
    if not use_hint or window * 2 >= length:
        start, count, modular = 0, n, False
    else:
        lo = int(np.searchsorted(cum[: n + 1], wrap_s(length, closed, hint - window) if closed else max(hint - window, 0.0)))
        count = math.ceil(2 * window / SAMPLE_SPACING_M) + 2
        if closed:
            start, modular = lo, True
        else:
            start, modular = max(lo - 1, 0), False
            count = min(lo + count, n) - start
    best, best_s = math.inf, 0.0
    for j in range(count):
        k = (start + j) % n if modular else start + j
        ax, ay, dx, dy = points[k, 0], points[k, 1], seg[k, 0], seg[k, 1]
        t = ((x - ax) * dx + (y - ay) * dy) / seg_len[k] ** 2
        t = min(max(t, 0.0), 1.0)
        ex, ey = ax + t * dx - x, ay + t * dy - y
        d2 = ex * ex + ey * ey
        if d2 < best:
            best, best_s = d2, cum[k] + t * seg_len[k]
    return best_s


def progress_delta(length: float, closed: bool, s_old: float, s_new: float) -> float:
    """Signed distance [m] along the path from ``s_old`` to ``s_new`` (shortest way round on a ring)."""
    d = s_new - s_old
    if closed:
        d = (d + length / 2) % length - length / 2
    return d


def track(points: FloatArray, seg: FloatArray, seg_len: FloatArray, cum: FloatArray, n: int, length: float,
          closed: bool, x: float, y: float, s_old: float, window: float, max_step: float, corridor: float) -> tuple[float, float]:
    """One step of a progress tracker at ``(x, y)`` [m] from ``s_old``: ``(new s, credited delta)`` [m]."""
    s = nearest(points, seg, seg_len, cum, n, length, closed, x, y, s_old, window, True)
    delta = progress_delta(length, closed, s_old, s)
    if math.isfinite(max_step):
        delta = min(max(delta, -max_step), max_step)
    if math.isfinite(corridor):
        px, py = point(points, seg, seg_len, cum, n, length, closed, s)
        if math.hypot(px - x, py - y) > corridor:
            delta = 0.0
    return s, delta


def track_batch(xy: FloatArray, s: FloatArray, total: FloatArray, path_index: NDArray[np.int64], points: FloatArray,
                seg: FloatArray, seg_len: FloatArray, cum: FloatArray, n_seg: NDArray[np.int64], length: FloatArray,
                closed: NDArray[np.bool_], window: float, max_step: float, corridor: float, delta: FloatArray) -> None:
    """:func:`track` for R robots: ``xy (R, 2)`` [m]; updates ``s, total (R,)`` in place, writes ``delta (R,)``."""
    for r in range(xy.shape[0]):
        p = path_index[r]
        s[r], delta[r] = track(points[p], seg[p], seg_len[p], cum[p], n_seg[p], length[p], closed[p],
                               xy[r, 0], xy[r, 1], s[r], window, max_step, corridor)
        total[r] += delta[r]


def pure_pursuit(x: float, y: float, theta: float, tx: float, ty: float, wheelbase: float, min_lookahead: float) -> float:
    """Eq. 15: steering [rad] towards ``(tx, ty)`` from pose ``(x, y, theta)``."""
    dx, dy = tx - x, ty - y
    lateral = -math.sin(theta) * dx + math.cos(theta) * dy
    return math.atan(2.0 * wheelbase * lateral / max(dx * dx + dy * dy, min_lookahead**2))


def perception(ranges: FloatArray, cos_a: FloatArray, sin_a: FloatArray, weights: FloatArray,
               range_max: float) -> tuple[float, float]:
    """Eq. 16-17: ``(phi_D [rad], clearance [m])`` over rays with weight > 0; ``(0, clearance)`` for no mass."""
    sx = sy = 0.0
    clearance = math.inf
    for j in range(ranges.shape[0]):
        mag = max(range_max - ranges[j], 0.0) * weights[j]
        sx += mag * cos_a[j]
        sy += mag * sin_a[j]
        if weights[j] > 0 and ranges[j] < clearance:
            clearance = ranges[j]
    if clearance == math.inf:
        clearance = range_max
    if math.hypot(sx, sy) < 1e-9:
        return 0.0, clearance
    return math.atan2(sy, sx), clearance


# Follower constants, packed by navigation.follower_params: index -> meaning.
(P_LOOKAHEAD, P_MIN_LOOKAHEAD, P_K1, P_K2, P_K3, P_K4, P_SLOW, P_DEADLOCK, P_STUCK, P_REVERSE_STEPS,
 P_COMMIT_STEPS, P_WINDOW, P_WHEELBASE, P_MAX_STEER, P_LENGTH, P_RANGE_MAX) = range(16)
N_PARAMS = 16
# Follower state per robot (float64 rows): progress s, progress total, reverse steps left, commit steps left,
# reverse steering [rad], commit sign, last blend.
S_PROGRESS, S_TOTAL, S_REVERSE, S_COMMIT, S_REVERSE_STEER, S_COMMIT_SIGN, S_BLEND = range(7)
N_STATE = 7


def follow(points: FloatArray, seg: FloatArray, seg_len: FloatArray, cum: FloatArray, n: int, length: float,
           closed: bool, x: float, y: float, theta: float, ranges: FloatArray, cruise: float, params: FloatArray,
           cos_a: FloatArray, sin_a: FloatArray, forward: FloatArray, front: NDArray[np.bool_],
           state: FloatArray) -> tuple[float, float]:
    """The path follower's normalized ``(speed, steering)`` at estimated ``(x, y, theta)``; updates ``state``.

    The sequence of :meth:`coopnav_env.nav.navigation.PathFollower.command` (see its docstring).
    """
    s_old = state[S_PROGRESS]
    s = nearest(points, seg, seg_len, cum, n, length, closed, x, y, s_old, params[P_WINDOW], True)
    state[S_TOTAL] += progress_delta(length, closed, s_old, s)
    state[S_PROGRESS] = s
    max_steer = params[P_MAX_STEER]
    if state[S_REVERSE] > 0:
        state[S_REVERSE] -= 1
        return -0.5, state[S_REVERSE_STEER] / max_steer
    tx, ty = point(points, seg, seg_len, cum, n, length, closed, wrap_s(length, closed, s + params[P_LOOKAHEAD]))
    phi_pf = pure_pursuit(x, y, theta, tx, ty, params[P_WHEELBASE], params[P_MIN_LOOKAHEAD])
    if state[S_COMMIT] > 0:
        # A target behind the obstacle would steer straight back into it: keep the side chosen while backing off.
        state[S_COMMIT] -= 1
        if phi_pf * state[S_COMMIT_SIGN] < 0:
            phi_pf = 0.0
    range_max, deadlock = params[P_RANGE_MAX], params[P_DEADLOCK]
    phi_d, clearance = perception(ranges, cos_a, sin_a, forward, range_max)
    if state[S_COMMIT] > 0 and clearance < range_max and abs(phi_d) < deadlock:
        phi_d = -state[S_COMMIT_SIGN] * deadlock
    elif clearance < range_max and abs(phi_d) < deadlock:
        # An obstacle dead ahead repels with f_r ~ 0: pretend it lies opposite the path's side.
        phi_d = -math.copysign(deadlock, phi_pf if abs(phi_pf) > 1e-3 else 1.0)
    k1, k2 = params[P_K1], params[P_K2]
    phi_r = -min(max(k1 * phi_d * math.exp(-k2 * phi_d * phi_d), -1.0), 1.0) * max_steer
    blend = 0.5 + math.atan(params[P_K3] * (clearance - params[P_K4])) / math.pi
    state[S_BLEND] = blend
    phi = min(max(phi_pf * blend + phi_r * (1.0 - blend), -max_steer), max_steer)
    closest = math.inf
    for j in range(ranges.shape[0]):
        if front[j] and ranges[j] < closest:
            closest = ranges[j]
    if closest < params[P_STUCK] + params[P_LENGTH] / 2:
        # Too close to turn away: back off steering the other way (a car reverses like that).
        state[S_REVERSE] = params[P_REVERSE_STEPS]
        steer = -phi if abs(phi) > 0.05 else -math.copysign(max_steer, phi_r if phi_r != 0.0 else 1.0)
        state[S_REVERSE_STEER] = steer
        state[S_COMMIT_SIGN] = -math.copysign(1.0, steer)
        state[S_COMMIT] = params[P_COMMIT_STEPS]
        return -0.5, steer / max_steer
    slow = params[P_SLOW]
    return cruise * (slow + (1.0 - slow) * blend), phi / max_steer


if NUMBA_AVAILABLE:
    import numba

    wrap_s = numba.njit(cache=True, inline="always")(wrap_s)
    _segment = numba.njit(cache=True)(_segment)
    point = numba.njit(cache=True)(point)
    heading = numba.njit(cache=True)(heading)
    nearest = numba.njit(cache=True)(nearest)
    progress_delta = numba.njit(cache=True)(progress_delta)
    track = numba.njit(cache=True)(track)
    track_batch = numba.njit(cache=True)(track_batch)
    pure_pursuit = numba.njit(cache=True)(pure_pursuit)
    perception = numba.njit(cache=True)(perception)
    follow = numba.njit(cache=True)(follow)
