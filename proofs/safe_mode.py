"""Obligations 8a-8e: SAFE mode keeps the nominal invariant (paper section 2.2).

The Safe Controller's speed levels use the nominal rates b_n = safe.nominal_brake and
a_n = safe.nominal_accel: "it starts braking as soon as d(t) reaches the minimal safe
braking distance".  In SAFE mode ``hybrid.decide`` sends ``hybrid.safe_request``: the
tracking law towards v_safe at the nominal rates, or -b_n as soon as that request would
leave the nominal reach bound.  8a shows that request is -b_n or nominally admissible;
8b-8e are 5d, 5j, 5k and the start with the nominal rates in place of the out-of-nominal
ones: from the paper's start, SAFE mode never needs more than nominal braking, for any
lead, lag history, grade and latency in the declared class.
"""

from __future__ import annotations

from types import SimpleNamespace

import z3

from safeacc.core import hybrid, uncertainty, vmax
from safeacc.core.config import Config
from safeacc.proofs import closed_loop, plant
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import exact_params, fresh_ops, pending_vars, reals
from safeacc.proofs.world import Loop, World
from safeacc.proofs.z3ops import real
from safeacc.sim.scenarios import INITIAL_GAP


def safe_mode_request(config: Config) -> Query:
    """Assume any bounds the glue computes from measurements (any age), pending requests
    in the nominal range [-b_n, a_n], and any target speed, tracking reference and
    feedforward.  Claim: SAFE mode's request (``hybrid.safe_request``, what ``decide``
    sends in SAFE mode unless the emergency rule fires) is -b_n, or lies in [-b_n, a_n]
    and passes the *nominal* reach test (b_n = safe.nominal_brake, a_n =
    safe.nominal_accel): SAFE mode keeps the nominal invariant, so (with 8b-8e) the Safe
    Controller never needs more than nominal braking and U_n(w) < d, the paper's B(v) <= d
    for the car's actual speed and acceleration, with the lag, the grade and the latency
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


def nominal_start(config: Config, world: World | None = None) -> Query:
    """Claim: the paper's start (gap 10 m, ego at rest with zero acceleration, requests of
    a_n in flight) satisfies the nominal invariant in the world."""
    lp = Loop(config, world, nominal=True)
    ops = fresh_ops()
    pending = [lp.a_m] * lp.world_vp.pending_count
    claim = lp.invariant(real(INITIAL_GAP), real(0), real(0), pending, ops)
    return Query(ops, [], claim, {})


OBLIGATIONS = (
    Obligation("8a", "SAFE mode: request is -b_n or nominally admissible", safe_mode_request),
    Obligation(
        "8b",
        "nominal rates: one period keeps the nominal invariant",
        lambda c: closed_loop.one_period(c, nominal=True),
    ),
    Obligation(
        "8c",
        "nominal rates: reach split and next envelope",
        lambda c: closed_loop.reach_split(c, nominal=True),
    ),
    Obligation(
        "8d",
        "nominal rates: next sample's bound start",
        lambda c: plant.next_start(c, nominal=True),
    ),
    Obligation(
        "8e", "nominal rates: the paper's start satisfies the nominal invariant", nominal_start
    ),
)
