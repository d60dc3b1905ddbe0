"""Goal-conditioned training (all-goals Q-learning), its policy files, targets, and the pairs evaluation."""

import json
from dataclasses import replace

import numpy as np
import pytest

from robotherd import cli, evaluate, train
from robotherd.chain.graph import grid
from robotherd.chain.task import HerdingTask
from robotherd.judge.exact import evaluate_exact, evaluate_starts, stuck_states
from robotherd.judge.pairs import evaluate_pairs, sample_pairs, summary_line
from robotherd.learning.goal import (
    GOAL_SETTINGS,
    goal_counts,
    goal_levels,
    goal_of,
    goal_table_shape,
    n_goals,
    train_goals,
)
from robotherd.learning.policy import load_policy, save_policy
from robotherd.learning.tabular.checkpoint import load_checkpoint, save_checkpoint
from robotherd.learning.tabular.config import TrainConfig, recipe_config
from robotherd.learning.tabular.index import table_index

SMALL = HerdingTask(n_agents=4, beta=0.2, D=4, exact=True, initial=(1, 0, 0, 0), target=(0.25, 0.25, 0.25, 0.25))
CONFIG = recipe_config("robotherd", algo="qlearning", episodes=4000, max_iterations=100, epsilon=1.0,
                       epsilon_decay="none", random_starts=1.0, symmetric=False, commit_stays=False, seed=0)


@pytest.fixture(scope="module")
def trained():
    return train_goals(SMALL, CONFIG)


def _goal_policy(path, q, steps):
    """The goal table ``q`` of SMALL, made by CONFIG in ``steps`` steps, written to ``path`` and read back."""
    save_policy(path, q, SMALL, "qlearning", CONFIG.to_dict() | {"steps": steps}, goal_conditioned=True)
    return load_policy(path)


@pytest.fixture(scope="module")
def policy(trained, tmp_path_factory):
    return _goal_policy(tmp_path_factory.mktemp("goal") / "any.npz", trained.q, trained.steps)


def test_goals_are_the_compositions_of_D():
    levels = goal_levels(4, 4)
    assert levels.shape == (n_goals(4, 4), 4) == (35, 4) and np.all(levels.sum(axis=1) == 4)
    assert [goal_of(row / 4, 4) for row in levels] == list(range(35))
    assert np.array_equal(goal_counts(HerdingTask(n_agents=8, D=4, exact=True, initial=(1, 0, 0, 0), target=(0.25,) * 4)), levels * 2)
    with pytest.raises(ValueError, match=r"multiple of 1/4"):
        goal_of((0.3, 0.2, 0.25, 0.25), 4)
    with pytest.raises(ValueError, match="N a multiple of D"):
        goal_counts(HerdingTask(n_agents=10, D=4, exact=True))


def test_every_pair_is_reached_near_the_optimum(policy):
    result = evaluate_pairs(policy, "all")
    assert result.goals.size == 35 * 34  # every start that is not the target, for every target
    summary = result.summary(SMALL.D)
    assert summary["mean_ratio"] < 1.02 and summary["quantiles"]["1"] < 1.25, summary
    assert summary["min_success"] > 1 - 1e-9 and summary["trapped_starts"] == 0


def test_planned_moves_leave_no_greedy_move_cycle(policy, trained):
    assert CONFIG.plan_moves  # the recipe's
    for goal, row in enumerate(goal_levels(4, 4)):
        assert stuck_states(policy.for_target(row / 4)) == 0
    learnt = train_goals(SMALL, replace(CONFIG, plan_moves=False))  # the same run, moves as learnt
    stays = trained.q[..., 4]
    assert np.array_equal(learnt.q[..., 4], stays) and not np.array_equal(learnt.q, trained.q)


