"""Sweeps: a tiny one on the local pool and on Ray, interrupted and resumed, and its report."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from felis.checkpoint import CheckpointStore, read_checkpoint
from felis.config import Config, load_config
from felis.experiments.analysis import Run
from felis.experiments.paper import paper_sweep, runs_of
from felis.experiments.report import curves_figure, results_table
from felis.experiments.sweep import RunSpec, Sweep, is_finished, prepare, run_sweep

SECONDS = 12.0  # robot seconds per run: two or three trials


def tiny_sweep(name: str = "tiny") -> Sweep:
    runs = tuple(
        RunSpec(
            f"rb-seed{seed}",
            Config(
                algorithm="replaying-bac",
                seed=seed,
                robot_hours=SECONDS / 3600,
                checkpoint_minutes=0.05,  # every 3 robot seconds
                settings={"c0": 5, "database_size": 2000},
            ),
        )
        for seed in (0, 1)
    )
    return Sweep(name, runs)


def results(folder: Path) -> dict[str, tuple[list[dict], bytes]]:
    """Each run's trials (without the wall-clock column) and final agent bytes."""
    out = {}
    for run in sorted((folder / "runs").iterdir()):
        with open(run / "trials.csv") as f:
            rows = [{k: v for k, v in row.items() if k != "wall_time"} for row in csv.DictReader(f)]
        latest = CheckpointStore(run / "checkpoints").latest()
        assert latest is not None, run
        _, agent = read_checkpoint(latest)
        out[run.name] = (rows, agent)
    return out


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("sweep-a")
    report = run_sweep(tiny_sweep(), folder, workers=2)
    assert report.complete(), report.outcomes
    return folder


def test_tiny_sweep_runs_every_run_and_skips_finished_ones(uninterrupted: Path) -> None:
    status = json.loads((uninterrupted / "status.json").read_text())
    assert {k: v["state"] for k, v in status.items()} == {
        "rb-seed0": "finished",
        "rb-seed1": "finished",
    }
    got = results(uninterrupted)
    assert len(got["rb-seed0"][0]) >= 2
    assert got["rb-seed0"][0] != got["rb-seed1"][0], "seeds differ"
    again = run_sweep(tiny_sweep(), uninterrupted, workers=2)
    assert [o.state for o in again.outcomes] == ["skipped", "skipped"]


RUNNER = """
import sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from test_sweep import tiny_sweep
from felis.experiments.sweep import run_sweep
run_sweep(tiny_sweep(), Path(sys.argv[1]), workers=2)
"""


def _interrupt_once_checkpointed(proc: subprocess.Popen, folder: Path, send: Callable) -> None:
    """Calls `send()` (a signal to the sweep `proc`) once a run of `folder` has written a
    checkpoint, and fails if the sweep ended first: then nothing was interrupted."""
    deadline = time.monotonic() + 120
    while not any((folder / "runs").glob("*/checkpoints/*.ckpt")):
        assert proc.poll() is None, "the sweep ended before it was interrupted"
        assert time.monotonic() < deadline, "no checkpoint after 120 s"
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep ended before it was interrupted"
    send()


def _cut_short(folder: Path) -> list[str]:
    """The runs of `folder` that have a checkpoint but did not finish: those a signal cut."""
    return [
        spec.name
        for spec in tiny_sweep().runs
        if any((folder / "runs" / spec.name / "checkpoints").glob("*.ckpt"))
        and not is_finished(spec, folder / "runs" / spec.name)
    ]


@pytest.mark.slow
def test_an_interrupted_sweep_resumes_to_the_same_results(
    uninterrupted: Path, tmp_path: Path
) -> None:
    folder = tmp_path / "sweep-b"
    code = RUNNER.format(tests=str(Path(__file__).parent))
    proc = subprocess.Popen([sys.executable, "-c", code, str(folder)], start_new_session=True)
    # Kill the whole sweep (its workers too) once a checkpoint exists, wherever it is then.
    _interrupt_once_checkpointed(proc, folder, lambda: os.killpg(proc.pid, signal.SIGKILL))
    assert proc.wait() == -signal.SIGKILL
    cut = _cut_short(folder)
    assert cut, "no run was in progress when the sweep was killed"
    report = run_sweep(tiny_sweep(), folder, workers=2)
    assert report.complete(), report.outcomes
    states = {o.name: o.state for o in report.outcomes}
    assert all(states[name] == "finished" for name in cut), "the cut runs were resumed"
    assert results(folder) == results(uninterrupted)


