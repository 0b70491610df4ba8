"""The ``safeacc`` command: simulate, evaluate, prove, monitor, bus-sim, falsify.

One module of this package per command, each with ``add_subcommand(sub)`` (after
cantools' ``subparsers/``); :mod:`safeacc.cli.common` holds the flags they share.
Building the parser imports no command's work (``tests/cli/test_parser.py``): each
command imports what it runs inside its handler.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from safeacc.cli import bus_sim, evaluate, falsify, monitor, prove, replay, simulate, train

Handler = Callable[[argparse.Namespace], int]

COMMANDS = (simulate, evaluate, prove, monitor, replay, bus_sim, falsify, train)
"""The command modules, in the order ``--help`` lists them."""
DESCRIPTION = (
    "The hybrid collision-avoidance controller of Wang, Zheng, Zhang and Sifakis (MPC "
    "Controller, Safe Controller, Switch): simulate it, evaluate it as the paper does, "
    "prove it with z3, falsify it, and run it as a monitor on a CAN bus."
)


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: the usage is one ``--help`` away, not in the way."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (usage: {self.prog} --help)\n")


def version() -> str:
    """The installed distribution's version."""
    from importlib import metadata  # here: its imports cost every other command 30 ms

    try:
        return metadata.version("safeacc")
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


class VersionAction(argparse.Action):
    """``--version``: argparse's ``version`` action, with :func:`version` looked up only
    when the flag is given."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *args: Any) -> None:
        print(f"safeacc {version()}")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    """The ``safeacc`` parser with every command of :data:`COMMANDS`."""
    parser = Parser(prog="safeacc", description=DESCRIPTION)
    parser.add_argument(
        "--version", action=VersionAction, help="show program's version number and exit"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_subcommand(sub)
    return parser


def user_error(exc: BaseException, args: argparse.Namespace) -> str | None:
    """The one-line message of an error the user can mend (a bad file, value or
    configuration), or None for anything else (a bug, which keeps its traceback)."""
    from safeacc.core.config import ConfigError
    from safeacc.data import DataError
    from safeacc.sim.executors import ExecutorError
    from safeacc.sim.files import InputError

    config = getattr(args, "config", None)
    if isinstance(exc, ConfigError) and config is not None and not str(exc).startswith(str(config)):
        return f"{config}: {exc}"  # the key, in the file the user named
    if isinstance(exc, ConfigError | InputError | DataError | ExecutorError):
        return str(exc)
    if isinstance(exc, UnicodeDecodeError):  # a reader outside safeacc.sim.files
        return f"not UTF-8 text ({exc.reason} at byte {exc.start}): a binary file?"
    if isinstance(exc, OSError):
        where = exc.filename if exc.filename is not None else ""
        what = exc.strerror or str(exc)
        return f"{where}: {what[:1].lower()}{what[1:]}" if where else what
    return None


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except Exception as exc:
        message = user_error(exc, args)
        if message is None:
            raise
        print(f"safeacc {args.command}: error: {message}", file=sys.stderr)
        return 2
