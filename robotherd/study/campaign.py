"""Experiment campaigns: the same testbed experiment at many seeds, on worker processes or a Dask cluster.

    python -m robotherd.experiment --policy sarsa --seeds 0-199 --workers 2 --out renders/campaigns/sarsa

Every run is :func:`run_seed`: the experiment options (:mod:`robotherd.study.trial`) at one seed, without video. The runs
go to a Dask cluster (:func:`robotherd.study.cluster.dask_client`: a LocalCluster of ``workers`` processes, or the
cluster of a scheduler); one worker and no scheduler runs them in this process, one after the other.

Files in the campaign folder ``OUT``:

====================  ===========================================================================================
``campaign.json``     the settings: every experiment option but the seed, and the policy file's SHA-256. A folder
                      holds one campaign: a rerun with other settings (or a retrained policy) is refused
``runs.jsonl``        one line per finished run, ``{"seed": S, ...}`` and the run's record
                      (:func:`robotherd.study.trial.run_record`, the experiment's ``--json`` less history and video)
``summary.json``      :func:`summarize` of every line of ``runs.jsonl``
``summary.md``        the same in a few lines (:func:`summary_markdown`)
``campaign.png``      histogram of the iterations; closest centres of each run against the safety radius
====================  ===========================================================================================

Nothing finished is lost: a run's line is appended the moment it finishes, in one ``write`` of the whole line,
flushed and fsynced. SIGINT or SIGTERM stops the campaign (the runs under way are dropped, the finished lines
stay); a rerun of the same command reads the lines, drops a torn last line (a kill during the write leaves a line
without its newline) and runs only the seeds it lacks. Lines are appended in the order the runs finish; once every
seed asked for is in, the file is rewritten sorted by seed (each line's bytes kept), so a campaign run through and
one interrupted and resumed end with the same lines: every field but ``wall_time`` is a function of the settings
and the seed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robotherd.files import atomic_write
from robotherd.learning.policy import resolve_policy
from robotherd.study.cluster import dask_client
from robotherd.study.figures import png_bytes
from robotherd.study.trial import build_supervisor, run_record

__all__ = ["MAX_SEEDS", "CampaignOutcome", "draw_campaign", "parse_seeds", "read_runs", "run_campaign", "run_seed",
           "seeds_text", "summarize", "summary_markdown"]

MAX_SEEDS = 100_000
"""Most runs one campaign may list."""
_FORMAT = "robotherd-campaign"
RUNS, SETTINGS, SUMMARY, SUMMARY_TEXT, FIGURE = "runs.jsonl", "campaign.json", "summary.json", "summary.md", \
    "campaign.png"
_SEED_ITEM = re.compile(r"(\d+)(?:-(\d+))?")


# ---------------------------------------------------------------- seeds


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0-199"``, ``"3"``, ``"0,5,9"`` or a mix (``"0-9,20"``) -> the seeds, in the order given.

    Raises:
        ValueError: an empty list or item, a negative seed, a reversed range, a seed listed twice, more than
            :data:`MAX_SEEDS` (one line naming the item).
    """
    syntax = "give seeds >= 0 as FIRST-LAST (0-199), one seed (3) or a comma-separated list of them (0,5,9)"
    seeds: list[int] = []
    for item in text.split(","):
        item = item.strip()
        match = _SEED_ITEM.fullmatch(item)
        if match is None:
            what = "a negative seed" if re.fullmatch(r"-\d+(-\d+)?", item) else "not a seed or a range of seeds"
            where = f"{item!r} in {text!r}" if item != text.strip() else repr(item)
            raise ValueError(f"{where} is {what}: {syntax}" if item else f"{text!r}: {syntax}")
        first = int(match.group(1))
        last = first if match.group(2) is None else int(match.group(2))
        if last < first:
            raise ValueError(f"{item!r} is a reversed range: FIRST-LAST needs FIRST <= LAST")
        if len(seeds) + last - first + 1 > MAX_SEEDS:
            raise ValueError(f"{text!r} lists over {MAX_SEEDS} runs, the most one campaign may have: split it")
        seeds.extend(range(first, last + 1))
    if len(set(seeds)) != len(seeds):
        twice = next(s for i, s in enumerate(seeds) if s in seeds[:i])
        raise ValueError(f"{text!r} lists seed {twice} twice")
    return tuple(seeds)


