"""The measurement terms of every step of a schedule, worked out once before the filter runs.

Which terms a fusion rule uses depends only on who detected whom, which the data
fixes in advance, so :func:`plan_terms` runs :func:`~coopnav_env.filter.terms.select_terms`
for every measurement step up front and stores the result as flat arrays; the
filter loop then only slices them. Entities: landmarks ``0 .. L-1`` (the rule's
beacons), then robots ``L .. L+B-1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.filter.terms import select_terms
from coopnav_env.mrclam.loader import IntArray, MrclamDataset
from coopnav_env.mrclam.schedule import OdometryIntegral, Schedule


@dataclass(frozen=True)
class TermPlan:
    """Terms of step ``s``: rows ``offsets[s]:offsets[s + 1]`` of the arrays.

    Attributes:
        offsets: ``(S + 1,)`` row ranges per step (estimate steps have none).
        robot: ``(T,)`` filter (robot index) each term reweights.
        anchor: ``(T,)`` the other entity: a landmark index, or ``L + n`` for robot n.
        robot_observes: ``(T,)`` True when the robot measured the anchor.
        observer: ``(T,)`` robot index that made the measurement (its clock is the measurement time).
        measured_range: ``(T,)`` [m].
        measured_bearing: ``(T,)`` [rad] in the observer's frame.
        teammate_move: ``(T, 2)`` for a teammate anchor, its odometry ``(int v dt [m], int omega dt [rad])``
            from its clock to the measurement time (what it adds to its broadcast estimate); 0 for landmarks.
        n_landmarks: L.
    """

    offsets: IntArray
    robot: IntArray
    anchor: IntArray
    robot_observes: np.ndarray
    observer: IntArray
    measured_range: FloatArray
    measured_bearing: FloatArray
    teammate_move: FloatArray
    n_landmarks: int

    def is_landmark(self, rows: slice) -> np.ndarray:
        """``(K,)`` True for the terms in ``rows`` whose anchor is a landmark."""
        return self.anchor[rows] < self.n_landmarks


def entity_of_subject(dataset: MrclamDataset) -> IntArray:
    """Entity index of every subject number; -1 for a subject with a barcode but no surveyed position."""
    n_landmarks, n_robots = int(dataset.landmark_subjects.size), len(dataset.robots)
    n_subjects = max([*dataset.barcode_to_subject.values(), *dataset.landmark_subjects.tolist(), n_robots]) + 1
    entity = np.full(n_subjects, -1, dtype=np.int64)
    entity[dataset.landmark_subjects] = np.arange(n_landmarks)
    entity[1 : n_robots + 1] = n_landmarks + np.arange(n_robots)
    return entity


def _detections(dataset: MrclamDataset, schedule: Schedule, entity: IntArray) -> tuple[IntArray, ...]:
    """Every usable detection of every measurement step, as flat arrays ``(step, robot, target, row)``.

    Listed by step, then robot, then the row's place in its group: the order the rules see them in.
    Of repeated detections of one target by one robot in one instant the row is the last one, at the
    place of the first (a dict's update). ``target`` is an entity; ``row`` indexes the robot's log.
    """
    n_landmarks = int(dataset.landmark_subjects.size)
    parts = []
    for n, log in enumerate(dataset.robots):
        steps = np.flatnonzero(schedule.group[:, n] >= 0)
        groups = schedule.group[steps, n]
        first, lengths = log.group_start[groups], np.diff(log.group_start)[groups]
        ends = np.cumsum(lengths)
        rows = np.arange(int(ends[-1]) if ends.size else 0) - np.repeat(ends - lengths - first, lengths)
        target = entity[log.meas_subject[rows]]
        usable = (target >= 0) & (target != n_landmarks + n)
        parts.append((np.repeat(steps, lengths)[usable], np.full(int(usable.sum()), n), target[usable], rows[usable]))
    step, robot, target, row = (np.concatenate([p[i] for p in parts]).astype(np.int64) for i in range(4))
    order = np.lexsort((robot, step))  # stable: rows keep their order within a group
    step, robot, target, row = step[order], robot[order], target[order], row[order]
    # Repeats: sort by (step, robot, target) keeping the order, then take each run's last row at its first place.
    key = np.lexsort((target, robot, step))
    same = np.zeros(key.size, dtype=bool)
    same[1:] = (step[key][1:] == step[key][:-1]) & (robot[key][1:] == robot[key][:-1]) & (target[key][1:] == target[key][:-1])
    run_first = np.flatnonzero(~same)
    run_last = np.append(run_first[1:], key.size) - 1
    keep = np.sort(key[run_first])
    last_row = np.empty(key.size, dtype=np.int64)
    last_row[key[run_first]] = row[key[run_last]]
    return step[keep], robot[keep], target[keep], last_row[keep]


def _pattern_terms(
    pattern: frozenset[tuple[int, int]], n_entities: int, n_landmarks: int, rule: str
) -> list[tuple[int, int, bool, int, int]]:
    """``(robot, anchor, robot_observes, observer robot, seen entity)`` of each term of a step whose detections
    are the ``(observer entity, target entity)`` pairs ``pattern``."""
    visible = [[False] * n_entities for _ in range(n_entities)]  # lists: select_terms reads them fastest
    for observer, seen in pattern:
        visible[observer][seen] = True
    involved = sorted({e - n_landmarks for pair in pattern for e in pair if e >= n_landmarks})
    out = []
    for robot in involved:
        me = n_landmarks + robot
        for term in select_terms(visible, robot, rule, n_beacons=n_landmarks):
            observer, seen = (me, term.anchor) if term.robot_observes else (term.anchor, me)
            out.append((robot, term.anchor, term.robot_observes, observer - n_landmarks, seen))
    return out


def plan_terms(dataset: MrclamDataset, schedule: Schedule, rule: str, odometry: OdometryIntegral) -> TermPlan:
    """Every step's terms under fusion rule ``rule`` (a :func:`select_terms` rule).

    Steps in which no robot detected a teammate have the same terms under every rule
    but ``"none"``: each detection of a landmark (worked out for all of them at once).
    Only the other steps ask :func:`select_terms` (the one statement of the rules).
    """
    n_landmarks, n_robots = int(dataset.landmark_subjects.size), len(dataset.robots)
    n_entities = n_landmarks + n_robots
    step, robot, target, row = _detections(dataset, schedule, entity_of_subject(dataset))
    if rule == "none":
        step, robot, target, row = step[:0], robot[:0], target[:0], row[:0]
    ranges, bearings = np.empty(step.size), np.empty(step.size)
    for n, log in enumerate(dataset.robots):
        mine = robot == n
        ranges[mine], bearings[mine] = log.meas_range[row[mine]], log.meas_bearing[row[mine]]
    # Landmark-only steps (plain): each detection is the robot's term, observed by itself. The others ask the rule.
    teammate_steps = np.unique(step[target >= n_landmarks])
    plain = ~np.isin(step, teammate_steps)
    found: list[tuple[int, int, int, bool, int, float, float]] = []
    # The terms depend only on who saw whom: steps with the same pattern share one select_terms pass.
    patterns: dict[frozenset[tuple[int, int]], list[tuple[int, int, bool, int, int]]] = {}
    bounds = np.searchsorted(step, np.stack([teammate_steps, teammate_steps + 1])).T.tolist()
    pairs = list(zip((n_landmarks + robot).tolist(), target.tolist(), strict=True))
    measured = list(zip(ranges.tolist(), bearings.tolist(), strict=True))
    for s_step, (lo, hi) in zip(teammate_steps.tolist(), bounds, strict=True):
        detections = dict(zip(pairs[lo:hi], measured[lo:hi], strict=True))
        pattern = frozenset(detections)
        if pattern not in patterns:
            patterns[pattern] = _pattern_terms(pattern, n_entities, n_landmarks, rule)
        found.extend((s_step, *t[:4], *detections[(t[3] + n_landmarks, t[4])]) for t in patterns[pattern])
    columns = [list(column) for column in zip(*found, strict=True)] if found else [[] for _ in range(7)]
    steps = np.concatenate([step[plain], np.asarray(columns[0], dtype=np.int64)])
    order = np.argsort(steps, kind="stable")

    def merged(landmark_only: np.ndarray, column: int, dtype: type) -> np.ndarray:
        return np.concatenate([landmark_only, np.asarray(columns[column], dtype=dtype)])[order]

    steps, robots = steps[order], merged(robot[plain], 1, np.int64)
    anchor = merged(target[plain], 2, np.int64)
    observers = merged(robot[plain], 4, np.int64)
    counts = np.bincount(steps, minlength=schedule.group.shape[0])
    return TermPlan(
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        robot=robots,
        anchor=anchor,
        robot_observes=merged(np.ones(int(plain.sum()), dtype=bool), 3, bool),
        observer=observers,
        measured_range=merged(ranges[plain], 5, np.float64),
        measured_bearing=merged(bearings[plain], 6, np.float64),
        teammate_move=_teammate_moves(schedule, odometry, steps, anchor - n_landmarks, observers),
        n_landmarks=n_landmarks,
    )


def _teammate_moves(
    schedule: Schedule, odometry: OdometryIntegral, steps: IntArray, teammate: IntArray, observer: IntArray
) -> FloatArray:
    """``(T, 2)`` odometry of each term's teammate anchor from its own clock to the observer's clock."""
    moves = np.zeros((steps.size, 2))
    for n in np.unique(teammate[teammate >= 0]).tolist():
        rows = np.flatnonzero(teammate == n)
        measured_at = schedule.target[steps[rows], observer[rows]]
        moves[rows] = odometry.at(n, measured_at) - odometry.at(n, schedule.target[steps[rows], n])
    return moves
