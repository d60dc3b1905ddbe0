"""Planned walks of a network leader (robotherd.learning.neural.walks): cycles of moves replaced, the rest kept."""

import jax.numpy as jnp
import numpy as np
import pytest

from robotherd.chain.graph import from_adjacency, grid
from robotherd.judge.exact import stuck_states
from robotherd.learning.neural.walks import walk_actions
from robotherd.learning.policy import NeuralPolicy, load_policy

LEFT, RIGHT, STAY = 0, 1, 4  # the grid's actions Left, Right, Up, Down, Stay


def _path_logits(graph, preferred, empty=()):
    """``(1, M, A)`` masked logits on ``graph``: 1 for each vertex's ``preferred`` action, 0 for the other
    available ones, -1e9 for the moves off the graph and for Stay on the ``empty`` cells."""
    logits = np.where(graph.valid, 0.0, -1e9)[None]
    for v, a in enumerate(preferred):
        logits[0, v, a] = 1.0
    for v in empty:
        logits[0, v, graph.stay] = -1e9
    return logits


def _plan(graph, logits, xp=np):
    return np.asarray(walk_actions(xp.asarray(logits), xp.asarray(graph.move), xp.asarray(graph.shortest_paths[0]),
                                   graph.stay, xp))


def _walk_ends_with_a_stay(graph, actions, v):
    for _ in range(graph.n_vertices):
        if actions[v] == graph.stay:
            return True
        v = int(graph.move[v, actions[v]])
    return False


def test_a_cycle_of_moves_is_replaced_and_the_walks_that_end_are_kept():
    # 1x5 path: 0 <-> 1 is a cycle of moves; 2 -> 3 -> 4 ends with a Stay at 4, the one exit. Vertices 0 and 1
    # are replaced by their moves towards 4, 2 and 3 are kept.
    graph = grid(1, 5)
    actions = _plan(graph, _path_logits(graph, [RIGHT, LEFT, RIGHT, RIGHT, STAY]))[0]
    assert actions.tolist() == [RIGHT, RIGHT, RIGHT, RIGHT, STAY]


def test_a_kept_walk_is_not_sent_to_the_nearest_exit():
    # Exits 0 and 4; vertex 1 walks right to 4 (three moves), away from the exit next to it: with no cycle
    # anywhere, nothing changes.
    graph = grid(1, 5)
    preferred = [STAY, RIGHT, RIGHT, RIGHT, STAY]
    actions = _plan(graph, _path_logits(graph, preferred))[0]
    assert actions.tolist() == preferred


def test_replaced_vertices_go_to_the_nearest_exit_by_the_largest_logit():
    # 3x3 grid, exit at 8 only, a cycle 0 <-> 1 (Right, Left): both replaced. From 1, Right and Down are closer
    # to 8 and Left (its greedy move) is not: Down has the larger logit of the two. From 0 Right is closer and
    # keeps its logit, the largest.
    graph = grid(3, 3)
    preferred = [RIGHT, LEFT, 3, 3, 3, 3, RIGHT, RIGHT, STAY]
    logits = _path_logits(graph, preferred)
    logits[0, 1, 3] = 0.5  # Down: second choice at vertex 1
    actions = _plan(graph, logits)[0]
    assert actions[0] == RIGHT and actions[1] == 3
    assert actions[2:].tolist() == preferred[2:]


def test_with_no_stay_anywhere_the_leader_stays_where_the_policy_likes_staying_most():
    # 1x3 path, cell 0 empty; every greedy action a move (1 <-> 0 <- ... cycles). Cell 1's Stay logit is the
    # larger (0.9 against 0.5), but its move logit is far larger (5), so Stay is likelier at cell 2.
    graph = grid(1, 3)
    logits = _path_logits(graph, [RIGHT, LEFT, LEFT], empty=[0])
    logits[0, 1, STAY], logits[0, 1, LEFT] = 0.9, 5.0
    logits[0, 2, STAY], logits[0, 2, LEFT] = 0.5, 1.0
    actions = _plan(graph, logits)[0]
    assert actions.tolist() == [RIGHT, RIGHT, STAY]


@pytest.mark.parametrize("graph", [grid(3, 3), grid(2, 4), from_adjacency([[0, 1], [1, 2, 4], [0, 2], [0, 2, 3], [3, 4]])],
                         ids=["3x3", "2x4", "one-way"])
def test_every_planned_walk_ends_with_a_stay_and_acyclic_rows_are_unchanged(graph):
    rng = np.random.default_rng(5)
    b, m = 400, graph.n_vertices
    logits = np.where(graph.valid[None], rng.normal(size=(b, m, graph.n_actions)), -1e9)
    logits[:, :, graph.stay] -= rng.uniform(0, 2, size=(b, 1))  # from rows with many Stays to rows with none
    empty = rng.random((b, m)) < 0.3
    empty[np.arange(b), rng.integers(m, size=b)] = False  # at least one cell holds followers
    logits[:, :, graph.stay] = np.where(empty, -1e9, logits[:, :, graph.stay])
    planned = _plan(graph, logits)
    np.testing.assert_array_equal(planned, _plan(graph, logits.astype(np.float32), jnp))
    greedy = logits.argmax(axis=2)
    cyclic_rows = 0
    for row in range(b):
        assert all(_walk_ends_with_a_stay(graph, planned[row], v) for v in range(m))
        assert not np.any((planned[row] == graph.stay) & empty[row])
        kept = [v for v in range(m) if _walk_ends_with_a_stay(graph, greedy[row], v)]
        assert planned[row, kept].tolist() == greedy[row, kept].tolist()
        cyclic_rows += len(kept) < m
    assert 0 < cyclic_rows < b  # both kinds of rows were tested


def test_the_planned_network_has_no_trapped_state_where_the_greedy_one_has():
    # The shipped 3x3 network at N = 4 towards [0, 0, 1, 0, 1, 0, 0, 0, 2]: its greedy leader has cycles of
    # moves at 9 states, the planned one at none.
    network = load_policy("neural-3x3-n10").in_setting(n_agents=4, D=4)
    target = [0, 0, 0.25, 0, 0.25, 0, 0, 0, 0.5]
    greedy = NeuralPolicy(network.network.with_planning(False)).for_target(target)
    planned = network.for_target(target)
    assert stuck_states(greedy) > 0
    assert stuck_states(planned) == 0
