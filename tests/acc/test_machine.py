"""The ISO 15622 state machine, transition by transition (safeacc.acc.machine)."""

from __future__ import annotations

import dataclasses

import pytest

from safeacc.acc.machine import Conditions, DriverInput, Memory, State, initial, step
from safeacc.core.acc_config import ACCConfig

ACC = ACCConfig()
PERIOD = 0.1
VMAX_ROAD = 32.0
ON = DriverInput(main_switch=True)
CRUISE = Conditions(speed=20.0, target=False, target_departing=False, inside=True, fault=False)


def run(mem: Memory, *inputs: DriverInput, c: Conditions = CRUISE) -> Memory:
    for inp in inputs:
        mem = step(mem, inp, c, ACC, PERIOD, VMAX_ROAD)
    return mem


def press(**buttons: bool) -> DriverInput:
    return dataclasses.replace(ON, **buttons)


def engaged(c: Conditions = CRUISE) -> Memory:
    mem = run(initial(ACC), ON, ON, press(set=True), ON, c=c)
    assert mem.state in (State.SPEED, State.FOLLOW)
    return mem


def test_main_switch_on_goes_to_standby_and_off_forgets_the_set_speed() -> None:
    mem = run(initial(ACC), ON)
    assert mem.state == State.STANDBY
    assert mem.time_gap_setting == ACC.time_gap_default
    mem = run(engaged(), DriverInput(main_switch=False))
    assert mem.state == State.OFF and mem.set_speed is None


def test_set_engages_at_the_current_speed_speed_control_without_target() -> None:
    mem = engaged()
    assert mem.state == State.SPEED and mem.set_speed == 20.0


def test_set_at_low_speed_takes_the_lowest_set_speed() -> None:
    slow = dataclasses.replace(CRUISE, speed=3.0)
    mem = engaged(slow)
    assert mem.set_speed == ACC.set_speed_min


def test_target_detection_switches_speed_control_and_following() -> None:
    mem = engaged()
    follow = dataclasses.replace(CRUISE, target=True)
    mem = run(mem, ON, c=follow)
    assert mem.state == State.FOLLOW
    mem = run(mem, ON)
    assert mem.state == State.SPEED


@pytest.mark.parametrize(
    "blocker",
    [
        {"inside": False},
        {"fault": True},
    ],
)
def test_no_engagement_unless_the_conditions_hold(blocker: dict[str, bool]) -> None:
    c = dataclasses.replace(CRUISE, **blocker)
    mem = run(initial(ACC), ON, ON, press(set=True), ON, c=c)
    assert mem.state == State.STANDBY


def test_no_engagement_with_the_brake_pressed() -> None:
    mem = run(initial(ACC), ON, ON, press(set=True, brake_pressed=True), ON)
    assert mem.state == State.STANDBY


def test_engagement_speed_limit() -> None:
    acc = dataclasses.replace(ACC, engage_speed_max=10.0)
    mem = initial(acc)
    for inp in (ON, ON, press(set=True), ON):
        mem = step(mem, inp, CRUISE, acc, PERIOD, VMAX_ROAD)
    assert mem.state == State.STANDBY


def test_brake_pedal_cancels_and_resume_restores_the_set_speed() -> None:
    mem = run(engaged(), press(brake_pressed=True))
    assert mem.state == State.STANDBY and mem.set_speed == 20.0
    faster = dataclasses.replace(CRUISE, speed=25.0)
    mem = run(mem, ON, press(resume=True), c=faster)
    assert mem.state == State.SPEED and mem.set_speed == 20.0


def test_cancel_button_goes_to_standby() -> None:
    mem = run(engaged(), press(cancel=True))
    assert mem.state == State.STANDBY and not mem.take_over


def test_resume_without_a_set_speed_does_not_engage() -> None:
    mem = run(initial(ACC), ON, ON, press(resume=True), ON)
    assert mem.state == State.STANDBY


def test_a_fault_disengages_with_a_take_over_request() -> None:
    mem = run(engaged(), ON, c=dataclasses.replace(CRUISE, fault=True))
    assert mem.state == State.STANDBY and mem.take_over
    mem = run(mem, ON)
    assert not mem.take_over


def test_accelerator_overrides_and_release_returns_to_active() -> None:
    gas = press(gas_pressed=True, driver_accel=1.5)
    mem = run(engaged(), gas, gas)
    assert mem.state == State.OVERRIDE
    mem = run(mem, ON)
    assert mem.state == State.SPEED


def test_brake_during_override_cancels() -> None:
    mem = run(engaged(), press(gas_pressed=True), press(brake_pressed=True))
    assert mem.state == State.STANDBY


def test_set_speed_buttons_act_once_per_press_and_stay_in_range() -> None:
    mem = engaged()
    held = press(speed_up=True)
    mem = run(mem, held, held, held, ON, held)
    assert mem.set_speed == 20.0 + 2 * ACC.set_speed_step
    mem = run(mem, *[press(speed_down=True), ON] * 40)
    assert mem.set_speed == ACC.set_speed_min
    mem = run(mem, *[press(speed_up=True), ON] * 40)
    assert mem.set_speed == VMAX_ROAD


def test_time_gap_button_cycles_through_the_settings() -> None:
    mem = run(initial(ACC), ON)
    seen = [mem.time_gap_setting]
    for _ in range(len(ACC.time_gaps)):
        mem = run(mem, press(gap_button=True), ON)
        seen.append(mem.time_gap_setting)
    assert sorted(set(seen)) == list(range(len(ACC.time_gaps)))
    assert seen[-1] == seen[0]


def test_standstill_hold_and_resume_by_the_driver() -> None:
    follow = dataclasses.replace(CRUISE, target=True)
    stopped = dataclasses.replace(follow, speed=0.0)
    mem = run(engaged(follow), ON, c=stopped)
    assert mem.state == State.HOLD
    # The target does not move for longer than the automatic resume allows ...
    mem = run(mem, *[ON] * 40, c=stopped)
    departing = dataclasses.replace(stopped, target_departing=True)
    mem = run(mem, ON, c=departing)
    assert mem.state == State.HOLD  # ... so only the driver resumes
    mem = run(mem, press(resume=True), c=departing)
    assert mem.state == State.FOLLOW


def test_standstill_hold_resumes_automatically_after_a_short_stop() -> None:
    follow = dataclasses.replace(CRUISE, target=True)
    stopped = dataclasses.replace(follow, speed=0.0)
    mem = run(engaged(follow), ON, ON, ON, c=stopped)
    assert mem.state == State.HOLD
    mem = run(mem, ON, c=dataclasses.replace(stopped, target_departing=True))
    assert mem.state == State.FOLLOW


def test_no_resume_from_hold_outside_the_invariant() -> None:
    follow = dataclasses.replace(CRUISE, target=True)
    stopped = dataclasses.replace(follow, speed=0.0)
    mem = run(engaged(follow), ON, c=stopped)
    mem = run(mem, press(resume=True), c=dataclasses.replace(stopped, inside=False))
    assert mem.state == State.HOLD
