"""The neural leader: the JAX chain against the count core, the network file, training, exact evaluation."""

import json
import math
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import binom, chi2, multinomial

from robotherd.judge.exact import evaluate_exact
from robotherd.chain.graph import grid
from robotherd.learning.neural.config import PPOConfig
from robotherd.learning.neural.env_jax import EnvSpec, EnvState, JaxChain
from robotherd.learning.neural.files import load_network, save_network
from robotherd.learning.neural.network import NetworkConfig
from robotherd.learning.neural.train import Setting, start_training, train_network
from robotherd.learning.policy import NeuralPolicy, Policy, load_policy
from robotherd.chain.swarm import step_batch
from robotherd.learning.tabular.index import table_shape
from robotherd.chain.task import HerdingTask

ROOT = Path(__file__).resolve().parent.parent
SHORT = PPOConfig(envs=64, rollout=16, updates=30, epochs=2, minibatches=2, updates_per_call=10, seed=3)
"""A training of some 30,000 steps: seconds, once compiled (the compilation is cached under .pytest_cache)."""


def _task(rows=2, cols=2, n=10, exact=True, target=(0.0, 0.5, 0.5, 0.0), initial=(1.0, 0.0, 0.0, 0.0)):
    return HerdingTask(grid(rows, cols), 0.1, n, initial, target, 10, 0.0025, exact)


@pytest.fixture(scope="module")
def trained():
    network, result = train_network(_task(), [Setting(grid(2, 2), (10,))], NetworkConfig(16, 2), SHORT, 200)
    return network, result


def _stay_outcomes(chain, counts, vertex, draws, key):
    state = jnp.asarray(np.tile(counts, (draws, 1)).astype(np.int32))
    repelled = jax.jit(jax.vmap(chain.repel, in_axes=(0, 0, None)))(jax.random.split(key, draws), state, vertex)
    return np.asarray(repelled)


@pytest.mark.parametrize("rows, cols, vertex, n", [(3, 3, 4, 7), (2, 3, 0, 300)])
def test_one_stay_draws_the_exact_multinomial(rows, cols, vertex, n):
    """The centre of 3x3 (four neighbours, 0.4 leave) with 7 followers, and a corner of 2x3 with 300 (past the
    tabulated 256: jax.random.binomial): the outcome's law is the multinomial of design.md (chi-square)."""
    g = grid(rows, cols)
    spec = EnvSpec(g, 0.1, (n,), False, 0.0025, 10, 100)
    counts = np.zeros(g.n_vertices, dtype=np.int64)
    counts[vertex] = n
    outcomes = _stay_outcomes(JaxChain(spec), counts, vertex, 40_000, jax.random.key(0))
    assert np.all(outcomes.sum(axis=1) == n)
    nbrs = list(g.neighbours[vertex])
    moved = outcomes[:, nbrs]
    p = [0.1] * len(nbrs) + [1 - 0.1 * len(nbrs)]
    if n < 50:  # every outcome with an expected count of 5 or more, the rest pooled
        cells, seen = np.unique(np.column_stack([moved, n - moved.sum(axis=1)]), axis=0, return_counts=True)
        expected = multinomial.pmf(cells, n, p) * len(outcomes)
        big = expected >= 5
        observed = np.append(seen[big], seen[~big].sum())
        expected = np.append(expected[big], len(outcomes) - expected[big].sum())
        statistic, dof = ((observed - expected) ** 2 / expected).sum(), big.sum()
    else:  # the marginals: Bin(n, 0.1) each
        statistic, dof = 0.0, 0
        for column in moved.T:
            values, seen = np.unique(column, return_counts=True)
            expected = binom.pmf(values, n, 0.1) * len(outcomes)
            big = expected >= 5
            statistic += ((seen[big] - expected[big]) ** 2 / expected[big]).sum()
            dof += big.sum() - 1
    assert chi2.sf(statistic, dof) > 1e-3, (statistic, dof)
    assert np.all(outcomes[:, [v for v in range(g.n_vertices) if v != vertex and v not in nbrs]] == 0)


