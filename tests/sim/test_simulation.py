"""Closed-loop simulation: safety of Safe and Hybrid, MPC's collisions, trace consistency.

The drive-cycle runs read the packaged cycles (or ``$SAFEACC_DRIVE_CYCLES``)
and are skipped when it is absent.  A fast subset runs by default; every cycle with
two instant stops each runs under ``-m slow``.
"""

from __future__ import annotations

import math
import os
import zlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from safeacc import Command, Config, Observation, Trace, simulate
from safeacc.core.hybrid import DecisionParams
from safeacc.paper import evaluate
from safeacc.sim import scenarios
from safeacc.sim.scenarios import Scenario, from_profile, sinusoid, sudden_brake

CONFIG = Config()
GRID = evaluate.paper_grid()
NOMINAL = [s for s in GRID if s.kind == "nominal"]
OUT_OF_NOMINAL = [s for s in GRID if s.kind == "out_of_nominal"]
FAST_CYCLES = (
    "us06",
    "cmap_4116728_1_2007-04-05_trip7",
    "cmap_4105836_2_2007-05-31_trip5",
    "cmap_4109114_1_2007-05-22_trip7",
    "tsdc_trip_42648",
)


def test_paper_grid_shape() -> None:
    assert len(NOMINAL) == 9 and len(OUT_OF_NOMINAL) == 27
    assert {(s.amplitude, s.period) for s in NOMINAL} == {
        (a, t) for a in (6.0, 9.0, 12.0) for t in (10.0, 20.0, 30.0)
    }
    assert sorted({s.brake_rate for s in OUT_OF_NOMINAL}) == [4.0, 8.0, 12.0]


def _check_consistent(trace: Trace) -> None:
    n = trace.t.size
    for col in Trace.COLUMNS:
        assert getattr(trace, col).shape == (n,), col
    dt = CONFIG.control.period
    steps = np.diff(trace.t)
    assert np.all(steps > 0.0)
    np.testing.assert_allclose(steps[:-1], dt, rtol=1e-9)
    assert steps[-1] <= dt * (1 + 1e-9)
    assert trace.mode[-1] == "" and np.all(trace.mode[:-1] != "")
    assert math.isnan(trace.target_speed[-1]) and math.isnan(trace.accel_request[-1])
    assert np.all(trace.ego_speed >= 0.0) and np.all(trace.lead_speed >= 0.0)
    if trace.collided:
        assert trace.gap[-1] <= 0.0 and trace.collision_time == trace.t[-1]
        assert np.all(trace.gap[:-1] > 0.0)
    else:
        assert trace.collision_time is None and np.all(trace.gap > 0.0)
        assert trace.t[-1] == pytest.approx(trace.scenario.duration)
    assert len(trace.rows()) == n


def _check_safe(trace: Trace) -> None:
    """No collision, and the target never above v_max in any period."""
    assert not trace.collided, f"{trace.controller} collides at {trace.collision_time} s"
    cmd = trace.mode != ""
    assert np.all(trace.target_speed[cmd] <= trace.v_max[cmd])
    assert trace.metrics()["min_gap"] > 0.0


@pytest.mark.parametrize("controller", ["safe", "hybrid"])
@pytest.mark.parametrize("scenario", OUT_OF_NOMINAL, ids=lambda s: s.name)
def test_safe_and_hybrid_never_collide_out_of_nominal(controller: str, scenario: Scenario) -> None:
    trace = simulate(controller, scenario)
    _check_consistent(trace)
    _check_safe(trace)


@pytest.mark.parametrize("controller", ["mpc", "safe", "hybrid"])
def test_nominal_scenarios_do_not_collide(controller: str) -> None:
    for scenario in NOMINAL:
        trace = simulate(controller, scenario)
        _check_consistent(trace)
        assert not trace.collided, scenario.name


def test_mpc_collides_out_of_nominal() -> None:
    traces = [simulate("mpc", s) for s in OUT_OF_NOMINAL]
    for tr in traces:
        _check_consistent(tr)
    hits = [tr.scenario for tr in traces if tr.collided]
    assert hits, "the MPC alone should collide in some out-of-nominal scenario"
    # Not at the mildest braking rate (the paper: none at 4 m/s^2).
    assert all(s.brake_rate != 4.0 for s in hits)


def test_safe_level_invariant_along_a_trace() -> None:
    """The Safe Controller's automaton keeps B(v_level) <= gap; its v_safe is a level."""
    trace = simulate("safe", sudden_brake(12.0, 30.0, 8.0))
    lad = DecisionParams.from_config(CONFIG).ladder
    b, _ = lad.bounds(0.0)
    cmd = trace.mode != ""
    for v_safe, gap in zip(trace.v_safe[cmd], trace.gap[cmd], strict=True):
        level = lad.levels.index(v_safe)
        assert b[level] <= gap


def test_unknown_controller_name() -> None:
    with pytest.raises(ValueError, match="unknown controller"):
        simulate("pid", sinusoid(6.0, 10.0))


class _Constant:
    """A controller object that always requests the same acceleration."""

    def __init__(self, accel: float) -> None:
        self.accel = accel
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def step(self, observation: Observation) -> Command:
        return Command(
            target_speed=observation.ego_speed, accel_request=self.accel, mode="mpc", v_max=math.nan
        )


