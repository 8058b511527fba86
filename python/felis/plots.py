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

from felis.errors import FelisError
from felis.trials import load_trials, moving_average

__all__ = ["X_AXES", "learning_curves"]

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
