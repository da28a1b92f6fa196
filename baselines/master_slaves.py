"""Second strategy (paper 4.2.2): a master and slaves leapfrogging as mobile beacons.

The master follows the loop until it detects none of its slaves, then stops.
From the master's (communicated) estimated pose two goals are generated, both
with the master's heading: P2 on the master's longitudinal axis, ``goal_ahead_m``
ahead, and P3 at the apex of the isosceles triangle master-P2-P3, towards the
loop's inside. Slaves drive there one after another on curvature-bounded
splines (a slave behind the master first swings out beside it); then the
master resumes. Only one robot moves at a time, so the others are stationary
beacons for it, and the filters update only while their robot moves (paper
4.1: ``filter.update_only_when_moving``).
"""

from __future__ import annotations

import math

import numpy as np

from baselines.policy import STOP, Actions, Observations, ScriptedPolicy
from coopnav_env import (
    FloatArray,
    NavigationGains,
    Path,
    PathFollower,
    Scenario,
    laser_ray_angles,
    plan_to_pose,
    resample,
    wrap_angle,
)


class MasterSlaves(ScriptedPolicy):
    """Master (robot 0) and ``n_robots - 1`` slaves (1 or 2).

    Args:
        scenario: world and loop.
        n_robots: 2 or 3.
        goal_ahead_m: distance of P2 ahead of the stopped master [m].
        apex_offset_m: lateral offset of P3 from the master's axis [m].
        min_hop_m: the master drives at least this far before it may stop again [m].
        arrive_tol_m: a slave has arrived within this distance of its goal [m].
        goal_clearance_m: goals keep this distance from the master's laser hits [m].
        stuck_s: a master that gained under 1 m of progress in this time [s] stops and
            re-forms the team (slaves blocking its way then move ahead).
    """

    name = "master_slaves"

    def __init__(
        self,
        scenario: Scenario,
        n_robots: int = 3,
        goal_ahead_m: float = 4.0,
        apex_offset_m: float = 2.0,
        min_hop_m: float = 5.5,
        arrive_tol_m: float = 0.4,
        goal_clearance_m: float = 1.3,
        stuck_s: float = 15.0,
        gains: NavigationGains | None = None,
    ) -> None:
        if n_robots not in (2, 3):
            raise ValueError(f"master_slaves needs 2 or 3 robots, got {n_robots}")
        super().__init__(scenario, gains)
        self.n_robots = n_robots
        self.name = f"master_slaves_{n_robots}"
        self.goal_ahead_m = goal_ahead_m
        self.apex_offset_m = apex_offset_m
        self.min_hop_m = min_hop_m
        self.arrive_tol_m = arrive_tol_m
        self.goal_clearance_m = goal_clearance_m
        self.stuck_s = stuck_s
        self.inside_sign = -1.0 if scenario.clockwise else 1.0  # the loop's inside is on the left when anti-clockwise

    def reset(self, observations: Observations) -> None:
        super().reset(observations)
        self.phase = 0  # 0: master drives; k >= 1: slave k drives to its goal
        self.hop_start_m = 0.0
        self.slave_follower: PathFollower | None = None
        self.slave_goal: FloatArray | None = None
        self.slave_steps = 0
        self.goals: list[FloatArray] = []
        self.stops = 0
        self.progress_log: list[float] = []

    def _goals(self, observations: Observations) -> list[FloatArray]:
        """P2 and P3 from the master's estimate, moved where its laser shows an obstacle near them.

        P2 slides back along the axis (down to 2.5 m) and P3 tries the other side or a
        narrower apex until each keeps ``goal_clearance_m`` from every laser hit.
        """
        assert self.config is not None
        master = self.agents[0]
        m = self.pose(observations, master)
        ranges = self.ranges(observations, master)
        angles = laser_ray_angles(self.config.sensors)
        hit = ranges < self.config.sensors.range_max_m - 0.05
        world_angles = m[2] + angles[hit]
        hits = np.stack([m[0] + ranges[hit] * np.cos(world_angles), m[1] + ranges[hit] * np.sin(world_angles)], axis=1)

        def clear(p: FloatArray) -> bool:
            return len(hits) == 0 or float(np.min(np.hypot(hits[:, 0] - p[0], hits[:, 1] - p[1]))) >= self.goal_clearance_m

        c, s = math.cos(m[2]), math.sin(m[2])
        p2 = None
        for d in np.linspace(self.goal_ahead_m, 2.5, 4):
            p2 = np.array([m[0] + d * c, m[1] + d * s, m[2]])
            if clear(p2):
                break
        assert p2 is not None
        d = math.hypot(p2[0] - m[0], p2[1] - m[1])
        apexes = (self.apex_offset_m, 0.75 * self.apex_offset_m)
        candidates = [(side, h) for side in (self.inside_sign, -self.inside_sign) for h in apexes]
        p3 = None
        for side, h in candidates:
            p3 = np.array([m[0] + 0.5 * d * c - side * h * s, m[1] + 0.5 * d * s + side * h * c, m[2]])
            if clear(p3):
                break
        assert p3 is not None
        return [p2, p3][: self.n_robots - 1]

    def _plan(self, start: FloatArray, goal: FloatArray, master: FloatArray, side: float) -> Path:
        """Spline to ``goal``; a slave behind the master first swings out ``side`` of it."""
        assert self.config is not None
        kmax = math.tan(self.config.robot.max_steering_rad) / self.config.robot.wheelbase_m
        c, s = math.cos(master[2]), math.sin(master[2])
        along = (start[0] - master[0]) * c + (start[1] - master[1]) * s
        if along < 1.0:
            via = np.array([master[0] + 0.5 * c - side * 1.8 * s, master[1] + 0.5 * s + side * 1.8 * c, master[2]])
            first, second = plan_to_pose(start, via, kmax), plan_to_pose(via, goal, kmax)
            return Path(resample(np.vstack([first.points, second.points[1:]]), False), False)
        return plan_to_pose(start, goal, kmax)

    def _start_slave(self, observations: Observations, k: int) -> None:
        agent = self.agents[k]
        goal = self.goals[k - 1]
        master = self.pose(observations, self.agents[0])
        side = -self.inside_sign if k == 1 else self.inside_sign  # P2's slave passes outside, P3's inside
        path = self._plan(self.pose(observations, agent), goal, master, side)
        assert self.config is not None
        gains = NavigationGains(**{**self.gains.__dict__, "lookahead_m": 1.2, "speed_frac": 0.8})
        angles = laser_ray_angles(self.config.sensors)
        self.slave_follower = PathFollower(path, self.config.robot, angles, self.config.sensors.range_max_m, gains)
        self.slave_follower.reset(self.pose(observations, agent))
        self.slave_goal = goal
        self.slave_steps = 0

    def decide(self, observations: Observations) -> Actions:
        actions = {agent: STOP.copy() for agent in self.agents}
        master = self.agents[0]
        if self.phase == 0:
            follower = self.followers[master]
            hopped = follower.travelled_m - self.hop_start_m
            sees_slave = any(self.detects(observations, master, a, either=False) for a in self.agents[1:])
            self.progress_log.append(follower.travelled_m)
            window = int(self.stuck_s / (self.config.dt_s if self.config else 0.1))
            stuck = len(self.progress_log) > window and self.progress_log[-1] - self.progress_log[-window] < 1.0
            if ((hopped >= self.min_hop_m and not sees_slave) or stuck) and not self.done:
                self.progress_log.clear()
                self.stops += 1
                self.goals = self._goals(observations)
                self.phase = 1
                self._start_slave(observations, 1)
            else:
                actions[master] = self.follow(observations, master)
                return actions
        agent = self.agents[self.phase]
        assert self.slave_follower is not None and self.slave_goal is not None
        pose = self.pose(observations, agent)
        self.slave_steps += 1
        follower = self.slave_follower
        follower.update_progress(pose)
        near = math.hypot(pose[0] - self.slave_goal[0], pose[1] - self.slave_goal[1]) < self.arrive_tol_m
        at_end = follower.progress_s is not None and follower.progress_s >= follower.path.length - 0.15
        timeout = self.slave_steps * (self.config.dt_s if self.config else 0.1) > 10.0 + 4.0 * follower.path.length
        heading_ok = abs(float(wrap_angle(pose[2] - self.slave_goal[2]))) < 0.6
        if (near and heading_ok) or at_end or timeout:
            if self.phase < self.n_robots - 1:
                self.phase += 1
                self._start_slave(observations, self.phase)
                agent = self.agents[self.phase]
            else:
                self.phase = 0
                self.hop_start_m = self.followers[master].travelled_m
                self.progress_log.clear()
                self.followers[master].update_progress(self.pose(observations, master))
                actions[master] = self.follow(observations, master)
                return actions
        assert self.slave_follower is not None
        actions[agent] = self.slave_follower.command(self.pose(observations, agent), self.ranges(observations, agent))
        return actions
