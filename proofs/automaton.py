"""Obligations 2 and 3: the Safe Controller's speed-level ladder and automaton (paper
section 2.2).

Obligation 2: the ladder is well formed.  The ladder's constants are evaluated by the
code (:meth:`Ladder.bounds`) on exact rationals; for the ``relative`` reading they
depend on the lead speed, which is then a universally quantified variable.

Obligation 3: the automaton preserves B(v_level) <= d (the paper's theorem).

3a, continuous time (the paper's semantics).  The car ahead may move forward or stop
(it never reverses), so while the ego covers a distance s the gap shrinks by at most
s.  At level i the car holds v_i while d > B_i; at d = B_i it brakes at the nominal
rate to v_{i-1}; at d = D_{i+1} it accelerates at the nominal rate to v_{i+1}.  By the
definition of the functions, braking from v_i to v covers B(v_i, v) and accelerating
from v_i to v covers A(v_i, v).  The claim is the invariant of each phase:

* holding v_i:            B(v_i) <= d                     (the guard keeps d >= B_i);
* braking from v_i to v:  B(v) <= d;
* climbing from v_i to v: A(v, v_{i+1}) + B(v_{i+1}) <= d,

so B(v_level) <= d with v_level the level being held or approached (B(v_{i+1}) <= d at
the end of a climb, B(v_{i-1}) <= B(v) <= d while braking).

3b, sampled time (the code).  :func:`safeacc.core.safe_controller.level_step` on z3 terms:
after every step at any gap d >= 0, B(v_level) <= d, the level is one of 0..n, climbs
at most one level, and climbs only when d >= D of the new level.
"""

from __future__ import annotations

from typing import Any

import z3

from safeacc.core import safe_controller
from safeacc.core.config import Config
from safeacc.core.hybrid import DecisionParams
from safeacc.core.safe_controller import Ladder
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import exact_ladder, fresh_ops, level_var, reals
from safeacc.proofs.z3ops import Z3Ops, real


def _bounds(config: Config) -> tuple[Ladder, Z3Ops, Any, list[Any], list[Any]]:
    ladder = exact_ladder(config)
    ops = fresh_ops()
    (lead,) = reals("lead_speed")
    b, d = ladder.bounds(lead, ops)
    return ladder, ops, lead, [real(x) for x in b], [real(x) for x in d]


def levels_increasing(config: Config) -> Query:
    """Claim: the levels start at v_0 = 0 and strictly increase."""
    lv = [real(v) for v in DecisionParams.from_config(config).ladder.levels]
    claim = z3.And(lv[0] == 0, *[lv[i] > lv[i - 1] for i in range(1, len(lv))])
    return Query(fresh_ops(), [], claim, {})


def braking_recursion(config: Config) -> Query:
    """Assume a lead speed v_a >= 0.  Claim: B_0 = 0 and B_i = B_{i-1} + B(v_i, v_{i-1})
    for every level i >= 1, with v_i the level speeds as the reading evaluates them."""
    ladder, ops, lead, b, _ = _bounds(config)
    f = ladder.functions
    if ladder.reading == "relative":
        speeds = [ops.max(real(v) - lead, 0) for v in ladder.levels]
    else:
        speeds = [real(v) for v in ladder.levels]
    claim = z3.And(
        b[0] == 0,
        *[b[i] == b[i - 1] + f.braking(speeds[i], speeds[i - 1]) for i in range(1, len(b))],
    )
    return Query(ops, [lead >= 0], claim, {"lead_speed": lead})


def stay_regions(config: Config) -> Query:
    """Assume a lead speed v_a >= 0.  Claim: D_{i+1} > B_i for every level i < n, so each
    level has a stay region B_i <= d < D_{i+1}.  For the ``relative`` reading the claim is
    required where v_{i+1} > v_a; below, both bounds are 0 and the automaton climbs."""
    ladder, ops, lead, b, d = _bounds(config)
    parts = []
    for i in range(ladder.top):
        strict = d[i + 1] > b[i]
        if ladder.reading == "relative":
            strict = z3.Implies(real(ladder.levels[i + 1]) > lead, strict)
        parts.append(strict)
    return Query(ops, [lead >= 0], z3.And(*parts), {"lead_speed": lead})


def continuous(config: Config) -> Query:
    """Assume a gap d_0 at the start of a phase satisfying its guard (d_0 >= D_{i+1} to
    climb from level i, d_0 >= B_i to hold or brake), a speed v inside the phase, and a
    lead travel l >= 0 since the phase began.  Claim: the phase invariant holds at v, for
    every level i (module docstring).  The paper's theorem is for fixed bounds, so for
    the ``relative`` reading (whose bounds move with the lead) it is stated at v_a = 0."""
    ladder = exact_ladder(config)
    f = ladder.functions
    ops = fresh_ops()
    b, d = ladder.bounds(0.0, ops)
    lv = [real(x) for x in ladder.levels]
    d0, v, lead = reals("d0 v lead_travel")
    parts = []
    for i in range(ladder.top + 1):
        parts.append(z3.Implies(d0 >= b[i], real(b[i]) <= d0 + lead))  # holding v_i
        if i < ladder.top:  # climbing from v_i to v_{i+1}
            gap = d0 + lead - f.accelerating(lv[i], v)
            parts.append(
                z3.Implies(
                    z3.And(d0 >= d[i + 1], lv[i] <= v, v <= lv[i + 1]),
                    f.accelerating(v, lv[i + 1]) + f.braking(lv[i + 1], 0) <= gap,
                )
            )
        if i > 0:  # braking from v_i towards v_{i-1}
            gap = d0 + lead - f.braking(lv[i], v)
            parts.append(
                z3.Implies(z3.And(d0 >= b[i], lv[i - 1] <= v, v <= lv[i]), f.braking(v, 0) <= gap)
            )
    return Query(ops, [lead >= 0], z3.And(*parts), {"d0": d0, "v": v, "lead_travel": lead})


def sampled(config: Config) -> Query:
    """Assume any level i in 0..n, any measured gap d >= 0 and lead speed v_a >= 0.
    Claim: the code's level_step gives a level j in 0..n with B_j <= d, j <= i + 1, and
    d >= D_j when j = i + 1 (bounds as the configured reading evaluates them)."""
    ladder = DecisionParams.from_config(config).ladder
    ops = fresh_ops()
    n = len(ladder.levels)
    level, in_range = level_var("level", n)
    gap, lead = reals("gap lead_speed")
    b, d = ladder.bounds(lead, ops)
    j = real(safe_controller.level_step(level, gap, b, d, ops))
    b_j = real(ops.cases(j, n, lambda k: b[k]))
    d_j = real(ops.cases(j, n, lambda k: d[k]))
    claim = z3.And(
        z3.Or([j == k for k in range(n)]),
        b_j <= gap,
        j <= level + 1,
        z3.Implies(j == level + 1, gap >= d_j),
    )
    return Query(
        ops,
        [in_range, gap >= 0, lead >= 0],
        claim,
        {"level": level, "gap": gap, "lead_speed": lead, "new_level": j},
    )


OBLIGATIONS = (
    Obligation("2a", "levels strictly increase from 0", levels_increasing),
    Obligation("2b", "B_i = B_{i-1} + B(v_i, v_{i-1})", braking_recursion),
    Obligation("2c", "D_{i+1} > B_i: every level has a stay region", stay_regions),
    Obligation("3a", "automaton keeps B(v_level) <= d (continuous time, paper)", continuous),
    Obligation("3b", "automaton keeps B(v_level) <= d (sampled time, the code)", sampled),
)
