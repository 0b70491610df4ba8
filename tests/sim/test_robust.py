"""Robust safety (issue 7): random lead behaviour and random uncertainty inside the
declared bounds never collide; outside them collisions can occur.

Hypothesis draws a lead profile (piecewise constant accelerations, then an instant stop
or a hard brake at a random instant) and a world inside the default declared bounds: a
true lag in [actuator_lag_min, actuator_lag_max], a latency up to ``latency`` (fixed or
random per request), and sensor error up to each bound (uniform noise, worst-case bias
or adversarial sign-switching), every seed drawn too.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from safeacc import Config, simulate
from safeacc.sim import scenarios
from safeacc.sim.world import SensorError, World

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
    braked = [
        max(base.lead(min(t, when))[1] - rate * max(t - when, 0.0), 0.0) for t in grid
    ]
    return scenarios.from_profile(grid, braked, initial_gap=base.initial_gap, name="hard brake")


@st.composite
def worlds_inside(draw: st.DrawFn) -> World:
    """A world the default declared bounds admit."""
    frac = st.floats(0.0, 1.0)
    return World(
        actuator_lag=draw(st.floats(U.actuator_lag_min, U.actuator_lag_max)),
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
    """The same controller in a world beyond its bounds (latency 0.3 s against 0.1, lag
    0.8 s against 0.5, the gap read 2 m long) collides behind a lead that stops dead."""
    lead = scenarios.with_instant_stop(scenarios.sinusoid(6.0, 20.0, duration=60.0), 25.0)
    beyond = World(
        actuator_lag=0.8,
        latency=0.3,
        sensor=SensorError(kind="bias", gap=2.0, ego_speed=0.2, ego_accel=0.5),
        initial_request=CONFIG.vehicle.max_accel,
    )
    assert not simulate("hybrid", lead, CONFIG, World.inside(CONFIG)).collided
    assert simulate("hybrid", lead, CONFIG, beyond).collided
