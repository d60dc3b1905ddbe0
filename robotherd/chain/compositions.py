"""Ranking compositions: the rows of the tables indexed by distribution.

A *composition* of ``s`` into ``M`` parts is ``f = (f_0, ..., f_{M-1})``, whole ``f_v >= 0``, ``sum f = s``; there
are ``C(s+M-1, M-1)`` of them. The combinatorial number system ranks them: the partial sums
``c_j = f_0 + ... + f_j + j`` (``j < M-1``) increase strictly within ``0 .. s+M-2``, and

    rank(f) = sum_{j < M-1} C(c_j, j+1)

is a bijection onto ``0 .. C(s+M-1, M-1) - 1`` (``M = 1``: the one composition has rank 0). :func:`rank` and
:func:`unrank` are compiled (numba) and read the binomials from a table (:func:`binomials`), so a rank costs
``M - 1`` additions; :func:`ranks` ranks many at once and :func:`all_compositions` lists them in rank order.

**Level index** (:class:`LevelIndex`): the rows of a table over the discretized distributions
``F_v = floor(D n_v / N + 1/2)`` of ``N`` followers (``N = None``: the mean field, any fractions ``S``). ``sum F``
is ``D`` up to rounding: each ``F_v`` is within 1/2 of ``D S_v``, so ``D - M/2 < sum F <= D + M/2``. The rows are

* ``0 .. C-1``: every composition of ``D``, by rank (``C = C(D+M-1, M-1)``), and
* ``C .. C+E-1``: the ``E`` level vectors with ``sum F != D`` that rounding reaches (:func:`reachable_off_sum`),
  in increasing order of their code ``sum_v F_v (D+1)^(M-1-v)``, found through a lookup array per sum indexed by
  the rank among the compositions of that sum (a binary search per step would cost the trainer a third of its
  speed).

``F`` is reachable at ``N`` iff some composition ``n`` of ``N`` rounds to it: each level ``phi`` is the rounding of
the counts ``lo(phi) .. hi(phi)`` (an interval, as the rounding is monotone), so iff ``sum lo(F_v) <= N <=
sum hi(F_v)``. For the mean field the intervals are real, ``D S_v in [phi - 1/2, phi + 1/2)`` clipped to
``[0, D]``. :func:`level_row` gives a level vector's row (-1 for one outside the index); the memory of a table is
``(C + E) M A`` values instead of ``(D+1)^M M A``: on the 3x3 grid at D = N = 10, 43,758 rows for 11^9 = 2.36e9.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

DENSE_MAP_LIMIT = 2 ** 20
"""Largest ``(D+1)^M`` for which a :class:`LevelIndex` keeps a dense code-to-row map (8 MB of int64)."""

__all__ = ["DENSE_MAP_LIMIT", "LevelIndex", "all_compositions", "binomials", "count", "level_codes_fit", "level_row",
           "rank", "ranks", "reachable_off_sum", "unrank"]


def count(total: int, parts: int) -> int:
    """``C(total + parts - 1, parts - 1)``, the number of compositions of ``total`` into ``parts`` parts."""
    if total < 0 or parts < 1:
        raise ValueError(f"compositions need total >= 0 and parts >= 1, got total={total}, parts={parts}")
    return math.comb(total + parts - 1, parts - 1)


def binomials(total: int, parts: int) -> np.ndarray:
    """``table[x, k] = C(x, k)`` (int64) for ``x < total + parts`` and ``k <= parts``: what :func:`rank` needs for
    compositions of up to ``total`` into ``parts`` parts."""
    if count(total, parts) >= 2 ** 62:
        raise ValueError(f"C({total + parts - 1}, {parts - 1}) compositions overflow 64-bit ranks")
    return np.array([[math.comb(x, k) for k in range(parts + 1)] for x in range(total + parts)], dtype=np.int64)


@numba.njit(cache=True, inline="always")
def rank(f, table):
    """The rank of the composition ``f`` (int array) among the compositions of ``sum(f)`` into ``len(f)`` parts."""
    r = 0
    c = -1
    for j in range(f.shape[0] - 1):
        c += f[j] + 1
        r += table[c, j + 1]
    return r


@numba.njit(cache=True)
def unrank(r, total, table, out):
    """Write into ``out`` (int64, length M) the composition of ``total`` with rank ``r`` (the inverse of
    :func:`rank`): the largest ``c_j < c_{j+1}`` with ``C(c_j, j+1) <= r`` for ``j = M-2 .. 0``, greedily."""
    m = out.shape[0]
    upper = total + m - 1  # c_{M-1}, one past the last partial sum
    for j in range(m - 2, -1, -1):
        c = upper - 1
        while table[c, j + 1] > r:
            c -= 1
        r -= table[c, j + 1]
        out[j + 1] = upper - c - 1
        upper = c
    out[0] = upper
    return out


def all_compositions(total: int, parts: int) -> np.ndarray:
    """Every composition of ``total`` into ``parts`` parts, ``(C, parts)`` int64, row ``k`` the one of rank ``k``."""
    rows = np.zeros((1, 0), dtype=np.int64)
    left = np.array([total], dtype=np.int64)
    for _ in range(parts - 1):
        sizes = left + 1
        which = np.repeat(np.arange(len(left)), sizes)
        first = np.arange(sizes.sum()) - np.repeat(np.cumsum(sizes) - sizes, sizes)
        rows = np.column_stack([rows[which], first])
        left = left[which] - first
    rows = np.column_stack([rows, left])
    ordered = np.empty_like(rows)
    ordered[ranks(rows, total)] = rows
    return ordered


def ranks(compositions, total: int) -> np.ndarray:
    """The ranks (int64, shape ``(...)``) of compositions of ``total``, ``(..., M)`` (not checked)."""
    rows = np.asarray(compositions, dtype=np.int64)
    flat = rows.reshape(-1, rows.shape[-1])
    return _rank_rows(np.ascontiguousarray(flat), binomials(total, rows.shape[-1])).reshape(rows.shape[:-1])


@numba.njit(cache=True)
def _rank_rows(rows, table):
    out = np.empty(rows.shape[0], dtype=np.int64)
    for i in range(rows.shape[0]):
        out[i] = rank(rows[i], table)
    return out


def _level_intervals(D: int, n_agents: int | None) -> tuple[np.ndarray, np.ndarray]:
    """For each level ``phi = 0..D``, the interval ``[lo, hi]`` of what rounds to it, in units where a test is
    ``sum lo <= total <= sum hi``: counts at ``N`` (``lo > hi`` when no count rounds to ``phi``), or, for the mean
    field, doubled ``D S_v`` with the open upper end made closed by subtracting one (whole numbers: ``2 D S_v`` in
    ``[2 phi - 1, 2 phi + 1)`` holds a point iff the sums allow ``2D``; see :func:`reachable_off_sum`)."""
    phi = np.arange(D + 1, dtype=np.int64)
    if n_agents is None:
        return np.maximum(2 * phi - 1, 0), np.where(phi == D, 2 * D, 2 * phi + 1)
    # floor(D n / N + 1/2) >= phi  <=>  n >= N (2 phi - 1) / (2 D): the first count of each level, in O(D), not O(N)
    first = np.maximum(-(-(n_agents * (2 * phi - 1)) // (2 * D)), 0)
    return first, np.append(first[1:] - 1, n_agents)


@numba.njit(cache=True)
def _off_sum_codes(parts, D, lo, hi, total, strict, out):
    """Depth-first search over level vectors with ``sum lo <= total``; codes of the reachable ones whose sum is not
    D into ``out`` (grown by doubling), returned trimmed. ``strict``: the upper test is ``total < sum hi``."""
    f = np.zeros(parts, dtype=np.int64)
    sum_lo = np.zeros(parts + 1, dtype=np.int64)
    sum_hi = np.zeros(parts + 1, dtype=np.int64)
    n_out = 0
    v = 0
    f[0] = -1
    while v >= 0:
        f[v] += 1
        if f[v] > D:
            v -= 1
            continue
        if lo[f[v]] > hi[f[v]]:
            continue  # no count rounds to this level
        if sum_lo[v] + lo[f[v]] > total:
            v -= 1  # higher levels only raise lo: no larger f[v] fits either
            continue
        sum_lo[v + 1] = sum_lo[v] + lo[f[v]]
        sum_hi[v + 1] = sum_hi[v] + hi[f[v]]
        if v < parts - 1:
            v += 1
            f[v] = -1
            continue
        s = 0
        code = 0
        for k in range(parts):
            s += f[k]
            code = code * (D + 1) + f[k]
        upper_ok = total < sum_hi[parts] if strict else total <= sum_hi[parts]
        if s != D and upper_ok:
            if n_out == out.shape[0]:
                grown = np.empty(2 * out.shape[0], dtype=np.int64)
                for i in range(n_out):  # not grown[:n_out] = out: its shape check compiles 3 s of error message
                    grown[i] = out[i]
                out = grown
            out[n_out] = code
            n_out += 1
    return out[:n_out]


def level_codes_fit(D: int, parts: int) -> bool:
    """Whether the level vectors' codes ``sum_v F_v (D+1)^(M-1-v)`` over ``parts`` cells fit: ``(D+1)^M < 2^62``."""
    return (D + 1) ** parts < 2 ** 62


