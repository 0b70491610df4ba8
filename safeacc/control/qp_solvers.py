"""The two QP solvers of the MPC (``mpc.solver``): DAQP (default) and OSQP (the reference).

Both solve the MPC's condensed program (:mod:`safeacc.control.mpc`)

    min 1/2 U'PU + q'U   s.t.   lower <= A U <= upper,   A = [I; Gamma_v],

in which P and A are constant and only q, lower and upper change from one step to the
next.  Each solver is set up once per :class:`safeacc.control.mpc.MPC` and updated in place every
step; :meth:`solve` returns a :class:`QPOutcome` and never raises on a solver failure.
Settings are deterministic (no time limits, no time-based adaptation), so runs repeat
exactly.

DAQP (``"daqp"``, the default).  A dual active-set method for small dense QPs
(Arnström, Bemporad, Axehill, "A dual active-set solver for embedded quadratic
programming using recursive LDL' updates", IEEE TAC 2022).  The first N rows of A are
the input bounds, passed as DAQP's simple bounds; Gamma_v is its constraint matrix.  The
working set of the previous step is kept (``daqp.Model`` reuses its state when only f and
the bounds change), which warm-starts it: on the closed-loop drives of the benchmark it
needs 1.2 working-set changes per step on average against 6.9 from scratch.  P is
positive definite (r > 0 in eq. 7), so its proximal regularisation is off.  An active-set
method has no ADMM tolerance: its solution is the exact optimum of the final working set
(up to rounding); ``mpc.eps_abs`` and ``mpc.eps_rel`` do not apply to it.

OSQP (``"osqp"``).  ADMM, warm-started from the previous solution, with a fixed
rho-update interval (``mpc.rho_interval``) instead of OSQP's time-based one.  Retry:
standing in a queue behind a stopped car (v = a = 0, every speed bound v_k >= 0 active at
the optimum U = 0) OSQP's adaptive rho stalls with the dual residual near 0.25 until the
iteration limit.  A second OSQP instance with a fixed rho (``RETRY_RHO``, cold-started so
it is deterministic) solved every such program we met in a few hundred iterations but is
far slower on ordinary ones, so it runs only when the first fails, and goes first while
the ego stays at rest after that (a queue lasts many periods); its solution warm-starts
the first solver.  DAQP needs no such retry: it solves these programs like any other.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import daqp
import numpy as np

from safeacc.core.config import MPCConfig

if TYPE_CHECKING:
    from scipy import sparse

# osqp (and with it scipy) is imported by the OSQP solver only: DAQP, the default, and
# the compiled solver need neither, and ``safeacc prove`` imports this module (0.4 s).

RETRY_RHO = 0.1
"""Fixed ADMM step size of OSQP's retry solver (see the module docstring)."""

DAQP_OPTIMAL = 1
"""DAQP's exit flag of a solved program (the others are failures, ``DAQP_STATUS``)."""
DAQP_STATUS = {
    DAQP_OPTIMAL: "solved",
    -1: "primal infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "maximum iterations reached",
    -5: "non-convex",
    -6: "overdetermined initial working set",
    -7: "time limit reached",
    -8: "unsupported",
}
"""DAQP's exit flags (daqp's ``constants.h``) as status texts."""


class QPOutcome(NamedTuple):
    """What one solve returns (the solver-specific part of ``MPCResult``)."""

    ok: bool
    """True when the solver solved the program (and its first input is finite)."""
    u0: float
    """First input U_0 [m/s^2]; nan when not ``ok``."""
    status: str
    """The solver's status text."""
    iterations: int
    """DAQP's working-set changes, or OSQP's ADMM iterations (both solvers' on a retry)."""
    solve_time_s: float
    """The solver's own solve time [s] (both OSQP solvers' on a retry)."""
    retried: bool
    """True when OSQP's fixed-rho retry ran (always False for DAQP)."""


class QPSolver(Protocol):
    """One of the solvers: set up once, then ``solve`` every step."""

    def solve(
        self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, at_rest: bool
    ) -> QPOutcome:
        """Solve with the step's q, lower, upper; ``at_rest``: the ego speed is 0."""
        ...


def dense(matrix: sparse.csc_matrix | np.ndarray) -> np.ndarray:
    """A scipy sparse matrix or a numpy array as a dense array."""
    return matrix.toarray() if hasattr(matrix, "toarray") else np.asarray(matrix)


def full_hessian(p_upper: sparse.csc_matrix | np.ndarray) -> np.ndarray:
    """The symmetric dense P from its upper triangle (OSQP's form)."""
    upper = dense(p_upper)
    return upper + upper.T - np.diag(np.diag(upper))


