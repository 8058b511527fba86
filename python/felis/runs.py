"""A run folder and its logs: configuration, per-trial CSV, TensorBoard scalars, checkpoints.

::

    runs/replaying-bac-HalfCheetah-v0-seed0/
        config.toml        the full configuration, the versions and the seed (felis.config)
        trials.csv         one row per trial (felis.runner.Trial), written as each trial ends
        checkpoints/       step-<step>.ckpt, the last few (felis.checkpoint)
        tensorboard/       TensorBoard scalars per trial, if tensorboardX is installed

On resume the logs are rolled back to the checkpoint: ``trials.csv`` is cut after the
checkpoint's trial count, and TensorBoard is told to purge the later events, so the logs read as
if the run had never stopped.
"""

from __future__ import annotations

import csv
import datetime
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from felis import atomic
from felis._core import __version__, kernel_name
from felis.checkpoint import CHECKPOINTS_DIR, CheckpointStore
from felis.config import Config, ConfigError, load_config
from felis.errors import FelisError
from felis.runner import TRIAL_COLUMNS, Trial

__all__ = ["RunFolder", "TensorBoardLog", "TrialLog", "default_run_dir", "versions"]

_PACKAGE = Path(__file__).parent  # felis' own folder
CONFIG_FILE = "config.toml"
TRIALS_FILE = "trials.csv"


def default_run_dir(config: Config, root: str | Path = "runs") -> Path:
    """``runs/<algorithm>-<environment>-seed<seed>``, e.g.
    ``runs/replaying-bac-HalfCheetah-v0-seed0``."""
    env = config.env.rsplit("/", 1)[-1]
    return Path(root) / f"{config.algorithm}-{env}-seed{config.seed}"


def versions(kernels: str | None = None) -> dict[str, str]:
    """What produced a run: versions, machine, date and command line."""
    import gymnasium
    import mujoco
    import numpy

    out = {
        "felis": __version__,
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "gymnasium": gymnasium.__version__,
        "mujoco": mujoco.__version__,
        "kernels": kernels or kernel_name("auto"),
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
    }
    source = source_commit()
    if source:
        out["source"] = source
    return out


def source_commit(package: Path = _PACKAGE) -> str | None:
    """The git commit felis runs from (``-dirty`` with uncommitted changes) when it is installed
    from a checkout of felis, as in development; None otherwise (an installed wheel, even one in a
    virtual environment inside some other git repository). ``package``: felis' folder."""

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", *args], cwd=package, capture_output=True, text=True, timeout=5
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    # Only a repository that tracks felis's own files describes felis.
    if git("ls-files", "--error-unmatch", "__init__.py") is None:
        return None
    return git("describe", "--always", "--dirty", "--abbrev=7") or None


