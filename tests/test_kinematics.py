from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from coopnav_env.filter.kinematics import BicycleModel, UnicycleModel, wrap_angle


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_range_and_equivalence(angle: float) -> None:
    wrapped = float(wrap_angle(angle))
    assert -np.pi < wrapped <= np.pi
    assert np.isclose(np.cos(wrapped), np.cos(angle), atol=1e-9)
    assert np.isclose(np.sin(wrapped), np.sin(angle), atol=1e-9)


def test_wrap_angle_keeps_pi_and_maps_minus_pi_to_pi() -> None:
    assert wrap_angle(np.pi) == np.pi
    assert wrap_angle(-np.pi) == np.pi


def test_bicycle_follows_the_analytic_circle() -> None:
    # Eq. 5 with constant inputs: a circle of radius R = l / tan(phi) about the turning centre.
    wheelbase, speed, steering, dt = 0.5, 1.0, 0.3, 0.05
    radius = wheelbase / np.tan(steering)
    model = BicycleModel(wheelbase)
    pose = np.array([[0.0, 0.0, 0.0]])
    centre = np.array([0.0, radius])
    for k in range(1, 400):
        pose = model.step(pose, np.array([speed]), np.array([steering]), dt)
        t = k * dt
        angle = speed * t / radius
        expected = np.array([radius * np.sin(angle), radius * (1 - np.cos(angle)), wrap_angle(angle)])
        np.testing.assert_allclose(pose[0, :2], expected[:2], atol=1e-9)
        assert abs(wrap_angle(pose[0, 2] - expected[2])) < 1e-9
        assert np.isclose(np.linalg.norm(pose[0, :2] - centre), radius, atol=1e-9)


def test_bicycle_straight_line_and_reverse() -> None:
    model = BicycleModel(0.5)
    pose = np.array([[1.0, 2.0, np.pi / 2]])
    forward = model.step(pose, np.array([2.0]), np.array([0.0]), 0.5)
    np.testing.assert_allclose(forward[0], [1.0, 3.0, np.pi / 2], atol=1e-12)
    back = model.step(forward, np.array([-2.0]), np.array([0.0]), 0.5)
    np.testing.assert_allclose(back[0], pose[0], atol=1e-12)


def test_unicycle_turns_in_place_and_on_a_circle() -> None:
    model = UnicycleModel()
    spun = model.step(np.zeros((1, 3)), np.array([0.0]), np.array([1.0]), 0.5)
    np.testing.assert_allclose(spun[0], [0.0, 0.0, 0.5], atol=1e-12)
    pose = np.zeros((1, 3))
    for _ in range(100):  # omega = v / R with R = 2: a quarter circle after pi s
        pose = model.step(pose, np.array([1.0]), np.array([0.5]), np.pi / 100)
    np.testing.assert_allclose(pose[0], [2.0, 2.0, np.pi / 2], atol=1e-9)
