"""The ACC layer on top of the proved Hybrid Controller: the driver's references in, the
request out, the proved decision unchanged in between.

Per period (the simulator's :class:`safeacc.acc.controller.ACCController` and the
monitor's :mod:`safeacc.monitor.driver` run the same functions, and the batched
simulator's :class:`safeacc.acc.batch.BatchACC` too, on arrays):

1. :func:`conditions`: what the state machine needs, among it whether the state is
   inside the proved invariant (:func:`inside`: the proved check
   :func:`safeacc.core.hybrid.engage_check`, and the measured speed below v_max, below
   which every request in [-b, a_m] is admissible, obligation 6a);
2. :func:`safeacc.acc.machine.step`;
3. in an ACTIVE state, the advanced controller (the MPC) is asked with the driver's
   references (:func:`advanced_observation`) and its proposal is held inside the comfort
   limits (:func:`shape`); in OFF, STANDBY and OVERRIDE the proposal is the driver's own
   demand (:func:`driver_plan`);
4. the proved decision, :func:`safeacc.core.hybrid.decide` (unchanged: its obligations
   hold for *any* proposal, so for the ACC's too);
5. :func:`select`: the request sent.  ACTIVE: the decision's request (at a standstill in
   HOLD at most -``acc.hold_brake``).  OFF, STANDBY, OVERRIDE: the driver's demand as long
   as it is admissible (it keeps the invariant: the system never brakes against the
   driver), else the decision's request, with a forward-collision warning.

The references (:func:`advanced_observation`) reach the MPC without a change to it: its
cost is the gap error d_k - d_c and the speed error v_k - v_lead,k, so the MPC is asked
about a virtual target: at d_c plus the gap error to the reference where that error is
negative (too close: the MPC backs off to the reference exactly, since the gap enters
the cost affinely), moving at the smaller of the set speed and the *approach speed*,
the lead's speed plus a closing speed that falls to 0 at the reference (a braking curve
at ``acc.approach_brake`` far from it, linear near it) and below the lead's speed inside
it (a back-off linear in the gap error, at most the closing speed's declared error: it
takes up a sensor bias the MPC's gap cost alone left standing).  Speed control (no target) is
the virtual target at d_c moving at the set speed.  The MPC's horizon (1 s) is too
short to see a slow car 100 m ahead; the approach speed makes it slow down in time, at
about ``acc.approach_brake``.  Everything is continuous in the gap, so the MPC's
reference does not jump between speed control and following.

The gap reference (:func:`gap_reference`) is the larger of the driver's time gap,
d0 + t_gap v (ISO 15622), and the *envelope gap* (:func:`envelope_gap`): the smallest gap
at which v_max stays ``acc.vmax_margin`` above the speed, with the acceleration at the
comfort limit, its measurement error, and the widening of the frames' alignment at
``acc.offset_budget`` of sampling offset, plus the :func:`tracking_deficit`, how far
inside the reference steady following may settle when the measured closing speed errs
by its declared bound.  Asking for no less keeps steady following inside v_max with a
margin: the Switch does not fall to v_max every period (the chatter of issue 14) and a
sampling offset within the budget does not reach the emergency rule.

The arithmetic is written once over :class:`safeacc.core.numeric.Ops` (its rules: no
Python ``if``, ``min``, ``max`` or ``abs`` on a number, ``ops.ite`` instead, loops of a
fixed length), as :func:`safeacc.core.hybrid.decide` is: the functions taking ``ops``
run on floats (:data:`~safeacc.core.numeric.FLOAT`, the default) and on numpy arrays
with one element per scenario (:data:`~safeacc.core.numpy_ops.NUMPY`, the batched ACC).
Those working on the float API's types (:func:`estimate`, :func:`predict`,
:func:`advanced_observation`, :func:`shape`, :func:`hysteresis`, :func:`driver_plan`,
:func:`select`: an :class:`~safeacc.control.interface.Observation`, an
:class:`~safeacc.control.interface.MPCResult`, the machine's
:class:`~safeacc.acc.machine.Memory`) unpack them and call their number forms
(:func:`filtered`, :func:`predicted`, :func:`virtual_target`, :func:`shaped`,
:func:`held`, :func:`driver_proposal`, :func:`active_selection` and
:func:`driver_selection`; :func:`choose` is both, per row).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from safeacc.acc.machine import ACTIVE, STANDSTILL_SPEED, Conditions, DriverInput, Memory, State
from safeacc.control.interface import MPCResult, Observation
from safeacc.core import switch, vmax
from safeacc.core.acc_config import ACCConfig
from safeacc.core.config import Config
from safeacc.core.hybrid import Decision, DecisionParams, engage_check, state_bounds
from safeacc.core.model import lag_motion, speed_gain
from safeacc.core.numeric import FLOAT, Bool, Num, Ops, clip
from safeacc.core.uncertainty import Bounds, Measured

STOPPED_LEAD = 0.5
"""[m/s]: below this :func:`approach_speed` fades from the moving lead's law to the
stopped lead's (linearly in the lead speed, all stopped at 0)."""
ENVELOPE_GAP_MAX = 2000.0
"""[m]: the largest envelope gap searched (far beyond any sensor range)."""
ENVELOPE_TOLERANCE = 0.01
"""[m]: the bisection's resolution of the envelope gap (rounded up)."""


