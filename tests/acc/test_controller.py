"""The ACC in the simulator: every state-machine transition with a scripted driver, the
state and the command checked each period (safeacc.acc.controller, safeacc.acc.layer)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safeacc.acc import layer
from safeacc.acc.comfort import figures
from safeacc.acc.controller import ACCController, ACCRecord, Action, Script, script
from safeacc.acc.machine import State
from safeacc.acc.scenarios import ccr, cut
from safeacc.core import vmax
from safeacc.core.config import Config, load_config
from safeacc.core.hybrid import state_bounds
from safeacc.core.uncertainty import Measured
from safeacc.sim.scenarios import Scenario, from_profile, sinusoid
from safeacc.sim.simulation import Trace, simulate
from safeacc.sim.world import World
from tests.conftest import PAPER_BRAKES, REPO_ROOT

CONFIG = Config()
P = layer.LayerParams.from_config(CONFIG)
PERIOD = CONFIG.control.period
EMPTY_ROAD = 1000.0  # m: a lead far beyond the sensor range


def run(
    scenario: Scenario, driver: Script, world: World | None = None, config: Config = CONFIG
) -> tuple[Trace, list[ACCRecord]]:
    acc = ACCController(config, driver)
    trace = simulate(acc, scenario, config, world)
    return trace, acc.records


def ups(start: float, n: int) -> list[Action]:
    return [Action(start + 0.4 * i, "speed_up") for i in range(n)]


def presses(t: float, start: float, n: int) -> int:
    """How many of ``n`` presses 0.4 s apart from ``start`` [s] happened by ``t``."""
    return sum(1 for i in range(n) if start + 0.4 * i <= t + 1e-9)


def constant_lead(speed: float, gap: float, ego: float, duration: float = 75.0) -> Scenario:
    return from_profile([0.0, duration], [speed, speed], gap, ego)


def comfort_ok(r: ACCRecord, speed: float) -> bool:
    accel, brake, _ = CONFIG.acc.comfort(speed)
    return -brake - 1e-9 <= r.request <= accel + 1e-9


def test_engage_set_speed_up_and_down_in_speed_control() -> None:
    drive = script(
        (0.0, "main_on"), (1.0, "set"), *ups(3.0, 5),
        Action(30.0, "speed_down"), Action(30.4, "speed_down"),
    )  # fmt: skip
    trace, recs = run(constant_lead(30.0, EMPTY_ROAD, 20.0, 60.0), drive)
    for r, v in zip(recs, trace.ego_speed, strict=False):
        assert not r.target and not r.emergency
        if r.time < 1.0:
            assert r.state == State.STANDBY and r.driver and r.request == 0.0
            continue
        assert r.state == State.SPEED
        expected = 20.0 + presses(r.time, 3.0, 5) - presses(r.time, 30.0, 2)
        assert r.set_speed == pytest.approx(expected), r.time
        assert comfort_ok(r, v), r
    assert trace.ego_speed[-1] == pytest.approx(23.0, abs=0.3)
    assert trace.ego_speed.max() <= 25.0 + 0.3  # the set speed caps the Switch's v_safe


@pytest.mark.parametrize("world", ["model", "declared"])
def test_empty_road_at_the_speed_bound_no_phantom_braking(world: str) -> None:
    """Issue 14: at the MPC's 32 m/s bound with no car ahead the Hybrid alone sends
    -6 m/s^2 pulses in the declared world; the ACC at set speed 32 m/s does not."""
    w = World() if world == "model" else World.inside(CONFIG, sensor="none", lag="max")
    scenario = constant_lead(32.0, EMPTY_ROAD, 32.0, 60.0)
    trace, recs = run(scenario, script((0.0, "main_on"), (0.5, "set")), w)
    f = figures(trace, start=1.0)
    assert f["emergency_periods"] == 0 and f["requests_below"] == 0
    assert min(r.request for r in recs[10:]) > -0.5
    assert trace.ego_speed.max() <= 32.0 + 0.2
    if world == "declared":
        hybrid = figures(simulate("hybrid", scenario, CONFIG, w), start=1.0)
        assert hybrid["requests_below"] > 0  # the fault the ACC removes


BOUNDED_LEAD = Config().replace(uncertainty={"lead_brake_max": 10.0})
"""The defaults with the car ahead's braking bounded at 10 m/s^2 (examples/bounded_lead.toml)."""


