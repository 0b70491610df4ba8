"""CAN bridge of the safeacc runtime monitor: DBC, E2E-protected codec, bus opening.

The DBC ``safeacc.dbc`` (shipped in this package) is the single source of truth for frame
ids, layouts, scaling, ranges, cycle times (100 ms, the control period) and the AUTOSAR E2E
Profile 2 data IDs. All physical values are SI: m, m/s, m/s^2.

Public API:

* :func:`database` - the shipped DBC as a cached ``cantools`` database; :data:`DBC_PATH`;
  :func:`signal` - one of its signals (scale and range).
* :class:`Codec` - ``encode(name, signals) -> can.Message`` and ``decode(msg) -> dict``
  with CRC and alive-counter handling; ``reset()``.
* :class:`FrameError` with a :class:`Reason` - why a frame or value was refused.
* :func:`stamp`, :func:`instant`, :func:`epoch` - the ``SampleTime`` signal
  (:mod:`safeacc.can_bridge.timebase`): freshness value and sample time;
  :class:`safeacc.can_bridge.receiver.Receiver` - the monitor's receiver (state moves only
  on accepted frames); :mod:`safeacc.can_bridge.secoc` - the optional SecOC profile.
* :func:`open_bus` - ``can.Bus`` with python-can's configuration; :class:`BusError`.

Names are imported on first use (PEP 562), so ``safeacc.can_bridge.timebase`` (the
monitor's glue, which the proofs import) loads without python-can and cantools.

Example::

    tx, rx = Codec(), Codec()
    frame = tx.encode("EgoState", {"Speed": 20.0, "Accel": -0.5})
    rx.decode(frame)  # {'Counter': 0, 'Speed': 20.0, 'Accel': -0.5}
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .bus import BusError, open_bus
    from .codec import COUNTER_MODULO, FRAME_LENGTH, Codec, Value
    from .dbc import (
        COUNTER_SIGNAL,
        CRC_SIGNAL,
        DATA_ID_ATTRIBUTE,
        DBC_PATH,
        MAX_DELTA_ATTRIBUTE,
        data_id,
        database,
        max_delta_counter,
        signal,
    )
    from .errors import FrameError, Reason
    from .timebase import SAMPLE_TIME_SIGNAL, epoch, instant, newer, stamp

_EXPORTS = {
    "BusError": "bus",
    "open_bus": "bus",
    "COUNTER_MODULO": "codec",
    "FRAME_LENGTH": "codec",
    "Codec": "codec",
    "Value": "codec",
    "COUNTER_SIGNAL": "dbc",
    "CRC_SIGNAL": "dbc",
    "DATA_ID_ATTRIBUTE": "dbc",
    "DBC_PATH": "dbc",
    "MAX_DELTA_ATTRIBUTE": "dbc",
    "data_id": "dbc",
    "database": "dbc",
    "max_delta_counter": "dbc",
    "signal": "dbc",
    "FrameError": "errors",
    "Reason": "errors",
    "SAMPLE_TIME_SIGNAL": "timebase",
    "epoch": "timebase",
    "instant": "timebase",
    "newer": "timebase",
    "stamp": "timebase",
}
"""Public name -> the module of this package that defines it."""

__all__ = [
    "COUNTER_MODULO",
    "COUNTER_SIGNAL",
    "CRC_SIGNAL",
    "DATA_ID_ATTRIBUTE",
    "DBC_PATH",
    "FRAME_LENGTH",
    "MAX_DELTA_ATTRIBUTE",
    "SAMPLE_TIME_SIGNAL",
    "BusError",
    "Codec",
    "FrameError",
    "Reason",
    "Value",
    "data_id",
    "database",
    "epoch",
    "instant",
    "max_delta_counter",
    "newer",
    "open_bus",
    "signal",
    "stamp",
]


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'safeacc.can_bridge' has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
