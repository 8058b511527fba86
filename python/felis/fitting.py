"""Fit to the period: the largest SAC network, and update ratio, whose control step keeps the
task's control period on this machine.

A run asks for it with a ``[fit]`` table in its configuration (``felis train --fit-to-period``,
or the preset ``crossq-fit``): before its first step, :func:`fit_to_period` measures on this
machine, one thread, what a step costs (the environment's step, the agent's ``act`` and
``observe``, and ``updates_per_step`` updates) for each network of :data:`LADDER` and each
update ratio asked for, and keeps the largest that fits in ``(1 - margin)`` of the control
period: the widest network first, then the most updates per step for it. The choice and every
measurement are written into the run's config.toml, whose ``[settings]`` then hold the chosen
sizes: the run repeats exactly from that file (it is not measured again), and on another
machine ``--fit-to-period`` measures afresh.

The measurement is of the machine as it is at the start of the run, other jobs included: a run
beside another on a two-core machine gets the network that fits beside it. The paper's learners
need no fit: in the real-time clock their replays stop at each period's deadline.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from felis._core import Agent
from felis.config import FIT_MARGIN, Config, ConfigError
from felis.envs.robot import control_period
from felis.runs import env_dims

__all__ = ["LADDER", "Size", "fit_to_period", "describe"]


@dataclass(frozen=True)
class Size:
    """A network size of the ladder: the actor's and each critic's hidden widths (two hidden
    layers each) and the minibatch."""

    actor_hidden: int
    critic_hidden: int
    batch_size: int

    def settings(self) -> dict[str, float]:
        return {
            "actor_hidden": self.actor_hidden,
            "critic_hidden": self.critic_hidden,
            "batch_size": self.batch_size,
        }


#: Network sizes from the smallest to the largest: felis's ``crossq-small`` (2 x 128, batch 128)
#: up to the CrossQ paper's (actor 2 x 256, critics 2 x 2048, batch 256, as SBX sets it). Every
#: step of the ladder costs more than the one below it.
LADDER = (
    Size(128, 128, 128),
    Size(256, 256, 128),
    Size(256, 256, 256),
    Size(256, 512, 256),
    Size(256, 1024, 256),
    Size(256, 2048, 256),
)

_TIMED_SECONDS = 0.25  # of updates timed per candidate, at least
_ENV_STEPS = 200  # environment steps timed


def _env_step_seconds(env: Any, seed: int) -> float:
    # Mean seconds of one env.step with uniform random actions (reset where a trial ends).
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(_ENV_STEPS)]
    started = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return (time.perf_counter() - started) / _ENV_STEPS


def _agent_seconds(
    config: Config, dims: tuple[int, int], settings: dict[str, float]
) -> tuple[float, float]:
    """Seconds of one ``act`` + ``observe`` and of one update of a learner with `settings`, on
    random transitions of the task's sizes (the median of timed blocks)."""
    obs_dim, act_dim = dims
    batch = int(settings["batch_size"])
    agent = Agent(
        "sac",
        obs_dim,
        act_dim,
        seed=config.seed,
        kernels=config.kernels,
        **{**settings, "learning_starts": 0, "updates_per_step": 1},
    )
    rng = np.random.default_rng(config.seed)
    states = rng.standard_normal((2 * batch + 1, obs_dim))
    started = time.perf_counter()
    for t in range(2 * batch):
        agent.act(states[t])
        agent.observe(float(rng.standard_normal()), states[t + 1], False, False)
    act_observe = (time.perf_counter() - started) / (2 * batch)
    started = time.perf_counter()
    agent.learn(max_replays=2)  # the first updates size the learner's buffers
    first = max((time.perf_counter() - started) / 2, 1e-7)
    per_block = max(1, math.ceil(_TIMED_SECONDS / 5 / first))
    blocks = []
    for _ in range(5):
        started = time.perf_counter()
        agent.learn(max_replays=per_block)
        blocks.append((time.perf_counter() - started) / per_block)
    return act_observe, float(np.median(blocks))


def fit_to_period(config: Config, env: Any) -> Config:
    """`config` with the largest network and update ratio that fit its task's control period
    on this machine, the measurements in its ``fit`` table (see the module's docstring).

    A config without a ``fit`` table, or whose table already holds a choice, is returned as
    it is (:meth:`Config.validate` has refused a fit of any learner but ``sac``).

    Raises:
        ConfigError: not even the smallest network fits.
    """
    fit = dict(config.fit)
    if not fit or "chosen" in fit:
        return config
    margin = float(fit.get("margin", FIT_MARGIN))
    ratios = sorted(
        {int(r) for r in fit.get("ratios", [config.settings.get("updates_per_step", 1)])}
    )
    period = control_period(env)
    budget = (1.0 - margin) * period
    env_step = _env_step_seconds(env, config.seed)
    dims = env_dims(env)
    measured: list[dict[str, Any]] = []
    chosen: dict[str, Any] | None = None
    for size in LADDER:
        settings = {**config.settings, **size.settings()}
        act_observe, update = _agent_seconds(config, dims, settings)
        fitted_one = False
        for ratio in ratios:
            step = env_step + act_observe + ratio * update
            row = {
                **size.settings(),
                "updates_per_step": ratio,
                "update_seconds": update,
                "step_seconds": step,
                "fits": step <= budget,
            }
            measured.append(row)
            if step > budget:
                break
            chosen, fitted_one = row, True
        if not fitted_one:
            break  # every larger network costs more
    if chosen is None:
        smallest = measured[0]
        raise ConfigError(
            f"fit to the period: even the smallest network ({_label(smallest)}) takes "
            f"{smallest['step_seconds'] * 1e3:.2f} ms per step on this machine, over "
            f"{budget * 1e3:.2f} ms ({1 - margin:.0%} of {config.env}'s {period * 1e3:g} ms "
            "period): give a smaller margin, run on a faster or less busy machine, or leave "
            "out the fit"
        )
    fit.update(
        margin=margin,
        ratios=ratios,
        period=period,
        budget=budget,
        env_step_seconds=env_step,
        measured=measured,
        chosen=_label(chosen),
    )
    settings = {
        **config.settings,
        **{k: chosen[k] for k in ("actor_hidden", "critic_hidden", "batch_size")},
        "updates_per_step": chosen["updates_per_step"],
    }
    return config.replace(settings=settings, fit=fit)


def _label(row: dict[str, Any]) -> str:
    return (
        f"actor {row['actor_hidden']}, critics {row['critic_hidden']} wide, batch "
        f"{row['batch_size']}, {row['updates_per_step']} updates per step"
    )


def describe(fit: dict[str, Any]) -> str:
    """One line: what the fit chose and what it measured (``fit``: a config's fit table with a
    choice)."""
    row = next(r for r in fit["measured"] if _label(r) == fit["chosen"])
    return (
        f"fit to the period: {fit['chosen']}: {row['step_seconds'] * 1e3:.2f} ms per step "
        f"measured, of {fit['budget'] * 1e3:.2f} ms ({1 - fit['margin']:.0%} of the "
        f"{fit['period'] * 1e3:g} ms period; {len(fit['measured'])} candidates measured)"
    )
