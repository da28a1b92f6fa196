"""The replay's event schedule: when each robot's particles are advanced and updated.

All five filters live in one batched :class:`~coopnav_env.filter.particle_filter.ParticleFilter`,
so one ``predict`` call advances every robot. Each robot keeps its own clock:
a step moves robot ``b`` from its clock to ``target[s, b]`` (a zero move leaves it
in place), so a measurement is applied at its own timestamp.

Steps are of two kinds:

- *measurement* steps: the measurement groups (one instant each) of all robots,
  sorted by time, are cut greedily into batches that span less than ``window_s``,
  hold at most one group per robot and never straddle an estimate instant; robots
  without a group in a batch are advanced to the batch's earliest time, so no two
  clocks differ by more than ``window_s`` when teammates measure each other;
- *estimate* steps on a regular grid of ``estimate_period_s``: every robot is
  advanced to the grid time and the estimates are recorded (time-uniform scoring).

Every clock is monotone by construction, whatever the order of the data: groups
are sorted here (not trusted to be sorted by the loader), group times are clamped
to ``[0, end]`` (a measurement before the first odometry record is applied at
``t = 0``), and a final running maximum per robot makes any remaining disorder a
zero-length step instead of a negative one.

Odometry is the commanded velocity, held constant until the next record. Each
step's input is its exact integral (:class:`OdometryIntegral`), so the filter sees
the same motion whatever the step lengths.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.mrclam.loader import IntArray, MrclamDataset


class OdometryIntegral:
    """Running integrals of each robot's (v, omega), after latency and scale corrections.

    Records are sorted here (stably: of duplicate timestamps the last holds), so the
    integral is monotone in time whatever the file's order. Before a robot's first
    record it stands still and after its last record it has stopped: the integral is
    constant there, so a measurement outside the odometry's span never extrapolates
    a command.

    A command is held until the next record, but it is trusted for ``hold_s`` only:
    time further than that from the last record (a hole in the log, or after its
    end) is *uncovered* (:meth:`uncovered`), and the replay widens the motion noise
    over it, since the robot may have done anything its commands allow.

    Args:
        dataset: the loaded dataset.
        delay_s: odometry latency [s]: a command logged at t acts from ``t + delay_s``.
        speed_scale: actual / commanded forward speed.
        turn_scale: actual / commanded yaw rate.
        hold_s: how long a command is trusted without a newer record [s].
    """

    def __init__(
        self, dataset: MrclamDataset, delay_s: float, speed_scale: float, turn_scale: float, hold_s: float = 1.0
    ) -> None:
        self.hold_s = hold_s
        self.times: list[FloatArray] = []
        self.rates: list[FloatArray] = []
        self.cumulative: list[FloatArray] = []
        self.cumulative_squared: list[FloatArray] = []
        self.excess: list[FloatArray] = []
        for robot in dataset.robots:
            order = np.argsort(robot.odometry[:, 0], kind="stable")
            t = robot.odometry[order, 0] + delay_s
            rates = robot.odometry[order, 1:3] * np.array([speed_scale, turn_scale])
            steps = np.diff(t)[:, None] * rates[:-1]
            self.times.append(t)
            self.rates.append(rates)
            self.cumulative.append(np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)]))
            self.cumulative_squared.append(np.vstack([np.zeros((1, 2)), np.cumsum(steps * rates[:-1], axis=0)]))
            self.excess.append(np.maximum(np.diff(t) - hold_s, 0.0))

    def uncovered(self, robot: int, times: FloatArray) -> FloatArray:
        """``(len(times),)`` time [s] from the start to ``times`` spent more than ``hold_s`` after a record."""
        t, excess = self.times[robot], self.excess[robot]
        k = np.clip(np.searchsorted(t, times, side="right") - 1, 0, t.size - 1)
        within = np.maximum(times - t[k] - self.hold_s, 0.0)
        # Inside the log the excess of interval k is capped by its length; after the last record it grows.
        within = np.where(k < t.size - 1, np.minimum(within, np.append(excess, 0.0)[k]), within)
        return np.concatenate([[0.0], np.cumsum(excess)])[k] + within

    def at(self, robot: int, times: FloatArray) -> FloatArray:
        """``(len(times), 2)`` integrals ``(int v dt [m], int omega dt [rad])`` from the start to ``times`` [s]."""
        return self._integral(robot, times, squared=False)

    def squared_at(self, robot: int, times: FloatArray) -> FloatArray:
        """``(len(times), 2)`` integrals ``(int v^2 dt [m^2/s], int omega^2 dt [rad^2/s])`` from the start to ``times``."""
        return self._integral(robot, times, squared=True)

    def _integral(self, robot: int, times: FloatArray, squared: bool) -> FloatArray:
        t = self.times[robot]
        clamped = np.clip(times, t[0], t[-1])
        k = np.clip(np.searchsorted(t, clamped, side="right") - 1, 0, t.size - 1)
        rates = self.rates[robot][k] ** 2 if squared else self.rates[robot][k]
        cumulative = self.cumulative_squared[robot] if squared else self.cumulative[robot]
        return cumulative[k] + rates * (clamped - t[k])[:, None]


@dataclass(frozen=True)
class Schedule:
    """Per step ``s`` and robot ``b``: the clock target, the group applied and the motion.

    Only *active* robots are advanced at a step (:meth:`restricted`); an inactive
    robot's clock stays at its target of its last active step, and its next active
    step covers the whole interval in one move. By default every robot is active at
    every step.

    Attributes:
        target: ``(S, B)`` time of each robot at step s if it is active [s], non-decreasing in s.
        group: ``(S, B)`` measurement group index applied at step s, -1 for none.
        is_estimate: ``(S,)`` True for estimate-grid steps (every robot is active there).
        active: ``(S, B)`` robots advanced at step s.
        displacement: ``(S, B, 2)`` integrated ``(v [m], omega [rad])`` from the robot's previous
            active step to this one (0 where inactive).
        squared: ``(S, B, 2)`` integrated ``(v^2 [m^2/s], omega^2 [rad^2/s])`` over the same span
            (the motion noise's variance grows with it).
        duration: ``(S, B)`` span of the move [s], never negative (0 where inactive).
        uncovered: ``(S, B)`` part of the move without a fresh odometry record [s].
    """

    target: FloatArray
    group: IntArray
    is_estimate: NDArray[np.bool_]
    active: NDArray[np.bool_]
    displacement: FloatArray
    squared: FloatArray
    duration: FloatArray
    uncovered: FloatArray

    @property
    def estimate_times(self) -> FloatArray:
        """Grid times [s] at which estimates are recorded."""
        return self.target[self.is_estimate, 0]

    def restricted(self, needed: NDArray[np.bool_], odometry: OdometryIntegral) -> Schedule:
        """The same schedule advancing a robot only where ``needed (S, B)`` or at an estimate step.

        A skipped robot's motion is composed into its next active step: the displacement
        and the squared-rate integrals are exact integrals over the whole interval.
        """
        active = np.asarray(needed, dtype=bool) | self.is_estimate[:, None]
        return Schedule(self.target, self.group, self.is_estimate, active, *_motion(self.target, active, odometry))


def _sorted_groups(dataset: MrclamDataset, end: float) -> tuple[FloatArray, IntArray, IntArray]:
    """Every group of every robot as ``(time [s] clamped to [0, end], robot, group)``, sorted by time then robot."""
    times, robots, groups = [], [], []
    for robot, log in enumerate(dataset.robots):
        first = log.group_start[:-1]
        times.append(log.meas_time[first] if first.size else np.zeros(0))
        robots.append(np.full(first.size, robot, dtype=np.int64))
        groups.append(np.arange(first.size, dtype=np.int64))
    t = np.clip(np.concatenate(times), 0.0, end)
    r, g = np.concatenate(robots), np.concatenate(groups)
    order = np.lexsort((g, r, t))
    return t[order], r[order], g[order]


def build_schedule(
    dataset: MrclamDataset, odometry: OdometryIntegral, window_s: float = 0.05, estimate_period_s: float = 0.2
) -> Schedule:
    """Order every measurement group of every robot, and the estimate grid, in time.

    Raises:
        ValueError: for a non-positive window or estimate period.
    """
    if window_s <= 0 or estimate_period_s <= 0:
        raise ValueError(f"need window_s > 0 and estimate_period_s > 0, got {window_s}, {estimate_period_s}")
    n_robots = len(dataset.robots)
    end = max(dataset.end_time_s, estimate_period_s)
    grid = np.arange(1, int(np.ceil(end / estimate_period_s)) + 1) * estimate_period_s
    times, robots, groups = _sorted_groups(dataset, float(grid[-1]))
    # Group k belongs before estimate step cells[k] - 1 (the first grid time at or after it).
    cells = np.clip(np.ceil(times / estimate_period_s).astype(np.int64), 1, grid.size) - 1
    # Python scalars and lists: the loop runs once per group and grid time, on five robots.
    target_rows: list[list[float]] = []
    group_rows: list[list[int]] = []
    estimate_flags: list[bool] = []
    clock = [0.0] * n_robots
    no_group = [-1] * n_robots
    times_l, robots_l, groups_l, cells_l = times.tolist(), robots.tolist(), groups.tolist(), cells.tolist()
    k, n_groups = 0, times.size
    for cell, grid_time in enumerate(grid.tolist()):
        while k < n_groups and cells_l[k] == cell:
            first = times_l[k]
            batch, at = list(no_group), [first] * n_robots
            while k < n_groups and cells_l[k] == cell and times_l[k] - first < window_s and batch[robots_l[k]] < 0:
                batch[robots_l[k]], at[robots_l[k]] = groups_l[k], times_l[k]
                k += 1
            clock = [max(c, a) for c, a in zip(clock, at, strict=True)]
            target_rows.append(clock)
            group_rows.append(batch)
            estimate_flags.append(False)
        clock = [max(c, grid_time) for c in clock]
        target_rows.append(clock)
        group_rows.append(no_group)
        estimate_flags.append(True)
    # Already non-decreasing by construction; the running maximum states it as an invariant.
    target = np.maximum.accumulate(np.array(target_rows), axis=0)
    active = np.ones(target.shape, dtype=bool)
    group = np.array(group_rows, dtype=np.int64)
    return Schedule(target, group, np.array(estimate_flags), active, *_motion(target, active, odometry))


def _motion(
    target: FloatArray, active: NDArray[np.bool_], odometry: OdometryIntegral
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Displacement, squared-rate integral, duration and uncovered time of every active move (0 elsewhere)."""
    displacement = np.zeros((*target.shape, 2))
    squared = np.zeros((*target.shape, 2))
    duration = np.zeros(target.shape)
    uncovered = np.zeros(target.shape)
    for robot in range(target.shape[1]):
        steps = np.flatnonzero(active[:, robot])
        clocks = np.concatenate([[0.0], target[steps, robot]])
        displacement[steps, robot] = np.diff(odometry.at(robot, clocks), axis=0)
        squared[steps, robot] = np.diff(odometry.squared_at(robot, clocks), axis=0)
        duration[steps, robot] = np.diff(clocks)
        uncovered[steps, robot] = np.diff(odometry.uncovered(robot, clocks))
    return displacement, squared, duration, uncovered
