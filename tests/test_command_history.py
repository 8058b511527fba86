"""The last commands in the state (felis.envs.history): what they hold, that they make a delayed
task Markov again, and that every kind of environment and a bad length are handled."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from gymnasium import spaces

from felis.config import ConfigError, make_environment
from felis.envs import FunctionEnv, Robot, control_period
from felis.envs.history import MAX_COMMAND_HISTORY, CommandHistory


class DelayedPoint:
    """A point whose motor applies each command `delay` steps after it was given (a link whose
    commands arrive late), as a send/receive robot or (``step``) a Gymnasium-like one."""

    control_period = 0.01
    observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float64)

    def __init__(self, delay: int) -> None:
        self.delay = delay
        self.x = 0.0
        self.on_the_way: list[float] = []
        self.sent: list[float] = []

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        self.x, self.on_the_way = 0.0, [0.0] * self.delay
        return np.array([self.x]), {}

    def send(self, action: np.ndarray) -> None:
        self.on_the_way.append(float(np.clip(action[0], -1, 1)))
        self.sent.append(float(action[0]))

    def receive(self) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.x += self.on_the_way.pop(0)
        return np.array([self.x]), -abs(self.x), False, False, {}


def test_the_state_carries_the_last_commands_newest_first_clipped() -> None:
    env = CommandHistory(make_environment("Pendulum-v1"), 3)
    scale = env.action_space.high[0]  # the agent's units (the action adapter's)
    assert env.observation_space.shape == (3 + 3,)
    state, _ = env.reset(seed=0)
    assert np.array_equal(state[3:], [0, 0, 0]), "a trial starts at the middle of the actions"
    for action in (5.0, -7.0, 2 * scale):
        state = env.step(np.array([action]))[0]
    assert np.array_equal(state[3:], [scale, -7.0, 5.0]), "newest first, beyond bounds clipped"
    assert np.array_equal(env.reset(seed=1)[0][3:], [0, 0, 0]), "each trial starts afresh"


def test_with_the_commands_on_their_way_a_delayed_task_is_markov() -> None:
    # Two runs reach the same position by different commands: the state alone is the same,
    # yet the next states differ; with the commands on their way the states differ too, and
    # the same state and action always lead to the same next state.
    delay = 2
    seen: dict[tuple[float, ...], set[float]] = {}
    plain: dict[tuple[float, ...], set[float]] = {}
    for commands in ([0.5, -0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [-0.5, 0.5, 0.0, 0.0]):
        robot = CommandHistory(DelayedPoint(delay), delay)
        assert isinstance(robot, Robot) and not hasattr(robot, "step")
        state, _ = robot.reset()
        for action in commands:
            robot.send(np.array([action]))
            next_state = robot.receive()[0]
            seen.setdefault((*state, action), set()).add(next_state[0])
            plain.setdefault((state[0], action), set()).add(next_state[0])
            state = next_state
    assert all(len(nexts) == 1 for nexts in seen.values())
    assert any(len(nexts) > 1 for nexts in plain.values()), "the state alone is not Markov"


def test_a_robot_gets_the_commands_as_sent_and_a_stepped_env_stays_stepped() -> None:
    point = DelayedPoint(1)
    robot = CommandHistory(point, 1)
    robot.reset()
    robot.send(np.array([3.0]))  # the robot limits it; the state's copy is clipped
    assert point.sent == [3.0] and robot.receive()[0][1] == 1.0
    env = CommandHistory(make_environment("Pendulum-v1"), 1)
    assert not isinstance(env, Robot) and control_period(env) == pytest.approx(0.05)
    no_spaces = FunctionEnv(lambda: np.zeros(1), lambda a: (a, 0.0, False, False), 0.1)
    with pytest.raises(ValueError, match="Box observation and action spaces"):
        CommandHistory(no_spaces, 1)


@pytest.mark.parametrize("length", [-1, MAX_COMMAND_HISTORY + 1, 1.5, True, "2"])
def test_a_bad_length_is_refused_in_words(length: object) -> None:
    with pytest.raises(ConfigError, match="command_history must be"):
        make_environment("Pendulum-v1", {"command_history": length})
