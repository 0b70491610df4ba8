"""Fault injection: what broken sensors, a bad link, a rogue or a slow controller do.

Two families, both in periods (or solver calls) ``first..last`` (inclusive):

* **frame faults** (:class:`Fault`): bus-sim applies them to the frames it is about to
  send: drop, damage, repeat, replay or add frames, or change a signal.  Frames keep
  their alive counter unless the fault is about the counter, and a rewritten payload
  gets a correct CRC again (every frame of the issue's table was CRC-valid with a correct
  counter), so each fault reaches the monitor as exactly one refusal reason or as a
  valid but wrong value;
* **solver faults** (:class:`SolverFault`): a factory of the MPC for the monitor's worker
  process (:mod:`safeacc.monitor.advanced`) whose solver is slow, hangs, fails, raises, or holds
  the interpreter lock, on some of its calls.

:func:`parse` reads ``safeacc bus-sim --fault``, :func:`parse_solver` ``safeacc monitor
--mpc-fault``: ``KIND[=VALUE][:FIRST[:LAST]]`` (default: from 0 to the end), e.g.
``drop-lead:300:330``, ``gap-drift=0.12:370``, ``mpc-hang=8:100:100``.

Frame kinds (VALUE and its default in brackets): ``drop-lead``, ``drop-ego``,
``drop-lead-every`` [=2: only every 2nd LeadObject is sent], ``corrupt-crc``
(LeadObject), ``repeat-counter`` (LeadObject sent twice), ``lead-out-of-range``
(Distance 300 m), ``unknown-flood`` [=20 frames of unknown ids per period],
``junk-next`` (before each LeadObject a CRC-valid one with Distance 300 m and the
genuine counter), ``masquerade`` [=0.05 m: a second LeadObject sender on the genuine
counter sequence, its gap shrinking that much per period], ``flood-lead`` [=20: after
each LeadObject that many frames of a second sender with its own counter sequence, fresh
stamps and the masquerade's fake gap, enough to push the genuine frame out of the
monitor's queue], ``replay-old`` [=65.536 s: the LeadObjects of that long ago instead of
the genuine ones, bit for bit], ``ego-frozen`` (EgoState Speed and Accel keep their
values of period FIRST), ``gap-offset`` [=5 m, added to Distance], ``gap-drift`` [=0.12
m more each period], ``gap-frozen`` (Distance and RelativeSpeed keep their values of
period FIRST), ``rel-bias`` [=-0.6 m/s added to RelativeSpeed], ``replay-lead`` [=16:
the last 16 LeadObjects before FIRST, replayed in a loop, bit for bit], ``stray-lead``
(a copy of the LeadObject with its counter 8 ahead, every period), ``delay-lead`` [=0.02
s: the LeadObject carries the state of that long ago, and says so in SampleTime],
``queue-lead`` [=0.276 s: the LeadObject is stamped that much earlier, a frame that
waited in a queue], ``ego-accel`` [=-12 m/s^2: EgoState.Accel], ``ego-overbrake`` (Accel
-15 m/s^2), ``advanced-60`` (an AdvancedCommand of 60 m/s each period), ``stall`` [=20:
the sender sends nothing in the window, then catches up that many periods' frames a
period].

Solver kinds: ``mpc-slow`` [=0.45 s before answering], ``mpc-hang`` [=8 s],
``mpc-gil`` [=0.45 s (about) in C code that holds the GIL, then the answer], ``mpc-fail`` (a failed
result), ``mpc-raise`` (an exception).
"""

from __future__ import annotations

import math
import re
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import can

from safeacc.can_bridge import Codec, data_id, database
from safeacc.can_bridge.codec import crc
from safeacc.can_bridge.timebase import STEPS, epoch_of
from safeacc.control.interface import MPCResult, Observation


def _frame_name(msg: can.Message) -> str | None:
    try:
        return database().get_message_by_frame_id(msg.arbitration_id).name
    except KeyError:
        return None


