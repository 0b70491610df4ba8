"""report.md on synthetic records: the paper's tables in its layout, figures, claims."""

from __future__ import annotations

import copy
import re

from safeacc import Config
from safeacc.paper import claims, report
from safeacc.paper.plots import FIGURES
from tests.paper.paper_world import Record, paper_world


def _table(text: str, heading: str) -> list[str]:
    """The Markdown table rows (header first) after ``heading``."""
    after = text[text.index(heading) :]
    rows, started = [], False
    for line in after.splitlines()[1:]:
        if line.startswith("|"):
            rows.append(line)
            started = True
        elif started:
            break
    return rows


def _cells(row: str) -> list[str]:
    return [c.strip() for c in row.strip("|").split("|")]


def _render(records: list[Record] | None = None) -> str:
    return report.render(records or paper_world(), Config(), source="`test`")


def test_metrics_10_is_safe_vs_mpc_by_part_a_and_t() -> None:
    rows = _table(_render(), "Table `metrics-10`")
    head = _cells(rows[0])
    assert head[:2] == ["part", "A [m/s]"]
    assert head[2:] == [f"T = {t} s {c}" for t in (10, 20, 30) for c in ("Safe", "MPC")]
    body = [_cells(r) for r in rows[2:]]
    assert [r[0] for r in body] == ["performance M_p"] * 3 + ["occupancy M_o [1/m]"] * 3 + [
        "comfort M_c [s^4/m^2]"
    ] * 3
    assert [r[1] for r in body] == ["6", "9", "12"] * 3
    # performance at A = 6, T = 10: Safe 0.986 (bold, the better), MPC 0.98
    assert body[0][2:4] == ["**0.986**", "0.98"]


def test_metrics_hybrid_10_has_three_controllers() -> None:
    rows = _table(_render(), "Table `metrics-hybrid-10`")
    head = _cells(rows[0])
    assert head[2:5] == ["T = 10 s Hybrid", "T = 10 s Safe", "T = 10 s MPC"]
    assert len(rows) == 2 + 9 and all(len(_cells(r)) == 2 + 9 for r in rows)


def test_time_percentage_table_per_nominal_scenario() -> None:
    text = _render()
    rows = _table(text, "Table `time-percentage`")
    head = _cells(rows[0])
    assert head[1:4] == ["T = 10 s MPC", "T = 10 s Safe (v_safe)", "T = 10 s v_max"]
    assert [_cells(r)[0] for r in rows[2:]] == ["6", "9", "12"]
    assert _cells(rows[2])[1:4] == ["60.0%", "38.0%", "2.0%"]
    assert "Mean over the 9 nominal scenarios: MPC 60.0%, Safe (v_safe) 38.0%, v_max 2.0%" in text


def test_collisions_per_braking_rate_with_the_papers_counts() -> None:
    rows = _table(_render(), "## Collisions per braking rate")
    assert _cells(rows[0])[:4] == ["brake rate [m/s^2]", "MPC (paper)", "Safe (paper)",
                                   "Hybrid (paper)"]  # fmt: skip
    by_rate = {_cells(r)[0]: _cells(r) for r in rows[2:]}
    assert by_rate["4"][1] == "0/9 (0/9)"
    assert by_rate["8"][1] == "1/9 (1/9)" and by_rate["8"][4] == "MPC: A=12 T=30 (41.0 s)"
    assert by_rate["12"][1] == "2/9 (2/9)"
    assert by_rate["12"][4] == "MPC: A=9 T=30 (41.0 s), A=12 T=30 (41.0 s)"
    assert by_rate["12"][2] == "0/9 (0/9)"


def test_emergency_share_per_scenario_for_safe_and_hybrid() -> None:
    rs = paper_world()
    run = claims.Data(rs).run("hybrid", (12.0, 10.0))
    run["metrics"]["emergency_share"] = 0.125
    rows = _table(_render(rs), "## Emergency share per scenario")
    head = _cells(rows[0])
    assert head[:5] == ["A [m/s]", "T [s]", "lead's peak deceleration [m/s^2]", "nominal Safe",
                        "nominal Hybrid"]  # fmt: skip
    assert len(rows) == 2 + 9 and all(len(_cells(r)) == 3 + 8 for r in rows)
    body = {(_cells(r)[0], _cells(r)[1]): _cells(r) for r in rows[2:]}
    assert body[("12", "10")][2] == "7.54"  # 12 * 2 pi / 10
    assert body[("12", "10")][3:5] == ["0.0%", "12.5%"]
    assert body[("6", "30")][3] == "0.0%"


