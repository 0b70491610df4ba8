"""The compiled MPC step (``mpc.solver = "compiled"``): numba kernels for the condensed QP.

One call of :func:`step` fills the step's program (q and the speed bounds, exactly the
affine map of :meth:`safeacc.control.mpc.MPC._fill`, paper eq. 7-9) and solves it by a
warm-started primal active-set iteration on the working set of the previous step:

1. the working set W of the previous step (each constraint inactive, or active at its
   lower or its upper side) gives the equality-constrained program
   min 1/2 U'PU + q'U s.t. C_W U = b_W, solved in range-space form (Nocedal and Wright,
   "Numerical Optimization", eq. 16.16): with U_free = -P^-1 q and H = C P^-1 C' (both
   maps constant, computed once), the multipliers solve H_WW lambda = C_W U_free - b_W
   (a Cholesky factorisation of H_WW, k x k for k active constraints) and
   U = U_free - (P^-1 C')_W lambda;
2. the candidate is *certified* when it satisfies the KKT conditions: every inactive
   constraint within its bounds (to :data:`PRIMAL_TOL`), every multiplier of the right
   sign (to :data:`DUAL_TOL`, lambda >= 0 at an upper side, <= 0 at a lower side).  P is
   positive definite (r > 0 in eq. 7), so the optimum is unique and a certified
   candidate is it, up to rounding, whichever working set produced it;
3. if not, a primal-dual active-set update (Hintermüller, Ito, Kunisch, SIAM J. Optim.
   2002: drop every active constraint with a multiplier of the wrong sign, add every
   violated inactive one) and back to 1, at most :data:`UPDATE_ROUNDS` times.  That
   update can cycle or reach a dependent working set (a pivot of the factorisation below
   :data:`SINGULAR`), so it is bounded; the step then reports failure and the caller
   solves the program with DAQP (:class:`safeacc.control.qp_solvers.DAQPSolver`, the
   reference), whose multipliers give the working set of the next step.

The same method as the batched solver (:mod:`safeacc.sim.batch.qp`), one program at a
time.  A closed loop changes its optimal working set seldom, so step 1 certifies most
programs at once.  Why compiled code rather than numpy: the program is 10 x 10; numpy's
per-call overhead (about 1 us per operation) is what a step cost, not arithmetic.  Each of
the solver's products is a dot product per entry, summed in a local in a fixed order
(no reassociation: numba without ``fastmath``), which the loop keeps in a register: as
axpy loops over the constant maps (the same operations in the same order, the results
bit for bit these), each entry was stored and reloaded once per term, 5-8 % of the
batch's solve and 3 % of a step (measured on 600,000 recorded programs and 3,000 steps,
the same answers); ``fill`` keeps its axpy loops over the transposed ``MPC._k``.
Everything lives in one float64 array, the workspace: each array argument of a call
from Python costs about 0.1 us.  The helpers of a step
(``_views``, ``fill``, ``solve_warm``) are inlined into their callers (numba's
``inline="always"``, on its IR: the same operations in the same order, the results bit
for bit those of the calls): passing a dozen array views from call to call cost 0.3 us
of a 1.6 us step.  ``solve`` itself is not (solve_warm calls it three times: inlined,
a cold compile took twice as long for 0.1 us more).

Numba is imported only with this module, which only ``MPC`` with ``mpc.solver =
"compiled"`` and the batched simulator import, and the kernels are compiled on their
first call (``step`` and ``solve_filled`` when an MPC sets up, :func:`load_step`) and
cached on disk (``cache=True``), so neither ``safeacc``'s start nor the other solvers
pay for it.
"""

from __future__ import annotations

import numpy as np
from numba import float64, int64, njit, types

