"""Files written atomically: a reader sees the old file or the whole new one, never a part.

Data go to a hidden temporary file in the destination's folder (same file system), are flushed to disk, get
the permissions of an ordinary new file (``0666`` less the umask; ``mkstemp`` makes them private) and are then
renamed over the destination with ``os.replace``. On any error, an interrupt included, the temporary file is
removed and the destination is left as it was.

The files shipped inside the package (the MJCF models, the trained policies) are found with
:func:`package_data`, through ``importlib.resources``, so an installed wheel finds them wherever it lives.
"""

from __future__ import annotations

import atexit
import functools
import importlib.resources
import os
import tempfile
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_file", "atomic_write", "package_data", "temporary_beside"]

_PACKAGE_DATA = ExitStack()
atexit.register(_PACKAGE_DATA.close)


def temporary_beside(path: str | Path, suffix: str = ".tmp") -> Path:
    """A new empty file ``.NAME.XXXX<suffix>`` in ``path``'s folder (created if missing), ordinary permissions."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(handle)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temp, 0o666 & ~umask)
    return Path(temp)


@contextmanager
def atomic_file(path: str | Path) -> Iterator[BinaryIO]:
    """``with atomic_file(path) as handle:`` write bytes to ``handle``; ``path`` appears when the block ends."""
    temp = temporary_beside(path)
    try:
        with open(temp, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temp, path)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise


def atomic_write(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_file(path) as handle:
        handle.write(data)


@functools.cache
def package_data(folder: str) -> Path:
    """The folder ``robotherd/<folder>`` of data shipped in the package (``models``, ``policies``) as a file system path.

    Read through ``importlib.resources``: from a source checkout, an editable install or an installed wheel alike.
    Where the package is not on the file system (a zip), the folder is extracted to a temporary one, removed at exit.
    """
    resource = importlib.resources.files("robotherd") / folder
    return Path(_PACKAGE_DATA.enter_context(importlib.resources.as_file(resource)))
