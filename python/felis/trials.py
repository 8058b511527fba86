"""Per-trial records read back: a run's ``trials.csv`` as columns, and the moving average that
turns them into curves.

The runner writes one row per trial (:class:`felis.runner.Trial`); ``felis plot``
(:mod:`felis.plots`) and the paper's analysis (:mod:`felis.experiments.analysis`) read them here.
"""

from __future__ import annotations

import csv
import gzip
import math
from pathlib import Path

import numpy as np

from felis.errors import FelisError

__all__ = [
    "diagnostics_beside",
    "find_diagnostics",
    "kept_diagnostics_name",
    "load_diagnostics",
    "load_trials",
    "moving_average",
    "run_label",
]


def load_trials(source: str | Path) -> tuple[str, dict[str, np.ndarray]]:
    """The numeric columns of a run folder's ``trials.csv`` (or of a CSV file with at least the
    ``trial`` and ``mean_reward`` columns, gzipped if its name ends in ``.gz``), and a label for
    it: the run folder's name, or the file's. An empty cell reads as NaN; a column that is not
    numeric is left out.

    Raises:
        FelisError: the file cannot be read, has no trials, or lacks those columns.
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
            rows = list(csv.DictReader(f))
    except (OSError, EOFError, UnicodeDecodeError) as err:
        raise FelisError(f"cannot read trials from {source}: {err}") from None
    if not rows:
        raise FelisError(f"{csv_path} has no trials yet")
    if "trial" not in rows[0] or column not in rows[0]:
        raise FelisError(f"{csv_path} is not a per-trial CSV (no trial and {column} columns)")
    columns = {}
    for key in rows[0]:
        try:
            columns[key] = np.array([float(r[key] or math.nan) for r in rows])
        except (TypeError, ValueError):
            continue  # a column that is not numeric
    return run_label(path), columns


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
