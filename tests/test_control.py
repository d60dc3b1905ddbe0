"""The control chain: controller, projection, unicycle, wheels, saturation, right-hand rule."""

import numpy as np
import pytest

from robotherd.testbed.control import (
    AXLE_LENGTH,
    PROJECTION_DISTANCE,
    WHEEL_RADIUS,
    position_controller,
    projected_points,
    projection_matrices,
    right_hand_rule,
    stall_senses,
    saturate_wheels,
    si_to_unicycle,
    unicycle_to_wheels,
    wheels_to_unicycle,
)


def test_position_controller_gain_and_limit():
    positions = np.zeros((2, 2))
    goals = np.array([[0.05, 0.0], [3.0, 4.0]])
    u = position_controller(positions, goals, gain=2.0, speed_limit=0.2)
    np.testing.assert_allclose(u[0], [0.1, 0.0])
    np.testing.assert_allclose(u[1], [0.12, 0.16])


def test_si_to_unicycle_inverts_the_projection_matrix():
    rng = np.random.default_rng(1)
    theta = rng.uniform(-np.pi, np.pi, 50)
    u = rng.normal(size=(50, 2))
    unicycle = si_to_unicycle(u, theta)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", projection_matrices(theta), unicycle), u, atol=1e-12)


def test_wheels_and_unicycle_are_inverse():
    rng = np.random.default_rng(2)
    wheels = rng.uniform(-12.5, 12.5, size=(50, 2))
    np.testing.assert_allclose(unicycle_to_wheels(wheels_to_unicycle(wheels)), wheels, atol=1e-12)
    v, omega = wheels_to_unicycle(np.array([[-5.0, 5.0]]))[0]
    assert v == pytest.approx(0.0) and omega == pytest.approx(2 * WHEEL_RADIUS * 5.0 / AXLE_LENGTH)


def test_saturation_keeps_the_wheel_ratio():
    wheels = np.array([[25.0, -12.5], [1.0, 2.0]])
    scaled, saturated = saturate_wheels(wheels, limit=12.5)
    np.testing.assert_allclose(scaled, [[12.5, -6.25], [1.0, 2.0]])
    assert saturated.tolist() == [True, False]


def test_projected_points_are_ahead_of_the_axle():
    poses = np.array([[1.0, 2.0, np.pi / 2]])
    np.testing.assert_allclose(projected_points(poses), [[1.0, 2.0 + PROJECTION_DISTANCE]], atol=1e-12)


def test_right_hand_rule_turns_clockwise_only_when_blocked_on_the_way():
    u = np.array([[0.1, 0.0], [-0.1, 0.0], [0.0, 0.1], [0.0, 0.1]])
    points = np.array([[0.0, 0.0], [0.2, 0.0], [5.0, 5.0], [0.1, 0.3]])  # robot 3 moves away from everyone
    far = np.full(4, 1.0)
    turned = right_hand_rule(u, points, far, max_angle=np.deg2rad(30), onset=0.45, safety_radius=0.17)
    np.testing.assert_allclose(np.linalg.norm(turned, axis=1), np.linalg.norm(u, axis=1))
    assert turned[0, 1] < 0 < turned[1, 1]  # head-on pair: each veers to its own right
    np.testing.assert_allclose(turned[2], u[2])  # alone: unchanged
    np.testing.assert_allclose(turned[3], u[3])  # neighbours behind it only: unchanged


def test_a_parked_blocker_is_passed_on_the_side_away_from_it():
    """Northbound, with a parked robot ahead on its right the robot turns left (counter-clockwise), on its left it
    turns right; a robot on its way on its right does not change the rule (it turns right, as that one will)."""
    u = np.array([[0.0, 0.1], [0.0, 0.0]])
    parked = np.array([1.0, 0.0])
    right = right_hand_rule(u, np.array([[0.0, 0.0], [0.05, 0.25]]), parked)
    left = right_hand_rule(u, np.array([[0.0, 0.0], [-0.05, 0.25]]), parked)
    assert right[0, 0] < 0 < left[0, 0]
    moving = right_hand_rule(u, np.array([[0.0, 0.0], [0.05, 0.25]]), np.array([1.0, 1.0]))
    assert moving[0, 0] > 0


def test_the_stall_breaker_reverses_the_lowest_numbered_of_each_stalled_group():
    """Robots 1, 2 and 4 stalled within reach of each other (4 already reversed), robot 0 stalled alone far away,
    robot 3 moved, robot 5 still but at its goal: 0 and 1 reverse, 2 and 4 keep their sense, 3 and 5 go back to +1."""
    anchor = np.array([[-3.0, 0.0], [0.0, 0.0], [0.2, 0.0], [0.4, 0.0], [0.0, 0.3], [0.5, 0.5]])
    centres = anchor + np.array([[0, 0], [0.01, 0], [0, 0.01], [0.1, 0], [0, 0], [0, 0]])
    goals = centres + np.array([[1.0, 0], [1.0, 0], [-1.0, 0], [1.0, 0], [0, -1.0], [0.05, 0]])
    sense = np.array([1.0, 1.0, 1.0, -1.0, -1.0, -1.0])
    new = stall_senses(centres, anchor, goals, sense, stall_distance=0.02, on_the_way=0.1, reach=0.9)
    np.testing.assert_array_equal(new, [-1, -1, 1, 1, -1, 1])


