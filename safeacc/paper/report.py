"""``report.md``: the paper's tables and figures, its claims per reading, and the studies.

Works on metrics records (dicts with study, variant, controller, reading, scenario,
metrics and, for the paper's grid, a series), so it can be re-rendered from a saved
``records.json``.  Every number comes from the records or the configuration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from safeacc.core.config import Config
from safeacc.paper import baseline_study, claims, robustness, sensitivity
from safeacc.paper.evaluate import AMPLITUDES, BRAKE_RATES, CONTROLLER_NAMES, PAPER, PERIODS
from safeacc.paper.plots import FIGURES, NAMES, PaperFigure
from safeacc.sim.scenarios import BASE_SPEED, INITIAL_GAP

Record = dict[str, Any]

READING_TITLES = {
    "absolute": "(c) ego-speed levels, absolute bounds",
    "closing": "(a) closing-speed levels",
    "relative": "(b) ego-speed levels, bounds on closing speed",
}
METRICS = (
    ("performance", "performance M_p", 4),
    ("occupancy", "occupancy M_o [1/m]", 4),
    ("comfort", "comfort M_c [s^4/m^2]", 3),
)
"""(key, row label, significant digits) of the paper's three metrics; higher is better."""
PAPER_COLLISIONS = {"mpc": sensitivity.PAPER_COUNTS, "safe": {}, "hybrid": {}}
"""The paper's collision counts per controller and rate (Safe and Hybrid: none)."""


@dataclass(frozen=True)
class StudyFigure:
    """A figure of the sensitivity or robustness study: file and caption."""

    file: str
    caption: str


