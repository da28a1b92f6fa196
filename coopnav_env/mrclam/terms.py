"""The measurement terms of every step of a schedule, worked out once before the filter runs.

Which terms a fusion rule uses depends only on who detected whom, which the data
fixes in advance, so :func:`plan_terms` runs :func:`~coopnav_env.filter.localization.select_terms`
for every measurement step up front and stores the result as flat arrays; the
filter loop then only slices them. Entities: landmarks ``0 .. L-1`` (the rule's
beacons), then robots ``L .. L+B-1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.filter.localization import select_terms
from coopnav_env.mrclam.loader import IntArray, MrclamDataset
from coopnav_env.mrclam.schedule import Schedule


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
        n_landmarks: L.
    """

    offsets: IntArray
    robot: IntArray
    anchor: IntArray
    robot_observes: np.ndarray
    observer: IntArray
    measured_range: FloatArray
    measured_bearing: FloatArray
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


def plan_terms(dataset: MrclamDataset, schedule: Schedule, rule: str) -> TermPlan:
    """Every step's terms under fusion rule ``rule`` (a :func:`select_terms` rule)."""
    n_landmarks, n_robots = int(dataset.landmark_subjects.size), len(dataset.robots)
    n_entities = n_landmarks + n_robots
    entity = entity_of_subject(dataset)
    counts = np.zeros(schedule.group.shape[0], dtype=np.int64)
    columns: list[list[float]] = [[], [], [], [], [], []]
    for step in np.flatnonzero(~schedule.is_estimate).tolist():
        before = len(columns[0])
        groups = schedule.group[step]
        visible = np.zeros((n_entities, n_entities), dtype=bool)
        ranges = np.zeros((n_entities, n_entities))
        bearings = np.zeros((n_entities, n_entities))
        for robot in np.flatnonzero(groups >= 0).tolist():
            log = dataset.robots[robot]
            rows = slice(log.group_start[groups[robot]], log.group_start[groups[robot] + 1])
            me = n_landmarks + robot
            targets = entity[log.meas_subject[rows]]
            keep = (targets >= 0) & (targets != me)
            # Of repeated detections of one target in one instant the last is kept.
            visible[me, targets[keep]] = True
            ranges[me, targets[keep]] = log.meas_range[rows][keep]
            bearings[me, targets[keep]] = log.meas_bearing[rows][keep]
        involved = visible[n_landmarks:].any(axis=1) | visible[:, n_landmarks:].any(axis=0)
        for robot in np.flatnonzero(involved).tolist():
            me = n_landmarks + robot
            for term in select_terms(visible, robot, rule, n_beacons=n_landmarks):
                observer = me if term.robot_observes else term.anchor
                target = term.anchor if term.robot_observes else me
                for column, value in zip(
                    columns,
                    (robot, term.anchor, term.robot_observes, observer - n_landmarks, ranges[observer, target], bearings[observer, target]),
                    strict=True,
                ):
                    column.append(value)
        counts[step] = len(columns[0]) - before
    return TermPlan(
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        robot=np.asarray(columns[0], dtype=np.int64),
        anchor=np.asarray(columns[1], dtype=np.int64),
        robot_observes=np.asarray(columns[2], dtype=bool),
        observer=np.asarray(columns[3], dtype=np.int64),
        measured_range=np.asarray(columns[4], dtype=np.float64),
        measured_bearing=np.asarray(columns[5], dtype=np.float64),
        n_landmarks=n_landmarks,
    )