PRIMAL_TOL = 1e-9
"""Largest accepted violation of a bound by a certified solution (units of the row)."""
DUAL_TOL = 1e-8
"""Largest accepted multiplier of the wrong sign in a certified solution."""
UPDATE_ROUNDS = 8
"""Primal-dual active-set updates of a try (:func:`solve_warm` makes three)."""
SINGLE_ROUNDS = 40
"""Rounds of the last try, one constraint changed a round."""
SINGULAR = 1e-10
"""A Cholesky pivot below this times the largest diagonal entry of H_WW: dependent set."""
THETA = 7
"""Length of theta = [v, a, gap, v_lead, a_lead, 1, travel] (``MPC._k``'s columns)."""

WORKSPACE_BLOCKS = (
    "v1", "kt", "times", "reach_hi", "reach_lo", "ct", "p_inv", "gt", "h",
    "affine", "lower", "upper", "sides", "x", "scratch",
)  # fmt: skip
"""The workspace's blocks in order: the constant maps, then the step's buffers.  ``v1``
(3): the speed one period ahead, v_1 = v1[0] v + v1[1] a + v1[2] u0 (``MPC._v1``); ``kt``
(N+1 x 7 x 3N): ``MPC._k`` transposed; ``ct`` (N x 2N): C'; ``p_inv``: P^-1; ``gt``
(2N x N): C P^-1; ``h`` (2N x 2N): C P^-1 C'; ``affine`` (3N): q, then the unrelaxed
speed bounds; ``sides`` (2N): the working set (+1 upper, -1 lower, 0 inactive);
``x`` (N): the solution; ``scratch``: the solver's work arrays."""

_STEP_SIGNATURE = types.Tuple((int64, float64, float64))(
    float64[::1], float64, float64, float64, float64, float64
)
_FILLED_SIGNATURE = types.Tuple((int64, float64))(float64[::1])
_OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**_OPTIONS)
def offsets(n: int) -> tuple[int, ...]:
    """Start of each block of the workspace (``WORKSPACE_BLOCKS``) and its end (work[0]
    holds N).  Spelled out: a list here would cost a step more than its arithmetic."""
    m = 2 * n
    o0 = 1
    o1 = o0 + 3  # v1
    o2 = o1 + (n + 1) * THETA * 3 * n  # kt
    o3 = o2 + n  # times
    o4 = o3 + n  # reach_hi
    o5 = o4 + n  # reach_lo
    o6 = o5 + n * m  # ct
    o7 = o6 + n * n  # p_inv
    o8 = o7 + m * n  # gt
    o9 = o8 + m * m  # h
    o10 = o9 + 3 * n  # affine
    o11 = o10 + m  # lower
    o12 = o11 + m  # upper
    o13 = o12 + m  # sides
    o14 = o13 + n  # x
    o15 = o14 + 2 * n + 4 * m + n * n  # scratch (scratch_size)
    return (o0, o1, o2, o3, o4, o5, o6, o7, o8, o9, o10, o11, o12, o13, o14, o15)


@njit(inline="always", **_OPTIONS)
def _views(work: np.ndarray) -> tuple[np.ndarray, ...]:
    """The blocks of ``work`` (``WORKSPACE_BLOCKS``), flat (the matrices row-major:
    indexing them by hand costs less than a reshape, 0.2 us a step for the five)."""
    o = offsets(int(work[0]))
    return (
        work[o[0] : o[1]], work[o[1] : o[2]], work[o[2] : o[3]], work[o[3] : o[4]],
        work[o[4] : o[5]], work[o[5] : o[6]], work[o[6] : o[7]], work[o[7] : o[8]],
        work[o[8] : o[9]], work[o[9] : o[10]], work[o[10] : o[11]], work[o[11] : o[12]],
        work[o[12] : o[13]], work[o[13] : o[14]], work[o[14] : o[15]],
    )  # fmt: skip


