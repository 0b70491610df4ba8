"""The claims' predicates (safeacc.paper.claims) on synthetic records: each holds, each fails.

:func:`paper_world` builds records in which the paper's statements are true (every one
except the two of section 3.1 that contradict sections 2.3 and 3.2, which get their own
worlds); :data:`BREAK` holds, per claim, the smallest change that makes exactly that
claim's criterion fail.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from safeacc.paper import claims
from tests.paper.paper_world import AT, Record, lead_speed, paper_world

Change = Callable[[list[Record]], None]


def _run(rs: list[Record], c: str, at: AT, rate: float | None = None) -> Record:
    return claims.Data(rs).run(c, at, rate)


def _set(c: str, key: str, value: Any, at: AT | None = None) -> Change:
    """Set nominal metric ``key`` of ``c`` at ``at`` (every nominal scenario if None)."""

    def change(rs: list[Record]) -> None:
        for r in rs:
            s = r["scenario"]
            here = at is None or (s["amplitude"], s["period"]) == at
            if r["controller"] == c and s["kind"] == "nominal" and here:
                r["metrics"][key] = copy.deepcopy(value)

    return change


def _collide(c: str, at: AT, rate: float | None, hit: bool, time: float = 41.0) -> Change:
    def change(rs: list[Record]) -> None:
        m = _run(rs, c, at, rate)["metrics"]
        m["collided"], m["collision_time"] = hit, time if hit else None

    return change


def _series(
    c: str,
    at: AT,
    column: str,
    fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
    rate: float | None = None,
) -> Change:
    """Replace one series column by fn(t, current values)."""

    def change(rs: list[Record]) -> None:
        s = _run(rs, c, at, rate)["series"]
        s[column] = fn(np.asarray(s["t"]), np.asarray(s[column])).tolist()

    return change


def _shares(value: dict[str, float]) -> Change:
    return _set("hybrid", "time_share", value)


def _both(*changes: Change) -> Change:
    def change(rs: list[Record]) -> None:
        for ch in changes:
            ch(rs)

    return change


def _unchanged(rs: list[Record]) -> None:
    del rs


BREAK: dict[str, Change] = {
    "mpc-tracks-lead": _series("mpc", (6.0, 30.0), "ego_speed",
                               lambda t, v: lead_speed(6.0, 30.0, t - 5.0)),
    "mpc-crosses-vmax": _set("mpc", "max_speed_over_vmax", -1.0),
    "safe-less-speed-variation": _series("safe", (9.0, 20.0), "ego_speed",
                                         lambda t, v: 12.0 + 18.0 * np.sin(np.pi * t / 10.0)),
    "safe-higher-mp": _set("safe", "performance", 0.97),
    "mp-difference-grows-with-a": _set("safe", "performance", 0.99),
    "mpc-smaller-gap-swing": _series("mpc", (6.0, 10.0), "gap",
                                     lambda t, v: 20.0 + 3.0 * np.sin(np.pi * t / 5.0)),
    "safe-smaller-mean-gap": _set("safe", "mean_gap", 30.0, (12.0, 20.0)),
    "safe-higher-mo": _set("safe", "occupancy", 0.03, (6.0, 10.0)),
    "safe-much-more-comfortable-small": _set("safe", "comfort", 0.9, (6.0, 10.0)),
    "safe-less-comfortable-t30": _set("safe", "comfort", 0.6, (12.0, 30.0)),
    "both-react": _series("safe", (6.0, 10.0), "ego_speed", lambda t, v: np.full(t.size, 20.0),
                          rate=12.0),
    "safe-never-collides": _collide("safe", (6.0, 10.0), 4.0, True),
    "mpc-2-of-9-at-12": _collide("mpc", (12.0, 20.0), 12.0, True),
    "mpc-collides-large-t": _collide("mpc", (6.0, 10.0), 12.0, True),
    "mpc-collides-after-40s": _collide("mpc", (12.0, 30.0), 12.0, True, time=39.0),
    "mpc-better-mp-mo": _unchanged,  # the paper world follows section 2.3 instead
    "safe-more-comfortable": _unchanged,  # ... and section 3.2's comfort pattern
    "vsafe-above-vmpc": _both(*(  # v_safe chosen while the lead speeds up
        _series("hybrid", at, "mode", lambda t, v: np.where(v == "safe", "mpc", "safe"))
        for at in claims.NOMINAL
    )),
    "safe-improves-occupancy": _set("hybrid", "occupancy", 0.03),
    "hybrid-tracks-lead": _series("hybrid", (12.0, 30.0), "ego_speed",
                                  lambda t, v: lead_speed(12.0, 30.0, t - 5.0)),
    "hybrid-above-mpc-a9-t30": _series("hybrid", (9.0, 30.0), "ego_speed",
                                       lambda t, v: lead_speed(9.0, 30.0, t - 0.05)),
    "hybrid-best-mp": _set("hybrid", "performance", 0.985, (9.0, 10.0)),
    "hybrid-smaller-gap": _set("hybrid", "mean_gap", 30.0),
    "hybrid-best-mo": _set("hybrid", "occupancy", 0.045, (6.0, 10.0)),
    "safe-most-comfortable-small": _set("hybrid", "comfort", 4.0, (6.0, 10.0)),
    "hybrid-comfort-large": _set("hybrid", "comfort", 0.3, (9.0, 20.0)),
    "mpc-largest-share": _shares({"mpc": 0.3, "safe": 0.6, "vmax": 0.1}),
    "safe-share-non-negligible": _shares({"mpc": 0.97, "safe": 0.01, "vmax": 0.02}),
    "vmax-share-small": _shares({"mpc": 0.6, "safe": 0.3, "vmax": 0.1}),
    "mpc-unsafe-larger-a-t": _collide("mpc", (12.0, 30.0), 12.0, False),
    "mpc-safe-at-4": _collide("mpc", (12.0, 30.0), 4.0, True),
    "mpc-1-of-9-at-8": _collide("mpc", (12.0, 30.0), 8.0, False),
    "hybrid-never-collides": _collide("hybrid", (6.0, 10.0), None, True),
}  # fmt: skip
"""Per claim, the change to :func:`paper_world` that makes it fail."""

HOLD: dict[str, Change] = {
    "mpc-better-mp-mo": _both(_set("mpc", "performance", 0.9999), _set("mpc", "occupancy", 0.07)),
    "safe-more-comfortable": _set("safe", "comfort", 1.0),
}
"""The worlds of the two section 3.1 claims that contradict sections 2.3 and 3.2."""

CLAIM = {c.key: c for c in claims.CLAIMS}


def test_every_claim_has_a_failing_case_and_keys_are_unique() -> None:
    assert len(CLAIM) == len(claims.CLAIMS)
    assert set(BREAK) == set(CLAIM)
    assert all(c.quote and c.criterion and c.section for c in claims.CLAIMS)


@pytest.mark.parametrize("key", sorted(CLAIM))
def test_claim_holds_in_its_world(key: str) -> None:
    rs = paper_world()
    HOLD.get(key, _unchanged)(rs)
    outcome = CLAIM[key].check(claims.Data(rs))
    assert outcome.holds is True, outcome.evidence


@pytest.mark.parametrize("key", sorted(CLAIM))
def test_claim_fails_when_broken(key: str) -> None:
    rs = paper_world()
    BREAK[key](rs)
    outcome = CLAIM[key].check(claims.Data(rs))
    assert outcome.holds is False, outcome.evidence
    assert outcome.verdict == "fails" and outcome.evidence


def test_the_paper_world_holds_all_but_the_contradicting_claims() -> None:
    out = claims.evaluate(paper_world())
    assert list(out) == ["absolute"]
    failing = {c.key for c, o in zip(claims.CLAIMS, out["absolute"], strict=True) if not o.holds}
    assert failing == set(HOLD)
    assert claims.held(out["absolute"]) == len(claims.CLAIMS) - len(HOLD)


def test_missing_runs_are_not_applicable_not_failed() -> None:
    rs = [r for r in paper_world() if r["controller"] != "safe"]
    out = claims.evaluate(rs)["absolute"]
    by_key = dict(zip(CLAIM, out, strict=True))
    assert by_key["safe-never-collides"].holds is None
    assert by_key["safe-never-collides"].verdict == "n/a"
    assert "missing data" in by_key["safe-higher-mo"].evidence
    assert by_key["mpc-safe-at-4"].holds is True  # the MPC's own claims are still checked
    assert claims.held(out) == sum(o.holds is True for o in out)


def test_nan_comparisons_fail() -> None:
    rs = paper_world()
    _set("safe", "occupancy", math.nan, (6.0, 10.0))(rs)
    outcome = CLAIM["safe-higher-mo"].check(claims.Data(rs))
    assert outcome.holds is False and "nan" in outcome.evidence


def _readings(shares: dict[str, float], broken: dict[str, str]) -> list[Record]:
    """The paper world under several readings (the MPC once), a claim broken in some."""
    base = paper_world()
    out = [r for r in base if r["controller"] == "mpc"]
    for reading, share in shares.items():
        rs = copy.deepcopy(base)
        _shares({"mpc": share, "safe": 0.98 - share, "vmax": 0.02})(rs)
        if reading in broken:
            BREAK[broken[reading]](rs)
        for r in rs:
            r["reading"] = reading
        out += [r for r in rs if r["controller"] != "mpc"]
    return out


def test_the_reading_with_most_claims_wins() -> None:
    rs = _readings({"absolute": 0.6, "closing": 0.7, "relative": 0.65},
                   {"closing": "safe-higher-mo"})  # fmt: skip
    table = claims.evaluate(rs)
    assert set(table) == {"absolute", "closing", "relative"}
    best, tied = claims.best_reading(rs, table)
    assert best == "relative" and tied == ["absolute"]  # closing lost a claim


def test_a_tie_goes_to_the_largest_mpc_share() -> None:
    rs = _readings({"absolute": 0.6, "closing": 0.55, "relative": 0.7}, {})
    table = claims.evaluate(rs)
    best, tied = claims.best_reading(rs, table)
    assert best == "relative" and sorted(tied) == ["absolute", "closing"]
    assert claims.mpc_share(rs, "relative") == pytest.approx(0.7)


def test_other_studies_are_ignored() -> None:
    rs = paper_world()
    extra = copy.deepcopy(_run(rs, "mpc", (6.0, 10.0), 4.0))
    extra.update(study="sensitivity", variant="u_min = -4")
    extra["metrics"]["collided"] = True
    outcome = CLAIM["mpc-safe-at-4"].check(claims.reading_data([*rs, extra], "absolute"))
    assert outcome.holds is True
