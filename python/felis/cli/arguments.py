"""What the commands share: the parser, exit codes and the types of their arguments."""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from felis.config import MAX_SEED
from felis.errors import FelisError

EXIT_BAD_INPUT = 2
EXIT_SIGNAL = {"SIGINT": 130, "SIGTERM": 143}


#: A negative number in any notation; argparse before Python 3.13 takes ``-1e-3`` for an option.
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


#: A section of a command's help: its heading, a line under it, and its entries (actions made
#: for the help alone, not parsed).
HelpSection = tuple[str, str, list[argparse.Action]]


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (no usage dump) with exit code 2, and which
    reads ``--actor-lr -1e-3`` as a value (to be refused by its range, not as an unknown flag).

    ``more_help`` adds sections to the end of the help that depend on the command's other
    arguments: it is given them (``felis train --algorithm sac --help`` shows sac's settings
    alone)."""

    def __init__(
        self,
        *args: Any,
        more_help: Callable[[Sequence[str]], list[HelpSection]] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER
        self._more_help = more_help
        self._arguments: list[str] = []

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        # Kept for the help: --help is acted on where it stands, before the arguments after it.
        self._arguments = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        text = super().format_help()
        if self._more_help is None:
            return text
        formatter = self._get_formatter()
        for title, description, entries in self._more_help(self._arguments):
            formatter.start_section(title)
            formatter.add_text(description)
            formatter.add_arguments(entries)
            formatter.end_section()
        return text.rstrip("\n") + "\n\n" + formatter.format_help()

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def whole_number(text: str) -> int:
    """A whole number as the flags take it: ``1000000``, or as the help shows it, ``1e6``."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not value.is_integer():
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}")
    return int(value)


def seed_number(text: str) -> int:
    """A seed: a whole number that fits the 64 bits the learners' generators take."""
    seed = whole_number(text)
    if not 0 <= seed <= MAX_SEED:
        raise argparse.ArgumentTypeError(
            f"a seed is a whole number from 0 to {MAX_SEED}, got {text}"
        )
    return seed


def number_text(value: float) -> str:
    """A default as the flags read it back: whole numbers without e-notation."""
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


SOURCE_HELP = "a run folder (its newest intact checkpoint) or a checkpoint file"


def run_folder_of(source: str) -> Path:
    """The run folder of a command's RUN: itself, or the folder of its checkpoint file."""
    path = Path(source)
    return path if path.is_dir() else path.parent.parent


def output_file(text: str, what: str, suffixes: tuple[str, ...]) -> Path:
    """``-o``'s file, refused unless it ends in one of ``suffixes``: a slip of the finger then
    never writes a table over a run's trials.csv or its checkpoint."""
    path = Path(text)
    if path.suffix.lower() not in suffixes:
        raise FelisError(f"{what} must be a {' or '.join(suffixes)} file, got {path.name!r}")
    return path
