"""``felis reproduce suite`` (felis.experiments.suite): five MuJoCo bodies, the fitted CrossQ
on each, and a report beside the published figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from felis.checkpoint import load_agent
from felis.cli import main
from felis.config import preset_config
from felis.errors import FelisError
from felis.experiments import suite
from felis.experiments.comparison import Measured, load_measured
from felis.experiments.mean_action import MeanAction
from felis.experiments.reference import load_reference
from felis.experiments.suite_report import headline_table, speed_table

REPO = Path(__file__).resolve().parent.parent
REFERENCE = REPO / "docs" / "results" / "suite" / "reference" / "reference.csv"


def test_the_sweep_is_every_task_seed_by_seed_at_its_fitted_size() -> None:
    sweep = suite.suite_sweep()
    assert sweep.name == "suite" and len(sweep.runs) == 30
    felis = [s for s in sweep.runs if s.config.algorithm == "sac"]
    # every task's seed 0 comes before any seed 1: a sweep stopped part way has every task
    assert [s.config.seed for s in felis] == [seed for seed in range(5) for _ in range(5)]
    # SBX's CrossQ at felis's sizes, one seed per task, after felis's seed 1
    names = [s.name for s in sweep.runs]
    assert names[10:15] == [
        f"sbx-crossq-{t}-seed0" for t in ("hopper", "walker2d", "humanoid", "halfcheetah", "ant")
    ]
    for spec in sweep.runs[10:15]:
        actor, critic, batch = suite.SIZES[spec.config.env]
        assert spec.config.algorithm == "sbx-crossq" and spec.config.steps == 40_000
        assert spec.config.settings == {
            "actor_hidden": actor,
            "critic_hidden": critic,
            "batch_size": batch,
            "buffer_size": 40_000,
        }
    crossq = preset_config("crossq")
    for spec in felis:
        config = spec.config
        actor, critic, batch = suite.SIZES[config.env]
        assert config.algorithm == "sac" and config.steps == 300_000
        assert config.settings == {
            **crossq.settings,
            "actor_hidden": actor,
            "critic_hidden": critic,
            "batch_size": batch,
        }
        assert spec.snapshot_steps == (100_000, 300_000)
        assert spec.name == f"crossq-{config.env.split('-')[0].lower()}-seed{config.seed}"
    small = suite.suite_sweep(scale=0.001, seeds=1)
    assert [s.config.steps for s in small.runs] == [300] * 5 + [40] * 5
    assert small.runs[0].snapshot_steps == (100, 300)
    with pytest.raises(FelisError, match="scale must be a positive number"):
        suite.suite_sweep(scale=-1)


def test_each_tasks_period_is_its_environments() -> None:
    from felis.envs.robot import control_period
    from felis.training import make_env

    for env, task in suite.TASKS.items():
        made = make_env(suite.task_config(env, 0, 10))
        assert control_period(made) == pytest.approx(task.control_period), env
        made.close()


def _measured(env: str, name: str, returns_at: dict[int, float], wall: float) -> Measured:
    # A finished run of 10 episodes of 1,000 steps, its snapshots' mean returns `returns_at`
    # and `wall` seconds of wall time per step.
    dt = suite.TASKS[env].control_period
    steps = np.full(10, 1000.0)
    robot = np.cumsum(steps) * dt
    columns = {
        "trial": np.arange(1, 11),
        "robot_time": robot,
        "mean_reward": np.linspace(0.5, 5.0, 10),
        "wall_time": robot / dt * wall,
        "steps": steps,
    }
    actions = {n: MeanAction(n, n, r, r / 1000, 10, 0, 1) for n, r in returns_at.items()}
    return load_measured(columns, name, name, suite.TASKS[env], actions)


def test_the_headline_is_the_published_means_and_felis_iqm_at_300k() -> None:
    reference = load_reference(REFERENCE)
    groups: dict[str, list[Measured]] = {env: [] for env in suite.TASKS}
    # five Hopper runs: the IQM drops the lowest and the highest, 2,000 to 4,000 average 3,000
    for seed, value in enumerate([100.0, 2000.0, 3000.0, 4000.0, 90000.0]):
        groups["Hopper-v5"].append(
            _measured("Hopper-v5", f"h{seed}", {100_000: 1.0, 300_000: value}, 0.004)
        )
    groups["Ant-v5"].append(_measured("Ant-v5", "a0", {100_000: 500.0}, 0.030))
    sbx: dict[str, list[Measured]] = {env: [] for env in suite.TASKS}
    sbx["Hopper-v5"].append(_measured("Hopper-v5", "s0", {}, 0.010))
    table = headline_table(groups, reference, 300_000)
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in table.splitlines()[2:]}
    crossq = [c.strip() for c in rows["CrossQ (1) (v4)"]]
    assert crossq == ["10,012", "2,644", "5,941", "5,712", "9,039"]  # the published means
    felis = [c.strip() for c in rows["felis CrossQ, fitted (1; v5; IQM [95% CI])"]]
    assert felis[1].startswith("3,000 [") and felis[1].endswith("(5 runs)")
    assert felis[3] == "—"  # Ant's run kept no snapshot at 300k
    assert "BRO (10), 5 seeds (v4)" in rows
    # episodes of 1,000 steps: the learning steps are those of episodes 10 on (4.00 ms each)
    speed = speed_table(groups, sbx, learning_starts=9_000)
    hopper = next(line for line in speed.splitlines() if line.startswith("| Hopper-v5"))
    assert "| 8 | 4.00 / 4.00 | 5 | 4.00 | 10.00 | 2.5x |" in hopper
    walker = next(line for line in speed.splitlines() if "Walker2d" in line)
    assert "| — | 0 | — | — | — |" in walker


def test_a_small_suite_runs_and_reports_what_it_has(tmp_path: Path, capsys) -> None:
    sweep_dir, results = tmp_path / "sweep", tmp_path / "results"
    (results / "reference").mkdir(parents=True)
    (results / "reference" / "reference.csv").write_bytes(REFERENCE.read_bytes())
    argv = ["reproduce", "suite", "--sweep-dir", str(sweep_dir), "--results-dir", str(results)]
    argv += ["--scale", "0.0005", "--seeds", "1", "--workers", "1"]
    assert main([*argv, "--runs", "crossq-hopper-*,crossq-walker2d-*"]) == 0
    text = (results / "results.md").read_text()
    assert "Each run: 150 steps" in text
    (unfinished,) = [line for line in text.splitlines() if line.startswith("Runs not finished")]
    left = {part.split()[0] for part in unfinished.split(": ", 1)[1].rstrip(".").split(", ")}
    assert {f"crossq-{n}-seed0" for n in ("ant", "halfcheetah", "humanoid")} <= left
    assert not {"crossq-hopper-seed0", "crossq-walker2d-seed0"} & left
    for name in ("crossq-hopper-seed0", "crossq-walker2d-seed0"):
        # kept at exactly its step, mid-trial: never at the fall that ended a trial
        agent, _ = load_agent(sweep_dir / "runs" / name / "snapshots" / "agent-50steps.ckpt")
        assert agent.steps == 50
        assert (results / "runs" / f"{name}.csv.gz").is_file()
        assert (results / "runs" / f"{name}.json").is_file()
    assert (results / "hopper.png").is_file() and not (results / "ant.png").exists()
    assert "| SimbaV2 (2) | 9,892 / 12,022 |" in text  # the published table, 300k / 1M
    # redrawn from the kept runs alone, once the sweep folder is gone: the same tables
    before = text
    for run in (sweep_dir / "runs").iterdir():
        for f in run.rglob("*"):
            if f.is_file():
                f.unlink()
    assert main([*argv, "--report-only"]) == 0
    assert (results / "results.md").read_text() == before
