"""Obligations 5c, 5g, 5h, 5l, 5i: what the controller checks bounds what the world does.

The controller decides on measurements, with the constants it declares; the world has
its own (:mod:`safeacc.proofs.world`).  For the request u the code sends:

* 5c: the request of ``hybrid.decide`` (for any v_mpc, any MPC input, success or
  failure, any pending requests) is -b, or lies in [-b, a_m] and passes the code's
  admissibility test on the bounds the glue computes from the measurements;
* 5g: those bounds hold for the true state (the glue ``measured`` and
  ``hybrid.state_bounds``; 7a for measurements moved forward in time);
* 5l: the test passing means the code's reach from the bounds is below the gap bound;
* 5h: the braking-equivalent speed and the start of its bound, as the code computes them
  from the bounds with the declared lag range and envelope, are at least the true ones
  under the world's lag range and envelope;
* 5i: the code's reach is monotone and covers the world's (the world's envelope lies
  within the controller's: the same or a shorter latency, the vehicle applying what is
  asked; the world's grade pushes no more than declared).

So u = -b, or R(true state, world's envelope(u, p)) < true gap: what 5d needs.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import z3

from safeacc.core import hybrid, uncertainty, vmax
from safeacc.core.config import Config
from safeacc.core.uncertainty import Bounds
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.replay import replay_stop
from safeacc.proofs.symbols import fresh_ops, pending_vars, reals, symbolic_decision
from safeacc.proofs.world import Loop, World, observation
from safeacc.proofs.z3ops import real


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


def bounds_sound(config: Config, world: World | None = None) -> Query:
    """Assume a true state (gap d, speed v >= 0, actuator state a in [-b, a_m], lead speed
    l >= 0) and measurements within the world's errors (:mod:`safeacc.proofs.world`).
    Claim: the bounds the glue computes (``measured``, ``hybrid.state_bounds``) hold: d >=
    gap bound, v <= speed bound, a <= acceleration bound, the acceleration bound in [-b,
    a_m], and the true room before the car ahead's stopping point, d + l^2 / (2 b_L) in the
    world (d when it may stop dead), >= the code's room (``vmax.room``)."""
    lp = Loop(config, world)
    ops = fresh_ops()
    d, v, a, lead = reals("d v a lead")
    obs = observation()
    bnd = hybrid.state_bounds(lp.params, uncertainty.measured(obs, ops), 0.0, ops)
    claim = z3.And(
        d >= real(bnd.gap),
        d + lp.lead_credit(lead) >= real(vmax.room(bnd, lp.vp, ops)),
        v <= real(bnd.speed),
        a <= real(bnd.accel),
        real(bnd.accel) >= -lp.b,
        real(bnd.accel) <= lp.a_m,
        real(bnd.speed) >= 0,
    )
    assume = [v >= 0, a >= -lp.b, a <= lp.a_m, *lp.measurement(obs, d, v, a, lead)]
    show = {"d": d, "v": v, "a": a, "lead": lead, **{k: getattr(obs, k) for k in vars(obs)}}
    return Query(ops, assume, claim, show)


def _own_and_world_pending(lp: Loop) -> tuple[list[Any], list[Any], list[z3.BoolRef]]:
    """The world's pending requests (its latency may differ), the controller's (the
    latest of the same requests), and the assumptions that each lies in [-b, a_m]."""
    history, history_ok = pending_vars(lp.world_vp)
    own = history[: lp.vp.pending_count]
    own += [z3.Real(f"pending{i + 1}") for i in range(len(own), lp.vp.pending_count)]
    own_ok = [z3.And(x >= -lp.b, x <= lp.a_m) for x in own]
    return history, own, [*history_ok, *own_ok]


