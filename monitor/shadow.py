"""Shadow mode: the monitor on a recorded bus log, on the log's own clock, never sending.

:func:`shadow` reads a log in any format python-can's ``can.LogReader`` reads (by its
suffix: candump ``.log``, ``.asc``, ``.blf``, ``.csv``, ``.mf4`` where ``asammdf`` is
installed) and feeds its frames to a real :class:`safeacc.monitor.loop.Monitor` in
lock-step (:class:`safeacc.monitor.clock.LockstepClock`): period k runs at ``t0 + k
Delta`` of the log's time (``t0``: the first frame's timestamp), after every frame stamped
up to that instant.  So the run is deterministic and as fast as the machine allows (or,
``real_time``, at the log's own pace, with the same result); the advanced controller runs
on the same virtual time.  The monitor is on a private virtual
bus: what it would have commanded goes nowhere but into the result (:class:`ShadowResult`:
the commands and statuses, the modes, the fault bits, the rejected frames by reason).
Frames the log holds that the DBC does not know are counted by the monitor like any
other; a log that cannot be read gives :class:`ShadowError` with a one-line reason.

``record``: a python-can ``Listener`` (e.g. ``can.Logger(path)``, which picks the format
by the suffix) that receives every frame fed in (but the SpeedCommand and MonitorStatus
frames of the monitor that was recorded) and every frame this monitor sends, with the
log's timestamps.  A log recorded from bus-sim in lock-step (:class:`BusSim` with
``record``) replays to the same commands, bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
import uuid
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
from can.typechecking import Channel

from safeacc.can_bridge import database
from safeacc.core.config import Config
from safeacc.monitor.advanced import Factory
from safeacc.monitor.clock import LockstepClock
from safeacc.monitor.driver import DriverStats
from safeacc.monitor.inputs import input_ids
from safeacc.monitor.loop import Monitor, MonitorStats, PeriodRecord
from safeacc.monitor.options import MonitorOptions

SUFFIXES = (".asc", ".blf", ".csv", ".log", ".mf4", ".trc", ".txt")
"""Log suffixes python-can's LogReader knows (``.mf4`` needs ``asammdf``)."""


class ShadowError(ValueError):
    """A log that cannot be replayed; the message names the file and why (one line)."""


@dataclass
class ShadowResult:
    """What the monitor would have done on the log."""

    records: list[PeriodRecord]
    """One per period, as in a live run (mode, target, request, v_max, faults, ...)."""
    stats: MonitorStats
    frames: int
    """Frames read from the log."""
    inputs: int
    """Of them, frames of the monitor's input ids (the others, e.g. ids the DBC does not
    know or a recorded monitor's own commands, are dropped by its bus filters)."""
    periods: int
    modes: dict[str, int] = field(default_factory=dict)
    """Periods by SpeedCommand.Mode."""
    faults: dict[str, int] = field(default_factory=dict)
    """Periods with each MonitorStatus fault bit set."""
    acc: DriverStats | None = None
    """The ACC's counters (periods per state, engagements, take-over and FCW periods),
    when it ran (``acc=True``)."""

    def report(self) -> dict[str, object]:
        """The result as plain JSON-able data."""
        return {
            "frames": self.frames,
            "input_frames": self.inputs,
            "other_frames": self.frames - self.inputs,
            "periods": self.periods,
            "modes": self.modes,
            "fault_periods": self.faults,
            "rejected": self.stats.rejected,
            "rejected_total": self.stats.rejected_total,
            "foreign_frames": self.stats.foreign_frames,
            "sender_faults": self.stats.sender_faults,
            "emergency_periods": self.stats.emergency_periods,
            "fault_mode_periods": self.stats.fault_periods,
            "max_target_speed": max((r.target_speed for r in self.records), default=0.0),
            "min_accel_request": min((r.accel_request for r in self.records), default=0.0),
            **({"acc": dataclasses.asdict(self.acc)} if self.acc is not None else {}),
        }


