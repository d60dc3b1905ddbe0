"""Shared command-line pieces: value parsers, one-line errors with exit status 2."""

import argparse
import os
import signal
import subprocess
import sys
import time

import pytest

from robotherd import cli


@pytest.mark.parametrize("parser, text, value", [
    (cli.positive_int, "3", 3), (cli.non_negative_int, "0", 0), (cli.positive_float, "0.5", 0.5),
    (cli.probability, "1", 1.0), (cli.fraction_list, "0.4,0.6", [0.4, 0.6]), (cli.grid_shape, "2x3", (2, 3)),
])
def test_parsers_accept(parser, text, value):
    assert parser(text) == value


@pytest.mark.parametrize("parser, text", [
    (cli.positive_int, "0"), (cli.positive_int, "x"), (cli.non_negative_int, "-1"), (cli.positive_float, "inf"),
    (cli.positive_float, "nan"), (cli.probability, "1.5"), (cli.fraction_list, "a,b"), (cli.grid_shape, "2by2"),
])
def test_parsers_reject_naming_the_value(parser, text):
    with pytest.raises(argparse.ArgumentTypeError, match=repr(text)):
        parser(text)


def test_run_turns_value_errors_into_one_line_and_exit_2(capsys):
    def main(argv):
        raise ValueError("beta is 2; it must be < 0.5\nsecond line")

    assert cli.run(main, "prog", []) == 2
    assert capsys.readouterr().err == "prog: error: beta is 2; it must be < 0.5\n"


def test_parser_errors_exit_2_with_one_line(capsys):
    parser = cli.ArgumentParser(prog="prog")
    parser.add_argument("--n", type=cli.positive_int)
    with pytest.raises(SystemExit) as stop:
        parser.parse_args(["--n", "0"])
    assert stop.value.code == 2
    assert capsys.readouterr().err == "prog: error: argument --n: '0' must be an integer >= 1\n"


def _interrupt_at_import(module, args, sig, imported):
    """Start ``python -m module`` with ``-X importtime`` and send ``sig`` once it has imported ``imported``; return
    the exit status and stderr without the import-time lines."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-X", "importtime", "-m", module, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    for line in proc.stderr:
        if line.rstrip().endswith(f"| {imported}") or line.rstrip().endswith(f"|   {imported}"):
            break
        if line.strip().split("|")[-1].strip() == imported:
            break
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, [line for line in err.splitlines() if not line.startswith("import time:")]


def test_a_signal_during_the_start_up_imports_is_one_line_and_128_plus_the_signal(tmp_path):
    status, err = _interrupt_at_import("robotherd.train", ["--algo", "sarsa", "--out", str(tmp_path / "x.npz")],
                                       signal.SIGINT, "numpy")
    assert (status, err) == (130, ["python -m robotherd.train: interrupted by SIGINT during start-up"])
    assert list(tmp_path.iterdir()) == []


def test_sigterm_while_mujoco_is_imported_is_143_not_an_import_error():
    # MuJoCo's extension modules turn an exception raised inside their initialization into ImportError.
    status, err = _interrupt_at_import("robotherd.experiment", ["--policy", "sarsa", "--no-video"], signal.SIGTERM,
                                       "mujoco._version")
    assert (status, err) == (143, ["python -m robotherd.experiment: interrupted by SIGTERM"])


def test_run_reports_an_interrupt_that_a_library_turned_into_another_error(capsys):
    def main(argv):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        except KeyboardInterrupt:
            raise ImportError("initialization failed") from None

    assert cli.run(main, "prog", []) == 130
    assert capsys.readouterr().err == "prog: interrupted by SIGINT\n"


def test_other_exit_statuses_are_not_an_interruption(capsys):
    def bug(argv):
        raise RuntimeError("a bug")

    assert cli.run(bug, "prog", []) == cli.EXIT_BUG
    err = capsys.readouterr().err
    assert "Traceback" in err and err.splitlines()[-1].startswith("prog: internal error")


def test_help_says_defaults_only_where_they_say_something():
    parser = cli.ArgumentParser(prog="prog")
    parser.add_argument("--needed", required=True, help="required")
    parser.add_argument("--maybe", help="unset (default: the policy's)")
    parser.add_argument("--flag", action="store_true", help="a flag")
    parser.add_argument("--rate", type=float, default=0.0, help="a rate")
    text = parser.format_help()
    assert "None" not in text and "default: False" not in text and "(default: 0.0)" in text
    assert text.count("default") == 2


@pytest.mark.parametrize("module, args, sig, started", [
    ("robotherd.optimal", ["--agents", "60", "--beta", "0.1", "--exact"], signal.SIGINT, "value iteration"),
    ("robotherd.evaluate", ["--policy", "sarsa", "--runs", "50000000"], signal.SIGTERM, "test runs"),
    ("robotherd.evaluate", ["--policy", "sarsa", "--runs", "50000000"], signal.SIGHUP, "test runs"),
])
def test_a_signal_mid_run_is_one_line_and_128_plus_the_signal(module, args, sig, started):
    proc = subprocess.Popen([sys.executable, "-m", module, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    seen = ""
    while started not in seen and proc.poll() is None:  # the progress bar: the work has begun
        seen += proc.stderr.read(1)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig and "Traceback" not in err and out == ""
    last = err.replace("\r", "\n").splitlines()[-1]  # "... during start-up" where a loaded machine is that slow
    assert last.startswith(f"python -m {module}: interrupted by {sig.name}")


def test_a_second_signal_while_stopping_leaves_at_once_without_partial_files(tmp_path):
    script = f"""
