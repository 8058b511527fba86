"""``felis reproduce stability`` (felis.experiments.stability): the stable preset's runs, and a
report that answers the experiment's question from finished and kept runs, beside the paper's."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from felis.cli import main
from felis.config import preset_config
from felis.errors import FelisError
from felis.experiments import stability
from felis.experiments.stability import stability_sweep, write_stability_report
from felis.experiments.sweep import DONE, RunSpec, prepare
from felis.trials import diagnostics_beside

REPO = Path(__file__).resolve().parent.parent
PAPER_CSVS = REPO / "docs" / "results" / "paper" / "runs"


def test_the_sweep_is_the_preset_at_c0_100_and_300() -> None:
    preset = preset_config(stability.PRESET)
    assert preset.algorithm == "replaying-bac"
    assert preset.settings["mean_penalty"] > 0  # the option the paper's learner lacks
    assert preset.settings["sigma"] == 7.0  # the paper's 5: more exploration, an earlier take-off
    sweep = stability_sweep()
    assert sweep.name == "stability" and len(sweep.runs) == 10
    by_name = {s.name: s.config for s in sweep.runs}
    config = by_name["stable-c0-100-seed4"]
    assert config.settings == {**preset.settings, "c0": 100}
    assert (config.seed, config.robot_hours, config.diagnose_every) == (4, 7.0, 10)
    assert by_name["stable-c0-300-seed0"].settings["c0"] == 300
    small = stability_sweep(scale=0.01, seeds=2)
    assert [s.name for s in small.runs] == [
        "stable-c0-100-seed0",
        "stable-c0-100-seed1",
        "stable-c0-300-seed0",
        "stable-c0-300-seed1",
    ]
    assert [s.config.robot_hours for s in small.runs] == [pytest.approx(0.07)] * 4
    with pytest.raises(FelisError, match="scale must be a positive number"):
        stability_sweep(scale=0)


def _finished(folder: Path, spec: RunSpec, rewards: np.ndarray) -> None:
    # A finished run of 5-second trials with these mean rewards per step.
    run_dir = folder / "runs" / spec.name
    run_dir.mkdir(parents=True)
    t = 5.0 * np.arange(1, len(rewards) + 1)
    rows = [f"{i + 1},{t[i]},{rewards[i]},{t[i] / 2}" for i in range(len(rewards))]
    text = "trial,robot_time,mean_reward,wall_time\n" + "\n".join(rows) + "\n"
    (run_dir / "trials.csv").write_text(text)
    (run_dir / "config.toml").write_text(spec.config.to_toml(versions={"felis": "0.1.0"}))
    record = {"robot_hours": spec.config.robot_hours, "steps": None, "trials": len(rewards)}
    (run_dir / DONE).write_text(json.dumps(record))


def _rows(table: str, first: str) -> list[list[str]]:
    return [
        [c.strip() for c in line.strip("|").split("|")]
        for line in table.splitlines()
        if line.startswith(f"| {first} |")
    ]


def test_the_report_answers_the_question_from_finished_and_kept_runs(tmp_path: Path) -> None:
    sweep = stability_sweep(scale=0.1, seeds=2)
    folder, out = tmp_path / "sweep", tmp_path / "results"
    prepare(sweep, folder)
    specs = {s.name: s for s in sweep.runs}
    # seed 0 runs from trial 101 on: 100 trials average 1.0 at trial 120 (600 s, 0.17 robot
    # hours) and its last 100 are 5.0; seed 1 takes off at trial 301 (1.0 at 1600 s, 0.44 h),
    # then falls to 2.0 over its last 100
    held = np.r_[np.zeros(100), np.full(200, 5.0)]
    fell = np.r_[np.zeros(300), np.full(100, 5.0), np.full(100, 2.0)]
    _finished(folder, specs["stable-c0-300-seed0"], held)
    _finished(folder, specs["stable-c0-300-seed1"], fell)
    diagnoses = "trial,robot_time,critic_error\n10,50.0,3.5\n"  # seed 1's, kept beside its trials
    (folder / "runs" / "stable-c0-300-seed1" / "diagnostics.csv").write_text(diagnoses)
    write_stability_report(folder, out, paper_csvs=PAPER_CSVS)

    table = (out / "results.md").read_text()
    label = "replaying-bac-stable, c0 = 300"
    assert (
        f"- {label}: 2 of its 2 runs finished; 1 of them reached the level within 0.35 robot "
        "hours, 1 held a mean of at least 4.5 over their last 100 trials." in table
    )
    assert "- replaying-bac-stable, c0 = 100: none of its 2 runs has finished." in table
    assert "at the end of its 0.7 robot hours?" in table
    assert _rows(table, label)[0][:3] == [label, "2", "2/2"]
    assert _rows(table, "replaying-bac-stable, c0 = 100")[0][:2] == [
        "replaying-bac-stable, c0 = 100",
        "0",
    ]
    assert _rows(table, "Replaying BAC, c0 = 300 (paper sweep)")[0][:3][1:] == ["3", "3/3"]
    # each run: when it reached the level, its best and last 100 trials
    runs = {r[1]: r for r in _rows(table, label) if len(r) == 6}
    assert runs["stable-c0-300-seed0"][2:5] == ["0.17", "5.00 (0.28)", "5.00"]
    assert runs["stable-c0-300-seed1"][2:5] == ["0.44", "5.00 (0.56)", "2.00"]
    assert "stable-c0-100-seed0, stable-c0-100-seed1." in table  # not run: listed
    assert str(tmp_path) not in table
    assert "the diagnoses of its networks and replays every 10 trials" in table
    assert (out / "stability.png").stat().st_size > 10_000
    assert sorted(p.name for p in (out / "runs").glob("*.csv.gz")) == [
        "stable-c0-300-seed0.csv.gz",
        "stable-c0-300-seed1-diagnostics.csv.gz",
        "stable-c0-300-seed1.csv.gz",
    ]
    kept_diagnoses = gzip.decompress(
        (out / "runs" / "stable-c0-300-seed1-diagnostics.csv.gz").read_bytes()
    )
    assert kept_diagnoses.decode() == diagnoses
    # where `felis summary --diagnostics` looks beside the kept trials
    beside = diagnostics_beside(out / "runs" / "stable-c0-300-seed1.csv.gz")
    assert [p.name for p in beside if p.exists()] == ["stable-c0-300-seed1-diagnostics.csv.gz"]

    # A part of the sweep made in a fresh folder reads the others from the results folder.
    fresh = tmp_path / "fresh"
    prepare(sweep, fresh)
    write_stability_report(fresh, out, paper_csvs=PAPER_CSVS)
    again = (out / "results.md").read_text()
    assert (
        "keeps (`runs/NAME.csv.gz`, `runs/NAME.json`): stable-c0-300-seed0, stable-c0-300-seed1."
        in again
    )
    assert _rows(again, label) == _rows(table, label)
    # a sweep at another scale finds none of them, and may not write over them
    # a shorter sweep (a trial of the machinery) finds none of them, and may not write over them
    other = tmp_path / "other"
    prepare(stability_sweep(scale=0.05, seeds=2), other)
    write_stability_report(other, out, paper_csvs=PAPER_CSVS)
    assert _rows((out / "results.md").read_text(), label)[0][1] == "0"
    _finished(other, stability_sweep(scale=0.05, seeds=2).runs[2], held)
    with pytest.raises(FelisError, match="another config"):
        write_stability_report(other, out, paper_csvs=PAPER_CSVS)

    # A finished run whose trials cannot be read is a run not made, read from the results
    # folder if it keeps it, never a report not made.
    (folder / "runs" / "stable-c0-300-seed1" / "trials.csv").write_text("trial,robot_time\n")
    write_stability_report(folder, out, paper_csvs=PAPER_CSVS)
    assert _rows((out / "results.md").read_text(), label) == _rows(table, label)
    lost = tmp_path / "lost"
    write_stability_report(folder, lost, paper_csvs=PAPER_CSVS)
    alone = (lost / "results.md").read_text()
    assert "stable-c0-300-seed1 (finished, but its trials cannot be read:" in alone
    assert _rows(alone, label)[0][:3] == [label, "1", "1/1"]


def test_a_run_too_short_for_the_window_is_not_judged(tmp_path: Path) -> None:
    sweep = stability_sweep(scale=0.01, seeds=1)
    folder, out = tmp_path / "sweep", tmp_path / "results"
    prepare(sweep, folder)
    _finished(folder, sweep.runs[1], np.full(50, 5.0))
    write_stability_report(folder, out, paper_csvs=PAPER_CSVS)
    table = (out / "results.md").read_text()
    assert (
        "0 held a mean of at least 4.5 over their last 100 trials (1 too short to judge)." in table
    )
    assert (out / "stability.png").stat().st_size > 10_000  # drawn with points of 50 trials


def test_the_report_refuses_another_experiments_sweep(tmp_path: Path) -> None:
    from felis.experiments.paper import paper_sweep

    prepare(paper_sweep(scale=0.001, seeds=1), tmp_path / "paper")
    with pytest.raises(
        FelisError, match="holds the sweep 'paper', not the one of 'felis reproduce stability'"
    ):
        write_stability_report(tmp_path / "paper", tmp_path / "out", paper_csvs=PAPER_CSVS)
    assert not (tmp_path / "out").exists()


def test_the_command_runs_a_part_of_the_sweep(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(REPO)  # the paper's committed CSVs, read beside
    sweep, results = tmp_path / "sweep", tmp_path / "results"

    def reproduce(*more: str) -> int:
        folders = ["--sweep-dir", str(sweep), "--results-dir", str(results)]
        return main(["reproduce", "stability", *folders, *more])

    assert reproduce("--report-only") == 2  # no sweep there yet
    part = ("--scale", "0.0005", "--seeds", "1", "--workers", "1")
    assert reproduce(*part, "--runs", "nothing-*") == 2
    assert reproduce(*part, "--runs", "stable-c0-100-*") == 0
    assert sorted(p.name for p in (sweep / "runs").iterdir()) == ["stable-c0-100-seed0"]
    table = (results / "results.md").read_text()
    assert "| replaying-bac-stable, c0 = 100 | 1 | 0/1 |" in table
    assert "stable-c0-300-seed0." in table  # not run: listed
    assert (results / "runs" / "stable-c0-100-seed0.csv.gz").is_file()


def test_a_paper_run_that_cannot_be_read_is_listed_not_fatal(tmp_path: Path) -> None:
    folder, csvs = tmp_path / "sweep", tmp_path / "paper-csvs"
    prepare(stability_sweep(scale=0.01, seeds=1), folder)
    csvs.mkdir()
    (csvs / "replaying-bac-c0-30-seed0.csv.gz").write_bytes(b"not gzip")
    write_stability_report(folder, tmp_path / "out", paper_csvs=csvs)
    table = (tmp_path / "out" / "results.md").read_text()
    assert "replaying-bac-c0-30-seed0 (paper sweep: its trials cannot be read:" in table
    assert "replaying-bac-c0-30-seed1 (paper sweep: no replaying-bac-c0-30-seed1.csv.gz" in table
