"""Third strategy (paper 4.2.3): a certainty propagator near the beacon and two scouts.

The propagator (robot 0) circles the beacon on its own short path and fuses
beacon terms only (eq. 25). The scouts follow their own loops out of beacon
range and never stop; they fuse beacon terms when available, else only the
propagator's terms (eq. 26).

The propagator keeps one meeting place per scout: an arc length on its own
path, first the point nearest to that scout's path (known from the plan), then
wherever it last actually met the scout (it remembers). It drives to the
meeting place of the scout due there first (from the scout's communicated
estimate and its known path: the paper's suggested improvement when poses are
exchanged), waits until it has seen the scout for ``linger_s`` or the scout has
gone past, then turns to the next.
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
    """

    name = "propagator"

    def __init__(
        self, scenario: Scenario, max_wait_s: float = 60.0, linger_s: float = 3.0, gains: NavigationGains | None = None
    ) -> None:
        for role in PROPAGATOR_ROLES:
            scenario.path(role)  # raises KeyError naming the missing path
        super().__init__(scenario, gains)
        self.max_wait_s = max_wait_s
        self.linger_s = linger_s

    def reset(self, observations: Observations) -> None:
        super().reset(observations)
        own = self.followers[self.agents[0]].path
        self.meeting_s: dict[str, float] = {}
        self.tip_s: dict[str, float] = {}  # arc length on the scout's path closest to the propagator's path
        for scout in self.agents[1:]:
            scout_path = self.followers[scout].path
            d = own.distance_to(scout_path.points)
            tip = scout_path.points[int(np.argmin(d))]
            self.tip_s[scout] = scout_path.nearest(tip)
            self.meeting_s[scout] = own.nearest(tip)
        self.target: str | None = None
        self.wait_steps = 0
        self.seen_steps = 0
        self.meetings = 0

    def _eta_m(self, observations: Observations, scout: str) -> float:
        """Arc length [m] the scout still has to drive to its tip, from its communicated estimate."""
        path = self.followers[scout].path
        s = path.nearest(self.teammate_estimate(observations, self.agents[0], scout))
        return (self.tip_s[scout] - s) % path.length

    def decide(self, observations: Observations) -> Actions:
        assert self.config is not None
        dt = self.config.dt_s
        actions = {a: self.follow(observations, a) for a in self.agents[1:]}
        prop = self.agents[0]
        follower = self.followers[prop]
        s = follower.update_progress(self.pose(observations, prop))
        for scout in self.agents[1:]:
            if self.detects(observations, prop, scout):
                self.meeting_s[scout] = s  # remember where they actually met
        if self.target is None:
            self.target = min(self.agents[1:], key=lambda a: self._eta_m(observations, a))
            self.wait_steps = self.seen_steps = 0
        ahead = follower.path.progress_delta(s, self.meeting_s[self.target])
        if abs(ahead) < 0.4:
            self.wait_steps += 1
            self.seen_steps += self.detects(observations, prop, self.target)
            passed = self._eta_m(observations, self.target) > 0.5 * self.followers[self.target].path.length
            waited = self.wait_steps * dt
            if self.seen_steps * dt >= self.linger_s or waited >= self.max_wait_s or (passed and waited > 5):
                self.meetings += self.seen_steps > 0
                self.target = None
            actions[prop] = STOP.copy()
            return actions
        actions[prop] = follower.command(self.pose(observations, prop), self.ranges(observations, prop))
        return actions
