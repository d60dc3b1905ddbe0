"""Wall time and jobs per minute of a sweep preset from scratch (default fig5, the issue's benchmark).

    python benchmarks/bench_sweep.py [PRESET] [--workers N] [--set KEY=VALUES ...]

Runs ``python -m robotherd.sweep PRESET`` into a fresh temporary folder (so every job runs: cluster start,
numba cache load, training, tests, files, figure) and prints the command's wall time, jobs per minute, and how
much of the time the jobs themselves spent training and testing (summed over workers, from the CSV).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("preset", nargs="?", default="fig5")
    parser.add_argument("--workers", type=int)
    parser.add_argument("--set", action="append", default=[])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as out:
        command = [sys.executable, "-m", "robotherd.sweep", args.preset, "--out", out, "--quiet"]
        command += [x for s in args.set for x in ("--set", s)]
        if args.workers:
            command += ["--workers", str(args.workers)]
        start = time.perf_counter()
        subprocess.run(command, check=True)
        wall = time.perf_counter() - start
        with open(os.path.join(out, f"{args.preset}.csv"), newline="") as handle:
            rows = list(csv.DictReader(handle))
    jobs = {r["job"]: float(r["train_seconds"]) for r in rows}
    train = sum(jobs.values())
    test = sum(float(r["eval_seconds"]) for r in rows)
    steps = sum(int(r["train_steps"]) for r in {r["job"]: r for r in rows}.values())
    print(f"{args.preset}: {len(jobs)} jobs, {len(rows)} rows in {wall:.1f} s wall = "
          f"{60 * len(jobs) / wall:.1f} jobs/min on {os.cpu_count()} CPUs; inside the jobs: training {train:.1f} s ({steps / 1e6:.0f} M steps), "
          f"tests {test:.1f} s (summed over workers)")
    print(json.dumps({"preset": args.preset, "jobs": len(jobs), "rows": len(rows), "wall_s": round(wall, 2),
                      "jobs_per_minute": round(60 * len(jobs) / wall, 1), "train_s": round(train, 2),
                      "test_s": round(test, 2), "train_steps": steps}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
