"""Per-trial records: the row the runner keeps of each trial (:class:`Trial`), the per-trial CSV
it is written to, and those CSVs read back as columns, with the moving average that turns them
into curves.

The runner (:mod:`felis.runner`) makes one :class:`Trial` per trial; run folders
(:mod:`felis.runs`) and :func:`write_trials_csv` write them; ``felis plot`` (:mod:`felis.plots`)
and the paper's analysis (:mod:`felis.experiments.analysis`) read them here.
"""

from __future__ import annotations

import csv
import gzip
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from felis import atomic
from felis.errors import FelisError

__all__ = [
    "SPEED_KEYS",
    "LINK_COLUMNS",
    "TIMING_COLUMNS",
    "TRIAL_COLUMNS",
    "Trial",
    "diagnostics_beside",
    "find_diagnostics",
    "kept_diagnostics_name",
    "load_diagnostics",
    "load_trials",
    "moving_average",
    "number",
    "response_times",
    "run_label",
    "trial_rows",
    "write_trials_csv",
]

#: ``info`` keys that give the robot's forward speed, first found wins (felis/HalfCheetah-v0
#: reports its speed term as ``reward_speed``; Gymnasium's MuJoCo tasks report ``x_velocity``).
SPEED_KEYS = ("reward_speed", "x_velocity")


@dataclass
class Trial:
    """One trial's summary: a row of the per-trial CSV.

    The first ten fields are those of the pilot's CSV files. ``terms`` holds the mean per step of
    each reward term the environment reports in ``info`` (keys ``reward_*``); they are columns of
    their own in the CSV.
    """

    trial: int
    robot_time: float  # seconds of robot time at the trial's end, over the whole run
    steps: int
    mean_reward: float  # per step
    mean_speed: float  # m/s, from info (SPEED_KEYS) where the environment reports it, else NaN
    replays: int  # done during the trial
    mean_k: float  # mean K drawn by those replays
    capped_share: float  # share of the replays' terms whose density-ratio product was capped
    mean_abs_d: float  # mean |d| (or |z|) over those terms
    wall_time: float  # wall-clock seconds since the run started, over every resume
    deadline_misses: int = 0  # real-time clock: control periods whose work overran
    terms: dict[str, float] = field(default_factory=dict)
    replays_due: int = 0  # nu(t) summed over the trial's steps (not a CSV column)
    #: the row of diagnostics.csv (felis.diagnostics) but its first two columns
    diagnostics: dict[str, float] = field(default_factory=dict)
    #: real-time clock: the runner's response times (:func:`response_times`), columns of their
    #: own after the reward terms; empty in the simulated clock
    timing: dict[str, float] = field(default_factory=dict)

    def row(self) -> dict[str, Any]:
        """The CSV row: the fields, with each reward term and timing figure as a column of its
        own."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name in TRIAL_COLUMNS}
        out.update(self.terms)
        out.update(self.timing)
        return out

    def diagnostics_row(self) -> dict[str, Any]:
        """The row of diagnostics.csv (a network column left out is an empty cell)."""
        return {"trial": self.trial, "robot_time": self.robot_time, **self.diagnostics}


#: The CSV columns every run has, in order; reward-term columns follow, then in the real-time
#: clock the timing columns (:data:`TIMING_COLUMNS`).
TRIAL_COLUMNS = tuple(
    f.name for f in fields(Trial) if f.name not in ("terms", "replays_due", "diagnostics", "timing")
)

#: The timing columns of a trial in the real-time clock: the runner's response time (from a
#: state's arrival to its command leaving, act included) over the trial's steps, in ms.
TIMING_COLUMNS = ("response_ms_median", "response_ms_p99", "response_ms_max")
#: A robot across a link (one with ``accounts()``, as felis.robot.link.RemoteRobot): per trial,
#: ticks the robot ran on a stale command, ticks lost on the way, watchdog trips, and bad
#: messages dropped on either side; the robot's counter of each, as the link reports it.
LINK_COLUMNS = {
    "late_commands": ("late",),
    "lost_messages": ("lost",),
    "watchdog_trips": ("trips",),
    "bad_messages": ("rejected_by_robot", "dropped"),
}


def response_times(seconds: Sequence[float]) -> dict[str, float]:
    """The timing columns of a trial whose steps took these response times (none: no
    columns, as in the simulated clock)."""
    if not seconds:
        return {}
    ms = np.asarray(seconds, dtype=np.float64) * 1e3
    values = (np.median(ms), np.percentile(ms, 99), ms.max())
    return {k: round(float(v), 4) for k, v in zip(TIMING_COLUMNS, values, strict=True)}


def trial_rows(trials: Sequence[Trial]) -> tuple[list[str], list[dict[str, Any]]]:
    """The CSV header and rows of ``trials`` (a column some trials lack is empty in them)."""
    terms = list(trials[0].terms) if trials else []
    timing = [c for c in (*TIMING_COLUMNS, *LINK_COLUMNS) if any(c in t.timing for t in trials)]
    return [*TRIAL_COLUMNS, *terms, *timing], [t.row() for t in trials]


def write_trials_csv(path: str | Path, trials: Sequence[Trial]) -> None:
    """Writes the per-trial records atomically (:func:`felis.atomic.write_text`)."""
    header, rows = trial_rows(trials)
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=header, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic.write_text(path, text.getvalue())


def load_trials(source: str | Path) -> tuple[str, dict[str, np.ndarray]]:
    """The numeric columns of a run folder's ``trials.csv`` (or of a CSV file with at least the
    ``trial`` and ``mean_reward`` columns, gzipped if its name ends in ``.gz``), and a label for
    it: the run folder's name, or the file's. An empty cell reads as NaN; a column whose first
    cell is not a number is left out (text); a last line without its newline (a row still being
    written) is left out.

    Raises:
        FelisError: the file cannot be read, has no trials, lacks those columns, or has a cell
            that is not a number in a numeric column.
    """
    return _load_columns(source, "trials.csv", "mean_reward")


def load_diagnostics(source: str | Path) -> tuple[str, dict[str, np.ndarray]]:
    """As :func:`load_trials`, for a run folder's ``diagnostics.csv`` (:mod:`felis.diagnostics`)
    or a CSV file with its ``trial`` and ``robot_time`` columns."""
    return _load_columns(source, "diagnostics.csv", "robot_time")


def kept_diagnostics_name(name: str) -> str:
    """The file name of the diagnostics kept beside a run's per-trial CSV ``NAME.csv`` or
    ``NAME-trials.csv`` (without ``.gz``): ``NAME-diagnostics.csv``."""
    return f"{name}-diagnostics.csv"


def diagnostics_beside(trials_csv: str | Path) -> list[Path]:
    """Where the diagnostics of the per-trial CSV `trials_csv` would be, gzipped or not: a run
    folder's ``diagnostics.csv`` beside its ``trials.csv``, or :func:`kept_diagnostics_name`."""
    path = Path(trials_csv)
    base = path.name.removesuffix(".gz").removesuffix(".csv")
    if base == "trials":
        name = "diagnostics.csv"
    else:
        name = kept_diagnostics_name(base.removesuffix("-trials"))
    return [path.with_name(name), path.with_name(name + ".gz")]


