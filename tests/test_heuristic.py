"""The heuristic leader: it reaches every target from every start (exactly evaluated, no trapped state), its table
is its rule, Monte Carlo agrees with the exact chain, and the commands take it as --leader heuristic."""

import json
import subprocess
import sys

import numpy as np
import pytest

from robotherd.chain.compositions import all_compositions
from robotherd.chain.graph import from_adjacency, grid
from robotherd.chain.task import HerdingTask
from robotherd.judge.exact import evaluate_exact, evaluate_starts
from robotherd.judge.montecarlo import evaluate
from robotherd.judge.optimum import CompositionSpace, solve, stay_transitions
from robotherd.learning.heuristic import DEFAULT_RULE, RULES, HeuristicLeader, rounded_target


def _targets(n, m, count, seed):
    comps = all_compositions(n, m)
    return comps[np.random.default_rng(seed).choice(len(comps), size=count, replace=False)] / n


@pytest.mark.parametrize("graph, n, rule, count, name", [
    *((grid(2, 2), 10, {"exact": True}, 8, name) for name in RULES),
    (grid(3, 3), 5, {"exact": True}, 2, DEFAULT_RULE),
    (grid(2, 3), 8, {"tv": 0.15}, 4, DEFAULT_RULE),
    (from_adjacency([[0, 1], [1, 2], [0, 2, 3], [2, 3]]), 6, {"exact": True}, 4, DEFAULT_RULE),  # one-way edges
])
def test_every_start_reaches_every_target_with_no_trapped_state(graph, n, rule, count, name):
    m = graph.n_vertices
    base = HerdingTask(graph, 0.1, n, (1.0,) + (0.0,) * (m - 1), (1.0,) + (0.0,) * (m - 1), **rule)
    transitions = stay_transitions(CompositionSpace.build(n, m), base.rates)
    for target in _targets(n, m, count, seed=1):
        task = base.with_target(target)
        table = HeuristicLeader(task, name).table()
        # a cap of 5000: exact targets on 3x3 take long (from [0,0,1,1,2,0,1,0,0] at N=5 even the optimum has
        # P(T <= 1000) = 1 - 4e-7 only; the heuristic is 1.005x its mean there)
        figures = evaluate_starts(table, table.task, cap=5000, transitions=transitions)
        assert not figures.trapped.any()
        assert figures.success.min() > 1 - 1e-9, (target * n, figures.success.min())


def test_the_table_is_the_rule_and_monte_carlo_agrees_with_the_exact_chain():
    task = HerdingTask(grid(3, 3), 0.1, 6, (1 / 2, 0, 0, 0, 0, 0, 0, 0, 1 / 2), (1 / 6,) * 6 + (0,) * 3, exact=True)
    leader = HeuristicLeader(task)
    table = leader.table()
    rng = np.random.default_rng(3)
    comps = all_compositions(6, 9)
    for i in rng.choice(len(comps), 50):
        for v in range(9):
            assert table.act(comps[i], v)[0] == leader.act(comps[i], v)[0]
    exact = evaluate_exact(table, table.task)
    runs = evaluate(leader, task, runs=1500, seed=0)
    assert exact.trapped_states == 0 and runs.success_rate == 1.0
    assert abs(runs.mean - exact.mean) < 4 * runs.std / np.sqrt(runs.runs)
    again = evaluate(leader, task, runs=1500, seed=0)
    np.testing.assert_array_equal(runs.iterations, again.iterations)  # same seed, same runs


def test_near_the_optimum_on_the_paper_pair_and_it_never_stays_in_an_empty_cell():
    task = HerdingTask(n_agents=10, exact=True)
    exact = evaluate_exact(HeuristicLeader(task).table(task), None)
    assert exact.mean < 1.01 * solve(task).expected_iterations  # rate, c = 2: 28.02 against 27.97
    leader = HeuristicLeader(task)
    for counts in all_compositions(10, 4):
        for v in range(4):
            a, _ = leader.act(counts, v, target=[1, 4, 4, 1])
            assert counts[v] > 0 or a != task.graph.stay or np.array_equal(counts, [1, 4, 4, 1])


