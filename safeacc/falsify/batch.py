"""The batched backend of ``safeacc falsify``, and a campaign's records as columns.

With ``backend="batch"`` (the default) the controllers the batched simulator runs
(:data:`BATCHABLE`: mpc, safe, hybrid, learned, learned-hybrid, and the ACC with each
scenario's scripted driver, :class:`safeacc.acc.batch.BatchACC`) are simulated by
:func:`safeacc.sim.batch.simulation.simulate_batch`; the baselines (cth, idm, rss,
simplex-*) stay on the one-by-one :func:`safeacc.simulate`.

Random mode (:func:`random_parts`): scenario indices [a, b) of a campaign make one executor
item (:class:`Chunk`, ``chunk`` scenarios).  The worker rebuilds the specs from (seed,
index) (:func:`safeacc.falsify.families.sample`), simulates them for every batched controller,
each scenario in its world (:func:`safeacc.falsify.worlds.world`: the declared one it
drew, or the model's), and returns :class:`Records`, columns of a few numbers per
scenario, never a trace: a campaign's memory is about 60 bytes per scenario and
controller, plus one chunk's batch in each worker.  The chunk boundaries depend on
``chunk`` alone, never on the executor or the number of workers, so neither do the
records (a scenario's numbers may change in the last bit with the other scenarios of its
batch, docs/batch.md).  The search (CMA-ES) stays one by one: its populations are 10-12
scenarios, for which a batch costs about 3x the one-by-one CPU time (measured in
docs/falsify_batch.md).

A record has the keys and meaning of :func:`safeacc.falsify.campaign.run_job`'s: ``impact_speed``
is the ego speed minus the lead speed at the contact sample, ``outside_invariant`` is
judged on the state at the cut-in sample (``simulate_batch(probe_time=...)``) by the same
rule (:func:`outside_invariant`).  Batched and one-by-one runs agree as docs/batch.md
says (the same collisions, min gaps within 1 cm); the worst cases of a batched campaign
are replayed one by one when they are written (:mod:`safeacc.falsify.report`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, overload

import numpy as np

from safeacc.acc.batch import BatchACC
from safeacc.core import hybrid
from safeacc.core.config import Config
from safeacc.falsify import drivers
from safeacc.falsify.families import Context, ScenarioSpec, lead_brakes_beyond, sample
from safeacc.falsify.worlds import world
from safeacc.sim.batch.controllers import CONTROLLERS, Batched
from safeacc.sim.batch.simulation import simulate_batch
from safeacc.sim.executors import Executor
from safeacc.sim.scenarios import Scenario
from safeacc.sim.world import World

BACKENDS = ("batch", "single")
BATCHABLE = (*CONTROLLERS, drivers.CONTROLLER)
"""The controllers the batched backend runs: the batched simulator's and the ACC."""
BATCH_CHUNK = 5000
"""Scenarios per executor item in a batched random campaign: a batch of 5,000 runs at
about 94 % of the largest per-CPU throughput measured (docs/batch.md) in ~130 MiB."""

RECORD_KEYS = (
    "controller", "family", "seed", "index", "collided", "collision_time",
    "impact_speed", "min_gap", "min_ttc", "outside_invariant", "duration",
)  # fmt: skip
"""The keys of a record, in the order of :func:`safeacc.falsify.campaign.run_job`."""
_COLUMNS = ("collided", "collision_time", "impact_speed", "min_gap", "min_ttc",
            "outside_invariant", "duration")  # fmt: skip


