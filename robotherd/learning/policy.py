"""Policy files: a Q table with the task and training settings it belongs to.

A policy file ``NAME.npz`` (numpy's zip format, compressed, read with ``allow_pickle=False``) holds

* ``q``: float64, shape ``(rows, M, A)`` over ``(distribution, leader, action)``, the rows of
  :func:`robotherd.learning.tabular.index.table_index` for the task and the training dynamics (``training["model"]``, ``dtmc`` when
  absent) plus one for the levels outside it (see :mod:`robotherd.learning.tabular`); for a goal-conditioned policy
  ``(G, rows, M, A)``, one such table per target ``g / D`` (:mod:`robotherd.learning.goal`: ``g`` a composition of D, in
  rank order);
* ``metadata``: one JSON string, with ``format`` ``"robotherd-policy"``, ``format_version`` 2, ``algorithm``
  (``sarsa``, ``qlearning`` or ``value-iteration``), ``task`` (:meth:`HerdingTask.to_dict`: graph, beta, N, D, mu or
  exact, initial, target), ``training`` (alpha, gamma, epsilon schedule, episodes, max_iterations, steps, seed, ...
  for the TD algorithms; free for value iteration), ``q_shape``, ``q_sha256`` (sha256 of the table's C-order
  little-endian float64 bytes), ``robotherd_version``, ``created`` (UTC, ISO 8601), optional ``evaluation``
  and ``notes``, and ``goal_conditioned`` (true for a table over every target, absent or false otherwise; the
  task's ``target`` is then only the default one).

Targets: :meth:`Policy.act` takes ``target=`` as robot counts (whole, with the same total as ``counts``), the
form the testbed has; :meth:`Policy.for_target` takes fractions, as the command lines do. A goal-conditioned policy
expresses the targets whose fractions are multiples of 1/D; a one-target policy only its own. Any other target is
refused with one ``ValueError`` naming it and what is allowed.

:func:`load_policy` checks all of it and raises one ``ValueError`` naming the problem. :func:`save_policy` writes
through a temporary file and ``os.replace``, so a reader never sees half a file.

Files of format version 1 hold the dense table of shape ``(D+1,)*M + (M, A)`` over ``(F_0, ..., F_{M-1}, leader,
action)``; they keep loading: after their checks the table is converted in memory to the rows of version 2 (the rows
a dense table has beyond them are states the training dynamics never reach, so they hold 0).

Names: ``load_policy("sarsa")`` reads the shipped ``robotherd/policies/sarsa.npz`` (package data); anything containing a path
separator or ending in ``.npz``, or an existing file, is read as a path.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from robotherd._version import __version__
from robotherd.chain.graph import Graph
from robotherd.chain.task import HerdingTask, check_count_vector, check_flag, check_fractions, levels, task_from_dict
from robotherd.files import NPZ_READ_ERRORS, atomic_savez, check_input, npz_headers, package_data
from robotherd.learning.goal import default_target, goal_levels, goal_of, goal_offset, goal_table_shape, n_goals
from robotherd.learning.neural.files import NETWORK_FORMAT, Network, load_network
from robotherd.learning.tabular.config import DYNAMICS
from robotherd.learning.tabular.index import (
    action_options,
    check_table_size,
    count_rows,
    state_row,
    table_index,
    table_shape,
)
from robotherd.learning.tabular.kernels import epsilon_greedy, greedy_action

__all__ = ["POLICY_ALGORITHMS", "POLICY_DIR", "NeuralPolicy", "Policy", "load_policy", "policy_names", "resolve_policy",
           "save_policy", "task_from_dict"]

POLICY_ALGORITHMS = ("sarsa", "qlearning", "value-iteration")
POLICY_DIR = package_data("policies")
"""Folder of the shipped policies (package data)."""
FORMAT = "robotherd-policy"
FORMAT_VERSION = 2
"""Written by :func:`save_policy`; version 1 (dense tables) is read and converted."""
MAX_METADATA_BYTES = 4 * 2**20
"""Largest metadata a policy file may hold (bytes of its numpy string: 4 per character)."""
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_TD_TRAINING_KEYS = ("alpha", "gamma", "epsilon", "epsilon_decay", "episodes", "max_iterations", "steps", "seed")


def table_sha256(q: np.ndarray) -> str:
    """sha256 of the table's C-order little-endian float64 bytes."""
    return hashlib.sha256(np.ascontiguousarray(q, dtype="<f8").tobytes()).hexdigest()


