"""The ACC with a scripted driver for a batch of scenarios: :class:`BatchACC`.

:class:`BatchACC` is :class:`safeacc.acc.controller.ACCController` for many scenarios at
once, a controller of the batched simulator
(:func:`safeacc.sim.batch.simulation.simulate_batch` takes it as its controller; it lives
here because the simulator does not import the ACC).  Per period, for every row, the
same steps as ``ACCController.step``:

1. the driver's input from the row's :class:`~safeacc.acc.controller.Script` and the
   state machine (:func:`safeacc.acc.machine.step`): Python control flow over buttons,
   stepped row by row in a Python loop; the engagement condition it is given,
   :func:`safeacc.acc.layer.inside`, runs on arrays (:data:`safeacc.core.numpy_ops.NUMPY`);
2. the proposal, on arrays: in an ACTIVE state the MPC
   (:class:`safeacc.sim.batch.mpc.BatchMPC` of :func:`safeacc.acc.layer.mpc_config`)
   asked with the driver's references, after the estimate and the latency prediction
   (:func:`~safeacc.acc.layer.filtered` for the rows with an estimate, the others
   start from the measurement; :func:`~safeacc.acc.layer.predicted`), as the virtual
   target of :func:`~safeacc.acc.layer.advanced_observation`
   (:func:`~safeacc.acc.layer.virtual_target` for the rows with a target: the gap
   reference with the envelope gap's fixed-step bisection, the approach speed), then
   the comfort limits and the hysteresis (:func:`~safeacc.acc.layer.shaped`,
   :func:`~safeacc.acc.layer.held`); elsewhere the driver's demand
   (:func:`~safeacc.acc.layer.driver_proposal`);
3. the proved decision :func:`safeacc.core.hybrid.decide` and the request selection
   :func:`~safeacc.acc.layer.choose` (:func:`~safeacc.acc.layer.select` on numbers, with
   the proved :func:`~safeacc.acc.layer.active_request` and
   :func:`~safeacc.acc.layer.driver_request`).

Every step runs the one-by-one ACC's own functions: the state machine per row, and the
numbers by the layer's functions, written once over :class:`safeacc.core.numeric.Ops`
(as ``hybrid.decide`` is) and called here with :data:`~safeacc.core.numpy_ops.NUMPY`,
where the one-by-one ACC calls them with :data:`~safeacc.core.numeric.FLOAT`; numpy's
element-wise operations round as Python's,
so a row gets the one-by-one controller's numbers (``tests/sim/batch/test_acc.py``
compares the functions element by element, whole runs and the ACC state of every
period).  This module keeps only the batch's bookkeeping: the rows' memories, estimates,
pending requests and modes, and which rows each step applies to.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from safeacc.acc import layer, machine
from safeacc.acc.controller import SENSOR_RANGE, Script
from safeacc.acc.machine import ACTIVE, Conditions, Memory, State
from safeacc.control import compiled_decide
from safeacc.core import safe_controller, switch, vmax
from safeacc.core.config import Config, validate
from safeacc.core.hybrid import state_bounds
from safeacc.core.numpy_ops import NUMPY
from safeacc.core.uncertainty import Measured
from safeacc.sim.batch.mpc import BatchMPC
from safeacc.sim.batch.qp import QPStats

NAME = "acc"
"""The controller's name in a :class:`safeacc.sim.batch.simulation.BatchResult`."""
ACTIVE_CODES = np.array(sorted(ACTIVE), dtype=np.int8)


OBSERVED = layer.Fields._fields
"""The columns of an observation on arrays (those of :class:`safeacc.acc.layer.Fields`,
which are :class:`safeacc.control.interface.Observation`'s)."""