def test_ray_backend_gives_the_same_results(uninterrupted: Path, tmp_path: Path) -> None:
    ray = pytest.importorskip("ray", reason="Ray is the optional 'ray' extra")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        report = run_sweep(tiny_sweep(), tmp_path / "sweep-ray", backend="ray")
    finally:
        ray.shutdown()
    assert report.complete(), report.outcomes
    assert results(tmp_path / "sweep-ray") == results(uninterrupted)


def test_a_folder_of_another_sweep_is_refused(tmp_path: Path) -> None:
    prepare(tiny_sweep(), tmp_path)
    with pytest.raises(ValueError, match="another sweep"):
        prepare(tiny_sweep("other"), tmp_path)
    changed = Sweep("tiny", tiny_sweep().runs[:1])
    with pytest.raises(ValueError, match="another sweep"):
        prepare(changed, tmp_path)
    # a longer budget for the same runs continues them: allowed
    longer = Sweep(
        "tiny",
        tuple(
            RunSpec(s.name, s.config.replace(robot_hours=2 * SECONDS / 3600))
            for s in tiny_sweep().runs
        ),
    )
    prepare(longer, tmp_path)


def test_a_budget_in_steps_continues_only_in_steps_and_only_longer() -> None:
    from felis.experiments.sweep import continues

    run = Config(algorithm="sac", env="HalfCheetah-v5", steps=300_000)
    assert continues(run.replace(steps=1_000_000), run)
    assert continues(run, run)
    assert not continues(run.replace(steps=100_000), run)  # shorter
    assert not continues(run.replace(steps=None, robot_hours=5.0), run)  # another kind
    assert not continues(run.replace(steps=1_000_000, seed=1), run)  # another run
    hours = Config(robot_hours=1.0)
    assert continues(hours.replace(robot_hours=7.0), hours)
    assert not continues(hours.replace(robot_hours=0.5), hours)


def test_a_failing_run_is_reported_not_dropped(tmp_path: Path) -> None:
    bad = RunSpec(
        "bad",
        Config(algorithm="bac", robot_hours=SECONDS / 3600, settings={"sigma": -1.0}),
    )
    report = run_sweep(Sweep("failing", (bad,)), tmp_path, workers=1)
    assert [o.state for o in report.outcomes] == ["failed"]
    assert "sigma" in report.outcomes[0].message
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["bad"]["state"] == "failed"


def test_status_keeps_what_another_part_of_the_sweep_records(tmp_path: Path) -> None:
    # Two failing runs (fast); between their outcomes another process running another part of
    # the same sweep folder records its own run: neither write loses the other's.
    bad = [
        RunSpec(
            name,
            Config(algorithm="bac", robot_hours=SECONDS / 3600, settings={"sigma": -1.0}),
        )
        for name in ("bad-1", "bad-2")
    ]
    status_path = tmp_path / "status.json"
    status_path.write_text("{not json")  # a damaged report is begun again, not a failed sweep

    def another_part(outcome) -> None:
        if outcome.name == "bad-1":
            status = json.loads(status_path.read_text())
            status["other-part"] = {"state": "finished"}
            status_path.write_text(json.dumps(status))

    run_sweep(Sweep("failing", tuple(bad)), tmp_path, workers=1, on_outcome=another_part)
    status = json.loads(status_path.read_text())
    assert sorted(status) == ["bad-1", "bad-2", "other-part"]
    assert status["bad-2"]["state"] == "failed"


def test_the_paper_sweep_has_the_papers_runs() -> None:
    sweep = paper_sweep()
    assert len(runs_of("fig2-bac", sweep)) == 10
    assert len(runs_of("fig2-replay", sweep)) == 5
    c0s = {s.config.settings.get("c0", 30) for s in sweep.runs if s.config.algorithm != "bac"}
    assert c0s == {10, 30, 100, 300}
    budgets = {s.name: s.config.robot_hours for s in sweep.runs}
    assert budgets["bac-seed0"] == 42.0 and budgets["replaying-bac-c0-300-seed2"] == 5.0
    assert "replaying-bac-c0-300-seed3" not in budgets
    assert next(s for s in sweep.runs if s.snapshots_at).name == "replaying-bac-c0-30-seed0"
    assert Sweep.from_toml(sweep.to_toml()) == sweep


