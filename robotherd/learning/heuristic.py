"""A model-based heuristic leader: the yardstick for learnt leaders where the exact optimum does not fit.

The leader knows the model (the graph, the rates ``beta`` and the repulsion rule) and reads the fractions, so it
takes any N, any graph of :mod:`robotherd.chain.graph` and any target. Its aim is the *rounded target* ``r``, whole
counts summing to N nearest to ``N T`` (largest remainders, :func:`rounded_target`; ``r = N T`` for an exact
target). Cell ``v`` has *excess* ``e_v = n_v - r_v``; only cells with ``e_v >= 1`` are candidates for a Stay.

Rule, at counts ``n`` and leader vertex ``l``: give every candidate ``v`` a score (below), Stay when ``l`` scores
highest and otherwise take the first move of a shortest path to the best cell (ties: the lowest vertex, the lowest
action); ``d`` is the graph's shortest-path distance (moves) and ``c`` the travel cost. Three scores
(:data:`RULES`):

* ``rate`` (the default, the strongest): the excess removed per iteration if the leader walks to ``v`` and Stays
  there until its excess is gone, ``e_v / (c d(l, v) + k_v)``, with ``k_v = max(1, ln(n_v / max(r_v, 1/2)) /
  -ln(1 - b_v))`` the Stays that bring the mean-field count ``n_v (1 - b_v)^k`` down to ``r_v`` (``b_v = sum_u
  beta_(v,u)``, the share a Stay sends out) and ``c = 2`` (:data:`DEFAULT_TRAVEL_COST`: a move costs two
  iterations' worth, as the leader has to come back more often than the mean field says).

The other two give every candidate a *gain* ``g_v > 0`` and score ``g_v / g_max - c d(l, v)`` (``g_max`` the largest
gain; ``c`` how much of the best gain one move is worth):

* ``excess``: ``g_v = e_v / N``, the cell with the largest excess over its target, travel counted; the leader
  Stays there while it stays the best (at distance 0 it has the advantage ``c d`` over the others), so it empties
  the excess and moves on. With ``c >= 1`` this is the rule in words: *Stay while the leader's cell holds more
  than its target; else walk to the nearest such cell, the one with the largest excess among the nearest* (a cell
  one move closer always scores higher, as ``g_v / g_max <= 1``).
* ``transport``: a one-step lookahead on the mean-field model (paper eq. 6). A Stay at ``v`` moves
  ``beta_(v,u) S_v`` to each neighbour ``u``; ``g_v`` is the drop it brings in the transport potential

      Psi(S) = sum_x w_x (S_x - r_x / N)^+,   w_x = min { d(x, y) : n_y < r_y }  (the nearest deficit cell),

  the excess mass times the moves it still has to make at the least (a lower bound of the earth mover's distance
  to ``r / N``), with ``w_x = 1`` for a deficit cell itself (mass pushed past its deficit has to move on again),
  and the weights held at the current counts. Mass pushed towards a deficit gains, mass pushed away from one (or
  into a neighbour already in excess) loses, and so does pushing out more than the excess.

How they were chosen: exactly against the optimum on 2x2, N = 10, beta = 0.1, exact targets, every start of 10
seeded targets: ``rate`` is 1.016x the optimum on average at ``c = 2`` (1.022x at 1, 1.019x at 3, 1.024x at 5),
``excess`` 1.037x at ``c >= 1``; over 20 targets ``excess`` 1.032x at ``c = 1``, 1.030x at 0.5, 1.042x at 0.25 and
``transport`` 1.042x at ``c = 4``, 1.087x at 0.25. By Monte Carlo with ``TV <= 0.1`` (150-400 runs of 3 seeded
pairs each, ``benchmarks/bench_heuristic.py``'s): on 8x8 with 1000 robots ``rate`` at ``c = 2..5`` takes 13-17%
fewer iterations than ``excess`` at ``c = 1`` (``excess`` at 0.25 9%, ``transport`` 10-30% more); on 6x6 with 100
and 4x4 with 20 they are within a few percent.

Why it always terminates (no trapped state, for any graph, N and target whose rounded target ``r`` is in the terminal
set), for ``excess`` and ``transport``: a move does not change the counts, hence the gains, and takes the leader one
step closer to the best cell ``v*``, so the best score ``max_v (g_v / g_max - c d(l, v))`` rises by at least ``c > 0``
per move: after finitely many moves the leader Stays, always at a cell with ``e_v >= 1``. There, with positive
probability, exactly one follower moves to the neighbour on a shortest path along which an optimal transport plan
carries ``v``'s excess to a deficit, which lowers the earth mover's distance to ``r / N`` (a multiple of 1/N) by 1/N.
So from every state the target ``r`` is reached with positive probability. For ``rate`` the same holds with the best
score ``max_v e_v / (c d(l, v) + k_v)``, which a move raises strictly (the best cell's denominator drops by ``c``), so
no walk of moves repeats a vertex. (``c = 0`` is allowed for study; the argument then needs ties to break towards the
leader.)

Exact evaluation: :meth:`HeuristicLeader.table` writes the leader's action at every state ``(n, l)`` into a Q table
with ``D = N`` (``F_v = n_v``: a row per composition of N, as :func:`robotherd.judge.optimum.policy_table` does),
so the exact chain of :mod:`robotherd.judge.exact` judges it as it judges a learnt table. Monte Carlo:
:func:`rollouts`, the test protocol of :mod:`robotherd.judge.montecarlo` compiled (leader uniform, repulsion
sampled).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numba
import numpy as np

from robotherd.chain.compositions import all_compositions, count
from robotherd.chain.sampling import uniform_int
from robotherd.chain.swarm import step_inplace
from robotherd.chain.task import FRACTION_TOLERANCE, HerdingTask, check_fractions, counts_terminal, squared_error
from robotherd.learning.policy import Policy
from robotherd.learning.tabular.index import table_shape

__all__ = ["DEFAULT_RULE", "DEFAULT_TRAVEL_COST", "RULES", "HeuristicLeader", "heuristic_action", "rollouts",
           "rounded_target"]

RULES = ("excess", "transport", "rate")
"""The gains a :class:`HeuristicLeader` ranks the cells by (module docstring)."""
DEFAULT_RULE = "rate"
DEFAULT_TRAVEL_COST = 2.0
"""``c``: one move is worth this share of the best cell's gain (module docstring: how it was chosen)."""
MAX_TABLE_STATES = 10_000_000
"""The most states ``(n, l)`` :meth:`HeuristicLeader.table` tabulates (a ``(S+1) x M x A`` float64 table: 400 MB
with 5 actions; 4x4 N=8 has 7.8 M)."""


