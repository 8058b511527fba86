"""felis summary: the table's crossings, best and last against hand-made trials."""

from __future__ import annotations

import csv
import gzip
import math
import shutil
from pathlib import Path

import pytest

import felis.summary as summary_module
from felis.cli import main
from felis.errors import FelisError
from felis.summary import marks_table, summary_table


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


def test_the_tables_are_never_written_over_a_run_s_own_files(tmp_path: Path, capsys) -> None:
    # A slip such as `-o run/trials.csv` is refused before anything is written.
    run = write_trials(tmp_path / "run", [1.5] * 30)
    before = (run / "trials.csv").read_bytes()
    assert main(["summary", str(run), "-o", str(run / "trials.csv")]) == 2
    err = capsys.readouterr().err
    assert "the tables must be a .md or .txt file, got 'trials.csv'" in err
    assert (run / "trials.csv").read_bytes() == before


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


def write_diagnostics(run: Path, critic_error: list[float]) -> None:
    # a diagnosis at each trial's end (robot time 5 s per trial, as write_trials)
    with open(run / "diagnostics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["trial", "robot_time", "critic_error"])
        for i, e in enumerate(critic_error, 1):
            w.writerow([i, 5.0 * i, "" if math.isnan(e) else e])


def test_marks_say_where_each_run_stood(tmp_path: Path) -> None:
    run = write_trials(tmp_path / "run", [0.0] * 10 + [2.0] * 10 + [1.0] * 4)  # ends at 120 s
    errors = [float(i) for i in range(1, 25)]
    errors[13] = math.nan  # trial 14's diagnosis is missing: left out of the median
    write_diagnostics(run, errors)
    table = marks_table(
        [run], marks=(0.05, 0.02, 0.035), windows=(4, 20), diagnostics=("critic_error",), span=0.01
    )
    rows = [r.split(" | ") for r in table.splitlines()[2:]]
    # 0.02 h = 72 s: trials 1-14 have ended, the last 4 at 2.0; the diagnoses in (36, 72] s are
    # trials 8-14, 14 missing: median of 8..13. 0.035 h: 0.0017 h past the last trial, still in
    # the run (all 24 ended, the last 4 at 1.0); 0.05 h: past the end, left out.
    assert [r[1] for r in rows] == ["0.02", "0.035"]
    assert rows[0][2:] == ["2.00", "fewer than 20 trials", "10.5 |"]
    assert rows[1][2:4] == ["1.00", f"{(6 * 0.0 + 10 * 2.0 + 4 * 1.0) / 20:.2f}"]
    # A per-trial CSV named NAME-trials reads NAME-diagnostics beside it (gzipped or not),
    # with the same result.
    shutil.copy(run / "trials.csv", tmp_path / "pilot-trials.csv")
    with (
        open(run / "diagnostics.csv", "rb") as f,
        gzip.open(tmp_path / "pilot-diagnostics.csv.gz", "wb") as g,
    ):
        g.write(f.read())
    again = marks_table(
        [tmp_path / "pilot-trials.csv"], (0.02, 0.035), (4, 20), ("critic_error",), span=0.01
    )
    assert [r.split(" | ")[1:] for r in again.splitlines()[2:]] == [r[1:] for r in rows]
    # So does a run kept as a sweep's results keep it: NAME.csv.gz, NAME-diagnostics.csv.gz.
    shutil.copy(tmp_path / "pilot-trials.csv", tmp_path / "kept.csv")
    shutil.copy(tmp_path / "pilot-diagnostics.csv.gz", tmp_path / "kept-diagnostics.csv.gz")
    kept = marks_table(
        [tmp_path / "kept.csv"], (0.02, 0.035), (4, 20), ("critic_error",), span=0.01
    )
    assert [r.split(" | ")[1:] for r in kept.splitlines()[2:]] == [r[1:] for r in rows]


def test_marks_bad_input_is_a_clear_error(tmp_path: Path, capsys) -> None:
    run = write_trials(tmp_path / "run", [1.0] * 30)
    with pytest.raises(FelisError, match="marks must be robot hours > 0"):
        marks_table([run], marks=(0.0,))
    with pytest.raises(FelisError, match="span must be robot hours > 0"):
        marks_table([run], marks=(0.01,), span=float("nan"))
    shutil.copy(run / "trials.csv", tmp_path / "some.csv")  # a CSV of no NAME-trials name
    for lacking in (run, tmp_path / "some.csv"):  # no diagnostics.csv in the folder, none beside
        with pytest.raises(FelisError, match="none of the runs has a diagnostics.csv"):
            marks_table([lacking], marks=(0.01,), diagnostics=("critic_error",))
    write_diagnostics(run, [1.0] * 30)
    with pytest.raises(FelisError, match="no column nonsense; its columns: critic_error"):
        marks_table([run], marks=(0.01,), diagnostics=("nonsense",))
    # beside a run with diagnoses, one without them says so in its cells
    table = marks_table([run, tmp_path / "some.csv"], (0.01,), (4,), ("critic_error",))
    assert table.splitlines()[2:] == [
        "| run | 0.01 | 1.00 | 1 |",
        "| some | 0.01 | 1.00 | not recorded |",
    ]
    assert main(["summary", str(run), "--diagnostics", "critic_error"]) != 0
    assert "give them with --at" in capsys.readouterr().err
    # the command prints both tables
    assert main(["summary", str(run), "--window", "4", "--at", "0.02"]) == 0
    printed = capsys.readouterr().out
    assert "| run | robot hours | mean of last 4 trials |" in printed
    assert "| run | 0.02 | 1.00 |" in printed


def test_summary_with_marks_reads_each_run_once(tmp_path: Path, monkeypatch) -> None:
    run = write_trials(tmp_path / "run", [0.0] * 10 + [2.0] * 10 + [1.0] * 4)
    write_diagnostics(run, [float(i) for i in range(1, 25)])
    marks, diagnostics = (0.02, 0.035), ("critic_error",)
    apart = summary_table([run], windows=(4,)) + "\n"
    apart += marks_table([run], marks, (4,), diagnostics, span=0.01)
    reads: list[str] = []
    load = summary_module.load_trials

    def counted(source: str | Path) -> tuple[str, dict]:
        reads.append(str(source))
        return load(source)

    monkeypatch.setattr(summary_module, "load_trials", counted)
    together = summary_table([run], windows=(4,), marks=marks, diagnostics=diagnostics, span=0.01)
    assert together == apart
    assert reads == [str(run)]
    with pytest.raises(FelisError, match="marks must be robot hours > 0"):
        summary_table([run], marks=(-1.0,))
    with pytest.raises(FelisError, match="give them with --at"):
        summary_table([run], diagnostics=diagnostics)
