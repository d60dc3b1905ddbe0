"""Probe: a value-based learner (double DQN, n-step, goal relabelling) for the graph network, beside PPO.

Issue 20 left the learner's family open (DQN or PPO) and asked why, with the curve. This trains the project's
network (:mod:`robotherd.learning.neural.network`) model-free on the JAX count chain
(:class:`robotherd.learning.neural.env_jax.JaxChain`) by Q-learning and writes it as a network file, which
``bench_big_grids.py`` and ``python -m robotherd.evaluate`` judge as they judge a PPO network.

The network's two heads make a dueling Q (Wang et al. 2016), in the returns' scale of PPO (``-(1 - gamma)`` per
iteration, so every return lies in [-1, 0])::

    Q(s, a; g) = V(s; g) + logit_a(s; g) - mean_{b in A_l} logit_b(s; g)

so ``argmax_a Q = argmax_a logit``: the file acts greedily (with planned walks) exactly as a PPO network does.

The dynamics do not depend on the goal: only the reward and the terminal test do. So a stored transition
``(n, l, a, n', l')`` is judged, each time it is sampled, for a goal ``g'``: its own (``1 - relabel``), a uniform
one (``relabel / 2``), or one near its next counts (``relabel / 2``: ``G`` units at the quantiles of ``n' / N``,
each moved to a uniform vertex with probability ``q ~ U[0, 1/4]``), as hindsight experience replay (Andrychowicz et
al. 2017) does. Its reward is the time's, shaped by the potential ``Phi = -k TV`` as PPO's: ``r = -(1 - gamma) + k
(TV_g'(n) - gamma TV_g'(n') (1 - done_g'(n')))``. A sample whose first state already meets ``g'`` is dropped.

The n-step double-Q target (van Hasselt et al. 2016; Hessel et al. 2018), over the stored steps ``j = 0 .. n-1`` of
the sample's episode (the buffer keeps each episode's steps E apart), stopping at the first ``j*`` whose next
state meets ``g'`` (no bootstrap), ends the stored episode or is the n-th::

    y = sum_{j <= j*} gamma^j r_j + gamma^{j*+1} (1 - done_{j*}) Q_target(s'_{j*}, argmax_b Q(s'_{j*}, b))

with the loss ``mean (Q(s_0, a_0) - y)^2``, Adam (step size falling linearly to 0, gradient norm clipped at 1), the
target network Polyak-averaged by ``tau`` per step, and epsilon-greedy exploration falling linearly over the first
``eps_frac`` of the updates. One update steps E episodes R iterations, writes them to the ring buffer, then takes
``grad_steps`` minibatches; ``per_call`` updates run in one ``jit``. Every draw comes from a ``jax.random`` key made
from ``--seed``.

Not kept in the project (it is worse than PPO; commit message): the figures and their commands are in
``robotherd/policies/README.md``.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from robotherd import cli
from robotherd.chain.graph import grid
from robotherd.chain.task import HerdingTask
from robotherd.learning.goal import default_target
from robotherd.learning.neural.env_jax import EnvSpec, JaxChain
from robotherd.learning.neural.files import Network, save_network
from robotherd.learning.neural.network import NetworkConfig, apply, init_params, observe


def _parser() -> cli.ArgumentParser:
    p = cli.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--grid", type=cli.grid_shape, default=(2, 2), metavar="ROWSxCOLS", help="the grid graph")
    p.add_argument("--agents", type=cli.positive_int, default=10, metavar="N", help="followers N")
    p.add_argument("--D", type=cli.positive_int, default=10, help="goals are the compositions of D, over D")
    end = p.add_mutually_exclusive_group(required=True)
    end.add_argument("--exact", action="store_true", help="episodes end on the exact target counts")
    end.add_argument("--tv", type=cli.positive_float, help="episodes end on total variation <= TV")
    p.add_argument("--beta", type=cli.positive_float, default=0.1, help="repulsion rate")
    p.add_argument("--envs", type=cli.positive_int, default=512, help="episodes stepped in parallel, E")
    p.add_argument("--rollout", type=cli.positive_int, default=8, help="iterations per episode per update, R")
    p.add_argument("--batch", type=cli.positive_int, default=2048, help="samples per minibatch")
    p.add_argument("--grad-steps", type=cli.positive_int, default=4, help="minibatches per update")
    p.add_argument("--updates", type=cli.positive_int, default=500, help="updates in all")
    p.add_argument("--per-call", type=cli.positive_int, default=10, help="updates per compiled call")
    p.add_argument("--buffer", type=cli.positive_int, default=1 << 19, help="transitions kept (a multiple of E)")
    p.add_argument("--nstep", type=cli.positive_int, default=8, help="n of the n-step target (at most R)")
    p.add_argument("--gamma", type=cli.probability, default=0.995, help="discount per iteration")
    p.add_argument("--learning-rate", type=cli.positive_float, default=5e-4, help="Adam's first step size")
    p.add_argument("--tau", type=cli.probability, default=0.01, help="the target network's Polyak rate")
    p.add_argument("--shaping", type=cli.non_negative_float, default=0.5, help="k of the potential -k TV")
    p.add_argument("--eps-start", type=cli.probability, default=1.0, help="epsilon of the first update")
    p.add_argument("--eps-end", type=cli.probability, default=0.02, help="epsilon after --eps-frac of the updates")
    p.add_argument("--eps-frac", type=cli.probability, default=0.2, help="share of the updates epsilon falls over")
    p.add_argument("--relabel", type=cli.probability, default=0.5, help="share of samples judged for another goal")
    p.add_argument("--near-starts", type=cli.probability, default=0.2, help="share of episodes started near the goal")
    p.add_argument("--hidden", type=cli.positive_int, default=64, help="the network's width H")
    p.add_argument("--rounds", type=cli.positive_int, default=4, help="rounds of message passing")
    p.add_argument("--fields", action="store_true", help="the distance fields as inputs")
    p.add_argument("--max-iterations", type=cli.positive_int, default=1000, help="iterations per episode at most")
    p.add_argument("--seconds", type=cli.positive_float, help="stop after the first call past this many seconds")
    p.add_argument("--seed", type=cli.non_negative_int, default=0, help="the run's seed")
    p.add_argument("--out", required=True, help="the network file to write (.npz)")
    return p


def main() -> None:
    parser = _parser()
    args = parser.parse_args()
    if args.nstep > args.rollout:
        parser.error(f"--nstep {args.nstep} is more than --rollout {args.rollout}: the n steps must be stored")
    if args.buffer % args.envs or args.buffer < (args.nstep + 1) * args.envs * args.rollout:
        parser.error(f"--buffer {args.buffer} must be a multiple of --envs {args.envs} and hold n + 1 rollouts")
    if args.updates % args.per_call:
        parser.error(f"--updates {args.updates} is not a multiple of --per-call {args.per_call}")
    if not args.out.endswith(".npz"):
        parser.error(f"--out {args.out!r} must end in .npz")
    graph = grid(*args.grid)
    m = graph.n_vertices
    spec = EnvSpec(graph, args.beta, (args.agents,), args.exact, 0.0025, args.D, args.max_iterations, args.tv,
                   args.near_starts)
    chain = JaxChain(spec)
    net = NetworkConfig(args.hidden, args.rounds, args.fields)
    levels, gamma, n_step = args.D, args.gamma, args.nstep
    E, R, B, C = args.envs, args.rollout, args.batch, args.buffer
    terminal = jax.vmap(chain.terminal)

    def q_of(params, counts, leader, goal, n):
        x, mask = observe(counts, leader, goal.astype(jnp.float32) / levels, n, spec.exact, 0.0025, chain.graph,
                          jnp, spec.tv, net.fields)
        logits, value = apply(params, x, mask, leader, net, chain.graph, jnp)
        mean = jnp.where(mask, logits, 0.0).sum(axis=1) / mask.sum(axis=1)
        return jnp.where(mask, value[:, None] + logits - mean[:, None], -1e9), mask

    def tv_of(counts, goal, n):
        share = counts.astype(jnp.float32) / n[:, None].astype(jnp.float32)
        return 0.5 * jnp.abs(share - goal.astype(jnp.float32) / levels).sum(axis=1)

    def near_goal(key, counts, n):
        k_q, k_moved, k_to = jax.random.split(key, 3)
        unit = jnp.arange(levels)
        at = jnp.sum(2 * levels * jnp.cumsum(counts)[None, :] <= (2 * unit[:, None] + 1) * n, axis=1)
        moved = jax.random.uniform(k_moved, (levels,)) < jax.random.uniform(k_q) * 0.25
        vertex = jnp.where(moved, jax.random.randint(k_to, (levels,), 0, m), at)
        return (vertex[:, None] == jnp.arange(m)[None, :]).sum(axis=0).astype(jnp.int32)

    def loss(params, target_params, steps, goal):
        counts, leader, action, next_counts, next_leader, n, ended = steps  # each (n_step, B, ...)
        q, _ = q_of(params, counts[0], leader[0], goal, n[0])
        q_a = jnp.take_along_axis(q, action[0][:, None], axis=1)[:, 0]
        alive = jnp.ones(goal.shape[0], bool)
        reached = jnp.zeros(goal.shape[0], bool)
        ret = jnp.zeros(goal.shape[0])
        stop = jnp.full(goal.shape[0], n_step - 1)
        for j in range(n_step):
            done = terminal(next_counts[j], goal, n[j])
            after = jnp.where(done, 0.0, tv_of(next_counts[j], goal, n[j]))
            reward = -(1.0 - gamma) + args.shaping * (tv_of(counts[j], goal, n[j]) - gamma * after)
            ret = ret + jnp.where(alive, gamma ** j * reward, 0.0)
            ends = alive & (done | ended[j] | (j == n_step - 1))
            stop = jnp.where(ends, j, stop)
            reached = reached | (alive & done)
            alive = alive & ~ends

        def at_stop(a):
            return jnp.take_along_axis(a, stop.reshape((1, -1) + (1,) * (a.ndim - 2)), axis=0)[0]

        last_counts, last_leader = at_stop(next_counts), at_stop(next_leader)
        best = jnp.argmax(q_of(params, last_counts, last_leader, goal, n[0])[0], axis=1)
        q_target = q_of(target_params, last_counts, last_leader, goal, n[0])[0]
        bootstrap = jax.lax.stop_gradient(jnp.take_along_axis(q_target, best[:, None], axis=1)[:, 0])
        y = ret + jnp.where(reached, 0.0, gamma ** (stop + 1).astype(jnp.float32) * bootstrap)
        kept = (~terminal(counts[0], goal, n[0])).astype(jnp.float32)
        return jnp.sum(kept * (q_a - y) ** 2) / jnp.maximum(kept.sum(), 1.0)

    grad = jax.value_and_grad(loss)
    schedule = optax.linear_schedule(args.learning_rate, 0.0, args.updates * args.grad_steps)
    optimizer = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(schedule, eps=1e-5))

    def update(runner, _):
        params, target_params, opt_state, state, buffer, head, size, key, done_updates = runner
        key, k_roll, k_learn = jax.random.split(key, 3)
        falling = max(args.eps_frac * args.updates, 1.0)  # updates
        fallen = jnp.maximum(1.0 - done_updates.astype(jnp.float32) / falling, 0.0)
        eps = args.eps_end + (args.eps_start - args.eps_end) * fallen

        def env_step(state, key):
            k_eps, k_random, k_env = jax.random.split(key, 3)
            q, mask = q_of(params, state.counts, state.leader, state.goal, state.n_agents)
            explored = jax.random.categorical(k_random, jnp.where(mask, 0.0, -1e9))
            action = jnp.where(jax.random.uniform(k_eps, (E,)) < eps, explored, jnp.argmax(q, axis=1))
            following, _, terminated, truncated, stepped = chain.step_batch(k_env, state, action)
            stored = (state.counts, state.leader, action, stepped.counts, stepped.leader, state.n_agents,
                      state.goal, terminated | truncated)
            return following, (stored, terminated, truncated, stepped.t)

        state, (stored, terminated, truncated, length) = jax.lax.scan(env_step, state, jax.random.split(k_roll, R))
        rows = (head + jnp.arange(R * E)) % C
        buffer = tuple(b.at[rows].set(s.reshape((R * E,) + s.shape[2:])) for b, s in zip(buffer, stored))
        head, size = (head + R * E) % C, jnp.minimum(size + R * E, C)

        def learn(carry, key):
            params, target_params, opt_state = carry
            k_index, k_mode, k_uniform, k_near = jax.random.split(key, 4)
            first = (head - jax.random.randint(k_index, (B,), n_step * E, size + 1)) % C
            steps = (first[None, :] + E * jnp.arange(n_step)[:, None]) % C  # (n_step, B): its episode's steps
            counts, leader, action, next_counts, next_leader, n, goal, ended = (b[steps] for b in buffer)
            mode = jax.random.uniform(k_mode, (B,))
            uniform = jax.vmap(chain.reset)(jax.random.split(k_uniform, B)).goal
            near = jax.vmap(near_goal)(jax.random.split(k_near, B), next_counts[0], n[0])
            goal = jnp.where((mode < args.relabel / 2)[:, None], uniform,
                             jnp.where((mode < args.relabel)[:, None], near, goal[0]))
            value, g = grad(params, target_params, (counts, leader, action, next_counts, next_leader, n, ended),
                            goal)
            updates, opt_state = optimizer.update(g, opt_state, params)
            params = optax.apply_updates(params, updates)
            target_params = jax.tree.map(lambda t, o: (1 - args.tau) * t + args.tau * o, target_params, params)
            return (params, target_params, opt_state), value

        (params, target_params, opt_state), losses = jax.lax.scan(
            learn, (params, target_params, opt_state), jax.random.split(k_learn, args.grad_steps))
        ended = terminated | truncated
        metrics = (jnp.where(ended, length, 0).sum(), ended.sum(), terminated.sum(), losses.mean())
        return (params, target_params, opt_state, state, buffer, head, size, key, done_updates + 1), metrics

    key = jax.random.key(args.seed)
    key, k_init, k_reset = jax.random.split(key, 3)
    params = init_params(k_init, net)
    buffer = (jnp.zeros((C, m), jnp.int32), jnp.zeros((C,), jnp.int32), jnp.zeros((C,), jnp.int32),
              jnp.zeros((C, m), jnp.int32), jnp.zeros((C,), jnp.int32), jnp.ones((C,), jnp.int32),
              jnp.zeros((C, m), jnp.int32), jnp.ones((C,), bool))
    runner = (params, params, optimizer.init(params), chain.reset_batch(k_reset, E), buffer, jnp.int32(0),
              jnp.int32(0), key, jnp.int32(0))
    call = jax.jit(lambda r: jax.lax.scan(update, r, None, length=args.per_call))
    task = HerdingTask(graph, args.beta, args.agents, (1.0,) + (0.0,) * (m - 1), default_target(m, args.agents),
                       args.D, 0.0025, args.exact, args.tv)
    start = time.perf_counter()
    print("update,steps,seconds,mean_length,success_rate,loss", flush=True)
    for c in range(1, args.updates // args.per_call + 1):
        runner, (lengths, ended, reached, losses) = call(runner)
        ended = max(float(np.asarray(ended).sum()), 1.0)
        seconds = time.perf_counter() - start
        print(f"{c * args.per_call},{c * args.per_call * E * R},{seconds:.1f},"
              f"{float(np.asarray(lengths).sum()) / ended:.1f},{float(np.asarray(reached).sum()) / ended:.3f},"
              f"{float(np.asarray(losses).mean()):.3e}", flush=True)
        if args.seconds is not None and seconds > args.seconds:
            break
    params = {name: np.asarray(value, dtype=np.float32) for name, value in runner[0].items()}
    # the file format knows PPO's networks only; the training record says what made this one
    save_network(args.out, Network(params, net, task, {"algorithm": "ppo", "training": {
        "learner": "benchmarks/probe_dqn.py (double DQN, n-step, goal relabelling)", **vars(args),
        "updates_done": c * args.per_call, "seconds": round(time.perf_counter() - start, 1)}}))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