def _chi_square_p(seen, expected):
    """The chi-square test's p-value of counts against expectations, the cells expected under 5 pooled."""
    big = expected >= 5
    observed = np.append(seen[big], seen[~big].sum())
    expected = np.append(expected[big], expected[~big].sum())
    return chi2.sf(((observed - expected) ** 2 / np.maximum(expected, 1e-12)).sum(), big.sum())


@pytest.mark.parametrize("vertex, counts", [(5, (0, 1, 0, 2, 0, 3, 0, 0, 1)), (0, (1, 0, 0, 0, 0, 0, 0, 0, 5))],
                         ids=["edge, 3 followers", "corner, 1 follower"])
def test_committed_stays_are_the_plain_stays_until_a_follower_leaves(vertex, counts):
    """3x3 with a rate per edge (asymmetric: 0.02-0.2), at an edge cell with three neighbours and at a corner with
    one follower (a Stay moves it with probability 0.07, so runs are long): the committed Stays' count K is
    geometric with ``p = 1 - (1 - b)^n``, independent of where the followers went, whose law is the multinomial of
    one Stay given that not all stay (chi-square over the joint cells); a budget of 2 cuts K there and leaves the
    counts as they were when nobody left (exact law as well)."""
    g = grid(3, 3)
    beta = {(v, u): 0.02 + 0.03 * ((v + 2 * u) % 7) for v in range(9) for u in g.neighbours[v]}
    chain = JaxChain(EnvSpec(g, beta, (10,), False, 0.0025, 10, 300, commit_stays=True))
    nbrs = list(g.neighbours[vertex])
    rates = np.array([beta[(vertex, u)] for u in nbrs])
    n, b = counts[vertex], rates.sum()
    p = 1 - (1 - b) ** n
    draws = 60_000
    start = jnp.asarray(counts, jnp.int32)
    for budget in (10_000, 2):
        after, stays = jax.jit(jax.vmap(lambda k: chain.commit(k, start, vertex, budget)))(
            jax.random.split(jax.random.key(budget), draws))
        after, stays = np.asarray(after), np.asarray(stays)
        assert np.all(after.sum(axis=1) == sum(counts)) and stays.min() >= 1 and stays.max() <= budget
        others = [v for v in range(9) if v != vertex and v not in nbrs]
        assert np.array_equal(after[:, others], np.tile(np.asarray(counts)[others], (draws, 1)))
        moved = after[:, nbrs] - np.asarray(counts)[nbrs]
        runs = np.minimum(stays, 4)  # K = 1, 2, 3 and >= 4 (with the budget of 2: K = 1, and 2 or none left)
        cells, seen = np.unique(np.column_stack([runs, moved]), axis=0, return_counts=True)
        law = [(k, m) for k in range(1, min(budget, 4) + 1)
               for m in np.ndindex(*(n + 1,) * len(nbrs)) if 0 < sum(m) <= n]
        if budget == 2:  # run out: K = 2, nobody left
            law.append((2, (0,) * len(nbrs)))
        expected = {}
        for k, m in law:
            if sum(m) == 0:
                chance = (1 - p) ** budget
            else:
                geometric = (1 - p) ** (k - 1) * p if k < 4 else (1 - p) ** 3
                chance = geometric * multinomial.pmf(list(m) + [n - sum(m)], n, list(rates) + [1 - b]) / p
            expected[(k,) + tuple(m)] = chance * draws
        assert set(map(tuple, cells)) <= set(expected)
        observed = np.array([seen[np.all(cells == key, axis=1)].sum() for key in expected])
        assert _chi_square_p(observed, np.array(list(expected.values()))) > 1e-3


