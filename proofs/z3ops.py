"""The numeric interface of :mod:`safeacc.core.numeric` on z3 terms.

Every value is a z3 *real* (integers such as level indices and mode codes become real
constants), so each query stays in non-linear real arithmetic, which z3 decides.
``sqrt`` introduces a fresh variable s with s >= 0 and s^2 = x under the condition
x >= 0, and remembers x: :func:`safeacc.proofs.core.prove` checks separately that no square
root is ever taken of a negative number, so a side condition can never make a query
vacuously true.  ``cases`` likewise remembers the condition "the index is one of
0..count-1"; the prover checks it always holds (on floats an index out of range raises,
so on z3 terms it must be a failed obligation, not a silent choice of the last case).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import z3


def real(x: Any) -> z3.ArithRef:
    """``x`` as a z3 real term (Python numbers become exact rationals of their decimal form)."""
    if isinstance(x, z3.ArithRef):
        return z3.ToReal(x) if x.is_int() else x
    if isinstance(x, bool):
        raise TypeError("a truth value where a number was expected")
    return z3.RealVal(x)


def boolean(c: Any) -> z3.BoolRef:
    """``c`` as a z3 Boolean term."""
    if isinstance(c, z3.BoolRef):
        return c
    if isinstance(c, bool):
        return z3.BoolVal(c)
    raise TypeError(f"expected a truth value, got {c!r}")


def _leaves_within(term: z3.ExprRef, count: int) -> bool:
    """True when ``term`` is an if-then-else tree whose every leaf is an integer numeral
    in 0..count-1: then the index is in range whatever the conditions (a syntactic proof,
    which spares z3 the case analysis of, e.g., the automaton's guards)."""
    stack = [term]
    while stack:
        t = stack.pop()
        if z3.is_app_of(t, z3.Z3_OP_ITE):
            stack += [t.arg(1), t.arg(2)]
        elif z3.is_app_of(t, z3.Z3_OP_TO_REAL):
            stack.append(t.arg(0))
        elif z3.is_rational_value(t) or z3.is_int_value(t):
            v = t.as_fraction() if z3.is_rational_value(t) else t.as_long()
            if v != int(v) or not 0 <= int(v) < count:
                return False
        else:
            return False
    return True


class Z3Ops:
    """:class:`safeacc.core.numeric.Ops` on z3 terms; collects the square roots it creates."""

    def __init__(self) -> None:
        self.roots: list[tuple[z3.ArithRef, z3.ArithRef]] = []
        """(argument, root variable) of every square root taken."""
        self.indices: list[z3.BoolRef] = []
        """For every symbolic ``cases``: the condition that its index is in range."""

    def ite(self, cond: Any, then: Any, other: Any) -> Any:
        if isinstance(cond, bool):
            return then if cond else other
        if isinstance(then, z3.BoolRef) or isinstance(other, z3.BoolRef):
            return z3.If(cond, boolean(then), boolean(other))
        return z3.If(cond, real(then), real(other))

    def min(self, a: Any, b: Any) -> Any:
        return self.ite(real(a) <= real(b), a, b)

    def max(self, a: Any, b: Any) -> Any:
        return self.ite(real(a) >= real(b), a, b)

    def sqrt(self, x: Any) -> z3.ArithRef:
        root = z3.FreshReal("sqrt")
        self.roots.append((real(x), root))
        return root

    def and_(self, *conds: Any) -> z3.BoolRef:
        return z3.And(*[boolean(c) for c in conds])

    def or_(self, *conds: Any) -> z3.BoolRef:
        return z3.Or(*[boolean(c) for c in conds])

    def not_(self, cond: Any) -> z3.BoolRef:
        return z3.Not(boolean(cond))

    def cases(self, index: Any, count: int, body: Callable[[int], Any]) -> Any:
        if not isinstance(index, z3.ExprRef):
            if not 0 <= int(index) < count:
                raise ValueError(f"index {index} is outside range({count})")
            return body(int(index))
        if not _leaves_within(index, count):
            self.indices.append(z3.Or([index == k for k in range(count)]))
        result = body(count - 1)
        for k in range(count - 2, -1, -1):
            result = self.ite(index == k, body(k), result)
        return result

    def finite(self, x: Any, name: str) -> Any:
        return x

    def side_conditions(self) -> list[z3.BoolRef]:
        """s >= 0 and s^2 = x for every root s of x, where x >= 0."""
        return [z3.Implies(x >= 0, z3.And(s >= 0, s * s == x)) for x, s in self.roots]

    def domain_violation(self) -> z3.BoolRef:
        """True when some square root was taken of a negative number, or some case index
        was outside its range."""
        bad = [x < 0 for x, _ in self.roots] + [z3.Not(c) for c in self.indices]
        return z3.Or(bad) if bad else z3.BoolVal(False)