# Shaped like proofs.world.World's fields only: those are the declared uncertainty as exact
# Fractions for z3, these the ACC layer's float constants derived from the configuration.
@dataclass(frozen=True)
class LayerParams:
    """The constants of the ACC layer (from the configuration)."""

    acc: ACCConfig
    decision: DecisionParams
    period: float
    """[s]."""
    gain: float
    """k [1/s]: control.tracking_gain."""
    mpc_gap_target: float
    """d_c [m]: mpc.gap_target, the MPC's own gap target."""
    max_speed: float
    """[m/s]: mpc.max_speed, the largest set speed."""
    speed_gain: float
    """[s]: how much one m/s^2 of the first input changes the MPC's predicted speed one
    period ahead (B_d's speed entry, eq. 4-5)."""
    comfort_rate: float
    """[m/s^3]: the fastest change of the actuator while requests and acceleration stay
    in the comfort limits, (a_c + b_c) / tau_min at the lowest speed."""
    max_accel: Num
    """a_m [m/s^2]: vehicle.max_accel (an exact rational in the proofs)."""
    max_brake: float
    """B [m/s^2]: vehicle.max_brake, the ego's largest deceleration (the alignment of
    the frames raises the speed by B times the offset when the lead frame is the older,
    :func:`safeacc.monitor.glue.align`)."""
    closing_error: float
    """[m/s]: bound on the error of the measured closing speed the MPC is given, lead
    speed minus ego speed: uncertainty.lead_speed_error + uncertainty.ego_speed_error."""
    speed_error: float
    """[m/s]: uncertainty.ego_speed_error, the bound on the measured ego speed's error
    (the comfort limits hold at every true speed within it, :func:`comfort_limits`)."""
    brake: Num
    """b [m/s^2]: safe.emergency_brake (an exact rational in the proofs)."""
    latency: float
    """L [s]: uncertainty.latency."""
    lag: float
    """tau [s]: vehicle.actuator_lag, the model's lag."""

    @classmethod
    def from_config(cls, config: Config) -> LayerParams:
        acc = config.acc
        accel_low, brake_low, _ = acc.comfort(0.0)
        return cls(
            acc=acc,
            decision=DecisionParams.from_config(config),
            period=config.control.period,
            gain=config.control.tracking_gain,
            mpc_gap_target=config.mpc.gap_target,
            max_speed=config.mpc.max_speed,
            speed_gain=speed_gain(config.vehicle.actuator_lag, config.control.period),
            comfort_rate=(accel_low + brake_low) / config.uncertainty.actuator_lag_min,
            max_accel=config.vehicle.max_accel,
            max_brake=config.vehicle.max_brake,
            closing_error=config.uncertainty.lead_speed_error + config.uncertainty.ego_speed_error,
            speed_error=config.uncertainty.ego_speed_error,
            brake=config.safe.emergency_brake,
            latency=config.uncertainty.latency,
            lag=config.vehicle.actuator_lag,
        )


SPEED_BOUND_MARGIN = 2.0
"""[m/s]: how far above mpc.max_speed (the largest set speed) the ACC's MPC puts its
speed bound.  The set speed is the MPC's reference; a hard bound at the set speed made
the MPC brake at its limit whenever a speed measurement read above it (the empty-road
phantom braking of issue 14)."""


def mpc_config(config: Config) -> Config:
    """The configuration of the ACC's MPC: ``config`` with ``acc.mpc_weights`` as the
    MPC's weights (the paper's weights limit-cycle in the declared world with the
    latency compensation, :func:`predict`; measured in ``tests/acc``) and its speed bound
    :data:`SPEED_BOUND_MARGIN` above mpc.max_speed."""
    return config.replace(
        mpc={
            "weights": tuple(config.acc.mpc_weights),
            "max_speed": config.mpc.max_speed + SPEED_BOUND_MARGIN,
        }
    )


def vmax_of(p: LayerParams, m: Measured, age: float = 0.0) -> tuple[Bounds, float]:
    """(bounds, v_max [m/s]) exactly as :func:`safeacc.core.hybrid.decide` computes them."""
    bnd = state_bounds(p.decision, m, age)
    return bnd, float(vmax.v_max(bnd, m.ego_speed, p.decision.vmax))


