"""The tiny numeric interface that the proved functions are written against.

The Switch, v_max, the speed-tracking law and the Safe Controller's automaton step
are written once, as plain functions of numbers that use only arithmetic, comparisons
and the operations of an :class:`Ops` object (if-then-else, min/max, a square root,
boolean connectives and a case split over a small integer).  The controllers call them
with :data:`FLOAT` (Python floats); the proofs (``safeacc.proofs.z3ops``) call the very same
functions with z3 terms, so the code that is proved is the code that runs.

Rules for a function written against this interface:

- never use Python's ``if``, ``and``, ``or``, ``not``, ``min``, ``max`` or ``abs`` on a
  value that may be symbolic: use ``ops.ite``, ``ops.and_``, ``ops.or_``, ``ops.not_``,
  ``ops.min``, ``ops.max``;
- comparisons (``<``, ``<=``, ...) and ``+ - * /`` are fine: z3 overloads them;
- constants taken from the configuration are plain floats;
- a function that receives numbers from outside (a sensor, a solver) passes each through
  ``ops.finite(x, name)`` first: on floats a NaN or an infinity raises ``ValueError``
  naming the input (a NaN compares false with everything, so ``max(nan, -b)`` would read
  as "braking at -b"); on z3 terms every real is finite and it returns ``x``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

Num = Any
"""A number: a float on the running path, a z3 arithmetic term in the proofs."""

Bool = Any
"""A truth value: a bool on the running path, a z3 Boolean term in the proofs."""


class Ops(Protocol):
    """Operations a proved function may use besides arithmetic and comparisons."""

    def ite(self, cond: Bool, then: Num, other: Num) -> Num:
        """``then`` if ``cond`` else ``other``."""

    def min(self, a: Num, b: Num) -> Num:
        """The smaller of ``a`` and ``b``."""

    def max(self, a: Num, b: Num) -> Num:
        """The larger of ``a`` and ``b``."""

    def sqrt(self, x: Num) -> Num:
        """The non-negative square root of ``x`` (``x`` must be non-negative)."""

    def and_(self, *conds: Bool) -> Bool:
        """Conjunction."""

    def or_(self, *conds: Bool) -> Bool:
        """Disjunction."""

    def not_(self, cond: Bool) -> Bool:
        """Negation."""

    def cases(self, index: Num, count: int, body: Callable[[int], Num]) -> Num:
        """``body(index)`` for an integer ``index`` in ``range(count)``.

        On floats this is a plain call and an index outside ``range(count)`` raises; on
        z3 terms it is a chain of if-then-else over every concrete value of the index,
        so ``body`` may index Python tuples, and the prover checks separately that the
        index is always in range (a failed obligation otherwise).
        """

    def finite(self, x: Num, name: str) -> Num:
        """``x`` itself if it is a finite number; on floats ``ValueError`` naming ``name``."""


class FloatOps:
    """:class:`Ops` on Python floats and bools: the running path."""

    def ite(self, cond: bool, then: float, other: float) -> float:
        return then if cond else other

    # min and max propagate NaN (a NaN compares false with everything, so the plain
    # ``a if a <= b else b`` would silently pick b); the proved functions refuse
    # non-finite inputs with ``finite`` before it could matter.
    def min(self, a: float, b: float) -> float:
        if a <= b:
            return a
        return b if b < a else math.nan

    def max(self, a: float, b: float) -> float:
        if a >= b:
            return a
        return b if b > a else math.nan

    def sqrt(self, x: float) -> float:
        return math.sqrt(x)

    def and_(self, *conds: bool) -> bool:
        return all(conds)

    def or_(self, *conds: bool) -> bool:
        return any(conds)

    def not_(self, cond: bool) -> bool:
        return not cond

    def cases(self, index: int, count: int, body: Callable[[int], float]) -> float:
        if not 0 <= index < count:
            raise ValueError(f"index {index} is outside range({count})")
        return body(int(index))

    def finite(self, x: float, name: str) -> float:
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise ValueError(f"{name} must be a finite number, got {x!r}")
        return x


FLOAT = FloatOps()
"""The float instance used by the controllers."""


def clip(x: Num, lo: Num, hi: Num, ops: Ops = FLOAT) -> Num:
    """``x`` limited to ``[lo, hi]`` (``lo <= hi``)."""
    return ops.min(ops.max(x, lo), hi)