def rounded_target(target_fractions, n: int) -> np.ndarray:
    """The whole counts nearest to ``N T`` summing to N: ``floor(N T_v)`` (within 1e-9 N, so that ``N T`` whole
    in floats stays itself) plus one for the largest remainders, ties to the lowest vertex; int64 (M,)."""
    t = np.asarray(target_fractions, dtype=np.float64)
    scaled = t * n
    base = np.floor(scaled + FRACTION_TOLERANCE * max(n, 1))
    remainder = np.clip(scaled - base, 0.0, None)
    short = int(n - base.sum())
    order = np.argsort(-remainder, kind="stable")
    base[order[:short]] += 1
    return base.astype(np.int64)


@numba.njit(cache=True)
def heuristic_action(counts, leader, r, dist, first, stay, neighbours, beta, travel_cost, rule):
    """The leader's action (module docstring) at ``counts`` (M,) int64 and ``leader``, towards the rounded target
    ``r`` (M,) int64; ``dist, first`` from :attr:`robotherd.chain.graph.Graph.shortest_paths`, ``neighbours,
    beta`` the rates' ``(M, K)`` tables, ``rule`` the index of the rule in :data:`RULES`. Stay where no cell has excess (``n = r``)."""
    transport = rule == 1
    if rule == 2:
        return _rate_action(counts, leader, r, dist, first, stay, beta, travel_cost)
    m = counts.shape[0]
    n = 0
    for v in range(m):
        n += counts[v]
    gains = np.zeros(m)
    best_gain = 0.0
    if transport:
        w = np.empty(m)
        for x in range(m):
            if counts[x] < r[x]:
                w[x] = 1.0
            else:
                nearest = m
                for y in range(m):
                    if counts[y] < r[y] and dist[x, y] >= 0 and dist[x, y] < nearest:
                        nearest = dist[x, y]
                w[x] = nearest
    for v in range(m):
        if counts[v] <= r[v]:
            continue
        if transport:
            s_v = counts[v] / n
            left = s_v
            change = 0.0
            for k in range(neighbours.shape[1]):
                u = neighbours[v, k]
                if u >= 0:
                    out = beta[v, k] * s_v
                    left -= out
                    before = counts[u] / n - r[u] / n
                    change += w[u] * (max(before + out, 0.0) - max(before, 0.0))
            change += w[v] * (max(left - r[v] / n, 0.0) - (s_v - r[v] / n))
            gains[v] = -change
        else:
            gains[v] = (counts[v] - r[v]) / n
        best_gain = max(best_gain, gains[v])
    scale = best_gain if best_gain > 0.0 else 1.0 / n
    best, best_score = -1, -np.inf
    for v in range(m):
        if counts[v] > r[v]:
            score = gains[v] / scale - travel_cost * dist[leader, v]
            if score > best_score:
                best, best_score = v, score
    if best < 0 or best == leader:
        return stay
    return first[leader, best]


