"""Which measurement terms each fusion rule uses for every combination of V flags (eq. 24-26)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from coopnav_env.filter.localization import Term, select_terms

B, ROBOT, MATE, OTHER = 0, 1, 2, 3  # entity indexes: beacon, robot 0 (under test), robot 1, robot 2


def flags(v1j: bool, vj1: bool, vnj: bool, vjn: bool) -> np.ndarray:
    visible = np.zeros((4, 4), dtype=bool)
    visible[B, ROBOT], visible[ROBOT, B] = v1j, vj1
    visible[MATE, ROBOT], visible[ROBOT, MATE] = vnj, vjn
    return visible


def expected_beacon(v1j: bool, vj1: bool) -> set[Term]:
    return {t for t, on in ((Term(B, False), v1j), (Term(B, True), vj1)) if on}


def expected_mate(vnj: bool, vjn: bool) -> set[Term]:
    return {t for t, on in ((Term(MATE, False), vnj), (Term(MATE, True), vjn)) if on}


@pytest.mark.parametrize("v", list(itertools.product([False, True], repeat=4)))
def test_every_rule_for_every_flag_combination(v: tuple[bool, bool, bool, bool]) -> None:
    v1j, vj1, vnj, vjn = v
    visible = flags(*v)
    beacon, mate = expected_beacon(v1j, vj1), expected_mate(vnj, vjn)
    assert set(select_terms(visible, 0, "all")) == beacon | mate
    assert set(select_terms(visible, 0, "beacon_only")) == beacon
    assert set(select_terms(visible, 0, "propagator")) == beacon
    # eq. 24: beacon terms when at least one exists (V_1j + V_j1 >= 1), else the teammate terms
    assert set(select_terms(visible, 0, "beacon_first")) == (beacon if beacon else mate)
    # eq. 26: a scout uses the propagator (robot 1) only when the beacon is unavailable
    assert set(select_terms(visible, 0, "scout", propagator=1)) == (beacon if beacon else mate)


def test_scout_ignores_teammates_other_than_the_propagator() -> None:
    visible = np.zeros((4, 4), dtype=bool)
    visible[OTHER, ROBOT] = visible[ROBOT, OTHER] = True
    assert select_terms(visible, 0, "scout", propagator=1) == []
    assert set(select_terms(visible, 0, "scout", propagator=2)) == {Term(OTHER, False), Term(OTHER, True)}
    assert set(select_terms(visible, 0, "beacon_first")) == {Term(OTHER, False), Term(OTHER, True)}


def test_rule_errors() -> None:
    visible = np.zeros((3, 3), dtype=bool)
    with pytest.raises(ValueError, match="unknown fusion rule"):
        select_terms(visible, 0, "everything")
    with pytest.raises(ValueError, match="propagator"):
        select_terms(visible, 0, "scout")
