"""Mutation testing of the core modules with cosmic-ray, on a copy of the sources (nothing is written to the repository).

    pip install cosmic-ray            # a development tool, not in the test extra (it pulls sqlalchemy, aiohttp, ...)
    python scripts/mutation.py [--sample K] [--work DIR] [MODULE ...]

Why cosmic-ray and not mutmut: mutmut 3 leaves decorated functions alone, which here is every ``@numba.njit``
kernel (the samplers, the swarm step, the barrier's QP numbers, the TD update); cosmic-ray rewrites the module's
file, so a mutated kernel is recompiled like any edit. Each module is mutated with the mutmut-like operators of
``EXCLUDED`` left out, in the functions of ``MODULES`` only, a random sample of mutants each (seed 0, ``--sample``;
every mutant costs a numba compile and a run of the module's tests), and tested with its own tests, stopping at the
first failure. Prints per module: mutants in scope, sampled, killed (a failing test or a timeout), survived, and each
survivor's operator and line.

Every test run, the unmutated baseline's included, has a numba cache of its own (``--test-mutant``: a fresh
``NUMBA_CACHE_DIR``, removed after the run). With one cache for all, a kernel of another file that inlines or calls
the mutated one (the trainer's kernel inlines the samplers) was loaded from the cache as compiled before the
mutation (numba checks only the stamp of the kernel's own file), so the mutant never ran there. Each run therefore
compiles every kernel its tests call; a module's timeout is at least three times its baseline's run (a mutant that
times out counts as killed).
"""

from __future__ import annotations

import argparse
import os
import random
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

MODULES = {  # module under robotherd/: (its tests, the functions mutated, least timeout of a test run in s, mutants)
    "chain/sampling": ("tests/test_sampling.py tests/test_swarm.py", "_binomial_btrs binomial _stirling_tail "
                       "_binomial_inversion tabulated_binomial binomial_table _cdf_rows", 60, 30),
    "chain/swarm": ("tests/test_swarm.py", "repel step_inplace step_batch_inplace mean_field_step_inplace "
                    "mean_field_step", 30, 25),
    "chain/task": ("tests/test_task.py", "level counts_terminal squared_error differences levels terminal_rows "
                   "fractions mse reward kernel_target_counts _whole_counts check_fractions", 30, 25),
    "testbed/barriers": ("tests/test_barriers.py", "_qp_numbers _objective_matrix filter _solve_osqp", 30, 40),
    "testbed/supervisor": ("tests/test_supervisor.py", "counts _repel run", 60, 15),
    "learning/tabular/kernels": ("tests/test_tabular.py", "_td_update _row_max _td_step _choose", 60, 25),
}
EXCLUDED = [  # keep + <-> -, * <-> /, < <-> <=, > <-> >=, == <-> !=, -x -> +x, numbers, not, True/False, and/or,
    # break/continue, empty loops; removing a decorator (@numba.njit, a cache) changes no result
    r"core/ReplaceBinaryOperator_.*_(Mod|Pow|RShift|LShift|BitOr|BitAnd|BitXor|FloorDiv)$",
    r"core/ReplaceBinaryOperator_(Add_Mul|Add_Div|Sub_Mul|Sub_Div|Mul_Add|Mul_Sub|Div_Add|Div_Sub)$",
    r"core/ReplaceBinaryOperator_(Mod|Pow|BitOr|BitAnd|BitXor|RShift|LShift)_.*",
    r"core/ReplaceComparisonOperator_.*_(Is|IsNot|In|NotIn)$",
    r"core/ReplaceComparisonOperator_(Lt_(Eq|NotEq|Gt|GtE)|LtE_(Eq|NotEq|Gt|GtE)|Gt_(Eq|NotEq|Lt|LtE)"
    r"|GtE_(Eq|NotEq|Lt|LtE)|Eq_(Lt|LtE|Gt|GtE)|NotEq_(Lt|LtE|Gt|GtE))$",
    r"core/ReplaceUnaryOperator_(USub_Invert|USub_Not|Delete_.*|UAdd_.*|Not_.*|Invert_.*)$",
    r"core/RemoveDecorator",
    r"core/ExceptionReplacer",
]


def test_command(module: str) -> list[str]:
    """The command that tests one mutant of ``module``: its tests, through :func:`test_mutant`."""
    return [sys.executable, str(Path(__file__).resolve()), "--test-mutant", *MODULES[module][0].split()]


