"""Throughput of the batched simulator: ``python -m benchmarks.batch [--quick] [--json OUT]``.

Run from the repository root (``make bench``).  Every figure comes with a baseline
measured in the same run, and the ratios are the numbers to compare (the machine is
shared; absolute times move with its load, reported at the start and the end).  Beside
wall time every throughput is also given per CPU-minute (the CPU time the measured
processes used, :func:`time.process_time` or the children's ``getrusage``), which other
jobs on the machine disturb much less.

Scenarios: ``--scenarios`` (default 10,000) sixty-second Hybrid runs, default
configuration (declared uncertainty of ``safeacc.core.config``), default world (the model
itself), drawn with a fixed seed: a third sinusoids (A in [0, 12] m/s, T in [8, 40] s), a
third sudden brakes (rate 2-12 m/s^2 at 5-50 s), a third sinusoids with an instant stop
(at 5-55 s); random initial gaps (5-40 m) and ego speeds (0-15 m/s).

1. **Target**: all scenarios through :func:`safeacc.sim.batch.simulation.simulate_batch` with
   ``workers`` (default 2) processes, wall time of the call (worker start-up included) ->
   scenarios per minute, the fastest of ``--repeats`` (default 3) runs; the workers' CPU
   time; peak RSS of the workers.
   **1b. On warm workers**: the same scenarios on ``workers`` processes started and
   warmed (imports, numba's kernels, one scenario) before each one's share is timed in
   it by ``process_time``, as measure 2 counts the one-by-one loop: the per-CPU ratio
   compares these (the workers' start, the rest of their CPU, is given beside it).
2. **Baseline**: the one-by-one loop, ``safeacc.simulate("hybrid", s)`` for each of the
   first ``--baseline`` scenarios (default 200), in this process and on ``workers``
   processes (a process pool mapping ``simulate``, the fastest of ``--repeats``),
   scenarios per minute and per CPU-minute; the ratios batched / one-by-one.
3. **Batch size**: the first n scenarios in one batch, one process, for each n of
   ``--sizes``, each in a fresh process: scenarios per minute and peak RSS (and the RSS
   before the run, after import and building the scenarios); then the same batch again,
   untimed, under :mod:`tracemalloc`: the peak of the memory the run allocates (numpy
   arrays included), which the interpreter's RSS hides for small batches.
4. **World**: the same n scenarios in worlds inside the declared bounds (uniform sensor
   noise at the bounds, random latency up to the declared one, lag at its maximum),
   seeded per scenario: the cost of the random streams, against the default world.
5. **Agreement**: the batched run of the baseline scenarios (recorded) against the
   one-by-one traces of measure 2 (:class:`safeacc.sim.batch.compare.Agreement`), and how
   many of those one-by-one runs the one-by-one simulator does not reproduce itself to
   1e-3 m/s^2 from an initial gap 1 µm longer or shorter
   (:func:`safeacc.sim.batch.compare.perturbation_horizon`).
6. **MPC solvers**: the programs of ``--qp-scenarios`` (default 2000) recorded Hybrid
   runs, replayed period by period through (a) the batched working-set solver with its
   warm start (:class:`safeacc.sim.batch.qp.ActiveSetQP`, the production path), (b) DAQP
   row by row (what the one-by-one MPC and the fallback run), and (c) an estimate for a
   batched ADMM over one factorisation (OSQP's iteration with relaxation 1.6): the cost
   of one such iteration for all rows, measured, times the iterations OSQP itself (the
   one-by-one OSQP solver, with its scaling, adaptive step size and warm start, at its
   default tolerance 1e-6) needs on the programs of the first ``--osqp-scenarios``
   (default 100) scenarios: all rows of a batch advance together, so a period needs the
   most iterations any of its rows needs; with the mean instead, the optimistic figure.
   OSQP adapts its step size per program, which a shared factorisation cannot, so both
   are lower bounds.
7. **Lead sampling**: the leads of the measure-4 scenarios on their control grid, by
   :func:`safeacc.sim.batch.leads.lead_grid` (numpy, per scenario) against calling each
   scenario's ``lead(t)`` at every instant (what a scenario class unknown to lead_grid
   costs), and against the batched run's own time.
"""

from __future__ import annotations

import argparse
import gc
import itertools
import json
import math
import multiprocessing
import os
import platform
import resource
import sys
import time
import tracemalloc
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import daqp
import numpy as np

