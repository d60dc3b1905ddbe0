"""Sweeps: presets and --set, the tiny preset on a real local Dask cluster, restarts, a worker killed mid-sweep,
the report's checks, and the command line's errors."""

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import distributed
import pytest

from robotherd import cli, files
from robotherd.judge.exact import evaluate_exact
from robotherd.judge.montecarlo import evaluate
from robotherd.judge.optimum import solve
from robotherd.learning.policy import load_policy
from robotherd.study import runner
from robotherd.study.cluster import check_scheduler
from robotherd.study.jobs import CSV_COLUMNS, Job, parse_set, preset, run_job
from robotherd.study.runner import _write_csv, run_sweep, write_report
from robotherd.sweep import PROG, main

TIMINGS = ("train_seconds", "eval_seconds")


def _read(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _without_timings(rows):
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in rows]


def test_presets_are_the_papers_and_fig6_trains_once_per_training_setting():
    fig4, fig5, fig6 = (preset(name).jobs() for name in ("fig4", "fig5", "fig6"))
    assert len(fig4) == 2 * 2 * 4 and {(j.train_n, j.beta, j.test_n) for j in fig4} == {(100, 0.05, (100,))}
    assert {j.mu for j in fig4} == {0.0005, 0.001, 0.0025, 0.005} and {j.D for j in fig4} == {10, 20}
    assert len(fig5) == 2 * 3 * 10 and all(j.test_n == (j.train_n,) and j.D == 20 and j.mu == 0.0025
                                           for j in fig5)
    assert len(fig6) == 2 * 3 * 3 and {j.train_n for j in fig6} == {10, 100, 1000}
    assert all(j.test_n == (*range(10, 101, 10), 1000) for j in fig6)
    assert all(j.episodes == 5000 and j.max_iterations == 5000 and j.runs == 1000 and j.cap == 1000
               for j in fig4 + fig5 + fig6)
    for jobs in (fig4, fig5, fig6):
        assert len({j.id for j in jobs}) == len(jobs)
    # the identity ignores test_n: fig5's N=100, beta=0.05 policy is fig4's D=20, mu=0.0025 one, and fig6's
    # policies trained on N=10 and 100 are fig5's
    assert len({j.id for j in fig4} & {j.id for j in fig5}) == 2
    assert len({j.id for j in fig6} & {j.id for j in fig5}) == 12


def test_parse_set_types_ranges_and_the_train_token():
    assert parse_set("train_n=10..40:10,100") == ("train_n", (10, 20, 30, 40, 100))
    assert parse_set("beta=0.1, 0.05,0.1") == ("beta", (0.1, 0.05))
    assert parse_set("test_n=train,1000") == ("test_n", ("train", 1000))
    assert parse_set("algo=qlearning") == ("algo", ("qlearning",))
    for bad in ("beta", "nope=1", "beta=", "beta=x", "episodes=1.5", "algo=dqn", "train_n=40..10", "mu=nan"):
        with pytest.raises(ValueError, match="--set"):
            parse_set(bad)
    jobs = preset("tiny").with_settings(dict([parse_set("test_n=train,20")])).jobs()
    assert [j.test_n for j in jobs] == [(10, 20), (20,), (10, 20), (20,)]


def _check_outputs(outcome, out, jobs):
    rows = _read(outcome.csv)
    assert list(rows[0]) == CSV_COLUMNS
    assert len(rows) == sum(len(j.test_n) for j in jobs)
    assert [(r["job"], int(r["test_n"])) for r in rows] == [(j.id, n) for j in jobs for n in j.test_n]
    assert sorted(p.name for p in (out / "jobs").iterdir()) == sorted(f"{j.id}.json" for j in jobs)
    assert sorted(p.name for p in (out / "policies").iterdir()) == sorted(f"{j.id}.npz" for j in jobs)
    return rows


