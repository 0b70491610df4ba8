"""A synthetic paper grid for the claims and report tests: records in which the paper's
claims hold (every one but the two of section 3.1 that contradict sections 2.3 and 3.2).

No simulation: the metrics and 0.5 s series are written out so that each criterion of
:mod:`safeacc.paper.claims` is met with a margin; tests change one value to make one fail.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from safeacc.paper import claims
from safeacc.paper.evaluate import BRAKE_RATES

Record = dict[str, Any]
AT = tuple[float, float]
STEP = 0.5
MPC_COLLIDES = {12.0: {(9.0, 30.0): 41.0, (12.0, 30.0): 41.0}, 8.0: {(12.0, 30.0): 41.0}}


def lead_speed(a: float, period: float, t: np.ndarray) -> np.ndarray:
    """The lead speed of the sinusoid (A = a, T = period) [m/s] at the times t [s]."""
    return 12.0 + a * np.sin(2.0 * np.pi * t / period)


def _nominal_series(c: str, a: float, period: float) -> dict[str, list[Any]]:
    t = np.arange(0.0, 100.0 + STEP / 2, STEP)
    lead = lead_speed(a, period, t)
    wave = np.sin(2.0 * np.pi * t / period)
    if c == "mpc":
        delay = {10.0: 1.0, 20.0: 0.5, 30.0: 0.05}[period]
        ego, gap = lead_speed(a, period, t - delay), 20.0 + 0.5 * wave
    elif c == "safe":
        ego, gap = 12.0 + 0.4 * a * wave, 15.0 + a * period / 30.0 * wave
    else:
        bump = np.where((t >= 15.0) & (t <= 25.0), 0.5, 0.0)
        ego, gap = lead_speed(a, period, t - 0.05) + bump, 18.0 + 0.5 * wave
    falling = np.append(np.diff(lead) < 0.0, False)
    mode = np.where(falling, "safe", "mpc") if c == "hybrid" else np.full(t.size, c)
    return {
        "t": t.tolist(),
        "ego_speed": ego.tolist(),
        "lead_speed": lead.tolist(),
        "gap": gap.tolist(),
        "v_max": (ego + 5.0).tolist(),
        "mode": [str(m) for m in mode],
    }


def _braking_series(onset: float, end: float) -> dict[str, list[Any]]:
    t = np.arange(0.0, end + STEP / 2, STEP)
    ego = np.where(t < onset, 20.0, np.maximum(20.0 - 3.0 * (t - onset), 0.0))
    return {
        "t": t.tolist(),
        "ego_speed": ego.tolist(),
        "lead_speed": ego.tolist(),
        "gap": np.full(t.size, 10.0).tolist(),
        "v_max": (ego + 5.0).tolist(),
        "mode": ["mpc"] * t.size,
    }


def _nominal_metrics(c: str, a: float, period: float) -> dict[str, Any]:
    large = a >= 9.0 and period >= 20.0
    comfort = {
        "mpc": 0.5,
        "safe": 3.0 if (a, period) == (6.0, 10.0) else 0.2 if period == 30.0 or large else 0.6,
        "hybrid": 0.45,
    }
    shares = {
        "mpc": {"mpc": 1.0, "safe": 0.0, "vmax": 0.0},
        "safe": {"mpc": 0.0, "safe": 1.0, "vmax": 0.0},
        "hybrid": {"mpc": 0.6, "safe": 0.38, "vmax": 0.02},
    }
    over = 1.0 if c == "mpc" and (a, period) == (12.0, 30.0) else -1.0
    return {
        "performance": {"mpc": 0.98, "safe": 0.98 + 0.001 * a, "hybrid": 0.999}[c],
        "occupancy": {"mpc": 0.04, "safe": 0.05, "hybrid": 0.06}[c],
        "mean_gap": {"mpc": 25.0, "safe": 20.0, "hybrid": 18.0}[c],
        "comfort": comfort[c],
        "max_speed_over_vmax": over,
        "max_speed_over_ideal_vmax": over,
        "time_share": shares[c],
        "vsafe_above_vmax_share": 0.0,
        "collided": False,
        "collision_time": None,
        # the rest of the keys of safeacc.sim.metrics.compute, not used by the claims
        "accel_variance": 1.0 / comfort[c],
        "mean_speed": 12.0,
        "mean_abs_jerk": 0.5,
        "mean_abs_accel": 0.5,
        "lead_distance": 1200.0,
        "final_gap": 20.0,
        "min_gap": 5.0,
        "min_ttc": 2.0,
        "emergency_share": 0.0,
        "solver_failures": 0,
        "duration": 100.0,
    }


def _record(c: str, scenario: dict[str, Any], metrics: dict[str, Any], series: Any) -> Record:
    return {
        "study": "paper",
        "variant": "",
        "controller": c,
        "reading": "absolute",
        "scenario": scenario,
        "metrics": metrics,
        "series": series,
    }


def paper_world() -> list[Record]:
    """Synthetic records of the paper's grid in which its claims hold."""
    out: list[Record] = []
    for c in ("mpc", "safe", "hybrid"):
        for a, period in claims.NOMINAL:
            nominal = {"kind": "nominal", "amplitude": a, "period": period, "brake_rate": None,
                       "duration": 100.0}  # fmt: skip
            out.append(
                _record(c, nominal, _nominal_metrics(c, a, period), _nominal_series(c, a, period))
            )
            for rate in BRAKE_RATES:
                onset = 1.25 * period
                hit = MPC_COLLIDES.get(rate, {}).get((a, period)) if c == "mpc" else None
                metrics = _nominal_metrics(c, a, period)
                metrics.update(collided=hit is not None, collision_time=hit)
                scenario = nominal | {
                    "kind": "out_of_nominal",
                    "brake_rate": rate,
                    "brake_time": onset,
                    "duration": onset + 30.0,
                }
                end = hit if hit else onset + 30.0
                out.append(_record(c, scenario, metrics, _braking_series(onset, end)))
    return out