@pytest.mark.parametrize(
    "config", [PAPER_BRAKES, BOUNDED_LEAD], ids=["paper-brakes", "bounded-lead"]
)
def test_following_keeps_the_time_gap_and_the_gap_button_changes_it(config: Config) -> None:
    """With the paper's brakes (12 m/s^2), or with the defaults' 8 m/s^2 and the car
    ahead's braking bounded at 10 m/s^2: with the defaults alone the proved envelope (the
    lead may stop dead, the absolute reading) asks for more than every time-gap setting at
    20 m/s (:func:`test_the_envelope_overrides_the_time_gap_with_a_cars_brakes`)."""
    drive = script((0.0, "main_on"), (0.5, "set"), *ups(1.0, 5), Action(40.0, "gap_button"))
    trace, recs = run(constant_lead(20.0, 80.0, 20.0, 80.0), drive, config=config)
    p = layer.LayerParams.from_config(config)
    first = layer.gap_reference(p, CONFIG.acc.time_gap_default, 20.0)
    after = layer.gap_reference(p, (CONFIG.acc.time_gap_default + 1) % 4, 20.0)
    assert after > first
    for r in recs[5:]:
        assert r.state == State.FOLLOW and r.target and not r.emergency
    i_first, i_end = round(39.0 / PERIOD), len(trace.gap) - 1
    assert trace.gap[i_first] == pytest.approx(first, abs=0.5)
    assert trace.gap[i_end] == pytest.approx(after, abs=0.5)
    assert recs[-1].time_gap == CONFIG.acc.time_gaps[(CONFIG.acc.time_gap_default + 1) % 4]
    f = figures(trace, start=20.0)
    assert f["mode_changes"] == 0 and f["requests_below"] == 0


def test_the_paper_world_without_errors_follows_at_the_time_gap() -> None:
    """``examples/paper.toml`` declares no sensor error, so the tracking deficit is 0 and
    the virtual target's fade a step (a division by it raised ZeroDivisionError)."""
    config = load_config(REPO_ROOT / "examples" / "paper.toml")
    p = layer.LayerParams.from_config(config)
    assert layer.tracking_deficit(p) == 0.0
    drive = script((0.0, "main_on"), (0.5, "set"), *ups(1.0, 5))
    trace, recs = run(constant_lead(20.0, 80.0, 20.0, 60.0), drive, config=config)
    ref = layer.gap_reference(p, config.acc.time_gap_default, 20.0)
    assert all(r.state == State.FOLLOW and not r.emergency for r in recs[5:])
    assert trace.gap[-1] == pytest.approx(ref, abs=0.5)
    assert not trace.collided


def test_the_envelope_overrides_the_time_gap_with_a_cars_brakes() -> None:
    """The defaults' 8 m/s^2 brakes under the absolute reading (the lead may stop dead):
    from 20 m/s up the envelope gap exceeds the longest time-gap setting, so every
    setting follows at the envelope's reference (2.8 s at 20 m/s, 3.3 s at 30 m/s); with
    the paper's 12 m/s^2 the settings still differ at 20 m/s."""
    paper = layer.LayerParams.from_config(PAPER_BRAKES)
    for v in (20.0, 30.0):
        refs = {layer.gap_reference(P, s, v) for s in range(len(CONFIG.acc.time_gaps))}
        assert refs == {layer.gap_reference(P, 0, v)}
        longest = CONFIG.acc.standstill_gap + max(CONFIG.acc.time_gaps) * v
        assert layer.envelope_gap(P, v) > longest
    assert len({layer.gap_reference(paper, s, 20.0) for s in range(4)}) > 1


def test_a_bounded_lead_brake_shortens_the_envelope_and_the_settings_take_effect() -> None:
    """With the car ahead's braking bounded at 10 m/s^2 (its stopping distance credited,
    vmax.room) the envelope at 20 and 30 m/s falls by a third or more, and the two
    longest time-gap settings differ from it at every speed."""
    bounded = layer.LayerParams.from_config(BOUNDED_LEAD)
    for v in (10.0, 20.0, 30.0):
        assert layer.envelope_gap(bounded, v) < layer.envelope_gap(P, v)
        refs = [layer.gap_reference(bounded, s, v) for s in range(4)]
        assert refs[1] < refs[2] < refs[3]
    for v in (20.0, 30.0):
        assert layer.envelope_gap(bounded, v) < 0.7 * layer.envelope_gap(P, v)


def test_time_gap_reference_is_iso_and_at_least_the_envelope() -> None:
    for v in (0.0, 5.0, 10.0, 20.0, 30.0):
        for setting in range(len(CONFIG.acc.time_gaps)):
            ref = layer.gap_reference(P, setting, v)
            assert ref >= CONFIG.acc.standstill_gap + CONFIG.acc.time_gaps[setting] * v - 1e-9
            # At the reference the speed is inside v_max with the margin.
            m = Measured(ref, v, CONFIG.acc.comfort(v)[0], 0.0)
            bnd = state_bounds(P.decision, m)
            assert float(vmax.v_max(bnd, v, P.decision.vmax)) >= v + CONFIG.acc.vmax_margin


