"""Speed and memory benchmark: ``python -m benchmarks.controllers [--quick] [--json OUT]``.

Run from the repository root (``make bench``).  Every figure is reported next to a
baseline measured in the same run, and compared as a ratio, so the numbers say something
on a loaded or slow machine (absolute times do not carry over between machines; the
ratios roughly do).  Inputs are deterministic: fixed scenarios of the paper grid, no
random numbers.  Times are wall-clock (:func:`time.perf_counter`) with the garbage
collector paused inside timed loops.

1. **MPC step** (:meth:`safeacc.control.mpc.MPC.solve`).  The observations that the MPC of the
   Hybrid Controller (default configuration, so the default ``mpc.solver``) received in
   closed-loop drives (``simulate("hybrid", scenario)`` on a few nominal and sudden-brake
   scenarios of the paper grid) are recorded, then the same sequence is replayed, with a
   fresh solver at the start of each drive, through

   (a) ``MPC.solve`` with ``mpc.solver = "daqp"``: the production path (the program built
       in place, DAQP updated in place and warm-started from the previous working set);
   (b) ``MPC.solve`` with ``mpc.solver = "osqp"`` (OSQP set up once, only q, l, u updated
       in place, warm start, the fixed-rho retry when the first solver fails);
   (c) the baseline: ``cvxopt.solvers.qp`` on the same program (``MPC.build``; P made
       full from its upper triangle, l <= A U <= u as G U <= h with G = [A; -A],
       h = [u; -l]), cold-started, ``show_progress`` off.  P and G are converted to cvxopt
       matrices once; each step pays for ``build``, the q and h conversion and the solve;
   (e) ``MPC.solve`` with ``mpc.solver = "compiled"`` (the numba kernel: fill and a
       warm-started active set, DAQP as fallback; DAQP alone where numba is missing, the
       row says which ran): its fallbacks, its largest |u0| difference to DAQP (which must
       stay within ``COMPILED_EQUAL_TOL``), cvxopt / compiled and DAQP / compiled;
   (d) OSQP's Python wrapper (``OSQP.update(q=, l=, u=)`` + ``OSQP.solve()``) against the
       direct call into OSQP's extension object that the OSQP path uses
       (:func:`safeacc.control.qp_solvers.run_osqp`), both on a first-solver-only instance (no
       retry) fed the same programs, so their ADMM iterations are identical and the
       difference is the wrapper's overhead.

   Each path replays all the drives in a pass of its own (code and data hot, as in a loop
   that runs nothing else; (d)'s two paths share a pass, interleaved step by step), and a
   repeat runs every pass in turn.  Each step's time is the minimum over ``--repeats``
   repeats (the least disturbed by other load); the table gives the median, 99th
   percentile and maximum of those over all steps [µs], their ratios (cvxopt / DAQP,
   cvxopt / OSQP, OSQP / DAQP), and OSQP's split into steps the first solver solved and
   steps that needed the retry.  Also reported: failures of each solver (``ok`` False;
   for cvxopt a status other than "optimal"), OSQP's retries (``MPCResult.retried``),
   DAQP's iterations, the largest |u0| difference [m/s^2] of every pair of solvers over
   the steps both solved, each solver's largest distance to a reference u0 (OSQP again,
   untimed, at tolerances ``REFERENCE_TOL``) to tell which one is off when they disagree,
   and the largest difference between the replayed u0 of the default solver and the
   drive's own (0 when the replay is faithful).
2. **Controller step**: ``HybridController.step`` and ``SafeController.step``
   (:mod:`safeacc.control.controllers`) on the same observations, in passes of their own as in
   measure 1, against ``MPC.solve`` alone with the default solver (the Hybrid's overhead
   over its MPC: the Safe Controller, v_max, the Switch and the command).  The Safe
   Controller here steps on the Hybrid's observations, not on its own closed loop.
3. **Evaluation wall time**: :func:`safeacc.paper.evaluate.run_all` on the paper grid (36
   scenarios x 3 controllers, :func:`safeacc.paper.evaluate.build_jobs` without the other
   readings) with 1 worker against ``--workers`` (default 2) worker processes; the ratio
   is the speed-up.  With ``--quick`` six shortened jobs are timed instead and the full
   grid's time is extrapolated from them per simulated period (the report says which).
4. **Memory**: in a fresh interpreter, the peak resident set size (``ru_maxrss``) after
   ``import safeacc`` and one ``simulate("hybrid", sudden_brake(12, 30, 12))`` against
   the peak after ``import safeacc`` alone (read before the simulate); and, in a second
   interpreter, the tracemalloc peak of Python allocations during that simulate against
   that of the import (not with ``--quick``).

``--quick`` shrinks everything (short scenarios, one repeat, six short evaluation jobs, a
shorter simulate and no tracemalloc for the memory) for a smoke test; its figures are not
meaningful.
"""

from __future__ import annotations

import argparse
import gc
import importlib.metadata
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import osqp

import safeacc
from safeacc.control.controllers import HybridController, SafeController
from safeacc.control.interface import MPCResult, Observation
from safeacc.control.mpc import MPC, QPData
from safeacc.control.qp_solvers import OSQPSolver, full_hessian, run_osqp
from safeacc.core.config import Config
from safeacc.paper.evaluate import CONTROLLER_NAMES, Run, build_jobs, run_all
from safeacc.sim import jsonout, scenarios
from safeacc.sim.scenarios import Scenario
from safeacc.sim.simulation import simulate

