"""The world the proofs assume, and the symbolic constants of the closed loop.

The world (:class:`World`, by default what ``[uncertainty]`` declares)
-----------------------------------------------------------------------
* The car ahead never reverses; it may stop instantly at any moment (an accident), or,
  when ``lead_brake_max`` declares b_L > 0, it brakes at most at b_L (then the point
  where it would stop, x_l + v_l^2 / (2 b_L), never moves back: 5o).
* The ego is the lag model a' = (u - a) / tau(t) (paper eq. 3) with a lag tau(t) that
  may change at any time inside [actuator_lag_min, actuator_lag_max] (any measurable
  function: faster when the actuator applies than when it releases, switching every
  period, adversarial); the vehicle applies the request clipped to [-max_brake,
  max_accel], and the road delivers at least ``brake_min`` of a braking request (less
  than asked is applied when asked for more); the speed obeys v' = a + gamma(t), the
  grade's part gamma at most ``push`` = g |grade_min| (any measurable function of time
  below it); the car does not reverse (at v = 0 it stands while a + gamma <= 0).
* Each request reaches the actuator at most ``latency`` L after the sample it was
  computed from; requests arrive in order and until one arrives the previous keeps
  acting.  So the request issued i periods ago can act until L - (i - 1) Delta after
  the present sample (:func:`safeacc.core.vmax.envelope`).
* Measurements err by at most the declared bounds: |gap_m - d| <= gap_error,
  |v_m - v| <= ego_speed_error with v_m >= 0, |a_m - a_seen| <= ego_accel_error where
  a_seen is the actuator state a, or 0 for a car standing still with a <= 0 (what
  :class:`safeacc.core.model.Plant` reports).  The lead speed: |lead_m - v_l| <=
  lead_speed_error with lead_m >= 0.

:class:`Loop` holds the symbolic constants of one configuration and world, the world's
envelope of the applied input and its reach, the invariant and the plant contract the
obligations share (:mod:`safeacc.proofs.plant`, :mod:`safeacc.proofs.controller`,
:mod:`safeacc.proofs.closed_loop`).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from fractions import Fraction
from types import SimpleNamespace
from typing import Any

import z3

from safeacc.core import vmax
from safeacc.core.config import GRAVITY, Config
from safeacc.proofs.symbols import (
    exact,
    exact_params,
    exp_neg_enclosure,
    pending_vars,
    q,
    reals,
)
from safeacc.proofs.z3ops import Z3Ops, real

Z = Any
"""A z3 term or a number (the proofs' Ops values)."""
Segments = list[tuple[Any, Any]]
"""An input envelope: (u_bar, duration) pieces (:func:`safeacc.core.vmax.envelope`)."""


@dataclasses.dataclass(frozen=True)
class World:
    """What the proofs assume of the world: the errors, latency, lag range, the grade's
    push and the brakes the road delivers (exact rationals, SI units).

    Normally the declared ``[uncertainty]``; the negative controls
    (:mod:`safeacc.proofs.negative`) let the world exceed what the controller declares.
    """

    latency: Fraction
    gap_error: Fraction
    speed_error: Fraction
    accel_error: Fraction
    lag_min: Fraction
    lag_max: Fraction
    push: Fraction
    """[m/s^2]: the most the grade adds to the acceleration, g |grade_min|."""
    friction: Fraction
    """[m/s^2]: the least deceleration the road delivers of a braking request."""
    lead_speed_error: Fraction = Fraction(0)
    """[m/s]: bound on |measured lead speed - true lead speed|."""
    lead_brake: Fraction = Fraction(0)
    """b_L [m/s^2]: the car ahead's hardest braking; 0: no bound (it may stop dead)."""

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
            push=exact(GRAVITY) * exact(max(-u.grade_min, 0.0)),
            friction=exact(u.brake_min),
            lead_speed_error=exact(u.lead_speed_error),
            lead_brake=exact(u.lead_brake_max),
        )


def fraction(x: object) -> Fraction:
    """A constant (float or z3 rational) as a Fraction."""
    if isinstance(x, z3.ExprRef):
        x = z3.simplify(x)
        if not isinstance(x, z3.RatNumRef):
            raise TypeError(f"not a rational constant: {x}")
        return Fraction(x.numerator_as_long(), x.denominator_as_long())
    return exact(float(x))  # type: ignore[arg-type]


def observation(prefix: str = "") -> SimpleNamespace:
    """Measurements as free variables, named ``{prefix}gap_m`` etc."""
    gap, v, a, lead = reals(f"{prefix}gap_m {prefix}v_m {prefix}a_m {prefix}lead_m")
    return SimpleNamespace(gap=gap, ego_speed=v, ego_accel=a, lead_speed=lead)


