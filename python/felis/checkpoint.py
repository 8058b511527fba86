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
import math
import re
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from felis._core import Agent, CheckpointError, kernel_names
from felis.atomic import atomic_file
from felis.errors import FelisWarning

if TYPE_CHECKING:
    from felis._core import Kernels

__all__ = [
    "CHECKPOINTS_DIR",
    "FORMAT_VERSION",
    "CheckpointStore",
    "check_meta",
    "load_agent",
    "read_checkpoint",
    "write_checkpoint",
]

FORMAT_VERSION = 1
_META = "checkpoint.json"
_AGENT = "agent.bin"
#: The folder of a run folder that holds its checkpoints.
CHECKPOINTS_DIR = "checkpoints"
_T = TypeVar("_T")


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
    try:
        return _decode(meta), agent_bytes
    except (ValueError, TypeError, KeyError) as err:  # base64, dtype or shape of an array
        raise CheckpointError(
            f"{path} is damaged: an array in its {_META} does not decode ({err})"
        ) from None


def _whole(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _seconds(value: Any) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value >= 0
    )


#: What :func:`check_meta` requires of checkpoint.json: (key, test, what the value must be).
_FIELDS: tuple[tuple[str, Callable[[Any], bool], str], ...] = (
    ("algorithm", lambda v: isinstance(v, str), "a string"),
    ("env_id", lambda v: isinstance(v, str), "a string"),
    ("obs_dim", lambda v: _whole(v) and v > 0, "a whole number >= 1"),
    ("act_dim", lambda v: _whole(v) and v > 0, "a whole number >= 1"),
    ("config", lambda v: isinstance(v, str), "TOML text"),
    ("runner.steps", _whole, "a whole number >= 0"),
    ("runner.trials", _whole, "a whole number >= 0"),
    ("runner.wall_time", _seconds, "seconds >= 0"),
    ("runner.misses", _whole, "a whole number >= 0"),
    ("runner.obs", lambda v: isinstance(v, np.ndarray), "an array"),
    ("runner.rewards", lambda v: isinstance(v, list), "a list"),
    ("runner.rows", lambda v: isinstance(v, list), "a list"),
    ("runner.learned", lambda v: isinstance(v, list) and len(v) == 5, "a list of 5 sums"),
    ("runner.term_keys", lambda v: v is None or isinstance(v, list), "a list or null"),
    ("runner.speed_key", lambda v: v is None or isinstance(v, str), "a string or null"),
    ("env.kind", lambda v: v in ("full", "reset_rng"), "'full' or 'reset_rng'"),
    ("env.state", lambda v: True, "present"),
)