@njit(inline="always", **_OPTIONS)
def fill(
    kt: np.ndarray,
    times: np.ndarray,
    reach_hi: np.ndarray,
    reach_lo: np.ndarray,
    gap: float,
    speed: float,
    accel: float,
    lead_speed: float,
    lead_accel: float,
    affine: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> None:
    """Write q (affine[:N]) and the speed bounds (lower[N:], upper[N:]) of the observation
    (SI units, lead_speed >= 0): ``MPC._k[stop]`` times theta = [v, a, gap, v_lead, a_lead,
    1, travel], each speed bound relaxed to what the inputs can reach, as ``MPC._fill``."""
    n = times.size
    stop = n
    stop_travel = 0.0
    if lead_accel < 0.0:
        t_stop = lead_speed / -lead_accel
        stop = 0  # steps t_k <= t_stop (bisect_right)
        while stop < n and times[stop] <= t_stop:
            stop += 1
        if stop < n:  # (t_stop may be inf for a tiny deceleration)
            stop_travel = lead_speed * t_stop
    rows = 3 * n
    k = stop * THETA * rows  # kt[stop] (THETA x 3N, row-major)
    theta = (speed, accel, gap, lead_speed, lead_accel, 1.0, stop_travel)
    for i in range(rows):
        affine[i] = kt[k + i] * theta[0]
    for col in range(1, THETA):
        value = theta[col]
        base = k + col * rows
        for i in range(rows):
            affine[i] += kt[base + i] * value
    for i in range(n):
        lower[n + i] = min(affine[n + i], reach_hi[i])
        upper[n + i] = max(affine[2 * n + i], reach_lo[i])


@njit(**_OPTIONS)
def solve(
    n: int,
    m: int,
    ct: np.ndarray,
    p_inv: np.ndarray,
    gt: np.ndarray,
    h: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    sides: np.ndarray,
    x: np.ndarray,
    scratch: np.ndarray,
    single: bool = False,
    max_rounds: int = UPDATE_ROUNDS + 1,
) -> int:
    """Solve min 1/2 x'Px + q'x s.t. lower <= C x <= upper from the working set ``sides``
    (+1 upper, -1 lower, 0 inactive per constraint; updated in place), with ``ct`` = C',
    ``p_inv`` = P^-1 (symmetric), ``gt`` = C P^-1 and ``h`` = C P^-1 C', each flat,
    row-major; n unknowns, m constraints, the first n rows of C the identity (the input
    bounds), used as such.  Returns the number of rounds (>= 1) when certified (the
    solution in ``x``), or -1, after ``max_rounds`` evaluations.  ``single``: change one
    constraint a round (the most violated one added, else the multiplier furthest on the
    wrong side dropped) instead of all.  ``scratch``: the work arrays, 2n + 3m + n^2
    floats (an allocation would cost as much as the arithmetic)."""
    x_free = scratch[:n]
    s_free = scratch[n : n + m]
    s = scratch[n + m : n + 2 * m]
    idx = scratch[n + 2 * m : n + 3 * m]  # the active constraints, as floats
    rhs = scratch[n + 3 * m : 2 * n + 3 * m]
    chol = scratch[2 * n + 3 * m : 2 * n + 3 * m + n * n]  # lower triangle, row-major
    for r in range(m):
        if not lower[r] <= upper[r]:
            return -1  # crossed (or nan) bounds: DAQP tells infeasible from the rest
    # x_free = -P^-1 q (column j of P^-1 is its row j), s_free = C x_free.
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc -= p_inv[j * n + i] * q[j]
        x_free[i] = acc
    # The first n rows of C are the identity: s_free there is x_free (the sum over C's
    # row would add only zeros to it), the rest a product with C's other rows.
    for r in range(n):
        s_free[r] = x_free[r]
    for r in range(n, m):
        acc = 0.0
        for j in range(n):
            acc += ct[j * m + r] * x_free[j]
        s_free[r] = acc
    for rounds in range(1, max_rounds + 1):
        k = 0
        for r in range(m):
            if sides[r] != 0.0:
                if k == n:
                    return -1  # more active constraints than unknowns: dependent
                idx[k] = r
                k += 1
        # Cholesky of H_WW, then H_WW lambda_W = C_W x_free - b_W (lambda_W in rhs).
        scale = 0.0
        for a in range(k):
            ra = int(idx[a])
            scale = max(scale, h[ra * m + ra])
        for a in range(k):
            ra = int(idx[a])
            for b in range(a + 1):
                acc = h[ra * m + int(idx[b])]
                for e in range(b):
                    acc -= chol[a * n + e] * chol[b * n + e]
                if a == b:
                    if acc <= SINGULAR * scale:
                        return -1
                    chol[a * n + a] = np.sqrt(acc)
                else:
                    chol[a * n + b] = acc / chol[b * n + b]
        for a in range(k):
            r = int(idx[a])
            acc = s_free[r] - (upper[r] if sides[r] > 0.0 else lower[r])
            for e in range(a):
                acc -= chol[a * n + e] * rhs[e]
            rhs[a] = acc / chol[a * n + a]
        for a in range(k - 1, -1, -1):
            acc = rhs[a]
            for e in range(a + 1, k):
                acc -= chol[e * n + a] * rhs[e]
            rhs[a] = acc / chol[a * n + a]
        # x = x_free - (P^-1 C')_W lambda_W and s = C x = s_free - H_W lambda_W.
        for i in range(n):
            acc = x_free[i]
            for a in range(k):
                acc -= gt[int(idx[a]) * n + i] * rhs[a]  # gt[ra]
            x[i] = acc
        for r in range(m):
            acc = s_free[r]
            for a in range(k):
                acc -= h[int(idx[a]) * m + r] * rhs[a]  # h[ra]: H is symmetric
            s[r] = acc
        # KKT check, and the update of the working set with it: every violated inactive
        # constraint added, every multiplier of the wrong sign dropped (``single``: the
        # worst violation only, a primal one first).
        certified = True
        worst, worst_row, worst_side = 0.0, -1, 0
        for r in range(m):
            if sides[r] == 0.0:
                if not np.isfinite(s[r]):
                    return -1
                side, excess = 0, 0.0
                if s[r] > upper[r] + PRIMAL_TOL:
                    side, excess = 1, s[r] - upper[r]
                elif s[r] < lower[r] - PRIMAL_TOL:
                    side, excess = -1, lower[r] - s[r]
                if side != 0:
                    certified = False
                    if not single:
                        sides[r] = side
                    elif excess > worst:
                        worst, worst_row, worst_side = excess, r, side
        if single and worst_row >= 0:
            sides[worst_row] = worst_side
            continue
        for a in range(k):
            r = int(idx[a])
            wrong = -rhs[a] if sides[r] > 0.0 else rhs[a]
            if wrong > DUAL_TOL:
                certified = False
                if not single:
                    sides[r] = 0
                elif wrong > worst:
                    worst, worst_row = wrong, r
        if single and worst_row >= 0:
            sides[worst_row] = 0
            continue
        if certified:
            for i in range(n):
                if not np.isfinite(x[i]):
                    return -1
            return rounds
    return -1


# solve's parameters again, not a bundle: a numba kernel takes each array as its own typed
# argument, and a jitclass holding them could not be cached on disk (cache=True).
@njit(inline="always", **_OPTIONS)
def solve_warm(
    n: int,
    m: int,
    ct: np.ndarray,
    p_inv: np.ndarray,
    gt: np.ndarray,
    h: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    sides: np.ndarray,
    x: np.ndarray,
    scratch: np.ndarray,
) -> int:
    """:func:`solve` from ``sides``; if that fails, from ``sides`` shifted one step
    along the horizon (the previous period's plan moves one step forward: each block of n
    constraints, the input bounds and the speed bounds, takes constraint i + 1's side for
    i, its last kept; not when m is not a multiple of n); if that fails too, from
    ``sides`` again, one change a round.  Rounds of every try are counted; ``scratch``
    needs m more floats than :func:`solve`'s."""
    saved = scratch[scratch.size - m :]
    for r in range(m):
        saved[r] = sides[r]
    rounds = solve(n, m, ct, p_inv, gt, h, q, lower, upper, sides, x, scratch)
    if rounds > 0 or m % n != 0:
        return rounds
    for block in range(0, m, n):
        for i in range(n):
            sides[block + i] = saved[block + min(i + 1, n - 1)]
    again = solve(n, m, ct, p_inv, gt, h, q, lower, upper, sides, x, scratch)
    if again > 0:
        return again + UPDATE_ROUNDS + 1
    for r in range(m):
        sides[r] = saved[r]
    again = solve(n, m, ct, p_inv, gt, h, q, lower, upper, sides, x, scratch, True, SINGLE_ROUNDS)
    return again + 2 * (UPDATE_ROUNDS + 1) if again > 0 else -1


@njit(**_OPTIONS)
def step(
    work: np.ndarray, gap: float, speed: float, accel: float, lead_speed: float, lead_accel: float
) -> tuple[int, float, float]:
    """Fill the observation's program into ``work`` and solve it (lead_speed >= 0):
    (rounds, u0, v_1) when certified (v_1 [m/s]: the speed one period ahead under u0,
    ``MPC.solve``'s v_mpc, the same operations in the same order), (-1, nan, nan) when
    the caller must use DAQP."""
    v1, kt, times, reach_hi, reach_lo, ct, p_inv, gt, h, affine, lower, upper, sides, x, scratch = (
        _views(work)
    )
    fill(kt, times, reach_hi, reach_lo, gap, speed, accel, lead_speed, lead_accel,
         affine, lower, upper)  # fmt: skip
    n = times.size
    rounds = solve_warm(n, 2 * n, ct, p_inv, gt, h, affine, lower, upper, sides, x, scratch)
    if rounds <= 0:
        return rounds, np.nan, np.nan
    return rounds, x[0], v1[0] * speed + v1[1] * accel + v1[2] * x[0]


@njit(**_OPTIONS)
def solve_filled(work: np.ndarray) -> tuple[int, float]:
    """:func:`step` for a program already in ``work`` (``MPC._fill``'s rare branch)."""
    _v1, _kt, _t, _hi, _lo, ct, p_inv, gt, h, affine, lower, upper, sides, x, scratch = _views(work)
    n = x.size
    rounds = solve_warm(n, 2 * n, ct, p_inv, gt, h, affine, lower, upper, sides, x, scratch)
    return rounds, x[0] if rounds > 0 else np.nan


def load_step() -> None:
    """Compile :func:`step` and :func:`solve_filled` for their one signature each (or
    load them from the disk cache) and allow no other, as a signature at the decorator
    would (an int argument is converted, not compiled for): ``MPC`` calls it when it sets
    up the compiled solver, so its first step costs no load.  Not at import: the batched
    simulator's workers import this module for :func:`solve_rows` and :func:`fill_rows`
    only, and typed at the decorator the two (with :func:`offsets`) cost each worker
    0.2 s of CPU to load."""
    for kernel, signature in ((step, _STEP_SIGNATURE), (solve_filled, _FILLED_SIGNATURE)):
        if not kernel.signatures:
            kernel.compile(signature.args)
            kernel.disable_compile()


# solve's parameters again, for the reason given at solve_warm (numba: typed arrays, cached).
@njit(**_OPTIONS)
def solve_rows(
    ct: np.ndarray,
    p_inv: np.ndarray,
    gt: np.ndarray,
    h: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    sides: np.ndarray,
    x: np.ndarray,
    rounds: np.ndarray,
    scratch: np.ndarray,
) -> None:
    """:func:`solve` for every row of a batch (q: B x n, lower, upper, sides: B x m,
    x: B x n; the rounds, or -1, into ``rounds``), the batched simulator's programs; the
    maps as :func:`maps` gives them."""
    n, m = q.shape[1], lower.shape[1]
    for b in range(q.shape[0]):
        rounds[b] = solve_warm(
            n, m, ct, p_inv, gt, h, q[b], lower[b], upper[b], sides[b], x[b], scratch
        )


# fill's parameters again, for the reason given at solve_warm (numba: typed arrays, cached).
@njit(**_OPTIONS)
def fill_rows(
    kt: np.ndarray,
    times: np.ndarray,
    reach_hi: np.ndarray,
    reach_lo: np.ndarray,
    gap: np.ndarray,
    speed: np.ndarray,
    accel: np.ndarray,
    lead_speed: np.ndarray,
    lead_accel: np.ndarray,
    affine: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> None:
    """:func:`fill` for every row of a batch (the observations: arrays of B; ``affine``
    B x 3N, ``lower`` and ``upper`` B x 2N, their input-bound halves left as they are)."""
    for b in range(gap.size):
        fill(kt, times, reach_hi, reach_lo, gap[b], speed[b], accel[b], lead_speed[b],
             lead_accel[b], affine[b], lower[b], upper[b])  # fmt: skip


def flat_k(k_stack: np.ndarray) -> np.ndarray:
    """``MPC._k`` stacked (N+1 x 3N x 7) as :func:`fill` reads it: transposed, flat."""
    return np.ascontiguousarray(k_stack.transpose(0, 2, 1)).ravel()


def maps(p: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, ...]:
    """(C', P^-1, C P^-1, C P^-1 C') for :func:`solve`, each flat, row-major; P^-1 and H
    symmetrised."""
    p_inv = np.linalg.inv(p)
    p_inv = 0.5 * (p_inv + p_inv.T)
    h = c @ p_inv @ c.T
    return tuple(np.ascontiguousarray(a).ravel() for a in (c.T, p_inv, c @ p_inv, 0.5 * (h + h.T)))


def scratch_size(n: int, m: int) -> int:
    """Floats :func:`solve_warm` needs in ``scratch`` for n unknowns and m constraints."""
    return 2 * n + 4 * m + n * n


class Workspace:
    """The float64 array the kernels work on, and numpy views of its blocks by name.

    ``views["affine"]`` takes the place of ``MPC._affine`` (q is its first N entries),
    ``lower`` and ``upper`` of the program's bounds, so ``MPC.build`` and DAQP, the
    fallback, see the program the kernel filled.
    """

    def __init__(
        self,
        v1: tuple[float, float, float],
        k_stack: np.ndarray,
        times: np.ndarray,
        reach_hi: np.ndarray,
        reach_lo: np.ndarray,
        p: np.ndarray,
        c: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
    ) -> None:
        """``v1``: ``MPC._v1``; ``k_stack``: ``MPC._k`` stacked (N+1 x 3N x 7); ``p``: the
        full Hessian; ``c``: A = [I; Gamma_v]; ``lower``, ``upper``: initial bounds (the
        input bounds kept)."""
        n = times.size
        if p.shape != (n, n) or c.shape != (2 * n, n) or k_stack.shape != (n + 1, 3 * n, THETA):
            raise ValueError(
                f"Workspace: shapes of P {p.shape}, C {c.shape}, K {k_stack.shape} "
                f"do not fit N = {n}"
            )
        if not np.array_equal(c[:n], np.eye(n)):
            raise ValueError("Workspace: the first N rows of C must be the identity")
        ends = offsets(n)
        self.work = np.zeros(ends[-1])
        self.work[0] = n
        self.views = dict(zip(WORKSPACE_BLOCKS, _views(self.work), strict=True))
        ct, p_inv, gt, h = maps(p, c)
        for name, value in (
            ("v1", np.asarray(v1)), ("kt", flat_k(k_stack)), ("times", times),
            ("reach_hi", reach_hi), ("reach_lo", reach_lo), ("ct", ct), ("p_inv", p_inv),
            ("gt", gt), ("h", h),
            ("lower", lower), ("upper", upper),
        ):  # fmt: skip
            self.views[name][...] = np.ascontiguousarray(value).ravel()