class BatchACC:
    """The ACC of :class:`safeacc.acc.controller.ACCController` for one scripted driver per
    row (module docstring); a controller of
    :func:`safeacc.sim.batch.simulation.simulate_batch`.

    Args:
        config: the configuration (its ``[acc]`` section).
        drivers: the scripted driver of each row (scenario).
        sensor_range: [m] beyond which the lead is not detected.
    """

    controller: str = NAME
    extra: tuple[str, ...] = ("acc_state",)
    """The record column beyond the simulator's: the machine's state after the period's
    step (the :class:`~safeacc.acc.machine.State` code, as ``ACCRecord.state``)."""

    def __init__(
        self, config: Config, drivers: Sequence[Script], sensor_range: float = SENSOR_RANGE
    ) -> None:
        self.config = validate(config)
        self.params = p = layer.LayerParams.from_config(self.config)
        self._decide, self.decide_name = compiled_decide.choose(self.config, p.decision, rows=True)
        """The proved decision on arrays, or its compiled twin (``control.decide``), and which."""
        self.drivers = list(drivers)
        self.sensor_range = sensor_range
        self.mpc = BatchMPC(layer.mpc_config(self.config))
        self.qp = QPStats()
        """How the MPC's programs were solved so far."""
        n = len(self.drivers)
        self.memory: list[Memory] = [machine.initial(self.config.acc)] * n
        self.estimate = np.zeros((n, len(OBSERVED)))
        """The advanced controller's estimate per row (columns :data:`OBSERVED`)."""
        self.estimated = np.zeros(n, dtype=bool)
        """The rows with an estimate (False: the next starts from the measurement)."""
        self.level = np.zeros(n, dtype=np.int64)
        pending = np.asarray(p.decision.initial_pending(), dtype=float)
        self.pending = np.tile(pending, (n, 1))
        """(count x pending_count) [m/s^2], the latest first."""
        self.sides = np.zeros((n, 2 * self.mpc.horizon), dtype=np.int8)
        self.mode = np.full(n, switch.MPC, dtype=np.int64)
        """The decision's mode of the previous period (the hysteresis')."""
        self.last = np.zeros(n)
        """[m/s^2]: the request of the previous period."""
        self._k = 0

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the rows ``rows`` (indices into the current batch), in order."""
        for name in ("level", "pending", "sides", "mode", "last", "estimate", "estimated"):
            setattr(self, name, getattr(self, name)[rows])
        for name in ("drivers", "memory"):
            items = getattr(self, name)
            setattr(self, name, [items[int(r)] for r in rows])

    def step(self, m: Measured, lead_accel: np.ndarray) -> dict[str, np.ndarray]:
        """The command of every row for its measurements ``m`` (arrays, SI units) and the
        lead's acceleration [m/s^2], as ``ACCController.step`` row by row."""
        p = self.params
        t = self._k * p.period
        self._k += 1
        n = self.level.size
        inputs = [d.input(t) for d in self.drivers]  # per row: the scripted driver
        target = m.gap <= self.sensor_range
        # age 0, as ACCController's conditions: the simulator's frames are never late
        inside = np.asarray(layer.inside(p, m, 0.0, ops=NUMPY), dtype=bool)
        departing = target & (m.lead_speed > 0.5)
        # The state machine: Python control flow over the buttons, one row at a time.
        self.memory = [
            machine.step(
                mem, inp, Conditions(float(v), bool(tg), bool(dep), bool(ins), False),
                p.acc, p.period, p.max_speed,
            )
            for mem, inp, v, tg, dep, ins in zip(
                self.memory, inputs, m.ego_speed, target, departing, inside, strict=True
            )
        ]  # fmt: skip
        state = np.array([mem.state for mem in self.memory], dtype=np.int8)
        active = np.isin(state, ACTIVE_CODES)
        demand = np.array([inp.driver_accel for inp in inputs], dtype=float)
        # The proposal: the driver's plan (layer.driver_plan) unless ACTIVE.
        v_mpc, u0 = (
            np.array(x, dtype=float) for x in layer.driver_proposal(p, demand, m.ego_speed, NUMPY)
        )
        ok = np.ones(n, dtype=bool)
        rows = np.flatnonzero(active)
        self.estimated &= active
        if rows.size:
            ok[rows], v_mpc[rows], u0[rows] = self._proposal(rows, m, lead_accel, target)
        use = ok & np.isfinite(v_mpc) & np.isfinite(u0)  # controllers.usable
        pending = tuple(self.pending[:, j] for j in range(self.pending.shape[1]))
        d = self._decide(
            self.level, pending, m, np.where(use, v_mpc, 0.0), np.where(use, u0, 0.0), use
        )
        take_over = np.array([mem.take_over for mem in self.memory], dtype=bool)
        sel = layer.choose(
            p, active, state == State.HOLD, take_over, demand, d, ok, u0, pending, m.ego_speed,
            NUMPY,
        )  # fmt: skip
        request = np.asarray(sel.request, dtype=float)
        mode = np.asarray(sel.mode)
        self.level = np.asarray(d.level, dtype=np.int64)
        if self.pending.shape[1]:
            self.pending = np.concatenate([request[:, None], self.pending[:, :-1]], axis=1)
        self.mode = np.asarray(d.mode, dtype=np.int64)
        self.last = request
        return {
            "target_speed": np.asarray(d.target, dtype=float),
            "accel_request": request,
            "v_max": np.asarray(d.v_max, dtype=float),
            "v_safe": np.asarray(d.v_safe, dtype=float),
            "v_mpc": v_mpc,
            "mode": mode.astype(np.int8),
            "emergency": np.asarray(d.emergency, dtype=bool),
            "solver_ok": ok,
            "acc_state": state,
        }

    def _proposal(
        self, rows: np.ndarray, m: Measured, lead_accel: np.ndarray, target: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ok, v_mpc, u0) of the ACTIVE ``rows``: the MPC asked with the driver's
        references, shaped and with the hysteresis (``ACCController._proposal``)."""
        p = self.params
        obs = np.stack([*(x[rows] for x in m), lead_accel[rows]], axis=1)
        last = self.last[rows]
        # layer.estimate: the rows with an estimate filtered, the others from the measurement.
        filtered = obs.copy()
        known = np.flatnonzero(self.estimated[rows])
        if known.size:
            before = layer.Fields(*self.estimate[rows][known].T)
            now = layer.Fields(*obs[known].T)
            filtered[known] = np.stack(layer.filtered(p, before, now, last[known], NUMPY), axis=1)
        self.estimate[rows], self.estimated[rows] = filtered, True
        ahead = layer.predicted(p, layer.Fields(*filtered.T), last, NUMPY)
        mems = [self.memory[int(r)] for r in rows]
        set_speed = np.array([mem.set_speed for mem in mems], dtype=float)
        setting = np.array([mem.time_gap_setting for mem in mems], dtype=np.int64)
        q = self._advanced(set_speed, setting, ahead, target[rows])
        sides = self.sides[rows]
        ok, v_mpc, u0, stats = self.mpc.solve(
            q[0], ahead.ego_speed, ahead.ego_accel, q[1], q[2], sides
        )
        self.sides[rows] = sides
        self.qp.add(stats)
        measured = Measured(*(x[rows] for x in m))
        shaped_v, shaped_u = layer.shaped(p, v_mpc, u0, measured.ego_speed, NUMPY)
        v_mpc, u0 = np.where(ok, shaped_v, v_mpc), np.where(ok, shaped_u, u0)
        # layer.hysteresis around the Switch's bounds of the period before the decision.
        bnd = state_bounds(p.decision, measured, ops=NUMPY)
        v_max = vmax.v_max(bnd, measured.ego_speed, p.decision.vmax, NUMPY)
        _, v_safe = safe_controller.safe_step(
            p.decision.ladder, self.level[rows], bnd.gap, bnd.lead_speed, NUMPY
        )
        hold = layer.held(p, v_mpc, self.mode[rows], np.minimum(v_safe, v_max), v_max, NUMPY)
        return ok, np.where(ok, hold, v_mpc), u0

    def _advanced(
        self, set_speed: np.ndarray, setting: np.ndarray, ahead: layer.Fields, target: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gap, lead speed, lead acceleration) of :func:`safeacc.acc.layer.advanced_observation`
        per row: the virtual target (ego speed and acceleration are the observation's);
        :func:`safeacc.acc.layer.virtual_target` for the rows with a target."""
        p = self.params
        out_gap = np.full(set_speed.size, p.mpc_gap_target)
        out_lead = set_speed.copy()
        out_accel = np.zeros(set_speed.size)
        rows = np.flatnonzero(target)
        if rows.size:
            seen = layer.Fields(*(np.asarray(x)[rows] for x in ahead))
            virtual = layer.virtual_target(p, setting[rows], set_speed[rows], seen, NUMPY)
            out_gap[rows], out_lead[rows], out_accel[rows] = virtual
        return out_gap, out_lead, out_accel
