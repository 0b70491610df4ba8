"""Plausibility that accumulates: interval observers of the frames, after ModelPlex.

A check of one period against the previous one can only refuse what no single period
explains; a sensor that lies a little more every period passes it for ever.  Here each
input stream feeds an *interval observer*: a set of true states consistent with the
proofs' model and with every measurement so far.  Each new frame first moves the set
forward by the model (prediction), then intersects it with what the frame says (the
frame's value within its declared error).  In a world inside the declared class the
true state is always in both, so the intersection is never empty: an empty intersection
is evidence that the stream left the class, and the evidence accumulates, because the
set carries the whole history.  The thresholds are the declared uncertainty
(``[uncertainty]``, ``monitor.relative_speed_error``) and the model's rates, nothing
tuned.

**The ego** (:class:`EgoObserver`), every EgoState at t_e, against the lag model driven by
the monitor's *own* requests (:class:`RequestLog`): the actuator state a obeys a' = (u -
a) / tau with tau in [actuator_lag_min, actuator_lag_max] and u one of the requests that
can act in the interval (a request sent at tick t_j may act from t_j until the next
request arrives, at the latest ``latency`` after the next tick).  With u <= u_max the
upper end of a follows u_max with the lag that keeps it highest (the shortest when a <
u_max, the longest when above), the lower end likewise; the speed integrates the
envelope plus the grade's part of v' (up to g |grade_min| more downhill, g grade_max
less uphill: ``Accel`` is the actuator's a, not v') and never goes below 0.  The frame
says ``Accel`` within ``ego_accel_error`` (only "a <= Accel + error" while the car may
be standing: Accel then reads 0) and ``Speed`` within ``ego_speed_error``.  An empty
intersection is classified:

``ego_accel`` (FaultModel)
    Accel below what any lag allows (e.g. -12.00 when the requests allow -10.92 at
    most), or above it while accelerating with no slower lag explaining it;
``lag_slow`` (FaultLag)
    Accel above what the declared lags allow, but inside what a lag up to 2, 4 or 8
    times ``actuator_lag_max`` allows (parallel observers with those ranges): the
    vehicle answers slower than declared;
``brake_weak`` (FaultBrake)
    Accel above what the lags allow while every request that can act is -b
    (``safe.emergency_brake``): the vehicle decelerates less than b under full braking;
``ego_speed`` (FaultModel)
    Speed outside what the accelerations allow.
``ego_frozen`` (FaultModel)
    any of the above by a frame whose Speed and Accel are bit-identical to the previous
    frame's: a frozen reading.  It is not evidence of a slow lag or a weak brake, so it
    latches nothing; the set takes the hull as for any violation, and the fault clears
    with the first consistent frame.

After a violation the set becomes the hull of the prediction and the frame (both are
possible: the sensor or the model is wrong), so the decision takes the larger speed and
acceleration of the two for as long as the set stays wide, i.e. until consistent frames
narrow it again.  A slow lag and a weak brake are latched with their estimates (the
longest lag of the smallest band that explains the frames; the largest deceleration seen
under full braking, b_obs): from then on the ego speed handed to the decision is raised so
that its braking-equivalent speed w = v + (a + b) tau (safeacc.core.vmax) covers the slower
lag, ``(a + b)(tau_eff - tau_max)``, and the weaker brake, ``w (sqrt(b / b_obs) - 1)``
(then w^2 / (2 b) is the stopping distance at b_obs).  A later full-braking frame that
allows b (Accel - ego_accel_error <= -b) clears the brake latch.

**The lead** (:class:`GapObserver`), every LeadObject at t_l, with the ego's interval:

``gap_drift`` (FaultLead)
    the gap interval moves by the trapezoid of the two RelativeSpeed readings, widened
    by ``relative_speed_error`` times the interval and by the trapezoid rule's error for
    a relative speed whose rate lies in [-(lead_max_brake + ego's largest acceleration),
    lead_max_accel + ego's largest deceleration] ((rate width) dt^2 / 8), plus x dt / 2
    when the lead speed fell by x more than lead_max_brake allows (it stopped dead at an
    unknown instant, which the proofs allow), then meets
    [Distance - gap_error, Distance + gap_error].  A Distance above every gap the
    relative speed allows since the last consistent frame is a drift or an offset;
``gap_rate`` (FaultLead)
    the gap grew by more than the lead can drive away (its speed bound times dt plus
    ``lead_max_accel`` dt^2 / 2, less the ego's least travel), whatever RelativeSpeed says;
``gap_frozen`` (FaultLead)
    the LeadObject's values stay bit-identical while the intervals say the gap must
    have moved (an empty intersection during such a run);
``gap_shrink`` (FaultLead)
    Distance below every gap the relative speed allows, twice within ``DRIFT_WINDOW``.
    An isolated such frame is a cut-in or a lead that stopped dead (both real events, and
    the smaller gap is the safe side): it is taken and counted as a cut-in, with no
    fault;
``lead_speed_negative`` (FaultLead)
    even the largest lead speed the frames allow (Speed + RelativeSpeed with their errors
    and the instants' offset) is below 0;
``lead_accel`` (FaultLead)
    the lead speed rose faster than ``lead_max_accel`` allows;
``lead_brake`` (FaultLead)
    only with ``uncertainty.lead_brake_max`` = b_L declared (the proofs then credit the
    car ahead's stopping distance, ``safeacc.core.vmax.room``): on one track, with the gap
    consistent with the relative speed (no cut-in, cut-out or drift in the frame), the
    least lead speed of the previous frame less the most of this one exceeds b_L times
    the interval: the car ahead braked harder than the proofs' class allows (it hit
    something), a model monitor's verdict in ModelPlex's sense.

Reactions, on the safe side and for as long as the evidence lasts: after ``gap_drift`` or
``gap_rate`` a correction c >= 0 is subtracted from every later Distance: the excess over
the smallest gap the window of the last 5 s of frames allows (each frame's Distance -
gap_error moved forward by the relative speed's integral, less its slack), so the gap
handed to the decision is the dead-reckoned one.  It stays (the sensor jumped without
cause; nothing later can tell a constant offset from the truth) until an unexplained
shrink of the Distance takes it back, or the track ends (Valid = 0).  While frozen, the
lead is unmeasured since the run began: the gap is its first Distance less the most the
ego can have travelled since, and the lead speed 0.  ``lead_speed_negative`` makes the
lead speed 0; ``lead_accel`` caps it at the last plausible one plus ``lead_max_accel``
times the time since, until the readings are below that cap again; ``lead_brake`` caps it
at 0 (the decision falls back to the car ahead that may stop dead: no credit) until
``recovery`` seconds after the last such frame, and for as long the verdict says so
(``LeadVerdict.beyond``): the monitor sets TakeOverRequest, and the ACC its take-over
request and forward-collision warning.

Valid = 0 means no object within ``sensor_range``: the true gap is at least the range.
The observer restarts there (a new track), without a fault.  So it does where the frame's
``TrackId`` differs from the last one's: the fusion says the lead object changed (a cut-in,
or a cut-out: the lead left the lane and the next car is the lead), so the gap and the
lead speed may jump either way; the frame is the new track's first (no ``gap_rate``,
``gap_drift`` or ``lead_accel`` against the old object, the correction dropped as after
Valid = 0; a ``lead_brake`` verdict stays for its ``recovery``).  Like Valid = 0 it is
taken as the sensor says: a change is a single source's word, so a lie told that way is
a lie of the sensor (README, the monitor's threats).  What bounds it:

``track_churn`` (FaultLead)
    a TrackId change within ``DRIFT_WINDOW`` of the previous change is not believed: the
    frame is judged as the same object (so a gap that jumped is ``gap_rate``, with the
    correction), and a sensor that changes the id every frame to escape the accumulated
    checks gets this fault instead.  A real cut-in followed by a cut-out within 5 s is
    judged as today without a tracker.

Cost on healthy inputs: none in a world inside the declared class (the intersections
cannot be empty); measured on the paper's grid and the drive cycles (README).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from safeacc.can_bridge.timebase import RESOLUTION
from safeacc.core.config import Config, downhill_push, uphill_drag
from safeacc.monitor.options import MonitorOptions

LAG_BANDS = (2.0, 4.0, 8.0)
"""Multiples of actuator_lag_max of the slower-lag observers behind ``lag_slow``."""
DRIFT_WINDOW = 5.0
"""[s]: the frames a ``gap_drift`` correction dead-reckons from."""
BRAKE_FLOOR = 0.5
"""[m/s^2]: the smallest braking rate a latched ``brake_weak`` estimate may take (so the
compensation stays finite; a car that brakes less than this is not drivable)."""
_EPS = 1e-9

FAULT_OF = {
    "ego_accel": "FaultModel",
    "ego_speed": "FaultModel",
    "ego_frozen": "FaultModel",
    "lag_slow": "FaultLag",
    "brake_weak": "FaultBrake",
    "gap_drift": "FaultLead",
    "gap_rate": "FaultLead",
    "gap_frozen": "FaultLead",
    "gap_shrink": "FaultLead",
    "lead_speed_negative": "FaultLead",
    "lead_accel": "FaultLead",
    "lead_brake": "FaultLead",
    "second_disagree": "FaultLead",
    "track_churn": "FaultLead",
}
"""The MonitorStatus fault bit of each check."""


@dataclass(frozen=True)
class Violation:
    """One failed check: its name (module docstring) and the numbers."""

    check: str
    detail: str


class RequestLog:
    """The acceleration requests the monitor sent [m/s^2] and the ticks they were sent at
    (instants [s] on the monitor's clock), for the lag model's input envelope.

    A request sent at tick t_j may act from t_j until the next request arrives, at the
    latest ``delay`` after the next tick (``delay`` = uncertainty.latency, which bounds
    sample -> actuator and so tick -> actuator).  Before the first logged request the
    input is unknown in [-b, a_m].
    """

    def __init__(self, brake: float, max_accel: float, delay: float, size: int = 256) -> None:
        self._unknown = (-brake, max_accel)
        self._delay = delay
        self._log: deque[tuple[float, float]] = deque(maxlen=size)
        self._dropped_until = -math.inf  # the unknown input may act until this instant

    def add(self, t: float, request: float) -> None:
        """Record ``request`` [m/s^2] sent at tick ``t`` [s]."""
        if len(self._log) == self._log.maxlen:
            self._dropped_until = self._log[1][0] + self._delay
        elif not self._log:
            self._dropped_until = t + self._delay
        self._log.append((t, request))

    def candidates(self, t0: float, t1: float) -> list[float | tuple[float, float]]:
        """The requests that may act at some instant of [t0, t1]; the unknown initial
        input as the pair (lo, hi)."""
        out: list[float | tuple[float, float]] = []
        if not self._log or t0 <= self._dropped_until:
            out.append(self._unknown)
        log = self._log
        for j, (tj, u) in enumerate(log):
            if tj > t1:
                break
            until = log[j + 1][0] + self._delay if j + 1 < len(log) else math.inf
            if until >= t0:
                out.append(u)
        return out

    def span(self, t0: float, t1: float) -> tuple[float, float, bool]:
        """(smallest, largest) request that may act in [t0, t1] [m/s^2], and whether the
        unknown initial input is among them."""
        lo, hi, unknown = math.inf, -math.inf, False
        for c in self.candidates(t0, t1):
            if isinstance(c, tuple):
                lo, hi, unknown = min(lo, c[0]), max(hi, c[1]), True
            else:
                lo, hi = min(lo, c), max(hi, c)
        return lo, hi, unknown


@dataclass
class _Band:
    """One actuator-state observer: lags in [lag_lo, lag_hi]; the interval [lo, hi] at t."""

    lag_lo: float
    lag_hi: float
    lo: float = 0.0
    hi: float = 0.0
    consistent: bool = True
    """No empty intersection since it was last reset."""


def _toward(x: float, u: float, dt: float, lag: float) -> float:
    """a(dt) from a(0) = x under constant u with lag ``lag`` [s]."""
    return u + (x - u) * math.exp(-dt / lag)


def _integral(x: float, u: float, dt: float, lag: float) -> float:
    """Integral over [0, dt] of a(t) from a(0) = x under constant u [m/s]."""
    return u * dt + (x - u) * lag * -math.expm1(-dt / lag)


def _upper(x: float, u: float, lag_lo: float, lag_hi: float) -> float:
    """The lag that keeps a trajectory from x towards u highest."""
    return lag_lo if x <= u else lag_hi


def _lower(x: float, u: float, lag_lo: float, lag_hi: float) -> float:
    """The lag that keeps a trajectory from x towards u lowest."""
    return lag_lo if x >= u else lag_hi


@dataclass
class EgoState:
    """What the ego observer knows at one EgoState sample."""

    t: float
    speed_lo: float
    speed_hi: float
    accel_lo: float
    accel_hi: float
    odometer: float
    """Upper bound [m] on the distance travelled since the first EgoState."""


class EgoObserver:
    """The ego's interval observer against the lag model (module docstring)."""

    def __init__(self, config: Config, options: MonitorOptions) -> None:
        u = config.uncertainty
        self._e_v, self._e_a = u.ego_speed_error, u.ego_accel_error
        self._lag_lo, self._lag_hi = u.actuator_lag_min, u.actuator_lag_max
        self._b = config.safe.emergency_brake
        self._a_m = config.vehicle.max_accel
        self._big_b = config.vehicle.max_brake
        # The speed obeys v' = a + gamma with the grade's part gamma in [-drag, push]
        # (the proofs' world): Accel is the actuator's a, so the speed's rates widen by it.
        self._push, self._drag = downhill_push(u), uphill_drag(u)
        self.requests = RequestLog(self._b, self._a_m, u.latency)
        self.state: EgoState | None = None
        self.previous: EgoState | None = None
        self._bands: list[_Band] = []
        self.lag_estimate: float | None = None
        """Latched lag [s] of ``lag_slow`` (None: the declared range holds)."""
        self.brake_estimate: float | None = None
        """Latched braking rate [m/s^2] of ``brake_weak`` (None: b holds)."""
        self._episode_brake = 0.0  # largest deceleration seen in this full-braking episode
        self._raw: tuple[float, float] | None = None  # (Speed, Accel) of the last frame
        self.faults: set[str] = set()
        """Fault bits the ego side holds after the last update."""

    def _new_bands(self, lo: float, hi: float) -> list[_Band]:
        bands = [_Band(self._lag_lo, self._lag_hi, lo, hi)]
        bands += [_Band(self._lag_lo, k * self._lag_hi, lo, hi) for k in LAG_BANDS]
        return bands

    def _reading(self, speed: float, accel: float) -> tuple[float, float]:
        """The actuator states the frame allows, within [-b, a_m]."""
        hi = min(accel + self._e_a, self._a_m)
        if speed <= self._e_v and abs(accel) <= self._e_a:
            return -self._b, hi  # may be standing: Accel reads 0 whatever a <= 0 is
        return max(accel - self._e_a, -self._b), hi

    def update(self, t: float, speed: float, accel: float) -> list[Violation]:
        """Take the EgoState sampled at ``t`` [s]; return the failed checks."""
        a_lo, a_hi = self._reading(speed, accel)
        v_lo, v_hi = max(speed - self._e_v, 0.0), speed + self._e_v
        prev = self.state
        if prev is None or t <= prev.t:
            if prev is None:
                self._bands = self._new_bands(a_lo, a_hi)
                self.state = EgoState(t, v_lo, v_hi, a_lo, a_hi, 0.0)
            return []
        dt = t - prev.t
        u_lo, u_hi, unknown = self.requests.span(prev.t, t)
        out: list[Violation] = []
        full_braking = not unknown and u_hi <= -self._b + _EPS
        declared = self._bands[0]
        pred = [self._predict(band, u_lo, u_hi, dt) for band in self._bands]
        p_lo, p_hi = pred[0]
        above, below = a_lo > p_hi + _EPS, a_hi < p_lo - _EPS
        for band, (lo, hi) in zip(self._bands, pred, strict=True):
            if a_lo > hi + _EPS or a_hi < lo - _EPS:
                band.consistent = False
                band.lo, band.hi = min(lo, a_lo), max(hi, a_hi)
            else:
                band.lo, band.hi = max(lo, a_lo), min(hi, a_hi)
        numbers = f"Accel {accel:.2f} m/s^2 (+-{self._e_a}) vs [{p_lo:.3f}, {p_hi:.3f}]"
        same = (speed, accel) == self._raw
        self._raw = (speed, accel)
        if not same:
            self._track_brake(full_braking, accel, speed)
        if same and (above or below):  # a frozen reading says nothing of lag or brake
            out.append(Violation("ego_frozen", f"{numbers}; Speed and Accel unchanged"))
        elif above and full_braking:
            if speed > self._e_v:  # a car at rest shows no deceleration: not a weak brake
                out.append(Violation("brake_weak", f"{numbers} under full braking at -{self._b}"))
                self.brake_estimate = max(self._episode_brake, BRAKE_FLOOR)
        elif above:
            slower = next((b for b in self._bands[1:] if b.consistent), None)
            if slower is not None:
                self.lag_estimate = max(self.lag_estimate or 0.0, slower.lag_hi)
                out.append(Violation("lag_slow", f"{numbers}; a lag up to {slower.lag_hi} s fits"))
            else:
                out.append(Violation("ego_accel", numbers))
        elif below:
            out.append(Violation("ego_accel", numbers))
        else:  # the declared lags explain the frame: the slower ones start again from it
            for band in self._bands[1:]:
                band.lo, band.hi, band.consistent = declared.lo, declared.hi, True
        # The speed: integral of the actuator envelope, never below 0.
        top = max(u_hi, prev.accel_hi, 0.0) + self._push
        lag_up = _upper(prev.accel_hi, u_hi, self._lag_lo, self._lag_hi)
        lag_dn = _lower(prev.accel_lo, u_lo, self._lag_lo, self._lag_hi)
        rise = _integral(prev.accel_hi, u_hi, dt, lag_up) + self._push * dt
        fall = _integral(prev.accel_lo, u_lo, dt, lag_dn) - self._drag * dt
        s_hi = max(prev.speed_hi + rise, top * dt, 0.0)
        s_lo = max(prev.speed_lo + fall, 0.0)
        if v_lo > s_hi + _EPS or v_hi < s_lo - _EPS:
            out.append(
                Violation(
                    "ego_frozen" if same else "ego_speed",
                    f"Speed {speed:.2f} m/s (+-{self._e_v}) vs [{s_lo:.3f}, {s_hi:.3f}]",
                )
            )
            n_lo, n_hi = min(s_lo, v_lo), max(s_hi, v_hi)
        else:
            n_lo, n_hi = max(s_lo, v_lo), min(s_hi, v_hi)
        travel = prev.speed_hi * dt + 0.5 * (self._a_m + self._push) * dt * dt
        self.previous = prev
        self.state = EgoState(t, n_lo, n_hi, declared.lo, declared.hi, prev.odometer + travel)
        self.faults = {FAULT_OF[v.check] for v in out}
        if self.accel_margin(accel) > _EPS or self.speed_margin(speed) > _EPS:
            self.faults.add("FaultModel")
        if self.lag_estimate is not None:
            self.faults.add("FaultLag")
        if self.brake_estimate is not None:
            self.faults.add("FaultBrake")
        return out

    def _predict(self, band: _Band, u_lo: float, u_hi: float, dt: float) -> tuple[float, float]:
        hi = _toward(band.hi, u_hi, dt, _upper(band.hi, u_hi, band.lag_lo, band.lag_hi))
        lo = _toward(band.lo, u_lo, dt, _lower(band.lo, u_lo, band.lag_lo, band.lag_hi))
        return max(lo, -self._b), min(hi, self._a_m)

    def _track_brake(self, full_braking: bool, accel: float, speed: float) -> None:
        """The brake latch: b_obs, the largest deceleration a full-braking episode has shown
        (module docstring); an episode that reaches b clears it."""
        if not full_braking or speed <= self._e_v:
            self._episode_brake = 0.0
            return
        self._episode_brake = max(self._episode_brake, -(accel + self._e_a))
        if accel - self._e_a <= -self._b + _EPS:  # the frame allows braking at b
            self.brake_estimate = None
        elif self.brake_estimate is not None:
            self.brake_estimate = max(self.brake_estimate, self._episode_brake)

    def accel_margin(self, accel: float) -> float:
        """[m/s^2] to add to the frame's Accel: the set's top beyond Accel + error."""
        if self.state is None:
            return 0.0
        return max(self.state.accel_hi - self._e_a - accel, 0.0)

    def speed_margin(self, speed: float) -> float:
        """[m/s] to add to the frame's Speed: the set's top beyond Speed + error."""
        if self.state is None:
            return 0.0
        return max(self.state.speed_hi - self._e_v - speed, 0.0)

    def compensation(self, speed_bound: float, accel_bound: float) -> float:
        """[m/s] more speed for a latched slow lag or weak brake (module docstring), for
        the decision's speed and acceleration bounds."""
        extra = 0.0
        lag = self._lag_hi
        if self.lag_estimate is not None and self.lag_estimate > lag:
            extra += (accel_bound + self._b) * (self.lag_estimate - lag)
            lag = self.lag_estimate
        if self.brake_estimate is not None and self.brake_estimate < self._b:
            w = speed_bound + extra + (accel_bound + self._b) * lag
            extra += w * (math.sqrt(self._b / self.brake_estimate) - 1.0)
        return extra

    def speed_at(self, t: float) -> tuple[float, float]:
        """(lower, upper) bound [m/s] on the true ego speed at instant ``t`` [s], from the
        last state moved by the rates (a_m and the downhill's push up, vehicle.max_brake and
        the uphill's drag down)."""
        s = self.state
        if s is None:
            return 0.0, math.inf
        dt = t - s.t
        up, down = self._a_m + self._push, self._big_b + self._drag
        if dt >= 0.0:
            return max(s.speed_lo - down * dt, 0.0), s.speed_hi + up * dt
        return max(s.speed_lo + up * dt, 0.0), s.speed_hi - down * dt

    def accel_rate(self, t0: float, t1: float) -> float:
        """[m/s^3]: a bound on |a'| of the actuator state over [t0, t1]: a' = (u - a) / tau
        with a in the hull of the set at the last two samples and the requests acting
        since the earlier one, u among those requests, tau >= actuator_lag_min (J =
        (a_m + b) / tau_min when [t0, t1] begins before the earlier sample)."""
        worst = (self._a_m + self._b) / self._lag_lo
        s, p = self.state, self.previous
        if s is None:
            return worst
        base = p if p is not None and p.t <= t0 else (s if s.t <= t0 else None)
        if base is None:
            return worst
        u_lo, u_hi, _ = self.requests.span(base.t, max(t1, s.t))
        if not (math.isfinite(u_lo) and math.isfinite(u_hi)):
            return worst
        a_lo = min(base.accel_lo, s.accel_lo, u_lo)
        a_hi = max(base.accel_hi, s.accel_hi, u_hi)
        return min(max(u_hi - a_lo, a_hi - u_lo, 0.0) / self._lag_lo, worst)

    def accel_range(self, t0: float, t1: float) -> tuple[float, float]:
        """Range [m/s^2] of the ego's acceleration (v') over [t0, t1]: the hull of the
        actuator state, the requests acting, and 0 (standing still), widened by the grade."""
        u_lo, u_hi, _ = self.requests.span(t0, t1)
        s = self.state
        lo, hi = min(u_lo, 0.0), max(u_hi, 0.0)
        if s is not None:
            lo, hi = min(lo, s.accel_lo), max(hi, s.accel_hi)
        return max(lo, -self._big_b) - self._drag, min(hi, self._a_m) + self._push

    def travel_max(self, since: EgoState | None, t: float) -> float:
        """Upper bound [m] on the ego's travel from the sample ``since`` to instant ``t``."""
        s = self.state
        if s is None:
            return math.inf
        dt = max(t - s.t, 0.0)
        base = since.odometer if since is not None else 0.0
        return s.odometer - base + s.speed_hi * dt + 0.5 * (self._a_m + self._push) * dt * dt


@dataclass
class _Anchor:
    """One lead frame in the drift window: its corrected Distance and the running
    integral of RelativeSpeed and of the slack at it."""

    t: float
    distance: float
    integral: float
    slack: float


@dataclass
class LeadVerdict:
    """What the lead side hands the decision for one LeadObject."""

    gap_margin: float = 0.0
    """[m] to subtract from Distance (correction, frozen)."""
    lead_cap: float | None = None
    """[m/s]: the lead speed is at most this (None: no cap)."""
    new_track: bool = False
    """The frame is a new track's first (a believed TrackId change)."""
    frozen: bool = False
    beyond: bool = False
    """The car ahead braked harder than ``uncertainty.lead_brake_max`` within the last
    ``recovery`` seconds (``lead_brake``): the world left the proofs' class, the driver is
    asked to take over."""
    faults: set[str] = field(default_factory=set)


class GapObserver:
    """The lead's interval observer (module docstring)."""

    def __init__(self, config: Config, options: MonitorOptions, ego: EgoObserver) -> None:
        u = config.uncertainty
        self._e_g = u.gap_error
        self._e_l = u.lead_speed_error
        self._e_r = options.rel_error(config)
        self._a_l, self._b_l = options.lead_max_accel, options.lead_max_brake
        self._range = options.sensor_range
        # The ego's speed rates, the grade's part included (EgoObserver).
        self._a_m = config.vehicle.max_accel + downhill_push(u)
        self._big_b = config.vehicle.max_brake + uphill_drag(u)
        self._res = RESOLUTION  # [s]: two stamps of one sender differ by this at most
        self._ego = ego
        self.correction = 0.0
        """c [m] >= 0 subtracted from Distance (module docstring)."""
        self._t: float | None = None
        self._lo = 0.0
        self._hi = math.inf
        self._rel: float | None = None  # None: no object (Valid = 0) or no frame yet
        self._raw: tuple[float, float] | None = None
        self._run_start: tuple[float, EgoState | None] | None = None
        self._run_violated = False
        self._frozen = False
        self._last_shrink = -math.inf
        self._window: deque[_Anchor] = deque()
        self._integral = 0.0
        self._slack = 0.0
        self._lead_hi: float | None = None  # upper bound on the lead speed at the last frame
        self._lead_cap: float | None = None
        self._lead_negative = False
        self.cut_ins = 0
        self.track_changes = 0
        """TrackId changes believed (a new lead object; module docstring)."""
        self._track: int | None = None  # the TrackId of the last valid frame
        self._track_changed = -math.inf  # [s]: when the TrackId last changed
        self._b_class = config.uncertainty.lead_brake_max  # 0: no class to check
        self._recovery = options.recovery
        self._lead_lo: float | None = None  # lower bound on the lead speed at the last frame
        self._beyond_until = -math.inf  # [s]: the credit withheld until then (lead_brake)

    def update(
        self, t: float, valid: bool, distance: float, relative_speed: float, track: int = 0
    ) -> tuple[LeadVerdict, list[Violation]]:
        """Take the LeadObject sampled at ``t`` [s] (``track``: its TrackId); the verdict
        and the failed checks."""
        if not valid:
            self._restart_empty(t)
            return LeadVerdict(), []
        out: list[Violation] = []
        new = False
        if self._track is not None and track != self._track and self._t is not None:
            if t - self._track_changed <= DRIFT_WINDOW:
                out.append(
                    Violation(
                        "track_churn",
                        f"TrackId {self._track} -> {track} within {DRIFT_WINDOW} s of the "
                        f"last change: judged as the same object",
                    )
                )
            else:
                self._new_track()
                new = True
            self._track_changed = t
        self._track = track
        prev_t, prev_rel = self._t, self._rel
        corrected = distance - self.correction
        m_lo, m_hi = corrected - self._e_g, corrected + self._e_g
        raw = (distance, relative_speed)
        same = raw == self._raw
        if not same:
            self._run_start = (distance, self._ego.state)
            self._run_violated = False
            self._frozen = False
        same_object = False  # this frame's gap follows from the last one's (lead_brake)
        if prev_t is None or t <= prev_t:
            if prev_t is None:
                self._lo, self._hi = m_lo, m_hi
                self._start_window(t, corrected)
            self._raw, self._rel, self._t = raw, relative_speed, t
            verdict, out = self._verdict(t, relative_speed, out)
            verdict.new_track = new  # a new track's first frame takes this path
            return verdict, out
        dt = t - prev_t
        if prev_rel is None:  # after Valid = 0: the true gap was at least the range
            lo_p = self._lo - self._ego_travel(prev_t, t)[1]  # the object may stand
            hi_p = math.inf
            integral, slack = 0.0, 0.0
        else:
            integral = 0.5 * (prev_rel + relative_speed) * dt
            slack = self._slack_of(prev_t, t, prev_rel, relative_speed)
            slack += self._stop_slack(t, dt, relative_speed)
            lo_p, hi_p = self._lo + integral - slack, self._hi + integral + slack
            growth = self._growth_cap(prev_t, t)
            rate_cap = self._hi + growth
            if m_lo > rate_cap + _EPS:
                out.append(
                    Violation(
                        "gap_rate",
                        f"Distance {distance:.2f} m (corrected {corrected:.2f}) grew beyond "
                        f"{rate_cap + self._e_g:.2f} m, the most the lead can open in {dt:.3f} s",
                    )
                )
            hi_p = min(hi_p, rate_cap)
        self._integral += integral
        self._slack += slack
        if m_lo > hi_p + _EPS:
            if not out:
                out.append(
                    Violation(
                        "gap_drift",
                        f"Distance {distance:.2f} m (corrected {corrected:.2f}) above "
                        f"{hi_p + self._e_g:.2f} m, the most RelativeSpeed allows",
                    )
                )
            floor = min(self._window_floor(), lo_p)
            self.correction += m_lo - floor
            corrected = distance - self.correction
            self._lo, self._hi = floor, min(hi_p, floor + 2.0 * self._e_g)
            self._run_violated = True
        elif m_hi < lo_p - _EPS:
            self._run_violated = True
            if same:
                out.append(
                    Violation(
                        "gap_frozen",
                        f"Distance {distance:.2f} m and RelativeSpeed {relative_speed:.2f} m/s "
                        f"unchanged while the gap must have moved (at least {lo_p:.2f} m)",
                    )
                )
            else:
                recent, self._last_shrink = t - self._last_shrink <= DRIFT_WINDOW, t
                if recent:
                    out.append(
                        Violation(
                            "gap_shrink",
                            f"Distance {distance:.2f} m below {lo_p - self._e_g:.2f} m, the "
                            f"least RelativeSpeed allows, again within {DRIFT_WINDOW} s",
                        )
                    )
                else:
                    self.cut_ins += 1
            self.correction = max(self.correction - (lo_p - m_hi), 0.0)
            corrected = distance - self.correction
            self._lo, self._hi = corrected - self._e_g, corrected + self._e_g
            self._start_window(t, corrected)
        else:
            self._lo, self._hi = max(lo_p, m_lo), min(hi_p, m_hi)
            same_object = prev_rel is not None and not out
        if same and self._run_violated:
            self._frozen = True
            if not any(v.check == "gap_frozen" for v in out):
                out.append(Violation("gap_frozen", f"Distance {distance:.2f} m still unchanged"))
        self._window.append(_Anchor(t, corrected, self._integral, self._slack))
        while self._window and self._window[0].t < t - DRIFT_WINDOW:
            self._window.popleft()
        self._raw, self._rel, self._t = raw, relative_speed, t
        return self._verdict(t, relative_speed, out, prev_t, same_object)

    # -- pieces ---------------------------------------------------------------------

    def _restart_empty(self, t: float) -> None:
        """Valid = 0: no object within the sensor range; a new track starts after it."""
        self._t, self._rel, self._raw, self._track = t, None, None, None
        self._lo, self._hi = self._range, math.inf
        self.correction = 0.0
        self._last_shrink = -math.inf
        self._frozen = False
        self._run_start = None
        self._window.clear()
        self._lead_hi = None
        self._lead_cap = None
        self._lead_negative = False
        self._lead_lo = None
        self._beyond_until = -math.inf

    def _new_track(self) -> None:
        """A believed TrackId change: the next frame is the new object's first (module
        docstring); a ``lead_brake`` verdict stays until its time is up."""
        beyond = self._beyond_until
        self._restart_empty(math.nan)
        self._t, self._beyond_until = None, beyond
        self.track_changes += 1

    def _start_window(self, t: float, corrected: float) -> None:
        self._window.clear()
        self._window.append(_Anchor(t, corrected, self._integral, self._slack))

    def _window_floor(self) -> float:
        """The smallest gap [m] the drift window's frames allow now."""
        return min(
            (a.distance - self._e_g + (self._integral - a.integral) - (self._slack - a.slack)
             for a in self._window),
            default=math.inf,
        )  # fmt: skip

    def _ego_travel(self, t0: float, t1: float) -> tuple[float, float]:
        """(least, most) the ego can travel in [t0, t1] [m], from its speed at t1."""
        lo, hi = self._ego.speed_at(t1)
        dt = t1 - t0
        a_m, big_b = self._a_m, self._big_b
        return max(lo * dt - 0.5 * a_m * dt * dt, 0.0), hi * dt + 0.5 * big_b * dt * dt

    def _slack_of(self, t0: float, t1: float, r0: float, r1: float) -> float:
        """[m]: how far the true gap change can be from the trapezoid of r0, r1."""
        dt = t1 - t0
        e_lo, e_hi = self._ego.accel_range(t0, t1)
        width = (self._a_l + self._b_l) + (e_hi - e_lo)
        timing = max(abs(r0), abs(r1)) * self._res
        return (self._e_r * (dt + self._res)) + width * dt * dt / 8.0 + timing

    def _stop_slack(self, t: float, dt: float, rel: float) -> float:
        """[m] more slack when the lead speed fell by more than ``lead_max_brake`` allows
        (a lead that stopped dead, inside the proofs' class): a drop of the speed by x at an
        unknown instant of the interval moves the true gap change up to x dt / 2 from the
        trapezoid either way."""
        if self._lead_hi is None:
            return 0.0
        lead_lo = self._ego.speed_at(t)[0] + rel - self._e_r
        drop = self._lead_hi - max(lead_lo, 0.0)
        return max(drop - self._b_l * dt, 0.0) * dt / 2.0

    def _braked_beyond_the_class(
        self,
        t: float,
        prev_t: float | None,
        lead_hi: float,
        out: list[Violation],
        same_object: bool,
    ) -> bool:
        """``lead_brake`` (module docstring): True, and the violation added, when the lead
        speed fell by more than ``uncertainty.lead_brake_max`` allows since the last frame
        of the same object (``same_object``: this frame's gap follows from the last's)."""
        if not (self._b_class > 0.0 and same_object and self._lead_lo is not None):
            return False
        assert prev_t is not None  # a same-object frame follows one
        fell, allowed = self._lead_lo - max(lead_hi, 0.0), self._b_class * (t - prev_t)
        if fell <= allowed + _EPS:
            return False
        out.append(
            Violation(
                "lead_brake",
                f"lead speed fell by at least {fell:.2f} m/s in {t - prev_t:.3f} s, more than "
                f"lead_brake_max = {self._b_class:g} m/s^2 allows",
            )
        )
        return True

    def _growth_cap(self, t0: float, t1: float) -> float:
        """[m]: the most the gap can grow in [t0, t1]: the lead's most travel from its
        speed bound at t0, less the ego's least travel."""
        dt = t1 - t0
        lead_hi = self._lead_hi if self._lead_hi is not None else math.inf
        lead_travel = lead_hi * dt + 0.5 * self._a_l * dt * dt
        return lead_travel - self._ego_travel(t0, t1)[0]

    def _verdict(
        self,
        t: float,
        rel: float,
        out: list[Violation],
        prev_t: float | None = None,
        same_object: bool = False,
    ) -> tuple[LeadVerdict, list[Violation]]:
        v_lo, v_hi = self._ego.speed_at(t)
        lead_lo, lead_hi = v_lo + rel - self._e_r, v_hi + rel + self._e_r
        cap: float | None = None
        if lead_hi < 0.0:
            out.append(Violation("lead_speed_negative", f"lead speed at most {lead_hi:.3f} m/s"))
            cap = 0.0
        if prev_t is not None and self._lead_hi is not None:
            limit = self._lead_hi + self._a_l * (t - prev_t)
            if self._lead_cap is not None:
                limit = min(limit, self._lead_cap + self._a_l * (t - prev_t))
            if lead_lo > limit + _EPS:
                out.append(
                    Violation(
                        "lead_accel",
                        f"lead speed at least {lead_lo:.2f} m/s, above {limit:.2f} m/s, the "
                        f"most lead_max_accel allows",
                    )
                )
                self._lead_cap = limit
                cap = limit if cap is None else min(cap, limit)
            else:
                self._lead_cap = None
        if self._braked_beyond_the_class(t, prev_t, lead_hi, out, same_object):
            self._beyond_until = t + self._recovery
        beyond = t <= self._beyond_until
        if beyond:
            cap = 0.0
        self._lead_lo = max(lead_lo, 0.0)
        self._lead_hi = max(lead_hi, 0.0) if cap is None else max(min(lead_hi, cap), 0.0)
        verdict = LeadVerdict(gap_margin=self.correction, lead_cap=cap, beyond=beyond)
        if self._frozen and self._run_start is not None:
            d0, ego0 = self._run_start
            bound = d0 - self.correction - self._ego.travel_max(ego0, t)
            verdict.gap_margin = max(self.correction, self._raw[0] - bound) if self._raw else 0.0
            verdict.lead_cap = 0.0
            verdict.frozen = True
        faults = {FAULT_OF[v.check] for v in out}
        held = self._lead_cap is not None or beyond
        if self.correction > _EPS or verdict.frozen or held:
            faults.add("FaultLead")
        verdict.faults = faults
        return verdict, out