def test_tiny_on_a_local_cluster_then_a_rerun_skips_everything_and_a_lost_job_file_reruns_one(tmp_path):
    out = tmp_path / "sweep"
    sweep = preset("tiny")
    jobs = sweep.jobs()
    first = run_sweep(sweep, out, workers=2, progress=False)
    assert (first.ran, first.skipped, first.failed) == (len(jobs), 0, [])
    rows = _check_outputs(first, out, jobs)
    assert first.figure == out / "tiny.png" and first.figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert first.report is None  # tiny is not one of the paper's figures
    # a row is what the policy file gives under the same test protocol
    row = rows[1]
    policy = load_policy(out / row["policy"])
    job = jobs[0]
    again = evaluate(policy, job.task(int(row["test_n"])), runs=job.runs, max_iterations=job.cap,
                     seed=job.test_seed)
    assert float(row["mean"]) == again.mean and float(row["std"]) == again.std
    # the trapped states are the exact evaluation's count (reachable states that never terminate)
    assert int(row["trapped_states"]) == evaluate_exact(policy, job.task(int(row["test_n"]))).trapped_states
    assert policy.metadata["training"]["seed"] == job.seed and policy.task.n_agents == job.train_n
    # the optimum column: the exact optimum of the tested task, solved once per (beta, N, mu)
    tested = job.task(int(row["test_n"]))
    assert float(row["optimum"]) == pytest.approx(solve(tested).expected_iterations)
    assert set(json.loads((out / "optima.json").read_text())) == {f"beta=0.1 n={n} mu=0.005" for n in (10, 20)}

    before = first.csv.read_bytes()
    figure = first.figure.read_bytes()
    second = run_sweep(sweep, out, workers=2, progress=False)
    assert (second.ran, second.skipped) == (0, len(jobs))
    assert second.csv.read_bytes() == before and second.figure.read_bytes() == figure

    # as if the client died between writing a policy and its job file: only that job runs again, and it
    # gives the same table and figures (timings aside)
    (out / "jobs" / f"{jobs[2].id}.json").unlink()
    third = run_sweep(sweep, out, workers=2, progress=False)
    assert (third.ran, third.skipped) == (1, len(jobs) - 1)
    rows_third = _check_outputs(third, out, jobs)
    assert _without_timings(rows_third) == _without_timings(rows)
    assert not [p for p in out.rglob("*.partial*")]

    # a wider test_n reruns every job for the union; a narrower one then skips them all
    wider = run_sweep(sweep.with_settings({"test_n": (10, 20, 30)}), out, workers=2, progress=False)
    assert (wider.ran, len(_read(wider.csv))) == (len(jobs), 3 * len(jobs))
    assert _read(wider.csv)[1::3] == rows_third[1::2]  # N=20: the same rows, timings included
    narrower = run_sweep(sweep.with_settings({"test_n": (30,)}), out, workers=2, progress=False)
    assert (narrower.ran, [r["test_n"] for r in _read(narrower.csv)]) == (0, ["30"] * len(jobs))


def test_a_worker_killed_mid_sweep_loses_and_duplicates_nothing(tmp_path):
    import logging

    from distributed import Client, LocalCluster

    sweep = preset("tiny").with_settings({"episodes": (10000,), "max_iterations": (5000,), "mu": (0.0005,)})
    jobs = sweep.jobs()
    out = tmp_path / "sweep"
    killed = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, \
            Client(cluster) as watcher:
        pids = watcher.run(os.getpid)

        def kill_a_busy_worker():
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not killed:
                for address, keys in watcher.processing().items():
                    if any(str(k).startswith("robotherd-job-") for k in keys) and address in pids:
                        time.sleep(0.2)  # well into the job
                        os.kill(pids[address], signal.SIGKILL)
                        killed.append(address)
                        return
                time.sleep(0.02)

        thread = threading.Thread(target=kill_a_busy_worker, daemon=True)
        outcome = run_sweep(sweep, out, scheduler=cluster.scheduler_address, progress=False,
                            on_start=lambda client: thread.start())
        thread.join(5)
    assert killed, "no worker was seen processing a job"
    assert (outcome.ran, outcome.failed) == (len(jobs), [])
    rows = _check_outputs(outcome, out, jobs)
    assert len({(r["job"], r["test_n"]) for r in rows}) == len(rows)
    for job in jobs:
        record = json.loads((out / "jobs" / f"{job.id}.json").read_text())
        assert sorted(record["evaluations"]) == sorted(str(n) for n in job.test_n)
        load_policy(out / "policies" / f"{job.id}.npz")  # whole and valid


def _fake_fig5_rows():
    rows = []
    for algo in ("qlearning", "sarsa"):
        for beta, base in ((0.025, 300.0), (0.05, 200.0), (0.1, 190.0)):
            for n in range(10, 101, 10):
                job = Job(algo=algo, beta=beta, train_n=n, test_n=(n,))
                rows.append({"job": job.id, **job.settings(), "test_n": n, "mean": base * (1.1 - n / 1000),
                             "std": 50.0, "median": 100.0, "p90": 300.0, "success_rate": 1.0, "trapped_states": 0,
                             "train_steps": 1,
                             "train_seconds": 0.1, "eval_seconds": 0.01, "policy": "x.npz"})
    return rows


