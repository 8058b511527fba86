"""The felis command end to end on tiny budgets, and its answers to bad input."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import felis
from felis import cli
from felis.baselines import settings as baselines
from felis.cli.arguments import number_text
from felis.cli.train import SETTING_FLAGS
from felis.config import SETTINGS, all_algorithms, settings_of

TINY = [
    "--c0",
    "3",
    "--database-size",
    "2000",
    "--progress",
    "none",
    "--checkpoint-minutes",
    "0.05",
]


def felis_cli(*argv: str | Path) -> int:
    return cli.main([str(a) for a in argv])


def csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A 12-robot-second run of Replaying BAC, made by the CLI."""
    path = tmp_path_factory.mktemp("cli") / "run"
    assert felis_cli("train", "--steps", "1200", "--run-dir", path, *TINY) == 0
    return path


def test_train_writes_a_run_folder(run_dir: Path, capsys) -> None:
    assert sorted(p.name for p in run_dir.iterdir() if p.name != "tensorboard") == [
        "checkpoints",
        "config.toml",
        "diagnostics.csv",
        "trials.csv",
    ]
    assert len(csv_rows(run_dir / "trials.csv")) == 2
    config = felis.load_config(run_dir / "config.toml")
    assert config.steps == 1200 and config.settings["c0"] == 3


