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

The same method as the batched solver (:mod:`safeacc.sim.batch.qp`): :func:`step` runs
the batch's kernels, :func:`fill_rows` and :func:`solve_rows`, on one row.  A closed loop
changes its optimal working set seldom, so step 1 certifies most programs at once, and
the factorisation of H_WW, a function of W alone, is kept and reused while W stays.  Why
compiled code rather than numpy: the program is 10 x 10; numpy's per-call overhead
(about 1 us per operation) is what a step cost, not arithmetic.  Each of the solver's
products is a dot product per entry, summed in a local in a fixed order (no
reassociation: numba without ``fastmath``), which the loop keeps in a register: as axpy
loops over the constant maps (the same operations in the same order, the results bit for
bit these), each entry was stored and reloaded once per term, 5-8 % of the batch's solve
and 3 % of a step (measured on 600,000 recorded programs and 3,000 steps, the same
answers); the fill keeps its axpy order over the transposed ``MPC._k``.  Each kernel is
one loop over the rows with every array indexed at an offset into a flat view: in
compiled code a slice, or an array handed to a function (inlined or not), is an array
whose reference count is taken and given back with an atomic operation, about 10 ns an
array; a row's solve through the helpers it had (27 such arrays) spent a third of its
time there (perf, 1.5 million recorded programs), and without them it takes half the
time it did, the same floats.  Everything of a step lives in one float64 array, the
workspace: each array argument of a call from Python costs about 0.1 us.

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
"""Primal-dual active-set updates of a try (:func:`solve_rows` makes three)."""
SINGLE_ROUNDS = 40
"""Rounds of the last try, one constraint changed a round."""
SINGULAR = 1e-10
"""A Cholesky pivot below this times the largest diagonal entry of H_WW: dependent set."""
THETA = 7
"""Length of theta = [v, a, gap, v_lead, a_lead, 1, travel] (``MPC._k``'s columns)."""

WORKSPACE_BLOCKS = (
    "v1", "kt", "times", "reach_hi", "reach_lo", "ct", "p_inv", "gt", "h", "observed",
    "affine", "lower", "upper", "sides", "x", "rounds", "factor", "scratch",
)  # fmt: skip
"""The workspace's blocks in order: the constant maps, then the step's buffers.  ``v1``
(3): the speed one period ahead, v_1 = v1[0] v + v1[1] a + v1[2] u0 (``MPC._v1``); ``kt``
(N+1 x 7 x 3N): ``MPC._k`` transposed; ``ct`` (N x 2N): C'; ``p_inv``: P^-1; ``gt``
(2N x N): C P^-1; ``h`` (2N x 2N): C P^-1 C'; ``observed`` (5): the step's observation;
``affine`` (3N): q, then the unrelaxed speed bounds; ``sides`` (2N): the working set
(+1 upper, -1 lower, 0 inactive); ``x`` (N): the solution; ``rounds`` (1): its rounds
or -1; ``factor``: the last factorisation (:func:`factor_size`); ``scratch``: the
solver's work arrays."""

_STEP_SIGNATURE = types.Tuple((int64, float64, float64))(
    float64[::1], float64, float64, float64, float64, float64
)
_FILLED_SIGNATURE = types.Tuple((int64, float64))(float64[::1])
_OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}


# Compiled, so that the kernels and the Python side share one formula each.
@njit(**_OPTIONS)
def scratch_size(n: int, m: int) -> int:
    """Floats :func:`solve_rows` needs in ``scratch`` for n unknowns and m constraints."""
    return 2 * n + 4 * m