def test_report_says_holds_for_data_that_follow_the_paper_and_is_a_function_of_the_csv(tmp_path):
    _write_csv(tmp_path / "fig5.csv", _fake_fig5_rows())
    path = write_report(tmp_path)
    text = path.read_text()
    assert "## Fig. 5" in text and "## Fig. 4" not in text
    cases = [line for line in text.splitlines() if line.startswith("   - ")]
    assert len(cases) == 2 + 2 + 3 + 6 and all(": **holds**: " in line for line in cases)
    assert "100.0 % of its 60000 test runs" in text
    assert write_report(tmp_path).read_text() == text
    # a reversed beta effect is caught
    rows = _fake_fig5_rows()
    for r in rows:
        if r["beta"] == 0.025:
            r["mean"] = 100.0
    _write_csv(tmp_path / "fig5.csv", rows)
    assert "higher at 0 of 5 N > 50" in write_report(tmp_path).read_text()


@pytest.mark.parametrize("argv, message", [
    (["nope"], "unknown preset 'nope'"),
    (["tiny", "--set", "foo=1"], "unknown setting 'foo'"),
    (["tiny", "--set", "beta=x"], "'x' is not a number"),
    (["tiny", "--set", "beta"], "is not KEY=VALUES"),
    (["tiny", "--set", "train_n=15"], "N=15"),
    (["tiny", "--set", "runs=0"], "runs is 0"),
    (["tiny", "--set", "D=1000"], "the limit is 2 GiB: lower D"),  # every job checked in the parent, none built
    (["tiny", "--set", "mu=1"], "already meets the terminal rule"),
    (["tiny", "--workers", "0"], "--workers"),
    (["tiny", "--scheduler", "nonsense"], "'nonsense' is not HOST:PORT or tcp://HOST:PORT"),
    (["tiny", "--scheduler", "tls://127.0.0.1:8786"], "the scheme tls:// is not supported"),
    (["tiny", "--scheduler", "ucx://127.0.0.1:8786"], "the scheme ucx:// is not supported"),
    (["tiny", "--set", "seed=0..1000000", "--dry-run"], "lists 1000001 values, over the limit of 10000"),
    (["fig5", "--set", "seed=0..999", "--set", "D=1..20", "--dry-run"], "1200000 jobs"),
])
def test_bad_preset_or_set_is_one_line_and_exit_2(argv, message, capsys, tmp_path):
    try:
        code = cli.run(main, PROG, argv + ["--out", str(tmp_path)])
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{PROG}: error: ") and message in err and err.count("\n") == 1
    assert not any(tmp_path.iterdir())


