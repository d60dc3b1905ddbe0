"""Shared pieces of the command-line programs: errors, exit statuses, interrupts, value parsers, progress bars.

Every program builds its parser with :class:`ArgumentParser` and runs its ``main`` through :func:`run`. Exit
statuses, the same for every program (a program may add its own between 1 and 63, e.g. "target not reached"):

====  ====================================================================================================
0     done
2     bad input: one line ``prog: error: message`` (a bad option value, a ``ValueError`` from the library, an
      output path that cannot be written, a problem over a resource limit), checked before the work
70    internal error: a bug, with its traceback
74    an output could not be written after the work; the line says where the work was kept
129   hung up (SIGHUP: the terminal closed), 130 interrupted by SIGINT (Ctrl-C), 143 by SIGTERM: one line, no
      traceback, no partial file left
====  ====================================================================================================

A closed standard output (``| head -1``) does not stop the work: the first write that meets the broken pipe
sends the rest of the output to ``/dev/null`` (:class:`_PipeGuard`), the program finishes its files and exits with
the status of its work, saying nothing more.

Interrupts are caught from the very start: importing the package as a program (``python -m robotherd.NAME``)
installs :func:`catch_interrupts` before anything heavy is imported. Until :func:`run` starts ``main`` nothing has
been written, so a signal ends the process at once with the one line; inside ``main`` it raises
:class:`Interrupted` (a ``KeyboardInterrupt``), so ``finally`` blocks and :mod:`robotherd.files` clean up, and
:func:`run` reports it even where a library turned it into another exception (MuJoCo's ``import`` turns it into
``ImportError``). Where Python cannot raise (a ``gc`` callback such as Dask's, a ``__del__``: the exception is
"ignored" and the work goes on), :func:`_redeliver` sends the signal to the main thread again, to raise at the next
point that can; what a finalizer raises after a signal (an object it left half-built) is not printed. A second
signal while cleaning up ends the process at once, partial files removed.
Work that must stop at a clean point (a training episode) takes the signals with :func:`deferred_interrupts`.
"""

from __future__ import annotations

import _thread
import argparse
import atexit
import os
import signal
import sys
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, nullcontext
from typing import NoReturn

from robotherd import files

# Nothing heavy at the top: the package imports this module first when run as a program, to take the signals
# before numpy & co. are imported (robotherd.files imports only the standard library at its top).

__all__ = ["EXIT_BUG", "EXIT_WRITE_FAILED", "STRICT_HELP", "ArgumentParser", "HelpFormatter", "Interrupted",
           "as_fractions", "catch_interrupts", "check_counts", "check_task", "count_list", "deferred_interrupts",
           "finish", "fraction_list", "grid_fractions", "grid_shape", "interrupt_status", "non_negative_float",
           "non_negative_int", "positive_float", "positive_int", "probability", "progress", "run"]

EXIT_BUG = 70
EXIT_WRITE_FAILED = 74
SIGNALS = (signal.SIGHUP, signal.SIGINT, signal.SIGTERM)
"""The signals that end a program with one line (:func:`catch_interrupts`): a closed terminal, Ctrl-C, a kill."""


