"""Speed of the learning core: Replaying BAC with the paper's networks at c0 = 30.

Prints JSON: microseconds per replay and per step (act + observe + 30 replays, no environment),
the FLOP rate of the matrix work (2 FLOPs per multiply-add, arctans not counted) against the
measured multiply-add peak of the kernels the dispatch uses, and the same replays done by a NumPy
implementation written here (float64, forward passes batched over the K+1 states, one BLAS
thread), run in the same process. Run: `python benchmarks/bench_core.py`.
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # one BLAS thread, set before NumPy loads
os.environ["OMP_NUM_THREADS"] = "1"
os.environ["MKL_NUM_THREADS"] = "1"

import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from common import machine  # noqa: E402

import felis  # noqa: E402

OBS, ACT = 31, 6
SETTINGS = felis.default_settings("replaying-bac")
M_A, M_C = SETTINGS["actor_hidden"], SETTINGS["critic_hidden"]
N = SETTINGS["database_size"]
C0 = SETTINGS["c0"]


def flop_per_replay(mean_terms: float) -> float:
    """Multiply-adds of one replay whose sum has `mean_terms` terms, times 2."""
    actor_fwd = (OBS + 1) * M_A + ACT * (M_A + 1)
    critic_fwd = (OBS + 1) * M_C + (M_C + 1)
    backward = ACT * M_A + actor_fwd + M_C + critic_fwd
    return 2.0 * (mean_terms * actor_fwd + (mean_terms + 1) * critic_fwd + backward)


def filled_agent(kernels: str, data: dict[str, np.ndarray]) -> felis.Agent:
    agent = felis.Agent("replaying-bac", OBS, ACT, seed=0, kernels=kernels)
    states = data["states"]
    for t in range(N):
        agent.act(states[t])
        agent.observe(float(data["rewards"][t]), states[t + 1], False, bool(data["ends"][t]))
    return agent


def time_replays(agent: felis.Agent, kernels: str, replays: int) -> tuple[float, dict]:
    """Best of five: microseconds per replay from the same database and parameters."""
    best, stats, snapshot = float("inf"), {}, agent.to_bytes()
    for _ in range(5):
        trial = felis.Agent.from_bytes(snapshot, kernels=kernels)
        started = time.perf_counter()
        stats = trial.learn(max_replays=replays)
        best = min(best, time.perf_counter() - started)
    return best / replays * 1e6, stats


def time_steps(agent: felis.Agent, steps: int) -> float:
    rng = np.random.default_rng(1)
    states = rng.normal(scale=0.5, size=(steps + 1, OBS))
    started = time.perf_counter()
    for t in range(steps):
        agent.act(states[t])
        agent.observe(0.0, states[t + 1], False, False)
        agent.learn()
    return (time.perf_counter() - started) / steps * 1e6


class NumpyReplayingBac:
    """Algorithm 3 in NumPy, the reference for the speed-up (same math as felis-core)."""

    def __init__(self, agent: felis.Agent, data: dict[str, np.ndarray], seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        p = agent.policy_parameters()
        self.w1 = p["hidden"].copy()  # (OBS + 1, M_A), bias row last
        self.w2 = p["output"].copy()  # (ACT, M_A + 1), bias column last
        self.v1 = rng.normal(size=(OBS + 1, M_C))
        self.v2 = np.zeros(M_C + 1)
        self.sigma = SETTINGS["sigma"]
        self.states = data["states"][:N]
        self.next_states = data["states"][1 : N + 1]
        self.actions = rng.normal(scale=self.sigma, size=(N, ACT))
        self.logp = np.full(N, -10.0)
        self.rewards = data["rewards"][:N]
        self.ends = data["ends"][:N]
        self.rng = rng

    def replay(self) -> None:
        s = SETTINGS
        i = int(self.rng.integers(N))
        k = int(self.rng.geometric(1.0 - s["rho"])) - 1  # numpy counts from 1
        last = min(i + k, N - 1)
        stop = np.flatnonzero(self.ends[i:last])
        if stop.size:
            last = i + int(stop[0])
        n = last - i + 1
        x = self.states[i : last + 1]
        # actor forward over the window
        za = x @ self.w1[:-1] + self.w1[-1]
        aa = np.arctan(za)
        mu = aa @ self.w2[:, :-1].T + self.w2[:, -1]
        diff = self.actions[i : last + 1] - mu
        logp = -0.5 * np.sum(diff * diff, axis=1) / self.sigma**2 - ACT * (
            np.log(self.sigma) + 0.5 * np.log(2 * np.pi)
        )
        weights = np.exp(np.minimum(np.cumsum(logp - self.logp[i : last + 1]), np.log(s["b"])))
        # critic forward over the window and the state after it
        xc = np.vstack([x, self.next_states[last]])
        zc = xc @ self.v1[:-1] + self.v1[-1]
        ac = np.arctan(zc)
        v = ac @ self.v2[:-1] + self.v2[-1]
        d = self.rewards[i : last + 1] + s["gamma"] * v[1:] - v[:-1]
        total = float(np.sum(s["alpha"] ** np.arange(n) * d * weights))
        # actor update at s_i
        delta = diff[0] / self.sigma**2
        g = (self.w2[:, :-1].T @ delta) / (1.0 + za[0] ** 2)
        step = s["beta_theta"] * total
        self.w2[:, :-1] += step * np.outer(delta, aa[0])
        self.w2[:, -1] += step * delta
        self.w1[:-1] += step * np.outer(x[0], g)
        self.w1[-1] += step * g
        # critic update at s_i
        gc = self.v2[:-1] / (1.0 + zc[0] ** 2)
        step = s["beta_v"] * total
        self.v2[:-1] += step * ac[0]
        self.v2[-1] += step
        self.v1[:-1] += step * np.outer(x[0], gc)
        self.v1[-1] += step * gc


def main() -> None:
    rng = np.random.default_rng(0)
    data = {
        "states": rng.normal(scale=0.5, size=(N + 1, OBS)),
        "rewards": rng.normal(size=N),
        "ends": (np.arange(N) % 500) == 499,  # 5-second trials at 100 Hz
    }
    replays = 20_000
    agent = filled_agent("auto", data)
    us_replay, stats = time_replays(agent, "auto", replays)
    flop = flop_per_replay(stats["mean_terms"])
    gflops = flop / us_replay / 1e3
    peak = felis.peak_gflops("auto")
    baseline = filled_agent("baseline", data)
    avx2 = felis.Agent.from_bytes(agent.to_bytes(), kernels="avx2+fma")
    us_replay_avx2, _ = time_replays(avx2, "avx2+fma", replays // 2)
    peak_avx2 = felis.peak_gflops("avx2+fma")
    us_replay_baseline, _ = time_replays(baseline, "baseline", replays // 4)
    us_step = time_steps(agent, 2000)

    reference = NumpyReplayingBac(agent, data)
    for _ in range(200):
        reference.replay()
    n_ref = 3000
    started = time.perf_counter()
    for _ in range(n_ref):
        reference.replay()
    us_replay_numpy = (time.perf_counter() - started) / n_ref * 1e6

    result = {
        "benchmark": "core",
        "machine": machine(),
        "kernels": felis.kernel_name("auto"),
        "replaying_bac": {
            "c0": C0,
            "us_per_replay": round(us_replay, 2),
            "us_per_step": round(us_step, 1),
            "mean_k": round(stats["mean_k"], 3),
            "mean_terms": round(stats["mean_terms"], 3),
            "kflop_per_replay": round(flop / 1e3, 1),
            "gflops": round(gflops, 2),
        },
        "peak_gflops": round(peak, 2),
        "fraction_of_peak": round(gflops / peak, 3),
        "numpy_reference_us_per_replay": round(us_replay_numpy, 2),
        "speedup_vs_numpy": round(us_replay_numpy / us_replay, 1),
        "avx2_us_per_replay": round(us_replay_avx2, 2),
        "avx2_gflops": round(flop / us_replay_avx2 / 1e3, 2),
        "avx2_peak_gflops": round(peak_avx2, 2),
        "avx2_fraction_of_peak": round(flop / us_replay_avx2 / 1e3 / peak_avx2, 3),
        "baseline_kernels": felis.kernel_name("baseline"),
        "baseline_us_per_replay": round(us_replay_baseline, 2),
        "dispatch_speedup": round(us_replay_baseline / us_replay, 2),
        "targets": {
            "speedup_vs_numpy >= 10": us_replay_numpy / us_replay >= 10,
            "fraction_of_peak >= 0.35": gflops / peak >= 0.35,
        },
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