def test_folders_are_checked_before_the_jobs_and_results_written_late_are_kept(tmp_path, full_folder,
                                                                             monkeypatch, capsys):
    (tmp_path / "file").write_text("")
    assert cli.run(main, PROG, ["tiny", "--out", str(tmp_path / "file" / "x")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    out = tmp_path / "out"
    sweep = preset("tiny")
    for job in sweep.jobs():  # finished jobs, so the rerun below needs no cluster
        runner._store(out, job, run_job(job), None, [])
    (tmp_path / "tmp").mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    monkeypatch.setattr("tempfile.tempdir", None)
    assert cli.run(main, PROG, ["tiny", "--out", str(out), "--results", str(full_folder)]) == cli.EXIT_WRITE_FAILED
    err = capsys.readouterr().err
    kept = files.kept_path(full_folder / "tiny.png")  # the 8 KiB fit the CSV, not the figure
    assert err.count("\n") == 1 and "No space left on device" in err and str(kept) in err
    assert kept.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and list(full_folder.iterdir()) == [full_folder / "tiny.csv"]
    assert len(_read(full_folder / "tiny.csv")) == sum(len(job.test_n) for job in sweep.jobs())


def test_sigterm_mid_sweep_is_one_line_and_leaves_no_partial_file(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "robotherd.sweep", "tiny", "--out", str(out), "--workers", "1",
                             "--set", "episodes=2000000"], stderr=subprocess.PIPE, text=True)
    seen = ""
    while "tiny:" not in seen and proc.poll() is None:  # the progress bar (no newline yet): the jobs are running
        seen += proc.stderr.read(1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err
    assert err.replace("\r", "\n").splitlines()[-1] == f"{PROG}: interrupted by SIGTERM"
    assert not list(out.rglob(".*partial*"))
    for job_file in out.rglob("*.json"):  # a job that finished before the signal is whole
        assert json.loads(job_file.read_text())["evaluations"]


def test_help_and_dry_run_from_the_shell():
    done = subprocess.run([sys.executable, "-m", "robotherd.sweep", "--help"], capture_output=True, text=True, check=False)
    assert done.returncode == 0 and "--set KEY=V1,V2" in done.stdout and "fig6" in done.stdout
    done = subprocess.run([sys.executable, "-m", "robotherd.sweep", "fig6", "--dry-run"], capture_output=True,
                          text=True, check=False)
    assert done.returncode == 0 and done.stdout.splitlines()[-1] == "18 jobs, 198 rows"


def test_recipe_setting():
    paper, ours = Job(), Job(recipe="robotherd", episodes=20_000)
    assert "recipe" not in paper.settings() and paper.config() == Job().config()  # paper jobs keep their identity
    config = ours.config()
    assert (config.reward, config.q_init, config.mask_noops, config.episodes) == ("time", "optimistic", True, 20_000)
    assert config.gamma == 0.999 and "-robotherd-" in ours.id
    assert parse_set("recipe=paper,robotherd") == ("recipe", ("paper", "robotherd"))
    with pytest.raises(ValueError, match="recipe"):
        parse_set("recipe=fast")


def test_a_job_of_a_changed_recipe_is_a_new_job(monkeypatch):
    from robotherd.learning.tabular.config import RECIPES

    paper, ours = Job(), Job(recipe="robotherd", episodes=20_000)
    before = paper.id, ours.id
    monkeypatch.setitem(RECIPES, "robotherd", RECIPES["robotherd"] | {"alpha_min": 0.02})
    assert Job(recipe="robotherd", episodes=20_000).id != before[1]  # not skipped as done under the old values
    assert Job().id == before[0]  # the paper's jobs keep the identity of sweeps from before recipes


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.parametrize("server", ["silent", "http"])
def test_a_scheduler_address_that_is_no_scheduler_is_refused_in_the_timeout(server, tmp_path):
    """A silent socket (accepts, never speaks) and an HTTP server hung the Dask client for 100-200 s."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(8)
    port = listener.getsockname()[1]
    accepted = []

    def serve():
        while True:
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            accepted.append(conn)
            if server == "http":
                conn.recv(1024)
                conn.sendall(b"HTTP/1.0 400 Bad Request\r\nContent-Length: 0\r\n\r\n")

    threading.Thread(target=serve, daemon=True).start()
    start = time.monotonic()
    try:
        with pytest.raises(ValueError, match=f"no Dask scheduler answers at 'tcp://127.0.0.1:{port}' within 2 s"):
            check_scheduler(f"tcp://127.0.0.1:{port}", timeout=2)
    finally:
        listener.close()
        for conn in accepted:
            conn.close()
    assert time.monotonic() - start < 10


def test_a_port_nobody_listens_on_is_refused_at_once_not_after_the_timeout():
    """Dask's connect retries a refused connection until its timeout: 10 s of waiting on a mistyped port."""
    port = _free_port()
    with pytest.raises(ValueError, match=f"at 'tcp://127.0.0.1:{port}' \\(the connection is refused"):
        check_scheduler(f"tcp://127.0.0.1:{port}", timeout=60)


def test_the_command_runs_on_a_real_scheduler_and_workers(tmp_path):
    """A ``dask scheduler`` and a ``dask worker`` as processes on loopback, as a user starts them: the workers import
    the jobs from robotherd, never from the ``python -m`` program's ``__main__`` (which pickled by reference
    failed with "Can't get attribute '_transitions' on <module '__main__'>"); the local cluster hides that."""
    port = _free_port()
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    scheduler = subprocess.Popen([*dask, "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    address = f"tcp://127.0.0.1:{port}"
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
                               "--nthreads", "1", "--no-dashboard", "--no-nanny"], cwd=tmp_path,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while True:  # the scheduler is up and knows its worker
            try:
                check_scheduler(address, timeout=5)
                with distributed.Client(address, timeout=5) as client:
                    if client.scheduler_info()["workers"]:
                        break
            except (ValueError, OSError, TimeoutError):
                pass
            assert time.monotonic() < deadline, "the scheduler and its worker did not come up"
            time.sleep(0.5)
        done = subprocess.run([sys.executable, "-m", "robotherd.sweep", "tiny", "--scheduler", address,
                               "--out", str(tmp_path / "out"), "--quiet"], capture_output=True, text=True,
                              timeout=600)
        assert done.returncode == 0, done.stderr
        rows = _read(tmp_path / "out" / "tiny.csv")
        assert len(rows) == 8 and all(float(r["success_rate"]) >= 0 for r in rows)
    finally:
        for process in (worker, scheduler):  # the worker first: without its scheduler it waits to reconnect
            process.terminate()
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:  # Dask's own shutdown, not what this test is about
                process.kill()
                process.wait()
