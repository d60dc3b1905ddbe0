"""The paper's simulation study (section 3, figs. 4-6) as sweeps of training-and-test jobs, run on Dask.

A *sweep* is the product of its settings' values (every setting below takes a list of values). One *job* is one
point of that product without ``test_n``: it trains a policy (seeded, :func:`robotherd.tabular.train`) on
``train_n`` followers and then tests it on every N in ``test_n`` with the paper's protocol
(:func:`robotherd.evaluate.evaluate`: 1000 greedy runs from the paper's initial fractions, capped at 1000
iterations). So fig. 6, which tries each policy on eleven populations, trains each policy once.

=================  ===========================================================================================
setting            meaning (default)
=================  ===========================================================================================
``algo``           ``qlearning`` or ``sarsa``
``beta``           repulsion rate per edge (probability per step); 0.05
``train_n``        followers N during training; 100
``test_n``         followers N of the tests; ``train`` (the job's own ``train_n``) or integers
``D``              discretization levels; 20
``mu``             MSE threshold of the terminal set, in training and tests; 0.0025
``seed``           seed of the training run; 0
``episodes``       training episodes; 5000
``max_iterations`` iterations per training episode at most; 5000
``alpha``          learning rate; 0.3
``gamma``          discount factor; 0.9
``epsilon``        exploration probability; 0.1
``epsilon_decay``  ``none``, ``linear`` or ``exponential`` (to ``epsilon_min``); none
``epsilon_min``    last episode's epsilon when decaying; 0.01
``model``          dynamics trained on: ``dtmc`` (count chain) or ``meanfield`` (eq. 6); tests use the chain
``recipe``         ``paper`` or ``robotherd`` (:data:`robotherd.tabular.RECIPES`): the learning settings that
                   ``episodes`` .. ``epsilon_min`` leave at their defaults take the recipe's values; paper
``runs``           test runs per tested N; 1000
``cap``            iterations per test run at most; 1000
``test_seed``      seed of the test runs; 0
=================  ===========================================================================================

Every N must make the paper's initial fractions (0.4, 0.1, 0.1, 0.4) whole: a multiple of 10.

Files, under the output folder ``OUT`` (results may go elsewhere with ``results``)::

    OUT/policies/JOB.npz      the trained policy (robotherd.policy format), one per job
    OUT/jobs/JOB.json         the job's settings, training figures and one evaluation per tested N
    RESULTS/NAME.csv          one row per (job, tested N): every setting (the learning ones as trained: the
                              recipe's where the job leaves them at their defaults), then mean, std, median, p90,
                              success_rate, trapped_states (reachable states from which the greedy policy
                              never terminates, :func:`robotherd.exact.trapped_states`, for N <= 100;
                              empty above), train_steps,
                              train_seconds, eval_seconds, optimum (the exact optimal expected iterations
                              of the tested task, for N <= 100; empty above), policy (relative path)
    OUT/optima.json           the optima solved so far, by beta, N and mu (a rerun reuses them)
    RESULTS/NAME.png          the figure of the sweep's kind (fig4, fig5 or fig6)
    RESULTS/report.md         the paper's section-3 trends checked against whichever of fig4.csv, fig5.csv,
                              fig6.csv RESULTS holds

``JOB`` names the job's main settings plus a hash of all of them. Workers compute and send the policy back as
bytes; only the client writes, each file through a temporary file and ``os.replace``, the policy before the
job file. A job counts as finished when its job file exists and covers the requested test Ns, so a restarted
sweep skips finished jobs, a job killed half-way leaves no file (or only a policy, which it rewrites), and the
CSV is rebuilt from the job files in the sweep's fixed job order: a rerun leaves it byte-identical.

A job's identity leaves ``test_n`` out, so sweeps that share an output folder share policies: fig. 5's
N=100, beta=0.05 policy is fig. 4's D=20, mu=0.0025 one, and fig. 6's policies trained on N=10 and 100 are
fig. 5's. Figures and report pool rows that differ only in settings they do not show (several seeds).

Execution: a ``dask.distributed`` client, by default on a ``LocalCluster`` on the loopback interface with one
single-threaded worker process per CPU (the compiled training holds the GIL, so threads would not help); with
``scheduler`` on an existing cluster. Before the jobs, one worker compiles the numba kernels (and fills their
on-disk cache for the others); a worker lost mid-job is replaced by the scheduler and its job run again.

Command line: ``python -m robotherd.sweep PRESET [--set KEY=V1,V2,...] [--out DIR] [--results DIR]
[--scheduler ADDRESS] [--workers N]`` (``--help`` for all).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import io
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from robotherd import cli, files
from robotherd.files import atomic_write
from robotherd.study import REPORTED, figure_png, report_markdown
from robotherd.tabular import ALGORITHMS, DYNAMICS, EPSILON_DECAYS, RECIPES, TrainConfig, recipe_config
from robotherd.task import PAPER_INITIAL, PAPER_TARGET, HerdingTask

__all__ = ["CSV_COLUMNS", "PRESETS", "TRAIN", "Job", "Sweep", "SweepOutcome", "main", "parse_set", "preset",
           "read_csv", "run_job", "run_sweep", "write_figure", "write_report"]

PROG = "python -m robotherd.sweep"
_FORMAT = "robotherd-sweep-job"
SCHEDULER_TIMEOUT = 10.0
"""Seconds to wait for a ``--scheduler`` to answer."""


# ---------------------------------------------------------------- jobs and sweeps


@dataclass(frozen=True)
class Job:
    """One training run and its tests (the fields are the sweep's settings; see the module docstring).

    Attributes:
        algo: ``"qlearning"`` or ``"sarsa"``.
        beta: repulsion rate per edge (probability per step).
        train_n: followers N during training.
        D: discretization levels of each fraction.
        mu: MSE threshold of the terminal set (training and tests).
        seed: seed of the training run's generator.
        episodes: training episodes.
        max_iterations: iterations per training episode at most.
        alpha: learning rate.
        gamma: discount factor per iteration.
        epsilon: exploration probability (of the first episode, when decaying).
        epsilon_decay: ``"none"``, ``"linear"`` or ``"exponential"``.
        epsilon_min: epsilon of the last episode when decaying.
        model: the dynamics trained on, ``"dtmc"`` (the paper's count chain) or ``"meanfield"`` (its eq. 6);
            tests always run on the count chain.
        runs: test runs per tested N.
        cap: iterations per test run at most.
        test_seed: seed of the test runs.
        test_n: the tested N, in order (not part of the job's identity).
    """

    algo: str = "sarsa"
    beta: float = 0.05
    train_n: int = 100
    D: int = 20
    mu: float = 0.0025
    seed: int = 0
    episodes: int = 5000
    max_iterations: int = 5000
    alpha: float = 0.3
    gamma: float = 0.9
    epsilon: float = 0.1
    epsilon_decay: str = "none"
    epsilon_min: float = 0.01
    model: str = "dtmc"
    recipe: str = "paper"
    runs: int = 1000
    cap: int = 1000
    test_seed: int = 0
    test_n: tuple[int, ...] = field(default=(), compare=False)

    def settings(self) -> dict:
        """Every setting but ``test_n`` (and ``recipe`` when it is the paper's, so that the jobs of sweeps from
        before the setting keep their identity): what the job's identity and its files are made of."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name != "test_n" and not (f.name == "recipe" and self.recipe == "paper")}

    @property
    def id(self) -> str:
        """``ALGO-bBETA-nN-dD-muMU-sSEED-HASH``: readable main settings and 10 hex digits of all of them and, for a
        recipe other than the paper's, of the recipe's values, so that a job finished under a recipe since
        changed is run again rather than taken for today's."""
        identity = self.settings()
        if self.recipe != "paper":
            identity = identity | {"recipe_values": RECIPES[self.recipe]}
        digest = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:10]
        model = "" if self.model == "dtmc" else f"-{self.model}"
        model += "" if self.recipe == "paper" else f"-{self.recipe}"
        return f"{self.algo}{model}-b{self.beta:g}-n{self.train_n}-d{self.D}-mu{self.mu:g}-s{self.seed}-{digest}"

    def task(self, n: int | None = None) -> HerdingTask:
        """The herding task at ``n`` followers (default ``train_n``), paper start and target."""
        return HerdingTask(beta=self.beta, n_agents=self.train_n if n is None else n, initial=PAPER_INITIAL,
                           target=PAPER_TARGET, D=self.D, mu=self.mu)

    def config(self) -> TrainConfig:
        """The training settings: the recipe's, with every learning setting that differs from :class:`Job`'s
        default (the paper's) overriding it."""
        given = {name: getattr(self, name) for name in _LEARNING if getattr(self, name) != _DEFAULT_JOB[name]}
        return recipe_config(self.recipe, algo=self.algo, seed=self.seed, model=self.model, **given)

    def check(self) -> None:
        """Build the training config and every task once, so that a bad value fails before anything runs."""
        try:
            self.config()
            for n in (self.train_n, *self.test_n):
                self.task(n)
        except ValueError as error:
            raise ValueError(f"job {self.id}: {error}") from None
        for name in ("runs", "cap"):
            value = getattr(self, name)
            if value < 1:
                raise ValueError(f"{name} is {value}; it must be an integer >= 1")
        if self.test_seed < 0:
            raise ValueError(f"test_seed is {self.test_seed}; it must be an integer >= 0")


_JOB_FIELDS = [f.name for f in dataclasses.fields(Job)]
_LEARNING = ("episodes", "max_iterations", "alpha", "gamma", "epsilon", "epsilon_decay", "epsilon_min")
_DEFAULT_JOB = {f.name: f.default for f in dataclasses.fields(Job)}
TRAIN = "train"
MAX_JOBS = 10_000
"""Most jobs a sweep may have (and values a setting may list); larger products are refused before they are built."""
"""The ``test_n`` value that stands for the job's own ``train_n``."""

CSV_COLUMNS = ["job", *[n for n in _JOB_FIELDS if n != "test_n"][:3], "test_n",
               *[n for n in _JOB_FIELDS if n != "test_n"][3:],
               "mean", "std", "median", "p90", "success_rate", "trapped_states", "train_steps", "train_seconds",
               "eval_seconds", "optimum", "policy"]


def _parse_value(key: str, text: str):
    kind = _KINDS[key]
    if kind is str:
        choices = {"algo": ALGORITHMS, "epsilon_decay": EPSILON_DECAYS, "model": DYNAMICS, "recipe": tuple(RECIPES)}[key]
        if text not in choices:
            raise ValueError(f"--set {key}: {text!r} is not one of {', '.join(choices)}")
        return text
    if key == "test_n" and text == TRAIN:
        return TRAIN
    try:
        value = kind(text)
    except ValueError:
        what = "an integer" if kind is int else "a number"
        extra = f" or {TRAIN!r}" if key == "test_n" else ""
        raise ValueError(f"--set {key}: {text!r} is not {what}{extra}") from None
    if kind is float and not math.isfinite(value):
        raise ValueError(f"--set {key}: {text!r} is not a finite number")
    return value


_KINDS: dict[str, type] = {f.name: (int if f.name == "test_n" else type(f.default)) for f in dataclasses.fields(Job)}


def parse_set(text: str) -> tuple[str, tuple]:
    """``"KEY=V1,V2,..."`` -> ``(KEY, (v1, v2, ...))`` with typed values; integers may be ranges ``A..B:STEP``.

    Raises:
        ValueError: no ``=``, an unknown key, an empty list, or a value of the wrong type (one line).
    """
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep:
        raise ValueError(f"--set {text!r} is not KEY=VALUES (comma-separated)")
    if key not in _KINDS:
        raise ValueError(f"--set: unknown setting {key!r}; settings are {', '.join(_JOB_FIELDS)}")
    parsed = []
    for item in (x.strip() for x in values.split(",")):
        if not item:
            raise ValueError(f"--set {key}: empty value in {values!r}")
        if _KINDS[key] is int and ".." in item:
            start, _, rest = item.partition("..")
            stop, _, step = rest.partition(":")
            a, b, s = (_parse_value(key, x) for x in (start, stop, step or "1"))
            if TRAIN in (a, b, s) or s < 1 or b < a:
                raise ValueError(f"--set {key}: {item!r} is not a range A..B:STEP with A <= B and STEP >= 1")
            if (b - a) // s + 1 + len(parsed) > MAX_JOBS:
                raise ValueError(f"--set {key}: {item!r} lists {(b - a) // s + 1} values, over the limit of "
                                 f"{MAX_JOBS} per setting")
            parsed.extend(range(a, b + 1, s))
        else:
            parsed.append(_parse_value(key, item))
    return key, tuple(dict.fromkeys(parsed))


@dataclass(frozen=True)
class Sweep:
    """A named product of settings.

    Attributes:
        name: the name of its CSV and figure (a preset's name).
        settings: setting -> the values it takes (settings left out take :class:`Job`'s default).
        figure: the kind of figure drawn from its CSV: ``"fig4"``, ``"fig5"``, ``"fig6"`` or None.
    """

    name: str
    settings: Mapping[str, tuple]
    figure: str | None = None

    def with_settings(self, changes: Mapping[str, Iterable]) -> Sweep:
        """A copy with some settings' values replaced (or added)."""
        merged = dict(self.settings)
        for key, values in changes.items():
            if key not in _KINDS:
                raise ValueError(f"unknown setting {key!r}; settings are {', '.join(_JOB_FIELDS)}")
            merged[key] = tuple(values)
        return Sweep(self.name, merged, self.figure)

    def jobs(self) -> list[Job]:
        """The jobs, in the fixed order of the product (the settings in :class:`Job`'s field order, the last
        varying fastest), each checked."""
        keys = [k for k in _JOB_FIELDS if k != "test_n" and k in self.settings]
        tests = self.settings.get("test_n", (TRAIN,))
        size = math.prod(len(self.settings[key]) for key in keys)
        if size > MAX_JOBS or len(tests) > MAX_JOBS:
            raise ValueError(f"the sweep has {size} jobs with {len(tests)} tested N each, over the limit of "
                             f"{MAX_JOBS} jobs (and tested N): split it into smaller sweeps")
        grid = [()]
        for key in keys:
            grid = [point + (value,) for point in grid for value in self.settings[key]]
        jobs = []
        for point in grid:
            values = dict(zip(keys, point))
            n = values.get("train_n", Job.train_n)
            values["test_n"] = tuple(dict.fromkeys(n if t == TRAIN else t for t in tests))
            job = Job(**values)
            job.check()
            jobs.append(job)
        ids = [job.id for job in jobs]
        if len(set(ids)) != len(ids):
            raise ValueError("the sweep lists the same job twice")
        return jobs


_PAPER_NS = tuple(range(10, 101, 10))
_BOTH = ("qlearning", "sarsa")  # the paper's left and right columns
PRESETS: dict[str, Sweep] = {
    "fig4": Sweep("fig4", {"algo": _BOTH, "beta": (0.05,), "train_n": (100,), "D": (10, 20),
                           "mu": (0.0005, 0.001, 0.0025, 0.005)}, "fig4"),
    "fig5": Sweep("fig5", {"algo": _BOTH, "beta": (0.025, 0.05, 0.1), "train_n": _PAPER_NS, "D": (20,),
                           "mu": (0.0025,)}, "fig5"),
    # Fig. 6's text: D = 20, mu = 0.0025 and the three betas, as fig. 5.
    "fig6": Sweep("fig6", {"algo": _BOTH, "beta": (0.025, 0.05, 0.1), "train_n": (10, 100, 1000),
                           "test_n": _PAPER_NS + (1000,), "D": (20,), "mu": (0.0025,)}, "fig6"),
    "tiny": Sweep("tiny", {"algo": _BOTH, "beta": (0.1,), "train_n": (10, 20), "test_n": (10, 20), "D": (5,),
                           "mu": (0.005,), "episodes": (300,), "max_iterations": (300,), "runs": (100,),
                           "cap": (200,)}, "fig6"),
}
"""The paper's sweeps (figs. 4, 5, 6) and a tiny one for tests."""


def preset(name: str) -> Sweep:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; presets are {', '.join(PRESETS)}")
    return PRESETS[name]


# ---------------------------------------------------------------- one job (runs on a worker)


def run_job(job: Job) -> dict:
    """Train ``job``'s policy, test it on every ``job.test_n``, and return the job record with the policy file's
    bytes under ``"policy_bytes"`` (the caller writes it). Deterministic but for the timings."""
    from robotherd.evaluate import evaluate
    from robotherd.exact import trapped_states
    from robotherd.policy import Policy, save_policy
    from robotherd.tabular import train

    task, config = job.task(), job.config()
    result = train(task, config)
    training = config.to_dict() | {"steps": int(result.steps), "seconds": round(result.seconds, 3),
                                   "mean_length_last_100": float(result.lengths[-100:].mean())}
    policy = Policy(result.q, task, mask_noops=config.mask_noops)
    evaluations = {}
    for n in job.test_n:
        tested = job.task(n)
        e = evaluate(policy, tested, runs=job.runs, max_iterations=job.cap, seed=job.test_seed)
        traps = trapped_states(policy, tested, _transitions(n, job.beta)) if n <= OPTIMUM_MAX_N else None
        evaluations[str(n)] = e.to_dict() | {"seconds": round(e.seconds, 4),
                                             "trapped_states": None if traps is None else traps.trapped}
    with tempfile.TemporaryDirectory(prefix="robotherd-job-") as tmp:
        own = evaluations.get(str(job.train_n))
        path = save_policy(Path(tmp) / "policy.npz", result.q, task, config.algo, training, evaluation=own,
                           notes=f"sweep job {job.id}")
        data = path.read_bytes()
    return {"format": _FORMAT, "id": job.id, "settings": job.settings(), "training": training,
            "evaluations": evaluations,
            "policy_bytes": data}


@functools.lru_cache(maxsize=4)
def _transitions(n: int, beta: float):
    """The Stay transitions of N followers at repulsion ``beta`` on the 2x2 grid
    (:func:`robotherd.optimal.stay_transitions`), kept for the next job on this worker that tests the same."""
    from robotherd.optimal import CompositionSpace, stay_transitions

    return stay_transitions(CompositionSpace.build(n, 4), HerdingTask(beta=beta, n_agents=n).rates)


def _warm_up() -> int:
    """Compile (or load from numba's cache) the training and test kernels; returns the process id."""
    run_job(Job(algo="sarsa", beta=0.1, train_n=10, D=2, mu=0.005, episodes=2, max_iterations=5, runs=2, cap=5,
                test_n=(10,)))
    run_job(Job(algo="qlearning", beta=0.1, train_n=10, D=2, mu=0.005, episodes=2, max_iterations=5, runs=2, cap=5,
                test_n=(10,)))
    return os.getpid()


# ---------------------------------------------------------------- files


def _job_file(out: Path, job: Job) -> Path:
    return out / "jobs" / f"{job.id}.json"


def _policy_file(out: Path, job: Job) -> Path:
    return out / "policies" / f"{job.id}.npz"


def _finished(out: Path, job: Job) -> dict | None:
    """The job's record when its files are complete for ``job.test_n``, else None."""
    try:
        record = json.loads(_job_file(out, job).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("format") != _FORMAT or record.get("settings") != \
            json.loads(json.dumps(job.settings())):
        return None
    evaluations = record.get("evaluations", {})
    if not all("trapped_states" in evaluations.get(str(n), {}) for n in job.test_n) \
            or not _policy_file(out, job).is_file():
        return None
    return record


def _write_kept(path: Path, write: Callable[[Path], object], kept: list[str]) -> None:
    """``write(path)``; a failure keeps the file under :func:`robotherd.files.kept_path` and notes it in ``kept``."""
    try:
        files.write_kept(path, write)
    except files.WriteFailed as error:
        kept.append(str(error))


def _store(out: Path, job: Job, record: dict, previous: dict | None, kept: list[str]) -> dict:
    data = record.pop("policy_bytes")
    if previous and previous.get("training", {}).get("steps") == record["training"]["steps"]:
        # the same training again (it is seeded): keep the earlier record's figures and timings, so that the CSVs
        # of the sweeps that made it do not change, and add the new test Ns
        record["training"] = previous["training"]
        record["evaluations"] = record["evaluations"] | previous.get("evaluations", {})
    text = (json.dumps(record, indent=1, sort_keys=True) + "\n").encode()
    _write_kept(_policy_file(out, job), lambda path: atomic_write(path, data), kept)
    _write_kept(_job_file(out, job), lambda path: atomic_write(path, text), kept)
    return record


def _rows(jobs: Sequence[Job], records: Mapping[str, dict], out: Path, results: Path) -> list[dict]:
    rows = []
    for job in jobs:
        record = records.get(job.id)
        if record is None:
            continue
        policy = os.path.relpath(_policy_file(out, job), results)
        for n in job.test_n:
            e = record["evaluations"][str(n)]
            row = {"job": job.id, **job.settings(), "recipe": job.recipe, "test_n": n}
            # the settings the policy was trained with: a recipe's where the job leaves them at their defaults
            row.update({k: record["training"][k] for k in _LEARNING if k in record["training"]})
            row.update(mean=e["mean"], std=e["std"], median=e["median"], p90=e["p90"],
                       success_rate=e["success_rate"], trapped_states=e["trapped_states"],
                       train_steps=record["training"]["steps"],
                       train_seconds=record["training"]["seconds"], eval_seconds=e["seconds"], policy=policy)
            rows.append(row)
    return rows


OPTIMUM_MAX_N = 100
"""Tested N up to which the CSV gives the exact optimum (:func:`robotherd.optimal.solve`; N=100 takes about a
minute and 0.7 GB, once per (beta, N, mu): the values are kept in ``OUT/optima.json``)."""


def _optimum_key(row: Mapping) -> str:
    return f"beta={row['beta']!r} n={row['test_n']} mu={row['mu']!r}"


def _optima(out: Path, rows: Sequence[dict]) -> dict[str, float]:
    """The optimal expected iterations of every tested (beta, N <= :data:`OPTIMUM_MAX_N`, mu), from
    ``OUT/optima.json`` or solved now (and added to it)."""
    from robotherd.optimal import solve

    path = out / "optima.json"
    try:
        known = json.loads(path.read_text())
    except (OSError, ValueError):
        known = {}
    wanted = {_optimum_key(r): r for r in rows if r["test_n"] <= OPTIMUM_MAX_N}
    missing = [k for k in wanted if not isinstance(known.get(k), float)]
    for key in missing:
        r = wanted[key]
        known[key] = solve(HerdingTask(beta=r["beta"], n_agents=r["test_n"], initial=PAPER_INITIAL,
                                       target=PAPER_TARGET, mu=r["mu"])).expected_iterations
    if missing:
        atomic_write(path, (json.dumps(known, indent=1, sort_keys=True) + "\n").encode())
    return {k: known[k] for k in wanted}


def _write_csv(path: Path, rows: Sequence[dict]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})
    atomic_write(path, buffer.getvalue().encode())


def read_csv(path: str | Path) -> list[dict]:
    """A sweep CSV's rows with numbers as numbers."""
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:
        for key, value in row.items():
            kind = _KINDS.get(key, float if key not in ("job", "policy") else str)
            if key in ("train_steps", "trapped_states"):
                kind = int
            if key in ("optimum", "trapped_states") and value == "":
                row[key] = None  # a tested N above OPTIMUM_MAX_N
                continue
            row[key] = kind(value) if kind is not str else value
    return rows


# ---------------------------------------------------------------- running


@dataclass(frozen=True)
class SweepOutcome:
    """What :func:`run_sweep` did.

    Attributes:
        csv: the CSV written.
        figure: the figure written (None for a sweep without a figure kind or with no rows).
        report: ``report.md`` when written.
        jobs: jobs in the sweep.
        ran: jobs run now.
        skipped: jobs found finished.
        failed: ``(job id, error)`` of the jobs that raised.
        seconds: wall time (s), cluster start included.
        kept: one message per file that could not be written, saying where it was kept instead
            (:func:`robotherd.files.write_kept`); the sweep's results are whole there.
    """

    csv: Path
    figure: Path | None
    report: Path | None
    jobs: int
    ran: int
    skipped: int
    failed: list[tuple[str, str]]
    seconds: float
    kept: list[str] = field(default_factory=list)

    @property
    def jobs_per_minute(self) -> float:
        return 60 * self.ran / self.seconds if self.seconds > 0 else 0.0


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def run_sweep(sweep: Sweep, out: str | Path, results: str | Path | None = None, scheduler: str | None = None,
              workers: int | None = None, progress: bool = True,
              on_start: Callable[[object], None] | None = None) -> SweepOutcome:
    """Run the sweep's unfinished jobs on Dask, then write its CSV, its figure and (for fig4/5/6) report.md.

    Args:
        sweep: the sweep (:func:`preset`, :meth:`Sweep.with_settings`).
        out: folder of the policies and job files.
        results: folder of the CSV, figure and report (default ``out``).
        scheduler: address of an existing Dask scheduler (``tcp://host:8786``); None starts a LocalCluster on
            127.0.0.1 with ``workers`` single-threaded worker processes (default one per CPU).
        workers: LocalCluster size; ignored with ``scheduler``.
        progress: show the progress line on stderr.
        on_start: called with the Dask client once the jobs are submitted (for tests and monitoring).

    With a remote scheduler the workers need robotherd installed; they need no shared file system.
    """
    start = time.monotonic()
    out = Path(out)
    results = out if results is None else Path(results)
    jobs = sweep.jobs()
    records: dict[str, dict] = {}
    todo: list[tuple[Job, dict | None]] = []
    for job in jobs:
        record = _finished(out, job)
        if record is not None:
            records[job.id] = record
        else:
            try:
                previous = json.loads(_job_file(out, job).read_text())
            except (OSError, ValueError):
                previous = None
            if previous is not None and previous.get("settings") == json.loads(json.dumps(job.settings())):
                # a wider rerun: test the union, keeping the order of this sweep's list first
                wanted = list(job.test_n) + [int(n) for n in previous.get("evaluations", {})
                                             if int(n) not in job.test_n]
                todo.append((dataclasses.replace(job, test_n=tuple(wanted)), previous))
            else:
                todo.append((job, None))
    failed: list[tuple[str, str]] = []
    kept: list[str] = []
    if todo:
        def bar():
            return cli.progress(total=len(jobs), unit="jobs", desc=sweep.name, disable=not progress,
                                initial=len(records))

        failed = _run_on_dask(todo, out, records, scheduler, workers, bar, on_start, kept)
    results.mkdir(parents=True, exist_ok=True)
    rows = _rows(jobs, records, out, results)
    optima = _optima(out, rows)
    for row in rows:
        row["optimum"] = optima.get(_optimum_key(row))
    csv_path = results / f"{sweep.name}.csv"
    _write_kept(csv_path, lambda path: _write_csv(path, rows), kept)
    figure = None
    if sweep.figure and rows:
        figure = results / f"{sweep.name}.png"
        _write_kept(figure, lambda path: write_figure(rows, path, sweep.figure), kept)
    report = None
    if sweep.figure and sweep.name in REPORTED:
        report = results / "report.md"
        _write_kept(report, lambda path: write_report(results, path), kept)
    return SweepOutcome(csv_path, figure, report, len(jobs), len(todo), len(jobs) - len(todo), failed,
                        time.monotonic() - start, kept)


def _run_on_dask(todo, out: Path, records: dict, scheduler, workers, make_bar, on_start, kept: list[str]) -> list:
    import logging

    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers or _default_workers(), threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR)
    failed = []
    try:
        if cluster is None:
            try:
                client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
            except (OSError, TimeoutError, ValueError) as error:
                raise ValueError(f"cannot reach the Dask scheduler at {scheduler!r} "
                                 f"({type(error).__name__}: {error})") from None
        else:
            client = Client(cluster)
        with client:
            # One worker compiles first, so the others load the kernels from numba's cache instead of all
            # compiling at once.
            client.submit(_warm_up, pure=False).result()
            client.run(_warm_up, on_error="ignore")  # the rest load them now, not inside a timed job
            futures = {}
            for job, previous in todo:
                futures[client.submit(run_job, job, key=f"robotherd-job-{job.id}")] = (job, previous)
            if on_start is not None:
                on_start(client)
            with make_bar() as bar:
                for future in as_completed(list(futures)):
                    job, previous = futures.pop(future)
                    try:
                        record = future.result()
                    except Exception as error:  # noqa: BLE001 - a failed job is reported, the others go on
                        failed.append((job.id, f"{type(error).__name__}: {error}"))
                    else:
                        records[job.id] = _store(out, job, record, previous, kept)
                    future.release()
                    bar.update(1)
    finally:
        if cluster is not None:
            cluster.close()
    return failed


def write_figure(rows: Sequence[dict], path: str | Path, kind: str) -> Path:
    """Write the paper's figure ``kind`` of ``rows`` (:func:`robotherd.study.figure_png`) as a PNG, atomically."""
    path = Path(path)
    atomic_write(path, figure_png(rows, kind, _JOB_FIELDS))
    return path


def write_report(results: str | Path, path: str | Path | None = None) -> Path:
    """Write ``path`` (default ``results/report.md``; :func:`robotherd.study.report_markdown`) from the
    fig4/5/6 CSVs in ``results``."""
    results = Path(results)
    data = {name: read_csv(results / f"{name}.csv") for name in REPORTED if (results / f"{name}.csv").is_file()}
    path = results / "report.md" if path is None else Path(path)
    atomic_write(path, report_markdown(data).encode())
    return path


# ---------------------------------------------------------------- command line


def _parser() -> cli.ArgumentParser:
    p = cli.ArgumentParser(
        prog=PROG,
        description="Run the paper's simulation study (figs. 4-6) as a sweep of train-and-test jobs on Dask: "
                    "train each policy (seeded), test it on every tested N (1000 runs, capped at 1000 "
                    "iterations), write a CSV (one row per job and tested N), the figure and report.md. "
                    "A rerun skips finished jobs.",
        epilog="Presets: fig4 (mu in 0.0005,0.001,0.0025,0.005; N=100; beta=0.05; D in 10,20), fig5 (N=10..100 by "
               "10; beta in 0.025,0.05,0.1; mu=0.0025; D=20), fig6 (trained on N in 10,100,1000, tested on "
               "N=10..100 by 10 and 1000; beta, mu and D as fig5), tiny (4 small jobs, seconds). Settings for "
               "--set: " + ", ".join(_JOB_FIELDS) + f"; test_n=train tests on the training N. At most {MAX_JOBS} "
               "jobs. Bad values and unwritable folders exit with status 2 before any job; failed jobs with status "
               "1; files that could not be written after the jobs with status 74 (they are kept in the temporary "
               "folder, the message says where).",
    )
    p.add_argument("preset", metavar="PRESET", help="fig4, fig5, fig6 or tiny")
    p.add_argument("--set", action="append", default=[], metavar="KEY=V1,V2",
                   help="replace or add a setting's values (comma-separated; integer ranges A..B:STEP); "
                        "repeatable, e.g. --set episodes=500 --set seed=0,1")
    p.add_argument("--out", type=Path, metavar="DIR", help="folder of the policies and job files "
                   f"(default renders/sweeps/PRESET); {files.FOLDERS_CREATED}")
    p.add_argument("--results", type=Path, metavar="DIR", help="folder of the CSV, figure and report.md "
                   f"(default --out); {files.FOLDERS_CREATED}")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler (tcp://host:8786) instead "
                   "of a local cluster")
    p.add_argument("--workers", type=cli.positive_int, metavar="N",
                   help=f"local cluster's worker processes (default one per CPU: {_default_workers()})")
    p.add_argument("--dry-run", action="store_true", help="list the jobs and exit")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    sweep = preset(args.preset)
    changes = dict(parse_set(text) for text in args.set)
    sweep = sweep.with_settings(changes)
    jobs = sweep.jobs()
    if args.dry_run:
        for job in jobs:
            print(job.id, "test_n=" + ",".join(map(str, job.test_n)))
        print(f"{len(jobs)} jobs, {sum(len(j.test_n) for j in jobs)} rows")
        return 0
    out = files.check_folder(args.out or Path("renders") / "sweeps" / args.preset, "--out")
    if args.results is not None:
        files.check_folder(args.results, "--results")
    outcome = run_sweep(sweep, out, args.results, args.scheduler, args.workers, progress=not args.quiet)
    wrote = ", ".join(str(p) for p in (outcome.csv, outcome.figure, outcome.report) if p is not None)
    print(f"{sweep.name}: {outcome.jobs} jobs ({outcome.ran} run, {outcome.skipped} already done) in "
          f"{outcome.seconds:.1f} s ({outcome.jobs_per_minute:.1f} jobs/min); wrote {wrote}")
    for job_id, error in outcome.failed:
        print(f"{PROG}: job {job_id} failed: {error}", file=sys.stderr)
    if outcome.kept:
        more = f" (and {len(outcome.kept) - 1} more files likewise)" if len(outcome.kept) > 1 else ""
        raise files.WriteFailed(outcome.kept[0] + more)
    return 1 if outcome.failed else 0


if __name__ == "__main__":
    sys.exit(cli.run(main, PROG))
