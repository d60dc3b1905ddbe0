"""Shared pieces of the command-line programs: one-line errors with exit code 2, value parsers, progress bars.

Every program builds its parser with :class:`ArgumentParser` and runs its ``main`` through :func:`run`, so a bad
option value or a ``ValueError`` from the library ends as one line ``prog: error: message`` on stderr and exit
status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from tqdm import tqdm

__all__ = ["ArgumentParser", "fraction_list", "grid_shape", "non_negative_int", "positive_float", "positive_int", "probability",
           "progress", "run"]


class ArgumentParser(argparse.ArgumentParser):
    """An ``argparse.ArgumentParser`` whose errors are one line and exit status 2 (no usage dump)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", argparse.ArgumentDefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D401 - argparse's hook
        self.exit(2, f"{self.prog}: error: {message}\n")


def run(main: Callable[[Sequence[str] | None], int | None], prog: str, argv: Sequence[str] | None = None) -> int:
    """Call ``main(argv)``; a ``ValueError`` becomes ``prog: error: message`` on stderr and exit status 2."""
    try:
        return int(main(argv) or 0)
    except ValueError as error:
        message = str(error).splitlines()[0] if str(error) else type(error).__name__
        print(f"{prog}: error: {message}", file=sys.stderr)
        return 2


def progress(total: int | None = None, unit: str = "it", desc: str | None = None, disable: bool = False,
             initial: int = 0) -> tqdm:
    """A progress bar on stderr (tqdm): redrawn twice a second on a terminal, every 5 s into a log file."""
    live = sys.stderr.isatty()
    return tqdm(total=total, unit=f" {unit}", desc=desc, disable=disable, initial=initial, file=sys.stderr,
                mininterval=0.5 if live else 5.0, dynamic_ncols=live, leave=True)


def _number(text: str, kind, what: str):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    return value


def positive_int(text: str) -> int:
    value = _number(text, int, "an integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer >= 1")
    return value


def non_negative_int(text: str) -> int:
    value = _number(text, int, "an integer")
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer >= 0")
    return value


def positive_float(text: str) -> float:
    value = _number(text, float, "a number")
    if not (value > 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return value


def probability(text: str) -> float:
    value = _number(text, float, "a number")
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be a number in [0, 1]")
    return value


def grid_shape(text: str) -> tuple[int, int]:
    """``"2x3"`` -> ``(2, 3)`` (the graph checks the sizes)."""
    try:
        rows, cols = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not ROWSxCOLS, e.g. 2x2") from None
    return rows, cols


def fraction_list(text: str) -> list[float]:
    """``"0.4,0.1,0.1,0.4"`` -> ``[0.4, 0.1, 0.1, 0.4]`` (the library checks length and sum)."""
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None
