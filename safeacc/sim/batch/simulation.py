"""The batched simulator: many scenarios advance together, one numpy array per quantity.

:func:`simulate_batch` runs one controller ("mpc", "safe" or "hybrid", or a controller
object such as the ACC with its drivers, :class:`safeacc.acc.batch.BatchACC`) on a list of
:class:`safeacc.sim.scenarios.Scenario` objects, each in its own :class:`safeacc.sim.world.World`,
and gives per scenario what :func:`safeacc.simulate` followed by ``Trace.metrics()``
gives (a :class:`BatchResult`; the whole per-period record with ``record=True``).  It
runs the same loop as :mod:`safeacc.sim.simulation`, period by period, on every scenario at
once:

* the lead: each scenario's lead at the sample instants, :data:`LEAD_CHUNK` periods at a
  time, every row due at once (:func:`safeacc.sim.batch.leads.lead_rows`: numpy over the
  rows for the sinusoids and sudden brakes, over the instants for the library's other
  scenario classes, ``lead(t)`` calls for any other);
* the world of :mod:`safeacc.sim.world` (:mod:`safeacc.sim.batch.world`): the sensors, the
  latency, the true lag (constant, by the actuator's direction, drawn per period or a
  given sequence) and the road (the grade, constant or switching, and the friction), the
  same draws from each World's seeds, so the same numbers;
* the controller: the MPC's programs (:mod:`safeacc.sim.batch.mpc`, same P and A for every
  scenario, solved by :mod:`safeacc.sim.batch.qp`), and the safety decision
  :func:`safeacc.core.hybrid.decide` itself, the function the proofs verify, run on arrays
  through :class:`safeacc.core.numpy_ops.NumpyOps`; every controller keeps its level, pending
  requests, MPC warm start and fallback input per scenario, as in
  :mod:`safeacc.control.controllers`;
* the plant: :mod:`safeacc.sim.batch.plant`, the exact lag model with standstill and the
  grade, the input limited to the brakes and the tyres;
* collisions: a collision is any instant with gap <= 0.  Per period the bound gap(t) >=
  lead(t_k) - ego(t_{k+1}) (both cars only move forward) clears almost every scenario
  at once; the few it does not clear are replayed through the period one by one with
  the one-by-one simulator's own check (``safeacc.sim.simulation._first_contact``: the bound
  per piece, else 20 instants inside it), on :class:`safeacc.core.model.Plant`.

A scenario leaves the batch when it collides or its duration is over, so a batch of
unequal durations costs what its scenarios need.  The loop is :class:`BatchLoop`, one
control period at a time (observe, measure, command, advance), each row at its own period:
:func:`simulate_batch` runs it to the end, and the vector environment
(:class:`safeacc.learn.vec_env.CarFollowingVecEnv`) steps it with the agent's actions,
starting new episodes in the rows of finished ones (:meth:`BatchLoop.add`), on the same
code.  With ``workers`` > 1 the scenarios are
split into that many contiguous chunks, each simulated in its own process
(:func:`simulate_batch` in a spawned worker, BLAS limited to one thread there).

Agreement with the one-by-one simulator (:mod:`safeacc.sim.batch.compare`,
``tests/sim/batch/test_batch.py``, docs/batch.md): on random scenarios and worlds the same
collisions, min gaps within 1 cm and every acceleration request within 1e-3 m/s^2 (in
fact to ~1e-11 m/s^2 where nothing amplifies it: the decision is the same IEEE
arithmetic, the plant's stop instants and the MPC's optimum are exact to rounding),
except in periods where the Switch's choice is decided by rounding (ties) and after the
runs separate in loops that amplify any difference, where the one-by-one simulator does
not reproduce itself either.
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from enum import IntEnum
from typing import Any

import numpy as np

from safeacc.core.config import Config, validate
from safeacc.core.model import Plant
from safeacc.core.uncertainty import Measured
from safeacc.sim.batch import plant as batch_plant
from safeacc.sim.batch.controllers import CONTROLLERS, BatchController, Batched
from safeacc.sim.batch.leads import lead_rows
from safeacc.sim.batch.qp import QPStats
from safeacc.sim.batch.world import BatchActuation, BatchLags, BatchRoads, BatchSensors, Window
from safeacc.sim.executors import one_blas_thread
from safeacc.sim.metrics import MODES
from safeacc.sim.scenarios import Scenario
from safeacc.sim.simulation import _first_contact
from safeacc.sim.world import World

LEAD_CHUNK = 64
"""Periods of each scenario's lead sampled at a time (memory O(batch * LEAD_CHUNK))."""

NO_MODE = -1
"""Mode code of a record row without a command (the final row)."""
PROBE_TOLERANCE = 1e-9
"""[s]: a sample at ``probe_time - PROBE_TOLERANCE`` or later is the probed one."""

RECORD_COLUMNS = (
    "t", "gap", "ego_speed", "ego_accel", "lead_speed", "target_speed",
    "accel_request", "v_max", "v_safe", "v_mpc", "mode", "emergency", "solver_ok",
)  # fmt: skip
"""The columns of ``BatchResult.record``: those of :class:`safeacc.sim.simulation.Trace`,
with ``mode`` as a code (:data:`safeacc.core.switch.MODE_NAMES`, :data:`NO_MODE` for none)."""


