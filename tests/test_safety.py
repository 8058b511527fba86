"""The safety limits (felis.envs.safety): what the motors get stays in its bounds, its band and
its rate, a NaN never reaches them, and a state out of bounds ends the trial."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import pytest

import felis
from felis.envs.safety import SafeEnv, SafetyLimits
from felis.runner import Runner


def test_commands_are_clipped_to_the_bounds_and_the_band_then_rate_limited() -> None:
    limits = SafetyLimits(low=-1.0, high=1.0, nominal=[0.2, 0.0], deviation=0.5, max_rate=0.25)
    limiter = limits.limiter(act_dim=2, obs_dim=1)
    np.testing.assert_array_equal(limiter.low, [-0.3, -0.5])
    np.testing.assert_array_equal(limiter.high, [0.7, 0.5])
    # from the nominal pose, at most 0.25 a tick, towards the band's edge
    sent = [limiter.limit([5.0, -5.0]) for _ in range(4)]
    np.testing.assert_allclose(sent, [[0.45, -0.25], [0.7, -0.5], [0.7, -0.5], [0.7, -0.5]])
    assert limiter.clipped == 4 and limiter.rate_limited == 1
    # a NaN is the last command, never sent as it is
    np.testing.assert_allclose(limiter.limit([np.nan, 0.0]), [0.7, -0.25])
    limiter.reset()  # a new trial starts from the nominal pose again
    np.testing.assert_allclose(limiter.limit([0.0, 0.0]), [0.0, 0.0])
    assert limiter.limit([0.1, 0.1]).tolist() == [0.1, 0.1]  # within every limit: unchanged


def test_a_state_out_of_bounds_or_nan_is_a_breach() -> None:
    limiter = SafetyLimits(state_low=[-1, -2], state_high=2.0).limiter(act_dim=1, obs_dim=2)
    assert limiter.breach([0.0, -2.0]) is None
    assert limiter.breach([0.0, -2.5]) == 1
    assert limiter.breach([3.0, 0.0]) == 0
    assert limiter.breach([0.0, np.nan]) == 1


@pytest.mark.parametrize(
    ("limits", "message"),
    [
        (SafetyLimits(low=[0, 0, 0]), r"low must be a number or 2 numbers"),
        (SafetyLimits(high=np.nan), "high must not hold NaN"),
        (SafetyLimits(nominal=0.0), "give nominal and deviation together"),
        (SafetyLimits(nominal=0.0, deviation=-1), "deviation must be >= 0"),
        (SafetyLimits(low=1.0, high=-1.0), "leave no command for dimension 0"),
        (SafetyLimits(low=0.5, nominal=0.0, deviation=0.1), "leave no command"),
        (SafetyLimits(max_rate=-0.1), "max_rate must be >= 0"),
    ],
)
def test_limits_that_cannot_hold_are_refused(limits: SafetyLimits, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        limits.limiter(act_dim=2, obs_dim=3)


class _Recording(gymnasium.Wrapper):
    """Keeps every action that reaches the environment."""

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        self.actions: list[np.ndarray] = []

    def step(self, action: Any) -> Any:
        self.actions.append(np.array(action, dtype=np.float64))
        return self.env.step(action)


def test_the_runner_drives_a_safe_environment_and_a_breach_ends_the_trial() -> None:
    recorded = _Recording(gymnasium.make("Pendulum-v1"))
    # Pendulum's torque in [-2, 2]: the band keeps it in [-0.5, 0.5], 0.2 a tick; a spin past
    # 1 rad/s ends the trial
    limits = SafetyLimits(nominal=0.0, deviation=0.5, max_rate=0.2, state_high=[2, 2, 1.0])
    env = SafeEnv(recorded, limits)
    agent = felis.Agent("replaying-bac", 3, 1, seed=0, sigma=5.0, c0=2)
    trials: list[Any] = []
    runner = Runner(env, agent, seed=0, on_trial_end=trials.append)
    runner.run(600)
    sent = np.array(recorded.actions)
    assert np.abs(sent).max() <= 0.5 + 1e-12
    # each command within 0.2 of the last one, or (a trial's first) within 0.2 of nominal
    previous = np.r_[0.0, sent[:-1, 0]]
    assert (
        (np.abs(sent[:, 0] - previous) <= 0.2 + 1e-12) | (np.abs(sent[:, 0]) <= 0.2 + 1e-12)
    ).all()
    assert env.limiter.clipped > 0 and env.limiter.rate_limited > 0
    # trials that ended by the bound are shorter than Pendulum's 200 steps, and counted
    assert env.limiter.stops > 0 and len(trials) > 3
    assert min(t.steps for t in trials) < 200
    assert sum(t.steps for t in trials) == runner.steps - len(runner._rewards)


class _Machine:
    """A robot with send/receive: a point driven by its command."""

    control_period = 0.002
    observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float64)

    def __init__(self) -> None:
        self.got: list[float] = []
        self.position = 0.0

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict]:
        self.position = 0.0
        return np.array([0.0]), {}

    def send(self, action: np.ndarray) -> None:
        self.got.append(float(action[0]))

    def receive(self) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.position += self.got[-1]
        return np.array([self.position]), -abs(self.position), False, False, {}


def test_a_robot_behind_the_limits_runs_in_the_real_time_clock() -> None:
    machine = _Machine()
    env = SafeEnv(machine, SafetyLimits(low=-0.1, high=0.1, state_low=-0.5, state_high=0.5))
    assert not hasattr(env, "step")  # still a robot to the runner: send, learn, receive
    agent = felis.Agent("replaying-bac", 1, 1, seed=0, sigma=5.0, c0=2)
    Runner(env, agent, clock="real-time").run(200)
    assert len(machine.got) == 200 and max(abs(a) for a in machine.got) <= 0.1
    assert env.limiter.stops > 0  # the point left [-0.5, 0.5]: trials ended there


class _Driver:
    """A robot-side driver that keeps what it is told to write."""

    control_period = 0.01
    observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (2,), np.float64)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float64)

    def __init__(self) -> None:
        self.written: list[float] = []
        self.state = np.zeros(2)

    def now(self) -> float:
        return 0.0

    def reset(self) -> np.ndarray:
        self.state = np.zeros(2)
        return self.state

    def read(self) -> tuple[np.ndarray, float, bool, bool]:
        self.state = self.state + self.written[-1]
        return self.state, 0.0, False, False

    def write(self, action: np.ndarray) -> None:
        self.written.append(float(action[0]))

    def safe_command(self) -> np.ndarray:
        return np.array([0.0])


def test_a_safe_driver_limits_what_the_robot_side_writes() -> None:
    from felis.envs.safety import SafeDriver
    from felis.robot.server import Driver

    driver = SafeDriver(_Driver(), SafetyLimits(low=-0.5, high=0.5, max_rate=0.2, start=0.0,
                                                state_high=1.0))  # fmt: skip
    assert isinstance(driver, Driver) and driver.control_period == 0.01
    driver.reset()
    for wanted in (1.0, 1.0, 1.0, -1.0, 0.0):  # the safe command (0) goes through as it is
        driver.write(np.array([wanted]))
    assert driver.driver.written == pytest.approx([0.2, 0.4, 0.5, 0.3, 0.0])
    ends = [driver.read()[2] for _ in range(4)]  # the state grows by the last command, 0
    assert ends == [False] * 4
    driver.write(np.array([0.5]))  # 0.2 a tick from the safe command the motors hold: 0.2
    assert driver.driver.written[-1] == pytest.approx(0.2)
    # the state at 0.2, 0.4, ..., 1.2: past state_high at the sixth read, the trial ends there
    assert [driver.read()[2] for _ in range(6)] == [False] * 5 + [True]
    assert driver.limiter.stops == 1


def test_the_rate_limit_goes_on_from_the_safe_command_and_never_leaves_the_bounds() -> None:
    from felis.envs.safety import SafeDriver

    driver = SafeDriver(_Driver(), SafetyLimits(low=-1.0, high=1.0, max_rate=0.1, start=0.0))
    for _ in range(10):
        driver.write(np.array([1.0]))  # up to 1.0, 0.1 a tick
    driver.write(driver.safe_command())  # the watchdog: the motors hold 0
    driver.write(np.array([1.0]))  # from 0, not from 1.0
    assert driver.driver.written[-3:] == pytest.approx([1.0, 0.0, 0.1])
    with pytest.raises(ValueError, match="start .* lies outside the commands"):
        SafetyLimits(low=-1, high=1, max_rate=0.1, start=5).limiter(act_dim=1, obs_dim=1)
    with pytest.raises(ValueError, match="lies outside"):
        SafetyLimits(low=0, high=1, nominal=2, deviation=1.5).limiter(act_dim=1, obs_dim=1)
    # a safe command outside the bounds: the next command is back inside them at once
    limiter = SafetyLimits(low=0.5, high=1.0, max_rate=0.1, start=0.5).limiter(1, 1)
    limiter.hold([0.0])
    assert limiter.limit([1.0]).tolist() == [0.5]