class Policy:
    """A loaded (or freshly trained) Q table with its task.

    Attributes:
        q: the table, shape ``(rows, M, A)`` (:func:`robotherd.learning.tabular.index.table_shape`).
        task: the :class:`HerdingTask` it was made for.
        metadata: the file's metadata dict (empty for an unsaved policy's optional fields).
        path: the file it came from, if any.
        index: the :class:`robotherd.chain.compositions.LevelIndex` of its rows (the training dynamics
            ``metadata["training"]["model"]``, default ``dtmc``).
        mask_noops: whether Stay in a cell without followers is left out of the choices (as the policy was trained:
            ``training.mask_noops`` of the metadata, False for the paper's policies; the argument overrides it).
        goal_conditioned: whether the table holds every target (``metadata["goal_conditioned"]``): ``q`` is then
            ``(G, rows, M, A)`` (:mod:`robotherd.learning.goal`) and :meth:`act` needs ``target=``.
    """

    def __init__(self, q: np.ndarray, task: HerdingTask, metadata: dict | None = None, path: Path | None = None,
                 mask_noops: bool | None = None):
        self.metadata = dict(metadata or {})
        model = _model(self.metadata.get("training"))
        self.goal_conditioned = check_flag(self.metadata.get("goal_conditioned", False), "goal_conditioned")
        expected = goal_table_shape(task) if self.goal_conditioned else table_shape(task, model)
        if q.shape != expected:
            raise ValueError(f"Q table has shape {q.shape}; the task (M={task.n_vertices}, D={task.D}, "
                             f"N={task.n_agents}, A={task.graph.n_actions}, {model}) needs {expected}")
        self.q = q
        self.task = task
        self.index = table_index(task, model)
        self.path = path
        self._flat = q.reshape(-1, q.shape[-1])
        self._options, self._n_options = action_options(task.graph)
        training = self.metadata.get("training")
        if mask_noops is None:
            mask_noops = training.get("mask_noops", False) if isinstance(training, dict) else False
        self.mask_noops = check_flag(mask_noops, "mask_noops")

    @property
    def algorithm(self) -> str | None:
        return self.metadata.get("algorithm")

    @property
    def flat(self) -> np.ndarray:
        """The table as ``(n_states, A)`` rows indexed by :func:`robotherd.learning.tabular.index.state_index`."""
        return self._flat

    def row(self, counts, leader: int) -> int:
        """The table row at ``counts`` (any total N, discretized with the policy's D: :func:`robotherd.chain.task.level`)
        and ``leader`` (:func:`robotherd.learning.tabular.index.state_row`); of a goal-conditioned table, the row in goal 0's
        block (add :func:`robotherd.learning.goal.goal_offset`)."""
        counts = check_count_vector(counts, self.task.n_vertices)
        leader = self.task.check_leader(leader)
        index = self.index
        return int(state_row(levels(counts, int(counts.sum()), index.D), leader, index.D, *index.kernel,
                             index.size))

    def values(self, counts, leader: int, target=None) -> np.ndarray:
        """The A action values at ``counts`` (any total, discretized with the policy's D) and ``leader``, towards
        ``target`` (robot counts; required by a goal-conditioned policy, as for :meth:`act`)."""
        return self._flat[self.target_row(counts, leader, target)]

    def target_row(self, counts, leader: int, target=None) -> int:
        """The row of the flat table at ``counts`` and ``leader`` towards ``target`` (robot counts, :meth:`goal`;
        required by a goal-conditioned policy, None or its own target for a one-target policy)."""
        if self.goal_conditioned and target is None:
            raise ValueError("this policy is goal-conditioned: give target= (robot counts, e.g. [0, 5, 5, 0])")
        row = self.row(counts, leader)
        if target is None:
            return row
        goal = self.goal(target)
        return row + goal_offset(goal, self.task) if self.goal_conditioned else row

    def goal(self, target) -> int:
        """The goal (:mod:`robotherd.learning.goal`) of ``target``, robot counts (whole, >= 0, positive sum): the rank of
        ``D * target / sum(target)``; 0 for a one-target policy asked for its own target.

        Raises:
            ValueError: a target the policy cannot express (one line naming it and what is allowed).
        """
        t = check_count_vector(target, self.task.n_vertices, "target (robot counts)")
        fractions = t / t.sum()
        if self.goal_conditioned:
            return goal_of(fractions, self.task.D, t)
        self._check_own(fractions, t)
        return 0

    def _check_own(self, fractions: np.ndarray, given) -> None:
        """Raise ``ValueError`` unless ``fractions`` (given as ``given``) are the one-target policy's target."""
        own = self.task.target_fractions
        if not np.allclose(fractions, own, rtol=0, atol=1e-12):
            raise ValueError(f"target {np.asarray(given).tolist()} is not this policy's: it was trained for "
                             f"{own.tolist()} only (a goal-conditioned policy, trained with --target any, takes "
                             f"any target)")

    def for_target(self, fractions) -> Policy:
        """The one-target policy of this table for the target ``fractions`` (M values summing to 1, multiples of
        1/D): ``q[goal]`` with the task's target set to them, which every one-target tool (evaluation, exact
        evaluation, the testbed) takes. A one-target policy returns itself for its own target.

        Raises:
            ValueError: a target the policy cannot express.
        """
        t = check_fractions(fractions, self.task.n_vertices, "target")
        if not self.goal_conditioned:
            self._check_own(t, t)
            return self
        goal = goal_of(t, self.task.D)
        exact = goal_levels(self.task.D, self.task.n_vertices)[goal] / self.task.D  # the multiples of 1/D exactly
        task = self.task.with_target(exact)
        metadata = self.metadata | {"goal_conditioned": False, "task": task.to_dict()}
        return Policy(self.q[goal], task, metadata, self.path, self.mask_noops)

    def greedy_actions(self, counts: np.ndarray) -> np.ndarray:
        """``(S, M, A)`` bool: the greedy actions of this one-target table at each count vector of ``counts``
        (``(S, M)``, all of one total N, discretized with the policy's D) and each leader vertex, among the actions
        available there (the paper's ``A_v``, less Stay in an empty cell when :attr:`mask_noops`): every action
        whose value ties the maximum is True (the tie :meth:`act` breaks uniformly)."""
        if self.goal_conditioned:
            raise ValueError("the policy is goal-conditioned: take its table for one target (Policy.for_target)")
        counts = np.ascontiguousarray(counts, dtype=np.int64)
        graph, index = self.task.graph, self.index
        rows = count_rows(counts, int(counts[0].sum()), self.task.D, *index.kernel, index.size)  # (S, M)
        values = self._flat[rows]  # (S, M, A)
        available = np.broadcast_to(graph.valid, values.shape).copy()
        if self.mask_noops:
            available[:, :, graph.stay] &= counts > 0
        masked = np.where(available, values, -np.inf)
        return available & (masked == masked.max(axis=2, keepdims=True))

    def act(self, counts, leader: int, rng: np.random.Generator | None = None, epsilon: float = 0.0, target=None):
        """The epsilon-greedy action at ``counts`` and ``leader`` towards ``target``; returns ``(action, was_random)``.

        ``target``: robot counts (:meth:`goal`), required by a goal-conditioned policy; a one-target policy
        takes None or its own target.

        The counts may sum to any N (the state is ``F_v = floor(D n_v / N + 1/2)`` with the policy's D). Only the
        actions available at the leader's vertex are candidates (the paper's ``A_v``,
        :attr:`robotherd.chain.graph.Graph.valid`: a move off the grid is never chosen), less Stay in an empty cell when
        :attr:`mask_noops`. With probability ``epsilon``
        the action is uniform over them (``was_random`` True); otherwise it is the greedy one among them, ties
        broken uniformly with ``rng``, or the lowest tied action when ``rng`` is None. With an ``rng`` this is the
        compiled rule of the trainer and the evaluator, :func:`robotherd.learning.tabular.kernels.epsilon_greedy`, drawing the same
        uniforms from ``rng``.
        """
        if isinstance(epsilon, bool) or not isinstance(epsilon, (int, float, np.integer, np.floating)) \
                or not 0 <= epsilon <= 1:
            raise ValueError(f"epsilon is {epsilon!r}; it must be a number in [0, 1]")
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng is {rng!r}; give a numpy.random.Generator (e.g. numpy.random.default_rng(42)) "
                            f"or None")
        if epsilon > 0 and rng is None:
            raise ValueError("epsilon > 0 needs a numpy Generator rng")
        s = self.target_row(counts, leader, target)
        n = int(self._n_options[leader]) - int(self.mask_noops and np.asarray(counts)[leader] == 0)
        if rng is None:
            return int(greedy_action(self._flat, s, self._options, leader, n)), False
        action, explored = epsilon_greedy(self._flat, s, self._options, leader, n, float(epsilon), rng)
        return int(action), bool(explored)

    def __repr__(self) -> str:
        where = f" from {str(self.path)!r}" if self.path else ""
        goals = ", any target" if self.goal_conditioned else ""
        return f"Policy({self.algorithm}, N={self.task.n_agents}, D={self.task.D}{goals}{where})"


