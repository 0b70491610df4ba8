"""The ``[acc]`` section: the driver-facing settings of the ACC (ISO 15622 / ISO 22179).

Every key, its unit and its default::

    [acc]
    time_gaps = [1.0, 1.4, 1.8, 2.2]  # s, the driver's time-gap settings (ISO 15622:
                                      # every setting >= 0.8 s, one in 1.5-2.2 s)
    time_gap_default = 2              # index of the setting after the main switch is on
    standstill_gap = 5.0              # m, d0 of the gap target d0 + t_gap v
    set_speed_min = 7.0               # m/s, lowest set speed (ISO 15622: >= 7 m/s)
    set_speed_step = 1.0              # m/s, one press of set speed + or -
    engage_speed_max = 0.0            # m/s, 0: engage at any speed up to the set-speed
                                      # range (full speed range, ISO 22179); > 0: only below
    comfort_accel_high = 2.0          # m/s^2, largest comfort acceleration above 20 m/s
    comfort_accel_low = 4.0           # m/s^2, ... below 5 m/s (linear in between)
    comfort_brake_high = 3.5          # m/s^2, largest comfort deceleration above 20 m/s
    comfort_brake_low = 5.0           # m/s^2, ... below 5 m/s
    jerk_high = 2.5                   # m/s^3, jerk limit above 20 m/s (checked by
    jerk_low = 5.0                    # m/s^3, ... below 5 m/s      safeacc.acc.comfort)
    vmax_margin = 1.0                 # m/s, how far below v_max the gap reference keeps
                                      # the car in steady following
    offset_budget = 0.05              # s, largest sampling offset between LeadObject and
                                      # EgoState the gap reference allows for
    hysteresis = 0.5                  # m/s, the ACC layer's band around the Switch's bounds
    approach_brake = 1.5              # m/s^2, deceleration planned to take up a gap error
    approach_gain = 0.3               # 1/s, closing speed per m of gap error near the target
    mpc_weights = [5.0, 20.0, 1.0]    # the ACC's MPC weights Q (mpc.weights' units): the
                                      # paper's [50, 400, 1] limit-cycle in the declared world
    hold_brake = 1.5                  # m/s^2, deceleration requested while held at standstill
    auto_resume_time = 3.0            # s, ISO 22179: after a longer standstill only the
                                      # driver resumes

The comfort figures are those usually cited from ISO 15622:2018 (5.5.2.x: average
automatic acceleration at most 4 m/s^2 below 5 m/s and 2 m/s^2 above 20 m/s; average
automatic deceleration at most 5 m/s^2 below 5 m/s and 3.5 m/s^2 above 20 m/s, each
over 2 s; average rate of change of the deceleration at most 5 m/s^3 below 5 m/s and
2.5 m/s^3 above 20 m/s), the same figures opendbc's car ports use as ACCEL_MAX = 2.0 and
ACCEL_MIN = -3.5.  The acceleration limits bound the *advanced* controller's proposal in
normal ACC operation (the jerk limits are checked on the runs, not enforced:
:func:`safeacc.acc.layer.shape` says why); the proved layer (the Switch, v_max, the
emergency rule) keeps its full authority beyond them.

The section is plain data beside the others of :mod:`safeacc.core.config`, which
imports it; it is validated by :func:`problems`, which the configuration's ``validate``
calls (so this module imports nothing else of :mod:`safeacc.core` but the numeric
interface :mod:`safeacc.core.numeric`, which imports nothing of it: :meth:`ACCConfig.time_gap`
and :meth:`ACCConfig.comfort` are written once over :class:`~safeacc.core.numeric.Ops`, so
the batched ACC runs them on arrays).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from safeacc.core.numeric import FLOAT, Num, Ops, clip

ISO_MIN_TIME_GAP = 0.8
"""[s]: ISO 15622: the smallest time gap setting allowed."""
ISO_TIME_GAP_RANGE = (1.5, 2.2)
"""[s]: ISO 15622: at least one setting must lie in this range."""
ISO_MIN_SET_SPEED = 7.0
"""[m/s]: ISO 15622: the lowest set speed must be at least this."""
LOW_SPEED, HIGH_SPEED = 5.0, 20.0
"""[m/s]: the speeds of ISO 15622's low- and high-speed comfort limits."""