@njit(**_OPTIONS)
def factor_size(n: int) -> int:
    """Floats of a row of :func:`solve_rows`' ``factors`` for n unknowns (at most n active
    constraints): their number, their rows and the packed lower triangle of the factor."""
    return 1 + n + n * (n + 1) // 2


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
    o10 = o9 + 5  # observed
    o11 = o10 + 3 * n  # affine
    o12 = o11 + m  # lower
    o13 = o12 + m  # upper
    o14 = o13 + m  # sides
    o15 = o14 + n  # x
    o16 = o15 + 1  # rounds
    o17 = o16 + factor_size(n)  # factor
    o18 = o17 + scratch_size(n, m)  # scratch
    return (o0, o1, o2, o3, o4, o5, o6, o7, o8, o9, o10, o11, o12, o13, o14, o15, o16, o17, o18)


@njit(inline="always", **_OPTIONS)
def _views(work: np.ndarray) -> tuple[np.ndarray, ...]:
    """The blocks of ``work`` (``WORKSPACE_BLOCKS``), flat (the matrices row-major:
    indexing them by hand costs less than a reshape, 0.2 us a step for the five)."""
    o = offsets(int(work[0]))
    return (
        work[o[0] : o[1]], work[o[1] : o[2]], work[o[2] : o[3]], work[o[3] : o[4]],
        work[o[4] : o[5]], work[o[5] : o[6]], work[o[6] : o[7]], work[o[7] : o[8]],
        work[o[8] : o[9]], work[o[9] : o[10]], work[o[10] : o[11]], work[o[11] : o[12]],
        work[o[12] : o[13]], work[o[13] : o[14]], work[o[14] : o[15]], work[o[15] : o[16]],
        work[o[16] : o[17]], work[o[17] : o[18]],
    )  # fmt: skip


