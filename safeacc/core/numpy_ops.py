"""The numeric interface of :mod:`safeacc.core.numeric` on numpy arrays: one element per scenario.

:class:`NumpyOps` lets the proved functions (:func:`safeacc.core.hybrid.decide` and everything
it calls) run on whole batches of scenarios at once, unchanged: every number is a float
array (or a scalar that broadcasts), every truth value a bool array.  Element ``i`` of
each result is exactly what :data:`safeacc.core.numeric.FLOAT` computes on element ``i`` of
the inputs: numpy's ``+ - * /`` and ``sqrt`` on float64 are correctly rounded IEEE 754
operations, like Python's, and each method below makes the same choice per element as
its float counterpart:

* ``ite`` is :func:`numpy.where` (both branches are evaluated; the proved functions have
  no side effects, so only the selected values matter);
* ``min`` / ``max`` propagate NaN like :class:`safeacc.core.numeric.FloatOps` (a NaN operand
  gives NaN), as :func:`numpy.minimum` / :func:`numpy.maximum` do;
* ``sqrt`` raises ``ValueError`` for a negative element, as :func:`math.sqrt` does;
* ``cases`` evaluates the body for every index value and picks per element; an index
  outside ``range(count)`` (or not an integer) raises ``ValueError``;
* ``finite`` raises ``ValueError`` naming the input and the first offending element.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import reduce

import numpy as np

from safeacc.core.numeric import Bool, Num


class NumpyOps:
    """:class:`safeacc.core.numeric.Ops` on numpy arrays (element-wise, broadcasting)."""

    def ite(self, cond: Bool, then: Num, other: Num) -> Num:
        return np.where(cond, then, other)

    def min(self, a: Num, b: Num) -> Num:
        return np.minimum(a, b)

    def max(self, a: Num, b: Num) -> Num:
        return np.maximum(a, b)

    def sqrt(self, x: Num) -> Num:
        arr = np.asarray(x, dtype=float)
        if np.any(arr < 0.0):
            first = int(np.flatnonzero(arr.ravel() < 0.0)[0])
            raise ValueError(f"square root of a negative number at element {first}")
        return np.sqrt(arr)

    def and_(self, *conds: Bool) -> Bool:
        return reduce(np.logical_and, conds)

    def or_(self, *conds: Bool) -> Bool:
        return reduce(np.logical_or, conds)

    def not_(self, cond: Bool) -> Bool:
        return np.logical_not(cond)

    def cases(self, index: Num, count: int, body: Callable[[int], Num]) -> Num:
        idx = np.asarray(index)
        if idx.ndim == 0:  # one index for every element: a plain call, as on floats
            return self._scalar_case(idx, count, body)
        if idx.dtype.kind not in "iu":
            fractional = idx != np.round(idx)
            if np.any(fractional):
                raise ValueError(f"case index must be an integer, got {idx[fractional][0]!r}")
            idx = idx.astype(np.int64)
        bad = (idx < 0) | (idx >= count)
        if np.any(bad):
            raise ValueError(f"index {int(idx[bad][0])} is outside range({count})")
        stacked = np.stack([np.broadcast_to(body(k), idx.shape) for k in range(count)])
        return np.take_along_axis(stacked, idx[None, ...], axis=0)[0]

    @staticmethod
    def _scalar_case(idx: np.ndarray, count: int, body: Callable[[int], Num]) -> Num:
        if not (float(idx) == int(idx) and 0 <= int(idx) < count):
            raise ValueError(f"index {idx} is outside range({count})")
        return body(int(idx))

    def finite(self, x: Num, name: str) -> Num:
        arr = np.asarray(x)
        if arr.dtype.kind not in "fiu":
            raise ValueError(f"{name} must be finite numbers, got an array of {arr.dtype}")
        bad = ~np.isfinite(arr)
        if np.any(bad):
            first = int(np.flatnonzero(bad.ravel())[0])
            value = arr.ravel()[first].item()
            raise ValueError(f"{name} must be a finite number, got {value!r} at element {first}")
        return x


NUMPY = NumpyOps()
"""The numpy instance used by the batched simulator (:mod:`safeacc.sim.batch.simulation`)."""