class NeuralPolicy:
    """A network leader (:class:`robotherd.learning.neural.files.Network`) with :class:`Policy`'s interface.

    It is goal-conditioned for any target (its fractions are an input) and runs on any graph and N:
    :meth:`in_setting` chooses them (the defaults are the file's task). Its walks of moves are planned
    (:mod:`robotherd.learning.neural.walks`) unless :meth:`with_planning` says not. :meth:`for_target` tabulates its
    greedy action at every state ``(n, l)`` of the setting's N into a one-target :class:`Policy` with ``D = N`` (the levels
    are then the counts themselves), which every table tool (exact evaluation, pairs, Monte Carlo) reads. Stay in
    an empty cell is masked, as the network masks it.
    """

    goal_conditioned = True
    mask_noops = True

    def __init__(self, network: Network):
        self.network = network

    @property
    def task(self) -> HerdingTask:
        return self.network.task

    @property
    def metadata(self) -> dict:
        return self.network.metadata

    @property
    def path(self) -> Path | None:
        return self.network.path

    @property
    def algorithm(self) -> str | None:
        return self.metadata.get("algorithm")

    def in_setting(self, graph: Graph | None = None, n_agents: int | None = None, beta=None, mu: float | None = None,
                   exact: bool | None = None, D: int | None = None, tv: float | None = None) -> NeuralPolicy:
        """The same network in another setting: each argument given replaces the file's (``mu`` alone makes the
        rule ``MSE < mu``, ``tv`` alone ``TV <= tv``, ``exact`` the exact target); with another graph or N the start
        is every robot in vertex 0 and the target every robot in the last vertex
        (:func:`robotherd.goal.default_target`) unless the file's are whole there."""
        base = self.task
        graph = base.graph if graph is None else graph
        n = base.n_agents if n_agents is None else n_agents
        exact = (False if mu is not None or tv is not None else base.exact) if exact is None else exact
        tv = tv if tv is not None else None if mu is not None or exact else base.tv
        m = graph.n_vertices
        initial, target = base.initial, base.target
        if (graph, n) != (base.graph, base.n_agents):
            initial = (1.0,) + (0.0,) * (m - 1)
            if len(target) != m or not all(abs(n * t - round(n * t)) < 1e-9 for t in target):
                target = default_target(m, n)
        task = HerdingTask(graph, base.beta if beta is None else beta, n, initial, target, base.D if D is None else D,
                           base.mu if mu is None else mu, exact, tv)
        return NeuralPolicy(self.network.with_task(task))

    def with_planning(self, planned: bool) -> NeuralPolicy:
        """The same network with its walks of moves planned (the default) or as the greedy network has them
        (:mod:`robotherd.learning.neural.walks`)."""
        return NeuralPolicy(self.network.with_planning(planned))

    def goal(self, target) -> int:
        """0 for every ``target`` (robot counts, whole, >= 0, positive sum; any one is expressible)."""
        t = np.asarray(target)
        m = self.task.n_vertices
        if t.shape != (m,) or not np.all(np.isfinite(t)) or np.any(t < 0) or np.any(t != np.round(t)) \
                or t.sum() < 1:
            raise ValueError(f"target {t.tolist()} must be {m} robot counts: whole numbers >= 0 with a positive sum")
        return 0

    def act(self, counts, leader: int, rng: np.random.Generator | None = None, epsilon: float = 0.0, target=None):
        """:meth:`robotherd.learning.neural.files.Network.act` (:meth:`Policy.act`'s interface)."""
        return self.network.act(counts, leader, rng=rng, epsilon=epsilon, target=target)

    def with_target(self, fractions) -> NeuralPolicy:
        """The same network in the same setting, its task's target ``fractions`` (M values summing to 1), for runs
        in which the network acts itself (where its table :meth:`for_target` would be too big)."""
        return NeuralPolicy(self.network.with_task(self.task.with_target(fractions)))

    def for_target(self, fractions) -> Policy:
        """The network's greedy leader towards ``fractions`` (M values summing to 1; whole at N for an exact
        setting) as a one-target :class:`Policy` of the setting at ``D = N`` (class docstring)."""
        base = self.task.with_target(check_fractions(fractions, self.task.n_vertices, "target"))
        task = HerdingTask(base.graph, base.beta, base.n_agents, base.initial, base.target, base.n_agents, base.mu,
                           base.exact, base.tv)
        q = self.network.table(task, table_index(task))
        metadata = {"algorithm": self.algorithm, "task": task.to_dict(), "training": {"mask_noops": True},
                    "network": self.metadata.get("network")}
        return Policy(q, task, metadata, self.path, mask_noops=True)

    def __repr__(self) -> str:
        where = f" from {str(self.path)!r}" if self.path else ""
        shape = self.task.graph.shape
        graph = f"{shape[0]}x{shape[1]}" if shape else repr(self.task.graph)
        return f"NeuralPolicy({self.algorithm}, {graph}, N={self.task.n_agents}, any target{where})"


