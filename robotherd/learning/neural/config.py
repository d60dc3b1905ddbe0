"""The settings of a network's training and what it returns (no JAX here: the command line reads the defaults).

The learner's settings (:class:`PPOConfig`) are those of :mod:`robotherd.learning.neural.ppo`, whose docstring
has the update they enter; :data:`MAX_STEPS` is the episodes' iteration limit in training.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

__all__ = ["MAX_STEPS", "POTENTIALS", "PPOConfig", "TrainPoint", "TrainResult"]

MAX_STEPS = 300
"""Iterations per training episode at most (truncated there; the optimum's means are 10-100)."""
POTENTIALS = ("tv", "transport")
"""The shaping potentials (:attr:`PPOConfig.potential`)."""


@dataclass(frozen=True)
class PPOConfig:
    """The learner's settings.

    Attributes:
        envs: E, episodes stepped in parallel.
        rollout: R, steps of every episode per update.
        updates: updates in all (each of E R environment steps).
        epochs: passes over an update's samples.
        minibatches: minibatches per pass.
        learning_rate: Adam's step size at the start (falls linearly to 0).
        gamma: discount factor per iteration.
        gae_lambda: lambda of the advantage estimate.
        clip: eps, the ratio's clip range.
        entropy: c_H, the entropy bonus.
        value_coef: c_v, the value loss weight.
        max_grad_norm: global gradient norm clip.
        shaping: k of the potential ``-k P`` the reward is shaped by (0: none).
        potential: P, what the shaping potential measures (:data:`POTENTIALS`): ``"tv"`` the total variation to
            the target (:meth:`robotherd.learning.neural.env_jax.JaxChain.total_variation`), ``"transport"`` the
            transport bound, the robots' share times the moves still to make
            (:meth:`~robotherd.learning.neural.env_jax.JaxChain.transport`).
        near_starts: the share of episodes started near their goal
            (:attr:`robotherd.learning.neural.env_jax.EnvSpec.near_starts`; 0: all uniform).
        commit_stays: a Stay that moves no follower is repeated until one leaves, in one semi-Markov step
            (:attr:`robotherd.learning.neural.env_jax.EnvSpec.commit_stays`; the greedy network acts the same).
        updates_per_call: updates compiled into one call (progress is reported between calls).
        seed: the seed of the run's ``jax.random`` key.
    """

    envs: int = 256
    rollout: int = 32
    updates: int = 200
    epochs: int = 3
    minibatches: int = 4
    learning_rate: float = 1e-3
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy: float = 0.01
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    shaping: float = 0.0
    potential: str = "tv"
    near_starts: float = 0.0
    commit_stays: bool = False
    updates_per_call: int = 5
    seed: int = 0

    def __post_init__(self) -> None:
        if self.potential not in POTENTIALS:
            raise ValueError(f"potential is {self.potential!r}; it must be one of {', '.join(POTENTIALS)}")

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def steps(self) -> int:
        """Environment steps in all."""
        return self.envs * self.rollout * self.updates


@dataclass(frozen=True)
class TrainPoint:
    """The learning curve after one call: environment steps so far, wall seconds so far, and over the episodes
    that ended in the call's rollouts the mean length (iterations) and the fraction that reached the target."""

    steps: int
    seconds: float
    mean_length: float
    success_rate: float


@dataclass
class TrainResult:
    """The trained parameters (numpy float32), the curve, and whether the run went to the end."""

    params: dict
    curve: list[TrainPoint] = field(default_factory=list)
    finished: bool = True
    seconds: float = 0.0
    steps: int = 0
