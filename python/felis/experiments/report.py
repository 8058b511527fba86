"""The figures and the results table of a sweep of the paper's runs.

Fig. 2 left (BAC, points of 1000 trials), middle (Replaying BAC, points of 100 trials) and right
(several c0), each against trials as in the paper and against robot hours; Fig. 3 (gaits of the
mean policy at a few robot times); the table of robot hours until the level of
:mod:`felis.experiments.paper`: interquartile means with stratified bootstrap intervals
(:mod:`felis.experiments.statistics`), runs that never reached the level counted as never
reaching it.
"""

from __future__ import annotations

import gzip
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from felis import atomic  # noqa: E402
from felis.atomic import atomic_file  # noqa: E402
from felis.checkpoint import load_agent  # noqa: E402
from felis.envs.render import filmstrips, record_poses  # noqa: E402
from felis.errors import FelisError  # noqa: E402
from felis.experiments.analysis import (  # noqa: E402
    Run,
    first_crossing,
    learning_curve,
    load_run,
    markdown_table,
    peak_and_last,
)
from felis.experiments.statistics import (  # noqa: E402
    describe_method,
    format_estimate,
    format_value,
    iqm,
    iqm_interval,
    ratio_interval,
)
from felis.experiments.sweep import Sweep, is_finished, read_sweep  # noqa: E402
from felis.trials import kept_diagnostics_name, load_trials  # noqa: E402


def load_runs(runs_dir: str | Path, names: Sequence[str]) -> tuple[dict[str, Run], list[str]]:
    """The runs that have trials, and the names of those that have none yet."""
    found, missing = {}, []
    for name in names:
        path = Path(runs_dir) / name / "trials.csv"
        try:
            found[name] = load_run(path, name)
        except (OSError, ValueError):
            missing.append(name)
    return found, missing


def provenance(versions: Iterable[Mapping[str, Any]]) -> str:
    """One sentence on what made the runs: felis and its source, kernels, CPU and dates, from
    the ``[versions]`` table of each run's config.toml (written when the run began; read by
    :func:`felis.experiments.kept.run_versions`)."""
    seen: dict[str, set[str]] = {k: set() for k in ("felis", "source", "kernels", "cpu", "date")}
    for table in versions:
        for key, values in seen.items():
            if key in table:
                values.add(str(table[key])[:10] if key == "date" else str(table[key]))
    if not seen["felis"]:
        return ""

    def listed(key: str) -> str:
        return ", ".join(sorted(seen[key])) or "not recorded"

    dates = sorted(seen["date"])
    when = dates[0] if len(dates) == 1 else f"{dates[0]} to {dates[-1]}" if dates else "?"
    return (
        f"The runs were made by felis {listed('felis')} (source {listed('source')}) with the "
        f"{listed('kernels')} kernels on {listed('cpu')}, begun {when}."
    )


def sweep_progress(folder: Path, sweep: Sweep) -> tuple[list[str], list[str]]:
    """The names of the finished runs of the sweep `folder` and, for the others, one line each:
    how far it got, or that it has no trials yet (only their trials are read)."""
    finished = [s.name for s in sweep.runs if is_finished(s, folder / "runs" / s.name)]
    partial, not_started = load_runs(
        folder / "runs", [s.name for s in sweep.runs if s.name not in finished]
    )
    missing = [
        f"{n} (in progress: {r.robot_hours:.2f} robot hours)" for n, r in partial.items()
    ] + not_started
    return finished, missing


def sweep_runs(folder: Path, sweep: Sweep) -> tuple[dict[str, Run], list[str]]:
    """The finished runs of the sweep `folder` and, for the others, one line each
    (:func:`sweep_progress`). Only finished runs enter figures and tables, so that a run in
    progress is neither dropped nor mistaken for a finished one."""
    finished, missing = sweep_progress(folder, sweep)
    runs, unreadable = load_runs(folder / "runs", finished)
    return runs, unreadable + missing


