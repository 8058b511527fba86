"""Atomic file writes: a reader sees the old file or the new one, never half of either.

Every file felis writes goes through :func:`atomic_file`: the data goes to a temporary file in
the same folder (``.<name>.tmp<pid>``), which is fsync'ed and renamed over the target, and then
the folder is fsync'ed so that the rename itself survives a power cut. A process killed midway
leaves only the temporary file, which :func:`remove_leftovers` deletes at the next start: only
those of the files the caller names, since a user's own ``*.tmp`` files may sit beside them.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "atomic_file",
    "leftovers",
    "remove_leftovers",
    "temporary_name",
    "write_bytes",
    "write_text",
]

# The temporary file of `name`: `.name.tmp<pid>` as written here; `name.tmp<pid>` and
# `name.tmp` of earlier felis.
_TEMPORARY = re.compile(r"\.(?P<name>.+)\.tmp\d+|(?P<old>.+)\.tmp\d*")


def temporary_name(path: Path) -> Path:
    """Where :func:`atomic_file` writes before the rename."""
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


@contextmanager
def atomic_file(path: str | Path) -> Iterator[BinaryIO]:
    """A binary file to write ``path`` through; it replaces ``path`` only if the block ends
    without an exception (the temporary file is removed otherwise)."""
    path = Path(path)
    tmp = temporary_name(path)
    try:
        with open(tmp, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        if isinstance(err, OSError) and err.filename == str(tmp):
            err.filename = str(path)  # e.g. a missing folder: name the file the caller named
        raise
    _fsync_dir(path.parent)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Writes ``data`` to ``path`` atomically."""
    with atomic_file(path) as f:
        f.write(data)
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    """Writes ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def leftovers(folder: str | Path, written: re.Pattern[str]) -> list[Path]:
    """The temporary files in ``folder`` (not its subfolders) of writes killed midway (or under
    way) of the files whose whole name ``written`` matches, e.g. ``.trials.csv.tmp4242`` for
    ``trials.csv``."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = []
    for path in sorted(folder.iterdir()):
        match = _TEMPORARY.fullmatch(path.name)
        if match and written.fullmatch(match["name"] or match["old"]) and path.is_file():
            found.append(path)
    return found


def remove_leftovers(folder: str | Path, written: re.Pattern[str]) -> list[Path]:
    """Deletes :func:`leftovers` ``(folder, written)``; returns what it deleted. Call it only
    where no write is under way."""
    removed = leftovers(folder, written)
    for path in removed:
        path.unlink(missing_ok=True)
    return removed


def _fsync_dir(directory: Path) -> None:
    # The rename is durable only once the folder is; not every platform can open a folder.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