@numba.njit(cache=True, inline="always")
def _rate_action(counts, leader, r, dist, first, stay, beta, travel_cost):
    """The ``rate`` rule: the cell of most excess per iteration, ``e_v / (c d(l, v) + k_v)``."""
    best, best_score = -1, -np.inf
    for v in range(counts.shape[0]):
        if counts[v] > r[v]:
            leaving = 0.0
            for k in range(beta.shape[1]):
                leaving += beta[v, k]
            k_v = max(1.0, np.log(counts[v] / max(r[v], 0.5)) / -np.log(1.0 - leaving))
            score = (counts[v] - r[v]) / (travel_cost * dist[leader, v] + k_v)
            if score > best_score:
                best, best_score = v, score
    if best < 0 or best == leader:
        return stay
    return first[leader, best]


@numba.njit(cache=True)
def _rollouts(initial, r, target_fractions, terminal_rule, move, stay, repulsion, dist, first, beta, travel_cost,
              rule, runs, cap, rng, iterations, terminated):
    exact, target_counts, mu, tv = terminal_rule
    m = initial.shape[0]
    n = 0
    for v in range(m):
        n += initial[v]
    counts = np.empty(m, dtype=np.int64)
    neighbours = repulsion[0]
    for run in range(runs):
        counts[:] = initial
        leader = uniform_int(m, rng)
        done = counts_terminal(counts, n, target_fractions, squared_error(counts, n, target_fractions), exact,
                               target_counts, mu, tv)
        k = 0
        while not done and k < cap:
            a = heuristic_action(counts, leader, r, dist, first, stay, neighbours, beta, travel_cost, rule)
            leader = step_inplace(counts, leader, a, move, stay, repulsion, rng)
            k += 1
            if a == stay:
                done = counts_terminal(counts, n, target_fractions, squared_error(counts, n, target_fractions),
                                       exact, target_counts, mu, tv)
        iterations[run] = k
        terminated[run] = done


