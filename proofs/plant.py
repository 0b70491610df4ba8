"""Obligations 5a, 5b, 5f, 5k: the plant contract, for a lag that changes and a grade.

With b the emergency braking request, b_e = b - push, kappa = tau_max - tau_min and
u_bar(t) the envelope of the applied input (non-increasing; :mod:`safeacc.proofs.world`),
the braking-equivalent speed of the true state is

    w = v + (a + b) tau_max + kappa max(0, u_bar(t) - a)

(the code's :func:`safeacc.core.vmax.braking_speed`, evaluated with the world's
constants).  Let G = p + U(w), U(w) = w^2 / (2 b_e).  For an input history under the
envelope, with w_hat(t) = max(w_0, w_s) + integral of max(u_bar + push, 0) and G_hat(t) =
G(0) + integral of (b + u_bar) / b_e w_hat, the conjunction

    J(t):  -b <= a <= a_top,   w <= w_hat,   G <= G_hat

(a_top = max(a_0, max u_bar), w_s = (a_top + b) tau_max) holds throughout: 5b proves the
premises of the differential-invariant rule (dI, dC of differential dynamic logic) for
J, at every instant, for every value the lag tau(t), the input u(t) <= u_bar(t) and the
grade's part gamma(t) <= push may take there, moving and standing still.  Because the
premises hold pointwise for every value in the ranges, they hold along any measurable
tau(t), u(t), gamma(t) (the dI rule for a differential inclusion).  w is continuous in
the state, and the envelope's bound only steps down (w only drops there); 5f checks the
switches between moving and standing still.  So at the next sample (s the travel, v_1,
a_1, and w_1 with its credit at the bound just after the sample):

    s + U(w_1) <= U(w_0) + I_head,   w_1 <= w_hat(Delta),   -b <= a_1 <= a_top,

I_head the integral over the first Delta of the envelope: the "plant contract" the
closed loop's obligations assume (:meth:`safeacc.proofs.world.Loop.contract`).  5a checks
it on the exact discretisation (eq. 4-5) for a constant lag, input and grade (a
cross-check of the differential argument where a closed form exists; for a lag that
changes, 5b is the proof); 5k
bounds the start of next period's bound.

Not re-proved here: the dI rule itself, and that tau(t), u(t), gamma(t) are measurable.
"""

from __future__ import annotations

import z3

from safeacc.core import vmax
from safeacc.core.config import Config
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import fresh_ops, reals
from safeacc.proofs.world import Loop, Period, World
from safeacc.proofs.z3ops import real


def discretised_contract(config: Config, world: World | None = None) -> Query:
    """Assume v_0 >= 0, actuator state a_0 and input u in [-b, a_m], a constant lag tau in
    the range (the braking-equivalent speed taken at that lag, w = v + (a + b) tau: the
    world in which the lag is that constant) with E = exp(-Delta / tau) in its certified
    enclosure, the grade's part at its largest, push (downhill: travel and w_1 grow with
    it, the bounds do not), the car moving all period (the closed form has no standstill:
    v_1 >= 0), and a next bound u' in [-b, u].
    Claim: the exact discretisation (eq. 4-5, plus gamma t) satisfies the plant contract
    for the constant envelope (u over Delta): a_1 in [-b, max(a_0, u)], w_1 <= w_hat(Delta),
    travel + U(w_1) <= U(w_0) + integral; and travel + U(w_1) <= R(v_0, a_0, u) (the code's
    reach with the world's constants)."""
    ops = fresh_ops()
    v0, a0, u, nxt = reals("v0 a0 u u_next")
    tau, tau_ok = Loop(config, world).lag()
    # The closed form exists for a constant lag: the contract is checked in the world
    # whose lag is that constant (w with tau, no credit); 5b covers a lag that changes.
    lp = Loop(config, world).at_constant_lag(tau)
    # The travel and w_1 grow with the grade's part and the contract's bounds do not
    # depend on it, so the contract at the largest part, push, implies it at every
    # smaller constant part (z3 times out with the part as a free variable).
    gamma = lp.push
    e, e_ok = lp.decay(tau, lp.period, "E")
    om, dt = 1 - e, lp.dt
    travel = v0 * dt + (u + gamma) * dt**2 / 2 + (a0 - u) * tau * (dt - tau * om)
    v1 = v0 + (u + gamma) * dt + (a0 - u) * tau * om
    a1 = u + (a0 - u) * e
    segments = [(u, lp.world_vp.period)]
    facts, parts = lp.contract(v0, a0, segments, nxt, travel, v1, a1, ops)
    claim = z3.And(
        *facts[2:],
        travel + lp.stop_bound(parts["w1"]) <= lp.reach(v0, a0, segments, ops),
    )
    assume = [
        *lp.state_domain(v0, a0, u),
        v1 >= 0,
        nxt >= -lp.b,
        nxt <= u,
        tau_ok,
        *e_ok,
    ]
    show = {"v0": v0, "a0": a0, "u": u, "tau": tau, "E": e}
    return Query(ops, assume, claim, show)


