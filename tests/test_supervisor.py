"""The herding experiment on the MuJoCo testbed, through the library."""

import numpy as np
import pytest

from robotherd.policy import load_policy
from robotherd.supervisor import ArenaGrid, Supervisor, SupervisorConfig
from robotherd.testbed import cell_slots


def test_arena_grid_cells():
    g = ArenaGrid()
    points = np.array([[-0.8, 0.5], [0.8, 0.5], [-0.8, -0.5], [0.8, -0.5], [0.0, 0.0], [-1.59, 0.99]])
    np.testing.assert_array_equal(g.cell_of(points), [0, 1, 2, 3, 3, 0])
    assert g.bounds(1) == (0.0, 1.6, 0.0, 1.0) and g.bounds(2) == (-1.6, 0.0, -1.0, 0.0)
    np.testing.assert_array_equal(g.counts(points), [2, 1, 1, 2])
    for v in range(4):  # every slot of a cell lies in that cell
        np.testing.assert_array_equal(g.cell_of(cell_slots(*g.bounds(v), n=10)), v)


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
