"""Checkpoints of an SB3 run: the model, its replay buffer and the run's counters, in one file.

A checkpoint ``checkpoints/step-<step>.sb3`` is a ZIP archive (stored) with ``model.zip``
(SB3's ``save``: weights, optimizers, counters such as ``num_timesteps`` and ``_n_updates``),
``replay_buffer.pkl`` (SB3's ``save_replay_buffer``; off-policy learners only) and
``counters.json`` (the run's step, trial and wall-time counts and its config.toml). It is
written to a temporary name and renamed (:func:`felis.atomic.atomic_file`), so a crash leaves
the previous one intact; the last ``keep`` are kept.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from felis._core import CheckpointError
from felis.atomic import atomic_file
from felis.checkpoint import CheckpointStore

__all__ = ["SUFFIX", "Sb3Checkpoint", "Sb3Store", "read_sb3_checkpoint", "write_sb3_checkpoint"]

SUFFIX = ".sb3"
FORMAT_VERSION = 1
_MODEL, _BUFFER, _COUNTERS = "model.zip", "replay_buffer.pkl", "counters.json"
_COUNTER_KEYS = ("algorithm", "env_id", "config", "steps", "trials", "wall_time")
_T = TypeVar("_T")


@dataclass
class Sb3Checkpoint:
    """What a checkpoint holds: ``counters`` (see the module's docstring) and SB3's bytes."""

    counters: dict[str, Any]
    model: bytes
    replay_buffer: bytes | None


def read_sb3_checkpoint(path: str | Path) -> Sb3Checkpoint:
    """Reads and checks one checkpoint file.

    Raises:
        CheckpointError: missing, not an SB3 checkpoint of felis, or damaged.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            counters = json.loads(archive.read(_COUNTERS))
            model = archive.read(_MODEL)
            names = archive.namelist()
            buffer = archive.read(_BUFFER) if _BUFFER in names else None
    except FileNotFoundError:
        raise CheckpointError(f"no checkpoint at {path}") from None
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise CheckpointError(f"{path} is not a readable SB3 checkpoint of felis ({err})") from None
    if not isinstance(counters, dict) or counters.get("format") != FORMAT_VERSION:
        raise CheckpointError(f"{path} is not an SB3 checkpoint of format {FORMAT_VERSION}")
    missing = [k for k in _COUNTER_KEYS if k not in counters]
    if missing:
        raise CheckpointError(f"{path} is damaged: its {_COUNTERS} has no {', '.join(missing)}")
    return Sb3Checkpoint(counters, model, buffer)


def write_sb3_checkpoint(path: str | Path, checkpoint: Sb3Checkpoint) -> Path:
    """Writes one checkpoint file atomically (a policy alone if it has no replay buffer)."""
    text = json.dumps({"format": FORMAT_VERSION, **checkpoint.counters})
    with atomic_file(path) as f:
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_STORED) as archive:
            archive.writestr(_COUNTERS, text)
            archive.writestr(_MODEL, checkpoint.model)
            if checkpoint.replay_buffer is not None:
                archive.writestr(_BUFFER, checkpoint.replay_buffer)
    return Path(path)


class Sb3Store:
    """A folder of SB3 checkpoints named by step (:class:`felis.checkpoint.CheckpointStore`'s
    names, suffix ``.sb3``), keeping the last ``keep``."""

    def __init__(self, directory: str | Path, keep: int = 3) -> None:
        self.files = CheckpointStore(directory, keep, suffix=SUFFIX)

    def paths(self) -> list[Path]:
        """The checkpoints present, oldest first."""
        return self.files.paths()

    def save(self, checkpoint: Sb3Checkpoint) -> Path:
        """Writes ``checkpoint`` (named by its step count) and deletes all but the newest."""
        path = self.files.path_of(int(checkpoint.counters["steps"]))
        write_sb3_checkpoint(path, checkpoint)
        self.files.prune()
        return path

    def load_newest(
        self, use: Callable[[Path, Sb3Checkpoint], _T]
    ) -> tuple[Path, Sb3Checkpoint, _T]:
        """The newest checkpoint that reads and that ``use`` can use, and what ``use`` made of
        it. ``use`` raises :class:`CheckpointError` for a file it cannot use (a model that SB3
        cannot load inside an intact file): newer damaged ones are passed over with a warning,
        as the files that do not read.

        Raises:
            CheckpointError: none, or none intact.
        """

        def read(path: Path) -> tuple[Sb3Checkpoint, _T]:
            checkpoint = read_sb3_checkpoint(path)
            return checkpoint, use(path, checkpoint)

        path, (checkpoint, used) = self.files.newest_intact(read)
        return path, checkpoint, used
