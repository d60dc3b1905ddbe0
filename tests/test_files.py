"""Atomic writes: the old file or the whole new one, ordinary permissions, no leftovers."""

import os
import stat

import pytest

from robotherd.files import atomic_file, atomic_write, temporary_beside


def test_write_replaces_whole_with_ordinary_permissions(tmp_path):
    path = tmp_path / "sub" / "a.bin"
    atomic_write(path, b"one")
    atomic_write(path, b"two")
    assert path.read_bytes() == b"two" and list(path.parent.iterdir()) == [path]
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask


def test_an_error_half_way_keeps_the_old_file(tmp_path):
    path = tmp_path / "a.bin"
    atomic_write(path, b"old")
    for error in (RuntimeError, KeyboardInterrupt):
        with pytest.raises(error), atomic_file(path) as handle:
            handle.write(b"half")
            raise error
    assert path.read_bytes() == b"old" and list(tmp_path.iterdir()) == [path]


def test_temporary_beside_is_hidden_next_to_the_target(tmp_path):
    temp = temporary_beside(tmp_path / "video.mp4", ".partial.mp4")
    assert temp.parent == tmp_path and temp.name.startswith(".video.mp4.") and temp.name.endswith(".partial.mp4")