def values(msg: can.Message) -> dict[str, float]:
    """The physical values of a DBC frame (CRC and Counter included, no checks)."""
    message = database().get_message_by_frame_id(msg.arbitration_id)
    return dict(message.decode(bytes(msg.data), decode_choices=False, scaling=True))


def rewrite(msg: can.Message, at: float = 0.0, **physical: float) -> can.Message:
    """``msg`` with some signals set to physical values, same counter, a valid CRC.

    ``at`` [s]: an instant near the frame's sample instant on the time base (the period's):
    the CRC of a stamped message covers the epoch of its SampleTime nearest to it
    (:mod:`safeacc.can_bridge.codec`).  Values outside the DBC range are written as long as
    they fit the signal's bits (that is what an out-of-range fault is).  Raises KeyError
    for an unknown message or signal, cantools EncodeError for a value that does not fit
    the bits.
    """
    message = database().get_message_by_frame_id(msg.arbitration_id)
    decoded = values(msg)
    for name in physical:
        message.get_signal_by_name(name)
    decoded.update(physical)
    data = bytearray(message.encode(decoded, scaling=True, strict=False))
    freshness = 0
    if "SampleTime" in decoded:
        freshness = epoch_of(float(decoded["SampleTime"]), at)
    data[0] = crc(data, data_id(message), freshness)
    return can.Message(
        arbitration_id=msg.arbitration_id, is_extended_id=False, dlc=8, data=bytes(data)
    )


def _shift_stamp(sample_time: float, seconds: float) -> float:
    """A SampleTime [ms] ``seconds`` earlier (modulo the wrap)."""
    return float((round(sample_time) - round(seconds * 1000.0)) % STEPS)


@dataclass
class Fault:
    """Base class: ``apply`` sees every period's frames; in periods ``first..last`` it
    returns :meth:`apply_in_window`'s frames instead."""

    first: int = 0
    last: float = math.inf
    at: float = field(default=0.0, init=False, repr=False)
    """[s]: the instant of the period being applied (for the CRC's epoch, :func:`rewrite`)."""

    def reset(self) -> None:
        """Forget what earlier runs recorded (bus-sim calls it before a run)."""

    def apply(self, period: int, frames: list[can.Message], at: float = 0.0) -> list[can.Message]:
        """The frames to send instead of ``frames`` in ``period`` (at instant ``at`` [s])."""
        self.at = at
        inside = self.first <= period <= self.last
        out = self.apply_in_window(period, frames) if inside else frames
        self.observe(period, frames)
        return out

    def observe(self, period: int, frames: list[can.Message]) -> None:
        """Record the genuine frames of ``period`` (for faults that need a history)."""

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        raise NotImplementedError


@dataclass
class Drop(Fault):
    """Frames of ``message`` are not sent (a dead sensor or a lost frame)."""

    message: str = "LeadObject"

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        return [f for f in frames if _frame_name(f) != self.message]


@dataclass
class DropEvery(Fault):
    """Only every ``every``-th frame of ``message`` is sent (the others are lost)."""

    message: str = "LeadObject"
    every: int = 2

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        if (period - self.first) % self.every == 0:
            return frames
        return [f for f in frames if _frame_name(f) != self.message]


@dataclass
class CorruptCrc(Fault):
    """Byte 0 (the E2E CRC) of ``message`` is inverted: CRC_MISMATCH."""

    message: str = "LeadObject"

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        out = []
        for f in frames:
            if _frame_name(f) == self.message:
                data = bytearray(f.data)
                data[0] ^= 0xFF
                f = can.Message(
                    arbitration_id=f.arbitration_id, is_extended_id=False, dlc=8, data=data
                )
            out.append(f)
        return out


# CorruptCrc's loop over the frames in shape only: each fault changes its message its own way.
@dataclass
class Repeat(Fault):
    """Frames of ``message`` are sent twice: the copy is COUNTER_REPEATED."""

    message: str = "LeadObject"

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        out = []
        for f in frames:
            out.append(f)
            if _frame_name(f) == self.message:
                out.append(f)
        return out


