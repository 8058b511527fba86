"""The table and figures of ``felis reproduce baselines``: felis's learners and SB3's, per task.

Per setting (a learner with its settings, on a task): the runs, how many reached each level of
:data:`felis.experiments.baselines.TASKS` and when (robot hours on felis/HalfCheetah-v0, steps
on HalfCheetah-v5), the mean action's result at the snapshot steps, the wall seconds per step
and the real-time factor, both from each run's own trials.csv (its ``wall_time`` and
``robot_time`` columns at its last trial). The statistic across runs is the interquartile mean
with a stratified bootstrap interval (:mod:`felis.experiments.statistics`); a run that never
reached a level counts as never reaching it, not as reaching it at its length.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from felis import atomic
from felis.experiments import baselines, mean_action
from felis.experiments.analysis import (
    Run,
    first_crossing,
    markdown_table,
    peak_and_last,
    run_of_columns,
)
from felis.experiments.baselines import Task
from felis.experiments.kept import check_keepable, finished_runs, keep
from felis.experiments.mean_action import MeanAction, mean_actions
from felis.experiments.report import curves_figure, paper_trials, points_per_curve, provenance
from felis.experiments.statistics import (
    Estimate,
    describe_method,
    format_estimate,
    iqm_interval,
)
from felis.experiments.sweep import SWEEP_FILE, RunSpec, Sweep, read_own_sweep

#: What :func:`across_runs` gives, as the table's headers say it.
STATISTIC = "IQM [95% CI]"


def across_runs(values: Sequence[float], censored: Sequence[bool] | None = None) -> Estimate:
    """The table's one statistic across a setting's runs, with its interval: every number of
    the table that sums up several runs is made here (the interquartile mean and its
    stratified bootstrap interval; a censored run counts as +inf)."""
    flags = None if censored is None else np.asarray(censored, dtype=bool)
    return iqm_interval(np.asarray(values, dtype=float), flags)


@dataclass(frozen=True)
class Measured:
    """One run as the table sees it."""

    name: str
    run: Run  # its ``mean_reward`` holds the task's measure (a trial's return on HalfCheetah-v5)
    task: Task
    mean_action: dict[int, MeanAction] = field(default_factory=dict)

    def to_level(self, level: float) -> tuple[float, bool]:
        """When the run reached `level`, in the task's unit, and whether it is censored."""
        crossing = first_crossing(self.run, level, self.task.window)
        return self._in_unit(crossing.robot_hours), crossing.censored

    def _in_unit(self, robot_hours: float) -> float:
        if self.task.budget_unit == "steps" and np.isfinite(robot_hours):
            return round(robot_hours * 3600 / self.task.control_period)
        return robot_hours

    @property
    def length(self) -> float:
        """How long the run went, in the task's unit."""
        return self._in_unit(self.run.robot_hours)

    @property
    def real_time_factor(self) -> float:
        """Robot seconds per wall second over the whole run (from its last trial's row)."""
        return self.run.real_time_factor

    @property
    def wall_per_step(self) -> float:
        """Wall seconds per control step over the whole run."""
        return self.task.control_period / self.real_time_factor


def measured(
    run: Run, steps: np.ndarray, task: Task, mean_action: dict[int, MeanAction]
) -> Measured:
    """`run` (its trials' steps `steps`) in its task's measure."""
    if task.measure == "return":
        run = replace(run, mean_reward=run.mean_reward * steps)
    return Measured(run.name, run, task, mean_action)


def _value(x: float, unit: str) -> str:
    if not np.isfinite(x):
        return "—"  # e.g. the best window of a run shorter than the window
    return f"{x:.0f}" if unit == "steps" else f"{x:.2f}"


def _summary(values: Sequence[float], unit: str, censored: Sequence[bool] | None = None) -> str:
    return format_estimate(across_runs(values, censored), ".0f" if unit == "steps" else ".2f")


