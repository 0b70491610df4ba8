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


def test_the_groups_time_in_each_mode_is_weighted_by_the_runs_periods() -> None:
    """A run of 300 periods all MPC and one of 100 half SAFE, half VMAX: the group spends
    75 % in MPC, 12.5 % in SAFE and VMAX each (the mean of the shares would be 50 / 25 /
    25); the worst of a figure is the larger."""
    base = {key: 0.0 for key, _ in study.FIGURES} | {"collided": False}
    rows = [
        base | {"periods": 300, "mode_share": {"mpc": 1.0}, "rms_jerk": 1.0},
        base | {"periods": 100, "mode_share": {"safe": 0.5, "vmax": 0.5}, "rms_jerk": 2.0},
    ]
    worst = study._worst(rows)
    assert worst["time_in_modes"] == "75.0 / 12.5 / 12.5" and worst["rms_jerk"] == 2.0
    assert worst["collisions"] == 0
