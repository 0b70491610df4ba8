"""Obligation 6c: the float admissibility test implies the exact one (rounding margin).

The running code evaluates the admissibility test in IEEE 754 double precision; the
other obligations prove the exact (real-number) test safe.  Near the boundary a float
test could pass where the exact one fails (from gap = U(w) plus one ulp, braking at b,
the exact plant touches the car ahead).  The code therefore tests
``R + mu < gap`` (mu = :data:`safeacc.core.vmax.ROUNDING_MARGIN`), and
this obligation proves that whenever that float test passes, the exact R < gap holds.

How: a forward error analysis (the technique of tools such as Daisy or FPTaylor),
carried out by running *the code's own functions* (``hybrid.state_bounds`` and
``vmax.admissible`` with ``measured``) on :class:`Approx` numbers.  An Approx is a pair
(exact value e as a z3 term, bound err on |float value - e| as a z3 term).  The standard
model of IEEE 754 arithmetic (Higham, *Accuracy and Stability of Numerical Algorithms*,
section 2.2) says each of +, -, *, / of two doubles returns the exact result times
(1 + delta) with |delta| <= 2^-53, plus at most 2^-1074 absolute when the result is
subnormal; a constant written in decimal in the configuration is stored within 2^-53
relative of its decimal value.  Each operation propagates and adds to err accordingly;
min and max propagate the larger err (they are exact and 1-Lipschitz in each argument).
z3 then proves, over the physical domain (measured speed in [0, 100] m/s, acceleration in
[-50, 50] m/s^2, gap in [-10, 10^4] m, requests in [-b, a_m]), that the margins cover
the accumulated error: the float test passing implies e_R < e_gap.  The inputs (the
measurements and the requests) are doubles, so they enter with err = 0.
"""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction
from typing import Any, cast

import z3

from safeacc.core import hybrid, vmax
from safeacc.core.config import Config
from safeacc.core.uncertainty import Measured, UncertaintyParams
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import exact, fresh_ops, q
from safeacc.proofs.z3ops import Z3Ops, real

UNIT = Fraction(1, 2**53)
"""Unit roundoff of binary64."""
TINY = Fraction(1, 2**1074)
"""Largest absolute error of an operation with a subnormal result."""

DOMAIN = {
    "gap_m": (Fraction(-10), Fraction(10**4)),
    "v_m": (Fraction(0), Fraction(100)),
    "a_m": (Fraction(-50), Fraction(50)),
    "lead_m": (Fraction(0), Fraction(100)),
}
"""The physical domain of the measurements [m, m/s, m/s^2, m/s] the obligation covers."""


def _mag(lo: Fraction, hi: Fraction) -> Fraction:
    return max(abs(lo), abs(hi))


class Tape:
    """Collects the comparisons of float values a computation on :class:`Approx` makes."""

    def __init__(self) -> None:
        self.assumptions: list[z3.BoolRef] = []
        """|float value - exact value| <= err for every compared value."""

    def floated(self, x: Approx, name: str) -> z3.ArithRef:
        f = z3.FreshReal(name)
        err = q(x.err)
        self.assumptions += [f - x.e <= err, x.e - f <= err]
        return f


