"""Obligation 5: the sampled closed loop is safe for the car as it runs, whatever the MPC.

The world (what the proofs assume; :class:`World`, by default the declared
``[uncertainty]``)
-----------------------------------------------------------------------------------
* The car ahead never reverses; it may stop instantly at any moment (an accident).
* The ego is the lag model a' = (u - a) / tau (paper eq. 3) with an unknown constant
  tau in [actuator_lag_min, actuator_lag_max]; the vehicle applies the request clipped
  to [-max_brake, max_accel]; it does not reverse (at v = 0 with a <= 0 it stands still
  while a follows its lag).
* Each request reaches the actuator at most ``latency`` L after the sample it was
  computed from; requests arrive in order and until one arrives the previous keeps
  acting.  So the request issued i periods ago can act until L - (i - 1) Delta after
  the present sample (:func:`safeacc.core.vmax.envelope`).
* Measurements err by at most the declared bounds: |gap_m - d| <= gap_error,
  |v_m - v| <= ego_speed_error with v_m >= 0, |a_m - a_seen| <= ego_accel_error where
  a_seen is the actuator state a, or 0 for a car standing still with a <= 0 (that is
  what the vehicle reports; see :class:`safeacc.core.model.Plant`).

The safety invariant
--------------------
With b the emergency braking rate and the braking-equivalent speed w = v + (a + b) tau
(the true tau), the invariant at a sample, for the pending requests p_1..p_n, is

    Inv:   v >= 0,  -b <= a <= a_m,  R(v, a, envelope(-b, p), tau) < d,

"if every request from now on is -b, the car stops before the place where the car ahead
is now" (R: :func:`safeacc.core.vmax.reach`, the code's function).

The argument
------------
Let G = p + U(w), U(w) = w^2 / (2b).  For an input history under an envelope u(t) <=
u_bar(t), with w_hat(t) = max(w_0, w_s) + integral of max(u_bar, 0) and
G_hat(t) = G(0) + integral of (1 + u_bar / b) w_hat, the conjunction

    J(t):  -b <= a <= a_top,   w <= w_hat,   G <= G_hat

(a_top = max(a_0, max u_bar), w_s = (a_top + b) tau) holds throughout: 5b proves the
premises of the differential-invariant rule (dI, dC of differential dynamic logic: every
conjunct's derivative condition in each mode, moving and standing still, for any input
and lag in range), and J is the same formula in both modes and continuous across mode
switches and input changes (the state is continuous).  5f checks the composition the
plant itself runs within one period, moving then standing still then moving again,
on the exact closed form.  So at the next sample (s the travel, v_1, a_1):

    s + U(w_1) <= U(w_0) + I_head,   w_1 <= w_hat(Delta),   -b <= a_1 <= a_top,

I_head the integral over the first Delta of the envelope (the "plant contract").

* 5a: the exact discretisation (eq. 4-5) for a constant input satisfies the contract, a
  cross-check of 5b on the closed form;
* 5c: the request of ``hybrid.decide`` (for any v_mpc, any MPC input, success or
  failure, any pending requests) is -b, or lies in [-b, a_m] and passes the code's
  admissibility test on the bounds the glue computes from the measurements;
* 5g: those bounds hold for the true state (the glue ``measured`` and
  ``hybrid.state_bounds``; 7a for measurements moved forward in time);
* 5l: the test passing means the code's reach from the bounds is below the gap bound;
* 5h, 5i: the reach from the bounds bounds the true state's reach under the world's
  envelope (its speeds are larger, it is monotone, the world's envelope lies within
  the controller's: the same latency, the vehicle applying what is asked);
* 5j, 5k: lemmas on the reach (split at the next sample; next period's envelope is
  this one's tail) and on the bound's start at the next sample;
* 5d: from Inv and R(true state, envelope(u, p), tau) < d (which for u = -b *is* Inv),
  the contract gives Inv at the next sample and a positive gap throughout the period;
* 5e: the paper's initial condition (gap 10 m, ego at rest) satisfies Inv.

Chained (by propositional steps only): 5c, 5g (7a), 5l, 5h and 5i give, for the request
u the code sends, u = -b or R(true state, envelope(u, p), tau) < d; with Inv the former
is the latter for u = -b; 5d (with 5a/5b/5f behind its contract and 5j/5k behind its
bookkeeping) then gives Inv at the next sample.  By induction from 5e the gap stays
positive for ever, for any MPC output and any lead in the class.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from fractions import Fraction
from types import SimpleNamespace
from typing import Any

import z3

from safeacc.core import hybrid, uncertainty, vmax
from safeacc.core.config import Config
from safeacc.core.uncertainty import Bounds
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.replay import replay_stop
from safeacc.proofs.symbols import (
    exact,
    exact_params,
    exp_neg_enclosure,
    fresh_ops,
    pending_vars,
    q,
    reals,
    symbolic_decision,
)
from safeacc.proofs.z3ops import Z3Ops, real
from safeacc.sim.scenarios import INITIAL_GAP

Z = Any
"""A z3 term or a number (the proofs' Ops values)."""
Segments = list[tuple[Any, Any]]
"""An input envelope: (u_bar, duration) pieces (:func:`safeacc.core.vmax.envelope`)."""


@dataclasses.dataclass(frozen=True)
class World:
    """What the proofs assume of the world: the errors, latency and lag range.

    Normally the declared ``[uncertainty]``; the negative controls
    (``tests/proofs/test_proofs.py``) let the world exceed what the controller declares.
    """

    latency: Fraction
    gap_error: Fraction
    speed_error: Fraction
    accel_error: Fraction
    lag_min: Fraction
    lag_max: Fraction

    @classmethod
    def declared(cls, config: Config) -> World:
        u = config.uncertainty
        return cls(
            latency=exact(u.latency),
            gap_error=exact(u.gap_error),
            speed_error=exact(u.ego_speed_error),
            accel_error=exact(u.ego_accel_error),
            lag_min=exact(u.actuator_lag_min),
            lag_max=exact(u.actuator_lag_max),
        )


def _fraction(x: object) -> Fraction:
    """A constant (float or z3 rational) as a Fraction."""
    if isinstance(x, z3.ExprRef):
        x = z3.simplify(x)
        if not isinstance(x, z3.RatNumRef):
            raise TypeError(f"not a rational constant: {x}")
        return Fraction(x.numerator_as_long(), x.denominator_as_long())
    return exact(float(x))  # type: ignore[arg-type]


class Loop:
    """The symbolic constants of the closed loop for one configuration and world."""

    def __init__(self, config: Config, world: World | None = None, nominal: bool = False) -> None:
        self.config = config
        self.world = world or World.declared(config)
        self.params = exact_params(config)
        # the out-of-nominal reach (b, a_m), or SAFE mode's nominal one (b_n, a_n)
        self.vp = self.params.nominal if nominal else self.params.vmax
        self.b = real(self.vp.brake)
        self.a_m = real(self.vp.max_accel)
        self.max_brake = real(config.vehicle.max_brake)
        self.dt = real(self.vp.period)
        self.period = exact(config.control.period)
        # The world's latency decides which earlier requests still act; its envelope
        # uses the code's function with the world's latency.
        self.world_vp = dataclasses.replace(
            self.vp,
            latency=q(self.world.latency),
            pending_count=vmax.pending_requests(float(self.world.latency), float(self.period)),
        )

    # -- the lag ----------------------------------------------------------------
    def lag(self, name: str = "tau") -> tuple[z3.ArithRef, z3.BoolRef]:
        tau = z3.Real(name)
        return tau, z3.And(tau >= q(self.world.lag_min), tau <= q(self.world.lag_max))

    def decay(
        self, tau: z3.ArithRef, duration: Fraction, name: str
    ) -> tuple[z3.ArithRef, list[z3.BoolRef]]:
        """E = exp(-duration / tau) for tau in the world's range: the certified enclosure
        over the range and the Taylor bounds 1 - x <= e^-x <= 1 - x + x^2/2 (x >= 0)."""
        e = z3.Real(name)
        lo, _ = exp_neg_enclosure(duration / self.world.lag_min)
        _, hi = exp_neg_enclosure(duration / self.world.lag_max)
        x = q(duration) / tau
        return e, [q(lo) < e, e < q(hi), e >= 1 - x, e <= 1 - x + x * x / 2]

    # -- the state --------------------------------------------------------------
    def w(self, v: Z, a: Z, tau: Z, ops: Z3Ops) -> z3.ArithRef:
        return v + (ops.max(a, -self.b) + self.b) * tau

    def stop_bound(self, v: Z, a: Z, tau: Z, ops: Z3Ops) -> z3.ArithRef:
        """U(w) = w^2 / (2 b) [m]."""
        w = self.w(v, a, tau, ops)
        return w * w / (2 * self.b)

    def reach(self, v: Z, a: Z, segments: Segments, tau: Z, ops: Z3Ops) -> z3.ArithRef:
        return real(vmax.reach(v, a, segments, self.vp, ops, tau=tau))

    def envelope(self, u: Z, pending: Sequence[Z], ops: Z3Ops) -> Segments:
        """The world's envelope of the *applied* input: the code's function with the
        world's latency, each bound clipped to what the vehicle applies, [-max_brake,
        max_accel] (the identity for requests in [-b, a_m] when b <= max_brake)."""
        segments = vmax.envelope(u, pending, self.world_vp, ops)
        top = real(self.config.vehicle.max_accel)
        return [(ops.min(ops.max(ubar, -self.max_brake), top), t) for ubar, t in segments]

    def invariant(
        self, d: Z, v: Z, a: Z, pending: Sequence[Z], tau: Z, ops: Z3Ops
    ) -> z3.BoolRef:
        r = self.reach(v, a, self.envelope(-self.b, pending, ops), tau, ops)
        return z3.And(v >= 0, a >= -self.b, a <= self.a_m, r < d)

    # -- the plant contract -------------------------------------------------------
    def cut(self, segments: Segments, at: Fraction) -> tuple[Segments, Segments]:
        """(head, tail): the segments of the first ``at`` seconds and the rest."""
        head: Segments = []
        tail: Segments = []
        t = Fraction(0)
        for ubar, duration in segments:
            d = _fraction(duration)
            if t >= at:
                tail.append((ubar, q(d)))
            elif t + d <= at:
                head.append((ubar, q(d)))
            else:
                head.append((ubar, q(at - t)))
                tail.append((ubar, q(t + d - at)))
            t += d
        return head, tail

    def integral(
        self, segments: Segments, w_hat: Z, ops: Z3Ops
    ) -> tuple[z3.ArithRef, z3.ArithRef]:
        """(integral of (1 + u_bar/b) w_hat over ``segments``, w_hat at their end) from the
        bound's value ``w_hat`` at their start (the proof's own accumulation)."""
        b = self.b
        total = real(0)
        for ubar, duration in segments:
            rise = ops.max(ubar, 0)
            total = total + (b + ubar) / b * (w_hat * duration + rise * duration**2 / 2)
            w_hat = w_hat + rise * duration
        return total, w_hat

    def contract(
        self, v0: Z, a0: Z, segments: Segments, tau: Z, s: Z, v1: Z, a1: Z, ops: Z3Ops
    ) -> tuple[list[z3.BoolRef], dict[str, Z]]:
        """The plant over the first period under ``segments`` (module docstring): the
        assumptions on the travel ``s`` and the next state (v1, a1), and the pieces
        (head integral, w_hat at Delta, w_0 and w_hat(0)) for the claims."""
        b = self.b
        head, _ = self.cut(segments, self.period)
        head_top = ops.max(a0, -b)
        for ubar, _ in head:
            head_top = ops.max(head_top, ubar)
        w0, start = vmax.starting_speeds(v0, a0, segments, self.vp, ops, tau=tau)
        w0, start = real(w0), real(start)
        integral, w_hat = self.integral(head, start, ops)
        w1 = self.w(v1, a1, tau, ops)
        facts = [
            s >= 0,
            v1 >= 0,
            a1 >= -b,
            a1 <= head_top,
            w1 <= w_hat,
            s + w1 * w1 / (2 * b) <= w0 * w0 / (2 * b) + integral,
        ]
        return facts, {"head": integral, "w_hat": w_hat, "w0": w0, "start": start}

    def measurement(self, obs: SimpleNamespace, d: Z, v: Z, a: Z) -> list[z3.BoolRef]:
        """The world's measurement model (module docstring) for true (d, v, a)."""
        w = self.world
        standing = z3.And(v == 0, a <= 0)
        seen = z3.If(standing, real(0), a)
        return [
            obs.gap - d <= q(w.gap_error),
            d - obs.gap <= q(w.gap_error),
            obs.ego_speed >= 0,
            obs.ego_speed - v <= q(w.speed_error),
            v - obs.ego_speed <= q(w.speed_error),
            obs.ego_accel - seen <= q(w.accel_error),
            seen - obs.ego_accel <= q(w.accel_error),
            obs.lead_speed >= 0,
        ]


def _observation(prefix: str = "") -> SimpleNamespace:
    gap, v, a, lead = reals(f"{prefix}gap_m {prefix}v_m {prefix}a_m {prefix}lead_m")
    return SimpleNamespace(gap=gap, ego_speed=v, ego_accel=a, lead_speed=lead)


def discretised_contract(config: Config, world: World | None = None) -> Query:
    """Assume v_0 >= 0, actuator state a_0 and input u in [-b, a_m], any lag tau in the
    range and E = exp(-Delta / tau) in its certified enclosure.  Claim: the exact
    discretisation (eq. 4-5) satisfies the plant contract for the constant envelope
    (u over Delta): travel + U(w_1) <= U(w_0) + integral, w_1 <= w_hat(Delta), a_1 in
    [-b, max(a_0, u)]; and travel + U(w_1) <= R(v_0, a_0, u) (the code's reach)."""
    lp = Loop(config, world)
    ops = fresh_ops()
    v0, a0, u = reals("v0 a0 u")
    tau, tau_ok = lp.lag()
    e, e_ok = lp.decay(tau, lp.period, "E")
    om = 1 - e
    travel = v0 * lp.dt + u * lp.dt**2 / 2 + (a0 - u) * tau * (lp.dt - tau * om)
    v1 = v0 + u * lp.dt + (a0 - u) * tau * om
    a1 = u + (a0 - u) * e
    segments = [(u, lp.vp.period)]
    facts, _ = lp.contract(v0, a0, segments, tau, travel, v1, a1, ops)
    claim = z3.And(
        *facts[2:],
        travel + lp.stop_bound(v1, a1, tau, ops) <= lp.reach(v0, a0, segments, tau, ops),
    )
    assume = [v0 >= 0, a0 >= -lp.b, a0 <= lp.a_m, u >= -lp.b, u <= lp.a_m, tau_ok, *e_ok]
    return Query(ops, assume, claim, {"v0": v0, "a0": a0, "u": u, "tau": tau, "E": e})


def differential_conditions(config: Config, world: World | None = None) -> Query:
    """Assume a lag tau in the range, an envelope bound u_bar and an input u with
    -b <= u <= u_bar <= a_m, speed v >= 0, an actuator state a with -b <= a <= a_top,
    and w <= w_hat.  Claim, with w = v + (a + b) tau, G = p + w^2/(2b), w_hat' =
    max(u_bar, 0) and G_hat' = (1 + u_bar/b) w_hat (the premises of dI for J):
    moving (p' = v, v' = a, a' = (u - a)/tau): w' = u, (w_hat - w)' >= 0 and
    (G_hat - G)' >= 0; standing still (v = 0, a <= 0, v' = 0): w <= (a_top + b) tau and
    (G_hat - G)' >= 0; in both modes a(t) = u + (a_s - u) E (E in (0, 1]) stays between
    a_s and u; with u = -b, G' <= 0 in both modes."""
    lp = Loop(config, world)
    ops = fresh_ops()
    v, a, a_top, a_s, u, ubar, w_hat, e = reals("v a a_top a_start u u_bar w_hat E")
    tau, tau_ok = lp.lag()
    b = lp.b
    w = v + (a + b) * tau
    a_dot = (u - a) / tau
    moving_w_dot = a + a_dot * tau
    moving_g_dot = v + w * moving_w_dot / b
    g_hat_dot = (b + ubar) / b * w_hat
    w_hat_dot = ops.max(ubar, 0)
    still_w = (a + b) * tau
    still_g_dot = still_w * (a_dot * tau) / b
    lagged = u + (a_s - u) * e
    claim = z3.And(
        moving_w_dot == u,
        w_hat_dot - moving_w_dot >= 0,
        g_hat_dot - moving_g_dot >= 0,
        z3.Implies(a <= 0, z3.And(still_w <= (a_top + b) * tau, g_hat_dot - still_g_dot >= 0)),
        z3.Or(z3.And(a_s <= lagged, lagged <= u), z3.And(u <= lagged, lagged <= a_s)),
        z3.Implies(u == -b, z3.And(moving_g_dot <= 0, z3.Implies(a <= 0, still_g_dot <= 0))),
    )
    assume = [
        tau_ok,
        u >= -b,
        u <= ubar,
        ubar <= lp.a_m,
        v >= 0,
        a >= -b,
        a <= a_top,
        w <= w_hat,
        e > 0,
        e <= 1,
    ]
    show = {"v": v, "a": a, "u": u, "u_bar": ubar, "tau": tau, "w_hat": w_hat}
    return Query(ops, assume, claim, show)


def switches(config: Config, world: World | None = None) -> Query:
    """Moving, then standing still (and moving again) within a period: the step the
    differential-invariant argument needs at each switch of the plant's mode.  Assume a
    lag in the range, a_0 and a_top with -b <= a_0 <= a_top <= a_m, v_0 >= 0, the
    bound's start w_hat(0) = max(w_0, (a_top + b) tau) (the code's, with w_0 the
    braking-equivalent speed at the sample) and any w_hat >= w_hat(0) (w_hat only grows);
    at the switch the car stands (v = 0) with -b <= a <= min(a_top, 0) (it stopped, or is
    about to move off when a reaches 0).  Claim: J's conjunct w <= w_hat holds there and
    throughout the standing phase that follows (w = (a' + b) tau <= w_hat for every a'
    between a and any input u <= a_top), and when the car moves off (a' = 0, which needs
    an input > 0, so a_top >= 0) w = b tau <= w_hat; so J holds across every switch,
    and the moving phase resumes from a state satisfying J (5b's premises carry it)."""
    lp = Loop(config, world)
    ops = fresh_ops()
    v0, a0, a_top, a, a_next, u, w_hat, e = reals("v0 a0 a_top a a_next u w_hat E")
    tau, tau_ok = lp.lag()
    b = lp.b
    segments = [(a_top, lp.vp.period)]
    w0, start = vmax.starting_speeds(v0, a0, segments, lp.vp, ops, tau=tau)
    claim = z3.And(
        (a + b) * tau <= w_hat,
        (a_next + b) * tau <= w_hat,
        z3.Implies(a_top >= 0, b * tau <= w_hat),
        real(w0) <= real(start),
    )
    assume = [
        tau_ok,
        a0 >= -b,
        a0 <= a_top,
        a_top <= lp.a_m,
        v0 >= 0,
        w_hat >= real(start),
        a >= -b,
        a <= a_top,
        a <= 0,
        u >= -b,
        u <= a_top,
        e > 0,
        e <= 1,
        a_next == u + (a - u) * e,
    ]
    show = {"v0": v0, "a0": a0, "a_top": a_top, "a": a, "u": u, "tau": tau}
    return Query(ops, assume, claim, show)


def controller_request(config: Config) -> Query:
    """Assume any automaton level, measured gap, speed >= 0, acceleration and lead speed
    >= 0, any age >= 0, pending requests in [-b, a_m] and ANY MPC output: v_mpc, u_mpc
    and the success flag are free.  Claim: the request of ``hybrid.decide`` (reached
    through the glue ``measured``) is -b, or it lies in [-b, a_m] and passes the code's
    admissibility test on the code's bounds for these measurements."""
    ops = fresh_ops()
    p, dec, inputs, domain = symbolic_decision(config, ops)
    u = real(dec.accel)
    obs = SimpleNamespace(
        gap=inputs["gap"],
        ego_speed=inputs["v"],
        ego_accel=inputs["a_meas"],
        lead_speed=inputs["lead_speed"],
    )
    bnd = hybrid.state_bounds(p, uncertainty.measured(obs, ops), inputs["age"], ops)
    pending = [inputs[f"pending{i + 1}"] for i in range(p.vmax.pending_count)]
    ok = vmax.admissible(bnd, u, pending, p.vmax, ops)
    b = real(p.vmax.brake)
    claim = z3.Or(u == -b, z3.And(u >= -b, u <= real(p.vmax.max_accel), ok))
    return Query(ops, domain, claim, {**inputs, "request": u})


def safe_mode_request(config: Config) -> Query:
    """Assume any bounds the glue computes from measurements (any age), pending requests
    in the nominal range [-b_n, a_n], and any target speed, tracking reference and
    feedforward.  Claim: SAFE mode's request (``hybrid.safe_request``, what ``decide``
    sends in SAFE mode unless the emergency rule fires) is -b_n, or lies in [-b_n, a_n]
    and passes the *nominal* reach test (b_n = safe.nominal_brake, a_n =
    safe.nominal_accel): SAFE mode keeps the nominal invariant, so (with 8b-8e) the Safe
    Controller never needs more than nominal braking and U_n(v + (a + b_n) tau) < d,
    the paper's B(v) <= d for the car's actual speed and acceleration, with the lag
    (issue 9, item 6)."""
    ops = fresh_ops()
    p = exact_params(config)
    gap, v, a, lead, age, target, ref, ff = reals("gap v a_meas lead_speed age target ref ff")
    pending, pending_ok = pending_vars(p.nominal)
    obs = SimpleNamespace(gap=gap, ego_speed=v, ego_accel=a, lead_speed=lead)
    bnd = hybrid.state_bounds(p, uncertainty.measured(obs, ops), age, ops)
    u = real(hybrid.safe_request(p, bnd, pending, target, ref, ff, ops))
    b, top = real(p.nominal.brake), real(p.nominal.max_accel)
    ok = vmax.admissible(bnd, u, pending, p.nominal, ops)
    claim = z3.Or(u == -b, z3.And(u >= -b, u <= top, ok))
    assume = [v >= 0, lead >= 0, age >= 0, *pending_ok]
    show = {"gap": gap, "v": v, "a_meas": a, "target": target, "request": u}
    return Query(ops, assume, claim, show)


def bounds_sound(config: Config, world: World | None = None) -> Query:
    """Assume a true state (gap d, speed v >= 0, actuator state a in [-b, a_m], lag in
    the range) and measurements within the world's errors (module docstring).  Claim:
    the bounds the glue computes (``measured``, ``hybrid.state_bounds``) hold: d >= gap bound,
    v <= speed bound, a <= acceleration bound, the acceleration bound in [-b, a_m]."""
    lp = Loop(config, world)
    ops = fresh_ops()
    d, v, a = reals("d v a")
    obs = _observation()
    bnd = hybrid.state_bounds(lp.params, uncertainty.measured(obs, ops), 0.0, ops)
    claim = z3.And(
        d >= real(bnd.gap),
        v <= real(bnd.speed),
        a <= real(bnd.accel),
        real(bnd.accel) >= -lp.b,
        real(bnd.accel) <= lp.a_m,
        real(bnd.speed) >= 0,
    )
    assume = [v >= 0, a >= -lp.b, a <= lp.a_m, *lp.measurement(obs, d, v, a)]
    show = {"d": d, "v": v, "a": a, **{k: getattr(obs, k) for k in vars(obs)}}
    return Query(ops, assume, claim, show)


def speeds_sound(config: Config, world: World | None = None) -> Query:
    """Assume bounds (speed v_b >= 0, acceleration a_b in [-b, a_m]) that hold for a true
    state (0 <= v <= v_b, -b <= a <= a_b), a true lag in the world's range, pending
    requests and a request u in [-b, a_m].  Claim: the braking-equivalent speed and the
    start of its bound, as the code computes them for the test (speed v_b, acceleration
    a_b, lag actuator_lag_max, the controller's envelope), are at least the true ones
    (true v, a, tau under the world's envelope): 0 <= w <= w_b and w <= w_hat <= w_hat_b."""
    lp = Loop(config, world)
    ops = fresh_ops()
    vb, ab, v, a, u = reals("v_b a_b v a u")
    tau, tau_ok = lp.lag()
    history, history_ok = pending_vars(lp.world_vp)
    own = history[: lp.vp.pending_count]
    own += [z3.Real(f"pending{i + 1}") for i in range(len(own), lp.vp.pending_count)]
    own_ok = [z3.And(x >= -lp.b, x <= lp.a_m) for x in own]
    declared = vmax.envelope(u, own, lp.vp, ops)
    wb, hb = vmax.starting_speeds(vb, ab, declared, lp.vp, ops)
    wt, ht = vmax.starting_speeds(v, a, lp.envelope(u, history, ops), lp.vp, ops, tau=tau)
    wb, hb, wt, ht = real(wb), real(hb), real(wt), real(ht)
    assume = [
        vb >= 0,
        ab >= -lp.b,
        ab <= lp.a_m,
        v >= 0,
        v <= vb,
        a >= -lp.b,
        a <= ab,
        tau_ok,
        *history_ok,
        *own_ok,
        u >= -lp.b,
        u <= lp.a_m,
    ]
    claim = z3.And(wt >= 0, wt <= wb, wt <= ht, ht <= hb)
    show = {"v_b": vb, "a_b": ab, "v": v, "a": a, "u": u, "tau": tau}
    return Query(ops, assume, claim, show)


def test_is_reach(config: Config) -> Query:
    """Assume bounds (gap g, speed v_b >= 0, acceleration a_b in [-b, a_m]), pending
    requests and a request u in [-b, a_m].  Claim: when the code's admissibility test
    passes, the code's reach from the bounds under the controller's envelope is below the
    gap bound (the test is the reach bound, not some other rule)."""
    lp = Loop(config)
    ops = fresh_ops()
    g, vb, ab, u = reals("g v_b a_b u")
    pending, pending_ok = pending_vars(lp.vp)
    bnd = Bounds(g, vb, ab, real(0))
    passes = vmax.admissible(bnd, u, pending, lp.vp, ops)
    r = real(vmax.reach(vb, ab, vmax.envelope(u, pending, lp.vp, ops), lp.vp, ops))
    assume = [vb >= 0, ab >= -lp.b, ab <= lp.a_m, *pending_ok, u >= -lp.b, u <= lp.a_m]
    show = {"d0": g, "v0": vb, "a0": ab, "u": u, "reach": r}
    hints = [vb >= 15, u == lp.a_m, ab >= 0, vb * vb >= 2 * lp.b * g * 0.98]
    return Query(ops, assume, z3.Implies(passes, r < g), show, hints)


def reach_monotone(config: Config, world: World | None = None) -> Query:
    """Assume 0 <= w <= w', w <= w_hat <= w_hat', pending requests and a request u in
    [-b, a_m].  Claim: the code's reach over the world's envelope from (w, w_hat) is at
    most the code's reach over the controller's envelope from (w', w_hat').  With 5g and
    5h: if the admissibility test passes on sound bounds, R(true state, envelope(u, p),
    tau) <= R(bounds) < gap bound <= true gap (the test's margin only adds)."""
    lp = Loop(config, world)
    ops = fresh_ops()
    w, w2, h, h2, u = reals("w w2 w_hat w_hat2 u")
    history, history_ok = pending_vars(lp.world_vp)
    own = history[: lp.vp.pending_count]
    own += [z3.Real(f"pending{i + 1}") for i in range(len(own), lp.vp.pending_count)]
    own_ok = [z3.And(x >= -lp.b, x <= lp.a_m) for x in own]
    b = lp.vp.brake
    true_reach = vmax.reach_from(w, h, lp.envelope(u, history, ops), b, ops)
    bound_reach = vmax.reach_from(w2, h2, vmax.envelope(u, own, lp.vp, ops), b, ops)
    assume = [w >= 0, w <= w2, w <= h, h <= h2, *history_ok, *own_ok, u >= -lp.b, u <= lp.a_m]
    show = {"w": w, "w'": w2, "w_hat": h, "w_hat'": h2, "u": u}
    show |= {f"pending{i + 1}": x for i, x in enumerate(history)}
    return Query(ops, assume, real(true_reach) <= real(bound_reach), show)


def _shifted(
    lp: Loop, u: Z, pending: list[Z], ops: Z3Ops
) -> tuple[Segments, Segments, Segments]:
    """(envelope(u, p), its tail after the first period, next period's envelope(-b, p'))
    with p' = (u, p_1, ..., p_{n-1}) the pending requests one period later."""
    segments = lp.envelope(u, pending, ops)
    _, tail = lp.cut(segments, lp.period)
    after = [u, *pending[:-1]] if pending else []
    return segments, tail, lp.envelope(-lp.b, after, ops)


def reach_split(config: Config, world: World | None = None, nominal: bool = False) -> Query:
    """Assume w >= 0, w_hat >= 0, w_hat <= w_hat2, a request u and pending requests in
    [-b, a_m].  Claim, for the code's reach R over the world's envelope (the lemmas 5d
    instantiates): R(w, w_hat, envelope(u, p)) = U(w) + I_head(w_hat) + I_tail(w_hat at
    Delta) (splitting the integral at the next sample); R(w, w_hat, envelope(-b, p')) =
    U(w) + I_tail(w_hat) (next period's envelope is this one's tail); 0 <= I_tail(w_hat)
    <= I_tail(w_hat2)."""
    lp = Loop(config, world, nominal)
    ops = fresh_ops()
    w, h, h2, u = reals("w w_hat w_hat2 u")
    pending, pending_ok = pending_vars(lp.world_vp)
    segments, tail, nxt = _shifted(lp, u, pending, ops)
    head, _ = lp.cut(segments, lp.period)
    b = lp.vp.brake
    i_head, h_mid = lp.integral(head, h, ops)
    i_tail, _ = lp.integral(tail, h_mid, ops)
    tail_h, _ = lp.integral(tail, h, ops)
    tail_h2, _ = lp.integral(tail, h2, ops)
    stop = w * w / (2 * lp.b)
    claim = z3.And(
        real(vmax.reach_from(w, h, segments, b, ops)) == stop + i_head + i_tail,
        real(vmax.reach_from(w, h, nxt, b, ops)) == stop + tail_h,
        tail_h >= 0,
        tail_h <= tail_h2,
    )
    assume = [w >= 0, h >= 0, h <= h2, *pending_ok, u >= -lp.b, u <= lp.a_m]
    return Query(ops, assume, claim, {"w": w, "w_hat": h, "w_hat2": h2, "u": u})


class _Period:
    """The terms of one period (5d, 5k): envelope, contract, next sample's quantities."""

    def __init__(self, lp: Loop, ops: Z3Ops) -> None:
        self.d0, self.v0, self.a0, self.u, self.s, self.v1, self.a1, self.lead = reals(
            "d0 v0 a0 u travel v1 a1 lead_travel"
        )
        self.tau, tau_ok = lp.lag()
        self.pending, pending_ok = pending_vars(lp.world_vp)
        self.segments, self.tail, self.nxt = _shifted(lp, self.u, self.pending, ops)
        self.facts, self.parts = lp.contract(
            self.v0, self.a0, self.segments, self.tau, self.s, self.v1, self.a1, ops
        )
        self.after = [self.u, *self.pending[:-1]] if self.pending else []
        _, start1 = vmax.starting_speeds(self.v1, self.a1, self.nxt, lp.vp, ops, tau=self.tau)
        self.start1 = real(start1)
        self.domain = [
            tau_ok,
            *pending_ok,
            self.u >= -lp.b,
            self.u <= lp.a_m,
            self.v0 >= 0,
            self.a0 >= -lp.b,
            self.a0 <= lp.a_m,
        ]
        self.show = {
            "d0": self.d0,
            "v0": self.v0,
            "a0": self.a0,
            "u": self.u,
            "travel": self.s,
            "v1": self.v1,
            "a1": self.a1,
            "tau": self.tau,
            **{f"pending{i + 1}": x for i, x in enumerate(self.pending)},
        }


def next_start(config: Config, world: World | None = None, nominal: bool = False) -> Query:
    """Assume a state (v_0 >= 0, a_0 in [-b, a_m]), a lag in the range, a request and
    pending requests in [-b, a_m], and the plant contract for the period.  Claim: the
    start of the bound at the next sample, max(w_1, (a_top' + b) tau) as the code computes
    it for next period's envelope, is at most w_hat(Delta), and a_1 <= a_m."""
    lp = Loop(config, world, nominal)
    ops = fresh_ops()
    pe = _Period(lp, ops)
    claim = z3.And(pe.start1 <= pe.parts["w_hat"], pe.a1 <= lp.a_m)
    return Query(ops, [*pe.domain, *pe.facts], claim, pe.show)


def one_period(config: Config, world: World | None = None, nominal: bool = False) -> Query:
    """Assume Inv(d_0, v_0, a_0) for the pending requests p, a lag in the range, a
    request u in [-b, a_m] with R(v_0, a_0, envelope(u, p), tau) < d_0 (for u = -b this is
    Inv itself), the plant contract for the period under envelope(u, p), a lead travel
    l >= 0, and the lemmas 5j and 5k at this state.  Claim: the gap stays positive during
    the period (d_0 - U(w_0) - I_head > 0, which bounds the travel at every instant of
    it) and Inv(d_0 + l - s, v_1, a_1) holds for the next pending requests p' = (u, p_1,
    ..., p_{n-1}).  The reach terms enter as opaque values related by the lemmas, so z3
    is left the linear bookkeeping; 5j and 5k prove the lemmas for all values."""
    lp = Loop(config, world, nominal)
    ops = fresh_ops()
    pe = _Period(lp, ops)
    b = lp.vp.brake
    parts = pe.parts
    w0, w1 = parts["w0"], lp.w(pe.v1, pe.a1, pe.tau, ops)
    full = real(vmax.reach_from(w0, parts["start"], pe.segments, b, ops))
    nxt = real(vmax.reach_from(w1, pe.start1, pe.nxt, b, ops))
    i_tail, _ = lp.integral(pe.tail, parts["w_hat"], ops)
    i_next, _ = lp.integral(pe.tail, pe.start1, ops)
    u0, u1 = w0 * w0 / (2 * lp.b), w1 * w1 / (2 * lp.b)
    terms = {
        "R": full,
        "R_next": nxt,
        "I_head": parts["head"],
        "I_tail": i_tail,
        "I_next": i_next,
        "U0": u0,
        "U1": u1,
    }
    atoms = {name: z3.Real(name) for name in terms}
    pairs = [(term, atoms[name]) for name, term in terms.items()]

    def opaque(f: z3.BoolRef) -> z3.BoolRef:
        return z3.substitute(f, *pairs)

    x = atoms
    assume = [
        *pe.domain,
        opaque(lp.invariant(pe.d0, pe.v0, pe.a0, pe.pending, pe.tau, ops)),
        opaque(lp.reach(pe.v0, pe.a0, pe.segments, pe.tau, ops) < pe.d0),
        *[opaque(f) for f in pe.facts],
        pe.lead >= 0,
        # 5j at (w_0, w_hat(0)) and at (w_1, w_hat'(0)); 5k: w_hat'(0) <= w_hat(Delta)
        x["R"] == x["U0"] + x["I_head"] + x["I_tail"],
        x["R_next"] == x["U1"] + x["I_next"],
        x["I_next"] >= 0,
        x["I_next"] <= x["I_tail"],
        pe.a1 <= lp.a_m,
    ]
    claim = z3.And(
        pe.d0 - (x["U0"] + x["I_head"]) > 0,
        opaque(lp.invariant(pe.d0 + pe.lead - pe.s, pe.v1, pe.a1, pe.after, pe.tau, ops)),
    )
    return Query(ops, assume, claim, pe.show)


def initial_condition(config: Config, world: World | None = None, nominal: bool = False) -> Query:
    """Claim: the paper's start (gap 10 m, ego at rest with zero acceleration, the
    controller's initial pending requests a_m) satisfies Inv for every lag in the
    range, whatever the lead does."""
    lp = Loop(config, world, nominal)
    ops = fresh_ops()
    tau, tau_ok = lp.lag()
    pending = list(lp.params.initial_pending())
    world_pending = (pending + [lp.a_m] * lp.world_vp.pending_count)[: lp.world_vp.pending_count]
    claim = lp.invariant(real(INITIAL_GAP), real(0), real(0), world_pending, tau, ops)
    return Query(ops, [tau_ok], claim, {"tau": tau})


OBLIGATIONS = (
    Obligation("5a", "plant: exact discretisation satisfies the contract", discretised_contract),
    Obligation("5b", "plant: dI premises of J in both modes, any lag", differential_conditions),
    Obligation("5f", "plant: J across moving -> standing -> moving", switches),
    Obligation("5c", "controller: request is -b or admissible, any MPC output", controller_request),
    Obligation("5g", "glue: bounds from measurements hold for the true state", bounds_sound),
    Obligation("5h", "test: its speeds bound the true ones, any lag", speeds_sound),
    Obligation(
        "5l", "test: passing means reach below the gap bound", test_is_reach, replay=replay_stop
    ),
    Obligation("5i", "test: reach monotone, world envelope within the test's", reach_monotone),
    Obligation("5j", "reach: split at the next sample, next envelope = tail", reach_split),
    Obligation("5k", "plant: next sample's w_hat(0) within this w_hat(Delta)", next_start),
    Obligation("5d", "one period keeps Inv and a positive gap", one_period),
    Obligation("5e", "initial condition (gap 10 m, at rest) satisfies Inv", initial_condition),
    Obligation("8a", "SAFE mode: request is -b_n or nominally admissible", safe_mode_request),
    Obligation(
        "8b",
        "nominal rates: one period keeps the nominal invariant",
        lambda c: one_period(c, nominal=True),
    ),
    Obligation(
        "8c",
        "nominal rates: reach split and next envelope",
        lambda c: reach_split(c, nominal=True),
    ),
    Obligation(
        "8d", "nominal rates: next sample's bound start", lambda c: next_start(c, nominal=True)
    ),
    Obligation(
        "8e",
        "nominal rates: the paper's start satisfies the nominal invariant",
        lambda c: initial_condition(c, nominal=True),
    ),
)
