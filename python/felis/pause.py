"""Pausing a run on a robot: a file in its run folder says so.

``felis pause RUN`` writes ``RUN/PAUSE``; a run in the real-time clock that sees it (within
:data:`LOOK_EVERY` seconds) ends the trial in progress there (cut, as truncated), starts the
next one, and holds: nothing acts, learns or counts robot time, and a robot across the link
holds its safe command at that trial's first state, its watchdog waiting. ``felis unpause RUN``
removes the file and the run goes on from that state. A file, not a signal, so that another
terminal, another user or a script on the robot's computer can pause a run without its process
id, and a pause asked for while the run starts is not missed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from felis.atomic import atomic_file
from felis.errors import FelisError
from felis.runs import CONFIG_FILE

__all__ = ["LOOK_EVERY", "PAUSE_FILE", "PauseFile", "pause", "unpause"]

#: The file in a run folder whose being there pauses the run.
PAUSE_FILE = "PAUSE"
#: Seconds between two looks for the file (a look is a stat; a step may be a millisecond).
LOOK_EVERY = 0.1


class PauseFile:
    """Whether ``path`` is there, looked at no more often than every :data:`LOOK_EVERY`
    seconds of ``now``; a run's :attr:`felis.Runner.pause_requested`."""

    def __init__(self, path: Path, now: Callable[[], float] = time.monotonic) -> None:
        self.path, self._now = path, now
        self._looked, self._there = -float("inf"), False

    def __call__(self) -> bool:
        t = self._now()
        if t - self._looked >= LOOK_EVERY:
            self._looked, self._there = t, self.path.exists()
        return self._there


def _run_folder(run_dir: str | Path) -> Path:
    path = Path(run_dir)
    if not (path / CONFIG_FILE).is_file():
        raise FelisError(
            f"{path} is not a felis run folder (no {CONFIG_FILE}): give a run's folder"
        )
    return path


def pause(run_dir: str | Path) -> Path:
    """Asks the run in ``run_dir`` to pause; returns the pause file's path."""
    path = _run_folder(run_dir) / PAUSE_FILE
    with atomic_file(path) as f:
        f.write(b"paused by felis pause; felis unpause goes on\n")
    return path


def unpause(run_dir: str | Path) -> bool:
    """Lets the run in ``run_dir`` go on; whether it had been asked to pause."""
    path = _run_folder(run_dir) / PAUSE_FILE
    there = path.exists()
    path.unlink(missing_ok=True)
    return there
