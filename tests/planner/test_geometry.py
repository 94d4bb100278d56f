import numpy as np
import pytest

from planner.geometry import relative_goal, steps_from_value, to_robot_frame, value_from_steps


def test_goal_straight_ahead_left_and_behind():
    # Robot at (1, 2) facing north (yaw = pi/2).
    g = relative_goal(1.0, 2.0, np.pi / 2, [1.0, 0.0, 1.0], [5.0, 2.0, 0.0])
    np.testing.assert_allclose(g[0], [0.0, 1.0, 3.0], atol=1e-6)  # 3 m ahead
    np.testing.assert_allclose(g[1], [1.0, 0.0, 1.0], atol=1e-6)  # 1 m west = to the left
    np.testing.assert_allclose(g[2], [0.0, -1.0, 2.0], atol=1e-6)  # 2 m behind


def test_goal_right_is_negative_bearing_and_on_robot_is_ahead():
    g = relative_goal(0.0, 0.0, 0.0, [1.0, 0.0], [-1.0, 0.0])
    np.testing.assert_allclose(g[0], [-np.sqrt(0.5), np.sqrt(0.5), np.sqrt(2)], atol=1e-6)
    np.testing.assert_allclose(g[1], [0.0, 1.0, 0.0], atol=1e-6)


def test_vectorised_shapes_and_consistency_with_robot_frame():
    rng = np.random.default_rng(0)
    x, y, yaw, gx, gy = rng.normal(size=(5, 4, 3))
    g = relative_goal(x, y, yaw, gx, gy)
    local = to_robot_frame(x, y, yaw, gx, gy)
    assert g.shape == (4, 3, 3) and g.dtype == np.float32
    np.testing.assert_allclose(g[..., 2] * g[..., 1], local[..., 0], atol=1e-5)
    np.testing.assert_allclose(g[..., 2] * g[..., 0], local[..., 1], atol=1e-5)


def test_robot_frame_rotation():
    p = to_robot_frame(1.0, 1.0, np.pi, 0.0, 2.0)
    np.testing.assert_allclose(p, [1.0, -1.0], atol=1e-12)


@pytest.mark.parametrize("gamma", [0.9, 0.99])
def test_steps_value_roundtrip(gamma):
    d = np.array([0.0, 1.0, 7.5, 50.0, 100.0])
    np.testing.assert_allclose(steps_from_value(value_from_steps(d, gamma), gamma), d, rtol=1e-6, atol=1e-9)
    # One step at -1 is V = -1, so d = 1 exactly.
    assert steps_from_value(-1.0, gamma) == pytest.approx(1.0)


def test_steps_from_value_is_finite_outside_the_range():
    gamma = 0.99
    d = steps_from_value([1.0, -1.0 / (1 - gamma), -1e6], gamma)
    assert np.all(np.isfinite(d)) and d[0] == 0.0 and d[1] > 1000 and d[2] == d[1]