@dataclass(frozen=True)
class ACCConfig:
    """The ACC's driver-facing settings (module docstring for each key)."""

    time_gaps: tuple[float, ...] = (1.0, 1.4, 1.8, 2.2)
    """[s]: the time-gap settings the driver chooses from."""
    time_gap_default: int = 2
    """Index into ``time_gaps`` after the main switch is turned on."""
    standstill_gap: float = 5.0
    """d0 [m]: the gap target at standstill (target d0 + t_gap v)."""
    set_speed_min: float = 7.0
    """[m/s]: lowest set speed."""
    set_speed_step: float = 1.0
    """[m/s]: change of the set speed per press of + or -."""
    engage_speed_max: float = 0.0
    """[m/s]: 0 for full-speed-range engagement, else the largest engagement speed."""
    comfort_accel_high: float = 2.0
    """[m/s^2]."""
    comfort_accel_low: float = 4.0
    """[m/s^2]."""
    comfort_brake_high: float = 3.5
    """[m/s^2, positive]."""
    comfort_brake_low: float = 5.0
    """[m/s^2, positive]."""
    jerk_high: float = 2.5
    """[m/s^3]."""
    jerk_low: float = 5.0
    """[m/s^3]."""
    vmax_margin: float = 1.0
    """[m/s]."""
    offset_budget: float = 0.05
    """[s]."""
    hysteresis: float = 0.5
    """[m/s]."""
    approach_brake: float = 1.5
    """[m/s^2, positive]."""
    approach_gain: float = 0.3
    """[1/s]."""
    mpc_weights: tuple[float, float, float] = (5.0, 20.0, 1.0)
    """Q = diag(gap [1/m^2], speed [s^2/m^2], acceleration [s^4/m^2]) of the ACC's MPC
    (the paper's mpc.weights stay for the paper's study)."""
    hold_brake: float = 1.5
    """[m/s^2, positive]."""
    auto_resume_time: float = 3.0
    """[s]."""

    def time_gap(self, setting: Num, ops: Ops = FLOAT) -> Num:
        """The time gap [s] of a setting index (clipped to the settings); ``ops``:
        :data:`~safeacc.core.numeric.FLOAT` for an int, or an integer array per scenario
        with :data:`~safeacc.core.numpy_ops.NUMPY`."""
        count = len(self.time_gaps)
        index = ops.min(ops.max(setting, 0), count - 1)
        return ops.cases(index, count, lambda k: self.time_gaps[k])

    def comfort(self, speed: Num, ops: Ops = FLOAT) -> tuple[Num, Num, Num]:
        """(largest acceleration [m/s^2], largest deceleration [m/s^2, positive], largest
        jerk [m/s^3]) at ``speed`` [m/s]: the low-speed values below 5 m/s, the
        high-speed ones above 20 m/s, linear in between (on floats, or on arrays per
        scenario with :data:`~safeacc.core.numpy_ops.NUMPY`)."""
        w = clip((speed - LOW_SPEED) / (HIGH_SPEED - LOW_SPEED), 0.0, 1.0, ops)

        def lerp(low: float, high: float) -> Num:
            return low + (high - low) * w

        return (
            lerp(self.comfort_accel_low, self.comfort_accel_high),
            lerp(self.comfort_brake_low, self.comfort_brake_high),
            lerp(self.jerk_low, self.jerk_high),
        )


POSITIVE = (
    "standstill_gap", "set_speed_step", "comfort_accel_high", "comfort_accel_low",
    "comfort_brake_high", "comfort_brake_low", "jerk_high", "jerk_low", "hold_brake",
    "approach_brake", "approach_gain",
)  # fmt: skip
NON_NEGATIVE = (
    "engage_speed_max", "vmax_margin", "offset_budget", "hysteresis", "auto_resume_time",
)  # fmt: skip


def _number(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)


def problems(acc: ACCConfig, max_speed: float, emergency_brake: float) -> list[tuple[str, str]]:
    """What is wrong with ``acc``, as (dotted key, message) pairs (empty when nothing).

    ``max_speed`` [m/s] is mpc.max_speed (the set speed may not exceed it) and
    ``emergency_brake`` [m/s^2] safe.emergency_brake (the hold braking may not exceed it).
    """
    found: list[tuple[str, str]] = []
    for name in POSITIVE + NON_NEGATIVE + ("set_speed_min",):
        value = getattr(acc, name)
        if not _number(value):
            found.append((f"acc.{name}", f"must be a finite number, got {value!r}"))
        elif value < 0.0 or (value == 0.0 and name in POSITIVE):
            bound = "positive" if name in POSITIVE else ">= 0"
            found.append((f"acc.{name}", f"must be {bound}, got {value!r}"))
    if found:
        return found
    gaps = acc.time_gaps
    if isinstance(gaps, str | bytes) or not hasattr(gaps, "__iter__") or not gaps:
        return [("acc.time_gaps", f"must be a non-empty list of numbers, got {gaps!r}")]
    for i, g in enumerate(gaps):
        if not _number(g):
            return [(f"acc.time_gaps[{i}]", f"must be a finite number, got {g!r}")]
        if g < ISO_MIN_TIME_GAP:
            found.append(
                (f"acc.time_gaps[{i}]", f"{g} s is below ISO 15622's {ISO_MIN_TIME_GAP} s")
            )
    w = acc.mpc_weights
    if isinstance(w, str | bytes) or not hasattr(w, "__iter__") or len(tuple(w)) != 3:
        return [("acc.mpc_weights", f"needs 3 weights (gap, speed, accel), got {w!r}")]
    for i, x in enumerate(w):
        if not _number(x) or x < 0.0:
            return [(f"acc.mpc_weights[{i}]", f"must be a finite number >= 0, got {x!r}")]
    lo, hi = ISO_TIME_GAP_RANGE
    if not any(lo <= g <= hi for g in gaps):
        found.append(("acc.time_gaps", f"needs one setting in [{lo}, {hi}] s (ISO 15622)"))
    default = acc.time_gap_default
    if isinstance(default, bool) or not isinstance(default, int) or not 0 <= default < len(gaps):
        found.append(
            ("acc.time_gap_default", f"must be an index 0..{len(gaps) - 1}, got {default!r}")
        )
    if acc.set_speed_min < ISO_MIN_SET_SPEED:
        found.append(("acc.set_speed_min", f"{acc.set_speed_min} m/s is below ISO 15622's 7 m/s"))
    if acc.set_speed_min >= max_speed:
        found.append(("acc.set_speed_min", f"must be below mpc.max_speed ({max_speed} m/s)"))
    if acc.hold_brake > emergency_brake:
        found.append(
            ("acc.hold_brake", f"must not exceed safe.emergency_brake ({emergency_brake} m/s^2)")
        )
    return found