def inside(p: LayerParams, m: Measured, age: Num = 0.0, ops: Ops = FLOAT) -> Bool:
    """The engagement condition: the proved invariant check
    :func:`safeacc.core.hybrid.engage_check` (obligation 5m: the controller may take over)
    and the measured speed below v_max, so that the ACC takes over without braking at
    once (obligation D3 of ``proofs/driving.py``: then every request in [-b, a_m] is
    admissible)."""
    bnd = state_bounds(p.decision, m, age, ops)
    below = m.ego_speed < vmax.v_max(bnd, m.ego_speed, p.decision.vmax, ops)
    return ops.and_(engage_check(p.decision, m, age, ops), below)


def active_request(decided: Num, cap: Num, brake: Num, ops: Ops = FLOAT) -> Num:
    """An ACTIVE state's request [m/s^2]: the decision's request ``decided`` lowered to
    the ACC's ``cap``, never below -``brake`` (obligation D1)."""
    return ops.max(ops.min(decided, cap), -brake)


def driver_request(
    p: LayerParams,
    bounds: Bounds,
    demand: Num,
    pending: Sequence[Num],
    decided: Num,
    ops: Ops = FLOAT,
) -> tuple[Num, Bool]:
    """(request [m/s^2], the driver's demand kept the invariant) in OFF, STANDBY and
    OVERRIDE: the driver's ``demand`` clipped to [-b, a_m] when it is admissible, else the
    decision's request ``decided`` (obligation D2)."""
    u = clip(demand, -p.brake, p.max_accel, ops)
    ok = vmax.admissible(bounds, u, pending, p.decision.vmax, ops)
    return ops.ite(ok, u, decided), ok


def conditions(
    p: LayerParams,
    m: Measured,
    target: bool,
    fault: bool,
    age: float = 0.0,
) -> Conditions:
    """The state machine's :class:`Conditions` for this period's measurements."""
    return Conditions(
        speed=float(m.ego_speed),
        target=target,
        target_departing=target and float(m.lead_speed) > 0.5,
        inside=bool(inside(p, m, age)),
        fault=fault,
    )


def _halvings(width: float, tolerance: float) -> int:
    """How often an interval ``width`` wide is halved until it is at most ``tolerance``."""
    count = 0
    while width > tolerance:
        width *= 0.5
        count += 1
    return count


ENVELOPE_STEPS = _halvings(ENVELOPE_GAP_MAX, ENVELOPE_TOLERANCE)
"""The bisection steps of :func:`envelope_gap`: the halvings of [0, ENVELOPE_GAP_MAX]
down to ENVELOPE_TOLERANCE (every width is ENVELOPE_GAP_MAX / 2^k exactly, so each
bisection of it takes exactly this many steps)."""


def envelope_measured(p: LayerParams, speed: Num, ops: Ops = FLOAT) -> tuple[Num, Num]:
    """(speed [m/s], acceleration [m/s^2]): the largest the decision may read in steady
    following at ``speed`` after the sampling offset ``acc.offset_budget`` (as
    :func:`envelope_gap`'s docstring explains): the speed raised by max(a_m, B) times the
    budget, the acceleration at the comfort limit plus the comfort rate times it."""
    budget = p.acc.offset_budget
    raised = speed + max(p.max_accel, p.max_brake) * budget
    return raised, p.acc.comfort(speed, ops)[0] + p.comfort_rate * budget


def envelope_holds(p: LayerParams, gap: Num, speed: Num, ops: Ops = FLOAT) -> Bool:
    """True when at ``gap`` [m] v_max is at least ``speed + acc.vmax_margin`` [m/s] for
    steady following at ``speed``, read as :func:`envelope_measured` (:func:`envelope_gap`'s
    test; D5 and D6 of ``proofs/driving.py``)."""
    raised, accel = envelope_measured(p, speed, ops)
    # steady following: the car ahead at the ego's speed (its stopping distance counts
    # when uncertainty.lead_brake_max bounds its braking; vmax.room)
    bnd = state_bounds(p.decision, Measured(gap, raised, accel, speed), ops=ops)
    return vmax.v_max(bnd, raised, p.decision.vmax, ops) - (raised - speed) >= (
        speed + p.acc.vmax_margin
    )


