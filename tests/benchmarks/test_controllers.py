"""The benchmark (benchmarks.controllers) in --quick mode: structure and sanity, never
timing values."""

from __future__ import annotations

import json
from typing import Any

import pytest

pytest.importorskip("cvxopt")

from benchmarks import controllers as bench
from tests.benchmarks.quick import positive, run_quick


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], str]:
    """One in-process ``python -m benchmarks.controllers --quick --json OUT``: (JSON, stdout)."""
    return run_quick(bench.main, tmp_path_factory.mktemp("bench") / "bench.json")


def test_structure(quick: tuple[dict[str, Any], str]) -> None:
    result, _ = quick
    assert set(result) >= {"meta", "mpc", "controllers", "evaluate", "memory"}
    assert result["meta"]["quick"] is True
    assert result["meta"]["daqp"] not in ("", "?")
    mpc = result["mpc"]
    assert mpc["default_solver"] == "daqp"
    for path in ("daqp", "osqp", "cvxopt"):
        assert mpc[path]["n"] == mpc["steps"] > 0
        assert set(mpc[path]) >= {"median_us", "p99_us", "max_us", "failures"}
    for key in ("mpc_solve", "hybrid_step", "safe_step"):
        assert result["controllers"][key]["n"] == mpc["steps"]
    assert result["controllers"]["mpc_solve"] == {
        k: mpc["daqp"][k] for k in ("n", "median_us", "p99_us", "max_us")
    }
    osqp = mpc["osqp"]
    parts = [osqp[k] for k in ("first_solver_steps", "retried_steps")]
    assert sum(p["n"] for p in parts if p) == mpc["steps"]
    assert (parts[1] or {"n": 0})["n"] == osqp["retries"]
    assert 1 <= mpc["daqp"]["iterations_mean"] <= mpc["daqp"]["iterations_max"]


def test_ratios_are_of_the_medians_and_p99s(quick: tuple[dict[str, Any], str]) -> None:
    mpc = quick[0]["mpc"]
    for key, (num, den) in {
        "cvxopt_over_daqp": ("cvxopt", "daqp"),
        "cvxopt_over_osqp": ("cvxopt", "osqp"),
        "osqp_over_daqp": ("osqp", "daqp"),
    }.items():
        ratio = mpc["ratios"][key]
        assert ratio["median"] == mpc[num]["median_us"] / mpc[den]["median_us"]
        assert ratio["p99"] == mpc[num]["p99_us"] / mpc[den]["p99_us"]


def test_every_step_solved_or_reported(quick: tuple[dict[str, Any], str]) -> None:
    mpc = quick[0]["mpc"]
    osqp = mpc["osqp"]
    assert 0 <= osqp["failures"] <= osqp["retries"] <= mpc["steps"]
    assert 0 <= mpc["daqp"]["failures"] <= mpc["steps"]
    assert 0 <= mpc["cvxopt"]["failures"] <= mpc["steps"]
    agreement = mpc["agreement"]
    for key, (a, b) in {
        "daqp_vs_osqp": ("daqp", "osqp"),
        "daqp_vs_cvxopt": ("daqp", "cvxopt"),
        "osqp_vs_cvxopt": ("osqp", "cvxopt"),
    }.items():
        solved = agreement[key]["steps"]
        assert solved >= mpc["steps"] - mpc[a]["failures"] - mpc[b]["failures"]
        assert solved > 0


def test_solvers_agree_on_the_first_input(quick: tuple[dict[str, Any], str]) -> None:
    """u0 of DAQP within 1e-6 m/s^2 of the reference (OSQP at 1e-9); OSQP at its default
    tolerance and cvxopt within 1e-3 of it, so DAQP within 1e-3 of OSQP."""
    agreement = quick[0]["mpc"]["agreement"]
    assert agreement["reference_failures"] == 0
    assert 0.0 <= agreement["daqp_vs_osqp"]["max"] < 1e-3
    assert agreement["daqp_vs_reference"]["steps"] > 0
    assert 0.0 <= agreement["daqp_vs_reference"]["max"] < 1e-6
    assert 0.0 <= agreement["osqp_vs_reference"]["max"] < 1e-3
    assert 0.0 <= agreement["cvxopt_vs_reference"]["max"] < 1e-3