import safeacc
from safeacc.control import compiled_decide
from safeacc.control.mpc import MPC
from safeacc.control.qp_solvers import DAQP_OPTIMAL
from safeacc.core.config import Config
from safeacc.sim import scenarios
from safeacc.sim.batch.compare import (
    Agreement,
    perturbation_horizon,
    perturbed_runs,
    tie_aligned_run,
)
from safeacc.sim.batch.leads import lead_grid
from safeacc.sim.batch.mpc import BatchMPC
from safeacc.sim.batch.qp import ActiveSetQP
from safeacc.sim.batch.simulation import seeded_worlds, simulate_batch
from safeacc.sim.scenarios import Scenario
from safeacc.sim.world import World

DURATION = 60.0
"""[s] of every scenario."""
SEED = 20240610
DEFAULT_SCENARIOS = 10_000
DEFAULT_BASELINE = 200
DEFAULT_SIZES = (100, 500, 1000, 2500, 5000)
DEFAULT_QP_SCENARIOS = 2000
DEFAULT_WORKERS = 2
DEFAULT_REPEATS = 3
"""Runs of measure 1 and of measure 2's parallel loop; the fastest counts."""
ADMM_ITERATIONS = 50
"""Batched ADMM iterations timed for the cost of one (measure 6)."""
DEFAULT_OSQP_SCENARIOS = 100


def make_scenarios(count: int, duration: float = DURATION, seed: int = SEED) -> list[Scenario]:
    """The benchmark's scenarios (module docstring), deterministic."""
    rng = np.random.default_rng(seed)
    out: list[Scenario] = []
    for i in range(count):
        a, period = rng.uniform(0.0, 12.0), rng.uniform(8.0, 40.0)
        start = {"initial_gap": rng.uniform(5.0, 40.0), "initial_ego_speed": rng.uniform(0.0, 15.0)}
        late = duration * 5.0 / 6.0
        if i % 3 == 0:
            out.append(scenarios.sinusoid(a, period, duration=duration, **start))
        elif i % 3 == 1:
            out.append(
                scenarios.sudden_brake(
                    a,
                    period,
                    rng.uniform(2.0, 12.0),
                    brake_time=rng.uniform(duration / 12.0, late),
                    duration=duration,
                    **start,
                )
            )
        else:
            base = scenarios.sinusoid(a, period, duration=duration, **start)
            out.append(scenarios.with_instant_stop(base, rng.uniform(duration / 12.0, late)))
    return out


def inside_worlds(config: Config, count: int) -> list[World]:
    """Measure 4's worlds: at the declared bounds, random streams seeded per scenario."""
    base = World.inside(config, sensor="uniform", lag="max")
    base = World(
        actuator_lag=base.actuator_lag,
        latency=base.latency,
        latency_model="random",
        sensor=base.sensor,
    )
    return seeded_worlds(base, range(count))


def _rss_mib(who: int = resource.RUSAGE_SELF) -> float:
    """Peak resident set size [MiB] (ru_maxrss is KiB on Linux, bytes on macOS)."""
    scale = 1.0 / 1024.0 if sys.platform != "darwin" else 1.0 / (1024.0 * 1024.0)
    return resource.getrusage(who).ru_maxrss * scale


def _per_minute(count: int, seconds: float) -> float:
    return 60.0 * count / seconds if seconds > 0.0 else math.nan


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0.0 else math.nan


