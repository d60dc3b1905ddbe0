"""The compiled core of tabular learning: the epsilon-greedy choice over ``A_v``, the TD updates of SARSA and
Q-learning (with committed Stays and the symmetry orbits), the DTMC and mean-field episodes and the chunk loop
(:mod:`robotherd.learning.tabular` gives the math)."""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from robotherd.chain.sampling import uniform_int
from robotherd.chain.swarm import mean_field_step_inplace, repel
from robotherd.chain.task import counts_terminal
from robotherd.learning.tabular.config import TrainConfig
from robotherd.learning.tabular.index import _fractions_terminal, level_group, observe_counts, observe_fractions

__all__ = ["LearningRule", "choose_action", "epsilon_greedy", "greedy_action", "n_choices", "random_composition"]

@numba.njit(cache=True, inline="always")
def _td_update(q, s, a, target, alpha, orbit_rows, orbit_actions):
    """``Q(s, a) <- Q(s, a) + alpha (target - Q(s, a))``, written to every entry of the orbit of ``(s, a)``
    (:mod:`robotherd.learning.symmetry`; the identity alone when the table is untied)."""
    value = q[s, a] + alpha * (target - q[s, a])
    q[s, a] = value
    if orbit_rows.shape[0] > 1:  # g = 0 is the identity, (s, a) itself
        leader = s % orbit_actions.shape[1]
        for g in range(1, orbit_rows.shape[0]):
            q[orbit_rows[g, s], orbit_actions[g, leader, a]] = value


@numba.njit(cache=True, inline="always")
def _row_max(q, s, options, v, n):
    """``(max, first index of the max, number of ties, bit mask of the tied actions)`` of row ``s`` of ``q`` over
    the actions ``options[v, :n]`` (increasing; the leader's ``A_v`` at vertex v, see :func:`action_options`).
    (The 2-D table and the vertex, not a row view of it: a view per step costs a fifth of the trainer's speed.)"""
    first = options[v, 0]
    best = q[s, first]
    for i in range(1, n):
        b = options[v, i]
        value = q[s, b]
        if value > best:
            best = value
            first = b
    ties = 0
    mask = 0
    for i in range(n):
        b = options[v, i]
        tied = q[s, b] == best
        ties += tied
        mask |= np.int64(tied) << b
    return best, first, ties, mask


@numba.njit(cache=True, inline="always")
def _choose(x, epsilon, options, v, n, first, ties, mask):
    """Epsilon-greedy action among the available ``options[v, :n]`` from the row's :func:`_row_max` and one
    uniform ``x`` (drawn when epsilon > 0 or there is a tie, else unused).

    ``x < epsilon`` explores with the ``floor(n x / epsilon)``-th available action; otherwise the greedy
    one, a tie broken by the ``floor(ties (x - epsilon) / (1 - epsilon))``-th tied action. Given its branch each
    scaled ``x`` is uniform on [0, 1), so the law is the usual one (to within 2^-53 per value) and one uniform
    serves both choices.
    """
    if x < epsilon:
        return options[v, min(np.int64(x / epsilon * n), n - 1)]
    if ties == 1:
        return first
    pick = min(np.int64((x - epsilon) / (1.0 - epsilon) * ties), ties - 1)
    for i in range(n):
        b = options[v, i]
        if (mask >> b) & 1:
            if pick == 0:
                return b
            pick -= 1
    return first


@numba.njit(cache=True, inline="always")
def _draw(epsilon, ties, rng):
    """The one uniform of a choice: drawn when epsilon > 0 or the greedy action is tied, else 1 (unused)."""
    return rng.random() if epsilon > 0.0 or ties > 1 else 1.0


@numba.njit(cache=True)
def epsilon_greedy(q, s, options, v, n, epsilon, rng):
    """``(action, explored)``: the epsilon-greedy action at row ``s`` of the flat table among the available
    ``options[v, :n]`` (:func:`action_options`) by the trainer's rule (:func:`_row_max` then :func:`_choose`, one uniform when
    epsilon > 0 or tied), and whether it was the exploring branch. Callable from Python with a
    ``numpy.random.Generator``, which it advances as the compiled trainer and evaluator do."""
    _, first, ties, mask = _row_max(q, s, options, v, n)
    x = _draw(epsilon, ties, rng)
    return _choose(x, epsilon, options, v, n, first, ties, mask), x < epsilon


