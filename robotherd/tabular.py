"""Tabular SARSA and Q-learning on the count-based herding chain (paper section 2.2, eqs. 8 and 9).

State and table
    The state is ``S_env = (F_0, ..., F_{M-1}, leader)`` with ``F_v = floor(D n_v / N + 1/2)`` in ``0..D``. The Q table
    has a row group per discretized distribution ``F`` the dynamics can reach (:class:`robotherd.compositions.LevelIndex`:
    every composition of D by rank, then the level vectors with ``sum F != D`` that rounding reaches at the task's N,
    or from any fractions for the mean-field model), plus one last group for every other ``F`` (never reached in
    training, so it keeps its initial value, as an unvisited state of a dense table would: a policy tested at
    another N reads it). Shape ``(rows, M, A)`` in float64: ``(C(D+M-1, M-1) + E + 1) M A`` values instead of the
    dense ``(D+1)^M M A``; 3x3 grid at D = N = 10: 43,759 row groups for 11^9 = 2.4e9. Flattened, row
    ``state_row(F, leader, ...) = level_row(F) * M + leader`` holds the A action values. Tables over 2 GiB are
    refused.

Actions: the leader's action set at its vertex v is the paper's ``A_v`` (eq. 4; :attr:`robotherd.graph.Graph.valid`): the moves
along an out-edge of v and Stay. On the 2x2 grid a corner has Right or Left, Down or Up, and Stay; a move off the
grid is never chosen, so its table entries are never updated and keep their initial value. With ``mask_noops``
Stay is left out too while the leader's cell is empty (it would change nothing: a greedy Stay there loops for ever).

Rewards (``reward``): ``paper``, ``R = -sum_v (n_v/N - T_v)^2`` observed after the step, or ``time``, ``R = -1``
per iteration, whose optimum (gamma -> 1) is the fewest expected iterations, the figure the tests report and
:mod:`robotherd.optimal` minimises.

Untried actions (``q_init``): ``zero``, the paper's table of zeros, leaves an action never tried with the top value
of its row when every reward is negative, so it wins the greedy choice and can trap a test run. ``pessimistic``
starts every entry below any return, so a tried action always beats an untried one; ``optimistic`` (the recipe's)
learns from zeros, which under the time reward are above every return, so that greedy learning tries each action it
meets, and writes the entries never updated at the pessimistic value when training ends, so that no untried action
is ever greedy when the policy acts (:meth:`TrainConfig.untried_value` proves both).

Updates, with ``v'`` the leader's vertex in ``S'`` and ``Q(terminal, .) = 0``::

    SARSA (eq. 8)        Q(S,A) <- Q(S,A) + alpha [R + gamma Q(S',A')                 - Q(S,A)]
    Q-learning (eq. 9)   Q(S,A) <- Q(S,A) + alpha [R + gamma max_{a in A_v'} Q(S',a)  - Q(S,A)]

SARSA draws ``A'`` from ``S'`` before it updates ``Q(S,A)`` and then takes ``A'``; Q-learning updates first and then
draws its next action from the updated table (Sutton and Barto's boxed algorithms). On termination (``MSE < mu``
or, for an exact target, the counts equal ``N T``) the target is ``R`` alone; an episode cut at ``max_iterations``
bootstraps as usual.

Committed Stays (``commit_stays``): a Stay that leaves the row group unchanged (``F`` as it was) is taken again,
without a choice, until ``F`` changes, the episode ends, the cap is reached or (with ``mask_noops``) the cell
empties; the run of ``j`` Stays makes one update, a semi-Markov one (Sutton, Precup and Singh 1999, options)::

    Q(S,Stay) <- Q(S,Stay) + alpha [R_1 + gamma R_2 + ... + gamma^(j-1) R_j + gamma^j Q(S',A') - Q(S,Stay)]

with ``A'`` as above. Why: the table sees the counts only through ``F``, so a greedy policy that stays in a row
stays again while the row is unchanged: in the row, Stay means "Stay until F changes". The one-step update
values it as "Stay once, then the row's best action" instead, a plan no policy of the table can carry out, and
where the row's best action is to walk away, a Stay that must be repeated to pay off (a cell 5 followers above
its target at D = 10, N = 100 needs several) is valued as one Stay and a walk, below walking now. Committed, the
value of a Stay is the value of what the greedy policy does. (With ``D = N`` a row is a count state, and
repeating the Stay loses nothing: the state and so the best action are unchanged.) Exploration acts between runs.
The step counts (``steps``, episode lengths, steps per second) still count iterations: a run of j Stays is j
steps and one update.

Episodes and randomness
    Every episode starts from the task's initial counts with the leader at a vertex drawn uniformly
    (``floor(M U)``, one uniform); with ``random_starts`` > 0 that fraction of the episodes starts instead from a
    uniformly random composition of N (:func:`random_composition`; one more uniform per episode decides which,
    none when the fraction is 0 or 1). Actions are epsilon-greedy over ``A_v`` with one uniform ``X`` per choice (drawn
    when epsilon > 0 or the greedy action is tied): ``X < epsilon`` picks the ``floor(|A_v| X / epsilon)``-th
    available action, otherwise the greedy one among ``A_v``, ties broken by the
    ``floor(ties (X - epsilon) / (1 - epsilon))``-th tied action; given its branch
    each scaled ``X`` is uniform, so this is the usual rule. Epsilon and alpha are fixed per episode by their
    schedules (:meth:`TrainConfig.epsilons`, :meth:`TrainConfig.alphas`). The repulsion is :func:`robotherd.swarm.repel`, inlined into the loop: the
    exact sequential-binomial multinomial, binomials of at most 256 trials drawn with one uniform from the rates'
    tabulated CDFs, larger ones by :func:`robotherd.sampling.binomial` (:mod:`robotherd.sampling`).

    One ``numpy.random.Generator`` (PCG64 from ``seed``) drives everything, and the compiled loop only stops at
    episode boundaries, so a run split into chunks, or interrupted and resumed from a :class:`TrainState` (which
    keeps the generator's state), ends with exactly the same table as one uninterrupted run.

Mean-field model (``TrainConfig(model="meanfield")``, paper eq. 6 and its conclusion)
    The fractions evolve deterministically: on Stay at ``v``, ``S_u += beta_(v,u) S_v`` for each neighbour and
    ``S_v`` loses the same (:func:`robotherd.swarm.mean_field_step_inplace`); moves change no fraction. Only leader
    starts, exploration and ties are random. The state is discretized as on the DTMC, ``F_v = floor(D S_v + 1/2)``,
    computed as ``floor(D S_v + 1/2 + 1e-9)`` (:data:`MEANFIELD_HALF_TOLERANCE`): a float that is a rounding error
    below a half (``D S_v = 3.4999999999999996`` for the real 3.5) rounds up, as the exact value does. Reward
    ``-sum_v (S_v - T_v)^2``; termination ``MSE < mu``. An exact target is never met exactly by the mean field
    (it approaches it geometrically), so for ``exact`` tasks an episode ends when every ``N S_v`` is within 1/2 of
    the target count ``N T_v``, i.e. when the nearest counts to ``N S`` are the target's. The trained table is for
    the count-based chain and is evaluated on it (:mod:`robotherd.evaluate`).
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import numba
import numpy as np

from robotherd.compositions import LevelIndex, level_row
from robotherd.files import NPZ_READ_ERRORS, atomic_savez
from robotherd.planning import plan_moves
from robotherd.sampling import uniform_int
from robotherd.swarm import mean_field_step_inplace, repel
from robotherd.symmetry import orbit_tables, task_symmetries
from robotherd.task import REWARDS, HerdingTask, counts_terminal, level, squared_error

__all__ = [
    "ALGORITHMS",
    "DECAYS",
    "DYNAMICS",
    "EPSILON_DECAYS",
    "INITIAL_VALUES",
    "RECIPES",
    "REWARDS",
    "LearningRule",
    "TaskArrays",
    "TrainConfig",
    "TrainProgress",
    "TrainResult",
    "TrainState",
    "action_options",
    "checkpoint_path",
    "choose_action",
    "count_rows",
    "epsilon_greedy",
    "greedy_action",
    "load_checkpoint",
    "n_choices",
    "observe_counts",
    "observe_fractions",
    "random_composition",
    "recipe_config",
    "run_chunks",
    "save_checkpoint",
    "state_index",
    "state_row",
    "table_index",
    "table_shape",
    "task_arrays",
    "train",
]

ALGORITHMS = ("sarsa", "qlearning")
EPSILON_DECAYS = ("none", "linear", "exponential")
DECAYS = EPSILON_DECAYS
"""Schedules of epsilon and alpha over the episodes (:meth:`TrainConfig.epsilons`, :meth:`TrainConfig.alphas`)."""
INITIAL_VALUES = ("zero", "pessimistic", "optimistic")
"""The table's value before any update (:meth:`TrainConfig.initial_value`)."""
PAPER_REWARD_BOUND = 2.0
"""``sum_v (S_v - T_v)^2 <= 2`` for any two distributions S, T: the paper reward's lowest value is above -2."""
DYNAMICS = ("dtmc", "meanfield")
"""The dynamics a policy can be trained on (``TrainConfig.model``): the count chain or its mean-field model."""
MEANFIELD_HALF_TOLERANCE = 1e-9
"""A mean-field ``D S_v`` within this of a half ``k + 1/2`` rounds up, as the exact value at the half does."""
_INDEX_TABLE_N = 1 << 16
MAX_TABLE_BYTES = 2 * 1024**3
MAX_EPISODES = 50_000_000
"""Most episodes a run may have: their lengths and epsilons take 16 bytes each (800 MB at the limit)."""
_CHECKPOINT_FORMAT = "robotherd-checkpoint"


