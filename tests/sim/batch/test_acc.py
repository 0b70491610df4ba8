"""The batched ACC (safeacc.acc.batch.BatchACC) against the one-by-one ACCController,
each scenario with the falsifier's scripted driver (safeacc.falsify.drivers) in the
declared world it draws: the Agreement criteria of safeacc.sim.batch.compare (same
collisions, min gaps within 1 cm, every request within 1e-3 m/s^2 outside ties until the
states separate) and the ACC state of every period before the separation.  The array
forms of the layer functions against the float ones, element by element."""

from __future__ import annotations

from dataclasses import astuple, replace

import numpy as np
import pytest

from safeacc.acc import layer
from safeacc.acc.batch import BatchACC, approach_speed, envelope_gap, estimate, predict
from safeacc.acc.controller import ACCController, Script
from safeacc.control.interface import Observation
from safeacc.core.config import Config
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
    env = envelope_gap(PARAMS, speed)
    assert [float(x) for x in env] == [layer.envelope_gap(PARAMS, float(v)) for v in speed]
    error = rng.uniform(-30.0, 100.0, 400) * (rng.random(400) > 0.05)
    lead = rng.uniform(0.0, 30.0, 400) * (rng.random(400) > 0.2)
    got = approach_speed(PARAMS, error, lead)
    want = [
        layer.approach_speed(PARAMS, float(e), float(v)) for e, v in zip(error, lead, strict=True)
    ]
    assert [float(x) for x in got] == want


def test_estimate_and_predict_on_arrays_are_the_float_ones() -> None:
    rng = np.random.default_rng(4)
    n = 400
    low, high = [0.0, 0.0, -8.0, 0.0, -8.0], [150.0, 35.0, 3.0, 35.0, 3.0]
    obs = rng.uniform(low, high, (n, 5))
    before = np.maximum(obs + rng.normal(0.0, [4.0, 0.5, 0.5, 0.5, 0.5], (n, 5)), low)
    estimated = rng.random(n) > 0.2
    previous = rng.uniform(-8.0, 3.0, n)
    got = estimate(PARAMS, before, estimated, obs, previous)
    ahead = predict(PARAMS, got, previous)
    retargets = 0
    for i in range(n):
        prior = Observation(*before[i]) if estimated[i] else None
        want = layer.estimate(PARAMS, prior, Observation(*obs[i]), float(previous[i]))
        assert tuple(float(x) for x in got[i]) == astuple(want), i
        moved = layer.predict(PARAMS, want, float(previous[i]))
        assert tuple(float(c[i]) for c in ahead) == astuple(moved), i
        retargets += bool(estimated[i] and want.lead_accel == 0.0)
    assert retargets > 10  # both branches of the retarget test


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