def test_resume_continues_to_the_same_rows_as_one_run(run_dir: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    assert felis_cli("train", "--resume", copy, "--steps", "2100", "--progress", "none") == 0
    whole = tmp_path / "whole"
    assert felis_cli("train", "--steps", "2100", "--run-dir", whole, *TINY) == 0
    assert csv_rows(copy / "trials.csv") == csv_rows(whole / "trials.csv")
    a, _ = felis.load_agent(copy)
    b, _ = felis.load_agent(whole)
    assert a.to_bytes() == b.to_bytes()


def test_config_file_repeats_a_run(run_dir: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    code = felis_cli("train", "--config", run_dir / "config.toml", "--run-dir", again,
                     "--progress", "none")  # fmt: skip
    assert code == 0
    assert csv_rows(again / "trials.csv") == csv_rows(run_dir / "trials.csv")


def test_evaluate_reports_reward_and_speed(run_dir: Path, capsys) -> None:
    assert felis_cli("evaluate", run_dir, "--trials", "2", "--max-steps", "100", "--json") == 0
    report = json.loads(capsys.readouterr().out)
    assert report["trials"] == 2 and report["env"] == "felis/HalfCheetah-v0"
    assert [t["steps"] for t in report["per_trial"]] == [100, 100]
    assert np.isfinite(report["mean_reward"]) and np.isfinite(report["mean_speed"])
    assert felis_cli("evaluate", run_dir, "--trials", "1", "--max-steps", "50") == 0
    assert "mean over 1 trials" in capsys.readouterr().out


def test_render_writes_a_clip_and_a_filmstrip(run_dir: Path, tmp_path: Path) -> None:
    gif, png = tmp_path / "trial.gif", tmp_path / "strip.png"
    code = felis_cli("render", run_dir, "--seconds", "0.5", "--video", gif, "--filmstrip", png,
                     "--poses", "5")  # fmt: skip
    assert code == 0
    assert gif.read_bytes()[:6] == b"GIF89a" and png.read_bytes()[:4] == b"\x89PNG"
    import imageio.v3 as iio

    assert iio.imread(gif, index=None).shape[0] == 13, "0.5 s at 25 frames per second"


def test_plot_draws_runs_and_the_pilots_csv(run_dir: Path, tmp_path: Path) -> None:
    pilot = tmp_path / "pilot.csv"
    with open(pilot, "w", newline="") as f:  # the pilot's columns only
        writer = csv.writer(f)
        writer.writerow(["trial", "robot_time", "steps", "mean_reward", "mean_speed", "replays",
                         "mean_k", "capped_share", "mean_abs_d", "wall_time"])  # fmt: skip
        for i in range(1, 31):
            writer.writerow([i, 5.0 * i, 500, -0.1 + 0.01 * i, 0.02 * i, 15000, 9, 0, 0.1, i])
    out = tmp_path / "curve.png"
    code = felis_cli("plot", run_dir, pilot, "-o", out, "--window", "10", "--x", "robot-hours")
    assert code == 0 and out.read_bytes()[:4] == b"\x89PNG"


def test_export_runs_with_numpy_alone(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "policy.npz"
    assert felis_cli("export", run_dir, "-o", out) == 0
    # The snippet of docs/guide/evaluation.md, verbatim in spirit: no felis below this line.
    with np.load(out) as policy:
        hidden, output = policy["hidden"], policy["output"]
        env, sigma = str(policy["env"]), float(policy["sigma"])

    def mu(state):
        h = np.arctan(np.append(state, 1.0) @ hidden)
        return output @ np.append(h, 1.0)

    agent, _ = felis.load_agent(run_dir)
    states = np.random.default_rng(0).normal(size=(5, 31))
    for s in states:
        np.testing.assert_allclose(mu(s), agent.act(s, explore=False), rtol=1e-12, atol=1e-12)
    assert env == "felis/HalfCheetah-v0" and sigma == 5.0
    np.testing.assert_allclose(felis.load_policy(out)(states[0]), mu(states[0]))


def train_help(capsys, *argv: str) -> str:
    assert felis_cli("train", *argv) == 0
    return capsys.readouterr().out


def headings(text: str) -> list[str]:
    """The learners whose settings the help shows, in its order."""
    return re.findall(r"^(\S+) settings:$", text, flags=re.MULTILINE)


def flags_shown(text: str) -> set[str]:
    """The settings among the help's flags (``--b`` is not ``--batch-size``)."""
    return {n for n in SETTING_FLAGS if re.search(rf"(?<![\w-])--{n.replace('_', '-')} ", text)}


def test_help_explains_every_option_under_one_heading_per_learner(capsys) -> None:
    text = train_help(capsys, "--help")
    assert headings(text) == all_algorithms()
    assert flags_shown(text) == set(SETTING_FLAGS)
    # The run's options first, then the learners' settings.
    assert text.index("--run-dir") < text.index("--progress") < text.index("\nbac settings:")
    for group in ("the run:", "the environment:", "the clock", "the run folder"):
        assert f"\n{group}" in text.split("\nbac settings:")[0], group
    # Each learner's own defaults under its heading.
    bac, replaying = text.split("\nbac settings:")[1].split("\nreplaying-bac settings:")[:2]
    assert "(default 5e-05)" in bac and "2.1e-05" not in bac
    assert "(default 2.1e-05)" in replaying.split("\nolpomdp settings:")[0]
    for command in ("evaluate", "render", "plot", "export", "bench"):
        assert felis_cli(command, "--help") == 0
        assert "usage: felis " + command in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "algorithm"),
    [
        (["--algorithm", "sac", "--help"], "sac"),
        (["--help", "--algorithm=sb3-ppo"], "sb3-ppo"),  # --help before what it depends on
        (["--config", "droq", "--help"], "sac"),  # the preset's learner
        (["--config", "replaying-bac-stable", "--algorithm", "bac", "--help"], "bac"),
    ],
)
def test_help_of_one_learner_shows_its_settings_alone(capsys, argv, algorithm) -> None:
    text = train_help(capsys, *argv)
    assert headings(text) == [algorithm]
    assert flags_shown(text) == set(settings_of(algorithm)), algorithm
    assert "--run-dir" in text and "--seed" in text and "--env-option" in text


def test_help_of_a_preset_shows_the_values_it_sets(capsys) -> None:
    text = " ".join(train_help(capsys, "--config", "droq", "--help").split())
    assert "--updates-per-step N G: critic updates per control step" in text
    assert "(default 1; --config: 20)" in text and "(default 0; --config: 0.01)" in text


def test_every_setting_of_every_learner_is_parsed_as_its_flag() -> None:
    # A name that learners share is one flag: it must be the same kind for all of them.
    for name, (_, whole) in baselines.SETTINGS.items():
        if name in SETTINGS:
            assert SETTINGS[name][1] == whole, name
    parser = cli.build_parser()
    for algorithm in all_algorithms():
        defaults = settings_of(algorithm)
        argv = ["train", "--algorithm", algorithm]
        for name, value in defaults.items():
            argv += [f"--{name.replace('_', '-')}", number_text(value)]
        config = cli.train._config_from(parser.parse_args(argv))
        assert config.settings == defaults, algorithm


# --------------------------------------------------------------------------------------------
# Bad input: one line, exit code 2, nothing written
# --------------------------------------------------------------------------------------------
def one_line_error(capsys, *argv: str | Path) -> str:
    code = felis_cli(*argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    return err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--algorithm", "ppo"], "unknown algorithm 'ppo'"),
        (["--env", "NoSuchEnv-v9"], "unknown environment id 'NoSuchEnv-v9'"),
        (["--c0", "-1"], "c0 must be a whole number from 0 to 100000"),
        (["--gamma", "1.5"], "gamma must be in [0, 1)"),
        (["--lambda", "0.5"], "'lambda' is not a setting of replaying-bac"),
        (["--step-halflife", "-5"], "step_halflife must be a finite number >= 0"),
        (["--algorithm", "bac", "--step-halflife", "9"], "'step_halflife' is not a setting of bac"),
        (["--target-tau", "0"], "target_tau must be in (0, 1]"),
        (["--algorithm", "olpomdp", "--target-tau", "0.1"], "(it has no critic)"),
        (["--actor-replay-share", "1.5"], "actor_replay_share must be in (0, 1]"),
        (["--steps", "0"], "steps must be a whole number from 1 to 1e+12"),
        (["--steps", "ten"], "expected a whole number, got 'ten'"),
        (["--env", "Pendulum-v1", "--env-option", "nonsense=1"], "nonsense"),
    ],
)
def test_bad_settings(argv, message, tmp_path: Path, capsys) -> None:
    err = one_line_error(capsys, "train", "--run-dir", tmp_path / "run", *argv)
    assert message in err
    assert not (tmp_path / "run").exists()


