"""Robust safety (issue 7): random lead behaviour and random uncertainty inside the
declared bounds never collide; outside them collisions can occur.

Hypothesis draws a lead profile (piecewise constant accelerations, then an instant stop
or a hard brake at a random instant) and a world inside the default declared bounds: a
true lag in [actuator_lag_min, actuator_lag_max], a latency up to ``latency`` (fixed or
random per request), and sensor error up to each bound (uniform noise, worst-case bias
or adversarial sign-switching), every seed drawn too.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from safeacc import Config, simulate
from safeacc.proofs import negative
from safeacc.sim import scenarios
from safeacc.sim.world import LagModel, Road, SensorError, World

CONFIG = Config()
U = CONFIG.uncertainty


@st.composite
def leads(draw: st.DrawFn) -> scenarios.Scenario:
    """A lead that never reverses: speed samples every 2 s, then a stop (dead or hard)."""
    n = draw(st.integers(3, 12))
    v0 = draw(st.floats(0.0, 30.0))
    speeds = [v0]
    for _ in range(n):
        speeds.append(min(max(speeds[-1] + draw(st.floats(-12.0, 6.0)), 0.0), 35.0))
    times = [2.0 * i for i in range(n + 1)]
    base = scenarios.from_profile(
        times, speeds, initial_gap=draw(st.floats(10.0, 80.0)), name="hypothesis lead"
    )
    when = draw(st.floats(0.0, base.duration))
    if draw(st.booleans()):
        return scenarios.with_instant_stop(base, when)
    grid = np.arange(0.0, base.duration + 15.0, 0.25)
    rate = draw(st.floats(3.0, 30.0))
    braked = [max(base.lead(min(t, when))[1] - rate * max(t - when, 0.0), 0.0) for t in grid]
    return scenarios.from_profile(grid, braked, initial_gap=base.initial_gap, name="hard brake")


LAGS = st.floats(U.actuator_lag_min, U.actuator_lag_max)


@st.composite
def lag_models(draw: st.DrawFn) -> LagModel | None:
    """A lag that changes inside the declared range, or None (the constant lag)."""
    kind = draw(st.sampled_from((None, "direction", "random", "sequence")))
    if kind is None:
        return None
    if kind == "direction":
        return LagModel("direction", rise=draw(LAGS), fall=draw(LAGS))
    if kind == "random":
        low, high = sorted((draw(LAGS), draw(LAGS)))
        return LagModel("random", low=low, high=high, seed=draw(st.integers(0, 2**16)))
    return LagModel("sequence", values=tuple(draw(st.lists(LAGS, min_size=1, max_size=50))))


@st.composite
def worlds_inside(draw: st.DrawFn) -> World:
    """A world the default declared bounds admit."""
    frac = st.floats(0.0, 1.0)
    lag = draw(lag_models())
    return World(
        actuator_lag=draw(LAGS) if lag is None else None,
        lag=lag,
        latency=draw(frac) * U.latency,
        latency_model=draw(st.sampled_from(("fixed", "random"))),
        latency_seed=draw(st.integers(0, 2**16)),
        sensor=SensorError(
            kind=draw(st.sampled_from(("uniform", "bias", "adversarial"))),
            gap=draw(frac) * U.gap_error,
            ego_speed=draw(frac) * U.ego_speed_error,
            ego_accel=draw(frac) * U.ego_accel_error,
            lead_speed=draw(frac) * U.lead_speed_error,
            seed=draw(st.integers(0, 2**16)),
            switch_time=draw(st.floats(0.2, 5.0)),
        ),
        initial_request=draw(st.sampled_from((None, CONFIG.vehicle.max_accel))),
    )


@given(lead=leads(), world=worlds_inside(), controller=st.sampled_from(("hybrid", "safe")))
def test_inside_the_declared_bounds_nothing_collides(lead, world, controller) -> None:
    trace = simulate(controller, lead, CONFIG, world)
    assert not trace.collided, (world, trace.collision_time, float(trace.gap.min()))


def test_outside_the_declared_bounds_collisions_can_occur() -> None:
    """The same controller in a world beyond its bounds (latency 0.5 s against 0.1, lag
    1.0 s against 0.5, the gap read 3 m long, brakes that deliver 4 m/s^2 of the 12
    declared) collides behind a lead that stops dead."""
    lead = scenarios.with_instant_stop(scenarios.sinusoid(6.0, 20.0, duration=60.0), 25.0)
    beyond = World(
        actuator_lag=1.0,
        road=Road(friction=4.0),
        latency=0.5,
        sensor=SensorError(kind="bias", gap=3.0, ego_speed=0.2, ego_accel=0.5),
        initial_request=CONFIG.vehicle.max_accel,
    )
    assert not simulate("hybrid", lead, CONFIG, World.inside(CONFIG)).collided
    assert simulate("hybrid", lead, CONFIG, beyond).collided


@pytest.mark.parametrize(("rise", "fall"), [(0.2, 0.5), (0.2, 0.35), (0.3, 0.5)])
@pytest.mark.parametrize("braking", [False, True])
def test_a_direction_dependent_lag_inside_the_range_does_not_collide(rise, fall, braking):
    """Issue 13, the headline: apply at ``rise``, release at ``fall`` (inside [0.2, 0.5]),
    the declared controller at its own v_max boundary from 10, 20, 30 m/s behind a car
    that stops dead, a full-throttle request in flight (before the fix: 4 of 4 collide)."""
    world = World.beyond(CONFIG, "actuator_lag", 0.0)
    assert world.lag is not None
    world = dataclasses.replace(world, lag=LagModel("direction", rise=rise, fall=fall))
    collided, text = negative.replay(CONFIG, world, braking=braking)
    assert not collided, text


def test_brakes_weaker_than_declared_collide_and_declared_ones_do_not():
    """Issue 13: brakes that deliver three quarters of the declared rate (6 m/s^2 where
    the defaults declare 8; 9 where the paper's 12) collide at the boundary; declaring
    them (and braking at most at that rate in an emergency) does not."""
    rate = 0.75 * CONFIG.uncertainty.brake_min
    wet = Road(friction=rate)
    weak = dataclasses.replace(World.beyond(CONFIG, "actuator_lag", 0.0), road=wet)
    collided, text = negative.replay(CONFIG, weak)
    assert collided, text
    declared = CONFIG.replace(safe={"emergency_brake": rate}, uncertainty={"brake_min": rate})
    world = dataclasses.replace(World.beyond(declared, "actuator_lag", 0.0), road=wet)
    collided, text = negative.replay(declared, world)
    assert not collided, text
