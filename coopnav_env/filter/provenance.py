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
- A link is forgotten once *both* robots' position spread at least doubled since
  it was last made or renewed: the shared error is then at most half of either
  robot's error (correlation <= 0.5) and the product is safe again. This is Fox et
  al.'s argument that travel makes re-fusion safe, measured by each filter's own
  spread rather than by a distance. A stationary anchor's spread does not grow, so
  a leapfrogging team keeps intersecting; robots that met, drifted apart for half a
  loop and meet again multiply.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter.kinematics import FloatArray

SPREAD_GROWTH_TO_FORGET = 2.0
"""Growth of both robots' position spread (trace of the position covariance) that ends a link."""


class SharedInformation:
    """Links between ``n_robots`` beliefs: ``links[j, k]``, j's belief holds robot k's information."""

    def __init__(self, n_robots: int) -> None:
        self.links: NDArray[np.bool_] = np.zeros((n_robots, n_robots), dtype=bool)
        # j's and k's position spreads (trace of the position covariance [m^2]) when links[j, k] was last renewed.
        self.spread_at_link: FloatArray = np.zeros((n_robots, n_robots))
        self.partner_spread_at_link: FloatArray = np.zeros((n_robots, n_robots))

    def reset(self) -> None:
        """No shared information (independent initial beliefs)."""
        self.links[:] = False
        self.spread_at_link[:] = 0.0
        self.partner_spread_at_link[:] = 0.0

    def shared(self, robots: NDArray[np.int64], mates: NDArray[np.int64], covariances: FloatArray) -> NDArray[np.bool_]:
        """Whether each pair ``(robots[k], mates[k])`` shares information, after forgetting expired links.

        Args:
            robots, mates: ``(K,)`` robot indexes.
            covariances: ``(N, 3, 3)`` the beliefs' current covariances.
        """
        spread = position_spread(covariances)
        holder_grew = spread[:, None] >= SPREAD_GROWTH_TO_FORGET * self.spread_at_link
        partner_grew = spread[None, :] >= SPREAD_GROWTH_TO_FORGET * self.partner_spread_at_link
        self.links &= ~(holder_grew & partner_grew)
        links = self.links
        common = np.any(links[robots] & links[mates], axis=1)  # both hold a third robot's information
        return links[robots, mates] | links[mates, robots] | common

    def record(self, robots: NDArray[np.int64], mates: NDArray[np.int64], covariances: FloatArray) -> None:
        """Robot ``robots[k]`` fused ``mates[k]``: it now holds the mate's information and all the mate held."""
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


def position_spread(covariances: FloatArray) -> FloatArray:
    """Trace of each position covariance ``(N,)`` [m^2]."""
    return np.asarray(covariances[:, 0, 0] + covariances[:, 1, 1], dtype=np.float64)
