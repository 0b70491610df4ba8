"""The MPC Controller's condensed QP (eq. 7-9), its DAQP and OSQP solutions, failures.

OSQP is the reference DAQP is compared to: OSQP at tolerance 1e-9 (``TIGHT``) on random
programs and on the closed-loop sequence of a Hybrid drive that stands in a queue, and
OSQP at its default tolerance on the same sequence.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import assume, example, given
from hypothesis import strategies as st

from safeacc import Config, ConfigError, HybridController, MPCController, Observation, simulate
from safeacc.control.interface import MPCResult
from safeacc.control.mpc import MPC, QPData
from safeacc.control.qp_solvers import DAQPSolver, OSQPSolver, full_hessian
from safeacc.core.config import config_from_dict
from safeacc.sim.scenarios import sinusoid, sudden_brake

CONFIG = Config()
N = CONFIG.mpc.horizon
SOLVERS = ("daqp", "osqp")
OSQP = CONFIG.replace(mpc={"solver": "osqp"})
TIGHT = CONFIG.replace(mpc={"solver": "osqp", "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 100000})
"""OSQP at tolerance 1e-9: the reference for DAQP."""
DAQP_VS_TIGHT_OSQP = 1e-6
"""|u0 DAQP - u0 OSQP at 1e-9| bound [m/s^2] (measured: 1.3e-7 at most over 20,800 random
programs, 1.1e-8 on the 675 steps of the closed-loop queue drive below)."""
DAQP_VS_OSQP = 1e-3
"""|u0 DAQP - u0 OSQP at its default 1e-6| bound [m/s^2] (measured: 2.4e-4 at most over
20,800 random programs, 8.3e-5 on the queue drive, 1.3e-4 on the benchmark's closed-loop
drives): OSQP's own error."""


def _with_solver(solver: str, **mpc: object) -> Config:
    return CONFIG.replace(mpc={"solver": solver, **mpc})


OBSERVATIONS = st.tuples(
    st.floats(0.5, 80.0),  # gap [m]
    st.floats(0.0, 32.0),  # ego speed [m/s]
    st.floats(-6.0, 3.0),  # ego acceleration [m/s^2]
    st.floats(0.0, 32.0),  # lead speed [m/s]
    st.floats(-12.0, 3.0),  # lead acceleration [m/s^2]
)


def _discretisation(tau: float, period: float) -> tuple[np.ndarray, np.ndarray]:
    """A_d, B_d by the matrix exponential (independent of safeacc.core.model)."""
    m = np.zeros((4, 4))
    m[:3, :3] = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau]]
    m[2, 3] = 1.0 / tau
    e = scipy.linalg.expm(m * period)
    return e[:3, :3], e[:3, 3]


def _lead(gap: float, speed: float, accel: float, t: float) -> tuple[float, float]:
    """Lead position (from the ego) and speed at t: constant acceleration until it stops."""
    if accel < 0.0 and t > speed / -accel:
        t = speed / -accel
        return gap + speed * t + 0.5 * accel * t * t, 0.0
    return gap + speed * t + 0.5 * accel * t * t, max(speed + accel * t, 0.0)


def _rollout(obs: tuple[float, ...], u: np.ndarray, config: Config = CONFIG) -> np.ndarray:
    a_d, b_d = _discretisation(config.vehicle.actuator_lag, config.control.period)
    x = np.array([0.0, obs[1], obs[2]])
    xs = []
    for uk in u:
        x = a_d @ x + b_d * uk
        xs.append(x)
    return np.array(xs)


def _direct_cost(obs: tuple[float, ...], u: np.ndarray, config: Config = CONFIG) -> float:
    """The un-condensed cost of eq. 7-8, assembled term by term."""
    gap, _, _, lead_speed, lead_accel = obs
    m = config.mpc
    q_d, q_v, q_a = m.weights
    cost = 0.0
    for k, x in enumerate(_rollout(obs, u, config), start=1):
        lead_pos, lead_v = _lead(gap, lead_speed, lead_accel, k * config.control.period)
        cost += q_d * (lead_pos - x[0] - m.gap_target) ** 2
        cost += q_v * (x[1] - lead_v) ** 2 + q_a * x[2] ** 2
        cost += m.input_weight * u[k - 1] ** 2
    return cost