def test_brake_pedal_cancels_driver_demand_passes_and_resume_restores() -> None:
    drive = script(
        (0.0, "main_on"), (0.5, "set"), *ups(1.0, 5),
        Action(30.0, "brake", duration=2.0, accel=-2.0), Action(40.0, "resume"),
    )  # fmt: skip
    trace, recs = run(constant_lead(20.0, 60.0, 20.0, 60.0), drive)
    for r in recs:
        if 30.0 <= r.time < 32.0:
            assert r.state == State.STANDBY and r.driver and r.request == -2.0, r
        elif 32.0 <= r.time < 40.0:
            assert r.state == State.STANDBY and r.driver and r.request == 0.0, r
        elif r.time >= 40.0:
            assert r.state == State.FOLLOW and r.set_speed == 25.0 and not r.driver
    assert not trace.collided


def test_accelerator_overrides_without_braking_against_the_driver() -> None:
    drive = script(
        (0.0, "main_on"), (0.5, "set"), Action(10.0, "gas", duration=3.0, accel=1.0),
    )  # fmt: skip
    trace, recs = run(constant_lead(30.0, EMPTY_ROAD, 20.0, 40.0), drive)
    for r in recs:
        if 10.0 <= r.time < 13.0:
            assert r.state == State.OVERRIDE and r.driver and r.request == 1.0, r
            assert not r.fcw
        elif r.time >= 13.0:
            assert r.state == State.SPEED and not r.driver
    # Released above the set speed, the ACC slows back to it within the comfort limits.
    assert trace.ego_speed[round(13.5 / PERIOD)] > 22.0
    assert trace.ego_speed[-1] == pytest.approx(20.0, abs=0.3)


def test_override_towards_a_stopped_car_warns_and_brakes_only_outside_the_invariant() -> None:
    drive = script((0.0, "main_on"), (0.5, "set"), Action(2.0, "gas", duration=60.0, accel=1.5))
    trace, recs = run(ccr("CCRs", 15.0, 30.0), drive)
    assert not trace.collided
    warned = [r for r in recs if r.fcw]
    assert warned, "the driver's demand must leave the invariant on this run"
    for r in recs:
        if r.state != State.OVERRIDE:
            continue
        if r.driver:
            assert r.request == 1.5 and not r.fcw
        else:  # the driver's demand was not admissible: the proved decision's request
            assert r.fcw and r.take_over and r.request < 1.5


def test_standstill_hold_then_resume_by_the_driver() -> None:
    lead = from_profile(
        [0.0, 5.0, 10.0, 35.0, 45.0, 60.0], [15.0, 15.0, 0.0, 0.0, 10.0, 10.0], 40.0, 15.0
    )
    drive = script((0.0, "main_on"), (0.5, "set"), Action(45.0, "resume"))
    trace, recs = run(lead, drive)
    held = [r for r in recs if r.state == State.HOLD]
    assert held and held[0].time < 30.0
    for r in held:
        assert r.request <= -CONFIG.acc.hold_brake + 1e-9
    for r, v in zip(recs, trace.ego_speed, strict=False):
        if held[0].time <= r.time < 45.0:
            assert r.state == State.HOLD  # no drive-off by itself after 3 s
            assert v == 0.0 or r.time < held[0].time + 0.5
        if r.time >= 45.0:
            assert r.state == State.FOLLOW
    assert trace.ego_speed[-1] > 5.0 and not trace.collided


def test_standstill_short_stop_resumes_automatically() -> None:
    stop = [0.0, 2.0, 6.0]
    first = from_profile([*stop, 60.0], [8.0, 8.0, 0.0, 0.0], 25.0, 8.0)
    _, recs = run(first, script((0.0, "main_on"), (0.5, "set")))
    stopped = next(r.time for r in recs if r.state == State.HOLD)
    depart = stopped + 1.5  # within acc.auto_resume_time
    speeds = [8.0, 8.0, 0.0, 0.0, 6.0, 6.0]
    lead = from_profile([*stop, depart, depart + 3.0, 60.0], speeds, 25.0, 8.0)
    trace, recs = run(lead, script((0.0, "main_on"), (0.5, "set")))
    held = [r.time for r in recs if r.state == State.HOLD]
    assert held and max(held) - min(held) <= CONFIG.acc.auto_resume_time
    assert recs[-1].state == State.FOLLOW and trace.ego_speed[-1] > 4.0


def test_main_switch_off_forgets_and_passes_the_driver() -> None:
    drive = script((0.0, "main_on"), (0.5, "set"), (10.0, "main_off"))
    trace, recs = run(constant_lead(30.0, EMPTY_ROAD, 20.0, 20.0), drive)
    for r in recs:
        if r.time >= 10.0:
            assert r.state == State.OFF and r.set_speed is None and r.driver
    assert not trace.collided