@numba.njit(cache=True, inline="always")
def choose_action(q, s, options, v, n, epsilon, rng):
    """The action of :func:`epsilon_greedy`, inlined into compiled loops."""
    _, first, ties, mask = _row_max(q, s, options, v, n)
    return _choose(_draw(epsilon, ties, rng), epsilon, options, v, n, first, ties, mask)


@numba.njit(cache=True)
def greedy_action(q, s, options, v, n):
    """The first (lowest) greedy action at row ``s`` among ``options[v, :n]``: no randomness."""
    return _row_max(q, s, options, v, n)[1]


class LearningRule(NamedTuple):
    """The TD rule and episode settings as the compiled kernels take them (:class:`TrainConfig`'s fields):
    ``sarsa`` (else Q-learning), ``gamma``, the iterations per episode at most, ``time_reward`` (-1 per
    iteration, else the paper's), ``mask_noops`` and ``random_starts``. Alpha and epsilon come per episode."""

    sarsa: bool
    gamma: float
    max_iterations: int
    time_reward: bool
    mask_noops: bool
    random_starts: float
    commit_stays: bool

    @classmethod
    def of(cls, config: TrainConfig) -> LearningRule:
        return cls(config.algo == "sarsa", float(config.gamma), int(config.max_iterations),
                   config.reward == "time", bool(config.mask_noops), float(config.random_starts),
                   bool(config.commit_stays))


@numba.njit(cache=True, inline="always")
def n_choices(n_options, leader, mask_noops, empty):
    """How many of ``options[leader]`` the leader chooses among: all of ``A_v``, or without Stay (the last one)
    when ``mask_noops`` and its cell is ``empty``."""
    return n_options[leader] - (mask_noops and empty)


@numba.njit(cache=True, inline="always")
def random_composition(counts, n, rng):
    """Fill ``counts`` (length M) with a uniformly random composition of ``n`` (every one of the
    ``C(n+M-1, M-1)`` equally likely): M-1 distinct bars among ``n+M-1`` slots, drawn one by one uniformly
    among the free slots, and the gaps between them. The sorted bars are kept in ``counts[:M-1]`` and turned
    into the gaps in place from the last one down (nothing allocated: the trainer's kernel has no NRT)."""
    m = counts.shape[0]
    slots = n + m - 1
    bars = counts  # bars[:j] sorted
    for j in range(m - 1):
        pick = uniform_int(slots - j, rng)  # the pick-th free slot
        for i in range(j):  # skip the taken slots at or below the pick
            if bars[i] <= pick:
                pick += 1
        at = j
        while at > 0 and bars[at - 1] > pick:
            bars[at] = bars[at - 1]
            at -= 1
        bars[at] = pick
    if m == 1:
        counts[0] = n
        return
    counts[m - 1] = slots - bars[m - 2] - 1
    for j in range(m - 2, 0, -1):
        counts[j] = bars[j] - bars[j - 1] - 1


@numba.njit(cache=True, inline="always")
def _start_counts(counts, initial, n, random_starts, rng):
    """An episode's start: a random composition with probability ``random_starts`` (one uniform drawn only
    when it is strictly between 0 and 1), else ``initial``."""
    if random_starts >= 1.0 or (random_starts > 0.0 and rng.random() < random_starts):
        random_composition(counts, n, rng)
    else:
        for v in range(counts.shape[0]):  # a slice assignment would need the NRT
            counts[v] = initial[v]


@numba.njit(cache=True, inline="always")
def _td_step(q, sarsa, alpha, gamma, max_iterations, s, a, reward, s2, done, options, v, n, epsilon, k, rng,
             orbit_rows, orbit_actions):
    """The TD update of ``Q(s, a)`` after the ``k``-th step, which gave ``reward`` and led to row ``s2`` (terminal
    when ``done``), and the next action among the available ``options[v, :n]``; returns it, or -1 when the episode
    is over. ``reward`` and ``gamma`` are those of the whole step: after a committed run of j Stays, its discounted
    reward and ``gamma^j``. SARSA draws the next action first and bootstraps from it; Q-learning bootstraps from
    the max and then draws from the updated row (module docstring)."""
    if done:
        _td_update(q, s, a, reward, alpha, orbit_rows, orbit_actions)
        return -1
    best, first, ties, mask = _row_max(q, s2, options, v, n)
    if sarsa:
        a2 = _choose(_draw(epsilon, ties, rng), epsilon, options, v, n, first, ties, mask)
        _td_update(q, s, a, reward + gamma * q[s2, a2], alpha, orbit_rows, orbit_actions)
        return -1 if k >= max_iterations else a2
    _td_update(q, s, a, reward + gamma * best, alpha, orbit_rows, orbit_actions)
    if k >= max_iterations:
        return -1
    if s2 == s:  # the update changed the row the next action is chosen from
        best, first, ties, mask = _row_max(q, s2, options, v, n)
    return _choose(_draw(epsilon, ties, rng), epsilon, options, v, n, first, ties, mask)


