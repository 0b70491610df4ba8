"""hybrid.decide: SAFE mode's request, the nominal invariant (the paper's theorem on the
car's actual speed, issue 9 item 6) and the emergency rule in nominal conditions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from safeacc import Config, simulate
from safeacc.core import hybrid, switch, vmax
from safeacc.core.config import load_config
from safeacc.core.uncertainty import Measured
from safeacc.paper.evaluate import paper_grid
from safeacc.sim import scenarios
from safeacc.sim.world import World
from tests.conftest import REPO_ROOT

CONFIGS = {"default": Config(), "paper": load_config(REPO_ROOT / "examples" / "paper.toml")}
NOMINAL_RATE = 3.0
"""[m/s^2]: safe.nominal_brake of both configurations."""


def _within_nominal(sc) -> bool:
    """The sinusoid's peak deceleration A 2 pi / T is at most the nominal rate."""
    return sc.kind == "nominal" and sc.amplitude * 2 * math.pi / sc.period <= NOMINAL_RATE


@given(
    st.integers(0, 8), st.floats(0.0, 200.0), st.floats(0.0, 35.0), st.floats(-12.0, 3.0),
    st.floats(0.0, 35.0), st.floats(-3.0, 3.0),
)  # fmt: skip
def test_decide_sends_safe_request_in_safe_mode(level, gap, speed, accel, lead, pend) -> None:
    """8a proves safe_request nominally admissible; this checks decide sends exactly it."""
    p = hybrid.DecisionParams.from_config(Config())
    m = Measured(gap, speed, accel, lead)
    d = hybrid.decide(p, level, [pend], m, 0.0, 0.0, False)
    if int(d.mode) != switch.SAFE or d.emergency:
        return
    ref = speed + accel * p.lag
    expect = hybrid.safe_request(p, d.bounds, [pend], d.target, ref, 0.0)
    assert d.accel == expect


def test_above_v_max_the_mpc_plan_is_not_taken_and_the_safe_controllers_is_kept() -> None:
    """Above v_max (the measured speed), a Switch choice of the MPC becomes VMAX with
    target v_max (its input need not be admissible there, and the emergency rule would
    fire: a monitor engaged inside the invariant braked at -b); a choice of the Safe
    Controller stays SAFE.  Below v_max the MPC's plan is taken."""
    config = Config()
    p = hybrid.DecisionParams.from_config(config)
    pending = [0.0] * p.vmax.pending_count
    m = Measured(30.0, 14.5, 0.0, 14.5)  # 30 m behind at 14.5 m/s: just above v_max
    v_limit = float(vmax.v_max(hybrid.state_bounds(p, m), m.ego_speed, p.vmax))
    level = config.safe.levels.index(12.0)
    assert m.ego_speed > v_limit > 12.0 and hybrid.engage_check(p, m)  # inside
    d = hybrid.decide(p, level, pending, m, v_limit - 0.5, 0.0, True)
    assert int(d.mode) == switch.VMAX and d.target == v_limit and not d.emergency
    d = hybrid.decide(p, level, pending, m, 0.0, 0.0, False)  # no plan: v_safe
    assert int(d.mode) == switch.SAFE and d.target <= v_limit
    slow = Measured(30.0, 10.0, 0.0, 20.0)
    v_slow = float(vmax.v_max(hybrid.state_bounds(p, slow), slow.ego_speed, p.vmax))
    d = hybrid.decide(p, level, pending, slow, v_slow - 0.5, 0.5, True)
    assert int(d.mode) == switch.MPC and d.accel == 0.5


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_safe_controller_keeps_the_nominal_invariant_and_never_emergency_brakes(name) -> None:
    """In every nominal scenario whose lead stays within the nominal rate, the Safe
    Controller alone keeps U_n(v + (a + b_n) tau) < d (B(v) <= d on the car's actual
    state, with the lag) at every sample, and the emergency rule never fires.  The code's
    own nominal reach test holds at every sample in SAFE mode: with brakes weaker than
    the paper's 12 m/s^2 (the defaults' 8), v_max can fall below the level in a nominal
    scenario (sinusoid A=9 T=30: 1.5 % of the periods), and the Safe Controller then
    tracks v_max, whose reach is the emergency rate's (obligation 5b), not the nominal."""
    config = CONFIGS[name]
    p = hybrid.DecisionParams.from_config(config)
    b_n, tau = config.safe.nominal_brake, config.uncertainty.actuator_lag_max
    chosen = [sc for sc in paper_grid() if _within_nominal(sc)]
    assert len(chosen) == 5
    for sc in chosen:
        tr = simulate("safe", sc, config)
        assert not tr.collided
        assert not np.any(tr.emergency), sc.name
        w = tr.ego_speed + (np.maximum(tr.ego_accel, -b_n) + b_n) * tau
        assert np.all(w * w / (2 * b_n) < tr.gap), sc.name
        for i in range(0, tr.t.size - 1, 25):  # and the code's own nominal reach test
            if tr.mode[i] != "safe":
                continue
            bnd = hybrid.state_bounds(
                p, Measured(tr.gap[i], tr.ego_speed[i], tr.ego_accel[i], tr.lead_speed[i])
            )
            pending = [-b_n] * p.nominal.pending_count
            r = vmax.reach(bnd.speed, bnd.accel, vmax.envelope(-b_n, pending, p.nominal), p.nominal)
            assert r < bnd.gap, (sc.name, tr.t[i])


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_hybrid_never_emergency_brakes_in_nominal_conditions(name) -> None:
    for sc in paper_grid():
        if sc.kind != "nominal":
            continue
        tr = simulate("hybrid", sc, CONFIGS[name])
        assert not tr.collided and not np.any(tr.emergency & (tr.ego_speed > 0)), sc.name


