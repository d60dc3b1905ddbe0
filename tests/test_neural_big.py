"""The neural leader on big grids: the JAX chain's TV rule against the count core's, the batched network runs."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linprog

from robotherd.chain.compositions import all_compositions
from robotherd.chain.graph import from_adjacency, grid
from robotherd.chain.task import HerdingTask, terminal_rows
from robotherd.judge.exact import evaluate_exact
from robotherd.judge.montecarlo import evaluate
from robotherd.learning.neural.env_jax import EnvSpec, EnvState, JaxChain
from robotherd.learning.neural.files import load_network
from robotherd.learning.neural.network import (FEATURES, GraphArrays, NetworkConfig, apply, destination_logits,
                                               features, init_params, observe)
from robotherd.learning.neural.rollouts import network_rollouts
from robotherd.learning.policy import NeuralPolicy, Policy, load_policy

ROOT = Path(__file__).resolve().parent.parent


def _count_core(counts, n, goal, levels, tv):
    """The count core's terminal test (robotherd.chain.task.counts_terminal) of every row, the target goal/levels."""
    m = counts.shape[1]
    target = np.broadcast_to(goal / levels, (counts.shape[0], m))
    return terminal_rows(counts.astype(np.int64), n, target, False, np.zeros((counts.shape[0], m), np.int64),
                         0.0025, tv)


@pytest.mark.parametrize("rows, cols, n, levels, tv", [(3, 3, 10, 10, 0.1), (2, 3, 20, 10, 0.1),
                                                       (2, 3, 20, 10, 0.25), (3, 3, 10, 7, 0.3)])
def test_tv_terminal_set_is_the_count_cores(rows, cols, n, levels, tv):
    """Every composition of N, against three goals: the JAX chain's TV <= tv set is the count core's, states at
    exactly TV = tv among them (N not a multiple of G in the last case)."""
    m = rows * cols
    chain = JaxChain(EnvSpec(grid(rows, cols), 0.1, (n,), False, 0.0025, levels, 100, tv))
    counts = all_compositions(n, m)
    terminal = jax.jit(jax.vmap(chain.terminal, in_axes=(0, None, None)))
    rng = np.random.default_rng(0)
    on_the_boundary = 0
    for goal in (np.eye(m, dtype=np.int64)[0] * levels, rng.multinomial(levels, np.full(m, 1 / m)),
                 rng.multinomial(levels, np.full(m, 1 / m))):
        got = np.asarray(terminal(jnp.asarray(counts, jnp.int32), jnp.asarray(goal, jnp.int32), jnp.int32(n)))
        want = _count_core(counts, n, goal, levels, tv)
        np.testing.assert_array_equal(got, want)
        assert want.any()
        on_the_boundary += int((np.abs(counts * levels - goal * n).sum(axis=1) == round(2 * n * levels * tv)).sum())
    assert on_the_boundary > 0 or (2 * n * levels * tv) % 1


def test_tv_terminal_set_at_a_thousand_robots():
    """8x8 with N = 1000 against a goal of G = 1000 (gaps up to 2e6 in int32): states with 0..150 robots moved from
    the goal into the last cell (TV = moved / N), the boundary TV = 0.1 included, agree with the count core."""
    rng = np.random.default_rng(1)
    m, n = 64, 1000
    goal = rng.multinomial(n, np.full(m, 1 / m))
    rows = []
    for moved in list(range(0, 151, 10)) + [99, 100, 101]:
        c = goal.copy()
        for k in range(moved):
            c[np.flatnonzero(c[:-1] > 0)[k % 8]] -= 1
        c[-1] += moved
        rows.append(c)
    counts = np.array(rows)
    chain = JaxChain(EnvSpec(grid(8, 8), 0.1, (n,), False, 0.0025, n, 100, 0.1))
    got = np.asarray(jax.vmap(chain.terminal, in_axes=(0, None, None))(jnp.asarray(counts, jnp.int32),
                                                                       jnp.asarray(goal, jnp.int32), jnp.int32(n)))
    want = _count_core(counts, n, goal, n, 0.1)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(want, np.array(list(range(0, 151, 10)) + [99, 100, 101]) <= 100)


