"""The latest valid input frames, fed by a ``can.Notifier``: :class:`InputStore`.

One :class:`can_bridge.Codec` checks every received frame (CRC, alive counter with the
DBC's MaxDeltaCounter, length, range).  A refused frame is counted by
:class:`can_bridge.Reason` and dropped; an accepted ``LeadObject``, ``EgoState`` or
``AdvancedCommand`` is kept, with a sequence number per message, among the last
:data:`KEEP` of its kind, so the control loop takes every frame that is new since its
last period, in order (its freshness against the monitor's clock is judged there, where
"now" is known: :class:`can_bridge.Freshness`).  Nothing here ever raises into the
Notifier thread.

A ``LeadObject`` with ``Valid = 0`` says there is no object within the sensor range; it is
kept like any other (and counted in ``lead_invalid``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

import can

from safeacc.can_bridge import Codec, FrameError, Reason
from safeacc.monitor.logfmt import event

log = logging.getLogger("monitor.inputs")

INPUTS = ("LeadObject", "EgoState", "AdvancedCommand", "DriverInput")
"""The messages the monitor consumes; every other DBC message is ignored (counted)."""
KEEP = 16
"""Accepted frames kept per message (more than arrive in a period)."""


@dataclass(frozen=True)
class Frame:
    """One accepted input frame: its decoded signals and when it arrived."""

    signals: dict[str, float | int | str]
    """Decoded physical values (SI units) by signal name, without the CRC."""
    seq: int
    """1 for the first accepted frame of this message, +1 per accepted frame."""
    arrival: float
    """Receive timestamp [s, ``time.time()`` base]: the bus's own (kernel for socketcan,
    send time for virtual), or the local clock if the bus gives none."""


@dataclass(frozen=True)
class Snapshot:
    """The store at one instant, taken by the control loop at the start of a period."""

    frames: dict[str, tuple[Frame, ...]]
    """The kept frames of each input message, oldest first."""
    rejected: dict[Reason, int]
    """Refused frames since start, by reason."""
    rejected_total: int
    """Sum of ``rejected``."""
    lead_invalid: int
    """LeadObject frames with Valid = 0 since start."""
    ignored: int
    """Accepted frames of non-input messages (e.g. someone else's SpeedCommand)."""
    frames_seen: int
    """Every frame handed to the store since start, accepted or not."""
    lost: dict[str, int]
    """Frames the alive counters say were lost (accepted advances above 1), by message."""

    def latest(self, name: str) -> Frame | None:
        """The newest kept frame of ``name`` (None before the first)."""
        kept = self.frames.get(name, ())
        return kept[-1] if kept else None

    def since(self, name: str, seq: int) -> tuple[Frame, ...]:
        """The kept frames of ``name`` with a sequence number above ``seq``, oldest first."""
        return tuple(f for f in self.frames.get(name, ()) if f.seq > seq)


class InputStore(can.Listener):
    """Thread-safe latest-frame store; a ``can.Listener`` for a ``can.Notifier``.

    ``on_message_received`` decodes with its own :class:`can_bridge.Codec` and never
    raises; ``on_error`` (an exception in the bus's ``recv``) is logged and counted and
    keeps the Notifier thread alive.
    """

    def __init__(self, codec: Codec | None = None) -> None:
        self._codec = codec or Codec()
        self._names = {m.frame_id: m.name for m in self._codec.database.messages}
        self._cond = threading.Condition()
        self._kept: dict[str, deque[Frame]] = {name: deque(maxlen=KEEP) for name in INPUTS}
        self._seq: Counter[str] = Counter()
        self._rejected: Counter[Reason] = Counter()
        self._lead_invalid = 0
        self._ignored = 0
        self._frames_seen = 0
        self.bus_errors = 0
        """Exceptions raised by the bus inside the Notifier (counted, logged)."""

    def on_message_received(self, msg: can.Message) -> None:
        """Decode ``msg`` and keep it if it is a valid input; count it otherwise."""
        try:
            arrival = _arrival(msg)
            signals = self._codec.decode(msg)
        except FrameError as exc:
            self._reject(exc.reason)
            if log.isEnabledFor(logging.DEBUG):  # a flood of bad frames must stay cheap
                log.debug(event("frame_rejected", reason=exc.reason.value, detail=str(exc)))
            return
        except Exception as exc:  # the codec promises FrameError only; never kill the thread
            self._reject(Reason.MALFORMED)
            log.error(event("frame_decode_crash", error=repr(exc)))
            return
        name = self._names[msg.arbitration_id]
        with self._cond:
            self._frames_seen += 1
            if name not in INPUTS:
                self._ignored += 1
            else:
                if name == "LeadObject" and int(signals["Valid"]) != 1:
                    self._lead_invalid += 1
                self._seq[name] += 1
                self._kept[name].append(Frame(dict(signals), self._seq[name], arrival))
            self._cond.notify_all()

    def _reject(self, reason: Reason) -> None:
        with self._cond:
            self._rejected[reason] += 1
            self._frames_seen += 1
            self._cond.notify_all()

    def refuse(self, reason: Reason) -> None:
        """Count a frame the control loop refused after the store kept it (not fresh)."""
        with self._cond:
            self._rejected[reason] += 1

    @property
    def rejected_total(self) -> int:
        """Refused frames since start (the codec's and the loop's)."""
        with self._cond:
            return sum(self._rejected.values())

    def on_error(self, exc: Exception) -> None:
        """An exception in the bus's ``recv``: count and log it; the Notifier continues."""
        with self._cond:
            self.bus_errors += 1
        log.error(event("bus_receive_error", error=repr(exc)))

    def snapshot(self) -> Snapshot:
        """The current state of the store (a consistent copy)."""
        with self._cond:
            return Snapshot(
                frames={name: tuple(kept) for name, kept in self._kept.items()},
                rejected=dict(self._rejected),
                rejected_total=sum(self._rejected.values()),
                lead_invalid=self._lead_invalid,
                ignored=self._ignored,
                frames_seen=self._frames_seen,
                lost=self._codec.lost(),
            )

    def wait_frames(self, count: int, timeout: float) -> bool:
        """Block until ``count`` frames have been handed to the store, or ``timeout`` [s].

        Returns False on timeout (the caller runs the period with what it has).
        """
        with self._cond:
            return self._cond.wait_for(lambda: self._frames_seen >= count, timeout)


def _arrival(msg: can.Message) -> float:
    """The frame's receive timestamp [s, ``time.time()`` base], or now if it has none.

    A missing, non-numeric, non-finite or non-positive timestamp (a bus or a test that
    builds messages by hand) falls back to the local clock instead of raising.
    """
    stamp = getattr(msg, "timestamp", None)
    if (
        isinstance(stamp, int | float)
        and not isinstance(stamp, bool)
        and math.isfinite(stamp)
        and stamp > 0.0
    ):
        return float(stamp)
    return time.time()
