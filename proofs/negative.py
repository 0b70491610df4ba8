"""Negative controls: a world beyond the declared uncertainty must break the proofs.

For each declared bound, :func:`control` lets the world exceed it by ``amount`` (the
latency, one sensor error, the lag range at either end, the grade or the brakes) while
the controller keeps declaring the configuration's value, proves the world-dependent
obligations for that world, and replays the situation in the simulator with the world's
uncertainty applied (bias at the world's error bounds, its lag, its latency, a full-
throttle request in flight): the declared controller, put at its own admissibility
boundary at speed behind a car that has just stopped dead, collides. The lead speed
error is the exception: v_max assumes the lead may stop dead, so no safety obligation
depends on it, no counterexample exists, and the replay does not collide
(``tests/proofs/test_proofs.py`` checks both).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction

from safeacc.core.config import GRAVITY, Config
from safeacc.core.hybrid import DecisionParams, state_bounds
from safeacc.core.uncertainty import Measured
from safeacc.core.vmax import v_max
from safeacc.proofs import closed_loop, controller, glue, plant
from safeacc.proofs.core import COUNTEREXAMPLE, Obligation, Query, Result, prove
from safeacc.proofs.replay import FirstRequest
from safeacc.proofs.symbols import exact
from safeacc.proofs.world import World
from safeacc.sim import scenarios
from safeacc.sim.simulation import simulate
from safeacc.sim.world import BOUNDS
from safeacc.sim.world import World as SimWorld

# A table, one obligation a row: its rows are alike by design.
WORLD_OBLIGATIONS = (
    ("5a", plant.discretised_contract),
    ("5b", plant.differential_conditions),
    ("5f", plant.switches),
    ("5k", plant.next_start),
    ("5g", controller.bounds_sound),
    ("5h", controller.speeds_sound),
    ("5i", controller.reach_monotone),
    ("5j", closed_loop.reach_split),
    ("5d", closed_loop.one_period),
    ("5n", closed_loop.recovery),
    ("5o", closed_loop.lead_stop_point),
    ("5p", closed_loop.gap_barrier),
    ("7a", glue.propagated),
)
"""The obligations whose assumptions describe the world."""


@dataclass
class Control:
    """The outcome of one negative control."""

    bound: str
    amount: float
    results: list[Result]
    collided: bool
    replay: str

    @property
    def refuted(self) -> bool:
        """True when some obligation has a counterexample in the world beyond the bound."""
        return any(r.status == COUNTEREXAMPLE for r in self.results)


def proof_world(config: Config, bound: str, amount: float) -> World:
    """The proofs' world: the declared one with ``bound`` (one of
    :data:`safeacc.sim.world.BOUNDS`) exceeded by ``amount`` [its SI unit]."""
    world = World.declared(config)
    x = Fraction(repr(amount))
    changed = {
        "latency": {"latency": world.latency + x},
        "gap_error": {"gap_error": world.gap_error + x},
        "ego_speed_error": {"speed_error": world.speed_error + x},
        "ego_accel_error": {"accel_error": world.accel_error + x},
        # enters only the room before the car ahead's stopping point (5g, 7a): refuted only
        # when uncertainty.lead_brake_max bounds the car ahead's braking
        "lead_speed_error": {"lead_speed_error": world.lead_speed_error + x},
        "actuator_lag": {"lag_max": world.lag_max + x},
        "actuator_lag_min": {"lag_min": max(world.lag_min - x, Fraction(1, 1000))},
        "grade": {"push": world.push + exact(GRAVITY) * x},
        "brake": {"friction": max(world.friction - x, Fraction(1, 10))},
    }[bound]
    return dataclasses.replace(world, **changed)


def _boundary_gap(config: Config, speed: float, accel: float) -> float:
    """The measured gap [m] at which ``speed`` is the declared controller's v_max, for the
    measured acceleration ``accel``."""
    p = DecisionParams.from_config(config)
    lo, hi = 0.0, 1000.0
    for _ in range(80):  # bisection: v_max grows with the gap
        mid = 0.5 * (lo + hi)
        if v_max(state_bounds(p, Measured(mid, speed, accel, 0.0)), speed, p.vmax) < speed:
            lo = mid
        else:
            hi = mid
    return hi


def replay(
    config: Config,
    world: SimWorld,
    speeds: tuple[float, ...] = (10.0, 20.0, 30.0),
    braking: bool = False,
) -> tuple[bool, str]:
    """(collided, description): the declared Hybrid at its boundary in ``world``, the car
    at full throttle (read low by the bias), or with ``braking`` at full braking (then
    asked for full throttle: where an apply faster than declared gains speed)."""
    s = world.sensor
    top = -config.safe.emergency_brake if braking else config.vehicle.max_accel
    accel_m = top - s.ego_accel
    lines, collided = [], False
    for speed_m in speeds:
        gap_m = _boundary_gap(config, speed_m, accel_m)
        true_gap = gap_m - s.gap
        true_speed = speed_m + s.ego_speed
        sc = scenarios.from_profile(
            [0.0, 30.0], [0.0, 0.0], initial_gap=true_gap, initial_ego_speed=true_speed,
            name="negative control", initial_ego_accel=top,
        )  # fmt: skip
        trace = simulate(FirstRequest(config, config.vehicle.max_accel), sc, config, world)
        collided |= trace.collided
        what = (
            f"COLLISION at t = {trace.collision_time:.2f} s"
            if trace.collided
            else f"no collision, smallest gap {float(trace.gap.min()):.3f} m"
        )
        lines.append(f"from {speed_m:g} m/s measured at the boundary gap {gap_m:.2f} m: {what}")
    return collided, "; ".join(lines)


def _in_world(build: Callable[[Config, World], Query], world: World, config: Config) -> Query:
    return build(config, world)


def control(config: Config, bound: str, amount: float, timeout_s: float = 60.0) -> Control:
    """Run the negative control for ``bound`` exceeded by ``amount`` (module docstring)."""
    if bound not in BOUNDS:
        raise ValueError(f"bound must be one of {', '.join(BOUNDS)}, got {bound!r}")
    world = proof_world(config, bound, amount)
    results = []
    for number, build in WORLD_OBLIGATIONS:
        ob = Obligation(number, build.__name__, functools.partial(_in_world, build, world))
        results.append(prove(ob, config, timeout_s))
    beyond = SimWorld.beyond(config, bound, amount)
    collided, text = replay(config, beyond, braking=bound == "actuator_lag_min")
    return Control(bound, amount, results, collided, text)
