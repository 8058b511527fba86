"""``felis bench``: prints (and writes) the JSON of :func:`felis.bench`."""

from __future__ import annotations

import argparse
import json
from typing import Any

from felis.atomic import write_text
from felis.bench import bench
from felis.cli.arguments import output_file


def add_parser(sub: Any) -> None:
    """The ``felis bench`` command and its options, in `sub` (the subcommands)."""
    p = sub.add_parser(
        "bench",
        help="real-time factor of the whole loop, as JSON",
        description="Measure robot seconds per wall second of the whole loop "
        "(felis/HalfCheetah-v0, agent, runner; paper's settings; one thread): "
        "BAC, Replaying BAC c0=30 and c0=100 in the simulated clock, then "
        "c0=100 in the real-time clock with its deadline misses. Prints JSON.",
    )
    p.add_argument(
        "--robot-minutes",
        type=float,
        default=5.0,
        metavar="M",
        help="robot minutes timed per simulated case (default 5)",
    )
    p.add_argument(
        "--real-time-seconds",
        type=float,
        default=60.0,
        metavar="S",
        help="wall seconds of the real-time case (default 60)",
    )
    p.add_argument("-o", "--output", metavar="JSON", help="also write the JSON here (.json)")
    p.set_defaults(command=run)


def run(args: argparse.Namespace) -> int:
    """``felis bench``: prints (and with ``-o`` writes) the JSON; returns 0."""
    output = args.output and output_file(args.output, "the benchmark's output", (".json",))
    result = bench(robot_minutes=args.robot_minutes, real_time_seconds=args.real_time_seconds)
    text = json.dumps(result, indent=2)
    print(text)
    if output:
        write_text(output, text + "\n")
    return 0
