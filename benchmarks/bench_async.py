"""Act latency of the asynchronous mode while a 2x512 SAC updates on its learner thread.

Prints JSON: microseconds per ``act`` (median, p99, max over 10,000 exploring acts, each
followed by ``observe``) of a SAC agent of two hidden layers of 512 units (HalfCheetah's sizes:
17 state and 6 action dimensions, minibatches of 256) in the asynchronous mode, learning from
its 1,000th step; the same acts inline with no learning (the floor); the thread's updates done
against those due, and how far the acts' policies were behind. No environment: states are
random. Run: `python benchmarks/bench_async.py`.
"""

from __future__ import annotations

import json
import time

import numpy as np
from common import machine

import felis

OBS, ACT, ACTS, STARTS = 17, 6, 10_000, 1_000
SETTINGS = dict(actor_hidden=512, critic_hidden=512, hidden_layers=2, learning_starts=STARTS)


def act_times(agent: felis.Agent, steps: int, rng: np.random.Generator) -> np.ndarray:
    """Microseconds of each exploring ``act`` over ``steps`` steps."""
    times = np.empty(steps)
    state = rng.standard_normal(OBS)
    for t in range(steps):
        start = time.perf_counter()
        agent.act(state)
        times[t] = (time.perf_counter() - start) * 1e6
        state = rng.standard_normal(OBS)
        agent.observe(float(-np.sum(state**2)), state, False, False)
    return times


def summary(times: np.ndarray) -> dict[str, float]:
    return {
        "median_us": float(np.median(times)),
        "p99_us": float(np.percentile(times, 99)),
        "max_us": float(times.max()),
    }


def main() -> None:
    rng = np.random.default_rng(0)
    inline = felis.Agent("sac", OBS, ACT, seed=0, **SETTINGS)
    act_times(inline, STARTS, rng)  # past the uniform warm-up: the actor acts
    floor = act_times(inline, ACTS, rng)

    agent = felis.Agent("sac", OBS, ACT, seed=0, **SETTINGS)
    agent.start_learning()
    act_times(agent, STARTS, rng)  # the thread starts updating from here
    behind = []
    start = time.perf_counter()
    times = np.empty(ACTS)
    state = rng.standard_normal(OBS)
    for t in range(ACTS):
        t0 = time.perf_counter()
        agent.act(state)
        times[t] = (time.perf_counter() - t0) * 1e6
        progress = agent.learning_progress
        assert progress is not None
        behind.append(progress["updates_behind"])
        state = rng.standard_normal(OBS)
        agent.observe(float(-np.sum(state**2)), state, False, False)
    seconds = time.perf_counter() - start
    progress = agent.stop_learning()
    print(
        json.dumps(
            {
                "benchmark": "async act latency, sac 2x512 updating",
                "machine": machine(),
                "acts": ACTS,
                "asynchronous": summary(times),
                "inline_no_learning": summary(floor),
                "updates_due": progress["due"],
                "updates_done": progress["done"],
                "policies_published": progress["version"],
                "updates_per_second": progress["done"] / seconds,
                "median_updates_behind": float(np.median(behind)),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