def differential_conditions(config: Config, world: World | None = None) -> Query:
    """Assume the lag tau in the range, an envelope bound u_bar in [-b, a_m], an input u in
    [-b, u_bar], the grade's part gamma <= push, speed v >= 0, an actuator state a with
    -b <= a <= a_top and u_bar <= a_top, and w <= w_hat, at one instant.  Claim, with w =
    v + (a + b) tau_max + kappa max(0, u_bar - a), U = w^2 / (2 b_e), w_hat' = max(u_bar +
    push, 0) and G_hat' = (b + u_bar) / b_e w_hat (the premises of dI for J): moving (p' =
    v, v' = a + gamma, a' = (u - a) / tau): w' <= u_bar + push, (w_hat - w)' >= 0 and
    (G_hat - G)' >= 0; standing still (v = 0, v' = 0, a' as before): w <= (a_top + b)
    tau_max and (G_hat - G)' >= 0; in both modes a(t) = u + (a_s - u) E (E in (0, 1])
    stays between a_s and u; braking as hard as the world applies a request of -b (u =
    u_bar = -min(b, max_brake, friction)), G' <= 0 in both modes (the car stops within
    U(w): the brakes the road delivers suffice)."""
    lp = Loop(config, world)
    ops = fresh_ops()
    v, a, a_top, a_s, u, ubar, gamma, w_hat, e = reals("v a a_top a_start u u_bar gamma w_hat E")
    tau, tau_ok = lp.lag()
    b, rate, push = lp.b, lp.rate, lp.push
    tau_max = q_world(lp, "lag_max")
    tau_min = q_world(lp, "lag_min")
    w = lp.w(v, a, ubar, ops)
    a_dot = (u - a) / tau
    # d/dt of (a + b) tau_max + kappa max(0, u_bar - a): the credit moves with a only
    # where it is active (a < u_bar); between the envelope's steps u_bar is constant.
    slope = z3.If(a < ubar, tau_min, tau_max)
    moving_w_dot = a + gamma + slope * a_dot
    still_w_dot = slope * a_dot
    moving_g_dot = v + w * moving_w_dot / rate
    still_g_dot = w * still_w_dot / rate
    g_hat_dot = (b + ubar) / rate * w_hat
    w_hat_dot = ops.max(ubar + push, 0)
    lagged = u + (a_s - u) * e
    # The code's w is the form whose derivative is taken here (a mutated credit or lag
    # term in vmax.braking_speed would otherwise escape the dI premises).
    closed_form = v + (a + b) * tau_max + (tau_max - tau_min) * z3.If(ubar > a, ubar - a, 0)
    claim = z3.And(
        w == closed_form,
        moving_w_dot <= ubar + push,
        w_hat_dot - moving_w_dot >= 0,
        g_hat_dot - moving_g_dot >= 0,
        z3.Implies(v == 0, z3.And(w <= (a_top + b) * tau_max, g_hat_dot - still_g_dot >= 0)),
        z3.Or(z3.And(a_s <= lagged, lagged <= u), z3.And(u <= lagged, lagged <= a_s)),
        z3.Implies(
            z3.And(u == lp.hardest, ubar == lp.hardest),
            z3.And(moving_g_dot <= 0, still_g_dot <= 0),
        ),
    )
    assume = [
        tau_ok,
        u >= -b,
        u <= ubar,
        ubar <= lp.a_m,
        ubar <= a_top,
        gamma <= push,
        v >= 0,
        a >= -b,
        a <= a_top,
        w <= w_hat,
        e > 0,
        e <= 1,
    ]
    show = {"v": v, "a": a, "u": u, "u_bar": ubar, "tau": tau, "gamma": gamma, "w_hat": w_hat}
    return Query(ops, assume, claim, show)


