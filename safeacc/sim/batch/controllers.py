"""The three controllers of :mod:`safeacc.control.controllers` for a batch of scenarios.

:class:`BatchController` is MPCController, SafeController or HybridController for many
scenarios at once: each scenario keeps its own memory (the automaton level, the last
``pending_count`` requests, the MPC's working set as its warm start, and, for the MPC
alone, the input it falls back to), and one :meth:`BatchController.step` decides the
period for all of them:

* ``"mpc"``: the MPC's first input and v_mpc; on a solver failure the previous solved
  input (initially ``mpc.min_accel``) and the speed it leads to, as
  :class:`safeacc.control.controllers.MPCController`;
* ``"safe"``: :func:`safeacc.core.hybrid.decide` with no MPC result;
* ``"hybrid"``: the MPC's result passed to :func:`safeacc.core.hybrid.decide` (a failed row
  passes ``mpc_ok`` False, so the Switch takes v_safe);
* ``"learned"``, ``"learned-hybrid"``: the same with the learned policy's proposal
  (:class:`safeacc.control.learned.LearnedAdvanced`) in the MPC's place.

The decision is :func:`safeacc.core.hybrid.decide` itself, run on arrays through
:data:`safeacc.core.numpy_ops.NUMPY`, or with ``control.decide = "compiled"`` its twin
generated from it (:mod:`safeacc.control.compiled_decide`), row by row.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from safeacc.control import compiled_decide
from safeacc.control.learned import Actor, LearnedAdvanced
from safeacc.core import switch, vmax
from safeacc.core.config import Config
from safeacc.core.hybrid import DecisionParams, state_bounds
from safeacc.core.numpy_ops import NUMPY
from safeacc.core.uncertainty import Measured
from safeacc.sim.batch.mpc import BatchMPC
from safeacc.sim.batch.qp import QPStats

CONTROLLERS = ("mpc", "safe", "hybrid", "learned", "learned-hybrid")
"""Controller names."""

COMMAND_FIELDS = (
    "target_speed", "accel_request", "v_max", "v_safe", "v_mpc", "mode", "emergency",
    "solver_ok",
)  # fmt: skip
"""What :meth:`BatchController.step` returns per scenario (those of
:class:`safeacc.control.interface.Command`; ``mode`` as a code of
:data:`safeacc.core.switch.MODE_NAMES`)."""


class Batched(Protocol):
    """A controller of the batched simulator: :class:`BatchController`, or one given to
    :func:`safeacc.sim.batch.simulation.simulate_batch` as an object (the ACC with its
    drivers, :class:`safeacc.acc.batch.BatchACC`)."""

    controller: str
    """Its name."""
    extra: tuple[str, ...]
    """Record columns beyond the simulator's, returned by :meth:`step` (int8 codes)."""
    qp: QPStats
    """How its MPC's programs were solved so far."""

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the scenarios ``rows`` (indices into the current batch), in order."""

    def step(self, m: Measured, lead_accel: np.ndarray) -> dict[str, np.ndarray]:
        """The command (:data:`COMMAND_FIELDS` and :attr:`extra`) of every scenario."""


class BatchController:
    """``controller`` (:data:`CONTROLLERS`) for ``count`` scenarios (module docstring).

    ``policy``: the learned controllers' policy (default the shipped one), anything with
    ``act_batch(obs) -> requests`` for observations of shape (count, 5): a
    :class:`safeacc.control.learned.Policy`, or the vector environment's actions
    (:class:`safeacc.learn.vec_env.HeldActions`).
    """

    extra: tuple[str, ...] = ()

    def __init__(
        self, controller: str, config: Config, count: int, policy: Actor | None = None
    ) -> None:
        if controller not in CONTROLLERS:
            raise ValueError(
                f"unknown controller {controller!r}; expected one of {', '.join(CONTROLLERS)}"
            )
        self.controller = controller
        self.config = config
        self.params = DecisionParams.from_config(config)
        self._decide, self.decide_name = compiled_decide.choose(config, self.params, rows=True)
        """``hybrid.decide`` on arrays, or its compiled twin (``control.decide``), and which."""
        self.mpc = BatchMPC(config) if controller in ("mpc", "hybrid") else None
        self.learned = LearnedAdvanced(config, policy) if controller.startswith("learned") else None
        self.qp = QPStats()
        """How the MPC's programs were solved so far."""
        self.level, self.pending, self.sides, self.fallback = self._fresh(count)
        """Per scenario: the automaton level; the last pending_count requests [m/s^2]
        (count x pending_count, the latest first); the MPC's working set; the input the
        MPC alone falls back to [m/s^2]."""

    def _fresh(self, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The memory of ``count`` scenarios before their first period."""
        return (
            np.zeros(count, dtype=np.int64),
            np.tile(np.asarray(self.params.initial_pending(), dtype=float), (count, 1)),
            np.zeros((count, 2 * self.config.mpc.horizon), dtype=np.int8),
            np.full(count, self.config.mpc.min_accel),
        )

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the scenarios ``rows`` (indices into the current batch), in order."""
        for name in ("level", "pending", "sides", "fallback"):
            setattr(self, name, getattr(self, name)[rows])

    def extend(self, count: int) -> None:
        """Append ``count`` scenarios with a fresh memory (as a new controller's, or one
        after ``reset()``)."""
        fresh = self._fresh(count)
        for name, value in zip(("level", "pending", "sides", "fallback"), fresh, strict=True):
            setattr(self, name, np.concatenate([getattr(self, name), value]))

    def step(self, m: Measured, lead_accel: np.ndarray) -> dict[str, np.ndarray]:
        """The command of every scenario for its measurements ``m`` (arrays, SI units) and
        the lead's acceleration [m/s^2] (the MPC's prediction input)."""
        n = self.level.size
        nan = np.full(n, math.nan)
        ok = np.ones(n, dtype=bool)
        v_mpc = u0 = nan
        if self.mpc is not None:
            ok, v_mpc, u0, stats = self.mpc.solve(
                m.gap, m.ego_speed, m.ego_accel, m.lead_speed, lead_accel, self.sides
            )
            self.qp.add(stats)
        if self.learned is not None:
            v_mpc, u0 = self.learned.solve_batch(
                m.gap, m.ego_speed, m.ego_accel, m.lead_speed, lead_accel
            )
        p = self.params
        if self.controller in ("mpc", "learned"):
            accel = np.where(ok, u0, self.fallback)
            self.fallback = accel
            period = self.config.control.period
            return {
                "target_speed": np.where(ok, v_mpc, np.maximum(m.ego_speed + accel * period, 0.0)),
                "accel_request": accel,
                "v_max": vmax.v_max(state_bounds(p, m, ops=NUMPY), m.ego_speed, p.vmax, NUMPY),
                "v_safe": nan,
                "v_mpc": v_mpc,
                "mode": np.full(n, switch.MPC, dtype=np.int8),
                "emergency": np.zeros(n, dtype=bool),
                "solver_ok": ok,
            }
        advanced = self.controller in ("hybrid", "learned-hybrid")
        use = ok if advanced else np.zeros(n, dtype=bool)
        pending = tuple(self.pending[:, j] for j in range(self.pending.shape[1]))
        d = self._decide(
            self.level, pending, m, np.where(use, v_mpc, 0.0), np.where(use, u0, 0.0), use
        )
        self.level = np.asarray(d.level, dtype=np.int64)
        accel = np.asarray(d.accel, dtype=float)
        if self.pending.shape[1]:
            self.pending = np.concatenate([accel[:, None], self.pending[:, :-1]], axis=1)
        return {
            "target_speed": np.asarray(d.target, dtype=float),
            "accel_request": accel,
            "v_max": np.asarray(d.v_max, dtype=float),
            "v_safe": np.asarray(d.v_safe, dtype=float),
            "v_mpc": v_mpc if advanced else nan,
            "mode": np.asarray(d.mode, dtype=np.int8),
            "emergency": np.asarray(d.emergency, dtype=bool),
            "solver_ok": ok,
        }
