"""From measurements to sound bounds on the true state, under the declared uncertainty.

The configuration's ``[uncertainty]`` group declares what the controller does not know
exactly (:class:`safeacc.core.config.UncertaintyConfig`): the error bounds of each sensor, the
latency from sampling to actuation, and the range of the true actuator lag.  Every
safety decision (v_max, the admissibility test, the emergency rule; see
:mod:`safeacc.core.vmax` and :mod:`safeacc.core.hybrid`) is taken on the bounds this module
computes, so it holds for *every* true state consistent with the measurements:

* gap: the true gap is at least ``measured - gap_error`` [m];
* ego speed: the true speed is at most ``max(measured + ego_speed_error, 0)`` [m/s];
* ego acceleration: the true actuator state a (eq. 3) is at most ``measured +
  ego_accel_error``, and always in ``[-b, a_m]`` (b = safe.emergency_brake, a_m =
  vehicle.max_accel: the requests are, and the lag keeps a between them), so the
  bound is clipped to that range [m/s^2].  A car standing still reads 0 while its
  actuator may still brake (a <= 0): the upper bound holds there too;
* lead speed: the true lead speed is at least ``max(measured - lead_speed_error, 0)``
  [m/s] (the Safe Controller's relative readings use it, and v_max and the admissibility
  test when the car ahead's braking is bounded, ``uncertainty.lead_brake_max``:
  :func:`safeacc.core.vmax.room`; otherwise v_max assumes the lead may stop dead).

:func:`measured` is *the* glue from an :class:`safeacc.control.interface.Observation` (or any
object with its four attributes) to the decision's inputs; the controllers, the
monitor and the proofs all call it, so it is proved with the rest (obligation 5d).

A measurement that is older than the latency allows (the monitor's frames, see
``monitor``) is first moved forward in time by :func:`propagate`: over ``elapsed``
seconds the gap can shrink by at most what the ego can cover (the lead may stop dead),
the speed can grow by at most ``(a_m + push) elapsed`` (push: the road's grade) and the
acceleration bound becomes a_m.
Obligation 7a proves it sound.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

from safeacc.core.numeric import FLOAT, Num, Ops, clip


@dataclass(frozen=True)
class UncertaintyParams:
    """The declared bounds the decision honours (from ``[uncertainty]``; built in
    :meth:`safeacc.core.hybrid.DecisionParams.from_config`), SI units."""

    latency: float
    """[s]: sample -> actuator receives the request."""
    gap_error: float
    """[m]."""
    speed_error: float
    """[m/s] (ego)."""
    accel_error: float
    """[m/s^2] (ego)."""
    lead_speed_error: float
    """[m/s]."""
    lag_min: float
    """[s]: smallest true actuator lag."""
    lag_max: float
    """[s]: largest true actuator lag."""


class Measured(NamedTuple):
    """One period's measurements, as the sensors give them (SI units)."""

    gap: Num
    """[m] bumper to bumper."""
    ego_speed: Num
    """[m/s]."""
    ego_accel: Num
    """[m/s^2] (0 while standing still)."""
    lead_speed: Num
    """[m/s]."""


class Bounds(NamedTuple):
    """Sound bounds on the true state at the sample instant (SI units)."""

    gap: Num
    """Lower bound on the true gap [m] (may be negative: then nothing but braking is safe)."""
    speed: Num
    """Upper bound on the true ego speed [m/s], >= 0."""
    accel: Num
    """Upper bound on the true actuator acceleration [m/s^2], in [-b, a_m]."""
    lead_speed: Num
    """Lower bound on the true lead speed [m/s], >= 0."""


class HasMeasurements(Protocol):
    """Anything with the four measured fields, e.g.
    :class:`safeacc.control.interface.Observation`."""

    @property
    def gap(self) -> Num: ...
    @property
    def ego_speed(self) -> Num: ...
    @property
    def ego_accel(self) -> Num: ...
    @property
    def lead_speed(self) -> Num: ...


def measured(obs: HasMeasurements, ops: Ops = FLOAT) -> Measured:
    """The decision's measurements from an observation; non-finite values refused."""
    return Measured(
        gap=ops.finite(obs.gap, "gap"),
        ego_speed=ops.finite(obs.ego_speed, "ego_speed"),
        ego_accel=ops.finite(obs.ego_accel, "ego_accel"),
        lead_speed=ops.finite(obs.lead_speed, "lead_speed"),
    )


def bound(
    m: Measured, u: UncertaintyParams, brake: float, max_accel: float, ops: Ops = FLOAT
) -> Bounds:
    """Bounds on the true state from measurements ``m`` (module docstring).

    ``brake`` = b [m/s^2] (positive) and ``max_accel`` = a_m [m/s^2] bound the actuator.
    """
    return Bounds(
        gap=m.gap - u.gap_error,
        speed=ops.max(m.ego_speed + u.speed_error, 0.0),
        accel=clip(m.ego_accel + u.accel_error, -brake, max_accel, ops),
        lead_speed=ops.max(m.lead_speed - u.lead_speed_error, 0.0),
    )


def propagate(
    b: Bounds, elapsed: Num, max_accel: float, push: float = 0.0, ops: Ops = FLOAT
) -> Bounds:
    """``b`` moved ``elapsed`` seconds (>= 0) forward in time, knowing nothing in between.

    The ego's actuator is at most a_m = ``max_accel`` [m/s^2] and the road's grade adds at
    most ``push`` [m/s^2], so its speed grows by at most ``(a_m + push) t`` and it covers at
    most ``v t + (a_m + push) t^2 / 2``; the lead never reverses but may stop at once, so
    the gap shrinks by at most that and the lead speed bound is 0 (so an old measurement
    earns no credit for the car ahead's stopping distance: the room is the gap's bound).
    With ``elapsed`` = 0 the bounds are unchanged.
    """
    if isinstance(elapsed, int | float) and elapsed == 0.0:
        return b  # a plain number, not a symbol: nothing to move (the common case)
    t = ops.max(elapsed, 0.0)
    rise = max_accel + push
    travel = b.speed * t + 0.5 * rise * t * t
    return Bounds(
        gap=b.gap - travel,
        speed=b.speed + rise * t,
        accel=ops.ite(t > 0.0, max_accel, b.accel),
        lead_speed=ops.ite(t > 0.0, 0.0, b.lead_speed),
    )