def test_right_hand_rule_is_off_near_the_goal():
    """Close to its goal a robot is not turned (a turned field makes a unicycle orbit its goal)."""
    u = np.array([[0.1, 0.0], [-0.1, 0.0]])
    points = np.array([[0.0, 0.0], [0.2, 0.0]])
    near = right_hand_rule(u, points, np.array([0.04, 0.04]), settle_radius=0.05)
    np.testing.assert_allclose(near, u)
    half = right_hand_rule(u, points, np.array([0.075, 1.0]), max_angle=np.deg2rad(40), settle_radius=0.05)
    angle = np.arctan2(-half[:, 1], half[:, 0] * np.array([1, -1]))
    assert abs(angle[0]) == pytest.approx(abs(angle[1]) / 2, rel=1e-9)




def test_right_hand_rule_turns_away_from_a_wall_on_the_right():
    """Along the bottom wall, moving +x, the right-hand side is the wall: the robot passes on its left (up)."""
    u = np.array([[0.1, 0.0], [0.1, 0.0]])
    points = np.array([[0.0, -0.85], [0.2, -0.85]])  # robot 1 parked ahead, both at the wall
    bounds = (-1.5, 1.5, -0.91, 0.91)
    turned = right_hand_rule(u, points, np.array([1.0, 0.0]), bounds=bounds)
    assert turned[0, 1] > 0  # away from the wall
    open_floor = right_hand_rule(u, points + [0, 0.85], np.array([1.0, 0.0]), bounds=bounds)
    assert open_floor[0, 1] < 0  # in the open: the right-hand rule


def test_right_hand_rule_head_on_at_a_wall_both_keep_right():
    """Two robots on their way head-on 0.26 m above the bottom boundary: both turn to their right (they circle each
    other one way). The wall flip is for a parked blocker only; measured at the robot itself it once turned the
    eastbound robot to its left, both dodged up, and the pair stalled for whole drive timeouts."""
    u = np.array([[0.1, 0.0], [-0.1, 0.0]])
    points = np.array([[0.0, -0.65], [0.25, -0.65]])
    turned = right_hand_rule(u, points, np.array([1.0, 1.0]), bounds=(-1.5, 1.5, -0.91, 0.91))
    assert turned[0, 1] < 0 < turned[1, 1]



def test_the_wall_room_is_measured_at_the_parked_blocker_not_at_the_robot():
    """A robot and its parked blocker at different distances from the bottom wall (barrier bounds y >= -0.91): the
    side is decided by the room (< 2 r = 0.34 m) below the blocker, whatever the room below the robot."""
    u = np.array([[0.1, 0.0], [0.0, 0.0]])
    bounds = (-1.5, 1.5, -0.91, 0.91)
    parked = np.array([1.0, 0.0])
    # the robot 0.31 m above the wall, the blocker 0.51 m: room at the blocker, so the right-hand rule (down)
    near_robot = right_hand_rule(u, np.array([[0.0, -0.60], [0.2, -0.40]]), parked, bounds=bounds)
    assert near_robot[0, 1] < 0
    # the robot 0.36 m above the wall, the blocker 0.16 m: no room below the blocker, so it passes above (up)
    near_blocker = right_hand_rule(u, np.array([[0.0, -0.55], [0.15, -0.75]]), parked, bounds=bounds)
    assert near_blocker[0, 1] > 0


def test_a_blocker_still_turning_near_its_goal_is_not_parked():
    """Head-on at the bottom wall, the blocker 0.075 m from its goal (between e and 2 e): it still turns, at half
    the angle, so it is not parked and both keep to their right; the wall flip is for a parked blocker only."""
    u = np.array([[0.1, 0.0], [-0.1, 0.0]])
    points = np.array([[0.0, -0.85], [0.2, -0.85]])
    turned = right_hand_rule(u, points, np.array([1.0, 0.075]), max_angle=np.deg2rad(40), settle_radius=0.05,
                             bounds=(-1.5, 1.5, -0.91, 0.91))
    assert turned[0, 1] < 0 < turned[1, 1]
    angles = np.abs(np.arctan2(turned[:, 1], np.abs(turned[:, 0])))
    assert angles[1] == pytest.approx(angles[0] / 2, rel=1e-9)