def backends(controllers: Sequence[str], backend: str) -> dict[str, str]:
    """Each controller's backend: "batch" for the batchable ones under ``backend`` "batch",
    "single" otherwise; ``ValueError`` for an unknown ``backend``."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    return {c: "batch" if backend == "batch" and c in BATCHABLE else "single" for c in controllers}


@dataclass(eq=False)
class Records(Sequence[dict[str, Any]]):
    """One controller's records as columns, in scenario order; item i is record i (a dict
    with :data:`RECORD_KEYS`, as :func:`safeacc.falsify.campaign.run_job` returns it)."""

    controller: str
    families: tuple[str, ...]
    """The names the ``family`` codes index."""
    family: np.ndarray
    seed: np.ndarray
    indices: np.ndarray
    """Each record's ``index`` (``index`` itself is :class:`Sequence`'s method)."""
    collided: np.ndarray
    collision_time: np.ndarray
    """[s]; nan without a collision."""
    impact_speed: np.ndarray
    """[m/s]: ego speed - lead speed at contact; 0 without a collision."""
    min_gap: np.ndarray
    """[m]."""
    min_ttc: np.ndarray
    """[s]; inf if the ego never closes in."""
    outside_invariant: np.ndarray
    duration: np.ndarray
    """[s] simulated."""

    def __len__(self) -> int:
        return int(self.min_gap.size)

    @overload
    def __getitem__(self, i: int) -> dict[str, Any]: ...

    @overload
    def __getitem__(self, i: slice) -> list[dict[str, Any]]: ...

    def __getitem__(self, i: int | slice) -> dict[str, Any] | list[dict[str, Any]]:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        collided = bool(self.collided[i])
        return {
            "controller": self.controller,
            "family": self.families[int(self.family[i])],
            "seed": int(self.seed[i]),
            "index": int(self.indices[i]),
            "collided": collided,
            "collision_time": float(self.collision_time[i]) if collided else None,
            "impact_speed": float(self.impact_speed[i]),
            "min_gap": float(self.min_gap[i]),
            "min_ttc": float(self.min_ttc[i]),
            "outside_invariant": bool(self.outside_invariant[i]),
            "duration": float(self.duration[i]),
        }

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return (self[i] for i in range(len(self)))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Records):
            return NotImplemented
        return (self.controller, self.families) == (other.controller, other.families) and all(
            np.array_equal(getattr(self, f), getattr(other, f), equal_nan=True)
            for f in ("family", "seed", "indices", *_COLUMNS)
        )

    __hash__ = None  # type: ignore[assignment]  # mutable arrays: not hashable

    @staticmethod
    def from_rows(
        controller: str, rows: Sequence[Mapping[str, Any]], families: Sequence[str]
    ) -> Records:
        """The columns of records as dicts (:func:`safeacc.falsify.campaign.run_job`'s)."""
        names = tuple(families)
        return Records(
            controller=controller,
            families=names,
            family=np.array([names.index(r["family"]) for r in rows], dtype=np.int16),
            seed=np.array([r["seed"] for r in rows], dtype=np.int64),
            indices=np.array([r["index"] for r in rows], dtype=np.int64),
            collided=np.array([r["collided"] for r in rows], dtype=bool),
            collision_time=np.array(
                [math.nan if r["collision_time"] is None else r["collision_time"] for r in rows],
                dtype=float,
            ),
            **{
                c: np.array([r[c] for r in rows], dtype=float)
                for c in ("impact_speed", "min_gap", "min_ttc", "duration")
            },
            outside_invariant=np.array([r["outside_invariant"] for r in rows], dtype=bool),
        )

    @staticmethod
    def concat(parts: Sequence[Records]) -> Records:
        """Consecutive parts (same controller and family names) as one."""
        if not parts:
            raise ValueError("no records to concatenate")
        first = parts[0]
        return Records(
            controller=first.controller,
            families=first.families,
            **{
                f.name: np.concatenate([getattr(p, f.name) for p in parts])
                for f in fields(Records)
                if f.name not in ("controller", "families")
            },
        )


def save_records(path: Path, records: Mapping[str, Records], compress: bool = True) -> None:
    """``records`` (controller -> columns) as one ``.npz`` file: per controller and column
    an array ``CONTROLLER/COLUMN``, and ``controllers``, ``families`` (no pickles).
    Written to a temporary name and renamed, so ``path`` is whole or absent."""
    arrays: dict[str, np.ndarray] = {"controllers": np.array(list(records), dtype=str)}
    for c, rec in records.items():
        arrays[f"{c}/families"] = np.array(rec.families, dtype=str)
        for name in _ARRAYS:
            arrays[f"{c}/{name}"] = getattr(rec, name)
    tmp = path.with_name(path.name + ".tmp")
    save: Callable[..., None] = np.savez_compressed if compress else np.savez
    with tmp.open("wb") as fh:
        save(fh, **arrays)
    tmp.replace(path)


def load_records(path: Path) -> dict[str, Records]:
    """The records :func:`save_records` wrote."""
    with np.load(path, allow_pickle=False) as z:
        return {
            str(c): Records(
                controller=str(c),
                families=tuple(str(f) for f in z[f"{c}/families"]),
                **{name: z[f"{c}/{name}"] for name in _ARRAYS},
            )
            for c in z["controllers"]
        }


_ARRAYS = ("family", "seed", "indices", *_COLUMNS)
"""The array fields of :class:`Records`."""


@dataclass(frozen=True)
class SampledSpecs(Sequence[ScenarioSpec]):
    """The specs of a random campaign, rebuilt on demand from (seed, index): item i is
    ``families.sample(seed, i, ctx, families)`` (so a million of them cost no memory)."""

    seed: int
    n: int
    ctx: Context
    families: tuple[str, ...]

    def __len__(self) -> int:
        return self.n

    @overload
    def __getitem__(self, i: int) -> ScenarioSpec: ...

    @overload
    def __getitem__(self, i: slice) -> list[ScenarioSpec]: ...

    def __getitem__(self, i: int | slice) -> ScenarioSpec | list[ScenarioSpec]:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(self.n))]
        if not -self.n <= i < self.n:
            raise IndexError(f"scenario {i} of a campaign of {self.n}")
        return sample(self.seed, i % self.n, self.ctx, self.families)


