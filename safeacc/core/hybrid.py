"""The Hybrid Controller's decision for one period, as one plain function of numbers.

:func:`decide` composes the bounds from the measurements, the Safe Controller's
automaton step, v_max, the Switch, the speed-tracking law and the emergency rule.  The
Hybrid and Safe controllers and the runtime monitor call it with floats; the proofs call
it with z3 terms (obligations 4e, 5c, 5d: the closed loop is safe for *any* v_mpc and
MPC input, since safety must not depend on the MPC).

Per period, from the measurements m (gap, ego speed and acceleration, lead speed) and
the controller's memory (automaton level, its last ``pending_count`` requests):

1. bounds on the true state for the declared uncertainty (:mod:`safeacc.core.uncertainty`):
   the gap at least m.gap - gap_error, the speed and acceleration at most the measured
   ones plus their errors, the lag at most actuator_lag_max; a measurement older than
   the latency allows is first moved forward by ``age`` seconds;
2. the automaton steps on the gap bound and gives v_safe (:mod:`safeacc.core.safe_controller`);
3. v_max for the bounds (:mod:`safeacc.core.vmax`), a bound on the *measured* speed;
4. the Switch picks the target speed from v_mpc, v_safe, v_max (:mod:`safeacc.core.switch`);
   if the MPC failed (or missed its deadline), v_mpc is replaced by v_safe, so the
   Switch picks the Safe Controller; while the measured speed is above v_max the MPC's
   plan is not taken (its input need not be admissible there even with v_mpc below
   v_max): mode VMAX, target v_max;
5. the acceleration request realises the chosen policy: the MPC's own first input, or
   the speed-tracking law towards v_safe at the nominal rates, or towards v_max at the
   vehicle's full rates, capped so the braking-equivalent speed stays below W(d);
6. emergency rule: the request is -b (b = safe.emergency_brake) whenever the chosen
   request fails the admissibility test (:func:`safeacc.core.vmax.admissible`: safe until the
   next request can act, with the pending requests still acting meanwhile).  By
   obligation 6a every request is admissible while the measured speed is below v_max,
   so the emergency rule fires only above v_max.

Every request lies in [-b, a_m] (a_m = vehicle.max_accel): the assumption of the reach
bound behind v_max.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import NamedTuple

from safeacc.core import safe_controller, switch, tracking, vmax
from safeacc.core.braking import LaggedRate
from safeacc.core.config import GRAVITY, Config, ConfigError
from safeacc.core.numeric import FLOAT, Bool, Num, Ops, clip
from safeacc.core.uncertainty import Bounds, Measured, UncertaintyParams, bound, propagate
from safeacc.core.vmax import VmaxParams


def decimal(x: float) -> Fraction:
    """The exact value of a configured number, as written (its shortest decimal form)."""
    return Fraction(repr(float(x)))


def at_least(x: Fraction) -> float:
    """The float nearest above or at ``x`` in the same sense: its shortest decimal form is
    >= ``x``.  The lag spread and the grade's push are derived from decimals; rounding them
    up keeps the proofs' declared world (the exact decimals) inside what the code uses."""
    f = float(x)
    while decimal(f) < x:
        f = math.nextafter(f, math.inf)
    return f


def at_most(x: Fraction) -> float:
    """The float nearest below or at ``x`` in the same sense as :func:`at_least`: its
    shortest decimal form is <= ``x``."""
    f = float(x)
    while decimal(f) > x:
        f = math.nextafter(f, -math.inf)
    return f


def lead_stop(lead_brake: float) -> float:
    """k = 1 / (2 b_L) [s^2/m] rounded down (:func:`safeacc.core.vmax.room`), 0 for no
    bound (``uncertainty.lead_brake_max`` = 0: the car ahead may stop dead)."""
    if lead_brake == 0.0:
        return 0.0
    return at_most(Fraction(1, 2) / decimal(lead_brake))


START_GAP = 10.0
"""[m]: the paper's initial gap (section 2.3), where a configuration must let the car move
off (:meth:`DecisionParams.from_config`)."""


