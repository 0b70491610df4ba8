"""``safeacc monitor``: the runtime monitor on a CAN bus until SIGINT/SIGTERM.

Heavy imports (python-can, the MPC) happen inside the handler, so other ``safeacc``
commands do not pay for them.  Exit status: 0 on success, 1 when the bus cannot be
opened, 2 for a bad configuration (reported by :func:`safeacc.cli.main.main`).
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading

from safeacc.cli.common import (
    bus_flags,
    mpc_fault_flag,
    open_bus_or_none,
    setup_logging,
    solver_factory,
)


def add_subcommand(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``safeacc monitor``."""
    p = sub.add_parser(
        "monitor",
        help="run the runtime monitor on a CAN bus until SIGINT/SIGTERM",
        description="The Hybrid Controller as a CAN runtime monitor (structured log lines "
        "on stderr). On SIGINT/SIGTERM it stops its loop, sends a last SpeedCommand "
        "EMERGENCY (TargetSpeed 0, AccelRequest -safe.emergency_brake) and shuts the bus "
        "down.",
    )
    bus_flags(p)
    p.add_argument(
        "--advanced",
        choices=("mpc", "can"),
        default=None,
        help="advanced controller: built-in MPC, or AdvancedCommand frames "
        "(default: [monitor] advanced of the config, else mpc)",
    )
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    mpc_fault_flag(p)
    p.set_defaults(handler=cmd_monitor)


def cmd_monitor(args: argparse.Namespace) -> int:
    """Run the monitor until SIGINT/SIGTERM or ``--duration``; 1 if the bus cannot open."""
    # Handlers first: a signal during the start-up below then stops the monitor as soon
    # as it runs (it still sends its final EMERGENCY) instead of killing the process.
    stop = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        return _run_monitor(args, stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run_monitor(args: argparse.Namespace, stop: threading.Event) -> int:
    from safeacc.monitor.loop import Monitor
    from safeacc.monitor.options import load, validate_options

    setup_logging(args.log_level)
    config, options = load(args.config)
    if args.advanced is not None:
        options = validate_options(dataclasses.replace(options, advanced=args.advanced), config)
    try:
        solver = solver_factory(args, config)
    except ValueError as exc:
        print(f"safeacc monitor: error: {exc}", file=sys.stderr)
        return 2
    bus = open_bus_or_none(args, "monitor")
    if bus is None:
        return 1
    try:
        with Monitor(bus, config, options, solver=solver):
            stop.wait(args.duration)
    finally:
        bus.shutdown()
    return 0