def envelope_gap(p: LayerParams, speed: Num, ops: Ops = FLOAT) -> Num:
    """The smallest gap [m] (to ``ENVELOPE_TOLERANCE``, rounded up) at which v_max, for
    the acceleration at the comfort limit and the sampling offset ``acc.offset_budget``,
    is at least ``speed + acc.vmax_margin`` [m/s] (module docstring).

    The offset widens the measurements as :func:`safeacc.monitor.glue.align` does for
    an offset of either sign up to the budget t_o: the acceleration by the comfort
    rate times t_o, the speed by max(a_m, B) t_o (a_m t_o when the lead frame is the
    newer, B t_o when it is the older: the ego may have been braking at B since).
    The rise counted was a_m t_o before, though the monitor's LeadObject is the older
    frame: at 40 ms the decision's speed was raised by 0.48 m/s (B = 12 m/s^2), of which
    the envelope counted 0.15 m/s (a_m = 3 m/s^2 over the 50 ms budget).

    A bisection of [0, ENVELOPE_GAP_MAX] in :data:`ENVELOPE_STEPS` steps, each keeping
    the half with the sought gap by ``ops.ite``, so the same arithmetic runs on floats
    and on an array of speeds (:data:`~safeacc.core.numpy_ops.NUMPY`); 0 when the gap 0
    is enough."""

    def enough(gap: Num) -> Bool:
        return envelope_holds(p, gap, speed, ops)

    lo: Num = 0.0
    hi: Num = ENVELOPE_GAP_MAX
    for _ in range(ENVELOPE_STEPS):
        mid = 0.5 * (lo + hi)
        ok = enough(mid)
        lo, hi = ops.ite(ok, lo, mid), ops.ite(ok, mid, hi)
    return ops.ite(enough(0.0), 0.0, hi)


def time_gap_target(p: LayerParams, setting: Num, speed: Num, ops: Ops = FLOAT) -> Num:
    """The driver's gap target d0 + t_gap v [m] (ISO 15622's time gap) for the time-gap
    ``setting`` (an index) at ``speed`` [m/s]."""
    return p.acc.standstill_gap + p.acc.time_gap(setting, ops) * ops.max(speed, 0.0)


def tracking_deficit(p: LayerParams) -> float:
    """[m]: how far inside the gap reference steady following may settle when the
    measured closing speed errs by its bound ``p.closing_error`` (delta = lead speed
    error + ego speed error), with the approach speed's back-off
    (:func:`approach_speed`): delta / ``acc.approach_gain``.

    In steady following the true speeds are equal, so the MPC's measured ego speed is
    off the measured lead speed by at most delta; the MPC settles where its target
    speed, lead + k e (k = approach_gain, e < 0 the gap error; the back-off is capped at
    delta, so it reaches k e = -delta), meets its own speed, and its own gap cost only
    adds to the back-off: |e| <= delta / k.  Without the back-off the MPC's gap cost
    alone (its 1 s horizon, weights ``acc.mpc_weights``) held the error: with the bus's
    biased errors (delta = 0.25 m/s) it settled about 5 m inside the reference, which
    took 1.7 m/s of v_max (issue 14)."""
    return p.closing_error / p.acc.approach_gain


def gap_reference(p: LayerParams, setting: Num, speed: Num, ops: Ops = FLOAT) -> Num:
    """The gap [m] the MPC is asked to keep at ``speed`` [m/s]: the time gap, at least the
    envelope gap plus the :func:`tracking_deficit` (so that the car stays
    ``acc.vmax_margin`` below v_max wherever within the declared errors steady following
    settles)."""
    return ops.max(
        time_gap_target(p, setting, speed, ops),
        envelope_gap(p, speed, ops) + tracking_deficit(p),
    )


def approach_speed(p: LayerParams, gap_error: Num, lead_speed: Num, ops: Ops = FLOAT) -> Num:
    """The speed [m/s] at which to approach a target ``gap_error`` [m] beyond the gap
    reference: the lead's speed plus the closing speed from which the error is taken
    up at ``acc.approach_brake``, sqrt(2 b_a e), and near the reference the linear
    ``acc.approach_gain`` e (the smaller of the two).  Inside the reference (e < 0) the
    lead's speed less the back-off -k e, at most ``p.closing_error``: enough to take up a
    bias of the measured closing speed (:func:`tracking_deficit`), and no more, so a
    cut-in is still taken up by the MPC's gap cost as before (never below 0: the lead
    does not reverse).  Behind a stopped lead the braking curve alone (0 inside the
    reference), so the car comes to a stop at the reference instead of creeping towards
    it; below :data:`STOPPED_LEAD` the two laws are blended by the lead's speed, so the
    target speed is continuous in both the gap error and the lead speed."""
    acc = p.acc
    back_off = ops.max(lead_speed - ops.min(-acc.approach_gain * gap_error, p.closing_error), 0.0)
    e = ops.max(gap_error, 0.0)
    braking = ops.sqrt(2.0 * acc.approach_brake * e)
    # behind a stopped lead: stop at the reference in finite time, not creep.  "Stopped"
    # fades in below STOPPED_LEAD (the weight of the moving lead's law falls linearly to
    # 0 at standstill): a switch at the threshold made the target speed jump by up to
    # sqrt(2 b_a e) - k e, and the request with it (-1.1 -> -4.7 m/s^2 in one period on
    # the sinusoid A = 12 m/s, T = 20 s, as the lead slowed through 0.5 m/s)
    moving = clip(lead_speed / STOPPED_LEAD, 0.0, 1.0, ops)
    closing = moving * (lead_speed + ops.min(braking, acc.approach_gain * e))
    closing = closing + (1.0 - moving) * braking
    return ops.ite(gap_error < 0.0, moving * back_off, closing)