@dataclass
class SetSignal(Fault):
    """``message.signal`` set to ``value``, or shifted by ``delta`` plus ``drift`` per
    period since ``first`` (CRC made valid again)."""

    message: str = "LeadObject"
    signal: str = "Distance"
    value: float | None = None
    delta: float = 0.0
    drift: float = 0.0

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        out = []
        for f in frames:
            if _frame_name(f) == self.message:
                current = values(f)[self.signal]
                base = self.value if self.value is not None else current
                new = base + self.delta + self.drift * (period - self.first + 1)
                f = rewrite(f, self.at, **{self.signal: new})
            out.append(f)
        return out


@dataclass
class Frozen(Fault):
    """From ``first`` on, the LeadObject's Distance and RelativeSpeed keep the values of
    period ``first`` (counter, SampleTime and CRC go on: the fusion node is alive, its
    radar is not)."""

    held: dict[str, float] | None = field(default=None, repr=False)
    MESSAGE: ClassVar[str] = "LeadObject"
    SIGNALS: ClassVar[tuple[str, ...]] = ("Distance", "RelativeSpeed")

    def reset(self) -> None:
        self.held = None

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        out = []
        for f in frames:
            if _frame_name(f) == self.MESSAGE:
                if self.held is None:
                    v = values(f)
                    self.held = {name: v[name] for name in self.SIGNALS}
                f = rewrite(f, self.at, **self.held)
            out.append(f)
        return out


@dataclass
class Replay(Fault):
    """From ``first`` on, the ``count`` LeadObjects sent before ``first`` are sent again in
    a loop, bit for bit, instead of the genuine ones: with 16 the 4-bit counter goes on
    seamlessly, only SampleTime goes back."""

    count: int = 16
    recorded: deque[can.Message] = field(default_factory=deque, repr=False)

    def reset(self) -> None:
        self.recorded = deque()

    def observe(self, period: int, frames: list[can.Message]) -> None:
        if period < self.first:
            self.recorded.extend(f for f in frames if _frame_name(f) == "LeadObject")
            while len(self.recorded) > self.count:
                self.recorded.popleft()

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        if not self.recorded:
            return frames
        again = self.recorded[(period - self.first) % len(self.recorded)]
        return [again if _frame_name(f) == "LeadObject" else f for f in frames]


@dataclass
class Stall(Fault):
    """The sender stalls in periods ``first..last``: nothing is sent, its frames wait in
    its queue with the stamps of their samples; then it catches up, sending ``rate``
    periods' worth of queued frames a period (oldest first, this period's last) until
    the queue is empty: a sensor ECU after a hiccup, or bus-sim's own plant when an
    import at the first stop stalled it 8 s in the emulated guest.  Every message."""

    rate: int = 20
    backlog: deque[list[can.Message]] = field(default_factory=deque, repr=False)

    def reset(self) -> None:
        self.backlog = deque()

    def apply(self, period: int, frames: list[can.Message], at: float = 0.0) -> list[can.Message]:
        self.at = at
        if period < self.first or (period > self.last and not self.backlog):
            return frames
        self.backlog.append(frames)
        if period <= self.last:
            return []
        out: list[can.Message] = []
        for _ in range(min(self.rate, len(self.backlog))):
            out += self.backlog.popleft()
        return out


@dataclass
class Stray(Fault):
    """One extra, CRC-valid copy of the LeadObject per period with its alive counter
    ``ahead`` steps ahead (a second sender, a gateway's echo)."""

    ahead: int = 8

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        out = []
        for f in frames:
            out.append(f)
            if _frame_name(f) == "LeadObject":
                counter = (int(values(f)["Counter"]) + self.ahead) % 16
                out.append(rewrite(f, self.at, Counter=counter))
        return out