def test_a_committed_step_costs_its_stays_and_ends_at_the_iteration_cap():
    """A step of committed Stays returns -K and advances t by K; with 3 iterations left and one follower at a
    corner (a Stay moves it with probability 0.2), the runs that would pass the cap end there truncated, the counts
    unchanged, in the share (0.8)^3; a move still costs one."""
    g = grid(3, 3)
    chain = JaxChain(EnvSpec(g, 0.1, (3,), False, 0.0025, 3, 10, commit_stays=True))
    counts = jnp.asarray([1, 0, 0, 0, 0, 0, 0, 0, 2], jnp.int32)
    state = EnvState(counts, jnp.int32(0), jnp.asarray([0, 0, 0, 0, 1, 0, 0, 0, 2], jnp.int32), jnp.int32(3),
                     jnp.int32(7))
    draws = 20_000
    keys = jax.random.split(jax.random.key(5), draws)
    _, reward, terminated, truncated, stepped = jax.jit(jax.vmap(chain.step, in_axes=(0, None, None)))(
        keys, state, g.stay)
    reward, ended = np.asarray(reward), np.asarray(truncated)
    assert not np.asarray(terminated).any()
    assert np.array_equal(-reward, np.asarray(stepped.t) - 7) and set(np.unique(-reward)) == {1, 2, 3}
    assert np.array_equal(ended, np.asarray(stepped.t) == 10)
    stuck = np.all(np.asarray(stepped.counts) == np.asarray(counts), axis=1)  # else the follower left the corner
    assert np.all(np.asarray(stepped.counts)[~stuck, 0] == 0) and np.all(ended[stuck])
    assert abs(stuck.mean() - 0.8 ** 3) < 5 * math.sqrt(0.512 * 0.488 / draws)
    _, reward, *_ = jax.jit(chain.step)(jax.random.key(0), state, 1)
    assert float(reward) == -1.0