def _full_p(data: QPData) -> np.ndarray:
    upper = data.P.toarray()
    assert np.allclose(np.tril(upper, -1), 0.0)  # OSQP takes the upper triangle
    return upper + upper.T - np.diag(np.diag(upper))


def _qp_cost(data: QPData, u: np.ndarray) -> float:
    return float(0.5 * u @ _full_p(data) @ u + data.q @ u)


BUILD_OBSERVATIONS = st.tuples(
    st.floats(0.5, 80.0),
    st.floats(0.0, 32.0),
    st.floats(-6.0, 3.0),
    st.floats(-2.0, 32.0),  # a negative lead speed: measurement noise at standstill
    st.floats(-12.0, 3.0),
)


@given(obs=BUILD_OBSERVATIONS, seed=st.integers(0, 2**32 - 1))
@example(obs=(1.0, 0.0, 0.0, 1.0, -5e-324), seed=0)  # t_stop = inf
@example(obs=(10.0, 5.0, 0.0, 4.0, -10.0), seed=0)  # the lead stops at t_4 exactly
@example(obs=(10.0, 0.0, 0.0, -1.0, -2.0), seed=0)  # a negative lead speed, braking
def test_condensed_cost_equals_direct_cost(obs: tuple[float, ...], seed: int) -> None:
    mpc = MPC(CONFIG)
    data = mpc.build(*obs)
    rng = np.random.default_rng(seed)
    u0 = np.zeros(N)
    with np.errstate(over="ignore"):
        j0 = _direct_cost(obs, u0)
    # A negative lead speed with a tiny deceleration predicts a stop far ahead
    # (lead_prediction: 0.5 v^2 / |a|), whose square overflows this oracle.
    assume(math.isfinite(j0))
    for _ in range(3):
        u = rng.uniform(-6.0, 3.0, N)
        lhs = _direct_cost(obs, u) - j0  # the constant term cancels
        rhs = _qp_cost(data, u)
        # Terms are up to ~400 * 30^2 * N ~ 4e6; rounding is ~1e-16 of that per term.
        scale = 1.0 + abs(j0) + abs(_direct_cost(obs, u))
        assert lhs == pytest.approx(rhs, abs=1e-9 * scale)


