"""The monitor's receiver: every check of an input frame, and state that moves only on
accepted frames.

:meth:`Receiver.accept` takes one frame and the receiver's clock "now" (the tick instant
on the frames' time base) and either returns it accepted or raises :class:`FrameError`;
it never changes its state for a refused frame, whatever its counter, stamp or payload
(but for the pending sequence of an ``UNCONFIRMED`` one, below), so no junk, stray or
replayed frame can make the genuine stream look stale.  In order:

1. :meth:`Codec.check`: frame kind, id, length, the E2E CRC (over the freshness epoch
   too, so a frame replayed a whole wrap of SampleTime later fails it), finite values
   inside the DBC ranges;
2. ``FROM_FUTURE``: a SampleTime later than ``now + clock_error``;
3. the alive counter against the last *accepted* frame of the id: an advance of
   1..MaxDeltaCounter (``COUNTER_REPEATED``, ``COUNTER_SKIPPED``);
4. ``NOT_FRESH``: a SampleTime instant not later than that of the last accepted frame of
   the message (even after a resynchronisation: the freshness value never repeats);
5. under the SecOC profile (an :class:`safeacc.can_bridge.secoc.Authenticator`), a MAC
   frame of this period that verifies (``AUTH_FAILED``); MAC frames themselves are
   taken by :meth:`Receiver.accept` too and kept until their frame comes (at most
   :data:`MACS_KEPT` per message).

Then, and only then, the counter, the freshness reference and the time of acceptance
move.  A frame refused at step 3, 4 or 5 that is not a bit-identical repeat of the last
accepted one, while the stream is alive (within ``resync`` of its last accepted frame),
is marked ``foreign`` on the error: a second sender on the id (the caller counts it).

**Resynchronisation** (AUTOSAR E2E's SyncCounter: a new sequence is confirmed before it
is trusted).  After a counter discontinuity (no frame of the id accepted for ``resync``
seconds: a sender that restarted, a stream that was lost; or frames of the id dropped by
the monitor's own queue just before this one, ``after_drop``: a sender catching up after
a stall, or a flood on the id) no frame is trusted by itself.  The frames that pass
steps 1, 2, 4 and 5 form a *pending sequence*; step 3 becomes: a frame that continues it
(the next counter, a later sample instant, no drop before it) extends it, any other
starts a new one; either way it is refused ``UNCONFIRMED`` (its values are not used)
until the sequence has come at :data:`SYNC_PERIODS` distinct receive instants (the
monitor's periods, one check per period as E2E's state machine).  The frame that
completes it is accepted, and the counter reference moves there.  A burst cannot confirm
itself (its frames share one period), and a drop restarts the sequence, so a flood that
overflows the queue every period never resynchronises the receiver, whatever its
counters.  While a pending sequence is alive (a frame within ``resync``), a frame that
starts another (not after a drop) is ``foreign``: two interleaved sequences are two
senders.  A refused frame (any reason but ``UNCONFIRMED``) changes the pending sequence
no more than the rest.  The first frame of an id ever seen is accepted with any counter
unless it came after a drop: there is no stream yet to be discontinuous from.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import can

from .codec import COUNTER_MODULO, Codec, check_sequence
from .errors import FrameError, Reason
from .secoc import Authenticator
from .timebase import SAMPLE_TIME_SIGNAL

MACS_KEPT = 16
"""MAC frames kept per authenticated message until their frame comes."""
SYNC_PERIODS = 2
"""Distinct receive instants (periods) at which a new counter sequence must come, with
consecutive counters, before its frame is accepted (module docstring)."""


@dataclass(frozen=True)
class Accepted:
    """An accepted frame."""

    name: str
    """The DBC message."""
    signals: dict[str, float | int | str]
    """Decoded physical values (SI units), ``Counter`` included."""
    instant: float | None
    """[s]: the sample instant (start of its millisecond) of a stamped message, else None."""
    lost: int
    """Frames the alive counter says were lost just before this one."""


@dataclass(frozen=True)
class _State:
    counter: int
    at: float  # [s] receiver clock at acceptance
    data: bytes


@dataclass(frozen=True)
class _Pending:
    """A counter sequence after a discontinuity, not yet confirmed: its newest frame."""

    counter: int
    at: float  # [s] receiver clock when its newest frame came
    instant: float | None  # [s] that frame's sample instant
    data: bytes
    periods: int  # distinct receive instants at which the sequence came


class Receiver:
    """Per-message acceptance state of the monitor's inputs (module docstring).

    Args:
        codec: the codec whose database and checks are used (its own counter state is not).
        clock_error: [s] how far ahead of the receiver's clock a sender's may be.
        resync: [s] after this long without an accepted frame of an id, a new counter
            sequence is confirmed and taken (module docstring).
        authenticator: the SecOC profile's, or None (E2E only).

    Not thread-safe: one thread (the monitor's loop) calls it.
    """

    def __init__(
        self,
        codec: Codec,
        clock_error: float,
        resync: float,
        authenticator: Authenticator | None = None,
    ) -> None:
        # Stores its arguments as FrameError.__init__ does, alike in shape only.
        self._codec = codec
        self.clock_error = clock_error
        self.resync = resync
        self._auth = authenticator
        self._state: dict[str, _State] = {}
        self._fresh: dict[str, float] = {}
        self._pending: dict[str, _Pending] = {}
        self._macs: dict[str, deque[bytes]] = {}
        self.lost: dict[str, int] = {}
        """Frames reported lost by accepted counter advances above 1, by message."""

    @property
    def authenticated(self) -> frozenset[str]:
        """The messages that must carry a MAC (empty without the SecOC profile)."""
        return self._auth.messages if self._auth is not None else frozenset()

    def accept(self, msg: can.Message, now: float, after_drop: bool = False) -> Accepted:
        """Accept ``msg`` at the receiver's clock ``now`` [s], or raise FrameError (and
        change nothing but, for ``UNCONFIRMED``, the pending sequence).  ``after_drop``:
        the caller dropped frames of this id just before ``msg``, a counter discontinuity
        (module docstring)."""
        checked = self._codec.check(msg, now)
        name = checked.name
        target = self._codec.mac_for(name)
        if target is not None:
            if target in self.authenticated:
                self._macs.setdefault(target, deque(maxlen=MACS_KEPT)).append(checked.data)
            return Accepted(name, checked.signals, None, 0)
        at = checked.instant
        if at is not None and at > now + self.clock_error:
            raise FrameError(
                Reason.FROM_FUTURE,
                name,
                f"SampleTime {checked.signals[SAMPLE_TIME_SIGNAL]} ms is "
                f"{1000.0 * (at - now):.1f} ms ahead of the receiver's clock (clock error "
                f"allowed: {1000.0 * self.clock_error:.1f} ms)",
                signal=SAMPLE_TIME_SIGNAL,
                arbitration_id=msg.arbitration_id,
            )
        assert checked.counter is not None
        state = self._state.get(name)
        pending = self._pending.get(name)
        syncing = after_drop or pending is not None
        syncing |= state is not None and now - state.at > self.resync
        # the live stream the frame is judged against (foreign: a second sender's)
        last: _State | _Pending | None = pending if syncing else state
        live = last is not None and now - last.at <= self.resync and not after_drop
        try:
            delta = 1
            if syncing and live and pending is not None and checked.data == pending.data:
                raise FrameError(
                    Reason.COUNTER_REPEATED,
                    name,
                    f"alive counter {checked.counter} repeated (the pending sequence's)",
                    arbitration_id=msg.arbitration_id,
                )
            if not syncing:
                delta = check_sequence(
                    name,
                    msg.arbitration_id,
                    self._codec.max_delta(name),
                    state.counter if state is not None else None,
                    checked.counter,
                )
            fresh = self._fresh.get(name)
            if at is not None and fresh is not None and at <= fresh:
                raise FrameError(
                    Reason.NOT_FRESH,
                    name,
                    f"SampleTime {checked.signals[SAMPLE_TIME_SIGNAL]} ms "
                    f"({at - fresh:+.4f} s from the last accepted frame) is not newer "
                    "(replayed, repeated or reordered)",
                    signal=SAMPLE_TIME_SIGNAL,
                    arbitration_id=msg.arbitration_id,
                )
            mac = None
            if name in self.authenticated:
                assert self._auth is not None
                kept = self._macs.get(name, deque())
                mac = self._auth.verify(
                    name, checked.data, float(checked.signals[SAMPLE_TIME_SIGNAL]), now,
                    list(kept),
                )  # fmt: skip
        except FrameError as exc:
            exc.foreign = live and last is not None and checked.data != last.data
            raise
        if syncing:
            continues = (
                live
                and pending is not None
                and (checked.counter - pending.counter) % COUNTER_MODULO == 1
                and (at is None or pending.instant is None or at > pending.instant)
            )
            periods = 1
            if continues:
                assert pending is not None
                periods = pending.periods + (1 if now > pending.at else 0)
            if periods < SYNC_PERIODS:
                self._pending[name] = _Pending(checked.counter, now, at, checked.data, periods)
                unconfirmed = FrameError(
                    Reason.UNCONFIRMED,
                    name,
                    f"alive counter {checked.counter} after a discontinuity: its sequence "
                    f"has come in {periods} of the {SYNC_PERIODS} periods that confirm it",
                    arbitration_id=msg.arbitration_id,
                )
                unconfirmed.foreign = live and not continues
                raise unconfirmed
            del self._pending[name]
        # accepted: now, and only now, the state moves
        if mac is not None:
            self._macs[name].remove(mac)
        self._state[name] = _State(checked.counter, now, checked.data)
        if at is not None:
            self._fresh[name] = at
        lost = delta - 1
        if lost:
            self.lost[name] = self.lost.get(name, 0) + lost
        return Accepted(name, checked.signals, at, lost)

    def reference(self, name: str) -> tuple[int, float, float | None] | None:
        """(last accepted counter, receiver time of its acceptance [s], its sample instant
        [s] or None) of ``name``; None before the first accepted frame."""
        state = self._state.get(name)
        if state is None:
            return None
        return state.counter, state.at, self._fresh.get(name)

    def pending(self, name: str) -> tuple[int, float, int] | None:
        """(newest counter, receiver time of its frame [s], periods it has come in) of the
        pending sequence of ``name`` (module docstring), or None when there is none."""
        p = self._pending.get(name)
        return None if p is None else (p.counter, p.at, p.periods)
