"""E2E-protected encoding and decoding of safeacc frames, driven entirely by the DBC.

Protection (AUTOSAR E2E Profile 2, see the top comment of ``safeacc.dbc``):

* byte 0, signal ``CRC``: CRC-8/AUTOSAR (poly 0x2F) over bytes 1..7 followed by the message's
  data ID (DBC attribute ``E2EDataID``), computed with ``cantools.autosar``;
* low nibble of byte 1, signal ``Counter``: alive counter 0..15, +1 per frame, wraps to 0;
  a receiver accepts an advance of 1 up to the message's MaxDeltaCounter (DBC attribute
  ``E2EMaxDeltaCounter``: frames lost in between are counted, not fatal).

* messages with a ``SampleTime`` signal (LeadObject, EgoState): the CRC also covers the
  freshness epoch (:func:`safeacc.can_bridge.timebase.epoch`: how often SampleTime has
  wrapped on the time base), appended after the data ID as its shortest little-endian
  byte string (none for epoch 0: in the first 65.536 s of the time base the CRC is plain
  Profile 2).  The frame carries only the 16-bit stamp; the receiver takes the epoch of
  the instant with that stamp nearest to its clock, so a frame replayed a whole wrap
  later fails its CRC (255 times in 256) instead of reading as current;
* SecOC MAC messages (DBC attribute ``SecOCAuthenticates``, :mod:`safeacc.can_bridge.secoc`)
  carry no E2E protection of their own: their MAC is the protection.

:meth:`Codec.check` does every check that needs no state; :meth:`Codec.decode` adds the
alive-counter supervision of one end of a link: the next counter to send per message and
the last accepted counter per received id (the monitor's receiver,
:class:`safeacc.can_bridge.receiver.Receiver`, has its own).  Scaling, ranges, ids,
lengths and data IDs all come from the database; the codec only adds the checks cantools
does not do (CRC, counter sequence, frame kind, range check on decode).
"""

from __future__ import annotations

import math
import numbers
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from decimal import Decimal

import can
from cantools.database import DecodeError
from cantools.database.can import Database, Message, Signal
from cantools.database.namedsignalvalue import NamedSignalValue
from crccheck.crc import Crc8Autosar

from .dbc import (
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    authenticates,
    data_id,
    database,
    max_delta_counter,
)
from .errors import FrameError, Reason
from .timebase import SAMPLE_TIME_SIGNAL, epoch_of, instant

COUNTER_MODULO = 16
"""The alive counter is 4 bits: it counts 0..15 and wraps."""
FRAME_LENGTH = 8
"""Every safeacc frame is a classic CAN data frame of 8 bytes."""
_MAX_STANDARD_ID = 0x7FF

Value = float | int | str
"""A physical signal value: SI float, int (flags, counts), or a choice name (``Mode``)."""


@dataclass(frozen=True)
class _SignalSpec:
    signal: Signal
    decimals: int | None  # round decoded floats to this many decimals (the DBC resolution)
    as_name: bool  # decode to the choice name (multi-bit enumerations), else to the number


@dataclass(frozen=True)
class _MessageSpec:
    message: Message
    data_id: int
    max_delta: int  # E2E Profile 2 MaxDeltaCounter
    signals: tuple[_SignalSpec, ...]  # payload signals: all but CRC and Counter
    names: frozenset[str]
    defaults: dict[str, int | float]  # signals with a GenSigStartValue: omitted, they take it
    stamped: bool  # has SampleTime: the CRC covers the freshness epoch
    mac_for: str | None  # a SecOC MAC message: the message it authenticates (no E2E)


@dataclass(frozen=True)
class Checked:
    """A frame that passed every check that needs no state (:meth:`Codec.check`)."""

    name: str
    """The DBC message."""
    counter: int | None
    """The E2E alive counter (None for a SecOC MAC message)."""
    signals: dict[str, Value]
    """Decoded physical values (``Counter`` included, ``CRC`` not)."""
    instant: float | None
    """[s]: stamped messages, the instant of SampleTime nearest to the ``now`` the CRC
    was checked at (:func:`safeacc.can_bridge.timebase.instant`); else None."""
    data: bytes
    """The 8 data bytes."""