def reachable_off_sum(D: int, parts: int, n_agents: int | None) -> np.ndarray:
    """Sorted codes ``sum_v F_v (D+1)^(M-1-v)`` (int64) of the level vectors with ``sum F != D`` that the rounding
    ``F_v = floor(D n_v / N + 1/2)`` of some composition of ``N = n_agents`` over ``parts`` cells gives
    (``None``: of some fractions, the mean field)."""
    if not level_codes_fit(D, parts):
        largest = next(d for d in range(D, 0, -1) if level_codes_fit(d, parts)) if level_codes_fit(1, parts) else 0
        remedy = f"lower D to {largest} or less" if largest else "use a graph of fewer than 62 vertices"
        raise ValueError(f"D={D} on M={parts} vertices gives (D+1)^M = {D + 1}^{parts} level codes, over the 64 bits "
                         f"of a code: {remedy}")
    lo, hi = _level_intervals(D, n_agents)
    total, strict = (2 * D, parts > 1) if n_agents is None else (n_agents, False)
    codes = _off_sum_codes(parts, D, lo.astype(np.int64), hi.astype(np.int64), total, strict,
                           np.empty(1024, dtype=np.int64))
    return np.sort(codes)


@numba.njit(cache=True, inline="always")
def level_row(f, D, dense, table, starts, lookup, first_sum):
    """The row of the level vector ``f`` in a :class:`LevelIndex` (its ``D`` and ``kernel``), -1 when ``f`` is not
    in it. With a ``dense`` map (small grids) the row is ``dense[code(f)]``, one load and no data-dependent branch.
    Otherwise one pass computes the sum ``s`` and the rank of ``f`` among the compositions of ``s``; at ``s = D``
    the rank is the row, else ``lookup`` maps it to the row (no search: a step of the trainer computes a row)."""
    m = f.shape[0]
    if dense.shape[0] > 0:
        code = 0
        for j in range(m):
            code = code * (D + 1) + f[j]
        return dense[code]
    s = 0
    r = 0
    c = -1
    limit = table.shape[0]
    for j in range(m):
        x = f[j]
        s += x
        if j < m - 1:
            c += x + 1
            if c < limit:  # beyond it the sum is past every indexed one and the rank is not used
                r += table[c, j + 1]
    if s == D:
        return r
    k = s - first_sum
    if k < 0 or k >= starts.shape[0] - 1 or starts[k] == starts[k + 1]:
        return -1
    return lookup[starts[k] + r]