def _is_int(value) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, np.integer))


def _is_number(value) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating)) \
        and bool(np.isfinite(value))


@dataclass(frozen=True)
class TrainConfig:
    """Settings of one training run; the defaults are the paper's (section 3).

    Attributes:
        algo: ``"sarsa"`` (eq. 8, on-policy) or ``"qlearning"`` (eq. 9, off-policy).
        alpha: learning rate in [0, 1] (dimensionless).
        gamma: discount factor per iteration in [0, 1].
        epsilon: exploration probability of the first episode, in [0, 1].
        epsilon_decay: ``"none"`` (epsilon throughout), ``"linear"`` or ``"exponential"`` from ``epsilon`` at the
            first episode to ``epsilon_min`` at the last one.
        epsilon_min: exploration probability of the last episode when decaying, in [0, epsilon]; > 0 for
            ``"exponential"``. Ignored for ``"none"``.
        episodes: number of episodes (>= 1).
        max_iterations: iterations (TD steps) per episode at most (>= 1).
        seed: seed of the run's PCG64 generator (integer >= 0).
        model: the dynamics trained on: ``"dtmc"``, the count-based chain with sampled repulsion (the paper's
            training), or ``"meanfield"``, the deterministic mean-field limit (paper eq. 6; see the module
            docstring for its discretization and termination).
        reward: ``"paper"`` (``-sum_v (S_v - T_v)^2``) or ``"time"`` (-1 per iteration: the learner's optimum is
            then the fewest expected iterations, the figure every test reports).
        alpha_decay: ``"none"``, ``"linear"`` or ``"exponential"`` from ``alpha`` at the first episode to
            ``alpha_min`` at the last (:meth:`alphas`).
        alpha_min: the last episode's learning rate when decaying, in [0, alpha]; > 0 for ``"exponential"``.
        q_init: ``"zero"`` (the paper's table of zeros); ``"pessimistic"``: every entry starts at
            :meth:`initial_value`, below any return, so that an action never tried is never greedy; or
            ``"optimistic"``: the table starts at 0, above every return of the time reward, so that greedy
            learning tries every action it meets (optimism in the face of uncertainty), and the table
            :func:`train` returns has every entry never updated set to the pessimistic value: no untried action
            is ever greedy when the policy acts. ``"optimistic"`` needs the time reward, and both need gamma < 1
            (:meth:`untried_value`).
        random_starts: fraction of episodes, in [0, 1], that start from a uniformly random composition of the
            N followers (each composition equally likely) instead of the task's initial counts, for coverage of
            the states a test from another start meets; the leader starts uniformly either way.
        mask_noops: Stay in a cell without followers changes nothing, so it is left out of the choices (as a move
            off the grid is): in training, and wherever the policy acts (:attr:`robotherd.policy.Policy.mask_noops`).
        plan_moves: the table :func:`train` returns has its move values recomputed from its Stay values
            (:func:`robotherd.planning.plan_moves`: moves are deterministic and cost one iteration, so walking is
            a shortest-path problem inside a row group), which makes every greedy walk of moves end with a Stay
            on a cell holding followers: no move-only cycle. Needs the time reward and gamma < 1.
        symmetric: tie the table over the task's symmetries (:mod:`robotherd.symmetry`): each TD update is
            written to every mirror image of its entry, so that ``Q(p s, p a) = Q(s, a)`` for every symmetry
            ``p`` (the optimal values have it) and mirror branches of a symmetric task share their values.
        commit_stays: a Stay that leaves ``F`` unchanged is repeated until ``F`` changes, with one semi-Markov
            update for the run (module docstring): the value of a Stay is then that of the greedy policy's
            repeated Stays.
    """

    algo: str = "sarsa"
    alpha: float = 0.3
    gamma: float = 0.9
    epsilon: float = 0.1
    epsilon_decay: str = "none"
    epsilon_min: float = 0.01
    episodes: int = 5000
    max_iterations: int = 5000
    seed: int = 0
    model: str = "dtmc"
    reward: str = "paper"
    alpha_decay: str = "none"
    alpha_min: float = 0.0
    q_init: str = "zero"
    random_starts: float = 0.0
    mask_noops: bool = False
    plan_moves: bool = False
    symmetric: bool = False
    commit_stays: bool = False

    def __post_init__(self) -> None:
        if self.algo not in ALGORITHMS:
            raise ValueError(f"algo is {self.algo!r}; choose one of {', '.join(ALGORITHMS)}")
        if self.model not in DYNAMICS:
            raise ValueError(f"model is {self.model!r}; choose one of {', '.join(DYNAMICS)}")
        for name in ("alpha", "gamma", "epsilon"):
            value = getattr(self, name)
            if not _is_number(value) or not 0 <= value <= 1:
                raise ValueError(f"{name} is {value!r}; it must be a number in [0, 1]")
        if self.epsilon_decay not in EPSILON_DECAYS:
            raise ValueError(f"epsilon_decay is {self.epsilon_decay!r}; choose one of {', '.join(EPSILON_DECAYS)}")
        if not _is_number(self.epsilon_min) or not 0 <= self.epsilon_min <= 1:
            raise ValueError(f"epsilon_min is {self.epsilon_min!r}; it must be a number in [0, 1]")
        if self.epsilon_decay != "none" and self.epsilon_min > self.epsilon:
            raise ValueError(f"epsilon_min is {self.epsilon_min!r}; a decay needs it <= epsilon={self.epsilon!r}")
        if self.epsilon_decay == "exponential" and self.epsilon_min <= 0:
            raise ValueError("epsilon_min is 0; an exponential decay needs epsilon_min > 0")
        for name in ("episodes", "max_iterations"):
            value = getattr(self, name)
            if not _is_int(value) or value < 1:
                raise ValueError(f"{name} is {value!r}; it must be an integer >= 1")
        if self.episodes > MAX_EPISODES:
            raise ValueError(f"episodes is {self.episodes}, over the limit of {MAX_EPISODES} (16 bytes each: "
                             f"{16 * self.episodes / 2**30:.3g} GiB)")
        if not _is_int(self.seed) or self.seed < 0:
            raise ValueError(f"seed is {self.seed!r}; it must be an integer >= 0")
        for name, allowed in (("reward", REWARDS), ("alpha_decay", DECAYS), ("q_init", INITIAL_VALUES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} is {getattr(self, name)!r}; choose one of {', '.join(allowed)}")
        for name in ("alpha_min", "random_starts"):
            value = getattr(self, name)
            if not _is_number(value) or not 0 <= value <= 1:
                raise ValueError(f"{name} is {value!r}; it must be a number in [0, 1]")
        if self.alpha_decay != "none" and self.alpha_min > self.alpha:
            raise ValueError(f"alpha_min is {self.alpha_min!r}; a decay needs it <= alpha={self.alpha!r}")
        if self.alpha_decay == "exponential" and self.alpha_min <= 0:
            raise ValueError("alpha_min is 0; an exponential decay needs alpha_min > 0")
        if self.q_init != "zero" and self.gamma >= 1:
            raise ValueError(f"q_init is {self.q_init!r} with gamma=1; it needs gamma < 1")
        if self.q_init == "optimistic" and self.reward != "time":
            raise ValueError("q_init is 'optimistic' with the paper reward; it needs reward 'time' (a paper-reward "
                             "entry can stay 0 when updated, so untried ones could not be told apart)")
        for name in ("mask_noops", "plan_moves", "symmetric", "commit_stays"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} is {getattr(self, name)!r}; it must be True or False")
        if self.plan_moves and (self.reward != "time" or self.gamma >= 1):
            raise ValueError(f"plan_moves needs reward 'time' and gamma < 1 (a move then costs exactly one "
                             f"iteration), not reward {self.reward!r} with gamma={self.gamma!r}")

    def epsilons(self) -> np.ndarray:
        """Epsilon of each episode, shape (episodes,).

        ``linear``: ``eps_e = epsilon + (epsilon_min - epsilon) e / (episodes - 1)``;
        ``exponential``: ``eps_e = epsilon (epsilon_min / epsilon)^(e / (episodes - 1))``.
        """
        return _schedule(self.epsilon, self.epsilon_decay, self.epsilon_min, self.episodes)

    def alphas(self) -> np.ndarray:
        """Learning rate of each episode, shape (episodes,): :meth:`epsilons`' schedules for alpha."""
        return _schedule(self.alpha, self.alpha_decay, self.alpha_min, self.episodes)

    def initial_value(self) -> float:
        """The table's entries before any update: :meth:`untried_value` for ``q_init="pessimistic"``, else 0."""
        return self.untried_value() if self.q_init == "pessimistic" else 0.0

    def untried_value(self) -> float:
        """``L = -r/(1 - gamma) - 1``, with ``r`` the largest cost of one iteration (1 for the time reward,
        :data:`PAPER_REWARD_BOUND` for the paper's): below every return (each is above ``-r/(1 - gamma)``).

        Started at ``L`` (``"pessimistic"``), every TD target is above ``L``, ``R + gamma Q >= -r + gamma L =
        L + (1 - gamma)``, so an entry once updated (alpha > 0) stays above ``L`` and the entries at ``L`` are
        exactly the actions never tried. Started at 0 with the time reward (``"optimistic"``), every target is
        ``-1 + gamma Q <= -1``, so an updated entry is below 0 for ever and the entries still at 0 are exactly
        the untried ones; :func:`train` gives them ``L``."""
        cost = 1.0 if self.reward == "time" else PAPER_REWARD_BOUND
        return -cost / (1.0 - self.gamma) - 1.0

    def to_dict(self) -> dict:
        return asdict(self)


RECIPES: dict[str, dict] = {
    "paper": dict(alpha=0.3, gamma=0.9, epsilon=0.1, epsilon_decay="none", episodes=5000, max_iterations=5000,
                  reward="paper", alpha_decay="none", q_init="zero", random_starts=0.0, mask_noops=False,
                  plan_moves=False, symmetric=False, commit_stays=False),
    "robotherd": dict(alpha=0.3, gamma=0.999, epsilon=0.3, epsilon_decay="linear", epsilon_min=0.0,
                      episodes=5_000_000, max_iterations=1000, reward="time", alpha_decay="linear", alpha_min=0.01,
                      q_init="optimistic", random_starts=0.5, mask_noops=True, plan_moves=True, symmetric=True,
                      commit_stays=True),
}
"""Named sets of :class:`TrainConfig` values (:func:`recipe_config`). ``paper``: the paper's section 3 (the
defaults). ``robotherd``: the recommended one, by exact evaluation near the optimum (README): the time reward
(its optimum is the fewest iterations) with gamma near 1; an optimistic table while learning (every action gets
tried) that is pessimistic where untried once learnt (no untried action is ever greedy), no Stay in an empty
cell (no greedy no-op) and planned moves (no move-only cycle), so no greedy walk is trapped; half the episodes
from random compositions (the states other starts meet); epsilon and alpha decaying linearly to 0 and 0.01; the
table tied over the task's symmetries and Stays committed until ``F`` changes.

The last two are what the aliasing of ``F`` at N = 100 (N/D = 10 or 5 followers per level) asks for. Untied,
the greedy policies a run ends with fall into basins: a convention such as "work on cell 0 first", where a leader
that starts on cell 3 walks to cell 0, holds itself up, because the branch the learner neglects has stale values
(:mod:`robotherd.symmetry`); at D = 20, beta = 0.05, 2 of 8 runs (Q-learning seeds 0-1, SARSA 0-5) ended at
1.06x the optimum, the others at 1.037-1.045x, and 15-40 M episodes did not help. Tied, 14 of 14 runs
(Q-learning seeds 0-7, SARSA 0-5) ended at 1.038-1.040x. Tied but one Stay at a time, D = 10 ended at 1.092x in
every run: at ``F = (2, 2, 2, 4)`` with the leader on cell 0, a Stay there is valued as one Stay and then the
row's best action, a walk to cell 3, so the leader walks at once instead of staying the several times cell 0
needs. Committed Stays value what the policy does (module
docstring), and D = 10 ends at 1.0056x the optimum, under the F-based 23.64 the issue found (1.020x).

Measured by ``benchmarks/bench_recipe.py`` (exact evaluation, seeds 0-2, both algorithms): N = 10, beta = 0.1,
D = 10, exact target 1.0035-1.0111x; N = 100, mu = 0.0025, beta = 0.05: D = 10 1.0056x, D = 20 1.0379-1.0396x;
beta = 0.1, D = 10 1.0117-1.0118x; no trapped state, P(T <= 1000) = 1 - 1e-15. Why 5,000,000 episodes (about
90-250 M iterations, 7.7-16 s on one core of the shared machine): at N = 10 (no aliasing, D = N) 1,000,000 gave
1.0048-1.0239x (seeds 0-1), over the 1.02x asked; at N = 100 1,000,000 gave the same figures as 5,000,000."""


def recipe_config(recipe: str, **settings) -> TrainConfig:
    """The :class:`TrainConfig` of a recipe (:data:`RECIPES`) with ``settings`` overriding its values (and the
    algorithm, seed, model, ... that a recipe leaves to the defaults)."""
    if recipe not in RECIPES:
        raise ValueError(f"recipe is {recipe!r}; choose one of {', '.join(RECIPES)}")
    return TrainConfig(**(RECIPES[recipe] | settings))


def _schedule(first: float, decay: str, last: float, episodes: int) -> np.ndarray:
    frac = np.arange(episodes, dtype=np.float64) / max(episodes - 1, 1)
    if decay == "linear":
        return first + (last - first) * frac
    if decay == "exponential" and first > 0:
        return first * (last / first) ** frac
    return np.full(episodes, float(first))


@dataclass
class TrainState:
    """Where a training run stands at an episode boundary: enough to continue it exactly.

    Attributes:
        q: the table, flat ``(n_states, A)`` float64 (see :func:`table_shape` for the full shape).
        episode: episodes done (the next episode's index).
        steps: TD steps done.
        seconds: wall time spent in training so far (s).
        lengths: ``(episodes,)`` int64, iterations of each finished episode (-1 for the ones not yet run).
        rng_state: the generator's ``bit_generator.state`` at this boundary.
    """

    q: np.ndarray
    episode: int
    steps: int
    seconds: float
    lengths: np.ndarray
    rng_state: dict


@dataclass(frozen=True)
class TrainProgress:
    """What a progress callback is told after each chunk of episodes."""

    episode: int
    episodes: int
    steps: int
    seconds: float
    recent_length: float
    """Mean iterations of the last (up to) 100 episodes."""

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.seconds if self.seconds > 0 else 0.0


@dataclass
class TrainResult:
    """The outcome of :func:`train`.

    Attributes:
        q: the table, shape ``(D+1,)*M + (M, A)`` (with ``q_init="optimistic"`` its untried entries at
            :meth:`TrainConfig.untried_value`; ``state.q`` holds the table the run continues from).
        steps: TD steps (Q updates) in total, resumed parts included.
        episodes: episodes done.
        seconds: wall time of training in total (s), compilation excluded when cached.
        lengths: iterations of each episode done.
        finished: False when stopped early by the progress callback; ``state`` then continues it.
        state: the final :class:`TrainState`.
    """

    q: np.ndarray
    steps: int
    episodes: int
    seconds: float
    lengths: np.ndarray
    finished: bool
    state: TrainState = field(repr=False)

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.seconds if self.seconds > 0 else 0.0


@functools.lru_cache(maxsize=32)
def _level_index(D: int, m: int, n_agents: int | None) -> LevelIndex:
    return LevelIndex.build(D, m, n_agents)


def table_index(task: HerdingTask, model: str = "dtmc") -> LevelIndex:
    """The row groups of a table for ``task`` trained on ``model``'s dynamics: the levels reachable at the task's
    N (``"dtmc"``) or from any fractions (``"meanfield"``)."""
    if model not in DYNAMICS:
        raise ValueError(f"model is {model!r}; choose one of {', '.join(DYNAMICS)}")
    return _level_index(int(task.D), task.n_vertices, None if model == "meanfield" else int(task.n_agents))


def table_shape(task: HerdingTask, model: str = "dtmc") -> tuple[int, ...]:
    """``(rows, M, A)``, the Q table's shape for ``task`` on ``model``'s dynamics (module docstring): the
    :func:`table_index` rows plus the one for levels outside it."""
    return (table_index(task, model).size + 1, task.n_vertices, task.graph.n_actions)


def _check_table_size(task: HerdingTask, model: str = "dtmc") -> int:
    shape = table_shape(task, model)
    n_bytes = int(np.prod(shape, dtype=object)) * 8
    if n_bytes > MAX_TABLE_BYTES:
        raise ValueError(
            f"a Q table for M={task.n_vertices}, D={task.D}, N={task.n_agents} ({model}) has shape {shape}, "
            f"{n_bytes / 2**30:.1f} GiB; the limit is {MAX_TABLE_BYTES / 2**30:.0f} GiB: lower D"
        )
    return n_bytes


def state_index(f, leader: int, index: LevelIndex) -> int:
    """Row of the flat ``(rows * M, A)`` table of ``index`` for the discretized fractions ``f`` (length M) and the
    leader vertex (:func:`state_row`, checked)."""
    f = np.asarray(f, dtype=np.int64)
    m = index.parts
    if f.shape != (m,) or np.any(f < 0) or np.any(f > index.D) or not 0 <= leader < m:
        raise ValueError(f"state ({f.tolist()}, leader {leader}) is outside 0..{index.D} per vertex, leader "
                         f"0..{m - 1}")
    return int(state_row(f, int(leader), index.D, *index.kernel, index.size))


# ---------------------------------------------------------------- compiled kernels


@numba.njit(cache=True, inline="always")
def level_group(levels, D, dense, table, starts, lookup, first_sum, unseen):
    """The row group of the discretized fractions ``levels`` (``F``, length M): ``level_row(F)``
    (:func:`robotherd.compositions.level_row` with the index's ``kernel``), or for levels outside the index the last
    group, ``unseen`` (the index's size). Group ``g`` holds the rows ``g * M + leader``; a kernel keeps the group
    of its current ``F`` and recomputes it only when the counts change (after a Stay)."""
    group = level_row(levels, D, dense, table, starts, lookup, first_sum)
    return unseen if group < 0 else group


@numba.njit(cache=True, inline="always")
def state_row(levels, leader, D, dense, table, starts, lookup, first_sum, unseen):
    """The row of the flat table for the discretized fractions ``levels`` and the leader:
    ``level_group(F) * M + leader`` (:func:`level_group`)."""
    return level_group(levels, D, dense, table, starts, lookup, first_sum, unseen) * levels.shape[0] + leader


@numba.njit(cache=True)
def count_rows(counts, n, D, dense, table, starts, lookup, first_sum, unseen):
    """``(S, M)`` rows of the flat table (its index's ``kernel`` and size) for each count vector of ``counts``
    (``(S, M)``, each summing to N) and each leader vertex: :func:`robotherd.task.level` then :func:`state_row`."""
    s, m = counts.shape
    rows = np.empty((s, m), dtype=np.int64)
    f = np.empty(m, dtype=np.int64)
    for i in range(s):
        for v in range(m):
            f[v] = level(counts[i, v], n, D)
        for leader in range(m):
            rows[i, leader] = state_row(f, leader, D, dense, table, starts, lookup, first_sum, unseen)
    return rows


class TaskArrays(NamedTuple):
    """A task as the compiled kernels take it (:func:`task_arrays`).

    Attributes:
        initial: ``(M,)`` int64, the start counts.
        n: N.
        exact, target_counts, target_fractions, mu: the terminal set (:func:`robotherd.task.counts_terminal`;
            ``target_counts`` zeros when not exact).
        D: discretization levels.
        move, stay: the graph's action table and Stay's index.
        repulsion: :attr:`robotherd.graph.EdgeRates.kernel`.
        beta: ``(M, K)`` repulsion rates per neighbour slot (the mean-field step).
        options, n_options: the leader's available actions per vertex (:func:`action_options`).
        level_table: ``(N+1,)`` int64, ``F`` of each count 0..N (:func:`robotherd.task.level`), empty above
            2^16 followers (then computed per step).
        sq_table: ``(M, N+1)``, ``(c/N - T_v)^2`` per vertex and count (empty with ``level_table``).
        row_dense, row_table, row_starts, row_lookup, row_first_sum, unseen: the table's
            :class:`robotherd.compositions.LevelIndex` (its ``kernel`` and size, for :func:`state_row`).
        orbit_rows, orbit_actions: the orbits a tied table writes each update to
            (:func:`robotherd.symmetry.orbit_tables`); ``(0, 0)`` and ``(0, M, A)`` when it is untied.
    """

    initial: np.ndarray
    n: int
    exact: bool
    target_counts: np.ndarray
    target_fractions: np.ndarray
    mu: float
    D: int
    move: np.ndarray
    stay: int
    repulsion: tuple
    beta: np.ndarray
    options: np.ndarray
    n_options: np.ndarray
    level_table: np.ndarray
    sq_table: np.ndarray
    row_dense: np.ndarray
    row_table: np.ndarray
    row_starts: np.ndarray
    row_lookup: np.ndarray
    row_first_sum: int
    unseen: int
    orbit_rows: np.ndarray
    orbit_actions: np.ndarray


@numba.njit(cache=True)
def _lookup_tables(m, n, D, target_fractions):
    """``F(c)`` for c in 0..N and ``(c/N - T_v)^2`` per vertex (the very expressions of the per-step code)."""
    level_table = np.empty(n + 1, dtype=np.int64)
    sq_table = np.empty((m, n + 1), dtype=np.float64)
    for c in range(n + 1):
        level_table[c] = level(c, n, D)
        for v in range(m):
            d = c / n - target_fractions[v]
            sq_table[v, c] = d * d
    return level_table, sq_table


def task_arrays(task: HerdingTask, tables: bool = True, index: LevelIndex | None = None,
                symmetric: bool = False) -> TaskArrays:
    """``task`` as :class:`TaskArrays` for a table with rows ``index`` (default :func:`table_index` of the task);
    ``tables=False`` (or N > 2^16) leaves the per-count lookup tables empty; ``symmetric`` gives the orbits of
    the task's symmetries (:mod:`robotherd.symmetry`) for a tied table."""
    index = table_index(task) if index is None else index
    if symmetric:
        orbit_rows, orbit_actions = orbit_tables(task, index, task_symmetries(task))
    else:
        orbit_rows = np.zeros((0, 0), dtype=np.int64)
        orbit_actions = np.zeros((0, task.n_vertices, task.graph.n_actions), dtype=np.int64)
    m, n = task.n_vertices, task.n_agents
    target_fractions = task.target_fractions.astype(np.float64)
    if tables and n <= _INDEX_TABLE_N:
        level_table, sq_table = _lookup_tables(m, n, int(task.D), target_fractions)
    else:
        level_table, sq_table = np.zeros(0, np.int64), np.zeros((m, 0))
    options, n_options = action_options(task.graph)
    return TaskArrays(task.initial_counts.astype(np.int64), int(n), bool(task.exact),
                      task.kernel_target_counts.astype(np.int64), target_fractions, float(task.mu), int(task.D),
                      task.graph.move, int(task.graph.stay), task.rates.kernel, task.rates.beta, options, n_options,
                      level_table, sq_table, *index.kernel, index.size, orbit_rows, orbit_actions)


@numba.njit(cache=True, inline="always")
def observe_counts(counts, n, D, level_table, sq_table, target_fractions, levels):
    """Write ``F`` of ``counts`` into ``levels`` and return ``sum_v (n_v/N - T_v)^2``, from the lookup tables of
    :class:`TaskArrays` when they are not empty, else by :func:`robotherd.task.level` and
    :func:`robotherd.task.squared_error` (bit-identical: the tables hold these very expressions). (The arrays
    come one by one, not as the tuple: taking them out of it on every step costs a third of the trainer's speed.)"""
    if level_table.shape[0] > 0:
        sq = 0.0
        for v in range(counts.shape[0]):
            c = counts[v]
            levels[v] = level_table[c]
            sq += sq_table[v, c]
        return sq
    for v in range(counts.shape[0]):
        levels[v] = level(counts[v], n, D)
    return squared_error(counts, n, target_fractions)


@numba.njit(cache=True, inline="always")
def observe_fractions(fractions, D, target_fractions, levels):
    """Mean-field observation: ``levels[v] = F_v = floor(D S_v + 1/2 + tol)`` clipped to 0..D
    (:data:`MEANFIELD_HALF_TOLERANCE`); returns ``sum_v (S_v - T_v)^2``."""
    sq = 0.0
    for v in range(fractions.shape[0]):
        x = fractions[v]
        f = np.int64(np.floor(D * x + (0.5 + MEANFIELD_HALF_TOLERANCE)))
        levels[v] = min(max(f, 0), D)
        d = x - target_fractions[v]
        sq += d * d
    return sq


@numba.njit(cache=True, inline="always")
def _fractions_terminal(fractions, n, sq, exact, target_counts, mu):
    """Mean-field termination: ``MSE < mu``, or for an exact target ``|N S_v - N T_v| < 1/2`` at every vertex
    (the nearest counts are the target's)."""
    if exact:
        for v in range(fractions.shape[0]):
            if not abs(n * fractions[v] - target_counts[v]) < 0.5:
                return False
        return True
    return sq / fractions.shape[0] < mu


@numba.njit(cache=True, inline="always")
def _td_update(q, s, a, target, alpha, orbit_rows, orbit_actions):
    """``Q(s, a) <- Q(s, a) + alpha (target - Q(s, a))``, written to every entry of the orbit of ``(s, a)``
    (:mod:`robotherd.symmetry`; the identity alone when the table is untied)."""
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


def action_options(graph) -> tuple[np.ndarray, np.ndarray]:
    """``(options, n_options)``: ``options[v, :n_options[v]]`` are the actions available at ``v``
    (:attr:`robotherd.graph.Graph.valid`, the paper's ``A_v``) in increasing order, padded -1; int64."""
    valid = graph.valid
    options = np.full(valid.shape, -1, dtype=np.int64)
    n_options = valid.sum(axis=1).astype(np.int64)
    for v in range(valid.shape[0]):
        options[v, : n_options[v]] = np.flatnonzero(valid[v])
    return options, n_options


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
    # counts[0] is bars[0], the gap before the first bar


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
    exact, target_counts, mu, repulsion = task.exact, task.target_counts, task.mu, task.repulsion
    n, level_table, sq_table, target_fractions = task.n, task.level_table, task.sq_table, task.target_fractions
    dense, table, starts, lookup, first_sum, unseen = (task.row_dense, task.row_table, task.row_starts,
                                                       task.row_lookup, task.row_first_sum, task.unseen)
    sarsa, gamma, max_iterations, time_reward, mask_noops, random_starts, _ = rule
    leader = uniform_int(m, rng)
    _start_counts(counts, task.initial, n, random_starts, rng)
    sq = observe_counts(counts, n, D, level_table, sq_table, target_fractions, levels)
    if counts_terminal(counts, sq, exact, target_counts, mu):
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
                done = counts_terminal(counts, sq, exact, target_counts, mu)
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
    exact, target_counts, mu, n, target_fractions = task.exact, task.target_counts, task.mu, task.n, \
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
    if _fractions_terminal(fractions, n, sq, exact, target_counts, mu):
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
                done = _fractions_terminal(fractions, n, sq, exact, target_counts, mu)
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
def _train_chunk(q, rule, task, meanfield, alphas, epsilons, first, last, step_budget, rng, lengths, counts,
                 fractions, levels):
    """Run episodes ``first, first+1, ..., last-1`` (on the mean-field model when ``meanfield``, else the count
    chain) until all are done or ``step_budget`` steps were spent (checked between episodes only); returns
    ``(next_episode, steps)``. ``lengths[e]`` receives each episode's length; ``counts``, ``levels`` (int64) and
    ``fractions`` (float64), each of length M, are scratch.

    Compiled without numba's reference counting (``_nrt=False``), so it allocates nothing (hence the scratch
    arrays from the caller, who owns every array for the call). With it, every array handed to an inlined helper
    (``repel``, ``observe_counts``, ``level_group``, ``_td_step``, ...) was an atomic incref and decref that
    LLVM could not prune across the helpers' branches: about half of the trainer's time (perf, README)."""
    steps = 0
    e = first
    while e < last and steps < step_budget:
        if meanfield:
            k = _meanfield_episode(q, rule, task, alphas[e], epsilons[e], counts, fractions, levels, rng)
        else:
            k = _dtmc_episode(q, rule, task, alphas[e], epsilons[e], counts, levels, rng)
        lengths[e] = k
        steps += k
        e += 1
    return e, steps


# ---------------------------------------------------------------- training driver

def new_state(task: HerdingTask, config: TrainConfig, shape: tuple[int, ...] | None = None) -> TrainState:
    """The state before the first episode: a table of :meth:`TrainConfig.initial_value` and a fresh generator
    seeded with ``config.seed``; ``shape`` is the table's (default :func:`table_shape` of the task and model)."""
    if shape is None:
        _check_table_size(task, config.model)
        shape = table_shape(task, config.model)
    q = np.full((int(np.prod(shape[:-1])), shape[-1]), config.initial_value())
    rng = np.random.default_rng(config.seed)
    return TrainState(q, 0, 0, 0.0, np.full(config.episodes, -1, dtype=np.int64), rng.bit_generator.state)


def train(
    task: HerdingTask,
    config: TrainConfig = TrainConfig(),
    progress: Callable[[TrainProgress], bool | None] | None = None,
    state: TrainState | None = None,
    chunk_seconds: float = 0.1,
    until: int | None = None,
) -> TrainResult:
    """Train a Q table for ``task`` with SARSA or Q-learning (see the module docstring for the exact rules).

    Args:
        task: the herding problem.
        config: the run's settings.
        progress: called after each chunk of episodes (about every ``chunk_seconds``) with a
            :class:`TrainProgress`; a true return value stops the run at that episode boundary
            (``result.finished`` is then False and ``result.state`` continues it).
        state: continue from this :class:`TrainState` (from an earlier result or :func:`load_checkpoint`)
            instead of starting afresh.
        chunk_seconds: target wall time of one compiled chunk (s); it does not change the result.
        until: stop after this many episodes in all (``result.finished`` False if fewer than the config's), e.g.
            to look at the table on the way (:mod:`robotherd.train`'s learning curve); continuing from
            ``result.state`` gives the table of one uninterrupted run.

    Raises:
        ValueError: a table too large, or a ``state`` that does not fit the task and config.
    """
    shape = table_shape(task, config.model)
    if task.graph.n_actions > 62:
        raise ValueError(f"the graph has {task.graph.n_actions} actions; the trainer handles at most 62")
    arrays = task_arrays(task, tables=config.model == "dtmc", index=table_index(task, config.model),
                         symmetric=config.symmetric)
    rule = LearningRule.of(config)
    meanfield = config.model == "meanfield"
    m = task.n_vertices
    scratch = (np.empty(m, dtype=np.int64), np.empty(m, dtype=np.float64), np.empty(m, dtype=np.int64))

    def chunk(q, alphas, epsilons, episode, last, budget, rng, lengths):
        return _train_chunk(q, rule, arrays, meanfield, alphas, epsilons, episode, last, budget, rng, lengths,
                            *scratch)

    result = run_chunks(chunk, task, config, shape, progress, state, chunk_seconds, until)
    if config.plan_moves:  # the training state keeps the learnt moves, so a resumed run ends with the same table
        result.q = plan_moves(result.q, table_index(task, config.model).levels(), task.graph, config.gamma)
    return result


def run_chunks(chunk: Callable, task: HerdingTask, config: TrainConfig, shape: tuple[int, ...],
               progress: Callable[[TrainProgress], bool | None] | None = None, state: TrainState | None = None,
               chunk_seconds: float = 0.1, until: int | None = None) -> TrainResult:
    """The driver of :func:`train` (and of :func:`robotherd.goal.train_goals`): run the compiled
    ``chunk(q, alphas, epsilons, first, last, step_budget, rng, lengths) -> (next_episode, steps)`` over the episodes
    from ``state`` (default :func:`new_state` with a table of ``shape``), about ``chunk_seconds`` a call, calling
    ``progress`` between calls (see :func:`train` for the arguments), and return the result with the optimistic
    table's untried entries written at :meth:`TrainConfig.untried_value`."""
    if state is None:
        state = new_state(task, config, shape)
    n_rows = int(np.prod(shape[:-1]))
    if state.q.shape != (n_rows, shape[-1]) or state.lengths.shape != (config.episodes,) \
            or not 0 <= state.episode <= config.episodes:
        raise ValueError(
            f"training state (table {state.q.shape}, episode {state.episode} of {state.lengths.shape[0]}) does "
            f"not fit this task and config (table {(n_rows, shape[-1])}, {config.episodes} episodes)"
        )
    q, lengths = state.q, state.lengths
    rng = np.random.default_rng()
    rng.bit_generator.state = state.rng_state
    epsilons = config.epsilons()
    alphas = config.alphas()
    episode, steps, seconds = state.episode, state.steps, state.seconds
    last = config.episodes if until is None else max(min(int(until), config.episodes), episode)
    budget = 50_000
    finished = episode >= last
    while not finished:
        start = time.perf_counter()
        episode, done = chunk(q, alphas, epsilons, episode, last, budget, rng, lengths)
        elapsed = time.perf_counter() - start
        steps += int(done)
        seconds += elapsed
        finished = episode >= last
        if done and elapsed > 0:
            budget = int(min(max(done / elapsed * chunk_seconds, 10_000), 1e9))
        if progress is not None:
            recent = lengths[max(0, episode - 100):episode]
            info = TrainProgress(episode, config.episodes, steps, seconds,
                                 float(recent.mean()) if recent.size else 0.0)
            if progress(info) and not finished:
                break
    final = TrainState(q, episode, steps, seconds, lengths, rng.bit_generator.state)
    table = q
    if config.q_init == "optimistic":  # the entries never updated are still exactly 0 (TrainConfig.untried_value)
        table = np.where(q == 0.0, config.untried_value(), q)
    return TrainResult(table.reshape(shape), steps, episode, seconds, lengths[:episode].copy(),
                       episode >= config.episodes, final)


# ---------------------------------------------------------------- checkpoints


def checkpoint_path(out: str | Path) -> Path:
    """The checkpoint file next to a policy file: ``x.npz`` -> ``x.checkpoint.npz``."""
    out = Path(out)
    stem = out.name[:-4] if out.name.endswith(".npz") else out.name
    return out.with_name(stem + ".checkpoint.npz")


def save_checkpoint(path: str | Path, state: TrainState, task: HerdingTask, config: TrainConfig,
                    goal_conditioned: bool = False) -> None:
    """Write ``state`` with the task and config it belongs to (atomically); ``goal_conditioned``: a run of
    :func:`robotherd.goal.train_goals` (``--target any``)."""
    meta = {
        "format": _CHECKPOINT_FORMAT,
        "goal_conditioned": bool(goal_conditioned),
        "task": task.to_dict(),
        "config": config.to_dict(),
        "episode": int(state.episode),
        "steps": int(state.steps),
        "seconds": float(state.seconds),
        "rng_state": state.rng_state,
    }
    atomic_savez(path, q=state.q, lengths=state.lengths, metadata=np.array(json.dumps(meta)))


def load_checkpoint(path: str | Path, task: HerdingTask, config: TrainConfig,
                    goal_conditioned: bool = False) -> TrainState:
    """Read a checkpoint and check that it was made for the same ``task`` and ``config`` (and by goal-conditioned
    training exactly when ``goal_conditioned``).

    Raises:
        ValueError: a missing or unreadable file, or a task or config that differs (naming the first field).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {str(path)!r} does not exist; nothing to resume")
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["metadata"]))
            q = np.array(data["q"], dtype=np.float64)
            lengths = np.array(data["lengths"], dtype=np.int64)
    except (ValueError, *NPZ_READ_ERRORS) as error:
        raise ValueError(f"checkpoint {str(path)!r} is unreadable ({type(error).__name__}: {error})") from None
    if not isinstance(meta, dict) or meta.get("format") != _CHECKPOINT_FORMAT:
        raise ValueError(f"{str(path)!r} is not a robotherd training checkpoint")
    if bool(meta.get("goal_conditioned", False)) != bool(goal_conditioned):
        made, now = ("for any target", "for one target") if goal_conditioned is False else \
            ("for one target", "for any target")
        raise ValueError(f"checkpoint {str(path)!r} was made by training {made}, not {now}; resume with the same "
                         f"--target")
    if isinstance(meta.get("config"), dict):
        for key, value in TrainConfig().to_dict().items():  # checkpoints from before an option: its default
            meta["config"].setdefault(key, value)
    for what, saved, now in (("task", meta.get("task"), task.to_dict()), ("config", meta.get("config"),
                                                                          config.to_dict())):
        if saved != json.loads(json.dumps(now)):
            diff = [k for k in now if not isinstance(saved, dict) or saved.get(k) != json.loads(json.dumps(now[k]))]
            name = diff[0] if diff else "?"
            was = saved.get(name) if isinstance(saved, dict) else None
            raise ValueError(
                f"checkpoint {str(path)!r} was made with {what} {name}={was!r}, not {now.get(name)!r}; "
                f"resume with the same options"
            )
    return TrainState(q, int(meta["episode"]), int(meta["steps"]), float(meta["seconds"]), lengths,
                      meta["rng_state"])
