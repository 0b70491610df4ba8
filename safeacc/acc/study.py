"""The ACC's comfort and phantom-braking study (issue 14): ``python -m safeacc.acc.study``.

Two parts, both printed as Markdown tables (the README's "Driving it" figures):

* :func:`comfort_table`: the simulator (:func:`safeacc.sim.simulation.simulate`), the ACC
  with a scripted driver (main switch, set, set speed + up to ``SET_SPEED``) against the
  Hybrid alone, on the paper's lead profiles (section 2.3: the nine sinusoids, the 27
  sudden brakes), the drive cycles (when the folder is there) and Euro NCAP CCR
  (:func:`safeacc.acc.scenarios.ccr`), in the declared world (:meth:`World.inside`: full
  latency, largest lag, sensor errors at their bounds); per group the worst of each
  comfort figure (:func:`safeacc.acc.comfort.figures`), the share of the group's
  periods in each of the Switch's modes, and the collisions.
* :func:`bus_table`: the monitor on a python-can virtual bus in lock-step with bus-sim,
  with and without the ACC, steady following at 20 m/s for 75 s with the LeadObject
  sampled 0, 25 or 50 ms before the EgoState (:class:`safeacc.monitor.faults.Delay`) and
  adversarial sensor errors at the declared bounds, and the empty road at 32 m/s:
  EMERGENCY periods, the Switch's mode changes, RMS jerk, requests below the comfort
  deceleration.

The simulator's figures are deterministic.  On the bus the errors are seeded and the
periods lock-stepped, but the MPC runs in the monitor's worker process with its
wall-clock deadline (``monitor.mpc_budget``): on a loaded machine a proposal can miss it
(FaultMpc, the period in SAFE mode), so the bus table counts those periods ("late
proposals"), and a figure can differ slightly between runs.
"""

from __future__ import annotations

import argparse
import uuid
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from safeacc.acc.comfort import figures
from safeacc.acc.controller import ACCController, Script, script
from safeacc.acc.scenarios import ccr
from safeacc.core.config import Config
from safeacc.core.switch import MODE_NAMES
from safeacc.paper.evaluate import AMPLITUDES, BRAKE_RATES, PERIODS
from safeacc.sim import scenarios
from safeacc.sim.scenarios import Scenario, from_csv, from_profile
from safeacc.sim.simulation import Trace, simulate
from safeacc.sim.world import World

SET_SPEED = 30.0
"""[m/s]: the set speed the scripted driver asks for (from 7 m/s, +1 per press)."""
FIGURES = (
    ("max_decel", "max decel [m/s^2]"),
    ("max_decel_2s", "max 2-s decel [m/s^2]"),
    ("rms_jerk", "RMS jerk [m/s^3]"),
    ("peak_jerk", "peak jerk [m/s^3]"),
    ("mode_changes_per_min", "mode changes /min"),
    ("emergency_periods", "EMERGENCY periods"),
    ("requests_below", "requests below comfort"),
)


def driver(start_speed: float, set_speed: float = SET_SPEED) -> Script:
    """Main switch on, set at 0.5 s, then + until ``set_speed`` [m/s]."""
    first = max(start_speed, 7.0)
    presses = max(round(set_speed - first), 0)
    return script(
        (0.0, "main_on"), (0.5, "set"), *[(1.0 + 0.4 * i, "speed_up") for i in range(presses)]
    )


def groups(cycles: Path | None) -> dict[str, list[Scenario]]:
    """The scenario groups of the comfort table."""
    out: dict[str, list[Scenario]] = {
        "paper sinusoids (9)": [scenarios.sinusoid(a, t) for a in AMPLITUDES for t in PERIODS],
        "paper sudden brakes (27)": [
            scenarios.sudden_brake(a, t, r)
            for r in BRAKE_RATES
            for a in AMPLITUDES
            for t in PERIODS
        ],
        "Euro NCAP CCRs 20-50 km/h": [ccr("CCRs", v / 3.6) for v in (20, 30, 40, 50)],
        "Euro NCAP CCRm 30-80 km/h": [ccr("CCRm", v / 3.6) for v in (30, 50, 80)],
        "Euro NCAP CCRb 50 km/h 40 m 6 m/s^2": [ccr("CCRb", 0.0)],
    }
    if cycles is not None and cycles.is_dir():
        files = sorted(cycles.glob("*.csv"))
        out[f"drive cycles ({len(files)})"] = [from_csv(f) for f in files]
    return out


