"""The MPC Controller's quadratic program (paper section 2.1, eq. 6-9).

Prediction over N steps of the exact discretisation x_{k+1} = A_d x_k + B_d u_k (eq. 4-5)
of the ego state x = [p, v, a], with p measured from the ego's current position.  The
car ahead is predicted with its measured acceleration held until it stops (it never
reverses).  With z_k = [d_k - d_c, v_k - v_a,k, a_k] (gap error [m], speed error
[m/s], acceleration [m/s^2]) the cost is (eq. 7-8)

    J = sum_{k=1..N} z_k^T Q z_k + r u_{k-1}^2,     Q = diag(50, 400, 1), r = 1,

subject to (eq. 9) u_min <= u_k <= u_max and v_min <= v_k <= v_max.  A speed bound
that no admissible input can meet (for instance v >= 0 while the lag still brakes a
car at standstill) is relaxed to the nearest reachable speed, so the program is always
feasible.

Condensed form: stacking X = Phi x_0 + Gamma U gives a QP in U alone,
min 1/2 U^T P U + q^T U s.t. l <= A U <= u, where P and A are constant.  While the car
ahead does not stop within the horizon, q and the speed bounds are affine in
(v, a, gap, v_lead, a_lead): one product with a constant matrix builds them.  The solver
(``mpc.solver``: DAQP by default, or OSQP; :mod:`safeacc.control.qp_solvers`) is set up once;
each step only q, l and u are updated in place, and it warm-starts from the previous
step.

``mpc.solver = "compiled"``: the fill and a warm-started active-set solve in one
numba-compiled call (:mod:`safeacc.control.compiled_qp`), with DAQP on the same buffers
for the steps whose working set it does not certify (KKT); where numba is not
installed, DAQP alone.  ``MPC.solver_name`` says which one runs.  Its answers equal
DAQP's up to rounding (about 1e-12 m/s^2; tests/control/test_compiled_qp.py), not bit for
bit, so the paper's evaluation stays on DAQP (its metrics are compared byte for byte).
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from safeacc.control.interface import MPCResult
from safeacc.control.qp_solvers import DAQPSolver, OSQPSolver, QPSolver, full_hessian
from safeacc.core.config import Config
from safeacc.core.model import discretise

if TYPE_CHECKING:
    from scipy import sparse


COMPILED_STATUS = "solved"
"""Status of a step the compiled solver certified (DAQP's own text for a solved step)."""
_clock = time.perf_counter
_RESULT = MPCResult._make
"""``MPCResult`` from a 7-tuple, for the compiled step (tuple.__new__: no keyword
handling; 0.1 us of a 2.5 us step)."""


@dataclass(frozen=True)
class QPData:
    """The program of one step: min 1/2 U'PU + q'U, lower <= AU <= upper.

    P is the upper triangle (OSQP's form).  q, lower and upper are the MPC's own buffers,
    overwritten by its next ``build`` or ``solve``: copy them to keep them.
    """

    P: sparse.csc_matrix
    q: np.ndarray
    A: sparse.csc_matrix
    lower: np.ndarray
    upper: np.ndarray


def solver_name(config: Config) -> str:
    """The solver an ``MPC`` of ``config`` runs (``MPC.solver_name``), without building
    one: ``mpc.solver``, or DAQP when "compiled" is asked for and numba is missing."""
    import importlib.util

    if config.mpc.solver == "compiled" and importlib.util.find_spec("numba") is None:
        return "daqp (compiled unavailable: No module named 'numba')"
    return config.mpc.solver


class MPC:
    """The condensed QP of eq. 7-9 for one configuration, on the solver ``mpc.solver``."""

    def __init__(self, config: Config) -> None:
        m = config.mpc
        disc = discretise(config.vehicle.actuator_lag, config.control.period)
        n = m.horizon
        self.horizon = n
        self.period = config.control.period
        self.gap_target = m.gap_target
        self.u_min, self.u_max = m.min_accel, m.max_accel
        self.v_min, self.v_max = m.min_speed, m.max_speed

        # Phi (3N x 3) and Gamma (3N x N): X = Phi x0 + Gamma U.
        phi = np.zeros((3 * n, 3))
        gamma = np.zeros((3 * n, n))
        power = np.eye(3)
        for k in range(n):
            power = disc.A @ power
            phi[3 * k : 3 * k + 3] = power
            for j in range(k + 1):
                gamma[3 * k : 3 * k + 3, j] = np.linalg.matrix_power(disc.A, k - j) @ disc.B
        # z = S X + c with S = diag(-1, 1, 1) per step (the gap falls as p grows).
        s = np.tile([-1.0, 1.0, 1.0], n)
        gamma_z = s[:, None] * gamma
        qbar = np.tile(np.asarray(m.weights, dtype=float), n)
        hess = gamma_z.T @ (qbar[:, None] * gamma_z) + m.input_weight * np.eye(n)
        g = gamma_z.T * qbar  # N x 3N: gradient map from z-offset to q
        # q = q_x x0 + q_gap (lead position - d_c) - q_speed (lead speed), x0 = [0, v, a].
        q_x = 2.0 * g @ (s[:, None] * phi)
        self._q_gap = q_gap = 2.0 * g[:, 0::3]
        self._q_speed = q_speed = 2.0 * g[:, 1::3]
        phi_v = phi[1::3]
        gamma_v = gamma[1::3]
        gamma_v_sum = gamma_v.sum(axis=1)
        # v_1 = a_v speed + a_a accel + b_v u0: the speed one period ahead.
        self._v1 = (float(phi[1, 1]), float(phi[1, 2]), float(gamma[1, 0]))
        self._times = t = self.period * np.arange(1, n + 1)

        # [q; v_min - v_free; v_max - v_free] = K_j theta, theta = [v, a, gap, v_lead,
        # a_lead, 1, v_lead t_stop], when the lead (v_lead >= 0) stops after j of the N
        # steps (j = N: it keeps moving).  Before it stops the lead is at
        # gap + v_lead t_k + a_lead t_k^2 / 2 with speed v_lead + a_lead t_k; after it,
        # at gap + v_lead t_stop / 2 with speed 0 (lead_prediction).
        ones = np.ones(n)
        self._k: list[np.ndarray] = []
        for j in range(n + 1):
            k_mat = np.zeros((3 * n, 7))
            k_mat[:n, 0:2] = q_x[:, 1:3]
            k_mat[:n, 2] = q_gap @ ones
            k_mat[:n, 3] = q_gap[:, :j] @ t[:j] - q_speed[:, :j] @ ones[:j]
            k_mat[:n, 4] = 0.5 * (q_gap[:, :j] @ (t[:j] * t[:j])) - q_speed[:, :j] @ t[:j]
            k_mat[:n, 5] = -self.gap_target * (q_gap @ ones)
            k_mat[:n, 6] = 0.5 * (q_gap[:, j:] @ ones[j:])
            for rows, bound in ((slice(n, 2 * n), self.v_min), (slice(2 * n, None), self.v_max)):
                k_mat[rows, 0:2] = -phi_v[:, 1:3]
                k_mat[rows, 5] = bound
            self._k.append(k_mat)
        self._time_list = [float(x) for x in t]
        self._theta = np.zeros(7)
        self._theta[5] = 1.0
        self._affine = np.zeros(3 * n)
        self._q = self._affine[:n]
        self._v_min_free, self._v_max_free = self._affine[n : 2 * n], self._affine[2 * n :]
        # Each speed bound relaxed to what the admissible inputs can reach.
        self._reach_hi = gamma_v_sum * self.u_max
        self._reach_lo = gamma_v_sum * self.u_min

        # P (upper triangle) and A dense; as scipy sparse matrices (``_P``, ``_A``) only
        # for OSQP and ``build``: DAQP and the compiled solver need no scipy.
        self._p_upper = 2.0 * np.triu(hess)
        self._a = np.vstack([np.eye(n), gamma_v])
        self._l = np.concatenate([np.full(n, self.u_min), np.zeros(n)])
        self._u = np.concatenate([np.full(n, self.u_max), np.zeros(n)])
        self._l_speed, self._u_speed = self._l[n:], self._u[n:]
        self.solver: QPSolver
        self._work: np.ndarray | None = None
        self.solver_name = m.solver
        """The solver that runs: ``mpc.solver``, or "daqp" when "compiled" is asked for
        and numba is not installed (then with the reason in brackets)."""
        self.fallbacks = 0
        """Steps the compiled solver did not certify, solved by DAQP (0 on the others)."""
        if m.solver == "compiled":
            self._compiled_setup()
        if m.solver in ("daqp", "compiled"):
            self.solver = DAQPSolver(self._p_upper, self._q, self._a, self._l, self._u, m)
        else:
            q0, l0, u0 = self._q.copy(), self._l.copy(), self._u.copy()
            # The retry is set up with the program it exists for (standstill, 1 m
            # behind a stopped car).
            queue = self.build(1.0, 0.0, 0.0, 0.0, 0.0)
            self.solver = OSQPSolver(
                self._P, q0, self._A, l0, u0, (queue.q, queue.lower, queue.upper), m
            )

    @cached_property
    def _P(self) -> sparse.csc_matrix:
        """P's upper triangle as a scipy sparse matrix (OSQP's form)."""
        from scipy import sparse

        return sparse.csc_matrix(self._p_upper)

    @cached_property
    def _A(self) -> sparse.csc_matrix:
        """A = [I; Gamma_v] as a scipy sparse matrix."""
        from scipy import sparse

        return sparse.csc_matrix(self._a)

    def _compiled_setup(self) -> None:
        """Move the program's buffers into the compiled solver's workspace (DAQP, the
        fallback, is set up on the same buffers), or note that numba is missing."""
        try:
            from safeacc.control import compiled_qp
        except ImportError as exc:  # numba is an optional extra ("fast")
            self.solver_name = f"daqp (compiled unavailable: {exc})"
            return
        ws = compiled_qp.Workspace(
            self._v1, np.stack(self._k), self._times, self._reach_hi, self._reach_lo,
            full_hessian(self._p_upper), self._a, self._l, self._u,
        )  # fmt: skip
        n = self.horizon
        self._work = ws.work
        self._affine = ws.views["affine"]
        self._q = self._affine[:n]
        self._v_min_free, self._v_max_free = self._affine[n : 2 * n], self._affine[2 * n :]
        self._l, self._u = ws.views["lower"], ws.views["upper"]
        self._l_speed, self._u_speed = self._l[n:], self._u[n:]
        self._sides = ws.views["sides"]
        compiled_qp.load_step()
        self._step = compiled_qp.step
        self._solve_filled = compiled_qp.solve_filled

    def lead_prediction(
        self, gap: float, lead_speed: float, lead_accel: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Predicted lead position [m, from the ego] and speed [m/s] at steps 1..N.

        The measured acceleration is held; a braking lead stops and stays stopped.
        """
        t = self._times
        speed = lead_speed + lead_accel * t
        travel = lead_speed * t + 0.5 * lead_accel * t * t
        if lead_accel < 0.0:
            t_stop = lead_speed / -lead_accel
            stopped = t > t_stop
            speed = np.where(stopped, 0.0, speed)
            travel = np.where(stopped, 0.5 * lead_speed * t_stop, travel)
        return gap + travel, np.maximum(speed, 0.0)

    def _fill(
        self, gap: float, speed: float, accel: float, lead_speed: float, lead_accel: float
    ) -> None:
        """Write q, l and u of the observation (SI units) into the MPC's buffers."""
        theta = self._theta
        if lead_speed >= 0.0:
            # One product with the constant matrix of the step the lead stops at.
            stop, stop_travel = self.horizon, 0.0
            if lead_accel < 0.0:
                t_stop = lead_speed / -lead_accel
                stop = bisect.bisect_right(self._time_list, t_stop)  # steps t_k <= t_stop
                if stop < self.horizon:  # (t_stop may be inf for a tiny deceleration)
                    stop_travel = lead_speed * t_stop
            theta[0:5] = speed, accel, gap, lead_speed, lead_accel
            theta[6] = stop_travel
            np.matmul(self._k[stop], theta, out=self._affine)
        else:  # a negative measured lead speed: lead_prediction's clipping
            theta[0:5] = speed, accel, gap, 0.0, 0.0
            np.matmul(self._k[self.horizon], theta, out=self._affine)
            travel, lead_speed_k = self.lead_prediction(0.0, lead_speed, lead_accel)
            self._q += self._q_gap @ travel - self._q_speed @ lead_speed_k
        # v_min <= v_free + Gamma_v U <= v_max, each bound relaxed to what the inputs can
        # reach (so the program is always feasible).
        np.minimum(self._v_min_free, self._reach_hi, out=self._l_speed)
        np.maximum(self._v_max_free, self._reach_lo, out=self._u_speed)

    def build(
        self, gap: float, speed: float, accel: float, lead_speed: float, lead_accel: float
    ) -> QPData:
        """Fill q, l, u for the observation (SI units) and return the program."""
        self._fill(gap, speed, accel, lead_speed, lead_accel)
        return QPData(self._P, self._q, self._A, self._l, self._u)

    def solve(
        self, gap: float, speed: float, accel: float, lead_speed: float, lead_accel: float
    ) -> MPCResult:
        """Solve one step; never raises on a solver failure (``ok`` is False then).

        A non-finite observation is refused (``ok`` False) before it reaches the
        solver, whose warm start it would spoil.
        """
        # The sum is finite exactly when every term is (short of overflow at 1e308).
        if not math.isfinite(gap + speed + accel + lead_speed + lead_accel):
            return MPCResult(False, math.nan, math.nan, "non-finite observation", 0, 0.0)
        a_v, a_a, b_v = self._v1
        work = self._work
        if work is not None:  # the compiled solver
            t0 = _clock()
            if lead_speed >= 0.0:  # v_1 = a_v speed + a_a accel + b_v u0, by the kernel
                rounds, u0, v_1 = self._step(work, gap, speed, accel, lead_speed, lead_accel)
            else:  # lead_prediction's clipping: the numpy fill, then the compiled solve
                self._fill(gap, speed, accel, lead_speed, lead_accel)
                rounds, u0 = self._solve_filled(work)
                v_1 = a_v * speed + a_a * accel + b_v * u0
            if rounds > 0:
                return _RESULT((True, v_1, u0, COMPILED_STATUS, rounds, _clock() - t0, False))
            # Not certified: DAQP on the same buffers; its multipliers' signs give the
            # working set of the next step.
            self.fallbacks += 1
            ok, u0, status, iterations, solve_time, retried = self.solver.solve(
                self._q, self._l, self._u, speed <= 0.0
            )
            assert isinstance(self.solver, DAQPSolver)
            self._sides[:] = np.sign(self.solver.multipliers) if ok else 0.0
            return MPCResult(
                ok, a_v * speed + a_a * accel + b_v * u0, u0, status, iterations,
                solve_time, retried,
            )  # fmt: skip
        self._fill(gap, speed, accel, lead_speed, lead_accel)
        ok, u0, status, iterations, solve_time, retried = self.solver.solve(
            self._q, self._l, self._u, speed <= 0.0
        )
        return MPCResult(
            ok, a_v * speed + a_a * accel + b_v * u0, u0, status, iterations, solve_time, retried
        )
