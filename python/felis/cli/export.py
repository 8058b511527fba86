"""``felis export``: writes :func:`felis.export_policy`'s .npz or .onnx."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from felis.cli.arguments import SOURCE_HELP, run_folder_of
from felis.export import FORMATS, export_policy


def add_parser(sub: Any) -> None:
    """The ``felis export`` command and its options, in `sub` (the subcommands)."""
    p = sub.add_parser(
        "export",
        help="the policy as .npz (runs with NumPy alone) or .onnx (any ONNX runtime)",
        description="Write the learned policy. As .npz (the arctan perceptrons), a NumPy-only "
        "snippet runs it: h = arctan([s, 1] @ hidden); mu = output @ [h, 1]. As .onnx (every "
        "learner, sac too; needs the onnx extra), an ONNX runtime maps the float32 input "
        "'state' [N, obs_dim] to 'action' [N, act_dim], the environment's action for the "
        "mean action, adapter and clip included (see docs/guide/evaluation.md).",
    )
    p.add_argument("source", metavar="RUN", help=SOURCE_HELP)
    p.add_argument(
        "-o",
        "--output",
        metavar="FILE",
        help="default RUN/policy.npz (RUN/policy.onnx with --format onnx)",
    )
    p.add_argument(
        "--format",
        metavar="FORMAT",
        help=f"{' or '.join(FORMATS.values())}; default: by -o's suffix, else npz",
    )
    p.set_defaults(command=run)


def run(args: argparse.Namespace) -> int:
    """``felis export``: writes the policy's file; returns 0."""
    if args.output is not None:
        output = Path(args.output)
    else:
        output = run_folder_of(args.source) / f"policy.{args.format or 'npz'}"
    print(f"policy: {export_policy(args.source, output, format=args.format)}")
    return 0
