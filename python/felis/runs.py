"""A run folder and its logs: configuration, per-trial CSV, TensorBoard scalars, checkpoints.

::

    runs/replaying-bac-HalfCheetah-v0-seed0/
        config.toml        the full configuration, the versions and the seed (felis.config)
        trials.csv         one row per trial (felis.trials.Trial), written as each trial ends
        diagnostics.csv    one row per trial of the learner's diagnostics (felis.diagnostics)
        checkpoints/       step-<step>.ckpt, the last few (felis.checkpoint)
        tensorboard/       TensorBoard scalars per trial, if tensorboardX is installed

On resume the logs are rolled back to the checkpoint: ``trials.csv`` and ``diagnostics.csv``
are cut after the checkpoint's trial count, and TensorBoard is told to purge the later events,
so the logs read as if the run had never stopped. A training session opens, writes and closes
them all through :class:`felis.logs.RunLogs`.
"""

from __future__ import annotations

import csv
import datetime
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from felis import atomic
from felis._core import Agent, CheckpointError, __version__, kernel_name
from felis.baselines.policy import Sb3Policy, is_sb3_checkpoint, load_policy
from felis.baselines.settings import is_baseline
from felis.baselines.store import SUFFIX as SB3_SUFFIX
from felis.checkpoint import CHECKPOINTS_DIR, CheckpointStore, load_agent
from felis.config import Config, ConfigError, load_config
from felis.diagnostics import DIAGNOSTIC_COLUMNS
from felis.errors import FelisError, FelisWarning
from felis.trials import TRIAL_COLUMNS, Trial
from felis.trials import number as number_cell

if TYPE_CHECKING:
    from felis._core import Kernels

__all__ = [
    "RunFolder",
    "TensorBoardLog",
    "TrialLog",
    "check_agent",
    "check_fits_env",
    "check_new_budget",
    "check_starting_over",
    "default_run_dir",
    "diagnostics_log",
    "env_dims",
    "policy_source",
    "versions",
]

_PACKAGE = Path(__file__).parent  # felis' own folder
CONFIG_FILE = "config.toml"
TRIALS_FILE = "trials.csv"
SNAPSHOTS_DIR = "snapshots"  # agents kept at given steps, to evaluate


def snapshot_stem(steps: int) -> str:
    """The stem of the snapshot of the agent at `steps`: ``agent-100000steps``."""
    return f"agent-{steps}steps"


DIAGNOSTICS_FILE = "diagnostics.csv"
#: What felis writes in a run folder, by subfolder ("" is the folder itself): the run's files,
#: and a sweep's record of the run and snapshots of its agent (felis.experiments.sweep). Only
#: their temporary files are felis's leftovers; a user's own *.tmp files stay.
_WRITTEN = {
    "": re.compile(r"config\.toml|trials\.csv|diagnostics\.csv|DONE\.json"),
    CHECKPOINTS_DIR: re.compile(r"step-\d{12}\.(?:ckpt|sb3)"),
    "snapshots": re.compile(r"agent-.+\.(?:ckpt|sb3)"),
}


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


def _as_path(path: object) -> Path:
    if not isinstance(path, str | os.PathLike) or path == "":
        raise ConfigError(f"a run folder is a path (a str or a pathlib.Path), got {path!r}")
    return Path(path)