def speeds_sound(config: Config, world: World | None = None) -> Query:
    """Assume bounds (speed v_b >= 0, acceleration a_b in [-b, a_m]) that hold for a true
    state (0 <= v <= v_b, -b <= a <= a_b), pending requests and a request u in [-b, a_m].
    Claim: the braking-equivalent speed and the start of its bound, as the code computes
    them for the test (speed v_b, acceleration a_b, the declared lag range, the
    controller's envelope), are at least the true ones (true v and a, the world's lag
    range and envelope): 0 <= w <= w_b and w <= w_hat <= w_hat_b."""
    lp = Loop(config, world)
    ops = fresh_ops()
    vb, ab, v, a, u = reals("v_b a_b v a u")
    history, own, pending_ok = _own_and_world_pending(lp)
    declared = vmax.envelope(u, own, lp.vp, ops)
    wb, hb = vmax.starting_speeds(vb, ab, declared, lp.vp, ops)
    wt, ht = vmax.starting_speeds(v, a, lp.envelope(u, history, ops), lp.world_vp, ops)
    wb, hb, wt, ht = real(wb), real(hb), real(wt), real(ht)
    assume = [
        vb >= 0,
        ab >= -lp.b,
        ab <= lp.a_m,
        v >= 0,
        v <= vb,
        a >= -lp.b,
        a <= ab,
        *pending_ok,
        u >= -lp.b,
        u <= lp.a_m,
    ]
    claim = z3.And(wt >= 0, wt <= wb, wt <= ht, ht <= hb)
    show = {"v_b": vb, "a_b": ab, "v": v, "a": a, "u": u}
    return Query(ops, assume, claim, show)


def test_is_reach(config: Config) -> Query:
    """Assume bounds (gap g, speed v_b >= 0, acceleration a_b in [-b, a_m], lead speed
    l_b >= 0), pending requests and a request u in [-b, a_m].  Claim: when the code's
    admissibility test passes, the code's reach from the bounds under the controller's
    envelope is below the code's room (``vmax.room``: the gap bound, plus k l_b^2 when the
    car ahead's braking is bounded): the test is the reach bound, not some other rule."""
    lp = Loop(config)
    ops = fresh_ops()
    g, vb, ab, lb, u = reals("g v_b a_b l_b u")
    pending, pending_ok = pending_vars(lp.vp)
    bnd = Bounds(g, vb, ab, lb)
    passes = vmax.admissible(bnd, u, pending, lp.vp, ops)
    r = real(vmax.reach(vb, ab, vmax.envelope(u, pending, lp.vp, ops), lp.vp, ops))
    room = real(vmax.room(bnd, lp.vp, ops))
    assume = [vb >= 0, ab >= -lp.b, ab <= lp.a_m, lb >= 0, *pending_ok, u >= -lp.b, u <= lp.a_m]
    show = {"d0": g, "v0": vb, "a0": ab, "u": u, "reach": r}
    hints = [vb >= 15, u == lp.a_m, ab >= 0, vb * vb >= 2 * lp.b * g * 0.98]
    return Query(ops, assume, z3.Implies(passes, r < room), show, hints)


def reach_monotone(config: Config, world: World | None = None) -> Query:
    """Assume 0 <= w <= w', w <= w_hat <= w_hat', pending requests and a request u in
    [-b, a_m].  Claim: the code's reach with the world's constants over the world's
    envelope from (w, w_hat) is at most the code's reach with the declared constants over
    the controller's envelope from (w', w_hat').  With 5g and 5h: if the admissibility
    test passes on sound bounds, R(true state, world's envelope(u, p)) <= R(bounds) < gap
    bound <= true gap (the test's margin only adds)."""
    lp = Loop(config, world)
    ops = fresh_ops()
    w, w2, h, h2, u = reals("w w2 w_hat w_hat2 u")
    history, own, pending_ok = _own_and_world_pending(lp)
    true_reach = vmax.reach_from(w, h, lp.envelope(u, history, ops), lp.world_vp, ops)
    bound_reach = vmax.reach_from(w2, h2, vmax.envelope(u, own, lp.vp, ops), lp.vp, ops)
    assume = [w >= 0, w <= w2, w <= h, h <= h2, *pending_ok, u >= -lp.b, u <= lp.a_m]
    show = {"w": w, "w'": w2, "w_hat": h, "w_hat'": h2, "u": u}
    show |= {f"pending{i + 1}": x for i, x in enumerate(history)}
    return Query(ops, assume, real(true_reach) <= real(bound_reach), show)


OBLIGATIONS = (
    Obligation("5c", "controller: request is -b or admissible, any MPC output", controller_request),
    Obligation("5g", "glue: bounds from measurements hold for the true state", bounds_sound),
    Obligation("5h", "test: its speeds bound the true ones, any lag in the range", speeds_sound),
    Obligation(
        "5l", "test: passing means reach below the gap bound", test_is_reach, replay=replay_stop
    ),
    Obligation("5i", "test: reach covers the world's (envelope, lag, grade)", reach_monotone),
)
