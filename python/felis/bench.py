"""``felis bench``: the real-time factor of the whole loop (environment, agent, runner).

Robot seconds per wall second on felis/HalfCheetah-v0 with the paper's settings, one process,
one thread: BAC, and Replaying BAC at c0 = 30 and c0 = 100, in the simulated clock; then Replaying
BAC at c0 = 100 in the real-time clock (10 ms periods), with its share of deadline misses and
replays per step against the nu(t) due. The paper's computer ran c0 = 30 at 1x real time and
c0 = 100 at about 0.23x.
"""

from __future__ import annotations

import os
import time
from typing import TYPE_CHECKING, Any

from felis import envs
from felis._core import Agent
from felis.clocks import MAX_MISS_SHARE, RealTimeClock
from felis.runner import Runner
from felis.runs import versions

if TYPE_CHECKING:
    from felis._core import AlgorithmName

__all__ = ["MAX_MISS_SHARE", "TARGETS", "bench"]

#: Simulated-clock real-time factors felis aims at on one core, and the real-time clock's
#: deadline-miss share at c0 = 100.
TARGETS = {"bac": 150.0, "replaying-bac c0=30": 30.0, "replaying-bac c0=100": 10.0}

#: (name in TARGETS, algorithm, settings) of each simulated-clock case.
_CASES: tuple[tuple[str, AlgorithmName, dict[str, float]], ...] = (
    ("bac", "bac", {}),
    ("replaying-bac c0=30", "replaying-bac", {"c0": 30}),
    ("replaying-bac c0=100", "replaying-bac", {"c0": 100}),
)


def _runner(algorithm: AlgorithmName, settings: dict[str, Any], seed: int) -> Any:
    env = envs.make(envs.HALF_CHEETAH_ID)
    agent = Agent(algorithm, 31, 6, seed=seed, **settings)
    return Runner(env, agent, seed=seed)


def bench(
    *, robot_minutes: float = 5.0, real_time_seconds: float = 60.0, seed: int = 0
) -> dict[str, Any]:
    """Measures the loop's speed; returns what ``felis bench`` prints as JSON.

    Each case first runs 10 robot seconds untimed (nu(t) saturates at t = c0 / c1 steps), then
    ``robot_minutes`` timed. The real-time case continues the c0 = 100 run for
    ``real_time_seconds`` of wall-clock time.
    """
    machine = versions()
    machine.pop("command")
    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    out: dict[str, Any] = {
        "benchmark": "whole loop: felis/HalfCheetah-v0 + agent + runner, paper's settings",
        "machine": {**machine, "cpus_allowed": affinity},
        "robot_minutes_per_case": robot_minutes,
        "simulated": {},
    }
    runner = None
    for name, algorithm, settings in _CASES:
        runner = _runner(algorithm, settings, seed)
        runner.run(1000)
        steps = int(round(robot_minutes * 60 / runner.dt))
        started = time.perf_counter()
        stats = runner.run(steps)
        wall = time.perf_counter() - started
        out["simulated"][name] = {
            "real_time_factor": round(stats.robot_time / wall, 2),
            "us_per_step": round(wall / stats.steps * 1e6, 1),
            "replays_per_step": round(stats.replays_per_step, 2),
            "target": TARGETS[name],
            "meets_target": stats.robot_time / wall >= TARGETS[name],
        }
    # Real time: the c0 = 100 runner goes on, now paced by the wall clock.
    assert runner is not None
    runner.clock = RealTimeClock()
    stats = runner.run(int(round(real_time_seconds / runner.dt)))
    out["real_time"] = {
        "case": "replaying-bac c0=100",
        "period_s": runner.period,
        "steps": stats.steps,
        "deadline_misses": stats.deadline_misses,
        "miss_share": round(stats.miss_share, 5),
        "replays_per_step": round(stats.replays_per_step, 2),
        "replays_due_per_step": round(stats.replays_due_per_step, 2),
        "real_time_factor": round(stats.real_time_factor, 4),
        "target_miss_share": MAX_MISS_SHARE,
        "meets_target": stats.miss_share < MAX_MISS_SHARE,
    }
    return out
