"""Checkpoints of a PPO run: its :class:`robotherd.learning.neural.ppo.PPOState` written atomically beside the
network file, read back only for the same training, so that a resumed run ends with the network of a run through.

A checkpoint ``x.checkpoint.npz`` (:func:`robotherd.learning.tabular.checkpoint.checkpoint_path` of ``x.npz``;
numpy's zip format, read with ``allow_pickle=False``) holds

* ``param.NAME``: the parameters (float32, :data:`robotherd.learning.neural.network.PARAMETERS`);
* ``optimizer.I``: the leaves of the optimizer's state in :func:`jax.tree.leaves` order (Adam's moments and step
  counts);
* ``episodes.C.FIELD``: the episodes of the C-th chain (:class:`robotherd.learning.neural.env_jax.EnvState`'s
  fields);
* ``key``: the run's ``jax.random`` key as its raw ``uint32`` data;
* ``curve``: ``(calls, 4)`` float64, the learning curve so far (:data:`robotherd.learning.neural.train.CURVE_COLUMNS`);
* ``metadata``: JSON with ``format`` ``"robotherd-ppo-checkpoint"``, ``calls`` (done), ``seconds`` (spent so far),
  and ``run``: what the run was made with (the task, the learner's settings, the network's shape, the settings
  trained on, the episodes' iteration limit), compared field by field with the run that resumes it.

The arrays are checked against a fresh state of the resuming run (:func:`robotherd.learning.neural.ppo.new_state`):
the same names, shapes and dtypes.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax
import numpy as np

from robotherd.files import NPZ_READ_ERRORS, atomic_savez, npz_headers
from robotherd.learning.neural.config import TrainPoint
from robotherd.learning.neural.env_jax import EnvState
from robotherd.learning.neural.ppo import PPOState

__all__ = ["load_ppo_checkpoint", "save_ppo_checkpoint"]

_FORMAT = "robotherd-ppo-checkpoint"
_MAX_METADATA = 4 * 2**20
"""Largest metadata string read (bytes of its numpy unicode array: 4 per character)."""


def _arrays(state: PPOState) -> dict[str, np.ndarray]:
    """The checkpoint's arrays of ``state`` (module docstring), ``metadata`` aside."""
    arrays = {f"param.{name}": np.asarray(value) for name, value in state.params.items()}
    arrays |= {f"optimizer.{i}": np.asarray(leaf) for i, leaf in enumerate(jax.tree.leaves(state.opt_state))}
    for c, episodes in enumerate(state.states):
        arrays |= {f"episodes.{c}.{name}": np.asarray(value) for name, value in episodes._asdict().items()}
    arrays["key"] = np.asarray(jax.random.key_data(state.key))
    arrays["curve"] = np.array([[p.steps, p.seconds, p.mean_length, p.success_rate] for p in state.curve],
                               dtype=np.float64).reshape(-1, 4)
    return arrays


def save_ppo_checkpoint(path: str | Path, state: PPOState, run: dict) -> None:
    """Write ``state`` with ``run`` (what the run was made with, JSON-able) as a checkpoint, atomically."""
    meta = {"format": _FORMAT, "calls": int(state.calls), "seconds": float(state.seconds), "run": run}
    atomic_savez(path, metadata=np.array(json.dumps(meta, sort_keys=True)), **_arrays(state))


def load_ppo_checkpoint(path: str | Path, fresh: PPOState, run: dict) -> PPOState:
    """Read a checkpoint made by the run ``run`` describes; ``fresh`` is that run's start
    (:func:`robotherd.learning.neural.ppo.new_state`), whose arrays the checkpoint's must match.

    Raises:
        ValueError: a missing or unreadable file, one that is not a PPO checkpoint, arrays of other names, shapes
            or dtypes than the run's, or a run that differs (naming the first field).
    """
    path = Path(path)
    where = f"checkpoint {str(path)!r}"
    if not os.path.lexists(path):
        raise ValueError(f"{where} does not exist; nothing to resume")
    headers = npz_headers(path, "checkpoint")
    expected = {name: (a.shape, a.dtype) for name, a in _arrays(fresh).items() if name != "curve"}
    found = {name: h for name, h in headers.items() if name not in ("metadata", "curve")}
    if "metadata" not in headers or "curve" not in headers or found.keys() != expected.keys():
        raise ValueError(f"{str(path)!r} is not a robotherd PPO checkpoint of this run (it holds "
                         f"{', '.join(sorted(headers)[:6])}{', ...' if len(headers) > 6 else ''})")
    for name, (shape, dtype) in expected.items():
        if found[name] != (shape, dtype):
            raise ValueError(f"{where} holds {name} of shape {found[name][0]} ({found[name][1]}); this run's is "
                             f"{shape} ({dtype}): resume with the same options")
    if headers["metadata"][1].itemsize > _MAX_METADATA or len(headers["curve"][0]) != 2 \
            or headers["curve"][0][1:] != (4,):
        raise ValueError(f"{where} holds a curve of shape {headers['curve'][0]} or metadata too large to be a "
                         f"checkpoint's")
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["metadata"]))
            arrays = {name: np.array(data[name]) for name in expected}
            curve = np.array(data["curve"], dtype=np.float64)
    except (ValueError, *NPZ_READ_ERRORS) as error:
        raise ValueError(f"{where} is unreadable ({type(error).__name__}: {error})") from None
    if not isinstance(meta, dict) or meta.get("format") != _FORMAT:
        raise ValueError(f"{str(path)!r} is not a robotherd PPO checkpoint (metadata format is not {_FORMAT!r})")
    saved, now = meta.get("run"), json.loads(json.dumps(run, sort_keys=True))
    if saved != now:
        diff = _first_difference(saved, now)
        raise ValueError(f"{where} was made with {diff}; resume with the same options")
    calls = meta.get("calls")
    if isinstance(calls, bool) or not isinstance(calls, int) or calls < 0 or calls != curve.shape[0]:
        raise ValueError(f"{where} says {calls!r} calls done beside a curve of {curve.shape[0]} points")
    params = {name: jax.numpy.asarray(arrays[f"param.{name}"]) for name in fresh.params}
    leaves = [jax.numpy.asarray(arrays[f"optimizer.{i}"]) for i in range(len(jax.tree.leaves(fresh.opt_state)))]
    opt_state = jax.tree.unflatten(jax.tree.structure(fresh.opt_state), leaves)
    states = [EnvState(**{name: jax.numpy.asarray(arrays[f"episodes.{c}.{name}"]) for name in EnvState._fields})
              for c in range(len(fresh.states))]
    key = jax.random.wrap_key_data(jax.numpy.asarray(arrays["key"]))
    points = [TrainPoint(int(s), float(t), float(length), float(r)) for s, t, length, r in curve]
    return PPOState(params, opt_state, states, key, calls, points, float(meta.get("seconds", 0.0)))


def _first_difference(saved, now, prefix: str = "") -> str:
    """``"NAME=SAVED, not NOW"`` for the first field in which ``saved`` and ``now`` differ (nested dicts)."""
    if isinstance(saved, dict) and isinstance(now, dict):
        for name in sorted(set(now) | set(saved)):
            if saved.get(name) != now.get(name):
                return _first_difference(saved.get(name), now.get(name), f"{prefix}{name}.")
    return f"{prefix.rstrip('.') or 'run'}={saved!r}, not {now!r}"
