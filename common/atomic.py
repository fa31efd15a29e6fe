"""Atomic file writes: the one helper behind checkpoints, policy weights, run files and renders.

A reader of the destination sees either the old file or the new one, never
half of one: the content goes to a temporary file in the same directory
(``os.replace`` is only atomic within one file system), is flushed and
fsync'ed, then renamed over the destination, and the directory is fsync'ed so
that the rename itself survives a crash. If anything fails before the rename
the temporary file is removed and the old file is left as it was.

It lives in ``common``, the base level that every package may import, and
uses the standard library only (docs/INTERFACES.md, "Levels").
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = ["atomic_write", "atomic_write_bytes"]


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], object], *, mode: int | None = None) -> Path:
    """Write ``path`` atomically through ``write(file_object)``; returns the path.

    Missing parent directories are created. ``mode``: permission bits of the
    new file (``0o644`` for files meant to be shared); None keeps
    ``tempfile.mkstemp``'s private ``0o600``.
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    directory.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(directory)
    return path


def atomic_write_bytes(path: str | Path, data: bytes, *, mode: int | None = None) -> Path:
    """Write ``data`` to ``path`` atomically (``atomic_write``); returns the path."""
    return atomic_write(path, lambda fh: fh.write(data), mode=mode)


def _fsync_dir(directory: Path) -> None:
    # The rename must reach the disk too, or a crash can lose a file that was complete.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # a platform or file system without directory handles: the rename is all we get
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
