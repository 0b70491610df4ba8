"""The ``safeacc`` command: simulate, evaluate, prove, monitor, bus-sim, falsify.

One module of this package per command, each with ``add_subcommand(sub)`` (after
cantools' ``subparsers/``); :mod:`safeacc.cli.common` holds the flags they share.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

from safeacc.core.config import ConfigError
from safeacc.sim.scenarios import ScenarioError

Handler = Callable[[argparse.Namespace], int]

COMMAND_MODULES = {
    "simulate": "simulate",
    "evaluate": "evaluate",
    "prove": "prove",
    "monitor": "monitor",
    "bus-sim": "bus_sim",
    "falsify": "falsify",
    "train": "train",  # also registers learn-study
}
"""Each command's module of this package, in the order ``--help`` lists them.  Only the
command that runs is imported (``safeacc prove`` does not load the falsifier, the
simulator's solvers or matplotlib: 1 s of its start)."""


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``safeacc`` parser with every command, or with the command ``only``."""
    parser = argparse.ArgumentParser(prog="safeacc", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module in COMMAND_MODULES.items():
        if only is None or name == only:
            importlib.import_module(f"safeacc.cli.{module}").add_subcommand(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    only = argv[0] if argv and argv[0] in COMMAND_MODULES else None
    args = build_parser(only).parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except (ConfigError, ScenarioError, FileNotFoundError) as exc:
        print(f"safeacc {args.command}: error: {exc}", file=sys.stderr)
        return 2

