"""``felis reproduce baselines``: its sweep, its table on synthetic runs against hand
computations, snapshots at given steps, and a tiny real run of felis's part of it (SB3's part is
in test_baselines.py, which needs the baselines extra)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import felis
from felis.checkpoint import CheckpointStore
from felis.cli import main
from felis.config import Config, make_environment, preset_config
from felis.envs import control_period
from felis.errors import FelisError
from felis.experiments import comparison, mean_action
from felis.experiments.analysis import Run
from felis.experiments.baselines import TASKS, V0, V5, baselines_sweep, chosen
from felis.experiments.comparison import Measured, measured, runs_rows, task_table
from felis.experiments.mean_action import MeanAction
from felis.experiments.statistics import format_estimate, iqm_interval
from felis.experiments.sweep import Sweep, prepare

REPO = Path(__file__).resolve().parent.parent


def test_the_sweep_has_the_experiments_runs() -> None:
    sweep = baselines_sweep()
    specs = {s.name: s for s in sweep.runs}
    assert len(specs) == 6 + 1 + 10 + 3 + 5 + 3
    for algorithm in ("sb3-sac", "sb3-td3"):
        for seed in range(3):
            spec = specs[f"{algorithm}-v0-seed{seed}"]
            config = spec.config
            assert (config.algorithm, config.env, config.seed) == (algorithm, V0, seed)
            assert (config.robot_hours, config.steps) == (1.0, None)
            # rl-zoo3's settings but the replay buffer, capped at the run's 360000 steps
            assert config.settings == {"buffer_size": 360_000}
            # 1 robot hour is 360000 steps at 100 Hz: 1M steps is past its end
            assert spec.snapshot_steps == (100_000, 300_000)
        assert f"{algorithm}-v0-seed3" not in specs
    # SBX's SAC: one run of the same hour and settings, for the speed columns
    sbx = specs["sbx-sac-v0-seed0"]
    assert (sbx.config.algorithm, sbx.config.env, sbx.config.robot_hours) == ("sbx-sac", V0, 1.0)
    assert sbx.config.settings == {"buffer_size": 360_000}
    assert sbx.snapshot_steps == (100_000, 300_000) and "sbx-sac-v0-seed1" not in specs
    for c0 in (30, 100):
        for seed in range(5):
            config = specs[f"replaying-bac-c0-{c0}-v5-seed{seed}"].config
            assert (config.algorithm, config.env, config.seed) == ("replaying-bac", V5, seed)
            assert (config.steps, config.robot_hours) == (1_000_000, None)
            assert config.settings.get("c0", 30) == c0  # the paper's settings otherwise
            assert specs[f"replaying-bac-c0-{c0}-v5-seed{seed}"].snapshot_steps == (
                100_000,
                300_000,
                1_000_000,
            )
    for seed in range(3):
        spec = specs[f"sb3-sac-v5-seed{seed}"]
        assert (spec.config.algorithm, spec.config.env, spec.config.steps) == (
            "sb3-sac",
            V5,
            300_000,
        )
        assert spec.snapshot_steps == (100_000, 300_000)
        assert spec.config.settings == {"buffer_size": 300_000}
    # felis's CrossQ: the crossq-small preset, 5 seeds of 7 robot hours and 3 of 1M steps on
    # HalfCheetah-v5, snapshots at SB3's 300k among them
    small = preset_config("crossq-small").settings
    for seed in range(5):
        spec = specs[f"crossq-v0-seed{seed}"]
        assert (spec.config.algorithm, spec.config.env, spec.config.robot_hours) == ("sac", V0, 7.0)
        assert spec.config.settings == small
        assert spec.snapshot_steps == (100_000, 300_000, 1_000_000)
    for seed in range(3):
        spec = specs[f"crossq-v5-seed{seed}"]
        assert (spec.config.env, spec.config.steps, spec.config.settings) == (V5, 1_000_000, small)
        assert spec.snapshot_steps == (100_000, 300_000, 1_000_000)
    assert "crossq-v5-seed3" not in specs and "crossq-v0-seed5" not in specs
    assert Sweep.from_toml(sweep.to_toml()) == sweep
    assert len(chosen(sweep, "felis")) == 18 and len(chosen(sweep, "sb3")) == 10
    assert all(not n.startswith(("sb3-", "sbx-")) for n in chosen(sweep, "felis"))


def test_scale_and_seeds_shrink_the_sweep_for_trials_of_the_machinery() -> None:
    sweep = baselines_sweep(scale=0.01, seeds=2)
    specs = {s.name: s for s in sweep.runs}
    assert len(specs) == 2 * 2 + 1 + 2 * 2 + 2 + 2 + 2
    assert specs["sb3-td3-v0-seed1"].config.robot_hours == pytest.approx(0.01)
    assert specs["sb3-td3-v0-seed1"].snapshot_steps == (1000, 3000)  # of its 3600 steps
    assert specs["replaying-bac-c0-100-v5-seed1"].config.steps == 10_000
    assert specs["sb3-sac-v5-seed0"].config.steps == 3000
    assert specs["sb3-sac-v5-seed0"].config.settings == {"buffer_size": 3000}
    with pytest.raises(FelisError, match="scale must be a positive number"):
        baselines_sweep(scale=0)


def test_the_tasks_control_periods_are_their_environments() -> None:
    for env, task in TASKS.items():
        made = make_environment(env)
        try:
            assert control_period(made) == pytest.approx(task.control_period)
        finally:
            made.close()


def _run(name: str, rewards: np.ndarray, trial_seconds: float, factor: float) -> Run:
    t = np.arange(1, len(rewards) + 1) * trial_seconds
    return Run(name, np.arange(1, len(rewards) + 1, dtype=float), t, rewards, t / factor)


def _switching(n: int, at: int, before: float, after: float) -> np.ndarray:
    return np.where(np.arange(1, n + 1) > at, after, before)


def _rows(table: str) -> dict[str, list[str]]:
    rows = {}
    for line in table.splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0] if cells[1].isdigit() else cells[1]] = cells
    return rows


def test_the_v0_table_against_hand_computations() -> None:
    task = TASKS[V0]
    # 720 trials of 5 s: one robot hour. Reward 0 up to trial `at`, then 3: the mean over 100
    # trials is 3 m / 100 after m trials at 3, so it reaches 1.0 at m = 34 and 2.5 at m = 84.
    sac = [
        Measured(f"sac{k}", _run(f"sac{k}", _switching(720, at, 0.0, 3.0), 5.0, f), task)
        for k, (at, f) in enumerate([(100, 0.5), (200, 0.6), (300, 0.7)])
    ]
    never = _run("td3-never", _switching(720, 650, 0.0, 3.0), 5.0, 0.5)  # 70 trials at 3: 2.1
    td3 = [Measured("td3-0", _run("td3-0", _switching(720, 50, 0.0, 3.0), 5.0, 0.5), task)]
    td3.append(Measured("td3-never", never, task))
    table = task_table(task, {"SB3 SAC": sac, "SB3 TD3": td3, "empty": []}, [])
    rows = _rows(table)
    hours_1 = [(at + 34) * 5 / 3600 for at in (100, 200, 300)]
    hours_25 = [(at + 84) * 5 / 3600 for at in (100, 200, 300)]
    # three runs: the IQM is their mean
    estimate = iqm_interval(np.array(hours_1))
    assert estimate.value == pytest.approx(234 * 5 / 3600)
    assert rows["SB3 SAC"][2:4] == ["3/3", format_estimate(estimate)]
    assert rows["SB3 SAC"][4:6] == ["3/3", format_estimate(iqm_interval(np.array(hours_25)))]
    # wall seconds per step 0.01 / factor; the median of 0.5, 0.6 and 0.7 is 0.6
    assert rows["SB3 SAC"][6:] == [f"{0.01 / 0.6:.2e}", "0.60x"]
    # TD3: one run reaches 1.0 at trial 84 (0.1167 h), the other at 684 (0.95 h), and 2.5
    # only the first, at trial 134; the other is censored at its length, one hour.
    # The censored run counts as never reaching it: the IQM of two runs is their mean, +inf;
    # resamples of the first run twice bound it below by that run's time.
    assert rows["SB3 TD3"][4:6] == ["1/2", f"not reached [{134 * 5 / 3600:.2f}, not bounded]"]
    assert rows["SB3 TD3"][2] == "2/2"
    assert rows["empty"][:2] == ["empty", "0"]

    each = _rows(runs_rows(task, {"SB3 TD3": td3}, []))
    assert each["td3-never"][2:4] == [f"{684 * 5 / 3600:.2f}", "≥ 1.00"]
    assert each["td3-never"][5] == f"{3.0 * 70 / 100:.2f}"  # last 100: 70 trials at 3
    assert each["td3-never"][-1] == "1.00"  # robot hours run


def test_the_v5_table_counts_steps_and_episode_returns() -> None:
    task = TASKS[V5]
    # Episodes of 1000 steps (50 robot seconds): reward per step 0, then 1.5, a return of 1500:
    # the mean over 10 episodes reaches 1000 after 7 such episodes, never 3000.
    runs = []
    for k, at in enumerate((20, 40, 60, 80)):
        run = _run(f"rb{k}", _switching(200, at, 0.0, 1.5), 50.0, 20.0)
        actions = {}
        if k < 3:  # the last one kept no snapshot at 100k
            taken = 100_000 if k else 101_000
            actions[100_000] = MeanAction(100_000, taken, 1000.0 * (k + 1), 1.0, 10, 0, 1)
        runs.append(measured(run, np.full(200, 1000), task, actions))
    assert runs[0].run.mean_reward[-1] == 1500.0  # the return, not the reward per step
    rows = _rows(task_table(task, {"Replaying BAC, c0 = 30": runs}, [100_000, 300_000]))
    row = rows["Replaying BAC, c0 = 30"]
    estimate = iqm_interval(np.array([(at + 7) * 1000 for at in (20, 40, 60, 80)], dtype=float))
    assert estimate.value == 57_000  # four runs: the IQM is the mean of the middle two
    assert row[2:4] == ["4/4", format_estimate(estimate, ".0f")]
    assert row[4:6] == ["0/4", "not reached"]  # every run censored at 200 episodes
    estimate = iqm_interval(np.array([1000.0, 2000.0, 3000.0]))
    assert row[6] == f"{format_estimate(estimate, '.0f')} (3/4) *"  # one taken after the step
    assert row[7] == "—"
    assert row[8:] == [f"{0.05 / 20:.2e}", "20.00x"]
    labels = table_head(task_table(task, {"x": runs}, [100_000, 1_000_000]))
    assert "mean action at 100k steps, IQM [95% CI]" in labels
    assert "mean action at 1M steps, IQM [95% CI]" in labels


def table_head(table: str) -> list[str]:
    return [c.strip() for c in table.splitlines()[0].strip("|").split("|")]


def test_a_run_keeps_its_agent_at_the_steps_asked(tmp_path: Path) -> None:
    small: dict[str, float] = {"database_size": 2000, "c0": 2}
    run = tmp_path / "run"
    # felis/HalfCheetah-v0 checkpoints at any step: exactly at 150 and 420, then at the end
    felis.train(
        Config(steps=500, settings=small, checkpoint_minutes=60.0),
        run_dir=run,
        checkpoint_at=[150, 420],
        tensorboard=False,
    )
    steps = [int(p.stem.split("-")[1]) for p in CheckpointStore(run / "checkpoints").paths()]
    assert steps == [150, 420, 500]
    # Gymnasium's HalfCheetah-v5 is checkpointed between trials: at the first trial end (1000)
    other = tmp_path / "v5"
    felis.train(
        Config(env=V5, steps=2000, settings=small, checkpoint_minutes=600.0),
        run_dir=other,
        checkpoint_at=[300],
        tensorboard=False,
    )
    steps = [int(p.stem.split("-")[1]) for p in CheckpointStore(other / "checkpoints").paths()]
    assert steps == [1000, 2000]


def _cli(tmp_path: Path, *more: str) -> int:
    return main(
        [
            "reproduce",
            "baselines",
            "--sweep-dir",
            str(tmp_path / "sweep"),
            "--results-dir",
            str(tmp_path / "results"),
            *more,
        ]
    )


def test_a_tiny_run_of_felis_runs_writes_table_figures_and_csvs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(REPO)  # the paper's committed CSVs, read beside
    monkeypatch.setattr(mean_action, "EPISODES", 2)  # 10 at full scale
    code = _cli(
        tmp_path, "--learners", "felis", "--scale", "0.001", "--seeds", "1", "--workers", "1"
    )
    assert code == 0
    out, runs = tmp_path / "results", tmp_path / "sweep" / "runs"
    table = (out / "results.md").read_text()
    assert str(tmp_path) not in table and str(REPO) not in table
    assert "| Replaying BAC, c0 = 30 | 1 | 0/1 | not reached |" in table
    assert "| Replaying BAC, c0 = 300 (paper sweep) | 3 | 3/3 |" in table
    assert "committed per-trial CSVs" in table
    # SB3's runs were not run: listed, not dropped
    assert "| SB3 SAC | 0 |" in table and "sb3-sac-v5-seed0" in table
    assert "| SBX SAC (1 seed: for speed) | 0 |" in table and "sbx-sac-v0-seed0" in table
    # felis's CrossQ ran with felis's learners, on both tasks
    assert "| felis CrossQ (crossq-small) | 1 |" in table
    assert (out / "runs" / "crossq-v0-seed0.csv.gz").stat().st_size > 100
    for name in ("replaying-bac-c0-30-v5-seed0", "replaying-bac-c0-100-v5-seed0"):
        assert (out / "runs" / f"{name}.csv.gz").stat().st_size > 100
        snapshots = sorted(p.name for p in (runs / name / "snapshots").iterdir())
        assert snapshots == [
            "agent-1000steps.ckpt",
            "agent-100steps.ckpt",
            "agent-300steps.ckpt",
            "evaluations.json",
        ]
        cache = json.loads((runs / name / "snapshots" / "evaluations.json").read_text())
        # 100 and 300 steps fall inside the first episode: felis's loop keeps the agent there,
        # mid-episode, not at the episode's end
        assert {k: v["taken_at"] for k, v in cache.items()} == {
            "agent-1000steps.ckpt": 1000,
            "agent-100steps.ckpt": 100,
            "agent-300steps.ckpt": 300,
        }
    assert (out / "halfcheetah-v0.png").stat().st_size > 10_000
    assert (out / "halfcheetah-v5.png").stat().st_size > 10_000

    # Again: every run is skipped and nothing is evaluated anew.
    def no_evaluation(*args: object, **kwargs: object) -> None:
        raise AssertionError("a cached snapshot was evaluated again")

    real_evaluate = mean_action.evaluate
    monkeypatch.setattr(mean_action, "evaluate", no_evaluation)
    before = {p: p.stat().st_mtime_ns for p in runs.glob("*/trials.csv")}
    assert _cli(tmp_path, "--learners", "felis", "--scale", "0.001", "--seeds", "1") == 0
    assert {p: p.stat().st_mtime_ns for p in runs.glob("*/trials.csv")} == before
    status = json.loads((tmp_path / "sweep" / "status.json").read_text())
    assert {v["state"] for v in status.values()} == {"skipped"}
    assert (out / "results.md").read_text() == table

    # A part of the sweep in a fresh folder (another machine, another day): the runs it does
    # not make are read from those the results folder keeps, mean actions and all.
    monkeypatch.setattr(mean_action, "evaluate", real_evaluate)
    fresh = tmp_path / "fresh"
    part = ["--learners", "felis", "--scale", "0.001", "--seeds", "1", "--workers", "1"]
    assert _cli(fresh, *part, "--runs", "nothing-*") == 2  # a pattern that matches no run
    assert _cli(fresh, *part, "--runs", "replaying-bac-c0-100-*") == 0
    made = sorted(p.name for p in (fresh / "sweep" / "runs").iterdir())
    assert made == ["replaying-bac-c0-100-v5-seed0"]
    alone = (fresh / "results" / "results.md").read_text()  # a results folder keeping nothing
    assert "| Replaying BAC, c0 = 30 | 0 |" in alone and "| Replaying BAC, c0 = 100 | 1 |" in alone
    assert "results folder keeps" not in alone
    # the same part, reported into the first results folder, which keeps c0 = 30's run and
    # CrossQ's
    comparison.write_baselines_report(fresh / "sweep", out)
    merged = (out / "results.md").read_text()
    assert "3 runs are read from those this results folder keeps" in merged
    assert "replaying-bac-c0-30-v5-seed0, crossq-v0-seed0, crossq-v5-seed0." in merged

    def row(text: str) -> list[str]:  # the run's row of the table of single runs
        return [line for line in text.splitlines() if "| replaying-bac-c0-30-v5-seed0 |" in line]

    assert len(row(merged)) == 1 and row(merged) == row(table)  # mean actions and all
    # a sweep at another scale finds none of them
    other = tmp_path / "other"
    prepare(baselines_sweep(scale=0.002, seeds=1), other)
    comparison.write_baselines_report(other, out)
    assert "| Replaying BAC, c0 = 30 | 0 |" in (out / "results.md").read_text()


def test_the_paper_runs_come_from_a_paper_sweep_folder_if_given(tmp_path: Path) -> None:
    assert _cli(tmp_path, "--report-only") == 2  # no sweep there yet
    folder = tmp_path / "sweep"
    prepare(baselines_sweep(scale=0.001, seeds=1), folder)
    paper = tmp_path / "paper"
    from felis.experiments.paper import paper_sweep

    prepare(paper_sweep(scale=0.001, seeds=1), paper)
    comparison.write_baselines_report(folder, tmp_path / "out", paper_sweep_dir=paper)
    table = (tmp_path / "out" / "results.md").read_text()
    assert "the paper sweep's folder" in table
    assert "replaying-bac-c0-30-seed0 (paper sweep)" in table  # not run: listed
    assert "replaying-bac-c0-30-seed1 (not in that sweep) (paper sweep)" in table
    assert "| Replaying BAC, c0 = 30 (paper sweep) | 0 |" in table
