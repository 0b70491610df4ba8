"""The batched ACC (safeacc.acc.batch.BatchACC) against the one-by-one ACCController,
each scenario with the falsifier's scripted driver (safeacc.falsify.drivers) in the
declared world it draws: the Agreement criteria of safeacc.sim.batch.compare (same
collisions, min gaps within 1 cm, every request within 1e-3 m/s^2 outside ties until the
states separate) and the ACC state of every period before the separation.  The
layer functions (written once over safeacc.core.numeric.Ops) on NUMPY against FLOAT,
element by element."""

from __future__ import annotations

from dataclasses import astuple, replace

import numpy as np
import pytest

from safeacc.acc import layer
from safeacc.acc.batch import BatchACC
from safeacc.acc.controller import ACCController, Script
from safeacc.acc.machine import ACTIVE, DriverInput, Memory, State
from safeacc.control.interface import MPCResult, Observation
from safeacc.core import hybrid
from safeacc.core.config import Config
from safeacc.core.numpy_ops import NUMPY
from safeacc.core.uncertainty import Measured
from safeacc.falsify import drivers, worlds
from safeacc.falsify.families import PARAMETRIC, Context, sample
from safeacc.sim.batch.compare import STATE_TOL, Agreement
from safeacc.sim.batch.simulation import simulate_batch
from safeacc.sim.scenarios import Scenario
from safeacc.sim.simulation import Trace, simulate
from safeacc.sim.world import World

CONFIG = Config()
CTX = Context(CONFIG, (), worlds.params(CONFIG))
PARAMS = layer.LayerParams.from_config(CONFIG)


def test_envelope_gap_and_approach_speed_on_arrays_are_the_float_ones() -> None:
    rng = np.random.default_rng(2)
    speed = np.concatenate([[0.0, 5.0, 20.0, 32.0], rng.uniform(0.0, 40.0, 300)])
    env = layer.envelope_gap(PARAMS, speed, NUMPY)
    assert [float(x) for x in env] == [layer.envelope_gap(PARAMS, float(v)) for v in speed]
    setting = rng.integers(-1, len(CONFIG.acc.time_gaps) + 1, speed.size)
    ref = layer.gap_reference(PARAMS, setting, speed, NUMPY)
    want_ref = [
        layer.gap_reference(PARAMS, int(k), float(v)) for k, v in zip(setting, speed, strict=True)
    ]
    assert [float(x) for x in ref] == want_ref
    error = rng.uniform(-30.0, 100.0, 400) * (rng.random(400) > 0.05)
    lead = rng.uniform(0.0, 30.0, 400) * (rng.random(400) > 0.2)
    got = layer.approach_speed(PARAMS, error, lead, NUMPY)
    want = [
        layer.approach_speed(PARAMS, float(e), float(v)) for e, v in zip(error, lead, strict=True)
    ]
    assert [float(x) for x in got] == want


def test_the_envelope_bisection_takes_its_fixed_steps() -> None:
    """ENVELOPE_STEPS halvings take [0, ENVELOPE_GAP_MAX] to the tolerance, one fewer not."""
    width = layer.ENVELOPE_GAP_MAX / 2**layer.ENVELOPE_STEPS
    assert width <= layer.ENVELOPE_TOLERANCE < 2 * width


def test_comfort_and_time_gap_on_arrays_are_the_float_ones() -> None:
    acc = CONFIG.acc
    speed = np.concatenate([[-1.0, 0.0, 5.0, 12.5, 20.0, 40.0], np.linspace(0.0, 40.0, 97)])
    limits = acc.comfort(speed, NUMPY)
    for i, v in enumerate(speed):
        assert tuple(float(x[i]) for x in limits) == acc.comfort(float(v))
    setting = np.arange(-2, len(acc.time_gaps) + 2)
    gaps = acc.time_gap(setting, NUMPY)
    assert [float(x) for x in gaps] == [acc.time_gap(int(k)) for k in setting]