def _worst(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The worst of each figure over ``rows`` (one run each), their collisions, and the
    share of the group's periods in each of the Switch's modes."""
    out = {key: max(r[key] for r in rows) for key, _ in FIGURES}
    out["collisions"] = sum(r["collided"] for r in rows)
    periods = sum(r["periods"] for r in rows)
    out["time_in_modes"] = " / ".join(
        f"{100.0 * sum(r['mode_share'].get(m, 0.0) * r['periods'] for r in rows) / periods:.1f}"
        for m in MODE_NAMES
    )
    return out


def comfort_rows(
    config: Config, cycles: Path | None, world: Callable[[], World]
) -> list[tuple[str, str, dict[str, Any]]]:
    """(group, controller, worst figures) for the ACC and the Hybrid alone."""
    rows = []
    for name, group in groups(cycles).items():
        acc, hyb = [], []
        for sc in group:
            ctrl = ACCController(config, driver(sc.initial_ego_speed))
            acc.append(figures(simulate(ctrl, sc, config, world())))
            hyb.append(figures(simulate("hybrid", sc, config, world())))
        rows += [(name, "ACC", _worst(acc)), (name, "Hybrid", _worst(hyb))]
    return rows


def _markdown(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    def cell(x: Any) -> str:
        return f"{x:.2f}" if isinstance(x, float) else str(x)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(x) for x in row) + " |" for row in rows]
    return "\n".join(lines)


def comfort_table(config: Config, cycles: Path | None) -> str:
    """The comfort table (module docstring) in the declared world."""
    rows = comfort_rows(config, cycles, lambda: World.inside(config, sensor="bias", lag="max"))
    header = ["scenarios", "controller", *(label for _, label in FIGURES),
              "time in MPC / SAFE / VMAX [%]", "collisions"]  # fmt: skip
    return _markdown(
        header,
        [(g, c, *(f[k] for k, _ in FIGURES), f["time_in_modes"], f["collisions"])
         for g, c, f in rows],
    )  # fmt: skip


def bus_run(
    config: Config, scenario: Scenario, acc: bool, offset: float, drive: Script
) -> tuple[Trace, Any]:
    """One lock-step run of ``scenario`` on a virtual bus: (trace, the monitor's stats)."""
    import can

    from safeacc.monitor import LockstepClock, Monitor, run_bus_sim
    from safeacc.monitor import faults as F
    from safeacc.monitor.bus_sim import bus_world
    from safeacc.monitor.driver import DriverSender

    ch = f"acc-study-{uuid.uuid4().hex}"
    world, errors = bus_world(config, kind="adversarial", seed=0)
    fl: list[F.Fault] = [F.Delay(0, float("inf"), offset)] if offset > 0.0 else []
    if acc:
        fl.insert(0, DriverSender(script=drive, period=config.control.period))
    with can.Bus(interface="virtual", channel=ch) as a, \
            can.Bus(interface="virtual", channel=ch) as b:  # fmt: skip
        clock = LockstepClock()
        monitor = Monitor(b, config, clock=clock, acc=acc)
        with monitor:
            trace = run_bus_sim(a, scenario, config, clock=clock, faults=fl, world=world,
                                errors=errors)  # fmt: skip
    return trace, monitor.stats


def bus_table(config: Config) -> str:
    """The bus table (module docstring)."""
    follow = from_profile([0.0, 75.0], [20.0, 20.0], 50.0, 20.0)
    road = from_profile([0.0, 75.0], [32.0, 32.0], 1000.0, 32.0)
    cases = [(f"following, offset {ms} ms", follow, ms / 1000.0) for ms in (0, 25, 50)]
    cases.append(("empty road, 32 m/s", road, 0.0))
    rows = []
    for name, sc, offset in cases:
        for acc in (False, True):
            drive = driver(sc.initial_ego_speed, 25.0 if sc is follow else 32.0)
            trace, stats = bus_run(config, sc, acc, offset, drive)
            f = figures(trace, start=5.0)
            late = stats.deadline_misses + stats.advanced_busy + stats.mpc_failures
            rows.append((
                name, "ACC" if acc else "Hybrid", stats.emergency_periods, f["mode_changes"],
                f["rms_jerk"], f["requests_below"], float(trace.accel_request[50:-1].min()),
                late,
            ))  # fmt: skip
    header = ["run (75 s)", "monitor", "EMERGENCY periods", "mode changes", "RMS jerk [m/s^3]",
              "requests below comfort", "lowest request [m/s^2]", "late proposals"]  # fmt: skip
    return _markdown(header, rows)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m safeacc.acc.study", description=__doc__)
    parser.add_argument("--cycles", type=Path, default=None, help="drive-cycles folder")
    parser.add_argument("--part", choices=("comfort", "bus", "both"), default="both")
    args = parser.parse_args(argv)
    config = Config()
    if args.part in ("comfort", "both"):
        print(comfort_table(config, args.cycles), flush=True)
    if args.part in ("bus", "both"):
        print(bus_table(config), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
