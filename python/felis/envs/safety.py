"""Limits that keep a robot safe while an agent learns on it: command bounds, a band around a
nominal pose, a rate limit, and state bounds that end a trial.

A learning agent explores: its commands jump from tick to tick and reach the ends of their range,
and a policy early in learning drives the body anywhere. :class:`SafetyLimits` says, in the
robot's own units, what the motors may get and where the body may go; :class:`Limiter` applies
them tick by tick (each command is clipped to the bounds and the band, then moved at most
``max_rate`` from the last command sent) and counts what it changed; :class:`SafeEnv` puts a
limiter between an agent and an environment or :class:`~felis.envs.Robot`, so that the runner
drives it unchanged. The agent learns from the action it chose, not from the limited one: the
limits are part of the robot as the agent sees it, like the motors' own saturation.

A state outside its bounds ends the trial as terminal (the agent learns that the state is a
dead end) and the step's info says which value was out (``info["safety_stop"]``).

On a robot served across a link (:mod:`felis.robot.server`) the limits belong on the robot's
side, where no fault of the agent or the link can bypass them: :class:`SafeDriver` wraps the
user's driver, so that every command the tick loop writes is limited, and a state out of
bounds ends the trial there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from felis.envs.robot import Wrapper

__all__ = ["Limiter", "SafeDriver", "SafeEnv", "SafetyLimits"]


def _vector(name: str, value: ArrayLike | None, size: int) -> np.ndarray | None:
    # A number or `size` numbers, as a float64 vector; NaN is refused.
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,):
        raise ValueError(f"{name} must be a number or {size} numbers, got shape {arr.shape}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} must not hold NaN, got {arr}")
    return arr


@dataclass(frozen=True)
class SafetyLimits:
    """What the motors may get and where the body may go, in the robot's units; every field
    a number (for all dimensions) or one number per dimension, ``None`` for no limit.

    Attributes:
        low, high: Bounds of each command.
        nominal, deviation: Commands stay within ``nominal +- deviation`` (a band around a
            pose the robot holds safely).
        max_rate: The largest change of a command from one tick to the next.
        start: The command the rate limit starts each trial from (default ``nominal``, else
            the first command is not rate-limited).
        state_low, state_high: Bounds of the state; a state outside them ends the trial.
    """

    low: ArrayLike | None = None
    high: ArrayLike | None = None
    nominal: ArrayLike | None = None
    deviation: ArrayLike | None = None
    max_rate: ArrayLike | None = None
    start: ArrayLike | None = None
    state_low: ArrayLike | None = None
    state_high: ArrayLike | None = None

    def limiter(self, act_dim: int, obs_dim: int) -> Limiter:
        """A :class:`Limiter` of these limits for a robot of these sizes (checked here)."""
        return Limiter(self, act_dim, obs_dim)


class Limiter:
    """Applies :class:`SafetyLimits` tick by tick and counts what it changed.

    Raises:
        ValueError: a limit of the wrong size, NaN, a band without its nominal pose (or the
            other way round), a negative deviation or rate, or bounds that leave no command.
    """

    def __init__(self, limits: SafetyLimits, act_dim: int, obs_dim: int) -> None:
        lo = _vector("low", limits.low, act_dim)
        hi = _vector("high", limits.high, act_dim)
        nominal = _vector("nominal", limits.nominal, act_dim)
        deviation = _vector("deviation", limits.deviation, act_dim)
        if (nominal is None) != (deviation is None):
            raise ValueError(
                "give nominal and deviation together: the band is nominal +- deviation"
            )
        low = np.full(act_dim, -np.inf) if lo is None else lo
        high = np.full(act_dim, np.inf) if hi is None else hi
        if nominal is not None and deviation is not None:
            if (deviation < 0).any():
                raise ValueError(f"deviation must be >= 0, got {deviation}")
            low, high = np.maximum(low, nominal - deviation), np.minimum(high, nominal + deviation)
        if (low > high).any():
            dim = int(np.argmax(low > high))
            raise ValueError(
                f"the limits leave no command for dimension {dim}: from {low[dim]} to "
                f"{high[dim]}; widen high/low or the band around nominal"
            )
        self.low, self.high = low, high
        self.max_rate = _vector("max_rate", limits.max_rate, act_dim)
        if self.max_rate is not None and (self.max_rate < 0).any():
            raise ValueError(f"max_rate must be >= 0, got {self.max_rate}")
        start = _vector("start", limits.start, act_dim)
        start = nominal if start is None else start
        if start is not None and ((start < low) | (start > high)).any():
            raise ValueError(
                f"start (or nominal) {start} lies outside the commands the limits allow, "
                f"{low} to {high}: the rate limit would lead out of them"
            )
        self.start = start
        self.state_low = _vector("state_low", limits.state_low, obs_dim)
        self.state_high = _vector("state_high", limits.state_high, obs_dim)
        self.clipped = 0  # commands changed by the bounds or the band
        self.rate_limited = 0  # commands changed by the rate limit
        self.stops = 0  # trials ended by a state out of bounds
        self._last = None if self.start is None else self.start.copy()

    def reset(self) -> None:
        """A new trial: the rate limit starts again from ``start``."""
        self._last = None if self.start is None else self.start.copy()

    def limit(self, action: ArrayLike) -> np.ndarray:
        """The command to send for the agent's `action` (NaN becomes the last command, or the
        band's middle: never sent to the motors)."""
        wanted = np.asarray(action, dtype=np.float64)
        if np.isnan(wanted).any():
            fallback = self._last if self._last is not None else np.clip(0.0, self.low, self.high)
            wanted = np.where(np.isnan(wanted), fallback, wanted)
        command = np.clip(wanted, self.low, self.high)
        if not np.array_equal(command, wanted):
            self.clipped += 1
        if self.max_rate is not None and self._last is not None:
            stepped = np.clip(command, self._last - self.max_rate, self._last + self.max_rate)
            if not np.array_equal(stepped, command):
                self.rate_limited += 1
            # within the bounds even from a last command outside them (a safe command)
            command = np.clip(stepped, self.low, self.high)
        self._last = command
        return command

    def hold(self, command: ArrayLike) -> None:
        """The motors got `command` apart from the limiter (a safe command): the rate limit
        goes on from it."""
        self._last = np.asarray(command, dtype=np.float64).copy()

    def breach(self, state: ArrayLike) -> int | None:
        """The index of the first state value outside its bounds (NaN counts), or ``None``."""
        s = np.asarray(state, dtype=np.float64)
        out = np.isnan(s)
        if self.state_low is not None:
            out |= s < self.state_low
        if self.state_high is not None:
            out |= s > self.state_high
        return int(np.argmax(out)) if out.any() else None