class RunFolder:
    """The files of one run (see the module's docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = _as_path(path)
        self.config_path = self.path / CONFIG_FILE
        self.trials_path = self.path / TRIALS_FILE
        self.diagnostics_path = self.path / DIAGNOSTICS_FILE
        self.tensorboard_path = self.path / "tensorboard"

    @classmethod
    def check_new(cls, path: str | Path, *, force: bool = False) -> None:
        """Raises :class:`ConfigError` unless a new run may be created at ``path``: it does not
        exist, is an empty folder (or one of a first write cut short), or ``force`` is given and
        it is a felis run folder."""
        path = _as_path(path)
        if not path.exists() or _holds_only_leftovers(path):
            return
        if path.is_dir() and not any(path.iterdir()):
            return
        if not path.is_dir() or not (path / CONFIG_FILE).is_file():
            what = "a folder" if not path.is_dir() else f"a felis run folder (no {CONFIG_FILE})"
            raise ConfigError(
                f"{path} exists and is not {what}; refusing to use or replace it: choose "
                "another --run-dir"
            )
        if force:
            return
        folder = cls(path)
        # Either kind of checkpoint: felis's own, or an SB3 baseline's.
        sb3 = CheckpointStore(path / CHECKPOINTS_DIR, suffix=SB3_SUFFIX)
        if not folder.checkpoints().paths() and not sb3.paths():
            if folder.trial_count():
                raise ConfigError(
                    f"{_trials_without_checkpoint(folder)}: restore {CHECKPOINTS_DIR}/ from a "
                    "copy, replace the run with --force, or choose another --run-dir"
                )
            raise ConfigError(
                f"run folder {path} exists but has no checkpoint (it stopped before its "
                f"first): start it over with --resume {path}, replace it with --force, or "
                "choose another --run-dir"
            )
        raise ConfigError(
            f"run folder {path} exists: continue it with --resume {path}, replace it with "
            "--force, or choose another --run-dir"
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
        """The run's config.toml, which must spell out the whole run."""
        return load_config(self.config_path, spelt_out=True)

    def load_checkpoint(
        self,
        config: Config,
        *,
        kernels: Kernels = "auto",
        check: Callable[[Path, Agent, dict[str, Any]], None] | None = None,
    ) -> tuple[Path, Agent, dict[str, Any]]:
        """The run's newest intact checkpoint (``check`` as
        :meth:`~felis.checkpoint.CheckpointStore.load_newest`'s), its agent and metadata,
        checked against the run's ``config`` (:func:`check_agent`).

        Raises:
            CheckpointError: no checkpoint, none intact, or one of another run.
        """
        path, agent, meta = self.checkpoints().load_newest(kernels=kernels, check=check)
        check_agent(path, agent, meta, config, self.config_path)
        return path, agent, meta

    def write_config(self, text: str) -> None:
        atomic.write_text(self.config_path, text)

    def checkpoints(self, keep: int = 3) -> CheckpointStore:
        return CheckpointStore(self.path / CHECKPOINTS_DIR, keep=keep)

    def leftovers(self) -> list[Path]:
        """The temporary files of felis's writes in the folder that were killed midway (or are
        under way): :func:`felis.atomic.leftovers` of the files felis writes there."""
        return [
            p for sub, names in _WRITTEN.items() for p in atomic.leftovers(self.path / sub, names)
        ]

    def remove_leftovers(self, *, stacklevel: int) -> None:
        """Deletes :meth:`leftovers`, with a warning that names them; only where no write is
        under way (a resume). ``stacklevel`` as warnings.warn's, counted from the caller."""
        removed = self.leftovers()
        for path in removed:
            path.unlink(missing_ok=True)
        if removed:
            warnings.warn(
                "removed the temporary files of writes cut short: "
                + ", ".join(str(p) for p in removed),
                FelisWarning,
                stacklevel=stacklevel + 1,
            )

    def trial_count(self) -> int:
        """The trial rows of trials.csv, 0 if there is none (a row cut short counts: what
        starting the run over would lose)."""
        try:
            lines = self.trials_path.read_bytes().splitlines()
        except FileNotFoundError:
            return 0
        return sum(1 for line in lines[1:] if line.strip())


def _holds_only_leftovers(path: Path) -> bool:
    # A folder whose first write was killed: nothing in it but felis's temporary files (and
    # folders).
    files = [p for p in path.rglob("*") if not p.is_dir()]
    return path.is_dir() and bool(files) and set(files) == set(RunFolder(path).leftovers())


def env_dims(env: Any) -> tuple[int, int]:
    """The observation and action sizes of ``env``; :class:`ConfigError` unless its spaces are
    flat boxes."""
    obs, act = env.observation_space.shape, env.action_space.shape
    if len(obs) != 1 or len(act) != 1:
        raise ConfigError(
            f"felis' agents need flat Box spaces; the environment has observation shape {obs} "
            f"and action shape {act}"
        )
    return int(obs[0]), int(act[0])


def check_fits_env(what: Any, agent: Agent | Sb3Policy, env_id: str, env: Any) -> None:
    """Raises :class:`CheckpointError` unless ``agent`` (of ``what``) fits ``env``'s sizes."""
    obs_dim, act_dim = env_dims(env)
    if (agent.obs_dim, agent.act_dim) != (obs_dim, act_dim):
        raise CheckpointError(
            f"{what} holds an agent for {agent.obs_dim} observations and {agent.act_dim} "
            f"actions; {env_id} has {obs_dim} and {act_dim}"
        )


