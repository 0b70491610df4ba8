"""From two frames sampled at different instants to the decision's measurements.

The decision (``safeacc.core.hybrid.decide``) takes one set of measurements, all at one
instant, and an ``age``: how much older that instant is than the latency allows.  The
monitor has a LeadObject sampled at t_l and an EgoState sampled at t_e (their
``SampleTime`` stamps), and its own clock.  These functions, written against
:class:`safeacc.core.numeric.Ops` so that z3 proves the very code that runs (obligations 9a
and 9b, ``proofs/glue.py``), make that one instant the lead frame's:

* :func:`offset_bounds`: the true offset t_l - t_e is only known to an interval: each
  stamp is its sample instant rounded down to a millisecond, and each sender's clock
  differs from the monitor's by at most ``clock_error``;
* :func:`align`: the ego frame moved to t_l with the dynamics' rates.  Over an offset
  t in [lo, hi] the ego speed changes by at most ``a_m t`` up and ``B t`` down (a_m =
  vehicle.max_accel, B = vehicle.max_brake; it moves forward or backward in time), and
  the actuator state by at most ``J |t|`` with J = (a_m + b) / tau_min, since a' = (u -
  a) / tau with u and a in [-b, a_m].  So the ego speed used is raised, the lead speed
  (ego speed + RelativeSpeed) lowered (never below 0: the lead does not reverse), the
  acceleration raised; the gap is the lead frame's own.  With the declared errors
  (``ego_speed_error + relative_speed_error <= lead_speed_error``, checked by
  :mod:`safeacc.monitor.options`) the bounds the decision computes from the result hold for the
  true state at t_l (9a);
* :func:`age_excess`: how much older than ``latency`` allows the lead frame is at the
  decision, counting the monitor's fixed path after the tick (send, actuation, the
  vehicle's command timeout) and the clock error, so that the bounds the decision moves
  forward by it hold when the command can still act (9b).
"""

from __future__ import annotations

from dataclasses import dataclass

from safeacc.can_bridge.timebase import RESOLUTION
from safeacc.core.config import Config
from safeacc.core.numeric import FLOAT, Num, Ops
from safeacc.core.uncertainty import Measured
from safeacc.monitor.options import MonitorOptions


@dataclass(frozen=True)
class Margins:
    """How much further to the safe side than the frames a measurement is taken (>= 0):
    the gap lowered [m], the ego speed [m/s] and acceleration [m/s^2] raised, the lead
    speed lowered [m/s]."""

    gap: Num = 0.0
    speed: Num = 0.0
    accel: Num = 0.0
    lead_speed: Num = 0.0


# Field lists like the ACC machine's Conditions in shape only: the glue's constants, not
# per-period inputs, and Num so that the proofs can give exact rationals.
@dataclass(frozen=True)
class GlueParams:
    """The constants of the glue (SI units); floats, or exact z3 rationals in the proofs."""

    max_accel: Num
    """a_m [m/s^2]: vehicle.max_accel."""
    max_brake: Num
    """B [m/s^2]: vehicle.max_brake, the largest deceleration of the ego."""
    accel_rate: Num
    """J [m/s^3]: the fastest change of the actuator state, (a_m + b) / tau_min."""
    clock_error: Num
    """[s]: monitor.clock_error."""
    resolution: Num
    """[s]: one SampleTime step (1 ms)."""
    path: Num
    """[s]: the monitor's fixed path after the tick (:meth:`MonitorOptions.path`): send
    budget, actuation delay and the vehicle's command timeout beyond one period."""
    latency: Num
    """L [s]: uncertainty.latency."""

    @classmethod
    def from_config(cls, config: Config, options: MonitorOptions) -> GlueParams:
        v = config.vehicle
        b = config.safe.emergency_brake
        return cls(
            max_accel=v.max_accel,
            max_brake=v.max_brake,
            accel_rate=(v.max_accel + b) / config.uncertainty.actuator_lag_min,
            clock_error=options.clock_error,
            resolution=RESOLUTION,
            path=options.path(config),
            latency=config.uncertainty.latency,
        )


def offset_bounds(
    lead_stamp: Num, ego_stamp: Num, p: GlueParams, ops: Ops = FLOAT
) -> tuple[Num, Num]:
    """[lo, hi] [s] containing the true t_l - t_e, from the two stamped instants [s].

    A stamp is the start of the millisecond its sample fell in, on a clock within
    ``clock_error`` of the monitor's: the sample lies in [stamp - ce, stamp + res + ce].
    """
    width = p.resolution + 2.0 * p.clock_error
    nominal = lead_stamp - ego_stamp
    return nominal - width, nominal + width


def align(
    gap: Num,
    relative_speed: Num,
    ego_speed: Num,
    ego_accel: Num,
    offset: tuple[Num, Num],
    p: GlueParams,
    ops: Ops = FLOAT,
    margins: Margins | None = None,
    accel_rate: Num | None = None,
) -> Measured:
    """The measurements at the lead frame's instant (module docstring).

    ``gap`` [m] and ``relative_speed`` [m/s] from the LeadObject, ``ego_speed`` [m/s] and
    ``ego_accel`` [m/s^2] from the EgoState, ``offset`` = :func:`offset_bounds` [s].
    ``margins`` (each >= 0) move the result further to the safe side: the plausibility
    checks' reactions (:mod:`safeacc.monitor.plausibility`).  ``accel_rate`` [m/s^3] bounds |a'|
    between the two instants when something tighter than ``p.accel_rate`` is known (the
    lag model over the requests acting,
    :meth:`safeacc.monitor.plausibility.EgoObserver.accel_rate`).
    """
    mg = margins or Margins()
    rate = p.accel_rate if accel_rate is None else accel_rate
    lo, hi = offset
    rise = ops.max(ops.max(p.max_accel * hi, -p.max_brake * lo), 0.0)
    fall = ops.max(ops.max(p.max_brake * hi, -p.max_accel * lo), 0.0)
    width = ops.max(ops.max(hi, -lo), 0.0)
    return Measured(
        gap=gap - mg.gap,
        ego_speed=ego_speed + mg.speed + rise,
        ego_accel=ego_accel + mg.accel + rate * width,
        lead_speed=ops.max(ego_speed - fall + relative_speed - mg.lead_speed, 0.0),
    )


def age_excess(now: Num, lead_stamp: Num, p: GlueParams, ops: Ops = FLOAT) -> Num:
    """``age`` [s] for ``decide``: how much older the lead frame stamped ``lead_stamp`` [s]
    is at the decision instant ``now`` [s] than the latency allows (0 if on time)."""
    return ops.max(now - lead_stamp + p.clock_error + p.path - p.latency, 0.0)