@dataclass(frozen=True)
class DecisionParams:
    """The constants :func:`decide` depends on (from the configuration)."""

    ladder: safe_controller.Ladder
    vmax: VmaxParams
    nominal: VmaxParams
    """The reach test at the nominal rates (b = safe.nominal_brake, a_m =
    safe.nominal_accel): SAFE mode's requests keep it, so the Safe Controller never needs
    more than nominal braking (issue 9, item 6)."""
    uncertainty: UncertaintyParams
    gain: Num
    """Speed-tracking gain [1/s]."""
    nominal_accel: Num
    """[m/s^2]."""
    nominal_brake: Num
    """[m/s^2]."""
    lag: Num
    """The actuator lag tau [s] of the vehicle model (vehicle.actuator_lag), for the
    tracking law's lag compensation."""

    @classmethod
    def from_config(cls, config: Config) -> DecisionParams:
        """The one place the decision's parameters are derived from a configuration, and
        checked: :class:`safeacc.core.config.ConfigError` when the declared uncertainty
        leaves no request but braking admissible at rest :data:`START_GAP` behind a car
        (the car could never move off)."""
        s, u = config.safe, config.uncertainty
        out_of_nominal = vmax.VmaxParams(
            brake=s.emergency_brake,
            max_accel=config.vehicle.max_accel,
            tau=u.actuator_lag_max,
            lag_spread=at_least(decimal(u.actuator_lag_max) - decimal(u.actuator_lag_min)),
            push=at_least(decimal(GRAVITY) * decimal(max(-u.grade_min, 0.0))),
            period=config.control.period,
            latency=u.latency,
            model=s.vmax_model,
            pending_count=vmax.pending_requests(u.latency, config.control.period),
            lead_stop=lead_stop(u.lead_brake_max),
        )
        p = cls(
            ladder=safe_controller.Ladder(
                levels=tuple(s.levels),
                functions=LaggedRate(
                    accel=s.nominal_accel, brake=s.nominal_brake, lag=u.actuator_lag_max
                ),
                reading=s.reading,
            ),
            vmax=out_of_nominal,
            nominal=dataclasses.replace(
                out_of_nominal, brake=s.nominal_brake, max_accel=s.nominal_accel, model="sampled"
            ),
            uncertainty=UncertaintyParams(
                latency=u.latency,
                gap_error=u.gap_error,
                speed_error=u.ego_speed_error,
                accel_error=u.ego_accel_error,
                lead_speed_error=u.lead_speed_error,
                lag_min=u.actuator_lag_min,
                lag_max=u.actuator_lag_max,
            ),
            gain=config.control.tracking_gain,
            nominal_accel=s.nominal_accel,
            nominal_brake=s.nominal_brake,
            lag=config.vehicle.actuator_lag,
        )
        bounds = state_bounds(p, Measured(START_GAP, 0.0, 0.0, 0.0))
        if not vmax.admissible(bounds, p.vmax.max_accel, p.initial_pending(), p.vmax):
            raise ConfigError(
                "uncertainty.latency",
                f"with latency {u.latency} s (and the declared errors, lag and grade) no "
                f"request but braking is admissible at rest {START_GAP:g} m behind a car: "
                "the car could never move off",
            )
        return p

    def initial_pending(self) -> tuple[float, ...]:
        """The pending requests before the first decision: unknown, so the worst, a_m."""
        return (self.vmax.max_accel,) * self.vmax.pending_count


class Decision(NamedTuple):
    """The outcome of one period (numbers, or z3 terms in the proofs)."""

    level: Num
    """New automaton level index."""
    v_safe: Num
    """[m/s], before the Switch caps it at v_max."""
    v_max: Num
    """[m/s], a bound on the measured speed."""
    target: Num
    """Target speed [m/s] chosen by the Switch."""
    mode: Num
    """Switch mode code (safeacc.core.switch.MPC / SAFE / VMAX)."""
    emergency: Bool
    """True when braking at the emergency rate (the chosen request was not admissible)."""
    accel: Num
    """Acceleration request [m/s^2]."""
    bounds: Bounds
    """The bounds on the true state the decision was taken on."""
    inside: Bool
    """True when the state is inside the invariant: braking at -b from now on (the pending
    requests still acting) passes the admissibility test.  Outside it, no request in
    [-b, a_m] is admissible (6d, 6e), the request is -b, and the driver must take over."""
    proposal: Num
    """[m/s^2]: the mode's request clipped to [-b, a_m], before the emergency rule (the
    request unless it fails the admissibility test; obligation 10b)."""


def engage_check(p: DecisionParams, m: Measured, age: Num = 0.0, ops: Ops = FLOAT) -> Bool:
    """True when the controller may take over in the measured state ``m``: inside the
    invariant for every true state consistent with ``m``, whatever requests are still in
    flight from before (each at most a_m): braking at -b from now on stops the car before
    where the car ahead is now (or, when its braking is bounded, before where it would
    stop: :func:`safeacc.core.vmax.room`), and the gap is positive (obligation 5m; from
    there on every period keeps both, 5d and 5p).  The paper's start passes it (5e)."""
    bnd = state_bounds(p, m, age, ops)
    # the gap test only matters with a credit for the car ahead's stopping distance:
    # without one, the admissibility test already asks for a gap above the reach (>= 0)
    return ops.and_(
        bnd.gap > 0.0, vmax.admissible(bnd, -p.vmax.brake, p.initial_pending(), p.vmax, ops)
    )


def measured_vmax(
    p: DecisionParams, gap: float, speed: float, accel: float, lead_speed: float = 0.0
) -> float:
    """v_max [m/s] (a bound on the measured speed) for measured gap [m], speed [m/s],
    acceleration [m/s^2] and lead speed [m/s] (0 by default: no credit for the car
    ahead's stopping distance, :func:`safeacc.core.vmax.room`): what ``decide`` computes
    in step 3, for reports and start states."""
    bounds = state_bounds(p, Measured(gap, speed, accel, lead_speed))
    return float(vmax.v_max(bounds, speed, p.vmax))


