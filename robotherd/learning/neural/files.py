"""Network files, and a trained network as a leader that acts and tabulates its greedy actions.

A network file ``NAME.npz`` (numpy's zip format, compressed, read with ``allow_pickle=False``) holds

* one float32 array per parameter, named as :data:`robotherd.learning.neural.network.PARAMETERS`;
* ``metadata``: one JSON string, with ``format`` ``"robotherd-network"``, ``format_version`` 1, ``algorithm``
  (``ppo``), ``network`` (:class:`NetworkConfig`: hidden, rounds, fields; a file without fields has none), ``task``
  (:meth:`HerdingTask.to_dict`: the default setting the network is run in; its D is the resolution of the targets the
  pairs evaluation draws, the network itself reads fractions), ``training`` (the learner's settings, the settings
  trained on, steps, seconds, the learning curve), ``params_sha256`` (sha256 of the parameters' little-endian float32
  bytes in :data:`PARAMETERS` order), ``robotherd_version``, ``created`` (UTC, ISO 8601), optional ``evaluation``.

:func:`load_network` checks all of it and raises one ``ValueError`` naming the file and the problem;
:func:`save_network` writes through :func:`robotherd.files.atomic_savez`; :func:`robotherd.learning.policy.load_policy`
reads a file whose metadata format is :data:`NETWORK_FORMAT` with :func:`load_network`.

:class:`Network` runs the network with numpy (no JAX needed): :meth:`Network.act` has the interface of
:meth:`robotherd.policy.Policy.act`; :meth:`Network.table` evaluates it at every state ``(n, l)`` of a task, the
table the exact evaluation reads.
"""

from __future__ import annotations

import datetime
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotherd._version import __version__
from robotherd.chain.compositions import LevelIndex
from robotherd.chain.task import HerdingTask, task_from_dict
from robotherd.files import NPZ_READ_ERRORS, atomic_savez
from robotherd.learning.neural.network import PARAMETERS, GraphArrays, NetworkConfig, apply, observe
from robotherd.learning.neural.walks import walk_actions

__all__ = ["NETWORK_ALGORITHMS", "NETWORK_FORMAT", "Network", "load_network", "params_sha256", "save_network"]

NETWORK_FORMAT = "robotherd-network"
NETWORK_VERSION = 1
NETWORK_ALGORITHMS = ("ppo",)
_BATCH = 8192
"""States per numpy forward pass when tabulating (bounds the memory of the hidden states)."""


def params_sha256(params: dict) -> str:
    """sha256 of the parameters' little-endian float32 bytes, in :data:`PARAMETERS` order."""
    digest = hashlib.sha256()
    for name in PARAMETERS:
        digest.update(np.ascontiguousarray(params[name], dtype="<f4").tobytes())
    return digest.hexdigest()


def _shapes(config: NetworkConfig) -> dict[str, tuple[int, ...]]:
    h = config.hidden
    return {"encode_w": (config.features, h), "encode_b": (h,), "round_w1": (3 * h, h), "round_b1": (h,),
            "round_w2": (h, h), "round_b2": (h,), "policy_w": (3 * h + 1, h), "policy_b": (h,),
            "policy_out_w": (h,), "policy_out_b": (), "value_w": (2 * h, h), "value_b": (h,), "value_out_w": (h,),
            "value_out_b": ()}


