"""``felis summary``: prints (and writes) :func:`felis.summary.summary_table`."""

from __future__ import annotations

import argparse
from typing import Any

from felis.atomic import write_text
from felis.cli.arguments import output_file
from felis.summary import summary_table


def add_parser(sub: Any) -> None:
    """The ``felis summary`` command and its options, in `sub` (the subcommands)."""
    p = sub.add_parser(
        "summary",
        help="a Markdown table: when runs reached levels, best and last, wall time",
        description="For each run: the robot hours until the mean reward per step over WINDOW "
        "consecutive trials first reached each LEVEL (a run that never did is marked, with its "
        "length), the best and the last such mean over the widest window, its wall time and "
        "real-time factor; with --at, where each run stood at those robot hours (and with "
        "--diagnostics, the medians of its diagnoses there). Prints Markdown.",
    )
    p.add_argument("sources", nargs="+", metavar="RUN", help="run folders or per-trial CSV files")
    p.add_argument(
        "--level",
        type=float,
        nargs="+",
        default=[1.0],
        metavar="X",
        help="levels of the mean reward per step (default 1.0, the paper table's)",
    )
    p.add_argument(
        "--window",
        type=int,
        nargs="+",
        default=[20, 100],
        metavar="N",
        help="trials averaged (default 20 and 100)",
    )
    p.add_argument(
        "--at",
        type=float,
        nargs="+",
        default=[],
        metavar="HOURS",
        help="also a table of where each run stood at these robot hours: the mean of each "
        "window's last trials by then",
    )
    p.add_argument(
        "--diagnostics",
        nargs="+",
        default=[],
        metavar="COLUMN",
        help="with --at: the median of these diagnostics.csv columns (e.g. critic_error "
        "mean_ln_product) over the --span robot hours before each mark",
    )
    p.add_argument(
        "--span",
        type=float,
        default=0.1,
        metavar="HOURS",
        help="with --diagnostics: the robot hours before each mark whose diagnoses are "
        "summarised (default 0.1)",
    )
    p.add_argument("-o", "--output", metavar="MD", help="also write the tables here (.md or .txt)")
    p.set_defaults(command=run)


def run(args: argparse.Namespace) -> int:
    """``felis summary``: prints (and with ``-o`` writes) the tables; returns 0."""
    output = args.output and output_file(args.output, "the tables", (".md", ".txt"))
    text = summary_table(
        args.sources,
        levels=args.level,
        windows=args.window,
        marks=args.at,
        diagnostics=args.diagnostics,
        span=args.span,
    )
    print(text, end="")
    if output:
        write_text(output, text)
    return 0