@numba.njit(cache=True, inline="always")
def _run_goes_on(rule, done, changed, k, emptied):
    """Whether a run of Stays takes one more (module docstring, committed Stays): only with ``commit_stays``, while
    the episode goes on, the row group is unchanged, the cap is not reached and the leader's cell holds followers."""
    return rule.commit_stays and not (done or changed or k >= rule.max_iterations or emptied)


@numba.njit(cache=True, inline="always")
def _dtmc_episode(q, rule, task, alpha, epsilon, counts, levels, rng):
    """One episode on the count chain from the task's start or a random one (leader uniform); returns its length
    (0 when the start is terminal). Only a Stay changes the counts, hence F, the reward and termination."""
    m = counts.shape[0]
    D, stay, move, options, n_options = task.D, task.stay, task.move, task.options, task.n_options
    exact, target_counts, mu, tv, repulsion = task.exact, task.target_counts, task.mu, task.tv, task.repulsion
    n, level_table, sq_table, target_fractions = task.n, task.level_table, task.sq_table, task.target_fractions
    dense, table, starts, lookup, first_sum, unseen = (task.row_dense, task.row_table, task.row_starts,
                                                       task.row_lookup, task.row_first_sum, task.unseen)
    sarsa, gamma, max_iterations, time_reward, mask_noops, random_starts, _ = rule
    leader = uniform_int(m, rng)
    _start_counts(counts, task.initial, n, random_starts, rng)
    sq = observe_counts(counts, n, D, level_table, sq_table, target_fractions, levels)
    if counts_terminal(counts, n, target_fractions, sq, exact, target_counts, mu, tv):
        return 0
    group = level_group(levels, D, dense, table, starts, lookup, first_sum, unseen)
    s = group * m + leader
    a = choose_action(q, s, options, leader, n_choices(n_options, leader, mask_noops, counts[leader] == 0),
                      epsilon, rng)
    k = 0
    while a >= 0:
        done = False
        reward, discount = 0.0, 1.0  # the step's (or run of Stays') discounted reward, and gamma^(its length)
        if a == stay:
            before, going = group, True
            while going:  # one Stay, or with commit_stays the Stays until the group changes (module docstring)
                repel(counts, leader, repulsion, rng)
                sq = observe_counts(counts, n, D, level_table, sq_table, target_fractions, levels)
                done = counts_terminal(counts, n, target_fractions, sq, exact, target_counts, mu, tv)
                group = level_group(levels, D, dense, table, starts, lookup, first_sum, unseen)
                k += 1
                reward, discount = reward + discount * (-1.0 if time_reward else -sq), discount * gamma
                going = _run_goes_on(rule, done, group != before, k, mask_noops and counts[leader] == 0)
        else:
            leader = move[leader, a]
            k += 1
            reward, discount = -1.0 if time_reward else -sq, gamma
        s2 = group * m + leader  # only a Stay changes F, hence the group
        a = _td_step(q, sarsa, alpha, discount, max_iterations, s, a, reward, s2, done, options,
                     leader, n_choices(n_options, leader, mask_noops, counts[leader] == 0), epsilon, k, rng,
                     task.orbit_rows, task.orbit_actions)
        s = s2
    return k


