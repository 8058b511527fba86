"""A robot-side driver for the link's tests: a point on a line that records what it is told."""

from __future__ import annotations

import time

import numpy as np
from gymnasium import spaces


class Recorder:
    """A point driven along a line, recording each write with the time it came."""

    def __init__(self, period: float = 0.02, trial_steps: int = 0) -> None:
        self.control_period = period
        self.trial_steps = trial_steps  # reads per trial (0: trials that never end)
        self.reads = 0
        self.rewards: list[float] = []
        self.observation_space = spaces.Box(-10.0, 10.0, (2,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float64)
        self.writes: list[tuple[float, np.ndarray]] = []
        self.position = 0.0
        self.command = 0.0

    def now(self) -> float:
        return time.monotonic()

    def reset(self) -> np.ndarray:
        self.position, self.reads = 1.0, 0
        return np.array([self.position, 0.0])

    def read(self) -> tuple[np.ndarray, float, bool, bool]:
        self.position = float(np.clip(self.position + 0.01 * self.command, -10, 10))
        self.reads += 1
        self.rewards.append(-abs(self.position))
        ended = self.reads == self.trial_steps
        return np.array([self.position, self.command]), self.rewards[-1], False, ended

    def write(self, action: np.ndarray) -> None:
        self.writes.append((self.now(), np.array(action, dtype=np.float64)))
        self.command = float(np.clip(action[0], -1, 1))

    def safe_command(self) -> np.ndarray:
        return np.array([0.0])