def save_policy(path: str | Path, q: np.ndarray, task: HerdingTask, algorithm: str, training: dict | None = None,
                evaluation: dict | None = None, notes: str | None = None, goal_conditioned: bool = False) -> Path:
    """Write a policy file atomically (temporary file + ``os.replace``) and return its path.

    Args:
        path: the file to write (``.npz`` recommended).
        q: the table, shape ``(rows, M, A)`` for the task and ``training["model"]`` (a flat ``(rows * M, A)``
            table is reshaped).
        task: the task it was made for.
        algorithm: ``sarsa``, ``qlearning`` or ``value-iteration``.
        training: settings and figures of its making (for sarsa/qlearning at least alpha, gamma, epsilon,
            epsilon_decay, episodes, max_iterations, steps, seed).
        evaluation: optional evaluation figures to record.
        notes: optional free text.
        goal_conditioned: ``q`` is a table for every target, shape :func:`robotherd.learning.goal.goal_table_shape`.

    Raises:
        ValueError: an unknown algorithm, a table of the wrong shape or with non-finite values, missing training
            settings.
    """
    if algorithm not in POLICY_ALGORITHMS:
        raise ValueError(f"algorithm is {algorithm!r}; known: {', '.join(POLICY_ALGORITHMS)}")
    training = dict(training or {})
    shape = goal_table_shape(task) if goal_conditioned else table_shape(task, _model(training))
    q = np.asarray(q, dtype=np.float64)
    if q.shape != shape:
        if q.size != int(np.prod(shape)):
            raise ValueError(f"Q table has shape {q.shape}; the task needs {shape}")
        q = q.reshape(shape)
    if not np.all(np.isfinite(q)):
        raise ValueError("Q table has non-finite values")
    if algorithm != "value-iteration":
        missing = [k for k in _TD_TRAINING_KEYS if k not in training]
        if missing:
            raise ValueError(f"training settings lack {', '.join(missing)}")
    metadata = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "algorithm": algorithm,
        "task": task.to_dict(),
        "training": training,
        "q_shape": list(shape),
        "q_sha256": table_sha256(q),
        "robotherd_version": __version__,
        "created": datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat(),
    }
    if evaluation is not None:
        metadata["evaluation"] = evaluation
    if notes is not None:
        metadata["notes"] = notes
    if goal_conditioned:
        metadata["goal_conditioned"] = True
    text = json.dumps(metadata, sort_keys=True, allow_nan=False)
    atomic_savez(path, q=q, metadata=np.array(text))
    return Path(path)