class Approx:
    """A float computation tracked as its exact value ``e`` (a z3 term), an interval
    [lo, hi] containing it over the domain and a bound ``err`` on |float - e| (exact
    rationals computed by interval arithmetic, so the analysis itself is exact)."""

    def __init__(
        self, exact: Any, tape: Tape, lo: Fraction, hi: Fraction, err: Fraction = Fraction(0)
    ) -> None:
        self.e = real(exact)
        self.tape = tape
        self.lo, self.hi, self.err = lo, hi, err

    @property
    def mag(self) -> Fraction:
        return _mag(self.lo, self.hi)

    def const(self, c: Any) -> Approx:
        """A decimal constant of the configuration, stored as the nearest double."""
        if isinstance(c, Approx):
            return c
        v = exact(float(c))
        return Approx(q(v), self.tape, v, v, UNIT * abs(v))

    lift = const

    def _round(self, e: z3.ArithRef, lo: Fraction, hi: Fraction, err: Fraction) -> Approx:
        return Approx(e, self.tape, lo, hi, err + UNIT * (_mag(lo, hi) + err) + TINY)

    def __add__(self, other: Any) -> Approx:
        o = self.lift(other)
        return self._round(self.e + o.e, self.lo + o.lo, self.hi + o.hi, self.err + o.err)

    __radd__ = __add__

    def __sub__(self, other: Any) -> Approx:
        o = self.lift(other)
        return self._round(self.e - o.e, self.lo - o.hi, self.hi - o.lo, self.err + o.err)

    def __rsub__(self, other: Any) -> Approx:
        return self.lift(other) - self

    def __mul__(self, other: Any) -> Approx:
        o = self.lift(other)
        corners = [x * y for x in (self.lo, self.hi) for y in (o.lo, o.hi)]
        err = self.mag * o.err + o.mag * self.err + self.err * o.err
        return self._round(self.e * o.e, min(corners), max(corners), err)

    __rmul__ = __mul__

    def __truediv__(self, other: Any) -> Approx:
        o = self.lift(other)
        if not o.lo > o.err:  # only positive divisors occur (b, 2 b)
            raise ValueError(f"division by a value that may be near 0: [{o.lo}, {o.hi}]")
        corners = [x / y for x in (self.lo, self.hi) for y in (o.lo, o.hi)]
        lo, hi = min(corners), max(corners)
        err = (self.err + _mag(lo, hi) * o.err) / (o.lo - o.err)
        return self._round(self.e / o.e, lo, hi, err)

    def __neg__(self) -> Approx:
        return Approx(-self.e, self.tape, -self.hi, -self.lo, self.err)

    def __lt__(self, other: Any) -> z3.BoolRef:
        """The float comparison: true for the (unknown) float values within the errors."""
        o = self.lift(other)
        return self.tape.floated(self, "float_lhs") < self.tape.floated(o, "float_rhs")


class ApproxOps(Z3Ops):
    """:class:`safeacc.core.numeric.Ops` on :class:`Approx` values (min and max only: the
    admissibility test uses no other branching).  Both are exact and 1-Lipschitz in each
    argument, so their float error is the larger of the arguments'."""

    def max(self, a: Any, b: Any) -> Approx:
        x, y = _pair(a, b)
        e = z3.If(x.e >= y.e, x.e, y.e)
        return Approx(e, x.tape, max(x.lo, y.lo), max(x.hi, y.hi), max(x.err, y.err))

    def min(self, a: Any, b: Any) -> Approx:
        x, y = _pair(a, b)
        e = z3.If(x.e <= y.e, x.e, y.e)
        return Approx(e, x.tape, min(x.lo, y.lo), min(x.hi, y.hi), max(x.err, y.err))

    def finite(self, x: Any, name: str) -> Any:
        return x

    def sqrt(self, x: Any) -> Approx:
        """Correctly rounded square root of a value >= 0 (the ``ideal`` model's test):
        |fl(sqrt(x~)) - sqrt(x)| <= sqrt(|x~ - x|) + u sqrt(x~) + tiny (sqrt is
        1/2-Hoelder), exact value a fresh z3 root r >= 0 with r^2 = x."""
        if not isinstance(x, Approx):
            raise TypeError("sqrt of a value the analysis does not track")
        if x.lo < 0:
            raise ValueError(f"sqrt of a value that may be negative: [{x.lo}, {x.hi}]")
        root = z3.FreshReal("sqrt")
        x.tape.assumptions += [root >= 0, root * root == x.e]
        hi = _sqrt_up(x.hi)
        err = _sqrt_up(x.err) + UNIT * _sqrt_up(x.hi + x.err) + TINY
        return Approx(root, x.tape, _sqrt_down(x.lo), hi, err)


def _sqrt_up(x: Fraction) -> Fraction:
    """A rational >= sqrt(x) (x >= 0), within 2^-60 relative."""
    scale = 2**120
    r = math.isqrt(math.ceil(x * scale * scale))
    return Fraction(r + 1, scale)


