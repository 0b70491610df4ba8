"""The price of robustness (issue 7.7): what each declared uncertainty bound costs.

The paper's evaluation is an idealisation: exact measurements, no latency, the actuator
lag known exactly.  ``[uncertainty]`` (:class:`safeacc.core.config.UncertaintyConfig`)
declares realistic bounds the controllers must honour.  This study runs the Safe and
Hybrid controllers (the MPC ignores ``[uncertainty]``) on the 9 nominal scenarios under

* the idealisation: every error and the latency 0, the lag range the point
  ``vehicle.actuator_lag``;
* the default bounds: ``UncertaintyConfig()``'s measurement, latency and lag bounds as
  declared (the car's brakes and the road, ``brake_min`` and the grades, stay the
  evaluated configuration's: they describe the car, not what it measures);
* each default bound alone on top of the idealisation (latency, gap error, ego speed
  error, ego acceleration error, lead speed error, the lag range),

and both controllers on the 27 out-of-nominal scenarios under the idealisation and the
default bounds.  Every configuration is built with ``Config.replace(uncertainty=...)``
from the evaluated one, so the rest (levels, rates, reading, MPC) is unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from safeacc.core.config import Config, UncertaintyConfig
from safeacc.paper.evaluate import AMPLITUDES, BRAKE_RATES, PERIODS, Run
from safeacc.sim.scenarios import sinusoid, sudden_brake

STUDY = "robustness"
CONTROLLERS = ("safe", "hybrid")
IDEALISATION = "idealisation"
DEFAULT_BOUNDS = "default bounds"
ERRORS = ("latency", "gap_error", "ego_speed_error", "ego_accel_error", "lead_speed_error")
"""The [uncertainty] keys that are 0 in the idealisation."""
UNITS = {
    "latency": "s",
    "gap_error": "m",
    "ego_speed_error": "m/s",
    "ego_accel_error": "m/s^2",
    "lead_speed_error": "m/s",
}


def idealisation(config: Config) -> Config:
    """``config`` with the paper's idealisation: no error, no latency, the lag exact."""
    tau = config.vehicle.actuator_lag
    values: dict[str, float] = dict.fromkeys(ERRORS, 0.0)
    values.update(actuator_lag_min=tau, actuator_lag_max=tau)
    return config.replace(uncertainty=values)


def default_bounds(config: Config) -> Config:
    """``config`` with the default measurement, latency and lag bounds of ``[uncertainty]``
    (``UncertaintyConfig()``'s :data:`ERRORS` and lag range; the brakes and grades stay).

    Raises :class:`safeacc.ConfigError` when the default lag range does not contain
    ``vehicle.actuator_lag``.
    """
    bounds = UncertaintyConfig()
    keys = (*ERRORS, "actuator_lag_min", "actuator_lag_max")
    return config.replace(uncertainty={k: getattr(bounds, k) for k in keys})


def configurations(config: Config) -> list[tuple[str, Config]]:
    """(label, configuration) of the study: idealisation, default bounds, each bound alone."""
    ideal = idealisation(config)
    bounds = UncertaintyConfig()
    out = [(IDEALISATION, ideal), (DEFAULT_BOUNDS, default_bounds(config))]
    for key in ERRORS:
        value = getattr(bounds, key)
        out.append((f"{key} {value:g} {UNITS[key]} alone", ideal.replace(uncertainty={key: value})))
    lo, hi = bounds.actuator_lag_min, bounds.actuator_lag_max
    out.append(
        (
            f"actuator lag range [{lo:g}, {hi:g}] s alone",
            ideal.replace(uncertainty={"actuator_lag_min": lo, "actuator_lag_max": hi}),
        )
    )
    return out


def out_of_nominal_labels() -> tuple[str, str]:
    """The configurations also run on the 27 out-of-nominal scenarios."""
    return (IDEALISATION, DEFAULT_BOUNDS)


def build_jobs(config: Config) -> list[Run]:
    """Safe and Hybrid on the nominal grid per configuration; out of nominal for two."""
    nominal = [sinusoid(a, t) for a in AMPLITUDES for t in PERIODS]
    braking = [sudden_brake(a, t, r) for r in BRAKE_RATES for a in AMPLITUDES for t in PERIODS]
    jobs = []
    for label, cfg in configurations(config):
        grid = nominal + (braking if label in out_of_nominal_labels() else [])
        jobs += [Run(c, s, cfg, study=STUDY, variant=label) for s in grid for c in CONTROLLERS]
    return jobs


@dataclass(frozen=True)
class Row:
    """One configuration and controller: nominal means and out-of-nominal collisions."""

    label: str
    controller: str
    performance: float
    """Mean M_p over the 9 nominal scenarios."""
    occupancy: float
    """Mean M_o [1/m] (NaN if a nominal run collided)."""
    comfort: float
    """Mean M_c [s^4/m^2]."""
    shares: dict[str, float]
    """Mean time share per mode."""
    min_gap: float
    """Smallest gap [m] over the nominal runs."""
    collisions: int | None
    """Out-of-nominal collisions (of 27), None where not run."""


def summarise(records: Sequence[dict[str, Any]]) -> list[Row]:
    """One row per configuration and controller, in :func:`configurations` order."""
    mine = [r for r in records if r.get("study") == STUDY]
    labels: list[str] = []
    for r in mine:
        if r["variant"] not in labels:
            labels.append(r["variant"])
    rows = []
    for label in labels:
        for c in CONTROLLERS:
            rs = [r for r in mine if r["variant"] == label and r["controller"] == c]
            nom = [r["metrics"] for r in rs if r["scenario"]["kind"] == "nominal"]
            off = [r["metrics"] for r in rs if r["scenario"]["kind"] == "out_of_nominal"]
            if not nom:
                continue
            rows.append(
                Row(
                    label=label,
                    controller=c,
                    performance=float(np.mean([m["performance"] for m in nom])),
                    occupancy=float(np.mean([m["occupancy"] for m in nom])),
                    comfort=float(np.mean([m["comfort"] for m in nom])),
                    shares={
                        k: float(np.mean([m["time_share"][k] for m in nom]))
                        for k in ("mpc", "safe", "vmax")
                    },
                    min_gap=float(min(m["min_gap"] for m in nom)),
                    collisions=sum(m["collided"] for m in off) if off else None,
                )
            )
    return rows