def policy_names() -> list[str]:
    """Names of the shipped policies (``robotherd/policies/*.npz``)."""
    return sorted(p.stem for p in POLICY_DIR.glob("*.npz") if not p.name.endswith(".checkpoint.npz"))


def resolve_policy(name_or_path: str | Path) -> Path:
    """The file a policy name or path refers to (see the module docstring)."""
    text = str(name_or_path)
    path = Path(text)
    if os.path.lexists(path) or "/" in text or "\\" in text or text.endswith(".npz") or not _NAME.match(text):
        return check_input(path, "policy file")
    named = POLICY_DIR / f"{text}.npz"
    if not named.is_file():
        known = ", ".join(policy_names()) or "none"
        raise ValueError(f"policy {text!r} is neither a file nor a shipped policy name (shipped: {known})")
    return named


def load_policy(name_or_path: str | Path) -> Policy | NeuralPolicy:
    """Read and validate a policy file, by path or by shipped name; a network file
    (:func:`robotherd.learning.neural.files.load_network`) gives a :class:`NeuralPolicy`.

    Raises:
        ValueError: one message naming the file and the problem: missing, truncated or corrupt, not a policy
            file, unknown format version or algorithm, a task that does not rebuild, a table whose shape does not
            fit the graph and D, non-finite values, or a checksum that does not match.
    """
    path = resolve_policy(name_or_path)
    where = f"policy file {str(path)!r}"
    headers = npz_headers(path, "policy file")
    if "metadata" not in headers:
        raise ValueError(f"{where} is not a robotherd policy (it holds {sorted(headers)}, not q and metadata)")
    if headers["metadata"][0] != () or headers["metadata"][1].kind != "U" \
            or headers["metadata"][1].itemsize > MAX_METADATA_BYTES:
        raise ValueError(f"{where} is not a robotherd policy (its metadata is not one string of at most "
                         f"{MAX_METADATA_BYTES // 4} characters)")
    text = str(_read_member(path, where, "metadata"))
    try:
        metadata = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{where} has metadata that is not JSON ({error})") from None
    if isinstance(metadata, dict) and metadata.get("format") == NETWORK_FORMAT:
        return NeuralPolicy(load_network(path))
    if "q" not in headers:
        raise ValueError(f"{where} is not a robotherd policy (it holds {sorted(headers)}, not q and metadata)")
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        raise ValueError(f"{where} is not a robotherd policy (metadata format is not {FORMAT!r})")
    version = metadata.get("format_version")
    if version not in (1, FORMAT_VERSION):
        raise ValueError(f"{where} has format_version {version!r}; this robotherd reads 1 and {FORMAT_VERSION}")
    algorithm = metadata.get("algorithm")
    if algorithm not in POLICY_ALGORITHMS:
        raise ValueError(f"{where} has unknown algorithm {algorithm!r}; known: {', '.join(POLICY_ALGORITHMS)}")
    try:
        task = task_from_dict(metadata["task"])
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"{where} has a task that does not rebuild ({type(error).__name__}: {error})") from None
    training = metadata.get("training")
    if not isinstance(training, dict):
        raise ValueError(f"{where} has no training record")
    if not isinstance(training.get("mask_noops", False), bool):
        raise ValueError(f"{where} has training mask_noops {training['mask_noops']!r}; it must be true or false")
    if training.get("model", "dtmc") not in DYNAMICS:
        raise ValueError(f"{where} has training model {training.get('model')!r}; known: {', '.join(DYNAMICS)}")
    goals = metadata.get("goal_conditioned", False)
    if not isinstance(goals, bool) or (goals and version == 1):
        raise ValueError(f"{where} has goal_conditioned {goals!r}; it must be true or false (format 2)")
    try:  # from the numbers, before any table-sized structure is built
        check_table_size(task, _model(training), n_goals(task.D, task.n_vertices) if goals else 1)
    except ValueError as error:
        raise ValueError(f"{where}: {error}") from None
    if version == 1:
        expected = _dense_shape(task)
    else:
        expected = goal_table_shape(task) if goals else table_shape(task, _model(training))
    shape, dtype = headers["q"]  # checked before the data are read: a small file may inflate to gigabytes
    if dtype != np.float64:
        raise ValueError(f"{where} has a {dtype} table; policies are float64")
    if shape != expected:
        raise ValueError(f"{where} has a table of shape {shape}, but its graph (M={task.n_vertices}, "
                         f"A={task.graph.n_actions}), D={task.D} and N={task.n_agents} need {expected}")
    if list(shape) != metadata.get("q_shape"):
        raise ValueError(f"{where} has a table of shape {shape}; its metadata says {metadata.get('q_shape')}")
    q = _read_member(path, where, "q")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{where} has non-finite values in its table ({int(np.sum(~np.isfinite(q)))} of {q.size})")
    digest = table_sha256(q)
    if digest != metadata.get("q_sha256"):
        raise ValueError(f"{where} fails its checksum: the table's sha256 is {digest[:12]}..., the metadata says "
                         f"{str(metadata.get('q_sha256'))[:12]}...")
    if algorithm != "value-iteration":
        missing = [k for k in _TD_TRAINING_KEYS if k not in training]
        if missing:
            raise ValueError(f"{where} lacks training settings {', '.join(missing)}")
    if version == 1:
        q = _from_dense(q, task, _model(training))
    return Policy(np.ascontiguousarray(q), task, metadata, path)


