"""PPO with action masks for the graph network, on the JAX count chain, the whole update loop compiled.

Why PPO: the leader's actions are few and masked per vertex (``A_l``), episodes are short and the chain is cheap to
step in thousands of copies, which is the setting on-policy PPO with a categorical masked policy handles best:
no replay buffer, no target network, one pure function per update (purejaxrl's design, Lu et al. 2022), and
it needs no model of the swarm: it sees only the transitions and the -1 per iteration (model-free).
Measured against the value-based family on the same network and chain (double DQN, 8-step targets, goal
relabelling: the probe of commit ``8a558de``, reverted; ``robotherd/policies/README.md``): 1.049x the optimum over
all 2x2 N=10 pairs after PPO's steps, against PPO's 1.010x, and 1.034x the heuristic on 4x4 N=20, against
PPO's 0.92-0.96x.

One update, with E episodes in parallel (:class:`robotherd.learning.neural.env_jax.JaxChain`, autoreset) and the
current parameters ``theta``:

1. roll out R steps of every episode with ``a ~ softmax(logit_theta)`` (masked: :mod:`.network`), keeping
   ``x, mask, a, log pi(a), V(x)``, the reward ``r = -(1 - gamma)`` per iteration (the time reward scaled so
   that every return lies in ``[-1, 0]``) and ``done`` (terminated or truncated: a truncated episode is treated
   as ended); with ``shaping = k > 0`` the reward is shaped by the potential ``Phi(s) = -k P(s)``, ``P`` the
   total variation to the target or the transport bound (:attr:`PPOConfig.potential`), ``r + gamma Phi(s') (1 -
   terminated) - Phi(s)``, which leaves the optimal policies of the discounted task as they are (Ng, Harada,
   Russell 1999) and gives a signal before the first episode ends (a 3x3 exact target is met by a random leader
   in about none of 300 iterations);
2. generalized advantage estimation (Schulman et al. 2016): ``delta_t = r_t + gamma V_{t+1} (1 - done_t) - V_t``,
   ``A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}``, returns ``G_t = A_t + V_t``;
3. ``epochs`` passes over the E R samples in ``minibatches`` shuffled minibatches, each one Adam step (gradient
   norm clipped) on the loss, with ``rho = pi_theta(a) / pi_old(a)`` and ``A`` normalized per minibatch::

       L = -mean min(rho A, clip(rho, 1 - eps, 1 + eps) A) + c_v mean (V - G)^2 - c_H mean H(pi_theta)

With committed Stays (:attr:`PPOConfig.commit_stays`: a Stay that moves nobody is repeated until one leaves,
:meth:`robotherd.learning.neural.env_jax.JaxChain.commit`) a step lasts ``K_t >= 1`` iterations and the learner is
semi-Markov: ``gamma`` above is ``gamma^{K_t}`` in the step's reward (``-(1 - gamma^{K_t})``, the K scaled -1s
discounted), its shaping (``Phi(s)`` against ``gamma^{K_t} Phi(s')``) and both lines of the advantage (``delta_t =
r_t + gamma^{K_t} V_{t+1} (1 - done_t) - V_t``, ``A_t = delta_t + gamma^{K_t} lambda (1 - done_t) A_{t+1}``: lambda
per decision). The greedy network acts the same either way (the state after a Stay that moved nobody is the one
before it), so it is judged on the plain chain; the committed learner just makes fewer decisions per episode.

The learning rate falls linearly to 0 over the run. ``updates_per_call`` updates run under one ``lax.scan`` in one
``jit``; between calls the trainer reports progress and may stop. Several chains (graphs, swarm sizes) can share
the parameters: the calls go round them in turn, each with its own episodes.

Every random draw comes from one ``jax.random`` key made from the seed, split per update, step and episode: the
same seed gives the same network on the same device and JAX version. A run stopped between calls returns its
:class:`PPOState` (the parameters, Adam's state, every chain's episodes, the key, the calls done, the curve so far);
handed back to :func:`train_ppo`, the run goes on from there and ends with the network of a run through
(:mod:`.checkpoint` writes and reads it).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import optax

from robotherd.learning.neural.config import PPOConfig, TrainPoint, TrainResult
from robotherd.learning.neural.env_jax import EnvState, JaxChain
from robotherd.learning.neural.network import NetworkConfig, apply, init_params, observe

__all__ = ["PPOState", "new_state", "train_ppo"]


@dataclass
class PPOState:
    """A run between two calls: all that the calls after it read.

    Attributes:
        params: the parameters (JAX arrays).
        opt_state: the optimizer's state (Adam's moments and step counts).
        states: every chain's episodes (:class:`EnvState`), in the order of the chains.
        key: the run's ``jax.random`` key.
        calls: the calls done (each ``updates_per_call`` updates).
        curve: the learning curve so far.
        seconds: wall seconds spent training so far.
    """

    params: dict
    opt_state: object
    states: list[EnvState]
    key: jax.Array
    calls: int = 0
    curve: list[TrainPoint] = field(default_factory=list)
    seconds: float = 0.0


def _rollout_and_learn(chain: JaxChain, network: NetworkConfig, config: PPOConfig, optimizer):
    """One update (module docstring) as a function ``(runner, _) -> (runner, metrics)`` for ``lax.scan``."""
    graph = chain.graph
    spec = chain.spec
    mu = float(spec.mu)
    reward_scale = 1.0 - config.gamma
    batch = config.envs * config.rollout
    minibatch = batch // config.minibatches
    potential = chain.transport if config.potential == "transport" else chain.total_variation

    def policy(params, state):
        x, mask = observe(state.counts, state.leader, chain.target(state), state.n_agents, spec.exact, mu, graph,
                          jnp, spec.tv, network.fields)
        logits, value = apply(params, x, mask, state.leader, network, graph, jnp)
        return x, mask, logits, value

    def env_step(carry, key):
        params, state = carry
        k_act, k_env = jax.random.split(key)
        x, mask, logits, value = policy(params, state)
        action = jax.random.categorical(k_act, logits)
        log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], axis=1)[:, 0]
        following, reward, terminated, truncated, stepped = chain.step_batch(k_env, state, action)
        if spec.commit_stays:  # a step of K_t iterations (module docstring)
            discount = config.gamma ** (stepped.t - state.t).astype(jnp.float32)
            reward, trace = discount - 1.0, discount * config.gae_lambda
        else:
            reward = reward * reward_scale
            discount = jnp.full_like(reward, config.gamma)
            trace = jnp.full_like(reward, config.gamma * config.gae_lambda)
        if config.shaping > 0:
            after = jnp.where(terminated, 0.0, potential(stepped))
            reward = reward + config.shaping * (potential(state) - discount * after)
        sample = (x, mask, state.leader, action, log_prob, value, reward, discount, trace,
                  (terminated | truncated).astype(jnp.float32), terminated, truncated, stepped.t)
        return (params, following), sample

    def loss(params, x, mask, leader, action, old_log_prob, advantage, returns):
        logits, value = apply(params, x, mask, leader, network, graph, jnp)
        log_p = jax.nn.log_softmax(logits)
        new_log_prob = jnp.take_along_axis(log_p, action[:, None], axis=1)[:, 0]
        ratio = jnp.exp(new_log_prob - old_log_prob)
        advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
        surrogate = jnp.minimum(ratio * advantage, jnp.clip(ratio, 1 - config.clip, 1 + config.clip) * advantage)
        probs = jnp.exp(log_p)
        entropy = -jnp.sum(jnp.where(mask, probs * log_p, 0.0), axis=1)
        return -surrogate.mean() + config.value_coef * ((value - returns) ** 2).mean() \
            - config.entropy * entropy.mean()

    grad = jax.grad(loss)

    def update(runner, _):
        params, opt_state, state, key = runner
        key, k_roll, k_shuffle = jax.random.split(key, 3)
        (_, state), samples = jax.lax.scan(env_step, (params, state), jax.random.split(k_roll, config.rollout))
        x, mask, leader, action, log_prob, value, reward, discount, trace, done, terminated, truncated, length = samples
        _, _, _, last_value = policy(params, state)

        def gae(carry, t):
            advantage, next_value = carry
            delta = reward[t] + discount[t] * next_value * (1 - done[t]) - value[t]
            advantage = delta + trace[t] * (1 - done[t]) * advantage
            return (advantage, value[t]), advantage

        _, advantages = jax.lax.scan(gae, (jnp.zeros_like(last_value), last_value),
                                     jnp.arange(config.rollout - 1, -1, -1))
        advantages = advantages[::-1]
        returns = advantages + value
        flat = jax.tree.map(lambda a: a.reshape((batch,) + a.shape[2:]),
                            (x, mask, leader, action, log_prob, advantages, returns))

        def epoch(carry, key):
            params, opt_state = carry
            order = jax.random.permutation(key, batch)

            def step(carry, indices):
                params, opt_state = carry
                g = grad(params, *(a[indices] for a in flat))
                updates, opt_state = optimizer.update(g, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state), None

            return jax.lax.scan(step, (params, opt_state), order.reshape(config.minibatches, minibatch))[0], None

        (params, opt_state), _ = jax.lax.scan(epoch, (params, opt_state), jax.random.split(k_shuffle, config.epochs))
        ended = (terminated | truncated).sum()
        per_episode = jnp.maximum(ended, 1)
        metrics = (jnp.where(terminated | truncated, length, 0).sum() / per_episode, terminated.sum() / per_episode,
                   ended)
        return (params, opt_state, state, key), metrics

    return update


def _optimizer(config: PPOConfig):
    """Adam with the gradient norm clipped and the step size falling linearly to 0 over the run's Adam steps."""
    steps = config.updates * config.epochs * config.minibatches
    schedule = optax.linear_schedule(config.learning_rate, 0.0, steps)
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(schedule, eps=1e-5))