class Loop:
    """The symbolic constants of the closed loop for one configuration and world.

    ``vp`` are the constants the controller declares (exact rationals); ``world_vp`` the
    same functions' constants for the world: its latency (which earlier requests still
    act), its lag range (tau_max and the spread kappa) and its grade's push.  The true
    state's braking-equivalent speed and reach are the code's functions evaluated with
    ``world_vp``.
    """

    def __init__(self, config: Config, world: World | None = None, nominal: bool = False) -> None:
        self.config = config
        self.world = world or World.declared(config)
        self.params = exact_params(config)
        # the out-of-nominal reach (b, a_m), or SAFE mode's nominal one (b_n, a_n)
        self.vp = self.params.nominal if nominal else self.params.vmax
        self.b = real(self.vp.brake)
        self.a_m = real(self.vp.max_accel)
        self.period = exact(config.control.period)
        self.dt = q(self.period)
        w = self.world
        self.world_vp = dataclasses.replace(
            self.vp,
            latency=q(w.latency),
            pending_count=vmax.pending_requests(float(w.latency), float(self.period)),
            tau=q(w.lag_max),
            lag_spread=q(w.lag_max - w.lag_min),
            push=q(w.push),
        )
        self.rate = real(self.world_vp.rate)
        """b_e = b - push [m/s^2]: the deceleration the world guarantees for -b."""
        self.push = q(w.push)
        # what the vehicle applies: the brakes up to max_brake, the road at least friction
        self.applied_low = -min(exact(config.vehicle.max_brake), w.friction)
        self.applied_high = exact(config.vehicle.max_accel)
        self.hardest = q(max(-fraction(self.vp.brake), self.applied_low))
        """The hardest braking the world applies when asked for -b [m/s^2]: -min(b,
        max_brake, friction)."""

    def at_constant_lag(self, tau: z3.ArithRef) -> Loop:
        """This loop in the world whose lag is the constant ``tau`` (a z3 term in the
        range): the true state's w and reach taken at tau, no credit (5a)."""
        other = copy.copy(self)
        other.world_vp = dataclasses.replace(self.world_vp, tau=tau, lag_spread=real(0))
        return other

    # -- the lag ----------------------------------------------------------------
    def lag(self, name: str = "tau") -> tuple[z3.ArithRef, z3.BoolRef]:
        """The lag at one instant, any value of the world's range."""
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
    def w(self, v: Z, a: Z, ubar: Z, ops: Z3Ops) -> z3.ArithRef:
        """The true braking-equivalent speed under the envelope's bound ``ubar``."""
        return real(vmax.braking_speed(v, ops.max(a, -self.b), ubar, self.world_vp, ops))

    def stop_bound(self, w: Z) -> z3.ArithRef:
        """U(w) = w^2 / (2 b_e) [m]."""
        return w * w / (2 * self.rate)

    def lead_credit(self, lead: Z) -> z3.ArithRef:
        """The car ahead's stopping distance in the world, v_l^2 / (2 b_L) [m] (0 when it
        may stop dead): the true room before its stopping point is the gap plus this."""
        if not self.world.lead_brake:
            return real(0)
        return lead * lead / (2 * q(self.world.lead_brake))

    def reach(self, v: Z, a: Z, segments: Segments, ops: Z3Ops) -> z3.ArithRef:
        """The true state's reach under the world's envelope ``segments``."""
        return real(vmax.reach(v, a, segments, self.world_vp, ops))

    def envelope(self, u: Z, pending: Sequence[Z], ops: Z3Ops) -> Segments:
        """The world's envelope of the *applied* input: the code's function with the
        world's latency, each bound clipped to what the vehicle and the road apply,
        [-min(max_brake, friction), max_accel] (the identity for requests in [-b, a_m]
        when b <= friction and b <= max_brake)."""
        segments = vmax.envelope(u, pending, self.world_vp, ops)
        low, high = q(self.applied_low), q(self.applied_high)
        return [(ops.min(ops.max(ubar, low), high), t) for ubar, t in segments]

    def state_domain(self, v: Z, a: Z, *inputs: Z) -> list[z3.BoolRef]:
        """v >= 0, a in [-b, a_m] and every input (a request, an envelope bound) in [-b,
        a_m]: the domain of a state and the inputs acting on it."""
        out = [v >= 0, a >= -self.b, a <= self.a_m]
        for u in inputs:
            out += [u >= -self.b, u <= self.a_m]
        return out

    def invariant(self, d: Z, v: Z, a: Z, pending: Sequence[Z], ops: Z3Ops) -> z3.BoolRef:
        """Inv: "if every request from now on is -b, the car stops before the place where
        the car ahead is now": v >= 0, -b <= a <= a_m, R(envelope(-b, pending)) < d."""
        r = self.reach(v, a, self.envelope(-self.b, pending, ops), ops)
        return z3.And(v >= 0, a >= -self.b, a <= self.a_m, r < d)

    # -- the plant contract -------------------------------------------------------
    def cut(self, segments: Segments, at: Fraction) -> tuple[Segments, Segments]:
        """(head, tail): the segments of the first ``at`` seconds and the rest."""
        head: Segments = []
        tail: Segments = []
        t = Fraction(0)
        for ubar, duration in segments:
            d = fraction(duration)
            if t >= at:
                tail.append((ubar, q(d)))
            elif t + d <= at:
                head.append((ubar, q(d)))
            else:
                head.append((ubar, q(at - t)))
                tail.append((ubar, q(t + d - at)))
            t += d
        return head, tail

    def integral(self, segments: Segments, w_hat: Z, ops: Z3Ops) -> tuple[z3.ArithRef, z3.ArithRef]:
        """(integral of (b + u_bar) / b_e w_hat over ``segments``, w_hat at their end) from
        the bound's value ``w_hat`` at their start, w_hat' = max(u_bar + push, 0) (the
        proof's own accumulation, independent of :func:`safeacc.core.vmax.reach_from`)."""
        b, rate, push = self.b, self.rate, self.push
        total = real(0)
        for ubar, duration in segments:
            rise = ops.max(ubar + push, 0)
            total = total + (b + ubar) / rate * (w_hat * duration + rise * duration**2 / 2)
            w_hat = w_hat + rise * duration
        return total, w_hat

    def contract(
        self, v0: Z, a0: Z, segments: Segments, next_bound: Z, s: Z, v1: Z, a1: Z, ops: Z3Ops
    ) -> tuple[list[z3.BoolRef], dict[str, Z]]:
        """The plant over the first period under ``segments`` (module docstring of
        :mod:`safeacc.proofs.plant`): the assumptions on the travel ``s`` and the next
        state (v1, a1), and the pieces (head integral, w_hat at Delta, w_0 and w_hat(0))
        for the claims.  ``next_bound`` is the envelope's bound just after the next
        sample (next period's first), where w_1's credit is taken."""
        b = self.b
        head, _ = self.cut(segments, self.period)
        head_top = ops.max(a0, -b)
        for ubar, _ in head:
            head_top = ops.max(head_top, ubar)
        w0, start = vmax.starting_speeds(v0, a0, segments, self.world_vp, ops)
        w0, start = real(w0), real(start)
        integral, w_hat = self.integral(head, start, ops)
        w1 = self.w(v1, a1, next_bound, ops)
        facts = [
            s >= 0,
            v1 >= 0,
            a1 >= -b,
            a1 <= head_top,
            w1 <= w_hat,
            s + self.stop_bound(w1) <= self.stop_bound(w0) + integral,
        ]
        return facts, {"head": integral, "w_hat": w_hat, "w0": w0, "w1": w1, "start": start}

    def measurement(
        self, obs: SimpleNamespace, d: Z, v: Z, a: Z, lead: Z = None
    ) -> list[z3.BoolRef]:
        """The world's measurement model (module docstring) for true (d, v, a) and, when
        given, the true lead speed ``lead`` >= 0."""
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
            *(
                []
                if lead is None
                else [
                    lead >= 0,
                    obs.lead_speed - lead <= q(w.lead_speed_error),
                    lead - obs.lead_speed <= q(w.lead_speed_error),
                ]
            ),
        ]