class DAQPSolver:
    """The program on DAQP, warm-started from the previous step's working set."""

    def __init__(
        self,
        p_upper: sparse.csc_matrix | np.ndarray,
        q: np.ndarray,
        a: sparse.csc_matrix | np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        config: MPCConfig,
    ) -> None:
        n = p_upper.shape[0]
        a_dense = dense(a)
        if a_dense.shape != (2 * n, n) or not np.array_equal(a_dense[:n], np.eye(n)):
            raise ValueError("DAQPSolver expects A = [I; G]: N input bounds, then N rows")
        self.model = daqp.Model()
        flag, _ = self.model.setup(
            full_hessian(p_upper), q, np.ascontiguousarray(a_dense[n:]), upper, lower
        )
        if flag < 0:
            raise ValueError(f"DAQP set-up failed: {DAQP_STATUS.get(flag, f'exit flag {flag}')}")
        # P is positive definite (r > 0): no proximal regularisation.  No time limit.
        self.model.settings = {"iter_limit": config.max_iter, "eps_prox": 0.0, "time_limit": 0.0}
        self.multipliers = np.zeros(2 * n)
        """The last solve's multipliers (+ at an upper bound, - at a lower, 0 inactive)."""

    def solve(
        self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, at_rest: bool
    ) -> QPOutcome:
        """Update f and the bounds (the working set stays), solve."""
        del at_rest  # DAQP solves the queue programs like any other
        model = self.model
        flag = model.update(f=q, bupper=upper, blower=lower)
        if flag < 0:
            status = f"update refused: {DAQP_STATUS.get(flag, f'exit flag {flag}')}"
            return QPOutcome(False, math.nan, status, 0, 0.0, False)
        x, _fval, flag, info = model.solve()
        self.multipliers = info["lam"]
        u0 = float(x[0])
        ok = flag == DAQP_OPTIMAL and math.isfinite(u0)
        status = DAQP_STATUS.get(flag, f"exit flag {flag}")
        if flag == DAQP_OPTIMAL and not ok:
            status = "solved, non-finite solution"
        return QPOutcome(
            ok,
            u0 if ok else math.nan,
            status,
            int(info["iterations"]),
            float(info["solve_time"]),
            False,
        )


class OSQPSolver:
    """The program on OSQP, with the fixed-rho retry (see the module docstring)."""

    def __init__(
        self,
        p_upper: sparse.csc_matrix,
        q: np.ndarray,
        a: sparse.csc_matrix,
        lower: np.ndarray,
        upper: np.ndarray,
        queue: tuple[np.ndarray, np.ndarray, np.ndarray],
        config: MPCConfig,
    ) -> None:
        """``queue``: (q, lower, upper) of the program the retry exists for (standstill,
        close behind a stopped car): OSQP derives its cost scaling from q at set-up."""
        import osqp

        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        settings = dict(
            verbose=False,
            polishing=False,
            max_iter=config.max_iter,
            eps_abs=config.eps_abs,
            eps_rel=config.eps_rel,
        )
        self.first = osqp.OSQP()
        self.first.setup(
            p_upper,
            q,
            a,
            lower,
            upper,
            warm_starting=True,
            adaptive_rho=True,
            adaptive_rho_interval=config.rho_interval,
            **settings,
        )
        queue_q, queue_lower, queue_upper = (v.copy() for v in queue)
        self.retry = osqp.OSQP()
        self.retry.setup(
            p_upper,
            queue_q,
            a,
            queue_lower,
            queue_upper,
            warm_starting=False,
            adaptive_rho=False,
            rho=RETRY_RHO,
            **settings,
        )
        self._prefer_retry = False

    def solve(
        self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, at_rest: bool
    ) -> QPOutcome:
        """The first solver, then the retry if it fails (the retry first in a queue)."""
        core, retry = self.first._solver, self.retry._solver
        # After the first solver failed and the retry solved at standstill, the next
        # steps try the retry first while the ego stays at rest (a queue lasts many
        # periods); the first solver is back first as soon as the ego moves or the
        # retry does not solve.
        order = (retry, core) if self._prefer_retry and at_rest else (core, retry)
        statuses: list[str] = []
        iterations, solve_time = 0, 0.0
        for solver in order:
            info, x = run_osqp(solver, q, lower, upper)
            ok = bool(info.status_val == self._solved and math.isfinite(x[0]))
            iterations += int(info.iter)
            solve_time += float(info.solve_time)
            statuses.append(f"{info.status}{' (fixed-rho retry)' if solver is retry else ''}")
            if ok:
                break
        solved_by_retry = ok and solver is retry
        if solved_by_retry:
            core.warm_start(x=x, y=retry.solution.y)
        self._prefer_retry = solved_by_retry and at_rest
        return QPOutcome(
            ok,
            float(x[0]) if ok else math.nan,
            " after ".join(reversed(statuses)),
            iterations,
            solve_time,
            retry in order[: len(statuses)],
        )


def run_osqp(
    core: object, q: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[Any, np.ndarray]:
    """Update one OSQP extension object's vectors, solve, return (info, solution x)."""
    # Straight to OSQP's extension object: the Python wrapper's update()/solve() copy
    # the vectors into a derivative cache and rebuild an info namespace every call,
    # which costs more than the solve itself here.  Our bounds are finite, so the
    # wrapper's clipping to OSQP_INFTY is not needed.
    core.update_data_vec(q=q, l=lower, u=upper)  # type: ignore[attr-defined]
    core.solve()  # type: ignore[attr-defined]
    return core.info, core.solution.x  # type: ignore[attr-defined]
