"""The train command: JSON, errors, and a real SIGINT/SIGTERM then --resume giving the uninterrupted table."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from robotherd.learning.policy import load_policy

# Long enough (about 3 s of training alone, more under load) that the signal, sent within milliseconds of the
# progress bar's first line, always arrives during training.
ARGS = ["--algo", "sarsa", "--agents", "10", "--exact", "--D", "10", "--episodes", "300000", "--seed", "3",
        "--epsilon", "0.3", "--epsilon-decay", "linear", "--epsilon-min", "0", "--gamma", "0.99"]


def _train(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "robotherd.train", *args], capture_output=True, text=True,
                          timeout=120, **kwargs)


def test_json_and_policy_file(tmp_path):
    out = tmp_path / "p.npz"
    done = _train("--algo", "qlearning", "--agents", "100", "--episodes", "200", "--out", str(out), "--json")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert set(summary) == {"steps", "episodes", "seconds", "steps_per_second", "out"}
    assert summary["episodes"] == 200 and summary["out"] == str(out)
    policy = load_policy(out)
    assert policy.metadata["training"]["steps"] == summary["steps"] and policy.algorithm == "qlearning"


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """The policy of the uninterrupted training."""
    path = tmp_path_factory.mktemp("whole") / "whole.npz"
    assert _train(*ARGS, "--out", str(path), "--quiet").returncode == 0
    return load_policy(path)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_then_resume_gives_the_same_table(tmp_path, sig, whole):
    out = tmp_path / "part.npz"
    checkpoint = tmp_path / "part.checkpoint.npz"
    proc = subprocess.Popen([sys.executable, "-m", "robotherd.train", *ARGS, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Wait for the progress line (training has started), then interrupt.
    deadline = time.monotonic() + 60
    seen = ""
    while "episode" not in seen and time.monotonic() < deadline:
        seen += proc.stderr.read(1)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, f"exit {proc.returncode}, not {128 + sig}: {stderr[-500:]}"
    assert "Traceback" not in stderr and checkpoint.is_file() and not out.exists()
    stopped = re.search(r"stopped after episode (\d+)/300000", stderr)
    assert stopped and int(stopped.group(1)) < 300000, stderr[-500:]
    done = _train(*ARGS, "--out", str(out), "--resume", "--quiet")
    assert done.returncode == 0, done.stderr
    assert np.array_equal(load_policy(out).q, whole.q)
    assert load_policy(out).metadata["training"]["steps"] == whole.metadata["training"]["steps"]
    assert not checkpoint.exists()


def test_resume_refuses_other_settings(tmp_path):
    out = tmp_path / "x.npz"
    done = _train(*ARGS, "--out", str(out), "--resume")
    assert done.returncode == 2 and "does not exist" in done.stderr


@pytest.mark.parametrize("bad, word", [(["--agents", "0"], "'0'"), (["--beta", "nan"], "'nan'"),
                                       (["--alpha", "3"], "'3'"), (["--agents", "7", "--exact"], "N=7"),
                                       (["--mu", "0.1", "--exact"], "not allowed"),
                                       (["--initial", "0.5,0.5"], "initial"),
                                       (["--target", "foo"], "nor 'any'"),
                                       (["--episodes", "1000000000000"], "over the limit of 50000000"),
                                       (["--D", "1000"], "the limit is 2 GiB"),  # before the progress bar
                                       (["--mu", "1"], "already meets the terminal rule (MSE 0.09 < mu=1)"),
                                       (["--grid", "5x5"], "grids other than 2x2 need --initial and --target"),
                                       (["--initial", "4,1,1,5"], "robot counts summing to N=100")])
def test_bad_values_one_line_exit_2(tmp_path, bad, word):
    done = _train("--algo", "sarsa", "--out", str(tmp_path / "x.npz"), *bad)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and word in done.stderr


def test_an_out_that_cannot_be_written_is_refused_before_training(read_only_folder, tmp_path):
    (tmp_path / "dir.npz").mkdir()
    for out in (read_only_folder / "x.npz", tmp_path / "dir.npz"):
        done = _train("--algo", "sarsa", "--out", str(out), "--episodes", "1000000")
        assert done.returncode == 2 and len(done.stderr.splitlines()) == 1 and str(out) in done.stderr
        assert "episode" not in done.stderr  # no training started


def test_a_policy_that_cannot_be_written_after_training_is_kept_as_a_checkpoint(full_folder, tmp_path):
    temp = tmp_path / "tmp"
    temp.mkdir()
    args = ["--algo", "sarsa", "--agents", "10", "--exact", "--episodes", "300", "--quiet"]
    done = _train(*args, "--out", str(full_folder / "x.npz"), env=dict(os.environ, TMPDIR=str(temp)))
    assert done.returncode == 74 and len(done.stderr.splitlines()) == 1, done.stderr
    assert "No space left on device" in done.stderr and "checkpoint" in done.stderr
    (kept,) = temp.rglob("x.checkpoint.npz")  # the disk is full, so the checkpoint went to TMPDIR
    assert str(kept) in done.stderr and list(full_folder.iterdir()) == []
    out = tmp_path / "x.npz"  # moved next to a writable --out, --resume writes the very policy of a plain run
    kept.rename(tmp_path / "x.checkpoint.npz")
    assert _train(*args, "--out", str(out), "--resume").returncode == 0
    assert _train(*args, "--out", str(tmp_path / "plain.npz")).returncode == 0
    assert np.array_equal(load_policy(out).q, load_policy(tmp_path / "plain.npz").q)
    assert not (tmp_path / "x.checkpoint.npz").exists()


def test_help_explains_the_options():
    text = _train("--help").stdout
    for option in ("--algo", "--mu", "--exact", "--resume", "--json", "--epsilon-decay", "SIGTERM"):
        assert option in text


def test_meanfield_model(tmp_path):
    out = tmp_path / "mf.npz"
    done = _train("--algo", "qlearning", "--model", "meanfield", "--episodes", "200", "--out", str(out), "--json",
                  "--quiet")
    assert done.returncode == 0, done.stderr
    policy = load_policy(out)
    assert policy.metadata["training"]["model"] == "meanfield"
    assert load_policy(out).metadata["training"]["steps"] == json.loads(done.stdout.splitlines()[-1])["steps"]
    bad = _train("--algo", "qlearning", "--model", "ode", "--out", str(tmp_path / "x.npz"))
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "'ode'" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def test_recipe_with_overrides_and_a_learning_curve(tmp_path):
    out, curve = tmp_path / "r.npz", tmp_path / "curve.csv"
    done = _train("--algo", "qlearning", "--recipe", "robotherd", "--agents", "10", "--exact", "--episodes", "4000",
                  "--gamma", "0.99", "--out", str(out), "--curve", str(curve), "--curve-every", "1000",
                  "--curve-runs", "50", "--plot", "--quiet")
    assert done.returncode == 0, done.stderr
    training = load_policy(out).metadata["training"]
    assert training["recipe"] == "robotherd" and training["reward"] == "time" and training["mask_noops"]
    assert (training["episodes"], training["gamma"]) == (4000, 0.99)  # the explicit flags win
    lines = curve.read_text().splitlines()
    assert lines[0] == "episodes,steps,seconds,mean,success_rate"
    assert [int(line.split(",")[0]) for line in lines[1:]] == [1000, 2000, 3000, 4000]
    assert curve.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"
    plain = tmp_path / "plain.npz"
    assert _train("--algo", "qlearning", "--recipe", "robotherd", "--agents", "10", "--exact", "--episodes", "4000",
                  "--gamma", "0.99", "--out", str(plain), "--quiet").returncode == 0
    assert np.array_equal(load_policy(plain).q, load_policy(out).q)  # the curve does not change the table


@pytest.mark.parametrize("option", [["--fields"], ["--rounds", "3"], ["--mix", "3x3:10"], ["--gae-lambda", "0.9"],
                                    ["--potential", "transport"], ["--destinations"], ["--value-coef", "2"],
                                    ["--clip", "0.1"], ["--max-grad-norm", "1"]])
def test_a_network_option_with_a_tabular_algorithm_is_refused(tmp_path, option):
    """A network option given to --algo sarsa would be ignored: one line naming it, exit 2, nothing written."""
    out = tmp_path / "p.npz"
    done = _train("--algo", "sarsa", "--episodes", "10", *option, "--out", str(out))
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1, done.stderr
    assert f"{option[0]} is for --algo ppo" in done.stderr and not out.exists()


@pytest.mark.parametrize("case", ["figure", "checkpoint", "curve_runs"])
def test_outputs_and_curve_runs_are_checked_before_training(tmp_path, case):
    """Each of these was found only after training (exit 74), or after the first curve segment."""
    out, args = tmp_path / "p.npz", ["--algo", "sarsa", "--episodes", "50000000", "--curve", str(tmp_path / "c.csv")]
    if case == "figure":
        (tmp_path / "c.png").mkdir()
        args += ["--plot"]
    elif case == "checkpoint":
        (tmp_path / "p.checkpoint.npz").mkdir()
    else:
        args += ["--curve-runs", "1000000000"]
    start = time.perf_counter()
    done = _train(*args, "--out", str(out))
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1, done.stderr
    assert {"figure": "c.png", "checkpoint": "p.checkpoint.npz", "curve_runs": "--curve-runs"}[case] in done.stderr
    assert "episode" not in done.stderr and time.perf_counter() - start < 60


def test_a_checkpoint_beside_out_is_never_lost_by_accident(tmp_path):
    """A stopped run's checkpoint: a plain run refuses (one line naming it, exit 2, before training) and leaves
    it; --fresh replaces it and, finished, removes it; without one a finished run removes nothing."""
    out, checkpoint = tmp_path / "x.npz", tmp_path / "x.checkpoint.npz"
    checkpoint.write_bytes(b"a stopped run")
    args = ["--algo", "sarsa", "--agents", "10", "--exact", "--episodes", "200", "--quiet", "--out", str(out)]
    done = _train(*args)
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1, done.stderr
    assert str(checkpoint) in done.stderr and "--resume" in done.stderr and "--fresh" in done.stderr
    assert checkpoint.read_bytes() == b"a stopped run" and not out.exists()
    assert _train(*args, "--fresh").returncode == 0
    assert out.is_file() and not checkpoint.exists()
    other = tmp_path / "other.checkpoint.npz"  # another --out's checkpoint is not this run's business
    other.write_bytes(b"x")
    assert _train(*args[:-1], str(tmp_path / "y.npz")).returncode == 0 and other.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.checkpoint.npz", "x.npz", "y.npz"]  # no lock left


def test_two_runs_cannot_share_an_out(tmp_path):
    """While one process holds --out's lock (files.exclusive, an flock), a train on the same --out is refused."""
    from robotherd import files

    out = tmp_path / "x.npz"
    args = ["--algo", "sarsa", "--agents", "10", "--exact", "--episodes", "200", "--quiet", "--out", str(out)]
    with files.exclusive(out, "--out"):
        done = _train(*args)
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1, done.stderr
    assert "in use by another run" in done.stderr and ".x.npz.lock" in done.stderr and not out.exists()
    assert _train(*args).returncode == 0  # the lock went with its holder
