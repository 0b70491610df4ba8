"""The shipped DBC ``safeacc.dbc``: where it is and how it is loaded (once).

cantools (which imports python-can) is imported when the DBC is first parsed
(:func:`database`), not with this module: :mod:`safeacc.monitor.options` reads the DBC
only when options are validated, and the proofs import the options without any frame to
encode or decode.
"""

from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cantools.database.can import Database, Message, Signal

DBC_FILE = "safeacc.dbc"
DBC_PATH: Path = Path(__file__).with_name(DBC_FILE)
"""Filesystem path of the shipped DBC (for tools such as ``cantools monitor``)."""

CRC_SIGNAL = "CRC"
"""Name of the E2E Profile 2 CRC signal (byte 0) in every message."""
COUNTER_SIGNAL = "Counter"
"""Name of the E2E Profile 2 alive-counter signal (low nibble of byte 1) in every message."""
DATA_ID_ATTRIBUTE = "E2EDataID"
"""DBC message attribute (``BA_DEF_ BO_ "E2EDataID" INT 0 255``) holding the E2E data ID."""
AUTHENTICATES_ATTRIBUTE = "SecOCAuthenticates"
"""DBC message attribute (a string) of a SecOC MAC message: the message it authenticates
(:mod:`safeacc.can_bridge.secoc`)."""
MAX_DELTA_ATTRIBUTE = "E2EMaxDeltaCounter"
"""DBC message attribute holding E2E Profile 2's MaxDeltaCounter: the largest accepted
advance of the alive counter (1 = no frame may be lost)."""


@functools.cache
def database() -> Database:
    """The shipped DBC ``safeacc.dbc``, parsed on first call and cached.

    The same object is returned on every call: treat it as read-only.

    Raises:
        cantools.database.UnsupportedDatabaseFormatError: the packaged file is corrupt
            (a packaging bug, never expected at run time).
    """
    import cantools  # here, not at the top (module docstring)

    text = resources.files(__package__).joinpath(DBC_FILE).read_text(encoding="utf-8")
    return cantools.database.load_string(text, database_format="dbc", strict=True)


def signal(message: str, name: str) -> Signal:
    """Signal ``name`` of message ``message`` of the shipped DBC (scale, minimum, maximum).

    Raises:
        KeyError: no such message or signal.
    """
    return database().get_message_by_name(message).get_signal_by_name(name)


def data_id(message: Message) -> int:
    """The E2E Profile 2 data ID (0..255) of a DBC message, from its ``E2EDataID`` attribute.

    Raises:
        ValueError: the message has no explicit ``E2EDataID`` attribute or it is not 0..255.
    """
    attributes = message.dbc.attributes if message.dbc is not None else {}
    attribute = attributes.get(DATA_ID_ATTRIBUTE)
    if attribute is None:
        raise ValueError(f"message {message.name!r} has no {DATA_ID_ATTRIBUTE} attribute")
    value = attribute.value
    if not isinstance(value, int) or not 0 <= value <= 0xFF:
        raise ValueError(f"message {message.name!r}: {DATA_ID_ATTRIBUTE}={value!r} not in 0..255")
    return value


def max_delta_counter(message: Message) -> int:
    """E2E Profile 2 MaxDeltaCounter (1..14) of a DBC message (attribute ``E2EMaxDeltaCounter``,
    1 when the message does not set it).

    Raises:
        ValueError: the value is not an integer in 1..14 (15 would accept every counter but
            a repeated one, which is no sequence check at all).
    """
    attributes = message.dbc.attributes if message.dbc is not None else {}
    attribute = attributes.get(MAX_DELTA_ATTRIBUTE)
    value = 1 if attribute is None else attribute.value
    if not isinstance(value, int) or not 1 <= value <= 14:
        raise ValueError(f"message {message.name!r}: {MAX_DELTA_ATTRIBUTE}={value!r} not in 1..14")
    return value


def authenticates(message: Message) -> str | None:
    """The message a SecOC MAC message authenticates (attribute ``SecOCAuthenticates``),
    None for a message without it (an E2E-protected one)."""
    attribute = message.dbc.attributes.get(AUTHENTICATES_ATTRIBUTE) if message.dbc else None
    if attribute is None or not attribute.value:
        return None
    return str(attribute.value)
