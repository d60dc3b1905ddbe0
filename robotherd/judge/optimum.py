"""The exact optimal leader by value iteration over the count-based chain.

The chain's state is the counts ``n`` (a composition of N over the M vertices, ``S = C(N+M-1, M-1)`` of them) and
the leader's vertex ``l``. Every step costs one iteration; once the counts are in the terminal set ``T`` (the exact
target counts, or ``MSE < mu``) nothing more is paid. The optimal expected number of iterations to ``T``,
``V*(n, l)``, solves the Bellman equation of this stochastic shortest-path problem

    V(n, l) = 0                                                    for n in T,
    V(n, l) = min( 1 + sum_n' P_l(n, n') V(n', l),                 (Stay: repel at l)
                   min_{a move} 1 + V(n, move[l, a]) )             otherwise,

with ``P_l`` the Stay transition of the counts at vertex ``l`` (one multinomial draw, as in :mod:`robotherd.chain.swarm`).

Two facts make it fast:

* **Moves change no counts**, so between two Stays the leader walks a shortest path. With
  ``W(n, v) = 1 + (P_v V(., v))(n)``, the value of staying at ``v``, the Bellman update is exactly
  ``V(n, l) = min_v dist(l, v) + W(n, v)``, ``dist`` the leader's distance in moves
  (:attr:`robotherd.chain.graph.Graph.shortest_paths`).
  One sweep is M sparse products and an ``(S, M, M)`` min, and it propagates a walk of any length at once.
* **The multinomial is a product of binomials**: sending the followers at ``v`` to its neighbours ``u_1..u_K`` in
  turn, ``m_k ~ Bin(remaining, c_k)`` with ``c_k = beta_k / (1 - beta_1 - ... - beta_{k-1})``, gives
  ``P_v = B_{v,u_1} B_{v,u_2} ... B_{v,u_K}`` with ``B_{v,u}(n, n - m e_v + m e_u) = Bin(m; n_v, c)``. A factor
  holds ``n_v + 1`` entries per row instead of the multinomial's ``O(n_v^K)``: on the 2x2 grid at N=100, 4.6 M
  instead of 96.6 M per vertex. The factors are built once per (N, beta) (:func:`stay_transitions`); binomial
  terms below ``threshold`` (default 1e-15) are dropped, and the dropped mass of each row of ``P_v``,
  ``1 - (P_v 1)(n)``, is kept and reported.

Value iteration starts at ``V = 0``. Each sweep computes ``U = TV`` (the update above) and certifies bounds on
``V*`` from ``d = U - V``, ``d+ = max d < 1``, ``d- = min d`` and the greedy policy ``pi`` of ``V``: a step of
``pi`` costs at least 1 and lowers ``V >= 0`` by at least ``1 - d+`` in expectation, so ``pi`` terminates within
``N_pi <= V / (1 - d+)`` expected steps, and with ``N*`` the optimal policy's steps (``N* <= V*``)

    (U - d-) / (1 - d-)  <=  V*  <=  U + d+ (V / (1 - d+) - 1)          (U itself where d- >= 0, resp. d+ <= 0),

on non-terminal states. The solver stops when the width of this interval, the *gap*, is at most ``tol`` (default
1e-9 iterations) everywhere and returns ``U``: a certified bound, whatever the iterates did before. To cut the
sweeps, once the sup-norm ratio ``r = |d_k| / |d_{k-1}|`` has been steady for 10 sweeps (spread below
``1e-3 (1 - r)``, ``|d| < 1/2``) the iterate jumps over the geometric tail of its slowest mode,
``V <- max(U + d r / (1 - r), 0)`` (Aitken's extrapolation); the bounds do not rely on it being right. The values
are exact for the truncated chain (dropped mass counts as termination); the truncation moves them by at most about
``max V * dropped / (1 - dropped)`` iterations.

Compositions are indexed by the combinatorial number system (:class:`CompositionSpace`, :mod:`robotherd.chain.compositions`):
``n`` maps to the increasing sequence ``c_j = n_0 + ... + n_j + j`` (``j < M-1``) and to the rank
``sum_j C(c_j, j+1)`` in ``0..S-1``.

Command line: ``python -m robotherd.optimal --agents N --beta B (--exact | --mu MU)`` prints the optimal expected
iterations from the initial counts, averaged over a uniformly random leader start and per start vertex, with the
solve time and the dropped mass (``--help`` for the options).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from robotherd.chain import compositions
from robotherd.chain.graph import EdgeRates
from robotherd.chain.sampling import binomial_pmf
from robotherd.chain.task import HerdingTask
from robotherd.learning.policy import save_policy
from robotherd.learning.tabular.index import table_shape

__all__ = ["CompositionSpace", "OptimalSolution", "StayTransitions", "check_solve_size", "cost_table",
           "policy_table", "save_solution", "solve", "solve_bytes", "stay_transitions",
           "sweeps_at_least", "terminal_mask"]

DEFAULT_TOL = 1e-9


"""Certified bound on ``V* - V`` at which value iteration stops (iterations)."""


DEFAULT_THRESHOLD = 1e-15


"""Binomial terms below this probability are dropped from the Stay factors."""


DEFAULT_MAX_SWEEPS = 1_000_000


MAX_POLICY_BYTES = 500 * 10**6


MAX_SOLVE_BYTES = 16 * 2**30


"""Memory a solve may need (:func:`solve_bytes`); :func:`solve` refuses larger problems before allocating."""


"""Largest dense policy table :func:`policy_table` builds (bytes)."""


_STEADY = 10


@dataclass(frozen=True, eq=False)
class CompositionSpace:
    """All compositions of N over M vertices in rank order of the combinatorial number system.

    Attributes:
        n_agents: N.
        n_vertices: M.
        counts: ``(S, M)`` int64, read-only, ``counts[rank(n)] == n``; ``S = C(N+M-1, M-1)``.
    """

    n_agents: int
    n_vertices: int
    counts: np.ndarray

    @classmethod
    def build(cls, n_agents: int, n_vertices: int) -> CompositionSpace:
        """Enumerate the compositions of ``n_agents`` over ``n_vertices`` parts in rank order (refused, from their
        number, when listing them would take more than :data:`MAX_SOLVE_BYTES`: about three ``(S, M)`` int64)."""
        need = 3 * compositions.count(n_agents, n_vertices) * n_vertices * 8
        if need > MAX_SOLVE_BYTES:
            raise ValueError(f"the {compositions.count(n_agents, n_vertices):.3g} count states of N={n_agents} on "
                             f"{n_vertices} vertices need about {need / 2**30:.3g} GiB to list, over the limit of "
                             f"{MAX_SOLVE_BYTES / 2**30:g} GiB: lower N")
        counts = compositions.all_compositions(n_agents, n_vertices)
        counts.setflags(write=False)
        return cls(int(n_agents), int(n_vertices), counts)

    @property
    def size(self) -> int:
        """S, the number of compositions."""
        return len(self.counts)

    def rank(self, counts) -> np.ndarray:
        """The ranks of ``counts`` (``(..., M)``, each row a composition of N) as int64."""
        return compositions.ranks(counts, self.n_agents)


@dataclass(frozen=True, eq=False)
class StayTransitions:
    """The Stay transition ``P_v`` of every vertex as a product of sparse binomial factors (see the module doc).

    Attributes:
        space: the count states.
        factors: ``factors[v] = (B_{v,u_1}, ..., B_{v,u_K})``, ``(S, S)`` CSR matrices, ``P_v`` their product.
        dropped: ``(S, M)``, ``dropped[n, v] = 1 - (P_v 1)(n)``, the probability lost to the threshold.
        threshold: binomial terms below it were dropped.
    """

    space: CompositionSpace
    factors: tuple[tuple[sp.csr_matrix, ...], ...]
    dropped: np.ndarray
    threshold: float

    def apply(self, vertex: int, x: np.ndarray) -> np.ndarray:
        """``P_v x``: the expectation of ``x`` over the counts after one Stay at ``vertex``."""
        for factor in reversed(self.factors[vertex]):
            x = factor @ x
        return x

    def matrix(self, vertex: int) -> sp.csr_matrix:
        """``P_v`` as one CSR matrix of multinomial outcomes (for inspection; much larger than its factors)."""
        product = sp.identity(self.space.size, format="csr")
        for factor in self.factors[vertex]:
            product = product @ factor
        return product.tocsr()

    @property
    def nnz(self) -> int:
        """Stored entries in all factors."""
        return sum(f.nnz for fs in self.factors for f in fs)

    @property
    def max_dropped(self) -> float:
        """The largest dropped row mass over all states and vertices."""
        return float(self.dropped.max()) if self.dropped.size else 0.0


def stay_transitions(
    space: CompositionSpace, rates: EdgeRates, threshold: float = DEFAULT_THRESHOLD
) -> StayTransitions:
    """Build ``B_{v,u}(n, n - m e_v + m e_u) = Bin(m; n_v, c_k)`` for every vertex and neighbour, dropping terms
    below ``threshold``, and the dropped mass ``1 - P_v 1 = d_1 + B_1 (d_2 + B_2 (...))`` (``d_k`` the mass a factor
    drops from each row)."""
    if not 0 <= threshold < 1:
        raise ValueError(f"threshold is {threshold!r}; it must be in [0, 1)")
    n, m, s = space.n_agents, space.n_vertices, space.size
    counts = space.counts
    factors, dropped = [], np.zeros((s, m))
    for v in range(m):
        vertex_factors, lost = [], []
        for u, c in zip(rates.neighbours[v], rates.conditional[v]):
            if u < 0:
                break
            pmf = binomial_pmf(n, c)  # pmf[j, k]: k of j followers move
            keep = pmf >= threshold
            lost.append(np.where(keep, 0.0, pmf).sum(axis=1)[counts[:, v]])
            rows, cols, vals = [], [], []
            for k in range(n + 1):
                at = np.flatnonzero(keep[counts[:, v], k] & (counts[:, v] >= k))
                if at.size == 0:
                    continue
                moved = counts[at].copy()
                moved[:, v] -= k
                moved[:, u] += k
                rows.append(at)
                cols.append(space.rank(moved))
                vals.append(pmf[counts[at, v], k])
            vertex_factors.append(sp.csr_matrix(
                (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(s, s)))
        if lost:
            acc = lost[-1]
            for factor, d in zip(reversed(vertex_factors[:-1]), reversed(lost[:-1])):
                acc = d + factor @ acc
            dropped[:, v] = acc
        factors.append(tuple(vertex_factors))
    dropped.setflags(write=False)
    return StayTransitions(space, tuple(factors), dropped, float(threshold))


def terminal_mask(task: HerdingTask, space: CompositionSpace) -> np.ndarray:
    """``(S,)`` bool, the count states where ``task.is_terminal`` holds (:meth:`HerdingTask.terminal_mask`)."""
    return task.terminal_mask(space.counts)


def _gap(values: np.ndarray, new: np.ndarray, up: float, down: float) -> float:
    """Width of the certified interval around ``V*`` (module doc) from ``V``, ``U = TV``, ``max d`` and ``min d``."""
    if values.size == 0:
        return 0.0
    if up >= 1:
        return math.inf
    high = new + up * np.maximum(values / (1 - up) - 1, 0) if up > 0 else new
    low = (new - down) / (1 - down) if down < 0 else new
    return float((high - low).max())


@dataclass(frozen=True, eq=False)
class OptimalSolution:
    """The optimal expected iterations to termination of every state, and the policy that achieves them.

    Attributes:
        task: the problem solved (its ``D`` plays no part: the optimal leader sees the counts).
        space: the count states.
        values: ``(S, M)``, ``values[rank(n), l] = V(n, l)``, expected iterations to go (0 on terminal states).
        stay_values: ``(S, M)``, ``W(n, v) = 1 + (P_v V(., v))(n)``, the expected iterations when staying at ``v``.
        terminal: ``(S,)`` bool, the terminal count states.
        sweeps: value-iteration sweeps done.
        tol: the gap the solve was asked to reach (iterations).
        gap: the width of the certified interval holding both ``V*`` and ``values`` at the stop (iterations).
        seconds: wall time of the solve, building the transitions included.
        max_dropped: largest probability dropped from a row of a Stay transition.
        nnz: stored entries of the Stay factors.
    """

    task: HerdingTask
    space: CompositionSpace
    values: np.ndarray
    stay_values: np.ndarray
    terminal: np.ndarray
    sweeps: int
    tol: float
    gap: float
    seconds: float
    max_dropped: float
    nnz: int

    @property
    def n_states(self) -> int:
        """Count states times leader vertices."""
        return self.values.size

    @property
    def per_start(self) -> np.ndarray:
        """``V(initial counts, l)`` for each leader start vertex ``l``."""
        return self.values[int(self.space.rank(self.task.initial_counts))].copy()

    @property
    def expected_iterations(self) -> float:
        """``V`` at the initial counts averaged over a uniformly random leader start."""
        return float(self.per_start.mean())

    def costs(self) -> np.ndarray:
        """``(S, M, A)`` expected iterations to go after each action: ``1 + V(n, move[l, a])`` for a move,
        ``W(n, l)`` for Stay, 0 on terminal states."""
        graph = self.task.graph
        cost = 1.0 + self.values[:, graph.move]
        cost[:, :, graph.stay] = self.stay_values
        cost[self.terminal] = 0.0
        return cost

    def actions(self) -> np.ndarray:
        """``(S, M)`` int64, an optimal action in every state (the first of the cheapest)."""
        return np.argmin(self.costs(), axis=2)

    def value(self, counts, leader: int) -> float:
        """``V(counts, leader)``."""
        counts = self.task.check_counts(counts)
        return float(self.values[int(self.space.rank(counts)), self.task.check_leader(leader)])


def solve_bytes(task: HerdingTask, threshold: float = DEFAULT_THRESHOLD) -> int:
    """An estimate of the memory :func:`solve` needs for ``task`` (bytes), from the sizes alone.

    With ``S = C(N+M-1, M-1)`` count states, M vertices and E directed edges between distinct vertices: the
    compositions and their build (about 3 x ``S M`` int64), the binomial table ``(N+1)^2`` (built in long double, kept as float64, with its mask),
    the factors (per edge ``S`` rows of about ``w`` kept terms, 32 bytes each while they are built, ``w`` the
    kept width of a binomial over ``N/M`` trials: 1 + 17 standard deviations at ``threshold`` 1e-15) and the
    sweep's arrays (4 x ``S M`` and the ``S M^2`` minimum) as float64.
    """
    n, m = task.n_agents, task.n_vertices
    s = math.comb(n + m - 1, m - 1)
    edges = int((task.rates.neighbours >= 0).sum())
    mean = n / m
    width = min(mean + 1, 1 + 17 * math.sqrt(mean * 0.25) + 8) if threshold > 0 else mean + 1
    return int(3 * s * m * 8 + 25 * (n + 1) ** 2 + edges * s * width * 32 + (4 * s * m + s * m * m) * 8)


def check_solve_size(task: HerdingTask, threshold: float = DEFAULT_THRESHOLD) -> None:
    """Raise ``ValueError`` with the figures if solving ``task`` needs more than :data:`MAX_SOLVE_BYTES`."""
    need = solve_bytes(task, threshold)
    if need > MAX_SOLVE_BYTES:
        states = math.comb(task.n_agents + task.n_vertices - 1, task.n_vertices - 1)
        raise ValueError(f"solving N={task.n_agents} on {task.n_vertices} vertices ({states:.3g} count states) "
                         f"needs about {need / 2**30:.3g} GiB, over the limit of {MAX_SOLVE_BYTES / 2**30:g} GiB: "
                         f"lower N")


def sweeps_at_least(task: HerdingTask) -> float:
    """A lower bound on the sweeps :func:`solve` needs for ``task``, from its repulsion rates alone.

    The counts change only when a Stay moves a follower, which one Stay does with probability at most
    ``p = 1 - (1 - b)^N``, ``b = max_v sum_u beta[(v, u)]``; so under any policy ``P(T > k) >= (1 - p)^k`` from
    every live state. Value iteration from 0 has ``V_k = min E[min(T, k)]``, whose step ``V_{k+1} - V_k >=
    min P(T > k) >= (1 - p)^k`` stays above 1/2, where neither the stopping bound nor the extrapolation (module
    docstring) can act, for ``k < ln 2 / -ln(1 - p)`` sweeps."""
    p = _stay_moves_at_most(task)
    return math.log(2.0) / -math.log1p(-p) if p < 1 else 1.0


def _stay_moves_at_most(task: HerdingTask) -> float:
    """``p = 1 - (1 - b)^N`` of :func:`sweeps_at_least`, computed accurately for a tiny ``b``."""
    b = float(task.rates.beta.sum(axis=1).max())
    return -math.expm1(task.n_agents * math.log1p(-b))


def solve(
    task: HerdingTask,
    tol: float = DEFAULT_TOL,
    threshold: float = DEFAULT_THRESHOLD,
    max_sweeps: int = DEFAULT_MAX_SWEEPS,
    progress: Callable[[int, float], None] | None = None,
) -> OptimalSolution:
    """Value iteration to the optimal expected iterations of ``task`` (see the module doc for the update and the
    stopping bound).

    Args:
        task: the herding problem; its terminal set is ``task.is_terminal``.
        tol: stop once the certified gap ``V* - V`` is at most this (iterations, > 0).
        threshold: drop binomial terms below this probability (in [0, 1)).
        max_sweeps: raise if value iteration has not met ``tol`` after this many sweeps.
        progress: called as ``progress(sweep, gap)`` after every sweep.

    Raises:
        ValueError: a non-positive ``tol`` or ``max_sweeps``, a threshold outside [0, 1), or a problem that needs
            more than :data:`MAX_SOLVE_BYTES` (:func:`solve_bytes`), before allocating it.
            A task whose repulsion is too weak to converge within ``max_sweeps`` (:func:`sweeps_at_least`) is
            refused before the work, and ``tol`` not met within ``max_sweeps`` is a ``ValueError`` too.
    """
    if not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol is {tol!r}; it must be a finite number > 0")
    if isinstance(max_sweeps, bool) or not isinstance(max_sweeps, (int, np.integer)) or max_sweeps < 1:
        raise ValueError(f"max_sweeps is {max_sweeps!r}; it must be an integer >= 1")
    check_solve_size(task, threshold)
    floor = sweeps_at_least(task)
    if floor > max_sweeps:
        raise ValueError(f"beta is {task.beta}: one Stay moves a follower with probability at most "
                         f"{_stay_moves_at_most(task):.3g}, so value iteration needs more than {floor:.3g} sweeps, "
                         f"over the limit of {max_sweeps}: choose a larger beta")
    start = time.perf_counter()
    graph = task.graph
    space = CompositionSpace.build(task.n_agents, graph.n_vertices)
    transitions = stay_transitions(space, task.rates, threshold)
    terminal = terminal_mask(task, space)
    dist = graph.shortest_paths[0]
    m = graph.n_vertices
    live = ~terminal
    values = np.zeros((space.size, m))
    stay = np.empty((space.size, m))
    ratios: list[float] = []
    previous = math.inf
    gap = math.inf
    for sweep in range(1, max_sweeps + 1):
        for v in range(m):
            stay[:, v] = 1.0 + transitions.apply(v, values[:, v])
        new = (stay[:, None, :] + dist[None, :, :]).min(axis=2)
        new[terminal] = 0.0
        step = new - values
        gap = _gap(values[live], new[live], float(step.max()), float(step.min()))
        values = new
        if progress is not None:
            progress(sweep, gap)
        if gap <= tol:
            break
        size = float(np.abs(step).max())
        ratios.append(size / previous)
        previous = size
        r = ratios[-1]
        if len(ratios) >= _STEADY and size < 0.5 and 0 < r < 1 and np.ptp(ratios[-_STEADY:]) < 1e-3 * (1 - r):
            values = np.maximum(values + step * (r / (1 - r)), 0.0)
            values[terminal] = 0.0
            ratios.clear()
            previous = math.inf
    else:
        raise ValueError(f"value iteration did not reach tol={tol:g} in {max_sweeps} sweeps (gap {gap:.3g}): "
                         f"raise tol (--tol) or beta")
    return OptimalSolution(task, space, values, stay, terminal, sweep, float(tol), gap,
                           time.perf_counter() - start, transitions.max_dropped, transitions.nnz)


def policy_table(solution: OptimalSolution) -> tuple[np.ndarray, HerdingTask]:
    """The optimal policy as a Q table for :mod:`robotherd.learning.policy`, and the task it is indexed by.

    The task is ``solution.task`` with ``D = N``, so ``F_v = floor(N n_v / N + 1/2) = n_v``: the table's rows are
    the compositions of N in rank order, the order of ``solution.space`` (:func:`robotherd.learning.tabular.index.table_index`;
    no level vector sums to anything but N), and the last row group, for levels outside them, holds 0.
    ``Q(n, l, a) = -`` (expected iterations to go after ``a``, see :meth:`OptimalSolution.costs`), so the greedy
    action is optimal; terminal states hold 0.

    Raises:
        ValueError: the table, ``(S+1) * M * A`` float64, would exceed :data:`MAX_POLICY_BYTES`.
    """
    return cost_table(solution.task, solution.costs())


def cost_table(task: HerdingTask, costs: np.ndarray) -> tuple[np.ndarray, HerdingTask]:
    """``(q, table_task)``: ``costs`` ``(S, M, A)``, iterations to go after each action at every count state of
    ``task`` in rank order, as the Q table ``-costs`` of :func:`policy_table` (its layout and errors)."""
    _check_table_size(task)
    table_task = dataclasses.replace(task, D=task.n_agents)
    q = np.zeros(table_shape(table_task))
    q[:-1] = -costs
    return q, table_task


def _check_table_size(task: HerdingTask) -> None:
    n, m, a = task.n_agents, task.n_vertices, task.graph.n_actions
    n_bytes = (math.comb(n + m - 1, m - 1) + 1) * m * a * 8
    if n_bytes > MAX_POLICY_BYTES:
        raise ValueError(
            f"a policy table for N={n} on {m} vertices is (C(N+M-1, M-1) + 1) x {m} x {a} float64, "
            f"{n_bytes / 1e6:.0f} MB, over the {MAX_POLICY_BYTES / 1e6:.0f} MB limit: lower N or leave out --out")


def save_solution(solution: OptimalSolution, path: str | Path) -> Path:
    """Write the optimal policy (:func:`policy_table`) as a ``value-iteration`` policy file; returns its path."""
    q, task = policy_table(solution)
    training = {
        "method": "value iteration, certified gap",
        "tol": solution.tol,
        "gap": solution.gap,
        "sweeps": solution.sweeps,
        "seconds": round(solution.seconds, 3),
        "max_dropped": solution.max_dropped,
        "states": solution.n_states,
    }
    evaluation = {"expected_iterations": solution.expected_iterations, "per_start": solution.per_start.tolist()}
    return save_policy(path, q, task, "value-iteration", training, evaluation,
                       notes="Q = minus the exact expected iterations to go (robotherd.optimal); D = N")
