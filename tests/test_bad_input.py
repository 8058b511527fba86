"""Bad input to the commands and their functions: each is refused with one line that names what
is wrong, before anything is written, and nothing already written changes."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest
from test_train import train

import felis
from felis import cli
from felis.baselines.settings import check_settings
from felis.errors import FelisError
from felis.experiments.paper import paper_sweep
from felis.experiments.sweep import prepare
from felis.trials import load_trials


@pytest.fixture(scope="module")
def run600(tmp_path_factory) -> Path:
    """A run of 600 steps with checkpoints at 300 and 600."""
    run_dir = tmp_path_factory.mktemp("bad-input") / "run"
    train(run_dir, 600)
    return run_dir


def files(folder: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def one_line_error(capsys, *argv: object) -> str:
    code = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


# -- environment options that would fail only once the robot runs ----------------------------
@pytest.mark.parametrize(
    ("env", "option", "message"),
    [
        ("felis/HalfCheetah-v0", "torque_penalty=nan", "torque_penalty must be a finite number"),
        ("felis/HalfCheetah-v0", 'fall_penalty="abc"', "fall_penalty must be a finite number"),
        ("felis/HalfCheetah-v0", "scale_pitch=0", "scale_pitch must be a positive number"),
        ("Pendulum-v1", "g=nan", "g = nan gives states or rewards that are not finite"),
        ("Pendulum-v1", 'g="abc"', "g = 'abc' fails when it runs"),
    ],
)
def test_an_environment_option_that_fails_when_run_is_refused_before_writing(
    env, option, message, run600, tmp_path, capsys
) -> None:
    new = tmp_path / "new"
    argv = ["train", "--env", env, "--algorithm", "bac", "--steps", "300", "--env-option", option]
    assert message in one_line_error(capsys, *argv, "--run-dir", new)
    assert not new.exists()
    # With --force the run that was there is kept: the option fails before it is replaced.
    kept = tmp_path / "kept"
    shutil.copytree(run600, kept)
    before = files(kept)
    assert message in one_line_error(capsys, *argv, "--run-dir", kept, "--force")
    assert files(kept) == before


# -- settings of the SB3 baselines -----------------------------------------------------------
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_baseline_setting_that_is_not_finite_is_refused(value) -> None:
    message = check_settings("sb3-sac", {"learning_rate": value})
    assert message is not None and "learning_rate of sb3-sac must be a finite number" in message
    assert check_settings("sb3-sac", {"learning_rate": 3e-4}) is None


# -- evaluate, render, export ----------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "--max-steps", "0"], "max_steps must be >= 1"),
        (["evaluate", "--seed", "-1"], "a seed is a whole number from 0 to 18446744073709551615"),
        (["render", "--fps", "0"], "fps must be a number > 0"),
        (["render", "--fps", "nan"], "fps must be a number > 0"),
        (["render", "--seconds", "-1"], "seconds must be a number > 0"),
        (["render", "--seconds", "nan"], "seconds must be a number > 0"),
        (["render", "--poses", "0"], "poses must be >= 1"),
        (["render", "--spread", "nan"], "spread must be >= 0 metres"),
        (["render", "--spread", "-5"], "spread must be >= 0 metres"),
        (["render", "--start", "nan"], "start must be >= 0 seconds"),
    ],
)
def test_evaluate_and_render_refuse_bad_values(argv, message, run600, capsys) -> None:
    before = files(run600)
    command, *options = argv
    assert message in one_line_error(capsys, command, run600, *options)
    assert files(run600) == before, "nothing written into the run"


def test_export_of_a_learner_without_an_arctan_perceptron_says_so(tmp_path: Path) -> None:
    agent = felis.Agent("sac", obs_dim=3, act_dim=1, seed=0)
    with pytest.raises(FelisError, match="sac's policy is not an arctan perceptron.*evaluate"):
        felis.export_policy(agent, tmp_path / "policy.npz")
    assert not (tmp_path / "policy.npz").exists()


# -- resuming ----------------------------------------------------------------------------------
def test_a_resume_to_a_budget_the_run_is_past_changes_nothing(run600, tmp_path, capsys) -> None:
    run = tmp_path / "run"
    shutil.copytree(run600, run)
    before = files(run)
    err = one_line_error(capsys, "train", "--resume", run, "--steps", "300")
    assert "is at step 600 already, past the new budget of 300 steps" in err
    assert files(run) == before


def test_an_empty_folder_takes_a_new_run_and_a_plain_file_is_refused(tmp_path, capsys) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    assert train(empty, 300).steps == 300, "an empty folder holds nothing to lose"
    plain = tmp_path / "notes.txt"
    plain.write_text("keep me")
    err = one_line_error(capsys, "train", "--steps", "300", "--run-dir", plain)
    assert "exists and is not a folder" in err and "--resume" not in err
    assert plain.read_text() == "keep me"


# -- per-trial CSVs ----------------------------------------------------------------------------
HEADER = "trial,robot_time,mean_reward,phase\n"


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ("1,5,0.5,walk\n2,10,abc,walk\n3,15,0.7,run\n", "row 2 has mean_reward = 'abc'"),
        ("1,5,0.5,walk\n2,10\n3,15,0.7,run\n", "row 2 has no mean_reward cell"),
        ("1,5,0.5,walk\n2,x,0.6,walk\n", "row 2 has robot_time = 'x'"),
    ],
)
def test_a_damaged_cell_of_a_per_trial_csv_is_named(rows, message, tmp_path, capsys) -> None:
    path = tmp_path / "trials.csv"
    path.write_text(HEADER + rows)
    with pytest.raises(FelisError, match=message):
        load_trials(path)
    assert message in one_line_error(capsys, "summary", path)


def test_text_columns_and_a_row_still_being_written_are_left_out(tmp_path: Path) -> None:
    path = tmp_path / "trials.csv"
    path.write_text(HEADER + "1,5,0.5,walk\n2,10,,walk\n3,15,0.")  # trial 3 is being written
    _, columns = load_trials(path)
    assert set(columns) == {"trial", "robot_time", "mean_reward"}
    assert columns["trial"].tolist() == [1.0, 2.0]
    assert columns["mean_reward"][0] == 0.5 and math.isnan(columns["mean_reward"][1])


# -- felis train --config, FELIS_DEBUG, the API's own arguments --------------------------------
def test_an_empty_config_file_is_refused_not_read_as_the_defaults(tmp_path, capsys) -> None:
    empty = tmp_path / "empty.toml"
    empty.write_text("# nothing set\n")
    run = tmp_path / "run"
    err = one_line_error(capsys, "train", "--config", empty, "--run-dir", run)
    assert "sets nothing" in err and "leave --config out" in err
    assert not run.exists()


@pytest.mark.parametrize("value", ["false", "no", "off", "0", ""])
def test_felis_debug_set_to_a_word_for_off_shows_no_traceback(value, monkeypatch, capsys) -> None:
    monkeypatch.setenv("FELIS_DEBUG", value)
    one_line_error(capsys, "train", "--algorithm", "nope")


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ({"progress": "bogus"}, "progress must be one of"),
        ({"checkpoint_at": [-5]}, "checkpoint_at must be control steps"),
        # Wrongly typed: each would fail deep inside, some only after the folder is written.
        ({"steps": None, "robot_hours": "1"}, r"robot_hours must be a number above 0 .*, got '1'"),
        ({"checkpoint_minutes": "10"}, "checkpoint_minutes must be a finite number above 0"),
        ({"checkpoint_minutes": True}, "checkpoint_minutes must be a finite number above 0"),
        ({"clock": "real-time"}, "clock must be a felis SimulatedClock or RealTimeClock"),
        ({"on_trial_end": "print"}, "on_trial_end must be a function"),
        ({"on_checkpoint": 1}, "on_checkpoint must be a function"),
    ],
)
def test_a_bad_argument_of_the_api_is_refused_before_a_run_folder_is_written(
    arguments, message, tmp_path
) -> None:
    run = tmp_path / "run"
    with pytest.raises(FelisError, match=message):
        felis.train(**{"steps": 300, "run_dir": run, **arguments})
    assert not run.exists()


def test_a_run_folder_that_is_not_a_path_and_a_bad_clock_of_a_resume_are_refused(
    run600, tmp_path
) -> None:
    with pytest.raises(FelisError, match="a run folder is a path .*, got 5"):
        felis.train(steps=300, run_dir=5)  # type: ignore[arg-type]
    with pytest.raises(FelisError, match="a run folder is a path"):
        felis.resume(None)  # type: ignore[arg-type]
    before = files(run600)
    with pytest.raises(FelisError, match="clock must be"):
        felis.resume(run600, clock=object())  # type: ignore[arg-type]
    assert files(run600) == before


def test_load_agent_refuses_unknown_kernels_as_a_bad_argument(tmp_path) -> None:
    # A bad argument, not a damaged checkpoint: no advice to start the run afresh.
    with pytest.raises(ValueError, match="kernels must be one of"):
        felis.load_agent(tmp_path, kernels="gpu")  # type: ignore[arg-type]


# -- felis reproduce ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--workers", "0"], "--workers must be at least 1"),
        (["--scale", "nan"], "scale must be a positive number"),
        (["--scale", "inf"], "scale must be a positive number"),
        (["--seeds", "0"], "seeds must be at least 1"),
    ],
)
@pytest.mark.parametrize("experiment", ["fig2-bac", "baselines", "stability"])
def test_reproduce_refuses_bad_numbers_before_writing(
    experiment, options, message, tmp_path, capsys
) -> None:
    sweep = tmp_path / "sweep"
    argv = ["reproduce", experiment, "--sweep-dir", sweep, "--results-dir", tmp_path / "res"]
    assert message in one_line_error(capsys, *argv, *options)
    assert not sweep.exists() and not (tmp_path / "res").exists()


def test_reproduce_refuses_folders_of_the_wrong_kind(run600, tmp_path, capsys) -> None:
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    sweep = tmp_path / "sweep"
    base = ["reproduce", "stability", "--scale", "0.001"]
    err = one_line_error(capsys, *base, "--sweep-dir", sweep, "--results-dir", afile)
    assert "--results-dir" in err and "is not a folder" in err
    err = one_line_error(capsys, *base, "--sweep-dir", sweep, "--paper-sweep-dir", tmp_path)
    assert "--paper-sweep-dir" in err and "holds no sweep" in err
    assert not sweep.exists()
    before = files(run600)
    err = one_line_error(capsys, *base, "--sweep-dir", run600)
    assert "is a run folder, not a sweep folder" in err
    assert files(run600) == before


def test_a_report_of_another_experiment_s_sweep_is_refused(tmp_path, capsys) -> None:
    sweep = prepare(paper_sweep(0.001, 1), tmp_path / "paper-sweep")
    for experiment in ("baselines", "stability"):
        err = one_line_error(
            capsys, "reproduce", experiment, "--report-only", "--sweep-dir", sweep,
            "--results-dir", tmp_path / "res",
        )  # fmt: skip
        assert f"holds the sweep 'paper', not the one of 'felis reproduce {experiment}'" in err
    (sweep / "sweep.toml").write_bytes(b"\xff\xfe")
    err = one_line_error(capsys, "reproduce", "all", "--report-only", "--sweep-dir", sweep)
    assert "cannot read" in err and "sweep.toml" in err
    assert not (tmp_path / "res").exists()


# -- numbers on the command line -------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        # A seed past the generators' 64 bits.
        (
            ["--seed", "18446744073709551616"],
            "a seed is a whole number from 0 to 18446744073709551615",
        ),
        (["--seed", "-1"], "a seed is a whole number from 0 to 18446744073709551615"),
        # Budgets: finite, and not past a million robot hours or 10^12 steps.
        (["--robot-hours", "inf"], "robot_hours must be a number above 0 and at most 1e+06"),
        (["--robot-hours", "1e300"], "robot_hours must be a number above 0 and at most 1e+06"),
        (["--steps", "1e13"], "steps must be a whole number from 1 to 1e+12"),
        (["--checkpoint-minutes", "inf"], "checkpoint_minutes must be a finite number above 0"),
        # A negative number in e-notation is a value, refused by its range (not "expected one
        # argument"), and a count in e-notation is read as the help shows it.
        (
            ["--algorithm", "sac", "--actor-lr", "-1e-3"],
            "actor_lr must be from 1e-8 to 1 (got -0.001)",
        ),
        (["--database-size", "2.5e3", "--c0", "-1"], "c0 must be a whole number from 0 to 100000"),
        (["--database-size", "2.5"], "expected a whole number, got '2.5'"),
        # Learning that would never end: refused by the settings' ranges.
        (
            ["--algorithm", "sac", "--updates-per-step", "1000000000000"],
            "updates_per_step must be a whole number from 1 to 10000",
        ),
        (["--c0", "1e6"], "c0 must be a whole number from 0 to 100000"),
    ],
)
def test_numbers_of_the_command_line_are_read_and_refused_in_one_line(
    argv, message, tmp_path, capsys
) -> None:
    run = tmp_path / "run"
    err = one_line_error(capsys, "train", "--run-dir", run, *argv)
    assert message in err, err
    assert not run.exists()


def test_help_shows_whole_defaults_as_the_flags_take_them(capsys) -> None:
    assert cli.main(["train", "--algorithm", "sac", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "(default 1000000)" in text and "e+0" not in text, text
    # What the help shows, the flag takes: 1e6 and 1000000 alike.
    config = cli.train._config_from(
        cli.build_parser().parse_args(["train", "--database-size", "1e6"])
    )
    assert config.settings["database_size"] == 1_000_000


def test_a_config_of_one_learner_with_another_algorithm_is_refused(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    argv = ["train", "--config", "crossq-small", "--algorithm", "replaying-bac", "--run-dir", run]
    err = one_line_error(capsys, *argv)
    assert "sets the settings of sac" in err and "would drop" in err, err
    assert "drop 7 of them and keep actor_hidden, critic_hidden:" in err, err
    assert not run.exists()
    # A config of the same learner, or no config, takes --algorithm as before.
    argv = ["train", "--config", "crossq-small", "--algorithm", "sac"]
    config = cli.train._config_from(cli.build_parser().parse_args(argv))
    assert config.algorithm == "sac" and config.settings["batch_norm"] == 1


def test_an_undecodable_config_of_a_run_folder_says_to_restore_it(run600, tmp_path, capsys) -> None:
    run = tmp_path / "run"
    shutil.copytree(run600, run)
    (run / "config.toml").write_bytes(b"\xff\xfe not utf-8")
    before = files(run)
    err = one_line_error(capsys, "train", "--resume", run)
    assert "cannot read config" in err and "restore it from a copy" in err, err
    assert "preset" not in err, err
    assert files(run) == before


def test_a_run_folder_with_sb3_checkpoints_is_named_one_to_resume(run600, tmp_path, capsys) -> None:
    run = tmp_path / "run"
    shutil.copytree(run600, run)
    for path in (run / "checkpoints").iterdir():
        path.rename(path.with_suffix(".sb3"))  # as an SB3 baseline's run keeps them
    err = one_line_error(capsys, "train", "--run-dir", run)
    assert f"continue it with --resume {run}" in err, err
