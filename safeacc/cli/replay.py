"""``safeacc replay LOG --out DIR``: shadow mode (issue 15), the monitor on a recorded bus
log on the log's own clock (deterministic, faster than real time), never sending; into DIR
it writes what it would have commanded: ``commands.<suffix>`` (SpeedCommand, MonitorStatus
and, with ``--acc``, AccStatus, in the log's format where python-can writes it, else
``.asc``), ``report.json`` (periods, modes, faults, rejected frames by reason, commands)
and ``report.png`` (target speed, v_max and v_safe, the request, the mode over time).
``safeacc monitor --shadow LOG`` is the same.  Exit status 2 with one line on stderr for
a bad log or configuration (nothing is written then).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from safeacc.cli import choices
from safeacc.cli.common import add_config_flag, mpc_fault_flag, setup_logging, solver_factory

if TYPE_CHECKING:
    from safeacc.monitor.loop import PeriodRecord

WRITABLE = (".asc", ".blf", ".log", ".csv")
"""Suffixes python-can's Logger writes; the commands of another log go to ``.asc``."""


def add_shadow_flags(p: argparse.ArgumentParser) -> None:
    """The flags ``replay`` and ``monitor --shadow`` share besides the log."""
    p.add_argument(
        "--out", type=Path, metavar="DIR", default=None,
        help="the folder for commands.<suffix of LOG>, report.json and report.png (default: "
        "LOG without its suffix, plus -shadow)",
    )  # fmt: skip
    p.add_argument(
        "--real-time", action="store_true",
        help="feed the log at its own pace (python-can MessageSync) instead of as fast as "
        "possible; the commands are the same",
    )  # fmt: skip


def add_subcommand(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``safeacc replay``."""
    p = sub.add_parser(
        "replay",
        help="shadow mode: the monitor on a recorded bus log; what it would have commanded",
        description="Feeds a recorded bus log (.asc, .blf, .log, .csv, .mf4: python-can's "
        "LogReader) to the monitor on the log's own clock, never sends, and writes the "
        "commands it would have sent, a report and a plot into --out.",
    )
    p.add_argument("log", type=Path, metavar="LOG", help="the recorded bus log")
    add_shadow_flags(p)
    add_config_flag(p, "TOML configuration (a file or a shipped example's name), with an "
                    "optional [monitor] table")  # fmt: skip
    p.add_argument(
        "--advanced", choices=choices.ADVANCED, default=None,
        help="advanced controller (default: [monitor] advanced of the config, else mpc)",
    )  # fmt: skip
    p.add_argument("--acc", action="store_true", help="run the ACC on the log's DriverInput")
    mpc_fault_flag(p)
    p.set_defaults(handler=lambda args: run(args.log, args, "safeacc replay"))


def run(log: Path, args: argparse.Namespace, prog: str) -> int:
    """Replay ``log`` with the flags of :func:`add_subcommand`; 0, or 2 with one line on
    stderr (nothing written)."""
    import can

    from safeacc.can_bridge import database
    from safeacc.monitor.options import load, validate_options
    from safeacc.monitor.shadow import ShadowError, shadow

    setup_logging("WARNING")
    config, options = load(args.config)
    if args.advanced is not None:
        options = validate_options(dataclasses.replace(options, advanced=args.advanced), config)
    out: Path = args.out or log.with_name(log.stem + "-shadow")
    try:
        solver = solver_factory(args, config, options.advanced, args.acc)
        commands: list[can.Message] = []
        ours = {database().get_message_by_name(n).frame_id
                for n in ("SpeedCommand", "MonitorStatus", "AccStatus")}  # fmt: skip

        class _Keep(can.Listener):
            def on_message_received(self, msg: can.Message) -> None:
                if msg.arbitration_id in ours:
                    commands.append(msg)

        result = shadow(log, config, options, solver=solver, record=_Keep(), acc=args.acc,
                        real_time=args.real_time)  # fmt: skip
    except (ShadowError, ValueError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    suffix = log.suffix if log.suffix.lower() in WRITABLE else ".asc"
    with can.Logger(str(out / f"commands{suffix}")) as writer:
        for msg in commands:
            writer.on_message_received(msg)
    report = result.report()
    (out / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
    plot(result.records, out / "report.png", title=f"shadow run on {log.name}")
    print(json.dumps({"out": str(out), **report}, sort_keys=True))
    return 0


def plot(records: Sequence[PeriodRecord], path: Path, title: str = "") -> None:
    """``path`` (PNG): the commanded target speed with v_max and v_safe [m/s], the
    acceleration request [m/s^2] and the mode of every period, on the log's time base."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from safeacc.monitor.outputs import MODES

    t = [r.time - records[0].time for r in records] if records else []
    fig, (speed, accel, mode) = plt.subplots(3, 1, sharex=True, figsize=(8, 6.5))
    styles: dict[str, Any] = {"v_max": {"ls": "--"}, "v_safe": {"ls": ":"}}
    for name in ("target_speed", "v_max", "v_safe"):
        speed.plot(t, [getattr(r, name) for r in records], label=name, **styles.get(name, {}))
    speed.set_ylabel("speed [m/s]")
    speed.legend(loc="upper right", fontsize="small")
    accel.step(t, [r.accel_request for r in records], where="post")
    accel.set_ylabel("request [m/s^2]")
    names = list(MODES)
    mode.step(t, [names.index(r.mode) if r.mode in names else -1 for r in records], where="post")
    mode.set_yticks(range(len(names)), names)
    mode.set_xlabel("time since the first period [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
