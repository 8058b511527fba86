"""The simulated-clock runner and the demo that drives it."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

import felis
from felis import demo
from felis.runner import Trial, control_period, run, write_trials_csv


def test_run_counts_robot_time_and_trials() -> None:
    env = felis.envs.make("felis/HalfCheetah-v0")
    agent = felis.Agent("replaying-bac", 31, 6, seed=0)
    seen: list[Trial] = []
    trials = run(env, agent, robot_seconds=12.0, seed=0, on_trial_end=seen.append)
    assert control_period(env) == 0.01
    assert agent.steps == 1200
    assert seen == trials and len(trials) >= 2, "5-second trials, or shorter on a fall"
    assert all(t.steps <= 500 for t in trials)
    assert [t.trial for t in trials] == list(range(1, len(trials) + 1))
    assert trials[-1].replays == 30 * trials[-1].steps, "nu(t) = c0 once t >= c0 / c1"
    assert np.isfinite([t.mean_reward for t in trials]).all()
    assert all(abs(t.mean_speed) < 5 for t in trials)
    ends = np.cumsum([t.steps for t in trials]) * 0.01
    np.testing.assert_allclose([t.robot_time for t in trials], ends)


def test_pendulum_runs_through_the_adapter() -> None:
    env = felis.envs.make("Pendulum-v1")
    agent = felis.Agent("bac", 3, 1, seed=0)
    trials = run(env, agent, robot_seconds=2 * 200 * control_period(env), seed=0)
    assert len(trials) == 2 and trials[0].steps == 200


def test_trials_csv_round_trip(tmp_path: Path) -> None:
    trials = [Trial(1, 5.0, 500, -0.1, 0.2, 15000, 9.0, 0.01, 0.5, 1.5)]
    path = tmp_path / "trials.csv"
    write_trials_csv(path, trials)
    with path.open() as f:
        rows = list(csv.DictReader(f))
    assert rows[0]["trial"] == "1" and float(rows[0]["mean_speed"]) == 0.2
    assert [p.name for p in tmp_path.iterdir()] == ["trials.csv"]


def test_demo_end_to_end(tmp_path: Path, capsys) -> None:
    csv_path, png = tmp_path / "trials.csv", tmp_path / "gait.png"
    argv = [
        "--robot-minutes",
        "0.2",
        "--report-every",
        "1",
        "--csv",
        str(csv_path),
        "--filmstrip",
        str(png),
    ]
    assert demo.main(argv) == 0
    out = capsys.readouterr().out
    assert "replaying-bac on felis/HalfCheetah-v0" in out and "trial      1" in out
    with csv_path.open() as f:
        assert len(list(csv.DictReader(f))) >= 2
    assert png.stat().st_size > 10_000


def test_stub_matches_the_module() -> None:
    stub = (Path(felis.__file__).parent / "_core.pyi").read_text()
    from felis import _core

    for name in [
        "Agent",
        "CheckpointError",
        "DivergenceError",
        "default_settings",
        "algorithms",
        "kernel_name",
        "peak_gflops",
    ]:
        assert f"{name}" in stub and hasattr(_core, name), name
    public = [m for m in dir(_core.Agent) if not m.startswith("_")]
    for member in public:
        assert f"def {member}(" in stub, f"Agent.{member} is missing from _core.pyi"
