"""The last commands in the state: what a learner needs of a link whose commands come late.

On a robot whose commands arrive a period or two after the state they answer, the state alone
no longer tells what the motors do next: the commands still on their way do. With the last
``length`` commands beside the state, the task is Markov again for a delay of up to ``length``
periods (the augmented state of Katsikopoulos and Engelbrecht's MDPs with delays, 2003), and
any learner learns it as it learns a task without delay. Opt in with the environment option
``command_history`` (``felis train --env-option command_history=2``), which every command that
makes the run's environment (evaluation, pictures, export) applies the same way.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from felis.envs.robot import Wrapper

__all__ = ["MAX_COMMAND_HISTORY", "CommandHistory", "check_length"]

#: The most commands a state may carry (a longer delay calls for a longer period instead).
MAX_COMMAND_HISTORY = 16


def check_length(length: Any) -> None:
    """Raises ValueError unless `length` is a whole number of commands a state may carry."""
    if isinstance(length, bool) or not isinstance(length, int):
        raise ValueError(f"command_history must be a whole number, got {length!r}")
    if not 1 <= length <= MAX_COMMAND_HISTORY:
        raise ValueError(
            f"command_history must be from 1 to {MAX_COMMAND_HISTORY} commands, got {length}"
        )


class CommandHistory(Wrapper):
    """`env`'s state followed by the agent's last `length` commands, newest first.

    A command is kept as the environment gets it, clipped to the action space's finite bounds
    (a Gaussian policy's sample may lie beyond them); at a trial's start the commands are the
    middle of the action space, what a robot holds between trials. ``observation_space`` grows
    by ``length`` times the action's size; everything else is `env`'s.

    Args:
        env: A Gymnasium environment or a :class:`~felis.envs.Robot`, with Box spaces.
        length: How many commands the state carries, from 1 to :data:`MAX_COMMAND_HISTORY`.
    """

    def __init__(self, env: Any, length: int) -> None:
        check_length(length)
        observation = getattr(env, "observation_space", None)
        action = getattr(env, "action_space", None)
        if not (isinstance(observation, spaces.Box) and isinstance(action, spaces.Box)):
            raise ValueError(
                "command_history needs an environment with Box observation and action spaces"
            )
        super().__init__(env)
        self.length = length
        self._low = action.low.astype(np.float64).ravel()
        self._high = action.high.astype(np.float64).ravel()
        middle = (self._low + self._high) / 2
        self._start = np.where(np.isfinite(middle), middle, 0.0)
        self.observation_space = spaces.Box(
            np.concatenate([observation.low.ravel(), np.tile(self._low, length)]),
            np.concatenate([observation.high.ravel(), np.tile(self._high, length)]),
            dtype=np.float64,
        )
        self._commands = [self._start] * length

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        state, info = self.env.reset(**kwargs)
        self._commands = [self._start] * self.length
        return self._with_commands(state), info

    def resume_commands(self, observation: Any) -> None:
        """Takes the commands up again from an observation of this wrapper's (a checkpoint's,
        resumed mid-trial): they are its tail."""
        size = self._start.size
        tail = np.asarray(observation, dtype=np.float64).ravel()[-self.length * size :]
        self._commands = [tail[i * size : (i + 1) * size].copy() for i in range(self.length)]

    def _with_commands(self, state: Any) -> np.ndarray:
        return np.concatenate([np.ravel(np.asarray(state, dtype=np.float64)), *self._commands])

    def _remember(self, action: Any) -> None:
        command = np.clip(np.ravel(np.asarray(action, dtype=np.float64)), self._low, self._high)
        self._commands = [command, *self._commands[:-1]]

    def _outcome(self, out: tuple) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        state, reward, terminal, truncated, *rest = out
        return self._with_commands(state), reward, terminal, truncated, rest[0] if rest else {}

    def _step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._remember(action)
        return self._outcome(self.env.step(action))

    def _send(self, action: Any) -> None:
        self._remember(action)
        self.env.send(action)

    def _receive(self) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self._outcome(self.env.receive())
