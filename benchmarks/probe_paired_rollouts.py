"""Probe: can paired rollouts tell a greedy network's actions apart well enough to improve it (vine rollouts)?

Usage: .venv/bin/python benchmarks/probe_paired_rollouts.py --network PATH [--states 30] [--keys 32] [--episodes 2]
       [--coupling stay|iteration] [--settings 4x4:20] [--seed 0]

The idea under test (issue 20, 4x4 N=20): reset the chain to a state the leader visited, try every action, and
follow the greedy network ``pi`` after it, the rollouts of the different actions paired by common random numbers,
so that ``Q(s, a) - V(s)`` is a difference of paired returns with a small spread. A learner could then improve
``pi`` where the difference is clear. This measures the spread first, on ``bench_big_grids.py``'s pairs:

1. ``--episodes`` greedy runs of ``pi`` from each pair's start (its walks planned, as the benchmark runs it);
   ``--states`` of their visited non-terminal states drawn at random.
2. From each state ``s``, for every valid action ``a`` and for ``pi`` itself, ``--keys`` rollouts to the end (cap
   5000), rollout ``j`` of every action drawing from the key ``k_j``. ``--coupling iteration``: iteration ``t``'s
   repulsion from ``fold_in(k_j, t)`` (``rollouts.network_rollouts``'s own keys); ``--coupling stay``: the ``i``-th
   Stay at vertex ``v`` of the rollout from ``fold_in(fold_in(k_j, v), i)``, so that two rollouts that make the
   same Stays at the same counts, in another order or later, draw the same followers' moves. Either way each
   rollout alone is the chain's (every Stay its own key).
3. Per valid action other than ``pi``'s (whose rollouts equal ``pi``'s, key for key): the spread of ``V_j -
   Q_j(a)`` over the keys, with the share of actions where it is 0 (their difference is one number, such as the 2
   iterations of a move away and back), and the rollouts an action needs for a standard error of 0.1 iteration
   (``(sd / 0.1)^2``). Beside it the spread of ``V_j`` alone, unpaired.
4. The greedy improvement's gain, cross-validated: ``argmin_a`` of the mean ``Q`` on half the keys, its gain ``V
   - Q`` measured on the other half (and the halves swapped), the mean over the states with its standard error.
   By the performance-difference lemma, ``J(pi') - J(pi) = E_{d^pi'} [A^pi(s, pi'(s))]``, so the mean gain per
   state times the episode's length estimates what one step of policy improvement would save per episode.
"""

from __future__ import annotations

import inspect
import time

import jax
import jax.numpy as jnp
import numpy as np

from bench_heuristic import pairs
from robotherd import cli
from robotherd.learning.neural import rollouts
from robotherd.learning.neural.env_jax import EnvSpec, EnvState, JaxChain
from robotherd.learning.neural.network import observe
from robotherd.learning.policy import NeuralPolicy, load_policy

CAP = 5000
"""Iterations per rollout at most; a rollout that did not end counts the cap."""


def _stay_coupled_runner():
    """``rollouts._chunk_runner`` keyed per Stay (``--coupling stay``): its ``run`` takes and returns one more
    array, ``stays`` ``(B, M)``, the Stays each run has made at each vertex. Built from that function's source
    with every change asserted, so that the probe follows the benchmark's greedy leader, walks planned, exactly."""
    source = inspect.getsource(rollouts._chunk_runner)
    changes = [
        ("keys, state, done, ended, idle, iterations, plan, walk = carry",
         "keys, state, done, ended, idle, iterations, plan, walk, stays = carry"),
        ("step_keys = jax.vmap(jax.random.fold_in)(keys, state.t + 1)",
         "here = jnp.take_along_axis(stays, state.leader[:, None], 1)[:, 0]\n"
         "        step_keys = jax.vmap(jax.random.fold_in)(jax.vmap(jax.random.fold_in)(keys, state.leader), here)"),
        ("stepped, terminated = jax.vmap(chain.advance)(step_keys, state, action)",
         "stepped, terminated = jax.vmap(chain.advance)(step_keys, state, action)\n"
         "        stays = stays + ((jnp.arange(m)[None, :] == state.leader[:, None])\n"
         "                         & ((action == graph.stay) & ~done)[:, None]).astype(jnp.int32)"),
        ("return (keys, state, done | ended | trapped, ended, idle, iterations, plan, walk), None",
         "return (keys, state, done | ended | trapped, ended, idle, iterations, plan, walk, stays), None"),
        ("def run(keys, state, done, ended, idle, iterations):",
         "def run(keys, state, done, ended, idle, iterations, stays):"),
        ("carry = (keys, state, done, ended, idle, iterations, jnp.zeros((b, m), jnp.int32), jnp.zeros(b, jnp.int32))",
         "carry = (keys, state, done, ended, idle, iterations, jnp.zeros((b, m), jnp.int32), "
         "jnp.zeros(b, jnp.int32), stays)"),
        ("return jax.lax.scan(one, carry, None, length=chunk)[0][1:6]",
         "out = jax.lax.scan(one, carry, None, length=chunk)[0]\n        return out[1:6] + (out[8],)"),
    ]
    for old, new in changes:
        assert source.count(old) == 1, f"rollouts._chunk_runner changed: {old!r}"
        source = source.replace(old, new)
    space = dict(vars(rollouts))
    exec(compile(source, "stay-coupled _chunk_runner", "exec"), space)
    return space["_chunk_runner"]