ESTIMATE_GAINS = (0.3, 0.2, 0.3, 0.3, 0.2)
"""The estimator's gains on the measured ego speed and acceleration, gap, lead speed and
lead acceleration (:func:`estimate`)."""
RETARGET_GAP = 3.0
"""[m]: a gap measurement this far from the estimate is a new target (cut-in, cut-out):
the estimate restarts from the measurement."""


class Fields(NamedTuple):
    """The numbers of an :class:`~safeacc.control.interface.Observation`, without its
    checks: floats, or arrays with one element per scenario (the batched ACC,
    :mod:`safeacc.acc.batch`, with :data:`~safeacc.core.numpy_ops.NUMPY`)."""

    gap: Num
    """[m]."""
    ego_speed: Num
    """[m/s]."""
    ego_accel: Num
    """[m/s^2]."""
    lead_speed: Num
    """[m/s]."""
    lead_accel: Num
    """[m/s^2]."""


def fields(obs: Observation) -> Fields:
    """The numbers of ``obs``."""
    return Fields(obs.gap, obs.ego_speed, obs.ego_accel, obs.lead_speed, obs.lead_accel)


def estimate(
    p: LayerParams, before: Observation | None, obs: Observation, previous: float
) -> Observation:
    """``obs`` filtered: the last estimate ``before`` moved one period (the ego by the
    model's lag under the request ``previous`` [m/s^2], the lead at the estimated
    acceleration), corrected towards the measurement by :data:`ESTIMATE_GAINS` (None,
    or a gap :data:`RETARGET_GAP` off: the measurement itself).  For the advanced
    controller only (the proved decision takes the measurements with their declared
    errors): measurement errors that change sign each period made the MPC's requests
    change with them, and the monitor's lead acceleration, a difference of two lead
    speeds 0.1 s apart, moves by 10 m/s^2 when their errors flip.  The arithmetic:
    :func:`filtered`."""
    if before is None:
        return obs
    return Observation(*filtered(p, fields(before), fields(obs), previous))


def filtered(
    p: LayerParams, before: Fields, obs: Fields, previous: Num, ops: Ops = FLOAT
) -> Fields:
    """:func:`estimate` of an estimate ``before``: on floats, or on arrays per scenario."""
    dt = p.period
    travel, v_pred, a_pred = lag_motion(before.ego_speed, before.ego_accel, previous, dt, p.lag)
    lead_pred = ops.max(before.lead_speed + before.lead_accel * dt, 0.0)
    gap_pred = before.gap + 0.5 * (before.lead_speed + lead_pred) * dt - travel
    g_v, g_a, g_d, g_l, g_la = ESTIMATE_GAINS
    v = ops.max(v_pred + g_v * (obs.ego_speed - v_pred), 0.0)
    a = a_pred + g_a * (obs.ego_accel - a_pred)
    miss = obs.gap - gap_pred
    retarget = ops.or_(miss > RETARGET_GAP, miss < -RETARGET_GAP)  # |miss| > RETARGET_GAP
    gap = gap_pred + g_d * (obs.gap - gap_pred)
    lead = ops.max(lead_pred + g_l * (obs.lead_speed - lead_pred), 0.0)
    lead_accel = before.lead_accel + g_la * (obs.lead_accel - before.lead_accel)
    return Fields(
        ops.ite(retarget, obs.gap, gap),
        v,
        a,
        ops.ite(retarget, obs.lead_speed, lead),
        ops.ite(retarget, 0.0, lead_accel),
    )


def predict(p: LayerParams, obs: Observation, previous: float) -> Observation:
    """``obs`` moved forward by the latency L under the request ``previous`` [m/s^2]
    still acting (the model's lag, the lead's measured acceleration held): the state the
    new request will meet when it reaches the actuator (latency compensation; the MPC
    itself plans from the instant of the measurement).  The arithmetic:
    :func:`predicted`."""
    if p.latency <= 0.0:
        return obs
    return Observation(*predicted(p, fields(obs), previous))


def predicted(p: LayerParams, obs: Fields, previous: Num, ops: Ops = FLOAT) -> Fields:
    """:func:`predict` on floats, or on arrays per scenario."""
    lat = p.latency
    if lat <= 0.0:
        return obs
    dp, v, a = lag_motion(obs.ego_speed, obs.ego_accel, previous, lat, p.lag)
    lead_v = ops.max(obs.lead_speed + obs.lead_accel * lat, 0.0)
    lead_dp = 0.5 * (obs.lead_speed + lead_v) * lat
    return Fields(obs.gap + lead_dp - dp, ops.max(v, 0.0), a, lead_v, obs.lead_accel)


