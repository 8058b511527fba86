"""Control steps per second of felis/HalfCheetah-v0 beside Gymnasium's HalfCheetah-v5.

Both are made with ``gymnasium.make`` and its default wrappers and stepped with uniformly random
actions from their action spaces, resetting when a trial ends. The runs are interleaved (ours,
theirs, ours, ...) so that load from other processes hits both alike; the JSON gives the median of
the repeats and the ratio of the medians.

Target: ratio >= 1, i.e. a control step of ours (2 physics steps at 100 Hz) costs no more than one
HalfCheetah-v5 step (5 physics steps at 20 Hz).

    python benchmarks/bench_env.py [--steps 20000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import time

from felis.envs._gl import configure_headless_gl

configure_headless_gl()

import gymnasium  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import felis.envs  # noqa: E402, F401  (registers felis/HalfCheetah-v0)
from felis.runs import cpu_model  # noqa: E402

OURS, THEIRS = "felis/HalfCheetah-v0", "HalfCheetah-v5"


def steps_per_second(env_id: str, steps: int, seed: int, unwrapped: bool = False) -> float:
    env = gymnasium.make(env_id)
    target = env.unwrapped if unwrapped else env
    space = env.action_space
    actions = np.random.default_rng(seed).uniform(space.low, space.high, (steps, *space.shape))
    actions = actions.astype(space.dtype)
    target.reset(seed=seed)
    for a in actions[:200]:  # warm up (first-step checks, caches)
        if any(target.step(a)[2:4]):
            target.reset()
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = target.step(a)
        if terminated or truncated:
            target.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="control steps per run")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved runs per env")
    args = parser.parse_args()

    runs: dict[str, list[float]] = {OURS: [], THEIRS: [], OURS + " (unwrapped)": []}
    for r in range(args.repeats):
        runs[OURS].append(steps_per_second(OURS, args.steps, seed=r))
        runs[THEIRS].append(steps_per_second(THEIRS, args.steps, seed=r))
        runs[OURS + " (unwrapped)"].append(
            steps_per_second(OURS, args.steps, seed=r, unwrapped=True)
        )
    median = {k: statistics.median(v) for k, v in runs.items()}
    result = {
        "benchmark": "env_control_steps_per_second",
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {
            "cpu": cpu_model(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
            "gymnasium": gymnasium.__version__,
        },
        "steps_per_run": args.steps,
        "repeats": args.repeats,
        "steps_per_second": {k: round(v, 1) for k, v in median.items()},
        "runs": {k: [round(x, 1) for x in v] for k, v in runs.items()},
        "us_per_step": {k: round(1e6 / v, 2) for k, v in median.items()},
        "robot_seconds_per_second": {
            OURS: round(median[OURS] * 0.01, 1),
            THEIRS: round(median[THEIRS] * 0.05, 1),
        },
        "ratio_ours_over_v5": round(median[OURS] / median[THEIRS], 3),
        "target": "ratio >= 1 (wrapped, as gymnasium.make builds both)",
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
