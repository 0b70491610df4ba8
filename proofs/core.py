"""Obligations and the prover: a claim under assumptions, checked by z3.

An obligation builds a :class:`Query` for a configuration: z3 assumptions, the claim,
and the variables to show in a counterexample.  :func:`prove` asks z3 whether the
assumptions and the negated claim can hold together: *unsat* means proved, *sat*
gives a counterexample (the concrete values), and *unknown* or a timeout is a
failure, never a pass.  Square roots the code takes are checked to have non-negative
arguments, and case indices to be in range, under the assumptions (a separate query),
so they cannot make a query vacuous.  Before it accepts *unsat*, :func:`prove` also
checks that the assumptions themselves are satisfiable: contradictory assumptions (an
empty enclosure, a typo in a bound) would make every claim "proved", so such an
obligation fails as *vacuous*.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import z3

from safeacc.core.config import Config
from safeacc.proofs.z3ops import Z3Ops

PROVED, COUNTEREXAMPLE, UNKNOWN, VACUOUS = "proved", "counterexample", "unknown", "vacuous"


@dataclass
class Query:
    """What one obligation asks z3."""

    ops: Z3Ops
    assumptions: list[z3.BoolRef]
    claim: z3.BoolRef
    show: dict[str, z3.ExprRef]
    """Variables to print in a counterexample, by name."""
    hints: list[z3.BoolRef] = field(default_factory=list)
    """Extra constraints tried first when a counterexample exists, for a telling one
    (e.g. a car at speed rather than at rest); they never change the verdict."""


@dataclass(frozen=True)
class Obligation:
    """A proof obligation: its number, one-line statement and query builder.

    ``expect`` is PROVED for ordinary obligations and COUNTEREXAMPLE for the
    documented expected counterexamples (the obligation shows a hole that the
    implementation closes).  ``replay``, given the counterexample's values and the
    configuration, runs it in the simulator and describes what happens.
    """

    number: str
    title: str
    build: Callable[[Config], Query]
    expect: str = PROVED
    replay: Callable[[dict[str, float], Config], str] | None = None

    @property
    def doc(self) -> str:
        """The obligation's assumptions and claim (the builder's docstring)."""
        return (self.build.__doc__ or "").strip()


@dataclass
class Result:
    """The outcome of one obligation."""

    number: str
    title: str
    status: str
    expect: str
    seconds: float
    counterexample: dict[str, float] = field(default_factory=dict)
    replay: str = ""
    reason: str = ""
    assumptions: str = ""
    """"satisfiable" when z3 found a model of the assumptions (checked before an unsat is
    accepted), "unsatisfiable" (the obligation is vacuous), "unknown", or "" when the
    check was not reached."""

    @property
    def passed(self) -> bool:
        """Proved, or the expected counterexample was found."""
        return self.status == self.expect

    # A record's fields by name, like sim.scenarios' describe in shape only.
    def to_json(self) -> dict[str, Any]:
        return {
            "number": self.number,
            "title": self.title,
            "status": self.status,
            "expected": self.expect,
            "passed": self.passed,
            "seconds": round(self.seconds, 3),
            "counterexample": self.counterexample,
            "replay": self.replay,
            "reason": self.reason,
            "assumptions": self.assumptions,
        }


def value(model: z3.ModelRef, term: z3.ExprRef) -> float:
    """A model's value of ``term`` as a float (algebraic numbers approximated)."""
    v = model.eval(term, model_completion=True)
    if z3.is_true(v):
        return 1.0
    if z3.is_false(v):
        return 0.0
    if z3.is_rational_value(v):
        return float(Fraction(v.numerator_as_long(), v.denominator_as_long()))
    if z3.is_algebraic_value(v):
        return float(Fraction(v.approx(20).as_fraction()))
    return float(v.as_decimal(20).rstrip("?"))


def _solver(timeout_s: float) -> z3.Solver:
    s = z3.Solver()
    s.set("timeout", int(timeout_s * 1000))
    return s


def prove(ob: Obligation, config: Config, timeout_s: float = 60.0) -> Result:
    """Check ``ob`` for ``config``; never raises on a solver outcome."""
    start = time.perf_counter()
    q = ob.build(config)
    base = [*q.assumptions, *q.ops.side_conditions()]

    domain = _solver(timeout_s)
    domain.add(*base, q.ops.domain_violation())
    if (dom := domain.check()) != z3.unsat:
        reason = (
            "a square root of a negative number, or a case index out of range, is possible"
            if dom == z3.sat
            else f"z3 could not decide the square-root / index domains ({domain.reason_unknown()})"
        )
        return Result(
            ob.number,
            ob.title,
            UNKNOWN if dom != z3.sat else COUNTEREXAMPLE,
            ob.expect,
            time.perf_counter() - start,
            reason=reason,
        )

    sat_check = _solver(timeout_s)
    sat_check.add(*base)
    satisfiable = sat_check.check()
    if satisfiable != z3.sat:
        vacuous = satisfiable == z3.unsat
        return Result(
            ob.number,
            ob.title,
            VACUOUS if vacuous else UNKNOWN,
            ob.expect,
            time.perf_counter() - start,
            reason=(
                "the assumptions contradict each other: any claim would be proved"
                if vacuous
                else "z3 could not decide whether the assumptions hold "
                f"({sat_check.reason_unknown()})"
            ),
            assumptions="unsatisfiable" if vacuous else "unknown",
        )

    s = _solver(timeout_s)
    s.add(*base, z3.Not(q.claim))
    outcome = s.check()
    elapsed = time.perf_counter() - start
    sat = "satisfiable"
    if outcome == z3.unsat:
        return Result(ob.number, ob.title, PROVED, ob.expect, elapsed, assumptions=sat)
    if outcome == z3.unknown:
        return Result(
            ob.number, ob.title, UNKNOWN, ob.expect, elapsed, reason=s.reason_unknown(),
            assumptions=sat,
        )  # fmt: skip
    model = s.model()
    if q.hints:
        s.add(*q.hints)
        if s.check() == z3.sat:
            model = s.model()
    cex = {name: value(model, term) for name, term in q.show.items()}
    replay = ob.replay(cex, config) if ob.replay is not None else ""
    return Result(
        ob.number,
        ob.title,
        COUNTEREXAMPLE,
        ob.expect,
        time.perf_counter() - start,
        counterexample=cex,
        replay=replay,
        assumptions=sat,
    )
