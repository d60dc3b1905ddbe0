"""What the networks' discount costs: the gamma-discounted optimal leader, judged by its mean iterations.

Usage: .venv/bin/python benchmarks/bench_discount.py [--grid 3x3] [--agents 10] [--tv 0.1] [--beta 0.1]
       [--seed 0] [--gammas 0.99,0.995,0.999] [--cap 3000]

PPO trains a network for the discounted return, ``-(1 - gamma^T) / (1 - gamma)`` for a run of T iterations, while
the networks are judged by E[T]. Where the optimum fits, this measures what that difference alone costs. For each
gamma the discounted optimum is found by value iteration over every count state ``n`` and leader vertex ``l``
(a walk of ``d(l, u)`` moves to ``u`` costs ``(1 - gamma^d) / (1 - gamma)`` iterations, discounted as they come)::

    W_g(n, u) = 1 + gamma (P_u V_g(., u))(n),
    V_g(n, l) = min_u [(1 - gamma^d(l, u)) / (1 - gamma) + gamma^d(l, u) W_g(n, u)],   0 on terminal states,

(``P_u`` the Stay at ``u``, :class:`robotherd.judge.optimum.StayTransitions`) until no value changes by more than
1e-7. Its greedy leader (``Q(n, l, a)`` minus the discounted iterations to go after ``a``: ``1 + gamma V_g(n,
move(l, a))`` for a move, ``W_g(n, l)`` for Stay) is judged exactly by its ``E[min(T, cap)]``
(:func:`robotherd.judge.exact.evaluate_starts`). The target and the starts are ``bench_optimum_gap.py``'s: one
seeded target, every start not already within the stop rule, the leader uniform. Prints the optimum's mean
iterations over the starts (:func:`robotherd.judge.optimum.solve`), then for each gamma the discounted leader's
mean, its ratio to the optimum and its least P(T <= cap). A ratio near 1 says the discount the networks train
with is not what keeps them above the optimum.
"""

import argparse
import time

import numpy as np

from bench_optimum_gap import add_setting_arguments, setting_task
from robotherd import cli
from robotherd.judge.exact import evaluate_starts
from robotherd.judge.optimum import OptimalSolution, cost_table, solve, stay_transitions
from robotherd.judge.pairs import pair_task, sample_pairs
from robotherd.learning.policy import Policy

SWEEPS = 100_000
"""Value-iteration sweeps at most per gamma."""


def discounted_leader(optimum: OptimalSolution, gamma: float) -> tuple[Policy, int]:
    """``(leader, sweeps)``: the greedy leader of the gamma-discounted optimum (module docstring) on
    ``optimum``'s task and count states."""
    task, space = optimum.task, optimum.space
    graph = task.graph
    transitions = stay_transitions(space, task.rates)
    discount = gamma ** graph.shortest_paths[0]  # (M, M): gamma^d(l, u)
    walk = (1.0 - discount) / (1.0 - gamma)
    values = np.zeros((space.size, graph.n_vertices))
    stay = np.empty_like(values)
    for sweep in range(1, SWEEPS + 1):
        for u in range(graph.n_vertices):
            stay[:, u] = 1.0 + gamma * transitions.apply(u, values[:, u])
        new = (walk[None] + discount[None] * stay[:, None, :]).min(axis=2)
        new[optimum.terminal] = 0.0
        change = float(np.abs(new - values).max())
        values = new
        if change < 1e-7:
            break
    else:
        raise ValueError(f"gamma={gamma}: value iteration still moved by {change:.3g} after {SWEEPS} sweeps")
    costs = 1.0 + gamma * values[:, graph.move]
    costs[:, :, graph.stay] = stay
    costs[optimum.terminal] = 0.0
    return Policy(*cost_table(task, costs)), sweep


def _gammas(text: str) -> list[float]:
    """Comma-separated discounts, each a number in (0, 1)."""
    try:
        gammas = [float(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None
    bad = [g for g in gammas if not 0 < g < 1]
    if bad:
        raise argparse.ArgumentTypeError(f"{bad[0]:g} is not in (0, 1)")
    return gammas


def main() -> None:
    parser = cli.ArgumentParser(description=__doc__.splitlines()[0])
    add_setting_arguments(parser, agents=10, tv=0.1)
    parser.set_defaults(grid=(3, 3))
    parser.add_argument("--gammas", type=_gammas, default="0.99,0.995,0.999",
                        help="the discounts, comma-separated, each in (0, 1)")
    parser.add_argument("--cap", type=cli.positive_int, default=3000, help="the iteration cap of the exact means")
    parser.add_argument("--seed", type=cli.non_negative_int, default=0, help="the seed that draws the target")
    args = parser.parse_args()
    try:
        task = setting_task(args)
    except ValueError as error:  # a setting over the solver's size, bad rates or TV
        parser.error(str(error))
    starts, goals = sample_pairs(task, "all", seed=args.seed, targets=1)
    goal_task = pair_task(task, int(goals[0]))
    rows, cols = args.grid
    print(f"{rows}x{cols} N={args.agents} TV<={args.tv:g} beta={args.beta:g}: target "
          f"{np.rint(goal_task.target_fractions * args.agents).astype(int).tolist()} (robots), {starts.size:,} "
          f"starts", flush=True)
    start = time.perf_counter()
    optimum = solve(goal_task)
    best = float(optimum.values[starts].mean())
    print(f"optimum of E[T]: mean {best:.4f}; {time.perf_counter() - start:.0f} s", flush=True)
    for gamma in args.gammas:
        start = time.perf_counter()
        leader, sweeps = discounted_leader(optimum, gamma)
        figures = evaluate_starts(leader, leader.task, cap=args.cap)
        mean = float(figures.means[starts].mean())
        print(f"gamma {gamma:g}: the discounted optimum's E[min(T, {args.cap})] mean {mean:.4f}, "
              f"{mean / best:.4f}x the optimum, least P(T <= {args.cap}) {figures.success[starts].min():.6f} "
              f"({sweeps} sweeps, {time.perf_counter() - start:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