# fill's parameters, each its own argument (numba: typed arrays, cached on disk); the
# rows by offset into flat views, no call in the loop: solve_rows says why.
@njit(**_OPTIONS)
def fill_rows(
    kt: np.ndarray,
    times: np.ndarray,
    reach_hi: np.ndarray,
    reach_lo: np.ndarray,
    observed: np.ndarray,
    affine: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> None:
    """Write each row's q (affine[:, :N]) and speed bounds (lower[:, N:], upper[:, N:];
    their input-bound halves left as they are) for its observation (``observed``: B x 5,
    [gap, speed, accel, lead_speed, lead_accel], SI units, lead_speed >= 0): ``MPC._k[stop]``
    times theta = [v, a, gap, v_lead, a_lead, 1, travel], each speed bound relaxed to what
    the inputs can reach, as ``MPC._fill`` (``affine`` B x 3N, ``lower``, ``upper`` B x 2N).
    Every array flat (row-major), as :func:`solve_rows`' (which says why)."""
    n = times.size
    rows = 3 * n
    for b in range(observed.size // 5):
        gap, speed, accel = observed[5 * b], observed[5 * b + 1], observed[5 * b + 2]
        lead_speed, lead_accel = observed[5 * b + 3], observed[5 * b + 4]
        stop = n
        stop_travel = 0.0
        if lead_accel < 0.0:
            t_stop = lead_speed / -lead_accel
            stop = 0  # steps t_k <= t_stop (bisect_right)
            while stop < n and times[stop] <= t_stop:
                stop += 1
            if stop < n:  # (t_stop may be inf for a tiny deceleration)
                stop_travel = lead_speed * t_stop
        k = stop * THETA * rows  # kt[stop] (THETA x 3N, row-major), theta's columns
        ao, bo = b * rows, b * 2 * n
        for i in range(rows):
            acc = kt[k + i] * speed
            acc += kt[k + rows + i] * accel
            acc += kt[k + 2 * rows + i] * gap
            acc += kt[k + 3 * rows + i] * lead_speed
            acc += kt[k + 4 * rows + i] * lead_accel
            acc += kt[k + 5 * rows + i] * 1.0
            acc += kt[k + 6 * rows + i] * stop_travel
            affine[ao + i] = acc
        for i in range(n):
            lower[bo + n + i] = min(affine[ao + n + i], reach_hi[i])
            upper[bo + n + i] = max(affine[ao + 2 * n + i], reach_lo[i])


# solve's parameters, each its own argument, not a bundle: a numba kernel takes each array
# as its own typed argument, and a jitclass holding them could not be cached on disk.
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
    factors: np.ndarray,
) -> None:
    """Solve each row's min 1/2 x'Px + q'x s.t. lower <= C x <= upper (q, x: B x n;
    lower, upper, sides: B x m) from its working set ``sides`` (+1 upper, -1 lower, 0
    inactive per constraint; updated in place; every array flat, row-major, ``rounds`` B
    long), with ``ct`` = C', ``p_inv`` = P^-1
    (symmetric), ``gt`` = C P^-1 and ``h`` = C P^-1 C' (:func:`maps`), each flat,
    row-major; n unknowns, m constraints, the first n rows of C the identity (the input
    bounds), used as such.  ``rounds[b]``: the number of rounds (>= 1) when row b is
    certified (its solution in ``x[b]``), else -1 (the caller solves it with DAQP).

    A row is tried three times (the module docstring has the method): from ``sides``;
    if that fails, from ``sides`` shifted one step along the horizon (the previous
    period's plan moves one step forward: each block of n constraints, the input bounds
    and the speed bounds, takes constraint i + 1's side for i, its last kept; not when m
    is not a multiple of n); if that fails too, from ``sides`` again, changing one
    constraint a round (the most violated one added, else the multiplier furthest on the
    wrong side dropped), :data:`SINGLE_ROUNDS` rounds.  The rounds of every try count.

    ``scratch``: the work arrays, :func:`scratch_size` floats (an allocation would cost as
    much as the arithmetic).  ``factors`` (B x :func:`factor_size`): row b's Cholesky
    factor of H_WW of the last working set factored there, with that set; kept from call
    to call, it is reused while the working set stays (a closed loop's usual period): the
    factor is a function of W alone, so a reused one is the floats a new factorisation
    would give, whichever program or row it was computed for.  Zeros are the factor of
    the empty set.

    One loop, every array flat and indexed at an offset, no slice, reshape or call in it:
    each of those is an array whose reference count compiled code takes and gives back
    with an atomic operation, about 10 ns each, and they were a third of this solve (perf
    on 1.5 million programs: 27 such arrays a row).  (``q`` may be longer than B x n:
    :func:`step` gives its workspace's affine block, q first.)"""
    batch = rounds.size
    n, m = x.size // batch, lower.size // batch
    size = factor_size(n)
    # scratch: x_free [0, n), s_free [n, n + m), s [n + m, n + 2m), the active
    # constraints as floats [n + 2m, n + 3m), lambda_W [n + 3m, 2n + 3m), the working set
    # a try starts from [2n + 3m, 2n + 4m).
    sf, sc, ix, rh, saved = n, n + m, n + 2 * m, n + 3 * m, 2 * n + 3 * m
    for row in range(batch):
        qo, mo = row * n, row * m
        # factor: k of the set factored (-1 while none is), its rows, then the factor's
        # lower triangle packed by rows (row a from a (a + 1) / 2).
        fo = row * size
        ch = fo + 1 + n
        rounds[row] = -1
        crossed = False
        for r in range(m):
            scratch[saved + r] = sides[mo + r]
            if not lower[mo + r] <= upper[mo + r]:
                crossed = True  # (or nan) bounds: DAQP tells infeasible from the rest
        if crossed:
            continue
        # x_free = -P^-1 q (column j of P^-1 is its row j), s_free = C x_free.
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc -= p_inv[j * n + i] * q[qo + j]
            scratch[i] = acc
        # The first n rows of C are the identity: s_free there is x_free (the sum over
        # C's row would add only zeros to it), the rest a product with C's other rows.
        for r in range(n):
            scratch[sf + r] = scratch[r]
        for r in range(n, m):
            acc = 0.0
            for j in range(n):
                acc += ct[j * m + r] * scratch[j]
            scratch[sf + r] = acc
        for attempt in range(3):
            if attempt == 1:
                if m % n != 0:
                    break
                for block in range(0, m, n):
                    for i in range(n):
                        sides[mo + block + i] = scratch[saved + block + min(i + 1, n - 1)]
            elif attempt == 2:
                for r in range(m):
                    sides[mo + r] = scratch[saved + r]
            single = attempt == 2
            got = -1
            for count in range(1, (SINGLE_ROUNDS if single else UPDATE_ROUNDS + 1) + 1):
                k, failed = 0, False
                for r in range(m):
                    if sides[mo + r] != 0.0:
                        if k == n:
                            failed = True  # more active constraints than unknowns
                            break
                        scratch[ix + k] = r
                        k += 1
                if failed:
                    break
                # Cholesky of H_WW (unless ``factors`` holds W's), then H_WW lambda_W =
                # C_W x_free - b_W (lambda_W at rh).
                same = int(factors[fo]) == k
                for a in range(k if same else 0):
                    if factors[fo + 1 + a] != scratch[ix + a]:
                        same = False
                        break
                if not same:
                    factors[fo] = -1.0
                    scale = 0.0
                    for a in range(k):
                        ra = int(scratch[ix + a])
                        scale = max(scale, h[ra * m + ra])
                    for a in range(k):
                        ra = int(scratch[ix + a])
                        pa = ch + a * (a + 1) // 2
                        for b in range(a + 1):
                            pb = ch + b * (b + 1) // 2
                            acc = h[ra * m + int(scratch[ix + b])]
                            for e in range(b):
                                acc -= factors[pa + e] * factors[pb + e]
                            if a == b:
                                if acc <= SINGULAR * scale:
                                    failed = True  # a dependent working set
                                    break
                                factors[pa + a] = np.sqrt(acc)
                            else:
                                factors[pa + b] = acc / factors[pb + b]
                        if failed:
                            break
                    if failed:
                        break
                    for a in range(k):
                        factors[fo + 1 + a] = scratch[ix + a]
                    factors[fo] = k
                for a in range(k):
                    r = int(scratch[ix + a])
                    pa = ch + a * (a + 1) // 2
                    acc = scratch[sf + r] - (
                        upper[mo + r] if sides[mo + r] > 0.0 else lower[mo + r]
                    )
                    for e in range(a):
                        acc -= factors[pa + e] * scratch[rh + e]
                    scratch[rh + a] = acc / factors[pa + a]
                for a in range(k - 1, -1, -1):
                    acc = scratch[rh + a]
                    for e in range(a + 1, k):
                        acc -= factors[ch + e * (e + 1) // 2 + a] * scratch[rh + e]
                    scratch[rh + a] = acc / factors[ch + a * (a + 1) // 2 + a]
                # x = x_free - (P^-1 C')_W lambda_W and s = C x = s_free - H_W lambda_W,
                # s of the inactive constraints only (the check reads no other).
                for i in range(n):
                    acc = scratch[i]
                    for a in range(k):
                        acc -= gt[int(scratch[ix + a]) * n + i] * scratch[rh + a]  # gt[ra]
                    x[qo + i] = acc
                for r in range(m):
                    if sides[mo + r] == 0.0:
                        acc = scratch[sf + r]
                        for a in range(k):
                            ra = int(scratch[ix + a])
                            acc -= h[ra * m + r] * scratch[rh + a]  # h[ra]: H is symmetric
                        scratch[sc + r] = acc
                # KKT check, and the update of the working set with it: every violated
                # inactive constraint added, every multiplier of the wrong sign dropped
                # (``single``: the worst violation only, a primal one first).
                certified = True
                worst, worst_row, worst_side = 0.0, -1, 0
                for r in range(m):
                    if sides[mo + r] == 0.0:
                        s_r = scratch[sc + r]
                        if not np.isfinite(s_r):
                            failed = True
                            break
                        side, excess = 0, 0.0
                        if s_r > upper[mo + r] + PRIMAL_TOL:
                            side, excess = 1, s_r - upper[mo + r]
                        elif s_r < lower[mo + r] - PRIMAL_TOL:
                            side, excess = -1, lower[mo + r] - s_r
                        if side != 0:
                            certified = False
                            if not single:
                                sides[mo + r] = side
                            elif excess > worst:
                                worst, worst_row, worst_side = excess, r, side
                if failed:
                    break
                if single and worst_row >= 0:
                    sides[mo + worst_row] = worst_side
                    continue
                for a in range(k):
                    r = int(scratch[ix + a])
                    wrong = -scratch[rh + a] if sides[mo + r] > 0.0 else scratch[rh + a]
                    if wrong > DUAL_TOL:
                        certified = False
                        if not single:
                            sides[mo + r] = 0
                        elif wrong > worst:
                            worst, worst_row = wrong, r
                if single and worst_row >= 0:
                    sides[mo + worst_row] = 0
                    continue
                if certified:
                    for i in range(n):
                        if not np.isfinite(x[qo + i]):
                            failed = True
                    if not failed:
                        got = count
                    break
            if got > 0:
                rounds[row] = got + attempt * (UPDATE_ROUNDS + 1)
                break


@njit(**_OPTIONS)
def step(
    work: np.ndarray, gap: float, speed: float, accel: float, lead_speed: float, lead_accel: float
) -> tuple[int, float, float]:
    """Fill the observation's program into ``work`` and solve it (lead_speed >= 0):
    (rounds, u0, v_1) when certified (v_1 [m/s]: the speed one period ahead under u0,
    ``MPC.solve``'s v_mpc, the same operations in the same order), (-1, nan, nan) when
    the caller must use DAQP.  The batch's kernels on one row."""
    (v1, kt, times, reach_hi, reach_lo, ct, p_inv, gt, h, observed, affine, lower, upper,
     sides, x, rounds, factor, scratch) = _views(work)  # fmt: skip
    observed[0], observed[1], observed[2] = gap, speed, accel
    observed[3], observed[4] = lead_speed, lead_accel
    fill_rows(kt, times, reach_hi, reach_lo, observed, affine, lower, upper)
    solve_rows(ct, p_inv, gt, h, affine, lower, upper, sides, x, rounds, scratch, factor)
    if rounds[0] <= 0:
        return -1, np.nan, np.nan
    return int(rounds[0]), x[0], v1[0] * speed + v1[1] * accel + v1[2] * x[0]


@njit(**_OPTIONS)
def solve_filled(work: np.ndarray) -> tuple[int, float]:
    """:func:`step` for a program already in ``work`` (``MPC._fill``'s rare branch)."""
    (_v1, _kt, _t, _hi, _lo, ct, p_inv, gt, h, _obs, affine, lower, upper, sides, x, rounds,
     factor, scratch) = _views(work)  # fmt: skip
    solve_rows(ct, p_inv, gt, h, affine, lower, upper, sides, x, rounds, scratch, factor)
    return int(rounds[0]), x[0] if rounds[0] > 0 else np.nan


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


def flat_k(k_stack: np.ndarray) -> np.ndarray:
    """``MPC._k`` stacked (N+1 x 3N x 7) as :func:`fill_rows` reads it: transposed, flat."""
    return np.ascontiguousarray(k_stack.transpose(0, 2, 1)).ravel()


def maps(p: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, ...]:
    """(C', P^-1, C P^-1, C P^-1 C') for :func:`solve_rows`, each flat, row-major; P^-1 and H
    symmetrised."""
    p_inv = np.linalg.inv(p)
    p_inv = 0.5 * (p_inv + p_inv.T)
    h = c @ p_inv @ c.T
    return tuple(np.ascontiguousarray(a).ravel() for a in (c.T, p_inv, c @ p_inv, 0.5 * (h + h.T)))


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
