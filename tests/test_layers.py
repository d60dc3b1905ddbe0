"""The package's layers (design.md, Layout): imports run downwards only, with no cycle and no import hidden in a
function body, except the documented lazy imports below."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "robotherd"

RANKS = {"chain": 0, "learning": 1, "judge": 2, "testbed": 2, "robotarium": 2, "study": 3}
"""Layer of each subpackage; the top-level modules (the commands and env) are above them all."""
SHARED = {"robotherd.cli", "robotherd.files", "robotherd._version"}
"""Helpers every layer may import; they import nothing else of robotherd."""
TOP = 4

LAZY_THIRD_PARTY = {
    "matplotlib": "plots only, and it takes a second to import",
    "PIL": "frames and figures only",
    "imageio": "video only",
    "imageio_ffmpeg": "video only",
    "mujoco": "the renderer, only where a video is made",
    "scipy": "scipy.stats takes a second to import; only the binomial tables use it",
    "tqdm": "progress bars only on long work",
    "qpsolvers": "the barrier QP's reference solvers only; it imports every installed backend (jax: seconds)",
    "distributed": "the optional Dask cluster",
    "dask": "the optional Dask cluster",
    "logging": "the Dask cluster's log levels",
    "asyncio": "the Dask scheduler's check only (the experiment and the sweep start without it)",
    "numpy": "robotherd.files: the commands import it before their signal handlers are armed",
    "numba": "robotherd.cli's compile notice: cli is imported before the signal handlers are armed",
    "jax": "the optional extra 'neural'",
    "optax": "the optional extra 'neural'",
    "equinox": "the optional extra 'neural'",
}
"""Third-party packages a function body may import, and why."""
LAZY_OWN = {
    ("robotherd.experiment", "robotherd.testbed.supervisor"):
        "MuJoCo binds its GL backend when it is imported; the command picks the backend from its flags first",
    ("robotherd.study.trial", "robotherd.testbed.supervisor"):
        "the same: the experiment command checks its options with study.trial before it picks the GL backend",
    ("robotherd.train", "robotherd.learning.neural.train"):
        "it imports jax and optax, the optional extra 'neural', which the tabular training does not need",
    ("robotherd.evaluate", "robotherd.learning.neural.rollouts"):
        "it imports jax, the optional extra 'neural', which only the runs of a network whose table does not fit need",
    ("robotherd.train", "robotherd.judge.optimum"):
        "it imports scipy.sparse, which only --plot's line of the optimum needs (a training run's start-up must not)",
}
"""Imports of robotherd modules inside a function body: (importer, imported) -> why."""


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


MODULES = _modules()


def _resolve(node: ast.ImportFrom | ast.Import, name: str) -> list[str]:
    """The robotherd modules one import statement names."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] == "robotherd"]
    if node.module is None or node.module.split(".")[0] != "robotherd" or node.level:
        return []
    out = []
    for alias in node.names:
        sub = f"{node.module}.{alias.name}"
        out.append(sub if sub in MODULES else node.module)
    return out


def _imports(name: str) -> tuple[set[str], list[tuple[str, int]]]:
    """(robotherd modules imported at module level, [(module imported in a function body, line)])."""
    tree = ast.parse(MODULES[name].read_text())
    top, nested = set(), []

    def walk(node, in_function):
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                targets = _resolve(child, name)
                if in_function:
                    if targets:
                        nested.extend((t, child.lineno) for t in targets)
                    else:
                        roots = ([a.name for a in child.names] if isinstance(child, ast.Import)
                                 else [child.module or ""])
                        nested.extend((r, child.lineno) for r in roots)
                else:
                    top.update(targets)
            walk(child, inside)

    walk(tree, False)
    return top - {name}, nested


GRAPH = {name: _imports(name)[0] for name in MODULES}


def rank(name: str) -> int | None:
    parts = name.split(".")
    if name in SHARED:
        return None
    if name == "robotherd" or len(parts) == 2:
        return TOP
    return RANKS[parts[1]]


@pytest.mark.parametrize("name", sorted(MODULES))
def test_imports_run_downwards(name):
    mine = rank(name)
    for imported in GRAPH[name]:
        theirs = rank(imported)
        if name in SHARED:
            assert imported in SHARED, f"{name} is shared and must not import {imported}"
        elif theirs is not None and imported != "robotherd":
            same_layer = theirs == mine
            assert theirs < mine or same_layer and mine != TOP or name == "robotherd", \
                f"{name} (layer {mine}) imports {imported} (layer {theirs}): imports run downwards only"


def test_no_import_cycle():
    done, path = set(), []

    def visit(name):
        if name in path:
            cycle = path[path.index(name):] + [name]
            pytest.fail("import cycle: " + " -> ".join(cycle))
        if name in done:
            return
        path.append(name)
        for imported in sorted(GRAPH[name]):
            if imported in MODULES and imported != "robotherd":
                visit(imported)
        path.pop()
        done.add(name)

    for name in sorted(MODULES):
        visit(name)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_import_hides_in_a_function(name):
    for imported, line in _imports(name)[1]:
        if imported.split(".")[0] == "robotherd":
            assert (name, imported) in LAZY_OWN, f"{name}:{line} imports {imported} inside a function"
        else:
            assert imported.split(".")[0] in LAZY_THIRD_PARTY, \
                f"{name}:{line} imports {imported} inside a function; import it at the top or document why not"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_module_is_over_about_600_lines(name):
    lines = len(MODULES[name].read_text().splitlines())
    assert lines <= 650, f"{name} has {lines} lines; split it by concern"