def virtual_target(
    p: LayerParams, setting: Num, set_speed: Num, obs: Fields, ops: Ops = FLOAT
) -> tuple[Num, Num, Num]:
    """(gap [m], speed [m/s], acceleration [m/s^2]) of the virtual target the MPC is
    asked about while a lead is detected (:func:`advanced_observation`), for the
    driver's time-gap ``setting`` (an index) and ``set_speed`` [m/s].

    The target's acceleration is the lead's a :func:`tracking_deficit` (2.3 m on the
    defaults) or more inside the reference, none at or beyond it, and in between a
    share growing linearly: a switch at the reference itself turned the measured gap's
    noise there, where steady following settles, into the MPC's feedforward of the
    lead's braking on one period and none on the next (requests alternating +2.4 / -4.0
    m/s^2 on the paper's sinusoid A = 6 m/s, T = 20 s, while the lead braked).  The
    fade lies inside the reference: fading beyond it instead left the sinusoids as
    smooth but raised the RMS jerk of steady following under adversarial sensor errors
    on the bus by 12-19 % (``python -m safeacc.acc.study --part bus``), where inside it
    lowered it by 25-28 %.  Without a declared closing-speed error the deficit is 0 and the
    share a step at the reference (a division by it raised ZeroDivisionError on
    ``examples/paper.toml`` until 2026-12-24).  Above the set speed the target moves at
    the set speed, without acceleration."""
    error = obs.gap - gap_reference(p, setting, obs.ego_speed, ops)
    speed = approach_speed(p, error, obs.lead_speed, ops)
    width = tracking_deficit(p)  # 0: no closing-speed error declared, no noise to fade over
    share = clip(-error / width, 0.0, 1.0, ops) if width > 0.0 else ops.ite(error < 0.0, 1.0, 0.0)
    return (
        p.mpc_gap_target + ops.min(error, 0.0),
        ops.min(speed, set_speed),
        ops.ite(speed <= set_speed, share * obs.lead_accel, 0.0),
    )


def advanced_observation(
    p: LayerParams, mem: Memory, obs: Observation, target: bool
) -> Observation:
    """What the MPC is asked in an ACTIVE state: a virtual target at the MPC's own gap
    target d_c plus the gap error to the reference where it is negative (too close),
    moving at the smaller of the set speed and the approach speed (:func:`approach_speed`;
    module docstring; :func:`virtual_target`); without a target, at d_c moving at the
    set speed.  ``obs`` is the measured observation (already moved by :func:`predict`),
    ``target`` whether a lead is detected."""
    assert mem.set_speed is not None
    if not target:
        return Observation(p.mpc_gap_target, obs.ego_speed, obs.ego_accel, mem.set_speed, 0.0)
    gap, speed, accel = virtual_target(p, mem.time_gap_setting, mem.set_speed, fields(obs))
    return Observation(gap, obs.ego_speed, obs.ego_accel, speed, accel)


def shape(p: LayerParams, res: MPCResult, speed: float) -> MPCResult:
    """The MPC's proposal held inside the comfort limits at every true speed the measured
    ``speed`` [m/s] allows: its first input clipped to [-b_c, a_c]
    (:func:`comfort_limits`), the predicted speed moved with it.

    The jerk limit is not enforced by clipping the change of the input: a rate limiter
    the MPC does not know of adds phase lag, and with the lag and latency of the
    declared world it drove steady following into a limit cycle (speed swinging by
    +-1.8 m/s, RMS jerk 1.8 m/s^3, against 0.02 m/s^3 without it, measured on the
    scenario of ``tests/acc/test_controller.py``); the MPC's own input weight keeps the
    jerk low, and :mod:`safeacc.acc.comfort` checks it against ``acc.jerk_*``.  The
    arithmetic: :func:`shaped`."""
    if not res.ok:
        return res
    v_mpc, u0 = shaped(p, res.v_mpc, res.u0, speed)
    return res._replace(ok=True, v_mpc=v_mpc, u0=u0)


def comfort_limits(p: LayerParams, speed: Num, ops: Ops = FLOAT) -> tuple[Num, Num]:
    """(largest acceleration, largest deceleration) [m/s^2, both positive] that are inside
    the comfort limits at every true speed the measured ``speed`` [m/s] allows (within
    ``p.speed_error``): each limit is linear in the speed between two clips
    (:meth:`~safeacc.core.acc_config.ACCConfig.comfort`), so its least over the interval
    is at one of the ends.  At the measured speed alone a speed read 0.2 m/s low let
    requests of -3.57 m/s^2 pass at a true 19.46 m/s, where the limit is -3.55 (4
    requests on one of the 55 drive cycles, the comfort table in the README)."""
    accel_lo, brake_lo, _ = p.acc.comfort(speed - p.speed_error, ops)
    accel_hi, brake_hi, _ = p.acc.comfort(speed + p.speed_error, ops)
    return ops.min(accel_lo, accel_hi), ops.min(brake_lo, brake_hi)