def check_meta(path: str | Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Checks every field of a checkpoint's metadata that felis reads; returns ``meta``.

    Raises:
        CheckpointError: a field is missing or has a value felis never writes.
    """
    for dotted, test, want in _FIELDS:
        value: Any = meta
        for key in dotted.split("."):
            if not isinstance(value, dict) or key not in value:
                raise CheckpointError(f"{path} is damaged: its {_META} has no {dotted}")
            value = value[key]
        if not test(value):
            shown = repr(value) if not isinstance(value, np.ndarray | list | dict) else "that"
            raise CheckpointError(
                f"{path} is damaged: its {_META} has {dotted} = {shown[:40]}, not {want}"
            )
    runner = meta["runner"]
    if runner["obs"].shape != (meta["obs_dim"],):
        raise CheckpointError(
            f"{path} is damaged: its {_META} has runner.obs of shape {runner['obs'].shape} for "
            f"{meta['obs_dim']} observations"
        )
    if runner["trials"] > runner["steps"] or len(runner["rewards"]) > runner["steps"]:
        raise CheckpointError(
            f"{path} is damaged: its runner counts {runner['trials']} trials and "
            f"{len(runner['rewards'])} steps in progress in {runner['steps']} steps"
        )
    return meta


class CheckpointStore:
    """A folder of checkpoints named by step (``step-000000360000.ckpt``), keeping the last
    ``keep``."""

    def __init__(self, directory: str | Path, keep: int = 3, *, suffix: str = ".ckpt") -> None:
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.directory = Path(directory)
        self.keep = keep
        self.suffix = suffix  # another kind of checkpoint file (SB3's: felis.baselines.store)
        self._name = re.compile(rf"^step-(\d{{12}}){re.escape(suffix)}$")

    def paths(self) -> list[Path]:
        """The checkpoints present, oldest first."""
        if not self.directory.is_dir():
            return []
        found = [
            (int(m.group(1)), p)
            for p in self.directory.iterdir()
            if (m := self._name.match(p.name))
        ]
        return [p for _, p in sorted(found)]

    def latest(self) -> Path | None:
        """The newest checkpoint, or ``None``."""
        paths = self.paths()
        return paths[-1] if paths else None

    def load_newest(
        self,
        *,
        kernels: Kernels = "auto",
        check: Callable[[Path, Agent, dict[str, Any]], None] | None = None,
    ) -> tuple[Path, Agent, dict[str, Any]]:
        """The newest checkpoint that reads and checks (:func:`load_agent`, then ``check``,
        which raises :class:`CheckpointError` for one it cannot use), its agent and metadata.
        Newer damaged ones are passed over with a :class:`~felis.errors.FelisWarning` each.

        Raises:
            CheckpointError: no checkpoint, or none intact.
        """

        def read(path: Path) -> tuple[Agent, dict[str, Any]]:
            agent, meta = load_agent(path, kernels=kernels)
            if check is not None:
                check(path, agent, meta)
            return agent, meta

        path, (agent, meta) = self.newest_intact(read)
        return path, agent, meta

    def newest_intact(self, read: Callable[[Path], _T]) -> tuple[Path, _T]:
        """The newest checkpoint that ``read`` reads without a :class:`CheckpointError`, and
        what it read; newer damaged ones are passed over with a warning each.

        Raises:
            CheckpointError: no checkpoint, or none intact.
        """
        damaged: list[str] = []
        for path in reversed(self.paths()):
            try:
                content = read(path)
            except CheckpointError as err:
                damaged.append(str(err))
                continue
            for reason in damaged:
                warnings.warn(f"{reason}; using the older {path.name}", FelisWarning, stacklevel=3)
            return path, content
        if damaged:
            raise CheckpointError(
                f"no intact checkpoint in {self.directory} (the newest: {damaged[0]}); none to "
                "fall back on: train the run afresh (felis train --run-dir "
                f"{self.directory.parent} --force)"
            )
        raise CheckpointError(f"{self.directory.parent} has no checkpoint yet")

    def save(self, step: int, meta: dict[str, Any], agent_bytes: bytes) -> Path:
        """Writes the checkpoint of ``step`` and deletes all but the newest ``keep``."""
        path = write_checkpoint(self.path_of(step), meta, agent_bytes)
        self.prune()
        return path

    def path_of(self, step: int) -> Path:
        """The file of step ``step``'s checkpoint (its folder made if need be)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        return self.directory / f"step-{step:012d}{self.suffix}"

    def prune(self) -> None:
        """Deletes all but the newest ``keep`` checkpoints."""
        for old in self.paths()[: -self.keep]:
            old.unlink(missing_ok=True)

    def discard_after(self, step: int) -> None:
        """Deletes checkpoints of later steps than ``step`` (a run resumed from an older one)."""
        for path in self.paths():
            match = self._name.match(path.name)
            if match and int(match.group(1)) > step:
                path.unlink(missing_ok=True)


def load_agent(path: str | Path, *, kernels: Kernels = "auto") -> tuple[Agent, dict[str, Any]]:
    """The agent of a checkpoint file or of a run folder's latest checkpoint, and the
    checkpoint's metadata.

    A run folder's newest intact checkpoint is taken (:meth:`CheckpointStore.load_newest`).
    The metadata is checked (:func:`check_meta`) and so is the agent against it: its kind,
    shapes and step and trial counts.

    Raises:
        CheckpointError: no checkpoint there, or a damaged one.
        ValueError: ``kernels`` names no kernels (a bad argument, not a bad checkpoint).
    """
    if kernels not in kernel_names():
        raise ValueError(f"kernels must be one of {', '.join(kernel_names())}, got {kernels!r}")
    path = Path(path)
    if path.is_dir():
        store = CheckpointStore(path / CHECKPOINTS_DIR)
        if not store.directory.is_dir():
            raise CheckpointError(f"{path} is not a felis run folder (no {CHECKPOINTS_DIR}/)")
        _, agent, meta = store.load_newest(kernels=kernels)
        return agent, meta
    meta, agent_bytes = read_checkpoint(path)
    check_meta(path, meta)
    try:
        agent = Agent.from_bytes(agent_bytes, kernels=kernels)
    except ValueError as err:
        raise CheckpointError(f"{path}: {err}") from None
    runner = meta["runner"]
    recorded = (
        meta["algorithm"],
        meta["obs_dim"],
        meta["act_dim"],
        runner["steps"],
        runner["trials"],
    )
    held = (agent.algorithm, agent.obs_dim, agent.act_dim, agent.steps, agent.trials)
    if recorded != held:
        raise CheckpointError(
            f"{path} is damaged: its {_META} describes a {recorded[0]} agent ({recorded[1]} "
            f"observations, {recorded[2]} actions) at step {recorded[3]}, trial {recorded[4]}, "
            f"but it holds a {held[0]} agent ({held[1]}, {held[2]}) at step {held[3]}, "
            f"trial {held[4]}"
        )
    return agent, meta