class Interrupted(KeyboardInterrupt):
    """SIGHUP, SIGINT or SIGTERM arrived; ``signum`` says which."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


_received: int | None = None  # the first interrupting signal of this process
_armed = False  # raise Interrupted on a signal (while run() is inside main)
_redelivered = False  # the signal now arriving is _redeliver's, not a second one
_unraisablehook = sys.unraisablehook  # the hook that run() replaced with _redeliver
_prog = "robotherd"


def interrupt_status(signum: int) -> int:
    """The exit status of a process ended by ``signum``: 128 + its number (129 SIGHUP, 130 SIGINT, 143 SIGTERM)."""
    return 128 + signum


def _leave(signum: int, when: str) -> None:
    """Remove the partial files, write the one line and end the process now (no cleanup left to wait for)."""
    files = sys.modules.get("robotherd.files")  # not imported yet: no partial file either
    if files is not None:
        files.remove_partials()
    os.write(2, f"{_prog}: interrupted by {signal.Signals(signum).name}{when}\n".encode())
    os._exit(interrupt_status(signum))


def _at_start_up(signum, frame) -> None:
    _leave(signum, " during start-up")


def _at_exit(signum, frame) -> None:
    _leave(signum, "")


def _raise(signum, frame) -> None:
    global _received, _redelivered
    if _redelivered:
        _redelivered = False
    elif _received is not None:
        _leave(signum, " (a second signal: left without cleaning up)")
    _received = signum
    if _armed:
        raise Interrupted(signum)


def _redeliver(unraisable) -> None:
    """``sys.unraisablehook`` inside :func:`run`: an :class:`Interrupted` that Python had to drop (raised in a
    ``gc`` callback or a ``__del__``) is delivered to the main thread again, silently, by another thread (there
    ``_thread.interrupt_main`` only marks the signal: the main thread handles it at its next point, out of this
    hook). Once a signal has come, any other exception a finalizer raises is the interruption's debris, dropped
    silently: an object the signal struck in its ``__init__`` is left half-built, and its ``__del__`` fails on
    what was never set (llvmlite's ``OutputString`` without its ``_ptr``, when the signal lands in a numba
    compilation). Before a signal, an unraisable exception goes to the hook that was there before."""
    global _redelivered
    if _armed and isinstance(unraisable.exc_value, Interrupted):
        _redelivered = True
        _thread.start_new_thread(_thread.interrupt_main, (unraisable.exc_value.signum,))
    elif _received is None:
        _unraisablehook(unraisable)


def _take(handler) -> dict:
    """Install ``handler`` for :data:`SIGNALS`, except where the signal is ignored (``nohup``, a background job
    of a shell: the convention is to keep ignoring it); returns the handlers replaced."""
    return {sig: signal.signal(sig, handler) for sig in SIGNALS if signal.getsignal(sig) is not signal.SIG_IGN}


def catch_interrupts(prog: str) -> None:
    """From now on :data:`SIGNALS` end this process with one line and status 128 + signal (start-up mode)."""
    global _prog
    _prog = prog
    _take(_at_start_up)


@contextmanager
def deferred_interrupts() -> Iterator[Callable[[], int | None]]:
    """``with deferred_interrupts() as received:`` :data:`SIGNALS` are only recorded; ``received()`` gives the
    signal (or None), for work that stops at its next clean point. A second signal ends the process at once."""
    def record(signum, frame):
        global _received
        if _received is not None:
            _leave(signum, " (a second signal: left without cleaning up)")
        _received = signum

    old = _take(record)
    try:
        yield lambda: _received
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def check_task(prog: str, policy, task, strict: bool) -> None:
    """A one-line warning on stderr when ``policy`` runs on a ``task`` other than its training task
    (:meth:`robotherd.chain.task.HerdingTask.differences`); with ``strict`` a ``ValueError`` instead (exit status 2)."""
    differences = policy.task.differences(task)
    if differences:
        text = (f"policy {policy.path or policy} runs on another task than it was trained for: "
                f"{'; '.join(differences)}")
        if strict:
            raise ValueError(f"{text} (--strict)")
        print(f"{prog}: warning: {text} (--strict makes this an error)", file=sys.stderr)


STRICT_HELP = "refuse (exit status 2) a task other than the policy's training task, instead of a warning"


def _first_line(error: BaseException) -> str:
    return str(error).splitlines()[0] if str(error) else type(error).__name__


COMPILE_NOTICE = ("compiling robotherd's numba kernels for this machine: once, cached for the next runs "
                  "(up to a minute; scripts/setup.sh does it at set-up)")
"""The line a program prints on stderr (after ``prog: ``) when it compiles its first kernel."""
_compile_noticed = False


@contextmanager
def _noticing_compiles() -> Iterator[None]:
    """Within it, the first numba compilation of this process prints :data:`COMPILE_NOTICE` on stderr, so that a
    first run's minute is not silence (numba compiles only what its cache lacks: a warm run prints nothing)."""
    from numba.core import event  # not at the top: cli is imported before the signal handlers are armed

    class Notice(event.Listener):
        def on_start(self, _event):
            global _compile_noticed
            if not _compile_noticed:
                _compile_noticed = True
                print(f"{_prog}: {COMPILE_NOTICE}", file=sys.stderr, flush=True)

        def on_end(self, _event):
            pass

    with event.install_listener("numba:compile", Notice()):
        yield


