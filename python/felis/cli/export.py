"""``felis export``: writes :func:`felis.export_policy`'s .npz."""

from __future__ import annotations

import argparse
from typing import Any

from felis.cli.arguments import SOURCE_HELP, run_folder_of
from felis.export import export_policy


def add_parser(sub: Any) -> None:
    """The ``felis export`` command and its options, in `sub` (the subcommands)."""
    p = sub.add_parser(
        "export",
        help="the policy's weights as .npz (runs with NumPy alone)",
        description="Write the learned actor's weights as .npz. A NumPy-only "
        "snippet runs it: h = arctan([s, 1] @ hidden); mu = output @ [h, 1] "
        "(see docs/guide/evaluation.md).",
    )
    p.add_argument("source", metavar="RUN", help=SOURCE_HELP)
    p.add_argument("-o", "--output", metavar="NPZ", help="default RUN/policy.npz")
    p.set_defaults(command=run)


def run(args: argparse.Namespace) -> int:
    """``felis export``: writes the policy's .npz; returns 0."""
    output = args.output or run_folder_of(args.source) / "policy.npz"
    print(f"policy: {export_policy(args.source, output)}")
    return 0
