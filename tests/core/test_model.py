"""The vehicle model: exact discretisation (eq. 4-5), closed-form motion, the plant."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg
from hypothesis import assume, given
from hypothesis import strategies as st

from safeacc.core import model
from safeacc.core.model import Plant, advance, discretise, lag_motion

TAUS = st.floats(0.05, 2.0)
PERIODS = st.floats(0.01, 0.5)
SPEEDS = st.floats(0.0, 40.0)
ACCELS = st.floats(-12.0, 3.0)
TIMES = st.floats(0.0, 5.0)


def _continuous(tau: float) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau]])
    b = np.array([0.0, 0.0, 1.0 / tau])
    return a, b


def _expm_discretisation(tau: float, period: float) -> tuple[np.ndarray, np.ndarray]:
    """exp([[A, B], [0, 0]] Delta) = [[A_d, B_d], [0, 1]] (Van Loan)."""
    a, b = _continuous(tau)
    m = np.zeros((4, 4))
    m[:3, :3] = a
    m[:3, 3] = b
    e = scipy.linalg.expm(m * period)
    return e[:3, :3], e[:3, 3]


def _euler(tau: float, x0: np.ndarray, u: float, t: float, steps: int) -> np.ndarray:
    a, b = _continuous(tau)
    h = t / steps
    x = x0.astype(float).copy()
    for _ in range(steps):
        x = x + h * (a @ x + b * u)
    return x


@pytest.mark.parametrize(("tau", "period"), [(0.3, 0.1), (0.3, 0.05), (0.5, 0.2), (1.0, 0.01)])
def test_discretisation_equals_expm(tau: float, period: float) -> None:
    d = discretise(tau, period)
    a_ref, b_ref = _expm_discretisation(tau, period)
    np.testing.assert_allclose(d.A, a_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(d.B, b_ref, rtol=1e-12, atol=1e-14)
    assert d.decay == pytest.approx(math.exp(-period / tau), rel=1e-14)
    assert d.tau == tau and d.period == period


@given(tau=TAUS, period=PERIODS)
def test_discretisation_equals_expm_any_parameters(tau: float, period: float) -> None:
    d = discretise(tau, period)
    a_ref, b_ref = _expm_discretisation(tau, period)
    np.testing.assert_allclose(d.A, a_ref, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(d.B, b_ref, rtol=1e-10, atol=1e-13)


def test_discretisation_matches_fine_euler_integration() -> None:
    tau, period = 0.3, 0.1
    d = discretise(tau, period)
    x0 = np.array([1.0, 10.0, -2.0])
    u = 2.5
    # Euler's global error is O(h): 10^5 steps of 1e-6 s give ~1e-7 relative error.
    x_euler = _euler(tau, x0, u, period, 100_000)
    np.testing.assert_allclose(d.A @ x0 + d.B * u, x_euler, rtol=1e-5, atol=1e-6)


def test_discretise_refuses_non_positive_parameters() -> None:
    for tau, period in ((0.0, 0.1), (0.3, 0.0), (-0.3, 0.1), (math.nan, 0.1)):
        with pytest.raises(ValueError):
            discretise(tau, period)


@given(v0=SPEEDS, a0=ACCELS, u=ACCELS, tau=TAUS, period=PERIODS)
def test_lag_motion_is_the_discretisation(
    v0: float, a0: float, u: float, tau: float, period: float
) -> None:
    d = discretise(tau, period)
    x1 = d.A @ np.array([0.0, v0, a0]) + d.B * u
    dp, v, a = lag_motion(v0, a0, u, period, tau)
    scale = 1.0 + abs(v0) + abs(a0) + abs(u)
    assert dp == pytest.approx(x1[0], rel=1e-9, abs=1e-12 * scale)
    assert v == pytest.approx(x1[1], rel=1e-9, abs=1e-12 * scale)
    assert a == pytest.approx(x1[2], rel=1e-9, abs=1e-12 * scale)


def _speed_stays_positive(v0: float, a0: float, u: float, t: float, tau: float) -> bool:
    """The linear model's speed stays positive on [0, t] (dense check plus the minimum)."""
    s = np.linspace(0.0, t, 401)
    one_minus_e = -np.expm1(-s / tau)
    v = v0 + u * s + (a0 - u) * tau * one_minus_e
    return bool(v.min() > 1e-6)


@given(v0=SPEEDS, a0=ACCELS, u=ACCELS, t=TIMES)
def test_advance_agrees_with_lag_motion_while_moving(
    v0: float, a0: float, u: float, t: float
) -> None:
    tau = 0.3
    assume(v0 > 0.0 and _speed_stays_positive(v0, a0, u, t, tau))
    assert advance(v0, a0, u, t, tau) == pytest.approx(lag_motion(v0, a0, u, t, tau), rel=1e-12)


@given(v0=SPEEDS, a0=ACCELS, u=ACCELS, t=TIMES, tau=TAUS)
def test_advance_never_reverses(v0: float, a0: float, u: float, t: float, tau: float) -> None:
    dp, v, a = advance(v0, a0, u, t, tau)
    assert dp >= 0.0
    assert v >= 0.0
    assert math.isfinite(a)
    # The actuator state follows its lag whatever the car does.
    assert a == pytest.approx(u + (a0 - u) * math.exp(-t / tau), rel=1e-9, abs=1e-9)
    # Travel is bounded by the linear model's largest speed over the interval.
    assert dp <= (v0 + max(a0, u, 0.0) * t) * t + 1e-9


@given(a0=st.floats(-12.0, 0.0), u=st.floats(-12.0, 0.0), t=TIMES)
def test_standstill_holds_under_braking(a0: float, u: float, t: float) -> None:
    assert advance(0.0, a0, u, t, 0.3)[:2] == (0.0, 0.0)