def _frames(path: Path) -> Iterator[can.Message]:
    if path.suffix.lower() not in SUFFIXES:
        raise ShadowError(f"{path}: unknown log format {path.suffix!r} (one of {SUFFIXES})")
    try:
        reader = can.LogReader(path)
    except (OSError, ValueError, ImportError) as exc:
        raise ShadowError(f"{path}: cannot read the log: {type(exc).__name__}: {exc}") from None
    try:
        yield from reader
    except Exception as exc:  # a truncated or damaged file: python-can raises many types
        raise ShadowError(
            f"{path}: the log is damaged or truncated: {type(exc).__name__}: {exc}"
        ) from None
    finally:
        reader.stop()


def shadow(
    log: str | Path,
    config: Config | None = None,
    options: MonitorOptions | None = None,
    *,
    solver: Factory | None = None,
    record: can.Listener | None = None,
    acc: bool = False,
    real_time: bool = False,
) -> ShadowResult:
    """Run the monitor on the recorded ``log`` (module docstring); ``acc``: its ACC too,
    on the log's DriverInput frames (:mod:`safeacc.monitor.driver`); ``real_time``: feed
    the frames at the log's own pace (python-can's ``MessageSync``; a silence of more than
    60 s is cut to 60 s), the periods still released by the log's clock, so the result is
    the fast replay's, bit for bit.

    Raises:
        ShadowError: unknown format, unreadable or damaged log, or a log without frames.
        FileNotFoundError: no such file.
    """
    path = Path(log)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such log")
    config = config or Config()
    period = config.control.period
    wanted = set(input_ids())
    db = database()
    outputs = {db.get_message_by_name(n).frame_id
               for n in ("SpeedCommand", "MonitorStatus", "AccStatus")}  # fmt: skip
    sends = 3 if acc else 2  # frames the monitor sends a period (AccStatus with the ACC)
    channel = f"safeacc-shadow-{uuid.uuid4().hex}"
    clock = LockstepClock()
    n = sent = 0
    with can.Bus(interface="virtual", channel=channel) as feed, \
            can.Bus(interface="virtual", channel=channel) as mon_bus:  # fmt: skip
        monitor = Monitor(mon_bus, config, options, clock=clock, solver=solver, acc=acc)
        with monitor:
            t0: float | None = None
            k = ticked = 0
            on: Channel | None = None  # the log's channel, which the commands are written on
            frames = _frames(path)
            for msg in can.MessageSync(frames) if real_time else frames:
                if t0 is None:
                    t0, on = msg.timestamp, msg.channel
                while msg.timestamp > t0 + k * period + 1e-9:  # the periods before it
                    _tick(clock, feed, sent, t0 + k * period, k, record, sends, on)
                    k, ticked = k + 1, sent
                if record is not None and msg.arbitration_id not in outputs:
                    record.on_message_received(msg)  # (not a recorded monitor's commands)
                feed.send(msg)
                n += 1
                sent += msg.arbitration_id in wanted and not msg.is_extended_id
            if t0 is None:
                raise ShadowError(f"{path}: the log holds no frame")
            if sent > ticked:  # input frames after the last period run: their period
                _tick(clock, feed, sent, t0 + k * period, k, record, sends, on)
    records = monitor.records
    modes = Counter(r.mode for r in records)
    faults = Counter(b for r in records for b in r.faults)
    drv = monitor.driver.stats if monitor.driver is not None else None
    return ShadowResult(
        records, monitor.stats, n, sent, len(records), dict(modes), dict(faults), drv
    )


def _tick(
    clock: LockstepClock,
    feed: can.BusABC,
    sent: int,
    at: float,
    k: int,
    record: can.Listener | None,
    frames: int,
    channel: Channel | None,
) -> None:
    """Release period ``k`` at ``at`` [s] and take the monitor's ``frames`` frames of it
    (SpeedCommand, MonitorStatus and, with the ACC, AccStatus), recorded on ``channel``
    (the log's; the internal bus's name is random)."""
    if not math.isfinite(at):
        raise ShadowError("the log's timestamps are not finite")
    clock.tick(sent, at)
    got = 0
    while got < frames:
        msg = feed.recv(timeout=60.0)
        if msg is None:
            raise ShadowError(f"the monitor sent nothing in period {k} (internal error)")
        got += 1
        if record is not None:
            msg.timestamp = at + (got * 1e-4)
            msg.channel = channel
            record.on_message_received(msg)
