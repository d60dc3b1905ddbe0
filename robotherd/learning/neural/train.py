"""Train a network leader: the settings trained on, the learner's run, the network with its record and curve.

:func:`train_network` builds one :class:`robotherd.learning.neural.env_jax.JaxChain` per training setting (a graph,
its swarm sizes, beta and terminal rule; several settings share the parameters, the learner going round them),
runs :func:`robotherd.learning.neural.ppo.train_ppo` and returns the :class:`Network` with its metadata: the
learner's settings, the settings, steps, seconds and the learning curve. :func:`curve_csv` writes
the curve (steps, seconds, mean episode length and success over the episodes that ended in each call's rollouts:
the stochastic policy while it learns, not the greedy one); ``train --plot`` draws it
(:func:`robotherd.judge.curves.plot_png`).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from robotherd.chain.graph import Graph
from robotherd.learning.neural.env_jax import EnvSpec, JaxChain
from robotherd.learning.neural.files import Network
from robotherd.learning.neural.network import NetworkConfig
from robotherd.learning.neural.config import PPOConfig, TrainPoint, TrainResult
from robotherd.learning.neural.ppo import train_ppo
from robotherd.chain.task import HerdingTask

__all__ = ["CURVE_COLUMNS", "Setting", "curve_csv", "train_network"]

CURVE_COLUMNS = ("steps", "seconds", "mean_length", "success_rate")


@dataclass(frozen=True)
class Setting:
    """One training setting: the episodes of :class:`EnvSpec` on ``graph`` with swarm sizes ``n_agents``."""

    graph: Graph
    n_agents: tuple[int, ...]

    def to_dict(self) -> dict:
        return {"graph": self.graph.to_dict(), "n_agents": list(self.n_agents)}


def train_network(task: HerdingTask, settings: Sequence[Setting], network: NetworkConfig, config: PPOConfig,
                  max_steps: int, progress: Callable[[int, TrainPoint], bool] | None = None
                  ) -> tuple[Network, TrainResult]:
    """Train by PPO on ``settings`` with ``task``'s beta, terminal rule and target resolution (its D: targets
    ``g / D``); the network's default setting is ``task``. ``progress`` is :func:`train_ppo`'s.

    Raises:
        ValueError: a setting that cannot run (an exact target that is not whole at one of its N).
    """
    chains = [JaxChain(EnvSpec(s.graph, task.beta, s.n_agents, task.exact, float(task.mu), task.D, max_steps,
                                 task.tv))
              for s in settings]
    result = train_ppo(chains, network, config, progress)
    training = {"algo": "ppo", **config.to_dict(), "max_steps": max_steps,
                "settings": [s.to_dict() for s in settings], "steps": result.steps,
                "seconds": round(result.seconds, 3), "finished": result.finished,
                "curve": {name: [getattr(p, name) for p in result.curve] for name in CURVE_COLUMNS}}
    return Network(result.params, network, task, {"algorithm": "ppo", "training": training}), result


def curve_csv(points: Sequence[TrainPoint]) -> bytes:
    """The curve as CSV (:data:`CURVE_COLUMNS`)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CURVE_COLUMNS)
    for p in points:
        writer.writerow([p.steps, round(p.seconds, 3), repr(p.mean_length), repr(p.success_rate)])
    return buffer.getvalue().encode()


