"""z3 proofs of the Safe Controller, the Switch and the sampled closed loop.

Each obligation evaluates the very functions the controllers run (written against
:mod:`safeacc.core.numeric`) on z3 terms.  ``safeacc prove`` runs
them all; :func:`run_all` is the API.
"""

from safeacc.proofs.core import COUNTEREXAMPLE, PROVED, UNKNOWN, Obligation, Result, prove
from safeacc.proofs.registry import OBLIGATIONS, run_all

__all__ = [
    "COUNTEREXAMPLE",
    "OBLIGATIONS",
    "PROVED",
    "UNKNOWN",
    "Obligation",
    "Result",
    "prove",
    "run_all",
]
