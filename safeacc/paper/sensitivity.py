"""Why our MPC collides 0, 0 and 4 times where the paper's collides 0, 1 and 2 (issue 9.5).

The paper (sections 2.3 and 3.2, Annex A) reports MPC collisions in 0 of 9, 1 of 9 and
2 of 9 out-of-nominal scenarios for a lead braking at 4, 8 and 12 m/s^2.  It does not
give four things our MPC's behaviour there depends on; this study varies each, the MPC
alone on the 27 out-of-nominal scenarios, everything else at the evaluated
configuration:

* ``u_min``: the MPC's lower acceleration bound ``mpc.min_accel`` [m/s^2] (paper eq. 9
  names u_min but gives no value);
* ``onset``: the braking onset time, as a multiple of T (``sudden_brake``'s
  ``brake_time``; 1.25 T, the second speed peak, by default; the paper only says the
  ego "does not know when the sudden braking may occur");
* ``lag``: the actuator lag tau ``vehicle.actuator_lag`` [s], in the plant and in the
  MPC's model together (the paper: tau = 0.3 s, but its plant is a CARLA car);
  ``plant_lag``: the plant's lag alone, the MPC keeping its model's tau;
* ``lead_accel``: the lead's acceleration a_a the MPC's prediction assumes [m/s^2]
  (eq. 6 assumes "the vehicle ahead decelerates at a constant rate a_a" over the
  horizon; safeacc holds the measured lead acceleration): a constant, by wrapping the
  MPC controller so that every observation's ``lead_accel`` is replaced before the
  solve (:class:`LeadAccelMPC`), ``mpc.py`` untouched;
* ``u_min x lag``: the two that move the counts most, together.

Nothing here changes a default; the report says which assumptions give the paper's
counts.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from safeacc.control.controllers import MPCController
from safeacc.control.interface import Command, Controller, Observation
from safeacc.core.config import Config
from safeacc.paper.evaluate import AMPLITUDES, BRAKE_RATES, PERIODS, Run
from safeacc.sim import scenarios

STUDY = "sensitivity"
PAPER_COUNTS = {4.0: 0, 8.0: 1, 12.0: 2}
"""MPC collisions (of 9) per lead braking rate [m/s^2], paper sections 3.2 and Annex A."""
DEFAULT_ONSET = 1.25
"""Braking onset as a multiple of T: ``scenarios.sudden_brake``'s default."""

U_MIN = (-4.0, -5.0, -6.0, -7.0, -8.0, -10.0)
"""[m/s^2]."""
ONSET = (1.0, 1.125, 1.25, 1.375, 1.5)
"""Multiples of T."""
LAG = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8)
"""[s]."""
LEAD_ACCEL = (0.0, -1.0, -2.0, -3.0, -12.0)
"""[m/s^2] assumed constant over the horizon (besides the measured one)."""
GRID_U_MIN = (-6.0, -6.5, -7.0, -8.0)
"""[m/s^2], crossed with :data:`GRID_LAG`."""
GRID_LAG = (0.3, 0.4, 0.5, 0.8)
"""[s]."""


class LeadAccelOverride:
    """A controller that shows ``inner`` every observation with ``lead_accel`` replaced."""

    def __init__(self, inner: Controller, lead_accel: float) -> None:
        self.inner = inner
        self.lead_accel = lead_accel

    def reset(self) -> None:
        self.inner.reset()

    def step(self, observation: Observation) -> Command:
        return self.inner.step(dataclasses.replace(observation, lead_accel=self.lead_accel))


@dataclass(frozen=True)
class LeadAccelMPC:
    """Factory: the MPC Controller predicting the lead at a constant ``lead_accel`` [m/s^2]."""

    lead_accel: float

    def __call__(self, config: Config) -> Controller:
        return LeadAccelOverride(MPCController(config), self.lead_accel)


@dataclass(frozen=True)
class ModelMPC:
    """Factory: the MPC Controller built from ``model`` whatever the plant's configuration."""

    model: Config

    def __call__(self, config: Config) -> Controller:
        del config  # the plant's; the MPC keeps its own model
        return MPCController(self.model)


@dataclass(frozen=True)
class Variant:
    """One assumption: the parameter varied, its value, and how the runs are built."""

    parameter: str
    """"u_min", "onset", "lag", "plant_lag", "lead_accel" or "u_min x lag"."""
    value: str
    """The value as the report prints it (with its unit); empty for the baseline."""
    config: Config
    """The plant's configuration (and the MPC's unless ``make`` says otherwise)."""
    onset: float = DEFAULT_ONSET
    """Braking onset [multiples of T]."""
    make: LeadAccelMPC | ModelMPC | None = None

    @property
    def name(self) -> str:
        """The record's variant label, e.g. "u_min = -4 m/s^2" (or "baseline")."""
        return f"{self.parameter} = {self.value}" if self.value else self.parameter


