"""Shared pieces of the obligations: fresh variables and exact constants."""

from __future__ import annotations

import dataclasses
from fractions import Fraction
from types import SimpleNamespace

import z3

from safeacc.core import hybrid, uncertainty, vmax
from safeacc.core.config import Config
from safeacc.core.hybrid import DecisionParams
from safeacc.core.safe_controller import Ladder
from safeacc.core.uncertainty import UncertaintyParams
from safeacc.proofs.z3ops import Z3Ops


def reals(names: str) -> list[z3.ArithRef]:
    """z3 real variables, one per space-separated name."""
    return list(z3.Reals(names))


def level_var(name: str, count: int) -> tuple[z3.ArithRef, z3.BoolRef]:
    """A level index variable and the assumption that it is one of 0..count-1."""
    x = z3.Real(name)
    return x, z3.Or([x == k for k in range(count)])


def exact(x: float) -> Fraction:
    """The rational z3 uses for the Python float ``x`` (its shortest decimal form)."""
    return Fraction(repr(float(x)))


def exp_neg_enclosure(x: Fraction, terms: int = 30) -> tuple[Fraction, Fraction]:
    """Rational bounds lo < exp(-x) < hi for x > 0.

    For 0 < x <= 1 the Taylor series of exp(-x) alternates with terms decreasing in
    size, so its value lies strictly between consecutive partial sums; a larger x is
    halved k times first and both bounds squared k times (exp(-x) = exp(-x/2^k)^(2^k),
    and squaring keeps the order of positive numbers).  Written by hand because no
    maintained package gives certified rational bounds of exp.
    """
    if x <= 0:
        raise ValueError(f"need x > 0, got {x}")
    halvings = 0
    while x > 1:
        x, halvings = x / 2, halvings + 1
    partial, term = Fraction(1), Fraction(1)
    previous = partial
    for k in range(1, terms + 2):
        previous = partial
        term = term * (-x) / k
        partial += term
    lo, hi = min(previous, partial), max(previous, partial)
    for _ in range(halvings):
        lo, hi = lo * lo, hi * hi
    return lo, hi


def q(x: Fraction) -> z3.ArithRef:
    """A Fraction as an exact z3 rational."""
    return z3.Q(x.numerator, x.denominator)


def fresh_ops() -> Z3Ops:
    return Z3Ops()


def exact_ladder(config: Config) -> Ladder:
    """The configured ladder with its levels as exact z3 rationals.

    The running code evaluates B_i and D_i in floating point; the identities of
    obligations 2 and 3a are about the exact values (rounding is not covered).
    """
    ladder = DecisionParams.from_config(config).ladder
    return dataclasses.replace(ladder, levels=tuple(z3.RealVal(v) for v in ladder.levels))


def exact_vmax(p: vmax.VmaxParams) -> vmax.VmaxParams:
    """``p`` with every number an exact z3 rational of its declared (decimal) value.

    So a constant the code derives from them (a segment's duration L - (n-1) Delta, the
    standstill speed (a_m + b) tau) is exact in the proofs; the float path's rounding of
    them is obligation 6c's business.
    """
    return dataclasses.replace(
        p,
        **{
            name: z3.RealVal(repr(float(getattr(p, name))))
            for name in ("brake", "max_accel", "tau", "lag_spread", "push", "period", "latency")
        },
        # a bound on the car ahead's braking as an exact rational; none stays the plain 0
        # that makes vmax.room the gap itself
        **({"lead_stop": z3.RealVal(repr(float(p.lead_stop)))} if p.lead_stop else {}),
    )


def exact_uncertainty(u: UncertaintyParams) -> UncertaintyParams:
    """``u`` with every bound an exact z3 rational."""
    return UncertaintyParams(
        **{f.name: z3.RealVal(repr(float(getattr(u, f.name)))) for f in dataclasses.fields(u)}
    )


def exact_params(config: Config) -> hybrid.DecisionParams:
    """The decision's parameters for ``config`` with exact rationals (see :func:`exact_vmax`)."""
    p = hybrid.DecisionParams.from_config(config)
    return dataclasses.replace(
        p,
        ladder=exact_ladder(config),
        vmax=exact_vmax(p.vmax),
        nominal=exact_vmax(p.nominal),
        uncertainty=exact_uncertainty(p.uncertainty),
        gain=z3.RealVal(repr(float(p.gain))),
        nominal_accel=z3.RealVal(repr(float(p.nominal_accel))),
        nominal_brake=z3.RealVal(repr(float(p.nominal_brake))),
        lag=z3.RealVal(repr(float(p.lag))),
    )


def pending_vars(
    p: vmax.VmaxParams, prefix: str = "pending"
) -> tuple[list[z3.ArithRef], list[z3.BoolRef]]:
    """Variables for the controller's pending requests and the assumption that each lies
    in [-b, a_m] (every request the controller sends does)."""
    xs = [z3.Real(f"{prefix}{i + 1}") for i in range(p.pending_count)]
    return xs, [z3.And(x >= -p.brake, x <= p.max_accel) for x in xs]


def symbolic_decision(
    config: Config, ops: Z3Ops
) -> tuple[hybrid.DecisionParams, hybrid.Decision, dict[str, z3.ExprRef], list[z3.BoolRef]]:
    """``hybrid.decide`` on free symbols: any level, measurements (gap, speed, acceleration,
    lead speed), age, pending requests in [-b, a_m], and ANY MPC output (v_mpc, u_mpc,
    success flag).  The measurements reach ``decide`` through the glue the controllers
    use, :func:`safeacc.core.uncertainty.measured`.

    Returns the parameters, the symbolic decision, the inputs by name (for the
    counterexample) and the domain: a valid level, measured speed >= 0, lead speed >= 0,
    age >= 0, pending requests in range (the gap's sign is the caller's assumption).
    """
    p = exact_params(config)
    level, in_range = level_var("level", len(p.ladder.levels))
    gap, v, a, lead, v_mpc, u_mpc, age = reals("gap v a_meas lead_speed v_mpc u_mpc age")
    pending, pending_ok = pending_vars(p.vmax)
    ok = z3.Bool("mpc_ok")
    obs = SimpleNamespace(gap=gap, ego_speed=v, ego_accel=a, lead_speed=lead)
    m = uncertainty.measured(obs, ops)
    dec = hybrid.decide(p, level, pending, m, v_mpc, u_mpc, ok, ops, age=age)
    inputs = {
        "level": level,
        "gap": gap,
        "v": v,
        "a_meas": a,
        "lead_speed": lead,
        "age": age,
        **{f"pending{i + 1}": x for i, x in enumerate(pending)},
        "v_mpc": v_mpc,
        "u_mpc": u_mpc,
        "mpc_ok": ok,
    }
    return p, dec, inputs, [in_range, v >= 0, lead >= 0, age >= 0, *pending_ok]