@pytest.mark.parametrize("config_file", ["defaults", "paper.toml"])
@pytest.mark.parametrize(
    "gap, speed, accel, lead",
    [(30.0, 0.0, 0.0, 0.0), (30.0, 12.0, -1.0, 10.0), (5.0, 0.0, -2.0, 3.0),
     (80.0, 31.0, 1.5, 0.0)],
)  # fmt: skip
def test_state_bounds_are_tight(
    config_file: str, gap: float, speed: float, accel: float, lead: float
) -> None:
    """The bounds are the measurements moved by exactly the declared errors, clipped only
    where physics clips them (speeds at 0, the actuator to [-b, a_m]): a looser bound
    (say a speed bound of at least 0.1 m/s at standstill) is still safe, so no proof
    catches it, but it changes every decision near the boundary and costs efficiency."""
    path = REPO_ROOT / "examples" / config_file
    config = Config() if config_file == "defaults" else load_config(path)
    p = hybrid.DecisionParams.from_config(config)
    u, v = p.uncertainty, p.vmax
    b = hybrid.state_bounds(p, Measured(gap, speed, accel, lead))
    assert b.gap == gap - u.gap_error
    assert b.speed == max(speed + u.speed_error, 0.0)
    assert b.accel == min(max(accel + u.accel_error, -v.brake), v.max_accel)
    assert b.lead_speed == max(lead - u.lead_speed_error, 0.0)


@pytest.mark.parametrize("speed", [20.0, 30.0])
def test_with_a_bounded_lead_brake_the_hybrid_follows_closer_and_never_collides_inside_it(
    speed: float,
) -> None:
    """examples/bounded_lead.toml (the car ahead brakes at most at 10 m/s^2): behind a car
    at ``speed`` that brakes to a stop at 10 m/s^2 after 20 s, in the declared world at its
    bounds (every sensor error biased, the lag direction-dependent, full latency), the
    Hybrid follows at under 1.5 s where the defaults need over 2.2 s, and stops without a
    collision; a car ahead braking at 20 m/s^2 (outside the declared class) is hit: the
    bound is an assumption the proofs rest on, not a margin."""
    bounded = load_config(REPO_ROOT / "examples" / "bounded_lead.toml")

    def lead(rate: float) -> scenarios.Scenario:
        times = [0.0, 20.0, 20.0 + speed / rate, 60.0]
        return scenarios.from_profile(
            times, [speed, speed, 0.0, 0.0], initial_gap=60.0, initial_ego_speed=speed
        )

    k = round(20.0 / bounded.control.period)
    inside = simulate("hybrid", lead(10.0), bounded, World.inside(bounded))
    assert not inside.collided and inside.gap.min() > 2.0
    assert inside.gap[k] < 1.5 * speed
    free = simulate("hybrid", lead(10.0), Config(), World.inside(Config()))
    assert not free.collided and free.gap[k] > 2.2 * speed
    assert simulate("hybrid", lead(20.0), bounded, World.inside(bounded)).collided