@dataclass
class JunkNext(Fault):
    """Before each LeadObject, a CRC-valid copy with ``Distance`` out of range (300 m) and
    the genuine frame's own counter: the poisoning of issue 15 (the receiver once took its
    counter, and the genuine frames read as repeated)."""

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        out = []
        for f in frames:
            if _frame_name(f) == "LeadObject":
                out.append(rewrite(f, self.at, Distance=300.0))
            out.append(f)
        return out


@dataclass
class Masquerade(Fault):
    """A second sender on the LeadObject id that follows the genuine counter sequence:
    before each genuine frame, one with the same counter and SampleTime whose gap starts
    at the genuine gap of period ``first`` and shrinks by ``shrink`` [m] per period, with
    a RelativeSpeed that agrees with it.  The genuine frame then repeats its counter with
    other data."""

    shrink: float = 0.05
    period_s: float = 0.1
    start: float | None = field(default=None, repr=False)

    def reset(self) -> None:
        self.start = None

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        out = []
        for f in frames:
            if _frame_name(f) == "LeadObject":
                if self.start is None:
                    self.start = values(f)["Distance"]
                gap = max(self.start - self.shrink * (period - self.first), 1.0)
                out.append(rewrite(f, self.at, Distance=gap, Valid=1,
                                   RelativeSpeed=-self.shrink / self.period_s))  # fmt: skip
            out.append(f)
        return out


@dataclass
class FloodLead(Fault):
    """A flood on the LeadObject id itself: after each genuine LeadObject, ``count``
    CRC-valid frames of a second sender with its own counter sequence (from 8 ahead of
    the genuine counter of period ``first``, +1 a frame), stamped 1 ms apart up to the
    genuine SampleTime (fresh while ``count`` is below the period in ms), carrying the
    masquerade's fake gap: the genuine gap of period ``first`` shrinking by ``shrink``
    [m] a period.  With ``count`` at least the monitor's queue (16 a period) the genuine
    frame is dropped unread every period."""

    count: int = 20
    shrink: float = 0.05
    period_s: float = 0.1
    start: float | None = field(default=None, repr=False)
    counter: int = field(default=0, repr=False)

    def reset(self) -> None:
        self.start = None

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        out = []
        for f in frames:
            out.append(f)
            if _frame_name(f) != "LeadObject":
                continue
            genuine = values(f)
            if self.start is None:
                self.start = genuine["Distance"]
                self.counter = (int(genuine["Counter"]) + 8) % 16
            gap = max(self.start - self.shrink * (period - self.first), 1.0)
            for j in range(self.count):
                sample = _shift_stamp(genuine["SampleTime"], (self.count - 1 - j) / 1000.0)
                out.append(rewrite(f, self.at, Distance=gap, Valid=1, Counter=self.counter,
                                   RelativeSpeed=-self.shrink / self.period_s,
                                   SampleTime=sample))  # fmt: skip
                self.counter = (self.counter + 1) % 16
        return out


@dataclass
class ReplayOld(Fault):
    """From ``first`` on, the LeadObjects sent ``seconds`` earlier are sent again, bit for
    bit, instead of the genuine ones (a recorded stretch replayed: with 65.536 s their
    SampleTime is that of the present, the freshness value of old wrapped round)."""

    seconds: float = 65.536
    period_s: float = 0.1
    history: dict[int, can.Message] = field(default_factory=dict, repr=False)

    def reset(self) -> None:
        self.history = {}

    @property
    def _lag(self) -> int:
        return round(self.seconds / self.period_s)

    def observe(self, period: int, frames: list[can.Message]) -> None:
        for f in frames:
            if _frame_name(f) == "LeadObject":
                self.history[period] = f
        self.history.pop(period - self._lag - 1, None)

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        old = self.history.get(period - self._lag)
        if old is None:
            return frames
        return [old if _frame_name(f) == "LeadObject" else f for f in frames]


@dataclass
class FrozenEgo(Frozen):
    """From ``first`` to ``last``, EgoState's Speed and Accel keep the values of period
    ``first`` (counter, SampleTime and CRC go on): a frozen wheel-speed/IMU reading."""

    MESSAGE: ClassVar[str] = "EgoState"
    SIGNALS: ClassVar[tuple[str, ...]] = ("Speed", "Accel")