@dataclass
class BatchResult:
    """Per scenario (one element each, in the order of the scenarios), SI units.

    The metrics are those of :func:`safeacc.sim.metrics.compute` on the one-by-one trace.
    """

    controller: str
    collided: np.ndarray
    """bool."""
    collision_time: np.ndarray
    """[s]; nan without a collision."""
    min_gap: np.ndarray
    """[m], over the samples (the contact instant included)."""
    final_gap: np.ndarray
    """[m]."""
    final_ego_speed: np.ndarray
    """[m/s] at the last sample (the contact instant after a collision)."""
    final_lead_speed: np.ndarray
    """[m/s] at the last sample."""
    min_ttc: np.ndarray
    """[s]: the smallest time-to-collision gap / (ego speed - lead speed) over the samples
    where the ego closes in (inf if it never does)."""
    mean_speed: np.ndarray
    """[m/s], time mean of the ego speed."""
    mean_gap: np.ndarray
    """[m]."""
    performance: np.ndarray
    """M_p (nan when the lead does not move)."""
    occupancy: np.ndarray
    """M_o [1/m] (nan for a collision)."""
    accel_variance: np.ndarray
    """[m^2/s^4] (1 / comfort M_c)."""
    max_speed_over_vmax: np.ndarray
    """[m/s] (nan without a commanded period)."""
    periods: np.ndarray
    """Commanded control periods."""
    emergency_periods: np.ndarray
    """Periods braking at the emergency rate."""
    emergency_share: np.ndarray
    """Share of commanded periods with emergency braking while moving."""
    mode_share: np.ndarray
    """(scenarios x 3): time shares of the Switch's modes mpc, safe, vmax."""
    solver_failures: np.ndarray
    """MPC programs not solved (``ok`` False)."""
    duration: np.ndarray
    """[s] simulated (to the collision, if any)."""
    probe_gap: np.ndarray
    """[m]: the gap at the first sample at or after the scenario's ``probe_time`` (less
    :data:`PROBE_TOLERANCE`); nan if the run ended before (or no probe was asked)."""
    probe_ego_speed: np.ndarray
    """[m/s] at that sample (nan as ``probe_gap``)."""
    probe_ego_accel: np.ndarray
    """[m/s^2] at that sample (nan as ``probe_gap``)."""
    qp: QPStats = field(default_factory=QPStats)
    """How the MPC's programs were solved, over the whole batch."""
    record: dict[str, np.ndarray] | None = None
    """With ``record=True``: each of :data:`RECORD_COLUMNS`, and the controller's
    ``extra`` columns (int8 codes), as (scenarios x samples), rows padded with nan (False,
    :data:`NO_MODE`) after their ``length`` samples."""
    length: np.ndarray | None = None
    """With ``record=True``: samples of each scenario's record."""

    def __len__(self) -> int:
        return int(self.collided.size)

    def metrics(self, i: int) -> dict[str, Any]:
        """Scenario ``i``'s metrics, with the keys and meaning of ``Trace.metrics()``."""
        share = {m: float(self.mode_share[i, c]) for c, m in enumerate(MODES)}
        var = float(self.accel_variance[i])
        return {
            "performance": float(self.performance[i]),
            "occupancy": float(self.occupancy[i]),
            "comfort": 1.0 / var if var > 0.0 else math.inf,
            "accel_variance": var,
            "mean_speed": float(self.mean_speed[i]),
            "mean_gap": float(self.mean_gap[i]),
            "final_gap": float(self.final_gap[i]),
            "min_gap": float(self.min_gap[i]),
            "min_ttc": float(self.min_ttc[i]),
            "max_speed_over_vmax": float(self.max_speed_over_vmax[i]),
            "collided": bool(self.collided[i]),
            "collision_time": (float(self.collision_time[i]) if self.collided[i] else None),
            "time_share": share,
            "emergency_share": float(self.emergency_share[i]),
            "emergency_periods": int(self.emergency_periods[i]),
            "solver_failures": int(self.solver_failures[i]),
            "duration": float(self.duration[i]),
        }

    @staticmethod
    def concat(parts: Sequence[BatchResult]) -> BatchResult:
        """The results of consecutive chunks of scenarios as one (same controller)."""
        if not parts:
            raise ValueError("no results to concatenate")
        qp = QPStats()
        for p in parts:
            qp.add(p.qp)
        values: dict[str, Any] = {"controller": parts[0].controller, "qp": qp}
        for f in fields(BatchResult):
            if f.name in ("controller", "qp", "record", "length"):
                continue
            values[f.name] = np.concatenate([getattr(p, f.name) for p in parts])
        if all(p.record is not None for p in parts):
            width = max(p.record["t"].shape[1] for p in parts)  # type: ignore[index]
            values["record"] = {
                c: np.concatenate([_pad(p.record[c], width) for p in parts])  # type: ignore[index]
                for c in parts[0].record  # type: ignore[union-attr]
            }
            values["length"] = np.concatenate([p.length for p in parts])
        return BatchResult(**values)