def seeds_text(seeds: Iterable[int]) -> str:
    """The sorted seeds in the syntax of :func:`parse_seeds`, runs of consecutive seeds as ranges: ``"0-9,20"``."""
    items: list[str] = []
    ordered = sorted(seeds)
    start = 0
    for i in range(1, len(ordered) + 1):
        if i == len(ordered) or ordered[i] != ordered[i - 1] + 1:
            first, last = ordered[start], ordered[i - 1]
            items.append(str(first) if first == last else f"{first}-{last}")
            start = i
    return ",".join(items)


# ---------------------------------------------------------------- one run (on a worker)


def run_seed(options: argparse.Namespace, seed: int) -> dict:
    """Run the experiment of ``options`` (the experiment options, seed left out) at ``seed``, without video;
    returns ``{"seed": seed}`` and its :func:`robotherd.study.trial.run_record`."""
    supervisor = build_supervisor(argparse.Namespace(**vars(options), seed=seed))
    start = time.perf_counter()
    result = supervisor.run()
    return {"seed": seed} | run_record(supervisor, result, time.perf_counter() - start)


# ---------------------------------------------------------------- files


def _settings(options: argparse.Namespace) -> dict:
    """What identifies a campaign: the experiment options (as JSON values) and the policy file's SHA-256 (None for
    the heuristic leader, which has no file: its options say all of it)."""
    digest = (None if options.policy is None
              else hashlib.sha256(resolve_policy(options.policy).read_bytes()).hexdigest())
    return json.loads(json.dumps({"format": _FORMAT, "options": vars(options), "policy_sha256": digest}))


def _check_settings(out: Path, settings: dict) -> None:
    path = out / SETTINGS
    try:
        known = json.loads(path.read_text())
    except FileNotFoundError:
        if (out / RUNS).exists():
            raise ValueError(f"--out {str(out)!r} holds {RUNS} but no {SETTINGS}: not a campaign folder this "
                             f"command made; give another --out") from None
        return
    except (OSError, ValueError) as error:
        raise ValueError(f"--out {str(out)!r}: cannot read {SETTINGS} ({error})") from None
    if known != settings:
        old, new = known.get("options", {}), settings["options"]
        changed = [f"{k} {old.get(k)!r} -> {new.get(k)!r}" for k in sorted(set(old) | set(new))
                   if old.get(k) != new.get(k)]
        if known.get("policy_sha256") != settings["policy_sha256"]:
            changed.append("the policy file changed")
        raise ValueError(f"--out {str(out)!r} holds a campaign of other settings ({'; '.join(changed) or 'format'}); "
                         f"give another --out, or remove the folder to start it again")


def read_runs(path: str | Path) -> tuple[list[dict], int]:
    """The runs of a ``runs.jsonl`` (none if it is missing) and the length in bytes of its whole lines: bytes after
    the last newline (a line torn by a kill during its write) are left out of both.

    Raises:
        ValueError: a line other than the last is not a run's JSON object, or a seed is there twice.
    """
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return [], 0
    rows, seen, size = [], set(), 0
    lines = data.split(b"\n")
    for number, line in enumerate(lines[:-1], 1):  # lines[-1] is what follows the last newline: torn or empty
        try:
            row = json.loads(line)
        except ValueError:
            row = None
        if not isinstance(row, dict) or not isinstance(row.get("seed"), int):
            raise ValueError(f"{str(path)!r} line {number} is not a run's JSON object: the file is damaged "
                             f"(only a torn last line is dropped on a resume)")
        if row["seed"] in seen:
            raise ValueError(f"{str(path)!r} line {number} repeats seed {row['seed']}: the file is damaged")
        seen.add(row["seed"])
        rows.append(row)
        size += len(line) + 1
    return rows, size


def _append(path: Path, row: dict) -> None:
    """Append ``row`` as one line, in one write, and make it durable before returning."""
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        data = (json.dumps(row) + "\n").encode()
        if os.write(fd, data) != len(data):
            raise OSError(f"short write to {str(path)!r} (disk full?)")
        os.fsync(fd)
    finally:
        os.close(fd)


