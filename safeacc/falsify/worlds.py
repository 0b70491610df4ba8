"""The falsifier's worlds (issue 13): with ``Context.world = "declared"`` every scenario
also draws the world it runs in, inside the declared bounds (``[uncertainty]``), as more
coordinates of the unit cube (:data:`PARAMS`): the random mode samples them, the CMA-ES
search moves them with the lead's.

* the true actuator lag, changing inside [actuator_lag_min, actuator_lag_max]: by the
  direction of the actuator (``rise`` while it rises, ``fall`` while it falls: any two
  values of the range, the worst case rise = min, fall = max among them), drawn anew every
  period, :data:`SEGMENTS` values held in turn over the run, or constant;
* the road: a constant grade in [grade_min, grade_max], tyres delivering a deceleration
  between brake_min and vehicle.max_brake;
* the sensors: every error at its declared bound, biased (each channel's optimistic
  sign), switching sign at random (adversarial) or uniform;
* the latency: the declared one, fixed, or random up to it.

``"model"`` is the model's own world (exact measurements, the model's lag, a flat road
with unlimited friction): the paper's.  Both run on the batched simulator (each
scenario's world is its own: :func:`world`, rebuilt in the worker from the spec).
"""

from __future__ import annotations

import numpy as np

from safeacc.core.config import Config
from safeacc.falsify.families import Param, ScenarioSpec
from safeacc.sim.world import LagModel, Road, SensorError, World

WORLDS = ("declared", "model")
"""``Context.world``: the declared bounds (drawn per scenario), or the model's own."""
SEGMENTS = 4
"""Lag values of the ``segments`` lag (each held for a quarter of the run)."""
LAGS = ("direction", "random", "segments", "constant")
SENSORS = ("bias", "adversarial", "uniform")
LATENCIES = ("fixed", "random")
PREFIX = "world_"
"""The world's entries of a spec's ``params`` start with this."""


def params(config: Config) -> tuple[Param, ...]:
    """The world's coordinates for ``config``'s declared bounds, in unit-cube order
    (``Context.world`` of a campaign in the declared world)."""
    u = config.uncertainty
    lo, hi = u.actuator_lag_min, u.actuator_lag_max
    return (
        Param(PREFIX + "lag", 0.0, 1.0, choices=LAGS),
        Param(PREFIX + "lag_rise", lo, hi, "s"),
        Param(PREFIX + "lag_fall", lo, hi, "s"),
        *(Param(f"{PREFIX}lag_{k}", lo, hi, "s") for k in range(SEGMENTS)),
        Param(PREFIX + "grade", u.grade_min, u.grade_max, "rise over run"),
        Param(
            PREFIX + "friction", u.brake_min, max(u.brake_min, config.vehicle.max_brake), "m/s^2"
        ),
        Param(PREFIX + "sensor", 0.0, 1.0, choices=SENSORS),
        Param(PREFIX + "latency", 0.0, 1.0, choices=LATENCIES),
    )


def world(spec: ScenarioSpec, config: Config) -> World | None:
    """The World of ``spec`` (None: the model's own, a spec without world entries),
    seeded by the spec's (seed, index) (:func:`world_seed`): the same for any executor."""
    values = spec.params
    seed = world_seed(spec.seed, spec.index)
    if PREFIX + "lag" not in values:
        return None
    u = config.uncertainty
    kind = str(values[PREFIX + "lag"])
    rise, fall = float(values[PREFIX + "lag_rise"]), float(values[PREFIX + "lag_fall"])
    constant: float | None = None
    lag: LagModel | None = None
    if kind == "direction":
        lag = LagModel("direction", rise=rise, fall=fall)
    elif kind == "random":
        lag = LagModel("random", low=min(rise, fall), high=max(rise, fall), seed=seed)
    elif kind == "segments":
        duration = spec.scenario().duration
        periods = max(int(np.ceil(duration / config.control.period / SEGMENTS)), 1)
        held = [float(values[f"{PREFIX}lag_{k}"]) for k in range(SEGMENTS)]
        lag = LagModel("sequence", values=tuple(v for v in held for _ in range(periods)))
    else:
        constant = rise
    grade = float(values[PREFIX + "grade"])
    return World(
        actuator_lag=constant,
        lag=lag,
        road=Road(grade_low=grade, grade_high=grade, friction=float(values[PREFIX + "friction"])),
        latency=u.latency,
        latency_model=str(values[PREFIX + "latency"]),
        latency_seed=seed,
        sensor=SensorError(
            kind=str(values[PREFIX + "sensor"]),
            gap=u.gap_error,
            ego_speed=u.ego_speed_error,
            ego_accel=u.ego_accel_error,
            lead_speed=u.lead_speed_error,
            seed=seed,
        ),
    )


def world_seed(seed: int | None, index: int | None) -> int:
    """The seed of a spec's world, from its (seed, index): the same for every executor."""
    state = np.random.SeedSequence([seed or 0, index or 0, 13]).generate_state(1)[0]
    return int(state % (2**31 - 1))
