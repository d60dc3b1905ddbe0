"""Network leaders against the heuristic on grids where the optimum does not fit (issue 20's big-grid and transfer rows).

Usage: .venv/bin/python benchmarks/bench_big_grids.py --networks neural-mixed-tv[,neural-6x6-n100]
       [--settings 4x4:20,6x6:100,8x8:1000] [--targets 3] [--runs 1000] [--tv 0.1] [--beta 0.1]
       [--max-iterations 20000] [--seed 0] [--temperature 0] [--ensemble]

The pairs are bench_heuristic.py's (``pairs``: per setting ``RxC:N``, ``--targets`` seeded start/target pairs, each a
uniform composition of N, the stop rule ``TV = 1/2 sum_v |S_v - T_v| <= tv``). Every pair is run ``--runs`` times by
the heuristic (``robotherd.judge.montecarlo.evaluate``, compiled, seed ``seed + pair``) and by every network
(``robotherd.learning.neural.rollouts.network_rollouts``, batched in JAX, seed ``seed + pair``; its actions drawn
from ``softmax(logit / temperature)``, 1 the policy PPO trained, 0 greedy with its walks planned,
``robotherd.learning.neural.walks``), the
leader uniform, at most ``--max-iterations`` iterations (a run that did not end counts as the cap). The two engines draw from
different generators (numpy's PCG64, JAX's threefry), so the runs are independent samples, not common random
numbers: the ratio's interval is the delta method's on ``log(mean_net / mean_heur)``, ``exp(+-1.96 sqrt(s_n^2 /
(R m_n^2) + s_h^2 / (R m_h^2)))``. Per setting the figure pools its pairs (equal weights: the mean of the pair
means, its variance the mean of the pair variances over P R).

With ``--ensemble`` the networks are judged as one leader, the mean of their logits (an ensemble:
``robotherd.learning.neural.rollouts``), named by their names joined with ``+``.

Prints per pair and per setting: success rates, mean iterations (95% intervals), the ratio with its 95% interval,
and the wall seconds of each.
"""

from __future__ import annotations

import time

import numpy as np

from bench_heuristic import add_setting_arguments, pairs
from robotherd import cli
from robotherd.judge.montecarlo import evaluate
from robotherd.learning.heuristic import HeuristicLeader
from robotherd.learning.neural.rollouts import network_rollouts
from robotherd.learning.policy import NeuralPolicy, load_policy


def ratio_interval(net: tuple[float, float, int], heur: tuple[float, float, int]) -> tuple[float, float, float]:
    """``(ratio, low, high)`` of two independent means, each ``(mean, std, runs)`` (module docstring)."""
    (m_n, s_n, r_n), (m_h, s_h, r_h) = net, heur
    ratio = m_n / m_h
    half = 1.96 * np.sqrt(s_n ** 2 / (r_n * m_n ** 2) + s_h ** 2 / (r_h * m_h ** 2))
    return ratio, ratio * np.exp(-half), ratio * np.exp(half)


def _summary(iterations: list[np.ndarray]) -> tuple[float, float, int]:
    """``(mean, std, runs)`` pooled over pairs with equal weights: the std is that of one run of the pooled mean."""
    means = np.array([it.mean() for it in iterations])
    variances = np.array([it.var() for it in iterations])
    return float(means.mean()), float(np.sqrt(variances.mean())), len(iterations) * iterations[0].size


def main() -> None:
    parser = cli.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", required=True, help="network names or paths, comma-separated")
    add_setting_arguments(parser)
    parser.add_argument("--temperature", type=cli.non_negative_float, default=0.0,
                        help="the networks' actions: 0 greedy, its walks planned (the default), tau > 0 sampled "
                             "from softmax(logit / tau)")
    parser.add_argument("--ensemble", action="store_true",
                        help="judge the networks as one leader, the mean of their logits, instead of each alone")
    args = parser.parse_args()
    networks = {}
    for name in args.networks.split(","):
        try:
            policy = load_policy(name)
        except ValueError as error:  # a missing or unreadable file
            parser.error(f"--networks: {error}")
        if not isinstance(policy, NeuralPolicy):
            parser.error(f"--networks: {name!r} is a table, not a network file")
        networks[name] = policy.network
    if args.ensemble:
        networks = {"+".join(networks): list(networks.values())}
    for (rows, cols), n in args.settings:
        label = f"{rows}x{cols} N={n} TV<={args.tv:g}"
        runs = {"heuristic": []} | {name: [] for name in networks}
        ended = {name: [] for name in runs}
        for i, task in enumerate(pairs(rows, cols, n, args.targets, args.tv, args.beta, args.seed)):
            start = time.perf_counter()
            result = evaluate(HeuristicLeader(task), task, runs=args.runs, max_iterations=args.max_iterations,
                              seed=args.seed + i)
            outcomes = {"heuristic": (result.iterations, result.terminated, time.perf_counter() - start)}
            for name, network in networks.items():
                start = time.perf_counter()
                members = [n.with_task(task) for n in network] if args.ensemble else network.with_task(task)
                iterations, terminated = network_rollouts(members, task, args.runs,
                                                          args.max_iterations, args.seed + i,
                                                          args.temperature)
                outcomes[name] = (iterations, terminated, time.perf_counter() - start)
            heur = outcomes["heuristic"][0]
            for name, (iterations, terminated, seconds) in outcomes.items():
                runs[name].append(iterations)
                ended[name].append(terminated)
                ratio = "" if name == "heuristic" else \
                    ", ratio {:.3f} [{:.3f}, {:.3f}]".format(*ratio_interval(
                        (iterations.mean(), iterations.std(), iterations.size), (heur.mean(), heur.std(), heur.size)))
                print(f"{label} pair {i} {name}: success {100 * terminated.mean():.1f}%, mean {iterations.mean():.1f}"
                      f" +- {1.96 * iterations.std() / np.sqrt(iterations.size):.1f}{ratio}; {seconds:.1f} s",
                      flush=True)
        heur = _summary(runs["heuristic"])
        for name in runs:
            pooled = _summary(runs[name])
            ratio = "" if name == "heuristic" else ", ratio {:.3f} [{:.3f}, {:.3f}] (95%)".format(
                *ratio_interval(pooled, heur))
            print(f"{label} all {args.targets} pairs {name}: success {100 * np.concatenate(ended[name]).mean():.1f}%,"
                  f" mean {pooled[0]:.1f} +- {1.96 * pooled[1] / np.sqrt(pooled[2]):.1f}{ratio}", flush=True)


if __name__ == "__main__":
    main()