def test_occupancy_of_a_collided_run_is_marked() -> None:
    rs = paper_world()
    run = claims.Data(rs).run("mpc", (6.0, 10.0))
    run["metrics"].update(collided=True, occupancy=float("nan"))
    rows = _table(_render(rs), "Table `metrics-10`")
    occupancy_a6 = _cells(rows[2 + 3])
    assert occupancy_a6[3] == "n/a (collision)"


def test_every_paper_figure_is_captioned_with_its_label_and_quote() -> None:
    text = _render()
    found = re.findall(r"\*\*Figure `([^`]+)`: ([^*]+)\*\*", text)
    labels = [label for label, _ in found]
    assert labels == [f.label for f in FIGURES]
    assert [title for _, title in found] == [f.title for f in FIGURES]
    assert len({f.title for f in FIGURES}) == 12  # a real title each, none a file key
    assert len(FIGURES) == 12 and len({f.label for f in FIGURES}) == 12
    for f in FIGURES:
        assert f"\u201c{f.caption}\u201d" in text and f"![{f.label}]({f.label}.png)" in text
    assert "combine-distance-plot-m4" in labels and "velocity-break-plot" in labels


def test_claims_table_lists_every_claim_and_the_count() -> None:
    text = _render()
    rows = _table(text, "## The paper's claims")
    n = len(claims.CLAIMS)
    keys = [_cells(r)[0].strip("`") for r in rows[2 : 2 + n]]
    assert keys == [c.key for c in claims.CLAIMS]
    assert _cells(rows[2 + n])[2] == f"**{n - 2}/{n}**"
    dependent = sum(1 for c in claims.CLAIMS if set(c.controllers) - {"mpc"})
    assert _cells(rows[3 + n])[2] == f"{dependent - 2}/{dependent}"
    for c in claims.CLAIMS:
        assert f"\u201c{c.quote}\u201d" in text and f"*Criterion:* {c.criterion}." in text


def test_readings_columns_and_tie_break_text() -> None:
    base = paper_world()
    records = [r for r in base if r["controller"] == "mpc"]
    for reading, share in (("absolute", 0.6), ("closing", 0.5), ("relative", 0.4)):
        rs = copy.deepcopy([r for r in base if r["controller"] != "mpc"])
        for r in rs:
            r["reading"] = reading
            if r["controller"] == "hybrid":
                r["metrics"]["time_share"] = {"mpc": share, "safe": 0.98 - share, "vmax": 0.02}
        records += rs
    text = _render(records)
    head = _cells(_table(text, "## The paper's claims")[0])
    assert head[2:] == [report.READING_TITLES[k] for k in ("closing", "relative", "absolute")]
    assert "Most claims held: **(c) ego-speed levels, absolute bounds** (the configured" in text
    assert "Tied on claims held with" in text and "(c) 60.0%" in text


def test_settings_table_states_ours_where_the_paper_is_silent() -> None:
    rows = {_cells(r)[0]: _cells(r) for r in _table(_render(), "## Settings")[2:]}
    assert rows["u_min / u_max [m/s^2]"][2:] == ["-6 / 3", "not given (eq. 9)"]
    assert rows["tau [s]"][2:] == ["0.3", "0.3 (2.3)"]
    assert rows["braking onset [T]"][2] == "1.25"
    assert rows["lead base speed v_a,0 [m/s]"][3] == "12 (2.3)"


def test_the_report_opens_with_what_ran_holds_and_fails() -> None:
    records = paper_world()
    text = _render(records)
    assert text.index("## Summary") < text.index("## Settings")
    summary = text[text.index("## Summary") : text.index("## Settings")]
    ran, holds, claims_line, fails = [ln for ln in summary.splitlines() if ln.startswith("- ")]
    assert ran.startswith(f"- **Ran**: {len(records)} run records: the paper's grid (")
    grid = report._paper_grid(records, Config().safe.reading)
    hits = {c: report._grid_collisions(grid, c) for c in ("mpc", "safe", "hybrid")}
    safe = [report.NAMES[c] for c, h in hits.items() if not h]
    assert holds == "- **Holds**: no collision on the paper's grid for " + ", ".join(safe) + "."
    held = claims.held(claims.evaluate(records)[Config().safe.reading])
    assert claims_line.startswith(f"- **Claims**: {held} of {len(claims.CLAIMS)}")
    for c, h in hits.items():
        assert (f"{report.NAMES[c]} collides in {len(h)} of" in fails) == bool(h)