def _progress(msg: str) -> None:
    print(f"[benchmarks.batch] {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- measures


def _sized_run(args: tuple[list[Scenario], Config, list[World] | None]) -> dict[str, float]:
    """In a fresh worker: one batch, timed; RSS before and at the peak."""
    chosen, config, worlds = args
    gc.collect()
    before = _rss_mib()
    start, cpu = time.perf_counter(), time.process_time()
    result = simulate_batch("hybrid", chosen, config, worlds)
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    peak = _rss_mib()
    tracemalloc.start()  # a second, untimed run: the peak of the allocations it makes
    simulate_batch("hybrid", chosen, config, worlds)
    traced = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return {
        "scenarios": len(chosen),
        "seconds": seconds,
        "per_minute": _per_minute(len(chosen), seconds),
        "per_cpu_minute": _per_minute(len(chosen), cpu),
        "rss_before_mib": before,
        "peak_rss_mib": peak,
        "traced_peak_mib": traced,
        "collisions": int(result.collided.sum()),
        "qp_fallback_share": result.qp.fallback
        / max(result.qp.warm + result.qp.updated + result.qp.fallback, 1),
    }


def _in_fresh_process(fn: Any, *args: Any) -> Any:
    """``fn(*args)`` in a fresh interpreter (its own peak RSS, one BLAS thread: see run)."""
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(1, mp_context=context) as pool:
        return pool.submit(fn, *args).result()


def _children_cpu() -> float:
    """[s] CPU time (user + system) of this process's terminated, waited-for children."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def bench_target(
    chosen: list[Scenario], config: Config, workers: int, repeats: int
) -> dict[str, Any]:
    """Measure 1 (run first, so the children's peak RSS is theirs alone), ``repeats`` times:
    the fastest is reported (the least disturbed by other jobs), every time is listed."""
    times, cpus = [], []
    for _ in range(repeats):
        cpu = _children_cpu()
        start = time.perf_counter()
        result = simulate_batch("hybrid", chosen, config, workers=workers)
        times.append(time.perf_counter() - start)
        cpus.append(_children_cpu() - cpu)  # the workers', start-up included (they ended)
    best = int(np.argmin(times))
    seconds, cpu = times[best], cpus[best]
    qp = result.qp
    programs = qp.warm + qp.updated + qp.fallback
    return {
        "scenarios": len(chosen),
        "workers": workers,
        "seconds": seconds,
        "all_seconds": times,
        "per_minute": _per_minute(len(chosen), seconds),
        "cpu_seconds": cpu,
        "per_cpu_minute": _per_minute(len(chosen), cpu),
        "peak_rss_worker_mib": _rss_mib(resource.RUSAGE_CHILDREN),
        "collisions": int(result.collided.sum()),
        "solver_failures": int(result.solver_failures.sum()),
        "qp": {
            "programs": programs,
            "warm_share": qp.warm / max(programs, 1),
            "updated_share": qp.updated / max(programs, 1),
            "fallback_share": qp.fallback / max(programs, 1),
            "failed": qp.failed,
            "working_sets": qp.working_sets,
            "method": qp.method,
        },
    }


def _warm_worker(scenario: Scenario, config: Config) -> None:
    """Measure 1b's worker initializer: its imports and numba's kernels loaded by a
    one-scenario batch before any share is timed (measure 2 starts its workers so)."""
    simulate_batch("hybrid", [scenario], config)


def _timed_share(args: tuple[list[Scenario], Config]) -> float:
    """[s] CPU time of one worker's share of the scenarios, one batch (in a worker)."""
    start = time.process_time()
    simulate_batch("hybrid", args[0], args[1])
    return time.process_time() - start


def bench_warm(chosen: list[Scenario], config: Config, workers: int) -> dict[str, Any]:
    """Measure 1b: measure 1's work counted as measure 2 counts the one-by-one loop's.
    Each worker is started and warmed (:func:`_warm_worker`) before its share (split as
    ``simulate_batch`` splits the scenarios) is timed by ``process_time`` in the worker;
    the rest of the workers' CPU is their start, which measure 1 counts beside the work
    and measure 2 does not."""
    bounds = np.linspace(0, len(chosen), workers + 1).round().astype(int)
    shares = [(chosen[a:b], config) for a, b in itertools.pairwise(bounds)]
    before = _children_cpu()
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        workers, mp_context=context, initializer=_warm_worker, initargs=(chosen[0], config)
    ) as pool:
        cpus = list(pool.map(_timed_share, shares))
    work = sum(cpus)
    return {
        "scenarios": len(chosen),
        "workers": workers,
        "work_cpu_seconds": work,
        "per_cpu_minute": _per_minute(len(chosen), work),
        "start_cpu_seconds": _children_cpu() - before - work,
    }


def _simulate_one(args: tuple[Scenario, Config]) -> float:
    """[s] CPU time of one one-by-one run (in a worker)."""
    start = time.process_time()
    safeacc.simulate("hybrid", args[0], args[1])
    return time.process_time() - start


def bench_baseline(
    chosen: list[Scenario], config: Config, workers: int, repeats: int
) -> tuple[dict[str, Any], list[safeacc.Trace]]:
    """Measure 2: the one-by-one loop here (once) and on ``workers`` processes (the fastest
    of ``repeats``)."""
    start, cpu = time.perf_counter(), time.process_time()
    traces = [safeacc.simulate("hybrid", s, config) for s in chosen]
    serial, cpu = time.perf_counter() - start, time.process_time() - cpu
    context = multiprocessing.get_context("spawn")
    runs = []
    with ProcessPoolExecutor(workers, mp_context=context) as pool:
        list(pool.map(_simulate_one, [(chosen[0], config)] * workers))  # start the workers
        for _ in range(repeats):  # the fastest counts, as for the target
            start = time.perf_counter()
            cpus = list(pool.map(_simulate_one, [(s, config) for s in chosen], chunksize=8))
            runs.append((time.perf_counter() - start, cpus))
    parallel, cpus = min(runs, key=lambda run: run[0])
    return {
        "scenarios": len(chosen),
        "serial_seconds": serial,
        "serial_per_minute": _per_minute(len(chosen), serial),
        "serial_cpu_seconds": cpu,
        "serial_per_cpu_minute": _per_minute(len(chosen), cpu),
        "parallel_cpu_seconds": sum(cpus),
        "parallel_per_cpu_minute": _per_minute(len(chosen), sum(cpus)),
        "parallel_workers": workers,
        "parallel_seconds": parallel,
        "parallel_all_seconds": [run[0] for run in runs],
        "parallel_per_minute": _per_minute(len(chosen), parallel),
        "collisions": sum(t.collided for t in traces),
    }, traces


def bench_sizes(chosen: list[Scenario], config: Config, sizes: Sequence[int]) -> list[dict]:
    """Measure 3."""
    out = []
    for n in sizes:
        _progress(f"batch size {n}")
        out.append(_in_fresh_process(_sized_run, (chosen[:n], config, None)))
    return out


def bench_world(chosen: list[Scenario], config: Config) -> dict[str, Any]:
    """Measure 4: the same scenarios in worlds inside the declared bounds."""
    plain = _in_fresh_process(_sized_run, (chosen, config, None))
    inside = _in_fresh_process(_sized_run, (chosen, config, inside_worlds(config, len(chosen))))
    return {
        "scenarios": len(chosen),
        "default_seconds": plain["seconds"],
        "default_world_per_minute": plain["per_minute"],
        "inside_world_per_minute": inside["per_minute"],
        "inside_over_default_time": _ratio(inside["seconds"], plain["seconds"]),
        "inside_collisions": inside["collisions"],
    }


def bench_leads(chosen: list[Scenario], duration: float, batch_seconds: float) -> dict[str, Any]:
    """Measure 7."""
    times = np.arange(round(duration / Config().control.period) + 1) * Config().control.period
    start = time.perf_counter()
    for s in chosen:
        lead_grid(s, times)
    grid = time.perf_counter() - start
    start = time.perf_counter()
    for s in chosen:
        for t in times:
            s.lead(float(t))
    calls = time.perf_counter() - start
    return {
        "scenarios": len(chosen),
        "lead_grid_seconds": grid,
        "lead_calls_seconds": calls,
        "calls_over_grid": _ratio(calls, grid),
        "grid_share_of_batch": _ratio(grid, batch_seconds),
        "calls_share_of_batch": _ratio(calls, batch_seconds),
    }


def bench_agreement(
    chosen: list[Scenario], config: Config, traces: list[safeacc.Trace]
) -> dict[str, Any]:
    """Measure 5."""
    result = simulate_batch("hybrid", chosen, config, record=True)
    agreement = Agreement()
    world = World()
    unreproducible = 0
    for i, (s, trace) in enumerate(zip(chosen, traces, strict=True)):

        def spread(s: Scenario = s, i: int = i) -> list[safeacc.Trace]:
            runs = perturbed_runs("hybrid", s, config, world)
            return [*runs, tie_aligned_run(s, config, world, result, i)]

        agreement.add(i, trace, result, spread)
        micron = perturbed_runs("hybrid", s, config, world, (1e-6, -1e-6))
        unreproducible += perturbation_horizon(trace, micron) < trace.t.size - 1
    return agreement.summary() | {"one_by_one_not_reproducible_under_1um": unreproducible}


# --------------------------------------------------------------------------- MPC solvers


def _programs(
    chosen: list[Scenario], config: Config
) -> tuple[list[tuple[np.ndarray, ...]], np.ndarray]:
    """Per period, (q, lower, upper) of every scenario's MPC program in recorded runs
    (default world: the MPC saw the true state), and the ego speeds (periods x rows)."""
    result = simulate_batch("hybrid", chosen, config, record=True)
    assert result.record is not None and result.length is not None
    rec = result.record
    keep = np.flatnonzero(~result.collided)
    periods = int(result.length[keep].min()) - 1
    times = np.arange(periods) * config.control.period
    lead_accel = np.stack([lead_grid(chosen[i], times)[:, 2] for i in keep])
    mpc = BatchMPC(config)
    out = []
    for k in range(periods):
        out.append(
            mpc.build(
                rec["gap"][keep, k],
                rec["ego_speed"][keep, k],
                rec["ego_accel"][keep, k],
                rec["lead_speed"][keep, k],
                lead_accel[:, k],
            )
        )
    return out, rec["ego_speed"][keep, :periods].T


def _admm_iteration_us(p: np.ndarray, c: np.ndarray, program: tuple[np.ndarray, ...]) -> float:
    """[µs] per program of one batched ADMM iteration (OSQP's, over one factorisation)."""
    q, lower, upper = program
    n, m = p.shape[0], c.shape[0]
    sigma, alpha, rho = 1e-6, 1.6, 0.1
    k_inv = np.linalg.inv(p + sigma * np.eye(n) + rho * c.T @ c)
    x, z, y = np.zeros((q.shape[0], n)), np.zeros((q.shape[0], m)), np.zeros((q.shape[0], m))
    start = time.perf_counter()
    for _ in range(ADMM_ITERATIONS):
        xt = (sigma * x - q + (rho * z - y) @ c) @ k_inv
        zt = xt @ c.T
        x = alpha * xt + (1.0 - alpha) * x
        zr = alpha * zt + (1.0 - alpha) * z
        z = np.clip(zr + y / rho, lower, upper)
        y = y + rho * (zr - z)
    return 1e6 * (time.perf_counter() - start) / (ADMM_ITERATIONS * q.shape[0])


def _osqp_iterations(
    programs: list[tuple[np.ndarray, ...]], speeds: np.ndarray, config: Config, rows: int
) -> np.ndarray:
    """(periods x rows) OSQP iterations, each scenario on its own warm-started solver."""
    out = np.zeros((len(programs), rows), dtype=np.int64)
    osqp_config = config.replace(mpc={"solver": "osqp"})
    for r in range(rows):
        solver = MPC(osqp_config).solver
        for k, (q, lower, upper) in enumerate(programs):
            outcome = solver.solve(q[r], lower[r], upper[r], bool(speeds[k, r] <= 0.0))
            out[k, r] = outcome.iterations
    return out


def bench_solvers(chosen: list[Scenario], config: Config, osqp_rows: int) -> dict[str, Any]:
    """Measure 6."""
    programs, speeds = _programs(chosen, config)
    mpc = BatchMPC(config)
    n = config.mpc.horizon
    rows = programs[0][0].shape[0]
    total = rows * len(programs)
    # (a) the production path, warm-started period to period.
    qp = ActiveSetQP(mpc.p, mpc.a, n, config.mpc.max_iter)
    sides = np.zeros((rows, 2 * n), dtype=np.int8)
    exact = []
    warm_starts = []  # each period's working sets before its solve, to redo one row later
    counts = np.zeros(4, dtype=np.int64)
    start = time.perf_counter()
    for q, lower, upper in programs:
        warm_starts.append(sides.copy())
        x, _, stats = qp.solve(q, lower, upper, sides)
        exact.append(x[:, 0].copy())
        counts += (stats.warm, stats.updated, stats.fallback, stats.failed)
    batched = time.perf_counter() - start
    # (a') the numpy working-set path (the reference and the fallback without numba).
    qp_numpy = ActiveSetQP(mpc.p, mpc.a, n, config.mpc.max_iter, method="numpy")
    sides = np.zeros((rows, 2 * n), dtype=np.int8)
    numpy_u0 = []
    start = time.perf_counter()
    for q, lower, upper in programs:
        numpy_u0.append(qp_numpy.solve(q, lower, upper, sides)[0][:, 0].copy())
    numpy_seconds = time.perf_counter() - start
    numpy_diff = max(float(np.nanmax(np.abs(a - b))) for a, b in zip(numpy_u0, exact, strict=True))
    del numpy_u0
    # (b) DAQP row by row, warm from the previous row (one model, as the fallback).
    model = daqp.Model()
    q0, l0, u0 = programs[0]
    model.setup(mpc.p, q0[0], np.ascontiguousarray(mpc.a[n:]), u0[0], l0[0])
    model.settings = {"iter_limit": config.mpc.max_iter, "eps_prox": 0.0, "time_limit": 0.0}
    worst, worst_at = 0.0, (0, 0, np.zeros(n))
    failures = 0
    start = time.perf_counter()
    for k, ((q, lower, upper), ref) in enumerate(zip(programs, exact, strict=True)):
        for r in range(rows):
            model.update(f=q[r], bupper=upper[r], blower=lower[r])
            sol, _, flag, _ = model.solve()
            failures += flag != DAQP_OPTIMAL
            diff = abs(float(sol[0]) - float(ref[r]))
            if diff > worst:
                worst, worst_at = diff, (k, r, sol.copy())
    rowwise = time.perf_counter() - start
    # Where they differ most: each solution's largest constraint violation.
    k, r, daqp_x = worst_at
    q, lower, upper = programs[k]
    sub = warm_starts[k][r : r + 1].copy()  # that row again, from its warm start in (a)
    batch_x = ActiveSetQP(mpc.p, mpc.a, n, config.mpc.max_iter).solve(
        q[r : r + 1], lower[r : r + 1], upper[r : r + 1], sub
    )[0][0]
    del warm_starts

    def violation(x: np.ndarray) -> float:
        s_ = mpc.a @ x
        return float(max((s_ - upper[r]).max(), (lower[r] - s_).max(), 0.0))

    # (c) the batched ADMM estimate.
    per_iteration = _admm_iteration_us(mpc.p, mpc.a, programs[len(programs) // 2])
    its = _osqp_iterations(programs, speeds, config, min(osqp_rows, rows))
    lockstep = float(its.max(axis=1).mean())
    mean = float(its.mean())
    per_program = 1e6 * batched / total
    return {
        "programs": total,
        "rows": rows,
        "periods": len(programs),
        "active_set": {
            "seconds": batched,
            "per_program_us": per_program,
            "warm_share": counts[0] / total,
            "updated_share": counts[1] / total,
            "fallback_share": counts[2] / total,
            "failures": int(counts[3]),
            "method": qp.method,
        },
        "numpy_active_set": {
            "seconds": numpy_seconds,
            "per_program_us": 1e6 * numpy_seconds / total,
            "max_u0_diff_to_active_set": numpy_diff,
        },
        "numpy_over_active_set": _ratio(numpy_seconds, batched),
        "daqp_rows": {
            "seconds": rowwise,
            "per_program_us": 1e6 * rowwise / total,
            "failures": failures,
            "max_u0_diff_to_active_set": worst,
            "violation_there": violation(daqp_x),
            "active_set_violation_there": violation(batch_x),
        },
        "admm": {
            "iteration_us_per_program": per_iteration,
            "osqp_rows": int(its.shape[1]),
            "osqp_iterations_mean": mean,
            "osqp_iterations_max": int(its.max()),
            "lockstep_iterations_mean": lockstep,
            "lockstep_us_per_program": per_iteration * lockstep,
            "optimistic_us_per_program": per_iteration * mean,
        },
        "daqp_over_active_set": _ratio(rowwise, batched),
        "admm_lockstep_over_active_set": _ratio(per_iteration * lockstep, per_program),
        "admm_optimistic_over_active_set": _ratio(per_iteration * mean, per_program),
    }


# --------------------------------------------------------------------------- driver


def run(
    count: int,
    baseline: int,
    sizes: Sequence[int],
    qp_count: int,
    workers: int,
    duration: float = DURATION,
    osqp_rows: int = DEFAULT_OSQP_SCENARIOS,
    repeats: int = DEFAULT_REPEATS,
) -> dict[str, Any]:
    # Every measurement process (spawned from here, so inheriting this environment) runs
    # one BLAS thread: the parallelism measured is the worker processes'.
    os.environ.update(
        {n: "1" for n in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    )
    config = Config()
    chosen = make_scenarios(count, duration)
    result: dict[str, Any] = {
        "meta": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "cpus": os.cpu_count(),
            "loadavg_start": list(os.getloadavg()),
            "duration_s": duration,
        }
    }
    _progress(f"target: {count} scenarios on {workers} workers")
    result["target"] = bench_target(chosen, config, workers, repeats)
    _progress(f"target's work on warm workers: {count} scenarios on {workers} workers")
    result["target_warm"] = bench_warm(chosen, config, workers)
    twin = config.replace(control={"decide": "compiled"})
    if compiled_decide.unavailable() is None:
        _progress(f"target with the compiled decision: {count} scenarios on {workers} workers")
        simulate_batch("hybrid", chosen[:2], twin)  # compiles the twin onto the disk cache
        result["target_compiled_decide"] = bench_target(chosen, twin, workers, repeats)
    _progress(f"baseline: {baseline} scenarios one by one")
    result["baseline"], traces = bench_baseline(chosen[:baseline], config, workers, repeats)
    result["agreement"] = bench_agreement(chosen[:baseline], config, traces)
    result["sizes"] = bench_sizes(chosen, config, [s for s in sizes if s <= count])
    mid = min(max(sizes), count) // 2 or 1
    _progress(f"world inside the bounds: {mid} scenarios")
    result["world"] = bench_world(chosen[:mid], config)
    result["leads"] = bench_leads(chosen[:mid], duration, result["world"]["default_seconds"])
    _progress(f"MPC solvers: {qp_count} scenarios' programs")
    result["solvers"] = _in_fresh_process(bench_solvers, chosen[:qp_count], config, osqp_rows)
    t, b = result["target"], result["baseline"]
    result["ratios"] = {
        "batched_workers_over_serial_one_by_one": _ratio(t["per_minute"], b["serial_per_minute"]),
        "batched_workers_over_parallel_one_by_one": _ratio(
            t["per_minute"], b["parallel_per_minute"]
        ),
        "batched_over_one_by_one_per_cpu": _ratio(
            result["target_warm"]["per_cpu_minute"], b["parallel_per_cpu_minute"]
        ),
        "batched_with_start_over_one_by_one_per_cpu": _ratio(
            t["per_cpu_minute"], b["parallel_per_cpu_minute"]
        ),
    }
    result["meta"]["loadavg_end"] = list(os.getloadavg())
    return result


def format_report(r: dict[str, Any]) -> str:
    t, b, a, s = r["target"], r["baseline"], r["agreement"], r["solvers"]
    w = r["target_warm"]
    lines = [
        f"Batched simulator, {r['meta']['duration_s']:g}-s Hybrid scenarios "
        f"(load average {r['meta']['loadavg_start'][0]:.2f} at the start, "
        f"{r['meta']['loadavg_end'][0]:.2f} at the end)",
        "",
        f"target: {t['scenarios']} scenarios on {t['workers']} workers in {t['seconds']:.1f} s "
        f"(fastest of {', '.join(f'{x:.1f}' for x in t['all_seconds'])} s) "
        f"= {t['per_minute']:,.0f} per minute (peak RSS per worker {t['peak_rss_worker_mib']:.0f} "
        f"MiB; {t['collisions']} collisions, {t['solver_failures']} solver failures)",
        f"baseline one by one: {b['serial_per_minute']:,.0f} per minute in 1 process, "
        f"{b['parallel_per_minute']:,.0f} on {b['parallel_workers']} ({b['scenarios']} scenarios)",
        f"ratio: batched on {t['workers']} workers / one by one = "
        f"{r['ratios']['batched_workers_over_serial_one_by_one']:.1f}x (1 process), "
        f"{r['ratios']['batched_workers_over_parallel_one_by_one']:.1f}x "
        f"({b['parallel_workers']} processes)",
        f"per CPU-minute (load-independent), both on warm workers: batched "
        f"{w['per_cpu_minute']:,.0f}, one by one {b['parallel_per_cpu_minute']:,.0f} (in "
        f"workers), {b['serial_per_cpu_minute']:,.0f} (here): "
        f"{r['ratios']['batched_over_one_by_one_per_cpu']:.1f}x; the batch's workers' start "
        f"{w['start_cpu_seconds']:.1f} CPU-s more (with it {t['per_cpu_minute']:,.0f}: "
        f"{r['ratios']['batched_with_start_over_one_by_one_per_cpu']:.1f}x); measure 1's "
        f"{t['workers']} workers used {t['cpu_seconds']:.1f} CPU-s in {t['seconds']:.1f} s",
        f"MPC programs: {t['qp']['warm_share']:.1%} certified on the previous working set, "
        f"{t['qp']['updated_share']:.1%} after updates, {t['qp']['fallback_share']:.1%} by DAQP; "
        f"{t['qp']['working_sets']} working sets cached; QP method {t['qp']['method']}",
        "",
        "batch size (1 process) | scenarios/min | per CPU-min | RSS before | peak RSS | "
        "traced peak [MiB]",
    ]
    for row in r["sizes"]:
        lines.append(
            f"{row['scenarios']:>6} | {row['per_minute']:>10,.0f} | "
            f"{row['per_cpu_minute']:>10,.0f} | {row['rss_before_mib']:>6.0f} "
            f"| {row['peak_rss_mib']:>6.0f} | {row['traced_peak_mib']:>6.1f}"
        )
    w = r["world"]
    lines += [
        "",
        f"world inside the declared bounds ({w['scenarios']} scenarios): "
        f"{w['inside_world_per_minute']:,.0f} per minute against "
        f"{w['default_world_per_minute']:,.0f} in the default world "
        f"({w['inside_over_default_time']:.2f}x the time)",
        "",
        f"agreement with one by one ({a['scenarios']} scenarios): "
        f"{a['collision_mismatches']} collision mismatches, min gap within "
        f"{a['max_min_gap_diff_m']:.1e} m; {a['periods_compared']} periods compared, requests "
        f"within {a['max_request_diff_mps2']:.1e} m/s^2 (states within "
        f"{a['max_state_diff_before_separation']:.1e}); {a['tie_periods']} tie periods (requests "
        f"up to {a['max_request_diff_in_ties_mps2']:.2g} apart); {a['separated_scenarios']} "
        f"scenarios separated ({a['separated_after_a_tie']} right after a tie, "
        f"{a['periods_after_separation']} periods after, "
        f"{a['separated_within_one_by_one_spread']} within the one-by-one's own spread only); "
        f"the one-by-one runs themselves not "
        f"reproducible under a 1 um change of the initial gap: "
        f"{a['one_by_one_not_reproducible_under_1um']}; {'OK' if a['ok'] else 'NOT OK'}",
        "",
        f"MPC solvers on {s['programs']:,} programs ({s['rows']} scenarios x {s['periods']} "
        "periods):",
        f"  working-set batch ({s['active_set']['method']}): "
        f"{s['active_set']['per_program_us']:.2f} us per program "
        f"({s['active_set']['fallback_share']:.1%} to DAQP)",
        f"  working-set batch (numpy, the reference): "
        f"{s['numpy_active_set']['per_program_us']:.2f} us per program "
        f"({s['numpy_over_active_set']:.1f}x; max |u0 diff| "
        f"{s['numpy_active_set']['max_u0_diff_to_active_set']:.1e})",
        f"  DAQP row by row:   {s['daqp_rows']['per_program_us']:.2f} us per program "
        f"({s['daqp_over_active_set']:.1f}x; max |u0 diff| "
        f"{s['daqp_rows']['max_u0_diff_to_active_set']:.1e}, where DAQP's solution violates a "
        f"bound by {s['daqp_rows']['violation_there']:.1e}, the batch's by "
        f"{s['daqp_rows']['active_set_violation_there']:.1e})",
    ]
    adm = s["admm"]
    lines += [
        f"  batched ADMM (estimate): {adm['iteration_us_per_program']:.3f} us per iteration and "
        f"program; OSQP needs {adm['osqp_iterations_mean']:.1f} iterations per program on "
        f"average (max {adm['osqp_iterations_max']}, {adm['osqp_rows']} scenarios), "
        f"{adm['lockstep_iterations_mean']:.1f} for the slowest row of a period: "
        f"{adm['lockstep_us_per_program']:.2f} us per program in lockstep "
        f"({s['admm_lockstep_over_active_set']:.1f}x), {adm['optimistic_us_per_program']:.2f} "
        f"optimistic ({s['admm_optimistic_over_active_set']:.1f}x)",
    ]
    le = r["leads"]
    lines += [
        "",
        f"lead sampling ({le['scenarios']} scenarios): lead_grid {le['lead_grid_seconds']:.2f} s "
        f"({le['grid_share_of_batch']:.1%} of their batched run), lead(t) calls "
        f"{le['lead_calls_seconds']:.2f} s ({le['calls_share_of_batch']:.1%}; "
        f"{le['calls_over_grid']:.0f}x lead_grid)",
    ]
    return "\n".join(lines)


# Not safeacc.sim.jsonout.dumps alone, as benchmarks.controllers writes: numpy scalars in
# this result other than float64 (np.int64, np.bool_) jsonout.strict leaves json to refuse.
def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.batch",
        description="Batched simulator throughput against the one-by-one loop of the same run.",
    )
    parser.add_argument("--scenarios", type=int, default=DEFAULT_SCENARIOS)
    parser.add_argument("--baseline", type=int, default=DEFAULT_BASELINE)
    parser.add_argument(
        "--sizes", type=lambda s: tuple(int(x) for x in s.split(",")), default=DEFAULT_SIZES
    )
    parser.add_argument("--qp-scenarios", type=int, default=DEFAULT_QP_SCENARIOS)
    parser.add_argument("--osqp-scenarios", type=int, default=DEFAULT_OSQP_SCENARIOS)
    parser.add_argument("--workers", type=int, default=DEFAULT_WORKERS)
    parser.add_argument("--repeats", type=int, default=DEFAULT_REPEATS)
    parser.add_argument("--quick", action="store_true", help="tiny sizes, for a smoke test")
    parser.add_argument("--json", metavar="OUT", type=Path, help="also write the results here")
    args = parser.parse_args(argv)
    counts = (
        args.scenarios,
        args.baseline,
        args.qp_scenarios,
        args.osqp_scenarios,
        args.workers,
        args.repeats,
    )
    if min(*counts, *args.sizes) < 1:
        parser.error("every count must be positive")
    if args.quick:
        result = run(12, 4, (4,), 4, args.workers, duration=3.0, osqp_rows=2, repeats=1)
    else:
        result = run(
            args.scenarios,
            args.baseline,
            args.sizes,
            args.qp_scenarios,
            args.workers,
            osqp_rows=args.osqp_scenarios,
            repeats=args.repeats,
        )
    result["meta"]["quick"] = args.quick
    print(format_report(result))
    if args.json is not None:
        args.json.write_text(json.dumps(_json_safe(result), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