ObsTuple = tuple[float, float, float, float, float]
"""(gap [m], ego speed [m/s], ego acceleration [m/s^2], lead speed [m/s], lead accel)."""

DEFAULT_REPEATS = 3
DEFAULT_WORKERS = 2
MEMORY_SCENARIO = (12.0, 30.0, 12.0)
"""sudden_brake(A [m/s], T [s], rate [m/s^2]) of the memory measure."""
QUICK_MEMORY_SCENARIO = (12.0, 10.0, 12.0)
REFERENCE_TOL = 1e-9
"""OSQP's eps_abs and eps_rel for the (untimed) reference solution of each program."""
REFERENCE_MAX_ITER = 100_000
"""OSQP's iteration limit for the reference."""
AGREEMENT_TOL = 1e-4
"""|u0 difference| [m/s^2] above which a step counts as a disagreement in the report."""
SOLVER_PATHS = ("daqp", "osqp", "compiled")
"""The ``mpc.solver`` values timed through ``MPC.solve``."""
COMPILED_EQUAL_TOL = 1e-9
"""|u0 compiled - u0 DAQP| [m/s^2] the compiled solver must stay within (issue 17)."""


def mpc_scenarios(quick: bool = False) -> list[Scenario]:
    """The drives whose MPC programs are replayed (paper-grid scenarios; short if quick)."""
    if quick:
        return [
            scenarios.sinusoid(12.0, 10.0, duration=4.0),
            scenarios.sudden_brake(12.0, 10.0, 12.0, duration=16.0),
        ]
    return [
        scenarios.sinusoid(6.0, 10.0),
        scenarios.sinusoid(12.0, 30.0),
        scenarios.sudden_brake(12.0, 30.0, 12.0),
        scenarios.sudden_brake(9.0, 20.0, 4.0),
    ]


# --------------------------------------------------------------------------- helpers


def stats_us(seconds: Sequence[float] | np.ndarray) -> dict[str, float | int]:
    """n, median, 99th percentile and maximum of durations given in s, in µs."""
    us = np.asarray(seconds, dtype=float) * 1e6
    return {
        "n": int(us.size),
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
    }


def _ratio(num: float, den: float) -> float:
    return num / den if den > 0.0 else math.nan


