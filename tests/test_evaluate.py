"""Evaluation: the shipped policies meet their targets, a short training reaches the exact target, the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest

from robotherd.chain.task import HerdingTask
from robotherd.judge.exact import evaluate_exact, stuck_states
from robotherd.judge.montecarlo import evaluate
from robotherd.judge.optimum import policy_table, solve
from robotherd.learning.goal import train_goals
from robotherd.learning.policy import Policy, load_policy
from robotherd.learning.tabular.config import TrainConfig
from robotherd.learning.tabular.driver import train
from robotherd.learning.tabular.index import table_shape


@pytest.mark.parametrize("name", ["sarsa", "qlearning"])
def test_shipped_ten_robot_policies_meet_their_target(name):
    policy = load_policy(name)
    task = policy.task
    assert (task.n_agents, task.D, task.exact, task.beta) == (10, 10, True, 0.1)
    assert task.initial_counts.tolist() == [4, 1, 1, 4] and task.target_counts.tolist() == [1, 4, 4, 1]
    result = evaluate(policy, runs=1000, max_iterations=1000, seed=0)
    assert result.success_rate == 1.0
    assert result.mean <= 32


@pytest.mark.parametrize("name", ["sarsa-paper-n100-d10", "sarsa-paper-n100-d20", "qlearning-paper-n100-d10", "qlearning-paper-n100-d20"])
def test_shipped_paper_policies_load_and_evaluate(name):
    policy = load_policy(name)
    assert (policy.task.n_agents, policy.task.mu, policy.task.beta) == (100, 0.0025, 0.1)
    result = evaluate(policy, runs=200)
    assert 0 < result.success_rate <= 1 and result.runs == 200


@pytest.mark.parametrize("name", ["sarsa-robotherd-n100-d10", "qlearning-robotherd-n100-d10"])
def test_shipped_recipe_policies_at_n100_are_near_the_optimum(name):
    policy = load_policy(name)
    assert (policy.task.n_agents, policy.task.D, policy.task.beta) == (100, 10, 0.1)
    assert policy.metadata["training"]["plan_moves"] and policy.mask_noops
    result = evaluate(policy, runs=1000, seed=0)
    assert result.success_rate == 1.0 and result.mean < 12.75 * 1.05  # the exact mean is 1.012x the optimum
    assert stuck_states(policy) == 0


def test_short_training_reaches_the_exact_target():
    task = HerdingTask(n_agents=10, D=10, exact=True)
    config = TrainConfig(algo="qlearning", alpha=0.1, gamma=0.99, epsilon=0.3, epsilon_decay="linear",
                         epsilon_min=0.0, episodes=100_000, seed=0)
    result = train(task, config)
    ev = evaluate(Policy(result.q, task), runs=300, seed=1)
    assert ev.success_rate >= 0.95 and np.median(ev.iterations) < 60


def test_moves_off_the_grid_are_never_chosen():
    # Every move off the grid has the strict maximum: greedy over all five actions would stand still for ever.
    # Among the available actions every row is a tie, so the leader walks and stays at random and gets there.
    task = HerdingTask(n_agents=100, D=10, mu=0.0025)
    q = np.zeros(table_shape(task))
    q[..., ~task.graph.valid] = 1.0
    for epsilon in (0.0, 0.5):
        result = evaluate(Policy(q, task), runs=200, seed=0, epsilon=epsilon)
        assert result.success_rate > 0.5  # about 0.8 within the 1000 iterations; 0 if a move off the grid were taken


def test_deterministic_and_figures_consistent():
    policy = load_policy("qlearning")
    a, b = evaluate(policy, runs=300, seed=4), evaluate(policy, runs=300, seed=4)
    assert np.array_equal(a.iterations, b.iterations)
    assert a.mean == pytest.approx(a.iterations.mean()) and a.p90 == np.percentile(a.iterations, 90)
    assert a.success_rate == a.terminated.mean()


def test_task_must_match_the_table():
    policy = load_policy("qlearning")
    with pytest.raises(ValueError, match="D=20"):
        evaluate(policy, HerdingTask(n_agents=10, D=20, exact=True))
    bigger = evaluate(policy, HerdingTask(n_agents=20, D=10, exact=True), runs=50)
    assert bigger.runs == 50


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "robotherd.evaluate", *args], capture_output=True, text=True,
                          timeout=120)


def test_cli_json_and_errors():
    done = _cli("--policy", "qlearning", "--runs", "200", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert set(out) == {"mean", "std", "median", "p90", "success_rate", "runs", "method", "stuck_states", "mean_ci95"}
    assert out["mean_ci95"] == pytest.approx(1.96 * out["std"] / 200 ** 0.5)
    assert out["runs"] == 200 and out["method"] == "montecarlo"
    for bad, word in ((["--policy", "qlearning", "--runs", "0"], "'0'"), (["--policy", "nope"], "nope"),
                      (["--policy", "qlearning", "--epsilon", "2"], "'2'"),
                      (["--policy", "qlearning", "--D", "7"], "D=7")):
        done = _cli(*bad)
        assert done.returncode == 2 and "Traceback" not in done.stderr
        assert len(done.stderr.strip().splitlines()) == 1 and word in done.stderr
    assert "--max-iterations" in _cli("--help").stdout


def test_another_task_than_the_training_one_warns_in_one_line_and_strict_refuses_it():
    done = _cli("--policy", "sarsa", "--runs", "20", "--beta", "0.2", "--agents", "20")
    assert done.returncode == 0 and len(done.stderr.splitlines()) == 1
    assert done.stderr.startswith("python -m robotherd.evaluate: warning: policy ")
    assert "beta=0.2 (trained at 0.1); N=20 (trained at 10)" in done.stderr
    done = _cli("--policy", "sarsa", "--runs", "20", "--mu", "0.005", "--strict")
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1 and done.stdout == ""
    assert "MSE < 0.005 (trained to exact target [1, 4, 4, 1]) (--strict)" in done.stderr
    done = _cli("--policy", "sarsa", "--runs", "20", "--strict")  # its own task: no word
    assert done.returncode == 0 and done.stderr == ""


def test_a_huge_number_of_runs_is_refused_before_allocating():
    with pytest.raises(ValueError, match="runs is 1000000000000, over the limit of 1e"):
        evaluate("sarsa", runs=10**12)


def test_runs_in_chunks_give_the_draws_of_one_call(monkeypatch):
    import robotherd.judge.montecarlo as module

    whole = evaluate("qlearning", runs=50, seed=2)
    monkeypatch.setattr(module, "_CHUNK_RUNS", 7)
    assert np.array_equal(evaluate("qlearning", runs=50, seed=2).iterations, whole.iterations)


def test_what_cannot_fit_is_refused_before_it_is_built_and_huge_n_runs_by_monte_carlo(evaluate_cli):
    """The exact evaluator's states and the optimum are checked from the numbers (one line, exit 2, the figure
    and the limit); Monte Carlo's cost does not grow with N, so N = 1e9 runs, its stuck states not counted."""
    code, out, err = evaluate_cli("--policy", "sarsa", "--method", "exact", "--agents", "1000")
    assert code == 2 and out == "" and "1.68e+08 count states" in err and "over the limit of 16 GiB" in err
    code, out, err = evaluate_cli("--policy", "sarsa", "--agents", "1000", "--runs", "1", "--optimum")
    assert code == 2 and out == "" and "over the limit of 16 GiB: lower N" in err
    code, out, err = evaluate_cli("--policy", "sarsa", "--agents", "1000000000", "--runs", "2", "--json")
    assert code == 0 and "stuck states not counted" in out and json.loads(out.splitlines()[-1])["stuck_states"] is None


