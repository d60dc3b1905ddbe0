"""Start-up of the commands as whole processes: warm (numba's cache filled), and with ``--cold`` the first run after
an install (an empty cache: every kernel compiled).

Run: ``.venv/bin/python benchmarks/bench_startup.py [--repeats 3] [--cold] [--commands train,evaluate,...]``
(one core; warm about a minute, ``--cold`` a minute or two more per command on a quiet machine).

Each command is the README's example, kept short (:data:`COMMANDS`). For each it prints the median over the warm
runs of the process's wall time and CPU time (user + system, ``resource.getrusage`` of the child: the steadier
figure on a shared machine), and with ``--cold`` the one cold run's figures first. A cold run has a fresh
``NUMBA_CACHE_DIR`` (a temporary folder), and the warm runs then use that folder too; without ``--cold`` the warm
runs use the usual cache beside the sources, filled by one untimed run. The runs write Python's bytecode cache as
an installed wheel has it (``PYTHONDONTWRITEBYTECODE`` is dropped from their environment: with it every run
compiled robotherd's sources again, 0.1 s). For the experiment it also prints its run loop's wall time
(``--json``'s ``wall_time``: from the first iteration to the last) and the ratio of the whole process to it.

First of all it prints the same figures for the *floor* (:data:`FLOOR`): a process that imports numpy and numba
and calls one cached kernel, the least any of these commands can take (numba's first call of a cached kernel
loads its compiler's registries, scipy.linalg among them, whatever the kernel); with the experiment, also for the
*library floor* (:data:`LIBRARY_FLOOR`: numpy, MuJoCo and OSQP imported, no numba), and after the experiment the
least its process / loop ratio could be with those libraries, ``(library floor + run loop) / run loop``: the loop
steps MuJoCo and OSQP, so their import cannot overlap it, whatever else the process does or leaves out.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

FLOOR = ("import numba\n\n\n@numba.njit(cache=True)\ndef one(x):\n    return x + 1\n\n\n"
         "one(1)\n")
"""The floor's program: numpy and numba imported, one cached kernel called."""
LIBRARY_FLOOR = "import numpy\nimport mujoco\nimport osqp\n"
"""The experiment's libraries imported, numpy and the two its run loop steps, MuJoCo and OSQP, and nothing else."""
COMMANDS = {
    "train": ["robotherd.train", "--algo", "sarsa", "--agents", "100", "--D", "20", "--episodes", "5000", "--out",
              "{tmp}/paper.npz", "--quiet"],
    "evaluate": ["robotherd.evaluate", "--policy", "sarsa"],
    "optimal": ["robotherd.optimal", "--agents", "10", "--beta", "0.1", "--exact", "--quiet"],
    "experiment": ["robotherd.experiment", "--policy", "sarsa", "--no-video", "--json"],
}
"""The paper's training run (5000 episodes), 1000 evaluation runs of the shipped sarsa policy, the 10-robot optimum
and the 10-robot experiment without video."""


def timed(args: list[str], env: dict) -> tuple[float, float, str]:
    """``(wall s, CPU s of the child, stdout)`` of one run of ``python ARGS``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode not in (0, 1):  # 1: the experiment did not reach its target (it does, with sarsa)
        raise SystemExit(f"python {' '.join(args)} failed ({done.returncode}):\n{done.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, done.stdout


def loop_wall(stdout: str) -> float | None:
    """The experiment's run loop (``wall_time`` of its JSON line), or None for the other commands."""
    lines = stdout.strip().splitlines()
    if not lines or not lines[-1].startswith("{"):
        return None
    return float(json.loads(lines[-1])["wall_time"])


def line(label: str, runs: list[tuple[float, float, str]]) -> str:
    wall = statistics.median(r[0] for r in runs)
    cpu = statistics.median(r[1] for r in runs)
    text = f"  {label:5s} wall {wall:6.2f} s, CPU {cpu:6.2f} s"
    loops = [loop_wall(r[2]) for r in runs]
    if loops[0] is not None:
        loop = statistics.median(loops)
        text += f"; run loop {loop:.2f} s wall, process / loop {wall / loop:.2f}"
    return text + ("" if len(runs) == 1 else f" (median of {len(runs)})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="warm runs per command; medians are printed")
    parser.add_argument("--cold", action="store_true", help="first one run with an empty numba cache")
    parser.add_argument("--commands", default=",".join(COMMANDS), help=f"of {', '.join(COMMANDS)}")
    args = parser.parse_args()
    names = args.commands.split(",")
    unknown = sorted(set(names) - set(COMMANDS))
    if unknown:
        parser.error(f"unknown command {unknown[0]!r}; choose among {', '.join(COMMANDS)}")
    load = os.getloadavg()[0]
    print(f"load average {load:.1f} on {os.cpu_count()} CPUs at the start")
    with tempfile.TemporaryDirectory(prefix="robotherd-startup-") as tmp:
        env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONDONTWRITEBYTECODE")}
        if args.cold:
            env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba-cache")
        floors = {"floor": FLOOR} | ({"library floor": LIBRARY_FLOOR} if "experiment" in names else {})
        programs = {name: Path(tmp) / f"{name.replace(' ', '_')}.py" for name in floors}
        for name, path in programs.items():
            path.write_text(floors[name])
        warm_of = {}
        for name in [*floors, *names]:
            command = [str(programs[name])] if name in floors else ["-m", *(a.format(tmp=tmp) for a in COMMANDS[name])]
            print(f"{name}: python {' '.join(command)}")
            first = timed(command, env)  # cold with --cold; else it makes sure the cache is filled
            if args.cold:
                print(line("cold", [first]))
            warm = [timed(command, env) for _ in range(args.repeats)]
            print(line("warm", warm))
            if name == "experiment":
                library = statistics.median(r[0] for r in warm_of["library floor"])
                loop = statistics.median(loop_wall(r[2]) for r in warm)
                print(f"  least process / loop with its libraries: ({library:.2f} + {loop:.2f}) / {loop:.2f} = "
                      f"{(library + loop) / loop:.2f}")
            warm_of[name] = warm
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
