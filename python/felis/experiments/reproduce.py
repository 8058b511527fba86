"""``felis reproduce``: the paper's experiments, run as one resumable sweep, then reported.

The figures (PNG), the results table (Markdown) and each run's per-trial CSV (gzip) are written
to ``--results-dir``; what is missing is said in the table, never hidden. :func:`run` takes the
command's options as keywords; its flags are :mod:`felis.cli.reproduce`'s.

``felis reproduce baselines`` (:mod:`felis.experiments.baselines`, reported by
:mod:`felis.experiments.comparison`) is a choice of the same positional argument, not a command
of its own: it is one more experiment of the project, run and reported the same way (a sweep
folder, resumed and skipped run by run, ``--scale``, ``--seeds``, ``--report-only``, the same
backends), so a command of its own would repeat every option. What it alone has is two
options: ``--paper-sweep-dir`` (where the paper's runs it shows beside its own are) and
``--learners``. It is not part of ``all``, which is the paper's experiments: it needs the
``baselines`` and ``sbx`` extras and costs as much again in core-hours.

``--learners felis`` runs felis's own runs of it alone, ``sb3`` the baselines' alone (SB3's
and SBX's); the default, ``all``, refuses to start without the extras of its baselines, with
the one-line error of the first missing, before any run. A sweep that ran what it could and
skipped the rest would make a half experiment by accident on any machine without torch; with
the choice explicit, the runs left out are the user's decision, and the table lists them as
not run, never drops them.

``felis reproduce stability`` (:mod:`felis.experiments.stability`) is another: the stable
preset of Replaying BAC at c0 = 100 and 300 beside the paper sweep's runs (``--paper-sweep-dir``
as for the baselines). It is not part of ``all`` either: it is the project's question beyond
the paper, some 30 core-hours at full scale.
"""

from __future__ import annotations

import fnmatch
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from felis import atomic
from felis.baselines.libraries import check_installed
from felis.baselines.settings import is_baseline
from felis.errors import FelisError
from felis.experiments import baselines, paper, robot, stability, suite
from felis.experiments.analysis import first_crossing
from felis.experiments.comparison import write_baselines_report
from felis.experiments.kept import run_versions
from felis.experiments.report import (
    budgets,
    curves_figure,
    gaits_figure,
    load_runs,
    provenance,
    results_table,
    runs_table,
    sweep_runs,
    write_run_csvs,
)
from felis.experiments.robot_report import write_robot_report
from felis.experiments.suite_report import write_suite_report
from felis.experiments.sweep import (
    SWEEP_FILE,
    Outcome,
    Report,
    Sweep,
    read_own_sweep,
    read_sweep,
    run_sweep,
)
from felis.runs import CONFIG_FILE


def _extended(folder: Path) -> tuple[str, ...]:
    # BAC runs already continued past 42 hours, as the sweep folder records them.
    sweep = read_sweep(folder)
    if sweep is None:
        return ()
    return tuple(
        s.name
        for s in sweep.runs
        if s.name.startswith("bac-")
        and s.config.robot_hours is not None
        and s.config.robot_hours > paper.BAC_HOURS * _scale_of(sweep)
    )


def _scale_of(sweep: Sweep) -> float:
    # The sweep's scale, read off a replay run of the paper's length.
    for s in sweep.runs:
        if s.name.startswith("replaying-bac-c0-30-"):
            return (s.config.robot_hours or paper.REPLAY_HOURS) / paper.REPLAY_HOURS
    return 1.0


def matching(names: list[str], patterns: str | None) -> list[str]:
    """The `names` that match one of the comma-separated shell `patterns` (all if ``None``); a
    pattern that matches none of them is an error, not a sweep that silently runs nothing."""
    if patterns is None:
        return names
    chosen = [p.strip() for p in patterns.split(",") if p.strip()]
    if not chosen:
        raise FelisError("--runs names no pattern: give e.g. 'sb3-sac-*', or leave it out")
    for pattern in chosen:
        if not any(fnmatch.fnmatchcase(n, pattern) for n in names):
            raise FelisError(
                f"--runs: no run of this experiment matches '{pattern}'; its runs are named "
                f"like {', '.join(names[:3])}"
            )
    return [n for n in names if any(fnmatch.fnmatchcase(n, p) for p in chosen)]


def _say(outcome: Outcome) -> None:
    line = f"{outcome.name}: {outcome.state}, {outcome.robot_hours:.2f} robot hours"
    if outcome.state == "failed":
        line += f" -- {outcome.message.splitlines()[0]}"
    print(line, flush=True)


@dataclass(frozen=True)
class _Plan:
    # What every experiment of the command takes alike: where its runs go, and which.
    backend: str
    workers: int | None
    ray_address: str | None
    scale: float
    seeds: int | None
    runs: str | None
    report_only: bool

    def sweep(self, folder: Path, sweep: Sweep, names: list[str] | tuple[str, ...]) -> Report:
        return run_sweep(
            sweep,
            folder,
            backend=self.backend,
            workers=self.workers,
            ray_address=self.ray_address,
            on_outcome=_say,
            only=names,
        )


