"""The baselines a user would pick instead: CTH ACC, IDM, RSS, and their Simplex variants."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

import safeacc
from safeacc.control.baselines import (
    BASELINES,
    ConstantTimeHeadway,
    IntelligentDriver,
    RSSFollower,
)
from safeacc.control.controllers import HybridController
from safeacc.control.interface import Observation
from safeacc.core.config import Config, load_config
from safeacc.core.model import Plant
from safeacc.sim import scenarios
from safeacc.sim.simulation import CONTROLLERS, make_controller
from tests.conftest import REPO_ROOT

PAPER = load_config(REPO_ROOT / "examples" / "paper.toml")
ALONE = ("cth", "idm", "rss")
WRAPPED = ("simplex-cth", "simplex-idm", "simplex-rss")


def steady(speed: float, gap: float, duration: float = 150.0) -> scenarios.Scenario:
    """A lead at constant ``speed``, the ego at the same speed ``gap`` m behind."""
    return scenarios.from_profile(
        [0.0, duration], [speed, speed], initial_gap=gap, initial_ego_speed=speed, name="steady"
    )


def test_registered_everywhere_mpc_is() -> None:
    for name in (*ALONE, *WRAPPED):
        assert name in CONTROLLERS
    ctrl = make_controller("simplex-rss", PAPER)
    assert isinstance(ctrl, HybridController)
    assert isinstance(ctrl.mpc, RSSFollower)
    assert isinstance(make_controller("idm", PAPER), IntelligentDriver)


def _equilibrium_gap(name: str, v: float) -> float:
    if name == "cth":
        p = ConstantTimeHeadway(PAPER).params
        return p.standstill_gap + p.time_gap * v
    if name == "idm":
        p = IntelligentDriver(PAPER).params
        v0 = PAPER.mpc.max_speed
        return (p.min_gap + p.time_gap * v) / math.sqrt(1.0 - (v / v0) ** p.exponent)
    rss = RSSFollower(PAPER)
    return rss.safe_distance(v, v) + rss.params.margin


@pytest.mark.parametrize("name", ALONE)
def test_tracks_a_steady_lead(name: str) -> None:
    v = 15.0
    trace = safeacc.simulate(name, steady(v, 30.0), PAPER)
    assert not trace.collided
    assert trace.ego_speed[-1] == pytest.approx(v, abs=0.02)
    assert trace.gap[-1] == pytest.approx(_equilibrium_gap(name, v), abs=0.05)


@given(
    gap=st.floats(0.1, 200.0),
    speed=st.floats(0.0, 40.0),
    accel=st.floats(-12.0, 3.0),
    lead_speed=st.floats(0.0, 40.0),
)
def test_requests_respect_their_limits(
    gap: float, speed: float, accel: float, lead_speed: float
) -> None:
    obs = Observation(gap, speed, accel, lead_speed)
    cth = ConstantTimeHeadway(PAPER)
    decel, top = cth.limits(speed)
    assert 3.5 <= decel <= 5.0 and 2.0 <= top <= 3.0
    assert -decel <= cth.request(obs) <= top
    idm = IntelligentDriver(PAPER)
    assert -PAPER.vehicle.max_brake <= idm.request(obs) <= idm.params.accel
    rss = RSSFollower(PAPER)
    u = rss.request(obs)
    assert -rss.params.max_brake <= u <= PAPER.vehicle.max_accel
    if speed > 0.0 and gap < rss.safe_distance(speed, lead_speed):
        assert u <= -rss.params.min_brake  # RSS's proper response


@given(
    speed=st.floats(1.0, 35.0),
    accel=st.floats(-3.0, 3.0),
    gap=st.floats(5.0, 150.0),
    lead_speed=st.floats(0.0, 35.0),
)
def test_proposal_speed_is_the_lag_models_one_period_ahead(
    speed: float, accel: float, gap: float, lead_speed: float
) -> None:
    dt = PAPER.control.period
    for cls in (ConstantTimeHeadway, IntelligentDriver, RSSFollower):
        res = cls(PAPER).solve(Observation(gap, speed, accel, lead_speed))
        assert res.ok
        plant = Plant(
            PAPER.vehicle.actuator_lag,
            PAPER.vehicle.max_accel,
            PAPER.vehicle.max_brake,
            speed=speed,
            actuator=accel,
        )
        _, v1, _ = plant.preview(res.u0, dt)
        if v1 > 0.0:  # the lag model's speed, as the MPC's v_mpc (no standstill)
            assert res.v_mpc == pytest.approx(v1, abs=1e-9)


def test_iso_limited_cth_cannot_stop_for_an_instant_stop_simplex_can() -> None:
    # Following at 20 m/s at CTH's own gap (32 m), the lead stops dead: braking at most
    # 5 m/s^2 (ISO 15622) needs at least 20^2 / 10 = 40 m.
    v = 20.0
    sc = scenarios.with_instant_stop(steady(v, _equilibrium_gap("cth", v), 40.0), 5.0)
    alone = safeacc.simulate("cth", sc, PAPER)
    assert alone.collided
    assert alone.accel_request[:-1].min() >= -5.0
    assert not safeacc.simulate("simplex-cth", sc, PAPER).collided


def _out_of_nominal(subset: bool) -> list[scenarios.Scenario]:
    amps = (12.0,) if subset else (6.0, 9.0, 12.0)
    rates = (12.0,) if subset else (4.0, 8.0, 12.0)
    grid: list[scenarios.Scenario] = [
        scenarios.sudden_brake(a, t, r) for r in rates for a in amps for t in (10.0, 20.0, 30.0)
    ]
    grid += [
        scenarios.with_instant_stop(scenarios.sinusoid(a, t, duration=1.25 * t + 30.0), 1.25 * t)
        for a in amps
        for t in (10.0, 20.0, 30.0)
    ]
    return grid


@pytest.mark.parametrize("name", WRAPPED)
def test_wrapped_baselines_never_collide_on_sudden_brakes(name: str) -> None:
    for sc in _out_of_nominal(subset=True):
        trace = safeacc.simulate(name, sc, PAPER)
        assert not trace.collided, sc.name
        assert (trace.target_speed[:-1] <= trace.v_max[:-1]).all(), sc.name


@pytest.mark.slow
@pytest.mark.parametrize("name", WRAPPED)
@pytest.mark.parametrize("config", [PAPER, Config()], ids=["paper", "defaults"])
def test_wrapped_baselines_never_collide_on_the_whole_out_of_nominal_grid(
    name: str, config: Config
) -> None:
    for sc in _out_of_nominal(subset=False):
        assert not safeacc.simulate(name, sc, config).collided, sc.name


def test_every_baseline_factory_takes_a_config() -> None:
    for name, make in BASELINES.items():
        ctrl = make(PAPER)
        ctrl.reset()
        cmd = ctrl.step(Observation(30.0, 10.0, 0.0, 10.0))
        assert math.isfinite(cmd.accel_request), name