def paper_trials(
    wanted: Sequence[str], paper_sweep_dir: Path | None, paper_csvs: Path
) -> tuple[dict[str, dict[str, np.ndarray]], list[str], str]:
    """The trials (:func:`felis.trials.load_trials`' columns) of the paper sweep's runs
    `wanted`, shown beside another experiment's: the finished runs of `paper_sweep_dir` if
    given, else the committed per-trial CSVs in `paper_csvs`. Returns them by name, a line for
    each one not there or not readable, and a phrase naming the source for the report."""
    if paper_sweep_dir is not None:
        paper = read_sweep(paper_sweep_dir)
        if paper is None:
            raise FelisError(f"{paper_sweep_dir} holds no sweep: give the paper's sweep folder")
        finished, not_there = sweep_progress(paper_sweep_dir, paper)
        paths = {n: paper_sweep_dir / "runs" / n / "trials.csv" for n in finished if n in wanted}
        why = {line.split()[0]: line for line in not_there}
        missing = [
            f"{why.get(n, n + ' (not in that sweep)')} (paper sweep)"
            for n in wanted
            if n not in paths
        ]
        source = "the paper sweep's folder (its finished runs)"
    else:
        csvs = {n: paper_csvs / f"{n}.csv.gz" for n in wanted}
        paths = {n: path for n, path in csvs.items() if path.is_file()}
        missing = [
            f"{n} (paper sweep: no {n}.csv.gz here; --paper-sweep-dir names a sweep folder)"
            for n in wanted
            if n not in paths
        ]
        source = "the committed per-trial CSVs of the paper's results (docs/results/paper/runs)"
    trials = {}
    for name, path in paths.items():
        try:
            trials[name] = load_trials(path)[1]
        except FelisError as err:
            missing.append(f"{name} (paper sweep: its trials cannot be read: {err})")
    return trials, missing, source


def budgets(sweep: Sweep) -> str:
    """Each setting's robot hours per run, in the sweep's order: "bac 42 or 100 h, ..." (a
    setting is a run's name without its seed; BAC runs continued past 42 hours add a budget)."""
    hours: dict[str, set[float]] = {}
    for spec in sweep.runs:
        budget = spec.config.robot_hours
        assert budget is not None, "the paper's runs have budgets in robot hours"
        hours.setdefault(spec.name.rsplit("-seed", 1)[0], set()).add(budget)
    return ", ".join(
        f"{setting} {' or '.join(f'{h:g}' for h in sorted(hs))} h" for setting, hs in hours.items()
    )


def write_run_csvs(
    runs_dir: Path, names: Iterable[str], out: Path, *, diagnostics: bool = False
) -> None:
    """Each run's trials.csv, gzipped, as ``out/<name>.csv.gz`` (the results committed), and
    with `diagnostics` its diagnostics.csv, where it has one, as ``out/<name>-diagnostics.csv.gz``
    (:func:`felis.trials.kept_diagnostics_name`, where ``felis summary --diagnostics`` looks)."""
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        copies = {"trials.csv": f"{name}.csv.gz"}
        if diagnostics and (runs_dir / name / "diagnostics.csv").is_file():
            copies["diagnostics.csv"] = kept_diagnostics_name(name) + ".gz"
        for log, kept in copies.items():
            data = (runs_dir / name / log).read_bytes()
            # mtime 0: the same log gives the same bytes, so an unchanged run shows no git diff
            atomic.write_bytes(out / kept, gzip.compress(data, mtime=0))


def _band(ax, x, curve, label: str, color: str) -> None:
    ax.plot(x, curve.mean, color=color, label=label)
    ax.fill_between(
        x, curve.mean - curve.sigma, curve.mean + curve.sigma, color=color, alpha=0.2, linewidth=0
    )


def curves_figure(
    groups: Mapping[str, list[Run]],
    trials_per_point: int,
    title: str,
    path: str | Path,
    *,
    against_wall: bool = False,
    measure: str = "mean reward per step",
) -> Path:
    """One learning curve (mean and one-sigma band across runs) per group, against trials and
    against robot hours, side by side; with `against_wall`, against robot hours and against
    wall-clock hours. `measure` names what the runs' ``mean_reward`` holds."""
    fig, (by_trial, by_hours) = plt.subplots(1, 2, figsize=(11, 3.8), dpi=100, sharey=True)
    for k, (label, runs) in enumerate(groups.items()):
        if not runs:
            continue
        curve = learning_curve(runs, trials_per_point)
        color = f"C{k}"
        text = f"{label} ({curve.runs} run{'' if curve.runs == 1 else 's'})"
        if against_wall:
            # The same blocks of trials, placed at their wall-clock ends instead.
            on_wall = [replace(r, robot_time=r.wall_time) for r in runs]
            wall = learning_curve(on_wall, trials_per_point)
            _band(by_trial, curve.robot_hours, curve, text, color)
            _band(by_hours, wall.robot_hours, curve, text, color)
        else:
            _band(by_trial, curve.trial, curve, text, color)
            _band(by_hours, curve.robot_hours, curve, text, color)
    by_trial.set_xlabel("robot hours" if against_wall else "trial")
    by_hours.set_xlabel("wall-clock hours" if against_wall else "robot hours")
    by_trial.set_ylabel(f"{measure} ({trials_per_point} trials per point)")
    for ax in (by_trial, by_hours):
        ax.grid(alpha=0.3)
    by_trial.legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_file(path) as f:
        fig.savefig(f, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)
    return Path(path)