def _say_failed(report: Report, folder: Path) -> None:
    if report.failed:
        print(
            f"felis: {len(report.failed)} runs failed (see {folder}/status.json); "
            "run the same command again to retry them",
            file=sys.stderr,
        )


def _check_arguments(
    *,
    sweep_dir: str | Path | None = None,
    results_dir: str | Path | None = None,
    paper_sweep_dir: str | Path | None = None,
    workers: int | None = None,
) -> None:
    """Refuses what a sweep would otherwise find wrong only when its report is written, hours
    later (a :class:`FelisError` naming the flag)."""
    if workers is not None and workers < 1:
        raise FelisError(f"--workers must be at least 1, got {workers}")
    if results_dir and Path(results_dir).exists() and not Path(results_dir).is_dir():
        raise FelisError(f"--results-dir {results_dir} exists and is not a folder")
    if paper_sweep_dir and read_sweep(Path(paper_sweep_dir)) is None:
        raise FelisError(
            f"--paper-sweep-dir {paper_sweep_dir} holds no sweep: give the paper's sweep "
            "folder, or leave it out for the committed CSVs"
        )
    folder = Path(sweep_dir) if sweep_dir else None
    if folder and (folder / CONFIG_FILE).is_file() and read_sweep(folder) is None:
        raise FelisError(
            f"--sweep-dir {folder} is a run folder, not a sweep folder: give a new folder"
        )


def run(
    experiment: str,
    *,
    sweep_dir: str | Path | None = None,
    results_dir: str | Path | None = None,
    paper_sweep_dir: str | Path | None = None,
    learners: str = "all",
    backend: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    scale: float = 1.0,
    seeds: int | None = None,
    runs: str | None = None,
    report_only: bool = False,
) -> int:
    """``felis reproduce EXPERIMENT``: runs the sweep of `experiment` (one of
    :data:`paper.EXPERIMENTS`, ``"baselines"`` or ``"stability"``) in `sweep_dir`, then writes
    its figures and table into `results_dir`; returns the exit code (0).

    The folders default to ``runs/paper`` and ``docs/results/paper`` (``baselines`` or
    ``stability`` in place of ``paper`` for those experiments). `backend` (``"local"`` or
    ``"ray"``), `workers` and `ray_address` say where the runs go; `scale` multiplies every
    budget and `seeds` caps the seeds per setting; `runs` (comma-separated shell patterns)
    picks a part of the sweep; `report_only` runs nothing. The baselines and the stability
    experiment show the paper's Replaying BAC runs of `paper_sweep_dir` beside theirs (default:
    the committed CSVs); `learners` (:data:`baselines.LEARNERS`) chooses the baselines' runs.
    """
    _check_arguments(
        sweep_dir=sweep_dir,
        results_dir=results_dir,
        paper_sweep_dir=paper_sweep_dir,
        workers=workers,
    )
    plan = _Plan(backend, workers, ray_address, scale, seeds, runs, report_only)
    group = experiment if experiment == "baselines" or experiment in _OWN_SWEEPS else "paper"
    folder = Path(sweep_dir or f"runs/{group}")
    out = Path(results_dir or f"docs/results/{group}")
    paper_dir = Path(paper_sweep_dir) if paper_sweep_dir else None
    if experiment == "baselines":
        _run_baselines(plan, folder, learners)
        write_baselines_report(folder, out, paper_sweep_dir=paper_dir)
    elif experiment in _OWN_SWEEPS:
        make, report = _OWN_SWEEPS[experiment]
        if not report_only:
            sweep = make(scale, seeds)
            names = matching([s.name for s in sweep.runs], runs)
            _say_failed(plan.sweep(folder, sweep, names), folder)
        report(folder, out, paper_dir)
    else:
        _run_paper(plan, folder, experiment)
        write_report(folder, out, experiment)
    return 0


#: The experiments that are a sweep of their own, then a report of its folder: each one's
#: sweep (of ``scale`` and ``seeds``) and its report (of the sweep folder, the results folder
#: and the paper's sweep folder, which only the stability experiment reads).
_OWN_SWEEPS: dict[str, tuple[Callable[[float, int | None], Sweep], Callable[..., None]]] = {
    "stability": (
        stability.stability_sweep,
        lambda folder, out, paper_dir: stability.write_stability_report(
            folder, out, paper_sweep_dir=paper_dir
        ),
    ),
    "suite": (suite.suite_sweep, lambda folder, out, _: write_suite_report(folder, out)),
    "robot": (robot.robot_sweep, lambda folder, out, _: write_robot_report(folder, out)),
}


