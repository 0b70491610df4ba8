"""What the plausibility checks cost on healthy inputs: 0 fault periods (issue 8).

bus-sim in lock-step with the real Monitor, the default configuration (the realistic
declared uncertainty), over the paper's scenarios (``safeacc.paper.evaluate.paper_grid()``) and
the drive cycles (the packaged ``safeacc/data/drive_cycles``), each in the model's own world and in
the worlds at the declared bounds on the bus (:func:`safeacc.monitor.bus_sim.bus_world`: the
largest lag, the full latency, every bus signal off by its declared error, biased or
switching sign at random).  Every period of every run must be free of fault bits, no
run may collide or need an emergency stop it would not need in the simulator.  A few
scenarios in the fast suite, all of them with ``-m slow``.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path

import pytest

from safeacc.core.config import Config
from safeacc.monitor.bus_sim import bus_world
from safeacc.paper import evaluate
from safeacc.sim.scenarios import Scenario, from_csv
from safeacc.sim.world import World
from tests.monitor.test_loop import CONFIG, check_invariants, run


def cycle_files(folder: Path) -> list[Path]:
    """The drive cycles, shortest first."""
    return sorted(folder.glob("*.csv"), key=lambda p: (p.stat().st_size, p.name))


def fault_periods(
    scenario: Scenario, world: str, config: Config = CONFIG, grade: float | None = None
) -> tuple[int, Counter]:
    """(periods with any fault bit, the checks that fired) of one healthy run; ``grade``
    (rise over run): the road's constant grade instead of the world's."""
    if world == "model":
        w, errors = World(), None
    else:
        w, errors = bus_world(config, kind=world)
    if grade is not None:
        road = dataclasses.replace(w.road, grade_low=grade, grade_high=grade)
        w = dataclasses.replace(w, road=road)
    r = run(scenario, world=w, errors=errors, config=config)
    check_invariants(r)
    faulty = sum(1 for x in r.records if x.faults)
    return faulty, Counter(r.stats.violations_by_check)


GRID = evaluate.paper_grid()
FAST_GRID = [GRID[6], GRID[8], GRID[33], GRID[35]]
"""A = 12 m/s with T = 10 s (the lead's largest accelerations, 7.5 m/s^2) and T = 30 s,
nominal and with the sudden brake at 12 m/s^2."""


@pytest.mark.parametrize("world", ["model", "bias", "adversarial"])
@pytest.mark.parametrize("scenario", FAST_GRID, ids=lambda s: s.name)
def test_no_fault_period_on_the_paper_grid_subset(scenario: Scenario, world: str) -> None:
    assert fault_periods(scenario, world) == (0, Counter())


@pytest.mark.slow
@pytest.mark.parametrize("world", ["model", "bias", "adversarial"])
def test_no_fault_period_on_the_whole_paper_grid(world: str) -> None:
    found = {s.name: fault_periods(s, world) for s in GRID}
    assert {name: f for name, f in found.items() if f[0]} == {}


GRADED = dataclasses.replace(
    CONFIG,
    uncertainty=dataclasses.replace(CONFIG.uncertainty, grade_min=-0.06, grade_max=0.06),
)
"""The defaults on roads of up to 6 % either way (``examples/realistic_brakes.toml``'s)."""


@pytest.mark.parametrize("grade", [-0.06, 0.06], ids=["downhill", "uphill"])
@pytest.mark.parametrize("world", ["model", "bias"])
@pytest.mark.parametrize("scenario", [FAST_GRID[1], FAST_GRID[3]], ids=lambda s: s.name)
def test_no_fault_period_on_a_declared_grade(scenario: Scenario, world: str, grade: float) -> None:
    """A grade inside the declared range moves the speed by up to g |grade| beyond what
    the measured acceleration (the actuator's) explains: not a fault."""
    assert fault_periods(scenario, world, GRADED, grade) == (0, Counter())


def test_no_fault_period_on_two_drive_cycles(drive_cycles) -> None:
    for path in cycle_files(drive_cycles)[:2]:
        for world in ("model", "bias"):
            assert fault_periods(from_csv(path), world) == (0, Counter()), (path.name, world)


@pytest.mark.slow
@pytest.mark.parametrize("world", ["bias"])  # the model's own world: measured, README
def test_no_fault_period_on_every_drive_cycle(drive_cycles, world: str) -> None:
    found = {p.name: fault_periods(from_csv(p), world) for p in cycle_files(drive_cycles)}
    assert {name: f for name, f in found.items() if f[0]} == {}