def run(main: Callable[[Sequence[str] | None], int | None], prog: str, argv: Sequence[str] | None = None) -> int:
    """Call ``main(argv)`` and turn how it ended into an exit status (module docstring) with one line on stderr.

    A numba compilation inside ``main`` prints :data:`COMPILE_NOTICE` once per process (:func:`_noticing_compiles`).

    A ``main`` that reports an interruption itself returns ``interrupt_status(signal)``; otherwise this line is
    ``prog: interrupted by SIGINT``.
    """
    global _prog, _received, _armed, _unraisablehook
    _prog, _received = prog, None
    old = _take(_raise)
    _unraisablehook, sys.unraisablehook = sys.unraisablehook, _redeliver
    status, message = 0, None
    stdout, sys.stdout = sys.stdout, _PipeGuard(sys.stdout)
    try:
        _armed = True
        with _noticing_compiles():
            status = int(main(argv) or 0)
    except BaseException as error:  # noqa: BLE001 - every way out gets its status and one line
        _armed = False
        if _received is None:
            status, message = _status_of(error, prog)
    finally:
        _armed = False  # from here a signal is only recorded
        sys.stdout.flush()  # a pipe closed early breaks here, in the guard, rather than at the interpreter's exit
        sys.stdout, sys.unraisablehook = stdout, _unraisablehook
        for sig, handler in old.items():  # a program's own handlers stay to the end: it is past its work now
            signal.signal(sig, _at_exit if handler is _at_start_up else handler)
    if _received is not None:  # whatever main or a library made of it, it was an interruption
        files.remove_partials()
        if status != interrupt_status(_received):
            message = f"{prog}: interrupted by {signal.Signals(_received).name}"
        status = interrupt_status(_received)
    if message is not None:
        print(message, file=sys.stderr)
    return status


class _PipeGuard:
    """Standard output that survives its reader going away: the first write or flush that meets a broken pipe
    points the file descriptor at ``/dev/null`` (so the interpreter's last flush is quiet too), and every write
    after it is dropped; everything else is the wrapped stream's."""

    def __init__(self, stream):
        self._stream = stream
        self.broken = False

    def _broke(self) -> None:
        self.broken = True
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self._stream.fileno())
            os.close(devnull)
        except (OSError, ValueError, AttributeError):  # not a real file (a test's capture): dropping is enough
            pass

    def write(self, text: str) -> int:
        if not self.broken:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._broke()
        return len(text)

    def flush(self) -> None:
        if not self.broken:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._broke()

    def __getattr__(self, name):
        return getattr(self._stream, name)


def finish(status: int) -> NoReturn:
    """End the program with ``status``, a signal included to the last moment: ``cli.finish(cli.run(main, PROG))``.

    The interpreter's own shutdown has a window where a Python signal handler never runs (after the ``atexit``
    callbacks it restores the default actions and stops running Python code), so a SIGTERM there ended the
    process without its line. Here the ``atexit`` callbacks run with the handlers in place, then the signals are
    blocked, the streams flushed, and a signal that came in meanwhile still gets its line and status; the process
    then ends at once (``os._exit``), with nothing left that could run after.
    """
    atexit._run_exitfuncs()
    signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken stream: nothing more can be said there
            pass
    pending = sorted(set(signal.sigpending()) & set(SIGNALS))
    if pending and _received is None:
        _leave(pending[0], "")
    os._exit(status)


def _status_of(error: BaseException, prog: str) -> tuple[int, str | None]:
    if isinstance(error, SystemExit):
        code = error.code
        if code is None or isinstance(code, int):
            return int(code or 0), None
        return 1, str(code)
    if isinstance(error, files.WriteFailed):
        return EXIT_WRITE_FAILED, f"{prog}: error: {_first_line(error)}"
    if isinstance(error, ValueError):
        return 2, f"{prog}: error: {_first_line(error)}"
    if isinstance(error, MemoryError):  # a size the checks before the work missed
        return 2, f"{prog}: error: out of memory ({_first_line(error)})"
    if isinstance(error, OSError):
        return EXIT_WRITE_FAILED, f"{prog}: error: {_first_line(error)}"
    if isinstance(error, KeyboardInterrupt):  # a SIGINT that came in before run() took the handlers
        return interrupt_status(signal.SIGINT), f"{prog}: interrupted by SIGINT"
    traceback.print_exception(error)
    return EXIT_BUG, f"{prog}: internal error (a bug; the traceback is above), exit status {EXIT_BUG}"


def progress(total: int | None = None, unit: str = "it", desc: str | None = None, disable: bool = False,
             initial: int = 0, terminal_only: bool = False):
    """A progress bar on stderr (tqdm): redrawn twice a second on a terminal, every 5 s into a log file.

    ``terminal_only``: no bar unless stdout and stderr are both terminals, for work whose lines on stdout are its
    progress already (the bar would only garble a log, or a terminal behind a pipe such as ``| tee``). Print those
    lines with :func:`write_line`.
    """
    from tqdm import tqdm  # progress bars only on long work

    live = sys.stderr.isatty()
    if terminal_only and not (live and sys.stdout.isatty()):
        disable = True
    return tqdm(total=total, unit=f" {unit}", desc=desc, disable=disable, initial=initial, file=sys.stderr,
                mininterval=0.5 if live else 5.0, dynamic_ncols=live, leave=True)