import os, signal, time
from robotherd import cli, files
def main(argv):
    files.temporary_beside({str(tmp_path / "x.npz")!r})  # a write in progress
    with cli.deferred_interrupts() as received:
        os.kill(os.getpid(), signal.SIGTERM)  # first: a clean stop is requested...
        assert received() == signal.SIGTERM
        os.kill(os.getpid(), signal.SIGINT)  # ...second, while stopping: out now
        time.sleep(5)
    return 0
raise SystemExit(cli.run(main, "prog", []))
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert done.returncode == 130
    assert done.stderr == "prog: interrupted by SIGINT (a second signal: left without cleaning up)\n"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("module, args, output", [
    ("robotherd.optimal", ["--agents", "10", "--beta", "0.1", "--exact", "--out", "{tmp}/optimal.npz"],
     "optimal.npz"),
    ("robotherd.sweep", ["tiny", "--dry-run", "--out", "{tmp}/sweep"], None),
    ("robotherd.evaluate", ["--policy", "any-target", "--pairs", "20", "--json"], None),
    ("robotherd.experiment", ["--policy", "sarsa", "--no-video", "--max-iterations", "2", "--json"], None),
])
def test_a_closed_stdout_neither_stops_the_work_nor_says_broken_pipe(module, args, output, tmp_path):
    """``| head -1``: the reader is gone before the first line (its end of the pipe closed at once)."""
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    proc = subprocess.Popen([sys.executable, "-m", module, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    proc.stdout.close()
    err = proc.stderr.read()
    proc.wait(timeout=300)
    assert proc.returncode in (0, 1), err  # the experiment's 1: target not reached in 2 iterations
    assert "Broken pipe" not in err and "BrokenPipe" not in err and "Traceback" not in err
    if output:
        assert (tmp_path / output).stat().st_size > 0


def test_a_signal_during_the_exit_still_gets_its_line():
    """Late in the interpreter's shutdown no Python signal handler runs any more: a SIGTERM there was lost (status
    0, no line). Modelled here by a SIGTERM that every thread blocks, sent by the last atexit callback."""
    script = """
import signal
signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGTERM])  # the threads started from here on block it too
import atexit, os
from robotherd import cli
def main(argv):
    atexit.register(lambda: os.kill(os.getpid(), signal.SIGTERM))
    return 0
cli.catch_interrupts("prog")
cli.finish(cli.run(main, "prog", []))
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert (done.returncode, done.stderr) == (143, "prog: interrupted by SIGTERM\n")


def test_an_object_a_signal_left_half_built_fails_in_its_finalizer_without_a_word():
    """A signal inside an ``__init__`` (llvmlite's ``OutputString``, in a numba compilation) leaves the object without
    what its ``__del__`` reads: Python printed that ``AttributeError`` as "Exception ignored ... Traceback" beside
    the one line (test_a_signal_mid_run_is_one_line_and_128_plus_the_signal, once in a cold-cache run). After the
    signal such debris is dropped; before it, a finalizer's error is printed as Python prints it."""
    script = """
import os, signal, sys, time
from robotherd import cli
class Half:
    def __init__(self, stop):
        if stop:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the signal's Interrupted is raised here
        self.pointer = None if stop else "set"
    def __del__(self):
        del self.pointer
def main(argv):
    half = Half(False)
    del half.pointer
    del half  # before any signal: printed
    print("before", file=sys.stderr, flush=True)
    Half(True)
    print("finished")
cli.finish(cli.run(main, "prog", []))
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    before, after = done.stderr.split("before\n")
    assert "has no attribute 'pointer'" in before and "Exception ignored" in before
    assert (done.returncode, done.stdout, after) == (143, "", "prog: interrupted by SIGTERM\n")


@pytest.mark.parametrize("where", ["gc.callbacks.append(lambda phase, info: stop())",
                                   "type('Doomed', (), {'__del__': lambda self: stop()})()"])
def test_a_signal_where_python_cannot_raise_still_stops_the_work(where):
    """A signal handled inside a gc callback (Dask's distributed has one) or a ``__del__``: Python "ignores" the
    exception raised there, printed with its traceback, and the work went on to the end (the sweep of CI run 27)."""
    script = f"""
import gc, os, signal, time
from robotherd import cli
def stop():  # once
    if not os.environ.get("STOPPED"):
        os.environ["STOPPED"] = "1"
        os.kill(os.getpid(), signal.SIGTERM)
def main(argv):
    {where}
    gc.collect()
    for _ in range(100):  # the work that must not go on
        time.sleep(0.01)
    print("finished")
cli.finish(cli.run(main, "prog", []))
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert (done.returncode, done.stdout, done.stderr) == (143, "", "prog: interrupted by SIGTERM\n")
