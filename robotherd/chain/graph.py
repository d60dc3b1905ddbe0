"""Graphs the leader and the followers live on, with the leader's action tables.

A graph has vertices ``0..M-1`` and directed edges; every vertex carries a self-edge (the paper's standing
assumption) and the graph must be strongly connected. The leader's actions at a vertex are the moves along its
out-edges plus ``Stay``; each graph precomputes them as an integer table ``move[v, a]`` (the vertex the leader
reaches from ``v`` with action ``a``; an action that has no edge at ``v`` leaves the leader where it is) and the
table ``valid[v, a]`` of the actions available at ``v``, the paper's action set ``A_v`` (eq. 4): the moves along
an out-edge of ``v`` and ``Stay``. A learner or a policy chooses only among ``A_v``; the environment still accepts
every action and treats one outside ``A_v`` as a move that goes nowhere.

* :func:`grid` builds the ``rows x cols`` grid numbered row-major from the top-left cell (the 2x2 grid is
  ``0 1 / 2 3``), 4-neighbourhood plus self-edges, with the actions ``Left, Right, Up, Down, Stay``.
* :func:`from_adjacency` (and :func:`load_graph` for a JSON file) builds a general graph; its actions are
  ``Edge0 .. Edge{K-1}, Stay``: move along the k-th out-edge (neighbours in increasing order), K the largest
  out-degree.

Repulsion rates ``beta`` live beside the graph: :meth:`Graph.rates` checks one value or a per-edge mapping against
the graph and returns :class:`EdgeRates`, the padded neighbour tables the count core samples from, with the
binomial tables (:mod:`robotherd.chain.sampling`) of their conditional probabilities.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from robotherd.chain.sampling import BinomialTable, binomial_table

__all__ = ["GRID_ACTIONS", "EdgeRates", "Graph", "from_adjacency", "grid", "load_graph"]

GRID_ACTIONS = ("Left", "Right", "Up", "Down", "Stay")


@dataclass(frozen=True, eq=False)
class EdgeRates:
    """Per-vertex repulsion rates in padded array form, ready for compiled kernels.

    Attributes:
        neighbours: ``(M, K)`` int64, the out-neighbours ``u != v`` of each vertex in increasing order, padded -1.
        beta: ``(M, K)`` float64, ``beta[(v, u)]`` aligned with ``neighbours``, padded 0.
        conditional: ``(M, K)`` float64, ``beta_k / (1 - sum_{j<k} beta_j)``: the success probability of the k-th
            binomial in the sequential (exact) sampling of the multinomial ``(moves to u_1..u_K, stay)``.
        sampler: the :class:`robotherd.chain.sampling.BinomialTable` of the distinct values of ``conditional`` (one row
            each, in increasing order, n = 0..256 trials; it does not depend on N).
        sampler_row: ``(M, K)`` int64, the row of ``sampler`` holding ``conditional[v, k]``, padded 0.
    """

    neighbours: np.ndarray
    beta: np.ndarray
    conditional: np.ndarray
    sampler: BinomialTable
    sampler_row: np.ndarray

    @property
    def kernel(self) -> tuple[np.ndarray, np.ndarray, BinomialTable]:
        """``(neighbours, sampler_row, sampler)``: what the compiled repulsion (:func:`robotherd.chain.swarm.repel`)
        takes."""
        return self.neighbours, self.sampler_row, self.sampler

    def as_dict(self) -> dict[tuple[int, int], float]:
        """The rates as a ``{(v, u): beta}`` mapping."""
        return {
            (v, int(u)): float(b)
            for v, (row, brow) in enumerate(zip(self.neighbours, self.beta))
            for u, b in zip(row, brow)
            if u >= 0
        }


@dataclass(frozen=True, eq=False)
class Graph:
    """A strongly connected directed graph with self-edges and the leader's action table.

    Build one with :func:`grid` or :func:`from_adjacency`; the constructor expects already validated parts.

    Attributes:
        n_vertices: M.
        neighbours: for each vertex, its out-neighbours other than itself, in increasing order.
        move: ``(M, A)`` int64, ``move[v, a]`` is the leader's vertex after action ``a`` at ``v``.
        valid: ``(M, A)`` bool, read-only (a property): ``valid[v, a]`` iff action ``a`` is in the paper's
            ``A_v`` (eq. 4), i.e. it moves the leader along an out-edge of ``v`` (``move[v, a] != v``) or is Stay.
            On a grid the moves off the grid are not available (at the corner 0 of the 2x2 grid: Right, Down,
            Stay); on a general graph ``Edge{k}`` is available iff ``k`` < the out-degree of ``v``.
        action_names: the A action names; the last one is always ``"Stay"``.
        shape: ``(rows, cols)`` for a grid, else None.
    """

    n_vertices: int
    neighbours: tuple[tuple[int, ...], ...]
    move: np.ndarray
    action_names: tuple[str, ...]
    shape: tuple[int, int] | None = None

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    @cached_property
    def valid(self) -> np.ndarray:
        """``(M, A)`` bool, read-only: the actions available at each vertex (see the class docstring)."""
        table = self.move != np.arange(self.n_vertices)[:, None]
        table[:, self.stay] = True
        table.setflags(write=False)
        return table

    @property
    def stay(self) -> int:
        """Index of the Stay action (the last one)."""
        return self.n_actions - 1

    @cached_property
    def shortest_paths(self) -> tuple[np.ndarray, np.ndarray]:
        """``(dist, first)``, both ``(M, M)`` int64 and read-only: ``dist[l, v]`` the fewest moves taking the leader
        from ``l`` to ``v`` and ``first[l, v]`` the lowest action that starts such a path (:attr:`stay` on the
        diagonal), by breadth-first search from every vertex over the moves of ``A_v``. Every entry is finite: the
        graph is strongly connected."""
        m, stay = self.n_vertices, self.stay
        dist = np.full((m, m), -1, dtype=np.int64)
        first = np.full((m, m), stay, dtype=np.int64)
        moves = [[(a, int(self.move[v, a])) for a in range(self.n_actions) if a != stay and self.move[v, a] != v]
                 for v in range(m)]
        for source in range(m):
            dist[source, source] = 0
            frontier = [source]
            while frontier:
                nxt = []
                for v in frontier:
                    for a, u in moves[v]:
                        if dist[source, u] < 0:
                            dist[source, u] = dist[source, v] + 1
                            first[source, u] = a if v == source else first[source, v]
                            nxt.append(u)
                frontier = nxt
        dist.setflags(write=False)
        first.setflags(write=False)
        return dist, first

    @property
    def edges(self) -> tuple[tuple[int, int], ...]:
        """The edges ``(v, u)`` with ``u != v``, in vertex then neighbour order."""
        return tuple((v, u) for v, nbrs in enumerate(self.neighbours) for u in nbrs)

    def rates(self, beta: float | Mapping[tuple[int, int], float]) -> EdgeRates:
        """Check ``beta`` (one value for all edges, or a ``{(v, u): beta}`` mapping over every edge) and pad it.

        Raises:
            ValueError: naming the edge whose rate is not a finite number > 0, a mapping key that is no edge, an
                edge the mapping misses, or the vertex whose out-rates sum to 1 or more.
        """
        edges = self.edges
        if isinstance(beta, Mapping):
            keys = {(int(v), int(u)) for v, u in beta}
            extra = sorted(keys - set(edges))
            if extra:
                raise ValueError(f"beta names {extra[0]}, which is not an edge of this graph; edges are {list(edges)}")
            missing = [e for e in edges if e not in keys]
            if missing:
                raise ValueError(f"beta has no rate for edge {missing[0]}; give one for every edge or a single value")
            values = {(int(v), int(u)): b for (v, u), b in beta.items()}
        else:
            values = {e: beta for e in edges}
        k_max = max(len(n) for n in self.neighbours)
        m = self.n_vertices
        neighbours = np.full((m, k_max), -1, dtype=np.int64)
        rates = np.zeros((m, k_max))
        conditional = np.zeros((m, k_max))
        for v, nbrs in enumerate(self.neighbours):
            left = 1.0
            for k, u in enumerate(nbrs):
                b = values[(v, u)]
                if isinstance(b, bool) or not isinstance(b, (int, float, np.number)) or not np.isfinite(b) or b <= 0:
                    raise ValueError(f"beta for edge ({v}, {u}) is {b!r}; it must be a finite number > 0")
                neighbours[v, k], rates[v, k] = u, float(b)
            total = rates[v].sum()
            if total >= 1:
                raise ValueError(
                    f"beta out of vertex {v} sums to {total:g}; the rates out of a vertex must sum to less than 1"
                )
            for k in range(len(nbrs)):
                conditional[v, k] = rates[v, k] / left
                left -= rates[v, k]
        edge = neighbours >= 0
        probabilities, rows = np.unique(conditional[edge], return_inverse=True)
        sampler_row = np.zeros((m, k_max), dtype=np.int64)
        sampler_row[edge] = rows
        return EdgeRates(neighbours, rates, conditional, binomial_table(probabilities), sampler_row)

    def to_dict(self) -> dict:
        """A JSON-ready description (adjacency with self-edges, and the grid shape if any)."""
        return {
            "adjacency": [sorted((v, *nbrs)) for v, nbrs in enumerate(self.neighbours)],
            "shape": list(self.shape) if self.shape else None,
        }

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Graph) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(json.dumps(self.to_dict()))

    def __repr__(self) -> str:
        if self.shape:
            return f"grid({self.shape[0]}, {self.shape[1]})"
        return f"from_adjacency({self.to_dict()['adjacency']})"


def grid(rows: int, cols: int) -> Graph:
    """The ``rows x cols`` grid graph, vertices row-major from the top-left, actions Left/Right/Up/Down/Stay.

    A move off the grid leaves the leader in place.
    """
    for name, value in (("rows", rows), ("cols", cols)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"grid {name} is {value!r}; it must be an integer >= 1")
    if rows * cols < 2:
        raise ValueError(f"grid {rows}x{cols} has one cell; a herding graph needs at least 2 vertices")
    m = rows * cols
    move = np.empty((m, len(GRID_ACTIONS)), dtype=np.int64)
    neighbours = []
    for v in range(m):
        r, c = divmod(v, cols)
        move[v] = (
            v - 1 if c > 0 else v,
            v + 1 if c < cols - 1 else v,
            v - cols if r > 0 else v,
            v + cols if r < rows - 1 else v,
            v,
        )
        neighbours.append(tuple(sorted({int(u) for u in move[v, :4]} - {v})))
    move.setflags(write=False)
    return Graph(m, tuple(neighbours), move, GRID_ACTIONS, (int(rows), int(cols)))


def from_adjacency(adjacency: Sequence[Iterable[int]] | Mapping[int, Iterable[int]]) -> Graph:
    """A general graph from its adjacency list: ``adjacency[v]`` lists the heads of the edges out of ``v``.

    Every vertex must list itself (the self-edge) and the graph must be strongly connected.

    Raises:
        ValueError: naming the vertex with a missing self-edge or an out-of-range neighbour, or a vertex that
            cannot be reached from vertex 0 or cannot reach it.
    """
    if isinstance(adjacency, Mapping):
        m = len(adjacency)
        if sorted(adjacency) != list(range(m)):
            raise ValueError(f"adjacency keys are {sorted(adjacency)}; they must be the vertices 0..{m - 1}")
        rows = [adjacency[v] for v in range(m)]
    else:
        rows = list(adjacency)
        m = len(rows)
    if m < 2:
        raise ValueError(f"adjacency has {m} vertices; a herding graph needs at least 2")
    heads: list[set[int]] = []
    for v, row in enumerate(rows):
        row = list(row)
        for u in row:
            if isinstance(u, bool) or not isinstance(u, (int, np.integer)) or not 0 <= u < m:
                raise ValueError(f"vertex {v} has an edge to {u!r}; vertices are integers 0..{m - 1}")
        if v not in row:
            raise ValueError(f"vertex {v} has no self-edge; every vertex must list itself in its adjacency")
        heads.append({int(u) for u in row})
    _check_strongly_connected(heads)
    neighbours = tuple(tuple(sorted(h - {v})) for v, h in enumerate(heads))
    k_max = max(len(n) for n in neighbours)
    move = np.tile(np.arange(m, dtype=np.int64)[:, None], (1, k_max + 1))
    for v, nbrs in enumerate(neighbours):
        move[v, : len(nbrs)] = nbrs
    move.setflags(write=False)
    names = tuple(f"Edge{k}" for k in range(k_max)) + ("Stay",)
    return Graph(m, neighbours, move, names)


def load_graph(path: str | Path) -> Graph:
    """Read a graph from a JSON file: ``{"grid": [rows, cols]}`` or ``{"adjacency": [[...], ...]}``."""
    path = Path(path)
    try:
        spec = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"graph file {str(path)!r} does not exist") from None
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"graph file {str(path)!r} is not readable JSON: {error}") from None
    if isinstance(spec, dict) and isinstance(spec.get("grid"), list) and len(spec["grid"]) == 2:
        return grid(*spec["grid"])
    if isinstance(spec, dict) and isinstance(spec.get("adjacency"), list):
        return from_adjacency(spec["adjacency"])
    raise ValueError(
        f"graph file {str(path)!r} must hold {{\"grid\": [rows, cols]}} or {{\"adjacency\": [[...], ...]}}"
    )


def _check_strongly_connected(heads: list[set[int]]) -> None:
    m = len(heads)
    tails: list[set[int]] = [set() for _ in range(m)]
    for v, h in enumerate(heads):
        for u in h:
            tails[u].add(v)
    for edges, message in ((heads, "cannot be reached from vertex 0"), (tails, "cannot reach vertex 0")):
        seen, frontier = {0}, [0]
        while frontier:
            for u in edges[frontier.pop()]:
                if u not in seen:
                    seen.add(u)
                    frontier.append(u)
        if len(seen) < m:
            raise ValueError(f"graph is not strongly connected: vertex {min(set(range(m)) - seen)} {message}")