@pytest.mark.parametrize("leader", [("--policy", "sarsa"),
                                    ("--leader", "heuristic", "--grid", "2x3", "--agents", "10", "--exact",
                                     "--target", "0,0,0.5,0,0,0.5")])
def test_initial_and_target_take_fractions_or_counts(evaluate_cli, leader):
    """The policy's N (10 for sarsa) or --agents; the heuristic's initial as counts on an asymmetric grid."""
    counts_flag = "4,1,1,4" if len(leader) == 2 else "4,1,0,0,1,4"
    fractions_flag = ",".join(f"{int(c) / 10:g}" for c in counts_flag.split(","))
    code, counts, _ = evaluate_cli(*leader, "--initial", counts_flag, "--runs", "50", "--json")
    assert code == 0
    code, fractions, _ = evaluate_cli(*leader, "--initial", fractions_flag, "--runs", "50", "--json")
    figures = [{k: v for k, v in json.loads(text.splitlines()[-1]).items() if k != "seconds"}
               for text in (counts, fractions)]
    assert code == 0 and figures[0] == figures[1] and counts.splitlines()[0] == fractions.splitlines()[0]
    code, _, err = evaluate_cli(*leader, "--initial", counts_flag[:-1] + "5")
    assert code == 2 and "give fractions summing to 1, or robot counts summing to N=10" in err


@pytest.mark.parametrize("name, message", [("passwd", "is not a policy file: it is not an .npz"),
                                           ("dir", "is a directory"), ("fifo", "is a FIFO")])
def test_a_policy_path_that_is_no_policy_file_says_what_it_is(tmp_path, evaluate_cli, name, message):
    import os

    (tmp_path / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (tmp_path / "dir").mkdir()
    os.mkfifo(tmp_path / "fifo")
    code, _, err = evaluate_cli("--policy", str(tmp_path / name))
    assert code == 2 and message in err and "pickle" not in err and err.count("\n") == 1


def test_the_total_variation_rule_holds_alike_in_training_evaluation_the_exact_chain_and_the_optimum():
    task = HerdingTask(n_agents=10, D=10, tv=0.2)
    for model in ("dtmc", "meanfield"):  # both compiled episodes stop at TV <= 0.2
        config = TrainConfig(algo="qlearning", alpha=0.1, gamma=0.99, epsilon=0.3, episodes=3000, seed=0,
                             model=model, reward="time")
        assert 0 < train(task, config).lengths.mean() < 200
    assert train_goals(task, TrainConfig(algo="qlearning", episodes=200, seed=0, reward="time")).q.shape[0] == 286
    solution = solve(task)
    assert solution.expected_iterations < solve(HerdingTask(n_agents=10, D=10, exact=True)).expected_iterations
    policy = Policy(*policy_table(solution))  # the optimal leader as a table (D = N)
    exact = evaluate_exact(policy)
    assert exact.mean == pytest.approx(solution.expected_iterations, rel=1e-6) and exact.trapped_states == 0
    runs = evaluate(policy, runs=4000, seed=2)
    assert runs.success_rate == 1.0
    assert abs(runs.mean - exact.mean) < 4 * runs.iterations.std() / np.sqrt(runs.runs)  # the same terminal set
    # one robot of 10 off ([2, 3, 4, 1], TV 0.1) is in the terminal set, two ([3, 3, 3, 1], TV 0.2) too, three not
    assert task.terminal_mask(np.array([[2, 3, 4, 1], [3, 3, 3, 1], [4, 3, 2, 1]])).tolist() == [True, True, False]
