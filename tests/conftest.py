"""Test session set-up: MuJoCo renders off-screen through EGL in every test process (as the commands do), and JAX
compiles fast and keeps what it compiled (:func:`pytest_configure`)."""

import os

# MuJoCo picks its GL backend when first imported, whichever test imports it first.
os.environ.setdefault("MUJOCO_GL", "egl")


import subprocess  # noqa: E402

import pytest  # noqa: E402


def pytest_configure(config):
    """JAX's set-up for this process and the commands the tests start (they inherit the environment), unless the
    environment already says otherwise.

    The tests' networks are tiny, so compiling them costs far more than running them: on a fresh checkout XLA's
    compilations were some 150 s of the suite (2 cores; the fresh suite went from 600 s to 428 s). XLA's backend
    optimizations off make them cheaper: the same programs with less tuned machine code, whose floating-point
    results may differ from the tuned ones in the last bits, while no test compares a result across the two. The
    persistent cache under ``.pytest_cache`` gives a rerun, or a command that compiles a program a test already
    compiled, each program from disk."""
    os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(config.cache.mkdir("jax")))
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")


def _mount_tmpfs(folder, options):
    folder.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True)
    return done.returncode == 0


@pytest.fixture()
def read_only_folder(tmp_path):
    """A folder no file can be created in: a read-only tmpfs mount as root, a mode-555 folder otherwise."""
    folder = tmp_path / "read-only"
    if os.geteuid() == 0:
        if not _mount_tmpfs(folder, "ro,size=64k"):
            pytest.skip("root, but mount -t tmpfs is not permitted here")
        yield folder
        subprocess.run(["umount", str(folder)], check=True)
    else:
        folder.mkdir(mode=0o555)
        yield folder
        folder.chmod(0o755)


@pytest.fixture()
def full_folder(tmp_path):
    """A writable folder of 8 KiB (a tmpfs mount, root only): empty files fit, anything real fails with ENOSPC."""
    folder = tmp_path / "full"
    if os.geteuid() != 0 or not _mount_tmpfs(folder, "size=8k"):
        pytest.skip("a small tmpfs needs root and mount")
    yield folder
    subprocess.run(["umount", str(folder)], check=True)


@pytest.fixture()
def evaluate_cli(capsys):
    """``python -m robotherd.evaluate ARGV`` in this process: ``evaluate_cli(*argv)`` gives (exit status, stdout,
    stderr)."""
    from robotherd import cli
    from robotherd.evaluate import PROG, main

    def run(*argv):
        code = cli.run(main, PROG, list(argv))
        out, err = capsys.readouterr()
        return code, out, err

    return run