@numba.njit(cache=True, inline="always")
def _meanfield_episode(q, rule, task, alpha, epsilon, counts, fractions, levels, rng):
    """One episode on the mean-field model (module docstring) from the task's start fractions, or a random
    composition's; returns its length. Only a Stay changes the fractions."""
    m = fractions.shape[0]
    D, stay, move, options, n_options = task.D, task.stay, task.move, task.options, task.n_options
    exact, target_counts, mu, tv, n, target_fractions = task.exact, task.target_counts, task.mu, task.tv, task.n, \
        task.target_fractions
    neighbours, beta = task.repulsion[0], task.beta
    dense, table, starts, lookup, first_sum, unseen = (task.row_dense, task.row_table, task.row_starts,
                                                       task.row_lookup, task.row_first_sum, task.unseen)
    sarsa, gamma, max_iterations, time_reward, mask_noops, random_starts, _ = rule
    leader = uniform_int(m, rng)
    _start_counts(counts, task.initial, n, random_starts, rng)
    for v in range(m):
        fractions[v] = counts[v] / n
    sq = observe_fractions(fractions, D, target_fractions, levels)
    if _fractions_terminal(fractions, n, target_fractions, sq, exact, target_counts, mu, tv):
        return 0
    group = level_group(levels, D, dense, table, starts, lookup, first_sum, unseen)
    s = group * m + leader
    a = choose_action(q, s, options, leader, n_choices(n_options, leader, mask_noops, fractions[leader] == 0.0),
                      epsilon, rng)
    k = 0
    while a >= 0:
        done = False
        reward, discount = 0.0, 1.0  # as in _dtmc_episode
        if a == stay:
            before, going = group, True
            while going:
                mean_field_step_inplace(fractions, leader, a, move, stay, neighbours, beta)
                sq = observe_fractions(fractions, D, target_fractions, levels)
                done = _fractions_terminal(fractions, n, target_fractions, sq, exact, target_counts, mu, tv)
                group = level_group(levels, D, dense, table, starts, lookup, first_sum, unseen)
                k += 1
                reward, discount = reward + discount * (-1.0 if time_reward else -sq), discount * gamma
                going = _run_goes_on(rule, done, group != before, k, mask_noops and fractions[leader] == 0.0)
        else:
            leader = move[leader, a]
            k += 1
            reward, discount = -1.0 if time_reward else -sq, gamma
        s2 = group * m + leader  # only a Stay changes F, hence the group
        a = _td_step(q, sarsa, alpha, discount, max_iterations, s, a, reward, s2, done, options,
                     leader, n_choices(n_options, leader, mask_noops, fractions[leader] == 0.0), epsilon, k, rng,
                     task.orbit_rows, task.orbit_actions)
        s = s2
    return k


@numba.njit(cache=True, _nrt=False)
def _dtmc_chunk(q, rule, task, alphas, epsilons, first, last, step_budget, rng, lengths, counts, levels):
    """Run episodes ``first, first+1, ..., last-1`` on the count chain until all are done or ``step_budget`` steps
    were spent (checked between episodes only); returns ``(next_episode, steps)``. ``lengths[e]`` receives each
    episode's length; ``counts`` and ``levels`` (int64, each of length M) are scratch.

    Compiled without numba's reference counting (``_nrt=False``), so it allocates nothing (hence the scratch
    arrays from the caller, who owns every array for the call). With it, every array handed to an inlined helper
    (``repel``, ``observe_counts``, ``level_group``, ``_td_step``, ...) was an atomic incref and decref that
    LLVM could not prune across the helpers' branches: about half of the trainer's time (perf, README).

    Each model has its chunk kernel (:func:`_meanfield_chunk`), so that a run compiles only its own episode: with
    both episodes inlined into one kernel the first run of an install compiled the mean field's too."""
    steps = 0
    e = first
    while e < last and steps < step_budget:
        k = _dtmc_episode(q, rule, task, alphas[e], epsilons[e], counts, levels, rng)
        lengths[e] = k
        steps += k
        e += 1
    return e, steps


@numba.njit(cache=True, _nrt=False)
def _meanfield_chunk(q, rule, task, alphas, epsilons, first, last, step_budget, rng, lengths, counts, fractions,
                     levels):
    """:func:`_dtmc_chunk` on the mean-field model; ``fractions`` (float64, length M) is scratch too."""
    steps = 0
    e = first
    while e < last and steps < step_budget:
        k = _meanfield_episode(q, rule, task, alphas[e], epsilons[e], counts, fractions, levels, rng)
        lengths[e] = k
        steps += k
        e += 1
    return e, steps
