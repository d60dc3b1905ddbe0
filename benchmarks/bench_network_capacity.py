"""Can the leader network represent a near-optimal leader? Fit it to the exact optimum, then judge it exactly.

Usage: .venv/bin/python benchmarks/bench_network_capacity.py [--grid 4x4] [--agents 6] [--tv 0.17] [--targets 3]
       [--seed 0] [--hidden 64] [--rounds 4] [--fields] [--epochs 4] [--compare NET[,NET...]]

A probe of the architecture, not a way to train a leader: its teacher knows the model, where the issue's networks
learn model-free (``train --algo ppo``). It separates the two reasons a trained network can fall short of the
optimum: the network cannot express a better leader, or the learner does not find it.

The targets are those ``python -m robotherd.evaluate --pairs all --targets T --seed S`` draws (D = N). For each,
value iteration (:func:`robotherd.judge.optimum.solve`) gives every non-terminal state ``s = (n, l)`` the optimal
expected iterations after each action, ``Q*(s, a)`` (:meth:`~robotherd.judge.optimum.OptimalSolution.costs`), and
its regret ``r(s, a) = Q*(s, a) - min_{a' in A_l} Q*(s, a')`` (iterations; ``A_l`` the network's mask). A fresh
network (:mod:`robotherd.learning.neural.network`, the shape given) is fitted to every state of every target,
weighted alike, by minimizing the expected regret of its policy,

    L(theta) = mean_s sum_{a in A_l} pi_theta(a | s) r(s, a),

with Adam (gradient norm clipped at 1, the step 2e-3 falling to 0 on a cosine over the epochs, minibatches of
2048 states). After each epoch it prints L, the greedy action's mean regret and the share of states whose greedy
action is not optimal. Then the fitted network and each ``--compare`` network (a trained network file or shipped
name, run in this setting) are evaluated exactly from every start of every target, as ``evaluate --method exact
--pairs all`` does: the mean over the pairs of ``E[min(T, 1000)] / E*[T]`` (the leader uniform), the mean
iterations, the least ``P(T <= 1000)`` over the pairs and the trapped states (count states and leader cells from
which the greedy leader never ends).
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bench_optimum_gap import add_setting_arguments, setting_task
from robotherd import cli
from robotherd.chain.task import HerdingTask
from robotherd.judge.exact import evaluate_starts
from robotherd.judge.optimum import CompositionSpace, solve, stay_transitions
from robotherd.judge.pairs import pair_task, sample_pairs
from robotherd.learning.neural.files import Network
from robotherd.learning.neural.network import GraphArrays, NetworkConfig, apply, init_params, observe
from robotherd.learning.policy import NeuralPolicy, load_policy

BATCH = 2048
"""States per Adam step."""
LEARNING_RATE = 2e-3
"""Adam's first step size."""


def main() -> None:
    parser = cli.ArgumentParser(description=__doc__.splitlines()[0])
    add_setting_arguments(parser, agents=6, tv=0.17)
    parser.add_argument("--targets", type=cli.positive_int, default=3, help="targets drawn with --seed")
    parser.add_argument("--seed", type=cli.non_negative_int, default=0, help="the seed that draws the targets")
    parser.add_argument("--hidden", type=cli.positive_int, default=64, help="the network's width H")
    parser.add_argument("--rounds", type=cli.positive_int, default=4, help="rounds of message passing")
    parser.add_argument("--fields", action="store_true", help="add the distance fields to the inputs")
    parser.add_argument("--epochs", type=cli.positive_int, default=4, help="passes over the states")
    parser.add_argument("--compare", default="", help="networks to judge beside it, comma-separated")
    args = parser.parse_args()
    try:
        compare = [load_policy(name) for name in args.compare.split(",") if name]
        for policy in compare:
            if not isinstance(policy, NeuralPolicy):
                raise ValueError(f"--compare {policy.path}: not a network")
        measure(args, compare)
    except ValueError as error:  # a setting over the solver's size, a bad network file, bad rates or TV
        parser.error(str(error))