def _sort_by_seed(path: Path) -> None:
    """Rewrite ``runs.jsonl`` with its lines in seed order (atomically; the lines' bytes unchanged)."""
    lines = path.read_bytes().splitlines(keepends=True)
    ordered = sorted(lines, key=lambda line: json.loads(line)["seed"])
    if ordered != lines:
        atomic_write(path, b"".join(ordered))


# ---------------------------------------------------------------- summary and figure


def _quantiles(values: Sequence[float]) -> dict:
    a = np.asarray(values, dtype=float)
    q = np.quantile(a, [0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0])
    return {"mean": round(float(a.mean()), 6),
            **{name: round(float(v), 6) for name, v in zip(("min", "p10", "p25", "median", "p75", "p90", "max"), q)}}


def summarize(rows: Sequence[dict]) -> dict:
    """The figures of a campaign's runs (``rows``: :func:`read_runs`), as JSON values.

    ``runs``, ``seeds`` (:func:`seeds_text`), ``reached`` and the ``not_reached`` seeds; ``iterations`` over every
    run (a run that did not reach the target counts its cap): mean, min, p10, p25, median, p75, p90, max; for each
    check (``collisions``, ``boundary_violations``, ``not_arrived`` robot-iterations, ``qp_failures``,
    ``saturations``, ``count_mismatches``) the total and the seeds of the runs with any; ``closest_centres``: the
    least ``min_distance`` over the runs (m), its seed, the quantiles of the runs' minima, the ``safety_radius`` (m)
    and the seeds of the runs that came closer than it; ``wall_time`` per run (s) and the total; ``sim_time`` per
    run (s).
    """
    if not rows:
        raise ValueError("a campaign summary needs at least one run")
    seeds, walls = [r["seed"] for r in rows], [r["wall_time"] for r in rows]
    checks = {}
    for name in ("collisions", "boundary_violations", "not_arrived", "qp_failures", "saturations",
                 "count_mismatches"):
        checks[name] = {"total": int(sum(r[name] for r in rows)), "seeds": sorted(r["seed"] for r in rows if r[name])}
    drives = [r for r in rows if r["min_distance"] is not None]
    radii = sorted({r["safety_radius"] for r in rows})
    closest = None
    if drives:
        least = min(drives, key=lambda r: (r["min_distance"], r["seed"]))
        closest = {"min": least["min_distance"], "seed": least["seed"],
                   **{k: v for k, v in _quantiles([r["min_distance"] for r in drives]).items() if k != "min"},
                   "safety_radius": radii[0] if len(radii) == 1 else radii,
                   "below_safety_radius": sorted(r["seed"] for r in drives if r["min_distance"] < r["safety_radius"]),
                   "runs": len(drives)}
    return {
        "runs": len(rows),
        "seeds": seeds_text(seeds),
        "reached": sum(bool(r["reached"]) for r in rows),
        "not_reached": sorted(r["seed"] for r in rows if not r["reached"]),
        "iterations": _quantiles([r["iterations"] for r in rows]),
        **checks,
        "closest_centres": closest,
        "wall_time": _quantiles(walls) | {"total": round(sum(walls), 3)},
        "sim_time": _quantiles([r["sim_time"] for r in rows]),
    }


def _seed_list(seeds: Sequence[int]) -> str:
    return "none" if not seeds else f"{len(seeds)} (seeds {seeds_text(seeds)})"