def _g(x: float | None, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    if isinstance(x, float) and math.isinf(x):
        return "inf"
    return f"{x:.{digits}g}"


def _paper_grid(records: Sequence[Record], reading: str) -> list[Record]:
    return [
        r
        for r in records
        if r.get("study", PAPER) == PAPER
        and r["scenario"]["kind"] != "profile"
        and (r["controller"] == "mpc" or r["reading"] == reading)
    ]


def _find(
    records: Sequence[Record], controller: str, a: float, t: float, rate: float | None = None
) -> Record | None:
    kind = "nominal" if rate is None else "out_of_nominal"
    for r in records:
        s = r["scenario"]
        if (
            r["controller"] == controller
            and s["kind"] == kind
            and s["amplitude"] == a
            and s["period"] == t
            and s.get("brake_rate") == rate
        ):
            return r
    return None


def _value(records: Sequence[Record], controller: str, a: float, t: float, key: str) -> float:
    r = _find(records, controller, a, t)
    if r is None:
        return math.nan
    value = r["metrics"][key]
    return math.nan if value is None else float(value)


def _cell(records: Sequence[Record], controller: str, a: float, t: float, key: str) -> str:
    r = _find(records, controller, a, t)
    if r is not None and key == "occupancy" and r["metrics"]["collided"]:
        return "n/a (collision)"
    return _g(_value(records, controller, a, t, key))


def metrics_table(records: Sequence[Record], controllers: Sequence[str]) -> list[str]:
    """The paper's efficiency table: performance (top), occupancy (middle), comfort
    (bottom); rows A, columns T x controller; the best of each (A, T) in bold."""
    head = " | ".join(f"T = {t:g} s {NAMES[c]}" for t in PERIODS for c in controllers)
    lines = [
        f"| part | A [m/s] | {head} |",
        "|---|---|" + "---|" * (len(PERIODS) * len(controllers)),
    ]
    for key, label, digits in METRICS:
        for a in AMPLITUDES:
            cells = []
            for t in PERIODS:
                values = {c: _value(records, c, a, t, key) for c in controllers}
                finite = [v for v in values.values() if not math.isnan(v)]
                best = max(finite) if finite else math.nan
                for c in controllers:
                    text = (
                        _cell(records, c, a, t, key)
                        if key == "occupancy"
                        else _g(values[c], digits)
                    )
                    cells.append(f"**{text}**" if values[c] == best and len(finite) > 1 else text)
            lines.append(f"| {label} | {a:g} | " + " | ".join(cells) + " |")
    return lines


def time_percentage_table(records: Sequence[Record]) -> list[str]:
    """The paper's time-percentage table: the Hybrid's share of MPC, Safe and v_max."""
    modes = (("mpc", "MPC"), ("safe", "Safe (v_safe)"), ("vmax", "v_max"))
    head = " | ".join(f"T = {t:g} s {m}" for t in PERIODS for _, m in modes)
    lines = [f"| A [m/s] | {head} |", "|---|" + "---|" * (len(PERIODS) * len(modes))]
    means: dict[str, list[float]] = {m: [] for m, _ in modes}
    for a in AMPLITUDES:
        cells = []
        for t in PERIODS:
            r = _find(records, "hybrid", a, t)
            for m, _ in modes:
                share = r["metrics"]["time_share"][m] if r else math.nan
                means[m].append(share)
                cells.append(f"{share:.1%}")
        lines.append(f"| {a:g} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Mean over the 9 nominal scenarios: "
        + ", ".join(f"{label} {np.mean(means[m]):.1%}" for m, label in modes)
        + ".",
    ]
    return lines


def _collision_list(records: Sequence[Record], controller: str, rate: float) -> list[Record]:
    return [
        r
        for a in AMPLITUDES
        for t in PERIODS
        if (r := _find(records, controller, a, t, rate)) is not None and r["metrics"]["collided"]
    ]


def _at(r: Record) -> str:
    s = r["scenario"]
    return f"A={s['amplitude']:g} T={s['period']:g}"


def collisions_table(records: Sequence[Record]) -> list[str]:
    """Collisions per lead braking rate and controller, with the paper's counts and which
    (A, T) collide, at what time."""
    lines = [
        "| brake rate [m/s^2] | "
        + " | ".join(f"{NAMES[c]} (paper)" for c in CONTROLLER_NAMES)
        + " | which collide (collision time) |",
        "|---|" + "---|" * len(CONTROLLER_NAMES) + "---|",
    ]
    for rate in BRAKE_RATES:
        hits = {c: _collision_list(records, c, rate) for c in CONTROLLER_NAMES}
        cells = [f"{len(hits[c])}/9 ({PAPER_COLLISIONS[c].get(rate, 0)}/9)" for c in hits]
        which = "; ".join(
            f"{NAMES[c]}: "
            + ", ".join(f"{_at(r)} ({r['metrics']['collision_time']:.1f} s)" for r in rs)
            for c, rs in hits.items()
            if rs
        )
        lines.append(f"| {rate:g} | " + " | ".join(cells) + f" | {which or '-'} |")
    nominal = {
        c: sum(
            bool(r and r["metrics"]["collided"])
            for a in AMPLITUDES
            for t in PERIODS
            for r in [_find(records, c, a, t)]
        )
        for c in CONTROLLER_NAMES
    }
    lines += [
        "",
        "Nominal scenarios: "
        + ", ".join(f"{NAMES[c]} {n}/9" for c, n in nominal.items())
        + " collide.",
    ]
    return lines


def emergency_table(records: Sequence[Record]) -> list[str]:
    """Share of control periods in which the emergency rule fired, for the Safe and the
    Hybrid Controller in each scenario (issue 9, item 6), beside the lead's peak
    deceleration [m/s^2]: A 2 pi / T of the sinusoid, or the braking rate once it brakes.
    It must be 0 wherever the lead stays within the nominal rate (3 m/s^2 here)."""
    cases: list[tuple[str, float | None]] = [("nominal", None)] + [
        (f"{rate:g} m/s^2", rate) for rate in BRAKE_RATES
    ]
    head = " | ".join(f"{label} {NAMES[c]}" for label, _ in cases for c in ("safe", "hybrid"))
    lines = [
        f"| A [m/s] | T [s] | lead's peak deceleration [m/s^2] | {head} |",
        "|---|---|---|" + "---|" * (2 * len(cases)),
    ]
    for a in AMPLITUDES:
        for t in PERIODS:
            cells = []
            for _, rate in cases:
                for c in ("safe", "hybrid"):
                    r = _find(records, c, a, t, rate)
                    cells.append("-" if r is None else f"{r['metrics']['emergency_share']:.1%}")
            lines.append(
                f"| {a:g} | {t:g} | {a * 2 * math.pi / t:.2f} | " + " | ".join(cells) + " |"
            )
    return lines


def supplementary_table(records: Sequence[Record]) -> list[str]:
    """The old definitions (mean speed, mean gap, mean |jerk|) and what M_p is made of."""
    keys = (
        ("mean_speed", "mean speed [m/s]"),
        ("mean_gap", "mean gap [m]"),
        ("mean_abs_jerk", "mean abs jerk [m/s^3]"),
        ("final_gap", "d(t_sim) [m]"),
        ("lead_distance", "integral v_a dt [m]"),
    )
    head = " | ".join(f"{label} {NAMES[c]}" for _, label in keys[:4] for c in CONTROLLER_NAMES)
    lines = [
        f"| A [m/s] | T [s] | {head} | {keys[4][1]} |",
        "|---|---|" + "---|" * (4 * len(CONTROLLER_NAMES) + 1),
    ]
    for a in AMPLITUDES:
        for t in PERIODS:
            cells = [_g(_value(records, c, a, t, k)) for k, _ in keys[:4] for c in CONTROLLER_NAMES]
            cells.append(_g(_value(records, "mpc", a, t, "lead_distance")))
            lines.append(f"| {a:g} | {t:g} | " + " | ".join(cells) + " |")
    return lines


def margins_table(records: Sequence[Record]) -> list[str]:
    lines = [
        "| controller | collisions | min gap [m] | min TTC [s] | max(v - v_max) [m/s] | "
        "max(v - sqrt(2 b d)) [m/s] | v_safe > v_max (nominal mean) | MPC solver failures |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in CONTROLLER_NAMES:
        m = [r["metrics"] for r in records if r["controller"] == c]
        if not m:
            continue
        nominal = [
            r["metrics"]["vsafe_above_vmax_share"]
            for r in records
            if r["controller"] == c and r["scenario"]["kind"] == "nominal"
        ]
        capped = "n/a (no v_safe)" if c == "mpc" else f"{np.mean(nominal):.1%}"
        lines.append(
            f"| {NAMES[c]} | {sum(x['collided'] for x in m)}/{len(m)} | "
            f"{min(x['min_gap'] for x in m):.2f} | {min(x['min_ttc'] for x in m):.2f} | "
            f"{max(x['max_speed_over_vmax'] for x in m):.2f} | "
            f"{max(x['max_speed_over_ideal_vmax'] for x in m):.2f} | "
            f"{capped} | {sum(x['solver_failures'] for x in m)} |"
        )
    return lines


def settings_table(config: Config, records: Sequence[Record]) -> list[str]:
    """The settings used: the paper's where it states them, ours where it is silent."""
    v, c, s, m = config.vehicle, config.control, config.safe, config.mpc
    durations = {
        kind: sorted({r["scenario"]["duration"] for r in records if r["scenario"]["kind"] == kind})
        for kind in ("nominal", "out_of_nominal")
    }
    onsets = sorted(
        {
            r["scenario"]["brake_time"] / r["scenario"]["period"]
            for r in records
            if r["scenario"]["kind"] == "out_of_nominal" and "brake_time" in r["scenario"]
        }
    )
    lvl = ", ".join(f"{x:g}" for x in s.levels)
    rows = [
        ("speed levels [m/s]", "safe.levels", lvl, "{0, 4, ..., 32} (2.3)"),
        ("nominal accel / brake [m/s^2]", "safe.nominal_accel / nominal_brake",
         f"{s.nominal_accel:g} / {s.nominal_brake:g}", "3 / 3 (2.3)"),
        ("out-of-nominal braking b [m/s^2]", "safe.emergency_brake", f"{s.emergency_brake:g}",
         "12 (2.3)"),
        ("reading of Control(d, v_e - v_a)", "safe.reading", s.reading,
         "\"based on the relative speed\" (2.2, 2.3); how is not said"),
        ("v_max model", "safe.vmax_model", s.vmax_model,
         "sqrt(2 b d) (3.1), for an instant response"),
        ("MPC horizon [steps]", "mpc.horizon", f"{m.horizon}", "10 (2.3)"),
        ("d_c [m]", "mpc.gap_target", f"{m.gap_target:g}", "20 (2.3)"),
        ("Q", "mpc.weights", "diag(" + ", ".join(f"{w:g}" for w in m.weights) + ")",
         "diag(50, 400, 1) (2.3)"),
        ("r", "mpc.input_weight", f"{m.input_weight:g}", "1 (2.3)"),
        ("tau [s]", "vehicle.actuator_lag", f"{v.actuator_lag:g}", "0.3 (2.3)"),
        ("u_min / u_max [m/s^2]", "mpc.min_accel / max_accel",
         f"{m.min_accel:g} / {m.max_accel:g}", "not given (eq. 9)"),
        ("v_min / v_max of the MPC [m/s]", "mpc.min_speed / max_speed",
         f"{m.min_speed:g} / {m.max_speed:g}", "not given (eq. 9)"),
        ("vehicle accel / brake limits [m/s^2]", "vehicle.max_accel / max_brake",
         f"{v.max_accel:g} / {v.max_brake:g}", "not given (CARLA's car)"),
        ("control period [s]", "control.period", f"{c.period:g}", "not given"),
        ("speed-tracking gain [1/s]", "control.tracking_gain", f"{c.tracking_gain:g}",
         "not given"),
        ("lead base speed v_a,0 [m/s]", "scenarios.BASE_SPEED", f"{BASE_SPEED:g}", "12 (2.3)"),
        ("initial gap [m], ego speed", "scenarios.INITIAL_GAP", f"{INITIAL_GAP:g}, at rest",
         "10, at rest (2.3)"),
        ("t_sim nominal [s]", "scenarios.sinusoid(duration)",
         ", ".join(f"{d:g}" for d in durations["nominal"]), "not given"),
        ("braking onset [T]", "sudden_brake(brake_time)", ", ".join(f"{x:g}" for x in onsets),
         "not given (ego \"does not know when\")"),
        ("t_sim out of nominal [s]", "brake_time + 30 s",
         ", ".join(f"{d:g}" for d in durations["out_of_nominal"]), "not given"),
        ("[uncertainty]", "uncertainty.*", _uncertainty(config), "none (an idealisation)"),
    ]  # fmt: skip
    out = ["| setting | key | used here | paper |", "|---|---|---|---|"]
    out += [f"| {a} | `{b}` | {x} | {p} |" for a, b, x, p in rows]
    return out


def _uncertainty(config: Config) -> str:
    u = config.uncertainty
    return (
        f"latency {u.latency:g} s, errors gap {u.gap_error:g} m, ego speed "
        f"{u.ego_speed_error:g} m/s, ego accel {u.ego_accel_error:g} m/s^2, lead speed "
        f"{u.lead_speed_error:g} m/s; lag [{u.actuator_lag_min:g}, {u.actuator_lag_max:g}] s"
    )


def figure_lines(figures: Sequence[PaperFigure]) -> list[str]:
    lines: list[str] = []
    for f in figures:
        lines += [
            f"**Figure `{f.label}`: {f.title}** (the paper's Fig. `{f.label}`). Paper's "
            f"caption: \u201c{f.caption}\u201d",
            "",
            f"![{f.label}]({f.file})",
            "",
        ]
    return lines


def claims_lines(
    records: Sequence[Record], config: Config, found: dict[str, list[claims.Outcome]]
) -> list[str]:
    """The claims table per reading (``found``: :func:`safeacc.paper.claims.evaluate`)."""
    table = {k: found[k] for k in sorted(found, key=lambda k: READING_TITLES[k])}
    if not table:
        return ["No Hybrid runs on the paper's grid: no claims checked."]
    best, tied = claims.best_reading(records, table)
    n = len(claims.CLAIMS)
    lines = [
        "Each qualitative statement of sections 2.3, 3.2 and Annex A (and the few of sections 1 "
        "and 3.1 that the experiments test) with the criterion it is tested by "
        "(`safeacc.paper.claims`, whose docstring states the conventions: an unqualified statement "
        f'must hold in all 9 nominal scenarios, "in most cases" in {claims.MOST}, "much" is '
        "a factor 2, the steady state is the second half of the run). The MPC does not depend "
        "on the reading, so the claims about it alone are the same in every column.",
        "",
        "| claim | section | " + " | ".join(READING_TITLES[k] for k in table) + " |",
        "|---|---|" + "---|" * len(table),
    ]
    for i, c in enumerate(claims.CLAIMS):
        lines.append(
            f"| `{c.key}` | {c.section} | " + " | ".join(table[k][i].verdict for k in table) + " |"
        )
    lines.append(
        "| **claims held** | | "
        + " | ".join(f"**{claims.held(table[k])}/{n}**" for k in table)
        + " |"
    )
    dependent = [i for i, c in enumerate(claims.CLAIMS) if set(c.controllers) - {"mpc"}]
    lines.append(
        "| of which about Safe or Hybrid | | "
        + " | ".join(
            f"{sum(table[k][i].holds is True for i in dependent)}/{len(dependent)}" for k in table
        )
        + " |"
    )
    lines += [
        "",
        "What the readings do to the Hybrid's policy mix (nominal means): under a reading whose "
        'v_safe usually exceeds v_max, the Switch caps it and the "Safe Controller" drives at '
        "v_max, the out-of-nominal policy, most of the time.",
        "",
        *readings_glance(records, list(table)),
    ]
    tie = ""
    if tied:
        shares = ", ".join(
            f"{READING_TITLES[k][:3]} {claims.mpc_share(records, k):.1%}" for k in [best, *tied]
        )
        tie = (
            f" Tied on claims held with {', '.join(READING_TITLES[k] for k in tied)}; the tie goes"
            " to the reading whose Hybrid spends most nominal time on MPC "
            f"({shares}), the paper's time-percentage finding."
        )
    default = config.safe.reading
    lines += [
        "",
        f"Most claims held: **{READING_TITLES[best]}**"
        + (
            " (the configured reading)."
            if best == default
            else f"; configured: {READING_TITLES[default]}."
        )
        + tie,
        "",
        "### The claims in detail",
        "",
    ]
    for i, c in enumerate(claims.CLAIMS):
        lines += [
            f"**`{c.key}`** (section {c.section}). \u201c{c.quote}\u201d",
            "",
            f"*Criterion:* {c.criterion}.",
            "",
        ]
        lines += [
            f"- {READING_TITLES[k]}: **{table[k][i].verdict}**: {table[k][i].evidence}"
            for k in table
        ]
        lines.append("")
    return lines


def readings_glance(records: Sequence[Record], readings: Sequence[str]) -> list[str]:
    """Per reading: the Hybrid's nominal mode shares and how often v_safe exceeds v_max."""
    lines = [
        "| reading | Hybrid nominal MPC / Safe / v_max share | Safe Controller: v_safe > v_max "
        "(capped) | Hybrid: v_safe > v_max |",
        "|---|---|---|---|",
    ]
    for k in readings:
        data = claims.reading_data(records, k).records
        nom = [r for r in data if r["scenario"]["kind"] == "nominal"]

        def mean(c: str, get: Any, rows: list[Record] = nom) -> float:
            vals = [get(r["metrics"]) for r in rows if r["controller"] == c]
            return float(np.mean(vals)) if vals else math.nan

        shares = " / ".join(
            f"{mean('hybrid', lambda m, x=x: m['time_share'][x]):.1%}"
            for x in ("mpc", "safe", "vmax")
        )
        lines.append(
            f"| {READING_TITLES[k]} | {shares} | "
            f"{mean('safe', lambda m: m['vsafe_above_vmax_share']):.1%} | "
            f"{mean('hybrid', lambda m: m['vsafe_above_vmax_share']):.1%} |"
        )
    return lines


def sensitivity_lines(records: Sequence[Record], config: Config) -> list[str]:
    rows = sensitivity.summarise(config, records)
    if not rows:
        return []
    paper = sensitivity.PAPER_COUNTS

    def counts(row: sensitivity.Row) -> str:
        return " / ".join(f"{row.counts[r]}" for r in BRAKE_RATES)

    def where(row: sensitivity.Row, rate: float) -> str:
        return ", ".join(f"A{a:g}T{t:g} ({x:.1f} s)" for a, t, x in row.collisions[rate]) or "-"

    lines = [
        "The paper: MPC collisions in "
        + ", ".join(f"{paper[r]}/9 at {r:g} m/s^2" for r in BRAKE_RATES)
        + f". Ours at the configuration: {counts(rows[0])} at "
        + " / ".join(f"{r:g}" for r in BRAKE_RATES)
        + " m/s^2. Each assumption the paper does not state, varied alone for the MPC on the 27",
        "out-of-nominal scenarios (`safeacc.paper.sensitivity`, its docstring says how each is built):",
        "",
        "| parameter | value | collisions at "
        + " / ".join(f"{r:g}" for r in BRAKE_RATES)
        + " m/s^2 | paper's counts | collide at 12 m/s^2 (time) | collide at 8 m/s^2 |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        if row.variant.parameter == "u_min x lag":
            continue
        lines.append(
            f"| {row.variant.parameter} | {row.variant.value or 'as configured'} | {counts(row)} | "
            f"{'**yes**' if row.matches_paper else 'no'} | {where(row, 12.0)} | {where(row, 8.0)} |"
        )
    grid = {
        (r.variant.config.mpc.min_accel, r.variant.config.vehicle.actuator_lag): r
        for r in rows
        if r.variant.parameter == "u_min x lag"
    }
    if grid:
        lags = sorted({k[1] for k in grid})
        umins = sorted({k[0] for k in grid}, reverse=True)
        lines += [
            "",
            "u_min and the lag together (collisions at "
            + " / ".join(f"{r:g}" for r in BRAKE_RATES)
            + " m/s^2; bold: the paper's counts):",
            "",
            "| u_min [m/s^2] \\ tau [s] | " + " | ".join(f"{x:g}" for x in lags) + " |",
            "|---|" + "---|" * len(lags),
        ]
        for u in umins:
            cells = []
            for x in lags:
                r = grid.get((u, x))
                text = counts(r) if r else "-"
                cells.append(f"**{text}**" if r and r.matches_paper else text)
            lines.append(f"| {u:g} | " + " | ".join(cells) + " |")
    lines += ["", *_sensitivity_findings(rows)]
    return lines


def _sensitivity_findings(rows: Sequence[sensitivity.Row]) -> list[str]:
    paper = sensitivity.PAPER_COUNTS
    exact = [r.variant.name for r in rows if r.matches_paper]
    at12 = [r.variant.name for r in rows if r.counts[12.0] == paper[12.0]]
    at8 = [r.variant.name for r in rows if r.counts[8.0] == paper[8.0]]
    with8 = [r for r in rows if r.counts[8.0] >= 1]
    least12 = min((r.counts[12.0] for r in with8), default=None)
    lines = [
        "Findings (computed from the rows above):",
        "",
        "- the paper's three counts together: "
        + (", ".join(exact) if exact else "**no variant tried gives them**")
        + ";",
        f"- {paper[12.0]}/9 at 12 m/s^2: " + (", ".join(at12) or "none") + ";",
        f"- {paper[8.0]}/9 at 8 m/s^2: " + (", ".join(at8) or "none") + ";",
        f"- {paper[4.0]}/9 at 4 m/s^2 in "
        f"{sum(r.counts[4.0] == paper[4.0] for r in rows)} of {len(rows)} variants;",
    ]
    if least12 is not None:
        lines.append(
            f"- whenever the MPC collides at 8 m/s^2 it collides in at least {least12}/9 at "
            "12 m/s^2 here (the paper: 1 and 2);"
        )
    lines.append(
        "- none of these is a default we tuned: the defaults stay as configured (the table's "
        "baseline)."
    )
    return lines


def robustness_lines(records: Sequence[Record]) -> list[str]:
    rows = robustness.summarise(records)
    if not rows:
        return []
    ideal = {r.controller: r for r in rows if r.label == robustness.IDEALISATION}

    def delta(x: float, base: float) -> str:
        if not (math.isfinite(x) and math.isfinite(base)) or base == 0.0:
            return ""
        return f" ({100.0 * (x - base) / abs(base):+.1f} %)"

    lines = [
        "The Safe and Hybrid controllers (the MPC ignores `[uncertainty]`) on the 9 nominal "
        "scenarios under the paper's idealisation, the default declared measurement, "
        "latency and lag bounds (`UncertaintyConfig()`'s; the car's brakes stay the "
        "configuration's) and each default bound alone on top of the idealisation "
        "(`safeacc.paper.robustness`); means over the 9 scenarios, change against the idealisation in "
        "brackets; out-of-nominal collisions of 27 where run.",
        "",
        "| configuration | controller | M_p | M_o [1/m] | M_c [s^4/m^2] | MPC share | Safe share | "
        "v_max share | min gap [m] | out-of-nominal collisions |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        base = None if r.label == robustness.IDEALISATION else ideal.get(r.controller)
        lines.append(
            f"| {r.label} | {NAMES[r.controller]} | {_g(r.performance)}"
            f"{delta(r.performance, base.performance) if base else ''} | {_g(r.occupancy)}"
            f"{delta(r.occupancy, base.occupancy) if base else ''} | {_g(r.comfort, 3)}"
            f"{delta(r.comfort, base.comfort) if base else ''} | {r.shares['mpc']:.1%} | "
            f"{r.shares['safe']:.1%} | {r.shares['vmax']:.1%} | {r.min_gap:.2f} | "
            f"{'-' if r.collisions is None else f'{r.collisions}/27'} |"
        )
    same = all(
        (r.performance, r.occupancy, r.comfort, r.shares)
        == (
            ideal[r.controller].performance,
            ideal[r.controller].occupancy,
            ideal[r.controller].comfort,
            ideal[r.controller].shares,
        )
        for r in rows
        if r.controller in ideal
    )
    if same:
        lines += [
            "",
            "Every configuration gives the same numbers: the controllers do not honour "
            "`[uncertainty]` yet, so the price of each bound is still 0 here. The table fills in "
            "by itself once they do.",
        ]
    return lines


def cycles_lines(records: Sequence[Record], reading: str) -> list[str]:
    cycles = _cycle_runs(records, reading)
    if not cycles:
        return []
    n = len({r["scenario"]["name"] for r in cycles})
    lines = [
        f"## Real lead-vehicle drive cycles ({n} traces)",
        "",
        "Every run starts 10 m behind the lead at rest. M_p = 1 - (d(t_sim) - d(0)) / "
        "integral v_a dt: a profile that starts and ends at standstill ends with both cars "
        "stopped, so M_p measures only the standstill gap left at the end against the trip's "
        "length (near 1 for long trips).",
        "",
        "| controller | collisions | mean M_p | mean M_o [1/m] | mean M_c [s^4/m^2] | "
        "mean speed [m/s] | mean gap [m] | min gap [m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in CONTROLLER_NAMES:
        m = [r["metrics"] for r in cycles if r["controller"] == c]
        if not m:
            continue

        # Not the readings table's mean: this one skips None and inf (M_p of a lead that
        # stopped) and formats with _g; the row is alike in shape only, other columns.
        def mean(k: str, rows: list[dict[str, Any]] = m) -> str:
            vals = [x[k] for x in rows if x[k] is not None and not math.isinf(x[k])]
            return _g(float(np.mean(vals))) if vals else "n/a"

        lines.append(
            f"| {NAMES[c]} | {sum(x['collided'] for x in m)}/{len(m)} | {mean('performance')} | "
            f"{mean('occupancy')} | {mean('comfort')} | {mean('mean_speed')} | "
            f"{mean('mean_gap')} | {min(x['min_gap'] for x in m):.2f} |"
        )
    return lines


def _grid_collisions(grid: Sequence[Record], controller: str) -> list[Record]:
    return [r for r in grid if r["controller"] == controller and r["metrics"]["collided"]]


def _cycle_runs(records: Sequence[Record], reading: str) -> list[Record]:
    """The drive-cycle runs of the paper's controllers (the Safe and Hybrid ones under
    ``reading``)."""
    return [
        r
        for r in records
        if r.get("study", PAPER) == PAPER
        and r["scenario"]["kind"] == "profile"
        and (r["controller"] == "mpc" or r["reading"] == reading)
    ]


def summary_lines(
    records: Sequence[Record], config: Config, found: dict[str, list[claims.Outcome]]
) -> list[str]:
    """What was run, what holds and what fails, in a few lines (the report's opening)."""
    reading = config.safe.reading
    grid = _paper_grid(records, reading)
    cycles = _cycle_runs(records, reading)
    n_cycles = len({r["scenario"]["name"] for r in cycles})
    studies = sorted({r["study"] for r in records if r.get("study", PAPER) != PAPER})
    ran = (
        f"- **Ran**: {len(records)} run records: the paper's grid (9 nominal scenarios and 27 "
        f"with the lead braking at {', '.join(f'{b:g}' for b in BRAKE_RATES)} m/s^2, each for "
        f"{', '.join(NAMES[c] for c in CONTROLLER_NAMES)}: {len(grid)} runs)"
        + (f", {n_cycles} real drive cycles" if n_cycles else "")
        + (f", the studies: {', '.join(studies)}" if studies else "")
        + "."
    )
    safe_ones = [c for c in CONTROLLER_NAMES if not _grid_collisions(grid, c)]
    colliding = [c for c in CONTROLLER_NAMES if _grid_collisions(grid, c)]
    cycle_hits = {c: sum(r["metrics"]["collided"] for r in cycles if r["controller"] == c)
                  for c in CONTROLLER_NAMES}  # fmt: skip
    holds = [
        "- **Holds**: no collision on the paper's grid for "
        + (", ".join(NAMES[c] for c in safe_ones) or "no controller")
        + (
            "; on the drive cycles for "
            + (", ".join(NAMES[c] for c, k in cycle_hits.items() if k == 0) or "none")
            if n_cycles
            else ""
        )
        + "."
    ]
    if reading in found:
        outcomes = found[reading]
        holds.append(
            f"- **Claims**: {claims.held(outcomes)} of {len(outcomes)} of the paper's claims "
            f"hold under the configured reading, {READING_TITLES[reading]} (details below)."
        )
    fails = []
    for c in colliding:
        hits = _grid_collisions(grid, c)
        where = ", ".join(
            f"{_at(r)} at {r['scenario']['brake_rate']:g} m/s^2"
            if r["scenario"]["kind"] != "nominal"
            else f"{_at(r)} nominal"
            for r in hits
        )
        fails.append(f"{NAMES[c]} collides in {len(hits)} of the grid's scenarios ({where})")
    fails += [f"{NAMES[c]} collides on {k} drive cycle(s)" for c, k in cycle_hits.items() if k]
    if reading in found:
        failed = [cl.key for cl, o in zip(claims.CLAIMS, found[reading], strict=True)
                  if o.holds is False]  # fmt: skip
        if failed:
            fails.append(f"claims that fail: {', '.join(f'`{k}`' for k in failed)}")
    lines = ["## Summary", "", ran, *holds]
    lines.append("- **Fails**: " + ("; ".join(fails) if fails else "nothing") + ".")
    return lines


METRICS_TEXT = (
    "Over [0, t_sim], integrals by the trapezoidal rule over the sample times (each control",
    "period, plus the instant of contact in a collision), `safeacc.sim.metrics`:",
    "",
    "- performance M_p = integral v_e dt / integral v_a dt (higher is better). Both",
    "  integrals are distances, so M_p = 1 - (d(t_sim) - d(0)) / integral v_a dt: it depends",
    "  only on the final gap d(t_sim) and on t_sim (see the supplementary table);",
    "- occupancy M_o = (1/t_sim) integral 1/d dt [1/m] (higher = more road occupied = better);",
    "  undefined (n/a) for a run that collides, where 1/d diverges;",
    "- comfort M_c = ((1/t_sim) integral (a - mean a)^2 dt)^-1 [s^4/m^2] of the ego's actual",
    "  acceleration (the lagged plant's, the trace's `ego_accel`), higher is more comfortable.",
)
EMERGENCY_TEXT = (
    "Share of the control periods in which the emergency rule fired (the chosen request",
    "was not admissible, so the car braked at the out-of-nominal rate). With the lag-aware",
    "B and SAFE mode's nominal braking (section 2.2) it is 0 wherever the lead decelerates",
    "at no more than the nominal rate; the lead's peak deceleration is A 2 pi / T while it",
    "oscillates (out of nominal, the braking rate once it brakes).",
)


def _section(title: str, *body: Sequence[str]) -> list[str]:
    """``## title``, then the parts of ``body`` (each a list of lines), one blank line after."""
    lines = [f"## {title}", ""]
    for part in body:
        lines += [*part, ""]
    return lines


def paper_sections(records: Sequence[Record], config: Config) -> list[str]:
    """The paper's settings, metrics, tables and the grid's collisions and margins."""
    grid = _paper_grid(records, config.safe.reading)
    nominal = [r for r in grid if r["scenario"]["kind"] == "nominal"]
    return [
        *_section("Settings", settings_table(config, grid)),
        *_section("Metrics (section 2.3)", METRICS_TEXT),
        *_section(
            "Efficiency metrics, Safe vs MPC (Table `metrics-10`, section 2.3)",
            [
                "Paper's caption: \u201cEfficiency metrics for the Safe Controller (in green) "
                "and the MPC",
                "Controller (in orange) for nominal scenarios when the initial relative "
                "distance is",
                "10 m.\u201d Best of each (A, T) in bold.",
            ],
            metrics_table(nominal, ("safe", "mpc")),
        ),
        *_section(
            "Efficiency metrics, three controllers (Table `metrics-hybrid-10`, section 3.2)",
            [
                "Paper's caption: \u201cEfficiency metrics for the Hybrid Controller (in "
                "purple), the Safe",
                "Controller (in green) and the MPC Controller (in orange) for nominal "
                "scenarios.\u201d",
            ],
            metrics_table(nominal, ("hybrid", "safe", "mpc")),
        ),
        *_section(
            "Time percentages (Table `time-percentage`, section 3.2)",
            [
                "Paper's caption: \u201cPercentage of time in use for the Safe Controller, the MPC",
                "Controller and the maximal safe speed v_max for nominal scenarios.\u201d "
                "Share of the",
                "Hybrid's control periods in which the Switch applied v_mpc, v_safe or v_max "
                "(v_safe",
                "capped at v_max counts as v_max).",
            ],
            time_percentage_table(nominal),
        ),
        *_section(
            "Collisions per braking rate (sections 2.3, 3.2, Annex A)", collisions_table(grid)
        ),
        *_section("Safety margins over the grid (36 scenarios)", margins_table(grid)),
        *_section("Emergency share per scenario", EMERGENCY_TEXT, emergency_table(grid)),
        *_section(
            "Supplementary metrics, nominal scenarios",
            [
                "safeacc's earlier definitions, kept under their own names, and the two "
                "numbers M_p is",
                "made of (integral v_a dt is the same for every controller).",
            ],
            supplementary_table(nominal),
        ),
    ]


def study_sections(records: Sequence[Record], config: Config) -> list[str]:
    """The sensitivity, robustness and baseline studies, where their runs are present."""
    lines: list[str] = []
    for title, body in (
        ("Why the MPC's collision counts differ: sensitivity", sensitivity_lines(records, config)),
        ("The price of robustness", robustness_lines(records)),
        ("The baselines users drive today, alone and wrapped", baseline_study.lines(records)),
    ):
        if body:
            lines += _section(title, body)
    return lines


def render(
    records: Sequence[Record],
    config: Config,
    figures: Sequence[PaperFigure] = FIGURES,
    study_figures: Sequence[StudyFigure] = (),
    source: str = "the package defaults",
    run_time: str | None = None,
) -> str:
    """The whole report as Markdown: the summary, the paper's tables, figures and claims,
    the studies, the drive cycles."""
    reading = config.safe.reading
    found = claims.evaluate(records)
    lines = [
        "# safeacc evaluation report",
        "",
        "Reproduction of the evaluation of *A hybrid controller for safe and efficient collision",
        "avoidance control* (Wang, Zheng, Zhang, Sifakis) with safeacc's simulator (an exact lag",
        f"model, not the paper's CARLA). Configuration: {source}. Reading of",
        f"Control(d, v_e - v_a): **{READING_TITLES[reading]}**.",
        "",
        *summary_lines(records, config, found),
        "",
        *paper_sections(records, config),
        "## Figures",
        "",
        *figure_lines(figures),
        *_section(
            "The paper's claims under each reading of Control(d, v_e - v_a)",
            claims_lines(records, config, found),
        ),
        *study_sections(records, config),
    ]
    for f in study_figures:
        lines += [f"**{f.caption}**", "", f"![{f.file}]({f.file})", ""]
    cyc = cycles_lines(records, reading)
    if cyc:
        lines += [*cyc, ""]
    if run_time:
        lines += _section("Run time", [run_time])
    return "\n".join(lines).rstrip() + "\n"
