"""The batched simulator's benchmark (benchmarks.batch) in --quick mode: structure and
sanity, never timing values."""

from __future__ import annotations

from typing import Any

import pytest

from benchmarks import batch as bench
from tests.benchmarks.quick import positive, run_quick


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], str]:
    """One in-process ``python -m benchmarks.batch --quick --json OUT``: (JSON, stdout)."""
    return run_quick(bench.main, tmp_path_factory.mktemp("bench") / "batch.json")


def test_structure(quick: tuple[dict[str, Any], str]) -> None:
    r, text = quick
    assert set(r) >= {"meta", "target", "target_warm", "baseline", "agreement", "sizes",
                      "world", "solvers", "leads", "ratios"}  # fmt: skip
    assert r["meta"]["quick"] is True
    t, b = r["target"], r["baseline"]
    assert t["scenarios"] == 12 and t["workers"] == 2
    assert positive(t["per_minute"]) and positive(b["serial_per_minute"])
    assert r["ratios"]["batched_workers_over_serial_one_by_one"] == pytest.approx(
        t["per_minute"] / b["serial_per_minute"]
    )
    w = r["target_warm"]
    assert w["scenarios"] == 12 and w["workers"] == 2
    assert positive(w["work_cpu_seconds"]) and positive(w["start_cpu_seconds"])
    assert r["ratios"]["batched_over_one_by_one_per_cpu"] == pytest.approx(
        w["per_cpu_minute"] / b["parallel_per_cpu_minute"]
    )
    assert r["ratios"]["batched_with_start_over_one_by_one_per_cpu"] == pytest.approx(
        t["per_cpu_minute"] / b["parallel_per_cpu_minute"]
    )
    qp = t["qp"]
    assert qp["warm_share"] + qp["updated_share"] + qp["fallback_share"] == pytest.approx(1.0)
    assert [row["scenarios"] for row in r["sizes"]] == [4]
    assert r["sizes"][0]["peak_rss_mib"] >= r["sizes"][0]["rss_before_mib"] > 0
    assert r["agreement"]["ok"] and r["agreement"]["scenarios"] == 4
    s = r["solvers"]
    assert s["programs"] == s["rows"] * s["periods"] > 0
    assert s["daqp_rows"]["failures"] == 0 and s["active_set"]["failures"] == 0
    assert s["daqp_rows"]["max_u0_diff_to_active_set"] < 1e-6
    assert s["admm"]["osqp_rows"] == 2 and s["admm"]["osqp_iterations_mean"] >= 1
    assert "target:" in text and "ratio:" in text and "MPC solvers" in text


def test_scenarios_are_deterministic() -> None:
    assert bench.make_scenarios(6) == bench.make_scenarios(6)
    kinds = {type(s).__name__ for s in bench.make_scenarios(6)}
    assert kinds == {"Sinusoid", "SuddenBrake", "InstantStop"}