@numba.njit(cache=True)
def _tabulate(counts, r, dist, first, stay, neighbours, beta, travel_cost, rule, q):
    """``q[s, l, a] = 0`` at the leader's action in state ``(counts[s], l)``, -1 at the other actions."""
    for s in range(counts.shape[0]):
        for leader in range(dist.shape[0]):
            a = heuristic_action(counts[s], leader, r, dist, first, stay, neighbours, beta, travel_cost, rule)
            for b in range(q.shape[2]):
                q[s, leader, b] = 0.0 if b == a else -1.0


def rollouts(leader: HeuristicLeader, task: HerdingTask, iterations: np.ndarray, terminated: np.ndarray,
             max_iterations: int, rng: np.random.Generator) -> None:
    """The test protocol (:mod:`robotherd.judge.montecarlo`) of ``leader`` on ``task``, compiled: one run per entry
    of ``iterations`` (int64) and ``terminated`` (bool), written in place, each from the task's start counts with
    the leader uniform, at most ``max_iterations`` iterations; ``rng`` draws the starts and the repulsion and goes
    on from call to call (runs in chunks give the draws of one call)."""
    leader.check_task(task)
    graph = task.graph
    _rollouts(task.initial_counts, leader.rounded(task.target_fractions, task.n_agents), task.target_fractions,
              task.kernel_rule, graph.move, graph.stay, task.rates.kernel, leader.dist, leader.first,
              task.rates.beta, leader.travel_cost, RULES.index(leader.rule), iterations.shape[0],
              int(max_iterations), rng, iterations, terminated)


