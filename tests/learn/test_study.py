"""The held-out study: its scenarios, the per-run record, the summary and the
reproduction check."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from safeacc.control.learned import learned_hybrid, shipped_policy
from safeacc.core.config import Config
from safeacc.falsify.families import load_cycles
from safeacc.learn import leads, study
from safeacc.sim import scenarios
from safeacc.sim.simulation import simulate
from tests.control.test_learned import Reckless

CONFIG = Config()


def test_cases_cover_every_set_and_world_and_use_the_test_stream() -> None:
    cs = study.cases(CONFIG, (), n_families=12)
    by = {(c.set, c.world) for c in cs}
    assert by == {(s, w) for s in ("ccr", "families") for w in study.WORLDS}
    fam = [c for c in cs if c.set == "families" and c.world == "model"]
    assert len(fam) == 12
    assert all(c.spec is not None and c.spec.seed == leads.TEST_SEED for c in fam)
    assert len([c for c in cs if c.set == "ccr"]) == 2 * len(leads.ccr_scenarios())
    with pytest.raises(ValueError, match="sets must be"):
        study.cases(CONFIG, (), sets=("moon",))


def test_held_out_drive_cycles_only(drive_cycles: Path) -> None:
    cycles = load_cycles(drive_cycles)
    _, held = leads.split_cycles(cycles)
    cs = study.cases(CONFIG, cycles, n_families=24, sets=("cycles", "families"))
    whole = {c.scenario.name for c in cs if c.set == "cycles"}
    assert whole == {c.name for c in held}
    windows = [c.spec for c in cs if c.spec is not None and c.spec.family == "drive_cycle"]
    assert windows
    assert all(str(w.params["cycle"]) in whole for w in windows)


def test_ccr_scenarios_follow_the_protocol() -> None:
    ccr = leads.ccr_scenarios()
    assert len(ccr) == 30
    ccrs = next(s for s in ccr if s.name == "CCRs 50 km/h")
    assert ccrs.initial_ego_speed == pytest.approx(50 / 3.6)
    assert ccrs.initial_gap == pytest.approx(4.0 * 50 / 3.6)  # TTC 4 s
    assert ccrs.lead(10.0)[1] == 0.0


def test_override_shares_of_a_reckless_proposer() -> None:
    trace = simulate(learned_hybrid(CONFIG, Reckless()), scenarios.sudden_brake(6.0, 10.0, 8.0),
                     CONFIG)  # fmt: skip
    replaced, capped = study.override_shares(trace)
    assert 0.0 < capped <= replaced <= 1.0
    assert study.starts_inside(trace)


def test_a_small_study_runs_and_the_switch_keeps_learned_hybrid_safe(tmp_path: Path) -> None:
    result = study.run(CONFIG, (), shipped_policy(), n_families=6, workers=1, sets=("families",))
    summary = result["summary"]
    assert set(summary) == {"families/model", "families/declared"}
    for cell in summary.values():
        assert cell["runs"] == 6
        for c in ("learned-hybrid", "hybrid"):
            assert cell[c]["collisions_inside_invariant"] == 0
            assert 0.0 <= cell[c]["capped_share"] <= cell[c]["replaced_share"] <= 1.0
    assert len(result["records"]) == 2 * 6 * len(study.CONTROLLERS)
    assert np.isfinite(result["inference"]["cpu_us"])
    study.write(result, tmp_path)
    loaded = study.load_summary(tmp_path / "study.json")
    assert study.compare(summary, loaded) == [] and loaded.keys() == summary.keys()
    assert "learned-hybrid" in (tmp_path / "study.md").read_text()
    assert (tmp_path / "study.png").stat().st_size > 0
    assert study.compare(summary, summary) == []
    worse = copy.deepcopy(summary)
    worse["families/model"]["learned"]["collisions"] += 3
    worse["families/model"]["learned-hybrid"]["collisions_inside_invariant"] = 1
    bad = study.compare(summary, worse)
    assert any("learned: collisions" in b for b in bad)
    assert any("inside the invariant" in b for b in bad)


def test_cli_learn_study_refuses_missing_weights(tmp_path: Path, capsys) -> None:
    from safeacc.cli.main import main

    assert main(["learn-study", "--weights", str(tmp_path / "none.npz"), "--out",
                 str(tmp_path / "out")]) == 2  # fmt: skip
    assert "no trained weights" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