def summary_markdown(summary: dict, title: str) -> str:
    """The summary as a few lines of Markdown."""
    s, it, wall = summary, summary["iterations"], summary["wall_time"]
    lines = [f"# {title}", "",
             (f"- runs: {s['runs']} (seeds {s['seeds']}); reached the target: {s['reached']}; not reached: "
              f"{_seed_list(s['not_reached'])}"),
             (f"- iterations: mean {it['mean']:.2f}, median {it['median']:g} (p10 {it['p10']:g}, p25 {it['p25']:g}, "
              f"p75 {it['p75']:g}, p90 {it['p90']:g}), min {it['min']:g}, max {it['max']:g}")]
    for name, what in (("collisions", "collisions"), ("boundary_violations", "boundary violations"),
                       ("not_arrived", "robot-iterations not arrived"), ("qp_failures", "QP fallbacks"),
                       ("saturations", "actuator saturations"), ("count_mismatches", "count mismatches")):
        lines.append(f"- {what}: {s[name]['total']}, runs with any: {_seed_list(s[name]['seeds'])}")
    c = s["closest_centres"]
    if c is None:
        lines.append("- closest centres: no run drove a robot")
    else:
        lines.append(f"- closest centres: {c['min']:.4f} m (seed {c['seed']}); median of the runs' minima "
                     f"{c['median']:.4f} m (p10 {c['p10']:.4f} m); safety radius {c['safety_radius']} m, runs "
                     f"closer: {_seed_list(c['below_safety_radius'])}")
    lines.append(f"- wall time per run: median {wall['median']:.2f} s (p90 {wall['p90']:.2f} s, max "
                 f"{wall['max']:.2f} s), {wall['total']:.1f} s in all; simulated per run: median "
                 f"{s['sim_time']['median']:.1f} s")
    return "\n".join(lines) + "\n"


def draw_campaign(rows: Sequence[dict], title: str):
    """A matplotlib figure of the runs: left, the histogram of the iterations (runs that did not reach the target
    apart, at their cap); right, each run's closest centres (m) by seed against the safety radius."""
    import matplotlib  # plots only, and it takes a second to import

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
    reached = [r["iterations"] for r in rows if r["reached"]]
    missed = [r["iterations"] for r in rows if not r["reached"]]
    everything = reached + missed
    low, high = min(everything), max(everything)
    width = max(1, math.ceil((high - low + 1) / 40))  # at most about 40 bars, each a whole number of iterations
    bins = np.arange(low, high + width + 1, width) - 0.5
    left.hist([reached, missed], bins=bins, stacked=True, color=["tab:blue", "tab:orange"], edgecolor="white",
              linewidth=0.6,
              label=[f"reached ({len(reached)})", f"not reached, at the cap ({len(missed)})"])
    median = float(np.median(everything))
    left.axvline(median, color="black", linestyle="--", linewidth=1, label=f"median {median:g}")
    left.set_xlabel("iterations to the target")
    left.set_ylabel("runs")
    left.legend(loc="upper right", fontsize=9)
    left.set_title("iterations per run")

    drives = [r for r in rows if r["min_distance"] is not None]
    if drives:
        seeds = [r["seed"] for r in drives]
        closest = [r["min_distance"] for r in drives]
        radius = max(r["safety_radius"] for r in drives)
        below = [r for r in drives if r["min_distance"] < r["safety_radius"]]
        right.scatter(seeds, closest, s=14, color="tab:blue", label="closest centres of the run", zorder=3)
        if below:
            right.scatter([r["seed"] for r in below], [r["min_distance"] for r in below], s=30, color="tab:red",
                          label=f"closer than the safety radius ({len(below)})", zorder=4)
        right.axhline(radius, color="tab:red", linestyle="--", linewidth=1.2,
                      label=f"safety radius {radius:g} m")
        right.set_ylim(0, max(max(closest), radius) * 1.15)
        right.legend(loc="lower right", fontsize=9)
    else:
        right.text(0.5, 0.5, "no run drove a robot", ha="center", va="center", transform=right.transAxes)
    right.set_xlabel("seed")
    right.set_ylabel("closest centres (m)")
    right.set_title("closest robot centres per run")
    right.grid(True, alpha=0.3)
    for axis in (left.xaxis, left.yaxis, right.xaxis):  # iterations, runs and seeds are whole numbers
        axis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle(title)
    return fig


def _write_results(out: Path, rows: list[dict], title: str) -> dict:
    summary = summarize(rows)
    atomic_write(out / SUMMARY, (json.dumps(summary, indent=1) + "\n").encode())
    atomic_write(out / SUMMARY_TEXT, summary_markdown(summary, title).encode())
    atomic_write(out / FIGURE, png_bytes(draw_campaign(rows, title), dpi=100))
    return summary


# ---------------------------------------------------------------- running


