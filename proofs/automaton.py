"""Obligation 3: the automaton preserves B(v_level) <= d (paper section 2.2, theorem).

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

import z3

from safeacc.core import safe_controller
from safeacc.core.config import Config
from safeacc.core.hybrid import DecisionParams
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import exact_ladder, fresh_ops, level_var, reals
from safeacc.proofs.z3ops import real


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
    Obligation("3a", "automaton keeps B(v_level) <= d (continuous time, paper)", continuous),
    Obligation("3b", "automaton keeps B(v_level) <= d (sampled time, the code)", sampled),
)
