"""Files written atomically: a reader sees the old file or the whole new one, never a part.

Data go to a hidden temporary file in the destination's folder (same file system), are flushed to disk, get
the permissions of an ordinary new file (``0666`` less the umask; ``mkstemp`` makes them private) and are then
renamed over the destination with ``os.replace``. On any error, an interrupt included, the temporary file is
removed and the destination is left as it was.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_file", "atomic_write", "temporary_beside"]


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