def cpu_model() -> str:
    """The CPU's model name, for the records of runs and benchmarks."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


class RunFolder:
    """The files of one run (see the module's docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.config_path = self.path / CONFIG_FILE
        self.trials_path = self.path / TRIALS_FILE
        self.tensorboard_path = self.path / "tensorboard"

    @classmethod
    def check_new(cls, path: str | Path, *, force: bool = False) -> None:
        """Raises :class:`ConfigError` unless a new run may be created at ``path``: it does not
        exist, or ``force`` is given and it is a felis run folder (or empty)."""
        path = Path(path)
        if not path.exists():
            return
        if not force:
            raise ConfigError(
                f"run folder {path} exists: continue it with --resume {path}, replace it with "
                "--force, or choose another --run-dir"
            )
        if not path.is_dir():
            raise ConfigError(f"{path} exists and is not a folder; refusing to replace it")
        if any(path.iterdir()) and not (path / CONFIG_FILE).is_file():
            raise ConfigError(
                f"refusing to replace {path}: it is not a felis run folder (no {CONFIG_FILE})"
            )

    @classmethod
    def create(cls, path: str | Path, *, force: bool = False) -> RunFolder:
        """A new, empty run folder (see :meth:`check_new`)."""
        cls.check_new(path, force=force)
        path = Path(path)
        if path.exists():
            shutil.rmtree(path)
        path.mkdir(parents=True)
        return cls(path)

    @classmethod
    def open(cls, path: str | Path) -> RunFolder:
        """An existing run folder; raises :class:`ConfigError` if ``path`` is not one."""
        folder = cls(path)
        if not folder.config_path.is_file():
            raise ConfigError(f"{path} is not a felis run folder (no {CONFIG_FILE})")
        return folder

    def read_config(self) -> Config:
        return load_config(self.config_path)

    def write_config(self, text: str) -> None:
        atomic.write_text(self.config_path, text)

    def checkpoints(self, keep: int = 3) -> CheckpointStore:
        return CheckpointStore(self.path / CHECKPOINTS_DIR, keep=keep)


class TrialLog:
    """``trials.csv``, a row appended and flushed as each trial ends.

    Args:
        path: The CSV file.
        keep_rows: ``None`` starts a new file; a number continues an existing one, cut after
            that many rows (the trials of the checkpoint being resumed).
    """

    def __init__(self, path: str | Path, *, keep_rows: int | None = None) -> None:
        self.path = Path(path)
        self._header: list[str] | None = None
        if keep_rows is None:
            self.path.write_text("", encoding="utf-8")
        else:
            self._truncate(keep_rows)
        self._file = open(self.path, "a", newline="", encoding="utf-8")  # noqa: SIM115
        self._writer: Any = None
        if self._header is not None:
            self._writer = csv.DictWriter(self._file, fieldnames=self._header)

    def _truncate(self, rows: int) -> None:
        try:
            lines = self.path.read_text(encoding="utf-8").splitlines(keepends=True)
        except FileNotFoundError:
            lines = []
        if rows == 0 and not lines:
            return
        if not lines or len(lines) - 1 < rows:
            have = max(0, len(lines) - 1)
            raise ConfigError(
                f"{self.path} has {have} complete trials but the checkpoint has {rows}; the "
                "log does not belong to this checkpoint"
            )
        kept = lines[: rows + 1]
        if not kept[-1].endswith("\n"):  # a row cut short by a crash
            raise ConfigError(f"{self.path}: row {rows} is incomplete")
        self._header = next(csv.reader([kept[0]]))
        atomic.write_text(self.path, "".join(kept))

    def append(self, trial: Trial) -> None:
        row = trial.row()
        if self._writer is None:
            self._header = [*TRIAL_COLUMNS, *trial.terms]
            self._writer = csv.DictWriter(self._file, fieldnames=self._header)
            self._writer.writeheader()
        self._writer.writerow(row)
        self._file.flush()

    def sync(self) -> None:
        """Makes the rows written so far durable (before a checkpoint that counts them)."""
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()


class TensorBoardLog:
    """TensorBoard scalars per trial (step = trial number), if ``tensorboardX`` is installed.

    Written through tensorboardX's public ``SummaryWriter`` (no TensorFlow or PyTorch; the
    ``tensorboard`` package shows them). ``purge_from`` (a resume) writes TensorBoard's "session
    start" marker, which makes it discard the events of that step and later that an earlier
    session wrote after its last checkpoint.
    """

    def __init__(self, directory: str | Path, *, purge_from: int | None = None) -> None:
        try:
            from tensorboardX import SummaryWriter
        except ImportError:
            raise FelisError(
                "TensorBoard logs need tensorboardX: pip install 'felis[tensorboard]'"
            ) from None
        # A queue that holds many trials: a full one would stall the control loop (measured:
        # 4.8 ms a trial with the default of 10 events, 1.3 ms with this one).
        self._writer = SummaryWriter(str(directory), purge_step=purge_from, max_queue=1000)

    @staticmethod
    def available() -> bool:
        import importlib.util

        return importlib.util.find_spec("tensorboardX") is not None

    def add_trial(self, trial: Trial) -> None:
        values = {
            "trial/mean_reward": trial.mean_reward,
            "trial/mean_speed": trial.mean_speed,
            "trial/steps": trial.steps,
            "learn/replays_per_step": trial.replays / trial.steps,
            "learn/mean_k": trial.mean_k,
            "learn/capped_share": trial.capped_share,
            "learn/mean_abs_d": trial.mean_abs_d,
            "time/robot_hours": trial.robot_time / 3600.0,
            "time/deadline_misses": trial.deadline_misses,
        }
        values.update({f"reward_terms/{k}": v for k, v in trial.terms.items()})
        for tag, value in values.items():
            self._writer.add_scalar(tag, float(value), trial.trial)

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()
