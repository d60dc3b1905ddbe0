"""The herding experiment on the MuJoCo testbed, through the library."""

import mujoco
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from robotherd.learning.policy import load_policy
from robotherd.testbed.arena import ArenaGrid
from robotherd.testbed.control import projected_points
from robotherd.testbed.supervisor import Supervisor, SupervisorConfig, drive_timeout, optimal_assignment


def test_the_goal_slots_are_assigned_as_linear_sum_assignment_assigns_them():
    rng = np.random.default_rng(5)
    for k in (1, 2, 3, 7, 12, 40):
        centres, slots = rng.uniform(-1, 1, (k, 2)), rng.uniform(-1, 1, (k, 2))
        cost = ((centres[:, None, :] - slots[None, :, :]) ** 2).sum(axis=2)
        cost[0, 0] = 0.0  # a robot exactly on a slot: an edge of weight 0, not a missing one
        rows, columns = optimal_assignment(cost)
        expected_rows, expected_columns = linear_sum_assignment(cost)
        assert rows.tolist() == expected_rows.tolist() and columns.tolist() == expected_columns.tolist()
    tied = np.array([[1.0, 1.0, 2.0], [1.0, 1.0, 2.0], [0.0, 3.0, 3.0]])  # two optima, of sum 3
    rows, columns = optimal_assignment(tied)
    assert rows.tolist() == [0, 1, 2] and sorted(columns.tolist()) == [0, 1, 2] and tied[rows, columns].sum() == 3.0


@pytest.mark.parametrize("name, seed", [("sarsa", 0), ("sarsa", 1), ("qlearning", 0), ("qlearning", 2)])
def test_robots_reach_the_exact_target(name, seed):
    supervisor = Supervisor(load_policy(name), [4, 1, 1, 4], SupervisorConfig(seed=seed))
    np.testing.assert_array_equal(supervisor.counts(), [4, 1, 1, 4])
    result = supervisor.run()
    assert result.reached and result.final_counts == [1, 4, 4, 1]
    assert result.iterations <= 200
    np.testing.assert_array_equal(ArenaGrid().counts(np.array(result.final_poses)), [1, 4, 4, 1])
    assert result.total("collisions") == 0 and result.total("boundary_violations") == 0
    assert result.total("qp_failures") == 0
    for record in result.history:
        assert record.counts == record.assigned, record.k
        assert record.not_arrived == [], record.k
    assert any(r.action == "Stay" for r in result.history)


def test_same_seed_same_run():
    def run(seed):
        return Supervisor(load_policy("sarsa"), [4, 1, 1, 4], SupervisorConfig(seed=seed, max_iterations=4)).run()

    a, b = run(3), run(3)
    assert [r.to_dict() for r in a.history] == [r.to_dict() for r in b.history]


def test_epsilon_marks_random_actions():
    result = Supervisor(load_policy("qlearning"), [4, 1, 1, 4],
                        SupervisorConfig(seed=0, epsilon=1.0, max_iterations=6)).run()
    assert all(r.random for r in result.history)


@pytest.mark.parametrize(
    "initial, config, message",
    [
        ([4, 1, 1], SupervisorConfig(), "initial counts"),
        ([4, 1, 1, 4], SupervisorConfig(beta=0.5), "beta out of vertex 0 sums to 1"),
        ([4, 1, 1, 4], SupervisorConfig(epsilon=1.5), "epsilon is 1.5"),
        ([3, 1, 1, 2], SupervisorConfig(), r"exact target .* N=7"),
    ],
)
def test_bad_settings(initial, config, message):
    with pytest.raises(ValueError, match=message):
        Supervisor(load_policy("sarsa"), initial, config)


def test_sarsa_seed_27_every_robot_arrives():
    """The run whose robots once orbited their goal slots near the split lines for whole drive timeouts."""
    result = Supervisor(load_policy("sarsa"), [4, 1, 1, 4], SupervisorConfig(seed=27)).run()
    assert result.reached and result.not_arrived == 0
    drives = [r.min_distance for r in result.history if r.action == "Stay"]
    assert all(d is not None for d in drives) and result.min_distance == min(drives) > 0.12


def test_grid_3x3_seed_9_every_robot_arrives():
    """12 robots on 3x3: with fixed slots for the whole fleet (0.236 m apart, packed at a cell's edge) 3 robots did
    not get past the parked robots to their slots; spread slots leave lanes, and the run is clean."""
    result = Supervisor(load_policy("grid-3x3"), [4, 0, 0, 4, 0, 0, 4, 0, 0], SupervisorConfig(seed=9),
                        grid=ArenaGrid(3, 3)).run()
    assert result.reached and result.not_arrived == 0 and result.mismatches == 0
    assert result.total("collisions") == 0 and result.total("boundary_violations") == 0
    assert result.min_distance > 0.15


def _counts_from_mujoco(testbed):
    """Robots per cell, counted here from each chassis' free joint in MuJoCo: cells 0 1 / 2 3 split at x = 0 (x = 0
    goes right) and y = 0 (y = 0 goes down)."""
    counts = [0, 0, 0, 0]
    for i in range(testbed.n_robots):
        x, y = testbed.data.joint(f"robot{i}/root").qpos[:2]
        counts[(0 if y > 0 else 2) + (1 if x >= 0 else 0)] += 1
    return counts


