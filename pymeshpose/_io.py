"""Atomic file writes, shared by every writer in the package (datasets, caches, checkpoints, logs).

A file is written under a temporary name in its destination folder and moved into place with
``os.replace``: a crash at any moment leaves either the previous file or the complete new one, never
a partial file. On any error the temporary file is removed. The file gets the permissions a plain
``open(path, "w")`` would give it (0o666 less the process's umask), not the temporary file's 0o600.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], object], durable: bool = False) -> None:
    """Creates ``path`` atomically: ``write(f)`` fills a temporary binary file, which then replaces ``path``.

    Args:
        path: destination; its parent folders are created.
        write: called once with the open temporary file.
        durable: also fsync the file and its folder, so the new content survives a power loss
            (checkpoints); costs milliseconds per file, so bulk writers (dataset images) leave it off.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if durable:
        _fsync_dir(path.parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, durable: bool = False) -> None:
    """Writes ``data`` to ``path`` atomically (:func:`atomic_write`)."""
    atomic_write(path, lambda f: f.write(data), durable=durable)


def atomic_write_text(path: str | os.PathLike, text: str, durable: bool = False) -> None:
    """Writes ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_write`)."""
    atomic_write_bytes(path, text.encode("utf-8"), durable=durable)


def _umask() -> int:
    """The process's umask, read without changing it where the OS says it (Linux), else by setting
    and restoring it."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _fsync_dir(folder: Path) -> None:
    # The rename itself is durable only once the folder's entry is on disk (POSIX); Windows has no
    # directory handles to sync, which is harmless: os.replace is still atomic there.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
