"""``felis serve``: a Gymnasium task served as a robot over the link (:mod:`felis.robot`)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any

from felis.cli.arguments import EXIT_SIGNAL, seed_number
from felis.errors import FelisError
from felis.orphan import on_parent_exit
from felis.robot.server import DEFAULT_WATCHDOG_PERIODS, GymDriver, Impairment, RobotServer
from felis.robot.transport import DEFAULT_PORT, check_bind, endpoint


def add_parser(sub: Any) -> None:
    """The ``felis serve`` command and its options, in `sub` (the subcommands)."""
    p = sub.add_parser(
        "serve",
        help="serve a task as a robot over the link, at wall-clock rate",
        description="Serve ENV_ID (felis/HalfCheetah-v0 or another Box/Box Gymnasium task) as "
        "a robot: one control step per control period of wall-clock time, a tick to the agent "
        "(felis.robot.RemoteRobot) each step, its command applied at the next, the safe "
        "command after --watchdog-periods silent ones. Listens on 127.0.0.1 unless --bind "
        "says otherwise, which needs --key. Prints where it listens, and its counts as JSON "
        "when it stops (after --seconds, or at Ctrl-C).",
    )
    p.add_argument("env", metavar="ENV_ID", help="a Gymnasium id, e.g. felis/HalfCheetah-v0")
    p.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"TCP port (default {DEFAULT_PORT}; 0: any free one, printed)",
    )
    p.add_argument(
        "--bind",
        default="127.0.0.1",
        metavar="ADDR",
        help="address to listen on (default 127.0.0.1); any other needs --key",
    )
    p.add_argument(
        "--key",
        type=Path,
        metavar="FILE",
        help="the robot's CURVE secret key file (zmq.auth.create_certificates): the link is "
        "encrypted and only agents whose public keys are in --clients may connect",
    )
    p.add_argument(
        "--clients",
        type=Path,
        metavar="DIR",
        help="folder of the agents' public *.key files (default: the --key file's folder)",
    )
    p.add_argument("--latency-ms", type=float, default=0.0, metavar="X", help="added delay")
    p.add_argument(
        "--jitter-ms",
        type=float,
        default=0.0,
        metavar="Y",
        help="added uniform delay from 0 to Y ms per message",
    )
    p.add_argument(
        "--loss", type=float, default=0.0, metavar="P", help="probability a message is dropped"
    )
    p.add_argument("--seed", type=seed_number, default=0, help="seed of the task and of --loss")
    p.add_argument(
        "--watchdog-periods",
        type=int,
        default=DEFAULT_WATCHDOG_PERIODS,
        metavar="N",
        help=f"silent periods before the safe command (default {DEFAULT_WATCHDOG_PERIODS})",
    )
    p.add_argument(
        "--trial-steps",
        type=int,
        metavar="N",
        help="end each trial (truncated) after N steps (default: the task's own limit)",
    )
    p.add_argument(
        "--seconds", type=float, metavar="S", help="stop after S seconds (default: at Ctrl-C)"
    )
    p.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="stop (the motors in their safe command) when the process that started this one "
        "ends: for a task served for one run (served:ENV_ID)",
    )
    p.set_defaults(command=run)


def run(args: argparse.Namespace) -> int:
    """``felis serve``: serves until ``--seconds`` pass (0) or a signal (130 or 143)."""
    if not 0 <= args.port <= 65535:
        raise FelisError(f"--port must be from 0 to 65535, got {args.port}")
    if args.trial_steps is not None and args.trial_steps < 1:
        raise FelisError(f"--trial-steps must be at least 1, got {args.trial_steps}")
    if args.watchdog_periods < 1:
        raise FelisError(f"--watchdog-periods must be at least 1, got {args.watchdog_periods}")
    try:
        impairment = Impairment(args.latency_ms, args.jitter_ms, args.loss, args.seed)
    except ValueError as err:
        raise FelisError(str(err)) from None
    address = endpoint(args.bind, args.port or "*")
    # The address is checked before the task is made: a refused bind costs nothing.
    check_bind(address, args.key)
    try:
        limit = {} if args.trial_steps is None else {"max_episode_steps": args.trial_steps}
        driver = GymDriver(args.env, seed=args.seed, **limit)
    except (TypeError, ValueError) as err:
        raise FelisError(f"cannot serve {args.env!r}: {str(err).splitlines()[0]}") from None
    with RobotServer(
        driver,
        address,
        key=args.key,
        clients=args.clients,
        impairment=impairment,
        watchdog_periods=args.watchdog_periods,
    ) as server:
        stopped: list[str] = []

        def on_signal(signum: int, frame: Any) -> None:
            stopped.append(signal.Signals(signum).name)
            server.stop_requested.set()

        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        if args.exit_with_parent:
            on_parent_exit(server.stop_requested.set)
        try:
            print(
                f"felis serve: {args.env} on {server.address}, a tick every "
                f"{driver.control_period:g} s",
                flush=True,
            )
            accounts = server.serve(seconds=args.seconds)
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
    print(json.dumps(accounts), flush=True)
    if stopped:
        print(f"felis serve: stopped by {stopped[0]}", file=sys.stderr)
        return EXIT_SIGNAL[stopped[0]]
    return 0