def test_replay_is_the_drive(quick: tuple[dict[str, Any], str]) -> None:
    """The replayed production path returns exactly what the closed-loop drive's MPC did."""
    replay = quick[0]["mpc"]["replay"]
    assert replay["solver"] == "daqp"
    assert replay["solved_pattern_matches_drive"] is True
    assert replay["max_abs_u0_diff_vs_drive"] == 0.0
    assert quick[0]["mpc"]["wrapper"]["iteration_mismatches"] == 0


def test_ratios_and_times_positive_finite(quick: tuple[dict[str, Any], str]) -> None:
    result = quick[0]
    mpc, ctl, ev, mem = result["mpc"], result["controllers"], result["evaluate"], result["memory"]
    ratios = [
        *(r for pair in mpc["ratios"].values() for r in pair.values()),
        mpc["wrapper"]["ratio_median"],
        mpc["wrapper"]["ratio_p99"],
        ctl["hybrid_ratio_median"],
        ctl["hybrid_ratio_p99"],
        ctl["safe_ratio_median"],
        ctl["safe_ratio_p99"],
        ev["speedup"],
        mem["rss_ratio"],
    ]
    assert len(ratios) == 18
    assert all(positive(r) for r in ratios), ratios
    for s in (
        mpc["daqp"], mpc["osqp"], mpc["cvxopt"], mpc["compiled"], ctl["hybrid_step"],
        ctl["hybrid_step_compiled"], ctl["safe_step"],
    ):  # fmt: skip
        assert positive(s["median_us"])
        assert s["median_us"] <= s["p99_us"] <= s["max_us"]
    assert positive(ev["wall_1_s"]) and positive(ev["wall_parallel_s"])
    assert "extrapolated" in ev["method"] and positive(ev["grid_estimate_1_s"])
    assert mem["periods"] > 0
    assert mem["tracemalloc"] is None  # skipped with --quick
    assert positive(mem["rss_import_mib"]) and positive(mem["rss_simulate_mib"])


def test_markdown_table(quick: tuple[dict[str, Any], str]) -> None:
    result, stdout = quick
    table = [line for line in stdout.splitlines() if line.startswith("|")]
    assert table[0] == "| Measure | Ours | Baseline | Ratio | Detail |"
    assert len(table) == 2 + len(bench.rows(result))
    assert all(line.count("|") == 6 for line in table)
    assert "--quick" in stdout


def test_cli_rejects_bad_arguments() -> None:
    with pytest.raises(SystemExit):
        bench.main(["--workers", "1"])
    with pytest.raises(SystemExit):
        bench.main(["--repeats", "0"])


def test_table_with_tracemalloc(quick: tuple[dict[str, Any], str]) -> None:
    """The full run's tracemalloc row (not measured with --quick) formats."""
    result = json.loads(json.dumps(quick[0]))
    result["memory"]["tracemalloc"] = {
        "import_mib": 30.0,
        "retained_mib": 29.0,
        "simulate_mib": 31.0,
        "simulate_extra_mib": 2.0,
        "ratio": 31.0 / 30.0,
    }
    row = [r for r in bench.rows(result) if r[0].startswith("tracemalloc")]
    assert row == [
        (
            "tracemalloc peak [MiB]",
            "31.0 (during simulate)",
            "30.0 (during import)",
            "1.03× (simulate / import)",
            "Python allocations only; simulate adds 2.00 MiB to the 29.0 MiB the import keeps",
        )
    ]


def test_compiled_path_equals_daqp_and_reports_itself(
    quick: tuple[dict[str, Any], str],
) -> None:
    """The compiled row: which solver ran, its fallbacks, its distance to DAQP, CPU times."""
    result, stdout = quick
    compiled = result["mpc"]["compiled"]
    assert compiled["n"] == result["mpc"]["steps"]
    assert compiled["failures"] == 0
    assert 0 <= compiled["fallbacks"] < compiled["n"]
    assert compiled["vs_daqp"]["steps"] == compiled["n"]
    assert compiled["vs_daqp"]["max"] <= compiled["equal_tol"] == bench.COMPILED_EQUAL_TOL
    assert compiled["solver_name"] == "compiled" or compiled["solver_name"].startswith("daqp")
    assert all(positive(v) for v in result["mpc"]["cpu_s"].values())
    assert f"({compiled['solver_name']}, CPU" in stdout
    assert "Load average at the end" in stdout
