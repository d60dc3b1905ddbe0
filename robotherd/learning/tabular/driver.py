"""Driving a training run: its state (table, generator, episode), progress and result, and the loop of compiled
chunks between which a caller may report progress, checkpoint or stop (:mod:`robotherd.learning.tabular`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robotherd.chain.task import HerdingTask
from robotherd.learning.planning import plan_moves
from robotherd.learning.tabular.config import TrainConfig
from robotherd.learning.tabular.index import check_table_size, table_index, table_shape, task_arrays
from robotherd.learning.tabular.kernels import LearningRule, _dtmc_chunk, _meanfield_chunk

__all__ = ["TrainProgress", "TrainResult", "TrainState", "check_trainable", "new_state", "run_chunks", "train"]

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


def check_trainable(task: HerdingTask, config: TrainConfig) -> None:
    """Raise ``ValueError`` unless :func:`train` can train ``task``'s table: a start that is not already terminal
    (else every episode ends before its first step and nothing is learnt) and a table within the size limit
    (:func:`robotherd.learning.tabular.index.check_table_size`, from the numbers)."""
    if task.is_terminal(task.initial_counts):
        rule = task.rule() if task.exact else f"MSE {task.mse(task.initial_counts):.3g} < mu={task.mu:g}"
        raise ValueError(f"the start {task.initial_counts.tolist()} already meets the terminal rule ({rule}): every "
                         f"episode would end before its first step; lower mu or choose another start")
    check_table_size(task, config.model)


def new_state(task: HerdingTask, config: TrainConfig, shape: tuple[int, ...] | None = None) -> TrainState:
    """The state before the first episode: a table of :meth:`TrainConfig.initial_value` and a fresh generator
    seeded with ``config.seed``; ``shape`` is the table's (default :func:`table_shape` of the task and model).

    Raises:
        ValueError: for the task's own table (``shape`` None), what :func:`check_trainable` refuses.
    """
    if shape is None:
        check_trainable(task, config)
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
    m = task.n_vertices
    counts, levels = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64)
    if config.model == "meanfield":
        fractions = np.empty(m, dtype=np.float64)

        def chunk(q, alphas, epsilons, episode, last, budget, rng, lengths):
            return _meanfield_chunk(q, rule, arrays, alphas, epsilons, episode, last, budget, rng, lengths, counts,
                                    fractions, levels)
    else:
        def chunk(q, alphas, epsilons, episode, last, budget, rng, lengths):
            return _dtmc_chunk(q, rule, arrays, alphas, epsilons, episode, last, budget, rng, lengths, counts,
                               levels)

    result = run_chunks(chunk, task, config, shape, progress, state, chunk_seconds, until)
    if config.plan_moves:  # the training state keeps the learnt moves, so a resumed run ends with the same table
        result.q = plan_moves(result.q, table_index(task, config.model).levels(), task.graph, config.gamma)
    return result


def run_chunks(chunk: Callable, task: HerdingTask, config: TrainConfig, shape: tuple[int, ...],
               progress: Callable[[TrainProgress], bool | None] | None = None, state: TrainState | None = None,
               chunk_seconds: float = 0.1, until: int | None = None) -> TrainResult:
    """The driver of :func:`train` (and of :func:`robotherd.learning.goal.train_goals`): run the compiled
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