@dataclass
class CampaignOutcome:
    """What :func:`run_campaign` did.

    Attributes:
        out: the campaign folder.
        runs: the runs in ``runs.jsonl`` at the end (every seed's of the folder, not only those asked for now).
        ran: runs finished now.
        skipped: seeds asked for that were there already.
        failed: ``(seed, error)`` of the runs that raised (a rerun tries them again).
        summary: :func:`summarize` of ``runs`` (None when there is none).
        seconds: wall time (s), cluster start included.
    """

    out: Path
    runs: list[dict]
    ran: int
    skipped: int
    failed: list[tuple[int, str]] = field(default_factory=list)
    summary: dict | None = None
    seconds: float = 0.0


def run_campaign(options: argparse.Namespace, seeds: Sequence[int], out: str | Path, scheduler: str | None = None,
                 workers: int = 1, title: str = "campaign", on_start: Callable[[int, int], None] | None = None,
                 on_run: Callable[[dict, int, int], None] | None = None) -> CampaignOutcome:
    """Run the experiment of ``options`` (checked, seed left out) at every seed of ``seeds`` not yet in ``out``,
    then write the summary, its text and the figure (module docstring).

    Args:
        options: the experiment options (:mod:`robotherd.study.trial`), without ``seed``.
        seeds: the seeds to run (:func:`parse_seeds`).
        out: the campaign folder (it must take files: :func:`robotherd.files.check_folder`).
        scheduler: a Dask scheduler's address; None: a LocalCluster of ``workers`` processes, or this process for
            one worker.
        workers: the LocalCluster's worker processes (ignored with a scheduler).
        title: the summary's and the figure's title.
        on_start: called with the runs to do and the runs there already, once the workers are reached.
        on_run: called with each finished run's line, the runs done and the runs asked for.

    Raises:
        ValueError: the folder holds another campaign or a damaged ``runs.jsonl``; the scheduler is not reachable.
    """
    start = time.monotonic()
    out = Path(out)
    runs_path = out / RUNS
    settings = _settings(options)
    _check_settings(out, settings)
    rows, size = read_runs(runs_path)
    done = {r["seed"] for r in rows}
    todo = [s for s in seeds if s not in done]
    finished = len(seeds) - len(todo)
    failed: list[tuple[int, str]] = []

    def begin() -> None:
        """Past every check: the settings are written and a torn last line is cut off."""
        if on_start is not None:
            on_start(len(todo), len(seeds) - len(todo))
        atomic_write(out / SETTINGS, (json.dumps(settings, indent=1) + "\n").encode())
        if runs_path.exists() and runs_path.stat().st_size != size:
            os.truncate(runs_path, size)

    def finish(row: dict) -> None:
        nonlocal finished
        _append(runs_path, row)
        rows.append(row)
        finished += 1
        if on_run is not None:
            on_run(row, finished, len(seeds))

    if not todo:
        begin()
    elif scheduler is None and workers == 1:
        begin()
        for seed in todo:
            try:
                row = run_seed(options, seed)
            except Exception as error:  # noqa: BLE001 - a failed run is reported, the others go on
                failed.append((seed, f"{type(error).__name__}: {error}"))
            else:
                finish(row)
    else:
        from distributed import as_completed  # the optional Dask cluster, as robotherd.study.cluster's

        digest = hashlib.sha256(json.dumps(settings).encode()).hexdigest()[:16]  # the policy's digest is in it
        with dask_client(scheduler, workers) as client:
            begin()
            futures = {client.submit(run_seed, options, seed, key=f"robotherd-run-{digest}-{seed}"): seed
                       for seed in todo}
            for future in as_completed(list(futures)):
                seed = futures.pop(future)
                try:
                    row = future.result()
                except Exception as error:  # noqa: BLE001 - as above
                    failed.append((seed, f"{type(error).__name__}: {error}"))
                else:
                    finish(row)
                future.release()
    summary = None
    if rows:
        if not failed:
            _sort_by_seed(runs_path)
            rows, _ = read_runs(runs_path)
        summary = _write_results(out, rows, title)
    return CampaignOutcome(out, rows, len(todo) - len(failed), len(seeds) - len(todo), failed, summary,
                           time.monotonic() - start)