@dataclass(frozen=True, eq=False)
class LevelIndex:
    """The rows of a table over discretized distributions (see the module docstring).

    Attributes:
        D: the discretization.
        parts: M, the number of cells.
        n_agents: N, or None for the mean field.
        off_sum: :func:`reachable_off_sum`, the codes of rows ``C, C+1, ...`` (int64, read-only).
        table: :func:`binomials` for compositions of up to the largest sum in the index (int64, read-only).
        first_sum, starts, lookup: for each sum ``s = first_sum + k`` of an off-sum row, ``lookup[starts[k] +
            rank]`` is the row of the composition of ``s`` with that rank, or -1 (``starts[k] == starts[k+1]``:
            no row has that sum). The lookup holds ``C(s+M-1, M-1)`` entries per such sum.
        dense: when ``(D+1)^M <= DENSE_MAP_LIMIT``, the row (or -1) of every code ``sum_v F_v (D+1)^(M-1-v)``,
            int64, read-only; else empty. (On the 2x2 grid this keeps a row at the cost of the dense table's.)
    """

    D: int
    parts: int
    n_agents: int | None
    off_sum: np.ndarray
    table: np.ndarray
    first_sum: int
    starts: np.ndarray
    lookup: np.ndarray
    dense: np.ndarray

    @classmethod
    def build(cls, D: int, parts: int, n_agents: int | None) -> LevelIndex:
        if D < 1 or parts < 1 or (n_agents is not None and n_agents < 1):
            raise ValueError(f"a level index needs D >= 1, M >= 1 and N >= 1 (or None), got D={D}, M={parts}, "
                             f"N={n_agents}")
        if n_agents is not None and (2 * D + 1) * n_agents >= 2 ** 62:
            raise ValueError(f"D={D} and N={n_agents} overflow the 64-bit levels ((2D+1) N must be below 2^62)")
        off_sum = reachable_off_sum(D, parts, n_agents)
        levels = _decode(off_sum, D, parts)
        sums = levels.sum(axis=1)
        first, last = (int(sums.min()), int(sums.max())) if len(sums) else (D, D)
        table = binomials(max(D, last), parts)
        starts, pieces = [0], []
        for s in range(first, last + 1):
            here = np.flatnonzero(sums == s)
            piece = np.full(count(s, parts) if here.size else 0, -1, dtype=np.int64)
            if here.size:
                piece[ranks(levels[here], s)] = count(D, parts) + here
            pieces.append(piece)
            starts.append(starts[-1] + piece.size)
        lookup = np.concatenate(pieces) if pieces else np.zeros(0, dtype=np.int64)
        starts = np.array(starts, dtype=np.int64)
        dense = np.zeros(0, dtype=np.int64)
        if (D + 1) ** parts <= DENSE_MAP_LIMIT:
            dense = np.full((D + 1) ** parts, -1, dtype=np.int64)
            codes = np.concatenate([all_compositions(D, parts) @ (D + 1) ** np.arange(parts - 1, -1, -1), off_sum])
            dense[codes] = np.arange(len(codes))
        for array in (off_sum, table, starts, lookup, dense):
            array.setflags(write=False)
        return cls(int(D), int(parts), None if n_agents is None else int(n_agents), off_sum, table, first, starts,
                   lookup, dense)

    @property
    def n_compositions(self) -> int:
        """``C(D+M-1, M-1)``: the rows of the level vectors that sum to D."""
        return count(self.D, self.parts)

    @property
    def size(self) -> int:
        """Number of rows."""
        return self.n_compositions + len(self.off_sum)

    @property
    def kernel(self) -> tuple:
        """``(dense, table, starts, lookup, first_sum)``: what :func:`level_row` takes after ``f`` and ``D``."""
        return self.dense, self.table, self.starts, self.lookup, self.first_sum

    def row(self, levels) -> int:
        """The row of one level vector (ValueError if it is not in the index)."""
        f = np.asarray(levels, dtype=np.int64)
        if f.shape != (self.parts,) or np.any(f < 0) or np.any(f > self.D):
            raise ValueError(f"levels {f.tolist()} must be {self.parts} whole numbers in 0..{self.D}")
        row = level_row(f, self.D, *self.kernel)
        if row < 0:
            raise ValueError(f"levels {f.tolist()} (sum {int(f.sum())}) are not reachable with D={self.D}, "
                             f"N={self.n_agents}")
        return int(row)

    def levels(self) -> np.ndarray:
        """The level vector of every row, ``(size, M)`` int64."""
        return np.vstack([all_compositions(self.D, self.parts), _decode(self.off_sum, self.D, self.parts)])


def _decode(codes: np.ndarray, D: int, parts: int) -> np.ndarray:
    """Level vectors ``(len(codes), M)`` of codes ``sum_v F_v (D+1)^(M-1-v)``."""
    digits = np.empty((len(codes), parts), dtype=np.int64)
    code = np.asarray(codes, dtype=np.int64).copy()
    for v in range(parts - 1, -1, -1):
        code, digits[:, v] = np.divmod(code, D + 1)
    return digits