def shifted(lp: Loop, u: Z, pending: list[Z], ops: Z3Ops) -> tuple[Segments, Segments, Segments]:
    """(envelope(u, p), its tail after the first period, next period's envelope(-b, p'))
    with p' = (u, p_1, ..., p_{n-1}) the pending requests one period later."""
    segments = lp.envelope(u, pending, ops)
    _, tail = lp.cut(segments, lp.period)
    after = [u, *pending[:-1]] if pending else []
    return segments, tail, lp.envelope(-lp.b, after, ops)


class Period:
    """The terms of one period (5d, 5k, 5m): envelope, contract, next sample's quantities,
    for a state (d_0, v_0, a_0), a request u and the world's pending requests."""

    def __init__(self, lp: Loop, ops: Z3Ops, request: object = None) -> None:
        self.d0, self.v0, self.a0, self.u, self.s, self.v1, self.a1, self.lead = reals(
            "d0 v0 a0 u travel v1 a1 lead_travel"
        )
        if request is not None:
            self.u = real(request)
        self.pending, pending_ok = pending_vars(lp.world_vp)
        self.segments, self.tail, self.nxt = shifted(lp, self.u, self.pending, ops)
        self.facts, self.parts = lp.contract(
            self.v0, self.a0, self.segments, self.nxt[0][0], self.s, self.v1, self.a1, ops
        )
        self.after = [self.u, *self.pending[:-1]] if self.pending else []
        _, start1 = vmax.starting_speeds(self.v1, self.a1, self.nxt, lp.world_vp, ops)
        self.start1 = real(start1)
        self.domain = [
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
            **{f"pending{i + 1}": x for i, x in enumerate(self.pending)},
        }
