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


def plan_terms(dataset: MrclamDataset, schedule: Schedule, rule: str, odometry: OdometryIntegral) -> TermPlan:
    """Every step's terms under fusion rule ``rule`` (a :func:`select_terms` rule).

    Steps in which no robot detected a teammate have the same terms under every rule
    but ``"none"``: each detection of a landmark. Only the other steps ask
    :func:`select_terms` (the one statement of the rules).
    """
    n_landmarks, n_robots = int(dataset.landmark_subjects.size), len(dataset.robots)
    n_entities = n_landmarks + n_robots
    entity = entity_of_subject(dataset)
    counts = np.zeros(schedule.group.shape[0], dtype=np.int64)
    columns: list[list[float]] = [[], [], [], [], [], [], []]

    def add(step: int, robot: int, anchor: int, observes: bool, observer: int, measured: tuple[float, float]) -> None:
        for column, value in zip(columns, (step, robot, anchor, observes, observer, *measured), strict=True):
            column.append(value)

    for step in np.flatnonzero(~schedule.is_estimate).tolist() if rule != "none" else []:
        before = len(columns[0])
        detections: dict[tuple[int, int], tuple[float, float]] = {}  # (observer entity, target entity) -> (range, bearing)
        for robot in np.flatnonzero(schedule.group[step] >= 0).tolist():
            log = dataset.robots[robot]
            group = schedule.group[step, robot]
            me = n_landmarks + robot
            for row in range(int(log.group_start[group]), int(log.group_start[group + 1])):
                target = int(entity[log.meas_subject[row]])
                if target >= 0 and target != me:
                    # Of repeated detections of one target in one instant the last is kept.
                    detections[(me, target)] = (float(log.meas_range[row]), float(log.meas_bearing[row]))
        if all(target < n_landmarks for _, target in detections):
            for (me, target), measured in detections.items():
                add(step, me - n_landmarks, target, True, me - n_landmarks, measured)
        else:
            visible = np.zeros((n_entities, n_entities), dtype=bool)
            for observer, target in detections:
                visible[observer, target] = True
            involved = visible[n_landmarks:].any(axis=1) | visible[:, n_landmarks:].any(axis=0)
            for robot in np.flatnonzero(involved).tolist():
                me = n_landmarks + robot
                for term in select_terms(visible, robot, rule, n_beacons=n_landmarks):
                    observer = me if term.robot_observes else term.anchor
                    target = term.anchor if term.robot_observes else me
                    add(step, robot, term.anchor, term.robot_observes, observer - n_landmarks, detections[(observer, target)])
        counts[step] = len(columns[0]) - before
    steps = np.asarray(columns[0], dtype=np.int64)
    anchor = np.asarray(columns[2], dtype=np.int64)
    observers = np.asarray(columns[4], dtype=np.int64)
    return TermPlan(
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        robot=np.asarray(columns[1], dtype=np.int64),
        anchor=anchor,
        robot_observes=np.asarray(columns[3], dtype=bool),
        observer=observers,
        measured_range=np.asarray(columns[5], dtype=np.float64),
        measured_bearing=np.asarray(columns[6], dtype=np.float64),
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
