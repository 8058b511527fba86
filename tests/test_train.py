"""felis.train / felis.resume: run folders, exact resumes, signals, callbacks, real time."""

from __future__ import annotations

import csv
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import felis
from felis.checkpoint import CheckpointStore, load_agent, read_checkpoint
from felis.errors import FelisError, FelisWarning
from felis.trials import Trial

# Small enough to be fast (about 70 us a step), big enough to exercise every part of the loop.
FAST = {"c0": 3, "database_size": 2000}
EVERY_300_STEPS = 0.05  # robot minutes between checkpoints at 100 Hz


def rows(run_dir: Path) -> list[dict[str, str]]:
    """trials.csv without wall_time, the one column that measures the machine."""
    with open(run_dir / "trials.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(f)]


def log_lines(run_dir: Path, name: str = "trials.csv") -> list[bytes]:
    """A log's lines as bytes (line ends included), without the wall_time field."""
    lines = (run_dir / name).read_bytes().splitlines(keepends=True)
    header = lines[0].rstrip(b"\r\n").split(b",")
    skip = header.index(b"wall_time") if b"wall_time" in header else None
    return [b",".join(f for i, f in enumerate(line.split(b",")) if i != skip) for line in lines]


def train(run_dir: Path, steps: int, **kwargs) -> felis.TrainResult:
    return felis.train(
        steps=steps,
        run_dir=run_dir,
        settings=FAST,
        checkpoint_minutes=EVERY_300_STEPS,
        **kwargs,
    )


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, bytes]:
    """An uninterrupted run of 2600 steps."""
    run_dir = tmp_path_factory.mktemp("ref") / "run"
    result = train(run_dir, 2600)
    assert result.stopped == "budget" and result.steps == 2600
    return run_dir, result.agent.to_bytes()


def test_run_folder_holds_config_log_and_checkpoints(reference) -> None:
    run_dir, _ = reference
    config = felis.load_config(run_dir / "config.toml")
    assert config.algorithm == "replaying-bac" and config.env == "felis/HalfCheetah-v0"
    assert config.settings["c0"] == 3 and config.settings["beta_theta"] == 2.1e-5
    text = (run_dir / "config.toml").read_text()
    assert "[versions]" in text and f'felis = "{felis.__version__}"' in text
    assert 'mujoco = "' in text and "seed = 0" in text
    log = rows(run_dir)
    assert [r["trial"] for r in log] == ["1", "2", "3", "4", "5"]
    assert {"reward_speed", "reward_head", "mean_k", "capped_share", "mean_abs_d"} <= set(log[0])
    kept = CheckpointStore(run_dir / "checkpoints").paths()
    assert [p.name for p in kept] == [
        "step-000000002100.ckpt",
        "step-000000002400.ckpt",
        "step-000000002600.ckpt",
    ], "the last three are kept"
    meta, agent_bytes = read_checkpoint(kept[-1])
    assert meta["runner"]["steps"] == 2600 and meta["runner"]["trials"] == 5
    assert meta["env"]["kind"] == "full" and meta["env"]["state"]["physics"].dtype == np.float64
    assert felis.Agent.from_bytes(agent_bytes).steps == 2600


def test_resume_mid_trial_is_exact(reference, tmp_path: Path) -> None:
    ref_dir, ref_bytes = reference
    first = train(tmp_path / "run", 1234)  # stops in the middle of trial 3
    assert first.steps == 1234 and first.checkpoint is not None
    assert first.checkpoint.name == "step-000000001234.ckpt"
    second = felis.resume(tmp_path / "run", steps=2600)
    assert second.agent.to_bytes() == ref_bytes
    assert rows(tmp_path / "run") == rows(ref_dir)
    for log in ("trials.csv", "diagnostics.csv"):  # byte for byte: one line end throughout
        assert log_lines(tmp_path / "run", log) == log_lines(ref_dir, log)
        assert not any(line.endswith(b"\r\n") for line in log_lines(ref_dir, log))
    assert "steps = 2600" in (tmp_path / "run" / "config.toml").read_text()


