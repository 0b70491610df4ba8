"""The proofs: every obligation holds for the shipped configurations; the negative
controls and mutants are caught; unknown is never a pass."""

from __future__ import annotations

import dataclasses
import json
import math
from fractions import Fraction

import pytest
import z3

from safeacc import Config, ConfigError
from safeacc.cli.main import main
from safeacc.core import hybrid, safe_controller, switch, uncertainty, vmax
from safeacc.core.config import load_config
from safeacc.core.numeric import FLOAT
from safeacc.proofs import (
    COUNTEREXAMPLE,
    PROVED,
    UNKNOWN,
    Obligation,
    closed_loop,
    controller,
    glue,
    negative,
    prove,
    run_all,
)
from safeacc.proofs import world as proof_world_module
from safeacc.proofs.core import VACUOUS, Query
from safeacc.proofs.symbols import exp_neg_enclosure, fresh_ops
from tests.conftest import REPO_ROOT

ROOT = REPO_ROOT
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))


def _by_number(results):
    return {r.number: r for r in results}


@pytest.fixture(scope="module")
def default_results():
    return _by_number(run_all(Config()))


def test_every_obligation_passes_on_the_defaults(default_results):
    failed = {
        n: (r.status, r.reason, r.counterexample)
        for n, r in default_results.items()
        if not r.passed
    }
    assert not failed
    assert len(default_results) >= 31
    assert default_results["4c"].status == COUNTEREXAMPLE  # documented, expected
    assert all(r.status == PROVED for n, r in default_results.items() if n != "4c")
    assert all(r.assumptions == "satisfiable" for r in default_results.values())


@pytest.mark.slow
@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_every_obligation_passes_on_every_example(path):
    results = run_all(load_config(path))
    assert all(r.passed for r in results), [(r.number, r.status) for r in results if not r.passed]


def _outcome(results, values=True):
    return [(r.number, r.status, r.assumptions, values and r.counterexample) for r in results]


def test_parallel_proving_gives_the_results_of_one_process():
    """``safeacc prove --jobs 2``: the same obligations, in the same order, with the same
    outcomes as one process, and the same counterexamples on every run (each obligation
    in a fresh fork); with ``fail_fast`` it stops after the first failure in order."""
    cfg = Config()
    two = run_all(cfg, only="4", jobs=2)
    assert _outcome(run_all(cfg, only="4", jobs=2)) == _outcome(two)  # (before z3 runs here)
    assert _outcome(two, values=False) == _outcome(run_all(cfg, only="4"), values=False)
    assert any(r.counterexample for r in two)  # 4c's, compared by value above
    bad = cfg.replace(safe={"vmax_model": "ideal"})
    one, par = run_all(bad, fail_fast=True), run_all(bad, fail_fast=True, jobs=2)
    assert _outcome(par, values=False) == _outcome(one, values=False)
    assert not one[-1].passed and all(r.passed for r in one[:-1])


def test_ideal_vmax_is_unsafe_with_lag_and_the_replay_collides():
    cfg = Config().replace(safe={"vmax_model": "ideal"})
    results = _by_number(run_all(cfg, only="5l"))
    r = results["5l"]
    assert r.status == COUNTEREXAMPLE and not r.passed
    cex = r.counterexample
    assert cex["d0"] > 0 and cex["v0"] >= 0
    # the request passed the ideal rule although its reach is beyond the gap
    assert cex["v0"] < math.sqrt(2 * cfg.safe.emergency_brake * cex["d0"])
    assert cex["reach"] >= cex["d0"]
    assert "COLLISION" in r.replay


def test_emergency_brake_beyond_the_vehicle_is_refused_and_unsafe():
    with pytest.raises(ConfigError) as exc:
        Config().replace(safe={"emergency_brake": 14.0})
    assert exc.value.key == "safe.emergency_brake"
    base = Config()
    bad = dataclasses.replace(base, safe=dataclasses.replace(base.safe, emergency_brake=14.0))
    results = _by_number(run_all(bad, only="5"))
    # the vehicle brakes at 12 m/s^2 where the controller counts on 14
    assert results["5i"].status == COUNTEREXAMPLE


