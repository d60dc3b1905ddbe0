"""The heuristic leader's Monte Carlo figures on grids where the optimum does not fit (the yardstick of issue 20).

Usage: .venv/bin/python benchmarks/bench_heuristic.py [--settings 4x4:20,6x6:100,8x8:1000] [--targets 3]
       [--runs 1000] [--tv 0.1] [--beta 0.1] [--max-iterations 20000] [--seed 0]

Per setting ``RxC:N``, ``--targets`` start/target pairs are drawn with ``numpy.random.default_rng(seed)``: the target
then the start, each a composition of N over the R*C cells uniform among all of them (stars and bars: M-1 bars
among N+M-1 places, ``rng.choice(N + M - 1, M - 1, replace=False)``), a start already within the stop rule drawn
again. Each pair is run ``--runs`` times by the test protocol (the leader uniform; ``robotherd.judge.montecarlo``,
seed ``seed + pair``), stopping at ``TV = 1/2 sum_v |S_v - T_v| <= tv`` or the cap. Prints per pair the success
rate, the mean iterations with its 95% interval (1.96 std / sqrt(runs)), the median and the p90, the start and the
target (robot counts, to rerun any pair with ``python -m robotherd.evaluate --leader heuristic --grid RxC --agents N
--tv TV --initial ... --target ...`` as fractions), and the wall time.
"""

import argparse
import time

import numpy as np

from robotherd import cli
from robotherd.chain.graph import grid
from robotherd.chain.task import HerdingTask
from robotherd.judge.montecarlo import evaluate
from robotherd.learning.heuristic import HeuristicLeader


def composition(rng: np.random.Generator, n: int, m: int) -> np.ndarray:
    """A composition of ``n`` into ``m`` parts, uniform among all ``C(n+m-1, m-1)`` (stars and bars)."""
    bars = np.sort(rng.choice(n + m - 1, m - 1, replace=False))
    return np.diff(np.concatenate([[-1], bars, [n + m - 1]])) - 1


def pairs(rows: int, cols: int, n: int, count: int, tv: float, beta: float, seed: int) -> list[HerdingTask]:
    """The ``count`` seeded tasks of one setting (module docstring)."""
    rng = np.random.default_rng(seed)
    m = rows * cols
    tasks = []
    while len(tasks) < count:
        target = composition(rng, n, m) / n
        while True:
            start = composition(rng, n, m) / n
            task = HerdingTask(grid(rows, cols), beta, n, tuple(start), tuple(target), tv=tv)
            if not task.is_terminal(task.initial_counts):
                break
        tasks.append(task)
    return tasks


def add_setting_arguments(parser: argparse.ArgumentParser) -> None:
    """The settings and runs of the big-grid benchmarks (this one and ``bench_big_grids.py``)."""
    parser.add_argument("--settings", type=cli.grid_settings, default="4x4:20,6x6:100,8x8:1000",
                        help="the settings, RxC:N comma-separated: grid and swarm size")
    parser.add_argument("--targets", type=cli.positive_int, default=3, help="seeded start/target pairs per setting")
    parser.add_argument("--runs", type=cli.positive_int, default=1000, help="test runs per pair and leader")
    parser.add_argument("--tv", type=cli.positive_float, default=0.1,
                        help="the stop rule: TV = 1/2 sum_v |S_v - T_v| <= TV, in (0, 1)")
    parser.add_argument("--beta", type=cli.positive_float, default=0.1, help="repulsion rate per edge")
    parser.add_argument("--max-iterations", type=cli.positive_int, default=20_000,
                        help="iteration cap per run (a run that did not end counts as the cap)")
    parser.add_argument("--seed", type=cli.non_negative_int, default=0, help="seed of the pairs and the runs")


def main() -> None:
    parser = cli.ArgumentParser(description=__doc__.splitlines()[0])
    add_setting_arguments(parser)
    args = parser.parse_args()
    for (rows, cols), n in args.settings:
        for i, task in enumerate(pairs(rows, cols, n, args.targets, args.tv, args.beta, args.seed)):
            start = time.perf_counter()
            result = evaluate(HeuristicLeader(task), task, runs=args.runs, max_iterations=args.max_iterations,
                              seed=args.seed + i)
            half = 1.96 * result.std / np.sqrt(result.runs)
            target = np.rint(task.target_fractions * task.n_agents).astype(int).tolist()
            print(f"{rows}x{cols} N={n} TV<={args.tv:g} pair {i}: success {100 * result.success_rate:.1f}%, mean "
                  f"{result.mean:.1f} +- {half:.1f} iterations (95%), median {result.median:g}, p90 {result.p90:g}; "
                  f"start {task.initial_counts.tolist()} target {target}; {time.perf_counter() - start:.1f} s",
                  flush=True)


if __name__ == "__main__":
    main()
