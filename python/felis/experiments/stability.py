"""Replay that holds what it learned: the stable preset of Replaying BAC beside the paper's.

The paper sweep found that more replays per step learn sooner but do not hold it (c0 = 100 and
300 peak, then fall; docs/stability.md). This experiment runs the preset :data:`PRESET` (the
paper's learner with the option docs/stability.md argues for) at c0 = :data:`INTENSITIES`,
:data:`SEEDS` seeds of :data:`HOURS` robot hours each on felis/HalfCheetah-v0, with the replay
engine's diagnostics every :data:`DIAGNOSE_EVERY` trials, and shows it beside the paper sweep's
Replaying BAC runs at c0 = :data:`PAPER_INTENSITIES` (read, not run again).

The question is fixed here, before the runs: does every seed reach the paper table's level (a
mean reward per step of 1.0 over 100 trials) within :data:`LEVEL_WITHIN` robot hours, as c0 =
300 does with the paper's settings, and are its last 100 trials at least :data:`HOLD` (a
running gait) at the end of :data:`HOURS` robot hours?
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from felis import atomic
from felis.config import Config, preset_config
from felis.experiments import paper
from felis.experiments.analysis import Run, first_crossing, peak_and_last, run_of_columns
from felis.experiments.kept import check_keepable, finished_runs, keep
from felis.experiments.paper import ABOVE_100_SEEDS, REPLAY_SEEDS, replay_name
from felis.experiments.report import (
    budgets,
    curves_figure,
    paper_trials,
    points_per_curve,
    provenance,
    results_table,
    runs_table,
)
from felis.experiments.sweep import SWEEP_FILE, RunSpec, Sweep, check_budgets, read_own_sweep

PRESET = "replaying-bac-stable"
INTENSITIES = (100, 300)
SEEDS = 5
HOURS = 7.0
DIAGNOSE_EVERY = 10  # trials between diagnoses (felis train --diagnose-every)
PAPER_INTENSITIES = (30, 100, 300)
#: the paper sweep's seeds at each c0 (it ran 3 of 5 robot hours above c0 = 100)
PAPER_SEEDS = {c0: ABOVE_100_SEEDS if c0 > 100 else REPLAY_SEEDS for c0 in PAPER_INTENSITIES}
LEVEL_WITHIN = 0.35  # robot hours
HOLD = 4.5  # mean reward per step over the last 100 trials


def run_name(c0: int, seed: int) -> str:
    """The name of a run of the experiment, e.g. ``stable-c0-300-seed2``."""
    return f"stable-c0-{c0}-seed{seed}"


def label(c0: int, paper: bool) -> str:
    """A setting's row in the table: the paper's settings or the preset, at `c0`."""
    return f"Replaying BAC, c0 = {c0} (paper sweep)" if paper else f"{PRESET}, c0 = {c0}"


def stability_sweep(scale: float = 1.0, seeds: int | None = None) -> Sweep:
    """All runs of the experiment; `scale` multiplies every budget and `seeds` caps the seeds
    per setting (for trials of the machinery)."""
    check_budgets(scale, seeds)
    preset = preset_config(PRESET)
    runs = []
    for c0 in INTENSITIES:
        for seed in range(SEEDS if seeds is None else min(SEEDS, seeds)):
            config = Config(
                algorithm=preset.algorithm,
                seed=seed,
                robot_hours=HOURS * scale,
                diagnose_every=DIAGNOSE_EVERY,
                settings={**preset.settings, "c0": c0},
            )
            runs.append(RunSpec(run_name(c0, seed), config))
    return Sweep("stability", tuple(runs))


def paper_runs() -> dict[int, list[str]]:
    """The paper sweep's runs shown beside, by c0."""
    return {c0: [replay_name(c0, s) for s in range(PAPER_SEEDS[c0])] for c0 in PAPER_INTENSITIES}


def _question(groups: Mapping[str, list[Run]], seeds: int) -> list[str]:
    # The experiment's question, answered per setting of the preset from its finished runs (of
    # `seeds` per setting); a run shorter than the window cannot show whether it held.
    lines = []
    for c0 in INTENSITIES:
        runs = groups[label(c0, paper=False)]
        if not runs:
            lines.append(f"- {label(c0, paper=False)}: none of its {seeds} runs has finished.")
            continue
        early = sum(
            not (c := first_crossing(r, paper.LEVEL, paper.WINDOW)).censored
            and c.robot_hours <= LEVEL_WITHIN
            for r in runs
        )
        judged = [r for r in runs if len(r.trial) >= paper.WINDOW]
        held = sum(peak_and_last(r, paper.WINDOW).last >= HOLD for r in judged)
        short = len(runs) - len(judged)
        lines.append(
            f"- {label(c0, paper=False)}: {len(runs)} of its {seeds} runs finished; "
            f"{early} of them reached the level within {LEVEL_WITHIN:g} robot hours, {held} "
            f"held a mean of at least {HOLD:g} over their last {paper.WINDOW} trials"
            + (f" ({short} too short to judge)" if short else "")
            + "."
        )
    return lines