def q_world(lp: Loop, name: str) -> z3.ArithRef:
    """A field of the world (a Fraction) as an exact z3 rational."""
    x = getattr(lp.world, name)
    return z3.Q(x.numerator, x.denominator)


def switches(config: Config, world: World | None = None) -> Query:
    """Moving, then standing still (and moving again) within a period: the step the
    differential-invariant argument needs at each switch of the plant's mode.  Assume a
    lag in the range, a_0 and a_top with -b <= a_0 <= a_top <= a_m, v_0 >= 0, an envelope
    bound u_bar in [-b, a_top], the bound's start w_hat(0) = max(w_0, (a_top + b) tau_max)
    (the code's, with w_0 the braking-equivalent speed at the sample) and any w_hat >=
    w_hat(0) (w_hat only grows); at the switch the car stands (v = 0) with -b <= a <=
    a_top (it stopped, or is about to move off when a + gamma reaches 0).  Claim: J's
    conjunct w <= w_hat holds there and throughout the standing phase that follows (for
    every a' between a and any input u <= u_bar), so also when the car moves off; and
    w_0 <= w_hat(0).  So J holds across every switch, and the moving phase resumes from a
    state satisfying J (5b's premises carry it)."""
    lp = Loop(config, world)
    ops = fresh_ops()
    v0, a0, a_top, ubar, a, a_next, u, w_hat, e = reals("v0 a0 a_top u_bar a a_next u w_hat E")
    tau, tau_ok = lp.lag()
    b = lp.b
    segments = [(a_top, lp.world_vp.period)]
    w0, start = vmax.starting_speeds(v0, a0, segments, lp.world_vp, ops)
    claim = z3.And(
        lp.w(real(0), a, ubar, ops) <= w_hat,
        lp.w(real(0), a_next, ubar, ops) <= w_hat,
        real(w0) <= real(start),
    )
    assume = [
        tau_ok,
        a0 >= -b,
        a0 <= a_top,
        a_top <= lp.a_m,
        ubar >= -b,
        ubar <= a_top,
        v0 >= 0,
        w_hat >= real(start),
        a >= -b,
        a <= a_top,
        u >= -b,
        u <= ubar,
        e > 0,
        e <= 1,
        a_next == u + (a - u) * e,
    ]
    show = {"v0": v0, "a0": a0, "a_top": a_top, "a": a, "u": u, "tau": tau}
    return Query(ops, assume, claim, show)


def next_start(config: Config, world: World | None = None, nominal: bool = False) -> Query:
    """Assume a state (v_0 >= 0, a_0 in [-b, a_m]), a request and pending requests in
    [-b, a_m], and the plant contract for the period.  Claim: the start of the bound at
    the next sample, max(w_1, (a_top' + b) tau_max) as the code computes it for next
    period's envelope, is at most w_hat(Delta), and a_1 <= a_m."""
    lp = Loop(config, world, nominal)
    ops = fresh_ops()
    pe = Period(lp, ops)
    claim = z3.And(pe.start1 <= pe.parts["w_hat"], pe.a1 <= lp.a_m)
    return Query(ops, [*pe.domain, *pe.facts], claim, pe.show)


OBLIGATIONS = (
    Obligation("5a", "plant: exact discretisation satisfies the contract", discretised_contract),
    Obligation("5b", "plant: dI premises of J, any lag, grade, input", differential_conditions),
    Obligation("5f", "plant: J across moving -> standing -> moving", switches),
    Obligation("5k", "plant: next sample's w_hat(0) within this w_hat(Delta)", next_start),
)