def _sqrt_down(x: Fraction) -> Fraction:
    """A rational <= sqrt(x) (x >= 0)."""
    scale = 2**120
    return Fraction(math.isqrt(math.floor(x * scale * scale)), scale)


def _pair(a: Any, b: Any) -> tuple[Approx, Approx]:
    anchor = a if isinstance(a, Approx) else b
    return anchor.lift(a), anchor.lift(b)


def _approx_params(config: Config, tape: Tape) -> hybrid.DecisionParams:
    """The decision's parameters with every number an :class:`Approx` constant."""
    p = hybrid.DecisionParams.from_config(config)
    anchor = Approx(real(0), tape, Fraction(0), Fraction(0))
    v = p.vmax
    fields = ("brake", "max_accel", "tau", "lag_spread", "push", "period", "latency")
    # Approx constants where the dataclasses declare floats: the Ops duck typing
    exact: dict[str, Any] = {f: anchor.const(getattr(v, f)) for f in fields}
    if v.lead_stop:  # a bound on the car ahead's braking: its credit is rounded too
        exact["lead_stop"] = anchor.const(v.lead_stop)
    vp = dataclasses.replace(v, **exact)
    u = p.uncertainty
    up = UncertaintyParams(
        **{f.name: cast(Any, anchor.const(getattr(u, f.name))) for f in dataclasses.fields(u)}
    )
    return dataclasses.replace(p, vmax=vp, uncertainty=up)


def margin(config: Config) -> Query:
    """Assume measurements in the physical domain (module docstring), age 0 and a
    request and pending requests in [-b, a_m], all doubles, and the float admissibility
    test (``vmax.admissible`` evaluated in floats, its compared values within the error
    bounds the analysis computes) passing.  Claim: the exact test passes without margin:
    exact R < exact gap bound (the exact room, :func:`safeacc.core.vmax.room`, when the
    car ahead's braking is bounded: its credit k v_l^2 is rounded too)."""
    tape = Tape()
    ops = ApproxOps()
    p = _approx_params(config, tape)
    b, top = exact(config.safe.emergency_brake), exact(config.vehicle.max_accel)
    names = ("gap_m", "v_m", "a_m", "lead_m")
    gap, v, a, lead = (Approx(z3.Real(n), tape, *DOMAIN[n]) for n in names)
    u = Approx(z3.Real("u"), tape, -b, top)
    pending = [
        Approx(z3.Real(f"pending{i + 1}"), tape, -b, top) for i in range(p.vmax.pending_count)
    ]
    bnd = hybrid.state_bounds(p, Measured(gap, v, a, lead), 0.0, ops)
    passes = vmax.admissible(bnd, u, pending, p.vmax, ops)
    inputs = [gap, v, a, lead, u, *pending]
    assume = [c for x in inputs for c in (x.e >= q(x.lo), x.e <= q(x.hi))]
    show = {"gap_m": gap.e, "v_m": v.e, "a_m": a.e, "u": u.e}
    if p.vmax.model == "ideal":
        # The paper's test v < sqrt(2 b d) has no rounding margin: the claim is that the
        # exact test passes (it need not: a counterexample shows the missing margin).
        root = ops.sqrt(2.0 * p.vmax.brake * ops.max(bnd.gap, 0.0))
        claim = bnd.speed.e < root.e
        return Query(fresh_ops(), [*assume, *tape.assumptions, passes], claim, show)
    r = vmax.reach(bnd.speed, bnd.accel, vmax.envelope(u, pending, p.vmax, ops), p.vmax, ops)
    # The reach is one term of the inputs; only its interval matters to the claim, so it
    # is replaced by a variable R in [lo, hi] (sound: every value it takes lies there),
    # which leaves z3 a linear question.
    reach_var = z3.Real("R")
    assume += [z3.substitute(c, (r.e, reach_var)) for c in (*tape.assumptions, passes)]
    assume += [reach_var >= q(r.lo), reach_var <= q(r.hi)]
    show["R"] = reach_var
    return Query(fresh_ops(), assume, reach_var < vmax.room(bnd, p.vmax, ops).e, show)


OBLIGATIONS = (Obligation("6c", "rounding: the float test implies the exact one", margin),)