def test_estimate_and_predict_on_arrays_are_the_float_ones() -> None:
    rng = np.random.default_rng(4)
    n = 400
    low, high = [0.0, 0.0, -8.0, 0.0, -8.0], [150.0, 35.0, 3.0, 35.0, 3.0]
    obs = rng.uniform(low, high, (n, 5))
    before = np.maximum(obs + rng.normal(0.0, [4.0, 0.5, 0.5, 0.5, 0.5], (n, 5)), low)
    previous = rng.uniform(-8.0, 3.0, n)
    got = layer.filtered(PARAMS, layer.Fields(*before.T), layer.Fields(*obs.T), previous, NUMPY)
    ahead = layer.predicted(PARAMS, got, previous, NUMPY)
    retargets = 0
    for i in range(n):
        want = layer.estimate(
            PARAMS, Observation(*before[i]), Observation(*obs[i]), float(previous[i])
        )
        assert tuple(float(c[i]) for c in got) == astuple(want), i
        moved = layer.predict(PARAMS, want, float(previous[i]))
        assert tuple(float(c[i]) for c in ahead) == astuple(moved), i
        retargets += want.lead_accel == 0.0
    assert retargets > 10  # both branches of the retarget test


def test_shape_hysteresis_and_the_driver_plan_on_arrays_are_the_float_ones() -> None:
    rng = np.random.default_rng(6)
    n = 400
    v_mpc, u0 = rng.uniform(0.0, 35.0, n), rng.uniform(-10.0, 5.0, n)
    speed, mode = rng.uniform(0.0, 35.0, n), rng.integers(0, 3, n)
    v_max = v_mpc + rng.uniform(-1.0, 1.0, n)
    v_safe = np.minimum(v_mpc + rng.uniform(-1.0, 1.0, n), v_max)
    got_v, got_u = layer.shaped(PARAMS, v_mpc, u0, speed, NUMPY)
    got_held = layer.held(PARAMS, v_mpc, mode, v_safe, v_max, NUMPY)
    plan_v, plan_u = layer.driver_proposal(PARAMS, u0, speed, NUMPY)
    changed = 0
    for i in range(n):
        res = MPCResult(True, float(v_mpc[i]), float(u0[i]), "solved", 1, 0.0)
        shaped = layer.shape(PARAMS, res, float(speed[i]))
        assert (float(got_v[i]), float(got_u[i])) == (shaped.v_mpc, shaped.u0), i
        kept = layer.hysteresis(PARAMS, res, int(mode[i]), float(v_safe[i]), float(v_max[i]))
        assert float(got_held[i]) == kept.v_mpc, i
        changed += kept.v_mpc != res.v_mpc
        plan = layer.driver_plan(PARAMS, DriverInput(driver_accel=float(u0[i])), float(speed[i]))
        assert (float(plan_v[i]), float(plan_u[i])) == (plan.v_mpc, plan.u0), i
    assert changed > 10  # both sides of the hysteresis band


def test_choose_on_arrays_is_select_per_row() -> None:
    """layer.choose on NUMPY (both branches, picked per row) against layer.select on
    FLOAT (the state's branch only), for decisions of random measurements in every
    state, with and without a take-over request, an MPC answer and a HOLD cap."""
    rng = np.random.default_rng(8)
    n = 600
    p = PARAMS.decision
    m = Measured(
        rng.uniform(0.0, 120.0, n), rng.uniform(0.0, 35.0, n), rng.uniform(-6.0, 3.0, n),
        rng.uniform(0.0, 35.0, n),
    )  # fmt: skip
    level = rng.integers(0, len(p.ladder.levels), n)
    pending = tuple(rng.uniform(-6.0, 3.0, n) for _ in p.initial_pending())
    v_mpc, u0 = m.ego_speed + rng.uniform(-3.0, 3.0, n), rng.uniform(-8.0, 4.0, n)
    ok = rng.random(n) > 0.2
    state = rng.integers(0, len(State), n)
    take_over, demand = rng.random(n) > 0.7, rng.uniform(-10.0, 4.0, n)
    d = hybrid.decide(p, level, pending, m, v_mpc, u0, ok, ops=NUMPY)
    active = np.isin(state, sorted(ACTIVE))
    got = layer.choose(
        PARAMS, active, state == State.HOLD, take_over, demand, d, ok, u0, pending,
        m.ego_speed, NUMPY,
    )  # fmt: skip
    seen = set()
    for i in range(n):
        row = Measured(*(float(x[i]) for x in m))
        before = tuple(float(x[i]) for x in pending)
        di = hybrid.decide(
            p, int(level[i]), before, row, float(v_mpc[i]), float(u0[i]), bool(ok[i])
        )
        mem = Memory(state=State(int(state[i])), set_speed=20.0, take_over=bool(take_over[i]))
        proposal = MPCResult(bool(ok[i]), float(v_mpc[i]), float(u0[i]), "solved", 1, 0.0)
        inp = DriverInput(driver_accel=float(demand[i]))
        want = layer.select(PARAMS, mem, inp, di, proposal, before, row.ego_speed)
        assert (
            float(got.request[i]), int(got.mode[i]), bool(got.driver[i]),
            bool(got.take_over[i]), bool(got.fcw[i]),
        ) == astuple(want), i  # fmt: skip
        seen.add((bool(active[i]), want.driver, want.fcw, want.take_over))
    assert len(seen) >= 6  # the branches: ACTIVE or not, the demand kept or not, ...


