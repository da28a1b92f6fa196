"""Third strategy (paper 4.2.3): a certainty propagator near the beacon and two scouts.

The propagator (robot 0) circles the beacon on its own short path and fuses
beacon terms only (eq. 25). The scouts follow their own loops out of beacon
range and never stop; they fuse beacon terms when available, else only the
propagator's terms (eq. 26).

The propagator keeps one meeting place per scout: the arc length of its own path
nearest to that scout's path (known from the plan). It drives to the meeting
place of the scout due there first (from the scout's communicated estimate and
its known path: the paper's suggested improvement when poses are exchanged),
waits until it has seen the scout for ``linger_s`` or the scout has gone past,
then turns to the next. Until round 8 it moved a meeting place to wherever it
had last detected the scout: an encounter away from the tip (the first steps, in
sight of a scout at its start) left it waiting 7 m from the tip, beyond laser
range, and that scout was not met again (far loop, seeds 8310 and 8311: 5.8 and
7.0 m at the loop's end; 0.10 and 0.13 m with the planned places).

The scouts depart half a loop apart (``stagger_frac``): the paper asks that the scouts'
paths be designed so that "meetings between the propagator and the scouts will be
provided" (4.2.3, b). Two scouts that leave together on loops of equal length reach
their tips at the same moment, at opposite ends of the propagator's ellipse, so one
of them passes unseen every loop; a staggered launch lets the propagator serve each
tip in turn. The second scout waits at its start (a known pose) until its departure.
"""

from __future__ import annotations

import numpy as np

from baselines.policy import STOP, Actions, Observations, ScriptedPolicy
from coopnav_env import PROPAGATOR_ROLES, NavigationGains, Scenario


class CertaintyPropagator(ScriptedPolicy):
    """Propagator on path ``"propagator"``, scouts on ``"loop"`` and ``"scout_west"``.

    Args:
        scenario: must define the three paths (``far_loop`` does).
        max_wait_s: longest wait at a meeting place [s].
        linger_s: how long the propagator stays once it sees the awaited scout [s].
        stagger_frac: the second scout departs this fraction of its loop time (at cruise
            speed) after the first; 0: both at once.
    """

    name = "propagator"

    def __init__(
        self,
        scenario: Scenario,
        max_wait_s: float = 60.0,
        linger_s: float = 3.0,
        gains: NavigationGains | None = None,
        stagger_frac: float = 0.5,
    ) -> None:
        if not 0.0 <= stagger_frac < 1.0:
            raise ValueError(f"stagger_frac must be in [0, 1), got {stagger_frac!r}")
        for role in PROPAGATOR_ROLES:
            scenario.path(role)  # raises KeyError naming the missing path
        super().__init__(scenario, gains)
        self.max_wait_s = max_wait_s
        self.linger_s = linger_s
        self.stagger_frac = stagger_frac

    def reset(self, observations: Observations) -> None:
        super().reset(observations)
        assert self.config is not None
        own = self.followers[self.agents[0]].path
        self.meeting_s: dict[str, float] = {}
        self.tip_s: dict[str, float] = {}  # arc length on the scout's path closest to the propagator's path
        for scout in self.agents[1:]:
            scout_path = self.followers[scout].path
            d = own.distance_to(scout_path.points)
            tip = scout_path.points[int(np.argmin(d))]
            self.tip_s[scout] = scout_path.nearest(tip)
            self.meeting_s[scout] = own.nearest(tip)
        late = self.agents[2]
        cruise_mps = self.gains.speed_frac * self.config.robot.max_speed_mps
        loop_s = self.followers[late].path.length / cruise_mps
        self.departure_step = {late: round(self.stagger_frac * loop_s / self.config.dt_s)}
        self.step_count = 0
        self.served = dict.fromkeys(self.agents[1:], False)  # met on the scout's current lap
        self.last_eta_m: dict[str, float] = {}
        self.target: str | None = None
        self.wait_steps = 0
        self.seen_steps = 0
        self.meetings = dict.fromkeys(self.agents[1:], 0)  # meetings held with each scout

    def _eta_m(self, observations: Observations, scout: str) -> float:
        """Arc length [m] the scout still has to drive to its tip, from its communicated estimate."""
        path = self.followers[scout].path
        s = path.nearest(self.teammate_estimate(observations, self.agents[0], scout))
        return (self.tip_s[scout] - s) % path.length

    def _passed_tips(self, observations: Observations) -> set[str]:
        """Scouts whose distance to their tip jumped up by over half a loop this step: they passed it."""
        passed = set()
        for scout in self.agents[1:]:
            eta = self._eta_m(observations, scout)
            if eta - self.last_eta_m.get(scout, eta) > 0.5 * self.followers[scout].path.length:
                passed.add(scout)
            self.last_eta_m[scout] = eta
        return passed

    def decide(self, observations: Observations) -> Actions:
        assert self.config is not None
        dt = self.config.dt_s
        self.step_count += 1
        actions = {
            a: STOP.copy() if self.step_count <= self.departure_step.get(a, 0) else self.follow(observations, a)
            for a in self.agents[1:]
        }
        prop = self.agents[0]
        follower = self.followers[prop]
        s = follower.update_progress(self.pose(observations, prop))
        passed = self._passed_tips(observations)
        for scout in passed:
            self.served[scout] = False  # a new lap: due for a meeting again
        if self.target in passed:
            self.target = None  # it went by: no use waiting
        if self.target is None:
            due = [a for a in self.agents[1:] if not self.served[a]] or self.agents[1:]
            self.target = min(due, key=lambda a: self.last_eta_m[a])
            self.wait_steps = self.seen_steps = 0
        ahead = follower.path.progress_delta(s, self.meeting_s[self.target])
        if abs(ahead) < 0.4:
            self.wait_steps += 1
            self.seen_steps += self.detects(observations, prop, self.target)
            if self.seen_steps * dt >= self.linger_s or self.wait_steps * dt >= self.max_wait_s:
                self.meetings[self.target] += self.seen_steps > 0
                self.served[self.target] = self.seen_steps > 0
                self.target = None
            actions[prop] = STOP.copy()
            return actions
        actions[prop] = follower.command(self.pose(observations, prop), self.ranges(observations, prop))
        return actions
