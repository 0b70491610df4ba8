"""Why a CAN frame was refused: :class:`Reason` and :class:`FrameError`."""

from __future__ import annotations

from enum import StrEnum
from typing import Any


class Reason(StrEnum):
    """Why :meth:`can_bridge.Codec.decode` (or ``encode``) refused a frame or a value."""

    UNKNOWN_ID = "UNKNOWN_ID"
    """The 11-bit arbitration id is not a message of the DBC."""
    WRONG_LENGTH = "WRONG_LENGTH"
    """DLC or payload length differs from the DBC length (8 bytes)."""
    CRC_MISMATCH = "CRC_MISMATCH"
    """Byte 0 is not the E2E Profile 2 CRC of bytes 1..7 and the message's data ID."""
    COUNTER_REPEATED = "COUNTER_REPEATED"
    """Same alive counter as the last accepted frame of this id (stale or replayed frame)."""
    COUNTER_SKIPPED = "COUNTER_SKIPPED"
    """Alive counter advanced by more than MaxDeltaCounter: too many frames lost, or not
    the genuine sequence; the receiver's reference does not move."""
    OUT_OF_RANGE = "OUT_OF_RANGE"
    """A physical value lies outside the DBC [min, max] (or is not a defined choice)."""
    NOT_FINITE = "NOT_FINITE"
    """A value is NaN or infinite."""
    MALFORMED = "MALFORMED"
    """Extended-id, remote, error or CAN FD frame where a classic 11-bit data frame is expected."""
    NOT_FRESH = "NOT_FRESH"
    """``SampleTime`` not newer than that of the last accepted frame of this message: a
    replayed, repeated or reordered frame (:mod:`safeacc.can_bridge.timebase`)."""
    FROM_FUTURE = "FROM_FUTURE"
    """``SampleTime`` later than the receiver's clock allows (its clock error included)."""
    AUTH_FAILED = "AUTH_FAILED"
    """SecOC profile: no MAC frame for the frame, or its MAC does not verify
    (:mod:`safeacc.can_bridge.secoc`)."""
    UNCONFIRMED = "UNCONFIRMED"
    """After a counter discontinuity (a drop in the monitor's queue, or the stream silent
    for the resynchronisation time): the frame starts or continues a counter sequence not
    yet confirmed in :data:`safeacc.can_bridge.receiver.SYNC_PERIODS` periods; its values
    are not used (:mod:`safeacc.can_bridge.receiver`)."""
    QUEUE_FULL = "QUEUE_FULL"
    """More frames of one input id in a period than the receive queue keeps: the oldest
    was dropped unread (a flood on the id itself)."""


class FrameError(Exception):
    """A CAN frame (or a value to encode) was refused.

    Attributes:
        reason: the :class:`Reason`.
        message_name: the DBC message concerned, or ``None`` when the id is unknown/malformed.
        arbitration_id: the frame's arbitration id, or ``None`` for encode-side errors.
        signal: the offending signal's name for value errors, else ``None``.
        detail: human-readable explanation (also part of ``str(error)``).
    """

    def __init__(
        self,
        reason: Reason,
        message_name: str | None,
        detail: str,
        *,
        arbitration_id: int | None = None,
        signal: str | None = None,
    ) -> None:
        self.reason = reason
        self.message_name = message_name
        self.arbitration_id = arbitration_id
        self.signal = signal
        self.detail = detail
        self.foreign = False
        """Set by :class:`safeacc.can_bridge.receiver.Receiver`: the frame passed its CRC and
        range checks but not the sequence while the genuine stream was alive (a second
        sender)."""
        super().__init__(str(self))

    def __str__(self) -> str:
        if self.message_name is not None:
            where = self.message_name
            if self.arbitration_id is not None:
                where += f" (id 0x{self.arbitration_id:03X})"
        elif self.arbitration_id is not None:
            where = f"id 0x{self.arbitration_id:X}"
        else:
            where = "unknown message"
        return f"{self.reason.value}: {where}: {self.detail}"

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # keep pickling (e.g. multiprocessing) working with keyword attributes
        return (
            _rebuild_frame_error,
            (self.reason, self.message_name, self.detail, self.arbitration_id, self.signal),
        )


def _rebuild_frame_error(
    reason: Reason,
    message_name: str | None,
    detail: str,
    arbitration_id: int | None,
    signal: str | None,
) -> FrameError:
    return FrameError(reason, message_name, detail, arbitration_id=arbitration_id, signal=signal)