IDEAL = ROOT / "examples" / "paper.toml"
NEGATIVE_AMOUNTS = {
    "latency": 0.1,
    "gap_error": 0.5,
    "ego_speed_error": 0.5,
    "ego_accel_error": 2.0,
    "actuator_lag": 0.2,
    "actuator_lag_min": 0.2,
    "grade": 0.1,
    "brake": 4.0,
}
"""How far the world exceeds each bound the paper's idealisation declares as 0 (the lag
range a point); chosen so the boundary replay collides (a smaller excess is refuted by
the proofs as well, but the reach bound's slack can absorb it in the replay)."""


@pytest.mark.parametrize("bound", sorted(NEGATIVE_AMOUNTS))
def test_negative_control_each_bound_declared_zero_is_refuted_and_collides(bound):
    cfg = load_config(IDEAL)
    c = negative.control(cfg, bound, NEGATIVE_AMOUNTS[bound])
    assert c.refuted, [(r.number, r.status) for r in c.results]
    assert c.collided, c.replay
    proved_in_the_declared_world = negative.control(cfg, bound, 0.0)
    assert not proved_in_the_declared_world.refuted
    assert not proved_in_the_declared_world.collided


def test_negative_control_lead_speed_error_does_not_matter_to_safety():
    """v_max assumes the lead may stop dead: the lead speed's error enters no safety
    obligation, and the boundary replay keeps a positive gap."""
    c = negative.control(load_config(IDEAL), "lead_speed_error", 2.0)
    assert not c.refuted and all(r.status == PROVED for r in c.results)
    assert not c.collided


BOUNDED_LEAD = ROOT / "examples" / "bounded_lead.toml"


@pytest.mark.parametrize(
    ("number", "change"),
    [
        ("5g", {"lead_speed_error": Fraction(1)}),  # the lead speed read 1 m/s too high
        ("5g", {"lead_brake": Fraction(11)}),  # the car ahead brakes harder than declared
        ("7a", {"lead_brake": Fraction(11)}),
        ("5p", {"lead_brake": Fraction(7)}),  # more gently than the ego's 8 m/s^2
    ],
)
def test_a_world_beyond_the_declared_lead_brake_is_refuted(number, change):
    """examples/bounded_lead.toml credits the car ahead's stopping distance at 10 m/s^2:
    each obligation that rests on that bound (or on the lead speed's error, which it
    makes matter) has a counterexample in a world beyond it, and proves in the declared."""
    cfg = load_config(BOUNDED_LEAD)
    declared = proof_world_module.World.declared(cfg)
    build = {
        "5g": controller.bounds_sound,
        "7a": glue.propagated,
        "5p": closed_loop.gap_barrier,
    }[number]
    for world, status in ((declared, PROVED), (dataclasses.replace(declared, **change), None)):
        ob = Obligation(number, "lead", lambda c, w=world: build(c, w))
        result = prove(ob, cfg)
        assert result.status == (status or COUNTEREXAMPLE), result.reason


def test_a_lead_brake_below_the_egos_rate_fails_the_gap_barrier():
    """Declared past the configuration's check (b_L = 6 m/s^2 below b = 8): obligation 5p
    has its counterexample (a harder-braking ego closes the gap before both stop)."""
    cfg = load_config(BOUNDED_LEAD)
    weak = dataclasses.replace(cfg.uncertainty, lead_brake_max=6.0)
    bad = dataclasses.replace(cfg, uncertainty=weak)
    results = _by_number(run_all(bad, only="5p"))
    assert results["5p"].status == COUNTEREXAMPLE


def test_the_lead_speed_error_matters_once_the_lead_brake_is_bounded():
    c = negative.control(load_config(BOUNDED_LEAD), "lead_speed_error", 1.0)
    assert c.refuted, [(r.number, r.status) for r in c.results]


