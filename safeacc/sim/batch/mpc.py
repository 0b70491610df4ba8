"""The MPC Controller's program (:mod:`safeacc.control.mpc`) for many scenarios at once.

Every scenario's program has the same Hessian P and constraint matrix A = [I; Gamma_v];
only q and the bounds differ, and they are affine in the observation (for each step at
which the car ahead is predicted to stop).  :class:`BatchMPC` takes those constant maps
from a :class:`safeacc.control.mpc.MPC` of the configuration, so it builds exactly the program
``MPC.build`` builds (tested element by element), and solves all rows with
:class:`safeacc.sim.batch.qp.ActiveSetQP`.  With its compiled method, the programs are
filled by the compiled kernel too (:func:`safeacc.control.compiled_qp.fill_rows`).
"""

from __future__ import annotations

import numpy as np

from safeacc.control.mpc import MPC
from safeacc.control.qp_solvers import full_hessian
from safeacc.core.config import Config
from safeacc.sim.batch.qp import ActiveSetQP, QPStats

VARYING = (3, 4, 6)
"""Columns of the program's affine map that depend on the lead's stop step: the lead
speed, the lead acceleration, the lead's travel to its stop (safeacc.control.mpc)."""


class BatchMPC:
    """The condensed QP of eq. 7-9 for a batch of observations (SI units, arrays)."""

    def __init__(self, config: Config) -> None:
        # The program's constant maps are those of the one-by-one MPC (its private fields
        # are read here, in the same package; tests/sim/batch/test_batch.py checks build() against
        # MPC.build, so a change there cannot pass unnoticed).
        mpc = MPC(config)
        self.horizon = n = mpc.horizon
        k = np.stack(mpc._k)  # (N + 1, 3N, 7), by the step the lead stops at
        self._k_common = np.ascontiguousarray(k[n][:, [0, 1, 2, 5]].T)  # (4, 3N)
        self._k_varying = [np.ascontiguousarray(k[:, :n, c]) for c in VARYING]  # (N + 1, N)
        self._times = np.asarray(mpc._times)
        self._reach_hi, self._reach_lo = mpc._reach_hi, mpc._reach_lo
        self._v1 = mpc._v1
        self._u_min, self._u_max = mpc.u_min, mpc.u_max
        self.p = full_hessian(mpc._p_upper)
        self.a = mpc._a
        self.qp = ActiveSetQP(self.p, self.a, n, config.mpc.max_iter)
        # With the compiled QP, the compiled fill too (``build``): one call for the batch.
        self._fill_rows = None
        if self.qp.method == "compiled":
            from safeacc.control import compiled_qp

            self._fill_rows = compiled_qp.fill_rows
            self._kt = compiled_qp.flat_k(k)

    def build(
        self,
        gap: np.ndarray,
        speed: np.ndarray,
        accel: np.ndarray,
        lead_speed: np.ndarray,
        lead_accel: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q (B x N), lower (B x 2N), upper (B x 2N)) for the observations, as
        ``MPC.build`` for each row.  ``lead_speed`` must be >= 0 (the sensors never report
        less; ``MPC.build``'s branch for a negative measured lead speed is not batched)."""
        if np.any(lead_speed < 0.0):
            raise ValueError("BatchMPC.build: a measured lead speed is negative")
        n = self.horizon
        if self._fill_rows is not None:
            rows = gap.size
            affine = np.empty((rows, 3 * n))
            lower = np.empty((rows, 2 * n))
            upper = np.empty((rows, 2 * n))
            lower[:, :n], upper[:, :n] = self._u_min, self._u_max
            observed = np.stack([gap, speed, accel, lead_speed, lead_accel], axis=1)
            self._fill_rows(self._kt, self._times, self._reach_hi, self._reach_lo,
                            observed.astype(float, copy=False).ravel(), affine.ravel(),
                            lower.ravel(), upper.ravel())  # fmt: skip
            return np.ascontiguousarray(affine[:, :n]), lower, upper
        braking = lead_accel < 0.0
        t_stop = np.full(gap.shape, np.inf)
        np.divide(lead_speed, -lead_accel, out=t_stop, where=braking)
        stop = np.searchsorted(self._times, t_stop, side="right")  # steps t_k <= t_stop
        stop_travel = np.where(stop < n, lead_speed * np.where(braking, t_stop, 0.0), 0.0)
        theta = np.stack([speed, accel, gap, np.ones_like(gap)], axis=1)
        affine = theta @ self._k_common
        k3, k4, k6 = (kv[stop] for kv in self._k_varying)
        q = affine[:, :n] + k3 * lead_speed[:, None] + k4 * lead_accel[:, None]
        q += k6 * stop_travel[:, None]
        lower = np.empty((gap.size, 2 * n))
        upper = np.empty((gap.size, 2 * n))
        lower[:, :n], upper[:, :n] = self._u_min, self._u_max
        np.minimum(affine[:, n : 2 * n], self._reach_hi, out=lower[:, n:])
        np.maximum(affine[:, 2 * n :], self._reach_lo, out=upper[:, n:])
        return q, lower, upper

    # The observation columns of build, by the same names (a parameter list only: a
    # bundle would be one more object a period for the caller to make).
    def solve(
        self,
        gap: np.ndarray,
        speed: np.ndarray,
        accel: np.ndarray,
        lead_speed: np.ndarray,
        lead_accel: np.ndarray,
        sides: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, QPStats]:
        """(ok, v_mpc [m/s], u0 [m/s^2], stats) per row, as ``MPC.solve``; ``sides`` (B x 2N,
        int8) is each row's working set, the warm start, updated in place.  A failed row
        has ``ok`` False and nan values."""
        q, lower, upper = self.build(gap, speed, accel, lead_speed, lead_accel)
        x, ok, stats = self.qp.solve(q, lower, upper, sides)
        u0 = x[:, 0]
        a_v, a_a, b_v = self._v1
        return ok, a_v * speed + a_a * accel + b_v * u0, u0, stats
