"""Differential tests: each shared function gives the same answer on floats (the running
path) and on z3 terms (the proved path), on random inputs."""

from __future__ import annotations

import math

import z3
from hypothesis import given
from hypothesis import strategies as st

from safeacc import Config
from safeacc.core import hybrid, safe_controller, switch, vmax
from safeacc.core.config import READINGS
from safeacc.core.hybrid import DecisionParams
from safeacc.core.uncertainty import Bounds, Measured
from safeacc.proofs.core import value
from safeacc.proofs.symbols import exact_params, exact_vmax, fresh_ops
from safeacc.proofs.z3ops import Z3Ops, real

CFG = Config()
PARAMS = hybrid.DecisionParams.from_config(CFG)
VP = DecisionParams.from_config(CFG).vmax

speed = st.floats(0.0, 40.0, allow_nan=False)
gap = st.floats(0.0, 250.0, allow_nan=False)
accel = st.floats(-12.0, 3.0, allow_nan=False)
anything = st.floats(-100.0, 100.0, allow_nan=False)


def z3_eval(ops: Z3Ops, term) -> float:
    """The value of a z3 term built from constants (square roots resolved by the solver)."""
    s = z3.Solver()
    s.add(*ops.side_conditions())
    assert s.check() == z3.sat
    return value(s.model(), real(term) if not isinstance(term, z3.BoolRef) else term)


def close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)


@given(anything, anything, anything)
def test_switch_agrees(v_mpc, v_safe, v_max):
    ops = fresh_ops()
    out_f, mode_f = switch.switch(v_mpc, v_safe, v_max)
    out_z, mode_z = switch.switch(z3.RealVal(v_mpc), z3.RealVal(v_safe), z3.RealVal(v_max), ops)
    assert close(out_f, z3_eval(ops, out_z))
    assert mode_f == round(z3_eval(ops, mode_z))


@given(gap, speed, accel, st.sampled_from(("sampled", "ideal")))
def test_v_max_agrees(d, v, a, model_name):
    p = DecisionParams.from_config(CFG.replace(safe={"vmax_model": model_name})).vmax
    ops = fresh_ops()
    b = Bounds(d, v + 0.2, a, 0.0)
    zb = Bounds(*(z3.RealVal(x) for x in b))
    assert close(vmax.v_max(b, v, p), z3_eval(ops, vmax.v_max(zb, z3.RealVal(v), p, ops)))


@given(speed, accel, st.floats(-12.0, 3.0), st.floats(-12.0, 3.0), gap)
def test_reach_and_admissible_agree(v, a, u, pend, d):
    ops = fresh_ops()
    zp = exact_vmax(VP)
    segs_f = vmax.envelope(u, [pend], VP)
    segs_z = vmax.envelope(z3.RealVal(u), [z3.RealVal(pend)], zp, ops)
    r_f = vmax.reach(v, a, segs_f, VP)
    r_z = z3_eval(ops, vmax.reach(z3.RealVal(v), z3.RealVal(a), segs_z, zp, ops))
    assert close(r_f, r_z)
    if abs(r_f - d) > 1e-6:  # away from the boundary, where the margin decides
        b, zb = Bounds(d, v, a, 0.0), Bounds(*(z3.RealVal(x) for x in (d, v, a, 0.0)))
        z = vmax.admissible(zb, z3.RealVal(u), [z3.RealVal(pend)], zp, ops)
        assert vmax.admissible(b, u, [pend], VP) == bool(z3_eval(ops, z))


@given(speed, accel, st.floats(-12.0, 3.0), st.floats(-12.0, 3.0), st.integers(-8, 8))
def test_float_test_never_admits_what_the_exact_reach_refuses(v, a, u, pend, ulps):
    """Issue 7, 8: at the boundary (the gap a few ulps around the float reach) the float
    test passes only where the exact reach (rationals of the same doubles, exact
    constants) is below the gap."""
    from fractions import Fraction

    segs = vmax.envelope(u, [pend], VP)
    r = vmax.reach(v, a, segs, VP)
    d = r + vmax.ROUNDING_MARGIN
    for _ in range(abs(ulps)):
        d = math.nextafter(d, math.inf if ulps > 0 else -math.inf)
    if not vmax.admissible(Bounds(d, v, a, 0.0), u, [pend], VP):
        return
    ops = fresh_ops()
    zp = exact_vmax(VP)
    args = [z3.RealVal(Fraction(x)) for x in (v, a)]  # the doubles, exactly
    z_segs = vmax.envelope(z3.RealVal(Fraction(u)), [z3.RealVal(Fraction(pend))], zp, ops)
    exact = z3.simplify(real(vmax.reach(*args, z_segs, zp, ops)))
    assert Fraction(exact.as_fraction()) < Fraction(d)


@given(st.integers(0, 8), gap, speed, st.sampled_from(READINGS))
def test_level_step_agrees(level, d, lead, reading):
    ladder = DecisionParams.from_config(CFG.replace(safe={"reading": reading})).ladder
    ops = fresh_ops()
    new_f, v_f = safe_controller.safe_step(ladder, level, d, lead)
    new_z, v_z = safe_controller.safe_step(
        ladder, z3.RealVal(level), z3.RealVal(d), z3.RealVal(lead), ops
    )
    assert new_f == round(z3_eval(ops, new_z))
    assert close(v_f, z3_eval(ops, v_z))


@given(
    st.integers(0, 8), gap, speed, accel, speed, anything, st.floats(-6.0, 3.0),
    st.booleans(), st.floats(-12.0, 3.0), st.floats(0.0, 0.5),
)  # fmt: skip
def test_decide_agrees(level, d, v, a, lead, v_mpc, u_mpc, ok, pend, age):
    ops = fresh_ops()
    m = Measured(d, v, a, lead)
    f = hybrid.decide(PARAMS, level, [pend], m, v_mpc, u_mpc, ok, age=age)
    zm = Measured(*(z3.RealVal(x) for x in m))
    zs = [z3.RealVal(x) for x in (level, v_mpc, u_mpc)]
    z = hybrid.decide(
        exact_params(CFG), zs[0], [z3.RealVal(pend)], zm, zs[1], zs[2], z3.BoolVal(ok), ops,
        age=z3.RealVal(age),
    )  # fmt: skip
    for name in ("level", "v_safe", "v_max", "target", "mode"):
        assert close(float(getattr(f, name)), z3_eval(ops, getattr(z, name))), name
    assert f.emergency == bool(z3_eval(ops, z.emergency))
    if not f.emergency:
        assert close(f.accel, z3_eval(ops, z.accel))
