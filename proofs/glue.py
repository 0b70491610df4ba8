"""Obligation 7: the glue that moves old measurements forward in time.

The runtime monitor may decide on a frame older than the latency allows (a late, lost
or queued frame); ``hybrid.decide`` then moves the bounds forward by the excess ``age``
(:func:`safeacc.core.uncertainty.propagate`, through ``hybrid.state_bounds``).  7a proves
that sound for every true evolution the proofs' world allows over that time.
"""

from __future__ import annotations

from types import SimpleNamespace

import z3

from safeacc.core import hybrid, uncertainty
from safeacc.core.config import Config
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import fresh_ops, reals
from safeacc.proofs.world import Loop, World
from safeacc.proofs.z3ops import real


def propagated(config: Config, world: World | None = None) -> Query:
    """Assume a true state (gap d, speed v >= 0, actuator state a in [-b, a_m]) with
    measurements within the declared errors, and its evolution over t >= 0 seconds: the
    ego's actuator is at most a_m and the grade adds at most push, so its speed v_t <= v +
    (a_m + push) t and its travel s <= v t + (a_m + push) t^2 / 2 (s >= 0, v_t >= 0, a_t in
    [-b, a_m]; at t = 0 the state itself); the lead travels l >= 0.
    Claim: the bounds ``hybrid.state_bounds`` computes from the measurements with
    ``age = t`` hold for the state at t: d + l - s >= gap bound, v_t <= speed bound,
    a_t <= acceleration bound."""
    lp = Loop(config, world)
    ops = fresh_ops()
    d, v, a, t, s, vt, at, lead = reals("d v a t travel v_t a_t lead_travel")
    gap, vm, am, lm = reals("gap_m v_m a_m lead_m")
    obs = SimpleNamespace(gap=gap, ego_speed=vm, ego_accel=am, lead_speed=lm)
    bnd = hybrid.state_bounds(lp.params, uncertainty.measured(obs, ops), t, ops)
    b, a_m = lp.b, lp.a_m
    rise = a_m + lp.push
    assume = [
        v >= 0,
        a >= -b,
        a <= a_m,
        *lp.measurement(obs, d, v, a),
        t >= 0,
        s >= 0,
        s <= v * t + rise * t * t / 2,
        vt >= 0,
        vt <= v + rise * t,
        at >= -b,
        at <= a_m,
        lead >= 0,
        z3.Implies(t == 0, z3.And(s == 0, vt == v, at == a)),
    ]
    claim = z3.And(d + lead - s >= real(bnd.gap), vt <= real(bnd.speed), at <= real(bnd.accel))
    show = {"d": d, "v": v, "a": a, "t": t, "travel": s, "v_t": vt, "a_t": at}
    return Query(ops, assume, claim, show)


OBLIGATIONS = (Obligation("7a", "glue: old measurements moved forward stay sound", propagated),)
