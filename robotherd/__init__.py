"""robotherd: herd a robot swarm to a target distribution with a learned leader.

The public API: :func:`load_policy` (a shipped policy by name, or a policy file), :class:`Policy` and
:func:`save_policy`, :class:`HerdingTask` (the herding problem: graph, N, beta, D, target, terminal rule) and
:func:`grid` (the grid graph), and the Gymnasium ids :data:`ENV_ID` and :data:`GOAL_ENV_ID`. The layers below
(:mod:`robotherd.chain`, :mod:`robotherd.learning`, :mod:`robotherd.judge`, :mod:`robotherd.testbed`,
:mod:`robotherd.study`) hold the rest.

Importing the package registers the Gymnasium environments ``robotherd/Herding-v0`` (with its native vector env,
``gym.make_vec(..., vectorization_mode="vector_entry_point")``: :mod:`robotherd.vector_env`) and the goal-based
``robotherd/HerdingGoal-v0``. Started as a program
(``python -m robotherd.NAME``), it first takes SIGINT and SIGTERM (:func:`robotherd.cli.catch_interrupts`), so
an interrupt during the imports ends the program with one line instead of a traceback, and registers no
environment: no command makes one, and importing Gymnasium took 0.02-0.04 s of CPU of every command's start-up.
"""

import sys

_program = None  # the robotherd module started as a program (python -m robotherd.NAME), if any
if sys.argv[:1] == ["-m"] and "-m" in sys.orig_argv[1:-1]:  # runpy is locating the module of "-m"
    _module = sys.orig_argv[sys.orig_argv.index("-m", 1) + 1]
    if _module.startswith("robotherd."):
        from robotherd import cli

        cli.catch_interrupts(f"python -m {_module}")
        _program = _module

from robotherd._version import __version__  # noqa: E402 - after the interrupt handlers
from robotherd.chain.graph import Graph, grid  # noqa: E402
from robotherd.chain.task import HerdingTask  # noqa: E402
from robotherd.learning.policy import Policy, load_policy, save_policy  # noqa: E402

__all__ = ["ENV_ID", "GOAL_ENV_ID", "Graph", "HerdingTask", "Policy", "__version__", "grid", "load_policy",
           "save_policy"]

ENV_ID = "robotherd/Herding-v0"
GOAL_ENV_ID = "robotherd/HerdingGoal-v0"

if _program is None:
    import gymnasium

    for _id, _entry, _vector in ((ENV_ID, "robotherd.env:HerdingEnv", "robotherd.vector_env:HerdingVectorEnv"),
                                 (GOAL_ENV_ID, "robotherd.env:HerdingGoalEnv", None)):
        if _id not in gymnasium.registry:
            gymnasium.register(id=_id, entry_point=_entry, vector_entry_point=_vector, max_episode_steps=5000)
