"""The baselines users drive today, alone and guarded by the Switch (issue 10, item 4).

:mod:`safeacc.control.baselines` provides a constant-time-headway ACC (``cth``), the
Intelligent Driver Model (``idm``) and an RSS-limited follower (``rss``), and each
wrapped as the Hybrid Controller's advanced controller (``simplex-cth``, ...: the
Simplex role the paper gives the MPC, section 3.1).  This study runs all six on the
paper's grid (9 nominal and 27 sudden-brake scenarios, section 2.3) with the evaluated
configuration, to show which collide alone and that none collides wrapped, and what the
Switch costs them in the paper's metrics.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from safeacc.core.config import Config
from safeacc.paper.evaluate import BRAKE_RATES, Run, paper_grid

STUDY = "baselines"
ALONE = ("cth", "idm", "rss")
WRAPPED = tuple(f"simplex-{name}" for name in ALONE)
CONTROLLERS = ALONE + WRAPPED


def build_jobs(config: Config) -> list[Run]:
    """Every baseline, alone and wrapped, on the paper's grid."""
    return [Run(c, s, config, study=STUDY) for c in CONTROLLERS for s in paper_grid()]


def _mean(rows: Sequence[dict[str, Any]], key: str) -> str:
    vals = [r[key] for r in rows if r[key] is not None and not math.isinf(r[key])]
    return f"{float(np.mean(vals)):.4g}" if vals else "n/a"


def lines(records: Sequence[dict[str, Any]]) -> list[str]:
    """The study's table for ``report.md`` ([] when the records hold none of it)."""
    mine = [r for r in records if r.get("study") == STUDY]
    if not mine:
        return []
    out = [
        "The baselines of `safeacc.control.baselines` (parameters and sources in its",
        "docstrings) on the paper's grid, alone and as the Switch's advanced controller",
        "(`simplex-*`: the Hybrid Controller with the baseline in the MPC's place). Collisions",
        "out of 9 per braking rate; the paper's metrics are nominal means.",
        "",
        "| controller | nominal | 4 m/s^2 | 8 m/s^2 | 12 m/s^2 | M_p | M_o [1/m] | M_c [s^4/m^2] "
        "| min gap [m] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in CONTROLLERS:
        rows = [r for r in mine if r["controller"] == c]
        if not rows:
            continue
        nominal = [r["metrics"] for r in rows if r["scenario"]["kind"] == "nominal"]
        cells = [f"{sum(m['collided'] for m in nominal)}/{len(nominal)}"]
        for rate in BRAKE_RATES:
            hit = [r for r in rows if r["scenario"]["brake_rate"] == rate]
            cells.append(f"{sum(r['metrics']['collided'] for r in hit)}/{len(hit)}")
        gap = min(r["metrics"]["min_gap"] for r in rows)
        out.append(
            f"| {c} | " + " | ".join(cells) + f" | {_mean(nominal, 'performance')} | "
            f"{_mean(nominal, 'occupancy')} | {_mean(nominal, 'comfort')} | {gap:.2f} |"
        )
    return out
