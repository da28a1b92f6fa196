"""Which measurement terms reweight which robot: the paper's fusion rules (eq. 24-26), and their layout.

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

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.config import FUSION_RULES
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.filter.measurements import BEACON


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


TermSelection = tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_], NDArray[np.int64]]
"""Robots ``(K,)``, anchors, directions, teammate mask, and beacon and teammate term counts per robot ``(N, 2)``."""


@dataclass(frozen=True)
class TermLayout:
    """What an update derives from a term selection alone (read-only arrays)."""

    measured: NDArray[np.int64]  # each term's (observer, target) entry of the flattened (N + 1, N + 1) detection arrays
    any_teammate: bool
    beacon: NDArray[np.bool_]  # the beacon terms
    mask: NDArray[np.bool_]  # the robots the terms update


# Selections and their layouts by (visibility flags, updating robots, rules, propagators), shared by every localizer.
_SELECTIONS: dict[tuple[bytes, bytes, tuple[str, ...], tuple[int | None, ...]], tuple[TermSelection, TermLayout]] = {}
_MAX_SELECTIONS = 4096


def _term_order(term: Term) -> tuple[int, bool]:
    return term.anchor, term.robot_observes


def select_team_terms(
    visible: NDArray[np.bool_],
    updating: NDArray[np.bool_],
    rules: Sequence[str],
    propagators: Sequence[int | None],
    may_fuse: Callable[[int, int], bool] | None = None,
) -> tuple[TermSelection, TermLayout]:
    """Every updating robot's terms (:func:`select_terms`) as read-only arrays, with one beacon, and their layout.

    Args:
        visible: ``(N + 1, N + 1)`` visibility flags (entity 0 the beacon).
        updating: ``(N,)`` robots whose weights this step's terms may change.
        rules, propagators: each robot's fusion rule and propagator.
        may_fuse: ``may_fuse(robot, mate)``, the re-use guard on teammate terms; None: none.

    Without a guard the terms are a function of the flags and rules alone and repeat from step
    to step, so each combination is computed once (for every localizer).
    """
    key = (visible.tobytes(), updating.tobytes(), tuple(rules), tuple(propagators))
    if may_fuse is None and (known := _SELECTIONS.get(key)) is not None:
        return known
    robots, anchors, observes = [], [], []
    flags = visible.tolist()
    for robot in np.flatnonzero(updating).tolist():
        terms = select_terms(flags, robot, rules[robot], propagators[robot])
        if may_fuse is not None:
            terms = [t for t in terms if t.anchor == BEACON or may_fuse(robot, t.anchor - 1)]
        # Adjacent directions of one observation share their geometry (and teammate draw) in the kernel.
        for term in sorted(terms, key=_term_order):
            robots.append(robot)
            anchors.append(term.anchor)
            observes.append(term.robot_observes)
    robot_idx = np.asarray(robots, dtype=np.int64)
    anchor_idx = np.asarray(anchors, dtype=np.int64)
    teammate = anchor_idx != BEACON
    n_robots = len(updating)
    counts = np.stack([np.bincount(robot_idx[~teammate], minlength=n_robots),
                       np.bincount(robot_idx[teammate], minlength=n_robots)], axis=1)  # fmt: skip
    robot_observes = np.asarray(observes, dtype=bool)
    observer = np.where(robot_observes, robot_idx + 1, anchor_idx)
    target = np.where(robot_observes, anchor_idx, robot_idx + 1)
    mask = np.zeros(n_robots, dtype=bool)
    mask[robot_idx] = True
    layout = TermLayout(observer * visible.shape[0] + target, bool(teammate.any()), ~teammate, mask)
    selection = (robot_idx, anchor_idx, robot_observes, teammate, counts)
    for array in (*selection, layout.measured, layout.beacon, layout.mask):
        array.setflags(write=False)
    if may_fuse is None:
        if len(_SELECTIONS) >= _MAX_SELECTIONS:
            _SELECTIONS.clear()
        _SELECTIONS[key] = (selection, layout)
    return selection, layout


def subset_terms(batch: TermBatch, chosen: NDArray[np.bool_]) -> TermBatch:
    """``batch.select(chosen)``; the batch itself when every term is chosen, a shared empty one when none is."""
    count = np.count_nonzero(chosen)  # a fraction of any() and all()'s cost on a few terms
    if not count:
        return NO_TERMS
    return batch if count == len(chosen) else batch.select(chosen)


NO_TERMS = TermBatch(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool), np.zeros(0),
                      np.zeros(0))  # fmt: skip