def visited_states(network, chain, task, episodes: int, key) -> tuple[list[EnvState], float]:
    """The non-terminal states of ``episodes`` greedy runs from the task's start and their mean length."""
    m = chain.n_vertices
    step = rollouts._chunk_runner([network], chain, 1, 0.0)
    k_runs, k_leader = jax.random.split(key)
    keys = jax.random.split(k_runs, episodes)
    state = EnvState(jnp.broadcast_to(jnp.asarray(task.initial_counts, jnp.int32), (episodes, m)),
                     jax.random.randint(k_leader, (episodes,), 0, m).astype(jnp.int32),
                     jnp.broadcast_to(jnp.asarray(rollouts.target_levels(task)[1]), (episodes, m)),
                     jnp.full((episodes,), task.n_agents, jnp.int32), jnp.zeros((episodes,), jnp.int32))
    done, zero, seen = jnp.zeros(episodes, bool), jnp.zeros(episodes, jnp.int32), []
    while not bool(done.all()) and len(seen) < CAP * episodes:
        seen += [jax.tree.map(lambda a, i=i: a[i], state) for i in np.flatnonzero(~np.asarray(done))]
        state, done, _, _, _ = step(keys, state, done, done, zero, zero)
    return seen, len(seen) / episodes


def paired_costs(network, chain, states: EnvState, keys: int, coupling: str, key) -> np.ndarray:
    """``(S, A + 1, K)`` iterations to the end: every action ``a`` then the network, and (index A) the network from
    the state itself, rollout ``j`` of each from the key ``k_j`` (module docstring)."""
    s, m, a_n = states.leader.shape[0], chain.n_vertices, chain.graph.move.shape[1]
    b = s * (a_n + 1) * keys
    state = jax.tree.map(lambda x: jnp.repeat(x, (a_n + 1) * keys, axis=0), states)
    run_keys = jnp.tile(jax.random.split(key, keys), s * (a_n + 1))
    action = jnp.tile(jnp.repeat(jnp.arange(a_n + 1), keys), s)
    own = action == a_n
    stay = chain.graph.stay
    if coupling == "stay":
        first = jax.vmap(jax.random.fold_in)(jax.vmap(jax.random.fold_in)(run_keys, state.leader), jnp.zeros(b, int))
        stays = ((jnp.arange(m)[None, :] == state.leader[:, None]) & ((action == stay) & ~own)[:, None])
        stays = stays.astype(jnp.int32)
        runner = _stay_coupled_runner()([network], chain, 64, 0.0)
    else:
        first = jax.vmap(jax.random.fold_in)(run_keys, state.t + 1)
        runner = rollouts._chunk_runner([network], chain, 64, 0.0)
    stepped, terminated = jax.vmap(chain.advance)(first, state, jnp.minimum(action, a_n - 1))
    state = jax.tree.map(lambda new, old: jnp.where(own.reshape((-1,) + (1,) * (new.ndim - 1)), old, new),
                         stepped, state)
    done = ~own & terminated
    ended, idle, its = done, jnp.zeros(b, jnp.int32), jnp.zeros(b, jnp.int32)
    while not bool(done.all()) and int(its.max()) < CAP:
        if coupling == "stay":
            state, done, ended, idle, its, stays = runner(run_keys, state, done, ended, idle, its, stays)
        else:
            state, done, ended, idle, its = runner(run_keys, state, done, ended, idle, its)
    its = np.where(np.asarray(done & ended), np.asarray(its), CAP)
    return ((~np.asarray(own)).astype(np.int64) + its).reshape(s, a_n + 1, keys).astype(np.float64)


