"""A network leader's Monte Carlo test runs, batched in JAX: the grids where its table does not fit (8x8, N=1000).

The protocol is :mod:`robotherd.judge.montecarlo`'s: every run starts from the task's start counts with the leader
uniform over the vertices and follows the network's greedy action (the largest masked logit, the lowest action on
a tie, its walks planned if the network's are, as :meth:`robotherd.learning.neural.files.Network.act`:
:mod:`robotherd.learning.neural.walks`: when a run starts a walk of moves, its greedy walk is followed ahead at
the same counts; if it ends with a Stay the run follows the network, which is then its plan, and only if it cycles
is the network run at every vertex of the counts for the planned actions, kept until the run's next Stay), or with
a temperature ``tau > 0`` an action drawn from ``softmax(logit / tau)`` (the policy itself at ``tau = 1``), until
the task's terminal rule (exact, ``TV <= tv``
or ``MSE < mu``: :meth:`robotherd.learning.neural.env_jax.JaxChain.terminal`, the count core's test) or
``max_iterations``; a start already terminal takes 0 iterations. The chain is
:class:`robotherd.learning.neural.env_jax.JaxChain` (its :meth:`~JaxChain.advance`: the count core's moves and
repulsion, no reset), the target ``T = g / G`` with ``G`` the smallest of N and D at which it is whole.

Several networks can act as one leader (an ensemble): its logits are the mean of theirs, ``z(s, a) = (1/K) sum_k
z_k(s, a)``, masked as each is. As ``log pi_k = z_k - log sum_a exp z_k`` differs from ``z_k`` by one constant a
state, ``softmax(z)`` is the normalized geometric mean of the K policies; the greedy action, the planned walks and
the sampled actions are those of ``z``, as for one network's logits.

A greedy run of unplanned walks that is trapped is stopped early, exactly (a planned walk ends with a Stay within
M - 1 moves): the greedy action depends on the counts, the leader's vertex and the
target only, and a move changes no count, so once the leader has made M moves in a row it has been at some vertex
twice with the same counts and repeats that cycle of moves forever; such a run counts ``max_iterations`` and did
not end, as the protocol would record it.

Draws: run ``i`` takes the key ``fold_in(key(seed), i)``, its leader start from ``fold_in(k_i, 0)`` and the
repulsion of iteration ``t`` (1, 2, ...) from ``fold_in(k_i, t)`` (its sampled action from ``fold_in(fold_in(k_i,
t), 1)``), so a run's path depends on the seed and its
index only, not on which runs share a batch: :func:`network_rollouts` steps ``chunk`` iterations of all unfinished
runs at a time under one ``jit``, then drops the finished ones (the batch padded to ``runs`` or a power of 4 from
64, so that few shapes are compiled).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np

from robotherd.chain.task import HerdingTask
from robotherd.learning.neural.env_jax import EnvSpec, EnvState, JaxChain
from robotherd.learning.neural.files import Network
from robotherd.learning.neural.network import apply, observe
from robotherd.learning.neural.walks import walk_actions

__all__ = ["network_rollouts", "target_levels"]

WALK_WIDTH = 16
"""Runs whose greedy walks are followed ahead in step (``WALK_WIDTH`` graphs a forward pass)."""
PLAN_WIDTH = 4
"""Runs whose walks cycle planned in one forward pass of the network at every vertex (``PLAN_WIDTH * M`` graphs)."""


def target_levels(task: HerdingTask) -> tuple[int, np.ndarray]:
    """``(G, g)``: the task's target as a composition ``g`` of ``G`` (``T = g / G``), ``G`` the task's N if ``N T``
    is whole, else its D if ``D T`` is; ``ValueError`` otherwise."""
    t = np.asarray(task.target_fractions, dtype=np.float64)
    for levels in (task.n_agents, task.D):
        g = np.rint(t * levels)
        if np.allclose(g, t * levels, rtol=0, atol=1e-9 * levels) and g.sum() == levels:
            return int(levels), g.astype(np.int32)
    raise ValueError(f"the target {[str(Fraction(x).limit_denominator(1000)) for x in t]} is not whole at "
                     f"N={task.n_agents} nor D={task.D}: the JAX chain needs a target g/G")


def _chunk_runner(networks: Sequence[Network], chain: JaxChain, chunk: int, temperature: float):
    """A jitted ``(keys, state, done, ended, idle, iterations) -> (state, done, ended, idle, iterations)`` of
    ``chunk`` greedy iterations (``ended``: terminal; ``idle``: moves since the last Stay; ``done``: either ended
    or trapped, module docstring) of the leader ``networks`` make (one, or an ensemble)."""
    params = [{name: jnp.asarray(value) for name, value in network.params.items()} for network in networks]
    spec, graph = chain.spec, chain.graph
    m = chain.n_vertices

    planned = networks[0].planned and temperature == 0
    dist = jnp.asarray(spec.graph.shortest_paths[0]) if planned else None

    def policy_logits(counts, leader, target, n_agents):
        inputs = {fields: observe(counts, leader, target, n_agents, spec.exact, spec.mu, graph, jnp, spec.tv, fields)
                  for fields in {network.config.fields for network in networks}}  # once per kind of input
        total = 0.0
        for weights, network in zip(params, networks):
            x, mask = inputs[network.config.fields]
            total = total + apply(weights, x, mask, leader, network.config, graph, jnp)[0]
        return total / len(networks)  # one network's logits, or an ensemble's mean (module docstring)

    def plan_rows(state, rows):
        """``(K, M)``: the planned actions at every vertex of the counts of runs ``rows`` (``(K,)``, any index
        past the batch read as run 0)."""
        rows = jnp.where(rows < state.leader.shape[0], rows, 0)
        k = rows.shape[0]
        everywhere = policy_logits(jnp.repeat(state.counts[rows], m, axis=0), jnp.tile(jnp.arange(m), k),
                                   jnp.repeat(chain.target(state)[rows], m, axis=0),
                                   jnp.repeat(state.n_agents[rows], m))
        return walk_actions(everywhere.reshape(k, m, -1), graph.move, dist, graph.stay, jnp)

    def walk_ends(state, rows, first):
        """``(K,)`` bool: whether the greedy walk of runs ``rows`` (``(K,)``, any index past the batch read as run
        0) from their leader, whose greedy action is the move ``first[rows]``, reaches a Stay before a vertex it
        has already visited (else it cycles). The network runs at the walk's vertices only, all K in step."""
        rows = jnp.where(rows < state.leader.shape[0], rows, 0)
        counts, target, sizes = state.counts[rows], chain.target(state)[rows], state.n_agents[rows]
        start = state.leader[rows]
        vertex = graph.move[start, first[rows]]
        visited = (jnp.arange(m)[None, :] == start[:, None]) | (jnp.arange(m)[None, :] == vertex[:, None])

        def step(carry):
            vertex, visited, walking, ends = carry
            action = jnp.argmax(policy_logits(counts, vertex, target, sizes), axis=1)
            stays = action == graph.stay
            after = graph.move[vertex, action]
            again = jnp.take_along_axis(visited, after[:, None], 1)[:, 0]
            ends = ends | (walking & stays)
            walking = walking & ~stays & ~again
            vertex = jnp.where(walking, after, vertex)
            visited = visited | (walking[:, None] & (jnp.arange(m)[None, :] == vertex[:, None]))
            return vertex, visited, walking, ends

        k = rows.shape[0]
        carry = (vertex, visited, jnp.ones(k, bool), jnp.zeros(k, bool))
        return jax.lax.while_loop(lambda carry: carry[2].any(), step, carry)[3]

    def over_rows(rows_needed, width, fill, update):
        """``fill`` updated by ``update(rows, fill)`` over the runs where ``rows_needed`` (``(B,)`` bool) is
        true, ``width`` at a time (the last chunk padded with the index B, past the batch)."""
        b = rows_needed.shape[0]
        order = jnp.nonzero(rows_needed, size=b + width, fill_value=b)[0]

        def chunk_of(i, fill):
            return update(jax.lax.dynamic_slice(order, (i * width,), (width,)), fill)

        return jax.lax.fori_loop(0, (rows_needed.sum() + width - 1) // width, chunk_of, fill)

    def greedy(state, plan, walk, done):
        """``(action, plan, walk)``: the greedy action of every run not ``done``, its walk planned if the
        network's is. A run whose greedy action at its vertex is Stay Stays (a Stay is planned as it is). When
        one that moves starts a walk (``walk`` 0: its counts changed since it was last checked, by a Stay), its
        greedy walk is followed ahead (``walk_ends``): if it ends with a Stay, every vertex on it is kept
        (:mod:`.walks`), so the run follows the network (``walk`` 1) until it Stays; if it cycles, the planned
        actions at every vertex of its counts go in ``plan`` (``(B, M)``) and the run follows them (``walk``
        2). So the network runs at every vertex only where a walk cycles."""
        first = jnp.argmax(policy_logits(state.counts, state.leader, chain.target(state), state.n_agents), axis=1)
        if not planned:
            return first, plan, walk
        b = first.shape[0]
        starts = (first != graph.stay) & (walk == 0) & ~done
        ends = over_rows(starts, min(b, WALK_WIDTH), jnp.zeros(b, bool),
                         lambda rows, ends: ends.at[rows].set(walk_ends(state, rows, first), mode="drop"))
        cycles = starts & ~ends
        plan = over_rows(cycles, min(b, PLAN_WIDTH), plan,
                         lambda rows, plan: plan.at[rows].set(plan_rows(state, rows), mode="drop"))
        walk = jnp.where(starts, jnp.where(ends, 1, 2), walk)
        planned_action = jnp.take_along_axis(plan, state.leader[:, None], 1)[:, 0]
        action = jnp.where(first == graph.stay, graph.stay, jnp.where(walk == 2, planned_action, first))
        return action, plan, walk

    def one(carry, _):
        keys, state, done, ended, idle, iterations, plan, walk = carry
        step_keys = jax.vmap(jax.random.fold_in)(keys, state.t + 1)
        if temperature > 0:
            logits = policy_logits(state.counts, state.leader, chain.target(state), state.n_agents)
            action_keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(step_keys, 1)
            action = jax.vmap(jax.random.categorical)(action_keys, logits / temperature)
        else:
            action, plan, walk = greedy(state, plan, walk, done)
        walk = jnp.where(action == graph.stay, 0, walk)  # a Stay may change the counts
        stepped, terminated = jax.vmap(chain.advance)(step_keys, state, action)
        state = jax.tree.map(lambda new, old: jnp.where(done.reshape((-1,) + (1,) * (new.ndim - 1)), old, new),
                             stepped, state)
        iterations = iterations + (~done).astype(jnp.int32)
        idle = jnp.where(done, idle, jnp.where(action == graph.stay, 0, idle + 1))
        ended = ended | (~done & terminated)
        trapped = (idle >= m) if temperature == 0 else jnp.zeros_like(done)
        return (keys, state, done | ended | trapped, ended, idle, iterations, plan, walk), None

    def run(keys, state, done, ended, idle, iterations):
        b = state.leader.shape[0]
        carry = (keys, state, done, ended, idle, iterations, jnp.zeros((b, m), jnp.int32), jnp.zeros(b, jnp.int32))
        return jax.lax.scan(one, carry, None, length=chunk)[0][1:6]

    return jax.jit(run)


def network_rollouts(network: Network | Sequence[Network], task: HerdingTask, runs: int, max_iterations: int,
                     seed: int, temperature: float = 0.0, chunk: int = 64,
                     progress: Callable[[int], object] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(iterations, terminated)``, ``(runs,)`` int64 and bool: the test runs of ``network`` on ``task`` (any graph,
    N, beta, terminal rule; module docstring), each at most ``max_iterations`` iterations (a run that did not end
    counts ``max_iterations``); ``temperature`` 0 is the greedy leader, ``tau > 0`` samples ``softmax(logit / tau)``
    (1: the policy PPO trained). A sequence of networks acts as one leader, the mean of their logits (module
    docstring). ``progress(finished)`` is called after every chunk with the runs finished so far.

    Raises:
        ValueError: runs or max_iterations below 1, a negative seed, a target that is not ``g / G``, no network,
            or an ensemble whose networks do not all plan their walks alike.
    """
    networks = [network] if isinstance(network, Network) else list(network)
    if not networks:
        raise ValueError("network_rollouts needs at least one network")
    if len({n.planned for n in networks}) > 1:
        raise ValueError("the networks of an ensemble must all plan their walks, or none")
    for name, value in (("runs", runs), ("max_iterations", max_iterations), ("chunk", chunk)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} is {value!r}; it must be an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed is {seed!r}; it must be an integer >= 0")
    if isinstance(temperature, bool) or not isinstance(temperature, (int, float)) or not 0 <= temperature < np.inf:
        raise ValueError(f"temperature is {temperature!r}; it must be a number >= 0 (0: greedy)")
    levels, goal = target_levels(task)
    chain = JaxChain(EnvSpec(task.graph, task.beta, (task.n_agents,), task.exact, float(task.mu), levels,
                             int(max_iterations), task.tv))
    m = task.n_vertices
    keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(jax.random.key(seed), jnp.arange(runs))
    leaders = jax.vmap(lambda k: jax.random.randint(jax.random.fold_in(k, 0), (), 0, m))(keys).astype(jnp.int32)
    counts = jnp.broadcast_to(jnp.asarray(task.initial_counts, jnp.int32), (runs, m))
    goals = jnp.broadcast_to(jnp.asarray(goal), (runs, m))
    sizes = jnp.full((runs,), task.n_agents, jnp.int32)
    state = EnvState(counts, leaders, goals, sizes, jnp.zeros((runs,), jnp.int32))
    ended = np.array(jax.vmap(chain.terminal)(counts, goals, sizes))
    done, idle = ended.copy(), np.zeros(runs, dtype=np.int32)
    iterations = np.zeros(runs, dtype=np.int32)
    runner = _chunk_runner(networks, chain, chunk, float(temperature))
    active = np.flatnonzero(~done)
    widths = [runs] + [4 ** k for k in range(3, 16) if 4 ** k < runs]  # the batch shapes compiled, a few at most
    while active.size and iterations[active].max() < max_iterations:
        width = min(w for w in widths if w >= active.size)
        rows = np.concatenate([active, np.full(width - active.size, active[0])])  # padding: copies, dropped below
        out = runner(keys[rows], jax.tree.map(lambda a: a[rows], state), *(jnp.asarray(a[rows]) for a in
                                                                            (done, ended, idle, iterations)))
        n = active.size
        state = jax.tree.map(lambda a, b: a.at[active].set(b[:n]), state, out[0])
        for kept, new in zip((done, ended, idle, iterations), out[1:]):
            kept[active] = np.asarray(new)[:n]
        active = active[~done[active] & (iterations[active] < max_iterations)]
        if progress is not None:
            progress(runs - active.size)
    terminated = ended & (iterations <= max_iterations)  # a chunk may run past the cap: those runs did not end
    iterations[done & ~ended] = max_iterations  # trapped: it would never end
    return np.minimum(iterations, max_iterations).astype(np.int64), terminated