def test_moves_and_the_terminal_test_are_the_count_cores():
    """Every action from every leader vertex of 3x3 moves the leader as Graph.move (off the grid: in place) and no
    follower; the terminal test after a Stay is HerdingTask.is_terminal's, for exact targets and for MSE < mu."""
    g = grid(3, 3)
    rng = np.random.default_rng(0)
    for exact in (True, False):
        chain = JaxChain(EnvSpec(g, 0.1, (20,), exact, 0.01, 10, 10_000))
        step_fn = jax.jit(chain.step)
        goal = np.array([2, 1, 1, 1, 1, 1, 1, 1, 1])
        task = HerdingTask(g, 0.1, 20, (1.0,) + (0.0,) * 8, tuple(goal / 10), 10, 0.01, exact)
        for trial in range(40):
            counts = rng.multinomial(20, np.full(9, 1 / 9))
            leader, action = int(rng.integers(9)), int(rng.integers(5))
            state = EnvState(jnp.asarray(counts, jnp.int32), jnp.int32(leader), jnp.asarray(goal, jnp.int32),
                             jnp.int32(20), jnp.int32(0))
            after, reward, terminated, truncated, _ = step_fn(jax.random.key(trial), state, action)
            assert float(reward) == -1.0 and not bool(truncated)
            if action != g.stay:
                assert bool(terminated) == task.is_terminal(counts)
                if not bool(terminated):  # (else the state is the next episode's start)
                    assert int(after.leader) == g.move[leader, action] and np.array_equal(after.counts, counts)
            elif not bool(terminated):
                assert not task.is_terminal(np.asarray(after.counts)) and np.asarray(after.counts).sum() == 20
    near = np.array([2, 1, 1, 1, 1, 1, 1, 1, 1]) * 2
    chain = JaxChain(EnvSpec(g, 0.1, (20,), True, 0.01, 10, 10_000))
    assert bool(chain.terminal(jnp.asarray(near), jnp.asarray(near // 2), jnp.int32(20)))


def test_resets_draw_uniform_compositions():
    """Starts are uniform over the compositions of N (the 286 of N = 10 on 2x2: chi-square), goals of G."""
    chain = JaxChain(EnvSpec(grid(2, 2), 0.1, (10,), True, 0.0025, 10, 100))
    states = jax.jit(chain.reset_batch, static_argnums=1)(jax.random.key(1), 57_200)
    for field in (states.counts, states.goal):
        rows = np.asarray(field)
        assert np.all(rows.sum(axis=1) == 10)
        _, seen = np.unique(rows, axis=0, return_counts=True)
        assert seen.size == 286
        assert chi2.sf(((seen - 200) ** 2 / 200).sum(), 285) > 1e-3
    assert set(np.unique(np.asarray(states.leader))) == {0, 1, 2, 3}


def test_the_file_round_trips_with_allow_pickle_false(trained, tmp_path):
    network, _ = trained
    path = save_network(tmp_path / "net.npz", network)
    with np.load(path, allow_pickle=False) as data:
        assert json.loads(str(data["metadata"]))["format"] == "robotherd-network"
    loaded = load_network(path)
    assert all(np.array_equal(loaded.params[k], v) for k, v in network.params.items())
    assert loaded.config == network.config and loaded.task.to_dict() == network.task.to_dict()
    policy = load_policy(path)
    assert isinstance(policy, NeuralPolicy) and policy.goal_conditioned
    counts, target = np.array([4, 3, 2, 1]), np.array([0, 5, 5, 0])
    assert policy.act(counts, 2, target=target) == network.act(counts, 2, target=target)
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["round_w1"] = arrays["round_w1"] + np.float32(1e-3)
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="fails its checksum"):
        load_network(tmp_path / "bad.npz")


def test_same_seed_same_network(trained):
    network, _ = trained
    again, _ = train_network(_task(), [Setting(grid(2, 2), (10,))], NetworkConfig(16, 2), SHORT, 200)
    assert all(np.array_equal(again.params[k], v) for k, v in network.params.items())
    other, _ = train_network(_task(), [Setting(grid(2, 2), (10,))], NetworkConfig(16, 2),
                             PPOConfig(**(SHORT.to_dict() | {"seed": 4})), 200)
    assert not np.array_equal(other.params["round_w1"], network.params["round_w1"])


def test_the_reward_is_shaped_by_the_potential_asked_for():
    """The same short run shaped by the total variation and by the transport bound: different networks (on 2x3,
    where robots pass through cells on target, the two potentials differ); an unknown potential is refused."""
    task = _task(2, 3, 10, target=(0.0, 0.0, 0.5, 0.0, 0.0, 0.5), initial=(1.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    short = SHORT.to_dict() | {"updates": 10, "shaping": 0.5}
    tv, transport = (train_network(task, [Setting(grid(2, 3), (10,))], NetworkConfig(8, 2),
                                   PPOConfig(**(short | {"potential": potential})), 200)[0]
                     for potential in ("tv", "transport"))
    assert not np.array_equal(tv.params["round_w1"], transport.params["round_w1"])
    with pytest.raises(ValueError, match="potential is 'emd'; it must be one of tv, transport"):
        PPOConfig(potential="emd")


def test_a_stopped_and_resumed_run_ends_with_the_network_of_a_run_through(trained, tmp_path):
    """Stopped after its first call (of 3), written, read back into a fresh run and trained on: the same
    parameters bit for bit and the same curve's steps; a checkpoint is read only by the run that made it."""
    network, result = trained
    settings = [Setting(grid(2, 2), (10,))]
    first = start_training(_task(), settings, NetworkConfig(16, 2), SHORT, 200)
    stopped, _ = first.run(lambda done, point: True)
    assert not stopped.metadata["training"]["finished"] and first.state.calls == 1
    first.save_checkpoint(tmp_path / "run.checkpoint.npz")
    resumed = start_training(_task(), settings, NetworkConfig(16, 2), SHORT, 200, tmp_path / "run.checkpoint.npz")
    assert resumed.state.calls == 1
    again, again_result = resumed.run()
    assert again_result.finished and again_result.steps == result.steps
    assert all(np.array_equal(again.params[k], v) for k, v in network.params.items())
    assert [p.steps for p in again_result.curve] == [p.steps for p in result.curve]
    other = PPOConfig(**(SHORT.to_dict() | {"learning_rate": 2e-3}))
    with pytest.raises(ValueError, match="learning_rate=0.001, not 0.002; resume with the same options"):
        start_training(_task(), settings, NetworkConfig(16, 2), other, 200, tmp_path / "run.checkpoint.npz")
    with pytest.raises(ValueError, match="shape"):
        start_training(_task(), settings, NetworkConfig(8, 2), SHORT, 200, tmp_path / "run.checkpoint.npz")
    with pytest.raises(ValueError, match="does not exist; nothing to resume"):
        start_training(_task(), settings, NetworkConfig(16, 2), SHORT, 200, tmp_path / "none.checkpoint.npz")


@pytest.mark.parametrize("rows, cols, n, levels", [(2, 2, 100, 10), (3, 3, 10, 10), (2, 3, 7, 4)])
def test_near_starts_lie_around_the_goal(rows, cols, n, levels):
    """Unspread, a near start is the goal's counts N g / G rounded (exact where G divides N), and a share
    near_starts of the starts are near ones; spread, robots leave the goal for every vertex, a few at a time."""
    g = grid(rows, cols)
    exact = n % levels == 0

    def starts(near_starts, near_spread, seed):
        chain = JaxChain(EnvSpec(g, 0.1, (n,), exact, 0.0025, levels, 100, near_starts=near_starts,
                                 near_spread=near_spread))
        states = jax.jit(chain.reset_batch, static_argnums=1)(jax.random.key(seed), 4000)
        counts, goal = np.asarray(states.counts), np.asarray(states.goal)
        assert np.all(counts.sum(axis=1) == n) and np.all(counts >= 0)
        return counts, n * goal / levels

    counts, wanted = starts(0.5, 0.0, 2)
    at_goal = np.all(np.abs(counts - wanted) < 1, axis=1)
    assert abs(at_goal.mean() - 0.5) < 4 * math.sqrt(0.25 / 4000) + 0.01, at_goal.mean()  # uniform: < 1 in 700
    if exact:
        assert np.array_equal(counts[at_goal], wanted[at_goal])
    uniform_off = (np.abs(counts - wanted).sum(axis=1) / 2)[~at_goal].mean()  # robots out of place
    counts, wanted = starts(1.0, 0.25, 3)
    off = np.abs(counts - wanted).sum(axis=1) / 2
    assert 0 < off.mean() < 0.4 * uniform_off and off.max() >= 2, (off.mean(), uniform_off)
    assert np.all(np.any(counts > wanted + 0.5, axis=0))  # robots moved to every vertex
    with pytest.raises(ValueError, match="near_starts is 1.5; it must be in"):
        EnvSpec(g, 0.1, (n,), exact, 0.0025, levels, 100, near_starts=1.5)


def _random_leader(task):
    """The uniformly random leader among A_v (less Stay in an empty cell), as a table of ties."""
    return Policy(np.zeros(table_shape(task)), task, {"training": {"mask_noops": True}}, mask_noops=True)


@pytest.mark.parametrize("start, target", [((1, 0, 0, 0), (0, .5, .5, 0)), ((.4, .1, .1, .4), (.1, .4, .4, .1)),
                                           ((0, 0, .5, .5), (.5, .5, 0, 0))])
def test_a_short_training_clearly_beats_a_random_leader(trained, start, target):
    """Exact E[min(T, 1000)] under half the random leader's (934, 701 and 976 iterations from these pairs)."""
    network, result = trained
    assert result.steps == SHORT.steps and result.finished
    one = NeuralPolicy(network.with_task(_task(initial=start, target=target))).for_target(target)
    mine = evaluate_exact(one)
    chance = evaluate_exact(_random_leader(one.task))
    assert mine.mean < 0.5 * chance.mean and mine.success_rate > chance.success_rate, (mine, chance)


def test_a_short_training_with_committed_stays_learns_another_network(trained):
    """The short run with committed Stays, three times as long (at 30 updates its greedy leader is still far from
    the target): another network (the flag reaches the learner), which beats the random leader by half from the
    paper's start."""
    network, _ = trained
    committed, result = train_network(_task(), [Setting(grid(2, 2), (10,))], NetworkConfig(16, 2),
                                      PPOConfig(**(SHORT.to_dict() | {"commit_stays": True, "updates": 90})), 200)
    assert result.finished and not np.array_equal(committed.params["round_w1"], network.params["round_w1"])
    one = NeuralPolicy(committed.with_task(_task())).for_target(_task().target_fractions)
    assert evaluate_exact(one).mean < 0.5 * evaluate_exact(_random_leader(one.task)).mean


@pytest.mark.parametrize("planned", [False, True], ids=["greedy", "planned"])
def test_exact_evaluation_agrees_with_the_network_acting(trained, planned):
    """The tabulated greedy leader's exact E[min(T, cap)] against the network itself acting (Network.actions, one
    batched forward pass per iteration) in 2000 runs of the numpy count core, on a grid it was not trained on
    (3x3, N = 6), its walks planned or not."""
    network = trained[0].with_planning(planned)
    g = grid(3, 3)
    target = (0.0,) * 4 + (0.5,) + (0.0,) * 3 + (0.5,)
    task = HerdingTask(g, 0.1, 6, (1.0,) + (0.0,) * 8, target, 10, 0.0025, True)
    cap, runs = 150, 2000
    exact = evaluate_exact(NeuralPolicy(network.with_task(task)).for_target(target), cap=cap)
    rng = np.random.default_rng(0)
    runner = network.with_task(task)
    counts = np.tile(task.initial_counts, (runs, 1))
    leaders = rng.integers(9, size=runs)
    lengths = np.zeros(runs, dtype=np.int64)
    live = np.ones(runs, dtype=bool)
    for _ in range(cap):
        actions = runner.actions(counts, leaders, np.broadcast_to(task.target_fractions, counts.shape))
        stepped, moved = step_batch(counts, leaders, actions, g, task.rates, rng)
        counts[live], leaders[live] = stepped[live], moved[live]
        lengths += live
        live &= ~task.terminal_mask(counts)
    error = lengths.std() / math.sqrt(runs)
    assert abs(lengths.mean() - exact.mean) < 4 * error + 1e-9, (lengths.mean(), exact.mean, error)


def test_train_ppo_stopped_by_a_signal_resumes_to_the_network_of_a_run_through(tmp_path, request):
    """SIGINT during train --algo ppo writes the checkpoint (exit 130); the same command beside it is refused
    without --resume (exit 2); with --resume it ends with the run-through's network and removes the checkpoint.
    The four processes share JAX's compilation cache, so that only the first compiles."""
    args = [sys.executable, "-m", "robotherd.train", "--algo", "ppo", "--agents", "10", "--exact", "--target", "any",
            "--envs", "16", "--rollout", "8", "--updates", "40", "--hidden", "8", "--near-starts", "0.3",
            "--gamma", "0.98", "--seed", "5"]
    env = os.environ | {"JAX_COMPILATION_CACHE_DIR": str(request.config.cache.mkdir("jax")),
                        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    through = subprocess.run(args + ["--out", str(tmp_path / "through.npz"), "--quiet"], capture_output=True,
                             text=True, cwd=ROOT, timeout=600, env=env)
    assert through.returncode == 0, through.stderr
    out, checkpoint = tmp_path / "part.npz", tmp_path / "part.checkpoint.npz"
    proc = subprocess.Popen(args + ["--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, env=env)
    seen = ""
    while "update" not in seen and proc.poll() is None:  # the bar's first line: training has started
        seen += proc.stderr.read(1)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 130, stderr[-500:]
    stopped = re.search(r"SIGINT: stopped after update (\d+)/40; checkpoint (.*); rerun with --resume", stderr)
    assert stopped and int(stopped.group(1)) < 40 and "Traceback" not in stderr, stderr[-500:]
    assert checkpoint.is_file() and not out.exists()
    refused = subprocess.run(args + ["--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=600,
                             env=env)
    assert refused.returncode == 2 and "holds a stopped run" in refused.stderr and "--resume" in refused.stderr
    done = subprocess.run(args + ["--out", str(out), "--resume", "--quiet"], capture_output=True, text=True,
                          cwd=ROOT, timeout=600, env=env)
    assert done.returncode == 0, done.stderr
    resumed, whole = load_network(out), load_network(tmp_path / "through.npz")
    assert all(np.array_equal(resumed.params[k], v) for k, v in whole.params.items())
    assert resumed.metadata["training"]["steps"] == whole.metadata["training"]["steps"] == 40 * 16 * 8
    assert not checkpoint.exists()


def test_the_commands_train_evaluate_and_run_a_network(tmp_path):
    """train --algo ppo (with the distance fields, the destination head, a GAE lambda, a clip range, a value
    weight, a gradient norm, shaping and committed Stays), evaluate --method exact and --pairs on another grid's
    setting, experiment on the testbed."""
    out = tmp_path / "net.npz"
    python = [sys.executable, "-m"]
    done = subprocess.run(python + ["robotherd.train", "--algo", "ppo", "--agents", "10", "--exact", "--target",
                                    "any", "--envs", "16", "--rollout", "8", "--updates", "2", "--hidden", "8",
                                    "--fields", "--destinations", "--gae-lambda", "0.9", "--clip", "0.1",
                                    "--value-coef", "2", "--max-grad-norm", "3", "--shaping", "0.5",
                                    "--potential", "transport", "--commit-stays", "--out", str(out),
                                    "--curve", str(tmp_path / "c.csv"), "--plot", "--quiet"],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "c.png").stat().st_size > 1000 and out.is_file()
    assert load_network(out).config == NetworkConfig(8, 2, fields=True, destinations=True)
    training = load_network(out).metadata["training"]
    assert (training["gae_lambda"], training["clip"], training["value_coef"], training["max_grad_norm"],
            training["shaping"], training["potential"], training["commit_stays"]) == (0.9, 0.1, 2.0, 3.0, 0.5,
                                                                                      "transport", True)
    run = subprocess.run(python + ["robotherd.evaluate", "--policy", str(out), "--grid", "2x3", "--agents", "6",
                                   "--initial", "1,0,0,0,0,0", "--target", "0,0,0,0,0,1", "--method", "exact",
                                   "--json"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout.splitlines()[-1])["method"] == "exact"
    pairs = subprocess.run(python + ["robotherd.evaluate", "--policy", str(out), "--pairs", "3", "--json"],
                           capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert pairs.returncode == 0, pairs.stderr
    assert json.loads(pairs.stdout.splitlines()[-1])["pairs"] == 3
    table = subprocess.run(python + ["robotherd.evaluate", "--policy", "sarsa", "--grid", "3x3"],
                           capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert table.returncode == 2 and "a table keeps its own graph" in table.stderr
    walks = subprocess.run(python + ["robotherd.evaluate", "--policy", "sarsa", "--greedy-walks"],
                           capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert walks.returncode == 2 and "--greedy-walks is for a network leader; sarsa" in walks.stderr
    trapped = {}
    for flags in ([], ["--greedy-walks"]):  # the shipped 3x3 network has cycles of moves at N = 4 (test_walks)
        run = subprocess.run(python + ["robotherd.evaluate", "--policy", "neural-3x3-n10", "--agents", "4", "--D", "4",
                                       "--initial", "4,0,0,0,0,0,0,0,0", "--target", "0,0,1,0,1,0,0,0,2", "--method",
                                       "exact", "--json", *flags], capture_output=True, text=True, cwd=ROOT,
                             timeout=300)
        assert run.returncode == 0, run.stderr
        trapped[bool(flags)] = json.loads(run.stdout.splitlines()[-1])["trapped_states"]
    assert trapped == {False: 0, True: 6}
    testbed = subprocess.run(python + ["robotherd.experiment", "--policy", str(out), "--grid", "2x2", "--robots", "6",
                                       "--initial", "6,0,0,0", "--target", "0,3,3,0", "--max-iterations", "3",
                                       "--no-video", "--json"], capture_output=True, text=True, cwd=ROOT,
                             timeout=300)
    assert testbed.returncode in (0, 1), testbed.stderr
    summary = json.loads(testbed.stdout.splitlines()[-1])
    assert summary["iterations"] == len(summary["history"]) and summary["collisions"] == 0
