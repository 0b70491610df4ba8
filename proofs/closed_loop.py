"""Obligations 5j, 5d, 5e, 5m, 5n, 5o, 5p: the sampled closed loop is safe for the car as
it runs.

The safety invariant
--------------------
With b the emergency braking request, the world's constants (:mod:`safeacc.proofs.world`)
and the pending requests p_1..p_n, the invariant at a sample is

    Inv:   v >= 0,  -b <= a <= a_m,  R(v, a, envelope(-b, p)) < d,

"if every request from now on is -b, the car stops before the place where the car ahead
is now" (R: :func:`safeacc.core.vmax.reach`, the code's function, with the world's lag
range, grade and latency; the envelope the world's, of the applied input).

The argument
------------
For the request u the code sends, 5c, 5g (with 7a), 5l, 5h and 5i
(:mod:`safeacc.proofs.controller`) give u = -b or R(true state, envelope(u, p)) < d; with
Inv the former is the latter for u = -b.  5d then gives Inv at the next sample, from the
plant contract (5a, 5b, 5f behind it, :mod:`safeacc.proofs.plant`) and the lemmas 5j and
5k.  So every state that satisfies Inv at a sample satisfies it at every later sample,
and the gap stays positive in between, for any MPC output, any lead in the class, any
lag that changes inside its range, any grade down to the declared one, the brakes the
road delivers.

A car ahead whose braking is bounded (``uncertainty.lead_brake_max`` = b_L): d is then
the *room* before the point where it would stop, gap + v_l^2 / (2 b_L) (the code's
:func:`safeacc.core.vmax.room` is below the true one: 5g, 7a, 9a).  5o shows that point
never moves back, so 5d's and 5n's lead travel l >= 0 is that point's, and the argument
above holds word for word for the room.  The room being above the ego's stopping bound
does not by itself keep the gap positive; 5p does: where the gap would reach 0, the room
exceeding U(w) >= v^2 / (2 b_e) >= v^2 / (2 b_L) makes the car ahead the faster, so the
gap (positive where the loop starts: 5m asks for a positive gap bound) grows there.

Where the loop starts: 5m shows that every measured state the engage check passes
(:func:`safeacc.core.hybrid.engage_check`: braking from now on is admissible whatever is
still in flight) satisfies Inv for every true state consistent with it, so the
controller may take over there: at speed, behind a car at any distance, or when the
monitor comes up mid-drive; 5e that the paper's start (gap 10 m, at rest) passes it.
Outside the invariant no request is admissible and the request is -b; 5n shows that
braking at -b then never lets the invariant's margin d - R shrink: it grows by at least
what the car ahead travels, so the loop re-enters the invariant (and 5d takes over) as
soon as the car ahead has driven the deficit.  If it stops dead first, nothing promises
that the gap stays positive: no controller could.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import z3

from safeacc.core import hybrid, uncertainty, vmax
from safeacc.core.config import Config
from safeacc.core.uncertainty import Measured
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import exact_params, fresh_ops, pending_vars, q, reals
from safeacc.proofs.world import Loop, Period, World, observation, shifted
from safeacc.proofs.z3ops import Z3Ops, real
from safeacc.sim.scenarios import INITIAL_GAP


def reach_split(config: Config, world: World | None = None, nominal: bool = False) -> Query:
    """Assume w >= 0, w_hat >= 0, w_hat <= w_hat2, a request u and pending requests in
    [-b, a_m].  Claim, for the code's reach R over the world's envelope (the lemmas 5d
    instantiates): R(w, w_hat, envelope(u, p)) = U(w) + I_head(w_hat) + I_tail(w_hat at
    Delta) (splitting the integral at the next sample); R(w, w_hat, envelope(-b, p')) =
    U(w) + I_tail(w_hat) (next period's envelope is this one's tail); 0 <= I_tail(w_hat)
    <= I_tail(w_hat2); and next period's first bound is at most this envelope's bound at
    the sample (the envelope only steps down there)."""
    lp = Loop(config, world, nominal)
    ops = fresh_ops()
    w, h, h2, u = reals("w w_hat w_hat2 u")
    pending, pending_ok = pending_vars(lp.world_vp)
    segments, tail, nxt = shifted(lp, u, pending, ops)
    head, _ = lp.cut(segments, lp.period)
    i_head, h_mid = lp.integral(head, h, ops)
    i_tail, _ = lp.integral(tail, h_mid, ops)
    tail_h, _ = lp.integral(tail, h, ops)
    tail_h2, _ = lp.integral(tail, h2, ops)
    stop = lp.stop_bound(w)
    vp = lp.world_vp
    claim = z3.And(
        real(vmax.reach_from(w, h, segments, vp, ops)) == stop + i_head + i_tail,
        real(vmax.reach_from(w, h, nxt, vp, ops)) == stop + tail_h,
        tail_h >= 0,
        tail_h <= tail_h2,
        real(nxt[0][0]) <= real(head[-1][0]),
    )
    assume = [w >= 0, h >= 0, h <= h2, *pending_ok, u >= -lp.b, u <= lp.a_m]
    return Query(ops, assume, claim, {"w": w, "w_hat": h, "w_hat2": h2, "u": u})


def _opaque_terms(
    lp: Loop, pe: Period, ops: Z3Ops
) -> tuple[dict[str, Any], Callable[[Any], Any], list[z3.BoolRef]]:
    """The reach terms of one period as opaque atoms related by the lemmas 5j and 5k:
    (atoms by name, the substitution, the lemma facts), so z3 is left the linear
    bookkeeping of 5d and 5n."""
    parts = pe.parts
    w0, w1 = parts["w0"], parts["w1"]
    vp = lp.world_vp
    terms = {
        "R": real(vmax.reach_from(w0, parts["start"], pe.segments, vp, ops)),
        "R_next": real(vmax.reach_from(w1, pe.start1, pe.nxt, vp, ops)),
        "I_head": parts["head"],
        "I_tail": lp.integral(pe.tail, parts["w_hat"], ops)[0],
        "I_next": lp.integral(pe.tail, pe.start1, ops)[0],
        "U0": lp.stop_bound(w0),
        "U1": lp.stop_bound(w1),
    }
    atoms = {name: z3.Real(name) for name in terms}
    pairs = [(term, atoms[name]) for name, term in terms.items()]

    def opaque(f: z3.BoolRef) -> z3.BoolRef:
        return z3.substitute(f, *pairs)

    x = atoms
    lemmas = [
        # 5j at (w_0, w_hat(0)) and at (w_1, w_hat'(0)); 5k: w_hat'(0) <= w_hat(Delta)
        x["R"] == x["U0"] + x["I_head"] + x["I_tail"],
        x["R_next"] == x["U1"] + x["I_next"],
        x["I_next"] >= 0,
        x["I_next"] <= x["I_tail"],
        pe.a1 <= lp.a_m,
    ]
    return atoms, opaque, lemmas


def one_period(config: Config, world: World | None = None, nominal: bool = False) -> Query:
    """Assume Inv(d_0, v_0, a_0) for the pending requests p, a request u in [-b, a_m] with
    R(v_0, a_0, envelope(u, p)) < d_0 (for u = -b this is Inv itself), the plant contract
    for the period under envelope(u, p), a lead travel l >= 0, and the lemmas 5j and 5k
    at this state.  Claim: the gap stays positive during the period (d_0 - U(w_0) - I_head
    > 0, which bounds the travel at every instant of it) and Inv(d_0 + l - s, v_1, a_1)
    holds for the next pending requests p' = (u, p_1, ..., p_{n-1}).  The reach terms
    enter as opaque values related by the lemmas; 5j and 5k prove the lemmas for all
    values."""
    lp = Loop(config, world, nominal)
    ops = fresh_ops()
    pe = Period(lp, ops)
    x, opaque, lemmas = _opaque_terms(lp, pe, ops)
    assume = [
        *pe.domain,
        opaque(lp.invariant(pe.d0, pe.v0, pe.a0, pe.pending, ops)),
        opaque(lp.reach(pe.v0, pe.a0, pe.segments, ops) < pe.d0),
        *[opaque(f) for f in pe.facts],
        pe.lead >= 0,
        *lemmas,
    ]
    claim = z3.And(
        pe.d0 - (x["U0"] + x["I_head"]) > 0,
        opaque(lp.invariant(pe.d0 + pe.lead - pe.s, pe.v1, pe.a1, pe.after, ops)),
    )
    return Query(ops, assume, claim, pe.show)


def recovery(config: Config, world: World | None = None) -> Query:
    """Assume a state (v_0 >= 0, a_0 in [-b, a_m]) inside or outside the invariant, the
    request -b, pending requests in [-b, a_m], the plant contract for the period, a lead
    travel l >= 0 and the lemmas 5j and 5k.  Claim: the invariant's margin does not
    shrink: (d_0 + l - s) - R(v_1, a_1, envelope(-b, p')) >= d_0 - R(v_0, a_0,
    envelope(-b, p)) + l.  So braking at -b from outside the invariant re-enters it once
    the car ahead has travelled the deficit."""
    lp = Loop(config, world)
    ops = fresh_ops()
    pe = Period(lp, ops, request=-lp.b)
    x, opaque, lemmas = _opaque_terms(lp, pe, ops)
    assume = [*pe.domain, *[opaque(f) for f in pe.facts], pe.lead >= 0, *lemmas]
    margin0 = pe.d0 - x["R"]
    margin1 = pe.d0 + pe.lead - pe.s - x["R_next"]
    return Query(ops, assume, margin1 >= margin0 + pe.lead, pe.show)


def engage_sound(config: Config) -> Query:
    """Assume any measurements (gap, speed >= 0, acceleration, lead speed >= 0) and any
    requests still in flight from before the controller took over (each in [-b, a_m]).
    Claim: when the engage check (``hybrid.engage_check``) passes on the measurements,
    the code's admissibility test passes for -b on the code's bounds with every pending
    request at a_m, and that envelope and its starting speeds lie above those of -b
    with the requests in flight, segment by segment.  So (6e) the code's reach of -b with
    the requests in flight is below the gap bound too, and with 5g, 5h and 5i (as for
    the controller's request) the true state's reach under the world's envelope(-b, in
    flight) is below the true gap: Inv holds, and the controller may take over there."""
    lp = Loop(config)
    ops = fresh_ops()
    obs = observation()
    in_flight, in_flight_ok = pending_vars(lp.vp, "in_flight")
    worst = [real(x) for x in lp.params.initial_pending()]
    m = uncertainty.measured(obs, ops)
    passes = hybrid.engage_check(lp.params, m, 0.0, ops)
    bnd = hybrid.state_bounds(lp.params, m, 0.0, ops)
    low = vmax.envelope(-lp.b, in_flight, lp.vp, ops)
    high = vmax.envelope(-lp.b, worst, lp.vp, ops)
    w, start = vmax.starting_speeds(bnd.speed, bnd.accel, low, lp.vp, ops)
    w2, start2 = vmax.starting_speeds(bnd.speed, bnd.accel, high, lp.vp, ops)
    claim = z3.And(
        real(bnd.gap) > 0,
        vmax.admissible(bnd, -lp.b, worst, lp.vp, ops),
        *[real(x) <= real(y) for (x, _), (y, _) in zip(low, high, strict=True)],
        *[real(x) >= -lp.b for x, _ in low],
        *[real(y) <= lp.a_m for y, _ in high],
        real(w) <= real(w2),
        real(w) <= real(start),
        real(start) <= real(start2),
    )
    assume = [obs.ego_speed >= 0, obs.lead_speed >= 0, *in_flight_ok]
    show = {k: getattr(obs, k) for k in vars(obs)}
    return Query(ops, assume, z3.Implies(passes, claim), show)


def lead_stop_point(config: Config, world: World | None = None) -> Query:
    """Assume the car ahead's speed L >= 0 and acceleration a_l >= -b_L (the world's
    ``lead_brake_max``; any a_l when it may stop dead), never reversing (a_l >= 0 at L =
    0).  Claim: the point where it would stop, x_l + L^2 / (2 b_L) (x_l itself when it may
    stop dead), never moves back: its derivative L + (L / b_L) a_l (L) is >= 0.  So the
    room before that point gains at least what the ego loses to it, as the gap does when
    the car ahead may stop dead: 5d's and 5n's lead travel l >= 0 is this point's."""
    lp = Loop(config, world)
    lead, accel = reals("lead_speed lead_accel")
    b_lead = q(lp.world.lead_brake)
    bounded = lp.world.lead_brake > 0
    rate = lead + lead / b_lead * accel if bounded else lead
    assume = [lead >= 0, z3.Implies(lead == 0, accel >= 0)]
    if bounded:
        assume.append(accel >= -b_lead)
    return Query(fresh_ops(), assume, rate >= 0, {"lead_speed": lead, "lead_accel": accel})


def gap_barrier(config: Config, world: World | None = None) -> Query:
    """Assume a true state (v >= 0, a in [-b, a_m], an envelope bound u_bar in [-b, a_m],
    its braking-equivalent speed w in the world) and the car ahead at speed L >= 0, with
    the room before its stopping point above the ego's stopping bound: g + L^2 / (2 b_L) -
    U(w) > 0 for the true gap g (5d keeps this at every instant of every period: the ego's
    G = p + U(w) stays below the code's reach, the stopping point only moves forward).
    Claim: g > 0, or the car ahead is the faster (L > v).  So the gap, positive at the
    start (5m), can never reach 0: where it would, it grows.  With b_L below the world's
    braking rate b_e a harder-braking ego closes a gap before both stop, and this fails."""
    lp = Loop(config, world)
    ops = fresh_ops()
    v, a, ubar, lead, g = reals("v a u_bar lead_speed gap")
    w = lp.w(v, a, ubar, ops)
    assume = [
        *lp.state_domain(v, a, ubar),
        lead >= 0,
        g + lp.lead_credit(lead) - lp.stop_bound(w) > 0,
    ]
    claim = z3.Or(g > 0, lead > v)
    return Query(ops, assume, claim, {"v": v, "a": a, "u_bar": ubar, "lead": lead, "gap": g})


def initial_condition(config: Config) -> Query:
    """Claim: the paper's start (gap 10 m, ego at rest with zero acceleration, all measured
    exactly so) passes the engage check (so, by 5m, satisfies Inv for every lag history,
    grade and request in flight, whatever the lead does)."""
    ops = fresh_ops()
    p = exact_params(config)
    m = Measured(real(INITIAL_GAP), real(0), real(0), real(0))
    passes = hybrid.engage_check(p, m, 0.0, ops)
    return Query(ops, [], passes, {})


OBLIGATIONS = (
    Obligation("5j", "reach: split at the next sample, next envelope = tail", reach_split),
    Obligation("5d", "one period keeps Inv and a positive gap", one_period),
    Obligation("5m", "engage anywhere: the check admits -b, worst in flight", engage_sound),
    Obligation(
        "5e", "the paper's start (gap 10 m, at rest) passes the engage check", initial_condition
    ),
    Obligation("5n", "recovery: braking at -b never shrinks Inv's margin", recovery),
    Obligation("5o", "the car ahead's stopping point never moves back", lead_stop_point),
    Obligation("5p", "the gap stays positive: where it would reach 0 it grows", gap_barrier),
)