def test_tv_chain_step_for_step():
    """Random actions on 3x3, N = 20, TV <= 0.2 from a start at TV 0.3: after every step the chain's flag is HerdingTask.is_terminal of the
    counts it stepped to, and a move changes no count."""
    g = grid(3, 3)
    goal = np.array([4, 2, 2, 2, 2, 2, 2, 2, 2])
    task = HerdingTask(g, 0.1, 20, (1.0,) + (0.0,) * 8, tuple(goal / 20), 20, 0.0025, False, 0.2)
    chain = JaxChain(EnvSpec(g, 0.1, (20,), False, 0.0025, 20, 10_000, 0.2))
    advance = jax.jit(chain.advance)
    rng = np.random.default_rng(2)
    state = EnvState(jnp.asarray([10, 2, 2, 2, 2, 2, 0, 0, 0], jnp.int32), jnp.int32(0), jnp.asarray(goal, jnp.int32),
                     jnp.int32(20), jnp.int32(0))
    ended = 0
    for t in range(600):
        action = int(rng.choice(np.flatnonzero(g.valid[int(state.leader)])))
        stepped, terminated = advance(jax.random.key(t), state, action)
        counts = np.asarray(stepped.counts)
        assert bool(terminated) == task.is_terminal(counts)
        if action != g.stay:
            np.testing.assert_array_equal(counts, np.asarray(state.counts))
        ended += bool(terminated)
        state = stepped
    assert 0 < ended < 600


def test_network_rollouts_agree_with_the_tabulated_network():
    """The shipped 2x2 N=10 network, one exact pair: the JAX runs (network_rollouts) and the count core's Monte Carlo
    of its tabulated greedy leader (robotherd.judge.montecarlo) have the same mean within 4 standard errors; the
    same seed gives the same runs, and a run's path does not depend on the runs batched with it."""
    policy = load_policy("neural-2x2-n10").with_planning(False)  # the planned runs: the test below
    table = policy.for_target((0.0, 0.3, 0.6, 0.1))
    task = table.task
    iterations, terminated = network_rollouts(policy.network.with_task(task), task, 1000, 1000, seed=5)
    assert terminated.all()
    table = evaluate(table, runs=1000, seed=5)
    se = np.hypot(iterations.std(), table.std) / np.sqrt(1000)
    assert abs(iterations.mean() - table.mean) < 4 * se, (iterations.mean(), table.mean)
    again, _ = network_rollouts(policy.network.with_task(task), task, 40, 1000, seed=5, chunk=7)
    np.testing.assert_array_equal(again, iterations[:40])


def test_an_ensemble_acts_as_the_mean_of_its_networks_logits():
    """Two shipped networks trained apart (2x2 N=10 and N=100) as one leader, greedy, on an exact 2x2 N=10 pair: the
    JAX runs and the Monte Carlo of the table of their mean logits have the same mean within 4 standard errors,
    while the first network alone is apart from it by more; the order of the two does not matter, and a network
    paired with itself runs as it does alone."""
    target = (0.0, 0.3, 0.6, 0.1)
    first, second = (load_policy(name).with_planning(False) for name in ("neural-2x2-n10", "neural-2x2-n100"))
    task = first.for_target(target).task
    networks = [p.network.with_task(task) for p in (first, second)]
    tables = [NeuralPolicy(network).for_target(target) for network in networks]
    mean = Policy((tables[0].q + tables[1].q) / 2, task, tables[0].metadata, mask_noops=True)
    iterations, terminated = network_rollouts(networks, task, 1000, 1000, seed=5)
    assert terminated.all()
    for table, near in ((mean, True), (tables[0], False)):
        runs = evaluate(table, runs=1000, seed=5)
        se = np.hypot(iterations.std(), runs.std) / np.sqrt(1000)
        assert (abs(iterations.mean() - runs.mean) < 4 * se) == near, (iterations.mean(), runs.mean, se)
    np.testing.assert_array_equal(network_rollouts(networks[::-1], task, 100, 1000, seed=5)[0], iterations[:100])
    alone = network_rollouts(networks[0], task, 100, 1000, seed=5)[0]
    np.testing.assert_array_equal(network_rollouts([networks[0]] * 2, task, 100, 1000, seed=5)[0], alone)
    with pytest.raises(ValueError, match="needs at least one network"):
        network_rollouts([], task, 10, 1000, seed=5)
    with pytest.raises(ValueError, match="must all plan their walks, or none"):
        network_rollouts([networks[0], networks[1].with_planning(True)], task, 10, 1000, seed=5)


