"""Training configuration: :class:`TrainConfig` (every setting, its default and units), the named recipes
(:data:`RECIPES`) and the alpha and epsilon schedules (:mod:`robotherd.learning.tabular` gives the math)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from robotherd.chain.task import REWARDS

__all__ = ["ALGORITHMS", "DECAYS", "DYNAMICS", "EPSILON_DECAYS", "INITIAL_VALUES", "RECIPES", "TrainConfig", "recipe_config"]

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


MAX_EPISODES = 50_000_000


"""Most episodes a run may have: their lengths and epsilons take 16 bytes each (800 MB at the limit)."""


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
            off the grid is): in training, and wherever the policy acts (:attr:`robotherd.learning.policy.Policy.mask_noops`).
        plan_moves: the table :func:`train` returns has its move values recomputed from its Stay values
            (:func:`robotherd.learning.planning.plan_moves`: moves are deterministic and cost one iteration, so walking is
            a shortest-path problem inside a row group), which makes every greedy walk of moves end with a Stay
            on a cell holding followers: no move-only cycle. Needs the time reward and gamma < 1.
        symmetric: tie the table over the task's symmetries (:mod:`robotherd.learning.symmetry`): each TD update is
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
(:mod:`robotherd.learning.symmetry`); at D = 20, beta = 0.05, 2 of 8 runs (Q-learning seeds 0-1, SARSA 0-5) ended at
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
    """``first`` to ``last`` over ``episodes``: linear ``first + (last - first) f`` or exponential ``first (last /
    first)^f`` at ``f = e / (episodes - 1)``, else constant. The powers are the C library's ``pow`` (``math.pow``),
    not numpy's ``**``: on CPUs with AVX-512 numpy takes its own vector code for float64 powers, which differs in
    the last bit, and the same seed would train other tables on other machines."""
    frac = np.arange(episodes, dtype=np.float64) / max(episodes - 1, 1)
    if decay == "linear":
        return first + (last - first) * frac
    if decay == "exponential" and first > 0:
        ratio = last / first
        return first * np.fromiter((math.pow(ratio, f) for f in frac.tolist()), np.float64, count=episodes)
    return np.full(episodes, float(first))
