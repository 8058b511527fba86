"""The tables and figures of ``felis reproduce suite``: felis's CrossQ on five MuJoCo bodies,
beside the published learners.

The headline table has a row per published learner (their mean over seeds at 300k steps,
:mod:`felis.experiments.reference`) and felis's row: the interquartile mean of its runs' mean
action over 10 episodes at 300k steps, with its 95% stratified bootstrap interval
(:mod:`felis.experiments.statistics`), and the number of runs in it. A second table says, per
task, whether felis kept real time: the network, the control period and the wall time per
step. Then, per task, the baselines report's tables (:func:`comparison.task_table`: steps to
the published SAC's and CrossQ's 300k returns, the mean action at each snapshot, the speed)
and a figure of the curves.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from felis import atomic
from felis.experiments import mean_action, suite
from felis.experiments.analysis import markdown_table
from felis.experiments.comparison import (
    STATISTIC,
    Measured,
    across_runs,
    load_measured,
    runs_rows,
    task_figure,
    task_table,
)
from felis.experiments.kept import check_keepable, finished_runs, keep
from felis.experiments.mean_action import mean_actions
from felis.experiments.reference import (
    EXTRACT,
    USUAL_SEEDS,
    ReferenceTable,
    caption,
    load_reference,
    reference_markdown,
)
from felis.experiments.report import provenance
from felis.experiments.statistics import describe_method, format_estimate
from felis.experiments.sweep import read_own_sweep

#: The step of the headline table.
HEADLINE_STEPS = 300_000


def _label(env: str) -> str:
    actor, critic, batch = suite.SIZES[env]
    return f"felis CrossQ (actor {actor}, critics {critic}, batch {batch})"


def _reference(out: Path) -> ReferenceTable | None:
    # The committed extract beside the results, or at its place in the repository.
    for path in (out / "reference" / EXTRACT.name, EXTRACT):
        if path.is_file():
            return load_reference(path)
    return None


def _felis_cell(runs: list[Measured], at: int) -> str:
    have = [m.mean_action[at].mean_return for m in runs if at in m.mean_action]
    if not have:
        return "—"
    return f"{format_estimate(across_runs(have), ',.0f')} ({len(have)} runs)"


def headline_table(
    groups: dict[str, list[Measured]], reference: ReferenceTable | None, at: int
) -> str:
    """Markdown: the published learners' means at `at` steps and felis's IQM, a column per
    task (the reference's ``-v4`` beside felis's ``-v5``)."""
    envs = list(suite.TASKS)
    head = ["learner (updates per step)", *(env.split("-")[0] for env in envs)]
    rows = []
    if reference is not None:
        for learner in reference.learners:
            cells = []
            for env in envs:
                task = f"{env.split('-')[0]}-v4"
                cell = reference.cell(learner, task, at) if task in reference.tasks else None
                cells.append("—" if cell is None else f"{cell.mean:,.0f}")
            seeds = reference.seed_counts(learner)
            label = learner.label
            if seeds != {USUAL_SEEDS}:
                label += f", {'/'.join(str(s) for s in sorted(seeds))} seeds"
            rows.append([f"{label} (v4)", *cells])
    rows.append(
        [
            f"felis CrossQ, fitted (1; v5; {STATISTIC})",
            *(_felis_cell(groups[env], at) for env in envs),
        ]
    )
    return markdown_table(head, rows)


def learning_wall_per_step(m: Measured, learning_starts: int) -> float:
    """Wall seconds per control step over the run's trials that began after its first
    `learning_starts` steps (each step then makes its updates); NaN if none did."""
    steps = m.run.robot_time / m.task.control_period  # at each trial's end
    wall = m.run.wall_time
    after = np.flatnonzero(steps >= learning_starts)
    if len(after) < 2 or not np.all(np.isfinite(wall[after])):
        return float("nan")
    first, last = after[0], after[-1]
    return float((wall[last] - wall[first]) / (steps[last] - steps[first]))


def _ms(x: float) -> str:
    return f"{1e3 * x:.2f}" if np.isfinite(x) else "—"


def speed_table(
    groups: dict[str, list[Measured]],
    sbx: dict[str, list[Measured]] | None = None,
    learning_starts: int = 10_000,
) -> str:
    """Markdown: per task, the network, the control period, felis's runs' wall time per step
    over the whole run (median and largest) against it, and the wall time per learning step
    (after `learning_starts`) of felis's runs (median) and of SBX's CrossQ at the same sizes."""
    head = ["task", "network", "control period (ms)", "wall ms per step, median / max", "runs"]
    head += ["wall ms per learning step: felis", "SBX CrossQ", "SBX / felis"]
    rows = []
    for env, task in suite.TASKS.items():
        runs = groups[env]
        if runs:
            per_step = [1e3 * m.wall_per_step for m in runs]
            speed = f"{np.median(per_step):.2f} / {max(per_step):.2f}"
            ours = float(np.median([learning_wall_per_step(m, learning_starts) for m in runs]))
        else:
            speed, ours = "—", float("nan")
        theirs_runs = (sbx or {}).get(env, [])
        theirs = (
            float(np.median([learning_wall_per_step(m, learning_starts) for m in theirs_runs]))
            if theirs_runs
            else float("nan")
        )
        ratio = f"{theirs / ours:.1f}x" if np.isfinite(theirs / ours) else "—"
        rows.append(
            [env, _label(env).removeprefix("felis CrossQ (")[:-1], f"{task.control_period * 1e3:g}"]
            + [speed, str(len(runs)), _ms(ours), _ms(theirs), ratio]
        )
    return markdown_table(head, rows)


def write_suite_report(folder: Path, out: Path) -> None:
    """The tables (``results.md``), a figure per task and the per-trial CSVs (gzipped, under
    ``runs/``) of what the suite's sweep `folder` holds, into `out`."""
    sweep = read_own_sweep(folder, "suite")
    found, missing = finished_runs(folder, sweep, out / "runs")
    for run in found:  # all checked before anything is written
        if run.kept is None:
            check_keepable(run.spec, out / "runs")
    groups: dict[str, list[Measured]] = {env: [] for env in suite.TASKS}
    sbx: dict[str, list[Measured]] = {env: [] for env in suite.TASKS}
    problems: list[str] = []
    out.mkdir(parents=True, exist_ok=True)
    for run in found:
        spec, task = run.spec, suite.TASKS[run.spec.config.env]
        if run.kept is None:
            actions, trouble = mean_actions(run.trials.parent)
            problems += trouble
            keep(spec, folder / "runs" / spec.name, actions, out / "runs")
        else:
            actions = run.kept.mean_action
        m = load_measured(run.columns, run.trials, spec.name, task, actions)
        (sbx if spec.config.algorithm == "sbx-crossq" else groups)[task.env].append(m)
    reference = _reference(out)
    snapshot_steps = sorted({n for spec in sweep.runs for n in spec.snapshot_steps})
    felis_specs = [spec for spec in sweep.runs if spec.config.algorithm == "sac"]
    steps = max(spec.config.steps or 0 for spec in felis_specs)
    learning_starts = int(felis_specs[0].config.settings.get("learning_starts", 10_000))
    seeds = len({spec.config.seed for spec in felis_specs})
    text = [
        "# The MuJoCo suite: felis's CrossQ on five bodies, beside the published learners",
        "",
        "Made by `felis reproduce suite --sweep-dir SWEEP` in a sweep folder SWEEP (and "
        f"`--report-only` to redraw from it). Each run: {steps:,} steps of Gymnasium's "
        f"MuJoCo v5 task, {seeds} seeds per task; felis's network per task is the one "
        "fit to the period chose on the machine of the runs.",
        "",
        provenance(run.versions for run in found),
        "",
        f"## At {HEADLINE_STEPS // 1000}k steps",
        "",
        (
            f"The published rows: the mean over seeds ({USUAL_SEEDS} unless said) of the "
            f"return at {HEADLINE_STEPS // 1000}k steps, from the SimbaV2 repository's results "
            "(reference/SOURCE.md)."
            if reference
            else "The published figures' extract was not found."
        )
        + f" felis's row: the return of the mean action over {mean_action.EPISODES} episodes "
        f"of each run's snapshot at {HEADLINE_STEPS // 1000}k steps. {describe_method()} "
        "The published runs are of the v4 tasks, felis's of v5 (the same bodies and rewards; "
        "v5 fixes bugs of v4's models and changes some defaults).",
        "",
        headline_table(groups, reference, HEADLINE_STEPS),
        "## Real time",
        "",
        "Wall time per step of each of felis's runs over the whole run (from its own "
        "trials.csv), beside another run on the second core, against the task's control "
        "period; then the wall time per step once learning (the trials after the first "
        f"{learning_starts:,} steps of random actions), felis's beside SBX's CrossQ at the "
        f"same sizes, one JAX thread, one seed of {suite.SBX_STEPS:,} steps:",
        "",
        speed_table(groups, sbx, learning_starts),
    ]
    if reference is not None:
        text += [
            "## The published figures",
            "",
            caption(reference),
            "",
            reference_markdown(reference),
        ]
    made = []
    for env, task in suite.TASKS.items():
        label = {_label(env): groups[env]}
        figure = task_figure(task, label, out / f"{suite.slug(env)}.png")
        if figure is not None:
            made.append(figure)
        text += [
            f"## {env}",
            "",
            f"Levels (fixed before the runs): the published SAC's and CrossQ's mean returns at "
            f"300k steps, {task.levels[0]:,.0f} and {task.levels[1]:,.0f}, reached by the "
            f"return of a training episode averaged over {task.window} consecutive episodes.",
            "",
            task_table(task, label, snapshot_steps),
            "Each run:",
            "",
            runs_rows(task, label, snapshot_steps),
            f"Figure: {figure.name if figure else 'none yet'}.",
            "",
        ]
    if missing:
        text += ["Runs not finished yet (not in the tables): " + ", ".join(missing) + "."]
    if problems:
        text += ["", "Snapshots not evaluated: " + "; ".join(problems) + "."]
    atomic.write_text(out / "results.md", "\n".join(text) + "\n")
    print(f"wrote {out}/results.md and {len(made)} figures", flush=True)