def with_lag(config: Config, tau: float) -> Config:
    """``config`` with ``vehicle.actuator_lag`` = ``tau`` [s].

    The declared lag range moves with it: a point range (the idealisation) stays the
    point ``tau``; a wider one is widened to contain ``tau``.
    """
    u = config.uncertainty
    if u.actuator_lag_min == u.actuator_lag_max:
        lo = hi = tau
    else:
        lo, hi = min(u.actuator_lag_min, tau), max(u.actuator_lag_max, tau)
    return config.replace(
        vehicle={"actuator_lag": tau},
        uncertainty={"actuator_lag_min": lo, "actuator_lag_max": hi},
    )


def variants(config: Config) -> list[Variant]:
    """Every assumption of the study, on top of ``config`` (the baseline comes first).

    The u_min values stop at what the car can brake (``vehicle.max_brake``): a lower
    bound beyond it is a configuration :func:`safeacc.core.config.validate` refuses
    (the paper's vehicle brakes at 12 m/s^2 and takes all of :data:`U_MIN`).
    """
    out = [Variant("baseline", "", config)]
    u_mins = [u for u in U_MIN if -u <= config.vehicle.max_brake]
    out += [Variant("u_min", f"{u:g} m/s^2", config.replace(mpc={"min_accel": u})) for u in u_mins]
    out += [Variant("onset", f"{k:g} T", config, onset=k) for k in ONSET]
    out += [Variant("lag", f"{tau:g} s", with_lag(config, tau)) for tau in LAG]
    out += [
        Variant("plant_lag", f"{tau:g} s (MPC model {config.vehicle.actuator_lag:g} s)",
                with_lag(config, tau), make=ModelMPC(config))
        for tau in LAG
        if tau != config.vehicle.actuator_lag
    ]  # fmt: skip
    out.append(Variant("lead_accel", "measured", config))
    out += [Variant("lead_accel", f"{a:g} m/s^2", config, make=LeadAccelMPC(a)) for a in LEAD_ACCEL]
    out += [
        Variant("u_min x lag", f"{u:g} m/s^2, {tau:g} s",
                with_lag(config, tau).replace(mpc={"min_accel": u}))
        for u in GRID_U_MIN
        if -u <= config.vehicle.max_brake
        for tau in GRID_LAG
    ]  # fmt: skip
    return out


def scenario(amplitude: float, period: float, rate: float, onset: float) -> scenarios.Scenario:
    """The out-of-nominal scenario with the braking onset at ``onset`` T."""
    return scenarios.sudden_brake(amplitude, period, rate, brake_time=onset * period)


def build_jobs(config: Config) -> list[Run]:
    """The MPC on the 27 out-of-nominal scenarios for every variant."""
    return [
        Run("mpc", scenario(a, t, r, v.onset), v.config, make=v.make, study=STUDY, variant=v.name)
        for v in variants(config)
        for r in BRAKE_RATES
        for a in AMPLITUDES
        for t in PERIODS
    ]


@dataclass(frozen=True)
class Row:
    """One variant's outcome."""

    variant: Variant
    collisions: dict[float, list[tuple[float, float, float]]]
    """Per brake rate [m/s^2]: the (A [m/s], T [s], collision time [s]) that collide."""

    @property
    def counts(self) -> dict[float, int]:
        return {rate: len(hits) for rate, hits in self.collisions.items()}

    @property
    def matches_paper(self) -> bool:
        """The counts are the paper's 0, 1 and 2 of 9."""
        return self.counts == PAPER_COUNTS


def summarise(config: Config, records: Sequence[dict[str, Any]]) -> list[Row]:
    """The study's rows (in :func:`variants` order) from its records."""
    mine = [r for r in records if r.get("study") == STUDY]
    rows = []
    for v in variants(config):
        hits: dict[float, list[tuple[float, float, float]]] = {rate: [] for rate in BRAKE_RATES}
        found = 0
        for r in mine:
            if r["variant"] != v.name:
                continue
            found += 1
            if r["metrics"]["collided"]:
                s = r["scenario"]
                hits[s["brake_rate"]].append(
                    (s["amplitude"], s["period"], r["metrics"]["collision_time"])
                )
        if found:
            rows.append(Row(v, hits))
    return rows
