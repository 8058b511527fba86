"""Environments that are not Gymnasium's, and the control period of any environment.

The runner (:class:`felis.runner.Runner`) drives anything with Gymnasium's ``reset(seed=...)``
and ``step(action)``: a Gymnasium environment, a :class:`FunctionEnv` around two plain
functions, or a :class:`Robot`, which splits the step into ``send(action)`` and ``receive()`` so
that a physical machine keeps moving (and the agent keeps learning) while the runner waits for
its next sensor reading. :func:`control_period` tells the seconds of robot time per step of
each.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["FunctionEnv", "Robot", "Wrapper", "control_period"]


def control_period(env: Any) -> float:
    """Seconds of robot time per control step of ``env``.

    felis/HalfCheetah-v0 says so in ``config["control_dt"]``, Gymnasium's MuJoCo and classic
    control tasks in ``dt``, a :class:`FunctionEnv` or :class:`Robot` in ``control_period``;
    otherwise ``1 / metadata["render_fps"]``.
    """
    period = getattr(env, "control_period", None)
    if isinstance(period, int | float) and period > 0:
        return float(period)
    base = getattr(env, "unwrapped", env)
    config = getattr(base, "config", None)
    if isinstance(config, dict) and "control_dt" in config:
        return float(config["control_dt"])
    dt = getattr(base, "dt", None)
    if isinstance(dt, int | float) and dt > 0:
        return float(dt)
    fps = getattr(base, "metadata", {}).get("render_fps")
    if fps:
        return 1.0 / float(fps)
    raise ValueError(
        f"cannot tell the control period of {env!r}: give it a `control_period` attribute "
        "(seconds of robot time per step)"
    )


class FunctionEnv:
    """Two plain functions as an environment the runner can drive.

    Args:
        reset: ``reset() -> state`` starts a trial (the runner passes no seed).
        step: ``step(action) -> (next_state, reward, terminal, truncated)`` or the same with an
            ``info`` dict as a fifth item (``info["reward_*"]`` become reward-term columns).
        control_period: Seconds of robot time per step.
    """

    def __init__(
        self,
        reset: Callable[[], Any],
        step: Callable[[np.ndarray], tuple[Any, ...]],
        control_period: float,
    ) -> None:
        if not (math.isfinite(control_period) and control_period > 0):
            raise ValueError(f"control_period must be a positive number, got {control_period!r}")
        self._reset, self._step = reset, step
        self.control_period = float(control_period)

    def reset(self, *, seed: int | None = None) -> tuple[Any, dict[str, Any]]:
        """Starts a trial: ``reset()``'s state and an empty ``info`` (``seed`` is not used)."""
        return self._reset(), {}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Gymnasium's five items: ``step(action)``'s, with an empty ``info`` if it gave none."""
        out = self._step(action)
        if len(out) == 4:
            return (*out, {})
        return out


@runtime_checkable
class Robot(Protocol):
    """A machine that runs by itself between control steps.

    In the real-time clock the runner calls ``send(action)``, lets the agent learn, then
    ``receive()``, which waits for the machine's next control tick and returns what
    ``step(action)`` would. The machine's own clock paces the loop, and the learning happens
    while it moves. ``control_period`` is the seconds between ticks.
    """

    control_period: float

    def reset(self, *, seed: int | None = None) -> tuple[Any, dict[str, Any]]: ...
    def send(self, action: np.ndarray) -> None: ...
    def receive(self) -> tuple[Any, float, bool, bool, dict[str, Any]]: ...


class Wrapper:
    """A wrapper of a Gymnasium environment or of a :class:`Robot` that is of its kind: it has
    ``step`` where `env` has it, else ``send`` and ``receive`` (so that the runner drives it as
    it would drive `env`). Subclasses give ``_step``, ``_send`` and ``_receive``; everything
    else (spaces, ``control_period``, ``unwrapped``, a link's accounts) is `env`'s."""

    def __init__(self, env: Any) -> None:
        self.env = env
        if hasattr(env, "step"):
            self.step = self._step
        else:  # a Robot: the runner's send/receive
            self.send = self._send
            self.receive = self._receive

    def __getattr__(self, name: str) -> Any:
        if name == "env":  # not set yet (a copy being made): no recursion
            raise AttributeError(name)
        return getattr(self.env, name)

    def _step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        raise NotImplementedError

    def _send(self, action: Any) -> None:
        raise NotImplementedError

    def _receive(self) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        raise NotImplementedError
