"""How far the heuristic leader is from the optimum where both are exact: what "<= 0.9x the heuristic" can ask.

Usage: .venv/bin/python benchmarks/bench_optimum_gap.py [--grid 4x4] [--agents 8] [--tv 0.125] [--beta 0.1]
       [--cap 3000] [--seed 0]

One target, drawn as ``python -m robotherd.evaluate --leader heuristic --pairs all --targets 1 --seed SEED`` draws
it (``robotherd.judge.pairs.sample_pairs``, D = N), and every start not already within the stop rule ``TV <= tv``,
the leader uniform. For each pair: the optimal expected iterations ``E*[T]`` (``robotherd.judge.optimum.solve``, value
iteration to a certified 1e-9) and the heuristic's exact ``E[min(T, c)]`` (``robotherd.judge.exact.evaluate_starts``,
cap ``c``). The heuristic's uncapped mean lies between that and the bound

    E_s[T] <= E_s[min(T, c)] + P_s(T > c) c / (1 - eps),      eps = max over all states (n, l) of P(T > c)

(every c iterations a run ends with probability at least 1 - eps, so no state expects more than c / (1 - eps)
iterations). Prints the means over the pairs and the interval that holds ``mean E*[T] / mean E[T]``, the best ratio
to the heuristic that any leader can reach on these pairs (the big-grid target compares the means so), with the
wall seconds of each part. The solve needs ``S M^2`` doubles (4x4 N=8: 7.8 M states, 1 GB, about 45 minutes of one
core).
"""

import time

import numpy as np

from robotherd import cli
from robotherd.chain.graph import grid
from robotherd.chain.task import HerdingTask
from robotherd.judge.exact import evaluate_starts
from robotherd.judge.optimum import check_solve_size, solve
from robotherd.judge.pairs import pair_task, sample_pairs
from robotherd.learning.heuristic import HeuristicLeader


def add_setting_arguments(parser, agents: int, tv: float) -> None:
    """The setting's flags, ``--grid``, ``--agents``, ``--tv`` and ``--beta``, with these defaults."""
    parser.add_argument("--grid", type=cli.grid_shape, default="4x4", help="the grid, ROWSxCOLS")
    parser.add_argument("--agents", type=cli.positive_int, default=agents, help="the swarm size N (D = N)")
    parser.add_argument("--tv", type=cli.positive_float, default=tv,
                        help="the stop rule: TV = 1/2 sum_v |S_v - T_v| <= TV")
    parser.add_argument("--beta", type=cli.positive_float, default=0.1, help="repulsion rate per edge")


def setting_task(args) -> HerdingTask:
    """The flags' setting at D = N, its start every robot at vertex 0 and its target uniform (the pairs replace
    both); ValueError where the optimum would not fit (:func:`robotherd.judge.optimum.check_solve_size`), before the
    compositions are built."""
    rows, cols = args.grid
    m, n = rows * cols, args.agents
    task = HerdingTask(grid(rows, cols), args.beta, n, (1.0,) + (0.0,) * (m - 1), (1 / m,) * m, D=n, tv=args.tv)
    check_solve_size(task)
    return task


def main() -> None:
    parser = cli.ArgumentParser(description=__doc__.splitlines()[0])
    add_setting_arguments(parser, agents=8, tv=0.125)
    parser.add_argument("--cap", type=cli.positive_int, default=3000, help="the heuristic's iteration cap c")
    parser.add_argument("--seed", type=cli.non_negative_int, default=0, help="the seed that draws the target")
    args = parser.parse_args()
    try:
        measure(args)
    except ValueError as error:  # a setting over the solver's or the heuristic table's size, bad rates or TV
        parser.error(str(error))


def measure(args) -> None:
    """Draw the target, then print the heuristic's figures, the optimum's and their ratio (module docstring)."""
    task = setting_task(args)
    rows, cols = args.grid
    n = args.agents
    starts, goals = sample_pairs(task, "all", seed=args.seed, targets=1)
    goal_task = pair_task(task, int(goals[0]))
    print(f"{rows}x{cols} N={n} TV<={args.tv:g} beta={args.beta:g}: target "
          f"{np.rint(goal_task.target_fractions * n).astype(int).tolist()} (robots), {starts.size:,} starts",
          flush=True)
    start = time.perf_counter()
    heuristic = HeuristicLeader(goal_task).table()
    figures = evaluate_starts(heuristic, heuristic.task, cap=args.cap)
    eps = float(1.0 - figures.success.min())
    capped = figures.means[starts].mean()
    bound = capped + (1.0 - figures.success[starts]).mean() * args.cap / (1.0 - eps)
    print(f"heuristic: mean E[min(T, {args.cap})] {capped:.4f}, mean E[T] <= {bound:.4f} (eps {eps:.3g}; "
          f"{int(figures.trapped.sum())} trapped states); {time.perf_counter() - start:.0f} s", flush=True)
    start = time.perf_counter()
    optimum = solve(goal_task).values[starts].mean()
    print(f"optimum: mean E*[T] {optimum:.4f}; {time.perf_counter() - start:.0f} s")
    print(f"the optimum over the heuristic (means over the pairs): in [{optimum / bound:.4f}, {optimum / capped:.4f}]")


if __name__ == "__main__":
    main()
