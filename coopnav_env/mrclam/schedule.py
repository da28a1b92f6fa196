"""The replay's event schedule: when each robot's particles are advanced and updated.

All five filters live in one batched :class:`~coopnav_env.filter.particle_filter.ParticleFilter`,
so one ``predict`` call advances every robot. Each robot keeps its own clock:
a step moves robot ``b`` from its clock to ``target[s, b]`` (a zero move leaves it
in place), so a measurement is always applied exactly at its own timestamp.

Steps are of two kinds:

- *measurement* steps: measurement groups (one instant each) are batched in
  windows of ``window_s``; a batch holds at most one group per robot, and robots
  without a group in it are advanced to the batch's earliest group time, so no two
  clocks ever differ by more than ``window_s`` when teammates measure each other;
- *estimate* steps on a regular grid of ``estimate_period_s``: every robot is
  advanced to the grid time and the estimates are recorded (time-uniform scoring).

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

    Args:
        dataset: the loaded dataset.
        delay_s: odometry latency [s]: a command logged at t acts from ``t + delay_s``.
        speed_scale: actual / commanded forward speed.
        turn_scale: actual / commanded yaw rate.
    """

    def __init__(self, dataset: MrclamDataset, delay_s: float, speed_scale: float, turn_scale: float) -> None:
        self.times: list[FloatArray] = []
        self.rates: list[FloatArray] = []
        self.cumulative: list[FloatArray] = []
        for robot in dataset.robots:
            t = robot.odometry[:, 0] + delay_s
            rates = robot.odometry[:, 1:3] * np.array([speed_scale, turn_scale])
            steps = np.diff(t)[:, None] * rates[:-1]
            self.times.append(t)
            self.rates.append(rates)
            self.cumulative.append(np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)]))

    def at(self, robot: int, times: FloatArray) -> FloatArray:
        """``(len(times), 2)`` integrals ``(int v dt [m], int omega dt [rad])`` from the start to ``times`` [s]."""
        t = self.times[robot]
        k = np.searchsorted(t, times, side="right") - 1
        inside = k >= 0
        k = np.maximum(k, 0)
        value = self.cumulative[robot][k] + self.rates[robot][k] * (times - t[k])[:, None]
        return np.where(inside[:, None], value, 0.0)


@dataclass(frozen=True)
class Schedule:
    """Per step ``s`` and robot ``b``: the clock target, the group applied and the motion.

    Attributes:
        target: ``(S, B)`` clock of each robot after step s [s].
        group: ``(S, B)`` measurement group index applied at step s, -1 for none.
        is_estimate: ``(S,)`` True for estimate-grid steps.
        displacement: ``(S, B, 2)`` integrated ``(v [m], omega [rad])`` over the step.
        duration: ``(S, B)`` step length [s].
    """

    target: FloatArray
    group: IntArray
    is_estimate: NDArray[np.bool_]
    displacement: FloatArray
    duration: FloatArray

    @property
    def estimate_times(self) -> FloatArray:
        """Grid times [s] at which estimates are recorded."""
        return self.target[self.is_estimate, 0]


def build_schedule(
    dataset: MrclamDataset, odometry: OdometryIntegral, window_s: float = 0.05, estimate_period_s: float = 0.2
) -> Schedule:
    """Order every measurement group of every robot, and the estimate grid, in time."""
    n_robots = len(dataset.robots)
    end = dataset.end_time_s
    grid = np.arange(1, int(np.ceil(end / estimate_period_s)) + 1) * estimate_period_s
    # Sort key: (grid cell, window, rank of the group within the window); estimate steps close each cell.
    keys: list[tuple[int, int, int, int, int]] = []
    for robot, log in enumerate(dataset.robots):
        times = log.meas_time[log.group_start[:-1]]
        cells = np.maximum(np.ceil(times / estimate_period_s).astype(np.int64), 1)
        windows = np.floor(times / window_s).astype(np.int64)
        ranks = np.zeros(times.size, dtype=np.int64)
        for j in range(1, times.size):
            ranks[j] = ranks[j - 1] + 1 if windows[j] == windows[j - 1] else 0
        keys.extend(zip(cells.tolist(), windows.tolist(), ranks.tolist(), [robot] * times.size, range(times.size), strict=True))
    keys.extend((k + 1, np.iinfo(np.int64).max, 0, -1, -1) for k in range(grid.size))
    keys.sort()
    target_rows: list[FloatArray] = []
    group_rows: list[IntArray] = []
    estimate_flags: list[bool] = []
    clock = np.zeros(n_robots)
    index = 0
    while index < len(keys):
        cell, window, rank, robot, group = keys[index]
        if robot < 0:
            clock = np.full(n_robots, grid[cell - 1])
            target_rows.append(clock.copy())
            group_rows.append(np.full(n_robots, -1, dtype=np.int64))
            estimate_flags.append(True)
            index += 1
            continue
        groups = np.full(n_robots, -1, dtype=np.int64)
        times = np.full(n_robots, np.nan)
        while index < len(keys) and keys[index][:3] == (cell, window, rank):
            _, _, _, robot, group = keys[index]
            groups[robot] = group
            log = dataset.robots[robot]
            times[robot] = log.meas_time[log.group_start[group]]
            index += 1
        earliest = np.nanmin(times)
        clock = np.where(groups >= 0, times, np.maximum(clock, earliest))
        target_rows.append(clock.copy())
        group_rows.append(groups)
        estimate_flags.append(False)
    target = np.array(target_rows)
    previous = np.vstack([np.zeros((1, n_robots)), target[:-1]])
    displacement = np.empty((*target.shape, 2))
    for robot in range(n_robots):
        integral = odometry.at(robot, np.concatenate([[0.0], target[:, robot]]))
        displacement[:, robot] = np.diff(integral, axis=0)
    return Schedule(
        target=target,
        group=np.array(group_rows),
        is_estimate=np.array(estimate_flags),
        displacement=displacement,
        duration=target - previous,
    )