def test_mutant(tests: list[str]) -> int:
    """Run ``pytest -x -q`` on ``tests`` with an empty ``NUMBA_CACHE_DIR`` of their own (module docstring);
    returns pytest's exit status."""
    with tempfile.TemporaryDirectory(prefix="robotherd-mutant-numba-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        return subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                              env=env, check=False).returncode


def config(module: str, timeout: float) -> str:
    excluded = ",\n".join(f"  {e!r}" for e in EXCLUDED)
    return (f'[cosmic-ray]\nmodule-path = "robotherd/{module}.py"\ntimeout = {float(timeout)}\nexcluded-modules = []\n'
            f'test-command = "{shlex.join(test_command(module))}"\n\n'
            f'[cosmic-ray.distributor]\nname = "local"\n\n'
            f'[cosmic-ray.filters.operators-filter]\nexclude-operators = [\n{excluded}\n]\n')


def sample(session: Path, k: int, functions: set[str]) -> tuple[int, int]:
    """Mark every pending mutant outside ``functions`` or outside a random sample of ``k`` as skipped."""
    from cosmic_ray.work_db import use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    with use_db(str(session)) as db:
        pending = list(db.pending_work_items)
        keep = [i for i in pending if all(m.definition_name in functions for m in i.mutations)]
        random.Random(0).shuffle(keep)
        chosen = {i.job_id for i in keep[:k]}
        for item in pending:
            if item.job_id not in chosen:
                db.set_result(item.job_id, WorkResult(output="not sampled", worker_outcome=WorkerOutcome.SKIPPED))
    return len(keep), len(chosen)


def summary(session: Path) -> tuple[int, int, list[str]]:
    """(killed, survived, survivors as 'operator line') of a finished session."""
    from cosmic_ray.work_db import use_db
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome

    killed, survivors = 0, []
    with use_db(str(session)) as db:
        for item, result in db.completed_work_items:
            if result.worker_outcome == WorkerOutcome.SKIPPED:
                continue
            if result.worker_outcome == WorkerOutcome.NORMAL and result.test_outcome == TestOutcome.SURVIVED:
                survivors += [f"{m.operator_name} line {m.start_pos[0]}" for m in item.mutations]
            else:
                killed += 1
    return killed, len(survivors), survivors


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("modules", nargs="*", metavar="MODULE",  # no choices=: Python 3.11 checks [] against them
                   help=f"modules to mutate (default: all of {', '.join(MODULES)})")
    p.add_argument("--sample", type=int, metavar="K", help="mutants sampled per module (default: MODULES' own)")
    p.add_argument("--work", type=Path, help="working folder (default: a new temporary one, kept for the reports)")
    p.add_argument("--test-mutant", nargs="+", metavar="TEST", help="what cosmic-ray runs per mutant: these tests "
                   "with a fresh numba cache (module docstring)")
    args = p.parse_args()
    if args.test_mutant:
        return test_mutant(args.test_mutant)
    unknown = [m for m in args.modules if m not in MODULES]
    if unknown:
        p.error(f"unknown module {unknown[0]!r}; choose among {', '.join(MODULES)}")
    modules = args.modules or list(MODULES)
    if shutil.which("cosmic-ray") is None:
        print("mutation: cosmic-ray is not installed (pip install cosmic-ray)", file=sys.stderr)
        return 2
    work = args.work or Path(tempfile.mkdtemp(prefix="robotherd-mutation-"))
    for name in ("robotherd", "tests"):
        shutil.copytree(ROOT / name, work / name, dirs_exist_ok=True, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy2(ROOT / "pyproject.toml", work / "pyproject.toml")
    env = dict(os.environ, PYTHONPATH=str(work))
    for module in modules:
        name = module.replace("/", ".")
        toml, session = work / f"{name}.toml", work / f"{name}.sqlite"
        start = time.perf_counter()
        baseline = subprocess.run(["nice", "-n", "15", *test_command(module)], cwd=work, env=env, check=False,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if baseline.returncode != 0:
            print(f"mutation: the unmutated tests of {module} fail ({' '.join(test_command(module))} in {work})",
                  file=sys.stderr)
            return 1
        toml.write_text(config(module, max(MODULES[module][2], 3 * (time.perf_counter() - start))))
        session.unlink(missing_ok=True)
        for command in (["cosmic-ray", "init", toml, session], ["cr-filter-operators", session, toml]):
            subprocess.run([str(c) for c in command], cwd=work, env=env, check=True)
        in_scope, sampled = sample(session, args.sample or MODULES[module][3], set(MODULES[module][1].split()))
        subprocess.run(["nice", "-n", "15", "cosmic-ray", "exec", str(toml), str(session)], cwd=work, env=env,
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        killed, survived, survivors = summary(session)
        print(f"{module}: {in_scope} mutants in scope, {sampled} sampled, {killed} killed, {survived} survived")
        for line in survivors:
            print(f"    survived: {line}")
    print(f"sessions and configs in {work} (cr-report --show-diff SESSION shows each mutant)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
