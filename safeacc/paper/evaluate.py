"""The paper's evaluation grid (sections 2.3 and 3.2, Annex A), run in parallel, with outputs.

9 nominal scenarios (A in {6, 9, 12} m/s, T in {10, 20, 30} s) and 27 out-of-nominal
ones (the same with the lead braking at 4, 8 and 12 m/s^2), for the MPC, Safe and
Hybrid controllers; optionally every drive cycle of a folder (``time_s,speed_mps``).
The Safe and Hybrid controllers are also run under each reading of Control(d, v_e - v_a)
for the claims table (:mod:`safeacc.paper.claims`).  The studies of :mod:`safeacc.paper.sensitivity`
and :mod:`safeacc.paper.robustness` add their own :class:`Run` jobs; :func:`run_all` runs any
list of jobs, each distinct simulation once.

Executors: :func:`run_all` needs only an ordered ``map(fn, items)``; it uses a process
pool unless given another one (``mapper``).
"""

from __future__ import annotations

import csv
import dataclasses
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from safeacc.control.interface import Controller
from safeacc.core.config import READINGS, Config
from safeacc.sim import jsonout, scenarios
from safeacc.sim.scenarios import Scenario
from safeacc.sim.simulation import Trace, simulate

AMPLITUDES = (6.0, 9.0, 12.0)
"""A [m/s]."""
PERIODS = (10.0, 20.0, 30.0)
"""T [s]."""
BRAKE_RATES = (4.0, 8.0, 12.0)
"""[m/s^2]."""
CONTROLLER_NAMES = ("mpc", "safe", "hybrid")
PAPER = "paper"
"""The study name of the paper's grid and the drive cycles."""
SERIES_STEP = 0.5
"""[s] spacing of the time series kept in a record (for the claims and the figures)."""
SERIES_COLUMNS = ("t", "ego_speed", "lead_speed", "gap", "v_max", "mode")

ControllerFactory = Callable[[Config], Controller]
"""Builds a controller for a configuration; must be picklable and hashable (a frozen
dataclass instance at module level), so a job can go to another process."""


def paper_grid() -> list[Scenario]:
    """The 9 nominal and 27 out-of-nominal scenarios of the paper."""
    nominal: list[Scenario] = [scenarios.sinusoid(a, t) for a in AMPLITUDES for t in PERIODS]
    braking = [
        scenarios.sudden_brake(a, t, r) for r in BRAKE_RATES for a in AMPLITUDES for t in PERIODS
    ]
    return nominal + braking


def cycle_scenarios(folder: str | Path) -> list[Scenario]:
    """Every ``*.csv`` drive cycle of ``folder`` as a scenario (sorted by name)."""
    paths = sorted(Path(folder).glob("*.csv"))
    if not paths:
        raise FileNotFoundError(f"no *.csv drive cycles in {folder}")
    return [scenarios.from_csv(p) for p in paths]


@dataclass(frozen=True)
class Run:
    """One simulation job.

    ``controller`` names the controller in the records ("mpc", "safe", "hybrid");
    ``make``, when given, builds the controller object from ``config`` instead (the
    sensitivity study's MPC variants); the plant always uses ``config``.  ``study`` and
    ``variant`` label the record; ``series`` keeps a time series every
    :data:`SERIES_STEP` s in it; ``keep_trace`` keeps the whole trace in the result.
    """

    controller: str
    scenario: Scenario
    config: Config
    keep_trace: bool = False
    series: bool = False
    make: ControllerFactory | None = None
    study: str = PAPER
    variant: str = ""

    def simulation(self) -> tuple[str, Scenario, Config, ControllerFactory | None]:
        """What determines the simulated trace: equal keys give equal traces."""
        return (self.controller, self.scenario, self.config, self.make)


@dataclass
class Result:
    """One record of metrics.json, plus the trace when asked for."""

    controller: str
    reading: str
    scenario: dict[str, Any]
    metrics: dict[str, Any]
    study: str = PAPER
    variant: str = ""
    series: dict[str, list[Any]] | None = None
    trace: Trace | None = None

    def record(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "study": self.study,
            "variant": self.variant,
            "controller": self.controller,
            "reading": self.reading,
            "scenario": self.scenario,
            "metrics": self.metrics,
        }
        if self.series is not None:
            out["series"] = self.series
        return out


def describe(scenario: Scenario) -> dict[str, Any]:
    """The scenario's identity for a record: ``describe()`` plus duration and brake time."""
    out = dict(scenario.describe())
    out["duration"] = scenario.duration
    if isinstance(scenario, scenarios.SuddenBrake):
        out["brake_time"] = scenario.brake_time
    return out


