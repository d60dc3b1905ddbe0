"""robotherd: herd a robot swarm to a target distribution with a learned leader.

Importing the package registers the Gymnasium environments ``robotherd/Herding-v0`` and the goal-based
``robotherd/HerdingGoal-v0``. Started as a program
(``python -m robotherd.NAME``), it first takes SIGINT and SIGTERM (:func:`robotherd.cli.catch_interrupts`), so
an interrupt during the imports ends the program with one line instead of a traceback.
"""

import sys

if sys.argv[:1] == ["-m"] and "-m" in sys.orig_argv[1:-1]:  # runpy is locating the module of "-m"
    _module = sys.orig_argv[sys.orig_argv.index("-m", 1) + 1]
    if _module.startswith("robotherd."):
        from robotherd import cli

        cli.catch_interrupts(f"python -m {_module}")

import gymnasium  # noqa: E402 - after the interrupt handlers

__version__ = "0.1.0"
__all__ = ["ENV_ID", "GOAL_ENV_ID", "__version__"]

ENV_ID = "robotherd/Herding-v0"
GOAL_ENV_ID = "robotherd/HerdingGoal-v0"

for _id, _entry in ((ENV_ID, "robotherd.env:HerdingEnv"), (GOAL_ENV_ID, "robotherd.env:HerdingGoalEnv")):
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=_entry, max_episode_steps=5000)
