"""Obligations D1-D6: the driver-facing ACC layer keeps the proved invariant (issue 14).

The ACC (:mod:`safeacc.acc.layer`) sits on top of the proved decision
(:func:`safeacc.core.hybrid.decide`) and changes only the request it sends.  Each
obligation runs the very function the simulator and the monitor run, on z3 terms:

* D1 (ACTIVE states: speed control, following, standstill hold): the request
  :func:`safeacc.acc.layer.active_selection` sends, for ANY ACC proposal (the comfort
  proposal, the hold braking) and ANY decision, is -b, or lies in [-b, a_m] at most the
  decision's request, or is the ACC's own request clipped to [-b, a_m] that passes the
  admissibility test (when the emergency rule did not fire).  With 5c (the decision's
  request is -b or admissible) and 6d/6e (a smaller request in [-b, a_m] is admissible
  when a larger one is), the request sent is -b or admissible: 5d applies to it as to
  the decision's, so the ACC keeps the invariant and never commands more than v_max
  allows in any active state.
* D2 (OFF, STANDBY, OVERRIDE: the driver drives): :func:`safeacc.acc.layer.driver_request`
  sends the driver's demand (clipped to [-b, a_m]) exactly when it passes the
  admissibility test, and the decision's request otherwise.  So the system never brakes
  against the driver while the driver's demand keeps the invariant, and when it does not
  the request is the decision's (-b or admissible, 5c): the invariant is kept in every
  ACC state.
* D3 (engagement): :func:`safeacc.acc.layer.inside`, the condition the state machine
  engages and resumes on (the invariant check :func:`safeacc.core.hybrid.engage_check`
  of 5m, and the measured speed below v_max), implies that full acceleration a_m passes
  the admissibility test (with 6d/6e every request in [-b, a_m] does): the ACC engages
  only inside the invariant, and never where it would have to brake at once.

* D4 (no phantom braking below v_max): in an ACTIVE state while moving (not HOLD), with a
  successful proposal whose first input u0 lies within the comfort limits at every true
  speed the measured one allows (:func:`safeacc.acc.layer.comfort_limits`), and the
  proposal's v_mpc, the Safe Controller's v_safe and the measured speed at most the
  decision's v_max: the emergency rule does not fire, the request sent is u0 itself
  (:func:`safeacc.acc.layer.active_selection` after :func:`safeacc.core.hybrid.decide`,
  the code path that runs), and neither the take-over request nor the collision
  warning is raised.  So the safety layer never brakes harder than the ACC's comfort
  limit below v_max, in MPC mode or in SAFE mode, whatever the measurements, the
  pending requests and the automaton's level.
* D5, D6 (steady following is below v_max): the ACC's gap reference is at least
  :func:`safeacc.acc.layer.envelope_gap`, a bisection for the smallest gap that passes
  the envelope test :func:`safeacc.acc.layer.envelope_holds` (v_max ``acc.vmax_margin``
  above the speed, the sampling offset budget and the comfort acceleration counted).
  D5: a gap that passes the test, every larger gap passes it (so does every gap at or
  above the one the bisection returns: its invariant, tested in
  ``tests/acc/test_layer.py``).  D6: with the measured gap at or beyond such a gap,
  the measured speed at most the speed the test was made for raised by the offset's
  rise, the measured acceleration at most the test's and the measured lead speed at
  least that speed, the measured speed is ``acc.vmax_margin`` below the decision's
  v_max: D4's premise on the speed.
* D4b (slow: ``safeacc prove --slow``, ``make test-slow``): D4's claim where v_safe is
  above v_max (the Switch caps it and takes VMAX mode), with the measured speed
  ``acc.vmax_margin`` below v_max, D6's conclusion.  With D4, under D6's conclusion the
  claim holds whatever v_safe.  Not proved: D4's premise that v_mpc is below v_max (a
  property of the MPC's solution), and that the car stays at or beyond the reference
  (both measured, README "Driving it").

What is *not* proved here: the state machine's transitions themselves (they are Python
control flow over the driver's buttons, tested transition by transition in
``tests/acc/test_machine.py`` and per period in the simulator and on the bus), the
comfort figures and the absence of chatter (measured, README "Driving it").
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace
from typing import Any

import z3

from safeacc.acc import layer
from safeacc.core import hybrid, uncertainty, vmax
from safeacc.core.config import Config
from safeacc.core.numeric import clip
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import (
    exact_params,
    fresh_ops,
    pending_vars,
    reals,
    symbolic_decision,
)
from safeacc.proofs.z3ops import Z3Ops, real


def _params(config: Config) -> layer.LayerParams:
    """The ACC layer's parameters with the decision's constants exact (z3 rationals)."""
    p = layer.LayerParams.from_config(config)
    exact = exact_params(config)
    return dataclasses.replace(
        p, decision=exact, brake=exact.vmax.brake, max_accel=exact.vmax.max_accel
    )


def _float_params(config: Config) -> layer.LayerParams:
    """The ACC layer's parameters with the decision's constants exact and the layer's own
    (a_m, B for the offset's speed rise) the floats the code computes with."""
    return dataclasses.replace(layer.LayerParams.from_config(config), decision=exact_params(config))


def _state(config: Config, ops: Z3Ops) -> tuple[Any, ...]:
    p = _params(config)
    gap, v, a, lead, age = reals("gap_m v_m a_m lead_m age")
    obs = SimpleNamespace(gap=gap, ego_speed=v, ego_accel=a, lead_speed=lead)
    m = uncertainty.measured(obs, ops)
    bnd = hybrid.state_bounds(p.decision, m, age, ops)
    pending, pending_ok = pending_vars(p.decision.vmax)
    domain = [v >= 0, lead >= 0, age >= 0, *pending_ok]
    show = {"gap_m": gap, "v_m": v, "a_m": a, "age": age}
    show |= {f"pending{i + 1}": x for i, x in enumerate(pending)}
    return p, m, bnd, pending, domain, show, age


def active_lowers(config: Config) -> Query:
    """Assume any measurements, age >= 0, pending requests in [-b, a_m], the decision's
    request u in [-b, a_m] (5c's range), ANY emergency flag and Switch mode, and ANY
    ACC proposal (its flag and first input), hold state and speed.  Claim: the request
    :func:`safeacc.acc.layer.active_selection` sends is -b; or it lies in [-b, a_m] and
    is at most u; or it is the ACC's own request (the proposal, with the hold braking)
    clipped to [-b, a_m], it passes the admissibility test, and the emergency rule did
    not fire."""
    ops = fresh_ops()
    p, _, bnd, pending, domain, show, _ = _state(config, ops)
    u, u0, speed = reals("decided u0 speed")
    ok, hold, emergency, take_over = z3.Bools("ok hold emergency take_over")
    level, v_safe, v_max, target, proposal = reals("level v_safe v_max target proposal")
    d = hybrid.Decision(level, v_safe, v_max, target, z3.Int("mode"), emergency, u, bnd,
                        z3.Bool("inside"), proposal)  # fmt: skip
    sel = layer.active_selection(p, hold, take_over, d, ok, u0, speed, pending, ops)
    req = real(sel.request)
    # the ACC's own request, built as the code builds it (the same terms)
    cap = ops.ite(ok, u0, u)
    cap = ops.ite(hold, ops.min(cap, -p.acc.hold_brake), cap)
    own = clip(cap, -p.brake, p.max_accel, ops)
    admissible = vmax.admissible(bnd, own, pending, p.decision.vmax, ops)
    b, top = real(p.brake), real(p.max_accel)
    claim = z3.Or(
        req == -b,
        z3.And(req >= -b, req <= top, req <= u),
        z3.And(z3.Not(emergency), req == real(own), admissible, req >= -b, req <= top),
    )
    show = {**show, "decided": u, "u0": u0, "request": req}
    return Query(ops, [*domain, u >= -b, u <= top], claim, show)


def driver_kept(config: Config) -> Query:
    """Assume any measurements, age >= 0, pending requests in [-b, a_m], ANY driver demand
    and ANY decision request.  Claim: the request is the driver's demand clipped to
    [-b, a_m] and admissible exactly when the flag says so, and the decision's request
    otherwise."""
    ops = fresh_ops()
    p, _, bnd, pending, domain, show, _ = _state(config, ops)
    demand, decided = reals("demand decided")
    req, ok = layer.driver_request(p, bnd, demand, pending, decided, ops)
    b, top = real(p.brake), real(p.max_accel)
    u = z3.If(demand < -b, -b, z3.If(demand > top, top, demand))
    # The admissibility test of the code's clipped demand, proved equal to the clip u
    # above: asking z3 to equate the test on two differently built terms of the same
    # value made its time depend on the order the terms were created (0.6-4.4 s).
    clipped = clip(demand, -p.brake, p.max_accel, ops)
    admissible = vmax.admissible(bnd, clipped, pending, p.decision.vmax, ops)
    claim = z3.And(
        real(clipped) == u,
        ok == admissible,
        z3.Implies(ok, z3.And(real(req) == u, u >= -b, u <= top)),
        z3.Implies(z3.Not(ok), real(req) == decided),
    )
    return Query(ops, domain, claim, {**show, "demand": demand, "decided": decided})


def engage_inside(config: Config) -> Query:
    """Assume any measurements, age >= 0 and pending requests in [-b, a_m], with the
    engagement condition ``inside`` true.  Claim: full acceleration a_m passes the
    admissibility test (with 6d/6e, so does every request in [-b, a_m])."""
    ops = fresh_ops()
    p, m, bnd, pending, domain, show, age = _state(config, ops)
    assume = [*domain, layer.inside(p, m, age, ops)]
    ok = vmax.admissible(bnd, p.decision.vmax.max_accel, pending, p.decision.vmax, ops)
    return Query(ops, assume, ok, show)


def no_phantom_braking(config: Config) -> Query:
    """Assume any level, measurements, age, pending requests in [-b, a_m] and a successful
    proposal (v_mpc, u0) with u0 within the comfort limits at the measured speed; the
    ACC ACTIVE and not in HOLD; v_mpc, the decision's v_safe and the measured speed at
    most the decision's v_max.  Claim: no emergency, the request sent is u0, no take-over
    request, no collision warning."""
    return _phantom_braking(config, capped=False)


def no_phantom_braking_capped(config: Config) -> Query:
    """D4's other case.  Assume as D4, but the decision's v_safe above its v_max (the
    Switch caps it: VMAX mode) and the measured speed ``acc.vmax_margin`` below v_max
    (what D6 gives in steady following).  Claim: as D4."""
    return _phantom_braking(config, capped=True)


def _phantom_braking(config: Config, capped: bool) -> Query:
    """D4 (``capped`` False: v_safe and the speed at most v_max) and D4b (``capped``: v_safe
    above v_max, the speed the ACC's margin below it)."""
    ops = fresh_ops()
    dec_p, dec, inputs, domain = symbolic_decision(config, ops)
    p = dataclasses.replace(
        _params(config), decision=dec_p, brake=dec_p.vmax.brake, max_accel=dec_p.vmax.max_accel
    )
    pending = [inputs[f"pending{i + 1}"] for i in range(dec_p.vmax.pending_count)]
    u0, speed = inputs["u_mpc"], inputs["v"]
    sel = layer.active_selection(
        p, z3.BoolVal(False), z3.BoolVal(False), dec, inputs["mpc_ok"], u0, speed, pending, ops
    )
    comfort_accel, comfort_brake = layer.comfort_limits(p, speed, ops)
    v_limit = real(dec.v_max)
    # Below v_max every request in [-b, a_m] is admissible (6a, then 6d and 6e): assumed
    # here of the two requests the code tests, the mode's proposal and the ACC's own
    # request, each built as the code builds it (the same terms).  Asked to derive it
    # from "speed <= v_max" in this query, z3 answered unknown within 60 s.
    cap = ops.ite(inputs["mpc_ok"], u0, dec.accel)
    own = clip(cap, -p.brake, p.max_accel, ops)
    premise = [
        inputs["mpc_ok"],
        u0 >= -real(comfort_brake),
        u0 <= real(comfort_accel),
        inputs["v_mpc"] < v_limit,  # at v_max the Switch takes VMAX mode (the paper's rule)
        *(
            [real(dec.v_safe) > v_limit, real(speed) + real(p.acc.vmax_margin) <= v_limit]
            if capped
            else [real(dec.v_safe) <= v_limit, speed <= v_limit]
        ),
        vmax.admissible(dec.bounds, dec.proposal, pending, dec_p.vmax, ops),
        vmax.admissible(dec.bounds, own, pending, dec_p.vmax, ops),
    ]
    sent = real(clip(u0, -p.brake, p.max_accel, ops))  # the comfort limit may exceed a_m
    claim = z3.And(
        z3.Not(dec.emergency),
        real(sel.request) == sent,
        real(sel.request) >= -real(comfort_brake),
        z3.Not(sel.take_over),
        z3.Not(sel.fcw),
    )
    show = {**inputs, "v_max": v_limit, "request": real(sel.request)}
    return Query(ops, [*domain, *premise], claim, show)


def envelope_monotone(config: Config) -> Query:
    """Assume any speed s >= 0 and gaps g2 >= g1 >= 0 with the envelope test true at g1.
    Claim: it is true at g2 (:func:`safeacc.acc.layer.envelope_holds`), so every gap at or
    above the one :func:`safeacc.acc.layer.envelope_gap`'s bisection returns passes it."""
    ops = fresh_ops()
    p = _float_params(config)
    s, g1, g2 = reals("speed gap1 gap2")
    holds_1 = layer.envelope_holds(p, g1, s, ops)
    holds_2 = layer.envelope_holds(p, g2, s, ops)
    assume = [s >= 0, g1 >= 0, g2 >= g1, holds_1]
    return Query(ops, assume, holds_2, {"speed": s, "gap1": g1, "gap2": g2})


def envelope_below_vmax(config: Config) -> Query:
    """Assume a speed s >= 0 and a gap g >= 0 that passes the envelope test at s, and any
    measurements with the gap at least g, the speed and the acceleration at most the
    test's (:func:`safeacc.acc.layer.envelope_measured`: the sampling offset counted)
    and the lead speed at least s, age 0.  Claim: the measured speed is at least
    ``acc.vmax_margin`` below the decision's v_max."""
    ops = fresh_ops()
    p = _float_params(config)
    acc = p.acc
    s, g, gap, v, a, lead = reals("speed g gap_m v_m a_m lead_m")
    raised, accel = layer.envelope_measured(p, s, ops)
    obs = SimpleNamespace(gap=gap, ego_speed=v, ego_accel=a, lead_speed=lead)
    m = uncertainty.measured(obs, ops)
    limit = vmax.v_max(hybrid.state_bounds(p.decision, m, 0.0, ops), v, p.decision.vmax, ops)
    assume = [
        s >= 0, g >= 0, layer.envelope_holds(p, g, s, ops), gap >= g,
        v >= 0, real(v) <= real(raised), real(a) <= real(accel), lead >= s,
    ]  # fmt: skip
    claim = real(v) + real(acc.vmax_margin) <= real(limit)
    show = {"speed": s, "g": g, "gap_m": gap, "v_m": v, "a_m": a, "lead_m": lead}
    return Query(ops, assume, claim, {**show, "v_max": real(limit)})


SLOW_OBLIGATIONS = (
    Obligation(
        "D4b",
        "ACC, v_safe capped, speed margin below v_max: comfort request sent",
        no_phantom_braking_capped,
    ),
)
"""Proved by ``safeacc prove --slow`` and ``make test-slow`` only: 14-16 s each on the
shipped configurations (``safeacc prove``'s own budget is 1.5 s for all the others)."""

OBLIGATIONS = (
    Obligation(
        "D1",
        "ACC active: request -b, at most the decision's, or its own admissible",
        active_lowers,
    ),
    Obligation("D2", "ACC off/standby/override: driver's demand iff admissible", driver_kept),
    Obligation("D3", "ACC engages only inside the invariant", engage_inside),
    Obligation(
        "D4",
        "ACC below v_max: its comfort request is sent, no emergency, no TOR",
        no_phantom_braking,
    ),
    Obligation(
        "D5", "ACC envelope test: true at a gap, true at every larger one", envelope_monotone
    ),
    Obligation(
        "D6",
        "ACC steady following beyond the envelope gap: margin below v_max",
        envelope_below_vmax,
    ),
)
