"""Obligations 10a-10f: how the car drives, not only that it does not collide.

Safety alone is kept by a car that never moves, or brakes at b whenever it can.  These
obligations pin the decision (``hybrid.decide``, the Switch, the automaton) to what the
paper's design says it does, so a mutant that keeps the car safe but changes how it
drives fails ``prove``:

* 10a, 10f (the MPC passes through, section 3.1): with v_mpc strictly between v_safe
  and v_max the Switch chooses MPC mode and the target v_mpc (10a); in MPC mode an
  admissible MPC input in [-b, a_m] is sent unchanged, without the emergency rule (10f);
* 10b (no needless emergency braking): the emergency rule fires only when the mode's
  proposal (in [-b, a_m]) fails the admissibility test, whatever the mode, the MPC
  output and the pending requests; with 6a, 6d and 6e it never fires below v_max;
* 10c (SAFE mode brakes nominally): in SAFE mode without the emergency flag the request
  is at least -b_n (the Safe Controller's nominal braking, section 2.2): harder braking
  is always flagged as an emergency;
* 10d (the automaton climbs, section 2.2): at level i with B_i <= d, the level climbs to
  i + 1 exactly when d >= D_{i+1}, else stays; with d < B_i it drops to the highest
  level j with B_j <= d, not lower;
* 10e (the car moves off): at the paper's start (gap 10 m, at rest, the car ahead at
  rest, level 0, no request in flight), with the MPC failing, the request is positive.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import z3

from safeacc.core import hybrid, safe_controller, switch, uncertainty, vmax
from safeacc.core.config import Config
from safeacc.core.uncertainty import Bounds, Measured
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import exact_params, fresh_ops, level_var, reals, symbolic_decision
from safeacc.proofs.z3ops import Z3Ops, real
from safeacc.sim.scenarios import INITIAL_GAP


def _bounds(p: hybrid.DecisionParams, inputs: dict[str, Any], ops: Z3Ops) -> Bounds:
    obs = SimpleNamespace(
        gap=inputs["gap"],
        ego_speed=inputs["v"],
        ego_accel=inputs["a_meas"],
        lead_speed=inputs["lead_speed"],
    )
    return hybrid.state_bounds(p, uncertainty.measured(obs, ops), inputs["age"], ops)


def switch_passes_through(config: Config) -> Query:
    """Assume any v_safe, v_max and a v_mpc strictly between them.  Claim: the Switch
    chooses MPC mode and the target v_mpc (the paper's middle rule, section 3.1)."""
    ops = fresh_ops()
    v_mpc, v_safe, v_limit = reals("v_mpc v_safe v_max")
    target, mode = switch.switch(v_mpc, v_safe, v_limit, ops)
    claim = z3.And(mode == switch.MPC, real(target) == v_mpc)
    show = {"v_mpc": v_mpc, "v_safe": v_safe, "v_max": v_limit}
    return Query(ops, [v_safe < v_mpc, v_mpc < v_limit], claim, show)


def mpc_input_passes_through(config: Config) -> Query:
    """Assume any level, measurements, age, pending requests and a successful MPC output.
    Claim: in MPC mode, an MPC input u_mpc in [-b, a_m] that passes the admissibility
    test is sent unchanged, without the emergency rule."""
    ops = fresh_ops()
    p, dec, inputs, domain = symbolic_decision(config, ops)
    u_mpc = inputs["u_mpc"]
    b, top = real(p.vmax.brake), real(p.vmax.max_accel)
    pending = [inputs[f"pending{i + 1}"] for i in range(p.vmax.pending_count)]
    ok = vmax.admissible(_bounds(p, inputs, ops), u_mpc, pending, p.vmax, ops)
    premise = z3.And(inputs["mpc_ok"], dec.mode == switch.MPC, u_mpc >= -b, u_mpc <= top, ok)
    claim = z3.Implies(premise, z3.And(real(dec.accel) == u_mpc, z3.Not(dec.emergency)))
    return Query(ops, domain, claim, {**inputs, "request": real(dec.accel)})


def emergency_only_when_needed(config: Config) -> Query:
    """Assume any level, measurements, age, pending requests and ANY MPC output.  Claim:
    the mode's proposal lies in [-b, a_m]; without the emergency flag it is the request;
    the flag is set only when the proposal fails the admissibility test.  (With 6a, 6d
    and 6e every request in [-b, a_m] is admissible below v_max: there the emergency
    rule never fires.)"""
    ops = fresh_ops()
    p, dec, inputs, domain = symbolic_decision(config, ops)
    pending = [inputs[f"pending{i + 1}"] for i in range(p.vmax.pending_count)]
    u = real(dec.proposal)
    b, top = real(p.vmax.brake), real(p.vmax.max_accel)
    ok = vmax.admissible(_bounds(p, inputs, ops), u, pending, p.vmax, ops)
    claim = z3.And(
        u >= -b,
        u <= top,
        z3.Implies(z3.Not(dec.emergency), real(dec.accel) == u),
        z3.Implies(dec.emergency, z3.Not(ok)),
    )
    return Query(ops, domain, claim, {**inputs, "proposal": u})


def safe_mode_brakes_nominally(config: Config) -> Query:
    """Assume any level, measurements, age, pending requests and ANY MPC output.  Claim:
    in SAFE mode without the emergency flag, the request is at least -b_n."""
    ops = fresh_ops()
    p, dec, inputs, domain = symbolic_decision(config, ops)
    claim = z3.Implies(
        z3.And(dec.mode == switch.SAFE, z3.Not(dec.emergency)),
        real(dec.accel) >= -real(p.nominal_brake),
    )
    return Query(ops, domain, claim, {**inputs, "request": real(dec.accel)})


def automaton_climbs(config: Config) -> Query:
    """Assume any level i, gap d >= 0 and lead speed >= 0.  Claim, for the ladder's bounds
    B_j, D_j at that lead speed: with d >= B_i, the new level is i + 1 if i < n and d >=
    D_{i+1}, else i; with d < B_i, it is the highest j < i with B_j <= d."""
    ops = fresh_ops()
    p = exact_params(config)
    top = len(p.ladder.levels) - 1
    level, in_range = level_var("level", top + 1)
    gap, lead = reals("gap lead_speed")
    bounds_b, bounds_d = p.ladder.bounds(lead, ops)
    new, _ = safe_controller.safe_step(p.ladder, level, gap, lead, ops)
    claims = []
    for i in range(top + 1):
        b_i = real(bounds_b[i])
        stay_or_climb = i if i == top else z3.If(gap >= real(bounds_d[i + 1]), i + 1, i)
        highest = 0
        for j in range(1, i):
            highest = z3.If(gap >= real(bounds_b[j]), j, highest)
        expected = z3.If(gap >= b_i, stay_or_climb, highest)
        claims.append(z3.Implies(level == i, new == expected))
    assume = [in_range, gap >= 0, lead >= 0]
    return Query(ops, assume, z3.And(*claims), {"level": level, "gap": gap, "lead": lead})


def moves_off(config: Config) -> Query:
    """Claim: at the paper's start (gap 10 m, speed 0, acceleration 0, the car ahead at
    rest, level 0, every pending request 0) with the MPC failing, the request is > 0."""
    ops = fresh_ops()
    p = exact_params(config)
    m = Measured(real(INITIAL_GAP), real(0), real(0), real(0))
    pending = [real(0)] * p.vmax.pending_count
    dec = hybrid.decide(p, 0, pending, m, real(0), real(0), z3.BoolVal(False), ops)
    return Query(ops, [], real(dec.accel) > 0, {"request": real(dec.accel)})


OBLIGATIONS = (
    Obligation("10a", "behaviour: the Switch passes v_mpc between v_safe and v_max",
               switch_passes_through),
    Obligation("10f", "behaviour: in MPC mode an admissible MPC input is sent unchanged",
               mpc_input_passes_through),
    Obligation("10b", "behaviour: emergency only when the proposal is not admissible",
               emergency_only_when_needed),
    Obligation("10c", "behaviour: SAFE mode brakes at most at -b_n unflagged",
               safe_mode_brakes_nominally),
    Obligation("10d", "behaviour: the automaton climbs and drops as the paper's", automaton_climbs),
    Obligation("10e", "behaviour: from the paper's start the car moves off", moves_off),
)  # fmt: skip