def test_resume_removes_the_leftovers_of_killed_writes(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    train(run_dir, 600)
    before = (run_dir / "config.toml").read_text()
    leftovers = [
        run_dir / "checkpoints" / ".step-000000000900.ckpt.tmp4242",  # a checkpoint cut short
        run_dir / ".trials.csv.tmp4242",
        run_dir / ".config.toml.tmp17",
    ]
    for path in leftovers:
        path.write_bytes(b"half a file")
    (run_dir / "notes.txt").write_text("mine")
    with pytest.warns(FelisWarning, match="removed the temporary files"):
        felis.resume(run_dir, steps=900)
    assert [p for p in leftovers if p.exists()] == []
    assert (run_dir / "notes.txt").read_text() == "mine", "only felis' own temporary files go"
    # The new budget is the one change to config.toml: settings and versions stay as written.
    after = (run_dir / "config.toml").read_text()
    assert after.replace("steps = 900", "steps = 600") == before


def test_resume_from_an_older_checkpoint_rolls_the_log_back(reference, tmp_path: Path) -> None:
    # As after a crash: the log went on past the last checkpoint that survived.
    ref_dir, ref_bytes = reference
    train(tmp_path / "run", 2600)
    store = CheckpointStore(tmp_path / "run" / "checkpoints")
    for path in store.paths()[1:]:
        path.unlink()
    latest = store.latest()
    assert latest is not None and latest.name == "step-000000002100.ckpt"
    assert len(rows(tmp_path / "run")) == 5, "trial 5 ended after that checkpoint"
    resumed = felis.resume(tmp_path / "run")
    assert [t.trial for t in resumed.trials] == [5]
    assert resumed.agent.to_bytes() == ref_bytes
    assert rows(tmp_path / "run") == rows(ref_dir)


def test_sigterm_checkpoints_and_resume_is_exact(reference, tmp_path: Path) -> None:
    ref_dir, ref_bytes = reference

    def terminate_at_trial_two(trial: felis.Trial) -> None:
        if trial.trial == 2:
            os.kill(os.getpid(), signal.SIGTERM)

    before = signal.getsignal(signal.SIGTERM)
    stopped = train(tmp_path / "run", 2600, on_trial_end=terminate_at_trial_two)
    assert signal.getsignal(signal.SIGTERM) is before, "handlers are restored"
    assert stopped.stopped == "SIGTERM" and stopped.steps == 1000
    assert stopped.checkpoint is not None and stopped.checkpoint.name == "step-000000001000.ckpt"
    resumed = felis.resume(tmp_path / "run")
    assert resumed.stopped == "budget" and resumed.agent.to_bytes() == ref_bytes
    assert rows(tmp_path / "run") == rows(ref_dir)


def test_callbacks_see_trials_and_checkpoints_and_can_stop(tmp_path: Path) -> None:
    seen: list[int] = []
    saved: list[Path] = []

    def on_trial_end(trial: felis.Trial) -> bool:
        seen.append(trial.trial)
        return trial.trial < 2

    result = train(tmp_path / "run", 5000, on_trial_end=on_trial_end, on_checkpoint=saved.append)
    assert seen == [1, 2] and result.stopped == "callback" and result.steps == 1000
    assert [p.name for p in saved] == [f"step-{s:012d}.ckpt" for s in (300, 600, 900, 1000)]


def test_training_without_a_run_folder_writes_nothing(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    result = felis.train(algorithm="bac", steps=600, settings={"actor_hidden": 8})
    assert result.run_dir is None and result.checkpoint is None and len(result.trials) == 1
    assert list(tmp_path.iterdir()) == []


def test_other_environments_resume_exactly_between_trials(tmp_path: Path) -> None:
    # Pendulum has no get_state(): checkpoints wait for a trial's end (200 steps).
    def pendulum(run_dir: Path, steps: int) -> felis.TrainResult:
        return felis.train(
            algorithm="bac", env="Pendulum-v1", steps=steps, run_dir=run_dir,
            settings={"actor_hidden": 8, "critic_hidden": 8}, checkpoint_minutes=0.05,
        )  # fmt: skip

    whole = pendulum(tmp_path / "whole", 1000)
    part = pendulum(tmp_path / "part", 500)
    assert part.steps == 600, "the run ends at the first trial end after its budget"
    assert part.checkpoint is not None
    meta, _ = read_checkpoint(part.checkpoint)
    assert meta["env"]["kind"] == "reset_rng"
    resumed = felis.resume(tmp_path / "part", steps=1000)
    assert resumed.steps == whole.steps == 1000
    assert resumed.agent.to_bytes() == whole.agent.to_bytes()
    assert rows(tmp_path / "part") == rows(tmp_path / "whole")


def test_real_time_clock_through_train(tmp_path: Path) -> None:
    # A fake clock that only moves when slept: every period has time for nu(t) replays. The
    # periods are 1 s, a hundred times the control period: the core measures a learn call's time
    # budget on the machine's own clock, and a loaded machine must not run out of it.
    now = [0.0]
    clock = felis.RealTimeClock(
        period=1.0, now=lambda: now[0], sleep=lambda s: now.__setitem__(0, now[0] + s)
    )
    result = felis.train(steps=600, settings=FAST, clock=clock, run_dir=tmp_path / "run")
    assert result.deadline_misses == 0 and result.steps == 600
    nu = [min(3, int(0.3 * t)) for t in range(1, 601)]  # nu(t) after each step's observe
    assert result.replays == sum(nu)
    assert result.real_time_factor == pytest.approx(0.01)
    assert rows(tmp_path / "run")[0]["deadline_misses"] == "0"


def test_tensorboard_scalars_are_rolled_back_on_resume(tmp_path: Path) -> None:
    pytest.importorskip("tensorboardX", reason="TensorBoard logs are the 'tensorboard' extra")
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    train(tmp_path / "run", 2600)
    store = CheckpointStore(tmp_path / "run" / "checkpoints")
    for path in store.paths()[1:]:
        path.unlink()
    felis.resume(tmp_path / "run")
    events = EventAccumulator(str(tmp_path / "run" / "tensorboard"))
    events.Reload()
    steps = [e.step for e in events.Scalars("trial/mean_reward")]
    assert steps == [1, 2, 3, 4, 5], "trial 5 of the first session was purged"
    assert "reward_terms/reward_head" in events.Tags()["scalars"]


def test_tensorboard_keeps_a_session_that_resumed_within_the_same_second(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # tensorboardX names event files by the second: with the clock stopped, the resumed
    # session's file must not replace the first session's (which held trials 1-4).
    pytest.importorskip("tensorboardX", reason="TensorBoard logs are the 'tensorboard' extra")
    pytest.importorskip("tensorboard")
    import time

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from felis.runs import TensorBoardLog

    monkeypatch.setattr(time, "time", lambda: 1_800_000_000.0)
    first = TensorBoardLog(tmp_path / "tb")
    for number in range(1, 7):
        first.add_trial(_trial(number))
    first.close()
    resumed = TensorBoardLog(tmp_path / "tb", purge_from=5)
    for number in (5, 6, 7):
        resumed.add_trial(_trial(number, mean_reward=2.0))
    resumed.close()
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    scalars = events.Scalars("trial/mean_reward")
    assert [e.step for e in scalars] == [1, 2, 3, 4, 5, 6, 7]
    assert [e.value for e in scalars] == [1.0] * 4 + [2.0] * 3


def _trial(number: int, mean_reward: float = 1.0) -> Trial:
    return Trial(
        trial=number,
        robot_time=5.0 * number,
        steps=500,
        mean_reward=mean_reward,
        mean_speed=0.4,
        replays=500,
        mean_k=float("nan"),
        capped_share=float("nan"),
        mean_abs_d=float("nan"),
        wall_time=1.0,
    )


def test_tensorboard_leaves_out_the_values_a_learner_does_not_have(tmp_path: Path) -> None:
    # SB3's trials have NaN in the replay columns: they are not written as scalars (tensorboardX
    # would warn on each), while the values the trial has are.
    pytest.importorskip("tensorboardX", reason="TensorBoard logs are the 'tensorboard' extra")
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from felis.runs import TensorBoardLog

    log = TensorBoardLog(tmp_path / "tb")
    log.add_trial(_trial(1))
    log.close()
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    tags = events.Tags()["scalars"]
    assert "trial/mean_reward" in tags and "learn/replays_per_step" in tags
    assert not {"learn/mean_k", "learn/capped_share", "learn/mean_abs_d"} & set(tags)


def test_source_commit_only_describes_a_checkout_of_felis(tmp_path, monkeypatch) -> None:
    import shutil
    import subprocess

    from felis.runs import source_commit

    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    package = tmp_path / "felis"
    package.mkdir()
    (package / "__init__.py").write_text("", encoding="utf-8")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t.invalid", "-C", str(tmp_path)]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "commit", "-q", "--allow-empty", "-m", "other"], check=True)
    assert source_commit(package) is None, "an untracked felis inside another repository"
    subprocess.run([*git, "add", "felis"], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "felis"], check=True)
    head = subprocess.run([*git, "rev-parse", "--short=7", "HEAD"], capture_output=True, text=True)
    assert source_commit(package) == head.stdout.strip()


def test_snapshots_are_kept_at_their_step_mid_trial_and_change_nothing(tmp_path: Path) -> None:
    # Pendulum's trials are 200 steps and it has no get_state: its checkpoints are taken at
    # trial ends, its snapshots exactly at their step
    def run(folder: Path, **options: Any) -> list[str]:
        felis.train(env="Pendulum-v1", steps=350, run_dir=folder, tensorboard=False, **options)
        lines = (folder / "trials.csv").read_text().splitlines()
        wall = lines[0].split(",").index("wall_time")
        return [",".join(c for i, c in enumerate(line.split(",")) if i != wall) for line in lines]

    # 350: the budget, inside the second trial: kept there, and the run goes on to the trial's
    # end at 400, where its last checkpoint is
    kept = run(tmp_path / "kept", snapshot_at=[150, 300, 350])
    assert kept == run(tmp_path / "plain")  # the same run, step for step
    assert len(kept) == 3  # a header and two trials of 200 steps
    for step in (150, 300, 350):
        agent, meta = load_agent(tmp_path / "kept" / "snapshots" / f"agent-{step}steps.ckpt")
        assert agent.steps == step and meta["runner"]["steps"] == step
    # the checkpoints a run continues from stay at trial ends
    assert sorted(p.name for p in (tmp_path / "kept" / "checkpoints").iterdir()) == sorted(
        p.name for p in (tmp_path / "plain" / "checkpoints").iterdir()
    )
    with pytest.raises(FelisError, match="snapshot_at must be control steps"):
        felis.train(env="Pendulum-v1", steps=10, snapshot_at=150)  # type: ignore[arg-type]


def test_resume_mid_trial_is_exact_with_the_commands_in_the_state(tmp_path: Path) -> None:
    # The commands on their way are the state's tail, not the environment's: a resume takes
    # them up again from the checkpoint's last state.
    def cheetah(run_dir: Path, steps: int) -> felis.TrainResult:
        return felis.train(
            steps=steps, settings=FAST, run_dir=run_dir, checkpoint_minutes=EVERY_300_STEPS,
            env_options={"command_history": 2},
        )  # fmt: skip

    whole = cheetah(tmp_path / "whole", 900)
    part = cheetah(tmp_path / "part", 450)  # in the middle of a trial
    assert part.steps == 450
    resumed = felis.resume(tmp_path / "part", steps=900)
    assert resumed.agent.to_bytes() == whole.agent.to_bytes()
    assert rows(tmp_path / "part") == rows(tmp_path / "whole")