def _push_a_robot_into_another_cell(testbed, rng):
    """Move one robot (as a bump or a slip would) to a spot of another cell (its centre or a point 0.4 m x 0.25 m
    off it) that no robot is near."""
    centres = (np.array([[-0.8, 0.5], [0.8, 0.5], [-0.8, -0.5], [0.8, -0.5]])[:, None]
               + np.array([[0, 0], [0.4, 0.25], [-0.4, 0.25], [0.4, -0.25], [-0.4, -0.25]])).reshape(-1, 2)
    positions = np.array([testbed.data.joint(f"robot{i}/root").qpos[:2] for i in range(testbed.n_robots)])
    robot = int(rng.integers(testbed.n_robots))
    grid = ArenaGrid()
    free = [c for c in centres if np.linalg.norm(positions - c, axis=1).min() > 0.3
            and grid.cell_of(c[None])[0] != grid.cell_of(positions[robot][None])[0]]
    if free:
        joint = testbed.data.joint(f"robot{robot}/root")
        joint.qpos[:2] = free[int(rng.integers(len(free)))]
        joint.qvel[:] = 0.0
        mujoco.mj_forward(testbed.model, testbed.data)


def test_counts_and_decisions_come_from_the_poses_in_mujoco():
    """The supervisor must count robots where MuJoCo has them, not where it sent them: after every iteration one
    robot is pushed into another cell behind its back (breaking on_iteration's contract on purpose); each record's
    counts and the state the policy sees next are compared with a recount from the MuJoCo state made here."""
    policy = load_policy("sarsa")
    seen = []
    act = policy.act
    policy.act = lambda counts, leader, **kw: seen.append(list(np.asarray(counts))) or act(counts, leader, **kw)
    supervisor = Supervisor(policy, [4, 1, 1, 4], SupervisorConfig(seed=0, max_iterations=15))
    rng = np.random.default_rng(5)
    recounts, records = [_counts_from_mujoco(supervisor.testbed)], []

    def after(record):  # the record's counts are the poses' at the end of iteration k, which decide k + 1
        recounts.append(_counts_from_mujoco(supervisor.testbed))
        assert record.counts == recounts[-1], record.k
        xy = [supervisor.testbed.data.joint(f"robot{i}/root").qpos[:2] for i in range(10)]
        np.testing.assert_allclose(np.array(record.poses)[:, :2], xy, rtol=0, atol=6e-7)  # to the micrometre
        records.append(record)
        _push_a_robot_into_another_cell(supervisor.testbed, rng)  # shows in k + 1's counts unless it drives back

    result = supervisor.run(on_iteration=after)
    assert seen == recounts[:len(seen)] and len(seen) == result.iterations  # the policy saw the recounts
    mismatched = [r for r in records if r.counts != r.assigned]
    assert len(mismatched) >= 2  # the pushes showed: counting by assigned cells would have failed above
    assert all(not r.consistent for r in mismatched) and result.mismatches == len(mismatched)


def test_a_robot_on_a_split_line_facing_across_it_is_counted_by_its_centre():
    """Two chassis centres within 0.025 m of a split line, each facing across it: the projected point (and the
    collision rule's point) lies in the next cell, the centre does not; the count goes by the centre."""
    supervisor = Supervisor(load_policy("sarsa"), [4, 1, 1, 4], SupervisorConfig(seed=0))
    testbed = supervisor.testbed
    for robot, (x, y, heading) in ((0, (-0.015, 0.5, 0.0)), (1, (0.5, 0.012, -np.pi / 2))):
        joint = testbed.data.joint(f"robot{robot}/root")
        joint.qpos[:2] = x, y
        joint.qpos[3:7] = np.cos(heading / 2), 0.0, 0.0, np.sin(heading / 2)
    mujoco.mj_forward(testbed.model, testbed.data)
    poses = testbed.poses()
    grid = ArenaGrid()
    assert grid.cell_of(poses[:2, :2]).tolist() == [0, 1]  # top left (x < 0) and top right (y > 0)
    assert grid.cell_of(projected_points(poses[:2])).tolist() == [1, 3]  # their points are across the lines
    assert supervisor.counts().tolist() == _counts_from_mujoco(testbed)


def test_the_drive_timeout_scales_with_the_arena():
    """60 s in the Robotarium's arena; in the 9.5 x 5.9375 m arena of 100 robots, whose 11.2 m diagonal takes 62 s
    at the nominal speed, three times as long; an explicit timeout is kept."""
    assert drive_timeout(ArenaGrid()) == 60.0
    assert drive_timeout(ArenaGrid(3, 3)) == 60.0
    assert drive_timeout(ArenaGrid(2, 2, 9.5, 5.9375)) == pytest.approx(60.0 * np.hypot(9.5, 5.9375) / np.hypot(3.2, 2))
    assert drive_timeout(ArenaGrid(2, 2, 1.6, 1.0)) == 60.0  # never below the Robotarium's
    policy = load_policy("sarsa-robotherd-n100-d10")
    big = ArenaGrid(2, 2, 9.5, 5.9375)
    assert Supervisor(policy, policy.task.initial_counts, grid=big).drive_timeout == pytest.approx(178.125)
    fixed = SupervisorConfig(drive_timeout=30.0)
    assert Supervisor(policy, policy.task.initial_counts, fixed, grid=big).drive_timeout == 30.0
