"""The maximal safe speed v_max and the admissibility test (paper section 2.2,
out-of-nominal policy), for the loop as it runs: sampled, lagged, late and uncertain.

v_max is the largest speed at which the car can still stop within the gap d if the car
ahead stops at once (an accident) and the ego brakes at the emergency rate b.  The
paper's form ``v_max = sqrt(2 b d)`` (``vmax_model = "ideal"``) holds for a car that
brakes at b the instant it is asked.  The running loop decides once per control period
Delta from measurements that err (:mod:`safeacc.core.uncertainty`), its request reaches the
actuator up to ``latency`` L later (the previous requests act meanwhile), and the car
answers through an actuator lag tau known only to lie in [tau_min, tau_max].  The
default ``vmax_model = "sampled"`` covers all of that; the proofs (obligations 5-6)
check it.

Derivation
----------
Let a be the actuator state (eq. 3), a_m the vehicle's largest acceleration, and define
the *braking-equivalent speed* w = v + (a + b) tau (with the true tau).  While the car
moves, w' = v' + a' tau = a + (u - a) = u exactly, whatever tau is; under full braking w
falls at rate b, and v <= w whenever a >= -b, so the car stops within U(w) = w^2 / (2 b).
Since a + b >= 0, w <= v + (a + b) tau_max: the largest lag is the worst case.

Let G = p + U(w) (position plus stopping bound).  For any input u(t) in [-b, a_m]:
G' <= (1 + u / b) w while moving, and also while standing still (v = 0, a <= 0,
w = (a + b) tau <= w_s = (max(a_0, u_max) + b) tau, where u_max bounds every input
acting; obligations 5b and 5f).  So with an envelope u(t) <= u_bar(t) and the bound
w(t) <= w_hat(t) = max(w_0, w_s) + integral of max(u_bar, 0), integrating gives

    G(t) <= G(0) + integral_0^t (1 + u_bar / b) w_hat.

The envelope of one decision.  A request issued at sample k reaches the actuator at the
latest L after the sample, and keeps acting until the next request arrives, at the
latest L after the next sample.  So the request u_{k-i} issued i periods ago can still
act up to L - (i - 1) Delta after the present sample, and the new request u acts until
L + Delta.  The controller remembers its last n = ceil(L / Delta) requests ("pending");
:func:`envelope` turns them and the candidate u into segments (u_bar, duration) covering
[0, L + Delta]: on (L - i Delta, L - (i-1) Delta] the input is at most max(u,
u_{k-1}, ..., u_{k-i}); on (L, L + Delta] it is u.  With L = 0 this is one segment, u
over Delta.  :func:`reach` integrates the bound over the segments:

    R = U(w) + sum_i (1 + u_bar_i / b) (w_hat_i T_i + max(u_bar_i, 0) T_i^2 / 2),
    w_hat_1 = max(w, w_s),  w_hat_{i+1} = w_hat_i + max(u_bar_i, 0) T_i,

the distance the car may cover until the next request can take effect, plus its
stopping bound.  A request is *admissible* when R < d for the worst state consistent
with the measurements (speed, acceleration and lag at their upper bounds, gap at its
lower bound), with a rounding margin (below).  Braking at b needs no test: the
invariant R_pending < d, kept by every admissible request, makes it safe (5d).

v_max.  R grows with the request, and u = a_m makes every segment's bound a_m, so the
worst request gives the closed form R = U(w) + (1 + a_m / b)(max(w, w_s) T + a_m T^2 / 2)
with T = L + Delta and w_s = (a_m + b) tau_max.  Solving R(w) = d for w:

    W(d) = sqrt(b (a_m + b) T^2 + 2 b d) - (a_m + b) T             where W(d) >= w_s,
    W(d) = sqrt(2 b (d - (1 + a_m / b)(w_s T + a_m T^2 / 2)))      below (0 if d is less),

and back to the measured speed v_m: v_max = max(0, W(d) - (a + b) tau_max - (v_b - v_m))
with a the acceleration bound and v_b - v_m the margin of the speed bound over the
measurement (ego_speed_error, more for an old measurement).  So (obligation 6a) from any
measured speed below v_max every request in [-b, a_m] is admissible, whatever the pending
requests; and (6b) at v_max + 0.1 m/s full acceleration is not: v_max is the largest
such speed.

Rounding.  The float evaluation of R and of the gap bound differ from the exact values
by a few ulps; a test R < d that passes in floats could fail exactly (at the boundary
the plant would touch the car ahead).  The running test is therefore R + mu < d with
mu = :data:`ROUNDING_MARGIN` [m], and obligation 6c proves, by a forward error analysis
under the IEEE 754 standard model (every operation correctly rounded, relative error
<= 2^-53) over the physical domain (gaps up to 10 km, speeds up to 100 m/s), that the
float test passing implies the exact R < d.  A margin with a proof was chosen over
interval arithmetic on the running path (VeriPhy) because it keeps one code path for
floats, z3 and numpy; it costs a nanometre of gap.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

from safeacc.core.config import Config
from safeacc.core.numeric import FLOAT, Bool, Num, Ops
from safeacc.core.uncertainty import Bounds

ROUNDING_MARGIN = 1e-9
"""mu [m]: rounding margin of the admissibility test (obligation 6c)."""

Segment = tuple[Num, Num]
"""(bound u_bar on the input [m/s^2], duration [s]) of one piece of an envelope."""


@dataclass(frozen=True)
class VmaxParams:
    """The constants v_max and the admissibility test depend on (from the configuration).

    The numeric fields are floats on the running path; the proofs build the same
    parameters with exact z3 rationals (so every constant derived from them, such as a
    segment's duration, is exact there), which is why the functions below never apply
    Python's ``if``, ``max`` or ``math`` to a field.
    """

    brake: Num
    """b [m/s^2]: emergency braking rate (safe.emergency_brake)."""
    max_accel: Num
    """a_m [m/s^2]: the vehicle's largest acceleration (vehicle.max_accel)."""
    tau: Num
    """tau_max [s]: the largest true actuator lag (uncertainty.actuator_lag_max)."""
    period: Num
    """Delta [s] (control.period)."""
    latency: Num
    """L [s] (uncertainty.latency)."""
    model: str
    """"sampled" or "ideal"."""
    pending_count: int
    """n = ceil(L / Delta): earlier requests that can still act after a sample."""

    @classmethod
    def from_config(cls, config: Config) -> VmaxParams:
        u = config.uncertainty
        return cls(
            brake=config.safe.emergency_brake,
            max_accel=config.vehicle.max_accel,
            tau=u.actuator_lag_max,
            period=config.control.period,
            latency=u.latency,
            model=config.safe.vmax_model,
            pending_count=pending_requests(u.latency, config.control.period),
        )

    @property
    def horizon(self) -> Num:
        """T = L + Delta [s]: how long a request can act before the next one takes over."""
        return self.latency + self.period

    @property
    def standstill_speed(self) -> Num:
        """w_s = (a_m + b) tau_max [m/s]: the largest braking-equivalent speed at standstill."""
        return (self.max_accel + self.brake) * self.tau

    @property
    def period_margin(self) -> Num:
        """(1 + a_m / b)(w_s T + a_m T^2 / 2) [m]: reach of T = L + Delta from standstill."""
        t = self.horizon
        return (
            (self.brake + self.max_accel)
            / self.brake
            * (self.standstill_speed * t + 0.5 * self.max_accel * t * t)
        )


def pending_requests(latency: float, period: float) -> int:
    """ceil(L / Delta), computed exactly on the declared decimal values (0 when L = 0)."""
    ratio = Fraction(repr(float(latency))) / Fraction(repr(float(period)))
    return math.ceil(ratio)


def envelope(u: Num, pending: Sequence[Num], p: VmaxParams, ops: Ops = FLOAT) -> list[Segment]:
    """Segments (u_bar [m/s^2], duration [s]) bounding the input over [0, L + Delta] after
    a sample, when the request ``u`` is issued now (module docstring).

    ``pending`` holds the earlier requests, the latest first: ``pending[i - 1]`` was issued
    i periods ago; exactly ``p.pending_count`` of them.
    """
    n = p.pending_count
    if len(pending) != n:
        raise ValueError(
            f"{n} pending requests expected (latency {p.latency} s, period {p.period} s), "
            f"got {len(pending)}"
        )
    segments: list[Segment] = []
    for i in range(n, 0, -1):  # the earliest piece first: (L - i Delta, L - (i-1) Delta]
        bound = u
        for j in range(i):
            bound = ops.max(bound, pending[j])
        duration = p.latency - (n - 1) * p.period if i == n else p.period
        segments.append((bound, duration))
    segments.append((u, p.period))
    return segments


def reach(
    speed: Num,
    accel: Num,
    segments: Sequence[Segment],
    p: VmaxParams,
    ops: Ops = FLOAT,
    tau: Num | None = None,
) -> Num:
    """R [m]: bound on the distance covered while the input stays under ``segments``, plus
    the stopping distance at b afterwards (module docstring).

    ``speed`` [m/s] >= 0, ``accel`` [m/s^2] (at least the actuator state), every u_bar in
    [-b, a_m]; ``tau`` [s] the lag (default tau_max).
    """
    w, w_hat = starting_speeds(speed, accel, segments, p, ops, tau)
    return reach_from(w, w_hat, segments, p.brake, ops)


def starting_speeds(
    speed: Num,
    accel: Num,
    segments: Sequence[Segment],
    p: VmaxParams,
    ops: Ops = FLOAT,
    tau: Num | None = None,
) -> tuple[Num, Num]:
    """(w, w_hat(0)) [m/s]: the braking-equivalent speed w = v + (a + b) tau and the start
    of its bound, max(w, w_s) with w_s = (max(a, u_bar_max) + b) tau (module docstring)."""
    b = p.brake
    lag = p.tau if tau is None else tau
    a = ops.max(accel, -b)
    top = a
    for ubar, _ in segments:
        top = ops.max(top, ubar)
    w = speed + (a + b) * lag
    return w, ops.max(w, (top + b) * lag)


def reach_from(
    w: Num, w_hat: Num, segments: Sequence[Segment], brake: Num, ops: Ops = FLOAT
) -> Num:
    """U(w) + sum_i (1 + u_bar_i / b)(w_hat_i T_i + max(u_bar_i, 0) T_i^2 / 2) [m].

    Written with (b + u_bar) / b rather than 1 + u_bar / b so that every intermediate value
    is a non-negative number (the rounding analysis of obligation 6c relies on it).
    """
    total = w * w / (2.0 * brake)
    for ubar, duration in segments:
        rise = ops.max(ubar, 0.0)
        total = total + (brake + ubar) / brake * (
            w_hat * duration + 0.5 * rise * duration * duration
        )
        w_hat = w_hat + rise * duration
    return total


def admissible(
    bounds: Bounds, u: Num, pending: Sequence[Num], p: VmaxParams, ops: Ops = FLOAT
) -> Bool:
    """True when request ``u`` [m/s^2] (in [-b, a_m]) is safe until the next request can
    take effect: R + mu < gap, for every true state within ``bounds``.

    With ``vmax_model = "ideal"`` the paper's rule: the speed is below sqrt(2 b d).
    """
    if p.model == "ideal":
        return bounds.speed < ops.sqrt(2.0 * p.brake * ops.max(bounds.gap, 0.0))
    r = reach(bounds.speed, bounds.accel, envelope(u, pending, p, ops), p, ops)
    return r + ROUNDING_MARGIN < bounds.gap


def effective_gap(gap: Num, ops: Ops = FLOAT) -> Num:
    """d - mu, at least 0 [m]: the gap the rounding margin leaves."""
    return ops.max(gap - ROUNDING_MARGIN, 0.0)


def w_limit(gap: Num, p: VmaxParams, ops: Ops = FLOAT) -> Num:
    """W(d) [m/s]: the largest braking-equivalent speed from which every request up to a_m
    is admissible, for a gap bound [m] (``sampled`` model; module docstring)."""
    b, t = p.brake, p.horizon
    d = effective_gap(gap, ops)
    k = p.max_accel + b
    w_fast = ops.sqrt(b * k * t * t + 2.0 * b * d) - k * t
    w_slow = ops.sqrt(2.0 * b * ops.max(d - p.period_margin, 0.0))
    return ops.ite(w_fast >= p.standstill_speed, w_fast, w_slow)


def v_max(bounds: Bounds, speed: Num, p: VmaxParams, ops: Ops = FLOAT) -> Num:
    """The maximal safe *measured* speed [m/s] for the state ``bounds``.

    ``speed`` [m/s] is the measured speed the bounds were computed from; ``bounds.speed -
    speed`` is the margin between them (the speed error, plus what an old measurement
    may have gained since).  ``ideal``: sqrt(2 b d) (paper section 3.1).  ``sampled``:
    max(0, W(d) - (a + b) tau_max - (bounds.speed - speed)), the largest measured speed
    from which every request in [-b, a_m] is admissible, whatever the pending requests
    (module docstring; obligation 6).
    """
    if p.model == "ideal":
        return ops.sqrt(2.0 * p.brake * ops.max(bounds.gap, 0.0))
    shift = (ops.max(bounds.accel, -p.brake) + p.brake) * p.tau + (bounds.speed - speed)
    return ops.max(w_limit(bounds.gap, p, ops) - shift, 0.0)