@dataclass
class Delay(Fault):
    """The LeadObject carries the state of ``seconds`` ago (interpolated between the
    periods sent before), stamped with that instant: a frame delivered late.  Without
    enough history (the first periods) it is not sent: the late stream starts late."""

    seconds: float = 0.02
    period_s: float = 0.1
    history: deque[tuple[int, dict[str, float]]] = field(default_factory=deque, repr=False)

    def reset(self) -> None:
        self.history = deque()

    def observe(self, period: int, frames: list[can.Message]) -> None:
        for f in frames:
            if _frame_name(f) == "LeadObject":
                self.history.append((period, values(f)))
        while len(self.history) > 2 + math.ceil(self.seconds / self.period_s):
            self.history.popleft()

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        out = []
        for f in frames:
            if _frame_name(f) == "LeadObject":
                now = values(f)
                at = period - self.seconds / self.period_s
                known = [*self.history, (period, now)]
                before = [h for h in known if h[0] <= at]
                after = [h for h in known if h[0] >= at]
                if not before:
                    continue
                (k0, v0), (k1, v1) = before[-1], after[0]
                w = 0.0 if k1 == k0 else (at - k0) / (k1 - k0)
                signals = {"SampleTime": _shift_stamp(now["SampleTime"], self.seconds)}
                for name in ("Distance", "RelativeSpeed"):
                    signals[name] = v0[name] + w * (v1[name] - v0[name])
                signals["Valid"] = v0["Valid"] if w < 0.5 else v1["Valid"]
                f = rewrite(f, self.at - self.seconds, **signals)
            out.append(f)
        return out


@dataclass
class Queued(Fault):
    """The LeadObject is stamped ``seconds`` earlier than its values: a frame that waited
    in a queue that long (its values are as old as the stamp says; the simulation has no
    older state, so the values are the period's)."""

    seconds: float = 0.276

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        out = []
        for f in frames:
            if _frame_name(f) == "LeadObject":
                f = rewrite(
                    f, self.at - self.seconds,
                    SampleTime=_shift_stamp(values(f)["SampleTime"], self.seconds),
                )  # fmt: skip
            out.append(f)
        return out


@dataclass
class Flood(Fault):
    """``count`` extra frames per period with ids unknown to the DBC (0x700..0x7FF)."""

    count: int = 20
    base_id: int = 0x700

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        junk = [
            can.Message(
                arbitration_id=self.base_id + i % 0x100, is_extended_id=False, dlc=8, data=bytes(8)
            )
            for i in range(self.count)
        ]
        return junk + frames


@dataclass
class AdvancedSender(Fault):
    """An external controller sending ``AdvancedCommand.TargetSpeed = target`` each period."""

    target: float = 60.0
    codec: Codec = field(default_factory=Codec, repr=False)

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        return [*frames, self.codec.encode("AdvancedCommand", {"TargetSpeed": self.target})]