def test_a_network_runs_on_a_grid_it_was_not_trained_on():
    """The shipped network trained on grids up to 4x4 (neural-mixed-tv) on 5x5 with 50 robots (a grid and N it never
    saw), TV <= 0.1, towards 2 robots a cell from 10 in the centre and none in its four neighbours (TV 0.16): the
    batched runs end (the leader walks to the centre and Stays), the JAX greedy action is Network.act's at random
    states of the grid, and the same seed gives the same runs."""
    network = load_network(ROOT / "robotherd" / "policies" / "neural-mixed-tv.npz")
    g = grid(5, 5)
    start = np.full(25, 2)
    start[[7, 11, 13, 17]], start[12] = 0, 10
    task = HerdingTask(g, 0.1, 50, tuple(start / 50), (0.04,) * 25, 25, 0.0025, False, 0.1)
    net = network.with_task(task).with_planning(False)  # the greedy network; the planned runs: the test below
    iterations, terminated = network_rollouts(net, task, 32, 2000, seed=1)
    assert terminated.mean() > 0.9 and iterations.min() > 0
    np.testing.assert_array_equal(network_rollouts(net, task, 32, 2000, seed=1)[0], iterations)
    rng = np.random.default_rng(3)
    counts = rng.multinomial(50, np.full(25, 0.04), size=64)
    leaders = rng.integers(25, size=64)
    targets = rng.multinomial(50, np.full(25, 0.04), size=64)
    jax_logits, _ = apply({k: jnp.asarray(v) for k, v in net.params.items()},
                          *observe(jnp.asarray(counts), jnp.asarray(leaders), jnp.asarray(targets / 50.0),
                                   jnp.full(64, 50), False, 0.0025, GraphArrays.of(g).to(jnp), jnp, 0.1),
                          jnp.asarray(leaders), net.config, GraphArrays.of(g).to(jnp), jnp)
    numpy_actions = [net.act(c, int(l), target=t)[0] for c, l, t in zip(counts, leaders, targets)]
    np.testing.assert_array_equal(np.argmax(np.asarray(jax_logits), axis=1), numpy_actions)


