"""The tables and figure of ``felis reproduce robot``: how soon each learner reaches the
levels on the served Half-Cheetah beside the simulated clock, and what the link and the
real-time loop did (:mod:`felis.experiments.robot`).

Per setting: the baselines report's tables (:func:`comparison.task_table`: robot hours to a
20-trial mean of 1.0 and 2.5 reward per step, IQM and interval over the seeds, and each run's
row), then the accounts from each run's trials.csv: the worst trial's 99th percentile of the
runner's response time (median over the runs), and over all the runs' steps the shares of late
commands, lost messages and missed deadlines, the watchdog trips and the updates per step.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from felis import atomic
from felis.experiments import robot
from felis.experiments.analysis import markdown_table
from felis.experiments.comparison import (
    Measured,
    load_measured,
    runs_rows,
    task_figure,
    task_table,
)
from felis.experiments.kept import Finished, check_keepable, finished_runs, keep
from felis.experiments.report import provenance
from felis.experiments.statistics import describe_method
from felis.experiments.sweep import read_own_sweep

_LEARNER_LABELS = {
    "crossq-small": "CrossQ (crossq-small)",
    "replaying-bac-stable": "Replaying BAC (replaying-bac-stable)",
}


def label(setting: str) -> str:
    """A setting's row label, from its runs' names without the seed."""
    if setting.startswith("crossq-heavy-"):
        mode = setting.removeprefix("crossq-heavy-")
        return f"CrossQ, critics 2 x 512, served, 0 ms added, {mode}"
    for learner, name in _LEARNER_LABELS.items():
        if setting.startswith(learner + "-"):
            where = setting.removeprefix(learner + "-")
            if where == "simulated":
                return f"{name}, simulated clock"
            latency, _, history = where.removeprefix("served-").partition("ms")
            if history:  # "-history2": the commands on their way in the state
                commands = history.removeprefix("-history")
                return f"{name}, served, {latency} ms added, last {commands} commands in the state"
            return f"{name}, served, {latency} ms added"
    return setting


def _share(columns: Sequence[Mapping[str, np.ndarray]], key: str) -> str:
    have = [c for c in columns if key in c]
    if not have:
        return "—"
    steps = sum(float(c["steps"].sum()) for c in have)
    return f"{sum(float(c[key].sum()) for c in have) / steps:.2%}"


def accounts_table(runs: Mapping[str, Sequence[Finished]]) -> str:
    """Markdown: per setting, what the loop and the link did over its runs."""
    head = ["setting", "runs", "response p99, worst trial (ms)", "late commands"]
    head += ["lost messages", "missed deadlines", "watchdog trips", "updates per step"]
    rows = []
    for setting, found in runs.items():
        columns = [r.columns for r in found]
        if not columns:
            rows.append([setting, "0", *["—"] * (len(head) - 2)])
            continue
        worst = [float(np.nanmax(c["response_ms_p99"])) for c in columns if "response_ms_p99" in c]
        trips = [float(c["watchdog_trips"].sum()) for c in columns if "watchdog_trips" in c]
        steps = sum(float(c["steps"].sum()) for c in columns)
        updates = sum(float(c["replays"].sum()) for c in columns) / steps
        rows.append(
            [
                setting,
                str(len(columns)),
                f"{np.median(worst):.2f}" if worst else "—",
                _share(columns, "late_commands"),
                _share(columns, "lost_messages"),
                _share(columns, "deadline_misses"),
                f"{sum(trips):.0f}" if trips else "—",
                f"{updates:.1f}",
            ]
        )
    return markdown_table(head, rows)


def write_robot_report(folder: Path, out: Path) -> None:
    """The tables (``results.md``), the figure and the per-trial CSVs (gzipped, under
    ``runs/``) of what the robot sweep `folder` holds, into `out`."""
    sweep = read_own_sweep(folder, "robot")
    found, missing = finished_runs(folder, sweep, out / "runs")
    for run in found:
        if run.kept is None:
            check_keepable(run.spec, out / "runs")
    out.mkdir(parents=True, exist_ok=True)
    names = dict.fromkeys(label(robot.setting_of(s.name)) for s in sweep.runs)  # every row
    groups: dict[str, list[Measured]] = {name: [] for name in names}
    by_setting: dict[str, list[Finished]] = {name: [] for name in names}
    for run in found:
        name = label(robot.setting_of(run.spec.name))
        if run.kept is None:
            keep(run.spec, folder / "runs" / run.spec.name, {}, out / "runs")
        m = load_measured(run.columns, run.trials, run.spec.name, robot.TASK, {})
        groups[name].append(m)
        by_setting[name].append(run)
    figure = task_figure(robot.TASK, groups, out / "robot.png")
    levels = " and ".join(f"{level:g}" for level in robot.TASK.levels)
    text = [
        "# The robot across a link: learning on the served Half-Cheetah",
        "",
        "Made by `felis reproduce robot --sweep-dir SWEEP` in a sweep folder SWEEP (and "
        "`--report-only` to redraw from it). Each run: "
        f"{robot.HOURS * 3600 / 60:g} robot minutes ({robot.HOURS:g} robot hours) of "
        f"{robot.TASK_ID}; served: in a process of its own at 100 Hz of wall-clock time, the "
        "added latency on each message each way.",
        "",
        provenance(run.versions for run in found),
        "",
        f"Levels (fixed before the runs): the mean reward per step over {robot.WINDOW} "
        f"consecutive trials reaching {levels}, in robot hours. {describe_method()}",
        "",
        task_table(robot.TASK, groups, []),
        "What the loop and the link did (from each run's trials.csv):",
        "",
        accounts_table(by_setting),
        "Each run:",
        "",
        runs_rows(robot.TASK, groups, []),
        f"Figure: {figure.name if figure else 'none yet'}.",
    ]
    if missing:
        text += ["", "Runs not finished yet (not in the tables): " + ", ".join(missing) + "."]
    atomic.write_text(out / "results.md", "\n".join(text) + "\n")
    print(f"wrote {out}/results.md", flush=True)
