"""The comfort figures of a run, against the ACC limits (issue 14).

From a :class:`safeacc.sim.simulation.Trace` (the plant's actual acceleration, sampled
every period): the largest deceleration and the largest 2-s average deceleration
[m/s^2] (ISO 15622 averages the automatic deceleration over 2 s), RMS and peak jerk
[m/s^3] (backward differences of the acceleration over one period) and the share of
periods above the jerk limit at their speed (``acc.jerk_*``), the Switch's mode
changes per minute, the share of periods in each mode, the EMERGENCY periods while
moving (holding the brake at a standstill does not count) and the requests below the
comfort deceleration at the speed of the period (:meth:`safeacc.core.acc_config.ACCConfig.comfort`:
-3.5 m/s^2 above 20 m/s).
"""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from safeacc.sim.simulation import Trace

AVERAGE_WINDOW = 2.0
"""[s]: ISO 15622's averaging window of the deceleration."""


def figures(trace: Trace, start: float = 0.0) -> dict[str, Any]:
    """The comfort figures of ``trace`` from time ``start`` [s] on (module docstring)."""
    period = trace.config.control.period
    keep = trace.t >= start - 1e-9
    a = trace.ego_accel[keep]
    commanded = keep & (trace.mode != "")
    modes = trace.mode[commanded]
    requests = trace.accel_request[commanded]
    speeds = trace.ego_speed[commanded]
    acc = trace.config.acc
    limit = np.array([-acc.comfort(float(v))[1] for v in speeds])
    jerk = np.diff(a) / period
    v = trace.ego_speed[keep]
    jerk_limit = np.array([trace.config.acc.comfort(float(x))[2] for x in v[1:]])
    window = max(round(AVERAGE_WINDOW / period), 1)
    mean2 = np.convolve(a, np.ones(window) / window, mode="valid") if a.size >= window else a
    minutes = modes.size * period / 60.0
    changes = int((modes[1:] != modes[:-1]).sum()) if modes.size else 0
    count = Counter(str(m) for m in modes)
    return {
        "max_decel": float(max(-a.min(), 0.0)) if a.size else 0.0,
        "max_decel_2s": float(max(-mean2.min(), 0.0)) if mean2.size else 0.0,
        "max_accel": float(max(a.max(), 0.0)) if a.size else 0.0,
        "rms_jerk": float(np.sqrt((jerk**2).mean())) if jerk.size else 0.0,
        "peak_jerk": float(np.abs(jerk).max()) if jerk.size else 0.0,
        "jerk_over_limit_share": float((np.abs(jerk) > jerk_limit).mean()) if jerk.size else 0.0,
        "mode_changes": changes,
        "mode_changes_per_min": changes / minutes if minutes > 0 else 0.0,
        "mode_share": {m: n / modes.size for m, n in sorted(count.items())},
        "periods": int(modes.size),
        "emergency_periods": int((trace.emergency[commanded] & (speeds > 0.0)).sum()),
        "requests_below": int((requests < limit - 1e-9).sum()),
        "collided": bool(trace.collided),
        "min_gap": float(trace.gap.min()),
    }