def shaped(p: LayerParams, v_mpc: Num, u0: Num, speed: Num, ops: Ops = FLOAT) -> tuple[Num, Num]:
    """(predicted speed [m/s], first input [m/s^2]) of a proposal ``(v_mpc, u0)`` held
    inside the comfort limits at the measured ``speed`` [m/s] (:func:`shape`,
    :func:`comfort_limits`): on floats, or on arrays per scenario."""
    accel, brake = comfort_limits(p, speed, ops)
    u = clip(u0, -brake, accel, ops)
    return v_mpc + p.speed_gain * (u - u0), u


def hysteresis(p: LayerParams, res: MPCResult, mode: int, v_safe: float, v_max: float) -> MPCResult:
    """The proposal with the ACC's hysteresis around the Switch's bounds: after a period
    in VMAX (SAFE) mode a proposal within ``acc.hysteresis`` [m/s] below v_max (above
    v_safe) is taken as the bound itself, so the Switch stays in that mode until the
    proposal has left the band.  The Switch's obligations hold for any proposal, so
    for this one (the request it leads to is the tracking law towards the bound with
    the proposal's feedforward: continuous at the band's edge).  The arithmetic:
    :func:`held`."""
    if not res.ok:
        return res
    v = held(p, res.v_mpc, mode, v_safe, v_max)
    return res if v == res.v_mpc else res._replace(v_mpc=v)  # outside the band: res


def held(p: LayerParams, v_mpc: Num, mode: Num, v_safe: Num, v_max: Num, ops: Ops = FLOAT) -> Num:
    """The predicted speed [m/s] of a proposal with :func:`hysteresis` (``mode``: the
    Switch's mode of the period before, :mod:`safeacc.core.switch` codes; ``v_safe``,
    ``v_max`` [m/s] its bounds): on floats, or on arrays per scenario."""
    h = p.acc.hysteresis
    to_max = ops.and_(mode == switch.VMAX, v_max - h < v_mpc, v_mpc < v_max)
    to_safe = ops.and_(mode == switch.SAFE, v_safe < v_mpc, v_mpc < v_safe + h)
    return ops.ite(to_max, v_max, ops.ite(to_safe, v_safe, v_mpc))


def driver_plan(p: LayerParams, inp: DriverInput, speed: float) -> MPCResult:
    """The driver's demand as a plan for ``decide``: ``(v + u_d / k, u_d)`` with u_d the
    pedals' demand clipped to [-b, a_m]; the tracking law then gives exactly u_d
    (:func:`driver_proposal`)."""
    v, u = driver_proposal(p, inp.driver_accel, speed)
    return MPCResult(True, v, u, "driver", 0, 0.0)


def driver_proposal(p: LayerParams, demand: Num, speed: Num, ops: Ops = FLOAT) -> tuple[Num, Num]:
    """(v + u_d / k [m/s], u_d [m/s^2]) of :func:`driver_plan` for the pedals' ``demand``
    [m/s^2] at ``speed`` [m/s]: on floats, or on arrays per scenario."""
    u = clip(demand, -p.brake, p.max_accel, ops)
    return speed + u / p.gain, u


@dataclass(frozen=True)
class Selection:
    """What :func:`select` decided."""

    request: float
    """[m/s^2]: the request sent."""
    mode: int
    """The mode reported (:mod:`safeacc.core.switch` codes): MPC when the ACC's own
    proposal or the driver's demand was sent, else the decision's mode."""
    driver: bool
    """True when the driver's demand was sent as it is."""
    take_over: bool
    """Take-over request: the ACC disengaged on a fault, or needs more than the comfort
    deceleration while moving, or the emergency rule fired while engaged."""
    fcw: bool
    """Forward-collision warning: the emergency rule fired, or the driver's demand left
    the invariant (was not admissible) and the system braked."""


def select(
    p: LayerParams,
    mem: Memory,
    inp: DriverInput,
    d: Decision,
    proposal: MPCResult,
    pending: Sequence[float],
    speed: float,
) -> Selection:
    """The request sent for state ``mem.state`` (module docstring, step 5).

    ``d`` is this period's decision, ``proposal`` the plan it was given (the ACC's
    shaped MPC proposal in an ACTIVE state), ``pending`` the requests before it (the
    latest first), ``speed`` [m/s] the measured ego speed.

    ACTIVE: in SAFE mode the ACC's proposal (at a standstill in HOLD at most
    -``acc.hold_brake``) clipped to [-b, a_m] when it passes the admissibility test and
    the emergency rule did not fire, else the smaller of the decision's request and the
    proposal, never below -b.  The decision's request is -b or admissible (obligation
    5c), and a smaller request in [-b, a_m] is admissible when a larger one is (the reach
    bound grows with the request, 6d and 6e), so the ACC may lower the decision's
    request, and raise it only to an admissible request (D1 of ``proofs/driving.py``):
    the Switch's v_safe, a floor for the paper's efficiency, never drives the car above
    the driver's set speed, and SAFE mode's nominal braking does not reach the bus while
    the ACC's own request keeps the invariant.  OFF, STANDBY, OVERRIDE:
    :func:`driver_request` (D2).  The arithmetic: :func:`active_selection`,
    :func:`driver_selection`.
    """
    if mem.state in ACTIVE:
        sel = active_selection(
            p, mem.state == State.HOLD, mem.take_over, d, proposal.ok, proposal.u0, speed,
            pending,
        )  # fmt: skip
    else:
        sel = driver_selection(p, mem.take_over, inp.driver_accel, d, pending)
    return Selection(
        float(sel.request), int(sel.mode), bool(sel.driver), bool(sel.take_over), bool(sel.fcw)
    )


