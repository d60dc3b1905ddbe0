"""The count chain of :mod:`robotherd.swarm` stepped in JAX: thousands of episodes at once, for training.

The semantics are the count core's (design.md), one episode per batch entry:

==============  =====================================================================================================
state           counts ``n`` (M,) int32 summing to the episode's N, the leader's vertex ``l``, the goal ``g`` (a
                composition of ``G = target_levels``: the target fractions are ``T = g / G``), N, the iteration t
action          ``a`` in ``0..A-1``, the graph's table (:attr:`robotherd.graph.Graph.move`); the leader goes to
                ``move[l, a]``; on Stay the ``n_l`` followers at ``l`` are repelled by one multinomial draw,
                ``(m_1, .., m_K, stay) ~ Multinomial(n_l; beta_(l,u_1), .., beta_(l,u_K), 1 - sum beta)``, as K
                sequential binomials ``m_k ~ Bin(n_l - m_1 - .. - m_{k-1}, c_k)``, ``c_k`` the rates' conditional
                probabilities (:attr:`robotherd.graph.EdgeRates.conditional`); a move changes no count
committed       with ``commit_stays``, a Stay that moves no follower is repeated until one leaves (the tabular
                learner's committed Stays, :mod:`robotherd.learning.tabular.config`): one step is then ``K`` Stays,
                ``K ~ Geometric(1 - (1 - b_l)^{n_l})`` on 1, 2, .. (``b_l = sum_u beta_(l,u)``, the share one Stay
                sends out), the last of them drawn conditioned on a follower leaving (:meth:`JaxChain.commit`); a
                greedy policy reads the same state after a Stay that moved nobody, so it Stays again: its runs are
                those of the plain chain, in fewer decisions
reward          -1 per iteration (the recipe's ``time`` reward): ``-K`` for ``K`` committed Stays
terminated      after the step, exact target: ``n = N g / G``; with a ``tv``: ``TV = 1/2 sum_v |n_v / N - T_v| <=
                tv`` (:func:`robotherd.chain.task.counts_terminal`'s rule, its tolerance
                :data:`~robotherd.chain.task.TV_TOLERANCE` included), tested in integers, ``sum_v |G n_v - N g_v|
                <= floor(2 N G (tv + TV_TOLERANCE))`` (the bound tabulated per N in float64: exact); else ``MSE =
                mean_v (n_v / N - T_v)^2 < mu``, tested in integers scaled by ``(N G)^2`` (``sum_v (G n_v - N
                g_v)^2 < mu M (N G)^2``; exact in float32 to ``N G`` of a few thousand)
truncated       after ``max_steps`` iterations (committed Stays that would run past it end there, the counts as
                they were)
start           N uniform among ``n_agents``; the counts uniform over the compositions of N (stars and bars: the
                ``M - 1`` bars at the smallest of ``N + M - 1`` uniforms); the goal uniform over the compositions of
                G; the leader uniform over the vertices. With ``near_starts = p > 0``, with probability p the counts
                are instead near the goal: robot ``r = 0..N-1`` is placed at the goal's vertex ``v`` with
                ``N c_{v-1} <= (r + 1/2) G < N c_v`` (``c`` the cumulative goal; the goal's counts ``N g / G`` when
                G divides N), then each robot moves with probability ``q ~ U[0, near_spread]`` to a vertex uniform
                over all M (the uniform starts rarely come within a few robots of the goal, where one wasted move
                is a large share of the optimum's few iterations)
autoreset       same-step: a step that terminates or truncates returns the next episode's start state (the flags
                say that it ended), as purejaxrl's and Gymnasium's ``next_step`` mode
==============  =====================================================================================================

Binomial draws: for ``n <= min(max N, 256)`` one uniform ``U`` inverted through the rates' tabulated CDF (the
rows of :func:`robotherd.sampling.binomial_table`, the count core's own tables, as float32: ``m = #{x : F(x) <=
U}``, the smallest ``x`` with ``U < F(x)``); above that ``jax.random.binomial``. Every draw comes from the
``jax.random`` key handed to :func:`step`, split per episode, so one key gives one trajectory on any device.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from robotherd.chain.graph import Graph
from robotherd.chain.sampling import TABLE_N
from robotherd.chain.task import TV_TOLERANCE
from robotherd.learning.neural.network import GraphArrays

__all__ = ["EnvSpec", "EnvState", "JaxChain"]


@dataclass(frozen=True, eq=False)
class EnvSpec:
    """The episodes a training run draws (module docstring).

    Attributes:
        graph: the graph.
        beta: the repulsion rate, one for every edge or a ``{(v, u): beta}`` mapping.
        n_agents: the swarm sizes N, one drawn uniformly per episode.
        exact: episodes end on the exact target counts (``G`` must divide every N), else on ``TV <= tv`` when
            ``tv`` is given, else on ``MSE < mu``.
        mu: the MSE threshold (dimensionless) when not exact and no ``tv``.
        target_levels: G, the targets are the compositions of G divided by G.
        max_steps: iterations per episode at most.
        tv: the total-variation threshold, in (0, 1) (None: no TV rule).
        near_starts: p, the share of episodes started near their goal (module docstring; 0: none).
        near_spread: the largest probability ``q`` of a robot being moved away from the goal in a near start.
        commit_stays: a Stay that moves no follower is repeated until one leaves, in the same step (module
            docstring).
    """

    graph: Graph
    beta: float | Mapping
    n_agents: tuple[int, ...]
    exact: bool
    mu: float
    target_levels: int
    max_steps: int
    tv: float | None = None
    near_starts: float = 0.0
    near_spread: float = 0.25
    commit_stays: bool = False

    def __post_init__(self) -> None:
        if self.tv is not None:
            if isinstance(self.tv, bool) or not isinstance(self.tv, (int, float)) or not 0 < self.tv < 1:
                raise ValueError(f"tv is {self.tv!r}; it must be a number in (0, 1) (a total variation)")
            if self.exact:
                raise ValueError(f"tv={self.tv!r} and exact=True are two terminal rules; give one of them")
        for name in ("near_starts", "near_spread"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} is {getattr(self, name)!r}; it must be in [0, 1]")
        if not self.n_agents or any(isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1
                                    for n in self.n_agents):
            raise ValueError(f"n_agents is {self.n_agents!r}; it must be one or more integers >= 1")
        if self.exact:
            bad = [n for n in self.n_agents if n % self.target_levels]
            if bad:
                raise ValueError(f"an exact target g/{self.target_levels} needs whole counts N g/"
                                 f"{self.target_levels}: N={bad[0]} is not a multiple of {self.target_levels}")


class EnvState(NamedTuple):
    """One episode's state (batched: a leading axis on every field)."""

    counts: jax.Array
    leader: jax.Array
    goal: jax.Array
    n_agents: jax.Array
    t: jax.Array


