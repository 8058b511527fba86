"""``felis reproduce``: the paper's experiments, run as one resumable sweep, then reported.

The figures (PNG), the results table (Markdown) and each run's per-trial CSV (gzip) are written
to ``--results-dir``; what is missing is said in the table, never hidden.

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

import argparse
import fnmatch
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from felis import atomic
from felis.baselines.libraries import check_installed
from felis.baselines.settings import is_baseline
from felis.errors import FelisError
from felis.experiments import baselines, paper, stability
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


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "reproduce",
        help="run the paper's experiments (a resumable sweep) and write figures and the table",
        description=(
            "Runs the paper's experiments with its settings on felis/HalfCheetah-v0 as one sweep "
            "over seeds and settings, resuming interrupted runs and skipping finished ones, then "
            "draws Fig. 2 and Fig. 3 and writes the results table. At full scale the sweep is "
            "20 to 30 core-hours: stop it any time and run the same command again. "
            "'baselines' runs Stable-Baselines3's SAC and TD3 (and SBX's SAC for speed) beside "
            "felis's Replaying BAC (needs the baselines and sbx extras; docs/baselines.md)."
        ),
    )
    p.add_argument(
        "experiment",
        choices=(*paper.EXPERIMENTS, "baselines", "stability"),
        help="fig2-bac (BAC, 10 runs), fig2-replay (Replaying BAC c0 = 30, 5 runs), "
        "fig2-intensity (c0 = 10, 30, 100, 300), fig3 (gaits), all (the paper's), baselines "
        "(SB3's SAC and TD3, SBX's SAC, beside Replaying BAC), or stability (the "
        f"{stability.PRESET} preset at c0 = 100 and 300, 10 runs, beside the paper's settings)",
    )
    p.add_argument(
        "--sweep-dir",
        default=None,
        help="the sweep folder (default runs/paper; runs/baselines or runs/stability for "
        "those experiments)",
    )
    p.add_argument(
        "--results-dir",
        default=None,
        help="where figures, table and CSVs go (default docs/results/paper; "
        "docs/results/baselines or docs/results/stability for those experiments)",
    )
    p.add_argument(
        "--paper-sweep-dir",
        default=None,
        help="baselines, stability: the paper's sweep folder, whose Replaying BAC runs are "
        "shown beside "
        "(default: the committed CSVs in docs/results/paper/runs)",
    )
    p.add_argument(
        "--learners",
        choices=baselines.LEARNERS,
        default="all",
        help="baselines: run felis's runs, the baselines' (SB3's and SBX's), or all (default; "
        "the baselines need the baselines and sbx extras)",
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: a process pool on this machine (default); ray: a Ray cluster",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="parallel runs on the local pool (default: one per core)",
    )
    p.add_argument("--ray-address", default=None, help="the Ray cluster to join (default: local)")
    p.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="multiply every budget, e.g. 0.01 for a trial of the machinery",
    )
    p.add_argument("--seeds", type=int, default=None, help="at most this many seeds per setting")
    p.add_argument(
        "--runs",
        default=None,
        help="run only the runs whose names match one of these comma-separated shell patterns, "
        "e.g. 'sb3-td3-*,sbx-*' (a part of the sweep; the table still lists every run)",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="only draw and tabulate what the sweep folder holds",
    )
    p.set_defaults(command=run)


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


def _sweep_of(args: argparse.Namespace, folder: Path, sweep: Sweep, only: Iterable[str]) -> Report:
    return run_sweep(
        sweep,
        folder,
        backend=args.backend,
        workers=args.workers,
        ray_address=args.ray_address,
        on_outcome=_say,
        only=only,
    )


def _say_failed(report: Report, folder: Path) -> None:
    if report.failed:
        print(
            f"felis: {len(report.failed)} runs failed (see {folder}/status.json); "
            "run the same command again to retry them",
            file=sys.stderr,
        )


def _check_arguments(args: argparse.Namespace) -> None:
    # What a sweep would otherwise find wrong only when its report is written, hours later.
    if args.workers is not None and args.workers < 1:
        raise FelisError(f"--workers must be at least 1, got {args.workers}")
    if args.results_dir and Path(args.results_dir).exists() and not Path(args.results_dir).is_dir():
        raise FelisError(f"--results-dir {args.results_dir} exists and is not a folder")
    if args.paper_sweep_dir and read_sweep(Path(args.paper_sweep_dir)) is None:
        raise FelisError(
            f"--paper-sweep-dir {args.paper_sweep_dir} holds no sweep: give the paper's sweep "
            "folder, or leave it out for the committed CSVs"
        )
    sweep_dir = Path(args.sweep_dir) if args.sweep_dir else None
    if sweep_dir and (sweep_dir / CONFIG_FILE).is_file() and read_sweep(sweep_dir) is None:
        raise FelisError(
            f"--sweep-dir {sweep_dir} is a run folder, not a sweep folder: give a new folder"
        )


def run(args: argparse.Namespace) -> int:
    _check_arguments(args)
    if args.experiment == "baselines":
        return run_baselines(args)
    if args.experiment == "stability":
        return run_stability(args)
    folder = Path(args.sweep_dir or "runs/paper")
    if not args.report_only:
        sweep = paper.paper_sweep(args.scale, args.seeds, _extended(folder))
        names = matching(paper.runs_of(args.experiment, sweep), args.runs)
        report = _sweep_of(args, folder, sweep, names)
        # BAC runs that have not reached the level by 42 hours continue to 100.
        bac = [n for n in names if n.startswith("bac-")]
        runs, _ = load_runs(folder / "runs", bac)
        more = tuple(
            n for n, r in runs.items() if first_crossing(r, paper.LEVEL, paper.WINDOW).censored
        )
        if more and report.complete():
            longer = paper.paper_sweep(args.scale, args.seeds, _extended(folder) + more)
            report = _sweep_of(args, folder, longer, more)
        _say_failed(report, folder)
    write_report(folder, Path(args.results_dir or "docs/results/paper"), args.experiment)
    return 0


def run_baselines(args: argparse.Namespace) -> int:
    """``felis reproduce baselines``: the sweep of :mod:`felis.experiments.baselines` (the runs
    of ``--learners``), then its table and figures."""
    folder = Path(args.sweep_dir or "runs/baselines")
    if not args.report_only:
        sweep = baselines.baselines_sweep(args.scale, args.seeds)
        names = matching(baselines.chosen(sweep, args.learners), args.runs)
        algorithms = {s.config.algorithm for s in sweep.runs if s.name in names}
        try:
            # before any run starts, not in each worker; SB3's first (SBX is built on it)
            for algorithm in sorted(a for a in algorithms if is_baseline(a)):
                check_installed(algorithm)
        except FelisError as err:
            raise FelisError(f"{err} (or --learners felis: felis's runs alone)") from None
        _say_failed(_sweep_of(args, folder, sweep, names), folder)
    paper_dir = Path(args.paper_sweep_dir) if args.paper_sweep_dir else None
    out = Path(args.results_dir or "docs/results/baselines")
    write_baselines_report(folder, out, paper_sweep_dir=paper_dir)
    return 0


def run_stability(args: argparse.Namespace) -> int:
    """``felis reproduce stability``: the sweep of :mod:`felis.experiments.stability`, then its
    table and figure."""
    folder = Path(args.sweep_dir or "runs/stability")
    if not args.report_only:
        sweep = stability.stability_sweep(args.scale, args.seeds)
        names = matching([s.name for s in sweep.runs], args.runs)
        _say_failed(_sweep_of(args, folder, sweep, names), folder)
    paper_dir = Path(args.paper_sweep_dir) if args.paper_sweep_dir else None
    out = Path(args.results_dir or "docs/results/stability")
    stability.write_stability_report(folder, out, paper_sweep_dir=paper_dir)
    return 0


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