class SafeEnv(Wrapper):
    """`env` (a Gymnasium environment, or a :class:`~felis.envs.Robot` with ``send`` and
    ``receive``) behind a :class:`Limiter` of `limits`: each action is limited before it
    reaches the environment, and a state out of bounds ends the trial.

    Everything else (spaces, ``control_period``, ``unwrapped``) is the environment's.
    """

    def __init__(self, env: Any, limits: SafetyLimits) -> None:
        super().__init__(env)
        act_dim = int(np.prod(env.action_space.shape))
        obs_dim = int(np.prod(env.observation_space.shape))
        self.limiter = limits.limiter(act_dim, obs_dim)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.limiter.reset()
        return self.env.reset(**kwargs)

    def _checked(self, out: tuple) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        state, reward, terminal, truncated, *rest = out
        info = dict(rest[0]) if rest else {}
        at = self.limiter.breach(state)
        if at is not None and not terminal:
            self.limiter.stops += 1
            info["safety_stop"] = at
            terminal, truncated = True, False
        return state, reward, terminal, truncated, info

    def _step(self, action: ArrayLike) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        return self._checked(self.env.step(self.limiter.limit(action)))

    def _send(self, action: ArrayLike) -> None:
        self.env.send(self.limiter.limit(action))

    def _receive(self) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        return self._checked(self.env.receive())


class SafeDriver:
    """A robot-side driver (:class:`felis.robot.server.Driver`) behind a :class:`Limiter` of
    `limits`: every command written is limited (the driver's safe command is written as it
    is), and a state out of bounds is read as terminal. Everything else is the driver's."""

    def __init__(self, driver: Any, limits: SafetyLimits) -> None:
        self.driver = driver
        act_dim = int(np.prod(driver.action_space.shape))
        obs_dim = int(np.prod(driver.observation_space.shape))
        self.limiter = limits.limiter(act_dim, obs_dim)
        self._safe = np.asarray(driver.safe_command(), dtype=np.float64)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.driver, name)

    def reset(self) -> np.ndarray:
        self.limiter.reset()
        return self.driver.reset()

    def write(self, action: np.ndarray) -> None:
        command = np.asarray(action, dtype=np.float64)
        if np.array_equal(command, self._safe):
            # the safe command (the watchdog's) goes through as it is, and the rate limit
            # goes on from it: what the motors hold
            self.limiter.hold(command)
        else:
            command = self.limiter.limit(command)
        self.driver.write(command)

    def read(self) -> tuple[np.ndarray, float, bool, bool]:
        state, reward, terminal, truncated = self.driver.read()
        if not terminal and self.limiter.breach(state) is not None:
            self.limiter.stops += 1
            terminal, truncated = True, False
        return state, reward, terminal, truncated