def points_per_curve(groups: Mapping[str, list[Run]], window: int) -> int:
    """Trials per point of a figure of `groups`: `window`, or fewer where a run is shorter, so
    that every run is drawn."""
    shortest = min(len(r.trial) for runs in groups.values() for r in runs)
    return max(1, min(window, shortest))


def gaits_figure(snapshots: Mapping[str, Path], path: str | Path, seed: int = 1) -> Path:
    """Fig. 3: the mean policy's gait at each snapshot (label -> agent checkpoint)."""
    import gymnasium as gym

    strips = []
    for label, checkpoint in snapshots.items():
        agent, _ = load_agent(checkpoint)
        env = gym.make("felis/HalfCheetah-v0")
        poses = record_poses(env, partial(agent.act, explore=False), seed=seed, max_steps=200)
        env.close()
        strips.append((label, poses))
    # One scale for every stage of learning; poses and time labels spaced from each trial.
    fig = filmstrips(strips, dt=0.01, width=11.0)
    with atomic_file(path) as f:
        fig.savefig(f, dpi=100, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)
    return Path(path)


def _fmt(value: float, censored: bool = False) -> str:
    return ("≥ " if censored else "") + f"{value:.2f}"


def results_table(
    groups: Mapping[str, list[Run]],
    *,
    level: float,
    window: int,
    baseline: str,
    missing: Sequence[str] = (),
) -> str:
    """Markdown: per setting, the IQM of robot hours and of trials until the level, with 95%
    stratified bootstrap intervals over runs, the speed-up against `baseline` in robot hours,
    and the compute; runs that never reached the level count as never reaching it."""
    head = [
        "setting",
        "runs",
        "reached",
        "robot hours to level, IQM [95% CI]",
        "trials to level, IQM",
        f"speed-up vs {baseline}, IQM ratio [95% CI]",
        "wall time per run, median",
        "real-time factor, median",
    ]
    rows = []
    crossings = {
        label: [first_crossing(r, level, window) for r in runs]
        for label, runs in groups.items()
        if runs
    }
    hours = {label: np.array([c.robot_hours for c in cs]) for label, cs in crossings.items()}
    censored = {label: np.array([c.censored for c in cs]) for label, cs in crossings.items()}
    for label, runs in groups.items():
        if not runs:
            rows.append([label, "0", *[""] * (len(head) - 2)])
            continue
        estimate = iqm_interval(hours[label], censored[label])
        trials = iqm(np.array([c.trials for c in crossings[label]]), censored[label])
        ratio = ""
        if label != baseline and baseline in hours:
            speed_up = ratio_interval(
                hours[baseline], censored[baseline], hours[label], censored[label]
            )
            ratio = format_estimate(speed_up, infinite_value="not bounded")
        wall = float(np.median([r.wall_time[-1] for r in runs])) / 3600
        factor = float(np.median([r.real_time_factor for r in runs]))
        reached = f"{len(runs) - int(censored[label].sum())}/{len(runs)}"
        rows.append(
            [
                label,
                str(len(runs)),
                reached,
                format_estimate(estimate),
                format_value(trials, ".0f"),
                ratio,
                f"{wall:.2f} h",
                f"{factor:.1f}x",
            ]
        )
    lines = [
        f"Level: mean reward per step over a trial, averaged over {window} consecutive trials, "
        f"reaching {level:g} (fixed before the runs). {describe_method()}",
        "",
        markdown_table(head, rows).rstrip("\n"),
    ]
    if missing:
        lines += ["", "Runs not finished yet (not in the table): " + ", ".join(missing) + "."]
    return "\n".join(lines) + "\n"


def runs_table(groups: Mapping[str, list[Run]], *, level: float, window: int) -> str:
    """Markdown, one row a run: when it reached the level, its best mean reward per step over
    `window` consecutive trials and when, and the mean over its last `window` trials (a run
    that falls back from its best shows here, where the IQMs of the table cannot)."""
    head = [
        "setting",
        "run",
        "robot hours to level",
        f"best mean over {window} trials (robot hours)",
        f"last {window} trials",
        "robot hours run",
    ]
    rows = []
    for label, runs in groups.items():
        for run in runs:
            crossing = first_crossing(run, level, window)
            peak = peak_and_last(run, window)
            rows.append(
                [
                    label,
                    run.name,
                    _fmt(crossing.robot_hours, crossing.censored),
                    f"{peak.best:.2f} ({peak.best_robot_hours:.2f})",
                    f"{peak.last:.2f}",
                    f"{run.robot_hours:.2f}",
                ]
            )
    return markdown_table(head, rows)