_KINDS: dict[str, tuple[float | None, Callable[[int, float, float | None], Fault]]] = {
    "drop-lead": (None, lambda a, b, v: Drop(a, b, "LeadObject")),
    "drop-ego": (None, lambda a, b, v: Drop(a, b, "EgoState")),
    "drop-lead-every": (2, lambda a, b, v: DropEvery(a, b, "LeadObject", int(v or 2))),
    "corrupt-crc": (None, lambda a, b, v: CorruptCrc(a, b, "LeadObject")),
    "repeat-counter": (None, lambda a, b, v: Repeat(a, b, "LeadObject")),
    "lead-out-of-range": (None, lambda a, b, v: SetSignal(a, b, value=300.0)),
    "unknown-flood": (20, lambda a, b, v: Flood(a, b, int(v or 20))),
    "junk-next": (None, lambda a, b, v: JunkNext(a, b)),
    "masquerade": (0.05, lambda a, b, v: Masquerade(a, b, v or 0.0)),
    "replay-old": (65.536, lambda a, b, v: ReplayOld(a, b, v or 65.536)),
    "flood-lead": (20, lambda a, b, v: FloodLead(a, b, int(v or 20))),
    "ego-frozen": (None, lambda a, b, v: FrozenEgo(a, b)),
    "gap-offset": (5.0, lambda a, b, v: SetSignal(a, b, delta=v or 0.0)),
    "gap-drift": (0.12, lambda a, b, v: SetSignal(a, b, drift=v or 0.0)),
    "gap-frozen": (None, lambda a, b, v: Frozen(a, b)),
    "rel-bias": (-0.6, lambda a, b, v: SetSignal(a, b, "LeadObject", "RelativeSpeed",
                                                 delta=v or 0.0)),
    "replay-lead": (16, lambda a, b, v: Replay(a, b, int(v or 16))),
    "stray-lead": (None, lambda a, b, v: Stray(a, b)),
    "stall": (20, lambda a, b, v: Stall(a, b, int(v or 20))),
    "delay-lead": (0.02, lambda a, b, v: Delay(a, b, v or 0.0)),
    "queue-lead": (0.276, lambda a, b, v: Queued(a, b, v or 0.0)),
    "ego-accel": (-12.0, lambda a, b, v: SetSignal(a, b, "EgoState", "Accel", value=v)),
    "ego-overbrake": (None, lambda a, b, v: SetSignal(a, b, "EgoState", "Accel", value=-15.0)),
    "advanced-60": (None, lambda a, b, v: AdvancedSender(a, b, 60.0)),
}  # fmt: skip
KINDS = tuple(_KINDS)
"""The frame fault kinds :func:`parse` knows."""


def _split(spec: str, kinds: Sequence[str]) -> tuple[str, float | None, int, float]:
    """(kind, value or None, first, last) of ``KIND[=VALUE][:FIRST[:LAST]]``."""
    head, *window = spec.split(":")
    kind, _, raw = head.partition("=")
    if kind not in kinds or len(window) > 2:
        raise ValueError(
            f"fault {spec!r}: expected KIND[=VALUE][:FIRST[:LAST]] with KIND in {tuple(kinds)}"
        )
    value: float | None = None
    if raw:
        try:
            value = float(raw)
        except ValueError:
            raise ValueError(f"fault {spec!r}: VALUE must be a number") from None
        if not math.isfinite(value):
            raise ValueError(f"fault {spec!r}: VALUE must be finite")
    try:
        bounds = [int(x) for x in window]
    except ValueError:
        raise ValueError(f"fault {spec!r}: FIRST and LAST must be period numbers") from None
    first = bounds[0] if bounds else 0
    last = bounds[1] if len(bounds) > 1 else math.inf
    if first < 0 or last < first:
        raise ValueError(f"fault {spec!r}: need 0 <= FIRST <= LAST")
    return kind, value, first, last


def parse(spec: str, period: float = 0.1) -> Fault:
    """A frame fault from ``KIND[=VALUE][:FIRST[:LAST]]`` (see the module docstring);
    ``period`` [s] is the control period (for ``delay-lead``).

    Raises ValueError naming the problem (unknown kind, bad value, bad or reversed
    period numbers).
    """
    kind, value, first, last = _split(spec, KINDS)
    default, build = _KINDS[kind]
    if value is not None and default is None:
        raise ValueError(f"fault {spec!r}: {kind} takes no VALUE")
    fault = build(first, last, default if value is None else value)
    if isinstance(fault, Delay | Masquerade | FloodLead | ReplayOld):
        fault.period_s = period
    return fault


def apply_all(
    faults: Sequence[Fault], period: int, frames: list[can.Message], at: float = 0.0
) -> list[can.Message]:
    """``frames`` after every fault of ``faults`` in turn (period ``period`` at ``at`` [s])."""
    for fault in faults:
        frames = fault.apply(period, frames, at)
    return frames


# ---------------------------------------------------------------------- solver faults


