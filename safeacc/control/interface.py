"""The one controller interface shared by MPC, Safe and Hybrid: ``step(observation)``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol


@dataclass(frozen=True)
class Observation:
    """What a controller sees each period (SI units).

    ``gap`` [m] bumper to bumper; ``ego_speed`` [m/s] >= 0; ``ego_accel`` [m/s^2]
    measured (0 while standing still); ``lead_speed`` [m/s] >= 0 and ``lead_accel``
    [m/s^2] of the car ahead.  A non-finite field raises ``ValueError`` naming it.
    """

    gap: float
    ego_speed: float
    ego_accel: float
    lead_speed: float
    lead_accel: float = 0.0

    def __post_init__(self) -> None:
        for name in ("gap", "ego_speed", "ego_accel", "lead_speed", "lead_accel"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"Observation.{name} must be a finite number, got {value!r}")


@dataclass(frozen=True)
class Command:
    """What a controller asks of the vehicle for the next period.

    ``target_speed`` [m/s] is the speed the chosen policy asks for (never above
    ``v_max`` for Safe and Hybrid); ``accel_request`` [m/s^2] is the acceleration the
    actuator is asked for; ``mode`` is the policy whose speed was chosen ("mpc", "safe"
    or "vmax"); ``emergency`` is True when the speed has reached v_max and the car
    brakes at the emergency rate.  ``v_max``, ``v_safe`` and ``v_mpc`` [m/s] are the
    three candidate speeds (``nan`` where a controller does not compute one);
    ``diagnostics`` holds solver status, iterations, the automaton level, ...
    """

    target_speed: float
    accel_request: float
    mode: str
    v_max: float
    v_safe: float = math.nan
    v_mpc: float = math.nan
    emergency: bool = False
    solver_ok: bool = True
    diagnostics: dict[str, Any] = field(default_factory=dict)


class Controller(Protocol):
    """A longitudinal controller: one :class:`Command` per control period."""

    def step(self, observation: Observation) -> Command:
        """Decide the command for this period."""

    def reset(self) -> None:
        """Forget all state (automaton level, solver warm start) before a new drive."""


class MPCResult(NamedTuple):
    """The outcome of one MPC step (:mod:`safeacc.control.mpc`), the advanced controller's
    proposal (a named tuple: built every step, it is 3x cheaper to make than a frozen
    dataclass).  Defined here, not with the MPC, so the ACC layer and the monitor that
    pass it on (and the proofs of the layer) load no numpy."""

    ok: bool
    """True when the solver solved the program."""
    v_mpc: float
    """Predicted ego speed one period ahead [m/s] under the first input."""
    u0: float
    """First acceleration command of the plan [m/s^2]."""
    status: str
    """The solver's status text (e.g. "solved", "maximum iterations reached")."""
    iterations: int
    """Solver iterations: DAQP's working-set changes, or OSQP's ADMM iterations (both
    OSQP solvers' when the retry ran)."""
    solve_time_s: float
    """The solver's own solve time [s] (both OSQP solvers' when the retry ran)."""
    retried: bool = False
    """True when OSQP's fixed-rho retry solver ran in this step (never with DAQP)."""
