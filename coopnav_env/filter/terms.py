"""Which measurement terms reweight which robot: the paper's fusion rules (eq. 24-26).

Fusion rules (which measurement terms reweight robot j's particles):

- ``"beacon_first"`` (eq. 24): if the beacon sees j or j sees the beacon, only
  those beacon terms; otherwise the product over teammates n of ``w_nj * w_jn``.
- ``"propagator"`` (eq. 25) and ``"beacon_only"``: beacon terms only.
- ``"scout"`` (eq. 26): beacon terms when available, else only the terms with
  the propagator robot.
- ``"all"``: every available term.
- ``"none"``: no term (pure dead reckoning, a reference).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.config import FUSION_RULES
from coopnav_env.filter.kinematics import FloatArray


@dataclass(frozen=True)
class Term:
    """One measurement used for a robot: the other entity and who observed whom."""

    anchor: int  # entity index: 0 beacon, n + 1 robot n (n + n_beacons with several beacons)
    robot_observes: bool  # True: the robot measured the anchor; False: the anchor measured the robot


@dataclass(frozen=True)
class TermBatch:
    """K measurement terms as arrays: robot fused, anchor entity, direction, measured range [m] and bearing [rad]."""

    robots: NDArray[np.int64]
    anchors: NDArray[np.int64]  # entity index, as in Term
    robot_observes: NDArray[np.bool_]
    ranges: FloatArray
    bearings: FloatArray

    def select(self, mask: NDArray[np.bool_]) -> TermBatch:
        """The terms where ``mask (K,)`` is True."""
        return TermBatch(self.robots[mask], self.anchors[mask], self.robot_observes[mask], self.ranges[mask], self.bearings[mask])


def select_terms(
    visible: NDArray[np.bool_] | list[list[bool]], robot: int, rule: str, propagator: int | None = None, n_beacons: int = 1
) -> list[Term]:
    """The terms rule ``rule`` uses for robot ``robot`` given visibility flags ``V`` (K, K).

    Entities ``0 .. n_beacons - 1`` are fixed beacons (landmarks) and entity
    ``n_beacons + n`` is robot ``n``; ``V[a, b]`` is True when a measured b. With
    several beacons, "beacon terms" are the terms with any of them.

    Raises:
        ValueError: for an unknown rule, or ``"scout"`` without a propagator.
    """
    if rule not in FUSION_RULES:
        raise ValueError(f"unknown fusion rule {rule!r}; valid: {FUSION_RULES}")
    if rule == "none":
        return []
    # Python lists: this runs per robot and step on a handful of flags, where numpy indexing costs most.
    flags = visible.tolist() if isinstance(visible, np.ndarray) else visible
    me = robot + n_beacons
    beacon_terms = [Term(b, False) for b in range(n_beacons) if flags[b][me]]
    beacon_terms += [Term(b, True) for b in range(n_beacons) if flags[me][b]]
    if rule in ("beacon_only", "propagator"):
        return beacon_terms
    if rule == "scout":
        if propagator is None:
            raise ValueError("fusion rule 'scout' needs the propagator's robot index")
        teammates = [propagator + n_beacons] if propagator != robot else []
    else:
        teammates = [n for n in range(n_beacons, len(flags)) if n != me]
    teammate_terms = [Term(n, False) for n in teammates if flags[n][me]]
    teammate_terms += [Term(n, True) for n in teammates if flags[me][n]]
    if rule == "all":
        return beacon_terms + teammate_terms
    return beacon_terms if beacon_terms else teammate_terms
