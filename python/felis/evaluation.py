"""``felis.evaluate``: how well the learned policy's mean action does, over N fresh trials.

The agent acts with ``explore=False`` (the mean action mu(s; theta)), observes nothing and
learns nothing; the environment is a new one, seeded apart from training.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from felis.config import make_environment
from felis.envs.rollout import Step, rollout
from felis.errors import FelisError
from felis.runs import check_fits_env, policy_source
from felis.trials import SPEED_KEYS

__all__ = ["EvalTrial", "Evaluation", "evaluate"]

#: Seed of the first evaluation trial: far from the small seeds runs are trained with.
EVAL_SEED = 1_000_000


@dataclass
class EvalTrial:
    """One evaluation trial."""

    steps: int
    mean_reward: float  # per step
    mean_speed: float  # m/s (NaN where the environment reports no speed)
    distance: float  # metres forward (NaN where the environment reports no position)
    fell: bool  # ended by a terminal state rather than the time limit


@dataclass
class Evaluation:
    """The trials of :func:`evaluate` and their averages."""

    env: str
    trials: list[EvalTrial] = field(default_factory=list)

    @property
    def mean_reward(self) -> float:
        """Average reward per step over the trials (each trial weighted equally)."""
        return float(np.mean([t.mean_reward for t in self.trials]))

    @property
    def mean_speed(self) -> float:
        return float(np.mean([t.mean_speed for t in self.trials]))

    @property
    def falls(self) -> int:
        return sum(t.fell for t in self.trials)

    def as_dict(self) -> dict[str, Any]:
        return {
            "env": self.env,
            "trials": len(self.trials),
            "mean_reward": self.mean_reward,
            "mean_speed": self.mean_speed,
            "falls": self.falls,
            "per_trial": [t.__dict__ for t in self.trials],
        }


def evaluate(
    source: Any,
    *,
    trials: int = 10,
    seed: int = EVAL_SEED,
    env: str | None = None,
    env_options: dict[str, Any] | None = None,
    max_steps: int | None = None,
) -> Evaluation:
    """Runs the mean action of a policy for ``trials`` trials.

    Args:
        source: A :class:`Agent`, a run folder (its latest checkpoint) or a checkpoint.
        trials: How many trials.
        seed: Seed of the first trial's reset; later trials continue the environment's RNG.
        env: Environment id; the run's by default (required for a bare agent).
        env_options: Keyword arguments of the environment; the run's by default.
        max_steps: Cut each trial after this many steps.
    """
    if trials < 1:
        raise FelisError(f"trials must be >= 1, got {trials}")
    if max_steps is not None and max_steps < 1:
        raise FelisError(f"max_steps must be >= 1 (or None: whole trials), got {max_steps}")
    if seed < 0:
        raise FelisError(f"seed must be >= 0, got {seed}")
    agent, config, _ = policy_source(source)
    env_id = env or (config.env if config else None)
    if env_id is None:
        raise FelisError("evaluating a bare agent needs env=... (an environment id)")
    run_options = config.env_options if config and env_id == config.env else {}
    options = env_options if env_options is not None else run_options
    environment = make_environment(env_id, options)
    check_fits_env(source, agent, env_id, environment)
    result = Evaluation(env=env_id)
    try:
        for i in range(trials):
            # The first trial is seeded; later ones continue the environment's RNG.
            steps = rollout(
                environment,
                lambda s: agent.act(s, explore=False),
                seed=seed if i == 0 else None,
                max_steps=max_steps,
            )
            result.trials.append(_summary(steps))
    finally:
        environment.close()
    return result


def _summary(steps: Iterator[Step]) -> EvalTrial:
    last = next(steps)  # the reset
    start_x = last.info.get("x_position", math.nan)
    rewards, speeds = 0.0, 0.0
    speed_key = None
    for last in steps:
        rewards += last.reward
        if speed_key is None:
            speed_key = next((k for k in SPEED_KEYS if k in last.info), "")
        speeds += float(last.info[speed_key]) if speed_key else math.nan
    x = last.info.get("x_position", math.nan)
    return EvalTrial(
        steps=last.index,
        mean_reward=rewards / last.index,
        mean_speed=speeds / last.index,
        distance=float(x - start_x),
        fell=last.terminal,
    )