def main() -> None:
    parser = cli.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--network", required=True, help="the network's name or path")
    parser.add_argument("--settings", type=cli.grid_settings, default="4x4:20", help="RxC:N, comma-separated")
    parser.add_argument("--states", type=cli.positive_int, default=30, help="visited states drawn per pair")
    parser.add_argument("--keys", type=cli.positive_int, default=32, help="paired rollouts per action (even)")
    parser.add_argument("--episodes", type=cli.positive_int, default=2, help="greedy runs per pair the states come from")
    parser.add_argument("--coupling", choices=("stay", "iteration"), default="stay",
                        help="stay: keys per vertex and Stay; iteration: keys per iteration (module docstring)")
    parser.add_argument("--targets", type=cli.positive_int, default=3, help="seeded start/target pairs per setting")
    parser.add_argument("--tv", type=cli.positive_float, default=0.1, help="the stop rule TV <= tv")
    parser.add_argument("--beta", type=cli.positive_float, default=0.1, help="repulsion rate per edge")
    parser.add_argument("--seed", type=cli.non_negative_int, default=0, help="seed of the pairs and the draws")
    args = parser.parse_args()
    if args.keys < 2 or args.keys % 2:
        parser.error(f"--keys {args.keys}: must be even and at least 2 (half choose, half judge)")
    try:
        policy = load_policy(args.network)
    except ValueError as error:  # a missing or unreadable file
        parser.error(f"--network: {error}")
    if not isinstance(policy, NeuralPolicy):
        parser.error(f"--network: {args.network!r} is a table, not a network file")
    rng = np.random.default_rng(args.seed)
    for (rows, cols), n in args.settings:
        for p, task in enumerate(pairs(rows, cols, n, args.targets, args.tv, args.beta, args.seed)):
            started = time.perf_counter()
            levels, _ = rollouts.target_levels(task)
            chain = JaxChain(EnvSpec(task.graph, task.beta, (n,), False, float(task.mu), levels, CAP, task.tv))
            key = jax.random.fold_in(jax.random.key(args.seed), p)
            network = policy.network.with_task(task)
            seen, length = visited_states(network, chain, task, args.episodes, jax.random.fold_in(key, 0))
            picked = [seen[i] for i in rng.choice(len(seen), size=min(args.states, len(seen)), replace=False)]
            states = jax.tree.map(lambda *xs: jnp.stack(xs), *picked)
            _, mask = observe(states.counts, states.leader, chain.target(states), states.n_agents, False,
                              float(task.mu), chain.graph, jnp, task.tv, network.config.fields)
            mask = np.asarray(mask)
            cost = paired_costs(network, chain, states, args.keys, args.coupling, jax.random.fold_in(key, 1))
            q, v = np.where(mask[:, :, None], cost[:, :-1], np.inf), cost[:, -1]
            diff = v[:, None, :] - q
            own = (diff == 0).all(axis=2)  # pi's own action, key for key
            other = mask & ~own
            spread = np.where(other[:, :, None], diff, 0.0).std(axis=2)[other]
            half = args.keys // 2
            gains = []
            for choose, judge in ((slice(None, half), slice(half, None)), (slice(half, None), slice(None, half))):
                best = q[:, :, choose].mean(axis=2).argmin(axis=1)
                gains.append(v[:, judge].mean(axis=1) - q[np.arange(len(picked)), best, judge].mean(axis=1))
            gain = np.mean(gains, axis=0)
            noisy = spread[spread > 0]
            print(f"{rows}x{cols} N={n} pair {p}: episodes {length:.0f} iterations, {len(picked)} states x "
                  f"{args.keys} keys, {args.coupling} coupling; {other.sum()} other actions: paired spread 0 in "
                  f"{np.mean(spread == 0):.2f}, quartiles {np.round(np.percentile(spread, [25, 50, 75]), 1)}, "
                  f"90% {np.percentile(spread, 90):.1f} (unpaired spread of V {v.std(axis=1).mean():.1f}); "
                  f"rollouts for a 0.1-iteration error {np.median((noisy / 0.1) ** 2):.0f} (median); "
                  f"greedy gain {gain.mean():+.2f} +- {gain.std() / np.sqrt(gain.size):.2f} iterations a state; "
                  f"{time.perf_counter() - started:.0f} s", flush=True)


if __name__ == "__main__":
    main()