def test_a_checkpoint_resumes_only_as_goal_training(trained, tmp_path):
    path = tmp_path / "any.checkpoint.npz"
    save_checkpoint(path, train_goals(SMALL, CONFIG, until=1000).state, SMALL, CONFIG, goal_conditioned=True)
    with pytest.raises(ValueError, match="made by training for any target, not for one target"):
        load_checkpoint(path, SMALL, CONFIG)
    resumed = train_goals(SMALL, CONFIG, state=load_checkpoint(path, SMALL, CONFIG, goal_conditioned=True))
    assert np.array_equal(resumed.q, trained.q)


def test_settings_it_refuses():
    for config, word in ((recipe_config("robotherd", algo="sarsa"), "qlearning"),
                         (recipe_config("paper", algo="qlearning"), "time reward"),
                         (recipe_config("robotherd", algo="qlearning", model="meanfield"), "count chain"),
                         (replace(CONFIG, symmetric=True), "no-symmetric"),
                         (replace(CONFIG, commit_stays=True), "no-commit-stays")):
        with pytest.raises(ValueError, match=word):
            train_goals(SMALL, config)


def test_the_file_records_it_and_act_takes_robot_counts(policy):
    assert policy.goal_conditioned and policy.q.shape == goal_table_shape(SMALL)
    assert policy.metadata["goal_conditioned"] is True
    target = [0, 2, 2, 0]
    goal = goal_of(np.array(target) / 4, 4)
    values = policy.values([4, 0, 0, 0], 1, target=target)
    assert np.array_equal(values, policy.q[goal, policy.row([4, 0, 0, 0], 1) // 4, 1])
    action, _ = policy.act([4, 0, 0, 0], 1, target=target)
    assert action == policy.for_target([0, 0.5, 0.5, 0]).act([4, 0, 0, 0], 1)[0]
    with pytest.raises(ValueError, match="goal-conditioned: give target="):
        policy.act([4, 0, 0, 0], 1)
    with pytest.raises(ValueError, match=r"target \[0, 1, 2, 0\] is not one .* multiple of 1/4"):
        policy.act([4, 0, 0, 0], 1, target=[0, 1, 2, 0])
    with pytest.raises(ValueError, match="robot counts"):
        policy.act([4, 0, 0, 0], 1, target=[0, 0.5, 0.5, 0])


def test_a_one_target_policy_refuses_other_targets(policy):
    one = policy.for_target([0.25] * 4)
    assert not one.goal_conditioned and one.for_target([0.25] * 4) is one
    assert one.act([4, 0, 0, 0], 0, target=[1, 1, 1, 1]) == one.act([4, 0, 0, 0], 0)
    with pytest.raises(ValueError, match="not this policy's"):
        one.act([4, 0, 0, 0], 0, target=[0, 2, 2, 0])
    with pytest.raises(ValueError, match="goal-conditioned policy"):
        evaluate_pairs(one)


def test_one_target_tools_refuse_the_whole_table(policy):
    for tool in (evaluate_exact, evaluate_starts, stuck_states):
        with pytest.raises(ValueError, match="goal-conditioned: evaluate its table for one target"):
            tool(policy)


def test_a_file_with_the_wrong_table_is_refused(policy, tmp_path):
    with np.load(policy.path) as data:
        meta = json.loads(str(data["metadata"]))
    meta["goal_conditioned"] = False
    np.savez(tmp_path / "bad.npz", q=policy.q, metadata=np.array(json.dumps(meta)))
    with pytest.raises(ValueError, match="has a table of shape"):
        load_policy(tmp_path / "bad.npz")


def test_all_starts_at_once_match_the_forward_push(policy):
    one = policy.for_target([0, 0.5, 0.5, 0])
    every = evaluate_starts(one)
    forward = evaluate_exact(one)
    start = int(every.space.rank(one.task.initial_counts))
    assert every.means[start].mean() == pytest.approx(forward.mean, rel=1e-12)
    assert every.success[start].mean() == pytest.approx(forward.success_rate, abs=1e-12)


def test_the_pairs_count_the_start_states_a_target_traps(trained, tmp_path):
    """One target's Stays made the worst action everywhere: the leader walks among the cells for ever, so each of
    that target's 34 starts is trapped from all 4 leader cells, and no other target's start is."""
    trapping = goal_of(np.array([0, 0.5, 0.5, 0]), 4)
    q = trained.q.copy()
    q[trapping, ..., SMALL.graph.stay] = -1e9
    trapping_policy = _goal_policy(tmp_path / "traps.npz", q, trained.steps)
    result = evaluate_pairs(trapping_policy, "all")
    per_goal = {int(g): int(result.trapped[result.goals == g].sum()) for g in np.unique(result.goals)}
    assert per_goal.pop(trapping) == 34 * 4 and set(per_goal.values()) == {0}
    summary = result.summary(SMALL.D)
    assert (summary["trapped_starts"], summary["start_states"]) == (136, 35 * 34 * 4)
    assert "trapped from 136 of 4760 start states" in summary_line(summary)
    assert summary["min_success"] == 0.0
    sampled = evaluate_pairs(trapping_policy, 40, method="montecarlo", runs=5, cap=50)
    assert sampled.trapped is None and "trapped" not in summary_line(sampled.summary(SMALL.D))


def test_sampled_pairs_are_seeded_distinct_and_not_at_their_target():
    starts, goals = sample_pairs(SMALL, 50, seed=3)
    again = sample_pairs(SMALL, 50, seed=3)
    assert np.array_equal(starts, again[0]) and np.array_equal(goals, again[1])
    assert len(set(zip(starts.tolist(), goals.tolist()))) == 50
    counts = goal_levels(4, 4)  # at N = D the start of rank r is the goal of rank r
    assert not np.any(starts == goals) and counts.shape[0] == 35
    with pytest.raises(ValueError, match=r"1\.\.1190"):
        sample_pairs(SMALL, 2000)
    starts, goals = sample_pairs(SMALL, "all", seed=3, targets=3)  # three targets, each from its 34 other starts
    assert np.unique(goals).size == 3 and goals.size == 3 * 34
    assert set(sample_pairs(SMALL, 20, seed=3, targets=3)[1].tolist()) <= set(goals.tolist())


def test_a_few_targets_on_a_big_grid_cost_their_own_starts_only():
    """4x4 N=8: 490,314 starts and as many targets; a table of all targets by all starts would be 224 GiB."""
    task = HerdingTask(graph=grid(4, 4), n_agents=8, beta=0.1, D=8, tv=0.125, initial=(1,) + (0,) * 15,
                       target=(1 / 16,) * 16)
    starts, goals = sample_pairs(task, "all", seed=0, targets=1)
    assert np.unique(goals).size == 1 and 400_000 < starts.size < 490_314


def _run(capsys, module, *args):
    """Run a command in this process: ``(status, stdout, stderr)``."""
    status = cli.run(module.main, module.PROG, list(args))
    out, err = capsys.readouterr()
    return status, out, err


def test_command_lines(policy, tmp_path, capsys):
    status, out, err = _run(capsys, evaluate, "--policy", str(policy.path), "--pairs", "30", "--seed", "1", "--json")
    assert status == 0, err
    figures = json.loads(out.strip().splitlines()[-1])
    assert figures["pairs"] == 30 and figures["method"] == "exact" and figures["mean_ratio"] < 1.05
    assert (figures["trapped_starts"], figures["start_states"]) == (0, 30 * 4)
    status, out, err = _run(capsys, evaluate, "--policy", str(policy.path), "--initial", "1,0,0,0", "--target",
                            "0,0.5,0.5,0", "--method", "exact", "--optimum", "--json")
    assert status == 0, err
    assert json.loads(out.strip().splitlines()[-1])["ratio"] < 1.05
    for args, word in (([], "give --target"), (["--target", "0,0.3,0.7,0"], "multiple of 1/4"),
                       (["--pairs", "3", "--agents", "8"], "leave out --agents"),
                       (["--targets", "3"], "give --pairs")):
        status, out, err = _run(capsys, evaluate, "--policy", str(policy.path), *args)
        assert status == 2 and len(err.strip().splitlines()) == 1 and word in err, err
    status, _, err = _run(capsys, evaluate, "--policy", "sarsa", "--pairs", "3")
    assert status == 2 and "goal-conditioned" in err
    out = tmp_path / "any.npz"
    common = ["--recipe", "robotherd", "--agents", "4", "--D", "4", "--exact", "--initial", "1,0,0,0",
              "--target", "any", "--episodes", "300", "--quiet", "--out", str(out)]
    status, _, err = _run(capsys, train, "--algo", "sarsa", *common)
    assert status == 2 and "--algo qlearning" in err
    status, _, err = _run(capsys, train, "--algo", "qlearning", *common)
    assert status == 0, err
    made = load_policy(out)
    assert made.goal_conditioned and made.metadata["training"]["epsilon"] == GOAL_SETTINGS["epsilon"]


def test_a_goal_met_at_n_100_d_10_is_neither_updated_nor_bootstrapped_from():
    # Levels coarser than counts: 1x2 grid, N = 100, D = 10, mu = 0.0005, so goal g = (g_0, 10 - g_0) is met when
    # |n_0 - 10 g_0| <= 2. The start (52, 48) meets goal (5, 5), but its row F = (5, 5) also holds n_0 = 45 .. 54,
    # where (5, 5) is not met: the row of a met goal must not be updated. One step per episode, alpha = 1,
    # gamma = 1/2, every entry at -3 (pessimistic): after the step Q_g(S, A) is -3 for the goal met at the start,
    # -1 for each goal the step meets (no bootstrap from it), and -1 + (-3) / 2 = -2.5 for the rest.
    task = HerdingTask(grid(1, 2), 0.25, 100, (0.52, 0.48), (0.5, 0.5), D=10, mu=0.0005)
    levels = goal_levels(10, 2)

    def met(n0):
        return {g for g, (g0, _) in enumerate(levels) if abs(n0 - 10 * g0) <= 2}

    start = met(52)
    assert len(start) == 1
    newly_met = 0
    for seed in range(12):
        config = TrainConfig(algo="qlearning", alpha=1.0, gamma=0.5, epsilon=1.0, episodes=1, max_iterations=1,
                             seed=seed, reward="time", q_init="pessimistic")
        q = train_goals(task, config).q  # (goal, row, leader, action)
        assert config.untried_value() == -3.0
        changed = {(r, v, a) for _, r, v, a in np.argwhere(q != -3.0)}
        if not changed:  # the episode's goal was (5, 5), met at the start: no step
            continue
        assert len(changed) == 1, changed  # the one step's (S, A)
        ((r, leader, a),) = changed
        assert r == table_index(task).row([5, 5])
        values = q[:, r, leader, a]
        assert all(values[g] == -3.0 for g in start)
        reached = {g for g in range(len(levels)) if values[g] == -1.0}
        assert all(values[g] == -2.5 for g in set(range(len(levels))) - start - reached)
        if a != task.graph.stay:
            assert not reached  # a move changes no count
            continue
        # a Stay at the leader's cell moved k of its followers to the other cell: n_0 = 52 - k or 48 ... + k
        outcomes = [met(52 - k) if leader == 0 else met(52 + k) for k in range(53 if leader == 0 else 49)]
        assert reached in [m - start for m in outcomes], (seed, reached)
        newly_met += bool(reached)
    assert newly_met >= 2


def test_a_goal_table_over_the_limit_is_refused_before_the_goals_are_built(monkeypatch):
    from robotherd.chain import compositions
    from robotherd.learning.goal import check_goal_training

    monkeypatch.setattr(compositions, "all_compositions", lambda *a: pytest.fail("compositions were built"))
    config = recipe_config("robotherd", algo="qlearning", **GOAL_SETTINGS)
    with pytest.raises(ValueError, match="at least 167668501 targets x 167668502 rows .* the limit is 2 GiB"):
        check_goal_training(HerdingTask(D=1000), config)
