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
   (:func:`estimate`, :func:`predict`: :func:`~safeacc.acc.layer.estimate`,
   :func:`~safeacc.acc.layer.predict`), as the virtual target of
   :func:`~safeacc.acc.layer.advanced_observation` (the envelope gap's bisection too:
   :func:`envelope_gap`), then :func:`~safeacc.acc.layer.shape` and
   :func:`~safeacc.acc.layer.hysteresis`; elsewhere the driver's demand
   (:func:`~safeacc.acc.layer.driver_plan`);
3. the proved decision :func:`safeacc.core.hybrid.decide` and the request selection of
   :func:`~safeacc.acc.layer.select` on arrays, with the proved layer functions
   :func:`~safeacc.acc.layer.active_request` and :func:`~safeacc.acc.layer.driver_request`
   run on :data:`~safeacc.core.numpy_ops.NUMPY`.

The array forms repeat the float functions' arithmetic operation for operation, so a row
gets the one-by-one controller's numbers (``tests/sim/batch/test_acc.py`` compares whole
runs and the ACC state of every period).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from safeacc.acc import layer, machine
from safeacc.acc.controller import SENSOR_RANGE, Script
from safeacc.acc.machine import ACTIVE, Conditions, Memory, State
from safeacc.core import hybrid, safe_controller, switch, vmax
from safeacc.core.acc_config import HIGH_SPEED, LOW_SPEED, ACCConfig
from safeacc.core.config import Config, validate
from safeacc.core.hybrid import state_bounds
from safeacc.core.model import lag_motion
from safeacc.core.numeric import clip
from safeacc.core.numpy_ops import NUMPY
from safeacc.core.uncertainty import Measured
from safeacc.sim.batch.mpc import BatchMPC
from safeacc.sim.batch.qp import QPStats

NAME = "acc"
"""The controller's name in a :class:`safeacc.sim.batch.simulation.BatchResult`."""
ACTIVE_CODES = np.array(sorted(ACTIVE), dtype=np.int8)


