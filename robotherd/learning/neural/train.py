"""Train a network leader: the settings trained on, the learner's run, the network with its record and curve.

:func:`start_training` builds one :class:`robotherd.learning.neural.env_jax.JaxChain` per training setting (a
graph, its swarm sizes, beta and terminal rule; several settings share the parameters, the learner going round
them) and the run's start, fresh or read from a checkpoint (:mod:`robotherd.learning.neural.checkpoint`);
:meth:`Training.run` runs :func:`robotherd.learning.neural.ppo.train_ppo` and returns the :class:`Network` with its
metadata: the learner's settings, the settings, steps, seconds and the learning curve (:func:`train_network`
does both, afresh). :func:`curve_csv` writes
the curve (steps, seconds, mean episode length and success over the episodes that ended in each call's rollouts:
the stochastic policy while it learns, not the greedy one); ``train --plot`` draws it
(:func:`robotherd.judge.curves.plot_png`).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from robotherd.chain.graph import Graph
from robotherd.learning.neural.env_jax import EnvSpec, JaxChain
from robotherd.learning.neural.files import Network
from robotherd.learning.neural.network import NetworkConfig
from robotherd.learning.neural.config import PPOConfig, TrainPoint, TrainResult
from robotherd.learning.neural.checkpoint import load_ppo_checkpoint, save_ppo_checkpoint
from robotherd.learning.neural.ppo import PPOState, new_state, train_ppo
from robotherd.chain.task import HerdingTask

__all__ = ["CURVE_COLUMNS", "Setting", "Training", "curve_csv", "start_training", "train_network"]

CURVE_COLUMNS = ("steps", "seconds", "mean_length", "success_rate")


@dataclass(frozen=True)
class Setting:
    """One training setting: the episodes of :class:`EnvSpec` on ``graph`` with swarm sizes ``n_agents``."""

    graph: Graph
    n_agents: tuple[int, ...]

    def to_dict(self) -> dict:
        return {"graph": self.graph.to_dict(), "n_agents": list(self.n_agents)}


@dataclass(eq=False)
class Training:
    """A PPO run of :func:`start_training`: what it trains on and the state it is in (fresh or resumed).

    Attributes:
        task: beta, the terminal rule and the targets' resolution D (targets ``g / D``); the network's default
            setting.
        settings: the graphs and swarm sizes trained on, the learner going round them.
        network: the network's shape.
        config: the learner's settings.
        max_steps: iterations per training episode at most.
        chains: one :class:`JaxChain` per setting.
        state: where the run stands (:class:`robotherd.learning.neural.ppo.PPOState`).
    """

    task: HerdingTask
    settings: Sequence[Setting]
    network: NetworkConfig
    config: PPOConfig
    max_steps: int
    chains: list[JaxChain]
    state: PPOState

    def record(self) -> dict:
        """What the run is made with (a checkpoint's ``run``; the network file's ``training`` less its results)."""
        return {"algo": "ppo", **self.config.to_dict(), "max_steps": self.max_steps,
                "settings": [s.to_dict() for s in self.settings], "network": self.network.to_dict(),
                "task": self.task.to_dict()}

    def run(self, progress: Callable[[int, TrainPoint], bool] | None = None) -> tuple[Network, TrainResult]:
        """Train on from :attr:`state` (:func:`train_ppo`; ``progress`` is its), which then holds where the run
        stopped; returns the network with its metadata (the run's record, steps, seconds, the whole curve)."""
        result, self.state = train_ppo(self.chains, self.network, self.config, progress, self.state)
        training = {name: value for name, value in self.record().items() if name not in ("network", "task")} | {
            "steps": result.steps, "seconds": round(result.seconds, 3), "finished": result.finished,
            "curve": {name: [getattr(p, name) for p in result.curve] for name in CURVE_COLUMNS}}
        return Network(result.params, self.network, self.task, {"algorithm": "ppo", "training": training}), result

    def save_checkpoint(self, path: str | Path) -> None:
        """Write :attr:`state` as ``path`` (:mod:`robotherd.learning.neural.checkpoint`)."""
        save_ppo_checkpoint(path, self.state, self.record())


def start_training(task: HerdingTask, settings: Sequence[Setting], network: NetworkConfig, config: PPOConfig,
                   max_steps: int, resume: str | Path | None = None) -> Training:
    """A PPO run on ``settings`` with ``task``'s beta, terminal rule and target resolution, started afresh from
    ``config.seed`` or, with ``resume``, from that checkpoint of the same run.

    Raises:
        ValueError: a setting that cannot run (an exact target that is not whole at one of its N), learner
            settings that cannot run, a checkpoint that is missing, unreadable or of another run.
    """
    chains = [JaxChain(EnvSpec(s.graph, task.beta, s.n_agents, task.exact, float(task.mu), task.D, max_steps,
                               task.tv, config.near_starts, commit_stays=config.commit_stays)) for s in settings]
    if not chains:
        raise ValueError("a training needs at least one setting")
    training = Training(task, list(settings), network, config, max_steps, chains, new_state(chains, network, config))
    if resume is not None:
        training.state = load_ppo_checkpoint(resume, training.state, training.record())
    return training


def train_network(task: HerdingTask, settings: Sequence[Setting], network: NetworkConfig, config: PPOConfig,
                  max_steps: int, progress: Callable[[int, TrainPoint], bool] | None = None
                  ) -> tuple[Network, TrainResult]:
    """Train afresh by PPO on ``settings`` (:func:`start_training`, :meth:`Training.run`).

    Raises:
        ValueError: a setting that cannot run (an exact target that is not whole at one of its N).
    """
    return start_training(task, settings, network, config, max_steps).run(progress)


def curve_csv(points: Sequence[TrainPoint]) -> bytes:
    """The curve as CSV (:data:`CURVE_COLUMNS`)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CURVE_COLUMNS)
    for p in points:
        writer.writerow([p.steps, round(p.seconds, 3), repr(p.mean_length), repr(p.success_rate)])
    return buffer.getvalue().encode()