def synthetic(name: str, cross_trial: int, n: int, trial_seconds: float = 5.0) -> Run:
    reward = np.where(np.arange(1, n + 1) > cross_trial, 2.0, 0.0)
    t = np.arange(1, n + 1) * trial_seconds
    return Run(name, np.arange(1, n + 1, dtype=float), t, reward, t / 50.0)


def test_table_and_figures_on_synthetic_runs(tmp_path: Path) -> None:
    bac = [synthetic(f"b{k}", 3000 + 100 * k, 6000) for k in range(4)]
    bac.append(synthetic("b-never", 10**9, 6000))  # censored at 6000 trials
    fast = [synthetic(f"r{k}", 300 + 10 * k, 1000) for k in range(3)]
    groups = {"BAC": bac, "Replaying BAC, c0 = 30": fast, "c0 = 100": []}
    table = results_table(groups, level=1.0, window=10, baseline="BAC", missing=["x-seed1"])
    rows = {
        line.split("|")[1].strip(): line for line in table.splitlines() if line.startswith("| ")
    }
    # the window of 10 averages >= 1 five trials after the switch: BAC crosses at trials 3005,
    # 3105, 3205, 3305 and one run never does: the IQM of five, the middle three, 3205 trials
    assert "4/5" in rows["BAC"] and "| 3205 |" in rows["BAC"]
    # 3205 trials x 5 s in hours; the censored run drawn into a resample's middle half leaves
    # the interval open (at its length, 6000 trials, it would close at 8.33 h)
    assert f"| {3205 * 5 / 3600:.2f} [" in rows["BAC"] and ", not bounded] |" in rows["BAC"]
    # Replaying BAC: 305, 315, 325 trials, three runs so the IQM is their mean, 315 trials;
    # speed-up 3205/315, open above like the BAC interval it comes from
    assert "3/3" in rows["Replaying BAC, c0 = 30"] and "| 315 |" in rows["Replaying BAC, c0 = 30"]
    assert f"| {3205 / 315:.2f} [" in rows["Replaying BAC, c0 = 30"]
    assert "not bounded] |" in rows["Replaying BAC, c0 = 30"].split("| 315 |")[1]
    assert "counts as never reaching it (+inf), not as reaching it at its length" in table
    assert "IQM [95% CI]" in table and "10,000 resamples" in table
    assert "| c0 = 100 | 0 |" in table and "x-seed1" in table
    png = curves_figure({"BAC": bac, "fast": fast}, 100, "test", tmp_path / "f.png")
    assert png.stat().st_size > 10_000


def test_reproduce_command_end_to_end(tmp_path: Path) -> None:
    from felis.cli import main

    sweep_dir, out = tmp_path / "sweep", tmp_path / "results"
    args = [
        "reproduce",
        "fig2-replay",
        "--sweep-dir",
        str(sweep_dir),
        "--results-dir",
        str(out),
        "--scale",
        "0.0005",
        "--seeds",
        "1",
        "--workers",
        "1",
    ]
    assert main(args) == 0
    table = (out / "results.md").read_text()
    assert str(tmp_path) not in table, "the page names no folder of this machine"
    assert "| Replaying BAC, c0 = 30 | 1 |" in table
    assert "bac-seed0" in table, "runs not made yet are listed, not dropped"
    assert (out / "runs" / "replaying-bac-c0-30-seed0.csv.gz").stat().st_size > 100
    assert (
        main(
            [
                "reproduce",
                "fig2-replay",
                "--report-only",
                "--sweep-dir",
                str(tmp_path / "none"),
                "--results-dir",
                str(out),
            ]
        )
        == 2
    )


def _open_under(folder: Path) -> list[str]:
    """Processes that hold a file of `folder` open (Linux /proc)."""
    holders = []
    for fd_dir in Path("/proc").glob("[0-9]*/fd"):
        try:
            for fd in fd_dir.iterdir():
                if str(folder) in os.readlink(fd):
                    holders.append(fd_dir.parent.name)
                    break
        except OSError:
            continue
    return holders


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/fd").exists(), reason="needs Linux /proc")
def test_sigterm_stops_the_whole_sweep_and_it_resumes(uninterrupted: Path, tmp_path: Path) -> None:
    folder = tmp_path / "sweep-c"
    code = RUNNER.format(tests=str(Path(__file__).parent))
    proc = subprocess.Popen([sys.executable, "-c", code, str(folder)])
    _interrupt_once_checkpointed(proc, folder, lambda: proc.send_signal(signal.SIGTERM))
    assert proc.wait(timeout=120) == 0
    time.sleep(0.5)
    assert _open_under(folder) == [], "a worker outlived the sweep"
    cut = _cut_short(folder)
    assert cut, "no run was in progress when the sweep was stopped"
    status = json.loads((folder / "status.json").read_text())
    assert all(status[name]["state"] == "stopped" for name in cut), status
    report = run_sweep(tiny_sweep(), folder, workers=2)
    assert report.complete(), report.outcomes
    states = {o.name: o.state for o in report.outcomes}
    assert all(states[name] == "finished" for name in cut), "the cut runs were resumed"
    assert results(folder) == results(uninterrupted)