def test_controller_object_is_reset_and_named() -> None:
    ctrl = _Constant(0.0)
    trace = simulate(ctrl, from_profile([0.0, 5.0], [1.0, 1.0]))
    assert ctrl.resets == 1 and trace.controller == "_Constant"
    _check_consistent(trace)


def test_collision_at_a_sample() -> None:
    # Lead stopped 10 m ahead, ego at 10 m/s coasting: contact after 1.0 s.
    sc = from_profile([0.0, 10.0], [0.0, 0.0], initial_gap=10.0, initial_ego_speed=10.0)
    trace = simulate(_Constant(0.0), sc)
    _check_consistent(trace)
    assert trace.collided
    assert trace.collision_time == pytest.approx(1.0, abs=0.1 / 20 + 1e-9)


def test_collision_inside_a_period_is_found() -> None:
    """The gap is positive at both ends of the first period but negative in between.

    Lead from rest at 200 m/s^2 (0 -> 20 m/s in 0.1 s), 5 cm ahead of an ego coasting
    at 5 m/s: gap(t) = 0.05 - 5 t + 100 t^2 < 0 for t in (0.0138, 0.0362) s, and
    gap(0.1) = 0.55 m.
    """
    sc = from_profile([0.0, 0.1, 10.0], [0.0, 20.0, 20.0], initial_gap=0.05, initial_ego_speed=5.0)
    t_contact = (5.0 - math.sqrt(25.0 - 20.0)) / 200.0
    assert 0.05 + sc.lead(0.1)[0] - 0.5 > 0.0
    trace = simulate(_Constant(0.0), sc)
    _check_consistent(trace)
    assert trace.collided
    assert t_contact <= trace.collision_time <= t_contact + 0.1 / 20 + 1e-12
    assert trace.gap[-1] <= 0.0


def test_no_false_collision_when_the_gap_stays_positive() -> None:
    sc = from_profile(
        [0.0, 0.1, 10.0], [0.0, 20.0, 20.0], initial_gap=0.2, initial_ego_speed=5.0
    )  # min gap 0.1375 m at t = 0.025 s
    trace = simulate(_Constant(0.0), sc)
    assert not trace.collided


# ----------------------------------------------------------------------------- drive cycles


def _stop_times(name: str, duration: float, count: int) -> list[float]:
    """Seeded random instants (by the cycle's name) for the lead's instant stop."""
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    return sorted(float(x) for x in rng.uniform(0.0, duration, count))


def _cycle_runs(folder: Path, names: tuple[str, ...] | None, stops: int) -> list[Scenario]:
    paths = sorted(folder.glob("*.csv"))
    if names is not None:
        paths = [p for p in paths if p.stem in names] or paths[: len(names)]
    runs: list[Scenario] = []
    for path in paths:
        cycle = scenarios.from_csv(path)
        runs.append(cycle)
        runs += [
            scenarios.with_instant_stop(cycle, t)
            for t in _stop_times(cycle.name, cycle.duration, stops)
        ]
    return runs


@pytest.mark.parametrize("controller", ["safe", "hybrid"])
def test_drive_cycles_with_instant_stop_subset(drive_cycles: Path, controller: str) -> None:
    runs = _cycle_runs(drive_cycles, FAST_CYCLES, stops=1)
    assert len(runs) == 2 * len(FAST_CYCLES)
    for sc in runs:
        trace = simulate(controller, sc)
        _check_consistent(trace)
        _check_safe(trace)


def _cycle_problem(job: tuple[str, Scenario]) -> str | None:
    """Run one drive-cycle job (in a worker process); a description of what failed."""
    controller, sc = job
    trace = simulate(controller, sc)
    try:
        _check_consistent(trace)
        _check_safe(trace)
    except AssertionError as exc:
        return f"{controller} on {sc.name}: {exc}"
    return None


@pytest.mark.slow
def test_every_drive_cycle_with_instant_stops(drive_cycles: Path) -> None:
    """Every cycle as recorded and with the lead stopping dead at 2 seeded instants, for
    Safe and Hybrid, on every core (330 runs)."""
    runs = _cycle_runs(drive_cycles, None, stops=2)
    jobs = [(c, sc) for sc in runs for c in ("safe", "hybrid")]
    with ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        problems = [p for p in pool.map(_cycle_problem, jobs, chunksize=2) if p]
    assert not problems


def test_closed_loop_driven_by_hand_is_simulate() -> None:
    """ClosedLoop stepped from outside gives simulate's trace, column for column, and
    refuses a command without an observation."""
    from safeacc.control.controllers import HybridController
    from safeacc.sim.simulation import ClosedLoop
    from safeacc.sim.world import World

    scenario = sudden_brake(12, 10, 12)
    world = World.inside(CONFIG, sensor="adversarial", seed=3)
    expected = simulate("hybrid", scenario, CONFIG, world)
    ctrl = HybridController(CONFIG)
    loop = ClosedLoop(scenario, CONFIG, world)
    while (obs := loop.sense()) is not None:
        loop.act(ctrl.step(obs))
    got = loop.trace("hybrid")
    for name in got.COLUMNS:
        np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), err_msg=name)
    assert got.collided == expected.collided
    assert loop.sense() is None
    with pytest.raises(RuntimeError, match="sense"):
        loop.act(ctrl.step(Observation(10.0, 0.0, 0.0, 12.0)))
