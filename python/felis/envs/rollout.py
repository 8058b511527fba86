"""One trial of a fixed policy, step by step: the loop behind evaluation and pictures.

:func:`rollout` acts, steps and stops at the trial's end; what each caller keeps (rewards and
speeds, poses, frames) it takes from the steps it is given. It sits with the environments so
that every layer may use it: it needs only Gymnasium's ``reset`` and ``step`` and a function
from state to action (e.g. ``lambda s: agent.act(s, explore=False)``, the mean action).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

__all__ = ["Step", "rollout"]


@dataclass(frozen=True)
class Step:
    """What the environment returned after ``index`` control steps (0: the reset)."""

    index: int
    obs: Any
    reward: float  # 0 at the reset
    terminal: bool
    truncated: bool
    info: dict[str, Any]


def rollout(
    env: Any,
    policy: Callable[[Any], Any],
    *,
    seed: int | None = None,
    max_steps: int | None = None,
) -> Iterator[Step]:
    """Runs one trial of ``policy`` on ``env``, yielding the reset and then every step.

    The trial ends at a terminal or truncated step (yielded, then no more) or after
    ``max_steps`` steps. The caller may stop early by leaving the loop.

    Args:
        env: Anything with Gymnasium's ``reset(seed=...)`` and ``step(action)``.
        policy: Maps a state to an action.
        seed: Seed of the reset (``None``: the environment's RNG continues).
        max_steps: Stop after this many steps even if the trial goes on.
    """
    obs, info = env.reset(seed=seed)
    yield Step(0, obs, 0.0, False, False, info)
    steps = 0
    while max_steps is None or steps < max_steps:
        obs, reward, terminal, truncated, info = env.step(policy(obs))
        steps += 1
        yield Step(steps, obs, float(reward), bool(terminal), bool(truncated), info)
        if terminal or truncated:
            return
