"""The batched backend of ``safeacc falsify``: agreement with the one-by-one backend (in
the model's world and in declared worlds), replayable worst cases, determinism, bad
input, the families' numpy leads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from safeacc.cli.main import main
from safeacc.core.config import Config, load_config
from safeacc.falsify import worlds
from safeacc.falsify.batch import (
    BATCH_CHUNK,
    BATCHABLE,
    MIN_BATCH,
    MIN_SPLIT,
    Records,
    batch_size,
    random_parts,
)
from safeacc.falsify.campaign import Job, outside_invariant, random_campaign, run_job
from safeacc.falsify.families import (
    FAMILIES,
    PARAMETRIC,
    Context,
    PhasedSinusoid,
    ScenarioSpec,
    load_cycles,
    sample,
)
from safeacc.falsify.report import read_scenario_file
from safeacc.sim.batch.compare import perturbed_runs, tie_aligned_run
from safeacc.sim.batch.leads import lead_grid
from safeacc.sim.batch.simulation import simulate_batch
from safeacc.sim.executors import make_executor
from safeacc.sim.simulation import simulate
from tests.conftest import REPO_ROOT

CTX = Context(Config())
REALISTIC = load_config(REPO_ROOT / "examples" / "realistic_brakes.toml")
DECLARED = Context(REALISTIC, (), worlds.params(REALISTIC))
"""Declared worlds with a range in every coordinate (grades of +-6 %, tyres of 8-9 m/s^2)."""
DECLARED_CONTROLLERS = ["mpc", "safe", "hybrid"]
GAP_TOLERANCE = 0.01
"""[m]: the batched simulator's min gaps agree with the one-by-one's within 1 cm."""


@pytest.fixture(scope="module")
def both() -> dict[str, object]:
    """40 scenarios of every parametric family, mpc, safe and hybrid, on both backends."""
    out = {}
    with make_executor("local", workers=1) as ex:
        for backend in ("batch", "single"):
            out[backend] = random_campaign(
                list(BATCHABLE), 40, 11, CTX, ex, PARAMETRIC, progress=False, backend=backend
            )
    return out


@pytest.fixture(scope="module")
def both_declared() -> dict[str, object]:
    """30 scenarios in declared worlds (each lag kind, grades, weaker tyres, every sensor
    kind), mpc, safe and hybrid, on both backends."""
    out = {}
    with make_executor("local", workers=2) as ex:
        for backend in ("batch", "single"):
            out[backend] = random_campaign(
                DECLARED_CONTROLLERS, 30, 12, DECLARED, ex, PARAMETRIC, progress=False,
                backend=backend,
            )  # fmt: skip
    return out


def test_batch_and_single_backends_agree(both: dict) -> None:
    batch, single = both["batch"], both["single"]
    assert batch.backends == dict.fromkeys(BATCHABLE, "batch")
    assert single.backends == dict.fromkeys(BATCHABLE, "single")
    collisions = 0
    for c in BATCHABLE:
        assert isinstance(batch.records[c], Records) and len(batch.records[c]) == 40
        for i, (b, s) in enumerate(zip(batch.records[c], single.records[c], strict=True)):
            assert b.keys() == s.keys()
            assert batch.specs[c][i] == single.specs[c][i]
            for key in ("controller", "family", "seed", "index", "collided", "outside_invariant"):
                assert b[key] == s[key], (c, i, key)
            assert b["min_gap"] == pytest.approx(s["min_gap"], abs=GAP_TOLERANCE), (c, i)
            assert b["duration"] == pytest.approx(s["duration"], abs=1e-9)
            assert b["impact_speed"] == pytest.approx(s["impact_speed"], abs=0.01)
            assert b["min_ttc"] == pytest.approx(s["min_ttc"], rel=1e-3)
            collisions += b["collided"]
    assert collisions > 0  # the campaign has collisions (the MPC's, the cut-ins') to compare
    assert sum(r["outside_invariant"] for r in batch.records["hybrid"]) > 0


def test_batch_and_single_backends_agree_in_declared_worlds(both_declared: dict) -> None:
    """Per scenario the agreement of docs/batch.md, in worlds whose every coordinate is
    drawn (the batched simulator's lags and roads): the same collision and invariant
    outcomes and min gaps within 1 cm, or, where a tie or the closed loop separated the
    runs, within the one-by-one simulator's own spread (:func:`_within_spread`).  The
    min time-to-collision is not compared: it often falls after such a separation (the
    MPC riding its speed bound), where no two runs agree on it."""
    batch, single = both_declared["batch"], both_declared["single"]
    assert batch.backends == dict.fromkeys(DECLARED_CONTROLLERS, "batch")
    assert single.backends == dict.fromkeys(DECLARED_CONTROLLERS, "single")
    close = 0
    for c in DECLARED_CONTROLLERS:
        for i, (b, s) in enumerate(zip(batch.records[c], single.records[c], strict=True)):
            spec = batch.specs[c][i]
            assert spec == single.specs[c][i]
            assert [b[k] for k in ("controller", "family", "seed", "index")] == [
                s[k] for k in ("controller", "family", "seed", "index")
            ]
            same = [b[k] == s[k] for k in ("collided", "outside_invariant")]
            if all(same) and abs(b["min_gap"] - s["min_gap"]) <= GAP_TOLERANCE:
                close += 1
                continue
            assert _within_spread(c, spec, b), (c, i, b, s)
    assert close >= 0.8 * 3 * 30  # most agree without the spread
    specs = batch.specs["hybrid"]
    assert {s.params[worlds.PREFIX + "lag"] for s in specs} == set(worlds.LAGS)
    assert len({s.params[worlds.PREFIX + "grade"] for s in specs}) == len(specs)


def _within_spread(controller: str, spec: ScenarioSpec, record: dict) -> bool:
    """The batched ``record``'s collision and invariant outcomes among those of the
    one-by-one runs of ``spec`` (the run, its runs from initial gaps 1 µm / 1 nm apart,
    and for the Hybrid the run resolving each tie as the batch does), its min gap within
    their min gaps +-1 cm (safeacc.sim.batch.compare)."""
    config = DECLARED.config
    scenario, world = spec.scenario(), worlds.world(spec, config)
    assert world is not None
    runs = [simulate(controller, scenario, config, world)]
    runs += perturbed_runs(controller, scenario, config, world)
    if controller == "hybrid":
        alone = simulate_batch(controller, [scenario], config, [world], record=True)
        runs.append(tie_aligned_run(scenario, config, world, alone, 0))
    gaps = [float(r.gap.min()) for r in runs]
    return (
        record["collided"] in {r.collided for r in runs}
        and record["outside_invariant"] in {outside_invariant(r, spec) for r in runs}
        and min(gaps) - GAP_TOLERANCE <= record["min_gap"] <= max(gaps) + GAP_TOLERANCE
    )


def test_records_as_columns_are_the_records() -> None:
    rows = [
        {
            "controller": "cth",
            "family": fam,
            "seed": 3,
            "index": i,
            "collided": i == 1,
            "collision_time": 4.25 if i == 1 else None,
            "impact_speed": 2.5 if i == 1 else 0.0,
            "min_gap": -0.1 if i == 1 else 7.0 + i,
            "min_ttc": float("inf") if i == 2 else 1.5,
            "outside_invariant": i == 2,
            "duration": 60.0,
        }
        for i, fam in enumerate(("cut_in", "sinusoid", "cut_in"))
    ]
    cols = Records.from_rows("cth", rows, PARAMETRIC)
    assert list(cols) == rows and cols[1] == rows[1] and cols[-1] == rows[-1]
    assert Records.concat([cols, cols])[3:] == rows
    with pytest.raises(IndexError):
        cols[3]


def test_batch_worst_cases_replay_one_by_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "camp"
    args = ["falsify", "--world", "model", "--controller", "mpc", "--controller", "hybrid",
            "--n", "24",
            "--seed", "4", "--out", str(out), "--workers", "1", "--quiet", "--worst", "2",
            "--families", "cruise_brake,sinusoid,cut_in"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["campaign"]["backend"] == "batch"
    for name in ("mpc", "hybrid"):
        s = summary["controllers"][name]
        assert s["backend"] == "batch" and s["scenarios"] == 24
        assert s["worst_replay_collision_mismatches"] == 0
        for rel, rep in zip(s["worst"], s["worst_replays"], strict=True):
            assert rep["file"] == rel
            assert rep["collided_batch"] == rep["collided_one_by_one"]
            assert rep["min_gap_difference"] <= GAP_TOLERANCE
            doc = read_scenario_file(out / rel)
            assert doc.outcome["min_gap"] == rep["min_gap_one_by_one"]
            capsys.readouterr()
            sim = ["simulate", "--scenario-file", str(out / rel), "--controller", name,
                   "--out", str(tmp_path / "replay")]  # fmt: skip
            assert main(sim) == 0
            assert ": reproduced" in capsys.readouterr().out


@pytest.mark.parametrize("ctx", [CTX, DECLARED], ids=["model", "declared"])
def test_batched_records_do_not_depend_on_the_workers(ctx: Context) -> None:
    runs = []
    for workers in (1, 2):
        with make_executor("local", workers=workers) as ex:
            camp = random_campaign(
                ["hybrid", "mpc"], 30, 8, ctx, ex, PARAMETRIC, progress=False, chunk=10
            )
            runs.append(camp.records)
    assert runs[0] == runs[1]
    assert runs[0]["hybrid"][29]["index"] == 29


def test_bad_backend_and_batch_size_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["falsify", "--backend", "gpu", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "argument --backend: invalid choice: 'gpu'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["falsify", "--batch-size", "0", "--n", "2", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "argument --batch-size: must be at least 1, got 0" in capsys.readouterr().err
    with make_executor("local", workers=1) as ex:
        with pytest.raises(ValueError, match="unknown backend 'gpu'; expected one of batch"):
            random_campaign(["hybrid"], 2, 0, CTX, ex, PARAMETRIC, progress=False, backend="gpu")
        with pytest.raises(ValueError, match="learned-hybrid, acc only, not cth"):
            list(random_parts(["hybrid", "cth"], 2, 0, CTX, ex, PARAMETRIC))


def test_baselines_stay_one_by_one_under_the_batch_backend() -> None:
    with make_executor("local", workers=1) as ex:
        camp = random_campaign(["hybrid", "cth"], 3, 2, CTX, ex, PARAMETRIC, progress=False)
    assert camp.backends == {"hybrid": "batch", "cth": "single"}
    one_by_one = [run_job(Job("cth", CTX.config, sample(2, i, CTX, PARAMETRIC))) for i in range(3)]
    assert list(camp.records["cth"]) == one_by_one


def test_family_leads_on_the_grid_equal_lead(drive_cycles: Path) -> None:
    ctx = Context(Config(), load_cycles(drive_cycles))
    t = np.arange(0, 1500) * 0.1
    kinds = set()
    for i in range(60):
        scenario = sample(5, i, ctx, list(FAMILIES)).scenario()
        kinds.add(type(scenario).__name__)
        want = np.array([scenario.lead(float(x)) for x in t])
        np.testing.assert_allclose(lead_grid(scenario, t), want, rtol=0.0, atol=1e-9)
    assert kinds == {"PhasedSinusoid", "LeadProfile", "CutIn", "BrakeToStop", "InstantStop"}


def test_a_subclass_overriding_lead_is_not_sampled_by_its_parents_formulas() -> None:
    class Shifted(PhasedSinusoid):
        def lead(self, t: float) -> tuple[float, float, float]:
            pos, speed, accel = PhasedSinusoid.lead(self, t)
            return pos + 1.0, speed, accel

    s = Shifted(name="shifted", duration=10.0, amplitude=2.0, period=5.0, base_speed=10.0)
    t = np.arange(0, 50) * 0.1
    want = [s.lead(float(x))[0] for x in t]
    np.testing.assert_array_equal(lead_grid(s, t)[:, 0], want)
    assert not np.allclose(PhasedSinusoid.lead_grid(s, t)[:, 0], want)  # the parent's


def test_the_default_batch_size_gives_every_worker_a_batch() -> None:
    """At least MIN_SPLIT batches once the campaign has MIN_SPLIT * MIN_BATCH scenarios
    (the issue's 5,000 on 2 workers: 8 batches, not 1), never more than BATCH_CHUNK per
    batch, one batch for a small campaign; the same on any number of workers."""
    assert batch_size(5000, BATCH_CHUNK) == 625
    assert batch_size(1_000_000, BATCH_CHUNK) == BATCH_CHUNK
    assert batch_size(30, BATCH_CHUNK) == MIN_BATCH >= 30
    assert batch_size(5000, 100) == 100  # an explicit smaller batch is kept
    for n in (2000, 2001, 40_000, 39_999):
        assert -(-n // batch_size(n, BATCH_CHUNK)) >= MIN_SPLIT
