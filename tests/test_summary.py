"""felis summary: the table's crossings, best and last against hand-made trials."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from felis.cli import main
from felis.errors import FelisError
from felis.summary import summary_table


def write_trials(path: Path, rewards: list[float], wall_per_trial: float = 2.5) -> Path:
    path.mkdir(parents=True)
    with open(path / "trials.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["trial", "robot_time", "steps", "mean_reward", "wall_time"])
        for i, r in enumerate(rewards, 1):
            w.writerow([i, 5.0 * i, 500, r, wall_per_trial * i])
    return path


def test_crossings_best_last_and_speed_match_the_trials(tmp_path: Path) -> None:
    # 10 trials at 0, then 10 at 2, then 4 at 1: a window of 4 first averages >= 1.0 at trial
    # 12 (0, 0, 2, 2), >= 2 at trial 14; the best window of 4 is 2.0, the last 1.0.
    run = write_trials(tmp_path / "run", [0.0] * 10 + [2.0] * 10 + [1.0] * 4)
    table = summary_table([run], levels=(1.0, 2.0, 3.0), windows=(4,))
    row = table.splitlines()[2].split(" | ")
    assert row[0] == "| run" and row[1] == f"{24 * 5 / 3600:.3f}" and row[2] == "24"
    assert row[3] == f"{12 * 5 / 3600:.3f}" and row[4] == f"{14 * 5 / 3600:.3f}"
    assert row[5] == f"not reached (>= {24 * 5 / 3600:.3f})"
    assert row[6] == f"2.00 ({14 * 5 / 3600:.3f})" and row[7] == "1.00"
    assert row[8] == f"{24 * 2.5 / 3600:.3f}" and row[9].startswith("2.00x")


def test_the_command_prints_and_writes_the_table(tmp_path: Path, capsys) -> None:
    a = write_trials(tmp_path / "a", [1.5] * 30)
    b = write_trials(tmp_path / "b", [0.5] * 30)
    out = tmp_path / "table.md"
    assert main(["summary", str(a), str(b), "--window", "20", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed == out.read_text()
    rows = printed.splitlines()[2:]
    assert [r.split(" | ")[0] for r in rows] == ["| a", "| b"]
    assert rows[0].split(" | ")[3] == f"{20 * 5 / 3600:.3f}"
    assert rows[1].split(" | ")[3].startswith("not reached")


def test_bad_input_is_a_clear_error(tmp_path: Path) -> None:
    run = write_trials(tmp_path / "run", [1.0] * 5)
    with pytest.raises(FelisError, match="levels must be finite"):
        summary_table([run], levels=(float("nan"),))
    with pytest.raises(FelisError, match="windows must be whole numbers >= 1"):
        summary_table([run], windows=(0,))
    with pytest.raises(FelisError):
        summary_table([tmp_path / "nothing-here"])
    # A run shorter than the widest window has no best or last, and says so.
    assert "fewer than 100 trials" in summary_table([run])
