"""The ``safeacc`` command: simulate, evaluate, prove, monitor, bus-sim, falsify.

One module of this package per command, each with ``add_subcommand(sub)`` (after
cantools' ``subparsers/``); :mod:`safeacc.cli.common` holds the flags they share.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from safeacc.cli import bus_sim, evaluate, falsify, monitor, prove, simulate
from safeacc.cli import train as train_cmd
from safeacc.core.config import ConfigError
from safeacc.sim.scenarios import ScenarioError

Handler = Callable[[argparse.Namespace], int]

COMMANDS = (simulate, evaluate, prove, monitor, bus_sim, falsify, train_cmd)
"""The command modules, in the order ``--help`` lists them."""


def build_parser() -> argparse.ArgumentParser:
    """The ``safeacc`` parser with every command of :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(prog="safeacc", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_subcommand(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except (ConfigError, ScenarioError, FileNotFoundError) as exc:
        print(f"safeacc {args.command}: error: {exc}", file=sys.stderr)
        return 2