def _pad(a: np.ndarray, width: int) -> np.ndarray:
    if a.shape[1] == width:
        return a
    fill = _FILL[a.dtype.kind]
    out = np.full((a.shape[0], width), fill, dtype=a.dtype)
    out[:, : a.shape[1]] = a
    return out


_FILL = {"f": math.nan, "b": False, "i": NO_MODE}
PROBED = ("probe_gap", "probe_ego_speed", "probe_ego_accel")
"""The outputs of a probe: gap [m], ego speed [m/s], ego acceleration [m/s^2]."""


def seeded_worlds(world: World, seeds: Sequence[int]) -> list[World]:
    """``world`` once per seed, its sensor and latency generators seeded from that seed
    (two independent streams derived by :class:`numpy.random.SeedSequence`), so random
    sensor errors and latencies differ between scenarios and depend only on the seed."""
    out = []
    for seed in seeds:
        sensor_seed, latency_seed = np.random.SeedSequence(int(seed)).generate_state(2)
        out.append(
            replace(
                world,
                latency_seed=int(latency_seed),
                sensor=replace(world.sensor, seed=int(sensor_seed)),
            )
        )
    return out


def simulate_batch(
    controller: str | Batched,
    scenarios: Sequence[Scenario],
    config: Config | None = None,
    world: World | Sequence[World] | None = None,
    *,
    record: bool = False,
    workers: int = 1,
    probe_time: Sequence[float] | None = None,
) -> BatchResult:
    """Simulate ``controller`` on every scenario; scenario i in ``world`` (one World for
    all) or ``world[i]`` (one per scenario; :func:`seeded_worlds`), default the model.

    Scenario i's result is what ``safeacc.simulate(controller, scenarios[i], config,
    world_i)`` gives, whatever else is in the batch.  ``record``: keep every period's
    state and command (``BatchResult.record``).  ``workers``: processes to split the
    batch over.  ``probe_time`` [s] (one per scenario, inf for none): keep the state of
    the first sample at or after it (``BatchResult.probe_*``), e.g. a cut-in instant.
    A lead sample that is not finite raises ``ValueError`` naming the scenario; MPC
    failures are counted (``solver_failures``), never raised.  The MPC's
    programs are always solved by :mod:`safeacc.sim.batch.qp` (their optimum, exact to
    rounding, with DAQP under ``mpc.max_iter`` as its fallback), whatever ``mpc.solver``
    chooses for the one-by-one MPC.

    ``controller`` may also be a controller object for exactly these scenarios, in order
    (:class:`safeacc.sim.batch.controllers.Batched`: the ACC with one scripted driver per
    scenario, :class:`safeacc.acc.batch.BatchACC`); it runs in this process (``workers``
    1).
    """
    if not isinstance(controller, str):
        if workers != 1:
            raise ValueError("a controller object runs in this process: workers must be 1")
        config = validate(config or Config())
        worlds = _worlds(world, len(scenarios))
        probes = _probes(probe_time, len(scenarios))
        return BatchLoop(controller, list(scenarios), config, worlds, record, probes).run()
    if controller not in CONTROLLERS:
        raise ValueError(
            f"unknown controller {controller!r}; expected one of {', '.join(CONTROLLERS)}"
        )
    config = validate(config or Config())
    worlds = _worlds(world, len(scenarios))
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    probes = _probes(probe_time, len(scenarios))
    if workers > 1 and len(scenarios) > 1:
        return _parallel(controller, scenarios, config, worlds, record, workers, probes)
    return BatchLoop(controller, list(scenarios), config, worlds, record, probes).run()


def _probes(probe_time: Sequence[float] | None, count: int) -> np.ndarray:
    if probe_time is None:
        return np.full(count, math.inf)
    probes = np.array(probe_time, dtype=float)
    if probes.shape != (count,) or np.isnan(probes).any():
        raise ValueError(f"probe_time must be {count} times [s] (inf for none), got {probe_time!r}")
    return probes


def _worlds(world: World | Sequence[World] | None, count: int) -> list[World]:
    if world is None:
        return [World()] * count
    if isinstance(world, World):
        return [world] * count
    worlds = list(world)
    if len(worlds) != count:
        raise ValueError(f"{len(worlds)} worlds for {count} scenarios: give one World or one each")
    for i, w in enumerate(worlds):
        if not isinstance(w, World):
            raise ValueError(f"world[{i}] is not a safeacc.sim.world.World: {w!r}")
    return worlds


def _chunk_job(
    args: tuple[str, list[Scenario], Config, list[World], bool, np.ndarray],
) -> BatchResult:
    controller, scenarios, config, worlds, record, probes = args
    return simulate_batch(
        controller, scenarios, config, worlds, record=record, probe_time=probes.tolist()
    )


