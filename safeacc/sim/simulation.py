"""Closed-loop simulation: a controller drives the ego plant behind a scenario's lead.

This replaces the paper's CARLA set-up by an exact simulation of the lag model
(:class:`safeacc.core.model.Plant`).  Every control period Delta the controller observes
(gap, ego speed and acceleration, lead speed and acceleration) and its acceleration
request is held until the next one arrives.  A :class:`safeacc.sim.world.World` makes the
world differ from the controller's model: the plant's true lag, the latency before a
request reaches the actuator (the previous request acting meanwhile), bounded
sensor error on the observation, a lag that changes while the car drives (set per piece
of constant input: by the direction the actuator moves, or per period), the road's
grade (set per period) and the tyres' friction; by default the world is the model.  A collision is
any instant with gap <= 0; within each piece of constant input it is found exactly
enough by the bound gap(t) >= lead(t_0) - ego(t_1) (both cars only move forward) and,
where that bound is not positive, by checking 20 instants inside the piece.  The run
stops at a collision.  The trace holds the true state; ``extra["measured_gap"]`` what
the controller saw.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from safeacc.control.baselines import BASELINES
from safeacc.control.controllers import HybridController, MPCController, SafeController
from safeacc.control.interface import Command, Controller, Observation
from safeacc.control.learned import LEARNED
from safeacc.core.config import Config, validate
from safeacc.core.model import Plant
from safeacc.sim.scenarios import Scenario
from safeacc.sim.world import Actuation, Grades, Lags, Sensors, World

CONTROLLERS: dict[str, Callable[[Config | None], Controller]] = {
    "mpc": MPCController,
    "safe": SafeController,
    "hybrid": HybridController,
    **BASELINES,
    **cast("dict[str, Callable[[Config | None], Controller]]", LEARNED),
}
"""Controller names accepted by :func:`simulate`: name -> factory taking a Config
(the baselines and their Simplex variants are in :mod:`safeacc.control.baselines`, the
learned policy alone and behind the Switch in :mod:`safeacc.control.learned`)."""

_INTRA_PERIOD_CHECKS = 20


def make_controller(name: str, config: Config | None = None) -> Controller:
    """A controller by name: "mpc", "safe", "hybrid" or a baseline (``CONTROLLERS``)."""
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(
            f"unknown controller {name!r}; expected one of {', '.join(CONTROLLERS)}"
        ) from None
    return cls(config)


@dataclass
class Trace:
    """The record of one run: one row per control period (SI units).

    State columns (``t`` [s], ``gap`` [m], ``ego_speed`` [m/s], ``ego_accel`` [m/s^2],
    ``lead_speed`` [m/s]) hold the state at the start of each period and, in the last
    row, the final state (or the state at the collision).  Command columns
    (``target_speed``, ``accel_request``, ``v_max``, ``v_safe``, ``v_mpc``, ``mode``,
    ``emergency``, ``solver_ok``) hold the command issued in that period; the last row
    has none (nan, mode "").
    """

    controller: str
    scenario: Scenario
    config: Config
    t: np.ndarray
    gap: np.ndarray
    ego_speed: np.ndarray
    ego_accel: np.ndarray
    lead_speed: np.ndarray
    target_speed: np.ndarray
    accel_request: np.ndarray
    v_max: np.ndarray
    v_safe: np.ndarray
    v_mpc: np.ndarray
    mode: np.ndarray
    emergency: np.ndarray
    solver_ok: np.ndarray
    collided: bool = False
    collision_time: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    COLUMNS = (
        "t", "gap", "ego_speed", "ego_accel", "lead_speed", "target_speed",
        "accel_request", "v_max", "v_safe", "v_mpc", "mode", "emergency", "solver_ok",
    )  # fmt: skip

    def metrics(self) -> dict[str, Any]:
        """Performance, occupancy, comfort and safety metrics (:mod:`safeacc.sim.metrics`)."""
        from safeacc.sim.metrics import compute

        return compute(self)

    def rows(self) -> list[dict[str, Any]]:
        """The trace as one dict per row (for CSV / JSON output)."""
        cols = {name: getattr(self, name) for name in self.COLUMNS}
        out = []
        for i in range(self.t.size):
            row = {}
            for name, col in cols.items():
                value = col[i].item() if hasattr(col[i], "item") else col[i]
                if isinstance(value, float) and not math.isfinite(value):
                    value = None
                row[name] = value
            out.append(row)
        return out


def _first_contact(
    plant: Plant, scenario: Scenario, t0: float, u: float, dt: float
) -> tuple[float, float, float, float] | None:
    """(time offset, gap, speed, actuator) of the first contact within the piece, if any."""
    lead0 = scenario.initial_gap + scenario.lead(t0)[0]
    if lead0 - plant.preview(u, dt)[0] > 0.0:
        return None
    for i in range(1, _INTRA_PERIOD_CHECKS + 1):
        s = dt * i / _INTRA_PERIOD_CHECKS
        pos, speed, act = plant.preview(u, s)
        gap = scenario.initial_gap + scenario.lead(t0 + s)[0] - pos
        if gap <= 0.0:
            return s, gap, speed, act
    return None


class ClosedLoop:
    """One run's world, one control period at a time: the stepper :func:`simulate` uses.

    The plant, the sensors, the actuation (latency) and the collision check of one run
    of ``scenario`` in ``world``, and the trace's columns.  :meth:`sense` records the
    state at the start of the period and returns what the controller observes (None
    when the run is over: a collision, or the scenario's duration reached); :meth:`act`
    records the command and advances the world through the period.  A controller of any
    kind (a gymnasium agent, a learned policy) drives the very loop :func:`simulate`
    runs::

        loop = ClosedLoop(scenario, config, world)
        while (obs := loop.sense()) is not None:
            loop.act(controller.step(obs))
        trace = loop.trace(name)
    """

    def __init__(self, scenario: Scenario, config: Config, world: World | None = None) -> None:
        self.scenario = scenario
        self.config = config
        self.world = world = world or World()
        v = config.vehicle
        self.dt = config.control.period
        self._lags = Lags(world, v.actuator_lag)
        self._grades = Grades(world.road)
        self.plant = Plant(
            tau=self._lags.tau(0, scenario.initial_ego_accel, scenario.initial_ego_accel),
            max_accel=v.max_accel,
            max_brake=v.max_brake,
            speed=scenario.initial_ego_speed,
            actuator=scenario.initial_ego_accel,
            friction=world.road.friction,
        )
        self._sensors = Sensors(world.sensor)
        first = (
            scenario.initial_ego_accel if world.initial_request is None else world.initial_request
        )
        self._actuation = Actuation(world, self.dt, first)
        self.steps = round(scenario.duration / self.dt)
        """Control periods of a run that does not collide."""
        self.k = 0
        """The period that :meth:`sense` starts next."""
        self.cols: dict[str, list[Any]] = {name: [] for name in Trace.COLUMNS}
        self.measured_gap: list[float] = []
        self.collided = False
        self.collision_time: float | None = None
        self.done = False
        """True once :meth:`sense` returned None."""

    def _record_state(self, t: float, gap: float, lead_speed: float) -> None:
        cols, plant = self.cols, self.plant
        cols["t"].append(t)
        cols["gap"].append(gap)
        cols["ego_speed"].append(plant.speed)
        cols["ego_accel"].append(plant.accel)
        cols["lead_speed"].append(lead_speed)

    def _record_none(self) -> None:
        cols = self.cols
        for key in ("target_speed", "accel_request", "v_max", "v_safe", "v_mpc"):
            cols[key].append(math.nan)
        cols["mode"].append("")
        cols["emergency"].append(False)
        cols["solver_ok"].append(True)

    def sense(self) -> Observation | None:
        """Record the state at the start of period ``k``; return the observation, or None
        when the run is over (the gap is <= 0, or ``k`` is the last sample)."""
        if self.done:
            return None
        k, plant, scenario = self.k, self.plant, self.scenario
        t = k * self.dt
        lead_pos, lead_speed, lead_accel = scenario.lead(t)
        gap = scenario.initial_gap + lead_pos - plant.position
        self._record_state(t, gap, lead_speed)
        if gap <= 0.0:
            self.collided, self.collision_time = True, t
        if gap <= 0.0 or k == self.steps:
            self._record_none()
            self.done = True
            return None
        seen = self._sensors.measure(
            t, {"gap": gap, "ego_speed": plant.speed, "ego_accel": plant.accel,
                "lead_speed": lead_speed},
        )  # fmt: skip
        self.measured_gap.append(seen["gap"])
        return Observation(
            seen["gap"], seen["ego_speed"], seen["ego_accel"], seen["lead_speed"], lead_accel
        )

    def act(self, cmd: Command) -> None:
        """Record ``cmd`` (the command for the period :meth:`sense` just observed) and
        advance the world through the period, stopping at a contact."""
        if self.done or len(self.cols["accel_request"]) != len(self.cols["t"]) - 1:
            raise RuntimeError("ClosedLoop.act: call sense() first (and only while it observes)")
        cols, plant, scenario = self.cols, self.plant, self.scenario
        t = self.k * self.dt
        cols["target_speed"].append(cmd.target_speed)
        cols["accel_request"].append(cmd.accel_request)
        cols["v_max"].append(cmd.v_max)
        cols["v_safe"].append(cmd.v_safe)
        cols["v_mpc"].append(cmd.v_mpc)
        cols["mode"].append(cmd.mode)
        cols["emergency"].append(cmd.emergency)
        cols["solver_ok"].append(cmd.solver_ok)
        offset = 0.0
        plant.grade = self._grades.accel(t)
        for u, length in self._actuation.period(cmd.accel_request):
            plant.tau = self._lags.tau(self.k, plant.actuator, plant.limit(u))
            contact = _first_contact(plant, scenario, t + offset, u, length)
            if contact is not None:
                s, gap_c, speed_c, act_c = contact
                plant.position = plant.preview(u, s)[0]
                plant.speed, plant.actuator = speed_c, act_c
                self.collided, self.collision_time = True, t + offset + s
                self._record_state(t + offset + s, gap_c, scenario.lead(t + offset + s)[1])
                self._record_none()
                self.done = True
                return
            plant.step(u, length)
            offset += length
        self.k += 1

    def trace(self, controller: str) -> Trace:
        """The run so far as a :class:`Trace` of ``controller`` (its name)."""
        arrays = {
            key: np.asarray(val, dtype=str if key == "mode" else None)
            for key, val in self.cols.items()
        }
        return Trace(
            controller=controller,
            scenario=self.scenario,
            config=self.config,
            collided=self.collided,
            collision_time=self.collision_time,
            extra={"world": self.world.describe(), "measured_gap": np.asarray(self.measured_gap)},
            **arrays,
        )


def simulate(
    controller: str | Controller,
    scenario: Scenario,
    config: Config | None = None,
    world: World | None = None,
) -> Trace:
    """Run ``controller`` ("mpc", "safe", "hybrid" or a controller object) on ``scenario``.

    A controller object is reset first.  ``config`` defaults to the package defaults;
    the plant uses its ``[vehicle]`` section and the control period, and ``world``
    (default: the model itself) what differs from it.  The loop is :class:`ClosedLoop`.
    """
    config = validate(config or Config())
    if isinstance(controller, str):
        name, ctrl = controller, make_controller(controller, config)
    else:
        name, ctrl = type(controller).__name__, controller
    ctrl.reset()
    loop = ClosedLoop(scenario, config, world)
    while (obs := loop.sense()) is not None:
        loop.act(ctrl.step(obs))
    return loop.trace(name)
