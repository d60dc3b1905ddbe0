"""Experiment campaigns (robotherd.study.campaign through ``python -m robotherd.experiment --seeds``): seeds, resuming,
the summary, bad values."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from robotherd import cli
from robotherd.experiment import PROG, main
from robotherd.study.campaign import parse_seeds, read_runs, seeds_text, summarize, summary_markdown

FAST = ["--policy", "sarsa", "--max-iterations", "3"]
ROOT = Path(__file__).resolve().parents[1]
_ENV = os.environ | {"PYTHONPATH": str(ROOT),  # the workers import this checkout
                     "PYTHONFAULTHANDLER": "1"}  # a crash prints its Python stack into the stderr the asserts show


def _lines(folder: Path) -> list[dict]:
    """The lines of a campaign's runs.jsonl in file order, less the one field that may differ: the wall time."""
    rows = [json.loads(line) for line in (folder / "runs.jsonl").read_text().splitlines()]
    for row in rows:
        assert row.pop("wall_time") > 0
    return rows


@pytest.fixture(scope="module")
def run_through(tmp_path_factory):
    """A campaign of 4 seeds run through on a LocalCluster of 2 worker processes (runs finish in any order)."""
    out = tmp_path_factory.mktemp("through")
    done = subprocess.run([sys.executable, "-m", "robotherd.experiment", *FAST, "--seeds", "0-3", "--workers", "2",
                           "--out", str(out)], capture_output=True, text=True, env=_ENV, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("] seed ") == 4
    return out


def test_parse_seeds_takes_ranges_single_seeds_and_lists():
    assert parse_seeds("0-3") == (0, 1, 2, 3)
    assert parse_seeds("7") == (7,)
    assert parse_seeds("0,5,9") == (0, 5, 9)
    assert parse_seeds("9,0-2, 20") == (9, 0, 1, 2, 20)
    assert parse_seeds("4-4") == (4,)
    assert seeds_text((9, 0, 1, 2, 20, 21)) == "0-2,9,20-21"
    assert parse_seeds(seeds_text(range(5, 50, 2))) == tuple(range(5, 50, 2))


@pytest.mark.parametrize("text, message", [
    ("", "give seeds >= 0 as FIRST-LAST"),
    ("0,,3", "'0,,3': give seeds"),
    ("5-3", "'5-3' is a reversed range"),
    ("-1", "'-1' is a negative seed"),
    ("0,-2-5", "'-2-5' in '0,-2-5' is a negative seed"),
    ("x", "'x' is not a seed or a range of seeds"),
    ("1.5", "'1.5' is not a seed"),
    ("0-3,2", "lists seed 2 twice"),
    ("0-100000", "over 100000 runs"),
])
def test_parse_seeds_refuses_bad_lists(text, message):
    with pytest.raises(ValueError) as error:
        parse_seeds(text)
    assert message in str(error.value)


@pytest.mark.parametrize("args, message", [
    (["--seeds", "3-1"], "argument --seeds: '3-1' is a reversed range"),
    (["--seeds", "-4"], "argument --seeds: '-4' is a negative seed"),
    (["--seeds="], "argument --seeds: '': give seeds >= 0"),
    (["--seeds", "0-2", "--workers", "0"], "argument --workers: '0' must be an integer >= 1"),
    (["--seeds", "0-2", "--seed", "1"], "argument --seed: not allowed with argument --seeds"),
    (["--seeds", "0-2", "--workers", "2", "--scheduler", "tcp://127.0.0.1:9"], "not allowed with argument"),
    (["--workers", "2"], "--out is a campaign's option: give --seeds too"),
    (["--seeds", "0-2", "--video", "x.mp4"], "--video: a campaign (--seeds) writes no video"),
    (["--seeds", "0-2", "--scheduler", "tls://127.0.0.1:9"], "the scheme tls:// is not supported"),
    (["--seeds", "0-2", "--scheduler", "127.0.0.1:9"], "no Dask scheduler answers at 'tcp://127.0.0.1:9'"),
])
def test_bad_values_are_one_line_and_exit_2_before_any_run(args, message, tmp_path, capsys):
    out = tmp_path / "campaign"
    status = cli.run(main, PROG, [*FAST, *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1 and message in err, err
    assert not (out / "runs.jsonl").exists() and not (out / "campaign.json").exists()


def test_a_folder_of_another_campaign_is_refused(run_through, capsys):
    status = cli.run(main, PROG, [*FAST[:2], "--max-iterations", "4", "--seeds", "0-3", "--out", str(run_through)])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1
    assert "holds a campaign of other settings (max_iterations 3 -> 4)" in err


def test_an_interrupted_campaign_resumes_to_the_lines_of_one_run_through(run_through, tmp_path, capsys):
    out = tmp_path / "resumed"
    args = [*FAST, "--seeds", "3,2,1,0", "--workers", "1", "--out", str(out)]  # appended 3, 2, ...: sorted at the end
    proc = subprocess.Popen([sys.executable, "-m", "robotherd.experiment", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_ENV)
    runs = out / "runs.jsonl"
    deadline = time.monotonic() + 120
    while not (runs.exists() and runs.read_bytes().count(b"\n") >= 1) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.count("\n") == 1 and "interrupted by SIGTERM; the finished runs are kept" in err
    kept, size = read_runs(runs)
    assert 1 <= len(kept) < 4 and size == runs.stat().st_size
    assert [r["seed"] for r in kept] == [3, 2, 1, 0][:len(kept)]
    with runs.open("ab") as handle:  # what a kill -9 in the middle of a line's write leaves
        handle.write(b'{"seed": 9, "reached": tr')
    assert read_runs(runs) == (kept, size)

    assert cli.run(main, PROG, args) == 0  # resumed here: the lines do not depend on the process either
    assert f"{4 - len(kept)} runs to do ({len(kept)} in {out} already)" in capsys.readouterr().out
    assert _lines(out) == _lines(run_through)
    assert [r["seed"] for r in _lines(out)] == [0, 1, 2, 3]
    assert sorted(p.name for p in out.iterdir()) == ["campaign.json", "campaign.png", "runs.jsonl", "summary.json",
                                                     "summary.md"]  # no partial file, no torn line left
    assert cli.run(main, PROG, args) == 0
    assert "0 runs to do (4 in" in capsys.readouterr().out


def test_the_summary_counts_what_the_jsonl_holds(run_through):
    rows, _ = read_runs(run_through / "runs.jsonl")
    summary = json.loads((run_through / "summary.json").read_text())
    assert summary == summarize(rows)
    assert summary["runs"] == 4 and summary["seeds"] == "0-3"
    assert summary["reached"] == sum(r["reached"] for r in rows)
    assert summary["iterations"]["max"] == 3
    assert (run_through / "campaign.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "- runs: 4 (seeds 0-3)" in (run_through / "summary.md").read_text()

    # every figure from the lines, on lines made to differ
    template = rows[0]
    made = [template | {"seed": 0, "reached": True, "iterations": 10, "collisions": 0, "min_distance": 0.25,
                        "wall_time": 1.0},
            template | {"seed": 1, "reached": False, "iterations": 200, "collisions": 2, "boundary_violations": 1,
                        "not_arrived": 3, "min_distance": 0.15, "wall_time": 7.0},
            template | {"seed": 5, "reached": True, "iterations": 20, "min_distance": None, "count_mismatches": 1,
                        "wall_time": 2.0}]
    s = summarize(made)
    assert (s["runs"], s["seeds"], s["reached"], s["not_reached"]) == (3, "0-1,5", 2, [1])
    assert s["iterations"]["median"] == 20 and s["iterations"]["mean"] == pytest.approx(230 / 3)
    assert s["collisions"] == {"total": 2, "seeds": [1]}
    assert s["boundary_violations"]["total"] == 1 + 2 * template["boundary_violations"]
    assert s["not_arrived"]["total"] == 3 + 2 * template["not_arrived"]
    assert s["count_mismatches"]["seeds"] == [5]
    c = s["closest_centres"]
    assert (c["min"], c["seed"], c["runs"], c["below_safety_radius"], c["safety_radius"]) == (0.15, 1, 2, [1], 0.17)
    assert s["wall_time"]["max"] == 7.0
    text = summary_markdown(s, "made")
    assert "not reached: 1 (seeds 1)" in text and "collisions: 2, runs with any: 1 (seeds 1)" in text


def test_read_runs_drops_only_a_torn_last_line(tmp_path):
    path = tmp_path / "runs.jsonl"
    assert read_runs(path) == ([], 0)
    path.write_bytes(b'{"seed": 1}\n{"seed": 0}\n{"se')
    assert read_runs(path) == ([{"seed": 1}, {"seed": 0}], 24)
    path.write_bytes(b'{"seed": 1}\n{"se\n{"seed": 0}\n')
    with pytest.raises(ValueError, match="line 2 is not a run's JSON object"):
        read_runs(path)
    path.write_bytes(b'{"seed": 1}\n{"seed": 1}\n')
    with pytest.raises(ValueError, match="line 2 repeats seed 1"):
        read_runs(path)


def test_a_campaign_of_the_heuristic_leader_runs(tmp_path, capsys):
    """The heuristic leader has no policy file: its campaign is identified by its options alone (it once failed
    every run, looking for the file of policy None)."""
    out = tmp_path / "heuristic"
    args = ["--leader", "heuristic", "--grid", "3x3", "--robots", "6", "--initial", "6,0,0,0,0,0,0,0,0", "--target",
            "0,0,0,0,6,0,0,0,0", "--max-iterations", "2", "--seeds", "0-1", "--workers", "1", "--out", str(out)]
    assert main(args) == 0, capsys.readouterr().err
    assert [row["seed"] for row in _lines(out)] == [0, 1]
    assert json.loads((out / "campaign.json").read_text())["policy_sha256"] is None
    assert main(args) == 0  # resumed: nothing to do
    assert "0 runs now, 2 there already" in capsys.readouterr().out
