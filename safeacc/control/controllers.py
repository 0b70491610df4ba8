"""The three controllers of the paper behind one interface: ``step(observation)``.

* :class:`MPCController`: the MPC alone (efficient, not safe out of nominal conditions).
* :class:`SafeController`: the discrete Safe Controller alone: v_safe capped at v_max,
  with the emergency rule.
* :class:`HybridController`: both, combined by the Switch (paper section 2.3).

The Safe and Hybrid controllers run :func:`safeacc.core.hybrid.decide`, the function the
proofs verify.
"""

from __future__ import annotations

import math
from typing import Protocol

from safeacc.control import compiled_decide
from safeacc.control.interface import Command, MPCResult, Observation
from safeacc.control.mpc import MPC
from safeacc.core import hybrid
from safeacc.core.config import Config, validate
from safeacc.core.hybrid import Decision, DecisionParams
from safeacc.core.switch import MODE_NAMES
from safeacc.core.uncertainty import Measured


class MPCController:
    """The MPC Controller alone: v_mpc and the plan's first input, every period.

    A solver failure is reported in the command (``solver_ok`` False, the OSQP status
    in ``diagnostics``), never raised; the car then applies the previous plan's next
    input, or the MPC's largest braking if there is none.
    """

    def __init__(self, config: Config | None = None) -> None:
        self.config = validate(config or Config())
        self.mpc = MPC(self.config)
        self._params = DecisionParams.from_config(self.config)
        self._fallback = self.config.mpc.min_accel

    def reset(self) -> None:
        self.mpc = MPC(self.config)
        self._fallback = self.config.mpc.min_accel

    def solve(self, obs: Observation) -> MPCResult:
        """The MPC step alone (also used by the Hybrid Controller and the monitor)."""
        return self.mpc.solve(obs.gap, obs.ego_speed, obs.ego_accel, obs.lead_speed, obs.lead_accel)

    def step(self, obs: Observation) -> Command:
        res = self.solve(obs)
        if res.ok:
            accel, target = res.u0, res.v_mpc
            self._fallback = res.u0
        else:
            accel = self._fallback
            target = max(obs.ego_speed + accel * self.config.control.period, 0.0)
        return Command(
            target_speed=target,
            accel_request=accel,
            mode="mpc",
            v_max=hybrid.measured_vmax(self._params, obs.gap, obs.ego_speed, obs.ego_accel),
            v_mpc=res.v_mpc,
            solver_ok=res.ok,
            diagnostics=_solver_diagnostics(res, usable(res)),
        )


class SafeController:
    """The Safe Controller alone: the automaton's v_safe, capped at v_max.

    Its memory is the automaton level and its last ``pending_count`` acceleration
    requests (those that may still act during the latency, :mod:`safeacc.core.vmax`).
    """

    def __init__(self, config: Config | None = None) -> None:
        self.config = validate(config or Config())
        self.params = DecisionParams.from_config(self.config)
        self._decide, self.decide_name = compiled_decide.choose(self.config, self.params)
        """The decision that runs, and its name: ``control.decide``, or "python" when
        "compiled" is asked for and numba is not installed (then with the reason)."""
        self.reset()

    def reset(self) -> None:
        self.level = 0
        self.pending: tuple[float, ...] = self.params.initial_pending()

    def decide(self, obs: Observation, mpc: MPCResult | None, age: float = 0.0) -> Decision:
        """Run :func:`safeacc.core.hybrid.decide` (or its compiled twin, ``control.decide``);
        keep the new level and remember the request.

        ``age`` [s]: how much older the observation is than the latency allows (0 in the
        simulator; the monitor's frames may be older).
        """
        ok = usable(mpc)
        v_mpc, u0 = (mpc.v_mpc, mpc.u0) if mpc is not None and ok else (0.0, 0.0)
        m = measurements(obs)
        d = self._decide(self.level, self.pending, m, v_mpc, u0, ok, age=age)
        self.level = int(d.level)
        self.remember(float(d.accel))
        return d

    def remember(self, request: float) -> None:
        """Record a request [m/s^2] sent to the actuator (``decide`` does it; the monitor
        also records the fail-safe requests it sends without a decision)."""
        if self.pending:
            self.pending = (request, *self.pending[:-1])

    def step(self, obs: Observation) -> Command:
        return _command(self.decide(obs, None), None)


class Advanced(Protocol):
    """The advanced (unverified) controller the Switch guards: the MPC by default.

    ``solve`` proposes a plan for the period: ``MPCResult.v_mpc`` [m/s], the speed it
    aims at one period ahead, and ``u0`` [m/s^2], the acceleration it requests; a
    failure is ``ok`` False.  Safety never depends on what it proposes.
    """

    def solve(self, obs: Observation) -> MPCResult:
        """The proposal for ``obs``."""

    def reset(self) -> None:
        """Forget all state before a new drive."""


class HybridController:
    """The Hybrid Controller: MPC for efficiency, Safe Controller and v_max for safety.

    ``advanced`` replaces the MPC by any other advanced controller (the Simplex role,
    paper section 3.1: "this hybrid control principle can be applied by replacing ...
    the MPC Controller by other adaptive controllers").
    """

    def __init__(self, config: Config | None = None, advanced: Advanced | None = None) -> None:
        self.config = validate(config or Config())
        self.mpc: Advanced = advanced if advanced is not None else MPCController(self.config)
        self.safe = SafeController(self.config)

    def reset(self) -> None:
        self.mpc.reset()
        self.safe.reset()

    def step(self, obs: Observation) -> Command:
        res = self.mpc.solve(obs)
        return _command(self.safe.decide(obs, res), res)


def measurements(obs: Observation) -> Measured:
    """The decision's measurements of an observation, without
    :func:`safeacc.core.uncertainty.measured`'s finiteness checks: ``Observation`` checks
    its fields, and ``decide`` (and its twin) refuses a non-finite measurement itself,
    naming it as they would (0.7 us of a 7 us Hybrid step)."""
    return Measured(obs.gap, obs.ego_speed, obs.ego_accel, obs.lead_speed)


def usable(res: MPCResult | None) -> bool:
    """True when the advanced controller's proposal may enter the decision: it reports
    success and both numbers are finite.  A NaN or infinite proposal flagged as a success
    is a failed proposal (counted as a solver failure in the command), never an error."""
    return res is not None and res.ok and math.isfinite(res.v_mpc) and math.isfinite(res.u0)


def _solver_diagnostics(res: MPCResult, ok: bool) -> dict[str, object]:
    """The proposal's part of ``Command.diagnostics``; ``ok``: ``usable(res)``."""
    return {
        "solver_status": res.status if ok or not res.ok else "non-finite proposal",
        "solver_iterations": res.iterations,
        "solver_time_s": res.solve_time_s,
    }


def _command(d: Decision, res: MPCResult | None) -> Command:
    diagnostics: dict[str, object]
    if res is None:
        ok, v_mpc, diagnostics = True, math.nan, {"level": int(d.level)}
    else:
        ok, v_mpc = usable(res), res.v_mpc
        diagnostics = {"level": int(d.level), **_solver_diagnostics(res, ok)}
    # Positional, in Command's field order: keywords cost 0.3 us of a 7 us Hybrid step.
    return Command(
        float(d.target), float(d.accel), MODE_NAMES[int(d.mode)], float(d.v_max),
        float(d.v_safe), v_mpc, bool(d.emergency), ok, diagnostics,
    )  # fmt: skip