def _calls(config: PPOConfig) -> tuple[int, int]:
    """``(calls, updates per call)`` of a run.

    Raises:
        ValueError: settings that cannot run (a batch that the minibatches do not divide, updates that the calls
            do not divide).
    """
    if (config.envs * config.rollout) % config.minibatches:
        raise ValueError(f"envs x rollout = {config.envs * config.rollout} is not a multiple of minibatches="
                         f"{config.minibatches}")
    per_call = min(config.updates_per_call, config.updates)
    if config.updates % per_call:
        raise ValueError(f"updates={config.updates} is not a multiple of updates_per_call={per_call}")
    return config.updates // per_call, per_call


def new_state(chains: Sequence[JaxChain], network: NetworkConfig, config: PPOConfig) -> PPOState:
    """A run's start: fresh parameters, Adam's zero state and every chain's first episodes, from ``config.seed``."""
    _calls(config)
    key = jax.random.key(config.seed)
    key, k_init = jax.random.split(key)
    params = init_params(k_init, network)
    states = []
    for chain in chains:
        key, k_reset = jax.random.split(key)
        states.append(chain.reset_batch(k_reset, config.envs))
    return PPOState(params, _optimizer(config).init(params), states, key)


def train_ppo(chains: Sequence[JaxChain], network: NetworkConfig, config: PPOConfig,
              progress: Callable[[int, TrainPoint], bool] | None = None,
              state: PPOState | None = None) -> tuple[TrainResult, PPOState]:
    """Train the network by PPO on ``chains`` (module docstring), the calls going round the chains in turn, from
    ``state`` (a stopped run of the same chains, network and config; None: :func:`new_state`).

    ``progress(updates_done, point)`` is called after every call; when it returns True the run stops there
    (``finished`` False). Returns the result (the parameters as numpy, the whole curve, the seconds of all the
    run's parts) and the state it ended in.

    Raises:
        ValueError: settings that cannot run (a batch that the minibatches do not divide, no chains, a state of
            other chains).
    """
    if not chains:
        raise ValueError("train_ppo needs at least one chain")
    calls, per_call = _calls(config)
    if state is None:
        state = new_state(chains, network, config)
    if len(state.states) != len(chains):
        raise ValueError(f"the state has the episodes of {len(state.states)} chains; this run has {len(chains)}")
    optimizer = _optimizer(config)
    runs = [jax.jit(lambda runner, f=_rollout_and_learn(chain, network, config, optimizer):
                    jax.lax.scan(f, runner, None, length=per_call)) for chain in chains]
    params, opt_state, states, key = state.params, state.opt_state, list(state.states), state.key
    curve = list(state.curve)
    start = time.perf_counter() - state.seconds
    finished = True
    call = state.calls
    while call < calls:
        c = call % len(chains)
        key, k_call = jax.random.split(key)
        (params, opt_state, states[c], _), (lengths, success, ended) = runs[c]((params, opt_state, states[c], k_call))
        call += 1
        ended = np.asarray(ended, dtype=np.float64)
        total = max(ended.sum(), 1.0)
        point = TrainPoint(call * per_call * config.envs * config.rollout, time.perf_counter() - start,
                           float((np.asarray(lengths) * ended).sum() / total),
                           float((np.asarray(success) * ended).sum() / total))
        curve.append(point)
        if progress is not None and progress(call * per_call, point) and call < calls:
            finished = False
            break
    seconds = time.perf_counter() - start
    result = TrainResult({name: np.asarray(value, dtype=np.float32) for name, value in params.items()}, curve,
                         finished, seconds, call * per_call * config.envs * config.rollout)
    return result, PPOState(params, opt_state, states, key, call, curve, seconds)
