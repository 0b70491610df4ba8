"""The sensitivity (issue 9.5) and robustness (issue 7.7) studies: the configurations and
controllers they build are the ones they describe, and their summaries count right."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from safeacc import Config, Observation, load_config
from safeacc.control.controllers import MPCController
from safeacc.core.config import UncertaintyConfig
from safeacc.paper import report, robustness, sensitivity
from safeacc.paper.evaluate import describe
from tests.conftest import REPO_ROOT

REPO = REPO_ROOT
PAPER = load_config(REPO / "examples" / "paper.toml")


# --- sensitivity -------------------------------------------------------------------------


def test_lead_accel_override_is_the_mpc_seeing_that_lead_accel() -> None:
    cfg = Config()
    obs = Observation(gap=25.0, ego_speed=15.0, ego_accel=0.5, lead_speed=14.0, lead_accel=1.5)
    wrapped = sensitivity.LeadAccelMPC(-3.0)(cfg)
    direct = MPCController(cfg)
    for _ in range(3):
        got = wrapped.step(obs)
        want = direct.step(dataclasses.replace(obs, lead_accel=-3.0))
        assert got.accel_request == want.accel_request and got.v_mpc == want.v_mpc
    plain = MPCController(cfg).step(obs)
    assert plain.accel_request != got.accel_request  # the override changes the plan
    wrapped.reset()
    assert (
        wrapped.step(obs).accel_request
        == MPCController(cfg).step(dataclasses.replace(obs, lead_accel=-3.0)).accel_request
    )


def test_model_mpc_keeps_its_model_whatever_the_plant() -> None:
    make = sensitivity.ModelMPC(PAPER)
    ctrl = make(sensitivity.with_lag(PAPER, 0.6))
    assert isinstance(ctrl, MPCController) and ctrl.config == PAPER


def test_with_lag_moves_a_point_range_and_widens_a_range() -> None:
    point = sensitivity.with_lag(PAPER, 0.5)
    assert point.vehicle.actuator_lag == 0.5
    assert point.uncertainty.actuator_lag_min == point.uncertainty.actuator_lag_max == 0.5
    wide = sensitivity.with_lag(Config(), 0.8)
    assert (wide.uncertainty.actuator_lag_min, wide.uncertainty.actuator_lag_max) == (0.2, 0.8)
    assert sensitivity.with_lag(Config(), 0.4).uncertainty == Config().uncertainty


def test_variants_vary_one_assumption_each() -> None:
    vs = sensitivity.variants(PAPER)
    assert vs[0].parameter == "baseline" and vs[0].config == PAPER and vs[0].make is None
    names = [v.name for v in vs]
    assert len(names) == len(set(names))
    for v in vs:
        if v.parameter == "u_min":
            assert v.config == PAPER.replace(mpc={"min_accel": v.config.mpc.min_accel})
        elif v.parameter == "onset":
            assert v.config == PAPER and v.make is None and v.onset != 0
        elif v.parameter == "lag":
            assert v.config == sensitivity.with_lag(PAPER, v.config.vehicle.actuator_lag)
            assert v.make is None
        elif v.parameter == "plant_lag":
            assert v.make == sensitivity.ModelMPC(PAPER)
            assert v.config.vehicle.actuator_lag != PAPER.vehicle.actuator_lag
        elif v.parameter == "lead_accel":
            assert v.config == PAPER
            assert (
                v.make is None
                if v.value == "measured"
                else isinstance(v.make, sensitivity.LeadAccelMPC)
            )
    params = {v.parameter for v in vs}
    assert params == {"baseline", "u_min", "onset", "lag", "plant_lag", "lead_accel",
                      "u_min x lag"}  # fmt: skip


def test_build_jobs_runs_the_mpc_on_the_27_scenarios_per_variant() -> None:
    jobs = sensitivity.build_jobs(PAPER)
    vs = sensitivity.variants(PAPER)
    assert len(jobs) == 27 * len(vs)
    assert {j.controller for j in jobs} == {"mpc"} and {j.study for j in jobs} == {"sensitivity"}
    onset = [j for j in jobs if j.variant == "onset = 1.5 T"]
    assert all(j.scenario.brake_time == 1.5 * j.scenario.period for j in onset)
    assert all(j.scenario.kind == "out_of_nominal" for j in jobs)


def _fake_records(config: Config, collide: dict[str, set[tuple[float, float, float]]]) -> list:
    """Records of the study's jobs without simulating: ``collide[variant]`` holds the
    (A, T, rate) that collide."""
    out: list[dict[str, Any]] = []
    for j in sensitivity.build_jobs(config):
        s = j.scenario
        hit = (s.amplitude, s.period, s.brake_rate) in collide.get(j.variant, set())
        out.append({
            "study": j.study, "variant": j.variant, "controller": "mpc", "reading": "absolute",
            "scenario": describe(s),
            "metrics": {"collided": hit, "collision_time": 40.5 if hit else None},
        })  # fmt: skip
    return out


def test_summary_counts_and_the_match_with_the_paper() -> None:
    paper_like = {(12.0, 30.0, 8.0), (12.0, 30.0, 12.0), (9.0, 30.0, 12.0)}
    records = _fake_records(PAPER, {"u_min = -7 m/s^2": paper_like,
                                    "baseline": {(9.0, 20.0, 12.0)}})  # fmt: skip
    rows = {r.variant.name: r for r in sensitivity.summarise(PAPER, records)}
    assert rows["u_min = -7 m/s^2"].counts == {4.0: 0, 8.0: 1, 12.0: 2}
    assert rows["u_min = -7 m/s^2"].matches_paper
    assert rows["baseline"].counts == {4.0: 0, 8.0: 0, 12.0: 1}
    assert not rows["baseline"].matches_paper
    assert rows["u_min = -7 m/s^2"].collisions[12.0] == [(9.0, 30.0, 40.5), (12.0, 30.0, 40.5)]
    text = "\n".join(report.sensitivity_lines(records, PAPER))
    assert "| u_min | -7 m/s^2 | 0 / 1 / 2 | **yes** |" in text
    assert "the paper's three counts together: u_min = -7 m/s^2;" in text


# --- robustness --------------------------------------------------------------------------


def test_idealisation_and_default_bounds_are_what_they_say() -> None:
    for base in (PAPER, Config()):
        ideal = robustness.idealisation(base)
        u = ideal.uncertainty
        assert all(getattr(u, k) == 0.0 for k in robustness.ERRORS)
        assert u.actuator_lag_min == u.actuator_lag_max == base.vehicle.actuator_lag
        assert dataclasses.replace(ideal, uncertainty=base.uncertainty) == base
        # the measurement, latency and lag bounds are the defaults', the car's brakes stay
        bounds = robustness.default_bounds(base).uncertainty
        assert bounds == dataclasses.replace(
            UncertaintyConfig(),
            brake_min=base.uncertainty.brake_min,
            grade_min=base.uncertainty.grade_min,
            grade_max=base.uncertainty.grade_max,
        )
    ideal = robustness.idealisation(Config()).uncertainty
    assert ideal == dataclasses.replace(PAPER.uncertainty, brake_min=ideal.brake_min)


def test_each_bound_alone_differs_from_the_idealisation_by_that_bound() -> None:
    configs = robustness.configurations(PAPER)
    labels = [label for label, _ in configs]
    assert labels[:2] == [robustness.IDEALISATION, robustness.DEFAULT_BOUNDS]
    assert len(configs) == 2 + len(robustness.ERRORS) + 1
    ideal = robustness.idealisation(PAPER).uncertainty
    bounds = UncertaintyConfig()
    for label, cfg in configs[2:]:
        u = cfg.uncertainty
        changed = {
            f.name for f in dataclasses.fields(u) if getattr(u, f.name) != getattr(ideal, f.name)
        }
        assert changed, label
        assert all(getattr(u, k) == getattr(bounds, k) for k in changed), label
        assert dataclasses.replace(cfg, uncertainty=ideal) == robustness.idealisation(PAPER)
        if "lag" in label:
            assert changed == {"actuator_lag_min", "actuator_lag_max"}
        else:
            assert len(changed) == 1 and label.startswith(next(iter(changed)))
    assert "latency 0.1 s alone" in labels and "gap_error 0.5 m alone" in labels


def test_default_bounds_refuse_a_lag_outside_their_range() -> None:
    from safeacc import ConfigError

    odd = sensitivity.with_lag(PAPER, 0.9)
    with pytest.raises(ConfigError, match="actuator_lag"):
        robustness.default_bounds(odd)


def test_robustness_jobs_and_summary() -> None:
    jobs = robustness.build_jobs(PAPER)
    per = {}
    for j in jobs:
        per.setdefault(j.variant, []).append(j)
    assert set(per) == {label for label, _ in robustness.configurations(PAPER)}
    for label, js in per.items():
        n = 9 + (27 if label in robustness.out_of_nominal_labels() else 0)
        assert len(js) == 2 * n and {j.controller for j in js} == {"safe", "hybrid"}
    records = [
        {"study": j.study, "variant": j.variant, "controller": j.controller, "reading": "absolute",
         "scenario": describe(j.scenario),
         "metrics": {"performance": 0.99, "occupancy": 0.05, "comfort": 0.5, "min_gap": 3.0,
                     "time_share": {"mpc": 0.5, "safe": 0.4, "vmax": 0.1},
                     "collided": j.scenario.brake_rate == 12.0 and j.variant == "default bounds"}}
        for j in jobs
    ]  # fmt: skip
    rows = robustness.summarise(records)
    assert [(r.label, r.controller) for r in rows[:2]] == [
        (robustness.IDEALISATION, "safe"),
        (robustness.IDEALISATION, "hybrid"),
    ]
    by = {(r.label, r.controller): r for r in rows}
    assert by[(robustness.DEFAULT_BOUNDS, "safe")].collisions == 9
    assert by[(robustness.IDEALISATION, "safe")].collisions == 0
    assert by[("latency 0.1 s alone", "hybrid")].collisions is None
    text = "\n".join(report.robustness_lines(records))
    assert "| default bounds | Safe | 0.99 (+0.0 %) |" in text and "9/27" in text
    assert "Every configuration gives the same numbers" in text
