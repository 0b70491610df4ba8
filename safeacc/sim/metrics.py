"""Metrics of a run: the paper's three efficiency metrics (section 2.3), safety, extras.

The paper's metrics (section 2.3, "Experimental setting and evaluation criteria"), over
the simulated interval [0, t_sim] (t_sim = the trace's duration, ``duration``):

* ``performance``  M_p = integral v_e dt / integral v_a dt  (dimensionless; higher is
  better: the ego covers as much road as the car ahead).  Since both integrals are the
  distances travelled, integral v_e dt - integral v_a dt = d(0) - d(t_sim), so
  M_p = 1 - (d(t_sim) - d(0)) / integral v_a dt: it depends only on the final gap and on
  t_sim.  NaN when the lead does not move (integral v_a dt = 0).
* ``occupancy``  M_o = (1 / t_sim) integral 1/d dt  [1/m]; higher = more road occupied =
  better.  The paper defines occupancy for collision-free runs (section 1: "in
  collision-free scenarios"), and 1/d diverges at contact, so a run whose gap reaches 0
  (a collision) has M_o = NaN (``null`` in JSON), never infinite and never an error;
  the report prints "n/a (collision)" for it.
* ``comfort``  M_c = ((1 / t_sim) integral (a - a_bar)^2 dt)^-1  [s^4/m^2], with a the
  ego acceleration (the trace's ``ego_accel``: the lagged plant's actual acceleration
  a(t) of eq. 3, not the request) and a_bar = (1 / t_sim) integral a dt; higher is more
  comfortable.  The variance itself is kept as ``accel_variance`` [m^2/s^4]; M_c is
  +inf when it is exactly 0 (``null`` in JSON; ``accel_variance`` still says 0).

Every integral is the trapezoidal rule over the trace's sample times (every control
period, plus the instant of contact when a run collides), so a trace that ends
mid-period counts its true duration.

Supplementary metrics (the definitions safeacc used before it had the paper's text):
``mean_speed`` = (1 / t_sim) integral v_e dt [m/s], ``mean_gap`` = (1 / t_sim)
integral d dt [m], ``mean_abs_jerk`` = (1 / t_sim) sum |a_{k+1} - a_k| [m/s^3] (the total
variation of the sampled acceleration), ``mean_abs_accel`` = (1 / t_sim) integral |a| dt
[m/s^2]; ``lead_distance`` = integral v_a dt [m] and ``final_gap`` = d(t_sim) [m], the
two numbers M_p is made of.

Safety metrics: collision and its time [s], the smallest gap [m], the smallest
time-to-collision d / (v_e - v_a) [s] while closing, the largest excess of the ego
speed over the trace's v_max [m/s] (``max_speed_over_vmax``) and over the paper's
v_max = sqrt(2 b d) with b = safe.emergency_brake (``max_speed_over_ideal_vmax``,
section 3.1), time shares of the Switch's modes over the commanded periods, the share
of commanded periods in which the Safe Controller's v_safe exceeds v_max, so the Switch
caps it (``vsafe_above_vmax_share``; the paper's design keeps v_safe <= v_max), the share
of periods with emergency braking while moving (holding the brake at standstill does
not count), and the number of MPC solver failures.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from safeacc.core.config import Config


class Trace(Protocol):
    """What the metrics read of a run: :class:`safeacc.sim.simulation.Trace` has it (a
    protocol, so this module does not import the simulation that imports it; its fields
    repeat the Trace's on purpose, mypy checks that they agree)."""

    config: Config
    t: np.ndarray
    gap: np.ndarray
    ego_speed: np.ndarray
    ego_accel: np.ndarray
    lead_speed: np.ndarray
    v_max: np.ndarray
    v_safe: np.ndarray
    mode: np.ndarray
    emergency: np.ndarray
    solver_ok: np.ndarray
    collided: bool
    collision_time: float | None


MODES = ("mpc", "safe", "vmax")


def integral(x: np.ndarray, t: np.ndarray) -> float:
    """Trapezoidal integral of samples ``x`` over the sample times ``t`` [s]."""
    return float(np.trapezoid(x, t)) if t.size > 1 else 0.0


def performance(trace: Trace) -> float:
    """M_p = integral v_e dt / integral v_a dt (NaN when the lead never moves)."""
    lead = integral(trace.lead_speed, trace.t)
    return integral(trace.ego_speed, trace.t) / lead if lead > 0.0 else math.nan


def occupancy(trace: Trace) -> float:
    """M_o = (1 / t_sim) integral 1/d dt [1/m]; NaN when the gap reaches 0 (a collision)."""
    duration = _duration(trace)
    if trace.collided or bool((trace.gap <= 0.0).any()) or duration <= 0.0:
        return math.nan
    return integral(1.0 / trace.gap, trace.t) / duration


def accel_variance(trace: Trace) -> float:
    """(1 / t_sim) integral (a - a_bar)^2 dt [m^2/s^4] of the ego acceleration."""
    duration = _duration(trace)
    a, t = trace.ego_accel, trace.t
    if duration <= 0.0:
        return 0.0
    mean = integral(a, t) / duration
    return integral((a - mean) ** 2, t) / duration


def comfort(trace: Trace) -> float:
    """M_c = 1 / accel_variance [s^4/m^2]; +inf for a constant acceleration."""
    var = accel_variance(trace)
    return 1.0 / var if var > 0.0 else math.inf


def _duration(trace: Trace) -> float:
    t = trace.t
    return float(t[-1] - t[0]) if t.size else 0.0


def compute(trace: Trace) -> dict[str, Any]:
    """The metrics dict of ``trace`` (see the module docstring for each key)."""
    commanded = trace.mode != ""
    n_cmd = int(commanded.sum())
    speed, gap, accel, t = trace.ego_speed, trace.gap, trace.ego_accel, trace.t
    duration = _duration(trace)

    def time_mean(x: np.ndarray) -> float:
        return integral(x, t) / duration if duration > 0.0 else float(x.mean())

    closing = speed - trace.lead_speed
    ttc = np.where(closing > 0.0, gap / np.where(closing > 0.0, closing, 1.0), np.inf)
    finite_vmax = np.isfinite(trace.v_max)
    over = (speed - trace.v_max)[finite_vmax]
    ideal = np.sqrt(2.0 * trace.config.safe.emergency_brake * np.maximum(gap, 0.0))
    share = {m: (float((trace.mode == m).sum()) / n_cmd if n_cmd else 0.0) for m in MODES}
    capped = (trace.v_safe > trace.v_max)[commanded]  # NaN (no v_safe: the MPC) is False
    return {
        "performance": performance(trace),
        "occupancy": occupancy(trace),
        "comfort": comfort(trace),
        "accel_variance": accel_variance(trace),
        "mean_speed": time_mean(speed),
        "mean_gap": time_mean(gap),
        "mean_abs_jerk": (float(np.abs(np.diff(accel)).sum()) / duration if duration > 0 else 0.0),
        "mean_abs_accel": time_mean(np.abs(accel)),
        "lead_distance": integral(trace.lead_speed, t),
        "final_gap": float(gap[-1]),
        "min_gap": float(gap.min()),
        "min_ttc": float(ttc.min()),
        "max_speed_over_vmax": float(over.max()) if over.size else math.nan,
        "max_speed_over_ideal_vmax": float((speed - ideal).max()),
        "collided": bool(trace.collided),
        "collision_time": trace.collision_time,
        "time_share": share,
        "vsafe_above_vmax_share": float(capped.mean()) if n_cmd else 0.0,
        "emergency_share": (
            float((trace.emergency & (speed > 0.0))[commanded].mean()) if n_cmd else 0.0
        ),
        "solver_failures": int((~trace.solver_ok.astype(bool)).sum()),
        "duration": duration,
    }