def check_agent(
    what: Any, agent: Agent, meta: dict[str, Any], config: Config, config_path: Any
) -> None:
    """Raises :class:`CheckpointError` unless the checkpoint ``what`` (its ``agent`` and
    ``meta``) is one of the run that ``config`` (read from ``config_path``) describes: the
    algorithm, environment and its options, settings and seed."""
    own = Config.from_toml(meta["config"], source=f"{what} (config)")
    recorded = {
        "algorithm": (agent.algorithm, config.algorithm),
        "env": (meta["env_id"], config.env),
        "env_options": (own.env_options, config.env_options),
        "seed": (agent.seed, config.seed),
    }
    recorded.update({name: (agent.settings.get(name), v) for name, v in config.settings.items()})
    for name, (held, said) in recorded.items():
        if held != said:
            raise CheckpointError(
                f"{what} is not a checkpoint of this run: it has {name} = {held!r}, but "
                f"{config_path} says {name} = {said!r}; restore config.toml if it was edited, "
                f"or move a checkpoint of another run out of {CHECKPOINTS_DIR}/"
            )


def check_new_budget(run: Path, done: int, total: int) -> None:
    """Raises :class:`ConfigError` if a resume's new budget of ``total`` steps is below the
    ``done`` steps of the run folder ``run``: checked before anything of the run changes."""
    if total < done:
        raise ConfigError(
            f"{run} is at step {done} already, past the new budget of {total} steps: give a "
            "larger --steps or --robot-hours (or none, to finish the run's own)"
        )


def check_starting_over(folder: RunFolder, *, stacklevel: int) -> None:
    """For a resume of a run with no checkpoint: warns that it is started over from its
    config.toml, which loses nothing while trials.csv holds no trial. ``stacklevel`` as
    warnings.warn's, counted from the caller.

    Raises:
        CheckpointError: trials.csv holds trials, which starting over would throw away.
    """
    if folder.trial_count():
        raise CheckpointError(
            f"{_trials_without_checkpoint(folder)}; restore {CHECKPOINTS_DIR}/ from a copy, or "
            f"start the run over with felis train --run-dir {folder.path} --force (its trials "
            "are lost)"
        )
    warnings.warn(
        f"{folder.path} has no checkpoint (the run stopped before its first one): "
        "starting it over from its config.toml",
        FelisWarning,
        stacklevel=stacklevel + 1,
    )


def _trials_without_checkpoint(folder: RunFolder) -> str:
    held = _trials(folder.trial_count())
    return f"{folder.trials_path} has {held} but {folder.path} has no checkpoint to continue from"


def _trials(count: int) -> str:
    return f"{count} trial" if count == 1 else f"{count} trials"


def policy_source(
    source: Any, *, kernels: Kernels = "auto"
) -> tuple[Agent | Sb3Policy, Config | None, int | None]:
    """An agent (an SB3 baseline's policy, of such a run), its run's config and the run's step
    count at the checkpoint, from an :class:`felis.Agent` (config and steps are ``None``), a
    run folder (its newest intact checkpoint) or a checkpoint file. A run folder's checkpoint,
    and a checkpoint file inside a run folder, are checked against the run's config.toml
    (:func:`check_agent`)."""
    if isinstance(source, Agent):
        return source, None, None
    path = Path(source)
    if path.is_dir():
        folder = RunFolder.open(path)
        config = folder.read_config()
        if is_baseline(config.algorithm):  # an SB3 run: its own checkpoints
            return load_policy(path / CHECKPOINTS_DIR, config)
        _, agent, meta = folder.load_checkpoint(config, kernels=kernels)
        return agent, config, int(meta["runner"]["steps"])
    folder = RunFolder(path.parent.parent)
    if is_sb3_checkpoint(path):
        in_run = path.parent.name == CHECKPOINTS_DIR and folder.config_path.is_file()
        return load_policy(path, folder.read_config() if in_run else None)
    agent, meta = load_agent(path, kernels=kernels)
    if path.parent.name == CHECKPOINTS_DIR and folder.config_path.is_file():
        config = folder.read_config()
        check_agent(path, agent, meta, config, folder.config_path)
    else:  # a checkpoint on its own: its own record of the run
        config = Config.from_toml(meta["config"], source=f"{path} (config)")
    return agent, config, int(meta["runner"]["steps"])


_LOG_ADVICE = "restore the file from a copy, or start the run afresh with --force"


