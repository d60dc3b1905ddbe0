"""A goal-conditioned policy over start/target pairs, against the optimum of each target.

A *pair* is a start, the counts ``n`` (a composition of N), and a goal ``g`` (:mod:`robotherd.learning.goal`: the target
``g / D``), with ``n`` not already in ``g``'s terminal set. Its figures are those of the paper's test protocol from
``n`` (the leader uniform over the vertices, greedy actions, the cap): the policy's ``E[min(T, cap)]`` and
``P(T <= cap)``, the optimum's expected iterations ``V*`` (:func:`robotherd.judge.optimum.solve` for that target, the
leader uniform too) and their ratio.

Pairs: ``"all"`` is every goal with every start that does not meet it (286 x 285 on the 2x2 grid at N = D = 10);
an integer K draws K pairs with a seeded generator, each a goal uniform among the G and a start uniform among the
compositions of N that do not meet it (without replacement, so K is at most the number of pairs). ``targets=T``
first draws T of the goals (uniformly, without replacement, with the same generator) and keeps to them: at
N = 100, where the optimum of one target takes about a minute and its exact evaluation gives every start at once,
``"all"`` with a few targets is the cheap large sample (176,851 starts each).

Methods: ``exact`` evaluates the policy for each goal once, from every start at once
(:func:`robotherd.judge.exact.evaluate_starts`); ``montecarlo`` runs ``runs`` test runs from each pair's start
(:func:`robotherd.judge.montecarlo.evaluate`, seed ``seed + i`` for the i-th pair). The optimum is exact either way, one
solve per goal. ``exact`` also counts the *trapped* start states ``(n, l)``, a pair's start with the leader at ``l``
from which no path of the greedy chain reaches the target (:func:`robotherd.judge.exact.evaluate_starts`), of the
pairs' ``P M``; with ``"all"`` every non-terminal state of every target chosen is a start, so no state is left out.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from robotherd.chain.task import HerdingTask
from robotherd.judge.exact import evaluate_starts
from robotherd.judge.montecarlo import evaluate
from robotherd.judge.optimum import CompositionSpace, solve, stay_transitions
from robotherd.learning.goal import goal_levels, n_goals
from robotherd.learning.heuristic import HeuristicLeader
from robotherd.learning.policy import Policy

__all__ = ["QUANTILES", "PairsEvaluation", "evaluate_pairs", "pair_task", "sample_pairs", "summary_line"]

QUANTILES = (0.0, 0.1, 0.5, 0.9, 0.99, 1.0)
"""The quantiles of the ratio a summary reports (numpy's linear interpolation)."""
METHODS = ("exact", "montecarlo")


@dataclass(frozen=True)
class PairsEvaluation:
    """The figures of every pair evaluated.

    Attributes:
        starts: ``(P, M)`` int64, each pair's start counts.
        goals: ``(P,)`` int64, each pair's goal (its target is ``goal_levels(D, M)[goal] / D``).
        means: ``(P,)``, the policy's mean iterations (``E[min(T, cap)]``, or the runs' mean).
        success: ``(P,)``, ``P(T <= cap)`` (or the runs' success rate).
        optima: ``(P,)``, the optimum's expected iterations.
        method: ``exact`` or ``montecarlo``.
        cap: iterations per run at most.
        seconds: wall time (s).
        trapped: ``(P,)`` int64, from how many of the M leader vertices the pair's start is trapped (no path of the
            greedy chain reaches the target's terminal set, :func:`robotherd.judge.exact.evaluate_starts`); None
            by Monte Carlo, whose runs cannot tell a trap from a run that is slow.
    """

    starts: np.ndarray
    goals: np.ndarray
    means: np.ndarray
    success: np.ndarray
    optima: np.ndarray
    method: str
    cap: int
    seconds: float
    trapped: np.ndarray | None

    @property
    def ratios(self) -> np.ndarray:
        """``means / optima`` per pair."""
        return self.means / self.optima

    def summary(self, D: int) -> dict:
        """A JSON-ready summary: pairs, goals, mean and quantiles of the ratio, the worst pair, the least success and
        (exact) the trapped start states ``(n, l)`` of the ``P M``."""
        ratios = self.ratios
        worst = int(np.argmax(ratios))
        levels = goal_levels(D, self.starts.shape[1])
        return {
            "pairs": int(ratios.size), "targets": int(np.unique(self.goals).size), "method": self.method,
            "cap": self.cap, "mean_ratio": float(ratios.mean()),
            "quantiles": {f"{q:g}": float(np.quantile(ratios, q)) for q in QUANTILES},
            "worst": {"ratio": float(ratios[worst]), "initial": self.starts[worst].tolist(),
                      "target": (levels[self.goals[worst]] / D).tolist(), "mean": float(self.means[worst]),
                      "optimum": float(self.optima[worst])},
            "min_success": float(self.success.min()), "mean_iterations": float(self.means.mean()),
            "mean_optimum": float(self.optima.mean()), "seconds": round(self.seconds, 3),
            "trapped_starts": None if self.trapped is None else int(self.trapped.sum()),
            "start_states": int(self.starts.size),  # (P, M): a state per pair and leader vertex
        }


def pair_task(task: HerdingTask, goal: int, initial_counts=None) -> HerdingTask:
    """``task`` with goal ``goal``'s target, from ``initial_counts`` (default its own start)."""
    target = goal_levels(task.D, task.n_vertices)[goal] / task.D
    if initial_counts is None:
        return task.with_target(target)
    return dataclasses.replace(task, initial=tuple(np.asarray(initial_counts) / task.n_agents),
                               target=tuple(target.tolist()))


def _meets(task: HerdingTask, space: CompositionSpace, goal: int) -> np.ndarray:
    """``(S,)`` bool: the starts already in ``goal``'s terminal set."""
    return pair_task(task, goal).terminal_mask(space.counts)


def sample_pairs(task: HerdingTask, pairs: int | str, seed: int = 0,
                 targets: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(start ranks, goals)`` of the pairs (module docstring): ``"all"`` or K drawn with ``seed``, among
    ``targets`` goals drawn first (None: every goal); sorted by goal.

    Raises:
        ValueError: a K or a number of targets that is not a positive integer or exceeds what there is.
    """
    space = CompositionSpace.build(task.n_agents, task.n_vertices)
    g_count = n_goals(task.D, task.n_vertices)
    rng = np.random.default_rng(seed)
    chosen_goals = np.arange(g_count)
    if targets is not None:
        if isinstance(targets, bool) or not isinstance(targets, (int, np.integer)) or not 1 <= targets <= g_count:
            raise ValueError(f"targets is {targets!r}; it must be an integer in 1..{g_count} (the targets of D="
                             f"{task.D})")
        chosen_goals = np.sort(rng.choice(g_count, size=targets, replace=False))
    met = np.stack([_meets(task, space, int(g)) for g in chosen_goals])  # (chosen goals, S): nothing to herd
    if pairs == "all":
        rows, starts = np.nonzero(~met)
        return starts.astype(np.int64), chosen_goals[rows].astype(np.int64)
    total = int((~met).sum())
    if isinstance(pairs, bool) or not isinstance(pairs, (int, np.integer)) or not 1 <= pairs <= total:
        raise ValueError(f"pairs is {pairs!r}; it must be 'all' or an integer in 1..{total} (the pairs of N="
                         f"{task.n_agents}, D={task.D})")
    chosen: set[tuple[int, int]] = set()
    while len(chosen) < pairs:
        row = int(rng.integers(chosen_goals.size))
        free = np.flatnonzero(~met[row])
        chosen.add((int(chosen_goals[row]), int(free[rng.integers(free.size)])))
    goals, starts = np.array(sorted(chosen), dtype=np.int64).T
    return starts, goals


def evaluate_pairs(policy: Policy | HeuristicLeader, pairs: int | str = "all", seed: int = 0, method: str = "exact",
                   cap: int = 1000, runs: int = 1000, progress: Callable[[int], object] | None = None,
                   targets: int | None = None) -> PairsEvaluation:
    """Evaluate a goal-conditioned ``policy`` on its own task's N, beta and terminal rule over ``pairs`` among
    ``targets`` goals (:func:`sample_pairs`; module docstring); ``progress`` is called with the number of goals
    just done. ``policy`` may be the heuristic leader (:mod:`robotherd.learning.heuristic`), whose
    ``for_target`` is its ``D = N`` table (the goals are still those of its task's D).

    Raises:
        ValueError: a policy that is not goal-conditioned, an unknown method, bad pairs.
    """
    if not policy.goal_conditioned:
        raise ValueError("--pairs evaluates a goal-conditioned policy (trained with --target any); this one has "
                         "one target: evaluate it with --initial and its own target")
    if method not in METHODS:
        raise ValueError(f"method is {method!r}; choose one of {', '.join(METHODS)}")
    start_time = time.perf_counter()
    task = policy.task
    start_ranks, goals = sample_pairs(task, pairs, seed, targets)
    space = CompositionSpace.build(task.n_agents, task.n_vertices)
    transitions = stay_transitions(space, task.rates) if method == "exact" else None
    means = np.empty(goals.size)
    success = np.empty(goals.size)
    optima = np.empty(goals.size)
    trapped = np.zeros(goals.size, dtype=np.int64) if method == "exact" else None
    for goal in np.unique(goals):
        at = np.flatnonzero(goals == goal)
        goal_task = pair_task(task, goal)
        one = policy.for_target(goal_task.target_fractions)  # its own task: goal_task's, at the table's D
        optima[at] = solve(goal_task).values[start_ranks[at]].mean(axis=1)
        if method == "exact":
            figures = evaluate_starts(one, one.task, cap=cap, transitions=transitions)  # goal_task, on one's D
            means[at] = figures.means[start_ranks[at]].mean(axis=1)
            success[at] = figures.success[start_ranks[at]].mean(axis=1)
            trapped[at] = figures.trapped[start_ranks[at]].sum(axis=1)
        else:
            for i in at:
                start = tuple(space.counts[start_ranks[i]] / task.n_agents)
                result = evaluate(one, dataclasses.replace(one.task, initial=start), runs=runs, max_iterations=cap,
                                  seed=seed + int(i))
                means[i], success[i] = result.mean, result.success_rate
        if progress is not None:
            progress(1)
    return PairsEvaluation(space.counts[start_ranks].copy(), goals, means, success, optima, method, int(cap),
                           time.perf_counter() - start_time, trapped)


def summary_line(figures: dict) -> str:
    """:meth:`PairsEvaluation.summary` in one line: pairs, the ratio's mean and quantiles, the worst pair, the
    least success and (exact) the trapped start states."""
    quantiles = ", ".join(f"{q}: {v:.4f}" for q, v in figures["quantiles"].items())
    worst = figures["worst"]
    least = figures["min_success"]
    success = f"1 - {1 - least:.2g}" if 0.999 < least < 1 else f"{least:.6f}"
    trapped = "" if figures["trapped_starts"] is None else (
        f"; trapped from {figures['trapped_starts']} of {figures['start_states']} start states (counts, leader)")
    return (f"{figures['pairs']} pairs over {figures['targets']} targets ({figures['method']}, "
            f"{figures['seconds']:.1f} s): ratio to the optimum mean {figures['mean_ratio']:.4f}, quantiles "
            f"{quantiles}; worst {worst['ratio']:.4f} from {worst['initial']} to {worst['target']} "
            f"({worst['mean']:.2f} against {worst['optimum']:.2f}); least P(T <= {figures['cap']}) {success}"
            f"{trapped}")
