"""Robustness table: ``python -m benchmarks.robustness [--profiles N] [--workers W] [--json OUT]``.

Issue 7's table, rerun.  Adversarial lead profiles (instant stops of sinusoids at random
instants, hard brakes of 8 to 30 m/s^2 at random instants, and 60 s windows of the drive
cycles in ``../shared/data/drive-cycles`` ending in an instant stop; seeded) are driven
by the Safe and the Hybrid Controller in worlds that differ from the model
(:class:`safeacc.sim.world.World`): latency, sensor error (adversarial: at the bound, the
sign switching at random instants), the true lag.  Each world is driven by

* the controller *declaring* the default bounds (``safeacc.core.config.UncertaintyConfig()``),
  the configuration users get, and
* the baseline: the same controller declaring the paper's idealisation
  (``examples/paper.toml``: no latency, exact measurements, the lag known), which is what
  safeacc ran before the uncertainty was declared.

Reported per row: collisions, and the mean ego speed over the profiles; the ratio that
matters is the default-bounds Hybrid's mean speed against the idealised Hybrid's in the
ideal world ("nothing") on the same profiles.  The 200 ms row lies outside the default
bounds (latency 0.1 s): what happens there is reported, not promised.  Deterministic
(fixed seeds), so two runs give the same table.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from safeacc.core.config import Config, load_config
from safeacc.sim import scenarios
from safeacc.sim.scenarios import Scenario
from safeacc.sim.simulation import simulate
from safeacc.sim.world import SensorError, World

ROOT = Path(__file__).resolve().parent.parent
CYCLES = ROOT.parent / "shared" / "data" / "drive-cycles"
SEED = 20261216


def profiles(n: int, seed: int = SEED, cycles: Path = CYCLES) -> list[Scenario]:
    """``n`` adversarial lead profiles (module docstring), deterministic in ``seed``."""
    rng = random.Random(seed)
    files = sorted(cycles.glob("*.csv")) if cycles.is_dir() else []
    out: list[Scenario] = []
    for i in range(n):
        kind = i % 3 if files else i % 2
        a, t = rng.choice((6.0, 9.0, 12.0)), rng.choice((10.0, 20.0, 30.0))
        if kind == 0:
            base = scenarios.sinusoid(a, t, duration=60.0)
            out.append(scenarios.with_instant_stop(base, rng.uniform(5.0, 55.0)))
        elif kind == 1:
            out.append(
                scenarios.sudden_brake(
                    a, t, rng.uniform(8.0, 30.0), brake_time=rng.uniform(5.0, 50.0), duration=60.0
                )
            )
        else:
            p = scenarios.from_csv(rng.choice(files))
            t0 = rng.uniform(0.0, max(p.duration - 60.0, 0.0))
            grid = np.arange(0.0, 60.01, 0.5)
            speeds = [p.lead(t0 + x)[1] for x in grid]
            window = scenarios.from_profile(grid, speeds, name=f"{p.name} from {t0:.0f} s")
            out.append(scenarios.with_instant_stop(window, rng.uniform(10.0, 59.0)))
    return out


def _adversarial(**bounds: float) -> SensorError:
    return SensorError(kind="adversarial", seed=7, **bounds)


ALL_AT_ONCE = {"gap": 0.5, "ego_speed": 0.2, "ego_accel": 0.5, "lead_speed": 0.5}


def rows() -> dict[str, list[World]]:
    """The table's rows: name -> the worlds each profile is driven in (one or two)."""
    return {
        "nothing (the model itself)": [World()],
        "requests reach the actuator 100 ms late": [World(latency=0.1)],
        "200 ms late (beyond the declared 100 ms)": [World(latency=0.2)],
        "gap reads off by up to +-0.5 m": [World(sensor=_adversarial(gap=0.5))],
        "true actuator lag 0.5 s, model 0.3 s": [World(actuator_lag=0.5)],
        "all at once, lag 0.2 or 0.5 s": [
            World(actuator_lag=lag, latency=0.1, sensor=_adversarial(**ALL_AT_ONCE))
            for lag in (0.2, 0.5)
        ],
    }


@dataclass(frozen=True)
class Job:
    row: str
    declared: str
    controller: str
    index: int


def _config(declared: str) -> Config:
    return Config() if declared == "default" else load_config(ROOT / "examples" / "paper.toml")


_PROFILES: list[Scenario] = []
_ROWS: dict[str, list[World]] = {}


def _init(n: int) -> None:
    _PROFILES[:] = profiles(n)
    _ROWS.update(rows())


def _run(job: Job) -> tuple[Job, bool, float]:
    worlds = _ROWS[job.row]
    world = worlds[job.index % len(worlds)]
    trace = simulate(job.controller, _PROFILES[job.index], _config(job.declared), world)
    return job, trace.collided, float(trace.metrics()["mean_speed"])


def measure(n: int, workers: int) -> dict[str, object]:
    """Run every (row, declared bounds, controller, profile); the table's numbers."""
    jobs = [
        Job(row, declared, ctrl, i)
        for row in rows()
        for declared in ("default", "paper")
        for ctrl in ("hybrid", "safe")
        for i in range(n)
    ]
    start = time.perf_counter()
    with ProcessPoolExecutor(workers, initializer=_init, initargs=(n,)) as pool:
        done = list(pool.map(_run, jobs, chunksize=8))
    table: dict[str, dict[str, dict[str, float]]] = {}
    for job, collided, speed in done:
        cell = table.setdefault(job.row, {}).setdefault(
            f"{job.controller}/{job.declared}", {"collisions": 0, "runs": 0, "speed": 0.0}
        )
        cell["collisions"] += int(collided)
        cell["runs"] += 1
        cell["speed"] += speed
    for cells in table.values():
        for cell in cells.values():
            cell["mean_speed"] = cell.pop("speed") / cell["runs"]
    ideal = table["nothing (the model itself)"]["hybrid/paper"]["mean_speed"]
    mine = table["nothing (the model itself)"]["hybrid/default"]["mean_speed"]
    return {
        "profiles": n,
        "runs": len(jobs),
        "seconds": round(time.perf_counter() - start, 1),
        "table": table,
        "speed_ratio": mine / ideal,
    }


def render(result: dict[str, object]) -> str:
    """The table as Markdown."""
    n = result["profiles"]
    lines = [
        f"| what differs from the model ({n} profiles) | Hybrid, default bounds | Safe, default"
        " bounds | Hybrid, idealised | Safe, idealised |",
        "|---|---|---|---|---|",
    ]
    table: dict = result["table"]  # type: ignore[assignment]
    for row, cells in table.items():
        parts = []
        for key in ("hybrid/default", "safe/default", "hybrid/paper", "safe/paper"):
            c = cells[key]
            parts.append(f"{c['collisions']}/{c['runs']} ({c['mean_speed']:.2f} m/s)")
        lines.append(f"| {row} | " + " | ".join(parts) + " |")
    lines.append(
        f"\nHybrid mean speed with the default bounds / idealised Hybrid in the model: "
        f"{result['speed_ratio']:.3f} ({result['runs']} runs in {result['seconds']} s)"
    )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--profiles", type=int, default=80)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    result = measure(args.profiles, args.workers)
    print(render(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