def crc(data: bytes | bytearray, data_id: int, freshness_epoch: int = 0) -> int:
    """The CRC byte of a frame: CRC-8/AUTOSAR over bytes 1..7, the data ID and the epoch's
    shortest little-endian byte string (module docstring)."""
    tail = freshness_epoch.to_bytes((freshness_epoch.bit_length() + 7) // 8, "little")
    return int(Crc8Autosar.calc(bytes(data[1:8]) + bytes([data_id]) + tail))


def _decimals(x: float) -> int:
    """Decimal places of a DBC factor/offset as written (0.01 -> 2, 1 -> 0)."""
    exponent = Decimal(repr(float(x))).normalize().as_tuple().exponent
    return max(0, -int(exponent))


def _check_e2e_signal(message: Message, name: str, start: int, length: int) -> None:
    try:
        signal = message.get_signal_by_name(name)
    except KeyError:
        raise ValueError(f"message {message.name!r} has no {name!r} signal") from None
    if (signal.start, signal.length, signal.byte_order, signal.is_signed) != (
        start,
        length,
        "little_endian",
        False,
    ):
        raise ValueError(
            f"message {message.name!r}: {name!r} must be {start}|{length}@1+ (E2E Profile 2)"
        )


def _signal_spec(message: Message, signal: Signal) -> _SignalSpec:
    where = f"{message.name}.{signal.name}"
    if signal.minimum is None or signal.maximum is None:
        raise ValueError(f"{where}: the DBC gives no [min|max] range")
    if signal.is_float:
        return _SignalSpec(signal, None, False)
    if signal.is_signed:
        raw_lo, raw_hi = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        raw_lo, raw_hi = 0, (1 << signal.length) - 1
    for bound in (signal.minimum, signal.maximum):
        raw = (bound - signal.offset) / signal.scale
        if abs(raw - round(raw)) > 1e-6 or not raw_lo <= round(raw) <= raw_hi:
            raise ValueError(f"{where}: bound {bound} is not a raw value that fits the signal")
    exact = all(float(x).is_integer() for x in (signal.scale, signal.offset))
    decimals = None if exact else max(_decimals(signal.scale), _decimals(signal.offset))
    return _SignalSpec(signal, decimals, bool(signal.choices) and signal.length > 1)


def _message_spec(message: Message) -> _MessageSpec:
    """Check that a DBC message follows the safeacc frame layout; raise ValueError if not."""
    if message.is_extended_frame or message.is_fd or message.frame_id > _MAX_STANDARD_ID:
        raise ValueError(f"message {message.name!r} is not a classic 11-bit CAN frame")
    if message.length != FRAME_LENGTH:
        raise ValueError(f"message {message.name!r} has length {message.length}, not 8")
    if message.is_multiplexed() or message.is_container:
        raise ValueError(f"message {message.name!r}: multiplexed/container frames unsupported")
    mac_for = authenticates(message)
    if mac_for is None:
        _check_e2e_signal(message, CRC_SIGNAL, 0, 8)
        _check_e2e_signal(message, COUNTER_SIGNAL, 8, 4)
    signals = tuple(
        _signal_spec(message, s)
        for s in message.signals
        if s.name not in (CRC_SIGNAL, COUNTER_SIGNAL)
    )
    names = frozenset(s.signal.name for s in signals)
    defaults = {s.signal.name: s.signal.initial for s in signals if s.signal.initial is not None}
    return _MessageSpec(
        message,
        data_id(message) if mac_for is None else 0,
        max_delta_counter(message),
        signals,
        names,
        defaults,
        SAMPLE_TIME_SIGNAL in names,
        mac_for,
    )


class Codec:
    """Encode/decode safeacc frames with E2E Profile 2 protection and counter supervision.

    One Codec per end of a link: it remembers the next alive counter to send per message and
    the last accepted counter per received id. All methods are thread-safe (a lock guards the
    counter state), so one Codec may encode on the control thread and decode in a
    ``can.Notifier`` thread.

    Args:
        db: the database to use; default the shipped ``safeacc.dbc`` (:func:`database`).

    Raises:
        ValueError: a message of ``db`` does not follow the safeacc layout (8-byte classic
            frame, ``CRC`` at 0|8, ``Counter`` at 8|4, an ``E2EDataID`` attribute, every
            signal with a [min|max] that fits its bits).
    """

    def __init__(self, db: Database | None = None) -> None:
        self._db = database() if db is None else db
        specs = [_message_spec(m) for m in self._db.messages]
        self._by_name: dict[str, _MessageSpec] = {s.message.name: s for s in specs}
        self._by_id: dict[int, _MessageSpec] = {s.message.frame_id: s for s in specs}
        self._next_tx: dict[int, int] = {}
        self._last_rx: dict[int, int] = {}
        self._lost: dict[str, int] = {}
        self._lock = threading.Lock()

    @property
    def database(self) -> Database:
        """The cantools database this codec encodes and decodes with."""
        return self._db

    def _spec(self, message_name: str) -> _MessageSpec:
        try:
            return self._by_name[message_name]
        except (KeyError, TypeError):
            known = ", ".join(sorted(self._by_name))
            raise ValueError(f"unknown message {message_name!r} (known: {known})") from None

    def reset(self, message_name: str | None = None) -> None:
        """Forget the counter state (sent and received) of one message, or of all (``None``).

        After a reset the next encoded frame carries counter 0 and the next received frame is
        accepted with any counter (as after start-up or a timeout).

        Raises:
            ValueError: unknown message name.
        """
        with self._lock:
            if message_name is None:
                self._next_tx.clear()
                self._last_rx.clear()
            else:
                frame_id = self._spec(message_name).message.frame_id
                self._next_tx.pop(frame_id, None)
                self._last_rx.pop(frame_id, None)

    def continue_after(self, message_name: str, counter: int) -> None:
        """Send ``message_name``'s next frame with counter ``counter`` + 1 (mod 16): a
        sender that takes over another's stream continues its alive counter, so a
        receiver sees one sequence (a hot standby, :mod:`safeacc.monitor.standby`).

        Raises:
            ValueError: unknown message name, or a counter outside 0..15.
        """
        if not 0 <= counter < COUNTER_MODULO:
            raise ValueError(f"{message_name}: counter must be in 0..15, got {counter!r}")
        frame_id = self._spec(message_name).message.frame_id
        with self._lock:
            self._next_tx[frame_id] = (counter + 1) % COUNTER_MODULO

    def lost(self) -> dict[str, int]:
        """Frames reported lost by accepted counter advances above 1, by message (a copy)."""
        with self._lock:
            return dict(self._lost)

    # ------------------------------------------------------------------ encode

    def encode(
        self, message_name: str, signals: Mapping[str, Value], sampled: float | None = None
    ) -> can.Message:
        """Build the next protected frame of ``message_name`` from physical signal values.

        Args:
            message_name: a DBC message name, e.g. ``"SpeedCommand"``.
            signals: every signal of the message except ``CRC`` and ``Counter`` (a signal
                with a ``GenSigStartValue`` in the DBC may be omitted: it takes that value,
                e.g. LeadObject's ``TrackId`` 0), in DBC units
                (SI: m, m/s, m/s^2). Numbers are quantised to the DBC resolution (round to
                nearest). Choice signals also take the choice name (``Mode="SAFE"``); flags
                take 0/1 or bool.
            sampled: [s] messages with ``SampleTime``: the sample instant on the time base;
                its epoch goes into the CRC (module docstring).  None: the instant with the
                given SampleTime in the first wrap of the time base (epoch 0).

        Returns:
            A classic 11-bit, 8-byte ``can.Message`` with the next alive counter of this
            message (0, 1, ..., 15, 0, ...) and the E2E Profile 2 CRC in byte 0. A refused
            encode does not consume a counter value.

        Raises:
            ValueError: unknown message name, ``CRC``/``Counter`` given, a missing or unknown
                signal name, an unknown choice name, or a string for a numeric signal.
            TypeError: a value that is neither a real number nor a string.
            FrameError: ``NOT_FINITE`` (NaN/inf) or ``OUT_OF_RANGE`` (outside the DBC
                [min, max], or not a defined choice); ``error.signal`` names the signal.
        """
        spec = self._spec(message_name)
        if spec.mac_for is not None:
            raise ValueError(
                f"{message_name} is a SecOC MAC message: build it with can_bridge.secoc"
            )
        given = set(signals)
        reserved = given & {CRC_SIGNAL, COUNTER_SIGNAL}
        if reserved:
            raise ValueError(
                f"{message_name}: {sorted(reserved)} are filled in by the codec, do not pass them"
            )
        unknown, missing = given - spec.names, spec.names - given - spec.defaults.keys()
        if unknown or missing:
            raise ValueError(
                f"{message_name}: unknown signals {sorted(unknown)}, missing {sorted(missing)}"
            )
        values: dict[str, int | float] = {
            s.signal.name: self._encode_value(
                spec, s.signal, signals.get(s.signal.name, spec.defaults.get(s.signal.name))
            )
            for s in spec.signals
        }
        frame_id = spec.message.frame_id
        with self._lock:
            counter = self._next_tx.get(frame_id, 0)
            self._next_tx[frame_id] = (counter + 1) % COUNTER_MODULO
        data = bytearray(spec.message.encode({CRC_SIGNAL: 0, COUNTER_SIGNAL: counter, **values}))
        freshness = 0
        if spec.stamped and sampled is not None:
            freshness = epoch_of(float(values[SAMPLE_TIME_SIGNAL]), sampled)
        data[0] = crc(data, spec.data_id, freshness)
        return can.Message(
            arbitration_id=frame_id,
            is_extended_id=False,
            is_fd=False,
            dlc=FRAME_LENGTH,
            data=bytes(data),
            check=True,
        )

    @staticmethod
    def _encode_value(spec: _MessageSpec, signal: Signal, value: object) -> int | float:
        name = spec.message.name
        number: int | float
        if isinstance(value, NamedSignalValue):
            number = value.value
        elif isinstance(value, str):
            if not signal.choices:
                raise ValueError(f"{name}.{signal.name}: expected a number, got {value!r}")
            try:
                number = signal.conversion.choice_to_number(value)
            except KeyError:
                choices = ", ".join(str(c) for c in signal.choices.values())
                raise ValueError(
                    f"{name}.{signal.name}: unknown choice {value!r} (one of {choices})"
                ) from None
        elif isinstance(value, numbers.Integral):
            number = int(value)
        elif isinstance(value, numbers.Real):
            number = float(value)
        else:
            raise TypeError(f"{name}.{signal.name}: expected a number, got {type(value).__name__}")
        _check_value(spec, signal, number, arbitration_id=None)
        return number

    # ------------------------------------------------------------------ decode

    def check(self, msg: can.Message, now: float | None = None) -> Checked:
        """Every check of one received frame that needs no receiver state.

        In order: classic 11-bit data frame (else ``MALFORMED``), known id
        (``UNKNOWN_ID``), DLC and payload length 8 (``WRONG_LENGTH``), E2E CRC
        (``CRC_MISMATCH``; for messages with ``SampleTime`` it covers the epoch of the
        stamp's instant nearest to ``now`` [s], epoch 0 when ``now`` is None), then every
        value finite (``NOT_FINITE``) and inside the DBC [min, max] / a defined choice
        (``OUT_OF_RANGE``).  Nothing is remembered.

        Raises:
            FrameError: the frame is refused; ``error.reason`` says why. Nothing else is
                raised for any ``can.Message``.
        """
        frame_id = msg.arbitration_id
        if (
            msg.is_extended_id
            or msg.is_remote_frame
            or msg.is_error_frame
            or msg.is_fd
            or not 0 <= frame_id <= _MAX_STANDARD_ID
        ):
            kinds = [
                kind
                for kind, flag in (
                    ("extended id", msg.is_extended_id),
                    ("remote", msg.is_remote_frame),
                    ("error", msg.is_error_frame),
                    ("CAN FD", msg.is_fd),
                )
                if flag
            ]
            what = f"{'/'.join(kinds)} frame" if kinds else "standard id above 0x7FF"
            raise FrameError(
                Reason.MALFORMED,
                None,
                f"{what}, expected a classic 11-bit data frame",
                arbitration_id=frame_id,
            )
        spec = self._by_id.get(frame_id)
        if spec is None:
            raise FrameError(
                Reason.UNKNOWN_ID, None, "not a message of the DBC", arbitration_id=frame_id
            )
        name = spec.message.name
        data = bytes(msg.data) if msg.data is not None else b""
        if msg.dlc != FRAME_LENGTH or len(data) != FRAME_LENGTH:
            raise FrameError(
                Reason.WRONG_LENGTH,
                name,
                f"dlc {msg.dlc}, {len(data)} data bytes, expected {FRAME_LENGTH}",
                arbitration_id=frame_id,
            )
        try:
            decoded = spec.message.decode(
                data, decode_choices=False, scaling=True, allow_excess=False
            )
        except DecodeError as exc:  # unreachable after the length check; kept as a guard
            raise FrameError(Reason.WRONG_LENGTH, name, str(exc), arbitration_id=frame_id) from exc
        at: float | None = None
        counter: int | None = None
        if spec.mac_for is None:
            freshness = 0
            if spec.stamped:
                stamp = float(decoded[SAMPLE_TIME_SIGNAL])
                if now is None:  # the first wrap of the time base
                    at = stamp / 1000.0
                else:
                    at, freshness = instant(stamp, now), epoch_of(stamp, now)
            if data[0] != crc(data, spec.data_id, freshness):
                raise FrameError(
                    Reason.CRC_MISMATCH,
                    name,
                    f"CRC 0x{data[0]:02X} does not match bytes 1..7 with data ID "
                    f"0x{spec.data_id:02X}" + (f" and epoch {freshness}" if spec.stamped else ""),
                    arbitration_id=frame_id,
                )
            counter = data[1] & 0x0F
        result: dict[str, Value] = {} if counter is None else {COUNTER_SIGNAL: counter}
        for s in spec.signals:
            value = decoded[s.signal.name]
            if isinstance(value, float) and s.decimals is not None and math.isfinite(value):
                value = round(value, s.decimals)
            _check_value(spec, s.signal, value, arbitration_id=frame_id)
            if s.as_name:
                value = str(s.signal.choices[value])
            result[s.signal.name] = value
        return Checked(name, counter, result, at, data)

    def decode(self, msg: can.Message, now: float | None = None) -> dict[str, Value]:
        """Check and decode one received frame into physical values, with the alive-counter
        supervision of this end of the link.

        First :meth:`check` (``now`` [s] as there), then the alive counter
        (``COUNTER_REPEATED`` if equal to the last accepted counter of this id,
        ``COUNTER_SKIPPED`` if it advanced by more than the message's MaxDeltaCounter n,
        DBC attribute ``E2EMaxDeltaCounter``).  The first frame of an id (or after
        :meth:`reset`, which the owner calls after a timeout: a sender that restarted)
        is accepted with any counter; an advance of 1..n is accepted (n - 1 lost frames at
        most, counted in :meth:`lost`).  A refused frame, for any reason, changes nothing:
        the counter reference moves only on an accepted frame, so no stray or junk frame
        can make the genuine stream look out of sequence.

        Returns:
            ``{"Counter": int, <signal>: value, ...}`` without ``CRC``: floats in SI units
            rounded to the DBC resolution, ints for counts and one-bit flags (``Valid``,
            ``Fault*``), the choice name for multi-bit enumerations (``Mode="SAFE"``).

        Raises:
            FrameError: the frame is refused; ``error.reason`` says why. Nothing else is
                raised for any ``can.Message``.
        """
        checked = self.check(msg, now)
        spec = self._by_id[msg.arbitration_id]
        if checked.counter is not None:
            name, frame_id = spec.message.name, spec.message.frame_id
            with self._lock:
                last = self._last_rx.get(frame_id)
                delta = check_sequence(name, frame_id, spec.max_delta, last, checked.counter)
                self._last_rx[frame_id] = checked.counter
                if delta > 1:
                    self._lost[name] = self._lost.get(name, 0) + delta - 1
        return checked.signals

    def max_delta(self, message_name: str) -> int:
        """E2E Profile 2 MaxDeltaCounter of a message (DBC attribute)."""
        return self._spec(message_name).max_delta

    def mac_for(self, message_name: str) -> str | None:
        """The message a SecOC MAC message authenticates (None for any other message)."""
        return self._spec(message_name).mac_for


def check_sequence(name: str, frame_id: int, max_delta: int, last: int | None, counter: int) -> int:
    """The alive counter's advance from ``last`` (1 when there is no reference): raises
    FrameError ``COUNTER_REPEATED`` (advance 0) or ``COUNTER_SKIPPED`` (above
    ``max_delta``).  Changes nothing."""
    if last is None:
        return 1
    delta = (counter - last) % COUNTER_MODULO
    if 1 <= delta <= max_delta:
        return delta
    if delta == 0:
        raise FrameError(
            Reason.COUNTER_REPEATED,
            name,
            f"alive counter {counter} repeated",
            arbitration_id=frame_id,
        )
    expected = (last + 1) % COUNTER_MODULO
    raise FrameError(
        Reason.COUNTER_SKIPPED,
        name,
        f"alive counter {counter}, expected {expected} (at most {max_delta - 1} "
        "frame(s) may be lost)",
        arbitration_id=frame_id,
    )


def _check_value(
    spec: _MessageSpec, signal: Signal, value: float | int, *, arbitration_id: int | None
) -> None:
    """Raise FrameError unless ``value`` is finite, within [min, max] and a defined choice."""
    name = spec.message.name
    if not math.isfinite(value):
        raise FrameError(
            Reason.NOT_FINITE,
            name,
            f"{signal.name} = {value}",
            arbitration_id=arbitration_id,
            signal=signal.name,
        )
    unit = f" {signal.unit}" if signal.unit and signal.unit != "-" else ""
    if not signal.minimum <= value <= signal.maximum:
        raise FrameError(
            Reason.OUT_OF_RANGE,
            name,
            f"{signal.name} = {value}{unit} outside [{signal.minimum}, {signal.maximum}]{unit}",
            arbitration_id=arbitration_id,
            signal=signal.name,
        )
    if signal.choices and value not in signal.choices:
        raise FrameError(
            Reason.OUT_OF_RANGE,
            name,
            f"{signal.name} = {value} is not a defined choice",
            arbitration_id=arbitration_id,
            signal=signal.name,
        )