def state_bounds(p: DecisionParams, m: Measured, age: Num = 0.0, ops: Ops = FLOAT) -> Bounds:
    """Step 1: bounds on the true state from ``m``, moved ``age`` seconds forward."""
    v = p.vmax
    bnd = bound(m, p.uncertainty, v.brake, v.max_accel, ops)
    return propagate(bnd, age, v.max_accel, v.push, ops)


def safe_request(
    p: DecisionParams,
    bnd: Bounds,
    pending: Sequence[Num],
    target: Num,
    ref: Num,
    ff: Num,
    ops: Ops = FLOAT,
) -> Num:
    """SAFE mode's acceleration request [m/s^2]: the tracking law towards ``target`` at the
    nominal rates, or -b_n (nominal braking) as soon as that request would leave the
    nominal reach bound (the paper's "it starts braking as soon as d(t) reaches the
    minimal safe braking distance", section 2.2, with the lag, the latency and the
    sampling accounted for) or the out-of-nominal one (near a stopped car at low speed
    the stricter of the two): nominal braking first, the emergency rule only if even
    that is not admissible.  Obligation 8a: the result is -b_n or nominally admissible."""
    to_safe = tracking.track(target, ref, ff, p.gain, p.nominal_brake, p.nominal_accel, ops)
    safe_ok = ops.and_(
        vmax.admissible(bnd, to_safe, pending, p.nominal, ops),
        vmax.admissible(bnd, to_safe, pending, p.vmax, ops),
    )
    return ops.ite(safe_ok, to_safe, -p.nominal_brake)


def decide(
    p: DecisionParams,
    level: Num,
    pending: Sequence[Num],
    m: Measured,
    v_mpc: Num,
    u_mpc: Num,
    mpc_ok: Bool,
    ops: Ops = FLOAT,
    age: Num = 0.0,
) -> Decision:
    """One period of the Hybrid Controller (see the module docstring).

    ``m``: this period's measurements (:func:`safeacc.core.uncertainty.measured`); ``pending``:
    the controller's last requests [m/s^2], the latest first (``p.vmax.pending_count`` of
    them); ``v_mpc`` [m/s] and ``u_mpc`` [m/s^2] are the MPC's speed and first input, used
    only when ``mpc_ok``; ``age`` [s] >= 0 how much older ``m`` is than the latency allows.
    A non-finite input raises ``ValueError`` naming it (on floats).
    """
    for name, x in zip(Measured._fields, m, strict=True):
        ops.finite(x, name)
    v_mpc, u_mpc = ops.finite(v_mpc, "v_mpc"), ops.finite(u_mpc, "u_mpc")
    for i, u in enumerate(pending):
        ops.finite(u, f"pending[{i}]")
    bnd = state_bounds(p, m, ops.finite(age, "age"), ops)
    new_level, v_safe = safe_controller.safe_step(p.ladder, level, bnd.gap, bnd.lead_speed, ops)
    v_limit = vmax.v_max(bnd, m.ego_speed, p.vmax, ops)
    target, mode = switch.switch(ops.ite(mpc_ok, v_mpc, v_safe), v_safe, v_limit, ops)
    # Above v_max the MPC's plan is not taken (its input may not be admissible there,
    # even with v_mpc below v_max): the v_max policy brings the speed back under v_max.
    leave = ops.and_(mode == switch.MPC, m.ego_speed > v_limit)
    target, mode = ops.ite(leave, v_limit, target), ops.ite(leave, switch.VMAX, mode)
    brake, top = p.vmax.brake, p.vmax.max_accel
    speed = m.ego_speed
    # Feedforward from the MPC's plan when there is one (see safeacc.core.tracking).
    ff = ops.ite(mpc_ok, u_mpc, 0.0)
    ref = ops.ite(mpc_ok, v_mpc, speed + m.ego_accel * p.lag)
    to_safe = safe_request(p, bnd, pending, target, ref, ff, ops)
    # At v_max: track it, but keep the braking-equivalent speed bound w (w' <= u, its
    # credit for a rise to a_m included; see safeacc.core.vmax) below W(d) one period
    # ahead, so the request stays admissible.
    w = vmax.braking_speed(bnd.speed, ops.max(bnd.accel, -brake), top, p.vmax, ops)
    to_cap = (vmax.w_limit(vmax.room(bnd, p.vmax, ops), p.vmax, ops) - w) / p.vmax.period
    to_vmax = ops.min(tracking.track(target, ref, ff, p.gain, brake, top, ops), to_cap)
    policy = ops.ite(mode == switch.MPC, u_mpc, ops.ite(mode == switch.SAFE, to_safe, to_vmax))
    chosen = clip(policy, -brake, top, ops)
    emergency = ops.not_(vmax.admissible(bnd, chosen, pending, p.vmax, ops))
    request = ops.ite(emergency, -brake, chosen)
    # An admissible request means -b is admissible too (6d, 6e): test -b only after an
    # emergency (on floats the common case costs nothing).
    inside: Bool = True
    if emergency is not False:
        inside = ops.or_(ops.not_(emergency), vmax.admissible(bnd, -brake, pending, p.vmax, ops))
    return Decision(
        new_level, v_safe, v_limit, target, mode, emergency, request, bnd, inside, chosen
    )
