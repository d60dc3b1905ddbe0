"""Evaluate a policy with the paper's test protocol on the count core, compiled.

Each run starts from the task's initial counts with the leader at a uniformly random vertex and follows the
policy (greedy by default, ties broken at random; epsilon-greedy with ``epsilon > 0``), choosing among the
actions available at the leader's vertex (the paper's ``A_v``, :attr:`robotherd.graph.Graph.valid`) by the
trainer's own rule (:func:`robotherd.tabular.choose_action`), until the terminal set
(``MSE < mu`` or the exact target) or ``max_iterations``. The figures are over all runs, a run that did not
terminate counting as ``max_iterations`` (so its mean is a lower bound when ``success_rate < 1``); ``std`` is the
population standard deviation, ``p90`` numpy's linearly interpolated 90th percentile.

The state a policy sees is discretized with the policy's own D and the evaluated task's N, so a policy trained at
one N can be tried at another; the task's graph and D must match the table.

A goal-conditioned policy (``--target any`` in training) is evaluated for one target at a time: ``--target T``
(fractions, multiples of 1/D) with ``--initial F`` (fractions, whole at N) for one pair, or ``--pairs all | K``
for the ratio to the optimum over many start/target pairs (:mod:`robotherd.pairs`: mean, worst and quantiles).

Command line: ``python -m robotherd.evaluate --policy sarsa [--agents ...] [--json]`` (``--help`` for all).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numba
import numpy as np

from robotherd import cli
from robotherd.exact import evaluate_exact
from robotherd.optimal import solve
from robotherd.policy import Policy, load_policy
from robotherd.swarm import step_inplace
from robotherd.sampling import uniform_int
from robotherd.tabular import choose_action, n_choices, observe_counts, state_row, task_arrays
from robotherd.task import HerdingTask, counts_terminal

__all__ = ["EvaluationResult", "check_table_fits", "evaluate", "main"]

PROG = "python -m robotherd.evaluate"
MAX_RUNS = 10**8
_CHUNK_RUNS = 10_000  # runs per compiled call (the generator goes on from one to the next: the same draws)
"""Most test runs one evaluation may take (their iterations and outcomes are kept: 9 bytes a run)."""


@dataclass(frozen=True)
class EvaluationResult:
    """Iterations to termination over ``runs`` test runs.

    Attributes:
        mean, std, median, p90: of ``iterations`` (std with ddof=0).
        success_rate: fraction of runs that terminated within ``max_iterations``.
        runs: number of runs.
        iterations: ``(runs,)`` int64, iterations of each run (``max_iterations`` for a run that did not end).
        terminated: ``(runs,)`` bool.
        seconds: wall time of the compiled evaluation (s).
    """

    mean: float
    std: float
    median: float
    p90: float
    success_rate: float
    runs: int
    iterations: np.ndarray = field(repr=False)
    terminated: np.ndarray = field(repr=False)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        """The summary figures as a JSON-ready dict (no arrays)."""
        return {"mean": self.mean, "std": self.std, "median": self.median, "p90": self.p90,
                "success_rate": self.success_rate, "runs": self.runs}


@numba.njit(cache=True)
def _evaluate_kernel(q, epsilon, mask_noops, runs, max_iterations, task, rng, iterations, terminated):
    m = task.initial.shape[0]
    counts = np.empty(m, dtype=np.int64)
    levels = np.empty(m, dtype=np.int64)
    D, n, level_table, sq_table, target_fractions = task.D, task.n, task.level_table, task.sq_table, \
        task.target_fractions
    for r in range(runs):
        counts[:] = task.initial
        leader = uniform_int(m, rng)
        sq = observe_counts(counts, n, D, level_table, sq_table, target_fractions, levels)
        done = counts_terminal(counts, sq, task.exact, task.target_counts, task.mu)
        k = 0
        while not done and k < max_iterations:
            s = state_row(levels, leader, D, task.row_dense, task.row_table, task.row_starts, task.row_lookup,
                          task.row_first_sum, task.unseen)
            a = choose_action(q, s, task.options, leader,
                              n_choices(task.n_options, leader, mask_noops, counts[leader] == 0), epsilon, rng)
            leader = step_inplace(counts, leader, a, task.move, task.stay, task.repulsion, rng)
            k += 1
            if a == task.stay:
                sq = observe_counts(counts, n, D, level_table, sq_table, target_fractions, levels)
                done = counts_terminal(counts, sq, task.exact, task.target_counts, task.mu)
        iterations[r] = k
        terminated[r] = done


def check_table_fits(policy: Policy, task: HerdingTask) -> None:
    """Raise ``ValueError`` unless ``policy``'s table can be read on ``task``: the same graph and D, and one
    target (a goal-conditioned policy's table for a target is :meth:`Policy.for_target`)."""
    if policy.goal_conditioned:
        raise ValueError("the policy is goal-conditioned: evaluate its table for one target (Policy.for_target, "
                         "--target on the command line)")
    if task.graph != policy.task.graph:
        raise ValueError(f"the task's graph {task.graph!r} is not the policy's {policy.task.graph!r}")
    if task.D != policy.task.D:
        raise ValueError(f"the task's D={task.D} is not the policy's D={policy.task.D}; the table is indexed by D")


def evaluate(policy: Policy | str, task: HerdingTask | None = None, runs: int = 1000, max_iterations: int = 1000,
             seed: int = 0, epsilon: float = 0.0,
             progress: Callable[[int], object] | None = None) -> EvaluationResult:
    """Run the test protocol (module docstring) and summarize it.

    Args:
        policy: a :class:`Policy`, or a name or path for :func:`load_policy`.
        task: the task to test on (default the policy's own); its graph and D must match the policy's.
        runs: number of test runs (>= 1).
        max_iterations: iterations per run at most (>= 1).
        seed: seed of the PCG64 generator behind the leader starts, ties, exploration and repulsion.
        epsilon: exploration probability in [0, 1] (0: greedy).
        progress: called with the number of runs just finished after each chunk of runs (it does not change the
            draws).
    """
    if not isinstance(policy, Policy):
        policy = load_policy(policy)
    task = policy.task if task is None else task
    check_table_fits(policy, task)
    for name, value in (("runs", runs), ("max_iterations", max_iterations)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} is {value!r}; it must be an integer >= 1")
    if runs > MAX_RUNS:
        raise ValueError(f"runs is {runs}, over the limit of {MAX_RUNS:.0e} ({9 * runs / 2**30:.3g} GiB of results "
                         f"at 9 bytes a run)")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed is {seed!r}; it must be an integer >= 0")
    if not 0 <= epsilon <= 1:
        raise ValueError(f"epsilon is {epsilon!r}; it must be in [0, 1]")
    rng = np.random.default_rng(seed)
    iterations = np.zeros(runs, dtype=np.int64)
    terminated = np.zeros(runs, dtype=np.bool_)
    start = time.perf_counter()
    arrays = task_arrays(task, index=policy.index)
    for first in range(0, runs, _CHUNK_RUNS):  # back in Python between chunks, where a Ctrl-C is seen
        last = min(first + _CHUNK_RUNS, runs)
        _evaluate_kernel(policy.flat, float(epsilon), policy.mask_noops, last - first, int(max_iterations), arrays, rng,
                         iterations[first:last], terminated[first:last])
        if progress is not None:
            progress(last - first)
    seconds = time.perf_counter() - start
    return EvaluationResult(
        mean=float(iterations.mean()), std=float(iterations.std()), median=float(np.median(iterations)),
        p90=float(np.percentile(iterations, 90)), success_rate=float(terminated.mean()), runs=int(runs),
        iterations=iterations, terminated=terminated, seconds=seconds,
    )


def _parser() -> cli.ArgumentParser:
    parser = cli.ArgumentParser(
        prog=PROG,
        description="Test a herding policy the paper's way: runs from the initial distribution with a uniformly "
                    "random leader start, greedy actions (ties at random), until the terminal set or the "
                    "iteration cap. Task settings default to the policy's own metadata.",
        epilog="Figures are over all runs; a run that did not terminate counts as --max-iterations. "
               "Bad values exit with status 2.",
    )
    parser.add_argument("--policy", required=True, metavar="NAME|PATH",
                        help="a shipped policy name (sarsa, qlearning, sarsa-paper-n100-d10, ...) or a .npz file")
    parser.add_argument("--agents", type=cli.positive_int, metavar="N", help="number of followers N "
                        "(default: the policy's)")
    parser.add_argument("--beta", type=cli.positive_float, help="repulsion rate per edge (default: the policy's)")
    parser.add_argument("--D", type=cli.positive_int, help="discretization levels; must be the policy's")
    target = parser.add_mutually_exclusive_group()
    target.add_argument("--mu", type=cli.positive_float, help="terminate when MSE < MU (default: the policy's)")
    target.add_argument("--exact", action="store_true", help="terminate on the exact target counts N*T")
    parser.add_argument("--initial", type=cli.fraction_list, metavar="F0,F1,...",
                        help="start fractions per vertex, whole at N (default: the policy's)")
    parser.add_argument("--target", type=cli.fraction_list, metavar="T0,T1,...",
                        help="target fractions per vertex: any multiple of 1/D for a goal-conditioned policy "
                             "(required there unless --pairs), else only the policy's own")
    parser.add_argument("--pairs", type=_pairs, metavar="all|K",
                        help="goal-conditioned policies: evaluate every start/target pair (all) or K pairs drawn "
                             "with --seed, against the optimum of each target; prints the mean, worst and "
                             "quantiles of the ratio (--method exact: one exact evaluation per target)")
    parser.add_argument("--targets", type=cli.positive_int, metavar="T",
                        help="with --pairs: keep to T targets drawn with --seed (all their starts with --pairs "
                             "all: one optimum and one exact evaluation per target, the cheap sample at N=100)")
    parser.add_argument("--runs", type=cli.positive_int, default=1000, help="number of test runs")
    parser.add_argument("--max-iterations", type=cli.positive_int, default=1000, help="iteration cap per run")
    parser.add_argument("--seed", type=cli.non_negative_int, default=0, help="seed of the test runs")
    parser.add_argument("--epsilon", type=cli.probability, default=0.0,
                        help="exploration probability (0: greedy)")
    parser.add_argument("--strict", action="store_true", help=cli.STRICT_HELP)
    parser.add_argument("--method", choices=("montecarlo", "exact"),
                        help="montecarlo: --runs sampled runs; exact: the absorbing chain over (counts, leader) "
                             "solved for E[min(T, cap)] and P(T <= cap), ties split evenly, no noise "
                             "(robotherd.exact; count states must fit in memory: the 2x2 grid to N=100 and beyond); "
                             "default montecarlo, exact with --pairs")
    parser.add_argument("--optimum", action="store_true",
                        help="also solve the optimal leader for the task (robotherd.optimal) and print the ratio")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object last: {mean, std, median, p90, success_rate, runs, method, "
                             "stuck_states} (montecarlo) or {mean, success_rate, method, cap, trapped_states, "
                             "reachable_states, seconds} (exact), with optimum and ratio under --optimum")
    return parser


def _pairs(text: str) -> int | str:
    """``all`` or a positive integer."""
    return "all" if text.strip().lower() == "all" else cli.positive_int(text)


def _main_pairs(args, policy: Policy) -> int:
    """``--pairs``: the pairs evaluation of a goal-conditioned policy on its own task (:mod:`robotherd.pairs`)."""
    from robotherd.pairs import evaluate_pairs, summary_line  # builds on this module

    for flag in ("initial", "target", "agents", "beta", "D", "mu"):
        if getattr(args, flag) is not None:
            raise ValueError(f"--pairs evaluates the policy's own task over its start/target pairs; leave out "
                             f"--{flag.replace('_', '-')}")
    if args.exact or args.optimum or args.epsilon > 0:
        raise ValueError("--pairs evaluates the greedy policy on its own task against the optimum of each target; "
                         "leave out --exact, --optimum and --epsilon")
    if not policy.goal_conditioned:
        raise ValueError(f"--pairs needs a goal-conditioned policy (trained with --target any); {args.policy!r} has "
                         f"one target")
    task = policy.task
    with cli.progress(unit="target", desc="targets", disable=False) as bar:
        result = evaluate_pairs(policy, args.pairs, seed=args.seed, method=args.method, cap=args.max_iterations,
                                runs=args.runs, progress=bar.update, targets=args.targets)
    figures = result.summary(task.D)
    end = "exact targets" if task.exact else f"MSE < {task.mu:g}"
    print(f"{policy.path or policy}: goal-conditioned {policy.algorithm}, N={task.n_agents}, beta={task.beta}, "
          f"D={task.D}, {end}")
    print(summary_line(figures))
    if args.json:
        print(json.dumps(figures))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    policy = load_policy(args.policy)
    if args.targets is not None and args.pairs is None:
        raise ValueError("--targets chooses the targets of --pairs: give --pairs all or --pairs K too")
    if args.pairs is not None:
        args.method = args.method or "exact"
        return _main_pairs(args, policy)
    args.method = args.method or "montecarlo"
    if args.target is not None:
        policy = policy.for_target(args.target)
    elif policy.goal_conditioned:
        raise ValueError(f"{args.policy!r} is goal-conditioned: give --target T0,T1,... (fractions, multiples of "
                         f"1/{policy.task.D}) or --pairs")
    base = policy.task
    changes = {}
    if args.agents is not None:
        changes["n_agents"] = args.agents
    if args.beta is not None:
        changes["beta"] = args.beta
    if args.D is not None:
        changes["D"] = args.D
    if args.mu is not None:
        changes.update(mu=args.mu, exact=False)
    if args.exact:
        changes["exact"] = True
    if args.initial is not None:
        changes["initial"] = tuple(args.initial)
    task = HerdingTask(base.graph, changes.get("beta", base.beta), changes.get("n_agents", base.n_agents),
                       changes.get("initial", base.initial), base.target, changes.get("D", base.D),
                       changes.get("mu", base.mu),
                       changes.get("exact", base.exact)) if changes else base
    check_table_fits(policy, task)  # an error before a warning
    cli.check_task(PROG, policy, task, args.strict)
    end = f"exact target {np.round(task.target_fractions * task.n_agents).astype(int).tolist()}" if task.exact \
        else f"MSE < {task.mu:g}"
    header = (f"{policy.path or policy}: {policy.algorithm}, N={task.n_agents}, beta={task.beta}, D={task.D}, {end}"
              f", from {task.initial_counts.tolist()}")
    if args.method == "exact":
        if args.epsilon > 0:
            raise ValueError(f"--epsilon is {args.epsilon:g}; --method exact evaluates the greedy policy (epsilon 0)")
        exact = evaluate_exact(policy, task, cap=args.max_iterations)
        figures = exact.to_dict()
        print(header)
        print(f"exact ({exact.seconds:.2f} s, {exact.pushes} steps pushed): E[min(T, {exact.cap})] = "
              f"{exact.mean:.4f} iterations, P(T <= {exact.cap}) = {exact.success_rate:.10f}; trapped: "
              f"{exact.trapped_states} of {exact.reachable_states} reachable states")
    else:
        with cli.progress(total=args.runs, unit="runs", desc="test runs",
                          disable=args.runs <= _CHUNK_RUNS) as bar:  # a bar only where it takes a while
            result = evaluate(policy, task, runs=args.runs, max_iterations=args.max_iterations, seed=args.seed,
                              epsilon=args.epsilon, progress=bar.update)
        figures = result.to_dict() | {"method": "montecarlo", "stuck_states": policy.stuck_states(task)}
        print(header)
        print(f"{result.runs} runs ({result.seconds:.3f} s): mean {result.mean:.2f} iterations, std "
              f"{result.std:.2f}, median {result.median:g}, p90 {result.p90:g}, success "
              f"{100 * result.success_rate:.1f}%; {figures['stuck_states']} states where the greedy policy never "
              f"changes the counts")
    if args.optimum:
        optimum = solve(task).expected_iterations
        figures |= {"optimum": optimum, "ratio": figures["mean"] / optimum}
        print(f"optimum {optimum:.4f} iterations; ratio {figures['ratio']:.4f}")
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main, PROG))