def _run_paper(plan: _Plan, folder: Path, experiment: str) -> None:
    if plan.report_only:
        return
    sweep = paper.paper_sweep(plan.scale, plan.seeds, _extended(folder))
    names = matching(paper.runs_of(experiment, sweep), plan.runs)
    report = plan.sweep(folder, sweep, names)
    # BAC runs that have not reached the level by 42 hours continue to 100.
    bac = [n for n in names if n.startswith("bac-")]
    loaded, _ = load_runs(folder / "runs", bac)
    more = tuple(
        n for n, r in loaded.items() if first_crossing(r, paper.LEVEL, paper.WINDOW).censored
    )
    if more and report.complete():
        longer = paper.paper_sweep(plan.scale, plan.seeds, _extended(folder) + more)
        report = plan.sweep(folder, longer, more)
    _say_failed(report, folder)


def _run_baselines(plan: _Plan, folder: Path, learners: str) -> None:
    # The sweep of felis.experiments.baselines: the runs of `learners`.
    if plan.report_only:
        return
    sweep = baselines.baselines_sweep(plan.scale, plan.seeds)
    names = matching(baselines.chosen(sweep, learners), plan.runs)
    algorithms = {s.config.algorithm for s in sweep.runs if s.name in names}
    try:
        # before any run starts, not in each worker; SB3's first (SBX is built on it)
        for algorithm in sorted(a for a in algorithms if is_baseline(a)):
            check_installed(algorithm)
    except FelisError as err:
        raise FelisError(f"{err} (or --learners felis: felis's runs alone)") from None
    _say_failed(plan.sweep(folder, sweep, names), folder)


def write_report(folder: Path, out: Path, experiment: str) -> None:
    """Figures, the table and compressed per-trial CSVs of what the sweep `folder` holds, into
    `out`; `experiment` (one of :data:`paper.EXPERIMENTS`) is named in the table's command."""
    sweep = read_own_sweep(folder, "paper")
    runs, missing = sweep_runs(folder, sweep)
    out.mkdir(parents=True, exist_ok=True)
    write_run_csvs(folder / "runs", runs, out / "runs")

    def group(prefix: str) -> list:
        return [r for n, r in runs.items() if n.startswith(prefix)]

    groups = {"BAC": group("bac-")}
    for c0 in paper.INTENSITIES:
        groups[f"Replaying BAC, c0 = {c0}"] = group(f"replaying-bac-c0-{c0}-")
    made = []
    if groups["BAC"] and len(min((r.trial for r in groups["BAC"]), key=len)) >= 1000:
        made.append(
            curves_figure(
                {"BAC": groups["BAC"]},
                1000,
                "Fig. 2 left: BAC (points of 1000 trials)",
                out / "fig2-bac.png",
            )
        )
    replay = groups["Replaying BAC, c0 = 30"]
    if replay and len(min((r.trial for r in replay), key=len)) >= 100:
        made.append(
            curves_figure(
                {"Replaying BAC, c0 = 30": replay},
                100,
                "Fig. 2 middle: Replaying BAC (points of 100 trials)",
                out / "fig2-replay.png",
            )
        )
    intensity = {
        k: v
        for k, v in groups.items()
        if k != "BAC" and v and len(min((r.trial for r in v), key=len)) >= 100
    }
    if intensity:
        made.append(
            curves_figure(
                intensity,
                100,
                "Fig. 2 right: Replaying BAC for several c0",
                out / "fig2-intensity.png",
            )
        )
    snapshots_dir = folder / "runs" / paper.replay_name(30, 0) / "snapshots"
    snapshots = {
        f"after {p.stem.split('-')[1]} of robot time": p
        for p in sorted(
            snapshots_dir.glob("agent-*h.ckpt"), key=lambda p: float(p.stem.split("-")[1][:-1])
        )
    }
    if snapshots:
        made.append(gaits_figure(snapshots, out / "fig3.png"))
    table = results_table(
        groups, level=paper.LEVEL, window=paper.WINDOW, baseline="BAC", missing=missing
    )
    # The sweep folder is named, never its path: this page is read away from the machine.
    command = f"felis reproduce {experiment} --sweep-dir SWEEP"
    text = [
        "# Results of the paper's experiments on felis/HalfCheetah-v0",
        "",
        f"Made by `{command}` in a sweep folder SWEEP (and `--report-only` to redraw from it). "
        f"Robot hours per run, from {SWEEP_FILE}: {budgets(sweep)}.",
        "",
        provenance(run_versions(folder / "runs" / s.name) for s in sweep.runs),
        "",
        table,
        "Each run:",
        "",
        runs_table(groups, level=paper.LEVEL, window=paper.WINDOW),
        "Figures: " + (", ".join(p.name for p in made) or "none yet") + ".",
    ]
    atomic.write_text(out / "results.md", "\n".join(text) + "\n")
    print(f"wrote {out}/results.md and {len(made)} figures", flush=True)