def outside_invariant(
    config: Config,
    gap: np.ndarray,
    speed: np.ndarray,
    accel: np.ndarray,
    lead: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`safeacc.falsify.campaign.outside_invariant` on the states at the cut-in samples: the
    gap [m] is not positive or the ego speed [m/s] is at or above v_max(gap, speed,
    acceleration [m/s^2], the lead speed [m/s] there, 0 when not given); False where the
    run ended before (nan gap)."""
    params = hybrid.DecisionParams.from_config(config)
    out = gap <= 0.0
    for i in np.flatnonzero(gap > 0.0):  # a sixth of the scenarios at most: the cut-ins
        g, v = float(gap[i]), float(speed[i])
        lead_i = 0.0 if lead is None else float(lead[i])
        out[i] = v >= hybrid.measured_vmax(params, g, v, float(accel[i]), lead_i)
    return out


def cut_lead_speeds(
    specs: Sequence[ScenarioSpec], scenarios: Sequence[Scenario], config: Config
) -> np.ndarray | None:
    """The new car's speed [m/s] at each cut-in (0 for the other families), which the
    invariant's room counts when ``uncertainty.lead_brake_max`` bounds the car ahead's
    braking; None without a bound (nothing to compute: the room is the gap)."""
    if config.uncertainty.lead_brake_max <= 0.0:
        return None
    return np.array(
        [
            sc.lead(float(s.params["cut_time"]))[1] if s.family == "cut_in" else 0.0
            for s, sc in zip(specs, scenarios, strict=True)
        ]
    )


def beyond(
    specs: Sequence[ScenarioSpec], scenarios: Sequence[Scenario], config: Config
) -> np.ndarray:
    """Per spec, whether its car ahead brakes harder than a declared
    ``uncertainty.lead_brake_max`` (:func:`safeacc.falsify.families.lead_brakes_beyond`);
    all False without a bound (the defaults: nothing computed)."""
    bound, period = config.uncertainty.lead_brake_max, config.control.period
    if bound <= 0.0:
        return np.zeros(len(specs), dtype=bool)
    return np.array(
        [lead_brakes_beyond(s, bound, period, sc) for s, sc in zip(specs, scenarios, strict=True)],
        dtype=bool,
    )


def simulate_specs(
    controller: str,
    specs: Sequence[ScenarioSpec],
    config: Config,
    families: Sequence[str],
) -> Records:
    """``controller`` on every spec in one batch (in this process), each in its world
    (:func:`safeacc.falsify.worlds.world`: the declared one it drew, or the model's): the
    records."""
    scenarios = [s.scenario() for s in specs]
    worlds = [world(s, config) or World() for s in specs]
    probe = [float(s.params["cut_time"]) if s.family == "cut_in" else math.inf for s in specs]
    ctrl: str | Batched = controller
    if controller == drivers.CONTROLLER:  # each scenario's own scripted driver
        scripts = [
            drivers.driver(s.seed, s.index, sc.duration)
            for s, sc in zip(specs, scenarios, strict=True)
        ]
        ctrl = BatchACC(config, scripts)
    r = simulate_batch(ctrl, scenarios, config, worlds, probe_time=probe)
    names = tuple(families)
    return Records(
        controller=controller,
        families=names,
        family=np.array([names.index(s.family) for s in specs], dtype=np.int16),
        seed=np.array([s.seed for s in specs], dtype=np.int64),
        indices=np.array([s.index for s in specs], dtype=np.int64),
        collided=r.collided,
        collision_time=r.collision_time,
        impact_speed=np.where(r.collided, r.final_ego_speed - r.final_lead_speed, 0.0),
        min_gap=r.min_gap,
        min_ttc=r.min_ttc,
        outside_invariant=outside_invariant(
            config,
            r.probe_gap,
            r.probe_ego_speed,
            r.probe_ego_accel,
            cut_lead_speeds(specs, scenarios, config),
        )
        | beyond(specs, scenarios, config),
        duration=r.duration,
    )


@dataclass(frozen=True)
class Chunk:
    """One executor item of a batched random campaign: scenarios [start, stop)."""

    controllers: tuple[str, ...]
    ctx: Context
    seed: int
    families: tuple[str, ...]
    start: int
    stop: int


MIN_SPLIT = 8
"""A campaign of at least ``MIN_SPLIT * MIN_BATCH`` scenarios is cut into at least this
many batches, so that up to this many workers all have one."""
MIN_BATCH = 250
"""Scenarios a batch is not cut below (a smaller campaign is one batch)."""


def batch_size(n: int, chunk: int) -> int:
    """Scenarios per batch of an n-scenario campaign: ``chunk``, but no more than an
    eighth of the campaign (``MIN_SPLIT``) and no less than ``MIN_BATCH``.  It depends on
    n alone, not on the workers, so the records are the same on any executor."""
    return min(chunk, max(MIN_BATCH, -(-n // MIN_SPLIT)))


def run_chunk(chunk: Chunk) -> list[Records]:
    """A chunk's records, one :class:`Records` per controller (what a worker runs)."""
    specs = [
        sample(chunk.seed, i, chunk.ctx, chunk.families) for i in range(chunk.start, chunk.stop)
    ]
    return [simulate_specs(c, specs, chunk.ctx.config, chunk.families) for c in chunk.controllers]


# A campaign's first six inputs, as campaign.random_campaign (which calls this) takes
# them: a parameter list, nothing to share.
def random_parts(
    controllers: Sequence[str],
    n: int,
    seed: int,
    ctx: Context,
    executor: Executor,
    families: Sequence[str],
    chunk: int = BATCH_CHUNK,
    start: int = 0,
) -> Iterator[tuple[int, list[Records]]]:
    """Scenarios ``start``..n-1 of ``seed`` for every (batchable) controller, ``chunk`` at
    a time: (first index, one :class:`Records` per controller) per chunk, in order, each
    as soon as it is done (a checkpoint keeps them, :mod:`safeacc.falsify.checkpoint`).
    ``start`` is a chunk boundary, so a resumed campaign's chunks are the same."""
    bad = [c for c in controllers if c not in BATCHABLE]
    if bad:
        raise ValueError(
            f"the batched simulator runs {', '.join(BATCHABLE)} only, not {', '.join(bad)}"
        )
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"the batch size must be a positive integer, got {chunk!r}")
    chunk = batch_size(n, chunk)  # idempotent: a campaign passes the size it checkpoints by
    if start % chunk:
        raise ValueError(f"start {start} is not a multiple of the batch size {chunk}")
    items = [
        Chunk(tuple(controllers), ctx, seed, tuple(families), a, min(a + chunk, n))
        for a in range(start, n, chunk)
    ]
    # an item is seconds of work: one at a time to a worker
    results = executor.map(run_chunk, items, chunk=1)
    for item, result in zip(items, results, strict=True):
        yield item.start, result