def comfort(acc: ACCConfig, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`ACCConfig.comfort`'s (acceleration, deceleration) [m/s^2] per speed [m/s]."""
    w = np.minimum(np.maximum((speed - LOW_SPEED) / (HIGH_SPEED - LOW_SPEED), 0.0), 1.0)
    accel = acc.comfort_accel_low + (acc.comfort_accel_high - acc.comfort_accel_low) * w
    brake = acc.comfort_brake_low + (acc.comfort_brake_high - acc.comfort_brake_low) * w
    return accel, brake


def envelope_gap(p: layer.LayerParams, speed: np.ndarray) -> np.ndarray:
    """:func:`safeacc.acc.layer.envelope_gap` of every speed [m/s]: the same bisection,
    each row halving its own interval while it is wider than the tolerance."""
    acc = p.acc
    budget = acc.offset_budget
    accel = comfort(acc, speed)[0] + p.comfort_rate * budget
    raised = speed + max(p.max_accel, p.max_brake) * budget
    want = speed + acc.vmax_margin
    zero = np.zeros_like(speed)

    def enough(gap: np.ndarray) -> np.ndarray:
        bnd = state_bounds(p.decision, Measured(gap, raised, accel, zero), ops=NUMPY)
        v_limit = vmax.v_max(bnd, raised, p.decision.vmax, NUMPY)
        return np.asarray(v_limit - (raised - speed) >= want)

    lo = np.zeros_like(speed)
    hi = np.full_like(speed, layer.ENVELOPE_GAP_MAX)
    at_zero = enough(lo)
    while (wide := ~at_zero & (hi - lo > layer.ENVELOPE_TOLERANCE)).any():
        mid = 0.5 * (lo + hi)
        ok = enough(mid)
        hi = np.where(wide & ok, mid, hi)
        lo = np.where(wide & ~ok, mid, lo)
    return np.where(at_zero, 0.0, hi)


def approach_speed(p: layer.LayerParams, error: np.ndarray, lead: np.ndarray) -> np.ndarray:
    """:func:`safeacc.acc.layer.approach_speed` per row."""
    acc = p.acc
    back_off = np.maximum(lead - np.minimum(-acc.approach_gain * error, p.closing_error), 0.0)
    e = np.maximum(error, 0.0)
    braking = np.sqrt(2.0 * acc.approach_brake * e)
    closing = lead + np.minimum(braking, acc.approach_gain * e)
    stopped = lead < layer.STOPPED_LEAD
    return np.where((error < 0.0) & ~stopped, back_off, np.where(stopped, braking, closing))


OBSERVED = ("gap", "ego_speed", "ego_accel", "lead_speed", "lead_accel")
"""The columns of an observation on arrays (those of
:class:`safeacc.control.interface.Observation`)."""


def estimate(
    p: layer.LayerParams,
    before: np.ndarray,
    estimated: np.ndarray,
    obs: np.ndarray,
    previous: np.ndarray,
) -> np.ndarray:
    """:func:`safeacc.acc.layer.estimate` per row: the estimates ``before`` (rows x
    :data:`OBSERVED`; a row not ``estimated`` starts from its measurement) moved one
    period under the requests ``previous`` [m/s^2] and corrected towards ``obs``."""
    before = np.where(estimated[:, None], before, obs)
    dt = p.period
    b_gap, b_speed, b_accel, b_lead, b_lead_accel = before.T
    o_gap, o_speed, o_accel, o_lead, o_lead_accel = obs.T
    # model.lag_motion's closed form is elementwise (its t and tau are scalars here).
    travel, v_pred, a_pred = lag_motion(b_speed, b_accel, previous, dt, p.lag)  # type: ignore[arg-type]
    lead_pred = np.maximum(b_lead + b_lead_accel * dt, 0.0)
    gap_pred = b_gap + 0.5 * (b_lead + lead_pred) * dt - travel
    g_v, g_a, g_d, g_l, g_la = layer.ESTIMATE_GAINS
    v = np.maximum(v_pred + g_v * (o_speed - v_pred), 0.0)
    a = a_pred + g_a * (o_accel - a_pred)
    retarget = np.abs(o_gap - gap_pred) > layer.RETARGET_GAP
    gap = np.where(retarget, o_gap, gap_pred + g_d * (o_gap - gap_pred))
    lead = np.maximum(lead_pred + g_l * (o_lead - lead_pred), 0.0)
    lead = np.where(retarget, o_lead, lead)
    lead_accel = np.where(retarget, 0.0, b_lead_accel + g_la * (o_lead_accel - b_lead_accel))
    out = np.stack([gap, v, a, lead, lead_accel], axis=1)
    return np.where(estimated[:, None], out, obs)


def predict(p: layer.LayerParams, x: np.ndarray, previous: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`safeacc.acc.layer.predict` per row of ``x`` (rows x :data:`OBSERVED`), as
    the columns of :data:`OBSERVED`."""
    gap, speed, accel, lead, lead_accel = x.T
    lat = p.latency
    if lat <= 0.0:
        return gap, speed, accel, lead, lead_accel
    dp, v, a = lag_motion(speed, accel, previous, lat, p.lag)  # type: ignore[arg-type]
    lead_v = np.maximum(lead + lead_accel * lat, 0.0)
    lead_dp = 0.5 * (lead + lead_v) * lat
    return gap + lead_dp - dp, np.maximum(v, 0.0), np.asarray(a), lead_v, lead_accel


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
        inside = np.asarray(layer.inside(p, m, ops=NUMPY), dtype=bool)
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
        u0 = clip(demand, -p.brake, p.max_accel, NUMPY)
        v_mpc = m.ego_speed + u0 / p.gain
        ok = np.ones(n, dtype=bool)
        rows = np.flatnonzero(active)
        self.estimated &= active
        if rows.size:
            ok[rows], v_mpc[rows], u0[rows] = self._proposal(rows, m, lead_accel, target)
        use = ok & np.isfinite(v_mpc) & np.isfinite(u0)  # controllers.usable
        pending = tuple(self.pending[:, j] for j in range(self.pending.shape[1]))
        d = hybrid.decide(
            p.decision, self.level, pending, m, np.where(use, v_mpc, 0.0),
            np.where(use, u0, 0.0), use, ops=NUMPY,
        )  # fmt: skip
        request, mode = self._select(state, demand, d, u0, ok, pending, m.ego_speed)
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
        filtered = estimate(p, self.estimate[rows], self.estimated[rows], obs, last)
        self.estimate[rows], self.estimated[rows] = filtered, True
        gap, speed, accel, lead, lead_acc = predict(p, filtered, last)
        mems = [self.memory[int(r)] for r in rows]
        set_speed = np.array([mem.set_speed for mem in mems], dtype=float)
        q = self._advanced(mems, set_speed, gap, speed, lead, lead_acc, target[rows])
        sides = self.sides[rows]
        ok, v_mpc, u0, stats = self.mpc.solve(q[0], speed, accel, q[1], q[2], sides)
        self.sides[rows] = sides
        self.qp.add(stats)
        # layer.shape at the measured speed.
        measured = Measured(*(x[rows] for x in m))
        c_accel, c_brake = comfort(p.acc, measured.ego_speed)
        shaped = np.minimum(np.maximum(u0, -c_brake), c_accel)
        v_mpc = np.where(ok, v_mpc + p.speed_gain * (shaped - u0), v_mpc)
        u0 = np.where(ok, shaped, u0)
        # layer.hysteresis around the Switch's bounds of the period before the decision.
        bnd = state_bounds(p.decision, measured, ops=NUMPY)
        v_max = vmax.v_max(bnd, measured.ego_speed, p.decision.vmax, NUMPY)
        _, v_safe = safe_controller.safe_step(
            p.decision.ladder, self.level[rows], bnd.gap, bnd.lead_speed, NUMPY
        )
        low = np.minimum(v_safe, v_max)
        h = p.acc.hysteresis
        mode = self.mode[rows]
        to_max = ok & (mode == switch.VMAX) & (v_max - h < v_mpc) & (v_mpc < v_max)
        to_safe = ok & (mode == switch.SAFE) & (low < v_mpc) & (v_mpc < low + h)
        v_mpc = np.where(to_max, v_max, np.where(to_safe, low, v_mpc))
        return ok, v_mpc, u0

    def _advanced(
        self,
        mems: list[Memory],
        set_speed: np.ndarray,
        gap: np.ndarray,
        speed: np.ndarray,
        lead: np.ndarray,
        lead_accel: np.ndarray,
        target: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gap, lead speed, lead acceleration) of :func:`safeacc.acc.layer.advanced_observation`
        per row: the virtual target (ego speed and acceleration are the observation's)."""
        p = self.params
        out_gap = np.full(gap.size, p.mpc_gap_target)
        out_lead = set_speed.copy()
        out_accel = np.zeros(gap.size)
        rows = np.flatnonzero(target)
        if rows.size:
            v = speed[rows]
            time_gap = np.array([p.acc.time_gap(mems[int(r)].time_gap_setting) for r in rows])
            timed = p.acc.standstill_gap + time_gap * np.maximum(v, 0.0)
            reference = np.maximum(timed, envelope_gap(p, v) + layer.tracking_deficit(p))
            error = gap[rows] - reference
            approach = approach_speed(p, error, lead[rows])
            top = set_speed[rows]
            follow = (error <= 0.0) & (approach <= top)
            out_gap[rows] = p.mpc_gap_target + np.minimum(error, 0.0)
            out_lead[rows] = np.minimum(approach, top)
            out_accel[rows] = np.where(follow, lead_accel[rows], 0.0)
        return out_gap, out_lead, out_accel

    def _select(
        self,
        state: np.ndarray,
        demand: np.ndarray,
        d: hybrid.Decision,
        u0: np.ndarray,
        ok: np.ndarray,
        pending: tuple[np.ndarray, ...],
        speed: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(request [m/s^2], mode reported) of :func:`safeacc.acc.layer.select` per row."""
        p = self.params
        decided = np.asarray(d.accel, dtype=float)
        dmode = np.asarray(d.mode, dtype=np.int64)
        emergency = np.asarray(d.emergency, dtype=bool)
        active = np.isin(state, ACTIVE_CODES)
        # ACTIVE: the decision's request lowered to the proposal (D1).
        cap = np.where(ok, u0, decided)
        cap = np.where(state == State.HOLD, np.minimum(cap, -p.acc.hold_brake), cap)
        own = (cap <= decided) | (dmode == switch.MPC)
        active_req = np.asarray(layer.active_request(decided, cap, p.brake, NUMPY), dtype=float)
        active_mode = np.where(own & ~emergency, switch.MPC, dmode)
        # OFF, STANDBY, OVERRIDE: the driver's demand while admissible (D2).
        driver_req, kept = layer.driver_request(p, d.bounds, demand, pending, decided, NUMPY)
        driver_mode = np.where(kept, switch.MPC, dmode)
        request = np.where(active, active_req, np.asarray(driver_req, dtype=float))
        return request, np.where(active, active_mode, driver_mode)
