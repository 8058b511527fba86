"""A short demo until the `felis` CLI exists: Replaying BAC learns on felis/HalfCheetah-v0.

Run: `python -m felis.demo` (10 robot minutes with the paper's settings), or with
`--robot-minutes`, `--algorithm`, `--seed`, `--csv FILE` (per-trial records) and
`--filmstrip FILE.png` (the mean policy's gait at the end).
"""

from __future__ import annotations

import argparse
import sys
import time

import gymnasium as gym
import numpy as np

import felis
from felis.runner import Trial, run, write_trials_csv


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m felis.demo", description=__doc__)
    parser.add_argument("--algorithm", default="replaying-bac", choices=felis.algorithms())
    parser.add_argument("--env", default="felis/HalfCheetah-v0")
    parser.add_argument("--robot-minutes", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--report-every", type=int, default=50, help="trials between lines")
    parser.add_argument("--csv", default=None, help="write per-trial records here")
    parser.add_argument("--filmstrip", default=None, help="save the final gait as a PNG")
    args = parser.parse_args(argv)
    if args.robot_minutes <= 0:
        parser.error("--robot-minutes must be > 0")

    env = felis.envs.make(args.env)
    obs_dim = env.observation_space.shape[0]
    act_dim = env.action_space.shape[0]
    agent = felis.Agent(args.algorithm, obs_dim, act_dim, seed=args.seed)
    print(
        f"felis {felis.__version__}: {args.algorithm} on {args.env}, seed {args.seed}, "
        f"{args.robot_minutes:g} robot minutes, kernels {agent.kernels}",
        flush=True,
    )
    recent: list[Trial] = []
    started = time.perf_counter()

    def report(trial: Trial) -> None:
        recent.append(trial)
        if trial.trial % args.report_every == 0:
            wall = time.perf_counter() - started
            print(
                f"robot {trial.robot_time / 60:7.1f} min | trial {trial.trial:6d} | "
                f"reward/step {np.mean([t.mean_reward for t in recent]):8.3f} | "
                f"speed {np.mean([t.mean_speed for t in recent]):6.2f} m/s | "
                f"{trial.robot_time / wall:6.1f}x real time",
                flush=True,
            )
            recent.clear()

    trials = run(
        env, agent, robot_seconds=args.robot_minutes * 60, seed=args.seed, on_trial_end=report
    )
    if args.csv:
        write_trials_csv(args.csv, trials)
    if args.filmstrip:
        from felis.envs.render import filmstrip, record_poses

        poses = record_poses(gym.make(args.env), lambda s: agent.act(s, explore=False), seed=1)
        fig = filmstrip(
            poses,
            count=12,
            dt=0.01,
            title=f"{args.algorithm}, mean action after {args.robot_minutes:g} robot minutes",
        )
        fig.savefig(args.filmstrip, dpi=100)
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