def _factor(x: float) -> str:
    # a real-time factor; NaN where a run did not record its wall time
    return f"{x:.2f}x" if np.isfinite(x) else "not recorded"


def _steps_label(n: int) -> str:
    if n >= 1_000_000 and n % 1_000_000 == 0:
        return f"{n // 1_000_000}M"
    if n >= 1000 and n % 1000 == 0:
        return f"{n // 1000}k"
    return str(n)


def _mean_action(task: Task, measure: MeanAction) -> float:
    return measure.mean_return if task.measure == "return" else measure.mean_reward


def _action_cell(task: Task, runs: Sequence[Measured], at: int) -> str:
    have = [m.mean_action[at] for m in runs if at in m.mean_action]
    if not have:
        return "—"
    unit = "steps" if task.measure == "return" else "reward"
    cell = _summary([_mean_action(task, m) for m in have], unit)
    if len(have) < len(runs):
        cell += f" ({len(have)}/{len(runs)})"
    if any(m.taken_at != m.steps for m in have):
        cell += " *"
    return cell


def task_table(
    task: Task, groups: Mapping[str, Sequence[Measured]], snapshot_steps: Sequence[int]
) -> str:
    """Markdown: a row per setting (see the module's docstring)."""
    unit = task.budget_unit
    low, high = task.levels
    head = ["setting", "runs"]
    for level in task.levels:
        head += [f"reached {level:g}", f"{unit} to {level:g}, {STATISTIC}"]
    head += [f"mean action at {_steps_label(n)} steps, {STATISTIC}" for n in snapshot_steps]
    head += ["wall s per step", "real-time factor"]
    rows = []
    for label, runs in groups.items():
        if not runs:
            rows.append([label, "0", *[""] * (len(head) - 2)])
            continue
        cells = [label, str(len(runs))]
        for level in (low, high):
            reached = [m.to_level(level) for m in runs]
            censored = sum(c for _, c in reached)
            cells.append(f"{len(runs) - censored}/{len(runs)}")
            cells.append(_summary([v for v, _ in reached], unit, [c for _, c in reached]))
        cells += [_action_cell(task, runs, n) for n in snapshot_steps]
        cells.append(f"{np.median([m.wall_per_step for m in runs]):.2e}")
        cells.append(_factor(float(np.median([m.real_time_factor for m in runs]))))
        rows.append(cells)
    return markdown_table(head, rows)


def runs_rows(
    task: Task, groups: Mapping[str, Sequence[Measured]], snapshot_steps: Sequence[int]
) -> str:
    """Markdown, one row a run: when it reached each level, its best and last mean over the
    task's window, its mean action at the snapshot steps, its speed and its length."""
    unit, window = task.budget_unit, task.window
    head = ["setting", "run", *(f"{unit} to {level:g}" for level in task.levels)]
    head += [f"best mean over {window} trials ({unit})", f"last {window} trials"]
    head += [f"mean action at {_steps_label(n)}" for n in snapshot_steps]
    head += ["wall s per step", "real-time factor", f"{unit} run"]
    rows = []
    for label, runs in groups.items():
        for m in runs:
            cells = [label, m.name]
            for level in task.levels:
                value, censored = m.to_level(level)
                cells.append(("≥ " if censored else "") + _value(value, unit))
            peak = peak_and_last(m.run, window)
            when = _value(m._in_unit(peak.best_robot_hours), unit)
            cells.append(f"{_value(peak.best, 'measure')} ({when})")
            cells.append(_value(peak.last, "measure"))
            for n in snapshot_steps:
                action = m.mean_action.get(n)
                cells.append("—" if action is None else f"{_mean_action(task, action):.2f}")
            cells += [f"{m.wall_per_step:.2e}", _factor(m.real_time_factor)]
            cells.append(_value(m.length, unit))
            rows.append(cells)
    return markdown_table(head, rows)


