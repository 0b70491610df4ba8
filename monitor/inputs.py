"""The frames received since the last period, fed by a ``can.Notifier``: :class:`InputStore`.

The Notifier thread does only what needs neither state nor a clock, so that it stays
cheap under a flood: a frame that is not a classic 11-bit data frame (``MALFORMED``) or
whose id the DBC does not know (``UNKNOWN_ID``) is counted and dropped; a frame of a DBC
message the monitor does not consume is counted (``ignored``); a frame of an input id
(:data:`INPUTS`, with their SecOC MAC messages) is queued, at most :data:`KEEP` per id
(more in one period is a flood on the id itself, or a sender catching up after a stall:
the oldest is dropped and counted, ``QUEUE_FULL``, and the first frame kept after a drop
is marked :attr:`Received.after_drop`: the receiver reads the counter jump the store
itself made as a discontinuity, not as a second sender, and trusts no frame after it
until the sequence is confirmed in a later period).  The control loop takes the queues at
the start of each period (:meth:`InputStore.take`), so it reads a bounded number of
frames per period, and judges them there, where "now" is known
(:class:`safeacc.can_bridge.receiver.Receiver`: CRC, counter, freshness, MAC).  Nothing
here ever raises into the Notifier thread.

The bus itself is told to pass only the input ids (:func:`can_filters`, python-can's
``can_filters``: the kernel drops every other id on SocketCAN), so a flood on other ids
costs the monitor nothing but the kernel's filter.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import can

from safeacc.can_bridge import Reason, database
from safeacc.can_bridge.dbc import authenticates
from safeacc.monitor.logfmt import event

log = logging.getLogger("monitor.inputs")

INPUTS = ("LeadObject", "LeadCamera", "EgoState", "AdvancedCommand", "DriverInput")
"""The messages the monitor consumes; every other DBC message is ignored (counted)."""
KEEP = 16
"""Frames queued per input id between two periods (a period brings one)."""


def input_ids() -> dict[int, str]:
    """The ids the monitor reads: :data:`INPUTS` and their SecOC MAC messages, by id."""
    ids = {}
    for m in database().messages:
        if m.name in INPUTS or authenticates(m) in INPUTS:
            ids[m.frame_id] = m.name
    return ids


def exact_filters(ids: Iterable[int]) -> list[dict[str, int | bool]]:
    """python-can ``can_filters`` that pass exactly ``ids`` (standard frames)."""
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(set(ids))]


def can_filters(watched: Sequence[str] = ()) -> list[dict[str, int | bool]]:
    """python-can ``can_filters`` that pass exactly the input ids and the ``watched``
    messages (standard frames)."""
    watched_ids = {database().get_message_by_name(n).frame_id for n in watched}
    return exact_filters(set(input_ids()) | watched_ids)


@dataclass(frozen=True)
class Watched:
    """A queued frame of a watched message (another node's output, e.g. the primary
    monitor's SpeedCommand for a standby): the frame and its arrival [s]."""

    msg: can.Message
    arrival: float


@dataclass(frozen=True)
class Frame:
    """One accepted input frame (:class:`safeacc.can_bridge.receiver.Receiver`): its decoded
    signals and when it arrived."""

    signals: dict[str, float | int | str]
    """Decoded physical values (SI units) by signal name, without the CRC."""
    arrival: float
    """Receive timestamp [s, ``time.time()`` base]: the bus's own (kernel for socketcan,
    send time for virtual), or the local clock if the bus gives none."""


@dataclass(frozen=True)
class Received:
    """A queued frame of an input id: the message name, the frame, its arrival [s]."""

    name: str
    msg: can.Message
    arrival: float
    after_drop: bool = False
    """The store dropped older frames of this id just before this one (``QUEUE_FULL``):
    a counter discontinuity, after which the receiver confirms the sequence again."""


@dataclass(frozen=True)
class Snapshot:
    """The store's counters at one instant."""

    rejected: dict[Reason, int]
    """Refused frames since start, by reason (the store's and the loop's)."""
    rejected_total: int
    """Sum of ``rejected``."""
    ignored: int
    """Frames of DBC messages the monitor does not consume (e.g. someone's SpeedCommand)."""
    frames_seen: int
    """Every frame handed to the store since start."""


class InputStore(can.Listener):
    """Thread-safe queues of the input ids; a ``can.Listener`` for a ``can.Notifier``.

    ``on_message_received`` never raises; ``on_error`` (an exception in the bus's
    ``recv``) is logged and counted and keeps the Notifier thread alive.
    """

    def __init__(self, watched: Sequence[str] = ()) -> None:
        self._known = {m.frame_id: m.name for m in database().messages}
        self._inputs = input_ids()
        # Watched messages: queued apart, not counted in frames_seen (lock-step's barrier
        # counts the simulator's frames and, for a follower, the watched ones apart), at
        # most KEEP (the oldest dropped and counted).
        self._watched_ids = {database().get_message_by_name(n).frame_id for n in watched}
        self._watched: deque[Watched] = deque()
        self._watched_seen = 0
        self.watched_dropped = 0
        """Watched frames dropped unread (more than :data:`KEEP` between two periods)."""
        self._cond = threading.Condition()
        # MAC messages first, so that a frame's MAC is known when the frame is judged
        self._take_order = sorted(self._inputs, key=lambda i: (self._inputs[i] in INPUTS, i))
        self._queues: dict[int, deque[Received]] = {i: deque() for i in self._inputs}
        self._dropped: set[int] = set()  # ids with a QUEUE_FULL drop since the last take
        self._rejected: Counter[Reason] = Counter()
        self._ignored = 0
        self._frames_seen = 0
        self.bus_errors = 0
        """Exceptions raised by the bus inside the Notifier (counted, logged)."""

    def on_message_received(self, msg: can.Message) -> None:
        """Queue ``msg`` if it is of an input id; count it otherwise."""
        try:
            frame_id = msg.arbitration_id
            plain = not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
                         or msg.is_fd)  # fmt: skip
            name = self._inputs.get(frame_id) if plain else None
            with self._cond:
                if plain and frame_id in self._watched_ids:
                    if len(self._watched) >= KEEP:
                        self._watched.popleft()
                        self.watched_dropped += 1
                    self._watched.append(Watched(msg, _arrival(msg)))
                    self._watched_seen += 1
                    self._cond.notify_all()
                    return
                self._frames_seen += 1
                if name is not None:
                    queue = self._queues[frame_id]
                    if len(queue) >= KEEP:
                        queue.popleft()
                        self._rejected[Reason.QUEUE_FULL] += 1
                        self._dropped.add(frame_id)
                    queue.append(Received(name, msg, _arrival(msg)))
                elif not plain:
                    self._rejected[Reason.MALFORMED] += 1
                elif frame_id in self._known:
                    self._ignored += 1
                else:
                    self._rejected[Reason.UNKNOWN_ID] += 1
                self._cond.notify_all()
        except Exception as exc:  # never kill the Notifier thread
            log.error(event("frame_store_crash", error=repr(exc)))

    def take(self) -> list[Received]:
        """The queued frames (at most :data:`KEEP` per input id), oldest first by arrival
        within each id, MAC messages first; the queues are emptied.  The oldest frame of
        an id whose older frames were dropped is marked ``after_drop``."""
        with self._cond:
            taken: list[Received] = []
            for frame_id in self._take_order:
                queue = self._queues[frame_id]
                if queue and frame_id in self._dropped:
                    queue[0] = dataclasses.replace(queue[0], after_drop=True)
                taken.extend(queue)
                queue.clear()
            self._dropped.clear()
            return taken

    def take_watched(self) -> list[Watched]:
        """The queued frames of the watched messages, oldest first; the queue is emptied."""
        with self._cond:
            taken = list(self._watched)
            self._watched.clear()
            return taken

    def refuse(self, reason: Reason) -> None:
        """Count a frame the control loop refused."""
        with self._cond:
            self._rejected[reason] += 1

    @property
    def rejected_total(self) -> int:
        """Refused frames since start (the store's and the loop's)."""
        with self._cond:
            return sum(self._rejected.values())

    def on_error(self, exc: Exception) -> None:
        """An exception in the bus's ``recv``: count and log it; the Notifier continues."""
        with self._cond:
            self.bus_errors += 1
        log.error(event("bus_receive_error", error=repr(exc)))

    def snapshot(self) -> Snapshot:
        """The current counters (a consistent copy)."""
        with self._cond:
            return Snapshot(
                rejected=dict(self._rejected),
                rejected_total=sum(self._rejected.values()),
                ignored=self._ignored,
                frames_seen=self._frames_seen,
            )

    def wait_frames(self, count: int, timeout: float, watched: int | None = None) -> bool:
        """Block until ``count`` frames of the other ids and ``watched`` of the watched
        messages (None: any number) have been handed to the store, or ``timeout`` [s].

        Returns False on timeout (the caller runs the period with what it has).
        """
        least = 0 if watched is None else watched
        with self._cond:
            return self._cond.wait_for(
                lambda: self._frames_seen >= count and self._watched_seen >= least, timeout
            )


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
