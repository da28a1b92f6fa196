"""Which robots' beliefs share information: the switch between multiplying and intersecting teammate terms.

Two beliefs that share no information are fused exactly by the product of
densities (Fox, Burgard, Kruppa and Thrun, 2000): the first meeting of two robots
that drifted apart, or a scout meeting a propagator that never fused it. Once
robot j fused robot n, j's error contains n's error of that moment, and
multiplying the two again (at the next step, or at the next leg of a leapfrog)
counts that shared error twice; covariance intersection
(:mod:`coopnav_env.filter.intersection`) is consistent whatever the correlation.
:class:`SharedInformation` keeps the bookkeeping for ``teammate_combination =
"adaptive"``:

- j fuses n: j now holds n's information and everything n held (transitively:
  a third robot that fused j later shares n's information too).
- Two beliefs share information when either holds the other's or both hold a
  third robot's.
- With tempered updates (``FilterConfig.tempering_min_ess``) a product at exponent
  ``lambda`` multiplies ``lambda`` of the teammate's belief in: the pair links once those
  exponents sum to 1 (:meth:`SharedInformation.record`), the teammate's error then counted once.
- A link is forgotten once *both* robots' position spread at least doubled since
  it was last made or renewed: the shared error is then at most half of either
  robot's error (correlation <= 0.5) and the product is safe again. This is Fox et
  al.'s argument that travel makes re-fusion safe, measured by each filter's own
  spread rather than by a distance. A stationary anchor's spread does not grow, so
  a leapfrogging team keeps intersecting; robots that met, drifted apart for half a
  loop and meet again multiply.
- With ``fade_with_updates`` (``FilterConfig.links_fade_with_updates``) a beacon-only
  update fades a link too. Spread growth measures the share of a robot's variance that
  is still the error of the link's moment only through prediction: there the shared
  error keeps its variance while the total grows, so the share falls by ``P_before /
  P_predicted``. An update from independent measurements (the beacon alone) shrinks the
  shared error's variance by ``(1 - K)^2`` and the total by ``1 - K``: the share falls by
  ``P_updated / P_predicted`` (``1 - K``, scalar Kalman gain ``K``), where the spread rule
  reads the shrinking spread as a share that *grew* by ``P_predicted / P_updated``. And
  the two errors correlate by ``sqrt(s_j s_k)`` (``s``: each side's share of the link's
  error), so the link ends when ``s_j s_k <= 1 / 4``, the spread rule's correlation of
  1 / 2, where the spread rule asks for both shares below 1 / 2: a stationary anchor's
  share never falls, so its links never ended however much the other robot renewed. Each
  robot's beacon-only updates add ``2 log(P_predicted / P_updated)`` to its
  :attr:`SharedInformation.independent` (traces of the position covariances), which turns
  that reading around. Near the beacon a robot's belief is renewed within a few steps
  (its filter's memory is about ``1 / K`` steps), so its links fade there; out of the
  beacon's range only the end criterion differs. Teammate-fused updates keep the spread rule's reading
  (conservative: the teammate may hold the partner's information).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter.kinematics import FloatArray

SPREAD_GROWTH_TO_FORGET = 2.0
"""Growth of both robots' position spread (trace of the position covariance) that ends a link."""

FULL_EXPOSURE = 1.0 - 1e-9
"""Sum of tempering exponents at which a robot has multiplied a teammate's belief in once (rounding aside)."""


