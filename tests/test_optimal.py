"""The exact optimal leader: composition ranks, Stay transitions, closed forms, Monte Carlo, learned policies, CLI."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import multinomial

from robotherd import cli, files
from robotherd.chain import swarm
from robotherd.chain.graph import from_adjacency, grid
from robotherd.chain.task import HerdingTask
from robotherd.judge.montecarlo import evaluate
from robotherd.judge.optimum import (
    MAX_SOLVE_BYTES,
    CompositionSpace,
    policy_table,
    solve,
    solve_bytes,
    stay_transitions,
    sweeps_at_least,
    terminal_mask,
)
from robotherd.learning.policy import Policy, load_policy
from robotherd.optimal import main

PROG = "python -m robotherd.optimal"


@pytest.fixture(scope="module")
def ten_robots():
    return solve(HerdingTask(n_agents=10, beta=0.1, D=10, exact=True))


@pytest.mark.parametrize(("n", "m"), [(1, 2), (7, 3), (10, 4), (4, 9)])
def test_ranks_are_a_bijection_onto_the_compositions(n, m):
    space = CompositionSpace.build(n, m)
    assert space.size == math.comb(n + m - 1, m - 1)
    assert np.all(space.counts.sum(axis=1) == n) and np.all(space.counts >= 0)
    assert len({tuple(c) for c in space.counts}) == space.size
    assert np.array_equal(space.rank(space.counts), np.arange(space.size))


def test_stay_matrix_is_the_multinomial():
    task = HerdingTask(n_agents=5, beta=0.07, initial=(0.2, 0.2, 0.2, 0.4), exact=False)
    space = CompositionSpace.build(5, 4)
    transitions = stay_transitions(space, task.rates, threshold=0.0)
    assert transitions.max_dropped == 0.0
    rng = np.random.default_rng(0)
    for v in range(4):
        p = transitions.matrix(v).toarray()
        u1, u2 = task.graph.neighbours[v]
        for i in rng.choice(space.size, 12, replace=False):
            n = space.counts[i]
            expected = np.zeros(space.size)
            for m1 in range(n[v] + 1):
                for m2 in range(n[v] - m1 + 1):
                    after = n.copy()
                    after[[v, u1, u2]] += (-m1 - m2, m1, m2)
                    expected[space.rank(after)] = multinomial.pmf([m1, m2, n[v] - m1 - m2], n[v],
                                                                  [0.07, 0.07, 0.86])
            np.testing.assert_allclose(p[i], expected, rtol=1e-12, atol=1e-15)


def test_dropped_mass_is_reported_and_tiny():
    space = CompositionSpace.build(60, 4)
    transitions = stay_transitions(space, HerdingTask(n_agents=60, beta=0.1).rates)
    row_sums = np.stack([transitions.apply(v, np.ones(space.size)) for v in range(4)], axis=1)
    np.testing.assert_allclose(1 - row_sums, transitions.dropped, rtol=0, atol=4e-15)  # 1 - sum: a few ulps
    assert np.all(transitions.dropped >= 0) and 0 < transitions.max_dropped < 1e-13


def test_shortest_paths_on_the_grid():
    assert grid(2, 2).shortest_paths[0].tolist() == [[0, 1, 1, 2], [1, 0, 2, 1], [1, 2, 0, 1], [2, 1, 1, 0]]
    assert grid(1, 3).shortest_paths[0][0].tolist() == [0, 1, 2]


@pytest.mark.parametrize("beta", [0.1, 0.2])
def test_one_follower_to_the_opposite_corner_in_closed_form(beta):
    # Follower at 0, target 3. With the leader on it at a side vertex, x = 1 + b(1 + y) + (1 - 2b) x; at 0,
    # y = 1 + 2b(1 + x) + (1 - 2b) y; so y = 2/b + 3, and a leader elsewhere first walks to the follower.
    task = HerdingTask(n_agents=1, beta=beta, initial=(1, 0, 0, 0), target=(0, 0, 0, 1), exact=True)
    solution = solve(task)
    y = 2 / beta + 3
    np.testing.assert_allclose(solution.per_start, [y, y + 1, y + 1, y + 2], rtol=0, atol=1e-8)
    assert solution.value([0, 1, 0, 0], 1) == pytest.approx(3 / (2 * beta) + 2, abs=1e-8)
    assert solution.gap <= 1e-9


def test_two_followers_on_two_vertices_in_closed_form():
    # From (2, 0) with the leader at 0: z = 1 + (1-b)^2 z + b^2 (1 + z'), and z' = z by symmetry.
    beta = 0.1
    task = HerdingTask(from_adjacency([[0, 1], [0, 1]]), beta, 2, (1, 0), (0.5, 0.5), exact=True)
    solution = solve(task)
    z = (1 + beta**2) / (2 * beta * (1 - beta))
    np.testing.assert_allclose(solution.per_start, [z, z + 1], atol=1e-8)
    assert solution.value([1, 1], 0) == 0 and solution.expected_iterations == pytest.approx(z + 0.5, abs=1e-8)


def test_a_terminal_start_costs_nothing():
    task = HerdingTask(n_agents=10, beta=0.1, initial=(0.1, 0.4, 0.4, 0.1), exact=True)
    assert solve(task).per_start.tolist() == [0, 0, 0, 0]


def test_terminal_mask_agrees_with_the_task():
    task = HerdingTask(n_agents=20, beta=0.1, mu=0.005)
    space = CompositionSpace.build(20, 4)
    mask = terminal_mask(task, space)
    assert mask.tolist() == [task.is_terminal(c) for c in space.counts]
    assert 0 < mask.sum() < space.size


def test_the_gap_is_a_certified_bound(ten_robots):
    loose = solve(ten_robots.task, tol=1e-2)
    assert loose.sweeps < ten_robots.sweeps
    assert np.abs(loose.values - ten_robots.values).max() <= loose.gap + ten_robots.gap


def test_ten_robot_optimum_is_about_28(ten_robots):
    assert ten_robots.space.size == 286 and ten_robots.n_states == 1144
    assert ten_robots.expected_iterations == pytest.approx(27.9733, abs=1e-4)


def _monte_carlo(solution, runs, seed, cap=5000):
    """Iterations of ``runs`` episodes of the optimal policy on the count core, leader start uniform."""
    task, space = solution.task, solution.space
    actions = solution.actions()
    rng = np.random.default_rng(seed)
    counts = np.tile(task.initial_counts, (runs, 1))
    leaders = rng.integers(task.n_vertices, size=runs)
    iterations = np.zeros(runs, dtype=np.int64)
    live = np.flatnonzero(~solution.terminal[space.rank(counts)])
    for _ in range(cap):
        if live.size == 0:
            break
        c, lead = swarm.step_batch(counts[live], leaders[live], actions[space.rank(counts[live]), leaders[live]],
                                   task.graph, task.rates, rng)
        counts[live], leaders[live] = c, lead
        iterations[live] += 1
        live = live[~solution.terminal[space.rank(c)]]
    assert live.size == 0
    return iterations


@pytest.mark.parametrize("setting", ["ten robots", "N=30, mu"])
def test_monte_carlo_of_the_optimal_policy_matches_its_value(setting, ten_robots):
    solution = ten_robots if setting == "ten robots" else solve(HerdingTask(n_agents=30, beta=0.1, mu=0.0025))
    iterations = _monte_carlo(solution, runs=4000, seed=1)
    se = iterations.std() / math.sqrt(iterations.size)
    assert abs(iterations.mean() - solution.expected_iterations) < 4 * se
    assert np.array_equal(iterations, _monte_carlo(solution, runs=4000, seed=1))


def test_policy_table_acts_optimally_and_evaluates_to_the_value(ten_robots):
    q, task = policy_table(ten_robots)
    assert task.D == task.n_agents == 10 and q.shape == (286 + 1, 4, 5)  # the compositions of 10, then 0s
    policy = Policy(q, task)
    counts = ten_robots.space.counts
    costs = ten_robots.costs()
    for i in range(0, len(counts), 7):
        for leader in range(4):
            if not ten_robots.terminal[i]:
                assert costs[i, leader, policy.act(counts[i], leader)[0]] == costs[i, leader].min()
    result = evaluate(policy, runs=4000, max_iterations=5000, seed=3)
    assert result.success_rate == 1
    assert abs(result.mean - ten_robots.expected_iterations) < 4 * result.std / math.sqrt(result.runs)


def test_shipped_optimal_policy_is_the_solution(ten_robots):
    policy = load_policy("optimal")
    assert policy.algorithm == "value-iteration" and policy.task.D == 10
    assert policy.task.to_dict() == HerdingTask(n_agents=10, beta=0.1, D=10, exact=True).to_dict()
    np.testing.assert_allclose(policy.q, policy_table(ten_robots)[0], atol=1e-8)
    assert policy.metadata["evaluation"]["expected_iterations"] == pytest.approx(27.9733, abs=1e-4)


@pytest.mark.parametrize("name", ["sarsa", "qlearning"])
def test_no_learned_policy_beats_the_optimum(name, ten_robots):
    policy = load_policy(name)
    assert policy.task.to_dict() | {"D": 10} == ten_robots.task.to_dict()
    result = evaluate(policy, runs=2000, max_iterations=1000, seed=5)
    assert result.mean > ten_robots.expected_iterations - 3 * result.std / math.sqrt(result.runs)


@pytest.fixture(scope="module")
def hundred_robots():
    return solve(HerdingTask(n_agents=100, beta=0.1, mu=0.0025))


def _stay_value(counts, v, values, space, beta=0.1):
    """W(n, v) = 1 + E[V(n', v)] after a Stay at v on the 2x2 grid, over every outcome of the multinomial
    (scipy's pmf): the followers at v go to each of v's two neighbours with probability beta."""
    neighbours = {0: (1, 2), 1: (0, 3), 2: (0, 3), 3: (1, 2)}[v]
    n = counts[v]
    m1, m2 = np.array([(a, b) for a in range(n + 1) for b in range(n + 1 - a)]).T
    outcomes = np.tile(counts, (m1.size, 1))
    outcomes[:, v] -= m1 + m2
    outcomes[:, neighbours[0]] += m1
    outcomes[:, neighbours[1]] += m2
    pmf = multinomial.pmf(np.column_stack([m1, m2, n - m1 - m2]), n, [beta, beta, 1 - 2 * beta])
    return 1 + pmf @ values[space.rank(outcomes), v]


def test_hundred_robot_values_solve_the_bellman_equation(hundred_robots):
    """The N=100 optimum (12.7534) checked independently of the solver's transitions: at the start and at 300
    random count states, V(n, l) = min over v of dist(l, v) + W(n, v) (walk to v, then Stay), with W from the
    multinomial's pmf, the terminal set MSE < mu and the 2x2 grid's walking distances written here."""
    solution = hundred_robots
    values, space = solution.values, solution.space
    assert solution.expected_iterations == pytest.approx(12.7534, abs=1e-4)
    target = np.array([0.1, 0.4, 0.4, 0.1])
    distance = np.array([[abs(a // 2 - b // 2) + abs(a % 2 - b % 2) for b in range(4)] for a in range(4)])
    rng = np.random.default_rng(6)
    states = [np.array([40, 10, 10, 40])] + [space.counts[i] for i in rng.integers(space.size, size=300)]
    checked = 0
    for counts in states:
        rank = int(space.rank(counts))
        if np.mean((counts / 100 - target) ** 2) < 0.0025:
            np.testing.assert_array_equal(values[rank], 0)
            continue
        stay = np.array([_stay_value(counts, v, values, space) for v in range(4)])
        np.testing.assert_allclose(values[rank], (distance + stay).min(axis=1), rtol=0, atol=1e-7)
        checked += 1
    assert checked > 200


def test_hundred_robot_optimum_by_monte_carlo(hundred_robots):
    """200 000 runs of the optimal policy on the count core (robotherd.chain.swarm's sampler, not the solver's matrices)
    average to its value: 12.7534 within 4 standard errors (about 0.02)."""
    iterations = _monte_carlo(hundred_robots, runs=200_000, seed=7)
    se = iterations.std() / math.sqrt(iterations.size)
    assert se < 0.02 and abs(iterations.mean() - hundred_robots.expected_iterations) < 4 * se


def test_no_paper_setting_policy_beats_the_optimum(hundred_robots):
    solution = hundred_robots
    for name in ("sarsa-paper-n100-d10", "qlearning-paper-n100-d10"):
        result = evaluate(name, runs=500, max_iterations=1000, seed=5)
        assert result.mean > solution.expected_iterations - 3 * result.std / math.sqrt(result.runs)


def test_cli_json_end_to_end():
    out = subprocess.run([sys.executable, "-m", "robotherd.optimal", "--agents", "10", "--beta", "0.1", "--exact",
                          "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "leader starting at vertex 3" in out.stdout
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["expected_iterations"] == pytest.approx(27.9733, abs=1e-4)
    assert len(report["per_start"]) == 4 and report["states"] == 1144 and report["seconds"] >= 0


def test_cli_writes_a_policy_file(tmp_path, capsys):
    path = tmp_path / "opt.npz"
    assert main(["--agents", "4", "--beta", "0.1", "--initial", "0.5,0,0,0.5", "--target", "0,0.5,0.5,0",
                 "--exact", "--out", str(path), "--quiet"]) == 0
    assert "wrote" in capsys.readouterr().out
    policy = load_policy(path)
    assert policy.task.n_agents == policy.task.D == 4 and policy.algorithm == "value-iteration"


@pytest.mark.parametrize(("argv", "message"), [
    (["--agents", "0", "--beta", "0.1", "--exact"], "'0' must be an integer >= 1"),
    (["--agents", "10", "--beta", "0.6", "--exact"], "beta out of vertex 0 sums to 1.2"),
    (["--agents", "10", "--beta", "abc", "--exact"], "'abc' is not a number"),
    (["--agents", "7", "--beta", "0.1", "--exact"], "not whole numbers"),
    (["--agents", "10", "--beta", "0.1"], "one of the arguments --exact --mu --tv is required"),
    (["--agents", "10", "--beta", "0.1", "--mu", "-1"], "'-1' must be a finite number > 0"),
    (["--grid", "3x3", "--agents", "18", "--beta", "0.1", "--mu", "0.01", "--initial", ",".join(["0.1111111111111111"]
      * 9), "--target", ",".join(["0.1111111111111111"] * 9), "--out", "x.npz"], "over the 500 MB limit"),  # 1.56 M rows
    (["--agents", "10", "--beta", "0.1", "--exact", "--grid", "2by2"], "is not ROWSxCOLS"),
])
def test_cli_bad_values_are_one_line_and_exit_2(argv, message, capsys):
    from robotherd import cli

    try:
        code = cli.run(main, PROG, argv)
    except SystemExit as exit_:
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_solver_arguments_are_checked():
    task = HerdingTask(n_agents=2, beta=0.1, initial=(0.5, 0, 0, 0.5), target=(0, 0.5, 0.5, 0), exact=True)
    with pytest.raises(ValueError, match="tol"):
        solve(task, tol=0)
    with pytest.raises(ValueError, match="threshold"):
        solve(task, threshold=1)
    with pytest.raises(ValueError, match="did not reach tol=1e-09 in 3 sweeps"):  # a user's value: exit 2, not 70
        solve(task, max_sweeps=3)


@pytest.mark.parametrize("beta, n, max_sweeps, refused", [
    (1e-12, 10, 10**6, True), (1e-9, 10, 10**6, True), (1e-3, 10, 10**6, False), (0.01, 2, 10, True),
    (0.01, 2, 2000, False),
])
def test_a_repulsion_too_weak_to_converge_is_refused_before_the_work(beta, n, max_sweeps, refused):
    """ln 2 / -ln(1 - p) sweeps at least, p = 1 - (1 - 2 beta)^N: at N = 2, beta = 0.01, 17.5 (one Stay moves a
    follower with p = 0.0396), and it takes 1547; the sweeps of the solution that converges are above the bound."""
    task = HerdingTask(n_agents=n, beta=beta, initial=(0.5, 0, 0, 0.5), target=(0, 0.5, 0.5, 0), exact=True)
    assert sweeps_at_least(task) == pytest.approx(math.log(2) / -math.log1p(-(1 - (1 - 2 * beta) ** n)), rel=1e-4)
    if refused:
        with pytest.raises(ValueError, match=f"beta is {beta}: .* over the limit of {max_sweeps}: choose a larger"):
            solve(task, max_sweeps=max_sweeps)
    else:
        assert sweeps_at_least(task) <= max_sweeps
        if n == 2:
            assert solve(task, max_sweeps=max_sweeps).sweeps >= sweeps_at_least(task)


def test_a_huge_problem_is_refused_before_allocating(capsys):
    import tracemalloc

    tracemalloc.start()
    assert cli.run(main, "optimal", ["--agents", "1000000", "--beta", "0.1", "--exact"]) == 2
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "GiB, over the limit of 16 GiB" in err and "1.67e+17 count states" in err
    assert peak < 50 * 2**20
    assert solve_bytes(HerdingTask(n_agents=100, beta=0.1, exact=True)) < MAX_SOLVE_BYTES  # README's N=100 runs


def test_out_that_cannot_be_written_is_refused_before_the_solve_and_a_late_failure_keeps_the_policy(
        tmp_path, full_folder, monkeypatch, capsys):
    (tmp_path / "dir.npz").mkdir()
    args = ["--agents", "10", "--beta", "0.1", "--exact", "--quiet", "--out"]
    assert cli.run(main, "optimal", [*args, str(tmp_path / "dir.npz")]) == 2
    assert capsys.readouterr() == ("", f"optimal: error: --out {str(tmp_path / 'dir.npz')!r} is a directory; give a "
                                       f"file name in it, e.g. {str(tmp_path / 'dir.npz' / 'name.npz')!r}\n")
    (tmp_path / "tmp").mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    monkeypatch.setattr("tempfile.tempdir", None)
    assert cli.run(main, "optimal", [*args, str(full_folder / "o.npz"), "--json"]) == cli.EXIT_WRITE_FAILED
    out, err = capsys.readouterr()
    kept = files.kept_path(full_folder / "o.npz")
    assert "expected iterations" in out and json.loads(out.splitlines()[-1])["out"] == str(kept)
    assert err.count("\n") == 1 and "No space left on device" in err and str(kept) in err
    assert load_policy(kept).algorithm == "value-iteration"
