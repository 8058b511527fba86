"""``felis summary``: a Markdown table of how fast runs learned and whether they held it.

For each run (a run folder or a per-trial CSV): the robot hours until the mean reward per step,
averaged over ``window`` consecutive trials, first reached each level (a run that never did is
marked "not reached" with its length, never dropped), the best and the last such mean, and the
wall time and real-time factor of the run. The same measures as the results tables of
``felis reproduce`` (:mod:`felis.experiments.analysis`), for any runs at hand, such as pilots.

With marks (``--at``), a second table says where each run stood at those robot hours: the mean
over each window of the trials that had ended by the mark, and the median of chosen columns of
its ``diagnostics.csv`` (:mod:`felis.diagnostics`) over the diagnoses shortly before the mark.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from felis.errors import FelisError
from felis.experiments.analysis import (
    SECONDS_PER_HOUR,
    Run,
    first_crossing,
    markdown_table,
    peak_and_last,
    run_of_columns,
)
from felis.trials import find_diagnostics, load_diagnostics, load_trials

__all__ = ["marks_table", "summary_table"]

# How far past a run's last trial a mark still counts as in the run (robot hours): a run of a
# 7-hour budget stops within a trial of 7 hours, and its 7-hour mark is the run's end.
PAST_THE_END = 0.01


def summary_table(
    sources: Sequence[str | Path],
    levels: Sequence[float] = (1.0,),
    windows: Sequence[int] = (20, 100),
    marks: Sequence[float] = (),
    diagnostics: Sequence[str] = (),
    span: float = 0.1,
) -> str:
    """The table, one row per run of `sources`, a column per window and level; with `marks`,
    :func:`marks_table` of the same runs after it (each run's trials read once for both).

    Raises:
        FelisError: no runs, a level that is not a finite number, a window below 1, a source
            that is not a run folder or per-trial CSV, or what :func:`marks_table` raises.
    """
    _check_runs_and_windows(sources, windows)
    if not levels or any(not math.isfinite(x) for x in levels):
        raise FelisError(f"levels must be finite numbers, got {list(levels)}")
    if diagnostics and not marks:
        raise FelisError("diagnostics summarise the runs at marks: give them with --at HOURS")
    if marks:
        _check_marks(marks, span)
    runs = _read(sources)
    widest = max(windows)
    head = ["run", "robot hours", "trials"]
    head += [f"{w} trials reach {x:g}" for w in windows for x in levels]
    head += [f"best {widest} (robot hours)", f"last {widest}", "wall hours", "real-time factor"]
    rows = []
    for _, run in runs:
        cells = [run.name, f"{run.robot_hours:.3f}", str(len(run.trial))]
        for w in windows:
            for x in levels:
                c = first_crossing(run, x, w)
                cells.append(
                    f"not reached (>= {c.robot_hours:.3f})"
                    if c.censored
                    else f"{c.robot_hours:.3f}"
                )
        peak = peak_and_last(run, widest)
        if math.isnan(peak.best):
            cells += [f"fewer than {widest} trials", ""]
        else:
            cells += [f"{peak.best:.2f} ({peak.best_robot_hours:.3f})", f"{peak.last:.2f}"]
        if math.isfinite(run.real_time_factor):
            wall_hours = float(run.wall_time[-1]) / SECONDS_PER_HOUR
            cells += [f"{wall_hours:.3f}", f"{run.real_time_factor:.2f}x"]
        else:
            cells += ["not recorded", ""]
        rows.append(cells)
    table = markdown_table(head, rows)
    if marks:
        table += "\n" + _marks_of(runs, marks, windows, diagnostics, span)
    return table


def marks_table(
    sources: Sequence[str | Path],
    marks: Sequence[float],
    windows: Sequence[int] = (20, 100),
    diagnostics: Sequence[str] = (),
    span: float = 0.1,
) -> str:
    """The table of where each run of `sources` stood at each robot-hour mark of `marks`: a
    row per run and mark, with the mean reward per step over each window's last trials ended
    by the mark, and the median of each column of `diagnostics` over the diagnoses in the
    `span` robot hours up to the mark (a run folder's ``diagnostics.csv``; for a per-trial CSV
    ``NAME-trials.csv[.gz]`` or ``NAME.csv[.gz]``, the ``NAME-diagnostics.csv[.gz]`` beside it;
    "not recorded" for a run without them, beside runs with them). A mark more than
    :data:`PAST_THE_END` past a run's last trial is left out of its rows.

    Raises:
        FelisError: no runs or marks, a mark or span that is not a positive number, a window
            below 1, a source that is not a run, diagnostics that no run has, or a column that a
            run's diagnostics lack.
    """
    _check_runs_and_windows(sources, windows)
    _check_marks(marks, span)
    return _marks_of(_read(sources), marks, windows, diagnostics, span)


def _marks_of(
    runs: Sequence[tuple[str | Path, Run]],
    marks: Sequence[float],
    windows: Sequence[int],
    diagnostics: Sequence[str],
    span: float,
) -> str:
    head = ["run", "robot hours"] + [f"mean of last {w} trials" for w in windows]
    head += [f"{name} (median over {span:g} h)" for name in diagnostics]
    diagnoses = [_diagnostics_of(source, diagnostics) if diagnostics else {} for source, _ in runs]
    if diagnostics and all(d is None for d in diagnoses):
        raise FelisError(
            "none of the runs has a diagnostics.csv (a run folder's, or NAME-diagnostics.csv[.gz] "
            "beside a NAME-trials.csv[.gz] or NAME.csv[.gz]): train with --diagnose-every N to "
            "record them"
        )
    rows = []
    for (_, run), diagnosed in zip(runs, diagnoses, strict=True):
        hours = run.robot_time / SECONDS_PER_HOUR
        for mark in sorted(marks):
            if mark > run.robot_hours + PAST_THE_END:
                continue
            ended = int(np.searchsorted(hours, mark, side="right"))  # trials ended by the mark
            cells = [run.name, f"{mark:g}"]
            for w in windows:
                cells.append(
                    f"{run.mean_reward[ended - w : ended].mean():.2f}"
                    if ended >= w
                    else f"fewer than {w} trials"
                )
            if diagnosed is None:  # a run without diagnoses, beside runs with them
                cells += ["not recorded"] * len(diagnostics)
            elif diagnosed:
                at = diagnosed["robot_time"] / SECONDS_PER_HOUR
                near = (at > mark - span) & (at <= mark)
                for name in diagnostics:
                    values = diagnosed[name][near]
                    values = values[np.isfinite(values)]
                    cells.append(f"{np.median(values):.3g}" if len(values) else "none")
            rows.append(cells)
    return markdown_table(head, rows)


def _read(sources: Sequence[str | Path]) -> list[tuple[str | Path, Run]]:
    return [(source, run_of_columns(*load_trials(source), source)) for source in sources]


def _check_marks(marks: Sequence[float], span: float) -> None:
    if not marks or any(not (math.isfinite(m) and m > 0) for m in marks):
        raise FelisError(f"marks must be robot hours > 0, got {list(marks)}")
    if not (math.isfinite(span) and span > 0):
        raise FelisError(f"the span must be robot hours > 0, got {span}")


def _diagnostics_of(source: str | Path, names: Sequence[str]) -> dict[str, np.ndarray] | None:
    """The diagnoses of the run at `source` (None where it has none), with the columns `names`."""
    found = find_diagnostics(source)
    if found is None:
        return None
    _, columns = load_diagnostics(found)
    unknown = [name for name in names if name not in columns]
    if unknown:
        raise FelisError(
            f"{found} has no column {', '.join(unknown)}; its columns: {', '.join(sorted(columns))}"
        )
    return columns


def _check_runs_and_windows(sources: Sequence[str | Path], windows: Sequence[int]) -> None:
    if not sources:
        raise FelisError("give at least one run folder or per-trial CSV")
    if not windows or any(w < 1 for w in windows):
        raise FelisError(f"windows must be whole numbers >= 1, got {list(windows)}")