@given(v0=SPEEDS, a0=ACCELS, u=ACCELS, t1=TIMES, t2=TIMES, tau=TAUS)
def test_advance_semigroup(
    v0: float, a0: float, u: float, t1: float, t2: float, tau: float
) -> None:
    """advance over t1 then t2 equals advance over t1 + t2 (continuity in t)."""
    dp1, v1, a1 = advance(v0, a0, u, t1, tau)
    dp2, v2, a2 = advance(v1, a1, u, t2, tau)
    dp, v, a = advance(v0, a0, u, t1 + t2, tau)
    # Tolerances: the stop instant is located by brentq to ~1e-12 s; distances and
    # speeds then agree to ~1e-9 relative to their scale.
    scale = 1.0 + v0 + abs(a0) + abs(u)
    assert dp1 + dp2 == pytest.approx(dp, rel=1e-9, abs=1e-9 * scale * (1.0 + t1 + t2))
    assert v2 == pytest.approx(v, rel=1e-9, abs=1e-9 * scale)
    assert a2 == pytest.approx(a, rel=1e-9, abs=1e-9 * scale)


@given(v0=SPEEDS, a0=ACCELS, u=ACCELS, t=st.floats(0.01, 3.0))
def test_advance_is_continuous_in_t(v0: float, a0: float, u: float, t: float) -> None:
    tau, h = 0.3, 1e-7
    dp0, v0_, _ = advance(v0, a0, u, t, tau)
    dp1, v1_, _ = advance(v0, a0, u, t + h, tau)
    bound = (v0 + 15.0 * (t + 1.0)) * h  # |dp/dt| = v <= v0 + max|a| t
    assert abs(dp1 - dp0) <= bound + 1e-12
    assert abs(v1_ - v0_) <= 15.0 * h + 1e-12


def test_advance_hand_cases() -> None:
    tau = 0.3
    # Zero time: nothing changes.
    assert advance(5.0, 1.0, -3.0, 0.0, tau) == (0.0, 5.0, 1.0)
    # Hard braking from 1 m/s stops the car; afterwards it stands still.
    dp, v, a = advance(1.0, -12.0, -12.0, 5.0, tau)
    assert v == 0.0 and dp == pytest.approx(1.0 / 24.0, rel=1e-9)
    assert a == pytest.approx(-12.0)
    # Standing with a braking actuator and a positive request: starts once a crosses 0.
    t_start = tau * math.log((2.0 + 3.0) / 2.0)
    dp, v, a = advance(0.0, -3.0, 2.0, t_start + 1.0, tau)
    ref = lag_motion(0.0, 0.0, 2.0, 1.0, tau)
    assert (dp, v, a) == pytest.approx(ref, rel=1e-9)
    assert advance(0.0, -3.0, 2.0, 0.9 * t_start, tau)[:2] == (0.0, 0.0)


def test_plant_clips_input_and_reports_standstill_accel() -> None:
    p = Plant(tau=0.3, max_accel=3.0, max_brake=12.0, speed=10.0)
    assert p.limit(100.0) == 3.0
    assert p.limit(-100.0) == -12.0
    assert p.limit(1.5) == 1.5
    q = Plant(tau=0.3, max_accel=3.0, max_brake=12.0, speed=10.0)
    p.step(100.0, 0.1)
    q.step(3.0, 0.1)
    assert (p.position, p.speed, p.actuator) == (q.position, q.speed, q.actuator)
    p.step(-1e6, 5.0)
    assert p.speed == 0.0 and p.actuator == pytest.approx(-12.0)
    assert p.accel == 0.0  # standing still: the measured acceleration is 0
    pos = p.position
    p.step(-12.0, 1.0)
    assert p.position == pos and p.speed == 0.0


@given(
    inputs=st.lists(st.floats(-50.0, 50.0), min_size=1, max_size=60),
    v0=SPEEDS,
)
def test_plant_properties(inputs: list[float], v0: float) -> None:
    p = Plant(tau=0.3, max_accel=3.0, max_brake=12.0, speed=v0)
    for u in inputs:
        before = p.position
        preview = p.preview(u, 0.1)
        p.step(u, 0.1)
        assert (p.position, p.speed, p.actuator) == preview
        assert p.speed >= 0.0
        assert p.position >= before
        assert -12.0 - 1e-9 <= p.actuator <= 3.0 + 1e-9
        if p.speed == 0.0:
            assert p.accel == 0.0 or p.actuator > 0.0


_STOP_PROBE = """
import sys
from safeacc.core import model
if sys.argv[1] == "preload":
    model.preload()
before = set(sys.modules)
dp, v, a = model.advance(1.0, -5.0, -5.0, 2.0, 0.3)  # stops within the 2 s
assert v == 0.0, v
print(" ".join(sorted(set(sys.modules) - before)))
"""


@pytest.mark.parametrize("mode", ["preload", "cold"])
def test_preload_loads_what_the_first_stop_would(mode: str) -> None:
    """A real-time plant (bus-sim) calls ``model.preload`` so that nothing loads mid-run
    (the first stop imported scipy and stalled the emulated guest's bus-sim 8 s).  In a
    fresh interpreter: cold, the first stop imports every module of ``LAZY_IMPORTS``;
    after ``preload`` it imports none."""
    out = subprocess.run(
        [sys.executable, "-c", _STOP_PROBE, mode], capture_output=True, text=True, check=True
    ).stdout.split()
    if mode == "preload":
        assert out == []
    else:
        assert set(model.LAZY_IMPORTS) <= set(out), out
