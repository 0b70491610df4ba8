"""``safeacc monitor``: the runtime monitor on a CAN bus until SIGINT/SIGTERM, or on a
recorded log (``--shadow LOG``).

Heavy imports (python-can, the MPC) happen inside the handler, so other ``safeacc``
commands do not pay for them; the MPC's modules are imported only in the advanced
controller's worker process, so the proved layer sends its first command without them.
Exit status: 0 on success, 1 when the bus cannot be opened, 2 for a bad configuration or
a bad log (one line on stderr).
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading
from pathlib import Path

from safeacc.cli import choices
from safeacc.cli.common import (
    bus_flags,
    mpc_fault_flag,
    open_bus_or_none,
    setup_logging,
    solver_factory,
)
from safeacc.cli.replay import add_shadow_flags


# Every safeacc.cli module registers its parser through add_subcommand (cli.main calls
# each); the opening is alike by that convention, the imports and flags are its own.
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
        choices=choices.ADVANCED,
        default=None,
        help="advanced controller: built-in MPC, AdvancedCommand frames, or the learned policy "
        "(default: [monitor] advanced of the config, else mpc)",
    )
    p.add_argument(
        "--acc", action="store_true",
        help="run the ACC (issue 14): read DriverInput, send AccStatus; the advanced "
        "controller follows the driver's set speed and time gap (safeacc.monitor.driver)",
    )  # fmt: skip
    p.add_argument(
        "--standby", action="store_true",
        help="run as the hot standby of another monitor on the bus: decide every period, "
        "send only once its SpeedCommand stops (= [monitor] standby = true)",
    )  # fmt: skip
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.add_argument(
        "--record", type=Path, metavar="FILE", default=None,
        help="write every frame received and sent to FILE (python-can Logger: the format by "
        "the suffix, e.g. .asc, .blf, .log)",
    )  # fmt: skip
    p.add_argument(
        "--shadow", type=Path, metavar="LOG", default=None,
        help="shadow mode: run on a recorded bus log (.asc, .blf, .log, .csv, .mf4) on its own "
        "clock, never send; write what it would have commanded into --out (= safeacc replay)",
    )  # fmt: skip
    add_shadow_flags(p)
    mpc_fault_flag(p)
    p.set_defaults(handler=cmd_monitor)


def cmd_monitor(args: argparse.Namespace) -> int:
    """Run the monitor until SIGINT/SIGTERM or ``--duration``; 1 if the bus cannot open.
    With ``--shadow``, on the log instead (:func:`_shadow`)."""
    if args.shadow is not None:
        return _shadow(args)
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
    from safeacc.monitor.loop import Monitor, bus_filters
    from safeacc.monitor.options import load, validate_options

    setup_logging(args.log_level)
    config, options = load(args.config)
    if args.advanced is not None:
        options = validate_options(dataclasses.replace(options, advanced=args.advanced), config)
    if args.standby:
        options = dataclasses.replace(options, standby=True)
    try:
        solver = solver_factory(args, config, options.advanced, args.acc)
    except ValueError as exc:
        print(f"safeacc monitor: error: {exc}", file=sys.stderr)
        return 2
    bus = open_bus_or_none(args, "monitor", can_filters=bus_filters(options))
    if bus is None:
        return 1
    import can

    try:
        recorder = can.Logger(str(args.record)) if args.record is not None else None
    except (OSError, ValueError) as exc:
        print(f"safeacc monitor: error: --record {args.record}: {exc}", file=sys.stderr)
        bus.shutdown()
        return 2
    try:
        with Monitor(bus, config, options, solver=solver, record=recorder, acc=args.acc):
            stop.wait(args.duration)
    finally:
        bus.shutdown()
        if recorder is not None:
            recorder.stop()
    return 0


def _shadow(args: argparse.Namespace) -> int:
    """``--shadow LOG``: :func:`safeacc.cli.replay.run` (``safeacc replay LOG``)."""
    from safeacc.cli import replay

    return replay.run(args.shadow, args, "safeacc monitor")
