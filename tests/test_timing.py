"""The runner's own response time in the real-time clock (from a state's arrival to its command
leaving), per trial in trials.csv; none in the simulated clock."""

from __future__ import annotations

import time
from pathlib import Path

import gymnasium
import numpy as np

import felis
from felis.config import Config
from felis.runner import Runner
from felis.trials import TIMING_COLUMNS, load_trials


class _StampingMachine:
    """A send/receive robot that stamps when each state left it and each command arrived."""

    control_period = 0.002
    observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float64)

    def __init__(self, trial_steps: int = 25) -> None:
        self.trial_steps = trial_steps
        self.state_left: list[float] = []
        self.command_came: list[float] = []
        self.t = 0

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict]:
        self.t = 0
        self.state_left.append(time.perf_counter())
        return np.array([0.0]), {}

    def send(self, action: np.ndarray) -> None:
        self.command_came.append(time.perf_counter())

    def receive(self) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        ended = self.t == self.trial_steps
        out: tuple[np.ndarray, float, bool, bool, dict] = (
            np.array([0.1 * self.t]),
            0.0,
            False,
            ended,
            {},
        )
        if not ended:
            self.state_left.append(time.perf_counter())
        return out


def test_each_trial_has_its_response_times_within_what_the_robot_saw() -> None:
    machine = _StampingMachine()
    agent = felis.Agent("replaying-bac", 1, 1, seed=0, c0=5)
    trials: list = []
    Runner(machine, agent, clock="real-time", on_trial_end=trials.append).run(100)
    assert len(trials) == 4
    # what the robot saw between a state leaving it and the command for it arriving: the
    # runner's own measure lies inside it
    gaps_ms = (np.array(machine.command_came) - np.array(machine.state_left[:100])) * 1e3
    for k, trial in enumerate(trials):
        timing = trial.timing
        assert list(timing) == list(TIMING_COLUMNS)
        median, p99, longest = (timing[c] for c in TIMING_COLUMNS)
        assert 0 < median <= p99 <= longest
        assert longest <= gaps_ms[25 * k : 25 * (k + 1)].max() + 1e-3


def test_the_simulated_clock_writes_no_timing_and_the_real_time_clock_does(
    tmp_path: Path,
) -> None:
    for clock in ("simulated", "real-time"):
        run = tmp_path / clock
        # trials of 0.5 s at 10 ms: 100 steps are a second of wall time in the real-time clock
        config = Config(clock=clock, steps=100, env_options={"trial_duration": 0.5})
        felis.train(config, run_dir=run, tensorboard=False)
        _, columns = load_trials(run / "trials.csv")
        header = (run / "trials.csv").read_text().splitlines()[0].split(",")
        if clock == "simulated":
            assert not set(TIMING_COLUMNS) & set(header)
        else:
            assert header[-3:] == list(TIMING_COLUMNS)
            assert np.all(columns["response_ms_median"] > 0)
            # a stepped environment's response is the act at its period's start, not the
            # period's learning and sleep (10 ms)
            assert np.all(columns["response_ms_median"] < 5)
            assert np.all(columns["response_ms_max"] >= columns["response_ms_p99"])


def test_a_real_time_run_of_an_older_felis_resumes_with_its_own_columns(tmp_path: Path) -> None:
    run = tmp_path / "run"
    config = Config(clock="real-time", steps=100, env_options={"trial_duration": 0.5})
    felis.train(config, run_dir=run, tensorboard=False)
    # as felis wrote it before the timing columns
    lines = (run / "trials.csv").read_text().splitlines()
    keep = len(lines[0].split(",")) - len(TIMING_COLUMNS)
    (run / "trials.csv").write_text(
        "".join(",".join(line.split(",")[:keep]) + "\n" for line in lines)
    )
    felis.resume(run, steps=200, tensorboard=False)
    header, *rows = (run / "trials.csv").read_text().splitlines()
    assert "response_ms_median" not in header and len(rows) == 4
    assert all(len(row.split(",")) == keep for row in rows)