@contextmanager
def _gc_paused() -> Iterator[None]:
    enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _progress(msg: str) -> None:
    print(f"[benchmarks.controllers] {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------- 1. recording drives


@dataclass
class Drive:
    """The MPC observations of one closed-loop Hybrid drive, and the drive's own u0."""

    scenario: str
    observations: list[ObsTuple] = field(default_factory=list)
    u0: list[float] = field(default_factory=list)
    """First input [m/s^2] the drive's MPC returned (nan where it failed)."""


def record_drive(scenario: Scenario, config: Config) -> Drive:
    """Run ``simulate("hybrid", scenario)`` and record every ``MPC.solve`` input."""
    ctrl = HybridController(config)
    drive = Drive(scenario.name)
    solve = ctrl.mpc.solve  # bound method; calls ctrl.mpc.mpc.solve, fresh after reset()

    def recording(obs: Observation) -> MPCResult:
        res = solve(obs)
        drive.observations.append(
            (obs.gap, obs.ego_speed, obs.ego_accel, obs.lead_speed, obs.lead_accel)
        )
        drive.u0.append(res.u0)
        return res

    ctrl.mpc.solve = recording  # type: ignore[method-assign]  # instance attribute
    simulate(ctrl, scenario, config)
    return drive


# ---------------------------------------------------------------- 1. cvxopt baseline


class CvxoptQP:
    """The MPC's program solved by ``cvxopt.solvers.qp``, cold, for the baseline."""

    def __init__(self, config: Config) -> None:
        import cvxopt  # optional: the "bench" extra
        import cvxopt.solvers

        self._matrix = cvxopt.matrix
        self._qp = cvxopt.solvers.qp
        self.builder = MPC(config)
        data = self.builder.build(1.0, 0.0, 0.0, 0.0, 0.0)  # P and A are constant
        a = data.A.toarray()
        self._p = cvxopt.matrix(full_hessian(data.P))
        self._g = cvxopt.matrix(np.vstack([a, -a]))
        self._options: dict[str, Any] = {"show_progress": False}

    def solve_data(self, data: QPData) -> float:
        """u0 [m/s^2] of the program, nan when cvxopt does not report "optimal"."""
        q = self._matrix(data.q)
        h = self._matrix(np.concatenate([data.upper, -data.lower]))
        sol = self._qp(self._p, q, self._g, h, options=self._options)
        return float(sol["x"][0]) if sol["status"] == "optimal" else math.nan

    def solve(self, *obs: float) -> float:
        """Build the program of the observation (SI units) and solve it."""
        return self.solve_data(self.builder.build(*obs))


def _first_osqp(mpc: MPC) -> object:
    """The extension object of an OSQP-path ``MPC``'s first solver."""
    assert isinstance(mpc.solver, OSQPSolver)
    return mpc.solver.first._solver


def _direct_step(mpc: MPC, obs: ObsTuple) -> tuple[float, int, int]:
    """The direct extension path of the OSQP ``MPC`` (first solver only): (time [s],
    status, iterations)."""
    data = mpc.build(*obs)
    core = _first_osqp(mpc)
    t0 = time.perf_counter()
    info, x = run_osqp(core, data.q, data.lower, data.upper)
    t1 = time.perf_counter()
    _ = float(x[0])
    return t1 - t0, int(info.status_val), int(info.iter)  # type: ignore[attr-defined]


def _wrapper_step(mpc: MPC, obs: ObsTuple) -> tuple[float, int, int]:
    """The same through OSQP's Python wrapper: ``update`` + ``solve``."""
    data = mpc.build(*obs)
    assert isinstance(mpc.solver, OSQPSolver)
    solver = mpc.solver.first
    t0 = time.perf_counter()
    solver.update(q=data.q, l=data.lower, u=data.upper)
    res = solver.solve(raise_error=False)
    t1 = time.perf_counter()
    _ = float(res.x[0])
    return t1 - t0, int(res.info.status_val), int(res.info.iter)


CPU_S: dict[str, float] = {}
"""CPU time [s] of the step loops of the last timed pass of each path (``_pass``'s
``name``)."""


def _pass(
    drives: Sequence[Drive],
    make: Callable[[], Callable[[ObsTuple, Observation], Any]],
    name: str = "",
) -> tuple[np.ndarray, list[Any]]:
    """One replay of every drive through one path: (time per step [s], its outputs).

    ``make`` is called at the start of each drive and returns the per-step function
    (fresh solver and controller state, as ``simulate`` resets them).  The CPU time of the
    pass's step loops (no set-up, the clock reads included) goes to ``CPU_S[name]``.
    """
    clock = time.perf_counter
    times: list[float] = []
    outputs: list[Any] = []
    cpu = 0.0
    for drive in drives:
        step = make()
        observations = [Observation(*o) for o in drive.observations]
        with _gc_paused():
            cpu0 = time.process_time()
            for obs_t, obs in zip(drive.observations, observations, strict=True):
                t0 = clock()
                out = step(obs_t, obs)
                t1 = clock()
                times.append(t1 - t0)
                outputs.append(out)
            cpu += time.process_time() - cpu0
    if name:
        CPU_S[name] = cpu
    return np.asarray(times), outputs


def _max_diff(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    """Largest |a - b| over the steps where both are finite, and how many exceed the tol."""
    mask = np.isfinite(a) & np.isfinite(b)
    d = np.abs(a - b)[mask]
    return {
        "steps": int(mask.sum()),
        "max": float(d.max()) if d.size else math.nan,
        "above_tol": int((d > AGREEMENT_TOL).sum()),
    }


def _ratios(num: dict[str, Any], den: dict[str, Any]) -> dict[str, float]:
    """num / den of the median and the p99 (how many times slower num is)."""
    return {
        "median": _ratio(num["median_us"], den["median_us"]),
        "p99": _ratio(num["p99_us"], den["p99_us"]),
    }


def bench_steps(drives: Sequence[Drive], config: Config, repeats: int) -> dict[str, Any]:
    """Measures 1 and 2: replay the recorded programs through every path.

    Each path replays all the drives in a pass of its own (its code and data hot, as in a
    loop that runs nothing else); a repeat runs every pass in turn and each step keeps its
    fastest time over the repeats.  The wrapper and direct paths share one pass,
    interleaved step by step, the direct call timed alone inside ``_direct_step``.
    """
    n = sum(len(d.observations) for d in drives)
    configs = {name: config.replace(mpc={"solver": name}) for name in SOLVER_PATHS}
    names = (
        *SOLVER_PATHS, "cvxopt", "direct", "wrapper", "hybrid_step", "hybrid_step_compiled",
        "safe_step",
    )  # fmt: skip
    times = {k: np.full((repeats, n), np.inf) for k in names}
    u0_drive = np.concatenate([np.asarray(d.u0, dtype=float) for d in drives])

    def mpc_path(name: str) -> Callable[[], Callable[[ObsTuple, Observation], MPCResult]]:
        def make() -> Callable[[ObsTuple, Observation], MPCResult]:
            solve = MPC(configs[name]).solve
            return lambda o, _obs: solve(*o)

        return make

    def cvxopt_path() -> Callable[[ObsTuple, Observation], float]:
        solve = CvxoptQP(config).solve
        return lambda o, _obs: solve(*o)

    def reference_path() -> Callable[[ObsTuple, Observation], MPCResult]:
        tight = {"eps_abs": REFERENCE_TOL, "eps_rel": REFERENCE_TOL}
        solve = MPC(configs["osqp"].replace(mpc={**tight, "max_iter": REFERENCE_MAX_ITER})).solve
        return lambda o, _obs: solve(*o)

    def hybrid_path() -> Callable[[ObsTuple, Observation], object]:
        ctrl = HybridController(config)
        ctrl.reset()
        return lambda _o, obs: ctrl.step(obs)

    def hybrid_compiled_path() -> Callable[[ObsTuple, Observation], object]:
        # the compiled MPC and the compiled decision (control.decide, generated from decide)
        ctrl = HybridController(configs["compiled"].replace(control={"decide": "compiled"}))
        ctrl.reset()
        return lambda _o, obs: ctrl.step(obs)

    def safe_path() -> Callable[[ObsTuple, Observation], object]:
        ctrl = SafeController(config)
        ctrl.reset()
        return lambda _o, obs: ctrl.step(obs)

    def wrapper_path() -> Callable[[ObsTuple, Observation], tuple[Any, ...]]:
        direct, wrapped = MPC(configs["osqp"]), MPC(configs["osqp"])
        return lambda o, _obs: (_direct_step(direct, o), _wrapper_step(wrapped, o))

    results: dict[str, list[MPCResult]] = {}
    compiled_name = MPC(configs["compiled"]).solver_name  # compiles (or loads) the kernel
    compiled_mpcs: list[MPC] = []  # of the pass: their fallbacks are summed after it
    fallbacks = 0

    def compiled_path() -> Callable[[ObsTuple, Observation], MPCResult]:
        mpc = MPC(configs["compiled"])
        compiled_mpcs.append(mpc)
        solve = mpc.solve
        return lambda o, _obs: solve(*o)  # as the other solvers' paths: nothing around it

    u0_cvx = np.full(n, math.nan)
    pairs: list[tuple[Any, ...]] = []
    for r in range(repeats):  # the solvers are deterministic: every repeat is the same
        for name in SOLVER_PATHS:
            make = compiled_path if name == "compiled" else mpc_path(name)
            compiled_mpcs.clear()
            times[name][r], results[name] = _pass(drives, make, name)
            if name == "compiled":
                fallbacks = sum(mpc.fallbacks for mpc in compiled_mpcs)
        times["cvxopt"][r], out = _pass(drives, cvxopt_path, "cvxopt")
        u0_cvx = np.asarray(out, dtype=float)
        times["hybrid_step"][r], _ = _pass(drives, hybrid_path, "hybrid_step")
        times["hybrid_step_compiled"][r], _ = _pass(
            drives, hybrid_compiled_path, "hybrid_step_compiled"
        )
        times["safe_step"][r], _ = _pass(drives, safe_path, "safe_step")
        _, pairs = _pass(drives, wrapper_path)
        times["direct"][r] = [d[0] for d, _w in pairs]
        times["wrapper"][r] = [w[0] for _d, w in pairs]
    reference = _pass(drives, reference_path)[1]  # untimed
    u0_ref = np.asarray([res.u0 for res in reference], dtype=float)
    u0 = {name: np.asarray([res.u0 for res in results[name]], dtype=float) for name in results}
    retried = np.asarray([res.retried for res in results["osqp"]], dtype=bool)
    daqp_iterations = np.asarray([res.iterations for res in results["daqp"]], dtype=float)
    iter_mismatch = sum(d[1:] != w[1:] for d, w in pairs)
    best = {k: v.min(axis=0) for k, v in times.items()}
    st = {k: stats_us(v) for k, v in best.items()}
    default = config.mpc.solver

    def failures(name: str) -> int:
        return sum(not res.ok for res in results[name])

    def split(mask: np.ndarray) -> dict[str, float | int] | None:
        return stats_us(best["osqp"][mask]) if mask.any() else None

    both = np.isfinite(u0["daqp"]) & np.isfinite(u0["osqp"])
    worst = int(np.argmax(np.where(both, np.abs(u0["daqp"] - u0["osqp"]), -1.0)))
    all_obs = [o for d in drives for o in d.observations]
    replayed = np.isfinite(u0[default]) & np.isfinite(u0_drive)
    replay_diff = np.abs(u0[default] - u0_drive)
    return {
        "mpc": {
            "scenarios": [d.scenario for d in drives],
            "steps": n,
            "repeats": repeats,
            "default_solver": default,
            "daqp": {
                **st["daqp"],
                "failures": failures("daqp"),
                "iterations_mean": float(daqp_iterations.mean()),
                "iterations_max": int(daqp_iterations.max()),
            },
            "osqp": {
                **st["osqp"],
                "failures": failures("osqp"),
                "retries": int(retried.sum()),
                "first_solver_steps": split(~retried),
                "retried_steps": split(retried),
            },
            "cvxopt": {**st["cvxopt"], "failures": int((~np.isfinite(u0_cvx)).sum())},
            "compiled": {
                **st["compiled"],
                "solver_name": compiled_name,
                "failures": failures("compiled"),
                "fallbacks": fallbacks,
                "vs_daqp": _max_diff(u0["compiled"], u0["daqp"]),
                "equal_tol": COMPILED_EQUAL_TOL,
            },
            "cpu_s": {k: CPU_S[k] for k in (*SOLVER_PATHS, "cvxopt")},
            "ratios": {
                "cvxopt_over_compiled": _ratios(st["cvxopt"], st["compiled"]),
                "daqp_over_compiled": _ratios(st["daqp"], st["compiled"]),
                "cvxopt_over_daqp": _ratios(st["cvxopt"], st["daqp"]),
                "cvxopt_over_osqp": _ratios(st["cvxopt"], st["osqp"]),
                "osqp_over_daqp": _ratios(st["osqp"], st["daqp"]),
            },
            "agreement": {
                "tol": AGREEMENT_TOL,
                "osqp_eps_abs": config.mpc.eps_abs,
                "osqp_eps_rel": config.mpc.eps_rel,
                "daqp_vs_osqp": _max_diff(u0["daqp"], u0["osqp"]),
                "worst_daqp_vs_osqp_observation": list(all_obs[worst]) if both.any() else None,
                "daqp_vs_cvxopt": _max_diff(u0["daqp"], u0_cvx),
                "osqp_vs_cvxopt": _max_diff(u0["osqp"], u0_cvx),
                "reference_tol": REFERENCE_TOL,
                "reference_failures": sum(not res.ok for res in reference),
                "daqp_vs_reference": _max_diff(u0["daqp"], u0_ref),
                "osqp_vs_reference": _max_diff(u0["osqp"], u0_ref),
                "cvxopt_vs_reference": _max_diff(u0_cvx, u0_ref),
            },
            "replay": {
                "solver": default,
                "solved_pattern_matches_drive": bool(
                    (np.isfinite(u0[default]) == np.isfinite(u0_drive)).all()
                ),
                "max_abs_u0_diff_vs_drive": float(replay_diff[replayed].max())
                if replayed.any()
                else math.nan,
            },
            "wrapper": {
                "direct": st["direct"],
                "wrapper": st["wrapper"],
                "ratio_median": _ratio(st["wrapper"]["median_us"], st["direct"]["median_us"]),
                "ratio_p99": _ratio(st["wrapper"]["p99_us"], st["direct"]["p99_us"]),
                "iteration_mismatches": iter_mismatch,
            },
        },
        "controllers": {
            "mpc_solve": st[default],
            "hybrid_step": st["hybrid_step"],
            "hybrid_step_compiled": st["hybrid_step_compiled"],
            "mpc_solve_compiled": st["compiled"],
            "safe_step": st["safe_step"],
            "cpu_s": {k: CPU_S[k] for k in ("hybrid_step", "hybrid_step_compiled", "safe_step")},
            "hybrid_ratio_median": _ratio(st["hybrid_step"]["median_us"], st[default]["median_us"]),
            "hybrid_ratio_p99": _ratio(st["hybrid_step"]["p99_us"], st[default]["p99_us"]),
            "safe_ratio_median": _ratio(st["safe_step"]["median_us"], st[default]["median_us"]),
            "safe_ratio_p99": _ratio(st["safe_step"]["p99_us"], st[default]["p99_us"]),
        },
    }


# ------------------------------------------------------------------ 3. evaluation


def evaluation_jobs(quick: bool = False) -> tuple[list[Run], str]:
    """The jobs timed by measure 3 and what they are."""
    config = Config()
    grid = build_jobs(config, readings=False)
    if not quick:
        return grid, f"measured: the paper grid, {len(grid)} jobs"
    short = [
        scenarios.sinusoid(12.0, 10.0, duration=5.0),
        scenarios.sudden_brake(12.0, 10.0, 12.0, duration=15.0),
    ]
    jobs = [Run(c, s, config, True) for s in short for c in CONTROLLER_NAMES]
    return jobs, (
        f"quick: {len(jobs)} shortened jobs measured, the {len(grid)}-job paper grid "
        "extrapolated per simulated period"
    )


def _periods(jobs: Sequence[Run]) -> int:
    return sum(round(j.scenario.duration / j.config.control.period) for j in jobs)


def bench_evaluate(quick: bool, workers: int) -> dict[str, Any]:
    """Measure 3: ``run_all`` wall time on 1 worker against ``workers`` workers."""
    jobs, method = evaluation_jobs(quick)
    walls: dict[int, float] = {}
    for w in (1, workers):
        t0 = time.perf_counter()
        results = run_all(jobs, workers=w, progress=False)
        walls[w] = time.perf_counter() - t0
        if len(results) != len(jobs):
            raise RuntimeError(f"run_all returned {len(results)} results for {len(jobs)} jobs")
    out: dict[str, Any] = {
        "method": method,
        "jobs": len(jobs),
        "workers": workers,
        "cpu_count": os.cpu_count(),
        "wall_1_s": walls[1],
        f"wall_{workers}_s": walls[workers],
        "wall_parallel_s": walls[workers],
        "speedup": _ratio(walls[1], walls[workers]),
    }
    if quick:
        grid = build_jobs(Config(), readings=False)
        scale = _periods(grid) / _periods(jobs)
        out["grid_estimate_1_s"] = walls[1] * scale
        out["grid_estimate_parallel_s"] = walls[workers] * scale
    return out


# --------------------------------------------------------------------- 4. memory

_MEMORY_CHILD = """
import json, resource, sys, tracemalloc
mode, a, t, rate = sys.argv[1], *map(float, sys.argv[2:5])
scale = 1 if sys.platform == "darwin" else 1024
def maxrss():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale
if mode == "tracemalloc":
    tracemalloc.start()
import safeacc
from safeacc import scenarios
out = {"import_maxrss_b": maxrss()}
if mode == "tracemalloc":
    out["import_current_b"], out["import_peak_b"] = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
trace = safeacc.simulate("hybrid", scenarios.sudden_brake(a, t, rate))
out["periods"] = int(trace.t.size)
if mode == "tracemalloc":
    out["simulate_peak_b"] = tracemalloc.get_traced_memory()[1]
out["simulate_maxrss_b"] = maxrss()
print(json.dumps(out))
"""


def _memory_children(
    modes: Sequence[str], scenario: tuple[float, float, float]
) -> list[dict[str, int]]:
    """Run the memory child once per mode ("rss", "tracemalloc"), concurrently."""
    env = dict(os.environ)
    root = str(Path(safeacc.__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _MEMORY_CHILD, mode, *map(str, scenario)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for mode in modes
    ]
    out = []
    for mode, proc in zip(modes, procs, strict=True):
        stdout, stderr = proc.communicate()
        if proc.returncode != 0:
            raise RuntimeError(f"memory child {mode!r} failed ({proc.returncode}):\n{stderr}")
        out.append(json.loads(stdout.strip().splitlines()[-1]))
    return out


def bench_memory(quick: bool) -> dict[str, Any]:
    """Measure 4: peak RSS and tracemalloc peak, simulate against import alone.

    The peak RSS (``ru_maxrss``, monotone) is read in one fresh interpreter right after
    ``import safeacc`` (the baseline: the peak of importing alone) and after the simulate.
    The tracemalloc child (slow: tracing the import of numpy and scipy) is skipped with
    ``quick``.
    """
    scenario = QUICK_MEMORY_SCENARIO if quick else MEMORY_SCENARIO
    modes = ("rss",) if quick else ("rss", "tracemalloc")
    sim, *traced = _memory_children(modes, scenario)
    mib = 1024.0 * 1024.0
    out: dict[str, Any] = {
        "scenario": "sudden_brake(A={:g}, T={:g}, rate={:g})".format(*scenario),
        "periods": sim["periods"],
        "rss_import_mib": sim["import_maxrss_b"] / mib,
        "rss_simulate_mib": sim["simulate_maxrss_b"] / mib,
        "rss_ratio": _ratio(sim["simulate_maxrss_b"], sim["import_maxrss_b"]),
        "tracemalloc": None,
    }
    if not traced:
        return out
    tm = traced[0]
    out["tracemalloc"] = {
        "import_mib": tm["import_peak_b"] / mib,
        "retained_mib": tm["import_current_b"] / mib,
        "simulate_mib": tm["simulate_peak_b"] / mib,
        "simulate_extra_mib": (tm["simulate_peak_b"] - tm["import_current_b"]) / mib,
        "ratio": _ratio(tm["simulate_peak_b"], tm["import_peak_b"]),
    }
    return out


# --------------------------------------------------------------------- the whole


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "?"


def _meta(quick: bool, repeats: int) -> dict[str, Any]:
    try:
        load = list(os.getloadavg())
    except OSError:
        load = []
    try:
        import cvxopt

        cvx_version = str(cvxopt.__version__)
    except ImportError:
        cvx_version = "missing"
    return {
        "quick": quick,
        "repeats": repeats,
        "python": platform.python_version(),
        "osqp": str(getattr(osqp, "__version__", "?")),
        "daqp": _version("daqp"),
        "cvxopt": cvx_version,
        "numba": _version("numba"),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "loadavg_start": load,
    }


def run(
    quick: bool = False,
    repeats: int | None = None,
    workers: int = DEFAULT_WORKERS,
    progress: Callable[[str], None] | None = _progress,
) -> dict[str, Any]:
    """Run the four measures; the results as a JSON-ready dict (see the module docstring)."""
    say = progress or (lambda _msg: None)
    repeats = repeats if repeats is not None else (1 if quick else DEFAULT_REPEATS)
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    config = Config()
    result: dict[str, Any] = {"meta": _meta(quick, repeats)}
    t_start = time.perf_counter()

    say("1/4 recording closed-loop Hybrid drives")
    drives = [record_drive(s, config) for s in mpc_scenarios(quick)]
    say(f"1-2/4 replaying {sum(len(d.observations) for d in drives)} MPC steps x {repeats}")
    result.update(bench_steps(drives, config, repeats))
    say(f"3/4 evaluation grid, 1 vs {workers} workers")
    result["evaluate"] = bench_evaluate(quick, workers)
    say("4/4 memory")
    result["memory"] = bench_memory(quick)
    result["meta"]["wall_s"] = time.perf_counter() - t_start
    try:
        result["meta"]["loadavg_end"] = list(os.getloadavg())
    except OSError:
        result["meta"]["loadavg_end"] = []
    return result


# --------------------------------------------------------------------- the table


def _us(x: float) -> str:
    return f"{x:,.0f}" if x >= 100 else f"{x:.1f}"


def _x(r: float) -> str:
    if not math.isfinite(r):
        return "n/a"
    return f"{r:.2f}×" if r >= 0.1 else f"{r:.2g}×"


def rows(result: dict[str, Any]) -> list[tuple[str, str, str, str, str]]:
    """The table's rows: (measure, ours, baseline, ratio, detail)."""
    m, c, e, mem = result["mpc"], result["controllers"], result["evaluate"], result["memory"]
    d, o, cv, w, ag = m["daqp"], m["osqp"], m["cvxopt"], m["wrapper"], m["agreement"]
    ratios = m["ratios"]
    ref_tol = f"{ag['reference_tol']:g}"
    steps = f"{m['steps']} steps of {len(m['scenarios'])} drives, min of {m['repeats']}"
    cp, cpu = m["compiled"], m["cpu_s"]
    cp_agree = cp["vs_daqp"]["max"]
    out = [
        (
            "MPC step, compiled, median / p99 [µs]",
            f"{_us(cp['median_us'])} / {_us(cp['p99_us'])} ({cp['solver_name']}, "
            f"CPU {cpu['compiled']:.2f} s)",
            f"{_us(cv['median_us'])} / {_us(cv['p99_us'])} (cvxopt `qp`, cold, "
            f"CPU {cpu['cvxopt']:.2f} s)",
            f"{_x(ratios['cvxopt_over_compiled']['median'])} / "
            f"{_x(ratios['cvxopt_over_compiled']['p99'])} (cvxopt / compiled)",
            f"targets: <= 2.5 µs median, <= 10 µs p99, >= 150× cvxopt; {cp['fallbacks']} DAQP "
            f"fallbacks; max abs(u0 - u0 DAQP) {cp_agree:.1e} m/s² (<= {cp['equal_tol']:g})",
        ),
        (
            "MPC step, compiled vs DAQP, median / p99 [µs]",
            f"{_us(cp['median_us'])} / {_us(cp['p99_us'])} (compiled)",
            f"{_us(d['median_us'])} / {_us(d['p99_us'])} (DAQP, CPU {cpu['daqp']:.2f} s)",
            f"{_x(ratios['daqp_over_compiled']['median'])} / "
            f"{_x(ratios['daqp_over_compiled']['p99'])} (DAQP / compiled)",
            steps,
        ),
        (
            "MPC step, median [µs]",
            f"{_us(d['median_us'])} (DAQP, `MPC.solve`)",
            f"{_us(cv['median_us'])} (cvxopt `qp`, cold)",
            f"{_x(ratios['cvxopt_over_daqp']['median'])} (cvxopt / DAQP)",
            steps,
        ),
        (
            "MPC step, p99 [µs]",
            _us(d["p99_us"]),
            _us(cv["p99_us"]),
            f"{_x(ratios['cvxopt_over_daqp']['p99'])} (cvxopt / DAQP)",
            "build + solve, both",
        ),
        ("MPC step, max [µs]", _us(d["max_us"]), _us(cv["max_us"]), "", ""),
        (
            "MPC step, OSQP, median / p99 [µs]",
            f"{_us(o['median_us'])} / {_us(o['p99_us'])} (OSQP, `MPC.solve`)",
            f"{_us(cv['median_us'])} / {_us(cv['p99_us'])} (cvxopt)",
            f"{_x(ratios['cvxopt_over_osqp']['median'])} / "
            f"{_x(ratios['cvxopt_over_osqp']['p99'])} (cvxopt / OSQP)",
            f"max {_us(o['max_us'])} µs",
        ),
        (
            "MPC step, DAQP vs OSQP, median / p99 [µs]",
            f"{_us(d['median_us'])} / {_us(d['p99_us'])} (DAQP)",
            f"{_us(o['median_us'])} / {_us(o['p99_us'])} (OSQP)",
            f"{_x(ratios['osqp_over_daqp']['median'])} / "
            f"{_x(ratios['osqp_over_daqp']['p99'])} (OSQP / DAQP)",
            f"default solver: {m['default_solver']}",
        ),
    ]
    for key, label in (("first_solver_steps", "first solver only"), ("retried_steps", "retried")):
        part = o.get(key)
        if part:
            out.append(
                (
                    f"MPC step, OSQP {label}, median / p99 [µs]",
                    f"{_us(part['median_us'])} / {_us(part['p99_us'])} (OSQP)",
                    "",
                    "",
                    f"{part['n']} steps",
                )
            )

    def agree(key: str) -> str:
        a = ag[key]
        return f"{a['max']:.2e}" if math.isfinite(a["max"]) else "n/a"

    def detail(key: str) -> str:
        a = ag[key]
        return f"{a['steps']} steps both solved, {a['above_tol']} above {ag['tol']:g}"

    out += [
        (
            "Solver failures",
            f"{d['failures']} (DAQP); {o['failures']} failed, {o['retries']} retried (OSQP)",
            f"{cv['failures']} (cvxopt)",
            "",
            f"of {m['steps']} programs; DAQP {d['iterations_mean']:.2f} iterations "
            f"per step, at most {d['iterations_max']}",
        ),
        (
            "Agreement max abs(u0 DAQP - u0 OSQP) [m/s²]",
            agree("daqp_vs_osqp"),
            "",
            "",
            f"{detail('daqp_vs_osqp')}; OSQP eps {ag['osqp_eps_abs']:g}",
        ),
        (
            "Agreement max abs(u0 - u0 cvxopt) [m/s²]",
            f"{agree('daqp_vs_cvxopt')} (DAQP)",
            f"{agree('osqp_vs_cvxopt')} (OSQP)",
            "",
            f"cvxopt at its default tolerance; {detail('daqp_vs_cvxopt')}",
        ),
        (
            f"Max abs(u0 - u0 reference) [m/s²], reference: OSQP at eps {ref_tol}",
            f"{agree('daqp_vs_reference')} (DAQP)",
            f"{agree('osqp_vs_reference')} (OSQP); {agree('cvxopt_vs_reference')} (cvxopt)",
            "",
            f"above {ag['tol']:g}: {ag['daqp_vs_reference']['above_tol']} DAQP, "
            f"{ag['osqp_vs_reference']['above_tol']} OSQP, "
            f"{ag['cvxopt_vs_reference']['above_tol']} cvxopt; "
            f"{ag['reference_failures']} reference failures",
        ),
    ]
    out += [
        (
            "OSQP update + solve, median [µs]",
            f"{_us(w['direct']['median_us'])} (extension, as `OSQPSolver`)",
            f"{_us(w['wrapper']['median_us'])} (`osqp.OSQP` wrapper)",
            f"{_x(w['ratio_median'])} (wrapper / direct)",
            "first solver only, same iterations"
            if w["iteration_mismatches"] == 0
            else f"{w['iteration_mismatches']} iteration mismatches",
        ),
        (
            "OSQP update + solve, p99 [µs]",
            _us(w["direct"]["p99_us"]),
            _us(w["wrapper"]["p99_us"]),
            f"{_x(w['ratio_p99'])} (wrapper / direct)",
            "",
        ),
        (
            "Hybrid step, median / p99 [µs]",
            f"{_us(c['hybrid_step']['median_us'])} / {_us(c['hybrid_step']['p99_us'])}",
            f"{_us(c['mpc_solve']['median_us'])} / {_us(c['mpc_solve']['p99_us'])} "
            f"(`MPC.solve`, {m['default_solver']})",
            f"{_x(c['hybrid_ratio_median'])} / {_x(c['hybrid_ratio_p99'])} (Hybrid / MPC)",
            "same observations",
        ),
        (
            "Safe step, median / p99 [µs]",
            f"{_us(c['safe_step']['median_us'])} / {_us(c['safe_step']['p99_us'])}",
            f"{_us(c['mpc_solve']['median_us'])} / {_us(c['mpc_solve']['p99_us'])} "
            f"(`MPC.solve`, {m['default_solver']})",
            f"{_x(c['safe_ratio_median'])} / {_x(c['safe_ratio_p99'])} (Safe / MPC)",
            "on the Hybrid's observations",
        ),
        (
            "Hybrid step, compiled MPC and decision, median / p99 [µs]",
            f"{_us(c['hybrid_step_compiled']['median_us'])} / "
            f"{_us(c['hybrid_step_compiled']['p99_us'])} "
            f"(CPU {c['cpu_s']['hybrid_step_compiled']:.2f} s)",
            f"{_us(c['hybrid_step']['median_us'])} / {_us(c['hybrid_step']['p99_us'])} "
            f"(Hybrid on DAQP, CPU {c['cpu_s']['hybrid_step']:.2f} s)",
            f"{_x(_ratio(c['hybrid_step']['median_us'], c['hybrid_step_compiled']['median_us']))}"
            " (DAQP / compiled)",
            f"target <= 8 µs median; `MPC.solve` compiled alone "
            f"{_us(c['mpc_solve_compiled']['median_us'])} µs",
        ),
        (
            "Evaluation wall time [s]",
            f"{e['wall_parallel_s']:.2f} ({e['workers']} workers)",
            f"{e['wall_1_s']:.2f} (1 worker)",
            f"{_x(e['speedup'])} (speed-up)",
            e["method"],
        ),
    ]
    if "grid_estimate_1_s" in e:
        out.append(
            (
                "Evaluation wall time, grid estimate [s]",
                f"{e['grid_estimate_parallel_s']:.1f} ({e['workers']} workers)",
                f"{e['grid_estimate_1_s']:.1f} (1 worker)",
                "",
                "extrapolated, not measured",
            )
        )
    out += [
        (
            "Peak RSS [MiB]",
            f"{mem['rss_simulate_mib']:.1f} (import + simulate)",
            f"{mem['rss_import_mib']:.1f} (import safeacc)",
            f"{_x(mem['rss_ratio'])} (simulate / import)",
            f"fresh interpreter; hybrid, {mem['scenario']}, {mem['periods']} periods",
        ),
    ]
    tm = mem.get("tracemalloc")
    out.append(
        (
            "tracemalloc peak [MiB]",
            f"{tm['simulate_mib']:.1f} (during simulate)",
            f"{tm['import_mib']:.1f} (during import)",
            f"{_x(tm['ratio'])} (simulate / import)",
            f"Python allocations only; simulate adds {tm['simulate_extra_mib']:.2f} MiB "
            f"to the {tm['retained_mib']:.1f} MiB the import keeps",
        )
        if tm
        else ("tracemalloc peak [MiB]", "skipped (--quick)", "", "", "")
    )
    return out


def format_table(result: dict[str, Any]) -> str:
    """The Markdown report: a header line, the table and the caveats."""
    meta = result["meta"]
    load = ", ".join(f"{x:.2f}" for x in meta.get("loadavg_start", []))
    head = (
        "benchmarks.controllers"
        f"{' --quick (smoke test, figures not meaningful)' if meta['quick'] else ''}"
        f": Python {meta['python']}, DAQP {meta['daqp']}, OSQP {meta['osqp']}, "
        f"cvxopt {meta['cvxopt']}, "
        f"{meta['cpu_count']} CPUs ({meta['machine']}), load average at start {load or 'n/a'}, "
        f"{meta.get('wall_s', math.nan):.0f} s in all."
    )
    lines = [
        head,
        "",
        f"Load average at the end {', '.join(f'{x:.2f}' for x in meta.get('loadavg_end', []))}"
        "; CPU times are of the step loops of one replay pass of every drive (no set-up).",
        "",
        "| Measure | Ours | Baseline | Ratio | Detail |",
        "|---|---|---|---|---|",
    ]
    lines += ["| " + " | ".join(cells) + " |" for cells in rows(result)]
    lines += [
        "",
        "Times are wall-clock; each MPC/controller step is its fastest over the repeats, "
        "one replay pass per path. Ratios compare figures of this run only.",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.controllers",
        description="Speed and memory of safeacc against baselines of the same run.",
    )
    parser.add_argument("--quick", action="store_true", help="tiny sizes, for a smoke test")
    parser.add_argument("--json", metavar="OUT", type=Path, help="also write the results here")
    parser.add_argument(
        "--repeats",
        type=int,
        default=None,
        help=f"replays of the MPC steps, min taken (default {DEFAULT_REPEATS}; 1 if --quick)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=DEFAULT_WORKERS,
        help=f"worker processes of the parallel evaluation (default {DEFAULT_WORKERS})",
    )
    args = parser.parse_args(argv)
    if args.workers < 2:
        parser.error("--workers must be >= 2 (1 worker is the baseline)")
    if args.repeats is not None and args.repeats < 1:
        parser.error("--repeats must be >= 1")
    try:
        import cvxopt  # noqa: F401
    except ImportError:
        print(
            "benchmarks.controllers needs cvxopt for its baseline: pip install -e '.[bench]'",
            file=sys.stderr,
        )
        return 2
    result = run(quick=args.quick, repeats=args.repeats, workers=args.workers)
    # Every benchmark's main ends so (the table on stdout, the result into --json); the
    # results and how each is made strict JSON differ, so only the convention is shared.
    print(format_table(result))
    if args.json is not None:
        args.json.write_text(jsonout.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
