"""Falsification campaigns: determinism, outputs, replayable worst cases, CI, search."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

import safeacc
from safeacc.cli.main import main
from safeacc.core.config import Config
from safeacc.falsify import worlds
from safeacc.falsify.batch import load_records
from safeacc.falsify.campaign import (
    OUTSIDE_PENALTY,
    Job,
    random_campaign,
    run_job,
    score,
    search_campaign,
    worst,
)
from safeacc.falsify.families import PARAMETRIC, Context, ScenarioSpec, Start, parameters
from safeacc.falsify.report import clopper_pearson, read_scenario_file
from safeacc.sim.executors import make_executor
from safeacc.sim.scenarios import ScenarioError

CTX = Context(Config())


def test_random_campaign_is_the_same_on_one_and_two_workers() -> None:
    names = ["hybrid", "cth", "simplex-idm"]
    runs = []
    for workers in (1, 2):
        with make_executor("local", workers=workers) as ex:
            runs.append(random_campaign(names, 8, 21, CTX, ex, PARAMETRIC, progress=False))
    assert runs[0].records == runs[1].records
    assert runs[0].specs == runs[1].specs
    rec = runs[0].records["hybrid"][0]
    assert rec["controller"] == "hybrid" and rec["seed"] == 21 and rec["index"] == 0


def test_search_is_deterministic_and_spends_its_budget() -> None:
    runs = []
    for workers in (1, 2):
        with make_executor("local", workers=workers) as ex:
            runs.append(
                search_campaign(
                    ["cth"], 30, 5, CTX, ex, ["cruise_brake", "sinusoid"], progress=False
                )
            )
    a, b = runs
    assert a.records == b.records and a.specs == b.specs
    assert len(a.records["cth"]) == 30
    assert [s.family for s in a.specs["cth"]] == ["cruise_brake"] * 15 + ["sinusoid"] * 15
    assert a.specs["cth"][0].index == 0 and a.specs["cth"][14].index == 14


def _cut_in(cut_back: float, gap: float) -> ScenarioSpec:
    return ScenarioSpec(
        family="cut_in",
        params={
            "lead_speed": 10.0,
            "cut_time": 5.0,
            "cut_back": cut_back,
            "cut_speed": 10.0,
            "cut_accel": 0.0,
            "event": "none",
            "event_time": 0.0,
            "brake_rate": 1.0,
        },
        start=Start(gap=gap, speed=10.0, accel=0.0),
    )


def test_cut_ins_outside_the_invariant_are_told_apart() -> None:
    behind = run_job(Job("hybrid", CTX.config, _cut_in(cut_back=45.0, gap=40.0)))
    assert behind["collided"] and behind["outside_invariant"]
    assert score(behind, "min_gap") == OUTSIDE_PENALTY
    ahead = run_job(Job("hybrid", CTX.config, _cut_in(cut_back=5.0, gap=60.0)))
    assert not ahead["collided"] and not ahead["outside_invariant"]
    assert score(ahead, "min_gap") == ahead["min_gap"]


def test_worst_puts_collisions_first_and_outside_runs_last() -> None:
    def rec(collided: bool, gap: float, impact: float = 0.0, outside: bool = False) -> dict:
        return {
            "collided": collided,
            "min_gap": gap,
            "impact_speed": impact,
            "outside_invariant": outside,
        }

    records = [
        rec(False, 3.0),
        rec(True, -0.1, 2.0),
        rec(True, -5.0, 9.0, True),
        rec(True, -0.2, 5.0),
        rec(False, 0.5),
    ]
    assert worst(records, 5) == [3, 1, 4, 0, 2]
    assert worst(records, 2) == [3, 1]


def test_clopper_pearson_interval() -> None:
    n = 1000
    lo, hi = clopper_pearson(0, n)
    assert lo == 0.0 and hi == pytest.approx(1.0 - 0.025 ** (1.0 / n), rel=1e-9)
    lo, hi = clopper_pearson(n, n)
    assert lo == pytest.approx(0.025 ** (1.0 / n), rel=1e-9) and hi == 1.0
    lo, hi = clopper_pearson(10, 100)
    assert lo < 0.1 < hi


def test_cli_writes_the_summary_and_worst_cases_that_replay(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "camp"
    args = [
        "falsify",
        "--controller",
        "cth",
        "--controller",
        "safe",
        "--n",
        "10",
        "--seed",
        "4",
        "--out",
        str(out),
        "--workers",
        "1",
        "--quiet",
        "--worst",
        "2",
        "--families",
        "cruise_brake,sinusoid,cut_in",
    ]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["campaign"]["mode"] == "random"
    assert summary["campaign"]["families"] == ["cruise_brake", "sinusoid", "cut_in"]
    columns = load_records(out / "records.npz")
    assert list(columns) == ["cth", "safe"]
    records = [r for c in columns.values() for r in c]
    assert len(records) == 20
    for name in ("cth", "safe"):
        s = summary["controllers"][name]
        mine = [r for r in records if r["controller"] == name]
        assert s["scenarios"] == 10
        assert s["collisions"] == sum(r["collided"] for r in mine)
        assert s["min_gap"] == min(r["min_gap"] for r in mine)
        lo, hi = s["ci95"]
        assert 0.0 <= lo <= s["collision_rate"] <= hi <= 1.0
        assert len(s["worst"]) == 2
        for rel in s["worst"]:
            replay = read_scenario_file(out / rel)
            assert replay.config == Config()
            world = worlds.world(replay.spec, replay.config)  # the declared one (default)
            assert world is not None
            trace = safeacc.simulate(name, replay.spec.scenario(), replay.config, world)
            m = trace.metrics()
            assert m["collided"] == replay.outcome["collided"]
            assert m["min_gap"] == replay.outcome["min_gap"]  # the same run, bit for bit
            capsys.readouterr()
            sim_out = str(tmp_path / "replay")
            assert (
                main(
                    [
                        "simulate",
                        "--scenario-file",
                        str(out / rel),
                        "--controller",
                        name,
                        "--out",
                        sim_out,
                    ]
                )
                == 0
            )
            assert ": reproduced" in capsys.readouterr().out
    assert (out / "min_gap_hist.png").stat().st_size > 10_000


def test_cli_search_mode_has_no_confidence_interval(tmp_path: Path) -> None:
    out = tmp_path / "search"
    assert (
        main(
            [
                "falsify",
                "--controller",
                "idm",
                "--n",
                "12",
                "--search",
                "--seed",
                "1",
                "--out",
                str(out),
                "--workers",
                "1",
                "--quiet",
                "--families",
                "cut_in",
                "--objective",
                "min_ttc",
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["campaign"]["mode"] == "search"
    assert summary["campaign"]["objective"] == "min_ttc"
    s = summary["controllers"]["idm"]
    assert s["scenarios"] == 12 and s["ci95"] is None
    assert math.isfinite(s["min_gap"])


def test_bad_input_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ScenarioError, match="not JSON"):
        read_scenario_file(bad)
    bad.write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(ScenarioError, match="not a safeacc-scenario file"):
        read_scenario_file(bad)
    assert main(["simulate", "--scenario-file", str(bad), "--out", str(tmp_path)]) == 2
    assert "not a safeacc-scenario file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["falsify", "--n", "0", "--out", str(tmp_path), "--quiet"])
    assert exc.value.code == 2
    assert "argument --n: must be at least 1, got 0" in capsys.readouterr().err
    assert main(["falsify", "--families", "zigzag", "--out", str(tmp_path)]) == 2
    assert "unknown family 'zigzag'" in capsys.readouterr().err
    assert len(parameters("cut_in", CTX)) == 11


def test_robustness_margin_breaks_beyond_the_bounds_never_inside(tmp_path) -> None:
    """The margin search on the paper's idealisation (every bound declared 0): a small
    latency, gap error or lag beyond it already collides, the lead speed's error never
    does, and nothing collides inside the declared bounds."""
    from safeacc.core.config import load_config
    from safeacc.falsify import margin as falsify_margin
    from safeacc.sim.executors import make_executor
    from tests.conftest import REPO_ROOT

    config = load_config(REPO_ROOT / "examples" / "paper.toml")
    with make_executor("local", workers=1) as ex:
        m = falsify_margin.margin(
            config, [], ex, bounds=("latency", "gap_error", "actuator_lag", "lead_speed_error")
        )
    for bound in ("latency", "gap_error", "actuator_lag"):
        assert not m[bound]["collides_inside_the_bounds"]
        assert m[bound]["breaking_excess"] is not None, bound
        assert m[bound]["safe_excess"] < m[bound]["breaking_excess"]
        assert m[bound]["breaking_excess"] <= falsify_margin.MAX_FACTOR * m[bound]["unit"]
    assert m["lead_speed_error"]["breaking_excess"] is None
