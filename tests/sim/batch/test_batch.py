"""The batched simulator (safeacc.sim.batch.simulation) against the one-by-one one, part
by part and whole.

* NumpyOps: the numeric interface on arrays; ``hybrid.decide`` on arrays equals
  ``hybrid.decide`` on floats element by element, bit for bit, for several configurations.
* The plant (batch_plant.advance) against model.advance element by element.
* The world (batch_world) against safeacc.sim.world's Sensors, Actuation, Lags and Grades:
  exactly equal.
* The MPC (batch_mpc, batch_qp): the program equals MPC.build, the solution DAQP's.
* The lead on the grid (batch_leads) against each scenario's lead().
* Differential: random scenarios (sinusoids, sudden brakes, instant stops, drive-cycle
  windows, random start states) in random worlds inside the declared bounds, batched vs
  ``safeacc.simulate``: same collisions, min gap within 1 cm, every request within
  1e-3 m/s^2 outside tie periods until the states separate, after a separation the
  outcome and min gap within the one-by-one simulator's own spread (safeacc.sim.batch.compare),
  the metrics equal where the states never separate.  Again in worlds whose lag changes
  (each LagModel kind) on roads with a grade (constant or switching) and tyres delivering
  less than the requested braking.  A few dozen scenarios by default; hundreds under
  ``-m slow``.
* Replay: the batched controllers fed the one-by-one runs' observations, every request
  within 1e-3 m/s^2 (outside ties) over whole runs.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import safeacc
from safeacc.control.mpc import MPC
from safeacc.core import hybrid, model
from safeacc.core.config import Config, load_config
from safeacc.core.numpy_ops import NUMPY
from safeacc.core.uncertainty import Measured
from safeacc.sim import scenarios
from safeacc.sim.batch import plant as batch_plant
from safeacc.sim.batch.compare import Agreement, perturbed_runs, tie_aligned_run, ties
from safeacc.sim.batch.controllers import BatchController
from safeacc.sim.batch.leads import lead_grid, lead_rows
from safeacc.sim.batch.mpc import BatchMPC
from safeacc.sim.batch.qp import ActiveSetQP
from safeacc.sim.batch.simulation import CONTROLLERS, BatchResult, seeded_worlds, simulate_batch
from safeacc.sim.batch.world import (
    REFILL_ROWS,
    BatchActuation,
    BatchLags,
    BatchRoads,
    BatchSensors,
    Window,
)
from safeacc.sim.world import (
    Actuation,
    Grades,
    LagModel,
    Lags,
    Road,
    SensorError,
    Sensors,
    World,
    grade_accel,
)
from tests.conftest import REPO_ROOT, drive_cycle_files

PAPER = load_config(REPO_ROOT / "examples" / "paper.toml")
LONG_LATENCY = Config().replace(uncertainty={"latency": 0.25})
CONFIGS = {"default": Config(), "paper": PAPER, "latency-0.25": LONG_LATENCY}
REALISTIC = load_config(REPO_ROOT / "examples" / "realistic_brakes.toml")
VARYING_CONFIGS = {"default": Config(), "realistic-brakes": REALISTIC}
"""The configurations of the differential tests in worlds whose lag and road vary (the
second with a declared grade range and a 0.05 s period)."""


# --------------------------------------------------------------------------- NumpyOps


def test_numpy_ops_elements() -> None:
    a = np.array([1.0, math.nan, 3.0])
    b = np.array([2.0, 0.0, math.nan])
    assert np.array_equal(NUMPY.min(a, b), [1.0, math.nan, math.nan], equal_nan=True)
    assert np.array_equal(NUMPY.max(a, b), [2.0, math.nan, math.nan], equal_nan=True)
    assert np.array_equal(NUMPY.ite(a > 1.5, a, b), [2.0, 0.0, 3.0])
    assert np.array_equal(NUMPY.and_(a > 0, a < 2, a == 1), [True, False, False])
    assert np.array_equal(NUMPY.or_(a > 2, a < 2), [True, False, True])
    assert np.array_equal(NUMPY.not_(a > 2), [True, True, False])
    assert np.array_equal(NUMPY.sqrt(np.array([4.0, 0.0])), [2.0, 0.0])
    index = np.array([2, 0, 1])
    assert np.array_equal(NUMPY.cases(index, 3, lambda i: (10.0, 20.0, 30.0)[i]), [30, 10, 20])
    assert NUMPY.cases(1, 3, lambda i: (10.0, 20.0, 30.0)[i]) == 20.0


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: NUMPY.sqrt(np.array([1.0, -1e-300])), "negative number at element 1"),
        (lambda: NUMPY.cases(np.array([0, 3]), 3, lambda i: 0.0), "index 3 is outside range"),
        (lambda: NUMPY.cases(np.array([0.5]), 3, lambda i: 0.0), "must be an integer"),
        (lambda: NUMPY.finite(np.array([0.0, math.inf]), "gap"), "gap must be a finite"),
        (lambda: NUMPY.finite(np.array([math.nan]), "v_mpc"), "v_mpc must be a finite"),
    ],
)
def test_numpy_ops_refuse(call: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()  # type: ignore[operator]


def _decide_inputs(rng: np.random.Generator, p: hybrid.DecisionParams, n: int) -> dict:
    return {
        "level": rng.integers(0, len(p.ladder.levels), n),
        "pending": tuple(rng.uniform(-12.0, 3.0, n) for _ in range(p.vmax.pending_count)),
        "m": Measured(
            rng.uniform(-2.0, 150.0, n),
            rng.uniform(0.0, 35.0, n) * (rng.random(n) > 0.1),
            rng.uniform(-12.0, 3.0, n),
            rng.uniform(0.0, 35.0, n),
        ),
        "v_mpc": rng.uniform(-5.0, 40.0, n),
        "u_mpc": rng.uniform(-8.0, 4.0, n),
        "mpc_ok": rng.random(n) < 0.8,
    }


@pytest.mark.parametrize(
    "config",
    [
        Config(),
        PAPER,
        LONG_LATENCY,
        Config().replace(safe={"vmax_model": "ideal"}, uncertainty={"latency": 0.0}),
        Config().replace(safe={"reading": "closing"}),
        Config().replace(safe={"reading": "relative"}),
    ],
    ids=["default", "paper", "latency-0.25", "ideal", "closing", "relative"],
)
def test_decide_on_arrays_is_decide_on_floats(config: Config) -> None:
    """The proved decision, vectorised through NumpyOps, bit for bit."""
    p = hybrid.DecisionParams.from_config(config)
    rng = np.random.default_rng(7)
    n = 3000
    x = _decide_inputs(rng, p, n)
    d = hybrid.decide(
        p, x["level"], x["pending"], x["m"], x["v_mpc"], x["u_mpc"], x["mpc_ok"], ops=NUMPY
    )
    for i in range(n):
        e = hybrid.decide(
            p,
            int(x["level"][i]),
            tuple(float(u[i]) for u in x["pending"]),
            Measured(*(float(v[i]) for v in x["m"])),
            float(x["v_mpc"][i]),
            float(x["u_mpc"][i]),
            bool(x["mpc_ok"][i]),
        )
        for name in ("level", "v_safe", "v_max", "target", "mode", "emergency", "accel"):
            assert getattr(d, name)[i] == getattr(e, name), (i, name)
        for got, want in zip(d.bounds, e.bounds, strict=True):
            assert got[i] == want


def test_decide_on_arrays_refuses_a_nan_naming_it() -> None:
    p = hybrid.DecisionParams.from_config(Config())
    x = _decide_inputs(np.random.default_rng(1), p, 4)
    gap = x["m"].gap.copy()
    gap[2] = math.nan
    with pytest.raises(ValueError, match="gap must be a finite number, got nan at element 2"):
        hybrid.decide(
            p,
            x["level"],
            x["pending"],
            x["m"]._replace(gap=gap),
            x["v_mpc"],
            x["u_mpc"],
            x["mpc_ok"],
            ops=NUMPY,
        )


# --------------------------------------------------------------------------- plant


@pytest.mark.parametrize("grades", [0.0, 1.5], ids=["flat", "graded"])
def test_plant_equals_model_advance(grades: float) -> None:
    """Element by element, including stops inside a piece, standing, restarts, t = 0; on
    a flat road and with grades adding up to +-``grades`` [m/s^2] (a fifth of them 0)."""
    rng = np.random.default_rng(3)
    n = 20000
    v0 = np.where(rng.random(n) < 0.3, 0.0, rng.uniform(0.0, 3.0, n) * rng.choice([1, 10], n))
    a0 = rng.uniform(-12.0, 3.0, n) * (rng.random(n) > 0.1)
    u = rng.uniform(-12.0, 3.0, n) * (rng.random(n) > 0.05)
    t = np.where(rng.random(n) < 0.5, 0.1, rng.uniform(0.0, 0.1, n)) * (rng.random(n) > 0.02)
    tau = rng.uniform(0.2, 0.5, n)
    g = rng.uniform(-grades, grades, n) * (rng.random(n) > 0.2)
    dp, v, a = batch_plant.advance(v0, a0, u, t, tau, g if grades else None)
    stops = restarts = 0
    for i in range(n):
        x = (float(v0[i]), float(a0[i]), float(u[i]), float(t[i]), float(tau[i]), float(g[i]))
        want = model.advance(*x)
        assert dp[i] == pytest.approx(want[0], abs=1e-12), i
        assert v[i] == pytest.approx(want[1], abs=1e-12), i
        assert a[i] == pytest.approx(want[2], abs=1e-12), i
        assert v[i] >= 0.0 and dp[i] >= 0.0
        stops += v0[i] > 0.0 and want[1] == 0.0
        restarts += v0[i] == 0.0 and a0[i] + g[i] <= 0.0 and want[1] > 0.0
    assert stops > 100 and restarts > (100 if grades == 0.0 else 40)  # branches exercised


def test_plant_matches_model_plant_over_a_drive() -> None:
    """Many steps of batch_plant against model.Plant.step: the errors do not build up (on
    grades, half of the cars with tyres delivering less than the brakes)."""
    rng = np.random.default_rng(5)
    n, tau = 50, 0.3
    grade = rng.uniform(-0.6, 0.6, n)
    friction = np.where(rng.random(n) < 0.5, rng.uniform(4.0, 11.0, n), math.inf)
    plants = [
        model.Plant(
            tau, 3.0, 12.0, speed=float(s), grade=float(g), friction=f if f < math.inf else None
        )
        for s, g, f in zip(rng.uniform(0, 20, n), grade, friction, strict=True)
    ]
    pos, speed, act = np.zeros(n), np.array([p.speed for p in plants]), np.zeros(n)
    brake = np.minimum(12.0, friction)
    for _ in range(600):
        u = rng.uniform(-14.0, 4.0, n)
        dp, speed, act = batch_plant.advance(
            speed, act, batch_plant.limit(u, brake, 3.0), np.full(n, 0.1), np.full(n, tau), grade
        )
        pos += dp
        for i, p in enumerate(plants):
            p.step(float(u[i]), 0.1)
    for i, p in enumerate(plants):
        assert pos[i] == pytest.approx(p.position, abs=1e-9)
        assert speed[i] == pytest.approx(p.speed, abs=1e-9)
        assert act[i] == pytest.approx(p.actuator, abs=1e-9)
        assert batch_plant.measured_accel(speed[i : i + 1], act[i : i + 1])[0] == pytest.approx(
            p.accel, abs=1e-9
        )


# --------------------------------------------------------------------------- world


@pytest.mark.parametrize("kind", ["none", "uniform", "bias", "adversarial"])
def test_sensors_equal_world_sensors(kind: str) -> None:
    """The same errors, bit for bit, for every kind (one channel without error)."""
    errors = [
        SensorError(
            kind, gap=0.5, ego_speed=0.2, ego_accel=0.0, lead_speed=0.5, seed=s, switch_time=0.7
        )
        for s in (0, 1, 99)
    ]
    batch = BatchSensors(errors, 0.1)
    singles = [Sensors(e) for e in errors]
    rng = np.random.default_rng(0)
    for k in range(150):  # more than two chunks
        true = {name: rng.uniform(-0.3, 20.0, 3) for name in ("gap", "ego_speed", "lead_speed")}
        true["ego_accel"] = rng.uniform(-5.0, 3.0, 3)
        seen = batch.measure(k, true)
        for i, s in enumerate(singles):
            want = s.measure(k * 0.1, {name: float(v[i]) for name, v in true.items()})
            for name, value in want.items():
                assert seen[name][i] == value, (k, i, name)


def test_sensors_keep_rows() -> None:
    errors = [SensorError("uniform", gap=1.0, seed=s) for s in range(4)]
    batch, singles = BatchSensors(errors, 0.1), [Sensors(e) for e in errors]
    true = {name: np.full(4, 10.0) for name in ("gap", "ego_speed", "ego_accel", "lead_speed")}
    for k in range(100):
        if k == 30:
            batch.keep(np.array([1, 3]))
            singles = [singles[1], singles[3]]
            true = {name: v[:2] for name, v in true.items()}
        seen = batch.measure(k, true)
        for i, s in enumerate(singles):
            assert seen["gap"][i] == s.measure(k * 0.1, {n: 10.0 for n in true})["gap"]


@pytest.mark.parametrize(
    "world",
    [
        World(),
        World(latency=0.1),
        World(latency=0.15),
        World(latency=0.37),
        World(latency=0.1, latency_model="random", latency_seed=4),
        World(latency=0.25, latency_model="random", latency_seed=11),
    ],
    ids=["none", "0.1", "0.15", "0.37", "random-0.1", "random-0.25"],
)
def test_actuation_equals_world_actuation(world: World) -> None:
    """The same pieces (inputs and durations, bit for bit) in every period."""
    worlds = [world, dataclasses.replace(world, latency_seed=world.latency_seed + 1)]
    rng = np.random.default_rng(2)
    batch = BatchActuation(worlds, 0.1, np.array([0.5, -1.0]))
    singles = [Actuation(worlds[0], 0.1, 0.5), Actuation(worlds[1], 0.1, -1.0)]
    for k in range(200):
        request = rng.uniform(-12.0, 3.0, 2)
        pieces = batch.period_pieces(k, request)
        for i, s in enumerate(singles):
            want = s.period(float(request[i]))
            got = [(float(u[i]), float(d[i])) for u, d in pieces if d[i] > 0.0]
            assert got == want, (k, i)


LAGS = [
    LagModel("direction", rise=0.2, fall=0.5),
    LagModel("random", low=0.2, high=0.5, seed=3),
    LagModel("sequence", values=(0.3, 0.25, 0.45, 0.2)),
    LagModel("sequence", values=tuple(np.linspace(0.2, 0.5, 100).tolist())),
]


@pytest.mark.parametrize("lag", [None, *LAGS], ids=["constant", "direction", "random",
                                                    "sequence-4", "sequence-100"])  # fmt: skip
def test_lags_equal_world_lags(lag: LagModel | None) -> None:
    """The lag of every piece, bit for bit, over more than two chunks, rows dropped."""
    worlds = [
        World(actuator_lag=None if lag else 0.45, lag=lag),
        World(lag=dataclasses.replace(lag, seed=lag.seed + 1)) if lag else World(),
        World(lag=LagModel("random", low=0.25, high=0.3, seed=7)),
    ]
    batch = BatchLags(worlds, 0.3)
    singles = [Lags(w, 0.3) for w in worlds]
    rng = np.random.default_rng(1)
    for k in range(200):
        if k == 70:
            batch.keep(np.array([0, 1]))
            singles = singles[:2]
        tau = batch.period(k)
        for _ in range(2):  # two pieces in a period
            actuator, applied = rng.uniform(-6.0, 3.0, (2, len(singles)))
            got = batch.piece(tau, actuator, applied)
            for i, s in enumerate(singles):
                want = s.tau(k, float(actuator[i]), float(applied[i]))
                assert got[i] == want, (k, i)
                assert (
                    batch.piece_of(i, float(tau[i]), float(actuator[i]), float(applied[i])) == want
                )


@pytest.mark.parametrize("period", [0.1, 0.05])
def test_roads_equal_world_grades(period: float) -> None:
    """The grade of every period, bit for bit (constant and switching roads, rows dropped),
    and the deceleration the brakes and the tyres deliver."""
    roads = [
        Road(),
        Road(grade_low=-0.06, grade_high=-0.06, friction=7.5),
        Road(grade_low=-0.08, grade_high=0.05, switch_time=0.4, seed=5),
        Road(grade_low=0.0, grade_high=0.1, switch_time=3.0, seed=6, friction=20.0),
    ]
    batch = BatchRoads(roads, period, 12.0)
    assert batch.brake.tolist() == [12.0, 7.5, 12.0, 12.0]
    singles = [Grades(r) for r in roads]
    switched = set()
    for k in range(300):
        if k == 100:
            batch.keep(np.array([1, 2]))
            singles = singles[1:3]
        got = batch.grade(k)
        for i, s in enumerate(singles):
            want = s.accel(k * period)
            assert got[i] == want, (k, i)
            switched.add((i, want))
    assert len(switched) > 20  # the switching road switched
    assert grade_accel(-0.06) in {g for _, g in switched}


# --------------------------------------------------------------------------- MPC


def _observations(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    gap = rng.uniform(0.3, 90.0, n)
    speed = rng.uniform(0.0, 32.0, n) * (rng.random(n) > 0.15)
    accel = rng.uniform(-6.0, 3.0, n)
    lead_speed = rng.uniform(0.0, 32.0, n) * (rng.random(n) > 0.1)
    lead_accel = rng.uniform(-9.0, 3.0, n) * (rng.random(n) > 0.2)
    return gap, speed, accel, lead_speed, lead_accel


@pytest.mark.parametrize(
    "config", [Config(), Config().replace(mpc={"horizon": 6})], ids=["N=10", "N=6"]
)
def test_mpc_program_and_solution_equal_the_one_by_one(config: Config) -> None:
    rng = np.random.default_rng(4)
    n = 1500
    obs = _observations(rng, n)
    batch, single = BatchMPC(config), MPC(config)
    q, lower, upper = batch.build(*obs)
    sides = np.zeros((n, 2 * config.mpc.horizon), dtype=np.int8)
    ok, v_mpc, u0, stats = batch.solve(*obs, sides)
    assert ok.all() and stats.failed == 0
    assert stats.warm + stats.updated + stats.fallback == n
    for i in range(n):
        o = tuple(float(x[i]) for x in obs)
        data = single.build(*o)
        np.testing.assert_allclose(q[i], data.q, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(lower[i], data.lower, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(upper[i], data.upper, rtol=1e-12, atol=1e-9)
        res = single.solve(*o)
        assert res.ok
        assert u0[i] == pytest.approx(res.u0, abs=1e-8), i
        assert v_mpc[i] == pytest.approx(res.v_mpc, abs=1e-8), i
    # Warm: the same programs again are all certified on the working sets just found.
    ok2, _, u0_again, stats2 = batch.solve(*obs, sides)
    assert ok2.all() and stats2.warm == n
    np.testing.assert_allclose(u0_again, u0, atol=1e-9)


def test_qp_failure_is_reported_per_row_not_raised() -> None:
    config = Config()
    batch = BatchMPC(config)
    n = 3
    q, lower, upper = batch.build(*_observations(np.random.default_rng(0), n))
    lower[1, 0], upper[1, 0] = 1.0, -1.0  # row 1: u_0 >= 1 and u_0 <= -1, infeasible
    qp = ActiveSetQP(batch.p, batch.a, config.mpc.horizon, config.mpc.max_iter)
    sides = np.zeros((n, 2 * config.mpc.horizon), dtype=np.int8)
    x, ok, stats = qp.solve(q, lower, upper, sides)
    assert ok.tolist() == [True, False, True]
    assert np.isnan(x[1]).all() and np.isfinite(x[[0, 2]]).all()
    assert stats.failed == 1 and sum(stats.statuses.values()) == 1


def test_compiled_and_numpy_qp_paths_agree() -> None:
    """The compiled row-by-row solver (where numba is installed) and the grouped numpy
    one, the reference: the same optimum within 1e-9 from the same warm starts, every row
    accounted for, and the same working sets where both certify."""
    pytest.importorskip("numba")
    config = Config()
    batch = BatchMPC(config)
    assert batch.qp.method == "compiled"
    n, m = 1500, 2 * config.mpc.horizon
    q, lower, upper = batch.build(*_observations(np.random.default_rng(5), n))
    out = {}
    for method in ("compiled", "numpy"):
        qp = ActiveSetQP(batch.p, batch.a, config.mpc.horizon, config.mpc.max_iter, method)
        assert qp.method == method
        sides = np.zeros((n, m), dtype=np.int8)
        x, ok, stats = qp.solve(q, lower, upper, sides)
        assert ok.all() and stats.warm + stats.updated + stats.fallback == n
        assert stats.updated > 0
        again = qp.solve(q, lower, upper, sides.copy())
        assert again[2].warm == n  # warm now: every row certified at once
        out[method] = x
    np.testing.assert_allclose(out["compiled"], out["numpy"], rtol=0.0, atol=1e-9)


def _assert_factors_match_their_sets(factors: np.ndarray, h: np.ndarray, n: int) -> None:
    """Each row of the compiled kernel's ``factors`` is the Cholesky factor of H_WW of the
    set it names (its count, its rows), or names none (-1)."""
    for row in factors:
        k = int(row[0])
        if k < 0:
            continue
        idx = row[1 : 1 + k].astype(int)
        packed = row[1 + n :]
        want = np.linalg.cholesky(h[np.ix_(idx, idx)]) if k else np.zeros((0, 0))
        got = np.array([[packed[a * (a + 1) // 2 + b] if b <= a else 0.0 for b in range(k)]
                        for a in range(k)]).reshape(k, k)  # fmt: skip
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)


def test_a_kept_factorisation_gives_the_floats_of_a_new_one() -> None:
    """The compiled kernel keeps each row's factorisation of H_WW from call to call and
    reuses it while the row's working set stays: a sequence of batches solved with the
    factors kept (the same programs come back, so some are reused, and random ones in
    between change each row's set) gives, bit for bit, what the kernel gives with every
    factor computed afresh, rounds and working sets included; after every call each kept
    factor is that of the set it names."""
    compiled_qp = pytest.importorskip("safeacc.control.compiled_qp")
    config = Config()
    batch = BatchMPC(config)
    n, horizon = 400, config.mpc.horizon
    m = 2 * horizon
    rng = np.random.default_rng(11)
    programs = [batch.build(*_observations(rng, n)) for _ in range(3)]
    maps = compiled_qp.maps(batch.p, batch.a)
    h = maps[3].reshape(m, m)
    scratch = np.zeros(compiled_qp.scratch_size(horizon, m))
    size = compiled_qp.factor_size(horizon)
    kept = np.zeros((n, size))
    sides = {"kept": np.zeros((n, m), dtype=np.int8), "new": np.zeros((n, m), dtype=np.int8)}
    reused = 0
    for i in [0, 1, 0, 0, 2, 1, 1]:
        out = {}
        for name, factors in (("kept", kept), ("new", np.zeros((n, size)))):
            x, rounds = np.empty((n, horizon)), np.empty(n)
            before = factors.copy()
            args = (*(a.ravel() for a in programs[i]), sides[name].ravel(), x.ravel(), rounds)
            compiled_qp.solve_rows(*maps, *args, scratch, factors.ravel())
            out[name] = (x, rounds)
            if name == "kept":
                reused += int(((rounds == 1) & (factors == before).all(axis=1)).sum())
        assert np.array_equal(out["kept"][1], out["new"][1])
        certified = out["new"][1] > 0  # (the others' x is the caller's to fill, by DAQP)
        assert certified.mean() > 0.5
        assert out["kept"][0][certified].tobytes() == out["new"][0][certified].tobytes()
        assert np.array_equal(sides["kept"], sides["new"])
        _assert_factors_match_their_sets(kept, h, horizon)
    assert reused > n  # rows certified at once on a factor they kept (not one rewritten)


def test_a_factorisation_that_fails_leaves_no_factor_named_for_another_set() -> None:
    """A dependent working set (u_0's bound and v_1's, rows parallel in C, with u_1's
    and v_2's: every try of the kernel meets a dependent set) fails its factorisation
    part way, after overwriting the start of the row's kept factor, that of {u_2}: the
    row then names no set, or one whose factor it holds."""
    compiled_qp = pytest.importorskip("safeacc.control.compiled_qp")
    config = Config()
    batch = BatchMPC(config)
    horizon = config.mpc.horizon
    m = 2 * horizon
    maps = compiled_qp.maps(batch.p, batch.a)
    h = maps[3].reshape(m, m)
    factors = np.zeros((1, compiled_qp.factor_size(horizon)))
    factors[0, :2] = 1, 2  # {u_2}: H_WW = h[2, 2]
    factors[0, 1 + horizon] = math.sqrt(h[2, 2])
    _assert_factors_match_their_sets(factors, h, horizon)
    q, lower, upper = batch.build(*(np.array([v]) for v in (30.0, 20.0, 0.0, 20.0, 0.0)))
    sides = np.zeros((1, m), dtype=np.int8)
    sides[0, [0, 1, horizon, horizon + 1]] = 1
    rounds, x = np.empty(1), np.empty((1, horizon))
    args = (q.ravel(), lower.ravel(), upper.ravel(), sides.ravel(), x.ravel(), rounds)
    scratch = np.zeros(compiled_qp.scratch_size(horizon, m))
    compiled_qp.solve_rows(*maps, *args, scratch, factors.ravel())
    assert rounds[0] == -1
    _assert_factors_match_their_sets(factors, h, horizon)


def test_a_working_set_that_is_not_contiguous_is_updated_in_place() -> None:
    """The compiled kernel works on flat copies of arrays that are not contiguous; the
    working sets it finds are written back into the caller's array."""
    config = Config()
    batch = BatchMPC(config)
    n, m = 50, 2 * config.mpc.horizon
    program = batch.build(*_observations(np.random.default_rng(12), n))
    strided = np.zeros((n, 2 * m), dtype=np.int8)[:, ::2]
    contiguous = np.zeros((n, m), dtype=np.int8)
    x_strided, _, _ = batch.qp.solve(*program, strided)
    fresh = ActiveSetQP(batch.p, batch.a, config.mpc.horizon, config.mpc.max_iter)
    x_contiguous, _, _ = fresh.solve(*program, contiguous)
    assert np.abs(strided).sum() > 0
    assert np.array_equal(strided, contiguous)
    assert x_strided.tobytes() == x_contiguous.tobytes()


def test_qp_method_is_checked() -> None:
    with pytest.raises(ValueError, match="method must be"):
        ActiveSetQP(np.eye(2), np.vstack([np.eye(2), np.ones((1, 2))]), 2, 100, "fast")
    with pytest.raises(ValueError, match="first n rows"):
        ActiveSetQP(np.eye(2), np.vstack([np.eye(2)[:1], np.ones((2, 2))]), 1, 100, "compiled")


def test_qp_refuses_a_constraint_matrix_without_the_bounds_first() -> None:
    with pytest.raises(ValueError, match="identity"):
        ActiveSetQP(np.eye(2), np.ones((4, 2)), 2, 100)


# --------------------------------------------------------------------------- leads


def _lead_scenarios() -> list[scenarios.Scenario]:
    base = scenarios.sinusoid(9.0, 17.0, duration=60.0)
    profile = scenarios.from_profile([0.0, 5.0, 9.0, 30.0], [3.0, 14.0, 0.0, 20.0])
    return [
        base,
        scenarios.sudden_brake(12.0, 30.0, 7.0, duration=60.0),
        scenarios.sudden_brake(12.0, 30.0, 12.0, brake_time=0.0, duration=60.0),
        profile,
        scenarios.with_instant_stop(base, 21.3),
        scenarios.with_instant_stop(profile, 7.0),
        scenarios.with_instant_stop(scenarios.with_instant_stop(base, 40.0), 12.0),
    ]


@pytest.mark.parametrize("scenario", _lead_scenarios(), ids=lambda s: s.name)
def test_lead_grid_equals_lead(scenario: scenarios.Scenario) -> None:
    rng = np.random.default_rng(8)
    t = np.concatenate([np.arange(0, 700) * 0.1, rng.uniform(0.0, 70.0, 300)])
    got = lead_grid(scenario, t)
    for j, x in enumerate(t):
        np.testing.assert_allclose(got[j], scenario.lead(float(x)), rtol=1e-13, atol=1e-12)


def test_lead_rows_equal_lead_grid_to_the_bit() -> None:
    """Every row of one call, at its own instants (rows due at different periods), equal
    to the row's own :func:`lead_grid` bit for bit: the vectorised rows (sinusoids,
    sudden brakes, as instant stops' bases) and the others (profiles, nested stops)."""
    rows = _lead_scenarios() * 3
    rng = np.random.default_rng(4)
    starts = rng.integers(0, 650, size=len(rows))
    t = (starts[:, None] + np.arange(64)[None, :]) * 0.1
    got = lead_rows(rows, t)
    for r, scenario in enumerate(rows):
        want = lead_grid(scenario, t[r])
        assert np.array_equal(got[r].view(np.int64), want.view(np.int64)), scenario.name


def test_a_window_no_row_reads_allocates_nothing() -> None:
    """The default world's streams (no sensor error, latency, lag or grade stream) leave
    their windows unallocated; a window is allocated at its first read, and rows kept
    and appended either way."""
    window = Window(5, (4,))
    window.keep(np.array([0, 2, 4]))
    window.extend(Window(2, (4,)))
    assert window.data is None and window.start.size == 5

    def fill(rows: np.ndarray, starts: np.ndarray) -> np.ndarray:
        return np.broadcast_to((rows + 100 * starts)[:, None, None], (rows.size, 64, 4))

    got = window.at(3, fill, np.array([True, False, True, False, False]))
    assert window.data is not None and window.data.shape == (5, 64, 4)
    assert got[:, 0].tolist() == [300.0, 0.0, 302.0, 0.0, 0.0]
    window.extend(Window(1, (4,)))
    assert window.data.shape == (6, 64, 4)


def test_a_window_refills_at_most_refill_rows_a_call() -> None:
    """The fill's temporaries stay bounded: 600 rows due at once are filled in calls of
    at most REFILL_ROWS rows, every row once, with its own values."""
    calls: list[int] = []

    def fill(rows: np.ndarray, starts: np.ndarray) -> np.ndarray:
        calls.append(rows.size)
        return np.broadcast_to(rows[:, None].astype(float), (rows.size, 64))

    window = Window(600)
    got = window.at(0, fill)
    assert max(calls) <= REFILL_ROWS and sum(calls) == 600 and len(calls) > 1
    assert got.tolist() == list(range(600))


# --------------------------------------------------------------------------- differential


def _cycle_window(rng: np.random.Generator, path: Path, duration: float) -> scenarios.Scenario:
    profile = scenarios.from_csv(path)
    times, speeds = np.asarray(profile.times), np.asarray(profile.speeds)
    start = rng.uniform(0.0, max(times[-1] - duration, 0.0))
    inside = (times >= start) & (times <= start + duration)
    t = np.concatenate([[start], times[inside], [start + duration]])
    v = np.interp(t, times, speeds)
    keep = np.concatenate([[True], np.diff(t) > 1e-9])
    return scenarios.from_profile(
        t[keep] - start,
        v[keep],
        initial_gap=rng.uniform(5.0, 40.0),
        initial_ego_speed=rng.uniform(0.0, 1.0) * v[0],
        name=f"{path.stem} from {start:.0f} s",
        initial_ego_accel=rng.uniform(-2.0, 1.0),
    )


def random_case(
    rng: np.random.Generator, config: Config, duration: float, varying: bool = False
) -> tuple[scenarios.Scenario, World]:
    """A random scenario and a random world inside the declared bounds of ``config``;
    ``varying``: also a lag that changes and a road (:func:`varying_world`)."""
    cycles = drive_cycle_files()
    kind = rng.integers(0, 5 if cycles else 4)
    a, period = rng.uniform(0.0, 12.0), rng.uniform(6.0, 40.0)
    start = {"initial_gap": rng.uniform(4.0, 40.0), "initial_ego_speed": rng.uniform(0.0, 20.0)}
    if kind == 0:
        s: scenarios.Scenario = scenarios.sinusoid(a, period, duration=duration, **start)
    elif kind == 1:
        s = scenarios.sudden_brake(
            a,
            period,
            rng.uniform(2.0, 12.0),
            brake_time=rng.uniform(0.0, duration - 3.0),
            duration=duration,
            **start,
        )
    elif kind == 2:
        base = scenarios.sinusoid(a, period, duration=duration, **start)
        s = scenarios.with_instant_stop(base, rng.uniform(1.0, duration - 1.0))
    elif kind == 3:  # a start state with the actuator already acting
        base = scenarios.sudden_brake(a, period, rng.uniform(2.0, 12.0), duration=duration, **start)
        s = dataclasses.replace(base, initial_ego_accel=float(rng.uniform(-6.0, 3.0)))
    else:
        s = _cycle_window(rng, cycles[int(rng.integers(len(cycles)))], duration)
    u = config.uncertainty
    sensor = SensorError(
        str(rng.choice(["none", "uniform", "bias", "adversarial"])),
        gap=u.gap_error,
        ego_speed=u.ego_speed_error,
        ego_accel=u.ego_accel_error,
        lead_speed=u.lead_speed_error,
        seed=int(rng.integers(1 << 30)),
        switch_time=float(rng.uniform(0.3, 3.0)),
    )
    world = World(
        actuator_lag=float(rng.uniform(u.actuator_lag_min, u.actuator_lag_max)),
        latency=float(rng.uniform(0.0, 1.0) * u.latency if rng.random() < 0.3 else u.latency),
        latency_model=str(rng.choice(["fixed", "random"])),
        latency_seed=int(rng.integers(1 << 30)),
        sensor=sensor,
        initial_request=(
            None if rng.random() < 0.5 else float(rng.uniform(-config.safe.emergency_brake, 3.0))
        ),
    )
    return s, varying_world(rng, config, world, duration) if varying else world


def varying_world(rng: np.random.Generator, config: Config, world: World, duration: float) -> World:
    """``world`` with a random true lag in the declared range (constant, or a LagModel of
    each kind: direction, random per period, a sequence shorter than the run) and a
    random road: flat, a constant grade or a grade switching at random instants, in
    [-0.08, 0.08] (beyond the default's declared flat road), and half of the time tyres
    delivering 40-95 % of the emergency braking the controller requests."""
    u = config.uncertainty
    lo, hi = u.actuator_lag_min, u.actuator_lag_max
    kind = str(rng.choice(["constant", "direction", "random", "sequence"]))
    seed = int(rng.integers(1 << 30))
    a, b = sorted(float(x) for x in rng.uniform(lo, hi, 2))
    lag = {
        "constant": None,
        "direction": LagModel("direction", rise=a, fall=b),
        "random": LagModel("random", low=a, high=b, seed=seed),
        "sequence": LagModel(
            "sequence",
            values=tuple(
                rng.uniform(lo, hi, int(rng.integers(1, round(duration / config.control.period))))
            ),
        ),
    }[kind]
    low, high = sorted(float(x) for x in rng.uniform(-0.08, 0.08, 2))
    road = str(rng.choice(["flat", "constant", "switching"]))
    if road != "switching":
        low = high = 0.0 if road == "flat" else low
    brake = config.safe.emergency_brake
    friction = float(rng.uniform(0.4, 0.95) * brake) if rng.random() < 0.5 else None
    return dataclasses.replace(
        world,
        actuator_lag=world.actuator_lag if lag is None else None,
        lag=lag,
        road=Road(low, high, float(rng.uniform(0.5, 5.0)), int(rng.integers(1 << 30)), friction),
    )


def _differential(
    controller: str,
    config: Config,
    count: int,
    seed: int,
    duration: float,
    varying: bool = False,
) -> Agreement:
    rng = np.random.default_rng(seed)
    cases = [random_case(rng, config, duration, varying) for _ in range(count)]
    result = simulate_batch(
        controller, [c[0] for c in cases], config, [c[1] for c in cases], record=True
    )
    agreement = Agreement()
    for i, (s, w) in enumerate(cases):
        trace = safeacc.simulate(controller, s, config, w)
        separated = agreement.separated

        def spread(s: scenarios.Scenario = s, w: World = w, i: int = i) -> list[safeacc.Trace]:
            runs = perturbed_runs(controller, s, config, w)
            if controller == "hybrid":
                runs.append(tie_aligned_run(s, config, w, result, i))
            return runs

        agreement.add(i, trace, result, spread)
        if agreement.separated == separated:  # the states agree throughout: so do the metrics
            _check_metrics(trace, result, i)
    print(controller, agreement.summary())  # the figures, shown with pytest -s
    return agreement


def _check_metrics(trace: safeacc.Trace, result: BatchResult, i: int) -> None:
    """The batch's metrics against Trace.metrics() (same samples, same definitions)."""
    want, got = trace.metrics(), result.metrics(i)
    assert got["collided"] == want["collided"]
    if want["collided"]:
        assert got["collision_time"] == pytest.approx(want["collision_time"], abs=0.1)
        return
    assert got["duration"] == pytest.approx(want["duration"], abs=1e-9)
    for key in (
        "mean_speed",
        "mean_gap",
        "final_gap",
        "performance",
        "occupancy",
        "accel_variance",
        "max_speed_over_vmax",
    ):
        assert got[key] == pytest.approx(want[key], rel=1e-6, abs=1e-6, nan_ok=True), key
    assert got["solver_failures"] == want["solver_failures"]


def _check_quick(agreement: Agreement) -> None:
    """The quick differential runs' criteria (12 scenarios of 30 s): every check met, at
    most 3 separations."""
    assert agreement.ok, agreement.summary() | {"bad": agreement.bad[:5]}
    assert agreement.periods > 12 * 100
    assert agreement.separated <= 3, agreement.summary()


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("config_name", list(CONFIGS))
def test_differential(controller: str, config_name: str) -> None:
    """Closed loop: batched against one by one (module docstring, safeacc.sim.batch.compare)."""
    seed = 10 * list(CONFIGS).index(config_name) + CONTROLLERS.index(controller)
    agreement = _differential(controller, CONFIGS[config_name], 12, seed, duration=30.0)
    _check_quick(agreement)


@pytest.mark.slow
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("config_name", list(CONFIGS))
def test_differential_long(controller: str, config_name: str) -> None:
    seed = 1000 + 10 * list(CONFIGS).index(config_name) + CONTROLLERS.index(controller)
    agreement = _differential(controller, CONFIGS[config_name], 150, seed, duration=60.0)
    assert agreement.ok, agreement.summary() | {"bad": agreement.bad[:5]}
    # A separation right after a tie is the discontinuous Switch; the others are closed
    # loops amplifying rounding (the module docstring of safeacc.sim.batch.compare; 13 of
    # 150 at most, measured): their outcomes are checked against the spread above.
    assert agreement.separated - agreement.separated_after_tie <= 30, agreement.summary()


# test_differential and its _long run again on VARYING_CONFIGS: alike in shape, with
# their own seeds, worlds and (in _long) criteria.
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("config_name", list(VARYING_CONFIGS))
def test_differential_varying_worlds(controller: str, config_name: str) -> None:
    """The closed loop in worlds whose lag changes, on grades, with weak tyres."""
    seed = 700 + 10 * list(VARYING_CONFIGS).index(config_name) + CONTROLLERS.index(controller)
    config = VARYING_CONFIGS[config_name]
    agreement = _differential(controller, config, 12, seed, duration=30.0, varying=True)
    _check_quick(agreement)


@pytest.mark.slow
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("config_name", list(VARYING_CONFIGS))
def test_differential_varying_worlds_long(controller: str, config_name: str) -> None:
    seed = 1700 + 10 * list(VARYING_CONFIGS).index(config_name) + CONTROLLERS.index(controller)
    config = VARYING_CONFIGS[config_name]
    agreement = _differential(controller, config, 150, seed, duration=60.0, varying=True)
    # Every collision outcome and every request before a separation as the criteria say.
    # One min gap may lie outside the one-by-one spread: measured, realistic-brakes hybrid
    # scenario 41 (a 7.6 % downhill, start-up behind a stopped lead) separates after the
    # MPC's u0 differs by 6.6e-5 m/s^2 (DAQP's tolerance at a vertex, docs/batch.md), and
    # the 20 Hz loop spreads its min gap over 9 cm one by one, the batch 2.8 cm beyond.
    assert not agreement.collision_mismatches and not agreement.bad, agreement.summary()
    assert len(agreement.gap_bad) <= 1, agreement.summary() | {"gap_bad": agreement.gap_bad}
    assert agreement.separated - agreement.separated_after_tie <= 30, agreement.summary()


# --------------------------------------------------------------------------- API


def _few() -> list[scenarios.Scenario]:
    return [
        scenarios.sinusoid(6.0, 10.0, duration=20.0),
        scenarios.sudden_brake(12.0, 10.0, 12.0, duration=25.0),
        scenarios.with_instant_stop(scenarios.sinusoid(9.0, 20.0, duration=15.0), 6.0),
        scenarios.sinusoid(12.0, 30.0, duration=8.0, initial_gap=2.0, initial_ego_speed=15.0),
    ]


def test_a_result_does_not_depend_on_the_batch() -> None:
    """Scenario i alone and among others: the same numbers (random worlds included)."""
    few = _few()
    worlds = seeded_worlds(World.inside(Config(), sensor="uniform"), [3, 1, 4, 1])
    worlds[2] = dataclasses.replace(worlds[2], latency_model="random")
    together = simulate_batch("hybrid", few, world=worlds)
    for i, s in enumerate(few):
        alone = simulate_batch("hybrid", [s], world=[worlds[i]])
        for name in ("min_gap", "mean_speed", "final_gap", "mode_share", "collided"):
            np.testing.assert_allclose(
                getattr(alone, name)[0], getattr(together, name)[i], rtol=1e-12, atol=1e-12
            )


def test_seeded_worlds_differ_and_repeat() -> None:
    worlds = seeded_worlds(World(latency=0.1, latency_model="random"), [0, 1, 0])
    assert worlds[0] == worlds[2] and worlds[0] != worlds[1]
    assert worlds[0].sensor.seed != worlds[0].latency_seed


def test_workers_give_the_same_result() -> None:
    """Split over two processes: the same results, to rounding (the products of a group of
    scenarios may round differently in the last bit with another batch shape)."""
    few = _few() * 2
    one = simulate_batch("hybrid", few, record=True)
    two = simulate_batch("hybrid", few, record=True, workers=2)
    for name in ("collided", "periods", "emergency_periods", "solver_failures"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name))
    for name in ("min_gap", "mean_speed", "mode_share", "performance"):
        np.testing.assert_allclose(getattr(one, name), getattr(two, name), rtol=1e-12)
    assert one.record is not None and two.record is not None
    np.testing.assert_allclose(one.record["gap"], two.record["gap"], rtol=1e-12, atol=1e-12)
    assert two.qp.warm + two.qp.updated + two.qp.fallback == one.periods.sum()


def test_collisions_and_records() -> None:
    """The MPC alone collides with an instant stop; the record ends at the contact."""
    s = scenarios.with_instant_stop(scenarios.sinusoid(9.0, 20.0, duration=40.0), 23.0)
    r = simulate_batch("mpc", [s, scenarios.sinusoid(6.0, 10.0, duration=5.0)], record=True)
    trace = safeacc.simulate("mpc", s)
    assert trace.collided and r.collided.tolist() == [True, False]
    assert r.collision_time[0] == pytest.approx(trace.collision_time, abs=1e-9)
    assert math.isnan(r.collision_time[1])
    assert r.record is not None and r.length is not None
    n = int(r.length[0])
    assert n == trace.t.size and r.record["gap"][0, n - 1] <= 0.0
    assert np.isnan(r.record["gap"][0, n:]).all()
    assert r.record["mode"][0, n - 1] == -1
    assert r.length[1] == 51 and r.periods[1] == 50
    assert len(r) == 2 and r.metrics(1)["collision_time"] is None


def test_empty_batch() -> None:
    r = simulate_batch("safe", [])
    assert len(r) == 0 and r.mode_share.shape == (0, 3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"controller": "pid"}, "unknown controller 'pid'"),
        ({"world": [World()]}, "1 worlds for 4 scenarios"),
        ({"world": [World()] * 3 + ["x"]}, r"world\[3\] is not"),
        ({"workers": 0}, "workers must be a positive integer"),
    ],
)
def test_bad_arguments_are_refused(kwargs: dict, message: str) -> None:
    args = {"controller": "hybrid", "scenarios": _few()} | kwargs
    with pytest.raises(ValueError, match=message):
        simulate_batch(**args)


