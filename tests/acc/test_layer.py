"""The ACC layer's pieces (safeacc.acc.layer): references, comfort clip, hysteresis, the
driver's plan, the estimator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safeacc.acc import layer
from safeacc.acc.machine import DriverInput, Memory, State
from safeacc.control.interface import MPCResult, Observation
from safeacc.core import switch
from safeacc.core.config import Config
from safeacc.core.uncertainty import Measured

CONFIG = Config()
P = layer.LayerParams.from_config(CONFIG)
FOLLOW = Memory(state=State.FOLLOW, set_speed=25.0, time_gap_setting=2)


def test_envelope_gap_grows_with_speed_and_is_the_smallest() -> None:
    gaps = [layer.envelope_gap(P, v) for v in (0.0, 5.0, 10.0, 20.0, 30.0)]
    assert gaps == sorted(gaps)
    v = 20.0
    g = layer.envelope_gap(P, v)
    accel = CONFIG.acc.comfort(v)[0] + P.comfort_rate * CONFIG.acc.offset_budget
    # the alignment's widening for an offset of either sign: B t_o when the lead frame is
    # the older (safeacc.monitor.glue.align)
    raised = v + max(P.max_accel, P.max_brake) * CONFIG.acc.offset_budget

    def margin(gap: float) -> float:
        return layer.vmax_of(P, Measured(gap, raised, accel, 0.0))[1] - (raised - v) - v

    assert margin(g) >= CONFIG.acc.vmax_margin
    assert margin(g - 2 * layer.ENVELOPE_TOLERANCE) < CONFIG.acc.vmax_margin


def test_gap_reference_allows_for_the_tracking_deficit() -> None:
    """Steady following settles at most delta / k inside the reference (delta the
    closing speed's error bound): the reference is that much beyond the envelope gap."""
    deficit = layer.tracking_deficit(P)
    assert deficit == pytest.approx(
        (CONFIG.uncertainty.lead_speed_error + CONFIG.uncertainty.ego_speed_error)
        / CONFIG.acc.approach_gain
    )
    for v in (0.0, 5.0, 10.0, 20.0, 30.0):
        ref = layer.gap_reference(P, 2, v)
        assert ref >= layer.envelope_gap(P, v) + deficit
        assert ref >= layer.time_gap_target(P, 2, v)


def test_approach_speed_is_continuous_and_zero_at_the_reference() -> None:
    assert layer.approach_speed(P, 0.0, 12.0) == 12.0
    # Inside the reference: the back-off k e, at most the closing speed's error bound.
    k, delta = CONFIG.acc.approach_gain, P.closing_error
    assert layer.approach_speed(P, -1.0, 12.0) == pytest.approx(12.0 - k)
    assert layer.approach_speed(P, -5.0, 12.0) == pytest.approx(12.0 - delta)
    assert layer.approach_speed(P, -1e-9, 12.0) == pytest.approx(12.0)
    assert layer.approach_speed(P, -5.0, 0.0) == 0.0
    assert layer.approach_speed(P, 1.0, 12.0) == pytest.approx(12.3)
    far = layer.approach_speed(P, 100.0, 5.0)
    assert far == pytest.approx(5.0 + math.sqrt(2 * CONFIG.acc.approach_brake * 100.0))
    eps = 1e-6
    knee = 2 * CONFIG.acc.approach_brake / CONFIG.acc.approach_gain**2
    assert layer.approach_speed(P, knee + eps, 5.0) == pytest.approx(
        layer.approach_speed(P, knee - eps, 5.0), abs=1e-5
    )
    # Behind a stopped lead: the braking curve, to a stop at the reference.
    assert layer.approach_speed(P, 1.0, 0.0) == pytest.approx(
        math.sqrt(2 * CONFIG.acc.approach_brake)
    )
    # ... faded in below STOPPED_LEAD: continuous in the lead speed, on both sides of
    # the reference (a switch there made the request jump by 3.6 m/s^2 in one period)
    slow = layer.STOPPED_LEAD
    for error in (-3.0, -0.5, 0.0, 1.0, 10.0, 100.0):
        below = layer.approach_speed(P, error, slow - 1e-9)
        assert below == pytest.approx(layer.approach_speed(P, error, slow + 1e-9), abs=1e-6)
        half = layer.approach_speed(P, error, slow / 2)
        ends = (layer.approach_speed(P, error, 0.0), layer.approach_speed(P, error, slow))
        assert min(ends) - 1e-9 <= half <= max(ends) + 1e-9
    assert layer.approach_speed(P, 10.0, 0.0) == pytest.approx(math.sqrt(2 * 1.5 * 10.0))


def test_the_virtual_targets_acceleration_fades_in_inside_the_reference() -> None:
    """The lead's acceleration a tracking deficit or more inside the gap reference, none
    at or beyond it, linear in between: no step at the reference, where steady following
    settles."""
    v = 20.0
    ref = layer.gap_reference(P, 2, v)
    deficit = layer.tracking_deficit(P)

    def accel(error: float) -> float:
        obs = layer.Fields(ref + error, v, 0.0, v, -2.0)
        return float(layer.virtual_target(P, 2, 30.0, obs)[2])

    assert accel(-deficit) == accel(-10.0) == -2.0
    assert accel(0.0) == accel(1.0) == 0.0
    assert accel(-deficit / 2) == pytest.approx(-1.0)
    assert accel(-1e-9) == pytest.approx(0.0, abs=1e-8)
    # above the set speed the target moves at the set speed, without acceleration
    assert (
        float(layer.virtual_target(P, 2, 15.0, layer.Fields(ref - 1.0, v, 0.0, v, -2.0))[2]) == 0.0
    )


def test_advanced_observation_targets() -> None:
    far = Observation(200.0, 20.0, 0.0, 20.0)
    speed = layer.advanced_observation(P, FOLLOW, far, target=False)
    assert (speed.gap, speed.lead_speed) == (CONFIG.mpc.gap_target, 25.0)
    ref = layer.gap_reference(P, 2, 20.0)
    close = Observation(ref - 5.0, 20.0, 0.0, 18.0, -0.5)
    got = layer.advanced_observation(P, FOLLOW, close, target=True)
    assert got.gap == pytest.approx(CONFIG.mpc.gap_target - 5.0)
    assert got.lead_speed == pytest.approx(layer.approach_speed(P, -5.0, 18.0))
    assert got.lead_accel == -0.5
    # A fast lead beyond the reference: the set speed caps the target.
    beyond = layer.advanced_observation(P, FOLLOW, Observation(ref + 50, 20.0, 0.0, 24.0), True)
    assert beyond.lead_speed == 25.0 and beyond.gap == CONFIG.mpc.gap_target


def test_shape_clips_to_comfort_and_moves_the_predicted_speed() -> None:
    res = MPCResult(True, 20.6, 6.0, "solved", 3, 0.0)
    out = layer.shape(P, res, 25.0)
    assert out.u0 == 2.0
    assert out.v_mpc == pytest.approx(20.6 + P.speed_gain * (2.0 - 6.0))
    assert layer.shape(P, MPCResult(False, math.nan, math.nan, "x", 0, 0.0), 25.0).ok is False


def test_shape_holds_the_comfort_limits_at_every_speed_within_the_error() -> None:
    """Near 20 m/s, where the comfort deceleration changes with the speed, the clipped
    request is inside the limit of every true speed within the measured speed's error
    (at the measured speed alone, -3.55 m/s^2 at 19.5 m/s: below 19.7 m/s's -3.53)."""
    assert P.speed_error == CONFIG.uncertainty.ego_speed_error > 0.0
    for u0 in (-6.0, 6.0):
        out = layer.shape(P, MPCResult(True, 19.5, u0, "solved", 3, 0.0), 19.5)
        for true in np.linspace(19.5 - P.speed_error, 19.5 + P.speed_error, 21):
            accel, brake, _ = CONFIG.acc.comfort(float(true))
            assert -brake - 1e-12 <= out.u0 <= accel + 1e-12
    low = layer.shape(P, MPCResult(True, 19.5, -6.0, "solved", 3, 0.0), 19.5)
    assert low.u0 == pytest.approx(-CONFIG.acc.comfort(19.5 + P.speed_error)[1])


def test_hysteresis_holds_the_mode_inside_the_band_only() -> None:
    res = MPCResult(True, 19.8, 0.1, "solved", 1, 0.0)
    held = layer.hysteresis(P, res, switch.VMAX, 10.0, 20.0)
    assert held.v_mpc == 20.0 and held.u0 == 0.1
    assert layer.hysteresis(P, res, switch.MPC, 10.0, 20.0) is res
    low = MPCResult(True, 19.0, 0.1, "solved", 1, 0.0)
    assert layer.hysteresis(P, low, switch.VMAX, 10.0, 20.0) is low
    near_safe = MPCResult(True, 10.3, 0.1, "solved", 1, 0.0)
    assert layer.hysteresis(P, near_safe, switch.SAFE, 10.0, 20.0).v_mpc == 10.0


def test_driver_plan_gives_the_demand_through_the_tracking_law() -> None:
    plan = layer.driver_plan(P, DriverInput(driver_accel=20.0), 10.0)
    assert plan.u0 == CONFIG.vehicle.max_accel
    assert plan.v_mpc == pytest.approx(10.0 + plan.u0 / CONFIG.control.tracking_gain)


def test_active_request_lowers_never_raises() -> None:
    b = CONFIG.safe.emergency_brake
    assert layer.active_request(1.0, 0.5, b) == 0.5
    assert layer.active_request(-2.0, 0.5, b) == -2.0
    assert layer.active_request(-2.0, -50.0, b) == -b


def test_estimate_filters_and_restarts_on_a_new_target() -> None:
    prev = Observation(40.0, 20.0, 0.0, 20.0)
    noisy = Observation(40.5, 20.2, 0.5, 20.5)
    got = layer.estimate(P, prev, noisy, 0.0)
    assert abs(got.ego_speed - 20.0) < 0.2 and abs(got.ego_accel) < 0.5
    assert abs(got.gap - 40.0) < 0.5 and abs(got.lead_speed - 20.0) < 0.5
    cut_out = Observation(90.0, 20.0, 0.0, 25.0)
    restarted = layer.estimate(P, prev, cut_out, 0.0)
    assert (restarted.gap, restarted.lead_speed, restarted.lead_accel) == (90.0, 25.0, 0.0)
    assert layer.estimate(P, None, noisy, 0.0) is noisy


@pytest.mark.parametrize(
    "config", ["default", "paper.toml", "bounded_lead.toml", "realistic_brakes.toml"]
)
def test_the_envelope_gap_passes_its_test_and_is_the_smallest_to_the_tolerance(
    config: str,
) -> None:
    """The bisection's invariant, which D5 and D6 of proofs/driving.py build on: at the gap
    envelope_gap returns the envelope test passes, one tolerance below it fails (where
    the gap is not 0 and the search found one)."""
    from safeacc.core.config import load_config
    from tests.conftest import REPO_ROOT

    cfg = CONFIG if config == "default" else load_config(REPO_ROOT / "examples" / config)
    p = layer.LayerParams.from_config(cfg)
    found = 0
    for speed in np.arange(0.0, 40.5, 0.5):
        gap = layer.envelope_gap(p, float(speed))
        if gap >= layer.ENVELOPE_GAP_MAX:
            continue
        found += 1
        assert layer.envelope_holds(p, gap, float(speed)), (speed, gap)
        if gap > 0.0:
            below = gap - layer.ENVELOPE_TOLERANCE
            assert not layer.envelope_holds(p, below, float(speed)), (speed, gap)
    assert found > 60


def _decision(mode: int, accel: float, emergency: bool = False):
    from safeacc.core.hybrid import Decision, state_bounds

    bnd = state_bounds(P.decision, Measured(60.0, 15.0, 0.0, 15.0))
    return Decision(2, 14.0, 20.0, 15.0, mode, emergency, accel, bnd, True, accel)


@pytest.mark.parametrize(
    ("mode", "decided", "u0", "sent", "reported"),
    [
        (switch.VMAX, -2.0, 1.0, -2.0, switch.VMAX),  # the decision's tracking of v_max is sent
        (switch.VMAX, 1.0, -1.0, -1.0, switch.MPC),  # the ACC lowered it: its own request
        (switch.SAFE, -2.0, -1.0, -1.0, switch.MPC),  # admissible: the ACC's own request
        (switch.MPC, 0.5, 0.5, 0.5, switch.MPC),
    ],
)
def test_active_selection_reports_whose_request_was_sent(
    mode: int, decided: float, u0: float, sent: float, reported: int
) -> None:
    """The mode reported is MPC exactly when the ACC's own request was sent (the bus's
    Mode signal and the comfort study's mode changes count on it)."""
    sel = layer.active_selection(P, False, False, _decision(mode, decided), True, u0, 15.0, (0.0,))
    assert sel.request == sent
    assert sel.mode == reported
    assert not sel.take_over and not sel.fcw


@pytest.mark.parametrize(("speed", "take_over"), [(15.0, True), (0.0, False)])
def test_braking_below_comfort_while_moving_raises_the_take_over_request(
    speed: float, take_over: bool
) -> None:
    """The decision's -6 m/s^2 is below the comfort deceleration: while moving the driver
    is asked to take over (ISO 15622: the system's authority ends there); at a standstill
    a hold's braking is no such request."""
    d = _decision(switch.VMAX, -6.0)
    sel = layer.active_selection(P, False, False, d, True, 0.0, speed, (0.0,))
    assert sel.request == -6.0
    assert sel.take_over is take_over
    assert not sel.fcw


def test_comfort_limits_take_the_least_end_whichever_way_the_table_slopes() -> None:
    """The shipped limits fall with the speed (the least at speed + error); a table whose
    limits rise with it (here 1.5 -> 2 m/s^2 and 3 -> 3.5 m/s^2) has its least at speed -
    error, and comfort_limits must take that end too."""
    rising = {"comfort_accel_low": 1.5, "comfort_accel_high": 2.0,
              "comfort_brake_low": 3.0, "comfort_brake_high": 3.5}  # fmt: skip
    for cfg in (CONFIG, CONFIG.replace(acc=rising)):
        p = layer.LayerParams.from_config(cfg)
        accel, brake = layer.comfort_limits(p, 12.0)
        trues = np.linspace(12.0 - p.speed_error, 12.0 + p.speed_error, 21)
        assert accel == pytest.approx(min(cfg.acc.comfort(float(v))[0] for v in trues))
        assert brake == pytest.approx(min(cfg.acc.comfort(float(v))[1] for v in trues))