def write_line(text: str) -> None:
    """Print ``text`` and a newline on stdout through any progress bar: the bar is cleared, the line written and
    flushed, then the bar redrawn below it, so that the two never share a line. (With tqdm not imported there is
    no bar, and the line is only printed: a run without one does not import tqdm for its lines.)"""
    bars = sys.modules.get("tqdm")  # imported by progress(), which every bar comes from
    with nullcontext() if bars is None else bars.tqdm.external_write_mode(file=sys.stdout):
        sys.stdout.write(text + "\n")
        sys.stdout.flush()


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Adds ``(default: X)`` to an option's help only where it says something: not for required options, flags,
    options without a default or with an empty one (a repeatable option), or help that already names its default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        empty = action.default is None or action.default is False or (
            isinstance(action.default, (list, tuple)) and not action.default)
        if action.required or empty or "default" in text:
            return text
        return super()._get_help_string(action)


class ArgumentParser(argparse.ArgumentParser):
    """An ``argparse.ArgumentParser`` whose errors are one line and exit status 2 (no usage dump), with
    :class:`HelpFormatter`."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D401 - argparse's hook
        self.exit(2, f"{self.prog}: error: {message}\n")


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


def non_negative_float(text: str) -> float:
    value = _number(text, float, "a number")
    if not (value >= 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number >= 0")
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


def grid_settings(text: str) -> list[tuple[tuple[int, int], int]]:
    """``"3x3:10,4x4:20"`` -> ``[((3, 3), 10), ((4, 4), 20)]``: grids ``RxC`` with a swarm size N each."""
    out = []
    for part in text.split(","):
        shape, sep, n = part.strip().partition(":")
        if not sep:
            raise argparse.ArgumentTypeError(f"{part.strip()!r} is not RxC:N (e.g. 3x3:10)")
        out.append((grid_shape(shape), positive_int(n)))
    return out


def grid_fractions(shape: tuple[int, int], given: dict[str, list[float] | None],
                   paper: dict[str, Sequence[float]]) -> dict[str, list[float]]:
    """The distribution options of a command with ``--grid`` (``{"--initial": values or None, ...}``, None where
    not given): on the 2x2 grid the ``paper`` values of the ones not given; any other grid has no default, so
    each must be given (a ``ValueError`` that says so, rather than the paper's four values meeting M cells)."""
    rows, cols = shape
    missing = [option for option, values in given.items() if values is None]
    if (rows, cols) != (2, 2) and missing:
        raise ValueError(f"--grid {rows}x{cols}: grids other than 2x2 need {' and '.join(given)} ({rows * cols} "
                         f"values each, cells row-major from the top left); give {' and '.join(missing)}")
    return {option: list(paper[option]) if values is None else values for option, values in given.items()}


def as_fractions(values: Sequence[float], n_agents: int, option: str) -> list[float]:
    """``values`` of a distribution option as fractions: as they are when they sum to 1 (+-1e-9), divided by N
    when they are robot counts summing to ``n_agents``; else a ``ValueError`` saying that both are taken."""
    total = sum(values)
    if abs(total - 1) <= 1e-9:
        return list(values)
    if total == n_agents and all(v >= 0 and v == int(v) for v in values):
        return [v / n_agents for v in values]
    text = ",".join(f"{v:g}" for v in values)
    raise ValueError(f"{option} {text} sums to {total:g}: give fractions summing to 1, or robot counts summing to "
                     f"N={n_agents} (python -m robotherd.experiment takes counts)")


def fraction_list(text: str) -> list[float]:
    """``"0.4,0.1,0.1,0.4"`` -> ``[0.4, 0.1, 0.1, 0.4]`` (the library checks length and sum)."""
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None


def count_list(text: str) -> list[int]:
    """``"4,1,1,4"`` -> ``[4, 1, 1, 4]``: robots per cell (:func:`check_counts` checks them against the task)."""
    try:
        return [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of whole numbers") from None


def check_counts(option: str, counts: Sequence[int], n_cells: int, n: int, cells: str, owner: str) -> list[int]:
    """``counts`` (robots per cell, from :func:`count_list`) after checking one count >= 0 for each of the
    ``n_cells`` cells (``cells`` names them, e.g. ``2x2 grid``) and the sum ``n``, the N of ``owner`` (e.g.
    ``policy 'sarsa'``); ValueError naming the option and the value otherwise."""
    text = ",".join(map(str, counts))
    if len(counts) != n_cells or any(c < 0 for c in counts):
        raise ValueError(f"{option} {text}: give {n_cells} robot counts >= 0, one per cell of the {cells}")
    if sum(counts) != n:
        raise ValueError(f"{option} {text} places N={sum(counts)} robots; {owner} is for N={n}")
    return list(counts)
