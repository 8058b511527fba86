"""``felis plot``: learning curves of one or more runs from their per-trial CSV files.

As in the paper's Fig. 2, a curve is the average reward per step of each trial, averaged over a
window of consecutive trials, against the trial number (or robot hours). Any ``trials.csv``
written by felis works, and so does a CSV with the pilot's columns (``trial``, ``robot_time``,
``mean_reward``, ...).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from felis.errors import FelisError

__all__ = ["X_AXES", "learning_curves", "load_trials", "moving_average"]

#: x-axis choices: the CSV column and its label.
X_AXES = {
    "trial": ("trial", "trial"),
    "robot-hours": ("robot_time", "robot time (hours)"),
}

_LABELS = {
    "mean_reward": "average reward per step",
    "mean_speed": "average speed (m/s)",
    "capped_share": "share of capped products",
    "mean_abs_d": "mean |d|",
    "mean_k": "mean K",
    "replays": "replays per trial",
    "deadline_misses": "deadline misses per trial",
}


def load_trials(source: str | Path) -> tuple[str, dict[str, np.ndarray]]:
    """The columns of a run folder's ``trials.csv`` (or of a CSV file) and a label for it."""
    path = Path(source)
    csv_path = path / "trials.csv" if path.is_dir() else path
    try:
        with open(csv_path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except OSError as err:
        raise FelisError(f"cannot read trials from {source}: {err}") from None
    if not rows:
        raise FelisError(f"{csv_path} has no trials yet")
    if "trial" not in rows[0] or "mean_reward" not in rows[0]:
        raise FelisError(f"{csv_path} is not a per-trial CSV (no trial and mean_reward columns)")
    columns = {}
    for key in rows[0]:
        try:
            columns[key] = np.array([float(r[key]) for r in rows])
        except (TypeError, ValueError):
            continue  # a column that is not numeric
    label = path.name if path.is_dir() else path.stem
    return label, columns


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Mean of each value and the ``window - 1`` before it (fewer at the start)."""
    window = max(1, int(window))
    sums = np.cumsum(np.insert(values.astype(np.float64), 0, 0.0))
    counts = np.minimum(np.arange(1, len(values) + 1), window)
    return (sums[1:] - sums[np.maximum(np.arange(1, len(values) + 1) - window, 0)]) / counts


def learning_curves(
    sources: Sequence[str | Path],
    *,
    x: str = "trial",
    y: Sequence[str] = ("mean_reward", "mean_speed"),
    window: int = 100,
    labels: Sequence[str] | None = None,
    title: str | None = None,
) -> Any:
    """A matplotlib Figure with one panel per ``y`` column and one curve per source.

    Args:
        sources: Run folders or per-trial CSV files.
        x: ``"trial"`` or ``"robot-hours"``.
        y: Columns to plot, e.g. ``mean_reward``, ``mean_speed``, ``reward_head``.
        window: Trials each point averages (the paper's Fig. 2 uses 100 for Replaying BAC).
        labels: Legend labels (the run folders' names by default).
        title: The figure's title.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if x not in X_AXES:
        raise FelisError(f"x must be one of {', '.join(X_AXES)}, got {x!r}")
    if not sources:
        raise FelisError("plot needs at least one run folder or CSV file")
    if labels is not None and len(labels) != len(sources):
        raise FelisError(f"{len(labels)} labels for {len(sources)} runs")
    runs = [load_trials(s) for s in sources]
    shown = [c for c in y if any(c in cols for _, cols in runs)]
    missing = [c for c in y if c not in shown]
    if not shown:
        raise FelisError(f"none of the columns {', '.join(y)} is in the runs")
    x_key, x_label = X_AXES[x]
    fig = Figure(figsize=(7.5, 2.6 * len(shown) + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(shown), 1, sharex=True, squeeze=False)[:, 0]
    for i, (label, cols) in enumerate(runs):
        xs = cols[x_key] / 3600.0 if x_key == "robot_time" else cols[x_key]
        name = labels[i] if labels is not None else label
        for ax, column in zip(axes, shown, strict=True):
            if column in cols:
                ax.plot(xs, moving_average(cols[column], window), label=name, linewidth=1.4)
    for ax, column in zip(axes, shown, strict=True):
        ax.set_ylabel(_LABELS.get(column, column))
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel(x_label)
    if len(runs) > 1:
        axes[0].legend(fontsize=8)
    caption = title or f"learning curves (each point averages {window} trials)"
    if missing:
        caption += f"; not in the runs: {', '.join(missing)}"
    fig.suptitle(caption, fontsize=10)
    return fig
