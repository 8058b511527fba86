"""felis: train, evaluate, render, plot, summary, export, bench, reproduce, serve, pause, unpause.

A thin layer over :func:`felis.train`, :func:`felis.resume`, :func:`felis.evaluate`,
:func:`felis.render_trial`, :func:`felis.learning_curves`, :func:`felis.summary.summary_table`,
:func:`felis.export_policy`,
:func:`felis.bench`, :mod:`felis.experiments.reproduce` (the paper's experiments) and
:class:`felis.robot.server.RobotServer` (a task served as a robot). Bad input
(an unknown algorithm or environment, a setting out of range, an unreadable or mismatched
config or checkpoint, an existing run folder) is one line on standard error and exit code 2,
with nothing written. Anything else is a bug in felis: its traceback is shown, exit code 1.
``felis --debug`` (or ``FELIS_DEBUG=1``) shows the traceback of every error. Ctrl-C exits with
130: during a run after a checkpoint, before it without a word more.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
import warnings
from typing import Any

from tqdm import tqdm

import felis
from felis.cli import (
    bench,
    evaluate,
    export,
    pause,
    plot,
    render,
    reproduce,
    serve,
    summary,
    train,
)
from felis.cli.arguments import EXIT_BAD_INPUT, EXIT_SIGNAL, Parser
from felis.errors import USER_ERRORS, FelisWarning

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The parser of the ``felis`` command: each command's arguments, and in ``command`` the
    function that runs it."""
    parser = Parser(
        prog="felis",
        description=(
            "felis: real-time learning of continuous control with actor-critics and "
            "experience replay (Wawrzynski, 'A Cat-Like Robot Real-Time Learning to Run'). "
            "Run 'felis COMMAND --help' for a command's options."
        ),
    )
    parser.add_argument("--version", action="version", version=f"felis {felis.__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the traceback of every error, not only of bugs (or set FELIS_DEBUG=1)",
    )
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    commands = (train, evaluate, render, plot, summary, export, bench, reproduce, serve, pause)
    for command in commands:
        command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs the ``felis`` command; returns its exit code. A bug's exception propagates (its
    traceback, exit code 1)."""
    debug = os.environ.get("FELIS_DEBUG", "").strip().lower() not in ("", "0", "false", "no", "off")
    with warnings.catch_warnings():
        warnings.simplefilter("always", FelisWarning)
        warnings.showwarning = _one_line_warnings(warnings.showwarning)
        return _main(argv, debug)


def _one_line_warnings(default: Any) -> Any:
    # felis' own warnings are one line, printed around a progress bar; others as Python does.
    def show(message: Any, category: type[Warning], *args: Any, **kwargs: Any) -> None:
        if issubclass(category, FelisWarning):
            tqdm.write(f"felis: warning: {message}", file=sys.stderr)
        else:
            default(message, category, *args, **kwargs)

    return show


def _main(argv: list[str] | None, debug: bool) -> int:
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as done:  # --help, --version, or a usage error (already printed)
            return int(done.code or 0) if not isinstance(done.code, str) else EXIT_BAD_INPUT
        debug = debug or args.debug
        return args.command(args)
    except KeyboardInterrupt:
        # Ctrl-C before a run's own handler is in place (which checkpoints and returns 130).
        _traceback_if(debug)
        return EXIT_SIGNAL["SIGINT"]
    except felis.DivergenceError as err:
        _traceback_if(debug)
        print(f"felis: learning diverged: {err}", file=sys.stderr)
        return 1
    except USER_ERRORS as err:
        _traceback_if(debug)
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"felis: error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as err:
        if err.filename is None:  # not a file the user named: a bug
            raise
        # A file or folder that cannot be read or written (missing, no permission, disk full).
        _traceback_if(debug)
        print(f"felis: error: {err.filename}: {err.strerror or err}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _traceback_if(debug: bool) -> None:
    if debug:
        traceback.print_exc(file=sys.stderr)