def test_vacuous_assumptions_are_a_failure(monkeypatch):
    """Issue 7, 8: with the exp enclosure's bounds crossed (an empty interval) every claim
    would follow; prove must say the obligation is vacuous."""
    real = proof_world_module.exp_neg_enclosure

    def swapped(x, terms=30):  # an empty enclosure: lower bound above the upper one
        lo, hi = real(x, terms)
        return hi + 1, lo - 1

    monkeypatch.setattr(proof_world_module, "exp_neg_enclosure", swapped)
    r = _by_number(run_all(Config(), only="5a"))["5a"]
    assert r.status == VACUOUS and not r.passed
    assert r.assumptions == "unsatisfiable" and "contradict" in r.reason


def test_case_index_out_of_range_is_a_failed_obligation():
    """Issue 7, 8: on floats an index outside range(count) raises; on z3 it must fail."""

    def build(config):
        ops = fresh_ops()
        (i,) = z3.Reals("i")
        value = ops.cases(i, 3, lambda k: (10, 20, 30)[k])
        return Query(ops, [i >= 0], value >= 10, {"i": i})

    r = prove(Obligation("t", "cases", build), Config())
    assert not r.passed and "index out of range" in r.reason
    with pytest.raises(ValueError, match="outside"):
        FLOAT.cases(3, 3, lambda k: k)


def test_switch_without_the_guard_is_caught(monkeypatch):
    monkeypatch.setattr(switch, "switch", switch.paper_rules)
    results = _by_number(run_all(Config(), only="4"))
    assert results["4d"].status == COUNTEREXAMPLE
    cex = results["4d"].counterexample
    assert cex["output"] > cex["v_max"]


