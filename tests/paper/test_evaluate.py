"""safeacc.paper.evaluate: jobs, one run per distinct simulation, any ordered map, outputs."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import pytest

from safeacc import Config, load_config
from safeacc.core.config import READINGS
from safeacc.paper import evaluate
from safeacc.paper.evaluate import Result, Run
from safeacc.sim import scenarios
from tests.conftest import REPO_ROOT

REPO = REPO_ROOT
SHORT = scenarios.sinusoid(6.0, 10.0, duration=3.0)
BRAKE = scenarios.sudden_brake(6.0, 10.0, 12.0, brake_time=1.0, duration=3.0)


def test_build_jobs_covers_the_grid_cycles_and_readings() -> None:
    cfg = Config()
    cycles = [scenarios.from_profile([0.0, 10.0], [0.0, 5.0], name="ramp")]
    jobs = evaluate.build_jobs(cfg, cycles)
    grid = evaluate.paper_grid()
    assert len(grid) == 36
    main = [j for j in jobs if j.config == cfg]
    assert len(main) == 36 * 3 + 3
    assert all(j.keep_trace and j.series for j in main if j.scenario in grid)
    others = [j for j in jobs if j.config != cfg]
    assert {j.config.safe.reading for j in others} == set(READINGS) - {cfg.safe.reading}
    assert {j.controller for j in others} == {"safe", "hybrid"} and all(j.series for j in others)
    assert all(j.study == evaluate.PAPER for j in jobs)


calls: list[int] = []
"""How many items each :func:`_serial` call mapped."""


def _serial(fn: Callable[[Run], Result], items: Sequence[Run]) -> Iterable[Result]:
    calls.append(len(items))
    return map(fn, items)


def test_run_all_runs_each_distinct_simulation_once_and_keeps_each_jobs_labels() -> None:
    cfg = Config()
    jobs = [
        Run("safe", SHORT, cfg, study="a"),
        Run("safe", SHORT, cfg, keep_trace=True, study="b", variant="v"),
        Run("safe", SHORT, cfg, series=True, study="c"),
        Run("hybrid", SHORT, cfg),
    ]
    calls.clear()
    out = evaluate.run_all(jobs, progress=False, mapper=_serial)
    assert calls == [2]  # two distinct simulations for four jobs
    assert [r.study for r in out] == ["a", "b", "c", evaluate.PAPER]
    assert out[1].variant == "v" and out[0].variant == ""
    assert out[0].trace is None and out[1].trace is not None and out[2].trace is None
    assert out[0].series is None and out[2].series is not None
    assert out[0].metrics == out[1].metrics == out[2].metrics
    assert out[3].controller == "hybrid"


def test_the_process_pool_gives_the_serial_results_in_order() -> None:
    cfg = Config()
    jobs = [Run(c, s, cfg) for s in (SHORT, BRAKE) for c in ("mpc", "safe", "hybrid")]
    pooled = evaluate.run_all(jobs, workers=2, progress=False)
    serial = evaluate.run_all(jobs, progress=False, mapper=lambda fn, items: map(fn, items))
    assert [r.record() for r in pooled] == [r.record() for r in serial]
    assert [r.controller for r in pooled] == ["mpc", "safe", "hybrid"] * 2


def test_a_factory_builds_the_controller_and_the_record_keeps_the_name() -> None:
    from safeacc.paper.sensitivity import LeadAccelMPC

    cfg = Config()
    plain, wrapped = evaluate.run_all(
        [Run("mpc", BRAKE, cfg), Run("mpc", BRAKE, cfg, make=LeadAccelMPC(0.0))],
        progress=False,
        mapper=lambda fn, items: map(fn, items),
    )
    assert wrapped.controller == "mpc"
    assert wrapped.metrics != plain.metrics  # a different prediction, a different run


def test_series_every_half_second_with_the_last_row() -> None:
    (res,) = evaluate.run_all([Run("hybrid", BRAKE, Config(), series=True)], progress=False,
                              mapper=lambda fn, items: map(fn, items))  # fmt: skip
    s = res.series
    assert s is not None and set(s) == set(evaluate.SERIES_COLUMNS)
    assert s["t"][:3] == [0.0, 0.5, 1.0] and s["t"][-1] == pytest.approx(3.0)
    assert len({len(v) for v in s.values()}) == 1 and s["mode"][-1] == ""
    assert res.scenario["brake_time"] == 1.0 and res.scenario["duration"] == 3.0


def test_write_metrics_holds_every_record_without_series(tmp_path: Path) -> None:
    cfg = load_config(REPO / "examples" / "paper.toml")
    res = evaluate.run_all(
        [Run("safe", SHORT, cfg, series=True, study="paper"),
         Run("hybrid", SHORT, cfg, study="robustness", variant="idealisation")],
        progress=False, mapper=lambda fn, items: map(fn, items),
    )  # fmt: skip
    evaluate.write_metrics([r.record() for r in res], tmp_path)
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert [d["study"] for d in data] == ["paper", "robustness"]
    assert all("series" not in d for d in data)
    with (tmp_path / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert rows[1]["variant"] == "idealisation" and rows[0]["controller"] == "safe"
    for key in ("performance", "occupancy", "comfort", "mean_speed", "mean_gap",
                "mean_abs_jerk", "time_share_mpc", "min_gap", "collided"):  # fmt: skip
        assert key in rows[0]