def test_results_state_each_settings_budget() -> None:
    from felis.experiments import paper
    from felis.experiments.reproduce import budgets

    text = budgets(paper.paper_sweep(extended=("bac-seed3",)))
    assert text == (
        "bac 42 or 100 h, replaying-bac-c0-10 7 h, replaying-bac-c0-30 7 h, "
        "replaying-bac-c0-100 7 h, replaying-bac-c0-300 5 h"
    )


def _full_spec() -> RunSpec:
    # Everything a worker must not lose: environment options, the clock, the kernels, how many
    # checkpoints to keep, and a budget in steps (0.3 s of the real-time clock).
    config = Config(
        algorithm="bac",
        env_options={"fall_penalty": 250.0},
        seed=3,
        clock="real-time",
        steps=30,
        checkpoint_minutes=0.001,  # every 6 steps
        keep_checkpoints=1,
        kernels="baseline",
    )
    return RunSpec("pendulum", config)


def test_a_sweep_keeps_every_field_of_its_configs() -> None:
    sweep = Sweep("full", (_full_spec(), *tiny_sweep().runs))
    assert Sweep.from_toml(sweep.to_toml()) == sweep


def test_workers_rebuild_runs_from_the_full_config(tmp_path: Path) -> None:
    from felis.experiments.sweep import SWEEP_FILE, _execute_by_name

    spec = _full_spec()
    folder = prepare(Sweep("full", (spec,)), tmp_path)
    run_dir = folder / "runs" / spec.name
    outcome = _execute_by_name((folder / SWEEP_FILE).read_text(), spec.name, str(run_dir))
    assert outcome.state == "finished", outcome.message
    written = load_config(run_dir / "config.toml")
    assert written.env_options == {"fall_penalty": 250.0} and written.clock == "real-time"
    assert written.kernels == "baseline" and written.keep_checkpoints == 1
    assert (written.steps, written.robot_hours) == (30, None)
    kept = CheckpointStore(run_dir / "checkpoints").paths()
    assert [p.name for p in kept] == ["step-000000000030.ckpt"], "five were written, one kept"
    meta, _ = read_checkpoint(kept[0])
    assert Config.from_toml(meta["config"]) == written, "the checkpoint holds the same run"
    again = _execute_by_name((folder / SWEEP_FILE).read_text(), spec.name, str(run_dir))
    assert again.state == "skipped", "a steps budget is recognised as finished"


def test_a_sweep_folder_of_felis_0_1_is_taken_up(tmp_path: Path) -> None:
    from felis.experiments.sweep import OLD_SWEEP_FILE, SWEEP_FILE, read_sweep

    sweep = tiny_sweep()
    old = {
        "sweep": sweep.name,
        "runs": {
            s.name: {
                "run": {
                    "algorithm": s.config.algorithm,
                    "env": s.config.env,
                    "seed": s.config.seed,
                    "robot_hours": s.config.robot_hours,
                    "checkpoint_minutes": s.config.checkpoint_minutes,
                },
                "settings": s.config.settings,
                "snapshots_at": [],
            }
            for s in sweep.runs
        },
    }
    (tmp_path / OLD_SWEEP_FILE).write_text(json.dumps(old))
    assert read_sweep(tmp_path) == sweep
    prepare(sweep, tmp_path)
    assert not (tmp_path / OLD_SWEEP_FILE).exists() and (tmp_path / SWEEP_FILE).exists()
    assert read_sweep(tmp_path) == sweep


def test_a_sweep_removes_the_leftovers_of_a_killed_write(tmp_path: Path) -> None:
    prepare(tiny_sweep(), tmp_path)
    leftover = tmp_path / ".status.json.tmp4242"
    leftover.write_text("{")
    prepare(tiny_sweep(), tmp_path)
    assert not leftover.exists() and (tmp_path / "sweep.toml").exists()
