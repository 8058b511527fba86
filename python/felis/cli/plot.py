"""``felis plot``: writes the picture of :func:`felis.learning_curves`."""

from __future__ import annotations

import argparse
from typing import Any

from felis.atomic import atomic_file
from felis.cli.arguments import output_file
from felis.plots import DIAGNOSTICS, learning_curves


def add_parser(sub: Any) -> None:
    """The ``felis plot`` command and its options, in `sub` (the subcommands)."""
    p = sub.add_parser(
        "plot",
        help="learning curves of one or more runs",
        description="Plot learning curves (as the paper's Fig. 2: the average "
        "reward per step of each trial, averaged over a window of trials) of "
        "run folders or per-trial CSV files.",
    )
    p.add_argument("sources", nargs="+", metavar="RUN", help="run folders or CSV files")
    p.add_argument(
        "-o",
        "--output",
        default="learning-curve.png",
        metavar="PNG",
        help="the picture to write (default learning-curve.png)",
    )
    p.add_argument(
        "--x",
        choices=("trial", "robot-hours"),
        help="x axis (default trial; robot-hours with --diagnostics)",
    )
    p.add_argument(
        "--y",
        nargs="+",
        metavar="COLUMN",
        help="CSV columns, one panel each (default mean_reward mean_speed; with --diagnostics "
        "every column of diagnostics.csv)",
    )
    p.add_argument(
        "--diagnostics",
        action="store_true",
        help="plot the runs' diagnostics.csv (replay statistics, weight norms, saturation, "
        "policy drift, the critic's error) instead of trials.csv; for a per-trial CSV "
        "NAME.csv or NAME-trials.csv, the NAME-diagnostics.csv[.gz] beside it",
    )
    p.add_argument(
        "--window",
        type=int,
        default=100,
        metavar="N",
        help="trials averaged per point (default 100)",
    )
    p.add_argument("--labels", nargs="+", metavar="LABEL", help="legend labels, one per run")
    p.add_argument("--title", help="figure title")
    p.set_defaults(command=run)


def run(args: argparse.Namespace) -> int:
    """``felis plot``: writes the picture of :func:`felis.learning_curves`; returns 0."""
    output = output_file(args.output, "the plot", (".png", ".pdf", ".svg"))
    default_y = DIAGNOSTICS if args.diagnostics else ("mean_reward", "mean_speed")
    fig = learning_curves(
        args.sources,
        x=args.x or ("robot-hours" if args.diagnostics else "trial"),
        y=args.y or default_y,
        window=args.window,
        labels=args.labels,
        title=args.title,
        diagnostics=args.diagnostics,
    )
    with atomic_file(output) as f:
        fig.savefig(f, dpi=110, format=output.suffix.lower().lstrip("."))
    print(f"plot: {output}")
    return 0