def load_measured(
    columns: dict[str, np.ndarray],
    source: str | Path,
    name: str,
    task: Task,
    actions: dict[int, MeanAction],
) -> Measured:
    """The run `name` of `task` from its trials' `columns` (read from `source`), with the mean
    actions of its snapshots."""
    run = run_of_columns(name, columns, source=source)
    # A trial's return needs its steps, which Run does not hold.
    steps = columns["steps"] if task.measure == "return" else np.ones(len(run.trial))
    return measured(run, steps, task, actions)


@dataclass
class _Gathered:
    groups: dict[str, dict[str, list[Measured]]]  # task env -> setting label -> runs
    missing: list[str]
    problems: list[str]
    source: str  # where the paper sweep's runs were read
    here: list[tuple[RunSpec, Measured]]  # the runs read from the sweep folder
    kept: list[str]  # the runs read from those the results folder keeps (:mod:`.kept`)
    versions: list[dict]  # what made each run of the sweep that is in the tables


def _gather(
    folder: Path, sweep: Sweep, paper_sweep_dir: Path | None, paper_csvs: Path, kept_dir: Path
) -> _Gathered:
    found, missing = finished_runs(folder, sweep, kept_dir)
    groups: dict[str, dict[str, list[Measured]]] = {env: {} for env in baselines.TASKS}
    problems: list[str] = []
    here: list[tuple[RunSpec, Measured]] = []
    # The paper sweep's runs first, in the order of the paper's table.
    names = baselines.paper_runs()
    v0 = baselines.TASKS[baselines.V0]
    for prefix in names:
        groups[baselines.V0][baselines.LABELS[prefix]] = []
    for spec in sweep.runs:  # every setting has its row, run or not
        task = baselines.task_of(spec)
        groups[task.env].setdefault(baselines.LABELS[baselines.setting_of(spec.name)], [])
    for run in found:
        spec, task = run.spec, baselines.task_of(run.spec)
        if run.kept is None:
            actions, trouble = mean_actions(run.trials.parent)
            problems += trouble
        else:
            actions = run.kept.mean_action
        m = load_measured(run.columns, run.trials, spec.name, task, actions)
        if run.kept is None:
            here.append((spec, m))
        groups[task.env][baselines.LABELS[baselines.setting_of(spec.name)]].append(m)
    wanted = [n for ns in names.values() for n in ns]
    trials, not_there, source = paper_trials(wanted, paper_sweep_dir, paper_csvs)
    for name in wanted:
        if name in trials:
            m = load_measured(trials[name], f"{name} (paper sweep)", name, v0, {})
            groups[baselines.V0][baselines.LABELS[baselines.setting_of(name)]].append(m)
    return _Gathered(
        groups,
        missing + not_there,
        problems,
        source,
        here,
        [r.spec.name for r in found if r.kept is not None],
        [r.versions for r in found],
    )


def task_figure(task: Task, groups: Mapping[str, Sequence[Measured]], path: Path) -> Path | None:
    """The curves of each setting of `task` against robot time and wall-clock time, at `path`
    (``None`` where no run is there yet)."""
    drawn = {label: [m.run for m in runs] for label, runs in groups.items() if runs}
    if not drawn:
        return None
    per_point = points_per_curve(drawn, task.window)
    measure = "episode return" if task.measure == "return" else "mean reward per step"
    return curves_figure(
        drawn,
        per_point,
        f"{task.env}: {measure} against robot time and wall-clock time",
        path,
        against_wall=True,
        measure=measure,
    )


def _budgets(sweep: Sweep) -> str:
    seen: dict[str, str] = {}
    for spec in sweep.runs:
        config = spec.config
        budget = f"{config.steps} steps" if config.steps else f"{config.robot_hours:g} robot hours"
        seen.setdefault(baselines.setting_of(spec.name), budget)
    return ", ".join(f"{setting} {budget}" for setting, budget in seen.items())


