"""The vehicle: third-order model with actuator lag (paper section 2.1, eq. 3-5).

State x = [p, v, a]: position [m], speed [m/s], acceleration [m/s^2]; input u, the
requested acceleration [m/s^2].  The actuator answers with a first-order lag::

    p' = v,    v' = a,    a' = (u - a) / tau                                  (eq. 3)

held constant over a control period Delta (zero-order hold), this gives the exact
discretisation x_{k+1} = A_d x_k + B_d u_k (eq. 4-5) with E = exp(-Delta / tau)::

    A_d = [[1, Delta, tau (Delta - tau (1 - E))],      B_d = [Delta^2/2 - tau (Delta - tau (1 - E)),
           [0, 1,     tau (1 - E)            ],             Delta - tau (1 - E),
           [0, 0,     E                      ]]             1 - E]

:class:`Plant` is the simulated car: the same lag model, solved exactly in continuous
time, with what a linear model lacks: a car does not reverse when it brakes, the road's
grade adds to its acceleration, and its tyres deliver a limited deceleration.  The
speed obeys v' = a + g_r, with g_r the grade's part of the acceleration [m/s^2] (positive
downhill); when the speed reaches 0 while a + g_r < 0 the car stands still (v = 0, v' =
0) and the actuator state keeps following its lag; it drives off again when a + g_r
becomes positive.  The stop and start instants are located exactly (a scalar root of
the closed form), so the plant has no discretisation error.  The lag tau and g_r are
constant over one call of :func:`advance`; the simulator changes them between pieces of
constant input (a lag that depends on the direction the actuator moves, or that
switches every period: :mod:`safeacc.sim.world`).  With g_r = 0 every formula is the
flat road's, bit for bit.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

STANDSTILL = 1e-12
"""[m/s]: speeds at or below this after a step are standstill (rounding residue)."""
LAZY_IMPORTS = ("scipy.optimize",)
"""Modules :func:`advance` imports on its first stop (the root finder), not at import:
``safeacc prove`` never stops a car and would pay 0.8 s for scipy.  A real-time caller
loads them first with :func:`preload`."""


def preload() -> None:
    """Import :data:`LAZY_IMPORTS` now.  For a plant paced by the wall clock (bus-sim in
    real time): loaded at the first stop instead, scipy stalled the plant, and every
    sensor frame with it, for about 8 s in the emulated vcan guest."""
    for name in LAZY_IMPORTS:
        importlib.import_module(name)


@dataclass(frozen=True)
class Discretisation:
    """Exact zero-order-hold discretisation of eq. 3 over ``period`` seconds."""

    tau: float
    """Actuator lag [s]."""
    period: float
    """Delta [s]."""
    A: np.ndarray
    """A_d, 3x3."""
    B: np.ndarray
    """B_d, length 3."""

    @property
    def decay(self) -> float:
        """E = exp(-Delta / tau): the fraction of the acceleration error left after Delta."""
        return float(self.A[2, 2])


def discretise(tau: float, period: float) -> Discretisation:
    """A_d and B_d of eq. 4-5 in closed form (``tau`` and ``period`` in seconds).

    numpy is imported here, its only use in this module: the ACC layer and its proofs use
    :func:`speed_gain` and :func:`lag_motion` and load no numpy."""
    import numpy as np

    if not (tau > 0.0 and period > 0.0):
        raise ValueError(f"tau and period must be positive, got tau={tau}, period={period}")
    one_minus_e = -math.expm1(-period / tau)  # 1 - E, accurate for small period / tau
    e = 1.0 - one_minus_e
    gain = speed_gain(tau, period)
    k = tau * gain
    a = np.array(
        [[1.0, period, k], [0.0, 1.0, tau * one_minus_e], [0.0, 0.0, e]],
    )
    b = np.array([period * period / 2.0 - k, gain, one_minus_e])
    return Discretisation(tau=tau, period=period, A=a, B=b)


def speed_gain(tau: float, period: float) -> float:
    """B_d[1] of eq. 5, Delta - tau (1 - E): the speed [m/s] one period adds per m/s^2 of
    the input held over it."""
    return period - tau * -math.expm1(-period / tau)


def lag_motion(
    v0: float, a0: float, u: float, t: float, tau: float, grade: float = 0.0
) -> tuple[float, float, float]:
    """Closed-form solution of eq. 3 after ``t`` seconds with constant ``u``, the grade
    adding ``grade`` [m/s^2] to the acceleration.

    Returns (distance travelled [m], speed [m/s], actuator acceleration [m/s^2]), ignoring
    the standstill (the linear model would reverse).
    """
    one_minus_e = -math.expm1(-t / tau)
    da = a0 - u
    v = v0 + u * t + da * tau * one_minus_e
    dp = v0 * t + 0.5 * u * t * t + da * tau * (t - tau * one_minus_e)
    if grade:
        v += grade * t
        dp += 0.5 * grade * t * t
    return dp, v, u + da * (1.0 - one_minus_e)


def _zero_crossing(tau: float, a0: float, u: float, grade: float = 0.0) -> float:
    """Time [s] at which a + ``grade`` crosses 0 as the lagged acceleration goes a0 -> u
    (a0 + grade and u + grade of opposite sign)."""
    return tau * math.log((u - a0) / (u + grade))


def advance(
    v0: float, a0: float, u: float, t: float, tau: float, grade: float = 0.0
) -> tuple[float, float, float]:
    """Exact motion of the plant over ``t`` seconds with constant input ``u`` and the
    grade's part ``grade`` [m/s^2] of the acceleration (module docstring).

    Like :func:`lag_motion`, but the car stands still instead of reversing: while v = 0
    and a + grade <= 0 it does not move.  Returns (distance [m] >= 0, speed [m/s] >= 0,
    actuator acceleration state [m/s^2]).
    """
    if t <= 0.0:
        return 0.0, v0, a0
    g = grade
    if v0 <= 0.0 and a0 + g <= 0.0:
        # Standing still: the actuator state follows its lag; the car starts when a + g
        # turns positive, which needs u + g > 0.
        a_end = u + (a0 - u) * math.exp(-t / tau)
        if u + g <= 0.0 or a_end + g <= 0.0:
            return 0.0, 0.0, a_end
        t_start = _zero_crossing(tau, a0, u, g) if a0 + g < 0.0 else 0.0
        a_start = u + (a0 - u) * math.exp(-t_start / tau) if g else 0.0
        dp, v, a = lag_motion(0.0, a_start, u, t - t_start, tau, g)
        return dp, max(v, 0.0), a
    # Moving.  v' = a(t) + g is monotone in t, so v falls on at most one interval
    # [t_lo, t_hi] (where a + g < 0); the car stops if v reaches 0 there.
    if a0 + g >= 0.0 and u + g >= 0.0:
        falling = None
    elif a0 + g < 0.0 and u + g <= 0.0:
        falling = (0.0, t)
    elif a0 + g < 0.0:  # u + g > 0: decelerating until a + g crosses 0
        falling = (0.0, min(t, _zero_crossing(tau, a0, u, g)))
    else:  # a0 + g >= 0 > u + g: accelerating until a + g crosses 0, then decelerating
        t_lo = _zero_crossing(tau, a0, u, g) if a0 + g > 0.0 else 0.0
        falling = (t_lo, t) if t_lo < t else None
    if falling is not None:
        t_lo, t_hi = falling
        if lag_motion(v0, a0, u, t_hi, tau, g)[1] < 0.0:
            from scipy.optimize import brentq  # lazy (LAZY_IMPORTS): scipy costs prove 0.8 s

            t_stop = brentq(
                lambda s: lag_motion(v0, a0, u, s, tau, g)[1],
                t_lo,
                t_hi,
                xtol=1e-12,
                rtol=1e-12,
            )
            dp_stop, _, a_stop = lag_motion(v0, a0, u, t_stop, tau, g)
            rest = advance(0.0, min(a_stop + g, 0.0) - g, u, t - t_stop, tau, g)
            dp_rest, v_rest, a_rest = rest
            return max(dp_stop, 0.0) + dp_rest, v_rest, a_rest
    dp, v, a = lag_motion(v0, a0, u, t, tau, g)
    # A speed within rounding of 0 is standstill: a residual 1e-17 m/s would count as
    # moving with a braking actuator, and the next period would push forward again.
    return max(dp, 0.0), (v if v > STANDSTILL else 0.0), a


@dataclass
class Plant:
    """The simulated ego vehicle: eq. 3 with standstill, input limited to the vehicle.

    ``step(u, dt)`` applies the requested acceleration ``u`` [m/s^2], clipped to
    [-min(max_brake, friction), max_accel], for ``dt`` seconds (zero-order hold), with
    the lag ``tau`` and the grade's part ``grade`` of the acceleration as they are set
    (the simulator may change them between pieces).
    """

    tau: float
    """Actuator lag [s] of the next piece."""
    max_accel: float
    """[m/s^2]."""
    max_brake: float
    """[m/s^2], positive: the most the brake system is asked for."""
    position: float = 0.0
    """[m]."""
    speed: float = 0.0
    """[m/s], never negative."""
    actuator: float = 0.0
    """Actuator acceleration state a [m/s^2] of eq. 3."""
    grade: float = 0.0
    """[m/s^2]: what the road's grade adds to the acceleration (g times the downhill
    slope; negative uphill)."""
    friction: float | None = None
    """[m/s^2], positive: the largest deceleration the tyres and the road deliver (None:
    as much as the brakes)."""

    @property
    def accel(self) -> float:
        """Measured acceleration [m/s^2]: the actuator state, or 0 while standing still."""
        if self.speed <= 0.0 and self.actuator <= 0.0:
            return 0.0
        return self.actuator

    def limit(self, u: float) -> float:
        """``u`` clipped to what the vehicle and the road deliver [m/s^2]."""
        brake = self.max_brake if self.friction is None else min(self.max_brake, self.friction)
        return min(max(u, -brake), self.max_accel)

    def preview(self, u: float, dt: float) -> tuple[float, float, float]:
        """(position [m], speed [m/s], actuator state [m/s^2]) after ``dt`` s; no change."""
        dp, v, a = advance(self.speed, self.actuator, self.limit(u), dt, self.tau, self.grade)
        return self.position + dp, v, a

    def step(self, u: float, dt: float) -> None:
        """Advance ``dt`` seconds with requested acceleration ``u`` held constant."""
        self.position, self.speed, self.actuator = self.preview(u, dt)
