"""The robustness margin: the smallest uncertainty beyond the declared bounds that breaks
the Hybrid (issue 10, item 1).

The controller is proved safe for every world inside its declared ``[uncertainty]``
(README, "What is proved").  This search asks how far outside that class the world must
go before a collision happens, one bound at a time: the world is the worst one the
declared bounds admit (:meth:`safeacc.sim.world.World.inside`: every sensor error biased at
its bound, the largest lag, the full latency, a full-throttle request in flight at the
start), except that one bound is exceeded by an *excess* e >= 0:

* ``latency``: the requests arrive L + e late;
* ``gap_error``, ``ego_speed_error``, ``ego_accel_error``, ``lead_speed_error``: that
  sensor's bias is the declared bound + e;
* ``actuator_lag``: the true lag is actuator_lag_max + e.

The scenarios are the campaign's worst (the smallest gaps it found, replayed in the
exceeded world) plus start states at the controller's own v_max boundary behind a car
that has just stopped dead (the negative controls' situation, :mod:`safeacc.proofs.negative`).
For each bound the excess doubles from ``STEP`` (a fraction of that bound's default
value) until a run collides, then a bisection narrows it to ``TOLERANCE`` of the
bracket; the answer is the first excess found to collide (an upper bound on the true
margin over these scenarios) and the largest found safe.  A bound that never breaks up
to ``MAX_FACTOR`` times its default value is reported as such (the lead speed's error,
for instance, enters no safety decision).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from safeacc.core.config import Config, UncertaintyConfig
from safeacc.core.hybrid import DecisionParams, measured_vmax
from safeacc.sim.executors import Executor
from safeacc.sim.scenarios import Scenario, from_profile
from safeacc.sim.simulation import simulate
from safeacc.sim.world import BOUNDS, World

STEP = 0.25
"""First excess tried, as a fraction of the bound's default value."""
MAX_FACTOR = 8.0
"""Largest excess tried, as a multiple of the bound's default value."""
TOLERANCE = 0.05
"""The bisection stops when the bracket is this fraction of the bound's default value."""
BOUNDARY_SPEEDS = (10.0, 20.0, 30.0)
"""[m/s]: measured speeds of the boundary starts."""


def default_value(bound: str) -> float:
    """The bound's default value (the unit its excess is counted in) [SI unit]."""
    u = UncertaintyConfig()
    if bound == "actuator_lag":
        return u.actuator_lag_max
    return float(getattr(u, bound))


def boundary_starts(config: Config) -> list[Scenario]:
    """Behind a car that has just stopped dead, at the measured speeds of
    :data:`BOUNDARY_SPEEDS`, each at the gap where it is the controller's v_max."""
    p = DecisionParams.from_config(config)
    out: list[Scenario] = []
    for speed in BOUNDARY_SPEEDS:
        lo, hi = 0.0, 2000.0
        for _ in range(60):  # bisection: v_max grows with the gap
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if measured_vmax(p, mid, speed, 0.0) < speed else (lo, mid)
        out.append(
            from_profile(
                [0.0, 30.0],
                [0.0, 0.0],
                initial_gap=hi,
                initial_ego_speed=speed,
                name=f"boundary start at {speed:g} m/s",
            )
        )
    return out


@dataclass(frozen=True)
class _Trial:
    controller: str
    scenario: Scenario
    config: Config
    world: World


def _collides(trial: _Trial) -> bool:
    return simulate(trial.controller, trial.scenario, trial.config, trial.world).collided


def _breaks(
    controller: str,
    scenarios: Sequence[Scenario],
    config: Config,
    bound: str,
    excess: float,
    executor: Executor,
) -> int | None:
    """Index of the first scenario that collides in the exceeded world, or None."""
    w = World.beyond(config, bound, excess)
    hits = list(executor.map(_collides, [_Trial(controller, s, config, w) for s in scenarios]))
    return next((i for i, hit in enumerate(hits) if hit), None)


def margin(
    config: Config,
    scenarios: Sequence[Scenario],
    executor: Executor,
    controller: str = "hybrid",
    bounds: Sequence[str] = BOUNDS,
) -> dict[str, dict[str, Any]]:
    """Per bound: the declared value, the excess found safe and the first found to
    collide (with the scenario), in the bound's SI unit (module docstring)."""
    everything = [*boundary_starts(config), *scenarios]
    out: dict[str, dict[str, Any]] = {}
    u = config.uncertainty
    for bound in bounds:
        unit = default_value(bound)
        declared = u.actuator_lag_max if bound == "actuator_lag" else float(getattr(u, bound))
        entry: dict[str, Any] = {"declared": declared, "unit": unit}
        inside = _breaks(controller, everything, config, bound, 0.0, executor)
        entry["collides_inside_the_bounds"] = inside is not None
        safe, broken, which = 0.0, None, inside
        excess = STEP * unit
        while inside is None and excess <= MAX_FACTOR * unit:
            which = _breaks(controller, everything, config, bound, excess, executor)
            if which is not None:
                broken = excess
                break
            safe, excess = excess, 2.0 * excess
        while broken is not None and broken - safe > TOLERANCE * unit:
            mid = 0.5 * (safe + broken)
            hit = _breaks(controller, everything, config, bound, mid, executor)
            if hit is None:
                safe = mid
            else:
                broken, which = mid, hit
        entry["safe_excess"] = safe
        entry["breaking_excess"] = broken
        entry["breaking_value"] = None if broken is None else declared + broken
        entry["breaking_scenario"] = None if which is None else everything[which].name
        out[bound] = entry
    return out
