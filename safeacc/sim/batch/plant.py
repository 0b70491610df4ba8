"""The plant of :mod:`safeacc.core.model` on arrays: one ego vehicle per element.

:func:`advance` is :func:`safeacc.core.model.advance` element by element: the exact solution
of the lag model (eq. 3) under a constant input, with standstill (the car does not
reverse: at v = 0 with a <= 0 it stands while the actuator state follows its lag, and
drives off when that state turns positive), the road's grade (its part g_r [m/s^2] of the
acceleration, per element: v' = a + g_r, the car standing while a + g_r <= 0), and the
snap of a speed at or below :data:`safeacc.core.model.STANDSTILL` to 0.  Each formula is
the scalar one, evaluated with the same operations in the same order (the grade's terms
only where g_r != 0, as the scalar adds them only then, so a flat road's numbers are the
flat formulas'), so most elements agree with the scalar plant to the last bit;
``exp``/``expm1``/``log`` may differ from :mod:`math`'s by an ulp.

The one step that is not a closed form is the stop instant (the root of v(s) = 0 on the
interval where the speed falls, which ``model.advance`` finds with ``brentq`` to 1e-12 s).
Here it is found by :data:`STOP_BISECTIONS` bisection steps on that interval, run only on
the elements that stop within the piece: the interval is at most one piece long (a
control period, 0.1 s by default), so the instant is within 0.1 s * 2^-60 < 1e-19 s, below
the resolution of a double near the period: exact to rounding.  (Bisection rather than
Newton because v is monotone but its slope a(s) vanishes at one end of the interval in
some cases, where Newton steps would leave the bracket.)
"""

from __future__ import annotations

import numpy as np

from safeacc.core.model import STANDSTILL

STOP_BISECTIONS = 60
"""Bisection steps for the stop instant (the bracket shrinks by 2^-60)."""


