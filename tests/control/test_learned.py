"""The learned controller: the numpy policy, its weights file, the bare controller and
the policy behind the proved Switch (learned-hybrid)."""

from __future__ import annotations

import itertools
import math
import pickle
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from safeacc import Config, Observation, simulate
from safeacc.control import learned
from safeacc.control.learned import (
    OBS_FIELDS,
    LearnedAdvanced,
    LearnedController,
    Policy,
    PolicyError,
    learned_hybrid,
)
from safeacc.core.model import discretise
from safeacc.sim import scenarios

CONFIG = Config()
# Wider than test_controllers' OBSERVATIONS (the driving range the safe layer is checked
# on): a policy's forward pass and clipping must hold far outside what it was trained on.
OBSERVATIONS = st.builds(
    Observation,
    gap=st.floats(0.0, 250.0),
    ego_speed=st.floats(0.0, 50.0),
    ego_accel=st.floats(-20.0, 8.0),
    lead_speed=st.floats(0.0, 50.0),
    lead_accel=st.floats(-20.0, 20.0),
)


def _random_policy(seed: int = 0, hidden: int = 8) -> Policy:
    rng = np.random.default_rng(seed)
    sizes = (len(OBS_FIELDS), hidden, hidden, 1)
    layers = [(rng.normal(size=(o, i)), rng.normal(size=o)) for i, o in itertools.pairwise(sizes)]
    return Policy(layers, rng.normal(size=5), rng.uniform(0.5, 2.0, size=5),
                  np.array([0.0, 0.0, -15.0, 0.0, -15.0]), np.array([200.0, 45.0, 6.0, 45.0, 15.0]),
                  CONFIG.mpc.min_accel, CONFIG.mpc.max_accel, {"made": "test"})  # fmt: skip


def _reference(p: Policy, obs: Observation) -> float:
    """The forward pass as documented: clip, normalise, tanh layers, linear, clip."""
    x = np.array([getattr(obs, f) for f in OBS_FIELDS])
    h = (np.clip(x, p.obs_low, p.obs_high) - p.obs_mean) / p.obs_scale
    for w, b in p.layers[:-1]:
        h = np.tanh(w @ h + b)
    w, b = p.layers[-1]
    return float(np.clip(w @ h + b, p.u_min, p.u_max)[0])


POLICY = _random_policy()


@given(OBSERVATIONS)
def test_act_is_the_documented_forward_pass_and_act_batch_agrees(obs: Observation) -> None:
    u = POLICY.act(obs)
    assert CONFIG.mpc.min_accel <= u <= CONFIG.mpc.max_accel
    assert u == pytest.approx(_reference(POLICY, obs), abs=1e-9)
    row = np.array([[getattr(obs, f) for f in OBS_FIELDS]])
    assert POLICY.act_batch(row)[0] == pytest.approx(u, abs=1e-12)


def test_save_load_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "p.npz"
    POLICY.save(path)
    back = Policy.load(path)
    assert back.meta == {"made": "test"}
    obs = Observation(30.0, 12.0, 0.5, 10.0, -1.0)
    assert back.act(obs) == POLICY.act(obs)


def test_a_pickled_policy_acts_the_same() -> None:
    """Workers (training, the study) get the policy pickled; act()'s buffers must survive."""
    back = pickle.loads(pickle.dumps(POLICY))
    for obs in (Observation(30.0, 12.0, 0.5, 10.0, -1.0), Observation(5.0, 20.0, -3.0, 0.0, -8.0)):
        assert back.act(obs) == POLICY.act(obs) == pytest.approx(_reference(POLICY, obs))


def test_missing_and_malformed_weights_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(PolicyError, match="no trained weights"):
        Policy.load(tmp_path / "absent.npz")
    bad = tmp_path / "bad.npz"
    np.savez(bad, W0=np.zeros((3, 5)), b0=np.zeros(2))
    with pytest.raises(PolicyError, match=r"bad\.npz"):
        Policy.load(bad)
    chained = tmp_path / "chain.npz"
    good = {k: v for k, v in np.load(_saved(tmp_path)).items()}
    good["W1"] = np.zeros((8, 3))
    np.savez(chained, **good)
    with pytest.raises(PolicyError, match="layer 1"):
        Policy.load(chained)


def _saved(tmp_path: Path) -> Path:
    path = tmp_path / "good.npz"
    POLICY.save(path)
    return path


def test_the_shipped_weights_load_and_are_package_data() -> None:
    assert learned.WEIGHTS.is_file(), "safeacc/control/learned.npz: run `make train`"
    p = learned.shipped_policy()
    assert p.meta["method"].startswith("behaviour cloning")
    assert (p.u_min, p.u_max) == (CONFIG.mpc.min_accel, CONFIG.mpc.max_accel)


@given(OBSERVATIONS)
def test_the_proposal_speed_is_the_models_one_period_prediction(obs: Observation) -> None:
    adv = LearnedAdvanced(CONFIG, POLICY)
    res = adv.solve(obs)
    disc = discretise(CONFIG.vehicle.actuator_lag, CONFIG.control.period)
    state = np.array([0.0, obs.ego_speed, obs.ego_accel])
    want = (disc.A @ state + disc.B * res.u0)[1]
    assert res.ok and res.u0 == POLICY.act(obs)
    assert res.v_mpc == pytest.approx(float(want), abs=1e-9)
    v, u = adv.solve_batch(*(np.array([getattr(obs, f)]) for f in OBS_FIELDS))
    assert u[0] == pytest.approx(res.u0, abs=1e-12)
    assert v[0] == pytest.approx(res.v_mpc, abs=1e-9)


class Reckless:
    """An advanced controller that always asks for full throttle."""

    def act(self, obs: Observation) -> float:
        return CONFIG.mpc.max_accel


def test_a_reckless_policy_collides_alone_and_never_behind_the_switch() -> None:
    """The proofs hold for any proposal (obligation 5c): the Switch makes even the worst
    proposal safe, on the paper's sudden-brake scenarios."""
    for a, period, rate in [(6.0, 10.0, 8.0), (12.0, 30.0, 12.0), (0.0, 10.0, 4.0)]:
        s = scenarios.sudden_brake(a, period, rate)
        bare = simulate(LearnedController(CONFIG, Reckless()), s, CONFIG)
        shielded = simulate(learned_hybrid(CONFIG, Reckless()), s, CONFIG)
        assert bare.collided
        assert not shielded.collided
        assert float(shielded.gap.min()) > 0.0
        assert (shielded.mode != "mpc").any()  # the Switch overrode the proposal


def test_learned_controllers_by_name() -> None:
    s = scenarios.sinusoid(6.0, 20.0, duration=20.0)
    for name in ("learned", "learned-hybrid"):
        trace = simulate(name, s, CONFIG)
        assert trace.t.size > 100 and not trace.collided
        assert np.isfinite(trace.v_mpc[trace.mode != ""]).all()


def test_one_inference_costs_a_few_microseconds() -> None:
    """Not a wall-clock assertion (machine load): the figure is printed for -s; the
    test checks the timing loop ran the shipped policy and gave finite requests."""
    p = learned.shipped_policy()
    obs = Observation(30.0, 12.0, 0.5, 10.0, -1.0)
    n = 2000
    start = time.perf_counter()
    total = 0.0
    for _ in range(n):
        total += p.act(obs)
    per_call = (time.perf_counter() - start) / n
    print(f"Policy.act: {per_call * 1e6:.2f} us per call")
    assert math.isfinite(total)
