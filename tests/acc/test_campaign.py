"""Falsification with driver actions (issue 14): random scripted drivers (engage, set speed
up and down, time gap, override with any demand, brake, cancel, resume, main switch) on
random leads (sinusoids, sudden brakes to a stop, cut-ins and cut-outs) in the declared
world; the ACC never collides, and in every ACTIVE period the request is at most the
comfort acceleration."""

from __future__ import annotations

import pytest
from hypothesis import given, reject, settings
from hypothesis import strategies as st

from safeacc.acc.controller import ACCController, Action, Script
from safeacc.acc.machine import State
from safeacc.acc.scenarios import Traffic, cut
from safeacc.core.config import Config
from safeacc.sim import scenarios
from safeacc.sim.simulation import Trace, simulate
from safeacc.sim.world import World

CONFIG = Config()
DURATION = 60.0
KINDS = ("set", "resume", "cancel", "speed_up", "speed_down", "gap_button", "gas", "brake")


@st.composite
def drivers(draw: st.DrawFn) -> Script:
    actions = [Action(0.0, "main_on"), Action(0.5, "set")]
    for _ in range(draw(st.integers(0, 12))):
        t = draw(st.floats(1.0, DURATION - 1.0))
        kind = draw(st.sampled_from(KINDS))
        if kind in ("gas", "brake"):
            duration = draw(st.floats(0.2, 6.0))
            accel = draw(st.floats(0.0, 3.0) if kind == "gas" else st.floats(-8.0, 0.0))
            actions.append(Action(t, kind, duration, accel))
        else:
            actions.append(Action(t, kind))
    if draw(st.booleans()):
        actions.append(Action(draw(st.floats(20.0, DURATION)), "main_off"))
    return Script(tuple(actions))


@st.composite
def leads(draw: st.DrawFn) -> scenarios.Scenario:
    kind = draw(st.sampled_from(("sinusoid", "brake", "cut")))
    if kind == "sinusoid":
        a, t = draw(st.sampled_from((6.0, 9.0, 12.0))), draw(st.sampled_from((10.0, 20.0, 30.0)))
        return scenarios.sinusoid(a, t, duration=DURATION)
    if kind == "brake":
        rate = draw(st.floats(2.0, 12.0))
        return scenarios.sudden_brake(6.0, 20.0, rate, brake_time=draw(st.floats(5.0, 40.0)),
                                      duration=DURATION)  # fmt: skip
    speed = draw(st.floats(8.0, 25.0))
    ref = 5.0 + 2.2 * speed + 40.0  # start well inside the envelope
    new_gap = draw(st.floats(0.6 * ref, 3.0 * ref))
    return cut("cut", speed, ref, draw(st.floats(10.0, 40.0)), new_gap,
               draw(st.floats(0.0, 30.0)), DURATION)  # fmt: skip


def arrived_outside(acc: ACCController, trace: Trace, lead: scenarios.Scenario) -> bool:
    """Whether a cut-in put the new car where the proved invariant does not hold (an
    overriding driver may have closed on the old lead, so a cut-in generated inside the
    envelope of a constant ego speed can arrive at any gap, even overlapping the ego).
    The claim does not cover such a state; what it requires there is checked: in the
    first period after the cut the ACC warns (FCW), requests the take-over and brakes at
    ``safe.emergency_brake`` -- or the new car overlaps the ego already (gap <= 0)."""
    if not isinstance(lead, Traffic) or len(lead.times) < 2:
        return False
    k = round(lead.times[1] / CONFIG.control.period)
    if k >= len(trace.gap):
        return False
    if trace.gap[k] <= 0.0:
        return True
    r = acc.records[k]
    if r.inside:
        return False
    if r.state in (State.SPEED, State.FOLLOW):
        assert r.fcw and r.take_over and r.request == -CONFIG.safe.emergency_brake, r
    return True


def check(driver: Script, lead: scenarios.Scenario, lag: str) -> None:
    acc = ACCController(CONFIG, driver)
    trace = simulate(acc, lead, CONFIG, World.inside(CONFIG, sensor="bias", lag=lag))
    if trace.collided and arrived_outside(acc, trace, lead):
        reject()  # outside the claim; the response it requires was checked above
    assert not trace.collided, (lead.name, driver)
    for r, v in zip(acc.records, trace.ego_speed, strict=False):
        if r.state in (State.SPEED, State.FOLLOW):
            assert r.request <= CONFIG.acc.comfort(v - CONFIG.uncertainty.ego_speed_error)[0] + 1e-6


@settings(max_examples=6, deadline=None)
@given(drivers(), leads(), st.sampled_from(("max", "min")))
def test_no_collision_with_random_drivers(
    driver: Script, lead: scenarios.Scenario, lag: str
) -> None:
    check(driver, lead, lag)


# The test above with 300 examples (-m slow): hypothesis takes its settings per test.
@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(drivers(), leads(), st.sampled_from(("max", "min")))
def test_no_collision_with_random_drivers_long(
    driver: Script, lead: scenarios.Scenario, lag: str
) -> None:
    check(driver, lead, lag)
