"""Metrics on hand-built traces: every value computed by hand from the paper's definitions.

safeacc.sim.metrics implements section 2.3: M_p = int v_e dt / int v_a dt, M_o = (1/t_sim)
int 1/d dt, M_c = ((1/t_sim) int (a - a_bar)^2 dt)^-1, trapezoidal over the sample
times.  The hand traces are piecewise linear where an integral is checked, so the
trapezoid is exact and the expected values do not depend on the quadrature; where it is
not (1/d, (a - a_bar)^2), the expected value is the trapezoid sum written out by hand.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from safeacc import Config, Trace, simulate
from safeacc.sim import jsonout
from safeacc.sim.scenarios import sinusoid, sudden_brake


def _trace(
    t: list[float],
    gap: list[float],
    speed: list[float],
    accel: list[float],
    lead: list[float],
    v_max: list[float] | None = None,
    mode: list[str] | None = None,
    emergency: list[bool] | None = None,
    solver_ok: list[bool] | None = None,
    v_safe: list[float] | None = None,
    collided: bool = False,
    collision_time: float | None = None,
) -> Trace:
    n = len(t)
    nan = np.full(n, math.nan)
    mode = mode if mode is not None else ["mpc"] * (n - 1) + [""]
    cols = (gap, speed, accel, lead)
    assert all(len(x) == n for x in cols)
    return Trace(
        controller="hand",
        scenario=sinusoid(6.0, 10.0),
        config=Config(),
        t=np.array(t),
        gap=np.array(gap),
        ego_speed=np.array(speed),
        ego_accel=np.array(accel),
        lead_speed=np.array(lead),
        target_speed=nan.copy(),
        accel_request=nan.copy(),
        v_max=np.array(v_max) if v_max is not None else nan.copy(),
        v_safe=np.array(v_safe) if v_safe is not None else nan.copy(),
        v_mpc=nan.copy(),
        mode=np.array(mode, dtype=str),
        emergency=np.array(emergency if emergency is not None else [False] * n),
        solver_ok=np.array(solver_ok if solver_ok is not None else [True] * n),
        collided=collided,
        collision_time=collision_time,
    )


def _hand() -> Trace:
    # 3 periods of 0.1 s, 4 rows; the last row has no command.
    return _trace(
        t=[0.0, 0.1, 0.2, 0.3],
        gap=[5.0, 9.0, 7.0, 5.0],
        speed=[0.0, 3.0, 3.0, 0.0],
        accel=[0.0, 1.0, 1.0, 2.0],
        lead=[1.0, 1.0, 2.0, 0.0],
        v_max=[5.0, 2.0, 4.0, math.nan],
        v_safe=[6.0, 1.0, 4.0, math.nan],
        mode=["mpc", "safe", "mpc", ""],
        emergency=[False, True, False, False],
        solver_ok=[True, False, False, True],
    )


def test_performance_is_the_ratio_of_the_integrals() -> None:
    """int v_e dt = 0.6 m (speed 0, 3, 3, 0); int v_a dt = 0.1 (1 + 1.5 + 1) = 0.35 m."""
    m = _hand().metrics()
    assert m["performance"] == pytest.approx(0.6 / 0.35, rel=1e-12)
    assert m["lead_distance"] == pytest.approx(0.35, rel=1e-12)


def test_occupancy_is_the_time_mean_of_one_over_the_gap() -> None:
    """gap 5, 9, 7, 5: trapezoid of 1/d = 0.05 (1/5 + 2/9 + 2/7 + 1/5), over t_sim = 0.3 s."""
    expected = 0.05 * (1 / 5 + 2 / 9 + 2 / 7 + 1 / 5) / 0.3
    assert _hand().metrics()["occupancy"] == pytest.approx(expected, rel=1e-12)


def test_comfort_is_the_reciprocal_of_the_acceleration_variance() -> None:
    """a = 0, 1, 1, 2: int a dt = 0.05 (0 + 2 + 2 + 2) = 0.3, a_bar = 1 m/s^2;
    (a - 1)^2 = 1, 0, 0, 1: int = 0.05 (1 + 0 + 0 + 1) = 0.1, variance 1/3, M_c = 3."""
    m = _hand().metrics()
    assert m["accel_variance"] == pytest.approx(1.0 / 3.0, rel=1e-12)
    assert m["comfort"] == pytest.approx(3.0, rel=1e-12)


def test_comfort_of_a_constant_acceleration_is_infinite_and_strict_json_null() -> None:
    n = 5
    tr = _trace(
        t=[0.1 * k for k in range(n)],
        gap=[20.0] * n,
        speed=[7.0] * n,
        accel=[0.0] * n,
        lead=[7.0] * n,
        v_max=[30.0] * (n - 1) + [math.nan],
        mode=["vmax"] * (n - 1) + [""],
    )
    m = tr.metrics()
    assert m["performance"] == 1.0 and m["occupancy"] == pytest.approx(1 / 20, rel=1e-12)
    assert m["accel_variance"] == 0.0 and m["comfort"] == math.inf
    assert m["mean_speed"] == 7.0 and m["mean_gap"] == 20.0 and m["mean_abs_jerk"] == 0.0
    assert m["min_ttc"] == math.inf  # never closing
    assert m["time_share"] == {"mpc": 0.0, "safe": 0.0, "vmax": 1.0}
    assert m["max_speed_over_vmax"] == -23.0
    back = json.loads(jsonout.dumps(m))
    assert back["comfort"] is None and back["accel_variance"] == 0.0


def test_performance_of_a_lead_that_never_moves_is_nan() -> None:
    tr = _trace(t=[0.0, 0.1], gap=[10.0, 10.0], speed=[0.0, 0.0], accel=[0.0, 0.0], lead=[0.0, 0.0])
    assert math.isnan(tr.metrics()["performance"])


def test_performance_identity_on_a_hand_trace() -> None:
    """M_p = 1 - (d(t_sim) - d(0)) / int v_a dt when the gap is consistent with the speeds.

    Piecewise-linear speeds (the trapezoid is exact): v_e = 0, 2, 4, 4; v_a = 3, 3, 3, 3;
    d_k = d_0 + int (v_a - v_e) dt = 10, 10.2, 10.2, 10.1.
    """
    tr = _trace(
        t=[0.0, 0.1, 0.2, 0.3],
        gap=[10.0, 10.2, 10.2, 10.1],
        speed=[0.0, 2.0, 4.0, 4.0],
        accel=[20.0, 20.0, 0.0, 0.0],
        lead=[3.0, 3.0, 3.0, 3.0],
    )
    m = tr.metrics()
    assert m["final_gap"] == 10.1
    assert m["performance"] == pytest.approx(1.0 - (10.1 - 10.0) / 0.9, rel=1e-12)
    assert m["performance"] == pytest.approx(1.0 - (m["final_gap"] - 10.0) / m["lead_distance"])


@pytest.mark.parametrize("controller", ["mpc", "safe", "hybrid"])
def test_performance_identity_on_a_simulated_run(controller: str) -> None:
    """On a real closed-loop run M_p = 1 - (d(t_sim) - d(0)) / int v_a dt up to the
    trapezoid's error on the speed integrals (the plant's position is exact)."""
    sc = sinusoid(9.0, 20.0, duration=40.0)
    m = simulate(controller, sc).metrics()
    identity = 1.0 - (m["final_gap"] - sc.initial_gap) / m["lead_distance"]
    assert m["performance"] == pytest.approx(identity, abs=2e-4)
    # and against the exact distance the lead travelled (the scenario's position)
    exact = sc.lead(m["duration"])[0]
    assert m["lead_distance"] == pytest.approx(exact, rel=1e-4)


# _trace called as in the tests above, alike in shape only: other hand values and checks.
def test_collision_makes_occupancy_nan_not_infinite() -> None:
    """A collision ends the trace at the contact (gap 0 at t = 0.25 s): 1/d diverges, so
    M_o is NaN (null in JSON); M_p and M_c are over the true duration 0.25 s."""
    tr = _trace(
        t=[0.0, 0.1, 0.2, 0.25],
        gap=[3.0, 2.0, 1.0, 0.0],
        speed=[10.0, 10.0, 10.0, 10.0],
        accel=[0.0, 1.0, 1.0, 2.0],
        lead=[0.0, 0.0, 0.0, 0.0],
        collided=True,
        collision_time=0.25,
    )
    m = tr.metrics()
    assert m["collided"] is True and m["collision_time"] == 0.25
    assert math.isnan(m["occupancy"]) and json.loads(jsonout.dumps(m))["occupancy"] is None
    assert m["min_gap"] == 0.0 and m["duration"] == pytest.approx(0.25)
    assert math.isnan(m["performance"])  # the lead is stopped: int v_a dt = 0
    # |da| = 1, 0, 1 over 0.25 s: the supplementary mean |jerk| is 8 m/s^3
    assert m["mean_abs_jerk"] == pytest.approx(8.0, rel=1e-12)
    # a = 0, 1, 1, 2 over steps 0.1, 0.1, 0.05: int a = 0.05 + 0.1 + 0.075 = 0.225
    mean = 0.225 / 0.25
    var = (0.05 * (mean**2 + (1 - mean) ** 2) + 0.05 * 2 * (1 - mean) ** 2
           + 0.025 * ((1 - mean) ** 2 + (2 - mean) ** 2)) / 0.25  # fmt: skip
    assert m["accel_variance"] == pytest.approx(var, rel=1e-12)


def test_a_simulated_collision_has_nan_occupancy() -> None:
    tr = simulate("mpc", sudden_brake(12.0, 30.0, 12.0))
    m = tr.metrics()
    assert m["collided"] and math.isnan(m["occupancy"])
    assert math.isfinite(m["performance"]) and math.isfinite(m["comfort"])


def test_supplementary_metrics_by_hand() -> None:
    """The earlier definitions keep their own names: mean speed (0.6 m / 0.3 s = 2 m/s),
    mean gap (int d = 0.05 (5 + 18 + 14 + 5) = 2.1 m s: 7 m), mean |jerk| (2 / 0.3)."""
    m = _hand().metrics()
    assert m["mean_speed"] == pytest.approx(2.0, rel=1e-12)
    assert m["mean_gap"] == pytest.approx(7.0, rel=1e-12)
    assert m["mean_abs_jerk"] == pytest.approx(2.0 / 0.3, rel=1e-12)
    # |a| = a here: int = 0.05 (0 + 2 + 2 + 2) = 0.3 over 0.3 s
    assert m["mean_abs_accel"] == pytest.approx(1.0, rel=1e-12)


def test_safety_metrics_and_shares_by_hand() -> None:
    m = _hand().metrics()
    assert m["min_gap"] == 5.0
    # closing speed v_e - v_a = [-1, 2, 1, 0]: TTC = [inf, 9/2, 7/1, inf]
    assert m["min_ttc"] == 4.5
    assert m["max_speed_over_vmax"] == 1.0  # 3 - 2 in the second row
    # against the paper's v_max = sqrt(2 b d) (section 3.1), b = safe.emergency_brake
    b = Config().safe.emergency_brake
    ideal = np.array([0.0, 3.0, 3.0, 0.0]) - np.sqrt(2.0 * b * np.array([5.0, 9.0, 7.0, 5.0]))
    assert m["max_speed_over_ideal_vmax"] == pytest.approx(ideal.max(), rel=1e-12)
    assert m["time_share"] == {"mpc": 2 / 3, "safe": 1 / 3, "vmax": 0.0}
    assert m["vsafe_above_vmax_share"] == pytest.approx(1 / 3)  # 6 > 5 only
    assert m["emergency_share"] == pytest.approx(1 / 3)
    assert m["solver_failures"] == 2
    assert m["collided"] is False and m["collision_time"] is None
    assert m["duration"] == pytest.approx(0.3)


def test_json_output_is_strict() -> None:
    """NaN (the last row has no command) and inf (min_ttc when never closing) become null."""
    m = _hand().metrics()
    text = jsonout.dumps({"metrics": m, "rows": _hand().rows(), "x": [math.inf, -math.nan]})
    back = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))
    assert back["x"] == [None, None]
    assert back["metrics"]["min_ttc"] == m["min_ttc"] and back["rows"][-1]["target_speed"] is None
    assert json.loads(jsonout.dumps({"min_ttc": math.inf})) == {"min_ttc": None}