@dataclass(eq=False)
class Network:
    """A trained network and the setting it runs in.

    Attributes:
        params: ``{name: float32 array}`` (:data:`PARAMETERS`).
        config: its :class:`NetworkConfig`.
        task: the setting (graph, beta, N, terminal rule; D is the targets' resolution for the pairs).
        metadata: the file's metadata (or what :func:`save_network` will write).
        path: the file it came from, if any.
        planned: whether the leader's walks of moves are planned (:mod:`robotherd.learning.neural.walks`: the
            greedy network with its cycles of moves replaced by shortest walks to a cell where it Stays; the
            default), or the greedy network as it is.
    """

    params: dict
    config: NetworkConfig
    task: HerdingTask
    metadata: dict
    path: Path | None = None
    planned: bool = True

    def __post_init__(self) -> None:
        self._graph = GraphArrays.of(self.task.graph)

    def with_task(self, task: HerdingTask) -> Network:
        """The same network run in another setting (any graph, N, beta, terminal rule, target)."""
        return Network(self.params, self.config, task, self.metadata, self.path, self.planned)

    def with_planning(self, planned: bool) -> Network:
        """The same network with its walks planned or not (class docstring)."""
        return Network(self.params, self.config, self.task, self.metadata, self.path, planned)

    def logits(self, counts: np.ndarray, leader: np.ndarray, target: np.ndarray) -> np.ndarray:
        """``(B, A)`` float32 masked logits at ``counts`` ``(B, M)``, ``leader`` ``(B,)``, ``target`` ``(B, M)``
        fractions, with the task's N per row taken as the counts' sum and its terminal rule."""
        counts = np.asarray(counts)
        n = counts.sum(axis=1)
        x, mask = observe(counts, np.asarray(leader), np.asarray(target), n, self.task.exact, float(self.task.mu),
                          self._graph, tv=self.task.tv, fields=self.config.fields)
        return apply(self.params, x, mask, np.asarray(leader), self.config, self._graph)[0]

    def act(self, counts, leader: int, rng: np.random.Generator | None = None, epsilon: float = 0.0,
            target=None) -> tuple[int, bool]:
        """The epsilon-greedy action at ``counts`` (any total) and ``leader`` towards ``target`` (robot counts,
        whole, >= 0, positive sum: its fractions are what the network reads); returns ``(action, was_random)``,
        as :meth:`robotherd.policy.Policy.act`: with probability ``epsilon`` uniform over the available actions
        (``rng`` needed), else the largest logit (the lowest action on a tie), its walk planned if
        :attr:`planned` (:meth:`actions`)."""
        if not (0 <= epsilon <= 1):
            raise ValueError(f"epsilon is {epsilon!r}; it must be in [0, 1]")
        if epsilon > 0 and rng is None:
            raise ValueError("epsilon > 0 needs a numpy Generator rng")
        if target is None:
            raise ValueError("a network leader is goal-conditioned: give target= (robot counts, e.g. [0, 5, 5, 0])")
        m = self.task.n_vertices
        counts = _robot_counts(counts, m, "counts")
        t = _robot_counts(target, m, "target")
        leader = self.task.check_leader(leader)
        if epsilon > 0 and rng.random() < epsilon:
            logits = self.logits(counts[None], np.array([leader]), (t / t.sum())[None])[0]
            available = np.flatnonzero(logits > -1e8)
            return int(available[int(rng.random() * available.size)]), True
        return int(self.actions(counts[None], np.array([leader]), (t / t.sum())[None])[0]), False

    def actions(self, counts: np.ndarray, leader: np.ndarray, target: np.ndarray) -> np.ndarray:
        """``(B,)`` int64: the greedy leader's action at ``counts`` ``(B, M)``, ``leader`` ``(B,)``, ``target``
        ``(B, M)`` fractions (:meth:`logits`), its walk planned if :attr:`planned` (the network then runs with the
        leader at every vertex of the counts of each row whose greedy action is a move)."""
        counts, leader, target = np.asarray(counts), np.asarray(leader), np.asarray(target)
        actions = np.argmax(self.logits(counts, leader, target), axis=1)
        moving = np.flatnonzero(actions != self._graph.stay)  # a greedy Stay is planned as it is
        if not self.planned or moving.size == 0:
            return actions
        m = counts.shape[1]
        everywhere = self.logits(np.repeat(counts[moving], m, axis=0), np.tile(np.arange(m), moving.size),
                                 np.repeat(target[moving], m, axis=0)).reshape(moving.size, m, -1)
        actions[moving] = self._planned_actions(everywhere)[np.arange(moving.size), leader[moving]]
        return actions

    def _planned_actions(self, logits: np.ndarray) -> np.ndarray:
        """``(B, M)``: the planned action at each vertex of B count states from their ``(B, M, A)`` logits."""
        dist = self.task.graph.shortest_paths[0]
        return walk_actions(logits, self._graph.move, dist, self._graph.stay)

    def table(self, task: HerdingTask, index: LevelIndex) -> np.ndarray:
        """``(rows, M, A)`` float64: the logits at every row of ``index`` (the levels at D = N, i.e. the counts of
        ``task``'s N) and every leader towards ``task``'s target, the last row (levels outside the index) 0: a Q
        table of the shape :func:`robotherd.tabular.table_shape` gives, whose greedy action is the network's
        (:meth:`act`'s: where a walk is planned, the planned action's entry is raised to 1 above the largest
        logit, so that it is the one greedy action)."""
        m = task.n_vertices
        counts = index.levels()  # at D = N the levels are the counts
        out = np.zeros((counts.shape[0] + 1, m, task.graph.n_actions))
        target = task.target_fractions[None, :]
        network = self.with_task(task)
        for first in range(0, counts.shape[0], _BATCH):
            block = counts[first:first + _BATCH]
            rows = np.repeat(block, m, axis=0)
            leaders = np.tile(np.arange(m), block.shape[0])
            logits = network.logits(rows, leaders, np.broadcast_to(target, rows.shape)).reshape(block.shape[0], m, -1)
            if self.planned:
                chosen = network._planned_actions(logits)[:, :, None]
                raised = logits.max(axis=2, keepdims=True) + 1
                np.put_along_axis(logits, chosen, raised, axis=2)
            out[first:first + block.shape[0]] = logits
        return out