def _compare(n: int, seed: int) -> tuple[Agreement, int]:
    """Scenarios 0..n-1 of ``seed``: (the agreement, periods whose ACC state was compared)."""
    specs = [sample(seed, i, CTX, PARAMETRIC) for i in range(n)]
    scenarios = [s.scenario() for s in specs]
    world_of = [worlds.world(s, CONFIG) or World() for s in specs]
    scripts = [
        drivers.driver(s.seed, s.index, sc.duration) for s, sc in zip(specs, scenarios, strict=True)
    ]
    result = simulate_batch(BatchACC(CONFIG, scripts), scenarios, CONFIG, world_of, record=True)
    assert result.record is not None and result.length is not None
    agree, compared = Agreement(), 0
    for i, (scenario, w, script) in enumerate(zip(scenarios, world_of, scripts, strict=True)):
        acc = ACCController(CONFIG, script)
        trace = simulate(acc, scenario, CONFIG, w)
        states = np.array([r.state for r in acc.records])

        def spread(
            acc: ACCController = acc, scenario: Scenario = scenario, w: World = w
        ) -> list[Trace]:
            return [
                simulate(acc, replace(scenario, initial_gap=scenario.initial_gap + d), CONFIG, w)
                for d in (1e-6, -1e-6, 1e-9, -1e-9)
            ]

        agree.add(i, trace, result, spread)
        samples = min(int(result.length[i]), trace.t.size)
        diff = np.zeros(samples)
        for name in ("gap", "ego_speed", "ego_accel"):
            diff = np.maximum(
                diff, np.abs(result.record[name][i, :samples] - getattr(trace, name)[:samples])
            )
        apart = np.flatnonzero(diff > STATE_TOL)
        m = int(apart[0]) if apart.size else samples - 1
        assert np.array_equal(result.record["acc_state"][i, :m], states[:m]), i
        compared += m
    return agree, compared


@pytest.mark.parametrize(
    ("n", "seed"),
    [pytest.param(24, 0, id="24"), pytest.param(300, 5, id="300", marks=pytest.mark.slow)],
)
def test_batched_acc_agrees_with_the_one_by_one_acc(n: int, seed: int) -> None:
    agree, compared = _compare(n, seed)
    assert agree.ok, agree.summary()
    assert compared > 100 * n and agree.periods > 100 * n


def test_batched_acc_with_the_default_driver_stays_off() -> None:
    """Without a driver (``Script()``) the system stays OFF and sends no demand."""
    specs = [sample(1, i, CTX, PARAMETRIC) for i in range(4)]
    scenarios = [s.scenario() for s in specs]
    result = simulate_batch(BatchACC(CONFIG, [Script()] * 4), scenarios, CONFIG, record=True)
    assert result.record is not None and result.length is not None
    for i in range(4):
        k = int(result.length[i]) - 1
        assert (result.record["acc_state"][i, :k] == 0).all()


def test_a_controller_object_runs_in_this_process_only() -> None:
    scenarios = [sample(1, i, CTX, PARAMETRIC).scenario() for i in range(2)]
    with pytest.raises(ValueError, match="workers must be 1"):
        simulate_batch(BatchACC(CONFIG, [Script()] * 2), scenarios, CONFIG, workers=2)
