"""Many small QPs that share one Hessian and one constraint matrix, solved together.

Each row r of a batch is the program

    min 1/2 x'Px + q_r'x   s.t.   lo_r <= C x <= hi_r,

with P (n x n, positive definite) and C (m x n) common to all rows: the MPC's condensed
program (:mod:`safeacc.control.mpc`) for many scenarios at once.  Since P is positive definite
every program has one optimum, and it is the solution of the equality-constrained
program on its *optimal working set* W (the constraints active at the optimum, each at
its lower or upper side, rows C_W, bounds b_W).  The null-space method gives it as

    x = (I - R P) C_W^+ b_W - R q,   lambda_W = -(C_W^+)' (P x + q),

with C_W^+ the pseudo-inverse, Z a basis of the null space of C_W and R = Z (Z'PZ)^-1 Z'
(Nocedal and Wright, "Numerical Optimization", section 16.2).  The maps depend on W alone,
so they are computed once per working set (from an SVD of C_W) and cached; a batch is
evaluated by grouping its rows by working set, one small matrix product per group.  The
null-space form is used rather than the range-space x = -P^-1 q + ... because it has no
cancellation between a large unconstrained optimum and its correction: on a vertex (n
independent active constraints) x is C_W^-1 b_W, exactly 0 when the bounds are (standing
behind a stopped car).  A row's candidate is *certified* when it satisfies the KKT
conditions: every inactive constraint within its bounds (to :data:`PRIMAL_TOL`) and every
multiplier of the right sign (to :data:`DUAL_TOL`): it is then the optimum, exact up to
rounding, whatever working set the row started from.

A closed loop changes the optimal working set seldom (from one control period to the
next the program moves little), so :meth:`ActiveSetQP.solve` proceeds as follows:

1. each row starts from its working set of the previous period (the warm start, as
   DAQP's own); most rows are certified at once;
2. the rows that are not get up to :data:`UPDATE_ROUNDS` primal-dual active-set updates
   (Hintermüller, Ito, Kunisch, "The primal-dual active set strategy as a semismooth
   Newton method", SIAM J. Optim. 2002): drop every active constraint whose multiplier
   has the wrong sign, add every violated inactive one, evaluate, check again.  That
   update can cycle or pick a linearly dependent working set, so it is only tried a
   bounded number of times;
3. the rows still not certified go, one by one, to DAQP (:mod:`safeacc.control.qp_solvers`, the
   MPC's default solver, same settings), whose multipliers give the row's working set
   for the next period.  A DAQP failure is reported per row (``ok`` False), never raised.

Where numba is installed (the optional extra "fast"), steps 1-2 run compiled instead,
row by row (:func:`safeacc.control.compiled_qp.solve_rows`: the same KKT certificate
and tolerances, the same primal-dual update, range-space evaluation with P^-1 and
C P^-1 C' computed once, each row's factorisation of H_WW kept while its working set
stays), which costs about 0.6 us a row (1.5 million recorded programs of the benchmark's
scenarios, 2026-12-25; it was 1.1 us) against 10-15 us for the grouped numpy
evaluation; step 3 is unchanged.  ``ActiveSetQP.method`` says which runs
("compiled" or "numpy"); ``method="numpy"`` asks for the numpy path (the reference).

Why not a batched first-order method over one factorisation (ADMM or a dual projected
gradient): they need tens to hundreds of iterations per program for the 1e-3 m/s^2
agreement with DAQP, and their result is only as exact as their tolerance; the
working-set evaluation above costs one product per group and is exact.  Why not DAQP on
every row: ~7-9 µs per program from Python, as much as the whole batched period costs
per scenario (docs/batch.md has the measurements).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import daqp
import numpy as np

from safeacc.control.qp_solvers import DAQP_OPTIMAL, DAQP_STATUS

PRIMAL_TOL = 1e-9
"""Largest accepted violation of a bound by a certified solution (units of the row)."""
DUAL_TOL = 1e-8
"""Largest accepted multiplier of the wrong sign in a certified solution."""
UPDATE_ROUNDS = 6
"""Primal-dual active-set updates tried before a row goes to DAQP."""
GROUP_ROWS = 16
"""Rows sharing a working set from which they are evaluated as a group (one product with
the set's maps); the rows of smaller groups are evaluated together, each with its own
maps gathered from the padded stacks (a batched product), which costs less than a group's
fixed overhead for a few rows."""
SINGULAR = 1e-12
"""A working set whose S_W has reciprocal condition number below this is dependent."""


@dataclass(frozen=True)
class _WorkingSet:
    """The cached maps of one working set (``dependent``: its rows are not independent)."""

    id: int
    """Its row in the padded stacks of :class:`ActiveSetQP`."""
    index: np.ndarray
    """The active constraints' rows of C."""
    dependent: bool
    m1t: np.ndarray
    """((I - R P) C_W^+)' (k x n): x = b_W @ m1t + q @ m2t."""
    m2t: np.ndarray
    """(-R)' (n x n)."""
    neg_pinv: np.ndarray
    """-C_W^+ (n x k): lambda_W = (x @ P + q) @ neg_pinv."""


@dataclass
class QPStats:
    """How the programs of a batch were solved (counts of programs)."""

    warm: int = 0
    """Certified on the working set of the previous period."""
    updated: int = 0
    """Certified after one or more primal-dual active-set updates."""
    fallback: int = 0
    """Solved by DAQP one by one."""
    failed: int = 0
    """Not solved (DAQP failed too): ``ok`` False."""
    working_sets: int = 0
    """Distinct working sets cached so far."""
    statuses: dict[str, int] = field(default_factory=dict)
    """DAQP statuses of the failed programs, counted."""
    method: str = ""
    """``ActiveSetQP.method`` of the solver ("compiled" or "numpy"; no cache when compiled,
    so ``working_sets`` is 0 then)."""

    def add(self, other: QPStats) -> None:
        self.warm += other.warm
        self.updated += other.updated
        self.fallback += other.fallback
        self.failed += other.failed
        self.working_sets = max(self.working_sets, other.working_sets)
        self.method = self.method or other.method
        for k, v in other.statuses.items():
            self.statuses[k] = self.statuses.get(k, 0) + v


class ActiveSetQP:
    """The batched solver for fixed P and C (module docstring).

    ``n_bounds``: the first ``n_bounds`` rows of C are the identity (simple bounds on x),
    which DAQP takes as such; ``max_iter``: DAQP's iteration limit.
    """

    def __init__(
        self, p: np.ndarray, c: np.ndarray, n_bounds: int, max_iter: int, method: str = "auto"
    ) -> None:
        """``method``: "compiled", "numpy", or "auto" (compiled where numba is installed
        and the first n rows of C are the bounds, else numpy)."""
        if method not in ("auto", "compiled", "numpy"):
            raise ValueError(f"method must be auto, compiled or numpy, got {method!r}")
        n = p.shape[0]
        if p.shape != (n, n) or c.ndim != 2 or c.shape[1] != n:
            raise ValueError(f"P must be n x n and C m x n, got {p.shape} and {c.shape}")
        if not np.array_equal(c[:n_bounds], np.eye(n)[:n_bounds]):
            raise ValueError(f"the first {n_bounds} rows of C must be the identity")
        self.n, self.m = n, c.shape[0]
        self.p = p
        self.c = c
        self.p_inv = np.linalg.inv(p)
        self.p_inv = 0.5 * (self.p_inv + self.p_inv.T)
        self._ct = np.ascontiguousarray(c.T)
        self._cache: dict[bytes, _WorkingSet] = {}
        self._entries: list[_WorkingSet] = []  # by id
        # The cached sets' keys, sorted, and their ids: a vectorised lookup for a batch.
        self._keys = np.zeros(0, dtype=f"V{(self.m + 7) // 8}")
        self._key_ids = np.zeros(0, dtype=np.int64)
        # Every cached working set's maps padded to full size (zero rows / columns for the
        # inactive constraints), stacked by id: m2t (n x n), m1t (m x n), neg_pinv (n x m).
        self._m2 = np.zeros((0, self.n, self.n))
        self._m1 = np.zeros((0, self.m, self.n))
        self._neg_pinv = np.zeros((0, self.n, self.m))
        self._dependent = np.zeros(0, dtype=bool)
        self._daqp = daqp.Model()
        zeros = np.zeros(n)
        flag, _ = self._daqp.setup(
            p, zeros, np.ascontiguousarray(c[n_bounds:]), np.ones(self.m), -np.ones(self.m)
        )
        if flag < 0:
            raise ValueError(f"DAQP set-up failed: {DAQP_STATUS.get(flag, f'exit flag {flag}')}")
        # The MPC's DAQP settings (safeacc.control.qp_solvers.DAQPSolver).
        self._daqp.settings = {"iter_limit": max_iter, "eps_prox": 0.0, "time_limit": 0.0}
        self.method = "numpy"
        self._kernel: tuple[object, tuple[np.ndarray, ...], np.ndarray] | None = None
        if method != "numpy" and n_bounds == n:
            try:
                from safeacc.control import compiled_qp
            except ImportError:
                if method == "compiled":
                    raise
            else:
                scratch = np.zeros(compiled_qp.scratch_size(n, self.m))
                self._kernel = (compiled_qp.solve_rows, compiled_qp.maps(p, c), scratch)
                self._factors = np.zeros((0, compiled_qp.factor_size(n)))
                """Each row's last factorisation (``compiled_qp.solve_rows``' ``factors``),
                kept from call to call while the batch keeps its size: a factor is a
                function of its working set alone, so one left by another row is exact."""
                self.method = "compiled"
        if method == "compiled" and self._kernel is None:
            raise ValueError("method compiled needs the first n rows of C to be the bounds")

    @property
    def working_sets(self) -> int:
        """Distinct working sets met so far (the size of the cache)."""
        return len(self._cache)

    def _entry(self, key: bytes, active: np.ndarray) -> _WorkingSet:
        """The maps of the working set ``active`` (bool per constraint), packed as ``key``."""
        entry = self._cache.get(key)
        if entry is None:
            entry = self._maps(len(self._cache), np.flatnonzero(active))
            self._cache[key] = entry
            self._entries.append(entry)
            self._store(entry)
        return entry

    def _ids(self, keys: np.ndarray, active: np.ndarray) -> np.ndarray:
        """The ids of the sorted unique working-set ``keys`` (rows of ``active`` for new ones)."""
        pos = np.searchsorted(self._keys, keys)
        known = pos < self._keys.size
        known[known] = self._keys[pos[known]] == keys[known]
        ids = np.empty(keys.size, dtype=np.int64)
        ids[known] = self._key_ids[pos[known]]
        new = np.flatnonzero(~known)
        for g in new:
            ids[g] = self._entry(keys[g].tobytes(), active[g]).id
        if new.size:
            all_keys = np.concatenate([self._keys, keys[new]])
            all_ids = np.concatenate([self._key_ids, ids[new]])
            order = np.argsort(all_keys, kind="stable")
            self._keys, self._key_ids = all_keys[order], all_ids[order]
        return ids

    def _store(self, entry: _WorkingSet) -> None:
        """Add ``entry``'s padded maps to the stacks (capacity doubling)."""
        if entry.id >= self._dependent.size:
            grow = max(self._dependent.size, 64)
            self._m2 = np.concatenate([self._m2, np.zeros((grow, self.n, self.n))])
            self._m1 = np.concatenate([self._m1, np.zeros((grow, self.m, self.n))])
            self._neg_pinv = np.concatenate([self._neg_pinv, np.zeros((grow, self.n, self.m))])
            self._dependent = np.concatenate([self._dependent, np.zeros(grow, dtype=bool)])
        self._dependent[entry.id] = entry.dependent
        if not entry.dependent:
            self._m2[entry.id] = entry.m2t
            self._m1[entry.id, entry.index] = entry.m1t
            self._neg_pinv[entry.id][:, entry.index] = entry.neg_pinv

    def _maps(self, id_: int, index: np.ndarray) -> _WorkingSet:
        """The null-space maps of the working set ``index`` (module docstring)."""
        n, k = self.n, index.size
        if k == 0:
            return _WorkingSet(id_, index, False, np.zeros((0, n)), -self.p_inv, np.zeros((n, 0)))
        cw = self.c[index]
        _, sv, vt = np.linalg.svd(cw)
        if k > n or sv[-1] < SINGULAR * sv[0]:
            zeros = (np.zeros((k, n)), np.zeros((n, n)), np.zeros((n, k)))
            return _WorkingSet(id_, index, True, *zeros)
        pinv = np.linalg.pinv(cw)
        z = vt[k:].T  # n x (n - k): orthonormal basis of the null space
        r = z @ np.linalg.solve(z.T @ self.p @ z, z.T) if k < n else np.zeros((n, n))
        m1 = (np.eye(n) - r @ self.p) @ pinv
        return _WorkingSet(id_, index, False, np.ascontiguousarray(m1.T), -r.T, -pinv)

    def _evaluate(
        self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, sides: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, multipliers, usable) for each row on its working set ``sides``
        (+1 upper, -1 lower, 0 inactive); ``usable`` False where the set is dependent."""
        rows = q.shape[0]
        active = sides != 0
        keys = np.packbits(active, axis=1)
        keys = np.ascontiguousarray(keys).view(f"V{keys.shape[1]}").ravel()
        uniq, first, inverse, counts = np.unique(
            keys, return_index=True, return_inverse=True, return_counts=True
        )
        inverse = inverse.ravel()
        group_id = self._ids(uniq, active[first])
        row_id = group_id[inverse]
        b = np.where(sides > 0, hi, lo)
        x = np.empty((rows, self.n))
        lam = np.zeros((rows, self.m))
        # Rows of small groups: each with its own gathered maps, in one batched product.
        few = np.flatnonzero(counts[inverse] < GROUP_ROWS)
        if few.size:
            ids, qf = row_id[few], q[few]
            xf = np.matmul(qf[:, None, :], self._m2[ids])[:, 0]
            xf += np.matmul(b[few][:, None, :], self._m1[ids])[:, 0]
            x[few] = xf
            grad = xf @ self.p + qf  # stationarity: P x + q + C_W' lambda_W = 0
            lam[few] = np.matmul(grad[:, None, :], self._neg_pinv[ids])[:, 0]
        # Groups of many rows: one product per group with the set's own maps.
        for g in np.flatnonzero(counts >= GROUP_ROWS):
            e = self._entries[group_id[g]]
            r = np.flatnonzero(inverse == g)
            if e.dependent:
                continue
            idx = e.index
            qg = q[r]
            if idx.size < self.n:  # on a vertex x depends on the bounds alone
                xg = qg @ e.m2t
                if idx.size:
                    xg += b[np.ix_(r, idx)] @ e.m1t
            else:
                xg = b[np.ix_(r, idx)] @ e.m1t
            x[r] = xg
            if idx.size:
                lam[np.ix_(r, idx)] = (xg @ self.p + qg) @ e.neg_pinv
        usable = ~self._dependent[row_id]
        x[~usable] = math.nan
        return x, lam, usable

    def _kkt(
        self, x: np.ndarray, lam: np.ndarray, lo: np.ndarray, hi: np.ndarray, sides: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(certified per row; violated above, violated below, multiplier of the wrong sign
        per row and constraint)."""
        s = x @ self._ct
        inactive = sides == 0
        above = inactive & (s > hi + PRIMAL_TOL)
        below = inactive & (s < lo - PRIMAL_TOL)
        wrong = ((sides > 0) & (lam < -DUAL_TOL)) | ((sides < 0) & (lam > DUAL_TOL))
        certified = ~(above | below | wrong).any(axis=1) & np.isfinite(x).all(axis=1)
        return certified, above, below, wrong

    def solve(
        self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, sides: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, QPStats]:
        """Solve every row; (x (B x n), ok (B,), stats).  ``sides`` (B x m, int8) is each
        row's warm-start working set, updated in place to the optimal one."""
        if self._kernel is not None:
            return self._solve_compiled(q, lo, hi, sides)
        stats = QPStats(method=self.method)
        x, lam, usable = self._evaluate(q, lo, hi, sides)
        certified, above, below, wrong = self._kkt(x, lam, lo, hi, sides)
        certified &= usable
        stats.warm = int(certified.sum())
        ok = certified.copy()
        # Rows whose working set is dependent go straight to DAQP; the others get updates.
        todo = np.flatnonzero(~certified & usable)
        for _ in range(UPDATE_ROUNDS):
            if todo.size == 0:
                break
            sub = sides[todo]
            sub[wrong[todo]] = 0
            sub[above[todo]] = 1
            sub[below[todo]] = -1
            sides[todo] = sub
            xs, lams, use = self._evaluate(q[todo], lo[todo], hi[todo], sub)
            cert, above[todo], below[todo], wrong[todo] = self._kkt(
                xs, lams, lo[todo], hi[todo], sub
            )
            cert &= use
            x[todo[cert]] = xs[cert]
            ok[todo[cert]] = True
            stats.updated += int(cert.sum())
            todo = todo[~cert & use]
        rest = np.flatnonzero(~ok)
        for r in rest:
            self._daqp_row(int(r), q, lo, hi, sides, x, ok, stats)
        stats.working_sets = len(self._cache)
        return x, ok, stats

    def _solve_compiled(
        self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, sides: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, QPStats]:
        """Steps 1-2 compiled, row by row; step 3 (DAQP) for the rows left."""
        solve_rows, (ct, p_inv, gt, h), scratch = self._kernel  # type: ignore[misc]
        rows = q.shape[0]
        if self._factors.shape[0] != rows:
            self._factors = np.zeros((rows, self._factors.shape[1]))
        x = np.empty((rows, self.n))
        rounds = np.empty(rows)
        # The kernel's arrays are flat (row-major): ravel is a view of a contiguous array,
        # a copy of any other, so the working sets are copied back when they were copied.
        flat_sides = np.ascontiguousarray(sides)
        solve_rows(  # type: ignore[operator]
            ct, p_inv, gt, h, *(np.ascontiguousarray(a).ravel() for a in (q, lo, hi)),
            flat_sides.ravel(), x.ravel(), rounds, scratch, self._factors.ravel(),
        )  # fmt: skip
        if flat_sides is not sides:
            sides[...] = flat_sides
        ok = rounds > 0
        stats = QPStats(
            warm=int((rounds == 1).sum()), updated=int((rounds > 1).sum()), method=self.method
        )
        for r in np.flatnonzero(~ok):
            self._daqp_row(int(r), q, lo, hi, sides, x, ok, stats)
        return x, ok, stats

    def _daqp_row(
        self,
        r: int,
        q: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        sides: np.ndarray,
        x: np.ndarray,
        ok: np.ndarray,
        stats: QPStats,
    ) -> None:
        model = self._daqp
        flag = model.update(f=q[r], bupper=hi[r], blower=lo[r])
        sol, info = None, {}
        if flag >= 0:
            sol, _fval, flag, info = model.solve()
        if flag != DAQP_OPTIMAL or sol is None or not np.all(np.isfinite(sol)):
            status = DAQP_STATUS.get(flag, f"exit flag {flag}")
            stats.failed += 1
            stats.statuses[status] = stats.statuses.get(status, 0) + 1
            x[r] = math.nan
            ok[r] = False
            sides[r] = 0
            return
        stats.fallback += 1
        x[r] = sol
        ok[r] = True
        lam = np.asarray(info["lam"])
        sides[r] = np.sign(lam).astype(sides.dtype)