def _parallel(
    controller: str,
    scenarios: Sequence[Scenario],
    config: Config,
    worlds: list[World],
    record: bool,
    workers: int,
    probes: np.ndarray,
) -> BatchResult:
    bounds = np.linspace(0, len(scenarios), min(workers, len(scenarios)) + 1).round().astype(int)
    jobs = [
        (controller, list(scenarios[a:b]), config, worlds[a:b], record, probes[a:b])
        for a, b in itertools.pairwise(bounds)
    ]
    context = multiprocessing.get_context("spawn")
    with one_blas_thread():
        pool = context.Pool(len(jobs))  # spawns every worker now, with this environment
    with pool:
        parts = pool.map(_chunk_job, jobs, chunksize=1)
    return BatchResult.concat(parts)


class Count(IntEnum):
    """The columns of the per-scenario period counters (``BatchLoop.counts``): one per mode of
    :data:`safeacc.sim.metrics.MODES` (in its order), then the emergency periods, those
    while moving, and the advanced controller's failures."""

    MPC = 0
    SAFE = 1
    VMAX = 2
    EMERGENCY = 3
    EMERGENCY_MOVING = 4
    SOLVER_FAILURES = 5


_MODE_COLUMNS = slice(Count.MPC, Count.VMAX + 1)


@dataclass
class _Running:
    """Per live scenario, the running sums of the metrics (trapezoidal integrals over the
    samples, as :mod:`safeacc.sim.metrics`), the previous sample and the extremes.  Every
    field is an array with one entry per live scenario, compacted together (:meth:`keep`)."""

    speed: np.ndarray
    """[m]: integral of the ego speed."""
    gap: np.ndarray
    """[m s]: integral of the gap."""
    inv_gap: np.ndarray
    """[s/m]: integral of 1 / gap."""
    lead: np.ndarray
    """[m]: integral of the lead speed."""
    accel: np.ndarray
    """[m/s]: integral of the ego acceleration."""
    accel2: np.ndarray
    """[m^2/s^3]: integral of its square."""
    prev_t: np.ndarray
    """[s]: the previous sample's time (the duration so far, the first sample is at 0)."""
    prev_gap: np.ndarray
    """[m]."""
    prev_speed: np.ndarray
    """[m/s]."""
    prev_accel: np.ndarray
    """[m/s^2]."""
    prev_lead: np.ndarray
    """[m/s]."""
    min_gap: np.ndarray
    """[m]."""
    min_ttc: np.ndarray
    """[s]."""
    probe_at: np.ndarray
    """[s]: the probe's time less PROBE_TOLERANCE; inf once probed."""
    over: np.ndarray
    """[m/s]: the largest speed above v_max at a command (-inf before the first)."""

    @classmethod
    def start(cls, n: int, probes: np.ndarray) -> _Running:
        """Nothing integrated yet, for ``n`` scenarios probed at ``probes`` [s]."""
        zeros = {f.name: np.zeros(n) for f in fields(cls)}
        return cls(**zeros | {
            "min_gap": np.full(n, math.inf),
            "min_ttc": np.full(n, math.inf),
            "probe_at": probes - PROBE_TOLERANCE,
            "over": np.full(n, -math.inf),
        })  # fmt: skip

    def keep(self, rows: np.ndarray) -> _Running:
        """Only ``rows``, in that order."""
        return _Running(**{f.name: getattr(self, f.name)[rows] for f in fields(self)})

    def extend(self, other: _Running) -> _Running:
        """These rows, then ``other``'s."""
        return _Running(**{
            f.name: np.concatenate([getattr(self, f.name), getattr(other, f.name)])
            for f in fields(self)
        })  # fmt: skip


