"""Whole-file writes that a crash leaves either old or new, never half-written: the one helper every
package uses (records, journal, cache, recordings, a proposer's state, the server's candidate files).

The data goes to a temp file beside the target (same folder, so the rename is atomic), is fsynced, gets
its mode, and is renamed over the target; the folder is fsynced after, so the rename survives a crash
too. A failed write leaves the target as it was and no temp file behind.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

__all__ = ["fsync_dir", "write_atomic"]


def fsync_dir(directory: Path) -> None:
    """Make the entries of `directory` (a rename, an append that created a file) durable."""
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes, mode: int = 0o644) -> None:
    """Write `data` to a temp file beside `path`, fsync it, give it `mode`, then rename it over `path`
    (creating the folders above it first)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as out:
            out.write(data)
            out.flush()
            os.fsync(out.fileno())
        os.chmod(temp, mode)
        os.replace(temp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp)
        raise
    fsync_dir(path.parent)