def write_baselines_report(
    folder: Path,
    out: Path,
    *,
    paper_sweep_dir: Path | None = None,
    paper_csvs: Path = Path("docs/results/paper/runs"),
) -> None:
    """The table (``results.md``), a figure per task and the per-trial CSVs (gzipped, under
    ``runs/``) of what the baselines sweep `folder` holds, into `out`. The paper sweep's runs
    come from `paper_sweep_dir` if given, else from the committed CSVs in `paper_csvs`."""
    sweep = read_own_sweep(folder, "baselines")
    gathered = _gather(folder, sweep, paper_sweep_dir, paper_csvs, out / "runs")
    for spec, _ in gathered.here:  # all checked before anything is written
        check_keepable(spec, out / "runs")
    out.mkdir(parents=True, exist_ok=True)
    for spec, m in gathered.here:
        keep(spec, folder / "runs" / spec.name, m.mean_action, out / "runs")
    snapshot_steps = sorted({n for spec in sweep.runs for n in spec.snapshot_steps})
    text = [
        "# Baselines side by side: felis's learners and Stable-Baselines3's",
        "",
        "Made by `felis reproduce baselines --sweep-dir SWEEP` in a sweep folder SWEEP (and "
        f"`--report-only` to redraw from it). Budget per run, from {SWEEP_FILE}: "
        f"{_budgets(sweep)}. The paper sweep's Replaying BAC runs are read from {gathered.source}; "
        "they kept no agent at the snapshot steps, so their mean-action cells are empty.",
        "",
        provenance(gathered.versions),
        "",
        *_kept_sentence(gathered.kept),
        f"Levels (fixed before the runs): {_levels_sentence()} {describe_method()} In the rows "
        "of single runs, ≥ marks a run that never reached the level (its length). The mean "
        "action is "
        f"the deterministic policy of a snapshot, over {mean_action.EPISODES} episodes from a "
        "fixed seed; * marks a "
        "snapshot taken at the first trial end after that step. Wall seconds per step and the "
        "real-time factor (robot seconds per wall second) come from each run's own trials.csv.",
        "",
    ]
    made = []
    for env, task in baselines.TASKS.items():
        groups = gathered.groups[env]
        steps = [
            n
            for n in snapshot_steps
            if any(n in s.snapshot_steps for s in sweep.runs if s.config.env == env)
        ]
        slug = env.split("/")[-1].lower()
        figure = task_figure(task, groups, out / f"{slug}.png")
        if figure is not None:
            made.append(figure)
        text += [
            f"## {env}",
            "",
            task_table(task, groups, steps),
            "Each run:",
            "",
            runs_rows(task, groups, steps),
            f"Figure: {figure.name if figure else 'none yet'}.",
            "",
        ]
    if gathered.missing:
        text += ["Runs not finished yet (not in the tables): " + ", ".join(gathered.missing) + "."]
    if gathered.problems:
        text += ["", "Snapshots not evaluated: " + "; ".join(gathered.problems) + "."]
    atomic.write_text(out / "results.md", "\n".join(text) + "\n")
    print(f"wrote {out}/results.md and {len(made)} figures", flush=True)


def _kept_sentence(names: Sequence[str]) -> list[str]:
    if not names:
        return []
    runs = "1 run is" if len(names) == 1 else f"{len(names)} runs are"
    return [
        f"{runs} read from those this results folder keeps (`runs/NAME.csv.gz` "
        "and `runs/NAME.json`, written by the report of an earlier part of the sweep), not from "
        "the sweep folder: " + ", ".join(names) + ".",
        "",
    ]


def _levels_sentence() -> str:
    v0, v5 = baselines.TASKS[baselines.V0], baselines.TASKS[baselines.V5]
    return (
        f"on {v0.env}, the mean reward per step over {v0.window} consecutive trials reaching "
        f"{v0.levels[0]:g} and {v0.levels[1]:g} (robot hours to level); on {v5.env}, the return "
        f"of a training episode averaged over {v5.window} consecutive episodes reaching "
        f"{v5.levels[0]:g} and {v5.levels[1]:g} (steps to level)."
    )
