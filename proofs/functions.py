"""Obligation 1: the braking and accelerating functions (paper section 2.2).

Proved for the symbolic definitions the code uses (the Safe Controller's nominal
functions, :meth:`safeacc.core.safe_controller.Ladder.from_config`), over all non-negative
real speeds.
"""

from __future__ import annotations

import z3

from safeacc.core.config import Config
from safeacc.core.hybrid import DecisionParams
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import fresh_ops, reals


def zero_iff_equal(config: Config) -> Query:
    """Assume speeds v >= v' >= 0 (for B) and 0 <= v <= v' (for A).
    Claim: B(v, v') = 0 exactly when v = v', and A(v, v') = 0 exactly when v = v'."""
    f = DecisionParams.from_config(config).ladder.functions
    v, w, x, y = reals("v w x y")
    return Query(
        fresh_ops(),
        [v >= w, w >= 0, x >= 0, x <= y],
        z3.And((f.braking(v, w) == 0) == (v == w), (f.accelerating(x, y) == 0) == (x == y)),
        {"v": v, "v'": w, "x": x, "x'": y},
    )


def additivity(config: Config) -> Query:
    """Assume v >= v' >= v'' >= 0 and 0 <= x <= x' <= x''.
    Claim: B(v, v'') = B(v, v') + B(v', v'') and A(x, x'') = A(x, x') + A(x', x'')."""
    f = DecisionParams.from_config(config).ladder.functions
    a, b, c, x, y, z = reals("a b c x y z")
    return Query(
        fresh_ops(),
        [a >= b, b >= c, c >= 0, x >= 0, x <= y, y <= z],
        z3.And(
            f.braking(a, c) == f.braking(a, b) + f.braking(b, c),
            f.accelerating(x, z) == f.accelerating(x, y) + f.accelerating(y, z),
        ),
        {"v": a, "v'": b, "v''": c, "x": x, "x'": y, "x''": z},
    )


def monotonicity(config: Config) -> Query:
    """Assume non-negative speeds.  Claim: B(v, v') strictly grows with v and strictly
    shrinks with v'; A(v, v') strictly shrinks with v and strictly grows with v'."""
    f = DecisionParams.from_config(config).ladder.functions
    hi, lo, to, frm, t1, t2 = reals("hi lo to frm t1 t2")
    claim = z3.And(
        z3.Implies(z3.And(hi > lo, lo >= to, to >= 0), f.braking(hi, to) > f.braking(lo, to)),
        z3.Implies(z3.And(frm >= t1, t1 > t2, t2 >= 0), f.braking(frm, t1) < f.braking(frm, t2)),
        z3.Implies(
            z3.And(lo >= 0, lo < hi, hi <= to), f.accelerating(lo, to) > f.accelerating(hi, to)
        ),
        z3.Implies(
            z3.And(frm >= 0, frm <= t2, t2 < t1), f.accelerating(frm, t2) < f.accelerating(frm, t1)
        ),
    )
    return Query(fresh_ops(), [], claim, {"hi": hi, "lo": lo, "to": to, "from": frm})


def distances(config: Config) -> Query:
    """Assume speeds 0 <= v' <= v.  Claim: the functions are the distances they name, at
    the nominal rates b_n, a_n (``safe.nominal_brake``, ``nominal_accel``) through the
    largest declared lag tau (``uncertainty.actuator_lag_max``):

    * B(v, 0) + b_n tau^2 / 2 >= (v + b_n tau)^2 / (2 b_n): a car at steady speed v
      braking at b_n through the lag has the braking-equivalent speed w = v + b_n tau,
      which falls at exactly b_n, so it stops within w^2 / (2 b_n) (:mod:`safeacc.core.vmax`);
      the constant b_n tau^2 / 2 is left to SAFE mode's nominal reach test;
    * B(v, v') >= (v^2 - v'^2) / (2 b_n): from v to v' no shorter than at the rate itself;
    * A(v', v) >= (v^2 - v'^2) / (2 a_n): accelerating from v' to v at a_n covers that.

    1a-1c hold for any positive scale of B and A; this is what ties them to the car, so
    a ladder built on a B that underestimates the braking distance is refused."""
    s, tau = config.safe, config.uncertainty.actuator_lag_max
    f = DecisionParams.from_config(config).ladder.functions
    v, w = reals("v w")
    bn, an = s.nominal_brake, s.nominal_accel
    stop = (v + bn * tau) * (v + bn * tau) / (2 * bn)
    return Query(
        fresh_ops(),
        [v >= w, w >= 0],
        z3.And(
            f.braking(v, 0) + bn * tau * tau / 2 >= stop,
            f.braking(v, w) >= (v * v - w * w) / (2 * bn),
            f.accelerating(w, v) >= (v * v - w * w) / (2 * an),
        ),
        {"v": v, "v'": w},
    )


OBLIGATIONS = (
    Obligation("1a", "B(v,v') = 0 iff v = v'; A(v,v') = 0 iff v = v'", zero_iff_equal),
    Obligation("1b", "B and A are additive", additivity),
    Obligation("1c", "B and A are strictly monotone", monotonicity),
    Obligation("1d", "B and A are the nominal braking and accelerating distances", distances),
)