class SharedInformation:
    """Links between ``n_robots`` beliefs: ``links[j, k]``, j's belief holds robot k's information."""

    def __init__(self, n_robots: int, fade_with_updates: bool = False) -> None:
        self.links: NDArray[np.bool_] = np.zeros((n_robots, n_robots), dtype=bool)
        # j's and k's position spreads (trace of the position covariance [m^2]) when links[j, k] was last renewed.
        self.spread_at_link: FloatArray = np.zeros((n_robots, n_robots))
        self.partner_spread_at_link: FloatArray = np.zeros((n_robots, n_robots))
        self.fade_with_updates = fade_with_updates
        # Each robot's sum of 2 log(P_predicted / P_updated) over its beacon-only updates, and j's / k's sums when
        # links[j, k] was last renewed (see the module docstring).
        self.independent: FloatArray = np.zeros(n_robots)
        self.independent_at_link: FloatArray = np.zeros((n_robots, n_robots))
        self.partner_independent_at_link: FloatArray = np.zeros((n_robots, n_robots))
        # exposure[j, k]: how much of k's belief j multiplied in (sum of tempering exponents) since the last link.
        self.exposure: FloatArray = np.zeros((n_robots, n_robots))

    def reset(self) -> None:
        """No shared information (independent initial beliefs)."""
        self.links[:] = False
        self.spread_at_link[:] = 0.0
        self.partner_spread_at_link[:] = 0.0
        self.independent[:] = 0.0
        self.independent_at_link[:] = 0.0
        self.partner_independent_at_link[:] = 0.0
        self.exposure[:] = 0.0

    def add_independent_update(self, robots: NDArray[np.int64], predicted_spread: FloatArray,
                               updated_spread: FloatArray) -> None:
        """Robots ``robots`` were updated from independent measurements: position spread [m^2] before and after."""
        ratio = np.maximum(predicted_spread, 1e-300) / np.maximum(updated_spread, 1e-300)
        self.independent[robots] += 2.0 * np.log(np.maximum(ratio, 1.0))  # an update never raises the share

    def shared(self, robots: NDArray[np.int64], mates: NDArray[np.int64], covariances: FloatArray) -> NDArray[np.bool_]:
        """Whether each pair ``(robots[k], mates[k])`` shares information, after forgetting expired links.

        Args:
            robots, mates: ``(K,)`` robot indexes.
            covariances: ``(N, 3, 3)`` the beliefs' current covariances.
        """
        spread = position_spread(covariances)
        if self.fade_with_updates:
            # Share of each side's variance still the link's error, s = spread then / (spread now * exp(updates)):
            # the two errors correlate by at most sqrt(s_j s_k), forgotten at 1 / 2 as by the spread rule.
            holder = spread[:, None] * np.exp(self.independent[:, None] - self.independent_at_link)
            partner = spread[None, :] * np.exp(self.independent[None, :] - self.partner_independent_at_link)
            faded = holder * partner >= SPREAD_GROWTH_TO_FORGET**2 * self.spread_at_link * self.partner_spread_at_link
            self.links &= ~faded
        else:
            holder_grew = spread[:, None] >= SPREAD_GROWTH_TO_FORGET * self.spread_at_link
            partner_grew = spread[None, :] >= SPREAD_GROWTH_TO_FORGET * self.partner_spread_at_link
            self.links &= ~(holder_grew & partner_grew)
        links = self.links
        common = np.any(links[robots] & links[mates], axis=1)  # both hold a third robot's information
        return links[robots, mates] | links[mates, robots] | common

    def record(
        self, robots: NDArray[np.int64], mates: NDArray[np.int64], covariances: FloatArray,
        exposures: FloatArray | None = None,
    ) -> None:
        """Robot ``robots[k]`` fused ``mates[k]``: it now holds the mate's information and all the mate held.

        ``exposures (K,)``: the share of the mate's belief each term carried (a tempered update's exponent;
        default 1). A pair links once its shares since its last link sum to 1 (:data:`FULL_EXPOSURE`): until
        then the robot has counted the mate's error less than once, and multiplying again keeps it at most once.
        """
        if exposures is not None and len(robots):
            np.add.at(self.exposure, (robots, mates), exposures)
            full = self.exposure[robots, mates] >= FULL_EXPOSURE
            robots, mates = robots[full], mates[full]
            self.exposure[robots, mates] = 0.0
        if len(robots) == 0:
            return
        before = self.links.tolist()  # what each mate held before this step's fusions (lists: a handful of robots)
        spread = position_spread(covariances).tolist()
        for robot, mate in zip(robots.tolist(), mates.tolist(), strict=True):
            held = before[mate].copy()
            held[mate] = True
            held[robot] = False
            for other in [k for k, holds in enumerate(held) if holds]:
                self.links[robot, other] = True
                self.spread_at_link[robot, other] = spread[robot]
                self.partner_spread_at_link[robot, other] = spread[other]
                self.independent_at_link[robot, other] = self.independent[robot]
                self.partner_independent_at_link[robot, other] = self.independent[other]


def position_spread(covariances: FloatArray) -> FloatArray:
    """Trace of each position covariance ``(N,)`` [m^2]."""
    return np.asarray(covariances[:, 0, 0] + covariances[:, 1, 1], dtype=np.float64)
