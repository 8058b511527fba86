"""From per-trial records to the paper's curves and to the results table.

A run is the per-trial CSV the runner writes (columns of :class:`felis.trials.Trial`). The
paper's Fig. 2 averages consecutive trials into points and runs into a curve with a one-sigma
band; the table asks when each run first reaches a fixed level of the mean reward per step, with
runs that never do marked censored, never dropped (:mod:`felis.experiments.statistics` counts
them as never reaching it).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from felis.errors import FelisError
from felis.trials import load_trials, moving_average

SECONDS_PER_HOUR = 3600.0


@dataclass(frozen=True)
class Run:
    """One run's per-trial records, as arrays of equal length."""

    name: str
    trial: np.ndarray
    robot_time: np.ndarray  # seconds at each trial's end
    mean_reward: np.ndarray  # per step, over the trial
    wall_time: np.ndarray  # seconds since the run started

    @property
    def robot_hours(self) -> float:
        return float(self.robot_time[-1]) / SECONDS_PER_HOUR if len(self.robot_time) else 0.0

    @property
    def real_time_factor(self) -> float:
        """Robot seconds per wall second over the whole run, from its last trial (NaN where
        the wall time was not recorded)."""
        wall = float(self.wall_time[-1]) if len(self.wall_time) else math.nan
        if not (math.isfinite(wall) and wall > 0):
            return math.nan
        return float(self.robot_time[-1]) / wall


def markdown_table(head: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """A Markdown table of `head` and `rows` of cells, one line each, ending in a newline."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def load_run(path: str | Path, name: str | None = None) -> Run:
    """Reads a per-trial CSV (:func:`felis.trials.load_trials`); a file without trials, or
    without the columns, is an error."""
    path = Path(path)
    _, columns = load_trials(path)
    return run_of_columns(name or path.parent.name, columns, source=path)


def run_of_columns(name: str, columns: dict[str, np.ndarray], source: str | Path) -> Run:
    """A :class:`Run` of the columns :func:`felis.trials.load_trials` read from `source`."""
    needed = ("trial", "robot_time", "mean_reward")
    if any(k not in columns for k in needed):
        raise FelisError(f"{source} has no trials with columns {', '.join(needed)}")
    rows = len(columns["trial"])
    return Run(
        name=name,
        trial=columns["trial"],
        robot_time=columns["robot_time"],
        mean_reward=columns["mean_reward"],
        wall_time=columns.get("wall_time", np.full(rows, np.nan)),
    )


@dataclass(frozen=True)
class Curve:
    """Points of averaged consecutive trials, averaged over runs, with the one-sigma band."""

    trial: np.ndarray  # trial number at the end of each point's block
    robot_hours: np.ndarray  # mean over runs of the block's end time
    mean: np.ndarray
    sigma: np.ndarray  # standard deviation across runs of the block averages
    runs: int


def learning_curve(runs: list[Run], trials_per_point: int) -> Curve:
    """Fig. 2's curves: each point averages `trials_per_point` consecutive trials of a run; the
    curve averages the runs, over the blocks that every run completed."""
    if not runs or trials_per_point < 1:
        raise ValueError("need at least one run and trials_per_point >= 1")
    blocks = min(len(r.mean_reward) for r in runs) // trials_per_point
    if blocks == 0:
        raise ValueError(f"the shortest run has fewer than {trials_per_point} trials")
    n = blocks * trials_per_point
    points = np.array([r.mean_reward[:n].reshape(blocks, -1).mean(axis=1) for r in runs])
    ends = np.array([r.robot_time[trials_per_point - 1 : n : trials_per_point] for r in runs])
    return Curve(
        trial=np.arange(1, blocks + 1) * trials_per_point,
        robot_hours=ends.mean(axis=0) / SECONDS_PER_HOUR,
        mean=points.mean(axis=0),
        sigma=points.std(axis=0, ddof=1) if len(runs) > 1 else np.zeros(blocks),
        runs=len(runs),
    )


@dataclass(frozen=True)
class Crossing:
    """When a run first reached the level, or, censored, how long it ran without reaching it."""

    robot_hours: float
    trials: float
    censored: bool


def first_crossing(run: Run, level: float, window: int) -> Crossing:
    """The first trial at which the mean reward per step, averaged over the last `window`
    trials, reaches `level`. A run that never does is censored at its length."""
    hits = np.flatnonzero(moving_average(run.mean_reward, window, partial=False) >= level)
    if hits.size:
        k = int(hits[0]) + window - 1  # index of the trial that completes the window
        return Crossing(float(run.robot_time[k]) / SECONDS_PER_HOUR, float(run.trial[k]), False)
    return Crossing(run.robot_hours, float(run.trial[-1]) if len(run.trial) else 0.0, True)


@dataclass(frozen=True)
class Peak:
    """A run's best and final level: whether it holds what it learned."""

    best: float  # the highest mean reward per step over `window` consecutive trials
    best_robot_hours: float  # when the best window ended
    last: float  # the mean over the run's last `window` trials


def peak_and_last(run: Run, window: int) -> Peak:
    """The best and the last mean reward per step over `window` consecutive trials (NaN for a
    run shorter than the window)."""
    moving = moving_average(run.mean_reward, window, partial=False)
    if not moving.size:
        return Peak(float("nan"), float("nan"), float("nan"))
    k = int(np.argmax(moving))
    at = float(run.robot_time[k + window - 1]) / SECONDS_PER_HOUR
    return Peak(float(moving[k]), at, float(moving[-1]))