class TrialLog:
    """``trials.csv`` (or ``diagnostics.csv``), a row appended and flushed as each trial ends.

    Args:
        path: The CSV file.
        keep_rows: ``None`` starts a new file; a number continues an existing one, cut after
            that many rows (the trials of the checkpoint being resumed).
        columns: The columns every row has, first; the header is the first row's keys.
        row: A trial's row.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        keep_rows: int | None = None,
        columns: tuple[str, ...] = TRIAL_COLUMNS,
        row: Callable[[Trial], dict[str, Any]] = Trial.row,
    ) -> None:
        self.path = Path(path)
        self._columns, self._row = columns, row
        self._header: list[str] | None = None
        if keep_rows is None:
            self.path.write_text("", encoding="utf-8")
        else:
            self._truncate(keep_rows)
        self._file = open(self.path, "a", newline="", encoding="utf-8")  # noqa: SIM115
        self._writer: Any = None
        if self._header is not None:
            self._writer = self._new_writer(self._header)

    def _new_writer(self, header: list[str]) -> Any:
        # LF line ends throughout: a resume rewrites the rows it keeps with LF, and the csv
        # module's default is CRLF
        # a run resumed from an older felis keeps its header: columns it lacks are left out
        return csv.DictWriter(
            self._file, fieldnames=header, restval="", extrasaction="ignore", lineterminator="\n"
        )

    def _truncate(self, rows: int) -> None:
        state = "empty"
        try:
            lines = self.path.read_text(encoding="utf-8").splitlines(keepends=True)
        except FileNotFoundError:
            lines, state = [], "missing"
        except (OSError, UnicodeDecodeError) as err:
            raise ConfigError(f"cannot read {self.path}: {err}; {_LOG_ADVICE}") from None
        if not lines:
            if rows == 0:
                return
            # Not a damaged header: there is no file, or nothing in it, to judge.
            raise ConfigError(
                f"{self.path} is {state} but the checkpoint counts {_trials(rows)}; restore it "
                "from a copy, or start the run afresh with --force"
            )
        self._check(lines[: rows + 1])
        if len(lines) - 1 < rows:
            have = len(lines) - 1
            raise ConfigError(
                f"{self.path} has {have} complete trials but the checkpoint has {rows}; the "
                "log does not belong to this checkpoint"
            )
        kept = lines[: rows + 1]
        if not kept[-1].endswith("\n"):  # a row cut short by a crash
            raise ConfigError(f"{self.path}: row {rows} is incomplete")
        self._header = next(csv.reader([kept[0]]))
        atomic.write_text(self.path, "".join(kept))

    def _check(self, lines: list[str]) -> None:
        # Every row that is kept: as felis wrote it, numbered from 1, under felis' header.
        try:
            table = list(csv.reader(lines))
        except csv.Error as err:
            raise ConfigError(f"{self.path} is damaged ({err}); {_LOG_ADVICE}") from None
        header = table[0] if table else []
        if tuple(header[: len(self._columns)]) != self._columns:
            raise ConfigError(
                f"{self.path} has a damaged header (it must start with "
                f"{','.join(self._columns[:3])},...); {_LOG_ADVICE}"
            )
        for number, row in enumerate(table[1:], 1):
            if len(row) != len(header) or row[0] != str(number):
                raise ConfigError(f"{self.path}: row {number} is damaged; {_LOG_ADVICE}")
            for key, cell in zip(header, row, strict=True):  # felis writes numbers only
                number_cell(self.path, number, key, cell, advice=_LOG_ADVICE)

    def append(self, trial: Trial) -> None:
        row = self._row(trial)
        if self._writer is None:
            self._header = [*self._columns, *(k for k in row if k not in self._columns)]
            self._writer = self._new_writer(self._header)
            self._writer.writeheader()
        self._writer.writerow(row)
        self._file.flush()

    def sync(self) -> None:
        """Makes the rows written so far durable (before a checkpoint that counts them)."""
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()


def diagnostics_log(path: str | Path, *, keep_rows: int | None = None) -> TrialLog:
    """``diagnostics.csv``: :data:`felis.diagnostics.DIAGNOSTIC_COLUMNS`, a row per trial."""
    return TrialLog(
        path, keep_rows=keep_rows, columns=DIAGNOSTIC_COLUMNS, row=Trial.diagnostics_row
    )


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
        # tensorboardX names an event file by the second it opens and the host: a session that
        # resumes within the second of the last one would overwrite its file (and every trial
        # the checkpoint kept). The nanosecond suffix keeps each session's file, and sorts them
        # in the order TensorBoard must read them (names of 19 digits until the year 2286).
        self._writer = SummaryWriter(
            str(directory),
            purge_step=purge_from,
            max_queue=1000,
            filename_suffix=f".{time.time_ns()}",
        )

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
        values.update({f"diagnostics/{k}": v for k, v in trial.diagnostics.items()})
        for tag, value in values.items():
            # NaN marks a column with no meaning for the learner (SB3's mean_k) or the trial (a
            # diagnosis not due): not a scalar to draw, and tensorboardX warns on each one.
            if not math.isnan(value):
                self._writer.add_scalar(tag, float(value), trial.trial)

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()
