"""Obligation 4: the Switch (paper section 2.3) and the command it leads to.

The Switch functions are looked up on the module at proof time, so a test that
replaces one (a mutant) is what gets proved.
"""

from __future__ import annotations

import z3

from safeacc.core import switch as sw
from safeacc.core.config import Config
from safeacc.proofs.core import COUNTEREXAMPLE, Obligation, Query
from safeacc.proofs.symbols import fresh_ops, reals, symbolic_decision
from safeacc.proofs.z3ops import real


def _speeds() -> tuple[z3.ArithRef, z3.ArithRef, z3.ArithRef, dict[str, z3.ArithRef]]:
    v_mpc, v_safe, v_max = reals("v_mpc v_safe v_max")
    return v_mpc, v_safe, v_max, {"v_mpc": v_mpc, "v_safe": v_safe, "v_max": v_max}


def rules_total(config: Config) -> Query:
    """Assume v_safe <= v_max.  Claim: for every v_mpc at least one of the three rules
    applies, the output is the speed of an applicable rule (so one of v_mpc, v_safe,
    v_max), and the mode names that rule."""
    v_mpc, v_safe, v_max, show = _speeds()
    ops = fresh_ops()
    out, mode = sw.paper_rules(v_mpc, v_safe, v_max, ops)
    r1 = z3.And(v_safe <= v_mpc, v_mpc <= v_max)
    r2, r3 = v_mpc <= v_safe, v_mpc >= v_max
    claim = z3.And(
        z3.Or(r1, r2, r3),
        z3.Or(
            z3.And(r1, out == v_mpc, mode == sw.MPC),
            z3.And(r2, out == v_safe, mode == sw.SAFE),
            z3.And(r3, out == v_max, mode == sw.VMAX),
        ),
    )
    return Query(ops, [v_safe <= v_max], claim, show)


def rules_bounded(config: Config) -> Query:
    """Assume v_safe <= v_max.  Claim: the paper's rules never exceed v_max, whatever
    v_mpc is."""
    v_mpc, v_safe, v_max, show = _speeds()
    ops = fresh_ops()
    out, _ = sw.paper_rules(v_mpc, v_safe, v_max, ops)
    return Query(ops, [v_safe <= v_max, v_max >= 0], real(out) <= v_max, show)


def rules_unguarded(config: Config) -> Query:
    """Expected counterexample: drop the assumption v_safe <= v_max.  Claim (false): the
    paper's rules still never exceed v_max.  z3 shows v_safe > v_max and v_mpc <= v_safe,
    where rule 2 answers v_safe; obligation 4d shows the implementation's guard."""
    v_mpc, v_safe, v_max, show = _speeds()
    ops = fresh_ops()
    out, _ = sw.paper_rules(v_mpc, v_safe, v_max, ops)
    return Query(ops, [v_max >= 0, v_safe >= 0], real(out) <= v_max, {**show, "output": real(out)})


def guarded(config: Config) -> Query:
    """No assumption on the inputs.  Claim: the Switch the controllers run never exceeds
    v_max, answers one of v_mpc, v_safe, v_max, and equals the paper's rules whenever
    v_safe <= v_max."""
    v_mpc, v_safe, v_max, show = _speeds()
    ops = fresh_ops()
    out, mode = sw.switch(v_mpc, v_safe, v_max, ops)
    paper, paper_mode = sw.paper_rules(v_mpc, v_safe, v_max, ops)
    claim = z3.And(
        real(out) <= v_max,
        z3.Or(out == v_mpc, out == v_safe, out == v_max),
        z3.Implies(v_safe <= v_max, z3.And(out == paper, mode == paper_mode)),
    )
    return Query(ops, [], claim, {**show, "output": real(out)})


def command_bounded(config: Config) -> Query:
    """Assume any automaton level, gap d >= 0, speed v >= 0, measured acceleration,
    lead speed >= 0, and any MPC output (v_mpc, u_mpc, success flag) whatsoever.  Claim:
    the target speed of the Hybrid Controller's decision (safeacc.core.hybrid.decide) is at
    most the v_max it computes, and v_max >= 0."""
    ops = fresh_ops()
    _, dec, inputs, domain = symbolic_decision(config, ops)
    # v_safe (the automaton's speed) is one term of the inputs and the claim is for any
    # v_safe, so it is replaced by a free variable (sound, and it spares z3 the ladder).
    v_safe = z3.Real("v_safe")
    target = z3.substitute(real(dec.target), (real(dec.v_safe), v_safe))
    claim = z3.And(target <= real(dec.v_max), real(dec.v_max) >= 0)
    show = {k: v for k, v in inputs.items() if k not in ("u_mpc", "mpc_ok")}
    show |= {"v_safe": v_safe, "target": target, "v_max": real(dec.v_max)}
    return Query(ops, [*domain, inputs["gap"] >= 0], claim, show)


OBLIGATIONS = (
    Obligation("4a", "Switch: the three rules are total; output is one of them", rules_total),
    Obligation("4b", "Switch: never above v_max given v_safe <= v_max", rules_bounded),
    Obligation(
        "4c",
        "Switch without v_safe <= v_max exceeds v_max (expected)",
        rules_unguarded,
        expect=COUNTEREXAMPLE,
    ),
    Obligation("4d", "Switch as run: the guard keeps it <= v_max for all inputs", guarded),
    Obligation("4e", "Hybrid command: target speed <= v_max, any MPC output", command_bounded),
)