def active_selection(
    p: LayerParams,
    hold: Bool,
    take_over: Bool,
    d: Decision,
    ok: Bool,
    u0: Num,
    speed: Num,
    pending: Sequence[Num],
    ops: Ops = FLOAT,
) -> Selection:
    """:func:`select` in an ACTIVE state, on numbers: ``hold`` (the state is HOLD),
    ``take_over`` (the machine's take-over request), the proposal's ``ok`` and first
    input ``u0`` [m/s^2], the measured ``speed`` [m/s], the requests ``pending`` before
    this period's (the latest first); on floats, or on arrays per scenario (a
    :class:`Selection` of arrays).

    In SAFE mode (and the emergency rule not fired) the ACC's own request (its proposal,
    or the hold braking) passes when it is admissible, as the driver's demand does
    (:func:`driver_request`, D2); otherwise the decision's request lowered to it
    (:func:`active_request`, D1).  Without the first branch SAFE mode's nominal braking
    -b_n reached the bus whenever the tracking request towards v_safe left the nominal
    reach bound, though the ACC's lower proposal kept the invariant: -3 and +3 m/s^2 in
    turn every period while following (issue 14, chatter).  In VMAX mode the decision's
    tracking of v_max stays the ceiling (passing an admissible +3 there alternates with
    that tracking every other period at the v_max edge)."""
    decided = d.accel
    cap = ops.ite(ok, u0, decided)
    cap = ops.ite(hold, ops.min(cap, -p.acc.hold_brake), cap)
    lowered = active_request(decided, cap, p.brake, ops)
    passed, kept = driver_request(p, d.bounds, cap, pending, lowered, ops)
    raise_ok = ops.and_(d.mode == switch.SAFE, ops.not_(d.emergency))
    request = ops.ite(raise_ok, passed, lowered)
    own = ops.or_(ops.or_(cap <= decided, d.mode == switch.MPC), ops.and_(kept, raise_ok))
    brake_c = comfort_limits(p, speed, ops)[1]
    hard = ops.and_(request < -brake_c - 1e-9, speed >= STANDSTILL_SPEED)
    return Selection(
        request=request,
        mode=ops.ite(ops.and_(own, ops.not_(d.emergency)), switch.MPC, d.mode),
        driver=False,
        take_over=ops.or_(take_over, d.emergency, hard),
        fcw=d.emergency,
    )


def driver_selection(
    p: LayerParams,
    take_over: Bool,
    demand: Num,
    d: Decision,
    pending: Sequence[Num],
    ops: Ops = FLOAT,
) -> Selection:
    """:func:`select` in OFF, STANDBY and OVERRIDE, on numbers: ``take_over`` (the
    machine's take-over request), the driver's ``demand`` [m/s^2], the requests
    ``pending`` before this period's (the latest first); on floats, or on arrays per
    scenario."""
    request, kept = driver_request(p, d.bounds, demand, pending, d.accel, ops)
    return Selection(
        request=request,
        mode=ops.ite(kept, switch.MPC, d.mode),
        driver=kept,
        take_over=ops.or_(take_over, ops.not_(kept)),
        fcw=ops.not_(kept),
    )


def choose(
    p: LayerParams,
    active: Bool,
    hold: Bool,
    take_over: Bool,
    demand: Num,
    d: Decision,
    ok: Bool,
    u0: Num,
    pending: Sequence[Num],
    speed: Num,
    ops: Ops = FLOAT,
) -> Selection:
    """:func:`select` on numbers, for a state ACTIVE or not (``active``): the
    :func:`active_selection` or the :func:`driver_selection` (both are computed; the
    batched ACC's rows differ in their states)."""
    a = active_selection(p, hold, take_over, d, ok, u0, speed, pending, ops)
    b = driver_selection(p, take_over, demand, d, pending, ops)
    return Selection(
        request=ops.ite(active, a.request, b.request),
        mode=ops.ite(active, a.mode, b.mode),
        driver=ops.ite(active, a.driver, b.driver),
        take_over=ops.ite(active, a.take_over, b.take_over),
        fcw=ops.ite(active, a.fcw, b.fcw),
    )
