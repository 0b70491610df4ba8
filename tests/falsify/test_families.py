"""Scenario families: the lead never reverses, starts are inside the invariant, specs replay."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from safeacc.core import hybrid
from safeacc.core.config import Config
from safeacc.falsify.families import (
    FAMILIES,
    MAX_LEAD_SPEED,
    PARAMETRIC,
    Context,
    ScenarioSpec,
    decode,
    lead_brakes_beyond,
    load_cycles,
    parameters,
    sample,
)
from safeacc.sim.scenarios import ScenarioError

CONFIG = Config()
CTX = Context(CONFIG)


def _unit_points(name: str) -> st.SearchStrategy[list[float]]:
    dim = len(parameters(name, CTX))
    return st.lists(st.floats(0.0, 1.0), min_size=dim, max_size=dim)


def _check_lead(spec: ScenarioSpec) -> None:
    sc = spec.scenario()
    t = np.linspace(0.0, sc.duration, 1201)
    lead = np.array([sc.lead(x) for x in t])
    pos, speed = lead[:, 0], lead[:, 1]
    assert (speed >= 0.0).all() and (speed <= MAX_LEAD_SPEED).all()
    steps = np.diff(pos)
    if spec.family == "cut_in":  # a different car from the cut-in on: check each one
        cut = float(spec.params["cut_time"])
        steps = steps[(t[1:] < cut) | (t[:-1] >= cut)]
    assert (steps >= -1e-9).all(), "the lead reversed"
    if spec.family != "cut_in":  # the position integrates the speed (midpoint rule)
        v_mid = np.array([sc.lead(x)[1] for x in (t[:-1] + t[1:]) / 2.0])
        smooth = np.ones(steps.size, dtype=bool)
        if spec.params["event"] == "stop":  # the speed jumps to 0 inside one interval
            smooth = (t[1:] < sc.stop_time) | (t[:-1] > sc.stop_time)
        assert np.allclose(steps[smooth], (v_mid * np.diff(t))[smooth], atol=0.05)


@pytest.mark.parametrize("name", PARAMETRIC)
@given(data=st.data())
def test_lead_never_reverses_and_start_is_inside_the_invariant(
    name: str, data: st.DataObject
) -> None:
    x = data.draw(_unit_points(name))
    spec = decode(name, x, CTX)
    _check_lead(spec)
    p = hybrid.DecisionParams.from_config(CONFIG)
    s = spec.start
    assert 0.0 <= s.speed < hybrid.measured_vmax(p, s.gap, s.speed, s.accel) or s.speed == 0.0
    assert s.speed <= CONFIG.mpc.max_speed


def test_sampling_is_a_function_of_seed_and_index() -> None:
    a = [sample(7, i, CTX) for i in range(12)]
    b = [sample(7, i, CTX) for i in reversed(range(12))][::-1]
    assert a == b
    assert [s.family for s in a[: len(PARAMETRIC)]] == list(PARAMETRIC)
    assert sample(7, 3, CTX) != sample(8, 3, CTX)


def _roundtrip(spec: ScenarioSpec) -> ScenarioSpec:
    return ScenarioSpec.from_json(json.loads(json.dumps(spec.to_json())))


def _same_lead(a: ScenarioSpec, b: ScenarioSpec) -> None:
    sa, sb = a.scenario(), b.scenario()
    assert sa.duration == sb.duration and sa.initial_gap == sb.initial_gap
    assert sa.initial_ego_speed == sb.initial_ego_speed
    assert sa.initial_ego_accel == sb.initial_ego_accel
    for t in np.linspace(0.0, sa.duration, 997):
        assert sa.lead(t) == sb.lead(t)


def test_specs_replay_exactly_through_json() -> None:
    for i in range(3 * len(PARAMETRIC)):
        spec = sample(11, i, CTX)
        back = _roundtrip(spec)
        assert back == spec
        _same_lead(spec, back)


def test_drive_cycle_windows_embed_their_samples(drive_cycles: Path) -> None:
    ctx = Context(CONFIG, load_cycles(drive_cycles))
    names = ("drive_cycle",)
    for i in range(6):
        spec = sample(2, i, ctx, names)
        src = spec.source
        assert src is not None and src["cycle"] in {c.name for c in ctx.cycles}
        assert src["time_s"][0] == 0.0 and src["time_s"][-1] <= 181.0
        _check_lead(spec)
        back = _roundtrip(spec)
        assert back == spec
        _same_lead(spec, back)  # rebuilt without the data folder


def test_cut_in_is_on_the_sample_grid_and_jumps_closer() -> None:
    names = ("cut_in",)
    for i in range(20):
        spec = sample(4, i, CTX, names)
        cut = float(spec.params["cut_time"])
        k = round(cut / CONFIG.control.period)
        assert cut == k * CONFIG.control.period  # exactly the simulator's t
        sc = spec.scenario()
        before = sc.lead(cut - 1e-6)[0]
        assert sc.lead(cut)[0] == pytest.approx(before - float(spec.params["cut_back"]), abs=1e-3)


def test_events_stop_or_brake_the_lead() -> None:
    x = [0.5] * len(parameters("sinusoid", CTX))
    names = [p.name for p in parameters("sinusoid", CTX)]
    x[names.index("amplitude_fraction")] = 0.0  # steady lead at 16 m/s
    x[names.index("event_time")] = 20.0 / 45.0
    x[names.index("event")] = 0.9  # stop
    stop = decode("sinusoid", x, CTX).scenario()
    assert stop.lead(19.9)[1] == pytest.approx(16.0)
    assert stop.lead(20.0)[1] == 0.0 and stop.lead(50.0)[1] == 0.0
    x[names.index("event")] = 0.5  # brake
    x[names.index("brake_rate")] = (4.0 - 1.0) / 29.0
    brake = decode("sinusoid", x, CTX).scenario()
    assert brake.lead(21.0)[1] == pytest.approx(12.0)
    assert brake.lead(21.0)[2] == pytest.approx(-4.0)
    assert brake.lead(30.0)[1] == 0.0
    assert brake.duration >= 24.0 + 15.0


def test_bad_input_is_refused_with_the_reason() -> None:
    with pytest.raises(ScenarioError, match="unknown scenario family"):
        decode("zigzag", [0.5], CTX)
    with pytest.raises(ScenarioError, match="expected 10 coordinates"):
        decode("sinusoid", [0.5, 0.5], CTX)
    with pytest.raises(ScenarioError, match=r"must be in \[0, 1\]"):
        decode("sinusoid", [1.5] * 10, CTX)
    with pytest.raises(ScenarioError, match="needs drive cycles"):
        parameters("drive_cycle", CTX)
    with pytest.raises(ScenarioError, match="missing or malformed"):
        ScenarioSpec.from_json({"family": "sinusoid"})
    assert set(FAMILIES) == {*PARAMETRIC, "drive_cycle"}


def test_a_lead_braking_beyond_a_declared_bound_is_outside_the_class() -> None:
    """lead_brakes_beyond: the sinusoid's instant stop and a 12 m/s^2 brake are beyond 10
    m/s^2, a 4 m/s^2 brake is not, and without a bound nothing is; a cut-in's jump to a
    slower car is not a brake."""
    x = [0.5] * len(parameters("sinusoid", CTX))
    names = [p.name for p in parameters("sinusoid", CTX)]
    x[names.index("amplitude_fraction")] = 0.0  # steady lead at 16 m/s
    x[names.index("event_time")] = 20.0 / 45.0
    period = CONFIG.control.period
    x[names.index("event")] = 0.9  # stop
    stop = decode("sinusoid", x, CTX)
    assert lead_brakes_beyond(stop, 10.0, period)
    assert not lead_brakes_beyond(stop, 0.0, period)
    x[names.index("event")] = 0.5  # brake
    for rate, beyond in ((4.0, False), (9.9, False), (12.0, True)):
        x[names.index("brake_rate")] = (rate - 1.0) / 29.0
        assert lead_brakes_beyond(decode("sinusoid", x, CTX), 10.0, period) == beyond, rate
    for i in range(20):
        spec = sample(4, i, CTX, ("cut_in",))
        if spec.params["event"] == "none":  # the new car brakes at 6 m/s^2 at most
            assert not lead_brakes_beyond(spec, 10.0, period), spec.params
    # found by a campaign: the new car stops dead 0.033 s after its cut-in, in the period
    # right after the jump, which must not be skipped with it
    cut_stop = {"lead_speed": 9.9, "cut_time": 19.7, "cut_back": 32.7, "cut_speed": 34.7,
                "cut_accel": 0.77, "event": "stop", "event_time": 0.033,
                "brake_rate": 25.5}  # fmt: skip
    spec = sample(4, 0, CTX, ("cut_in",))
    spec = dataclasses.replace(spec, params={**spec.params, **cut_stop})
    assert lead_brakes_beyond(spec, 10.0, period)
    spec = dataclasses.replace(spec, params={**spec.params, "event": "none"})
    assert not lead_brakes_beyond(spec, 10.0, period)
