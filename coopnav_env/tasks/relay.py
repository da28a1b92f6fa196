"""The relay: a reference controller whose robots drive their loops one after another (guided mode).

Robot ``i`` drives at full speed, ``offset_m`` [m] towards the inside of its loop, once every robot before
it (index order) reports estimated laps of at least ``handoff``, and stops when its own estimated laps
reach 1; until its turn it stands still where it started. While one robot drives, its teammates stand as
beacons for it at the start of the loop, which on the paper's worlds is in the beacon's range, so they
stay localized by the beacon and the driver sees them at both ends of its loop; the inside line is shorter
and passes beside the standing robots instead of through them.

Everything it reads is in each robot's own observation (version 2, :mod:`coopnav_env.tasks.guided`): its
agent id, its estimated laps and its teammates' reported ones, never ground truth. It is the teacher the
learned relay teams are cloned from (``training.imitate``) and their reference row on the leaderboard.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.nav.paths import Path

RELAY_OBSERVATION_VERSION = 2  # the first observation layout with estimated laps


def relay_actions(observations: FloatArray, slices: dict[str, slice], inside_signs: FloatArray,
                  handoff: float = 1.0) -> FloatArray:
    """Guided actions ``(B, 2)`` of the relay for task observations ``(B, D)`` of any robots.

    Args:
        observations: one row per robot, each the robot's own task observation (version >= 2).
        slices: the task's ``observation_layout.slices`` (``agent_id``, ``lap``, ``teammate_lap``).
        inside_signs: ``(N,)`` per robot index, +1 where its loop's inside is left of its direction of travel, else -1
            (:func:`inside_signs`).
        handoff: a robot starts once every robot before it reports at least this many estimated laps, in (0, 1].

    Returns:
        ``[1, sign]`` (full speed, ``a_offset`` at the inside limit) for robots whose turn it is, ``[-1, 0]``
        (stand still) for the others.
    """
    rows = np.atleast_2d(np.asarray(observations, dtype=np.float64))
    index = np.argmax(rows[:, slices["agent_id"]], axis=1)
    own = rows[:, slices["lap"]][:, 0]
    mates = rows[:, slices["teammate_lap"]]  # teammates in index order, the robot itself skipped
    before = np.arange(mates.shape[1])[None, :] < index[:, None]  # teammates with a lower index
    turn = np.all(~before | (mates >= handoff), axis=1) & (own < 1.0)
    actions = np.zeros((len(rows), 2))
    actions[:, 0] = np.where(turn, 1.0, -1.0)
    actions[:, 1] = np.where(turn, np.asarray(inside_signs, dtype=np.float64)[index], 0.0)
    return actions


def relay_slices(layout: Any) -> dict[str, slice]:
    """The slices of a task's ``observation_layout`` the relay reads.

    Raises:
        ValueError: for a layout without estimated laps (observation version < 2).
    """
    slices = dict(layout.slices)
    if "lap" not in slices:
        raise ValueError(f"the relay reads estimated laps: observation_version >= {RELAY_OBSERVATION_VERSION} needed, "
                         f"the task's observation has {sorted(slices)}")
    return slices


def inside_signs(paths: Sequence[Path]) -> FloatArray:
    """Per robot, +1 if its loop runs anti-clockwise (the inside on its left, ``a_offset > 0``), else -1."""
    return np.array([1.0 if path.signed_area() > 0 else -1.0 for path in paths])


class Relay:
    """The relay as an arena controller (``relay:<offset m>[:<handoff>]``, e.g. ``relay:2@convoy:3``).

    Args:
        offset_m: the inside offset [m]; the task's ``max_offset_m`` (below the route corridor's 2.5 m).
        handoff: estimated laps of the robots before it after which a robot starts, in (0, 1].
    """

    action_mode = "guided"

    def __init__(self, offset_m: float = 2.0, handoff: float = 1.0) -> None:
        if not (math.isfinite(offset_m) and offset_m > 0):
            raise ValueError(f"offset_m must be > 0 [m], got {offset_m!r}")
        if not (math.isfinite(handoff) and 0.0 < handoff <= 1.0):
            raise ValueError(f"handoff must be in (0, 1] (estimated laps), got {handoff!r}")
        self.offset_m, self.handoff = float(offset_m), float(handoff)
        self.name = f"relay:{offset_m:g}" + ("" if handoff == 1.0 else f":{handoff:g}")
        self.task_kwargs = {"max_offset_m": self.offset_m}  # the default observation version has the laps
        self._signs = np.zeros(0)
        self._slices: dict[str, slice] = {}

    def reset(self, env: Any, seed: int, observations: dict[str, np.ndarray]) -> None:
        """Read the team's loop directions and the task's observation layout.

        Raises:
            ValueError: for a task whose observations carry no estimated laps (version < 2).
        """
        self._slices = relay_slices(env.observation_layout)
        self._signs = inside_signs(env.team.paths)

    def act(self, env: Any, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        agents = [a for a in env.possible_agents if a in observations]
        if not agents:
            return {}
        rows = np.stack([observations[a] for a in agents])
        actions = relay_actions(rows, self._slices, self._signs, self.handoff)
        return dict(zip(agents, actions, strict=True))