_BACKTRACK = re.compile(r"(a|a)*b")
"""A pattern whose match of "aaa...a" backtracks through 2^n paths in the ``re`` engine's
C code, which never releases the interpreter lock."""


def _gil_length(seconds: float) -> int:
    """The length of the subject whose match holds the GIL for about ``seconds``."""
    n, took = 12, 0.0
    while took < 0.005 and n < 40:
        n += 2
        start = time.perf_counter()
        _BACKTRACK.match("a" * n)
        took = time.perf_counter() - start
    return n + max(round(math.log2(max(seconds, 1e-3) / took)), 0)


class _FaultySolver:
    """The solver of a :class:`SolverFault`, in the worker process.

    Under virtual time (:mod:`safeacc.monitor.advanced`) it neither sleeps nor holds the
    interpreter lock: it reports the injected duration as ``last_cost`` instead.
    """

    def __init__(self, base: Any, fault: SolverFault) -> None:
        self.base, self.fault, self.calls = base, fault, 0
        self.virtual = False
        self.last_cost = 0.0
        self._gil = 0

    def resume(self, first_call: int) -> None:
        """Continue the call count of the workers before this one (after a restart), in
        every fault this one wraps too (``--mpc-fault`` given more than once nests them)."""
        self.calls = first_call
        inner = getattr(self.base, "resume", None)
        if inner is not None:
            inner(first_call)

    def use_virtual_time(self) -> None:
        """Report the injected durations instead of spending them (every layer)."""
        self.virtual = True
        inner = getattr(self.base, "use_virtual_time", None)
        if inner is not None:
            inner()

    def solve(self, obs: Observation) -> MPCResult:
        f = self.fault
        index, self.calls = self.calls, self.calls + 1
        self.last_cost = 0.0
        if not f.first <= index <= f.last:
            return self._base(obs)
        if f.kind == "mpc-raise":
            raise RuntimeError(f"injected solver exception (call {index})")
        result = self._base(obs)
        if f.kind == "mpc-fail":
            return MPCResult(False, math.nan, math.nan, "injected failure", 0, 0.0)
        if self.virtual:
            self.last_cost += f.seconds
        elif f.kind == "mpc-gil":
            if not self._gil:
                self._gil = _gil_length(f.seconds)
            _BACKTRACK.match("a" * self._gil)
        else:
            time.sleep(f.seconds)
        return result

    def _base(self, obs: Observation) -> MPCResult:
        result = self.base.solve(obs)
        self.last_cost = float(getattr(self.base, "last_cost", 0.0))
        return result


@dataclass(frozen=True)
class SolverFault:
    """A picklable solver factory for the monitor's worker: ``base()`` misbehaving as
    ``kind`` on its calls number ``first..last`` (0 is the first call; the count goes on
    across a restart of the worker)."""

    base: Callable[[], Any]
    kind: str
    seconds: float = 0.0
    first: int = 0
    last: float = math.inf

    def __call__(self) -> _FaultySolver:
        return _FaultySolver(self.base(), self)


SOLVER_KINDS = {"mpc-slow": 0.45, "mpc-hang": 8.0, "mpc-gil": 0.45, "mpc-fail": None,
                "mpc-raise": None}  # fmt: skip
"""The solver fault kinds :func:`parse_solver` knows, with their default VALUE [s]."""


def parse_solver(spec: str, base: Callable[[], Any]) -> SolverFault:
    """A solver fault from ``KIND[=SECONDS][:FIRST[:LAST]]`` (calls) around ``base``.

    Raises ValueError naming the problem.
    """
    kind, value, first, last = _split(spec, tuple(SOLVER_KINDS))
    default = SOLVER_KINDS[kind]
    if value is not None and default is None:
        raise ValueError(f"fault {spec!r}: {kind} takes no VALUE")
    seconds = default if value is None else value
    if seconds is not None and seconds < 0.0:
        raise ValueError(f"fault {spec!r}: SECONDS must be >= 0")
    return SolverFault(base, kind, seconds or 0.0, first, last)
