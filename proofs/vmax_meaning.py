"""Obligation 6a-6b: what v_max means, so "v <= v_max" is a safety statement.

v_max (:func:`safeacc.core.vmax.v_max`) is a bound on the *measured* speed.  The design card's
claim "the target speed never exceeds v_max" (4e) is only worth something if v_max is
the right number:

* 6a with 6d (soundness): from any measured speed below v_max, every request in
  [-b, a_m] is admissible for the next period, whatever the pending requests and the
  other measurements (6a: full acceleration is; 6d, 6e: then every smaller request is):
  the emergency rule can only fire above v_max;
* 6b (tightness): at v_max + 0.1 m/s, full acceleration is not admissible: v_max is
  within 0.1 m/s of the largest such speed.

Together they pin v_max's formula to the admissibility test (which 5c-5i tie to the
plant), so a mutated constant, sign, min or max in it is caught.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import z3

from safeacc.core import hybrid, uncertainty, vmax
from safeacc.core.config import Config
from safeacc.core.numeric import Ops
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import exact_params, fresh_ops, pending_vars, reals
from safeacc.proofs.world import fraction
from safeacc.proofs.z3ops import real

TIGHTNESS = 0.1
"""[m/s]: how close to the largest admissible speed v_max must be (6b)."""


def _state(config: Config, ops: Ops) -> tuple[Any, Any, list[Any], list[Any], dict[str, Any], Any]:
    p = exact_params(config)
    gap, v, a, lead, age = reals("gap_m v_m a_m lead_m age")
    obs = SimpleNamespace(gap=gap, ego_speed=v, ego_accel=a, lead_speed=lead)
    bnd = hybrid.state_bounds(p, uncertainty.measured(obs, ops), age, ops)
    pending, pending_ok = pending_vars(p.vmax)
    domain = [v >= 0, lead >= 0, age >= 0, *pending_ok]
    show = {"gap_m": gap, "v_m": v, "a_m": a, "age": age}
    show |= {f"pending{i + 1}": x for i, x in enumerate(pending)}
    return p, bnd, pending, domain, show, v


def sound(config: Config) -> Query:
    """Assume any measurements (gap, speed >= 0, acceleration, lead speed), age >= 0 and
    pending requests in [-b, a_m], with the measured speed below v_max.  Claim: full
    acceleration a_m passes the admissibility test (with 6d: so does every request in
    [-b, a_m])."""
    ops = fresh_ops()
    p, bnd, pending, domain, show, v = _state(config, ops)
    limit = real(vmax.v_max(bnd, v, p.vmax, ops))
    assume = [*domain, v < limit]
    ok = vmax.admissible(bnd, p.vmax.max_accel, pending, p.vmax, ops)
    return Query(ops, assume, ok, {**show, "v_max": limit})


def monotone(config: Config) -> Query:
    """Assume any bounds (gap, speed >= 0, acceleration in [-b, a_m]), pending requests
    and requests u <= u' in [-b, a_m].  Claim: the envelope of u lies under that of u'
    segment by segment, and the braking-equivalent speed and the bound's start for u are
    at most those for u' (the lag credit kappa max(0, u_bar_1 - a) grows with the first
    bound; so, by 6e, if u' passes the admissibility test, so does u)."""
    ops = fresh_ops()
    p = exact_params(config)
    vb, ab, u, u2 = reals("v_b a_b u u2")
    pending, pending_ok = pending_vars(p.vmax)
    b, top = real(p.vmax.brake), real(p.vmax.max_accel)
    low = vmax.envelope(u, pending, p.vmax, ops)
    high = vmax.envelope(u2, pending, p.vmax, ops)
    w, start = vmax.starting_speeds(vb, ab, low, p.vmax, ops)
    w2, start2 = vmax.starting_speeds(vb, ab, high, p.vmax, ops)
    claim = z3.And(
        *[real(x) <= real(y) for (x, _), (y, _) in zip(low, high, strict=True)],
        *[real(x) >= -b for x, _ in low],
        real(w) <= real(w2),
        real(start) <= real(start2),
    )
    assume = [vb >= 0, ab >= -b, ab <= top, u >= -b, u <= u2, u2 <= top, *pending_ok]
    return Query(ops, assume, claim, {"v_b": vb, "a_b": ab, "u": u, "u'": u2})


def reach_monotone(config: Config) -> Query:
    """The code's reach is U(w) = w^2 / (2 b_e) plus a fold of ``vmax.segment_reach`` over
    the segments (the loop of ``vmax.reach_from``).  Assume 0 <= w <= w', 0 <= w_hat <=
    w_hat' and bounds -b <= u <= u' <= a_m.  Claim: U(w) <= U(w') (the code's reach over
    no segment), and for every duration of the configuration's envelope, the segment's
    distance and the bound's value at its end grow from (w_hat, u) to (w_hat', u').  By
    induction over the segments, the reach from (w, w_hat) under the u_i is at most that
    from (w', w_hat') under u'_i >= u_i."""
    ops = fresh_ops()
    p = exact_params(config)
    w, w2, h, h2, u, u2 = reals("w w2 w_hat w_hat2 u u2")
    n = p.vmax.pending_count
    durations = {fraction(t) for _, t in vmax.envelope(real(0), [real(0)] * n, p.vmax, ops)}
    claims = [
        real(vmax.reach_from(w, h, [], p.vmax, ops))
        <= real(vmax.reach_from(w2, h2, [], p.vmax, ops))
    ]
    for t in sorted(durations):
        d1, e1 = vmax.segment_reach(h, u, real(t), p.vmax, ops)
        d2, e2 = vmax.segment_reach(h2, u2, real(t), p.vmax, ops)
        claims += [real(d1) <= real(d2), real(e1) <= real(e2)]
    b, top = real(p.vmax.brake), real(p.vmax.max_accel)
    assume = [w >= 0, w <= w2, h >= 0, h <= h2, -b <= u, u <= u2, u2 <= top]
    show = {"w": w, "w'": w2, "w_hat": h, "w_hat'": h2, "u": u, "u'": u2}
    return Query(ops, assume, z3.And(*claims), show)


def tight(config: Config) -> Query:
    """Assume any measurements, age and pending requests, with the measured speed at
    least v_max + 0.1 m/s.  Claim: full acceleration a_m does not pass the test."""
    ops = fresh_ops()
    p, bnd, pending, domain, show, v = _state(config, ops)
    limit = real(vmax.v_max(bnd, v, p.vmax, ops))
    assume = [*domain, v >= limit + TIGHTNESS]
    ok = vmax.admissible(bnd, p.vmax.max_accel, pending, p.vmax, ops)
    return Query(ops, assume, z3.Not(ok), {**show, "v_max": limit})


OBLIGATIONS = (
    Obligation("6a", "v_max sound: below it every request is admissible", sound),
    Obligation("6b", "v_max tight: 0.1 m/s above it a_m is not", tight),
    Obligation("6d", "envelope and bound's start grow with the request", monotone),
    Obligation("6e", "reach grows with the segment bounds and the start", reach_monotone),
)
