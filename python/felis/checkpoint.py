"""Checkpoints of a run: everything needed to continue it exactly, in one atomic file.

A checkpoint is a ZIP archive (stored, not compressed: it is written while the robot runs) with
two members:

- ``agent.bin``: :meth:`felis.Agent.to_bytes` — parameters, database, counters, traces, RNG;
- ``checkpoint.json``: the format version, what the run is (algorithm, environment id, shapes,
  configuration), the runner's state (step and trial counts, the current observation, the trial
  in progress) and the environment's state (for felis/HalfCheetah-v0 MuJoCo's full physics
  state, its RNG and the trial clock, from ``get_state()``; for other environments, taken at a
  trial's end, the RNG that their next ``reset`` draws from). NumPy arrays are stored as raw
  bytes in base64, so every float comes back bit for bit.

Files are written to a temporary name, flushed to disk and renamed over the target, so a crash
leaves the previous checkpoint intact; :class:`CheckpointStore` keeps the last few.
"""

from __future__ import annotations

import base64
import json
import re
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from felis._core import Agent, CheckpointError
from felis.atomic import atomic_file
from felis.config import Config

if TYPE_CHECKING:
    from felis._core import Kernels

__all__ = [
    "CHECKPOINTS_DIR",
    "FORMAT_VERSION",
    "CheckpointStore",
    "load_agent",
    "policy_source",
    "read_checkpoint",
    "write_checkpoint",
]

FORMAT_VERSION = 1
_META = "checkpoint.json"
_AGENT = "agent.bin"
#: The folder of a run folder that holds its checkpoints.
CHECKPOINTS_DIR = "checkpoints"
_NAME = re.compile(r"^step-(\d{12})\.ckpt$")


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        data = np.ascontiguousarray(obj)
        return {
            "__ndarray__": base64.b64encode(data.tobytes()).decode("ascii"),
            "dtype": data.dtype.str,
            "shape": list(data.shape),
        }
    if isinstance(obj, dict):
        return {str(k): _encode(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_encode(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _decode(obj: Any) -> Any:
    if isinstance(obj, dict):
        if "__ndarray__" in obj:
            raw = base64.b64decode(obj["__ndarray__"])
            return np.frombuffer(raw, dtype=np.dtype(obj["dtype"])).reshape(obj["shape"]).copy()
        return {k: _decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_decode(v) for v in obj]
    return obj


def write_checkpoint(path: str | Path, meta: dict[str, Any], agent_bytes: bytes) -> Path:
    """Writes a checkpoint atomically (:func:`felis.atomic.atomic_file`)."""
    path = Path(path)
    text = json.dumps({"format": FORMAT_VERSION, **_encode(meta)}, allow_nan=True)
    with atomic_file(path) as f:
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_STORED) as archive:
            archive.writestr(_META, text)
            archive.writestr(_AGENT, agent_bytes)
    return path


def read_checkpoint(path: str | Path) -> tuple[dict[str, Any], bytes]:
    """Reads a checkpoint: its metadata and the agent's bytes.

    Raises:
        CheckpointError: the file is missing, not a felis checkpoint, damaged, or of another
            format version.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            meta = json.loads(archive.read(_META))
            agent_bytes = archive.read(_AGENT)
    except FileNotFoundError:
        raise CheckpointError(f"no checkpoint at {path}") from None
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise CheckpointError(f"{path} is not a readable felis checkpoint ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_VERSION:
        version = meta.get("format") if isinstance(meta, dict) else None
        raise CheckpointError(
            f"{path} has checkpoint format {version!r}; this felis reads format {FORMAT_VERSION}"
        )
    return _decode(meta), agent_bytes


class CheckpointStore:
    """A folder of checkpoints named by step (``step-000000360000.ckpt``), keeping the last
    ``keep``."""

    def __init__(self, directory: str | Path, keep: int = 3) -> None:
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.directory = Path(directory)
        self.keep = keep

    def paths(self) -> list[Path]:
        """The checkpoints present, oldest first."""
        if not self.directory.is_dir():
            return []
        found = [
            (int(m.group(1)), p) for p in self.directory.iterdir() if (m := _NAME.match(p.name))
        ]
        return [p for _, p in sorted(found)]

    def latest(self) -> Path | None:
        """The newest checkpoint, or ``None``."""
        paths = self.paths()
        return paths[-1] if paths else None

    def save(self, step: int, meta: dict[str, Any], agent_bytes: bytes) -> Path:
        """Writes the checkpoint of ``step`` and deletes all but the newest ``keep``."""
        self.directory.mkdir(parents=True, exist_ok=True)
        path = write_checkpoint(self.directory / f"step-{step:012d}.ckpt", meta, agent_bytes)
        for old in self.paths()[: -self.keep]:
            old.unlink(missing_ok=True)
        return path

    def discard_after(self, step: int) -> None:
        """Deletes checkpoints of later steps than ``step`` (a run resumed from an older one)."""
        for path in self.paths():
            match = _NAME.match(path.name)
            if match and int(match.group(1)) > step:
                path.unlink(missing_ok=True)


def load_agent(path: str | Path, *, kernels: Kernels = "auto") -> tuple[Agent, dict[str, Any]]:
    """The agent of a checkpoint file or of a run folder's latest checkpoint, and the
    checkpoint's metadata.

    Raises:
        CheckpointError: no checkpoint there, or a damaged one.
    """
    path = Path(path)
    if path.is_dir():
        store = CheckpointStore(path / CHECKPOINTS_DIR)
        if not store.directory.is_dir():
            raise CheckpointError(f"{path} is not a felis run folder (no {CHECKPOINTS_DIR}/)")
        latest = store.latest()
        if latest is None:
            raise CheckpointError(f"run folder {path} has no checkpoint yet")
        path = latest
    meta, agent_bytes = read_checkpoint(path)
    try:
        agent = Agent.from_bytes(agent_bytes, kernels=kernels)
    except ValueError as err:
        raise CheckpointError(f"{path}: {err}") from None
    return agent, meta


def policy_source(
    source: Any, *, kernels: Kernels = "auto"
) -> tuple[Agent, Config | None, int | None]:
    """An agent, its run's config and the run's step count at the checkpoint, from an
    :class:`felis.Agent` (config and steps are ``None``), a run folder or a checkpoint file."""
    if isinstance(source, Agent):
        return source, None, None
    path = Path(source)
    agent, meta = load_agent(path, kernels=kernels)
    config = Config.from_toml(meta["config"], source=f"{path} (config)")
    return agent, config, int(meta["runner"]["steps"])