class BatchLoop:
    """One batch in one process: the loop of :func:`safeacc.simulate` on arrays, one
    control period at a time (the stepper :func:`simulate_batch` and the vector
    environment :class:`safeacc.learn.vec_env.CarFollowingVecEnv` both drive).

    Rows are the *live* runs (:attr:`live`: their indices into :attr:`scenarios`), each
    at its own period :attr:`k`.  One period of every live row is::

        gap, lead = loop.observe()            # sample at k; finish the runs that are over
        loop.drop()                           # (their rows leave the batch)
        m = loop.measure(gap, lead)           # what the controller sees
        cmd = loop.command(m, lead[:, 2])     # the controller's decision
        loop.advance(cmd, lead)               # plant, latency, lag, road, collisions
        loop.drop(); loop.k += 1

    which is :meth:`run`.  A row whose run collides inside the period is finished by
    :meth:`advance` (its contact sampled); a finished row stays in the batch, marked in
    :attr:`ended`, until :meth:`drop`.  :meth:`add` starts new runs in the slots of
    finished ones (the vector environment's resets); :meth:`result` holds the last run
    of every slot.
    """

    def __init__(
        self,
        controller: str | Batched,
        scenarios: list[Scenario],
        config: Config,
        worlds: list[World],
        record: bool,
        probes: np.ndarray,
    ) -> None:
        self.config = config
        self.scenarios = list(scenarios)
        n = len(scenarios)
        self.dt = config.control.period
        self.steps = np.array([round(s.duration / self.dt) for s in scenarios], dtype=np.int64)
        self.ctrl: Batched = (
            BatchController(controller, config, n) if isinstance(controller, str) else controller
        )
        self.controller = self.ctrl.controller
        self.columns = (*RECORD_COLUMNS, *self.ctrl.extra)
        # Per live scenario (compacted as scenarios finish): index into the batch, state.
        self.live = np.arange(n)
        rows = self._rows(self.scenarios, worlds, probes)
        self.gap0: np.ndarray = rows["gap0"]
        self.position: np.ndarray = rows["position"]
        self.speed: np.ndarray = rows["speed"]
        self.actuator: np.ndarray = rows["actuator"]
        self.counts: np.ndarray = rows["counts"]  # columns: Count
        self.samples: np.ndarray = rows["samples"]
        self.k: np.ndarray = rows["k"]
        """Per live row: the period it samples next (its time is k dt)."""
        self.ended: np.ndarray = rows["ended"]
        """Per live row: its run is finished (its outputs written), it leaves at :meth:`drop`."""
        self.lags: BatchLags = rows["lags"]
        self.roads: BatchRoads = rows["roads"]
        self.sensors: BatchSensors = rows["sensors"]
        self.actuation: BatchActuation = rows["actuation"]
        self._lead_window: Window = rows["lead_window"]
        self.acc: _Running = rows["acc"]
        # Outputs, per batch index.
        self.out_collided = np.zeros(n, dtype=bool)
        self.out_time = np.full(n, math.nan)
        self.out = {name: np.zeros(n) for name in ("min_gap", "final_gap", "mean_speed",
                    "mean_gap", "performance", "occupancy", "accel_variance",
                    "max_speed_over_vmax", "duration", "emergency_share", "final_ego_speed",
                    "final_lead_speed", "min_ttc")}  # fmt: skip
        self.out |= {name: np.full(n, math.nan) for name in PROBED}
        self.out_counts = np.zeros((n, len(Count)), dtype=np.int64)
        self.out_length = np.zeros(n, dtype=np.int64)
        self.rec: dict[str, np.ndarray] | None = None
        if record:
            width = int(self.steps.max(initial=0)) + 1  # samples k = 0..steps
            self.rec = {}
            for c in self.columns:
                if c == "mode" or c in self.ctrl.extra:
                    self.rec[c] = np.full((n, width), NO_MODE, dtype=np.int8)
                elif c in ("emergency", "solver_ok"):
                    self.rec[c] = np.zeros((n, width), dtype=bool)
                else:
                    self.rec[c] = np.full((n, width), math.nan)

    _ROW_ARRAYS = ("gap0", "position", "speed", "actuator", "counts", "samples", "k", "ended")
    """The per-live-row arrays (compacted by :meth:`_keep`, appended by :meth:`add`)."""
    _ROW_PARTS = ("lags", "roads", "sensors", "actuation", "_lead_window")
    """The per-live-row world objects (``keep``, ``extend``)."""

    def _rows(
        self, scenarios: Sequence[Scenario], worlds: Sequence[World], probes: np.ndarray
    ) -> dict[str, Any]:
        """The state of new rows for ``scenarios`` in ``worlds``, before their period 0."""
        n, v, dt = len(scenarios), self.config.vehicle, self.dt
        first = [
            s.initial_ego_accel if w.initial_request is None else w.initial_request
            for s, w in zip(scenarios, worlds, strict=True)
        ]
        return {
            "gap0": np.array([s.initial_gap for s in scenarios], dtype=float),
            "position": np.zeros(n),
            "speed": np.array([s.initial_ego_speed for s in scenarios], dtype=float),
            "actuator": np.array([s.initial_ego_accel for s in scenarios], dtype=float),
            "counts": np.zeros((n, len(Count)), dtype=np.int64),
            "samples": np.zeros(n, dtype=np.int64),
            "k": np.zeros(n, dtype=np.int64),
            "ended": np.zeros(n, dtype=bool),
            "lags": BatchLags(worlds, v.actuator_lag),
            "roads": BatchRoads([w.road for w in worlds], dt, v.max_brake),
            "sensors": BatchSensors([w.sensor for w in worlds], dt),
            "actuation": BatchActuation(worlds, dt, np.array(first, dtype=float)),
            "lead_window": Window(n, (3,), LEAD_CHUNK),
            "acc": _Running.start(n, probes),
        }

    # ------------------------------------------------------------------ the loop

    def run(self) -> BatchResult:
        """Every live run to its end (class docstring); the result."""
        while self.live.size:
            gap, lead = self.observe()
            keep = ~self.ended
            self.drop()
            if not self.live.size:
                break
            gap, lead = gap[keep], lead[keep]
            cmd = self.command(self.measure(gap, lead), lead[:, 2])
            self.advance(cmd, lead)
            self.drop()
            self.k += 1
        return self.result()

    def observe(self, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Record the state of the live ``rows`` (default all) at the start of their period
        k, finish those whose run is over (gap <= 0: a collision; k the last sample); the
        true gap [m] and the lead (position [m], speed [m/s], acceleration [m/s^2]) of
        every live row at its k (live x 3)."""
        lead = self._lead()
        gap = self.gap0 + lead[:, 0] - self.position
        t = self.k * self.dt  # the floats k * dt of simulate
        idx = np.arange(self.live.size) if rows is None else rows
        self._sample(idx, t[idx], gap[idx], lead[idx, 1])
        done = (gap[idx] <= 0.0) | (self.k[idx] == self.steps[self.live[idx]])
        if done.any():
            over = idx[done]
            self._finish(over, gap[over] <= 0.0, t[over])
        return gap, lead

    def measure(self, gap: np.ndarray, lead: np.ndarray) -> Measured:
        """What the controller of every live row observes in its period k: the true
        ``gap`` [m], the ego's state and the lead's speed (``lead[:, 1]``) through the
        sensors (:class:`safeacc.sim.batch.world.BatchSensors`)."""
        true_accel = batch_plant.measured_accel(self.speed, self.actuator)
        seen = self.sensors.measure(
            self.k, {"gap": gap, "ego_speed": self.speed, "ego_accel": true_accel,
                     "lead_speed": lead[:, 1]},
        )  # fmt: skip
        return Measured(seen["gap"], seen["ego_speed"], seen["ego_accel"], seen["lead_speed"])

    def command(self, m: Measured, lead_accel: np.ndarray) -> dict[str, np.ndarray]:
        """The controller's command for every live row (measurements ``m``, the lead's
        acceleration [m/s^2]), counted and recorded."""
        cmd = self.ctrl.step(m, lead_accel)
        self._commanded(cmd)
        return cmd

    def _lead(self) -> np.ndarray:
        """(live x 3): each live row's lead (position, speed, acceleration) at its k dt,
        sampled :data:`LEAD_CHUNK` periods at a time (:func:`safeacc.sim.batch.leads.lead_rows`)."""
        return self._lead_window.at(self.k, self._lead_chunks)

    def _lead_chunks(self, rows: np.ndarray, ks: np.ndarray) -> np.ndarray:
        """(len(rows) x LEAD_CHUNK x 3): the leads of the live ``rows`` from their periods
        ``ks`` on (:func:`safeacc.sim.batch.leads.lead_rows`); a value that is not finite
        is an error naming the scenario and the instant."""
        # The floats k * dt of simulate: (k + j) is an exact integer before the product.
        times = (ks[:, None] + np.arange(LEAD_CHUNK)[None, :]) * self.dt
        which = self.live[rows]
        chunk = lead_rows([self.scenarios[int(w)] for w in which], times)
        bad = ~np.isfinite(chunk).all(axis=2)
        if bad.any():
            r, j = (int(x[0]) for x in np.nonzero(bad))
            raise ValueError(
                f"scenario {int(which[r])} ({self.scenarios[int(which[r])].name}): "
                f"lead({times[r, j]}) = {tuple(chunk[r, j])} is not finite"
            )
        return chunk

    def advance(self, cmd: dict[str, np.ndarray], lead: np.ndarray) -> None:
        """Every live row through its period k under ``cmd`` (the requests through the
        latency, the lag, the road and the plant), the collision check of
        :mod:`safeacc.sim.simulation`; a contact is sampled and its run finished.  ``lead``:
        the rows' leads at k (:meth:`observe`)."""
        pieces = self.actuation.period_pieces(self.k, cmd["accel_request"])
        start = (self.position.copy(), self.speed.copy(), self.actuator.copy())
        tau, grade = self.lags.period(self.k), self.roads.grade(self.k)
        max_accel = self.config.vehicle.max_accel
        for u, length in pieces:
            applied = batch_plant.limit(u, self.roads.brake, max_accel)
            dp, self.speed, self.actuator = batch_plant.advance(
                self.speed,
                self.actuator,
                applied,
                length,
                self.lags.piece(tau, self.actuator, applied),
                grade,
            )
            self.position = self.position + dp
        # Both cars only move forward: gap(t) >= lead(t_k) - ego(t_{k+1}) within the period.
        unclear = np.flatnonzero(self.gap0 + lead[:, 0] - self.position <= 0.0)
        if unclear.size:
            self._replay(unclear, self.k * self.dt, pieces, start, tau, grade)

    def drop(self) -> None:
        """The finished rows leave the batch."""
        if self.ended.any():
            self._keep(np.flatnonzero(~self.ended))

    def add(
        self,
        slots: np.ndarray,
        scenarios: Sequence[Scenario],
        worlds: Sequence[World],
    ) -> None:
        """New runs of ``scenarios`` in ``worlds`` in the ``slots`` (indices into
        :attr:`scenarios` whose runs have left the batch), at their period 0, with a
        fresh controller memory; the live rows stay in the order of their slots.  The
        controller must be able to add rows (``extend(count)``,
        :meth:`safeacc.sim.batch.controllers.BatchController.extend`); nothing recorded."""
        slots = np.asarray(slots, dtype=np.int64)
        extend = getattr(self.ctrl, "extend", None)
        if extend is None or self.rec is not None:
            raise TypeError("BatchLoop.add needs a controller with extend() and no record")
        if np.isin(slots, self.live).any() or len(scenarios) != slots.size:
            raise ValueError("add: one scenario per slot, in slots that are not running")
        for i, s in zip(slots.tolist(), scenarios, strict=True):
            self.scenarios[i] = s
            self.steps[i] = round(s.duration / self.dt)
        self.out_collided[slots], self.out_time[slots] = False, math.nan
        for name, values in self.out.items():
            values[slots] = math.nan if name in PROBED else 0.0
        self.out_counts[slots], self.out_length[slots] = 0, 0
        rows = self._rows(scenarios, worlds, np.full(slots.size, math.inf))
        self.live = np.concatenate([self.live, slots])
        for name in self._ROW_ARRAYS:
            setattr(self, name, np.concatenate([getattr(self, name), rows[name]]))
        for name in self._ROW_PARTS:
            getattr(self, name).extend(rows[name.lstrip("_")])
        self.acc = self.acc.extend(rows["acc"])
        extend(slots.size)
        self._keep(np.argsort(self.live, kind="stable"))

    def _replay(
        self,
        rows: np.ndarray,
        t: np.ndarray,
        pieces: list[tuple[np.ndarray, np.ndarray]],
        start: tuple[np.ndarray, np.ndarray, np.ndarray],
        tau: np.ndarray,
        grade: np.ndarray,
    ) -> None:
        """The period again for ``rows``, one by one, with the one-by-one collision check
        (the live rows' period start times ``t`` [s], the period's lags ``tau`` [s],
        :meth:`BatchLags.period`, and ``grade`` [m/s^2])."""
        v = self.config.vehicle
        hit, hit_time, hit_gap, hit_lead = [], [], [], []
        for r in rows:
            scenario = self.scenarios[self.live[r]]
            plant = Plant(
                tau=math.nan,  # each piece's, set below
                max_accel=v.max_accel,
                max_brake=float(self.roads.brake[r]),  # the brakes' and the tyres' min
                position=float(start[0][r]),
                speed=float(start[1][r]),
                actuator=float(start[2][r]),
                grade=float(grade[r]),
            )
            offset, t_r = 0.0, float(t[r])
            for u_all, length_all in pieces:
                u, length = float(u_all[r]), float(length_all[r])
                if length <= 0.0:
                    continue
                plant.tau = self.lags.piece_of(
                    int(r), float(tau[r]), plant.actuator, plant.limit(u)
                )
                contact = _first_contact(plant, scenario, t_r + offset, u, length)
                if contact is not None:
                    s, gap_c, speed_c, act_c = contact
                    plant.position = plant.preview(u, s)[0]
                    plant.speed, plant.actuator = speed_c, act_c
                    when = t_r + offset + s
                    hit.append(r)
                    hit_time.append(when)
                    hit_gap.append(gap_c)
                    hit_lead.append(scenario.lead(when)[1])
                    break
                plant.step(u, length)
                offset += length
            self.position[r], self.speed[r], self.actuator[r] = (
                plant.position,
                plant.speed,
                plant.actuator,
            )
        if hit:
            idx = np.asarray(hit, dtype=np.int64)
            times = np.asarray(hit_time)
            self._sample(idx, times, np.asarray(hit_gap), np.asarray(hit_lead))
            self._finish(idx, np.ones(idx.size, dtype=bool), times)

    # ------------------------------------------------------------------ bookkeeping

    def _sample(
        self, rows: np.ndarray, t: float | np.ndarray, gap: np.ndarray, lead_speed: np.ndarray
    ) -> None:
        """Record the state sample (time ``t``, true gap and lead speed) of ``rows``."""
        acc = self.acc
        speed = self.speed[rows]
        accel = batch_plant.measured_accel(speed, self.actuator[rows])
        t = np.broadcast_to(np.asarray(t, dtype=float), rows.shape)
        inv = np.divide(1.0, gap, out=np.zeros_like(gap), where=gap > 0.0)
        first = self.samples[rows] == 0
        h = np.where(first, 0.0, t - acc.prev_t[rows])
        prev_gap = acc.prev_gap[rows]
        prev_inv = np.divide(1.0, prev_gap, out=np.zeros_like(gap), where=prev_gap > 0.0)
        prev_accel = acc.prev_accel[rows]
        for total, now, prev in (
            (acc.speed, speed, acc.prev_speed[rows]),
            (acc.gap, gap, prev_gap),
            (acc.inv_gap, inv, prev_inv),
            (acc.lead, lead_speed, acc.prev_lead[rows]),
            (acc.accel, accel, prev_accel),
            (acc.accel2, accel * accel, prev_accel**2),
        ):
            total[rows] += 0.5 * h * (now + prev)
        acc.prev_t[rows] = t
        acc.prev_gap[rows] = gap
        acc.prev_speed[rows] = speed
        acc.prev_accel[rows] = accel
        acc.prev_lead[rows] = lead_speed
        acc.min_gap[rows] = np.minimum(acc.min_gap[rows], gap)
        closing = speed - lead_speed
        ttc = np.divide(gap, closing, out=np.full_like(gap, math.inf), where=closing > 0.0)
        acc.min_ttc[rows] = np.minimum(acc.min_ttc[rows], ttc)
        probed = t >= acc.probe_at[rows]
        if probed.any():  # the first such sample: the probe is then cleared
            at = self.live[rows[probed]]
            for name, value in zip(PROBED, (gap, speed, accel), strict=True):
                self.out[name][at] = value[probed]
            acc.probe_at[rows[probed]] = math.inf
        if self.rec is not None:
            at = (self.live[rows], self.samples[rows])
            for name, value in (("t", t), ("gap", gap), ("ego_speed", speed),
                                ("ego_accel", accel), ("lead_speed", lead_speed)):  # fmt: skip
                self.rec[name][at] = value
        self.samples[rows] += 1

    def _commanded(self, cmd: dict[str, np.ndarray]) -> None:
        mode = cmd["mode"]
        counts = self.counts
        for c in range(len(MODES)):
            counts[:, c] += mode == c
        counts[:, Count.EMERGENCY] += cmd["emergency"]
        counts[:, Count.EMERGENCY_MOVING] += cmd["emergency"] & (self.speed > 0.0)
        counts[:, Count.SOLVER_FAILURES] += ~cmd["solver_ok"]
        over = self.speed - cmd["v_max"]
        finite = np.isfinite(cmd["v_max"])
        self.acc.over = np.where(finite, np.maximum(self.acc.over, over), self.acc.over)
        if self.rec is not None:
            at = (self.live, self.k)
            for name in self.columns[5:]:
                self.rec[name][at] = cmd[name]

    def _finish(self, rows: np.ndarray, collided: np.ndarray, t: float | np.ndarray) -> None:
        """Write the results of ``rows`` (live indices) and mark them :attr:`ended`."""
        i = self.live[rows]
        acc = self.acc
        duration = acc.prev_t[rows]  # the first sample is at t = 0
        self.out_collided[i] = collided
        self.out_time[i] = np.where(collided, np.broadcast_to(t, rows.shape), math.nan)
        positive = duration > 0.0
        safe_d = np.where(positive, duration, 1.0)
        o = self.out
        o["duration"][i] = duration
        o["min_gap"][i] = acc.min_gap[rows]
        o["final_gap"][i] = acc.prev_gap[rows]
        o["final_ego_speed"][i] = acc.prev_speed[rows]
        o["final_lead_speed"][i] = acc.prev_lead[rows]
        o["min_ttc"][i] = acc.min_ttc[rows]
        o["mean_speed"][i] = np.where(positive, acc.speed[rows] / safe_d, acc.prev_speed[rows])
        o["mean_gap"][i] = np.where(positive, acc.gap[rows] / safe_d, acc.prev_gap[rows])
        lead = acc.lead[rows]
        o["performance"][i] = np.where(
            lead > 0.0, acc.speed[rows] / np.where(lead > 0.0, lead, 1.0), math.nan
        )
        o["occupancy"][i] = np.where(
            positive & ~collided & (acc.min_gap[rows] > 0.0),
            acc.inv_gap[rows] / safe_d,
            math.nan,
        )
        a1, a2 = acc.accel[rows], acc.accel2[rows]
        o["accel_variance"][i] = np.where(
            positive, np.maximum(a2 - a1 * a1 / safe_d, 0.0) / safe_d, 0.0
        )
        over = acc.over[rows]
        o["max_speed_over_vmax"][i] = np.where(np.isfinite(over), over, math.nan)
        counts = self.counts[rows]
        self.out_counts[i] = counts
        periods = counts[:, _MODE_COLUMNS].sum(axis=1)
        moving = counts[:, Count.EMERGENCY_MOVING]
        o["emergency_share"][i] = np.where(periods > 0, moving / np.maximum(periods, 1), 0.0)
        self.out_length[i] = self.samples[rows]
        self.ended[rows] = True

    def _keep(self, rows: np.ndarray) -> None:
        self.live = self.live[rows]
        for name in self._ROW_ARRAYS:
            setattr(self, name, getattr(self, name)[rows])
        for name in self._ROW_PARTS:
            getattr(self, name).keep(rows)
        self.ctrl.keep(rows)
        self.acc = self.acc.keep(rows)

    def result(self) -> BatchResult:
        counts = self.out_counts
        periods = counts[:, _MODE_COLUMNS].sum(axis=1)
        share = counts[:, _MODE_COLUMNS] / np.maximum(periods, 1)[:, None]
        o = self.out
        return BatchResult(
            controller=self.controller,
            collided=self.out_collided,
            collision_time=self.out_time,
            min_gap=o["min_gap"],
            final_gap=o["final_gap"],
            final_ego_speed=o["final_ego_speed"],
            final_lead_speed=o["final_lead_speed"],
            min_ttc=o["min_ttc"],
            mean_speed=o["mean_speed"],
            mean_gap=o["mean_gap"],
            performance=o["performance"],
            occupancy=o["occupancy"],
            accel_variance=o["accel_variance"],
            max_speed_over_vmax=o["max_speed_over_vmax"],
            periods=periods,
            emergency_periods=counts[:, Count.EMERGENCY],
            emergency_share=o["emergency_share"],
            mode_share=share,
            solver_failures=counts[:, Count.SOLVER_FAILURES],
            duration=o["duration"],
            probe_gap=o["probe_gap"],
            probe_ego_speed=o["probe_ego_speed"],
            probe_ego_accel=o["probe_ego_accel"],
            qp=self.ctrl.qp,
            record=self.rec,
            length=self.out_length if self.rec is not None else None,
        )
