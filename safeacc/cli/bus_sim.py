"""``safeacc bus-sim``: a scenario played on the bus against a monitor; the metrics.

Exit status: 0 on success (also when the scenario collided; the metrics say so), 1 when
the bus cannot be opened or no monitor answers, 2 for a bad configuration or scenario
(reported by :func:`safeacc.cli.main.main`).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from safeacc.cli.common import (
    add_scenario_flags,
    add_world_flags,
    bus_flags,
    format_metrics,
    mpc_fault_flag,
    open_bus_or_none,
    scenario_from_args,
    setup_logging,
    solver_factory,
    world_from_args,
)


# Every safeacc.cli module registers its parser through add_subcommand (cli.main calls
# each); the opening is alike by that convention, the imports and flags are its own.
def add_subcommand(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``safeacc bus-sim``."""
    p = sub.add_parser(
        "bus-sim",
        help="play a scenario on the bus against a monitor; print the metrics",
        description="Simulates the lead and the ego vehicle, sends LeadObject and EgoState "
        "each period and applies the monitor's SpeedCommand. In real time it locks onto "
        "a monitor already running on the bus; --with-monitor runs one in this process "
        "in lock-step (e.g. on the virtual interface).",
    )
    bus_flags(p)
    add_scenario_flags(p)
    add_world_flags(p)
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND[:FIRST[:LAST]]",
        help="inject a fault in periods FIRST..LAST (see safeacc.monitor.faults), repeatable",
    )
    p.add_argument(
        "--bus-errors", choices=("none", "uniform", "bias", "adversarial"), default="none",
        help="sensor error on the bus signals at the declared bounds "
        "(safeacc.monitor.bus_sim.bus_world)",
    )  # fmt: skip
    p.add_argument(
        "--with-monitor", action="store_true", help="run a monitor in this process, lock-step"
    )
    p.add_argument(
        "--driver", metavar="SCRIPT", default=None,
        help='a scripted driver sending DriverInput each period, "TIME:KIND[:DURATION[:ACCEL]] '
        '..." (e.g. "0:main_on 0.5:set 3:speed_up 8:gas:2:1.0 12:brake:1:-2"; the kinds of '
        "safeacc.acc.controller.Action); --with-monitor then runs the monitor's ACC",
    )  # fmt: skip
    mpc_fault_flag(p)
    p.add_argument(
        "--record", type=Path, metavar="FILE", default=None,
        help="write every frame sent and received to FILE on the run's time base (python-can "
        "Logger, the format by the suffix); `safeacc monitor --shadow FILE` replays it",
    )  # fmt: skip
    p.add_argument("--start-timeout", type=float, default=30.0, help="[s] to wait for the monitor")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.set_defaults(handler=cmd_bus_sim)


def cmd_bus_sim(args: argparse.Namespace) -> int:
    """Play the scenario; print the metrics; 1 if the bus cannot open or no monitor answers."""
    from safeacc.monitor import faults
    from safeacc.monitor.bus_sim import BusSimError, bus_world, dbc_filters, run_bus_sim
    from safeacc.monitor.clock import LockstepClock
    from safeacc.monitor.loop import Monitor
    from safeacc.monitor.options import load
    from safeacc.sim import jsonout

    setup_logging(args.log_level)
    config, options = load(args.config)
    scenario = scenario_from_args(args)
    world = world_from_args(args, config)
    try:
        injected = [faults.parse(spec, config.control.period) for spec in args.fault]
        acc = args.driver is not None
        if acc:
            from safeacc.monitor.driver import DriverSender, parse_script

            drive = parse_script(args.driver)
            injected.append(DriverSender(script=drive, period=config.control.period))
        solver = solver_factory(args, config, options.advanced, acc)
    except ValueError as exc:
        print(f"safeacc bus-sim: error: {exc}", file=sys.stderr)
        return 2
    errors = bus_world(config, options, kind=args.bus_errors)[1]
    import can

    try:
        recorder = can.Logger(str(args.record)) if args.record is not None else None
    except (OSError, ValueError) as exc:
        print(f"safeacc bus-sim: error: --record {args.record}: {exc}", file=sys.stderr)
        return 2
    # On SocketCAN the DBC's ids only: the kernel drops a flood of foreign ones.  Not
    # where python-can filters in software: there a recv(timeout=0), which bus-sim's reads
    # of what is already on the bus use, returns None at the first filtered frame.
    kernel = args.interface == "socketcan"
    bus = open_bus_or_none(args, "bus-sim", **({"can_filters": dbc_filters()} if kernel else {}))
    if bus is None:
        return 1
    monitor_bus = None
    monitor: Monitor | None = None
    try:
        if args.with_monitor:
            monitor_bus = open_bus_or_none(args, "bus-sim")
            if monitor_bus is None:
                return 1
            clock = LockstepClock()
            monitor = Monitor(monitor_bus, config, options, clock=clock, solver=solver, acc=acc)
            with monitor:
                trace = run_bus_sim(
                    bus, scenario, config, options, clock=clock, faults=injected, world=world,
                    errors=errors, record=recorder,
                )  # fmt: skip
        else:
            trace = run_bus_sim(
                bus, scenario, config, options, faults=injected,
                start_timeout=args.start_timeout, world=world, errors=errors, record=recorder,
            )  # fmt: skip
    except BusSimError as exc:
        print(f"safeacc bus-sim: error: {exc}", file=sys.stderr)
        return 1
    finally:
        bus.shutdown()
        if monitor_bus is not None:
            monitor_bus.shutdown()
        if recorder is not None:
            recorder.stop()
    metrics = trace.metrics()
    if args.json:
        stats = dataclasses.asdict(trace.extra["bus"].stats)
        drv = monitor.driver if monitor is not None else None
        extra = {"acc": dataclasses.asdict(drv.stats)} if drv is not None else {}
        print(jsonout.dumps({**metrics, "bus": stats, **extra}))
    else:
        print(f"bus-sim on {scenario.name}:")
        print(format_metrics(metrics))
    return 0