@given(obs=BUILD_OBSERVATIONS, seed=st.integers(0, 2**32 - 1))
def test_constraints_are_the_input_and_speed_bounds(obs: tuple[float, ...], seed: int) -> None:
    mpc = MPC(CONFIG)
    data = mpc.build(*obs)
    a = data.A.toarray()
    assert a.shape == (2 * N, N)
    np.testing.assert_array_equal(a[:N], np.eye(N))
    np.testing.assert_array_equal(data.lower[:N], CONFIG.mpc.min_accel)
    np.testing.assert_array_equal(data.upper[:N], CONFIG.mpc.max_accel)
    u = np.random.default_rng(seed).uniform(-6.0, 3.0, N)
    speeds = _rollout(obs, u)[:, 1]
    free = _rollout(obs, np.zeros(N))[:, 1]
    np.testing.assert_allclose(a[N:] @ u + free, speeds, rtol=1e-12, atol=1e-10)
    # Speed bounds: v_min <= v_k <= v_max, each relaxed only if no admissible input meets it.
    reach_hi = _rollout(obs, np.full(N, CONFIG.mpc.max_accel))[:, 1] - free
    reach_lo = _rollout(obs, np.full(N, CONFIG.mpc.min_accel))[:, 1] - free
    lo_expected = np.minimum(CONFIG.mpc.min_speed - free, reach_hi)
    hi_expected = np.maximum(CONFIG.mpc.max_speed - free, reach_lo)
    np.testing.assert_allclose(data.lower[N:], lo_expected, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(data.upper[N:], hi_expected, rtol=1e-12, atol=1e-10)


def test_lead_prediction_stops_and_stays() -> None:
    mpc = MPC(CONFIG)
    pos, speed = mpc.lead_prediction(10.0, 2.0, -4.0)  # stops after 0.5 s
    for k in range(N):
        exp_pos, exp_v = _lead(10.0, 2.0, -4.0, (k + 1) * 0.1)
        assert pos[k] == pytest.approx(exp_pos) and speed[k] == pytest.approx(exp_v)
    assert np.all(speed[4:] == 0.0) and np.all(pos[4:] == pytest.approx(10.5))
    pos, speed = mpc.lead_prediction(5.0, 10.0, 1.0)
    assert speed[-1] == pytest.approx(11.0) and pos[-1] == pytest.approx(5.0 + 10.0 + 0.5)


@pytest.mark.parametrize("gap", [1.0, 5.0, 10.0, 19.0])
def test_mpc_solves_at_standstill_behind_a_stopped_lead(gap: float) -> None:
    """Stopped in a queue, closer than d_c: the optimum is U = 0 (cvxopt finds it).
    OSQP's adaptive rho stalls here (dual residual near 0.25 at the iteration limit);
    the fixed-rho retry solves it.  DAQP solves it directly."""
    res = MPC(OSQP).solve(gap, 0.0, 0.0, 0.0, 0.0)
    assert res.ok, f"gap {gap}: {res.status} after {res.iterations} iterations"
    assert res.retried and abs(res.u0) < 1e-4
    res = MPC(CONFIG).solve(gap, 0.0, 0.0, 0.0, 0.0)
    assert res.ok and res.status == "solved" and not res.retried
    assert abs(res.u0) < 1e-9 and res.iterations < 100


def test_retry_only_runs_when_the_first_solver_fails() -> None:
    res = MPC(OSQP).solve(30.0, 5.0, 0.0, 10.0, 0.0)
    assert res.ok and not res.retried and res.status == "solved"


def test_cvxopt_solves_standstill_behind_a_stopped_lead() -> None:
    for gap in (1.0, 10.0, 19.0):
        obs = (gap, 0.0, 0.0, 0.0, 0.0)
        u0 = _cvxopt_first_input(MPC(CONFIG).build(*obs))
        assert u0 is not None and abs(u0) < 1e-6


@pytest.mark.parametrize("solver", SOLVERS)
@given(obs=OBSERVATIONS)
def test_mpc_solves_every_observation(solver: str, obs: tuple[float, ...]) -> None:
    """The program is always feasible (relaxed speed bounds) and both solvers solve it."""
    res = MPC(_with_solver(solver)).solve(*obs)
    assert res.ok, f"{obs}: {res.status} after {res.iterations} iterations"


@pytest.mark.parametrize("solver", SOLVERS)
@given(obs=OBSERVATIONS)
def test_v_mpc_is_the_one_step_prediction(solver: str, obs: tuple[float, ...]) -> None:
    res = MPC(_with_solver(solver)).solve(*obs)
    assume(res.ok)  # solver failures: test_mpc_solves_every_observation
    x1 = _rollout(obs, np.array([res.u0]))[0]
    assert res.v_mpc == pytest.approx(x1[1], rel=1e-12, abs=1e-12)
    # The plan respects the input bounds (to OSQP's tolerance).
    assert CONFIG.mpc.min_accel - 1e-4 <= res.u0 <= CONFIG.mpc.max_accel + 1e-4


def _cvxopt_first_input(data: QPData) -> float | None:
    """cvxopt's u0 at tolerance 1e-10, None when it does not report "optimal"."""
    cvxopt = pytest.importorskip("cvxopt", reason="cvxopt (the bench extra) is not installed")
    from cvxopt import solvers

    a = data.A.toarray()
    g = np.vstack([a, -a])
    h = np.concatenate([data.upper, -data.lower])
    sol = solvers.qp(
        cvxopt.matrix(_full_p(data)),
        cvxopt.matrix(data.q.copy()),
        cvxopt.matrix(g),
        cvxopt.matrix(h),
        options={"show_progress": False, "abstol": 1e-10, "reltol": 1e-10, "feastol": 1e-10},
    )
    return float(sol["x"][0]) if sol["status"] == "optimal" else None


@pytest.mark.parametrize(("solver", "tol"), [("daqp", 1e-5), ("osqp", 1e-3)])
@given(obs=OBSERVATIONS)
@example(obs=(1.875, 0.0, 0.0, 1.90625, 0.0))
def test_solver_matches_cvxopt(solver: str, tol: float, obs: tuple[float, ...]) -> None:
    """Within cvxopt's own error: at (1.875, 0, 0, 1.90625, 0) its u0 at tolerance 1e-10
    is 2.6e-6 off DAQP's and OSQP's at 1e-10, which agree to 1e-14."""
    mpc = MPC(_with_solver(solver))
    res = mpc.solve(*obs)
    assume(res.ok)  # solver failures: test_mpc_solves_every_observation
    ref = _cvxopt_first_input(mpc.build(*obs))
    assume(ref is not None)  # cvxopt's own failures at tolerance 1e-10 ("unknown")
    assert abs(res.u0 - ref) <= tol


@pytest.mark.parametrize("solver", SOLVERS)
def test_solver_matches_cvxopt_on_interior_solutions(solver: str) -> None:
    """Near the gap target the optimum is inside the bounds: the cost decides, not a bound."""
    mpc = MPC(_with_solver(solver))
    interior = 0
    cases = [(20.5, 10.0, 0.0), (20.05, 10.0, 0.0), (19.8, 10.1, 0.0), (20.0, 10.0, 0.5)]
    for gap, v, a in cases:
        obs = (gap, v, a, 10.0, 0.0)
        res = mpc.solve(*obs)
        assert res.ok
        ref = _cvxopt_first_input(mpc.build(*obs))
        assert ref is not None and abs(res.u0 - ref) <= 1e-3
        interior += -5.9 < ref < 2.9
    assert interior >= 3


# ------------------------------------------------------------- DAQP against OSQP


@given(obs=OBSERVATIONS)
@example(obs=(1.0, 0.0, 0.0, 1.0, -5e-324))
def test_daqp_matches_tight_osqp(obs: tuple[float, ...]) -> None:
    """Random programs, each on fresh solvers: DAQP's u0 within 1e-6 of OSQP at 1e-9."""
    daqp_res, osqp_res = MPC(CONFIG).solve(*obs), MPC(TIGHT).solve(*obs)
    assert daqp_res.ok and osqp_res.ok
    assert abs(daqp_res.u0 - osqp_res.u0) <= DAQP_VS_TIGHT_OSQP
    assert abs(daqp_res.v_mpc - osqp_res.v_mpc) <= DAQP_VS_TIGHT_OSQP


def test_daqp_matches_tight_osqp_on_a_random_sequence() -> None:
    """One warm-started DAQP (and OSQP) through 300 random programs, seeded."""
    rng = np.random.default_rng(20240611)
    low, high = np.array([0.5, 0.0, -6.0, 0.0, -12.0]), np.array([80.0, 32.0, 3.0, 32.0, 3.0])
    daqp_mpc, osqp_mpc = MPC(CONFIG), MPC(TIGHT)
    worst = 0.0
    for obs in rng.uniform(low, high, (300, 5)):
        a, b = daqp_mpc.solve(*obs), osqp_mpc.solve(*obs)
        assert a.ok and b.ok, (obs, a.status, b.status)
        worst = max(worst, abs(a.u0 - b.u0))
    assert worst <= DAQP_VS_TIGHT_OSQP


IDEALISED = {
    "latency": 0.0,
    "gap_error": 0.0,
    "ego_speed_error": 0.0,
    "ego_accel_error": 0.0,
    "lead_speed_error": 0.0,
    "actuator_lag_min": 0.3,
    "actuator_lag_max": 0.3,
}
"""The paper's idealisation (examples/paper.toml's [uncertainty])."""


@pytest.fixture(scope="module")
def queue_drive() -> list[tuple[float, ...]]:
    """The MPC observations of a closed-loop Hybrid drive behind a lead that brakes at
    12 m/s^2 to a stop: the ego ends standing in the queue (the programs OSQP stalls on)."""
    ideal = CONFIG.replace(uncertainty=IDEALISED)  # stops exactly behind the lead
    ctrl = HybridController(ideal)
    seen: list[tuple[float, ...]] = []
    solve = ctrl.mpc.solve

    def recording(obs: Observation) -> MPCResult:
        seen.append((obs.gap, obs.ego_speed, obs.ego_accel, obs.lead_speed, obs.lead_accel))
        return solve(obs)

    ctrl.mpc.solve = recording  # type: ignore[method-assign]
    simulate(ctrl, sudden_brake(12.0, 30.0, 12.0), ideal)
    return seen


def test_daqp_matches_osqp_on_the_closed_loop_sequence(
    queue_drive: list[tuple[float, ...]],
) -> None:
    """Replayed in order (warm starts as in the drive): DAQP within 1e-6 of OSQP at 1e-9
    and within OSQP's own error of OSQP at its default tolerance; it solves every queue
    program, including those on which OSQP's first solver stalled."""
    daqp_mpc, tight, default = MPC(CONFIG), MPC(TIGHT), MPC(OSQP)
    queue_programs = stalled = 0
    for obs in queue_drive:
        a, b, c = daqp_mpc.solve(*obs), tight.solve(*obs), default.solve(*obs)
        assert a.ok and b.ok and c.ok, (obs, a.status, b.status, c.status)
        assert abs(a.u0 - b.u0) <= DAQP_VS_TIGHT_OSQP, obs
        assert abs(a.u0 - c.u0) <= DAQP_VS_OSQP, obs
        queue_programs += obs[1] == 0.0 and obs[3] == 0.0
        stalled += c.retried
    assert queue_programs > 10 and stalled > 0


def test_daqp_warm_start_changes_the_work_not_the_answer(
    queue_drive: list[tuple[float, ...]],
) -> None:
    """The warm-started solver (the previous working set) against a fresh one per step."""
    warm = MPC(CONFIG)
    warm_iterations = cold_iterations = 0
    for obs in queue_drive:
        a, b = warm.solve(*obs), MPC(CONFIG).solve(*obs)
        assert a.ok and b.ok
        assert abs(a.u0 - b.u0) <= 1e-9, obs
        warm_iterations += a.iterations
        cold_iterations += b.iterations
    assert warm_iterations < cold_iterations / 2


def test_daqp_solver_takes_the_program_shape_it_is_built_for() -> None:
    data = MPC(CONFIG).build(30.0, 5.0, 0.0, 10.0, 0.0)
    wrong_a = data.A[N:]  # only the speed rows: no input bounds first
    with pytest.raises(ValueError, match=r"A = \[I; G\]"):
        DAQPSolver(data.P, data.q, wrong_a, data.lower[N:], data.upper[N:], CONFIG.mpc)
    np.testing.assert_array_equal(full_hessian(data.P), _full_p(data))


# ---------------------------------------------------------------------- failures


def test_daqp_reports_refused_bounds_and_non_finite_solutions() -> None:
    """Failures inside the solver wrapper are reported, never raised."""
    mpc = MPC(CONFIG)
    data = mpc.build(30.0, 5.0, 0.0, 10.0, 0.0)
    lower, upper = data.lower.copy(), data.upper.copy()
    lower[N], upper[N] = 1.0, 0.0  # an empty interval
    out = mpc.solver.solve(data.q, lower, upper, False)
    assert not out.ok and math.isnan(out.u0) and out.status.startswith("update refused")
    q = data.q.copy()
    q[0] = math.nan
    out = mpc.solver.solve(q, data.lower, data.upper, False)
    assert not out.ok and math.isnan(out.u0) and "non-finite" in out.status
    assert mpc.solve(30.0, 5.0, 0.0, 10.0, 0.0).ok  # and the next step solves


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("field", range(5))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_observation_is_refused(solver: str, field: int, bad: float) -> None:
    mpc, twin = MPC(_with_solver(solver)), MPC(_with_solver(solver))
    obs = [30.0, 5.0, 0.0, 10.0, 0.0]
    mpc.solve(*obs)
    twin.solve(*obs)
    bad_obs = list(obs)
    bad_obs[field] = bad
    res = mpc.solve(*bad_obs)
    assert not res.ok and res.status == "non-finite observation" and res.iterations == 0
    assert math.isnan(res.u0) and math.isnan(res.v_mpc)
    # The solver's state (its warm start) is untouched: the next step is the twin's.
    assert mpc.solve(*obs).u0 == twin.solve(*obs).u0


@pytest.mark.parametrize("solver", SOLVERS)
def test_solver_failure_is_reported_not_raised(solver: str) -> None:
    config = _with_solver(solver, max_iter=1)
    res = MPC(config).solve(15.0, 5.0, 0.5, 8.0, 0.0)
    assert not res.ok
    assert "maximum iterations" in res.status
    if solver == "osqp":
        assert res.retried and res.iterations == 2  # one iteration by each solver
    else:
        assert not res.retried and res.iterations <= 1
    assert math.isnan(res.u0) and math.isnan(res.v_mpc)

    obs = Observation(15.0, 5.0, 0.5, 8.0, 0.0)
    cmd = MPCController(config).step(obs)
    assert cmd.solver_ok is False
    assert math.isfinite(cmd.accel_request) and math.isfinite(cmd.target_speed)
    assert cmd.accel_request == config.mpc.min_accel  # no previous plan: largest braking
    assert "maximum iterations" in cmd.diagnostics["solver_status"]

    hyb = HybridController(config).step(obs)
    assert hyb.solver_ok is False
    assert hyb.mode != "mpc"  # the Switch falls back on the Safe Controller
    assert hyb.target_speed <= hyb.v_max


def _cut_iteration_limit(mpc: MPC) -> None:
    """Make the next solves fail: the iteration limit cut to 1 in place."""
    solver = mpc.solver
    if isinstance(solver, DAQPSolver):
        solver.model.settings = {"iter_limit": 1}
    else:
        assert isinstance(solver, OSQPSolver)
        solver.first.update_settings(max_iter=1)
        solver.retry.update_settings(max_iter=1)


@pytest.mark.parametrize("solver", SOLVERS)
def test_mpc_fallback_keeps_the_last_good_input(solver: str) -> None:
    good = MPCController(_with_solver(solver))
    obs = Observation(30.0, 5.0, 0.0, 10.0, 0.0)
    first = good.step(obs)
    assert first.solver_ok
    _cut_iteration_limit(good.mpc)
    again = good.step(Observation(30.5, 5.3, 1.0, 10.0, -8.0))
    assert not again.solver_ok
    assert again.accel_request == first.accel_request


@pytest.mark.parametrize("solver", SOLVERS)
def test_closed_loop_with_a_failing_solver_is_still_safe(solver: str) -> None:
    config = _with_solver(solver, max_iter=1)
    trace = simulate("hybrid", sudden_brake(12.0, 30.0, 12.0), config)
    m = trace.metrics()
    assert not trace.collided
    commanded = int((trace.mode != "").sum())
    assert m["solver_failures"] == commanded > 0
    assert m["time_share"]["mpc"] == 0.0


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("controller", ["mpc", "hybrid"])
def test_runs_are_deterministic(controller: str, solver: str) -> None:
    scenario = sudden_brake(9.0, 20.0, 8.0)
    config = _with_solver(solver)
    a, b = simulate(controller, scenario, config), simulate(controller, scenario, config)
    for col in a.COLUMNS:
        x, y = getattr(a, col), getattr(b, col)
        if x.dtype.kind == "f":
            np.testing.assert_array_equal(x, y)  # nan == nan here, bit for bit otherwise
        else:
            assert (x == y).all()
    assert a.collided == b.collided and a.collision_time == b.collision_time


def test_reused_controller_is_reset_between_runs() -> None:
    ctrl = HybridController(CONFIG)
    scenario = sinusoid(6.0, 10.0, duration=20.0)
    first = simulate(ctrl, scenario)
    simulate(ctrl, sudden_brake(12.0, 30.0, 12.0))
    again = simulate(ctrl, scenario)
    np.testing.assert_array_equal(first.accel_request, again.accel_request)


def test_retry_goes_first_while_standing_in_a_queue() -> None:
    """Only the first queue step pays for the stalled first solver; the next ones start
    with the retry, and the first solver is back first once the ego moves."""
    mpc = MPC(OSQP)
    first = mpc.solve(5.0, 0.0, 0.0, 0.0, 0.0)
    assert first.retried and first.iterations > CONFIG.mpc.max_iter
    again = mpc.solve(5.0, 0.0, 0.0, 0.0, 0.0)
    assert again.ok and again.retried and again.iterations < CONFIG.mpc.max_iter
    moving = mpc.solve(30.0, 5.0, 0.0, 10.0, 0.0)
    assert moving.ok and not moving.retried


# ------------------------------------------------------------------ mpc.solver


def test_solver_key_chooses_the_solver() -> None:
    assert CONFIG.mpc.solver == "daqp"
    assert isinstance(MPC(CONFIG).solver, DAQPSolver)
    assert isinstance(MPC(OSQP).solver, OSQPSolver)
    loaded = config_from_dict({"mpc": {"solver": "osqp"}})
    assert loaded.mpc.solver == "osqp"


@pytest.mark.parametrize("bad", ["cvxopt", "DAQP", "", 1, None])
def test_unknown_solver_is_refused_naming_the_key(bad: object) -> None:
    with pytest.raises(ConfigError, match=r"must be one of daqp, osqp") as err:
        config_from_dict({"mpc": {"solver": bad}})
    assert err.value.key == "mpc.solver"
    with pytest.raises(ConfigError) as err:
        CONFIG.replace(mpc={"solver": bad})
    assert err.value.key == "mpc.solver"
