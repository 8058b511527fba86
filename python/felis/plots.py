"""``felis plot``: learning curves of one or more runs from their per-trial CSV files.

As in the paper's Fig. 2, a curve is the average reward per step of each trial, averaged over a
window of consecutive trials, against the trial number (or robot hours). Any ``trials.csv``
written by felis works, and so does a CSV with the pilot's columns (``trial``, ``robot_time``,
``mean_reward``, ...).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from felis.diagnostics import DIAGNOSTIC_COLUMNS
from felis.errors import FelisError
from felis.trials import (
    find_diagnostics,
    load_diagnostics,
    load_trials,
    moving_average,
    run_label,
)

__all__ = ["DIAGNOSTICS", "X_AXES", "learning_curves"]

#: The columns ``felis plot --diagnostics`` draws by default: all of diagnostics.csv's.
DIAGNOSTICS = DIAGNOSTIC_COLUMNS[2:]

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
    "mean_ln_product": "mean ln product (last term)",
    "capped_replay_share": "share of replays capped",
    "mean_first_capped": "first capped term k",
    "mean_age": "age of replayed tuple (steps)",
    "trial_end_share": "share stopped at a trial end",
    "newest_share": "share stopped at the newest",
    "critic_error": "mean V(s) - G",
    "critic_abs_error": "mean |V(s) - G|",
    "policy_drift": "policy drift mean |dmu|",
    "saturation": "share of |mu| > action bound",
    "response_ms_median": "response time, median (ms)",
    "response_ms_p99": "response time, 99th percentile (ms)",
    "response_ms_max": "response time, longest (ms)",
    "late_commands": "late commands per trial",
    "lost_messages": "lost messages per trial",
    "watchdog_trips": "watchdog trips per trial",
    "bad_messages": "bad messages per trial",
}


def learning_curves(
    sources: Sequence[str | Path],
    *,
    x: str = "trial",
    y: Sequence[str] = ("mean_reward", "mean_speed"),
    window: int = 100,
    labels: Sequence[str] | None = None,
    title: str | None = None,
    diagnostics: bool = False,
) -> Any:
    """A matplotlib Figure with one panel per ``y`` column and one curve per source.

    With ``diagnostics`` the columns come from the runs' ``diagnostics.csv`` (for a per-trial
    CSV, the diagnostics kept beside it, or the CSV itself if it holds diagnostics); those measured
    every few trials (the networks') are averaged over their own points, as many as fall in
    ``window`` trials.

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
    runs = [_load_diagnostics(s) if diagnostics else load_trials(s) for s in sources]
    shown = [c for c in y if any(c in cols for _, cols in runs)]
    missing = [c for c in y if c not in shown]
    if not shown:
        raise FelisError(f"none of the columns {', '.join(y)} is in the runs")
    x_key, x_label = X_AXES[x]
    across = 2 if len(shown) > 4 else 1  # many diagnostics: two panels a row
    down = -(-len(shown) // across)
    fig = Figure(figsize=(7.5 * across, 2.3 * down + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.subplots(down, across, sharex=True, squeeze=False)
    for ax in grid.flat[len(shown) :]:
        ax.set_visible(False)
    axes = list(grid.flat[: len(shown)])
    for i, (label, cols) in enumerate(runs):
        xs = cols[x_key] / 3600.0 if x_key == "robot_time" else cols[x_key]
        name = labels[i] if labels is not None else label
        for ax, column in zip(axes, shown, strict=True):
            if column in cols:
                curve = (
                    _curve(xs, cols[column], window)
                    if diagnostics
                    else (xs, moving_average(cols[column], window))
                )
                ax.plot(*curve, label=name, linewidth=1.4)
    for ax, column in zip(axes, shown, strict=True):
        ax.set_ylabel(_LABELS.get(column, column))
        ax.grid(True, alpha=0.3)
    for column_axes in grid.T:  # the x axis under each column's lowest panel
        lowest = [ax for ax in column_axes if ax.get_visible()][-1]
        lowest.set_xlabel(x_label)
        lowest.xaxis.set_tick_params(labelbottom=True)
    if len(runs) > 1:
        axes[0].legend(fontsize=8)
    kind = "diagnostics" if diagnostics else "learning curves"
    caption = title or f"{kind} (each point averages {window} trials)"
    if missing:
        caption += f"; not in the runs: {', '.join(missing)}"
    fig.suptitle(caption, fontsize=10)
    return fig


def _load_diagnostics(source: str | Path) -> tuple[str, dict[str, np.ndarray]]:
    """The diagnostics of a run folder, of the per-trial CSV `source` (kept beside it, and
    labelled as the trials are), or of `source` itself if it is a diagnostics CSV."""
    found = None if Path(source).is_dir() else find_diagnostics(source)
    if found is None:
        return load_diagnostics(source)
    return run_label(source), load_diagnostics(found)[1]


def _curve(xs: np.ndarray, ys: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """The moving average of the measured points of a column (empty cells left out), over as
    many of them as fall in ``window`` trials."""
    kept = np.isfinite(ys)
    if kept.all():
        return xs, moving_average(ys, window)
    per_point = len(ys) / max(1, int(kept.sum()))
    return xs[kept], moving_average(ys[kept], max(1, round(window / per_point)))