def series(trace: Trace, step: float = SERIES_STEP) -> dict[str, list[Any]]:
    """The trace's :data:`SERIES_COLUMNS` every ``step`` s, plus its last row (4 decimals)."""
    every = max(round(step / trace.config.control.period), 1)
    idx = list(range(0, trace.t.size, every))
    if idx[-1] != trace.t.size - 1:
        idx.append(trace.t.size - 1)
    out: dict[str, list[Any]] = {}
    for name in SERIES_COLUMNS:
        col = getattr(trace, name)[idx]
        out[name] = [str(x) for x in col] if name == "mode" else np.round(col, 4).tolist()
    return out


def _run(job: Run) -> Result:
    controller = job.make(job.config) if job.make is not None else job.controller
    trace = simulate(controller, job.scenario, job.config)
    return Result(
        controller=job.controller,
        reading=job.config.safe.reading,
        scenario=describe(job.scenario),
        metrics=trace.metrics(),
        study=job.study,
        variant=job.variant,
        series=series(trace) if job.series else None,
        trace=trace if job.keep_trace else None,
    )


Mapper = Callable[[Callable[[Run], Result], Sequence[Run]], Iterable[Result]]
"""An ordered map: ``mapper(fn, items)`` yields ``fn(item)`` for each item, in order."""


def process_pool(workers: int | None = None) -> Mapper:
    """An ordered map on ``workers`` processes (default every core; 1: in this process)."""
    n = workers or os.cpu_count() or 1

    def mapper(fn: Callable[[Run], Result], items: Sequence[Run]) -> Iterable[Result]:
        if n == 1:
            yield from map(fn, items)
            return
        with ProcessPoolExecutor(max_workers=n) as pool:
            yield from pool.map(fn, items, chunksize=4)

    return mapper


def run_all(
    jobs: Sequence[Run],
    workers: int | None = None,
    progress: bool = True,
    mapper: Mapper | None = None,
) -> list[Result]:
    """The result of every job, in job order; each distinct simulation runs once.

    Jobs with the same :meth:`Run.simulation` share one run (the trace and series are
    kept if any of them asks); each result carries its own job's study and variant.
    ``mapper`` defaults to :func:`process_pool` on ``workers`` processes.
    """
    unique: dict[tuple[Any, ...], Run] = {}
    for job in jobs:
        key = job.simulation()
        seen = unique.get(key)
        if seen is None:
            unique[key] = job
        else:
            unique[key] = dataclasses.replace(
                seen, keep_trace=seen.keep_trace or job.keep_trace, series=seen.series or job.series
            )
    todo = list(unique.values())
    stream = (mapper or process_pool(workers))(_run, todo)
    if progress:
        stream = tqdm(stream, total=len(todo), desc="simulating", unit="run", disable=None)
    done = {job.simulation(): res for job, res in zip(todo, stream, strict=True)}
    out = []
    for job in jobs:
        res = done[job.simulation()]
        out.append(
            dataclasses.replace(
                res,
                study=job.study,
                variant=job.variant,
                series=res.series if job.series else None,
                trace=res.trace if job.keep_trace else None,
            )
        )
    return out


def with_reading(config: Config, reading: str) -> Config:
    """``config`` with ``safe.reading`` set to ``reading``."""
    return config.replace(safe={"reading": reading})


def build_jobs(config: Config, cycles: Sequence[Scenario] = (), readings: bool = True) -> list[Run]:
    """The paper's grid for every controller, the drive cycles, and the other readings.

    The grid under ``config``'s reading keeps traces (for the figures) and series (for
    the claims); the other readings' Safe and Hybrid runs keep series; the MPC does not
    depend on the reading and runs once.
    """
    grid = paper_grid()
    jobs = [Run(c, s, config, keep_trace=True, series=True) for s in grid for c in CONTROLLER_NAMES]
    jobs += [Run(c, s, config) for s in cycles for c in CONTROLLER_NAMES]
    if readings:
        for reading in READINGS:
            if reading == config.safe.reading:
                continue
            other = with_reading(config, reading)
            jobs += [Run(c, s, other, series=True) for s in grid for c in ("safe", "hybrid")]
    return jobs


def _flat(record: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {
        k: record[k] for k in ("study", "variant", "controller", "reading") if k in record
    }
    row.update({f"scenario_{k}": v for k, v in record["scenario"].items()})
    for key, value in record["metrics"].items():
        if isinstance(value, dict):
            row.update({f"{key}_{k}": v for k, v in value.items()})
        else:
            row[key] = value
    return row


def write_metrics(records: Sequence[dict[str, Any]], out: Path) -> None:
    """``metrics.json`` (the records without their series) and ``metrics.csv`` (flat rows)."""
    bare = [{k: v for k, v in r.items() if k != "series"} for r in records]
    (out / "metrics.json").write_text(jsonout.dumps(bare, indent=1))
    rows = [_flat(r) for r in bare]
    fields: list[str] = []
    for row in rows:
        fields += [k for k in row if k not in fields]
    with (out / "metrics.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