def _read_member(path: Path, where: str, name: str) -> np.ndarray:
    """The array ``name`` of the .npz ``path`` (its header already checked), read with ``allow_pickle=False``."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return data[name]
    except (ValueError, *NPZ_READ_ERRORS) as error:
        raise ValueError(f"{where} is unreadable, truncated or corrupt ({type(error).__name__}: {error})") from None


def _model(training: Mapping | None) -> str:
    """The dynamics a table was trained on (its rows depend on them): ``training["model"]``, else ``dtmc``."""
    return (training or {}).get("model", "dtmc")


def _dense_shape(task: HerdingTask) -> tuple[int, ...]:
    """``(D+1,)*M + (M, A)``: the dense table of format version 1."""
    m = task.n_vertices
    return (task.D + 1,) * m + (m, task.graph.n_actions)


def _from_dense(q: np.ndarray, task: HerdingTask, model: str) -> np.ndarray:
    """A version-1 dense table as the rows of :func:`robotherd.learning.tabular.index.table_index` (the last row group, for
    levels outside the index, 0 as every unvisited state)."""
    index = table_index(task, model)
    m = task.n_vertices
    codes = index.levels() @ (task.D + 1) ** np.arange(m - 1, -1, -1)
    rows = np.zeros(table_shape(task, model))
    rows[:-1] = q.reshape(-1, m, task.graph.n_actions)[codes]
    return rows