@dataclasses.dataclass(frozen=True)
class _Broken(scenarios.Scenario):
    def lead(self, t: float) -> tuple[float, float, float]:
        return (12.0 * t, 12.0, math.nan if t > 1.0 else 0.0)


def test_a_non_finite_lead_is_refused_naming_the_scenario() -> None:
    few = [*_few()[:1], _Broken(name="broken", duration=5.0)]
    with pytest.raises(ValueError, match=r"scenario 1 \(broken\): lead\(1.1"):
        simulate_batch("safe", few)


def _replay(controller: str, config: Config, count: int, seed: int, duration: float) -> None:
    """The batched controller fed, period by period, the observations of one-by-one runs:
    every request as the one-by-one controller's within 1e-3 m/s^2 (outside ties), over
    whole runs, chaotic ones included (no closed loop to amplify differences)."""
    rng = np.random.default_rng(seed)
    cases = [random_case(rng, config, duration) for _ in range(count)]
    traces = [safeacc.simulate(controller, s, config, w) for s, w in cases]
    sensors = [Sensors(w.sensor) for _, w in cases]
    ctrl = BatchController(controller, config, count)
    periods = np.array([t.t.size - 1 for t in traces])
    live = np.arange(count)
    dt = config.control.period
    compared = 0
    for k in range(int(periods.max())):
        if np.any(periods[live] <= k):
            keep = np.flatnonzero(periods[live] > k)
            ctrl.keep(keep)
            live = live[keep]
        seen = [
            sensors[i].measure(
                k * dt,
                {
                    name: float(getattr(traces[i], name)[k])
                    for name in ("gap", "ego_speed", "ego_accel", "lead_speed")
                },
            )
            for i in live
        ]
        m = Measured(*(np.array([s[name] for s in seen]) for name in Measured._fields))
        lead_accel = np.array([cases[i][0].lead(k * dt)[2] for i in live])
        cmd = ctrl.step(m, lead_accel)
        want = np.array([traces[i].accel_request[k] for i in live])
        tie = np.array([bool(ties(traces[i], k + 1)[k]) for i in live])
        diff = np.abs(cmd["accel_request"] - want)
        assert np.all(diff[~tie] <= 1e-3), (k, live[~tie][diff[~tie] > 1e-3])
        compared += int((~tie).sum())
        # In a tie the request may differ (safeacc.sim.batch.compare): carry on from the
        # one-by-one controller's memory, as this replay is of its observations.
        if ctrl.pending.shape[1]:
            ctrl.pending[tie, 0] = want[tie]
        if controller == "mpc":
            ctrl.fallback = np.where(cmd["solver_ok"], ctrl.fallback, want)
    assert compared > count * 100


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("config_name", list(CONFIGS))
def test_replayed_observations(controller: str, config_name: str) -> None:
    seed = 500 + 10 * list(CONFIGS).index(config_name) + CONTROLLERS.index(controller)
    _replay(controller, CONFIGS[config_name], 10, seed, duration=30.0)


@pytest.mark.slow
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("config_name", list(CONFIGS))
def test_replayed_observations_long(controller: str, config_name: str) -> None:
    seed = 1500 + 10 * list(CONFIGS).index(config_name) + CONTROLLERS.index(controller)
    _replay(controller, CONFIGS[config_name], 100, seed, duration=60.0)