class JaxChain:
    """The batched count chain of one :class:`EnvSpec` (module docstring); its methods are pure and jit-able.

    Attributes:
        spec: the episodes.
        graph: the network's :class:`GraphArrays` of the graph, as JAX arrays.
    """

    def __init__(self, spec: EnvSpec):
        self.spec = spec
        g = spec.graph
        rates = g.rates(spec.beta)
        self.graph = GraphArrays.of(g).to(jnp)
        self._n_max = max(spec.n_agents)
        self._n_table = min(self._n_max, TABLE_N)
        sampler = rates.sampler
        width = self._n_table + 1
        cdf = np.ones((sampler.p.size, width, width), dtype=np.float32)
        for i in range(sampler.p.size):
            for n in range(width):
                row = sampler.cdf[sampler.start[i, n]:sampler.stop[i, n]]
                cdf[i, n, :row.size - 1] = row[:-1]  # the last entry takes the tail: never compared
        self._cdf = jnp.asarray(cdf)
        edge = rates.neighbours >= 0
        self._edge = jnp.asarray(edge)
        self._to = jnp.asarray(np.where(edge, rates.neighbours, np.arange(g.n_vertices)[:, None]).astype(np.int32))
        self._row = jnp.asarray(rates.sampler_row.astype(np.int32))
        self._p = jnp.asarray(rates.conditional.astype(np.float32))
        leave = rates.beta.sum(axis=1)
        self._log_keep = jnp.asarray(np.log1p(-leave).astype(np.float32))
        with np.errstate(divide="ignore"):  # a padded neighbour, or an edge of rate 0: never the leaver's
            self._log_share = jnp.asarray(np.log(rates.beta / np.where(leave > 0, leave, 1.0)[:, None])
                                          .astype(np.float32))
        self._sizes = jnp.asarray(np.array(spec.n_agents, dtype=np.int32))
        self._distance = jnp.asarray(g.shortest_paths[0].astype(np.float32))
        if spec.tv is not None:  # floor(2 N G (tv + tolerance)) for N = 0 .. max N (module docstring)
            scale = 2.0 * np.arange(self._n_max + 1, dtype=np.float64) * spec.target_levels
            self._tv_bound = jnp.asarray(np.floor(scale * (spec.tv + TV_TOLERANCE)).astype(np.int32))

    @property
    def n_vertices(self) -> int:
        return self.spec.graph.n_vertices

    def _composition(self, key, total, most: int):
        """A uniform composition of ``total`` (<= ``most``) into M parts (stars and bars)."""
        m = self.n_vertices
        slots = most + m - 1
        u = jnp.where(jnp.arange(slots) < total + m - 1, jax.random.uniform(key, (slots,)), 2.0)
        bars = jnp.sort(jax.lax.top_k(-u, m - 1)[1])
        edges = jnp.concatenate([jnp.array([-1]), bars, jnp.array([total + m - 1])])
        return (jnp.diff(edges) - 1).astype(jnp.int32)

    def _near(self, key, n, goal):
        """Counts of ``n`` robots near ``goal`` (the module docstring's near start)."""
        k_spread, k_moved, k_to = jax.random.split(key, 3)
        m = self.n_vertices
        robot = jnp.arange(self._n_max)
        cumulative = jnp.cumsum(goal)
        at = jnp.sum(2 * n * cumulative[None, :] <= (2 * robot[:, None] + 1) * self.spec.target_levels, axis=1)
        spread = jax.random.uniform(k_spread) * self.spec.near_spread
        moved = jax.random.uniform(k_moved, (self._n_max,)) < spread
        vertex = jnp.where(moved, jax.random.randint(k_to, (self._n_max,), 0, m), at)
        placed = (vertex[:, None] == jnp.arange(m)[None, :]) & (robot < n)[:, None]
        return placed.sum(axis=0).astype(jnp.int32)

    def reset(self, key) -> EnvState:
        """A fresh episode's start (one episode; :func:`jax.vmap` it for a batch)."""
        k_n, k_counts, k_goal, k_leader = jax.random.split(key, 4)
        n = self._sizes[jax.random.randint(k_n, (), 0, self._sizes.size)]
        counts = self._composition(k_counts, n, self._n_max)
        goal = self._composition(k_goal, self.spec.target_levels, self.spec.target_levels)
        leader = jax.random.randint(k_leader, (), 0, self.n_vertices).astype(jnp.int32)
        if self.spec.near_starts > 0:  # its own keys: without near starts the draws are those of before
            k_which, k_near = jax.random.split(jax.random.fold_in(key, 1))
            near = jax.random.uniform(k_which) < self.spec.near_starts
            counts = jnp.where(near, self._near(k_near, n, goal), counts)
        return EnvState(counts, leader, goal, n, jnp.int32(0))

    def _binomial(self, key, n, k, vertex):
        """``Bin(n, c_k)`` of the k-th neighbour of ``vertex`` (module docstring)."""
        k_table, k_big = jax.random.split(key)
        row = self._cdf[self._row[vertex, k], jnp.minimum(n, self._n_table)]
        drawn = jnp.sum(row <= jax.random.uniform(k_table)).astype(jnp.int32)
        if self._n_max > self._n_table:
            big = jax.random.binomial(k_big, n.astype(jnp.float32), self._p[vertex, k]).astype(jnp.int32)
            drawn = jnp.where(n <= self._n_table, drawn, big)
        return drawn

    def repel(self, key, counts, vertex):
        """The counts after a Stay at ``vertex`` (the sequential binomials of the module docstring)."""
        remaining = counts[vertex]
        keys = jax.random.split(key, self._to.shape[1])
        for k in range(self._to.shape[1]):
            moved = jnp.where(self._edge[vertex, k], self._binomial(keys[k], remaining, k, vertex), 0)
            counts = counts.at[self._to[vertex, k]].add(moved)
            remaining = remaining - moved
        return counts.at[vertex].set(remaining)

    def commit(self, key, counts, vertex, budget):
        """``(counts', stays)``: Stays at ``vertex`` repeated until a follower leaves, ``budget`` of them at most
        (the committed Stays of the module docstring; the counts unchanged when none leaves within the budget).

        With ``n = n_vertex``, ``b`` the share one Stay sends out and ``p = 1 - (1 - b)^n`` the chance that a Stay
        moves someone, ``K = 1 + floor(ln U / ln(1 - p))`` (``U`` uniform in (0, 1]) is geometric on 1, 2, ..
        with ``P(K = k) = (1 - p)^{k-1} p``. The last Stay's draw, conditioned on a follower leaving, is the
        plain repulsion told apart by its *first leaver* ``J``, the first of the ``n`` followers (in any fixed
        order) to go: ``P(J = j) = (1 - b)^{j-1} b / p`` on ``1..n``, drawn by inverting ``P(J <= j) = (1 - (1 -
        b)^j) / p``. The ``J - 1`` before it stay, it goes to neighbour ``u`` with probability ``beta_(v,u) / b``,
        and the ``n - J`` after it are repelled as in a plain Stay (:meth:`repel`): jointly, the multinomial of
        one Stay given that not all stay."""
        k_run, k_first, k_where, k_rest = jax.random.split(key, 4)
        n = counts[vertex]
        log_keep = self._log_keep[vertex]
        log_none = n.astype(jnp.float32) * log_keep  # ln(1 - p): 0 on an empty cell, where no Stay moves anyone
        p = -jnp.expm1(log_none)
        u = 1.0 - jax.random.uniform(k_run)
        stays = jnp.where(log_none < 0, 1.0 + jnp.floor(jnp.log(u) / jnp.where(log_none < 0, log_none, -1.0)),
                          jnp.inf)
        changed = stays <= budget
        stays = jnp.minimum(stays, budget).astype(jnp.int32)
        first = jnp.ceil(jnp.log1p(-jax.random.uniform(k_first) * p) / log_keep)
        first = jnp.clip(jnp.nan_to_num(first), 1, jnp.maximum(n, 1)).astype(jnp.int32)
        where = self._to[vertex, jax.random.categorical(k_where, self._log_share[vertex])]
        moved = self.repel(k_rest, counts.at[vertex].set(jnp.maximum(n - first, 0)), vertex)
        moved = moved.at[vertex].add(first - 1).at[where].add(1)
        return jnp.where(changed, moved, counts), stays

    def terminal(self, counts, goal, n):
        """Whether ``counts`` meet the goal (module docstring's integer test)."""
        levels = self.spec.target_levels
        gap = counts * levels - goal * n
        if self.spec.exact:
            return jnp.all(gap == 0)
        if self.spec.tv is not None:
            return jnp.sum(jnp.abs(gap)) <= self._tv_bound[n]
        scale = (n * levels).astype(jnp.float32)
        return jnp.sum(gap.astype(jnp.float32) ** 2) < self.spec.mu * self.n_vertices * scale * scale

    def advance(self, key, state: EnvState, action):
        """``(stepped, terminated)``: the state ``action`` leads to (Stay: one repulsion drawn from ``key``, or
        with ``commit_stays`` the committed Stays, :meth:`commit`) and whether it meets the goal; no truncation, no
        reset (one episode)."""
        stay = action == self.graph.stay
        if self.spec.commit_stays:
            repelled, stays = self.commit(key, state.counts, state.leader, self.spec.max_steps - state.t)
            duration = jnp.where(stay, stays, 1)
        else:
            repelled, duration = self.repel(key, state.counts, state.leader), 1
        counts = jnp.where(stay, repelled, state.counts)
        stepped = EnvState(counts, self.graph.move[state.leader, action], state.goal, state.n_agents,
                           state.t + duration)
        return stepped, self.terminal(counts, state.goal, state.n_agents)

    def step(self, key, state: EnvState, action):
        """``(state', reward, terminated, truncated, stepped)`` after ``action`` (one episode; same-step
        autoreset): ``stepped`` is the state the action led to, which ``state'`` replaces when the episode
        ended (Gymnasium's final observation)."""
        k_repel, k_reset = jax.random.split(key)
        stepped, terminated = self.advance(k_repel, state, action)
        truncated = ~terminated & (stepped.t >= self.spec.max_steps)
        fresh = self.reset(k_reset)
        done = terminated | truncated
        following = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, stepped)
        return following, -(stepped.t - state.t).astype(jnp.float32), terminated, truncated, stepped

    def target(self, state: EnvState):
        """The target fractions ``g / G`` (float32)."""
        return state.goal.astype(jnp.float32) / self.spec.target_levels

    def total_variation(self, state: EnvState):
        """``TV = sum_v |n_v / N - T_v| / 2`` (float32; batched or not)."""
        share = state.counts.astype(jnp.float32) / state.n_agents[..., None].astype(jnp.float32)
        return 0.5 * jnp.abs(share - self.target(state)).sum(axis=-1)

    def transport(self, state: EnvState):
        """The transport bound (float32; batched or not), with ``e_v = n_v / N - T_v`` and ``d`` the graph's move
        distance (:attr:`robotherd.chain.graph.Graph.shortest_paths`)::

            W = max( sum_{e_x > 0} e_x min_{e_y < 0} d(x, y),   sum_{e_y < 0} -e_y min_{e_x > 0} d(y, x) )

        the surplus times the moves to the nearest deficit cell, or the deficit times the moves from the nearest
        surplus cell, whichever is larger. Each side is a lower bound of the earth mover's distance to the target
        (every robot in surplus has at least its nearest deficit's distance to go; every missing one comes from at
        least its nearest surplus), so ``TV <= W <= diameter TV``, and ``W = 0`` exactly on the target. Unlike the
        total variation it falls when a Stay pushes robots one move closer to where they are missing, through cells
        on target. The signs are taken in integers (``G n_v - N g_v``), so a cell on target is neither."""
        gap = state.counts * self.spec.target_levels - state.goal * state.n_agents[..., None]
        surplus, deficit = gap > 0, gap < 0
        far = jnp.float32(self.n_vertices)  # beyond every distance; only met where no cell is on the other side
        to_deficit = jnp.where(deficit[..., None, :], self._distance, far).min(axis=-1)
        from_surplus = jnp.where(surplus[..., None, :], self._distance.T, far).min(axis=-1)
        share = gap.astype(jnp.float32) / (state.n_agents * self.spec.target_levels)[..., None].astype(jnp.float32)
        out = jnp.where(surplus, share * to_deficit, 0.0).sum(axis=-1)
        into = jnp.where(deficit, -share * from_surplus, 0.0).sum(axis=-1)
        return jnp.maximum(out, into)

    def reset_batch(self, key, size: int) -> EnvState:
        return jax.vmap(self.reset)(jax.random.split(key, size))

    def step_batch(self, key, state: EnvState, actions):
        return jax.vmap(self.step)(jax.random.split(key, actions.shape[0]), state, actions)