def write_stability_report(
    folder: Path,
    out: Path,
    *,
    paper_sweep_dir: Path | None = None,
    paper_csvs: Path = Path("docs/results/paper/runs"),
) -> None:
    """The table (``results.md``), the curves (``stability.png``) and the per-trial CSVs of the
    finished runs (``runs/``, kept so that the sweep can be made in parts,
    :mod:`felis.experiments.kept`) of the sweep `folder`, into `out`, beside the paper sweep's
    runs (from `paper_sweep_dir` if given, else the committed CSVs in `paper_csvs`)."""
    sweep = read_own_sweep(folder, "stability")
    found, missing = finished_runs(folder, sweep, out / "runs")
    here = [f for f in found if f.kept is None]
    for f in here:  # all checked before anything is written
        check_keepable(f.spec, out / "runs")
    wanted = paper_runs()
    trials, not_there, source = paper_trials(
        [n for names in wanted.values() for n in names], paper_sweep_dir, paper_csvs
    )
    groups: dict[str, list[Run]] = {}
    for c0, names in wanted.items():
        groups[label(c0, paper=True)] = [
            run_of_columns(n, trials[n], source=f"{n} (paper sweep)") for n in names if n in trials
        ]
    for c0 in INTENSITIES:
        groups[label(c0, paper=False)] = [
            run_of_columns(f.spec.name, f.columns, source=f.trials)
            for f in found
            if f.spec.config.settings["c0"] == c0
        ]
    out.mkdir(parents=True, exist_ok=True)
    for f in here:
        keep(f.spec, f.trials.parent, {}, out / "runs", diagnostics=True)  # the why of a fall
    drawn = {k: v for k, v in groups.items() if v}
    figure = None
    if drawn:
        per_point = points_per_curve(drawn, paper.WINDOW)
        figure = curves_figure(
            drawn,
            per_point,
            f"Replaying BAC: the paper's settings and {PRESET} (points of {per_point} trials)",
            out / "stability.png",
        )
    kept_names = [f.spec.name for f in found if f.kept is not None]
    text = [
        f"# Replay that holds what it learned: {PRESET} beside the paper's settings",
        "",
        "Made by `felis reproduce stability --sweep-dir SWEEP` in a sweep folder SWEEP (and "
        f"`--report-only` to redraw from it); {SEEDS} seeds of {HOURS:g} robot hours per "
        f"setting at full scale (robot hours per run, from {SWEEP_FILE}: {budgets(sweep)}). "
        f"The paper sweep's runs are read from {source}.",
        "",
    ]
    if made := provenance(f.versions for f in found):
        text += [made, ""]
    if kept_names:
        text += [
            f"Read from those this results folder keeps (`runs/NAME.csv.gz`, `runs/NAME.json`): "
            f"{', '.join(kept_names)}.",
            "",
        ]
    budget = max(s.config.robot_hours or 0.0 for s in sweep.runs)
    seeds = len(sweep.runs) // len(INTENSITIES)
    text += [
        f"The question, fixed before the runs: does every seed reach the level within "
        f"{LEVEL_WITHIN:g} robot hours, and hold at least {HOLD:g} over its last "
        f"{paper.WINDOW} trials at the end of its {budget:g} robot hours?",
        "",
        *_question(groups, seeds),
        "",
        "The paper sweep's runs at c0 = 300 are 5 robot hours long, its others 7 (the last "
        "column of each run's row).",
        "",
        results_table(
            groups,
            level=paper.LEVEL,
            window=paper.WINDOW,
            baseline=label(30, paper=True),
            missing=missing + not_there,
        ),
        "Each run:",
        "",
        runs_table(groups, level=paper.LEVEL, window=paper.WINDOW),
        f"Each run's per-trial CSV is `runs/NAME.csv.gz`, the diagnoses of its networks and "
        f"replays every {DIAGNOSE_EVERY} trials `runs/NAME-diagnostics.csv.gz` (`felis summary "
        f"runs/NAME.csv.gz --diagnostics COLUMN...` reads both).",
        "",
        f"Figure: {figure.name if figure else 'none yet'}.",
    ]
    atomic.write_text(out / "results.md", "\n".join(text) + "\n")
    print(f"wrote {out}/results.md and {1 if figure else 0} figures", flush=True)
