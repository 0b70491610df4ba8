"""The study behind the README's "Driving it" figures (safeacc.acc.study)."""

from __future__ import annotations

from safeacc.acc import study
from safeacc.acc.comfort import figures
from safeacc.core.config import Config
from safeacc.sim.scenarios import from_profile


def test_driver_presses_up_to_the_set_speed() -> None:
    drive = study.driver(0.0, 12.0)
    assert drive.input(0.5).set and drive.input(0.5).main_switch
    ups = [a for a in drive.actions if a.kind == "speed_up"]
    assert len(ups) == 5  # from 7 m/s


def test_groups_and_table_layout() -> None:
    names = list(study.groups(None))
    assert names[0].startswith("paper sinusoids") and any("CCRb" in n for n in names)
    table = study._markdown(["a", "b"], [("x", 1.234), ("y", 2)])
    assert table.splitlines() == ["| a | b |", "|---|---|", "| x | 1.23 |", "| y | 2 |"]


def test_bus_run_with_and_without_the_acc() -> None:
    road = from_profile([0.0, 3.0], [32.0, 32.0], 1000.0, 32.0)
    trace, stats = study.bus_run(Config(), road, True, 0.0, study.driver(32.0, 32.0))
    assert stats.periods == len(trace.t) - 1 and stats.emergency_periods == 0
    assert figures(trace, start=1.0)["requests_below"] == 0
    assert stats.fault_periods <= 1
