"""The runner in simulated time: steps an environment, feeds the agent, lets it learn.

Each control step: a_t = agent.act(s_t); the environment steps; agent.observe(...); then
agent.learn() does nu(t) replays (Algorithm 2, step 4). Runs as fast as the machine goes and is
reproducible from the seeds. A robot's own loop makes the same three calls (see README).
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Trial:
    """One trial's summary: what the per-trial CSV holds."""

    trial: int
    robot_time: float  # seconds of robot time at the trial's end
    steps: int
    mean_reward: float  # per step
    mean_speed: float  # m/s, the reward's speed term where the environment reports one
    replays: int
    mean_k: float
    capped_share: float
    mean_abs_d: float
    wall_time: float  # seconds since the run started


def control_period(env: Any) -> float:
    """Seconds of robot time per control step."""
    base = env.unwrapped
    config = getattr(base, "config", None)
    if isinstance(config, dict) and "control_dt" in config:
        return float(config["control_dt"])
    return float(getattr(base, "dt", 0.0) or 1.0 / base.metadata.get("render_fps", 1))


def run(
    env: Any,
    agent: Any,
    *,
    robot_seconds: float,
    seed: int = 0,
    on_trial_end: Callable[[Trial], None] | None = None,
) -> list[Trial]:
    """Trains `agent` on `env` for `robot_seconds` of robot time in the simulated clock."""
    dt = control_period(env)
    total_steps = int(round(robot_seconds / dt))
    trials: list[Trial] = []
    state, _ = env.reset(seed=seed)
    rewards: list[float] = []
    speeds: list[float] = []
    replays, k_sum, capped_sum, terms_sum, abs_d_sum = 0, 0.0, 0.0, 0.0, 0.0
    started = time.perf_counter()
    for t in range(1, total_steps + 1):
        action = agent.act(state)
        next_state, reward, terminal, truncated, info = env.step(action)
        agent.observe(float(reward), next_state, bool(terminal), bool(truncated))
        stats = agent.learn()
        n = stats["replays"]
        if n:
            replays += n
            k_sum += stats["mean_k"] * n
            terms = stats["mean_terms"] * n
            terms_sum += terms
            capped_sum += stats["capped_share"] * terms
            abs_d_sum += stats["mean_abs_d"] * terms
        rewards.append(float(reward))
        speeds.append(float(info.get("reward_speed", np.nan)))
        if terminal or truncated:
            trial = Trial(
                trial=len(trials) + 1,
                robot_time=t * dt,
                steps=len(rewards),
                mean_reward=float(np.mean(rewards)),
                mean_speed=float(np.mean(speeds)),
                replays=replays,
                mean_k=k_sum / replays if replays else 0.0,
                capped_share=capped_sum / terms_sum if terms_sum else 0.0,
                mean_abs_d=abs_d_sum / terms_sum if terms_sum else 0.0,
                wall_time=time.perf_counter() - started,
            )
            trials.append(trial)
            if on_trial_end is not None:
                on_trial_end(trial)
            rewards, speeds = [], []
            replays, k_sum, capped_sum, terms_sum, abs_d_sum = 0, 0.0, 0.0, 0.0, 0.0
            state, _ = env.reset()
        else:
            state = next_state
    return trials


def write_trials_csv(path: str | Path, trials: list[Trial]) -> None:
    """Writes the per-trial records atomically (a temporary file renamed over the target)."""
    path = Path(path)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[x.name for x in fields(Trial)])
        writer.writeheader()
        for trial in trials:
            writer.writerow(asdict(trial))
    os.replace(tmp, path)
