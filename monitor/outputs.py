"""The monitor's output frames: ``SpeedCommand`` and ``MonitorStatus`` signal values.

Quantisation is the only place where a value could move the wrong way, so every value
is rounded towards the safe side of its DBC resolution before the codec sees it (the
codec itself rounds to nearest):

* ``TargetSpeed`` (0.01 m/s): clipped into ``[0, min(v_max, DBC max)]``, then rounded
  down: the frame never carries a speed above this period's v_max.
* ``AccelRequest`` (0.01 m/s^2): rounded down.  Every bound of the controller's safety
  argument (the reach bound behind v_max) grows with the input, so a smaller input is
  never less safe; -b is a multiple of the resolution and stays exact.
* ``VMax``, ``VSafe``, ``VAdvanced`` (0.1 m/s): rounded down and saturated at the DBC
  maximum (102.3): the status never claims more room than there is.

"Rounded down" is meant for the value the receiver decodes (:func:`floor_to`), which
is also the value the monitor records as sent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from decimal import Decimal

from safeacc.can_bridge import signal
from safeacc.core.numeric import clip

MODES = ("MPC", "SAFE", "VMAX", "EMERGENCY", "FAULT")
"""SpeedCommand.Mode names (DBC choices 0..4)."""

FAULT_BITS = (
    "FaultLeadStale",
    "FaultEgoStale",
    "FaultAdvancedStale",
    "FaultMpc",
    "FaultModel",
    "FaultRejected",
    "FaultLead",
    "FaultLatency",
    "FaultLag",
    "FaultBrake",
    "FaultSender",
    "TakeOverRequest",
)
"""MonitorStatus fault flags (their meaning: the DBC's signal comments); TakeOverRequest
accompanies the permanent ones."""

_REJECTED_MAX = int(signal("MonitorStatus", "RejectedFrames").maximum)


def _signal(message: str, name: str) -> tuple[float, float, float]:
    s = signal(message, name)
    return float(s.scale), float(s.minimum), float(s.maximum)


_TARGET = _signal("SpeedCommand", "TargetSpeed")
_ACCEL = _signal("SpeedCommand", "AccelRequest")
_STATUS_SPEED = _signal("MonitorStatus", "VMax")


def _decimals(step: float) -> int:
    """Decimal places of a DBC resolution as written (0.01 -> 2), as the codec counts them."""
    return max(0, -int(Decimal(repr(float(step))).normalize().as_tuple().exponent))


def floor_to(value: float, step: float) -> float:
    """The largest grid value ``n step`` not above ``value``, as the codec decodes it.

    :class:`can_bridge.Codec` decodes raw ``n`` as ``round(n * step, decimals)``, which
    can lie one ulp above the float product ``n * step`` (``-1799 * 0.01`` is
    ``-17.990000000000002``, decoded ``-17.99``).  Comparing that decoded value with
    ``value`` makes the bound hold for what the receiver sees, and the returned value
    is exactly what it decodes.
    """
    decimals = _decimals(step)

    def grid(n: int) -> float:
        return round(n * step, decimals)

    n = math.floor(value / step)
    while grid(n) > value:  # value / step rounded up across an integer
        n -= 1
    while grid(n + 1) <= value:  # ... or down
        n += 1
    return grid(n)


@dataclass(frozen=True)
class Output:
    """What the monitor sends in one period (SI units, before quantisation)."""

    mode: str
    """One of :data:`MODES`."""
    target_speed: float
    """[m/s]."""
    accel_request: float
    """[m/s^2]."""
    v_max: float
    """[m/s] of this period (0 in FAULT)."""
    v_safe: float
    """[m/s]."""
    v_advanced: float
    """[m/s]: the advanced controller's speed before capping (MPC: v_mpc; 0 if none)."""
    faults: frozenset[str]
    """Set members of :data:`FAULT_BITS`."""
    rejected_frames: int
    """Rejected received frames since start."""

    def speed_command(self) -> dict[str, float | str]:
        """``SpeedCommand`` signals, rounded to the safe side (module docstring)."""
        step, lo, hi = _TARGET
        top = min(self.v_max, hi) if math.isfinite(self.v_max) else lo
        target = floor_to(clip(self.target_speed, lo, max(top, lo)), step)
        a_step, a_lo, a_hi = _ACCEL
        accel = floor_to(clip(self.accel_request, a_lo, a_hi), a_step)
        return {"Mode": self.mode, "TargetSpeed": max(target, lo), "AccelRequest": max(accel, a_lo)}

    def monitor_status(self) -> dict[str, float | int]:
        """``MonitorStatus`` signals (speeds rounded down, counts saturated)."""
        step, lo, hi = _STATUS_SPEED

        def speed(v: float) -> float:
            return floor_to(clip(v, lo, hi), step) if math.isfinite(v) else lo

        signals: dict[str, float | int] = {
            "VMax": speed(self.v_max),
            "VSafe": speed(self.v_safe),
            "VAdvanced": speed(self.v_advanced),
            "RejectedFrames": min(self.rejected_frames, _REJECTED_MAX),
        }
        signals.update({bit: int(bit in self.faults) for bit in FAULT_BITS})
        return signals
