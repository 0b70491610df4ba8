"""The optional authenticated profile: AUTOSAR SecOC with the MAC in its own PDU.

A message X of the DBC that has a MAC message (attribute ``SecOCAuthenticates = "X"``,
``LeadObjectMac`` for ``LeadObject``, ``EgoStateMac`` for ``EgoState``) is followed by it
in the same period.  The MAC frame carries

* ``Link`` (bytes 0..1): the ``SampleTime`` of the X frame it authenticates;
* ``Mac`` (bytes 2..7): the 48 most significant bits of
  AES-CMAC(key, data ID of X (1 byte) | the 8 bytes of the X frame | the full freshness
  value: the sample time in ms on the time base as 8 bytes, big-endian).

The full freshness value never repeats on the time base, and the frame carries only its
low 16 bits (SampleTime); the receiver rebuilds it from its own clock
(:func:`safeacc.can_bridge.timebase.instant`), so a frame replayed any time later, or
forged without the key, fails the MAC (a chance of 2^-48 per frame).  The key is read
from a file (:func:`load_key`) and never logged or shown (:class:`Authenticator` has no
repr of it).

The ``cryptography`` package is needed only for this profile (extra ``secoc``); it is
imported when an :class:`Authenticator` is built.
"""

from __future__ import annotations

from pathlib import Path

import can

from .codec import FRAME_LENGTH
from .dbc import data_id, database
from .errors import FrameError, Reason
from .timebase import SAMPLE_TIME_SIGNAL, epoch_of

MAC_BYTES = 6
"""The truncated MAC: 48 bits."""
KEY_SIZES = (16, 24, 32)
"""AES-128, AES-192, AES-256 [bytes]."""


class KeyFileError(ValueError):
    """A key file that cannot be used; the message names the file (and the line)."""


def load_key(path: str | Path) -> bytes:
    """The AES key of ``path``: one line of 32, 48 or 64 hex digits (lines that are empty
    or start with ``#`` are skipped).

    Raises:
        KeyFileError: missing or unreadable file, no key, more than one, or a line that is
            not a key of a valid size (the message names the file and line, never the key).
    """
    p = Path(path)
    try:
        lines = p.read_text(encoding="ascii").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"{p}: cannot read the key file ({type(exc).__name__})") from None
    keys: list[tuple[int, bytes]] = []
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        try:
            key = bytes.fromhex(text)
        except ValueError:
            raise KeyFileError(f"{p}:{number}: not a hex string") from None
        if len(key) not in KEY_SIZES:
            raise KeyFileError(
                f"{p}:{number}: a key of {len(key)} bytes; AES needs 16, 24 or 32 "
                "(32, 48 or 64 hex digits)"
            )
        keys.append((number, key))
    if len(keys) != 1:
        raise KeyFileError(f"{p}: expected exactly one key line, found {len(keys)}")
    return keys[0][1]


def freshness_ms(sample_time: float, now: float) -> int:
    """The full freshness value [ms]: the sample time in whole ms on the time base of the
    instant with stamp ``sample_time`` [ms] nearest to ``now`` [s]."""
    return epoch_of(sample_time, now) * 65536 + round(float(sample_time)) % 65536


class Authenticator:
    """Builds and verifies the MAC frames of the messages the DBC authenticates.

    Args:
        key: the AES key (16, 24 or 32 bytes), e.g. :func:`load_key`.

    Raises:
        ValueError: a key of another size.
        ImportError: the ``cryptography`` package is not installed (extra ``secoc``).
    """

    def __init__(self, key: bytes) -> None:
        if len(key) not in KEY_SIZES:
            raise ValueError(f"an AES key has 16, 24 or 32 bytes, not {len(key)}")
        from cryptography.hazmat.primitives.ciphers import algorithms

        self._algorithm = algorithms.AES(bytes(key))
        db = database()
        self._mac_of: dict[str, tuple[int, int]] = {}  # authentic name -> (MAC id, data ID)
        for message in db.messages:
            attribute = message.dbc.attributes.get("SecOCAuthenticates") if message.dbc else None
            if attribute is not None and attribute.value:
                target = db.get_message_by_name(str(attribute.value))
                stamp = target.get_signal_by_name(SAMPLE_TIME_SIGNAL)
                if (stamp.start, stamp.length, stamp.byte_order) != (48, 16, "little_endian"):
                    raise ValueError(f"{target.name}: SampleTime must be 48|16@1+ for SecOC")
                self._mac_of[target.name] = (message.frame_id, data_id(target))

    def __repr__(self) -> str:
        return f"Authenticator(messages={sorted(self._mac_of)})"  # never the key

    @property
    def messages(self) -> frozenset[str]:
        """The messages that have a MAC message in the DBC."""
        return frozenset(self._mac_of)

    def mac(self, name: str, data: bytes, freshness: int) -> bytes:
        """The truncated MAC (:data:`MAC_BYTES`) of frame bytes ``data`` of message ``name``
        with the full freshness value ``freshness`` [ms]."""
        from cryptography.hazmat.primitives.cmac import CMAC

        _, did = self._mac_of[name]
        cmac = CMAC(self._algorithm)
        cmac.update(bytes([did]) + bytes(data) + freshness.to_bytes(8, "big"))
        return cmac.finalize()[:MAC_BYTES]

    def frame(self, name: str, authentic: can.Message, sampled: float) -> can.Message:
        """The MAC frame of ``authentic`` (a frame of ``name`` sampled at ``sampled`` [s])."""
        mac_id, _ = self._mac_of[name]
        data = bytes(authentic.data)
        link = data[6:8]  # SampleTime: bytes 6..7, little-endian (checked in __init__)
        tag = self.mac(name, data, freshness_ms(int.from_bytes(link, "little"), sampled))
        return can.Message(
            arbitration_id=mac_id, is_extended_id=False, dlc=FRAME_LENGTH, data=link + tag
        )

    def verify(
        self, name: str, data: bytes, sample_time: float, now: float, macs: list[bytes]
    ) -> bytes:
        """The MAC frame's data among ``macs`` that authenticates frame bytes ``data`` of
        ``name`` (its SampleTime ``sample_time`` [ms], the receiver's clock ``now`` [s]).

        Raises:
            FrameError: ``AUTH_FAILED``: no MAC frame with its link, or none verifies.
        """
        stamp = round(float(sample_time)) % 65536
        link = stamp.to_bytes(2, "little")
        candidates = [m for m in macs if m[:2] == link]
        if not candidates:
            raise FrameError(Reason.AUTH_FAILED, name, "no MAC frame for it", signal="Mac")
        tag = self.mac(name, data, freshness_ms(stamp, now))
        for m in candidates:
            if m[2:8] == tag:
                return m
        raise FrameError(
            Reason.AUTH_FAILED,
            name,
            f"MAC does not verify with freshness value {freshness_ms(stamp, now)} ms "
            "(forged, or replayed from another instant)",
            signal="Mac",
        )