def test_no_engagement_outside_the_invariant_and_the_system_brakes() -> None:
    # 15 m/s, 22 m behind a stopped car: above v_max, set refused; the driver coasts
    # (demand 0), which is not admissible, so the proved layer brakes and warns.
    drive = script((0.0, "main_on"), (0.5, "set"), (1.0, "set"))
    trace, recs = run(from_profile([0.0, 10.0], [0.0, 0.0], 22.0, 15.0), drive)
    assert not recs[1].inside
    assert all(r.state in (State.OFF, State.STANDBY) for r in recs)
    assert all(r.request == 0.0 for r in recs if r.driver)
    assert any(r.fcw and not r.driver and r.request < 0.0 for r in recs)
    assert not trace.collided


@pytest.mark.parametrize("kind", ["cut-in", "cut-out"])
def test_cut_in_and_cut_out_are_target_changes(kind: str) -> None:
    sc = (
        cut("cut-in", 20.0, 50.0, 20.0, 30.0, 18.0)
        if kind == "cut-in"
        else cut("cut-out", 20.0, 45.0, 20.0, 120.0, 25.0)
    )
    drive = script((0.0, "main_on"), (0.5, "set"), *ups(1.0, 10))
    # the paper's brakes: with the defaults' 8 m/s^2, 45 m behind at 20 m/s is outside the
    # envelope and the ACC does not engage (test_no_engagement_outside_the_invariant_...)
    trace, recs = run(sc, drive, World.inside(PAPER_BRAKES, sensor="none", lag="max"),
                      config=PAPER_BRAKES)  # fmt: skip
    assert not trace.collided
    assert all(r.state == State.FOLLOW for r in recs[5:])
    late = [r for r in recs if r.time > 40.0]
    assert all(not r.take_over for r in late)
    p = layer.LayerParams.from_config(PAPER_BRAKES)
    final_ref = layer.gap_reference(p, CONFIG.acc.time_gap_default, trace.ego_speed[-1])
    assert trace.gap[-1] == pytest.approx(final_ref, abs=1.0)
    if kind == "cut-out":  # resumes towards the set speed at comfort acceleration
        assert trace.ego_speed[-1] == pytest.approx(25.0, abs=0.3)
        after = [(r, v) for r, v in zip(recs, trace.ego_speed, strict=False) if r.time > 20.0]
        assert all(r.request <= CONFIG.acc.comfort(v)[0] + 1e-9 for r, v in after)


@pytest.mark.parametrize("amplitude", [3.0, 6.0, 12.0])
def test_safe_modes_nominal_braking_does_not_chatter_on_the_bus(amplitude: float) -> None:
    """Issue 14: the paper's sinusoids A = 3, 6, 12 m/s, T = 20 s from its start (10 m, at
    rest).  Following, SAFE mode's request alternated between the tracking towards v_safe
    (+3 m/s^2) and the nominal braking (-3) each period, and the ACC sent it: 387 request
    jumps of 2 m/s^2 or more in 100 s at A = 3.  With the ACC's own admissible proposal
    passed in SAFE mode (D1) 9, 19 and 18 were left: the virtual target's acceleration
    switched at the gap reference (A = 3, 6) and its speed at the stopped-lead threshold
    (A = 12).  Both are continuous now: the one jump left is the engagement at rest (0 to
    +3 m/s^2)."""
    drive = script((0.0, "main_on"), (0.5, "set"), *ups(1.0, 10))
    trace, recs = run(sinusoid(amplitude, 20.0), drive)
    jumps = np.abs(np.diff([r.request for r in recs])) >= 2.0
    assert not trace.collided and not any(r.emergency for r in recs)
    assert int(jumps.sum()) <= 1


def test_the_acc_never_sends_more_than_the_decision_or_than_v_max_allows() -> None:
    """On a mixed drive (engage, follow, override, brake, resume): in ACTIVE states the
    request never exceeds the comfort acceleration, the commanded speed never v_max."""
    drive = script(
        (0.0, "main_on"), (0.5, "set"), *ups(1.0, 8), Action(15.0, "gas", 2.0, 1.0),
        Action(25.0, "brake", 1.0, -3.0), Action(30.0, "resume"), Action(35.0, "gap_button"),
    )  # fmt: skip
    lead = from_profile([0.0, 10.0, 20.0, 30.0, 50.0], [18.0, 22.0, 12.0, 20.0, 15.0], 40.0, 15.0)
    trace, recs = run(lead, drive, World.inside(CONFIG, sensor="none", lag="min"))
    assert not trace.collided
    for r, v, target in zip(recs, trace.ego_speed, trace.target_speed, strict=False):
        assert target <= r.v_max + 1e-9 or math.isclose(r.v_max, 0.0)
        if r.state in (State.SPEED, State.FOLLOW):
            assert r.request <= CONFIG.acc.comfort(v)[0] + 1e-9
    assert np.isfinite(trace.accel_request[:-1]).all()
