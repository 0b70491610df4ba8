"""The falsifier's declared worlds (issue 13, safeacc.falsify.worlds): every world a
campaign draws lies inside the declared bounds, is rebuilt from the stored spec alone,
and the Hybrid does not collide in them; outside the bounds it does."""

from __future__ import annotations

import dataclasses
import json

import pytest

from safeacc.core.config import Config, load_config
from safeacc.falsify import worlds
from safeacc.falsify.campaign import Job, random_campaign, run_job, search_campaign
from safeacc.falsify.families import PARAMETRIC, Context, ScenarioSpec, decode, parameters, sample
from safeacc.sim.executors import make_executor
from safeacc.sim.simulation import simulate
from tests.conftest import REPO_ROOT

REALISTIC = load_config(REPO_ROOT / "examples" / "realistic_brakes.toml")
"""Brakes of 8 m/s^2, a 6 % grade either way: every world coordinate has a range."""


def ctx(config: Config = REALISTIC) -> Context:
    return Context(config, (), worlds.params(config))


@pytest.mark.parametrize("corner", [0.0, 1.0])
def test_every_world_lies_inside_the_declared_bounds(corner: float) -> None:
    u, c = REALISTIC.uncertainty, ctx()
    for name in PARAMETRIC:
        n = len(parameters(name, c))
        spec = decode(name, [corner] * n, c, seed=1, index=2)
        w = worlds.world(spec, REALISTIC)
        assert w is not None
        lag = w.lag.describe() if w.lag else {"constant": w.actuator_lag}
        for key, value in lag.items():
            if key in ("rise", "fall", "low", "high", "constant"):
                assert u.actuator_lag_min <= float(value) <= u.actuator_lag_max, (key, value)
            if key == "values":
                assert all(u.actuator_lag_min <= v <= u.actuator_lag_max for v in value)
        assert u.grade_min <= w.road.grade_low == w.road.grade_high <= u.grade_max
        assert w.road.friction is not None and w.road.friction >= u.brake_min
        assert w.latency == u.latency
        assert w.sensor.bounds() == {
            "gap": u.gap_error, "ego_speed": u.ego_speed_error,
            "ego_accel": u.ego_accel_error, "lead_speed": u.lead_speed_error,
        }  # fmt: skip
    # the choices' ends: direction and bias at 0, constant lag and uniform errors at 1
    w = worlds.world(decode("sinusoid", [corner] * len(parameters("sinusoid", c)), c), REALISTIC)
    assert w is not None
    if corner == 0.0:
        assert w.lag is not None and w.lag.kind == "direction" and w.sensor.kind == "bias"
        assert w.road.grade_low == u.grade_min and w.road.friction == u.brake_min
    else:
        assert w.lag is None and w.actuator_lag == u.actuator_lag_max
        assert w.sensor.kind == "uniform" and w.latency_model == "random"


def test_a_spec_rebuilds_its_world_and_run_from_its_json() -> None:
    c = ctx()
    kinds = set()
    for i in range(24):
        spec = sample(3, i, c, PARAMETRIC)
        again = ScenarioSpec.from_json(json.loads(json.dumps(spec.to_json())))
        w, w2 = worlds.world(spec, REALISTIC), worlds.world(again, REALISTIC)
        assert w is not None and w == w2
        kinds.add(w.lag.kind if w.lag else "constant")
    assert kinds == {"direction", "random", "sequence", "constant"}
    spec = sample(3, 5, c, PARAMETRIC)
    first = run_job(Job("hybrid", REALISTIC, spec))
    assert run_job(Job("hybrid", REALISTIC, spec)) == first  # deterministic
    w = worlds.world(spec, REALISTIC)
    assert (
        simulate("hybrid", spec.scenario(), REALISTIC, w).metrics()["min_gap"] == first["min_gap"]
    )
    # the model's own world: no world entries, no world
    plain = sample(3, 5, Context(REALISTIC), PARAMETRIC)
    assert worlds.world(plain, REALISTIC) is None
    assert not any(k.startswith(worlds.PREFIX) for k in plain.params)


@pytest.mark.parametrize("config", [Config(), REALISTIC], ids=["defaults", "realistic"])
def test_the_hybrid_does_not_collide_in_declared_worlds(config: Config) -> None:
    """A random campaign and a CMA-ES search in declared worlds (changing lags, grades,
    tyres at brake_min, every sensor error at its bound): no collision inside the
    invariant; the random campaign on the batched simulator, the search one by one."""
    with make_executor("local", None, 2) as ex:
        camp = random_campaign(["hybrid"], 60, 7, ctx(config), ex, PARAMETRIC, progress=False)
        found = search_campaign(
            ["hybrid"], 60, 7, ctx(config), ex, ("cruise_brake", "cut_in"), progress=False
        )
    assert camp.backends == {"hybrid": "batch"}
    for records in (camp.records["hybrid"], found.records["hybrid"]):
        inside = [r for r in records if not r["outside_invariant"]]
        assert len(inside) >= 40
        assert not any(r["collided"] for r in inside), [r for r in inside if r["collided"]]


def test_brakes_weaker_than_declared_collide_where_declared_ones_do_not() -> None:
    """The negative control of the worlds: the same hard stop with the tyres at the
    declared brake_min keeps a gap, and at half of it collides."""
    c = ctx()
    x = [0.5] * len(parameters("cruise_brake", c))
    names = [p.name for p in parameters("cruise_brake", c)]
    hard_stop = {"start_speed_fraction": 0.99, "start_gap": 0.1, "event": 0.5,
                 "event_time": 0.1, "brake_rate": 1.0, "world_friction": 0.0}  # fmt: skip
    for name, value in hard_stop.items():
        x[names.index(name)] = value
    spec = decode("cruise_brake", x, c, seed=0, index=0)
    assert spec.params["event"] == "brake"
    declared = run_job(Job("hybrid", REALISTIC, spec))
    assert not declared["collided"]
    weak = dataclasses.replace(
        spec, params=spec.params | {"world_friction": REALISTIC.uncertainty.brake_min / 2}
    )
    assert run_job(Job("hybrid", REALISTIC, weak))["collided"]