def test_bad_config_files(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # where the default run folder would go
    broken = tmp_path / "broken.toml"
    broken.write_text("[run\nalgorithm = 'bac'\n")
    assert "not valid TOML" in one_line_error(capsys, "train", "--config", broken)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[run]\nalgoritm = 'bac'\n")
    assert "unknown key run.algoritm" in one_line_error(capsys, "train", "--config", unknown)
    setting = tmp_path / "setting.toml"
    setting.write_text("[settings]\nc2 = 1.0\n")
    assert "unknown setting settings.c2" in one_line_error(capsys, "train", "--config", setting)
    kind = tmp_path / "kind.toml"
    kind.write_text("[run]\nseed = 'zero'\n")
    assert "run.seed must be a whole number" in one_line_error(capsys, "train", "--config", kind)
    missing = tmp_path / "missing.toml"
    assert "cannot read config" in one_line_error(capsys, "train", "--config", missing)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "broken.toml",
        "kind.toml",
        "setting.toml",
        "unknown.toml",
    ]


def test_existing_run_folder_is_not_overwritten(run_dir: Path, tmp_path: Path, capsys) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    before = {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    err = one_line_error(capsys, "train", "--run-dir", copy, *TINY)
    assert "exists" in err and "--resume" in err and "--force" in err
    assert {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()} == before
    other = tmp_path / "not-a-run"
    other.mkdir()
    (other / "precious.txt").write_text("keep me")
    err = one_line_error(capsys, "train", "--run-dir", other, "--force", *TINY)
    assert "not a felis run folder" in err and (other / "precious.txt").exists()


def test_mismatched_and_damaged_checkpoints(run_dir: Path, tmp_path: Path, capsys) -> None:
    # A run folder whose config says BAC but whose checkpoint holds Replaying BAC.
    other = tmp_path / "other"
    shutil.copytree(run_dir, other)
    config = other / "config.toml"
    text = config.read_text()
    config.write_text(text.replace('algorithm = "replaying-bac"', 'algorithm = "bac"'))
    err = one_line_error(capsys, "train", "--resume", other)
    assert "replaying-bac" in err and "bac" in err
    config.write_text(text.replace("c0 = 3", "c0 = 100"))
    err = one_line_error(capsys, "train", "--resume", other)
    assert "c0 = 3, but" in err and "config.toml says c0 = 100" in err
    # Another environment's shapes.
    err = one_line_error(capsys, "evaluate", run_dir, "--env", "Pendulum-v1")
    assert "31 observations and 6 actions" in err and "Pendulum-v1 has 3 and 1" in err
    # Every checkpoint damaged: nothing to fall back on.
    damaged = tmp_path / "damaged"
    shutil.copytree(run_dir, damaged)
    for path in (damaged / "checkpoints").iterdir():
        path.write_bytes(b"not a checkpoint")
    rows_before = (damaged / "trials.csv").read_bytes()
    err = one_line_error(capsys, "train", "--resume", damaged)
    assert "no intact checkpoint" in err and "not a readable felis checkpoint" in err
    assert "--force" in err
    assert (damaged / "trials.csv").read_bytes() == rows_before
    # Not a run folder; options that would change a resumed run.
    assert "not a felis run folder" in one_line_error(capsys, "train", "--resume", tmp_path)
    err = one_line_error(capsys, "train", "--resume", run_dir, "--c0", "100")
    assert "--c0 cannot change it" in err


def test_ctrl_c_checkpoints_and_exits(tmp_path: Path) -> None:
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "felis.cli", "train", "--steps", "100000000", "--run-dir",
         str(run), "--c0", "3", "--database-size", "2000", "--progress", "lines"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        deadline = time.monotonic() + 60
        for line in proc.stderr:  # wait until the first trial is reported
            if "trial 1 " in line or time.monotonic() > deadline:
                break
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, out
    assert "stopped by SIGINT" in out and f"felis train --resume {run}" in out
    checkpoint = sorted((run / "checkpoints").iterdir())[-1]
    meta, _ = felis.checkpoint.read_checkpoint(checkpoint)
    assert meta["runner"]["trials"] == len(csv_rows(run / "trials.csv")) >= 1


def test_a_second_ctrl_c_ends_a_run_at_once_inside_a_long_learn_call(tmp_path: Path) -> None:
    # SAC with 10,000 updates of 1,024-unit networks from the first step: that step's learn call
    # takes many minutes. The first SIGINT asks the run to stop after the step (its handler must
    # run although the Rust loop holds no GIL), and so makes the second one end the process at
    # once, as documented.
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "felis.cli", "train", "--algorithm", "sac", "--steps", "1000",
         "--run-dir", str(run), "--updates-per-step", "10000", "--learning-starts", "1",
         "--actor-hidden", "1024", "--critic-hidden", "1024", "--progress", "none",
         "--no-tensorboard"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        # trials.csv is written as the loop is set up, its signal handlers a moment later;
        # then its first learn call takes minutes.
        while not (run / "trials.csv").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(3)
        proc.send_signal(signal.SIGINT)
        time.sleep(1)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == -signal.SIGINT, (out, err)