def _robot_counts(values, m: int, name: str) -> np.ndarray:
    array = np.asarray(values)
    if array.shape != (m,) or not np.all(np.isfinite(array)) or np.any(array < 0) \
            or np.any(array != np.round(array)) or array.sum() < 1:
        raise ValueError(f"{name} {array.tolist()} must be {m} robot counts: whole numbers >= 0 with a positive sum")
    return array.astype(np.int64)


def save_network(path: str | Path, network: Network) -> Path:
    """Write ``network`` (its params, config, task and ``metadata["training"]``) as a network file, atomically.

    Raises:
        ValueError: an unknown algorithm, parameters of the wrong shape or with non-finite values.
    """
    algorithm = network.metadata.get("algorithm")
    if algorithm not in NETWORK_ALGORITHMS:
        raise ValueError(f"algorithm is {algorithm!r}; known: {', '.join(NETWORK_ALGORITHMS)}")
    params = {name: np.asarray(network.params[name], dtype=np.float32) for name in PARAMETERS}
    _check_params(params, network.config, "the network")
    metadata = dict(network.metadata) | {
        "format": NETWORK_FORMAT,
        "format_version": NETWORK_VERSION,
        "network": network.config.to_dict(),
        "task": network.task.to_dict(),
        "params_sha256": params_sha256(params),
        "robotherd_version": __version__,
        "created": datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat(),
        "goal_conditioned": True,
    }
    atomic_savez(path, metadata=np.array(json.dumps(metadata, sort_keys=True, allow_nan=False)), **params)
    return Path(path)


def _check_params(params: dict, config: NetworkConfig, where: str) -> None:
    for name, shape in _shapes(config).items():
        if name not in params:
            raise ValueError(f"{where} lacks the parameter {name!r}")
        if params[name].shape != shape:
            raise ValueError(f"{where} has {name} of shape {params[name].shape}; hidden={config.hidden} needs {shape}")
        if params[name].dtype != np.float32 or not np.all(np.isfinite(params[name])):
            raise ValueError(f"{where} has {name} that is not finite float32")


def _metadata(data, where: str):
    if "metadata" not in data.files:
        return None
    try:
        metadata = json.loads(str(data["metadata"]))
    except json.JSONDecodeError as error:
        raise ValueError(f"{where} has metadata that is not JSON ({error})") from None
    return metadata if isinstance(metadata, dict) else None


def load_network(path: str | Path) -> Network:
    """Read and check a network file.

    Raises:
        ValueError: one line naming the file and the problem: unreadable, not a network file, an unknown version
            or algorithm, a task that does not rebuild, parameters missing, misshapen, not finite, or failing the
            checksum.
    """
    path = Path(path)
    where = f"network file {str(path)!r}"
    try:
        with np.load(path, allow_pickle=False) as data:
            metadata = _metadata(data, where)
            params = {name: data[name] for name in data.files if name in PARAMETERS}
    except ValueError as error:
        if str(error).startswith(where):
            raise
        raise ValueError(f"{where} is unreadable, truncated or corrupt ({error})") from None
    except NPZ_READ_ERRORS as error:
        raise ValueError(f"{where} is unreadable, truncated or corrupt ({type(error).__name__}: {error})") from None
    if metadata is None or metadata.get("format") != NETWORK_FORMAT:
        raise ValueError(f"{where} is not a robotherd network (metadata format is not {NETWORK_FORMAT!r})")
    if metadata.get("format_version") != NETWORK_VERSION:
        raise ValueError(f"{where} has format_version {metadata.get('format_version')!r}; this robotherd reads "
                         f"{NETWORK_VERSION}")
    if metadata.get("algorithm") not in NETWORK_ALGORITHMS:
        raise ValueError(f"{where} has unknown algorithm {metadata.get('algorithm')!r}; known: "
                         f"{', '.join(NETWORK_ALGORITHMS)}")
    try:
        config = NetworkConfig(**metadata["network"])
        task = task_from_dict(metadata["task"])
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"{where} has a network or task that does not rebuild ({type(error).__name__}: {error})") \
            from None
    _check_params(params, config, where)
    digest = params_sha256(params)
    if digest != metadata.get("params_sha256"):
        raise ValueError(f"{where} fails its checksum: the parameters' sha256 is {digest[:12]}..., the metadata "
                         f"says {str(metadata.get('params_sha256'))[:12]}...")
    return Network(params, config, task, metadata, path)