def find_diagnostics(source: str | Path) -> Path | None:
    """The diagnostics CSV of a run folder or per-trial CSV `source` (:func:`diagnostics_beside`),
    or ``None`` where it has none."""
    path = Path(source)
    candidates = [path / "diagnostics.csv"] if path.is_dir() else diagnostics_beside(path)
    return next((c for c in candidates if c.is_file()), None)


def _load_columns(source: str | Path, name: str, column: str) -> tuple[str, dict[str, np.ndarray]]:
    path = Path(source)
    csv_path = path / name if path.is_dir() else path
    opener = gzip.open if csv_path.suffix == ".gz" else open  # the committed results' CSVs
    try:
        with opener(csv_path, "rt", newline="", encoding="utf-8") as f:
            text = f.read()
    except (OSError, EOFError, UnicodeDecodeError) as err:
        raise FelisError(f"cannot read trials from {source}: {err}") from None
    # A last line without its newline is a row still being written (a live run): left out.
    rows = list(csv.DictReader(io.StringIO(text[: text.rfind("\n") + 1], newline="")))
    if not rows:
        raise FelisError(f"{csv_path} has no trials yet")
    if "trial" not in rows[0] or column not in rows[0]:
        raise FelisError(f"{csv_path} is not a per-trial CSV (no trial and {column} columns)")
    columns = {}
    for key in rows[0]:
        if key is None:  # cells past the header's end
            continue
        if key not in ("trial", column) and not _is_number(rows[0][key]):
            continue  # a column of text
        columns[key] = np.array([number(csv_path, i, key, r[key]) for i, r in enumerate(rows, 1)])
    return run_label(path), columns


def _is_number(cell: str | None) -> bool:
    try:
        float(cell or "nan")
    except ValueError:
        return False
    return True


def number(
    csv_path: Path,
    row: int,
    key: str,
    cell: str | None,
    *,
    advice: str = "restore the file from a copy, or leave the row out",
) -> float:
    """The value of the cell of column ``key`` in data row ``row`` (from 1) of ``csv_path``: an
    empty cell is NaN (a value a trial has not got); anything else must be a number.

    Raises:
        FelisError: the cell is missing (``None``) or not a number; the message names the row,
            the column and the value, and ends with ``advice``.
    """
    if cell is not None:
        try:
            return float(cell or math.nan)
        except ValueError:
            pass
    what = f"no {key} cell" if cell is None else f"{key} = {cell!r}, not a number"
    raise FelisError(f"{csv_path} is damaged: row {row} has {what}; {advice}")


def run_label(source: str | Path) -> str:
    """A run's label: its run folder's name, or its CSV file's without ``.csv[.gz]``."""
    path = Path(source)
    return path.name if path.is_dir() else Path(path.name.removesuffix(".gz")).stem


def moving_average(values: np.ndarray, window: int, *, partial: bool = True) -> np.ndarray:
    """The mean of each value and the ``window - 1`` before it.

    With ``partial`` one mean per value, of the fewer values there are at the start (a curve
    from the first trial on); without, only the full windows: element ``i`` is the mean of
    values ``i`` to ``i + window - 1`` (empty when there are fewer than ``window`` values).
    """
    if window < 1:
        raise FelisError(f"the window must be at least 1 trial, got {window}")
    values = np.asarray(values, dtype=np.float64)
    if len(values) >= window:
        full = np.convolve(values, np.ones(window) / window, mode="valid")
    else:
        full = np.empty(0)
    if not partial:
        return full
    head = values[: window - 1]
    return np.concatenate([np.cumsum(head) / np.arange(1, len(head) + 1), full])
