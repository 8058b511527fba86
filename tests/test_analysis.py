"""The curve and table arithmetic on synthetic runs with known answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from felis.experiments.analysis import (
    Run,
    first_crossing,
    learning_curve,
    load_run,
    peak_and_last,
)
from felis.experiments.kept import run_versions
from felis.experiments.report import provenance, runs_table
from felis.trials import Trial, load_trials, moving_average, write_trials_csv


def synthetic(name: str, rewards: list[float], trial_seconds: float = 5.0) -> Run:
    n = len(rewards)
    return Run(
        name=name,
        trial=np.arange(1, n + 1, dtype=float),
        robot_time=np.arange(1, n + 1) * trial_seconds,
        mean_reward=np.array(rewards, dtype=float),
        wall_time=np.arange(1, n + 1) * 0.2,
    )


def test_crossing_at_a_known_trial() -> None:
    # reward 0 for 100 trials, then 1: a window of 10 first averages >= 0.5 at trial 105
    run = synthetic("a", [0.0] * 100 + [1.0] * 50)
    c = first_crossing(run, level=0.5, window=10)
    assert not c.censored
    assert c.trials == 105
    assert c.robot_hours == pytest.approx(105 * 5.0 / 3600)


def test_a_run_that_never_crosses_is_censored_at_its_length() -> None:
    run = synthetic("b", [0.1] * 720)  # one robot hour of 5-second trials
    c = first_crossing(run, level=0.5, window=10)
    assert c.censored and c.trials == 720 and c.robot_hours == pytest.approx(1.0)


def test_peak_and_last_show_a_run_that_falls_back() -> None:
    # 0 for 20 trials, 3 for 10, then 1 for 20: a window of 10 peaks at 3 when trial 30 ends
    run = synthetic("c", [0.0] * 20 + [3.0] * 10 + [1.0] * 20)
    peak = peak_and_last(run, window=10)
    assert peak.best == pytest.approx(3.0)
    assert peak.best_robot_hours == pytest.approx(30 * 5.0 / 3600)
    assert peak.last == pytest.approx(1.0)
    assert np.isnan(peak_and_last(synthetic("d", [1.0] * 9), window=10).best)
    row = runs_table({"fast": [run]}, level=0.5, window=10).splitlines()[-1]
    # the window of 10 first reaches 0.5 at trial 22 (two 3s): 22 x 5 s = 0.03 robot hours
    assert row == "| fast | c | 0.03 | 3.00 (0.04) | 1.00 | 0.07 |"
    with pytest.raises(ValueError):
        peak_and_last(run, window=0)


def test_learning_curve_averages_blocks_then_runs() -> None:
    a = synthetic("a", [0.0, 2.0, 4.0, 6.0, 99.0])  # the fifth trial is no full block
    b = synthetic("b", [2.0, 4.0, 6.0, 8.0])
    curve = learning_curve([a, b], trials_per_point=2)
    np.testing.assert_allclose(curve.mean, [2.0, 6.0])  # ((1+3)/2, (5+7)/2)
    np.testing.assert_allclose(curve.sigma, [np.std([1.0, 3.0], ddof=1)] * 2)
    np.testing.assert_array_equal(curve.trial, [2, 4])
    np.testing.assert_allclose(curve.robot_hours, [10 / 3600, 20 / 3600])
    with pytest.raises(ValueError):
        learning_curve([a], trials_per_point=10)


def test_load_run_reads_the_runner_csv(tmp_path: Path) -> None:
    path = tmp_path / "run-3" / "trials.csv"
    path.parent.mkdir()
    trials = [Trial(i, 5.0 * i, 500, 0.1 * i, 0.2, 100, 9.0, 0.0, 1.0, 0.1 * i) for i in (1, 2)]
    write_trials_csv(path, trials)
    run = load_run(path)
    assert run.name == "run-3"
    np.testing.assert_allclose(run.mean_reward, [0.1, 0.2])
    empty = tmp_path / "empty.csv"
    empty.write_text("trial,robot_time\n")
    with pytest.raises(ValueError, match="no trials"):
        load_run(empty)


def test_provenance_sums_up_what_made_the_runs(tmp_path: Path) -> None:
    for name, day, source in [("a", "2026-12-13", "abc1234"), ("b", "2026-12-15", "abc1234")]:
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.toml").write_text(
            f'[versions]\nfelis = "0.1.0"\nsource = "{source}"\nkernels = "avx2+fma"\n'
            f'cpu = "Some CPU"\ndate = "{day}T10:00:00+00:00"\n',
            encoding="utf-8",
        )
    line = provenance(run_versions(tmp_path / n) for n in ["a", "b", "not-started"])
    assert line == (
        "The runs were made by felis 0.1.0 (source abc1234) with the avx2+fma kernels on "
        "Some CPU, begun 2026-12-13 to 2026-12-15."
    )
    assert provenance([run_versions(tmp_path / "not-started")]) == ""


def test_one_moving_average_for_plots_and_the_table() -> None:
    values = np.array([1.0, 2.0, 3.0, 4.0])
    # plots: one point per trial, of the trials there are at the start
    np.testing.assert_allclose(moving_average(values, 2), [1.0, 1.5, 2.5, 3.5])
    np.testing.assert_allclose(moving_average(values, 9), [1.0, 1.5, 2.0, 2.5])
    # the table: full windows only
    np.testing.assert_allclose(moving_average(values, 3, partial=False), [2.0, 3.0])
    assert moving_average(values, 5, partial=False).size == 0
    with pytest.raises(ValueError, match="at least 1"):
        moving_average(values, 0)


def test_plots_and_the_analysis_read_trials_csv_alike(tmp_path: Path) -> None:
    path = tmp_path / "run" / "trials.csv"
    path.parent.mkdir()
    path.write_text("trial,robot_time,mean_reward,note\n1,5.0,0.5,a\n2,10.0,,b\n")
    label, columns = load_trials(path.parent)
    assert label == "run" and "note" not in columns, "a text column is left out"
    run = load_run(path)
    np.testing.assert_array_equal(run.mean_reward, columns["mean_reward"])
    assert np.isnan(run.mean_reward[1]) and np.isnan(run.wall_time).all()
