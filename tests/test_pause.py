"""Pausing a run in the real-time clock: the trial in progress is cut, nothing acts, learns or
counts robot time while held, a robot across the link holds its safe command without a watchdog
trip, and ``felis pause`` / ``felis unpause`` work through the run folder's file."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

import felis
from felis.cli import main
from felis.envs import FunctionEnv
from felis.pause import LOOK_EVERY, PAUSE_FILE, PauseFile, pause, unpause


class Toggle:
    """Asks for a pause after `at` steps of `runner`, for `looks` looks."""

    def __init__(self, at: int, looks: int) -> None:
        self.at, self.looks = at, looks
        self.runner: felis.Runner | None = None
        self.events: list[tuple[bool, int, int]] = []  # (paused, steps, trials)

    def __call__(self) -> bool:
        assert self.runner is not None
        if self.runner.steps >= self.at and self.looks > 0:
            self.looks -= 1
            return True
        return False

    def on_pause(self, paused: bool) -> None:
        assert self.runner is not None
        self.events.append((paused, self.runner.steps, self.runner.trials))


def _paused_runner(env, agent, toggle: Toggle) -> tuple[felis.Runner, list[felis.Trial]]:
    """A real-time runner that `toggle` pauses, and the trials it books."""
    trials: list[felis.Trial] = []
    runner = felis.Runner(env, agent, clock="real-time", on_trial_end=trials.append)
    runner.pause_requested, runner.on_pause = toggle, toggle.on_pause
    toggle.runner = runner
    return runner, trials


def test_a_pause_cuts_the_trial_and_holds_acting_learning_and_robot_time() -> None:
    env = FunctionEnv(lambda: np.zeros(2), lambda a: (np.tanh(a[:2]), 0.0, False, False), 0.005)
    agent = felis.Agent("replaying-bac", 2, 2, seed=0)
    toggle = Toggle(at=5, looks=20)
    runner, booked = _paused_runner(env, agent, toggle)
    runner.run(steps=12)
    (held, steps_held, trials_held), (going, steps_after, trials_after) = toggle.events
    assert (held, going) == (True, False)
    assert steps_held == steps_after == 5, "no step while held"
    assert trials_held == trials_after == 1, "the trial in progress was cut at the pause"
    assert booked[0].steps == 5 and runner.steps == 12
    assert agent.steps == 12 and runner.robot_time == pytest.approx(12 * 0.005)


@pytest.mark.parametrize("learning", ["inline", "async"])
def test_the_learner_thread_stops_while_held(learning: str) -> None:
    env = FunctionEnv(lambda: np.zeros(2), lambda a: (np.tanh(a[:2]), 0.0, False, False), 0.005)
    agent = felis.Agent("replaying-bac", 2, 2, seed=0)
    if learning == "async":
        agent.start_learning()
    seen: list[bool] = []
    toggle = Toggle(at=3, looks=5)
    runner, _ = _paused_runner(env, agent, toggle)

    due: list[int] = []

    def on_pause(paused: bool) -> None:
        toggle.on_pause(paused)
        seen.append(agent.asynchronous)
        due.append(runner._pacing.due)

    runner.on_pause = on_pause
    runner.run(steps=6)
    assert seen == [False, learning == "async"], "no learner thread while held, back after"
    assert due[0] <= due[1] <= runner._pacing.due, "the updates due only grow across a pause"
    if agent.asynchronous:
        agent.stop_learning()


def test_a_robot_across_the_link_holds_its_safe_command_and_trips_nothing() -> None:
    zmq = pytest.importorskip("zmq")  # noqa: F841
    from recorder import Recorder

    from felis.robot.link import RemoteRobot
    from felis.robot.server import RobotServer

    driver = Recorder()
    server = RobotServer(driver, "tcp://127.0.0.1:*")
    thread = threading.Thread(target=server.serve, kwargs={"seconds": 20}, daemon=True)
    thread.start()
    try:
        with RemoteRobot(server.address, timeout=3) as robot:
            agent = felis.Agent("replaying-bac", robot.obs_dim, robot.act_dim, seed=0, sigma=0.5)
            # 10 looks of 50 ms: half a second held, the watchdog's 3 periods many times over
            toggle = Toggle(at=8, looks=10)
            runner, booked = _paused_runner(robot, agent, toggle)
            held: list[tuple[int, int, int, int]] = []  # the robot's counts as held, and after

            def on_pause(paused: bool) -> None:
                toggle.on_pause(paused)
                a = server.accounts
                held.append((a.ticks, a.trips, a.safe_ticks, len(driver.writes)))

            runner.on_pause = on_pause
            runner.run(steps=16)
    finally:
        server.stop_requested.set()
        thread.join(5)
        server.close()
    (ticks, trips, safe, writes), (ticks_after, trips_after, safe_after, _) = held
    assert (trips_after, safe_after) == (trips, safe), "no watchdog trip while held"
    assert ticks_after == ticks, "the robot waits on the new trial's first tick, not ticking"
    assert not driver.writes[writes - 1][1].any(), "held at the safe command"
    assert server.accounts.trials == 2, "the pause ended the first trial and began the next"
    assert booked[0].steps == 8 and runner.steps == 16


def test_the_pause_file_is_looked_for_at_most_every_tenth_of_a_second(tmp_path: Path) -> None:
    clock = [0.0]
    path = tmp_path / PAUSE_FILE
    asked = PauseFile(path, now=lambda: clock[0])
    assert not asked()
    path.write_text("x")
    assert not asked(), "not looked at again yet"
    clock[0] += LOOK_EVERY
    assert asked()
    path.unlink()
    clock[0] += LOOK_EVERY / 2
    assert asked()
    clock[0] += LOOK_EVERY / 2
    assert not asked()


def test_felis_pause_and_unpause_write_and_remove_the_file(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    run.mkdir()
    assert main(["pause", str(run)]) == 2, "not a run folder"
    assert "not a felis run folder" in capsys.readouterr().err
    (run / "config.toml").write_text("[run]\n")
    assert main(["pause", str(run)]) == 0 and (run / PAUSE_FILE).is_file()
    assert main(["unpause", str(run)]) == 0 and not (run / PAUSE_FILE).exists()
    assert "goes on" in capsys.readouterr().out
    assert not unpause(run), "not paused any more"
    assert pause(run) == run / PAUSE_FILE
