"""The felis command tells the user's errors (one line) from felis' bugs (a traceback)."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from felis import cli
from felis.config import ConfigError
from felis.errors import USER_ERRORS, FelisError


def run(capsys, *argv: str | Path) -> tuple[int, str]:
    code = cli.main([str(a) for a in argv])
    return code, capsys.readouterr().err


def test_user_errors_are_one_line_without_a_traceback(tmp_path: Path, capsys) -> None:
    code, err = run(capsys, "train", "--algorithm", "ppo", "--run-dir", tmp_path / "r")
    assert code == 2
    assert err.startswith("felis: error: unknown algorithm 'ppo'") and err.count("\n") == 1
    assert "Traceback" not in err
    assert issubclass(ConfigError, FelisError) and FelisError in USER_ERRORS


def test_a_bug_keeps_its_traceback(monkeypatch, tmp_path: Path, capsys) -> None:
    def broken(*args, **kwargs):
        raise ValueError("an internal mistake")  # a ValueError that is no user's fault

    monkeypatch.setattr(cli.evaluate, "evaluate", broken)
    with pytest.raises(ValueError, match="an internal mistake"):
        cli.main(["evaluate", str(tmp_path)])
    assert "felis: error" not in capsys.readouterr().err, "a bug must not pass for bad input"


def test_a_bug_in_the_command_shows_pythons_traceback(tmp_path: Path) -> None:
    code = (
        "import sys; from felis import cli\n"
        "cli.evaluate.evaluate = lambda *a, **k: 1 / 0\n"
        "sys.exit(cli.main(sys.argv[1:]))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, "evaluate", str(tmp_path)], capture_output=True, text=True
    )
    assert done.returncode == 1
    assert "Traceback" in done.stderr and "ZeroDivisionError" in done.stderr


@pytest.mark.parametrize("how", ["flag", "environment"])
def test_debug_shows_the_traceback_of_user_errors(how, monkeypatch, tmp_path, capsys) -> None:
    argv = ["train", "--algorithm", "ppo", "--run-dir", str(tmp_path / "r")]
    if how == "flag":
        argv = ["--debug", *argv]
    else:
        monkeypatch.setenv("FELIS_DEBUG", "1")
    code, err = run(capsys, *argv)
    assert code == 2
    assert "Traceback" in err and "ConfigError" in err
    assert err.rstrip().splitlines()[-1].startswith("felis: error: unknown algorithm 'ppo'")


def test_files_that_cannot_be_written_are_a_user_error(tmp_path: Path, capsys) -> None:
    trials = tmp_path / "trials.csv"
    trials.write_text("trial,mean_reward\n1,0.5\n2,0.7\n")
    missing = tmp_path / "no-such-folder" / "curve.png"
    code, err = run(capsys, "plot", trials, "-o", missing)
    assert code == 2 and err.startswith(f"felis: error: {missing}") and "Traceback" not in err


def test_ctrl_c_during_start_up_exits_130_quietly(monkeypatch, tmp_path: Path, capsys) -> None:
    def interrupted(config):
        raise KeyboardInterrupt  # Ctrl-C while the environment is being made

    monkeypatch.setattr(cli.train, "make_env", interrupted)
    code, err = run(capsys, "train", "--steps", "10", "--run-dir", tmp_path / "r")
    assert code == 130 and err == ""
    assert not (tmp_path / "r").exists()


def test_sigint_before_training_starts_exits_130_without_a_traceback(tmp_path: Path) -> None:
    # The signal arrives while the command sets up (the environment is slow to make here).
    # Python's own Ctrl-C handler first: a shell that starts the tests in the background
    # leaves SIGINT ignored, and the child would inherit that.
    code = (
        "import os, signal, sys, time\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "from felis import cli\n"
        "real = cli.train.make_env\n"
        "def slow(config):\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    time.sleep(5)\n"
        "    return real(config)\n"
        "cli.train.make_env = slow\n"
        "sys.exit(cli.main(sys.argv[1:]))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, "train", "--steps", "10", "--run-dir", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 128 + signal.SIGINT
    assert "Traceback" not in done.stderr and "KeyboardInterrupt" not in done.stderr