def lag_motion(
    v0: np.ndarray,
    a0: np.ndarray,
    u: np.ndarray,
    t: np.ndarray,
    tau: np.ndarray,
    grade: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`safeacc.core.model.lag_motion` on arrays: (distance [m], speed [m/s], accel [m/s^2])
    after ``t`` [s] of input ``u`` [m/s^2] from (``v0``, ``a0``), lag ``tau`` [s], the grade
    adding ``grade`` [m/s^2] to the acceleration; no standstill."""
    one_minus_e = -np.expm1(-t / tau)
    da = a0 - u
    v = v0 + u * t + da * tau * one_minus_e
    dp = v0 * t + 0.5 * u * t * t + da * tau * (t - tau * one_minus_e)
    sloped = grade != 0.0
    if sloped.any():  # the scalar adds the grade's terms only on a graded road
        v = np.where(sloped, v + grade * t, v)
        dp = np.where(sloped, dp + 0.5 * grade * t * t, dp)
    return dp, v, u + da * (1.0 - one_minus_e)


def _zero_crossing(tau: np.ndarray, a0: np.ndarray, u: np.ndarray, grade: np.ndarray) -> np.ndarray:
    """[s] at which a + ``grade`` crosses 0 as the lagged acceleration goes a0 -> u (a0 +
    grade and u + grade of opposite sign)."""
    return tau * np.log((u - a0) / (u + grade))


def _standing(
    a0: np.ndarray, u: np.ndarray, t: np.ndarray, tau: np.ndarray, grade: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``model.advance`` from standstill (v = 0, ``a0`` + ``grade`` <= 0) over ``t`` > 0 s."""
    a_end = u + (a0 - u) * np.exp(-t / tau)
    starts = (u + grade > 0.0) & (a_end + grade > 0.0)
    dp = np.zeros_like(a0)
    v = np.zeros_like(a0)
    a = a_end.copy()
    if np.any(starts):
        a0s, us, taus, gs = a0[starts], u[starts], tau[starts], grade[starts]
        t_start = np.zeros_like(a0s)
        braking = a0s + gs < 0.0
        t_start[braking] = _zero_crossing(taus[braking], a0s[braking], us[braking], gs[braking])
        # The actuator state at the start: 0 on a flat road, as the scalar takes it there.
        a_start = np.where(gs != 0.0, us + (a0s - us) * np.exp(-t_start / taus), 0.0)
        dps, vs, as_ = lag_motion(np.zeros_like(a0s), a_start, us, t[starts] - t_start, taus, gs)
        dp[starts], v[starts], a[starts] = dps, np.maximum(vs, 0.0), as_
    return dp, v, a


def advance(
    v0: np.ndarray,
    a0: np.ndarray,
    u: np.ndarray,
    t: np.ndarray,
    tau: np.ndarray,
    grade: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`safeacc.core.model.advance` element by element (same-shape 1-D arrays).

    Speeds ``v0`` [m/s] >= 0, actuator states ``a0`` [m/s^2], inputs ``u`` [m/s^2] (already
    limited to the vehicle and the road), durations ``t`` [s] (an element with ``t`` <= 0
    is left unchanged), lags ``tau`` [s], the grade's part ``grade`` [m/s^2] of the
    acceleration (None: a flat road).  Returns (distance [m] >= 0, speed [m/s] >= 0,
    actuator state [m/s^2]).
    """
    g = np.zeros_like(v0) if grade is None else grade
    dp, v, a = lag_motion(v0, a0, u, t, tau, g)
    out_dp = np.maximum(dp, 0.0)
    out_v = np.where(v > STANDSTILL, v, 0.0)
    out_a = a
    net0, net_u = a0 + g, u + g  # the net acceleration at the start and at the input
    idle = t <= 0.0
    standing = (v0 <= 0.0) & (net0 <= 0.0) & ~idle
    moving = ~standing & ~idle
    # Moving: v' = a(t) + g is monotone, so v falls on at most one interval [t_lo, t_hi]
    # (where a + g < 0), and the car stops there if v(t_hi) < 0 (model.advance).  t_hi =
    # t, except with a0 + g < 0 < u + g, where the speed falls until a + g crosses 0 at
    # t_zc and rises after: t_hi = min(t, t_zc).  With a0 + g >= 0 and u + g >= 0 the speed
    # never falls (v(t) >= v0).
    stop = moving & (v < 0.0)
    dips = moving & (net0 < 0.0) & (net_u > 0.0) & ~stop
    if np.any(dips):
        i = np.flatnonzero(dips)
        t_zc = _zero_crossing(tau[i], a0[i], u[i], g[i])
        early = t_zc < t[i]
        if np.any(early):
            j = i[early]
            stop[j] = lag_motion(v0[j], a0[j], u[j], t_zc[early], tau[j], g[j])[1] < 0.0
    if np.any(stop):
        i = np.flatnonzero(stop)
        out_dp[i], out_v[i], out_a[i] = _stops(v0[i], a0[i], u[i], t[i], tau[i], g[i])
    if np.any(standing):
        i = np.flatnonzero(standing)
        out_dp[i], out_v[i], out_a[i] = _standing(a0[i], u[i], t[i], tau[i], g[i])
    if np.any(idle):
        out_dp[idle], out_v[idle], out_a[idle] = 0.0, v0[idle], a0[idle]
    return out_dp, out_v, out_a


# lag_motion's state and input arrays, by the same names (a parameter list only).
def _stops(
    v0: np.ndarray,
    a0: np.ndarray,
    u: np.ndarray,
    t: np.ndarray,
    tau: np.ndarray,
    grade: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Moving elements whose linear-model speed ends below 0: stop, then stand (or restart).

    The falling interval of ``model.advance``, with the net accelerations a0 + g and u + g
    (g = ``grade``): (0, t) if a0 + g < 0 and u + g <= 0; (0, min(t, t_zc)) if a0 + g < 0 <
    u + g; (t_zc, t) if a0 + g > 0 > u + g; (0, t) if a0 + g = 0 > u + g.  The caller passes
    only elements whose speed at t_hi is below 0.
    """
    net0, net_u = a0 + grade, u + grade
    t_lo = np.zeros_like(t)
    t_hi = t.copy()
    rising_input = (net0 < 0.0) & (net_u > 0.0)
    if np.any(rising_input):
        r = rising_input
        t_hi[r] = np.minimum(t[r], _zero_crossing(tau[r], a0[r], u[r], grade[r]))
    falling_input = (net0 > 0.0) & (net_u < 0.0)
    if np.any(falling_input):
        f = falling_input
        t_lo[f] = _zero_crossing(tau[f], a0[f], u[f], grade[f])
    # Bisection on [t_lo, t_hi] with v(t_lo) >= 0 > v(t_hi); lo keeps v >= 0.  The speed
    # is lag_motion's, term by term the same operations (so the same bits), without the
    # distance and the acceleration it also computes.
    lo, hi = t_lo, t_hi
    da_tau = (a0 - u) * tau  # lag_motion's da * tau
    sloped = grade != 0.0
    graded = bool(sloped.any())
    for _ in range(STOP_BISECTIONS):
        mid = 0.5 * (lo + hi)
        v = v0 + u * mid + da_tau * -np.expm1(-mid / tau)
        if graded:
            v = np.where(sloped, v + grade * mid, v)
        below = v < 0.0
        lo = np.where(below, lo, mid)
        hi = np.where(below, mid, hi)
    t_stop = lo
    dp_stop, _, a_stop = lag_motion(v0, a0, u, t_stop, tau, grade)
    rest = t - t_stop
    # model.advance's rest from the stop: the net acceleration clipped to <= 0 (so the
    # car stands: (x - g) + g <= 0 for x <= 0 in rounded arithmetic too).
    a_rest = np.minimum(a_stop + grade, 0.0) - grade
    dp = np.zeros_like(t)
    v = np.zeros_like(t)
    a = a_rest.copy()
    more = rest > 0.0
    if np.any(more):
        dp[more], v[more], a[more] = _standing(
            a_rest[more], u[more], rest[more], tau[more], grade[more]
        )
    return np.maximum(dp_stop, 0.0) + dp, v, a


def limit(u: np.ndarray, max_brake: float | np.ndarray, max_accel: float) -> np.ndarray:
    """Requests [m/s^2] clipped to what the vehicle can do (:meth:`safeacc.core.model.Plant.limit`):
    ``max_brake`` [m/s^2] is the deceleration the brakes and the tyres deliver, per element
    min(vehicle.max_brake, road friction)."""
    return np.minimum(np.maximum(u, -max_brake), max_accel)


def measured_accel(speed: np.ndarray, actuator: np.ndarray) -> np.ndarray:
    """:attr:`safeacc.core.model.Plant.accel`: the actuator state, or 0 while standing still."""
    return np.where((speed <= 0.0) & (actuator <= 0.0), 0.0, actuator)