def test_mutant_switch_returning_v_mpc_makes_prove_fail(monkeypatch, capsys):
    monkeypatch.setattr(switch, "switch", lambda v_mpc, v_safe, v_max, ops: (v_mpc, switch.MPC))
    assert main(["prove", "--only", "4"]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "4d" in out


def test_mutant_flipped_ladder_guard_makes_prove_fail(monkeypatch):
    def mutant(level, gap, bounds_b, bounds_d, ops):
        top = len(bounds_b) - 1

        def from_level(i):
            drop = 0
            for j in range(1, i):
                drop = ops.ite(gap >= bounds_b[j], j, drop)
            climb = ops.ite(gap <= bounds_d[i + 1], i + 1, i) if i < top else i  # flipped
            return ops.ite(gap < bounds_b[i], drop, climb)

        return ops.cases(level, top + 1, from_level)

    monkeypatch.setattr(safe_controller, "level_step", mutant)
    results = _by_number(run_all(Config(), only="3b"))
    assert results["3b"].status == COUNTEREXAMPLE


def test_mutant_without_emergency_braking_makes_prove_fail(monkeypatch):
    real_decide = hybrid.decide

    def mutant(p, level, pending, m, v_mpc, u_mpc, ok, ops, age=0.0):
        d = real_decide(p, level, pending, m, v_mpc, u_mpc, ok, ops, age=age)
        # the chosen request, never the emergency brake
        top = p.vmax.max_accel
        chosen = ops.min(ops.max(ops.ite(d.emergency, u_mpc, d.accel), -p.vmax.brake), top)
        return d._replace(accel=chosen)

    monkeypatch.setattr(hybrid, "decide", mutant)
    results = _by_number(run_all(Config(), only="5c"))
    assert results["5c"].status == COUNTEREXAMPLE


def test_mutant_glue_dropping_positive_acceleration_makes_prove_fail(monkeypatch):
    """Issue 7, 8: min(ego_accel, 0) instead of the measured acceleration in the glue."""
    real_measured = uncertainty.measured

    def mutant(obs, ops=FLOAT):
        m = real_measured(obs, ops)
        return m._replace(ego_accel=ops.min(m.ego_accel, 0.0))

    monkeypatch.setattr(uncertainty, "measured", mutant)
    results = _by_number(run_all(Config(), only="5g"))
    assert results["5g"].status == COUNTEREXAMPLE


def test_mutant_vmax_formula_makes_prove_fail(monkeypatch):
    """Issue 7, 8: a v_max formula mutated (here: the lag term dropped) must be caught by
    the obligations that say what v_max means, although safety is enforced by the test."""
    real_v_max = vmax.v_max

    def mutant(bounds, speed, p, ops=FLOAT):
        return (
            real_v_max(bounds, speed, p, ops) + (ops.max(bounds.accel, -p.brake) + p.brake) * p.tau
        )

    monkeypatch.setattr(vmax, "v_max", mutant)
    results = _by_number(run_all(Config(), only="6a"))
    assert results["6a"].status == COUNTEREXAMPLE


@pytest.mark.parametrize(("margin", "status"), [(0.0, COUNTEREXAMPLE), (1e-12, COUNTEREXAMPLE),
                                                 (3e-10, PROVED), (1e-9, PROVED)])  # fmt: skip
def test_rounding_margin_is_needed_and_has_slack(monkeypatch, margin, status):
    """Issue 7, 8: without a rounding margin (or with one far below the float error) 6c
    finds a state where the float test passes and the exact one fails; the shipped 1 nm
    (and 0.3 nm) is proved (tools/mutants_open.toml lists the margin's mutants)."""
    monkeypatch.setattr(vmax, "ROUNDING_MARGIN", margin)
    assert _by_number(run_all(Config(), only="6c"))["6c"].status == status


def test_unknown_is_a_failure_never_a_pass():
    # Fermat's last theorem for n = 3 over the integers: z3 cannot decide it, and must
    # say so (unknown / timeout) rather than pass.
    def build(config):
        x, y, z = z3.Ints("x y z")
        claim = x * x * x + y * y * y != z * z * z
        return Query(fresh_ops(), [x > 0, y > 0, z > 0], claim, {})

    r = prove(Obligation("t", "undecidable", build), Config(), timeout_s=0.5)
    assert r.status == UNKNOWN
    assert not r.passed
    assert r.reason


def test_square_root_of_a_negative_is_not_vacuous():
    def build(config):
        ops = fresh_ops()
        (x,) = z3.Reals("x")
        root = ops.sqrt(x)  # no assumption that x >= 0
        return Query(ops, [], root >= 0, {"x": x})

    r = prove(Obligation("t", "sqrt", build), Config())
    assert not r.passed
    assert "negative" in r.reason


def test_proved_functions_refuse_non_finite_inputs():
    """Issue 7, 8: NaN must not read as braking (FloatOps.max(nan, -b) was -b)."""
    assert math.isnan(FLOAT.max(math.nan, -12.0)) and math.isnan(FLOAT.min(-12.0, math.nan))
    p = hybrid.DecisionParams.from_config(Config())
    good = uncertainty.Measured(20.0, 10.0, 0.0, 10.0)
    for i, name in enumerate(uncertainty.Measured._fields):
        bad = good._replace(**{name: math.nan})
        with pytest.raises(ValueError, match=name):
            hybrid.decide(p, 0, p.initial_pending(), bad, 10.0, 0.0, True)
        assert i >= 0
    with pytest.raises(ValueError, match="v_mpc"):
        hybrid.decide(p, 0, p.initial_pending(), good, math.inf, 0.0, True)


@pytest.mark.parametrize(
    "x", [Fraction(1, 3), Fraction(1, 2), Fraction(1), Fraction(5, 2), Fraction(30)]
)
def test_exp_enclosure_is_certified(x):
    lo, hi = exp_neg_enclosure(x)
    assert 0 < lo < hi
    assert float(lo) <= math.exp(-float(x)) <= float(hi)
    assert float(hi - lo) < 1e-12 * math.exp(-float(x)) + 1e-300


def test_cli_json_and_exit_code(tmp_path):
    out = tmp_path / "proofs.json"
    assert main(["prove", "--json", str(out), "--only", "4"]) == 0
    data = json.loads(out.read_text())
    assert {d["number"] for d in data} == {"4a", "4b", "4c", "4d", "4e"}
    assert all(d["passed"] for d in data)
    assert all(d["assumptions"] == "satisfiable" for d in data)
    assert main(["prove", "--only", "9z"]) == 2