class HeuristicLeader:
    """The heuristic leader (module docstring) for a graph and its rates, any N and any target.

    It answers :meth:`act` as :class:`robotherd.policy.Policy` does, so the testbed's supervisor, the experiment and
    the evaluator take it where they take a policy; it is goal-conditioned (any target, given as robot counts)
    and never Stays in an empty cell.

    Attributes:
        task: the task it serves by default (graph, beta, N, start, target and terminal rule of the evaluations).
        rule: ``transport`` or ``excess`` (:data:`RULES`).
        travel_cost: ``c`` >= 0, one move's worth as a share of the best gain.
        dist, first: :attr:`robotherd.chain.graph.Graph.shortest_paths` of the graph.
    """

    goal_conditioned = True
    mask_noops = True
    algorithm = "heuristic"
    path = None

    def __init__(self, task: HerdingTask, rule: str = DEFAULT_RULE, travel_cost: float = DEFAULT_TRAVEL_COST):
        if rule not in RULES:
            raise ValueError(f"rule is {rule!r}; choose one of {', '.join(RULES)}")
        if isinstance(travel_cost, bool) or not isinstance(travel_cost, (int, float)) or \
                not np.isfinite(travel_cost) or travel_cost < 0:
            raise ValueError(f"travel_cost is {travel_cost!r}; it must be a finite number >= 0")
        self.task, self.rule, self.travel_cost = task, rule, float(travel_cost)
        self.dist, self.first = task.graph.shortest_paths
        self.metadata = {"algorithm": self.algorithm, "rule": rule, "travel_cost": self.travel_cost,
                         "task": task.to_dict()}

    def __repr__(self) -> str:
        return f"HeuristicLeader(rule={self.rule!r}, travel_cost={self.travel_cost:g}, graph={self.task.graph!r})"

    @staticmethod
    def rounded(target_fractions, n: int) -> np.ndarray:
        """The rounded target counts of the leader's aim (:func:`rounded_target`)."""
        return rounded_target(target_fractions, n)

    def check_task(self, task: HerdingTask) -> None:
        """Raise ``ValueError`` unless ``task`` is on the leader's graph with its rates (the model it plans with)."""
        if task.graph != self.task.graph:
            raise ValueError(f"the task's graph {task.graph!r} is not the heuristic's {self.task.graph!r}")
        if not (np.array_equal(task.rates.neighbours, self.task.rates.neighbours)
                and np.array_equal(task.rates.beta, self.task.rates.beta)):
            raise ValueError(f"the task's beta={task.beta!r} is not the heuristic's beta={self.task.beta!r}")

    def goal(self, target) -> np.ndarray:
        """``target`` (robot counts: whole, >= 0, a positive sum) as fractions; any target is allowed."""
        t = np.asarray(target)
        m = self.task.n_vertices
        if t.shape != (m,) or not np.all(np.isfinite(t)) or np.any(t < 0) or np.any(t != np.round(t)) \
                or t.sum() < 1:
            raise ValueError(f"target {t.tolist()} must be {m} robot counts: whole numbers >= 0 with a positive sum")
        return t / t.sum()

    def act(self, counts, leader: int, rng: np.random.Generator | None = None, epsilon: float = 0.0, target=None):
        """The action at ``counts`` (any N) and ``leader`` towards ``target`` (robot counts; None: the task's
        target); returns ``(action, was_random)`` as :meth:`robotherd.policy.Policy.act`: with probability
        ``epsilon`` (drawn from ``rng``) an action uniform over ``A_v``, else the heuristic's."""
        if not (0 <= epsilon <= 1):
            raise ValueError(f"epsilon is {epsilon!r}; it must be in [0, 1]")
        if epsilon > 0 and rng is None:
            raise ValueError("epsilon > 0 needs a numpy Generator rng")
        c = np.asarray(counts)
        m = self.task.n_vertices
        if c.shape != (m,) or np.any(c < 0) or np.any(c != np.round(c)) or c.sum() < 1:
            raise ValueError(f"counts {c.tolist()} must be {m} whole numbers >= 0 with a positive sum")
        leader = self.task.check_leader(leader)
        graph = self.task.graph
        if epsilon > 0 and rng.random() < epsilon:
            options = np.flatnonzero(graph.valid[leader])
            return int(options[rng.integers(options.size)]), True
        c = c.astype(np.int64)
        fractions = self.task.target_fractions if target is None else self.goal(target)
        a = heuristic_action(c, leader, self.rounded(fractions, int(c.sum())), self.dist, self.first, graph.stay,
                             self.task.rates.neighbours, self.task.rates.beta, self.travel_cost,
                             RULES.index(self.rule))
        return int(a), False

    def for_target(self, fractions: Sequence[float]) -> Policy:
        """The leader tabulated (:meth:`table`) on its task with the target ``fractions``."""
        return self.table(self.task.with_target(check_fractions(fractions, self.task.n_vertices, "target")))

    def table(self, task: HerdingTask | None = None) -> Policy:
        """The leader as a :class:`robotherd.policy.Policy` for ``task`` (default its own): a ``D = N`` table
        (module docstring) holding 0 at the leader's action in every state and -1 elsewhere, on ``task`` with
        ``D = N``; what :func:`robotherd.exact.evaluate_exact` judges exactly.

        Raises:
            ValueError: another graph or beta, or more than :data:`MAX_TABLE_STATES` states.
        """
        task = self.task if task is None else task
        self.check_task(task)
        states = count(task.n_agents, task.n_vertices) * task.n_vertices
        if states > MAX_TABLE_STATES:
            raise ValueError(f"the heuristic's table for N={task.n_agents} on {task.n_vertices} vertices has "
                             f"{states:,} states; the limit is {MAX_TABLE_STATES:,}")
        table_task = dataclasses.replace(task, D=task.n_agents)
        shape = table_shape(table_task)
        counts = all_compositions(task.n_agents, task.n_vertices)
        q = np.zeros(shape)
        graph = task.graph
        _tabulate(counts, self.rounded(task.target_fractions, task.n_agents), self.dist, self.first, graph.stay,
                  task.rates.neighbours, task.rates.beta, self.travel_cost, RULES.index(self.rule), q[:-1])
        metadata = {"algorithm": self.algorithm, "training": {"mask_noops": True},
                    "heuristic": {"rule": self.rule, "travel_cost": self.travel_cost}}
        return Policy(q, table_task, metadata)
