"""The maximal safe speed v_max and the admissibility test (paper section 2.2,
out-of-nominal policy), for the loop as it runs: sampled, lagged, late and uncertain.

v_max is the largest speed at which the car can still stop within the gap d if the car
ahead stops at once (an accident) and the ego brakes at the emergency rate b.  The
paper's form ``v_max = sqrt(2 b d)`` (``vmax_model = "ideal"``) holds for a car that
brakes at b the instant it is asked, on a flat road.  The running loop decides once per
control period Delta from measurements that err (:mod:`safeacc.core.uncertainty`), its
request reaches the actuator up to ``latency`` L later (the previous requests act
meanwhile), the car answers through an actuator lag tau(t) that may change at any time
inside [tau_min, tau_max] (faster when the actuator applies than when it releases,
say), and the road's grade adds up to ``push`` = g |grade_min| to the acceleration.
The default ``vmax_model = "sampled"`` covers all of that; the proofs (obligations 5-6)
check it.

Derivation
----------
The plant: a' = (u - a) / tau(t) (eq. 3 with a lag that changes), v' = a + gamma(t) with
the grade's part |gamma| <= push while the car moves (it never reverses: at v = 0 it
stands while a + gamma <= 0).  Requests, and so a, stay in [-b, a_m].  Let u_bar(t) >=
u(t) be a non-increasing envelope of the inputs (below), kappa = tau_max - tau_min, and
define the *braking-equivalent speed*

    w = v + (a + b) tau_max + kappa max(0, u_bar(t) - a).

While the car moves, w' <= u_bar + push whatever tau(t) is: when a >= u_bar the actuator
falls, w' = a + gamma + tau_max (u - a) / tau <= u + gamma (the release is at its slowest
with tau_max); when a < u_bar, w' = a + gamma + tau_min (u - a) / tau, which is <= u +
gamma when the actuator rises (u >= a: the apply is at its fastest with tau_min, and the
term kappa (u_bar - a) paid for it in advance) and <= u_bar + gamma when it falls (since
kappa < tau_max).  A downward step of u_bar only lowers w.  Under full braking (u_bar =
-b) w falls at least at b_e = b - push, v <= w (a >= -b), so the car stops within U(w) =
w^2 / (2 b_e).  With a constant lag (kappa's term 0 for tau = tau_max) this is the
paper's lag model; kappa's term is the price of a lag that may change while the
actuator moves.

Let G = p + U(w) (position plus stopping bound).  For any input under the envelope:
G' <= w (b + u_bar) / b_e while moving, and also while standing still (v = 0, w <= w_s
= (max(a_0, u_bar_max) + b) tau_max, as the credit never exceeds what a can still rise;
obligations 5b and 5f).  So with the bound w(t) <= w_hat(t) = max(w_0, w_s) + integral of
max(u_bar + push, 0), integrating gives

    G(t) <= G(0) + integral_0^t (b + u_bar) / b_e w_hat.

The envelope of one decision.  A request issued at sample k reaches the actuator at the
latest L after the sample, and keeps acting until the next request arrives, at the
latest L after the next sample.  So the request u_{k-i} issued i periods ago can still
act up to L - (i - 1) Delta after the present sample, and the new request u acts until
L + Delta.  The controller remembers its last n = ceil(L / Delta) requests ("pending");
:func:`envelope` turns them and the candidate u into segments (u_bar, duration) covering
[0, L + Delta]: on (L - i Delta, L - (i-1) Delta] the input is at most max(u,
u_{k-1}, ..., u_{k-i}); on (L, L + Delta] it is u.  The bounds never increase along the
segments.  With L = 0 this is one segment, u over Delta.  :func:`reach` integrates the
bound over the segments (p_i = max(u_bar_i + push, 0)):

    R = U(w) + sum_i (b + u_bar_i) / b_e (w_hat_i T_i + p_i T_i^2 / 2),
    w_hat_1 = max(w, w_s),  w_hat_{i+1} = w_hat_i + p_i T_i,

with w's credit taken at the first segment's bound: the distance the car may cover
until the next request can take effect, plus its stopping bound.  A request is
*admissible* when R < d for the worst state consistent with the measurements (speed and
acceleration at their upper bounds, w grows with both; gap at its lower bound), with a
rounding margin (below).  Braking at b needs no test: the invariant R_pending < d, kept
by every admissible request, makes it safe (5d).

v_max.  R grows with the request, and u = a_m makes every segment's bound a_m, so the
worst request gives the closed form R = U(w) + (b + a_m) / b_e (max(w, w_s) T + (a_m +
push) T^2 / 2) with T = L + Delta and w_s = (a_m + b) tau_max.  Solving R(w) = d for w
(k = a_m + b):

    W(d) = sqrt(b_e k T^2 + 2 b_e d) - k T                               where W(d) >= w_s,
    W(d) = sqrt(2 b_e (d - k / b_e (w_s T + (a_m + push) T^2 / 2)))      below (0 if d is less),

and back to the measured speed v_m: v_max = max(0, W(d) - (a + b) tau_max - kappa
max(0, a_m - a) - (v_b - v_m)) with a the acceleration bound and v_b - v_m the margin of
the speed bound over the measurement (ego_speed_error, more for an old measurement).  So
(obligation 6a) from any measured speed below v_max every request in [-b, a_m] is
admissible, whatever the pending requests; and (6b) at v_max + 0.1 m/s full acceleration
is not: v_max is the largest such speed.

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

from safeacc.core.numeric import FLOAT, Bool, Num, Ops
from safeacc.core.uncertainty import Bounds

ROUNDING_MARGIN = 1e-9
"""mu [m]: rounding margin of the admissibility test (obligation 6c)."""

Segment = tuple[Num, Num]
"""(bound u_bar on the input [m/s^2], duration [s]) of one piece of an envelope."""


@dataclass(frozen=True)
class VmaxParams:
    """The constants v_max and the admissibility test depend on.

    Built, with every other parameter of the decision, in one place:
    :meth:`safeacc.core.hybrid.DecisionParams.from_config`.  The numeric fields are floats
    on the running path; the proofs build the same parameters with exact z3 rationals (so
    every constant derived from them, such as a segment's duration, is exact there), which
    is why the functions below never apply Python's ``if``, ``max`` or ``math`` to a field.
    """

    brake: Num
    """b [m/s^2]: the braking request (safe.emergency_brake); -b bounds the actuator."""
    max_accel: Num
    """a_m [m/s^2]: the vehicle's largest acceleration (vehicle.max_accel)."""
    tau: Num
    """tau_max [s]: the largest true actuator lag (uncertainty.actuator_lag_max)."""
    lag_spread: Num
    """kappa = tau_max - tau_min [s]: how much the lag may change while the actuator moves
    (0 for a lag known exactly)."""
    push: Num
    """[m/s^2], >= 0: the most the road's grade adds to the acceleration (g |grade_min|)."""
    period: Num
    """Delta [s] (control.period)."""
    latency: Num
    """L [s] (uncertainty.latency)."""
    model: str
    """"sampled" or "ideal"."""
    pending_count: int
    """n = ceil(L / Delta): earlier requests that can still act after a sample."""
    lead_stop: Num = 0.0
    """k [s^2/m], at most 1 / (2 b_L) for the car ahead's hardest braking b_L
    (uncertainty.lead_brake_max), 0 when it may stop dead: the room before the car ahead's
    stopping point is the gap plus k v_l^2 (:func:`room`)."""

    @property
    def rate(self) -> Num:
        """b_e = b - push [m/s^2]: the deceleration a request of -b guarantees."""
        return self.brake - self.push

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
        """(b + a_m) / b_e (w_s T + (a_m + push) T^2 / 2) [m]: reach of T = L + Delta from
        standstill."""
        t = self.horizon
        return (
            (self.brake + self.max_accel)
            / self.rate
            * (self.standstill_speed * t + 0.5 * (self.max_accel + self.push) * t * t)
        )


def pending_requests(latency: float, period: float) -> int:
    """ceil(L / Delta), computed exactly on the declared decimal values (0 when L = 0)."""
    ratio = Fraction(repr(float(latency))) / Fraction(repr(float(period)))
    return math.ceil(ratio)


def envelope(u: Num, pending: Sequence[Num], p: VmaxParams, ops: Ops = FLOAT) -> list[Segment]:
    """Segments (u_bar [m/s^2], duration [s]) bounding the input over [0, L + Delta] after
    a sample, when the request ``u`` is issued now (module docstring); the bounds never
    increase from one segment to the next.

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
    speed: Num, accel: Num, segments: Sequence[Segment], p: VmaxParams, ops: Ops = FLOAT
) -> Num:
    """R [m]: bound on the distance covered while the input stays under ``segments`` (non-
    increasing bounds), plus the stopping distance at b_e afterwards (module docstring).

    ``speed`` [m/s] >= 0, ``accel`` [m/s^2] (at least the actuator state), every u_bar in
    [-b, a_m].
    """
    w, w_hat = starting_speeds(speed, accel, segments, p, ops)
    return reach_from(w, w_hat, segments, p, ops)


def starting_speeds(
    speed: Num, accel: Num, segments: Sequence[Segment], p: VmaxParams, ops: Ops = FLOAT
) -> tuple[Num, Num]:
    """(w, w_hat(0)) [m/s]: the braking-equivalent speed w = v + (a + b) tau_max + kappa
    max(0, u_bar_1 - a) (u_bar_1 the first segment's bound) and the start of its bound,
    max(w, w_s) with w_s = (max(a, u_bar_max) + b) tau_max (module docstring).  w grows
    with ``speed`` and ``accel`` (its slope in a is tau_min or tau_max), so upper bounds
    give an upper bound."""
    a = ops.max(accel, -p.brake)
    top = a
    for ubar, _ in segments:
        top = ops.max(top, ubar)
    w = braking_speed(speed, a, segments[0][0], p, ops)
    return w, ops.max(w, (top + p.brake) * p.tau)


def braking_speed(speed: Num, accel: Num, ubar: Num, p: VmaxParams, ops: Ops = FLOAT) -> Num:
    """w = v + (a + b) tau_max + kappa max(0, u_bar - a) [m/s] for the actuator state
    ``accel`` (>= -b) under the envelope's bound ``ubar`` [m/s^2] (module docstring)."""
    return speed + (accel + p.brake) * p.tau + credit(accel, ubar, p, ops)


def reach_from(
    w: Num, w_hat: Num, segments: Sequence[Segment], p: VmaxParams, ops: Ops = FLOAT
) -> Num:
    """U(w) + sum_i (b + u_bar_i) / b_e (w_hat_i T_i + p_i T_i^2 / 2) [m], p_i = max(u_bar_i
    + push, 0) and U(w) = w^2 / (2 b_e) (module docstring).

    Written with (b + u_bar) / b_e rather than 1 + (u_bar + push) / b_e so that every
    intermediate value is a non-negative number (the rounding analysis of obligation 6c
    relies on it).
    """
    total = w * w / (2.0 * p.rate)
    for ubar, duration in segments:
        distance, w_hat = segment_reach(w_hat, ubar, duration, p, ops)
        total = total + distance
    return total


def segment_reach(
    w_hat: Num, ubar: Num, duration: Num, p: VmaxParams, ops: Ops = FLOAT
) -> tuple[Num, Num]:
    """One segment of :func:`reach_from`: ((b + u_bar) / b_e (w_hat T + p T^2 / 2) [m],
    w_hat + p T [m/s]) with p = max(u_bar + push, 0), from the bound's value ``w_hat``
    at the segment's start (obligation 6e: both grow with w_hat and u_bar)."""
    rise = ops.max(ubar + p.push, 0.0)
    distance = (p.brake + ubar) / p.rate * (w_hat * duration + 0.5 * rise * duration * duration)
    return distance, w_hat + rise * duration


def room(bounds: Bounds, p: VmaxParams, ops: Ops = FLOAT) -> Num:
    """d_L = d + k v_l^2 [m]: a lower bound on the distance from the ego to where the car
    ahead would stop, for the gap bound d and the lead speed bound v_l of ``bounds``.

    The car ahead of the paper may stop dead (k = 0: the room is the gap).  When it
    brakes at most b_L (``uncertainty.lead_brake_max``), its stopping point x_l + v_l^2 /
    (2 b_L) never moves back (its derivative v_l (1 + a_l / b_L) >= 0 for a_l >= -b_L;
    obligation 5o), so every argument that the car ahead never reverses makes for its
    position makes for that point: the invariant and the admissibility test take the
    room in place of the gap, and with b_L at least the ego's braking rate b_e the gap
    itself stays positive (obligation 5p: where it would reach 0, the room exceeding the
    ego's stopping bound w^2 / (2 b_e) means the car ahead is the faster).  RSS's safe
    distance (Shalev-Shwartz et al., 2017) in the reach form of this module.  k rounds
    1 / (2 b_L) down, so the credit never exceeds the car ahead's stopping distance."""
    if isinstance(p.lead_stop, float) and p.lead_stop == 0.0:
        return bounds.gap  # no bound declared (a plain number): the gap, as the paper's
    return bounds.gap + p.lead_stop * bounds.lead_speed * bounds.lead_speed


def admissible(
    bounds: Bounds, u: Num, pending: Sequence[Num], p: VmaxParams, ops: Ops = FLOAT
) -> Bool:
    """True when request ``u`` [m/s^2] (in [-b, a_m]) is safe until the next request can
    take effect: R + mu < the room before the car ahead's stopping point (:func:`room`:
    the gap when it may stop dead), for every true state within ``bounds``.

    With ``vmax_model = "ideal"`` the paper's rule: the speed is below sqrt(2 b d).
    """
    if p.model == "ideal":
        return bounds.speed < ops.sqrt(2.0 * p.brake * ops.max(bounds.gap, 0.0))
    r = reach(bounds.speed, bounds.accel, envelope(u, pending, p, ops), p, ops)
    return r + ROUNDING_MARGIN < room(bounds, p, ops)


def effective_gap(gap: Num, ops: Ops = FLOAT) -> Num:
    """d - mu, at least 0 [m]: the gap the rounding margin leaves."""
    return ops.max(gap - ROUNDING_MARGIN, 0.0)


def w_limit(gap: Num, p: VmaxParams, ops: Ops = FLOAT) -> Num:
    """W(d) [m/s]: the largest braking-equivalent speed from which every request up to a_m
    is admissible, for a room d [m] before the car ahead's stopping point (:func:`room`;
    ``sampled`` model; module docstring)."""
    rate, t = p.rate, p.horizon
    d = effective_gap(gap, ops)
    k = p.max_accel + p.brake
    w_fast = ops.sqrt(rate * k * t * t + 2.0 * rate * d) - k * t
    w_slow = ops.sqrt(2.0 * rate * ops.max(d - p.period_margin, 0.0))
    return ops.ite(w_fast >= p.standstill_speed, w_fast, w_slow)


def credit(accel: Num, ubar: Num, p: VmaxParams, ops: Ops = FLOAT) -> Num:
    """kappa max(0, u_bar - a) [m/s]: the part of the braking-equivalent speed that pays in
    advance for the actuator rising from ``accel`` to ``ubar`` at the fastest lag."""
    return p.lag_spread * ops.max(ubar - accel, 0.0)


def v_max(bounds: Bounds, speed: Num, p: VmaxParams, ops: Ops = FLOAT) -> Num:
    """The maximal safe *measured* speed [m/s] for the state ``bounds`` (its gap, and its
    lead speed when the car ahead's braking is bounded: :func:`room`).

    ``speed`` [m/s] is the measured speed the bounds were computed from; ``bounds.speed -
    speed`` is the margin between them (the speed error, plus what an old measurement
    may have gained since).  ``ideal``: sqrt(2 b d) (paper section 3.1).  ``sampled``:
    max(0, W(d) - (a + b) tau_max - kappa max(0, a_m - a) - (bounds.speed - speed)), the
    largest measured speed from which every request in [-b, a_m] is admissible, whatever
    the pending requests (module docstring; obligation 6).
    """
    if p.model == "ideal":
        return ops.sqrt(2.0 * p.brake * ops.max(bounds.gap, 0.0))
    a = ops.max(bounds.accel, -p.brake)
    shift = (a + p.brake) * p.tau + credit(a, p.max_accel, p, ops) + (bounds.speed - speed)
    return ops.max(w_limit(room(bounds, p, ops), p, ops) - shift, 0.0)