def measure(args, compare: list[NeuralPolicy]) -> None:
    """Solve, fit, judge (module docstring)."""
    task = setting_task(args)
    n = args.agents
    starts, goals = sample_pairs(task, "all", seed=args.seed, targets=args.targets)
    graph = GraphArrays.of(task.graph)
    targets, columns = [], ([], [], [], [])
    for goal in np.unique(goals):
        begin = time.perf_counter()
        goal_task = pair_task(task, int(goal))
        solution = solve(goal_task)
        at = starts[goals == goal]
        targets.append((goal_task, at, solution.values[at].mean(axis=1)))
        for column, part in zip(columns, _regrets(goal_task, solution, graph, args.fields)):
            column.append(part)
        print(f"target {np.rint(goal_task.target_fractions * n).astype(int).tolist()} (robots): {at.size:,} starts, "
              f"optimum {targets[-1][2].mean():.4f} mean iterations; {time.perf_counter() - begin:.0f} s", flush=True)
    x, mask, leader, regret = (np.concatenate(column) for column in columns)
    config = NetworkConfig(hidden=args.hidden, rounds=args.rounds, fields=args.fields)
    params = fit(x, mask, leader, regret, config, graph, args.epochs, args.seed)
    # kept in memory: a network file records a model-free training (the fit is none)
    network = Network({k: np.asarray(v) for k, v in params.items()}, config, task, {"algorithm": "fitted"})
    # evaluate_starts per target, not robotherd.judge.pairs.evaluate_pairs, which would solve every optimum again
    # one set of Stay transitions for every target: they share the count states of N robots on the graph
    transitions = stay_transitions(CompositionSpace.build(n, task.n_vertices), task.rates)
    for name, policy in [("fitted", NeuralPolicy(network))] + [(str(p.path), p) for p in compare]:
        begin = time.perf_counter()
        policy = policy.in_setting(task.graph, n, args.beta, tv=args.tv, D=n)
        ratios, means, optima, success, trapped = [], [], [], [], 0
        for goal_task, at, optimum in targets:
            one = policy.for_target(goal_task.target_fractions)
            figures = evaluate_starts(one, one.task, cap=1000, transitions=transitions)
            mean = figures.means[at].mean(axis=1)
            ratios.append(mean / optimum)
            means.append(mean)
            optima.append(optimum)
            success.append(figures.success[at].mean(axis=1))
            trapped += int(figures.trapped.sum())
        ratios, means, optima, success = (np.concatenate(a) for a in (ratios, means, optima, success))
        print(f"{name}: mean ratio to the optimum {ratios.mean():.4f} (median {np.median(ratios):.4f}, worst "
              f"{ratios.max():.4f}); mean iterations {means.mean():.2f} against the optimum's {optima.mean():.2f} "
              f"over {ratios.size:,} pairs; least P(T <= 1000) {success.min():.6f}, {trapped} trapped states; "
              f"{time.perf_counter() - begin:.0f} s", flush=True)


def _regrets(task: HerdingTask, solution, graph: GraphArrays, fields: bool):
    """``(x, mask, leader, regret)`` of every non-terminal ``(n, l)`` of ``solution``: the network's inputs and
    mask, the leader, and ``r(s, a)`` (0 outside the mask)."""
    m = task.n_vertices
    live = np.flatnonzero(~solution.terminal)
    counts = np.repeat(solution.space.counts[live], m, axis=0)
    leader = np.tile(np.arange(m), live.size)
    target = np.broadcast_to(task.target_fractions[None, :], counts.shape)
    x, mask = observe(counts, leader, target, np.full(len(counts), task.n_agents), task.exact, float(task.mu), graph,
                      tv=task.tv, fields=fields)
    cost = solution.costs()[live].reshape(len(counts), -1)
    best = np.where(mask, cost, np.inf).min(axis=1, keepdims=True)
    return x, mask, leader.astype(np.int32), np.where(mask, cost - best, 0.0).astype(np.float32)


def fit(x, mask, leader, regret, config: NetworkConfig, graph: GraphArrays, epochs: int, seed: int) -> dict:
    """The parameters that minimize the expected regret (module docstring), printing each epoch's figures."""
    on_device = graph.to(jnp)
    steps = epochs * -(-len(x) // BATCH)  # the last minibatch of an epoch may be short
    optimizer = optax.chain(optax.clip_by_global_norm(1.0),
                            optax.adam(optax.cosine_decay_schedule(LEARNING_RATE, steps)))

    def loss(params, x, mask, leader, regret):
        logits, _ = apply(params, x, mask, leader, config, on_device, jnp)
        return (jax.nn.softmax(logits, axis=1) * regret).sum(axis=1).mean()

    @jax.jit
    def step(params, state, x, mask, leader, regret):
        value, grads = jax.value_and_grad(loss)(params, x, mask, leader, regret)
        updates, state = optimizer.update(grads, state, params)
        return optax.apply_updates(params, updates), state, value

    @jax.jit
    def greedy_regret(params, x, mask, leader, regret):
        logits, _ = apply(params, x, mask, leader, config, on_device, jnp)
        return jnp.take_along_axis(regret, jnp.argmax(logits, axis=1)[:, None], axis=1)[:, 0]

    params = init_params(jax.random.PRNGKey(seed), config)
    state = optimizer.init(params)
    rng = np.random.default_rng(seed)
    begin = time.perf_counter()
    for epoch in range(1, epochs + 1):
        order = rng.permutation(len(x))
        losses = []
        for first in range(0, len(x), BATCH):
            at = order[first:first + BATCH]
            params, state, value = step(params, state, x[at], mask[at], leader[at], regret[at])
            losses.append(value)  # read once an epoch: a float() here would wait for every step
        greedy = np.concatenate([np.asarray(greedy_regret(params, *(a[i:i + 8 * BATCH] for a in (x, mask, leader,
                                                                                                 regret))))
                                 for i in range(0, len(x), 8 * BATCH)])
        expected = float(jnp.mean(jnp.stack(losses)))
        print(f"epoch {epoch}/{epochs}: expected regret {expected:.4f}, greedy regret {greedy.mean():.4f} "
              f"iterations a state, greedy not optimal in {np.mean(greedy > 1e-9):.2%} of {len(x):,} states; "
              f"{time.perf_counter() - begin:.0f} s", flush=True)
    return params


if __name__ == "__main__":
    main()
