"""``felis pause`` and ``felis unpause``: hold a run on a robot, and let it go on."""

from __future__ import annotations

import argparse
from typing import Any

from felis.pause import pause, unpause


def add_parser(sub: Any) -> None:
    """The ``felis pause`` and ``felis unpause`` commands, in `sub` (the subcommands)."""
    p = sub.add_parser(
        "pause",
        help="hold a run in the real-time clock (its robot at the safe command)",
        description="Writes RUN/PAUSE. The run (real-time clock) ends the trial in progress "
        "there, starts the next, and holds: nothing acts or learns, no robot time passes, and "
        "a robot across the link holds its safe command with its watchdog waiting. "
        "`felis unpause RUN` lets it go on.",
    )
    p.add_argument("run", metavar="RUN", help="the run's folder")
    p.set_defaults(command=run_pause)
    p = sub.add_parser(
        "unpause",
        help="let a paused run go on",
        description="Removes RUN/PAUSE: the paused run goes on from its trial's first state.",
    )
    p.add_argument("run", metavar="RUN", help="the run's folder")
    p.set_defaults(command=run_unpause)


def run_pause(args: argparse.Namespace) -> int:
    """``felis pause``: writes the pause file; returns 0."""
    print(f"felis pause: {pause(args.run)} written; the run holds within a tenth of a second")
    return 0


def run_unpause(args: argparse.Namespace) -> int:
    """``felis unpause``: removes the pause file; returns 0."""
    was = unpause(args.run)
    print(f"felis unpause: {args.run} " + ("goes on" if was else "was not paused"))
    return 0
