"""Seeded testbed experiments in a row: robots not arrived, collisions, boundary violations, closest centres.

Run: ``.venv/bin/python benchmarks/seeded_runs.py --policy sarsa --seeds 200 --out renders/runs-sarsa.jsonl``
(``--grid``, ``--robots``, ``--arena`` as in ``robotherd.experiment``; no video).

Each finished run appends one JSON line ``{seed, reached, iterations, not_arrived, collisions,
boundary_violations, qp_failures, count_mismatches, min_distance, sim_time, wall_time}`` to ``--out`` and is
flushed at once, so an interrupted batch keeps what it completed and a rerun with the same ``--out`` skips the
seeds already there. At the end it prints the totals over every line of the file.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from robotherd import cli
from robotherd.experiment import build_supervisor, experiment_arguments


def _parser() -> argparse.ArgumentParser:
    parser = cli.ArgumentParser(prog="benchmarks/seeded_runs.py", description=__doc__.split("\n\n")[0])
    experiment_arguments(parser)
    parser.add_argument("--seeds", type=cli.positive_int, default=200,
                        help="run seeds FIRST_SEED .. FIRST_SEED + SEEDS - 1")
    parser.add_argument("--first-seed", type=cli.non_negative_int, default=0,
                        help="the first seed (to split a batch, or to rerun one seed: --first-seed S --seeds 1)")
    parser.add_argument("--out", type=Path, required=True, help="JSON-lines file the runs are appended to")
    return parser


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    done = set()
    if args.out.exists():
        done = {json.loads(line)["seed"] for line in args.out.read_text().splitlines() if line.strip()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("a") as out:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            if seed in done:
                continue
            args.seed = seed
            supervisor = build_supervisor(args)
            start = time.perf_counter()
            result = supervisor.run()
            row = {"seed": seed, "reached": result.reached, "iterations": result.iterations,
                   "not_arrived": result.not_arrived, "collisions": result.total("collisions"),
                   "boundary_violations": result.total("boundary_violations"),
                   "qp_failures": result.total("qp_failures"), "count_mismatches": result.mismatches,
                   "min_distance": result.min_distance, "sim_time": result.sim_time,
                   "wall_time": round(time.perf_counter() - start, 3)}
            out.write(json.dumps(row) + "\n")
            out.flush()
    rows = [json.loads(line) for line in args.out.read_text().splitlines() if line.strip()]
    distances = [r["min_distance"] for r in rows if r["min_distance"] is not None]
    print(f"{len(rows)} runs: {sum(r['reached'] for r in rows)} reached the target; "
          f"{sum(r['not_arrived'] for r in rows)} robots not arrived "
          f"(in {sum(r['not_arrived'] > 0 for r in rows)} runs), {sum(r['collisions'] for r in rows)} collisions, "
          f"{sum(r['boundary_violations'] for r in rows)} boundary violations, "
          f"{sum(r['qp_failures'] for r in rows)} QP fallbacks, {sum(r['count_mismatches'] for r in rows)} count "
          f"mismatches; closest centres {min(distances):.4f} m (median of the runs' minima "
          f"{sorted(distances)[len(distances) // 2]:.4f} m); median wall time per run "
          f"{sorted(r['wall_time'] for r in rows)[len(rows) // 2]:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main, "benchmarks/seeded_runs.py"))