def test_the_distance_fields_see_the_far_side_of_an_asymmetric_grid():
    """The three distance fields on a 3x5 grid, written out from Manhattan distances (a grid's shortest paths):
    robots piled in two cells, the target elsewhere, each field's cell-by-cell maximum and the leader's closeness;
    numpy and JAX alike, and the first features unchanged by the fields. (A field's maximum over the wrong axis,
    or the surplus and deficit swapped, fails.) The shipped network with the fields (neural-mixed-fields) has
    their encoder and acts alike in JAX and numpy on this grid, which it never saw."""
    rows, cols = 3, 5
    g = grid(rows, cols)
    m = rows * cols
    counts = np.zeros((2, m), np.int64)
    counts[0, [0, 3]] = 6, 2  # 8 robots, 6 of them in the top-left corner
    counts[1, [14, 7]] = 5, 3
    target = np.zeros((2, m))
    target[0, [14, 10]] = 0.75, 0.25
    target[1, [0, 1]] = 0.5, 0.5
    leader = np.array([4, 10])
    expected = np.zeros((2, m, 3))
    for b in range(2):
        s = counts[b] / 8
        for v in range(m):
            close = [1 / (1 + abs(v // cols - u // cols) + abs(v % cols - u % cols)) for u in range(m)]
            expected[b, v] = (close[leader[b]],
                              np.log1p(max(close[u] * m * max(s[u] - target[b, u], 0) for u in range(m))),
                              np.log1p(max(close[u] * m * max(target[b, u] - s[u], 0) for u in range(m))))
    arrays = GraphArrays.of(g)
    for xp, graph in ((np, arrays), (jnp, arrays.to(jnp))):
        x = np.asarray(features(xp.asarray(counts), xp.asarray(leader), xp.asarray(target), xp.full(2, 8), False,
                                0.0025, graph, xp, 0.1, fields=True))
        assert x.shape == (2, m, NetworkConfig(fields=True).features) == (2, m, FEATURES + 3)
        np.testing.assert_allclose(x[:, :, FEATURES:], expected, rtol=1e-6)
        plain = features(xp.asarray(counts), xp.asarray(leader), xp.asarray(target), xp.full(2, 8), False, 0.0025,
                         graph, xp, 0.1)
        np.testing.assert_array_equal(x[:, :, :FEATURES], np.asarray(plain))
    net = load_network(ROOT / "robotherd" / "policies" / "neural-mixed-fields.npz")
    assert net.config.fields and net.params["encode_w"].shape[0] == FEATURES + 3
    task = HerdingTask(g, 0.1, 8, tuple(counts[0] / 8), tuple(target[0]), 4, 0.0025, False, 0.1)
    net = net.with_task(task).with_planning(False)
    rng = np.random.default_rng(4)
    states = rng.multinomial(8, np.full(m, 1 / m), size=32)
    leaders = rng.integers(m, size=32)
    goals = rng.multinomial(4, np.full(m, 1 / m), size=32)
    jax_logits, _ = apply({k: jnp.asarray(v) for k, v in net.params.items()},
                          *observe(jnp.asarray(states), jnp.asarray(leaders), jnp.asarray(goals / 4.0), jnp.full(32, 8),
                                   False, 0.0025, arrays.to(jnp), jnp, 0.1, fields=True),
                          jnp.asarray(leaders), net.config, arrays.to(jnp), jnp)
    numpy_actions = [net.act(c, int(l), target=t)[0] for c, l, t in zip(states, leaders, goals)]
    np.testing.assert_array_equal(np.argmax(np.asarray(jax_logits), axis=1), numpy_actions)


@pytest.mark.parametrize("graph", [grid(3, 5), from_adjacency([[0, 1, 2], [1, 2], [2, 3], [3, 4, 1], [4, 0]])],
                         ids=["3x5 grid", "directed 5 vertices"])
def test_the_destination_head_is_the_law_of_the_first_step_towards_a_destination(graph):
    """Scores z over the vertices drawn at random, from every leader vertex: softmax of the actions' logits is the
    law of the first step when the destination is drawn from softmax(z), each split evenly over the moves that start
    a shortest walk to it (on the grid, Manhattan distances written out: a diagonal destination has two; on the
    directed graph, breadth-first search written out), Stay for the leader's own vertex. A share given to the
    lowest such move alone, or a Stay share missing, fails. The whole network with the head acts alike in numpy
    and JAX."""
    m, stay = graph.n_vertices, graph.stay
    if graph.shape is not None:
        cols = graph.shape[1]
        dist = np.array([[abs(v // cols - u // cols) + abs(v % cols - u % cols) for u in range(m)] for v in range(m)])
    else:
        dist = np.full((m, m), m)
        for source in range(m):
            dist[source, source], frontier = 0, [source]
            while frontier:
                reached = []
                for v in frontier:
                    for u in graph.neighbours[v]:
                        if dist[source, u] == m:
                            dist[source, u] = dist[source, v] + 1
                            reached.append(u)
                frontier = reached
    rng = np.random.default_rng(7)
    leader = np.repeat(np.arange(m), 4)
    scores = rng.normal(scale=3.0, size=(leader.size, m)).astype(np.float32)
    arrays = GraphArrays.of(graph)
    for xp, arr in ((np, arrays), (jnp, arrays.to(jnp))):
        logits = np.asarray(destination_logits(xp.asarray(scores), xp.asarray(leader), arr, xp), dtype=np.float64)
        law = np.exp(logits - logits.max(axis=1, keepdims=True))
        law /= law.sum(axis=1, keepdims=True)
        for b, l in enumerate(leader):
            z = np.exp(scores[b] - scores[b].max())
            z /= z.sum()
            expected = np.zeros(graph.n_actions)
            expected[stay] = z[l]
            for v in range(m):
                ahead = [a for a in range(graph.n_actions) if a != stay and graph.move[l, a] != l
                         and dist[graph.move[l, a], v] == dist[l, v] - 1]
                expected[ahead] += z[v] / max(len(ahead), 1)
            np.testing.assert_allclose(law[b], expected, atol=2e-6)
    config = NetworkConfig(8, 2, destinations=True)
    params = {k: np.asarray(v) for k, v in init_params(jax.random.key(1), config).items()}
    params["policy_out_w"] = params["policy_out_w"] * 300  # scores far apart, not the near-uniform start
    counts = rng.multinomial(9, np.full(m, 1 / m), size=leader.size)
    x, mask = observe(counts, leader, counts / 9, np.full(leader.size, 9), False, 0.0025, arrays, np, 0.1)
    numpy_logits = apply(params, x, mask, leader, config, arrays, np)[0]
    jax_logits = apply({k: jnp.asarray(v) for k, v in params.items()}, jnp.asarray(x), jnp.asarray(mask),
                       jnp.asarray(leader), config, arrays.to(jnp), jnp)[0]
    np.testing.assert_allclose(np.asarray(jax_logits)[mask], numpy_logits[mask], rtol=1e-5, atol=1e-4)
    assert np.ptp(numpy_logits[mask]) > 1.0


def _transport(chain, counts, goal, n):
    state = EnvState(jnp.asarray(counts, jnp.int32), jnp.zeros(len(counts), jnp.int32),
                     jnp.asarray(goal, jnp.int32), jnp.full(len(counts), n, jnp.int32), jnp.zeros(len(counts), jnp.int32))
    return np.asarray(chain.transport(state)), np.asarray(chain.total_variation(state))


def _earth_movers(share, target, distance):
    """The earth mover's distance between two distributions on the vertices, by linear programming."""
    m = share.size
    rows = np.vstack([np.kron(np.eye(m), np.ones(m)), np.kron(np.ones(m), np.eye(m))])
    return linprog(distance.ravel(), A_eq=rows, b_eq=np.concatenate([share, target]), bounds=(0, None)).fun


def test_the_transport_bound_counts_the_moves_still_to_make():
    """The shaping potential ``transport`` on a 3x5 grid, written out by hand: the larger of its two sides (robots
    piled in one corner, wanted near and far, then the same reversed), one robot pushed through a cell on target
    (the bound falls, the total variation does not), 0 exactly on the target with N not G; and TV <= W <= the earth
    mover's distance on random states, batched. (The smaller side, or a minimum over the wrong axis, fails.)"""
    g = grid(3, 5)
    distance = g.shortest_paths[0].astype(float)
    chain = JaxChain(EnvSpec(g, 0.1, (6,), False, 0.0025, 6, 100, 0.1))
    corner = np.eye(15, dtype=int)[0] * 6
    near_and_far = np.zeros(15, int)
    near_and_far[[1, 14]] = 3  # 1 and 6 moves from the corner
    w, tv = _transport(chain, np.array([corner, near_and_far]), np.array([near_and_far, corner]), 6)
    np.testing.assert_allclose(w, [3.5, 3.5], rtol=1e-6)  # each side: 1 x 1 against 0.5 x 1 + 0.5 x 6
    np.testing.assert_allclose(tv, [1.0, 1.0], rtol=1e-6)
    goal = np.zeros(15, int)
    goal[[1, 2]] = 2, 4  # 6 robots wanted two and four in the cells 1 and 2 moves to the right of the corner
    before, after = np.zeros((2, 15), int), np.zeros((2, 15), int)
    before[0, [0, 1]] = 4, 2
    after[0, [0, 1]] = 2, 4  # a Stay at the corner pushed two robots on, into the cell on target
    w, tv = _transport(chain, np.vstack([before[:1], after[:1]]), np.array([goal, goal]), 6)
    np.testing.assert_allclose(w, [8 / 6, 6 / 6], rtol=1e-6)
    np.testing.assert_allclose(tv, [4 / 6, 4 / 6], rtol=1e-6)
    tenfold = JaxChain(EnvSpec(g, 0.1, (10,), False, 0.0025, 5, 100, 0.1))
    goal = np.zeros(15, int)
    goal[[3, 7, 11]] = 1, 3, 1
    w, tv = _transport(tenfold, np.array([2 * goal]), np.array([goal]), 10)
    assert w[0] == 0.0 and tv[0] == 0.0
    rng = np.random.default_rng(5)
    counts = rng.multinomial(10, rng.dirichlet(np.full(15, 0.4)), size=40)
    goals = rng.multinomial(5, np.full(15, 1 / 15), size=40)
    w, tv = _transport(tenfold, counts, goals, 10)
    emd = np.array([_earth_movers(c / 10, t / 5, distance) for c, t in zip(counts, goals)])
    assert np.all(tv <= w + 1e-6) and np.all(w <= emd + 1e-6) and np.any(w > tv + 0.1)
    assert np.any(np.abs(w - emd) < 1e-6) and np.any(w < emd - 0.1)  # a bound, tight at times


def test_a_network_keeps_the_tv_rule_of_its_setting_in_its_tables():
    """A network's setting and its one-target tables keep the TV rule: the file's (neural-mixed-tv), or --tv's for a
    network trained on exact targets; --mu or --exact replace it."""
    mixed = load_policy("neural-mixed-tv").in_setting(grid(2, 2), n_agents=10, D=10)
    assert mixed.task.tv == 0.1 and mixed.for_target([0.1, 0.4, 0.4, 0.1]).task.tv == 0.1
    switched = load_policy("neural-2x2-n10").in_setting(tv=0.2)
    one = switched.for_target([0.1, 0.4, 0.4, 0.1])
    assert (one.task.tv, one.task.exact) == (0.2, False)
    assert one.task.is_terminal(np.array([2, 3, 4, 1])) and not one.task.is_terminal(np.array([4, 2, 2, 2]))
    assert load_policy("neural-mixed-tv").in_setting(mu=0.0025).task.tv is None
    assert load_policy("neural-mixed-tv").in_setting(exact=True).task.tv is None


def test_planned_rollouts_agree_with_the_exact_planned_leader():
    """The shipped 3x3 network at N = 4 towards [0, 0, 1, 0, 1, 0, 0, 0, 2], where its greedy walks cycle
    (test_walks.py): the JAX runs with planned walks (a walk followed ahead when it starts, planned at every
    vertex only if it cycles, the plan kept while the counts stay) end, with the exact planned leader's mean within
    4 standard errors. (A walk that cycles, taken as one that ends, traps its runs: this fails.)"""
    policy = load_policy("neural-3x3-n10").in_setting(n_agents=4, D=4)
    target = [0, 0, 0.25, 0, 0.25, 0, 0, 0, 0.5]
    one = policy.for_target(target)
    task = one.task
    exact = evaluate_exact(one, task)
    network = policy.network.with_task(task)
    iterations, terminated = network_rollouts(network, task, 256, 1000, seed=3)
    assert terminated.mean() > 0.99
    assert abs(iterations.mean() - exact.mean) < 4 * iterations.std() / np.sqrt(256), (iterations.mean(), exact.mean)


@pytest.mark.parametrize("name, shape, n, initial, target, tv", [
    # 4x4 N=12: 17 M count states, the table and its trapped states' search about 44 GiB, over the 1 GiB limit
    ("neural-4x4-n20", "4x4", 12, [3, 1, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 6],
     [1, 1, 1, 0, 0, 1, 1, 0, 0, 0, 1, 1, 0, 0, 1, 4], 0.1),
    # 6x6 N=3: 8,436 count states, but 4^36 level codes, over 62 bits
    ("neural-mixed-fields", "6x6", 3, [2] + [0] * 34 + [1], [1, 1] + [0] * 33 + [1], 0.3)])
def test_evaluate_runs_a_network_whose_table_does_not_fit_itself(evaluate_cli, name, shape, n, initial, target,
                                                                 tv):
    """``evaluate --policy NET`` by Monte Carlo where the network's one-target table does not fit (too many count
    states, or level codes over 62 bits): the network acts itself, its runs those of network_rollouts for the same
    seed, cap and planned walks; --epsilon is refused there in one line, and --method exact by its size or its
    level codes."""
    def flags(*more):
        return ("--policy", name, "--grid", shape, "--agents", str(n), "--tv", str(tv), "--initial",
                ",".join(map(str, initial)), "--target", ",".join(map(str, target))) + more

    code, out, err = evaluate_cli(*flags("--runs", "40", "--seed", "3", "--max-iterations", "400", "--json"))
    assert code == 0, err
    figures = json.loads(out.splitlines()[-1])
    assert "stuck states not counted" in out and figures["stuck_states"] is None
    rows, cols = map(int, shape.split("x"))
    task = HerdingTask(grid(rows, cols), 0.1, n, tuple(np.array(initial) / n), tuple(np.array(target) / n), 20,
                       0.0025, False, tv)
    network = load_network(ROOT / "robotherd" / "policies" / f"{name}.npz").with_task(task)
    iterations, terminated = network_rollouts(network, task, 40, 400, seed=3)
    assert terminated.mean() > 0.5 and 0 < iterations.mean() < 400
    assert (figures["mean"], figures["success_rate"], figures["runs"]) == (iterations.mean(), terminated.mean(), 40)
    code, out, err = evaluate_cli(*flags("--epsilon", "0.1"))
    assert (code, out) == (2, "") and "--epsilon is 0.1" in err and len(err.splitlines()) == 1
    code, out, err = evaluate_cli(*flags("--method", "exact"))
    assert (code, out) == (2, "") and len(err.splitlines()) == 1
    assert "over the limit of" in err or "over 62 bits" in err
