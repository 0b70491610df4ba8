"""Obligation 2: the Safe Controller's ladder is well formed (paper section 2.2).

The ladder's constants are evaluated by the code (:meth:`Ladder.bounds`) on exact
rationals; for the ``relative`` reading they depend on the lead speed, which is then a
universally quantified variable.
"""

from __future__ import annotations

from typing import Any

import z3

from safeacc.core.config import Config
from safeacc.core.hybrid import DecisionParams
from safeacc.core.safe_controller import Ladder
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import exact_ladder, fresh_ops, reals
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


OBLIGATIONS = (
    Obligation("2a", "levels strictly increase from 0", levels_increasing),
    Obligation("2b", "B_i = B_{i-1} + B(v_i, v_{i-1})", braking_recursion),
    Obligation("2c", "D_{i+1} > B_i: every level has a stay region", stay_regions),
)
