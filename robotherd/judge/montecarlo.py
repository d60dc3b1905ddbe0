"""Evaluate a policy with the paper's test protocol on the count core, compiled.

Each run starts from the task's initial counts with the leader at a uniformly random vertex and follows the
policy (greedy by default, ties broken at random; epsilon-greedy with ``epsilon > 0``), choosing among the
actions available at the leader's vertex (the paper's ``A_v``, :attr:`robotherd.chain.graph.Graph.valid`) by the
trainer's own rule (:func:`robotherd.learning.tabular.kernels.choose_action`), until the terminal set
(``MSE < mu`` or the exact target) or ``max_iterations``. The figures are over all runs, a run that did not
terminate counting as ``max_iterations`` (so its mean is a lower bound when ``success_rate < 1``); ``std`` is the
population standard deviation, ``p90`` numpy's linearly interpolated 90th percentile.

The state a policy sees is discretized with the policy's own D and the evaluated task's N, so a policy trained at
one N can be tried at another; the task's graph and D must match the table.

A goal-conditioned policy (``--target any`` in training) is evaluated for one target at a time: ``--target T``
(fractions, multiples of 1/D) with ``--initial F`` (fractions, whole at N) for one pair, or ``--pairs all | K``
for the ratio to the optimum over many start/target pairs (:mod:`robotherd.judge.pairs`: mean, worst and quantiles).

Command line: ``python -m robotherd.evaluate --policy sarsa [--agents ...] [--json]`` (``--help`` for all).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np

from robotherd.chain.sampling import uniform_int
from robotherd.chain.swarm import step_inplace
from robotherd.chain.task import HerdingTask, counts_terminal
from robotherd.learning.heuristic import HeuristicLeader, rollouts
from robotherd.learning.policy import Policy, load_policy
from robotherd.learning.tabular.index import observe_counts, state_row, task_arrays
from robotherd.learning.tabular.kernels import choose_action, n_choices

__all__ = ["EvaluationResult", "check_runs", "check_table_fits", "evaluate"]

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

    @classmethod
    def of(cls, iterations: np.ndarray, terminated: np.ndarray, seconds: float) -> EvaluationResult:
        """The summary of the runs' ``iterations`` (``max_iterations`` for a run that did not end) and
        ``terminated`` flags, both ``(runs,)``."""
        iterations = np.asarray(iterations, dtype=np.int64)
        terminated = np.asarray(terminated, dtype=np.bool_)
        return cls(mean=float(iterations.mean()), std=float(iterations.std()), median=float(np.median(iterations)),
                   p90=float(np.percentile(iterations, 90)), success_rate=float(terminated.mean()),
                   runs=int(iterations.size), iterations=iterations, terminated=terminated, seconds=seconds)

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
        done = counts_terminal(counts, n, target_fractions, sq, task.exact, task.target_counts, task.mu, task.tv)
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
                done = counts_terminal(counts, n, target_fractions, sq, task.exact, task.target_counts, task.mu,
                                       task.tv)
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


def check_runs(runs: int, what: str = "runs") -> None:
    """Raise ``ValueError`` if ``runs`` test runs are over :data:`MAX_RUNS` (their results are kept: 9 bytes a run),
    before anything is allocated; ``what`` names the value in the message (an option on the command line)."""
    if runs > MAX_RUNS:
        raise ValueError(f"{what} is {runs}, over the limit of {MAX_RUNS:.0e} ({9 * runs / 2**30:.3g} GiB of results "
                         f"at 9 bytes a run)")


def evaluate(policy: Policy | HeuristicLeader | str, task: HerdingTask | None = None, runs: int = 1000,
             max_iterations: int = 1000,
             seed: int = 0, epsilon: float = 0.0,
             progress: Callable[[int], object] | None = None) -> EvaluationResult:
    """Run the test protocol (module docstring) and summarize it.

    Args:
        policy: a :class:`Policy`, or a name or path for :func:`load_policy`, or a
            :class:`robotherd.learning.heuristic.HeuristicLeader` (its compiled runs, :func:`rollouts`: any N,
            graph and target of its graph and rates; greedy only).
        task: the task to test on (default the policy's own); its graph and D must match the policy's.
        runs: number of test runs (>= 1).
        max_iterations: iterations per run at most (>= 1).
        seed: seed of the PCG64 generator behind the leader starts, ties, exploration and repulsion.
        epsilon: exploration probability in [0, 1] (0: greedy).
        progress: called with the number of runs just finished after each chunk of runs (it does not change the
            draws).
    """
    heuristic = isinstance(policy, HeuristicLeader)
    if not heuristic and not isinstance(policy, Policy):
        policy = load_policy(policy)
    task = policy.task if task is None else task
    if heuristic:
        policy.check_task(task)
        if epsilon != 0:
            raise ValueError(f"epsilon is {epsilon!r}; the heuristic leader is evaluated greedy (epsilon 0)")
    else:
        check_table_fits(policy, task)
    for name, value in (("runs", runs), ("max_iterations", max_iterations)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} is {value!r}; it must be an integer >= 1")
    check_runs(runs)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed is {seed!r}; it must be an integer >= 0")
    if not 0 <= epsilon <= 1:
        raise ValueError(f"epsilon is {epsilon!r}; it must be in [0, 1]")
    rng = np.random.default_rng(seed)
    iterations = np.zeros(runs, dtype=np.int64)
    terminated = np.zeros(runs, dtype=np.bool_)
    start = time.perf_counter()
    arrays = None if heuristic else task_arrays(task, index=policy.index)
    chunk = _CHUNK_RUNS // 10 if heuristic else _CHUNK_RUNS  # a heuristic step costs O(M) more: a 10th as many
    for first in range(0, runs, chunk):  # back in Python between chunks, where a Ctrl-C is seen
        last = min(first + chunk, runs)
        if heuristic:
            rollouts(policy, task, iterations[first:last], terminated[first:last], int(max_iterations), rng)
        else:
            _evaluate_kernel(policy.flat, float(epsilon), policy.mask_noops, last - first, int(max_iterations),
                             arrays, rng, iterations[first:last], terminated[first:last])
        if progress is not None:
            progress(last - first)
    return EvaluationResult.of(iterations, terminated, time.perf_counter() - start)
