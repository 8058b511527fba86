"""``felis evaluate``: prints the table (or JSON) of :func:`felis.evaluate`."""

from __future__ import annotations

import argparse
import json
from typing import Any

from felis.cli.arguments import SOURCE_HELP, seed_number
from felis.evaluation import evaluate


def add_parser(sub: Any) -> None:
    """The ``felis evaluate`` command and its options, in `sub` (the subcommands)."""
    p = sub.add_parser(
        "evaluate",
        help="average reward and speed of the mean action",
        description="Run the learned policy's mean action (no exploration, no "
        "learning) for N trials of a fresh environment and report the average "
        "reward per step and speed.",
    )
    p.add_argument("source", metavar="RUN", help=SOURCE_HELP)
    p.add_argument("--trials", type=int, default=10, metavar="N", help="trials to run (default 10)")
    p.add_argument(
        "--seed",
        type=seed_number,
        default=1_000_000,
        metavar="N",
        help="seed of the first trial (default 1000000, apart from training seeds)",
    )
    p.add_argument("--env", metavar="ID", help="environment id (default: the run's)")
    p.add_argument("--max-steps", type=int, metavar="N", help="cut each trial after N steps")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(command=run)


def run(args: argparse.Namespace) -> int:
    """``felis evaluate``: prints the table (or JSON) of :func:`felis.evaluate`; returns 0."""
    result = evaluate(
        args.source, trials=args.trials, seed=args.seed, env=args.env, max_steps=args.max_steps
    )
    if args.json:
        print(json.dumps(result.as_dict(), indent=2))
        return 0
    print(f"{'trial':>5} {'steps':>6} {'reward/step':>12} {'speed m/s':>10} {'distance m':>11}")
    for i, t in enumerate(result.trials, 1):
        end = "  fell" if t.fell else ""
        print(
            f"{i:5d} {t.steps:6d} {t.mean_reward:12.3f} {t.mean_speed:10.2f} "
            f"{t.distance:11.2f}{end}"
        )
    print(
        f"mean over {len(result.trials)} trials on {result.env}: reward/step "
        f"{result.mean_reward:.3f}, speed {result.mean_speed:.2f} m/s, falls {result.falls}"
    )
    return 0