def test_rounded_target_and_paths():
    np.testing.assert_array_equal(rounded_target([0.1, 0.4, 0.4, 0.1], 10), [1, 4, 4, 1])
    np.testing.assert_array_equal(rounded_target([1 / 3, 1 / 3, 1 / 3], 10), [4, 3, 3])  # ties to the lowest
    np.testing.assert_array_equal(rounded_target([0.05, 0.15, 0.8], 10), [1, 1, 8])
    dist, first = grid(3, 3).shortest_paths
    assert dist[0, 8] == 4 and dist[8, 0] == 4 and first[0, 8] == 1 and first[4, 4] == 4  # Right first, Stay home
    one_way = from_adjacency([[0, 1], [1, 2], [0, 2]]).shortest_paths[0]
    assert one_way[0, 2] == 2 and one_way[2, 0] == 1


def test_bad_values():
    task = HerdingTask(n_agents=10)
    for kwargs, word in (({"rule": "greedy"}, "rule is 'greedy'"), ({"travel_cost": -1.0}, "travel_cost is -1.0")):
        with pytest.raises(ValueError, match=word):
            HeuristicLeader(task, **kwargs)
    leader = HeuristicLeader(task)
    with pytest.raises(ValueError, match="beta=0.2"):
        evaluate(leader, HerdingTask(n_agents=10, beta=0.2))
    with pytest.raises(ValueError, match="graph"):
        leader.table(HerdingTask(grid(1, 4), n_agents=10, initial=(1, 0, 0, 0), target=(0, 0, 0, 1)))
    with pytest.raises(ValueError, match="states; the limit"):
        HeuristicLeader(HerdingTask(grid(4, 4), n_agents=20, initial=(1,) + (0,) * 15, target=(1,) + (0,) * 15)
                        ).table()
    with pytest.raises(ValueError, match="robot counts"):
        leader.act([4, 1, 1, 4], 0, target=[1, 4, 4])


def _evaluate(*args):
    return subprocess.run([sys.executable, "-m", "robotherd.evaluate", "--leader", "heuristic", *args],
                          capture_output=True, text=True, timeout=300)


def test_evaluate_command_takes_the_heuristic_leader():
    done = _evaluate("--agents", "10", "--exact", "--method", "exact", "--optimum", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["trapped_states"] == 0 and 1.0 <= out["ratio"] < 1.01
    done = _evaluate("--grid", "3x3", "--agents", "18", "--tv", "0.1", "--initial", "0.5,0,0,0,0,0,0,0,0.5",
                     "--target", ",".join(["0.1111111111111111"] * 9), "--runs", "300", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["success_rate"] == 1.0 and out["runs"] == 300 and out["mean_ci95"] > 0
    for bad, word in ((["--grid", "3x3"], "needs --initial"), (["--travel-cost", "-1"], "'-1'"),
                      (["--agents", "10", "--exact", "--epsilon", "0.1"], "greedy")):
        done = _evaluate(*bad)
        assert done.returncode == 2 and word in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_experiment_command_runs_the_heuristic_leader_on_the_testbed():
    done = subprocess.run([sys.executable, "-m", "robotherd.experiment", "--leader", "heuristic", "--grid", "2x2",
                           "--robots", "6", "--initial", "6,0,0,0", "--target", "3,0,0,3", "--max-iterations", "3",
                           "--no-video", "--json"], capture_output=True, text=True, timeout=600)
    assert done.returncode in (0, 1), done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert len(out["history"]) == 3 and out["stop_rule"] == "exact target [3, 0, 0, 3]"
    assert out["history"][0]["action"] in ("Right", "Down", "Stay")
    bad = subprocess.run([sys.executable, "-m", "robotherd.experiment", "--leader", "heuristic", "--grid", "3x3",
                          "--no-video"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "needs --initial" in bad.stderr and "Traceback" not in bad.stderr
