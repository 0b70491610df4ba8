"""Falsification campaigns: many lead behaviours against one or more controllers.

Two modes, both over the families of :mod:`safeacc.falsify.families`:

* **random** (:func:`random_campaign`): scenario i of a campaign is
  ``families.sample(seed, i, ...)``, the same scenario for every controller (paired
  comparison) and the same whatever the executor and the number of workers.  With
  ``backend="batch"`` (the default) mpc, safe and hybrid run on the batched simulator,
  chunk by chunk, with bounded memory (:mod:`safeacc.falsify.batch`); the baselines and
  ``backend="single"`` run one ``simulate`` per scenario.
* **search** (:func:`search_campaign`): per controller and family, CMA-ES (the ``cma``
  package, Hansen's maintained implementation) minimises the objective over the
  family's unit cube, with restarts from fresh random points until the budget is
  spent.  Each generation's population is one ordered ``executor.map``, so the search
  is as deterministic as the random mode.

Why CMA-ES: the objective (the smallest gap of a closed-loop run) is a black box,
non-smooth (contact, saturations, the event switch and the drive-cycle choice are
discontinuous) and non-separable, in 9-19 dimensions; CMA-ES uses only the ranking
of the candidates (invariant to any monotone rescaling of the objective) and adapts a
full covariance, so it follows the narrow, tilted valleys these parameters make.  The
cross-entropy method fits the same kind of Gaussian without evolution paths or step-size
control, and is known to collapse prematurely; Bayesian optimisation is built for a few
dozen expensive evaluations on smooth functions (a Gaussian-process surrogate, cubic in
the number of evaluations), while ours are cheap (about 0.1 s) and count in thousands, and
a population-based method fills every worker each generation where BO proposes one
point at a time.

The objective of a run (lower is worse for the controller): with ``min_gap``, the
smallest gap [m]; with ``min_ttc``, the smallest time-to-collision [s] (capped at
``TTC_CAP``); a collision scores -(closing speed at contact) [m/s] (<= 0), so harder
impacts rank first; a run whose scenario put the ego outside the Hybrid's invariant
(a cut-in closer than its v_max allows) scores ``OUTSIDE_PENALTY``, so the search looks
for failures inside the invariant, where safety is claimed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from safeacc.acc.controller import ACCController
from safeacc.core import hybrid
from safeacc.core.config import Config
from safeacc.falsify import batch as falsify_batch
from safeacc.falsify import drivers
from safeacc.falsify.batch import BATCH_CHUNK, Records, SampledSpecs
from safeacc.falsify.checkpoint import Checkpoint, campaign_key
from safeacc.falsify.families import (
    Context,
    ScenarioSpec,
    decode,
    lead_brakes_beyond,
    parameters,
    sample,
)
from safeacc.falsify.worlds import world
from safeacc.sim.executors import Executor
from safeacc.sim.scenarios import Scenario
from safeacc.sim.simulation import CONTROLLERS as SIMULATED
from safeacc.sim.simulation import Trace, simulate

OBJECTIVES = ("min_gap", "min_ttc")
TTC_CAP = 1000.0
"""[s]: time-to-collision of a run that never closes in."""
CONTROLLERS = (*SIMULATED, drivers.CONTROLLER)
"""The controllers a campaign falsifies: the simulator's and the ACC with a driver."""
OUTSIDE_PENALTY = 1.0e4
"""Search objective of a run that started a cut-in outside the invariant."""
SIGMA0 = 0.3
"""Initial CMA-ES step size in the unit cube."""


@dataclass(frozen=True)
class Job:
    """One simulation: a controller by name, the configuration, the scenario spec."""

    controller: str
    config: Config
    spec: ScenarioSpec


def outside_invariant(trace: Trace, spec: ScenarioSpec, scenario: Scenario | None = None) -> bool:
    """True when a cut-in left the ego at or above v_max (or behind the new car), or the
    car ahead brakes harder than a declared ``uncertainty.lead_brake_max``
    (:func:`safeacc.falsify.families.lead_brakes_beyond`: outside the declared class).

    The start state is inside the invariant by construction (:mod:`safeacc.falsify.families`);
    only a cut-in can move the ego outside, at the cut-in sample.  ``scenario``: the
    spec's, when the caller has built it already.
    """
    config = trace.config
    bound, period = config.uncertainty.lead_brake_max, config.control.period
    if lead_brakes_beyond(spec, bound, period, scenario):
        return True
    if spec.family != "cut_in":
        return False
    cut = float(spec.params["cut_time"])
    rows = np.flatnonzero(trace.t >= cut - 1e-9)
    if rows.size == 0:
        return False  # the run ended (a collision) before the cut-in
    k = int(rows[0])
    gap = float(trace.gap[k])
    if gap <= 0.0:
        return True
    speed, lead = float(trace.ego_speed[k]), float(trace.lead_speed[k])
    params = hybrid.DecisionParams.from_config(trace.config)
    return speed >= hybrid.measured_vmax(params, gap, speed, float(trace.ego_accel[k]), lead)


def run_job(job: Job) -> dict[str, Any]:
    """Simulate one job; its record (small, JSON-able, deterministic).  The ACC
    (:data:`safeacc.falsify.drivers.CONTROLLER`) drives with the scenario's own scripted
    driver."""
    scenario = job.spec.scenario()
    ctrl: str | ACCController = job.controller
    if job.controller == drivers.CONTROLLER:
        script = drivers.driver(job.spec.seed, job.spec.index, scenario.duration)
        ctrl = ACCController(job.config, script)
    trace = simulate(ctrl, scenario, job.config, world(job.spec, job.config))
    m = trace.metrics()
    impact = float(trace.ego_speed[-1] - trace.lead_speed[-1]) if trace.collided else 0.0
    return {
        "controller": job.controller,
        "family": job.spec.family,
        "seed": job.spec.seed,
        "index": job.spec.index,
        "collided": bool(trace.collided),
        "collision_time": trace.collision_time,
        "impact_speed": impact,
        "min_gap": float(m["min_gap"]),
        "min_ttc": float(m["min_ttc"]),
        "outside_invariant": outside_invariant(trace, job.spec, scenario),
        "duration": float(m["duration"]),
    }


def score(record: dict[str, Any], objective: str) -> float:
    """The search objective of a record (see the module docstring); lower is worse."""
    if record["outside_invariant"]:
        return OUTSIDE_PENALTY
    if record["collided"]:
        return -float(record["impact_speed"])
    if objective == "min_gap":
        return float(record["min_gap"])
    return min(float(record["min_ttc"]), TTC_CAP)


@dataclass
class Campaign:
    """A campaign's specs and records, in job order, and how it was made."""

    mode: str
    seed: int
    families: tuple[str, ...]
    controllers: tuple[str, ...]
    specs: dict[str, Sequence[ScenarioSpec]] = field(default_factory=dict)
    """Per controller, the spec of each record (shared in random mode; a batched random
    campaign's are :class:`~safeacc.falsify.batch.SampledSpecs`, rebuilt on demand)."""
    records: dict[str, Sequence[dict[str, Any]]] = field(default_factory=dict)
    """Per controller, one record per scenario, in the order of ``specs`` (a list, or
    :class:`~safeacc.falsify.batch.Records` columns from the batched simulator)."""
    objective: str | None = None
    backends: dict[str, str] = field(default_factory=dict)
    """Per controller, "batch" or "single" (:func:`safeacc.falsify.batch.backends`)."""
    resumed: int = 0
    """Runs read from a checkpoint instead of run (:func:`random_campaign` with resume)."""


def _check(controllers: Sequence[str], n: int, families: Sequence[str]) -> None:
    if not controllers:
        raise ValueError("no controller given")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"the number of scenarios must be a positive integer, got {n!r}")
    if not families:
        raise ValueError("no scenario family given")


def _bar(total: int, desc: str, progress: bool) -> tqdm[Any]:
    return tqdm(
        total=total, desc=desc, unit="run", smoothing=0.05, disable=None if progress else True
    )  # None: quiet when not a terminal


SINGLE_CHUNK = 1000
"""Scenarios per checkpointed chunk of the one-by-one controllers (about 100 s of work)."""


def random_campaign(
    controllers: Sequence[str],
    n: int,
    seed: int,
    ctx: Context,
    executor: Executor,
    families: Sequence[str],
    progress: bool = True,
    backend: str = "batch",
    chunk: int = BATCH_CHUNK,
    checkpoint: Path | None = None,
    resume: bool = False,
) -> Campaign:
    """``n`` random scenarios (indices 0..n-1 of ``seed``) for every controller.

    ``backend`` "batch": mpc, safe and hybrid on the batched simulator (each scenario in
    its world: the model's, or the declared one it draws, ``ctx.world``), ``chunk``
    scenarios per executor item (:func:`safeacc.falsify.batch.random_parts`), the others
    one by one, :data:`SINGLE_CHUNK` at a time; "single": every controller one by one.
    With ``checkpoint`` (a folder) every finished chunk is kept there; with ``resume``
    too, the chunks already there are read instead of run
    (:mod:`safeacc.falsify.checkpoint`): the campaign is the uninterrupted one.
    """
    _check(controllers, n, families)
    chosen = falsify_batch.backends(controllers, backend)
    batched = [c for c in controllers if chosen[c] == "batch"]
    single = [c for c in controllers if chosen[c] == "single"]
    camp = Campaign("random", seed, tuple(families), tuple(controllers), backends=chosen)
    chunk = falsify_batch.batch_size(n, chunk)  # the batches, and so the checkpoint's chunks
    keep = None
    if checkpoint is not None:
        key = campaign_key(controllers, n, seed, ctx, families, backend, chunk)
        keep = Checkpoint(checkpoint, key, resume)
    found: dict[str, Sequence[dict[str, Any]]] = {}
    with _bar(n * len(controllers), "falsify", progress) as bar:
        if batched:
            parts = keep.done("batch", chunk) if keep else {}
            camp.resumed += sum(len(p[batched[0]]) for p in parts.values()) * len(batched)
            bar.update(camp.resumed)
            start = len(parts) * chunk
            for a, result in falsify_batch.random_parts(
                batched, n, seed, ctx, executor, families, chunk, start
            ):
                parts[a] = dict(zip(batched, result, strict=True))
                if keep:
                    keep.save("batch", a, parts[a])
                bar.update(len(result[0]) * len(batched))
            found |= {c: Records.concat([parts[a][c] for a in sorted(parts)]) for c in batched}
        if single:
            parts = keep.done("single", SINGLE_CHUNK) if keep else {}
            kept = sum(len(p[single[0]]) for p in parts.values()) * len(single)
            camp.resumed += kept
            bar.update(kept)
            for a in range(len(parts) * SINGLE_CHUNK, n, SINGLE_CHUNK):
                size = min(SINGLE_CHUNK, n - a)
                specs = [sample(seed, i, ctx, families) for i in range(a, a + size)]
                jobs = [Job(c, ctx.config, s) for c in single for s in specs]
                out = []
                for rec in executor.map(run_job, jobs):
                    out.append(rec)
                    bar.update()
                parts[a] = {
                    c: Records.from_rows(c, out[k * size : (k + 1) * size], families)
                    for k, c in enumerate(single)
                }
                if keep:
                    keep.save("single", a, parts[a])
            found |= {c: Records.concat([parts[a][c] for a in sorted(parts)]) for c in single}
    sampled = SampledSpecs(seed, n, ctx, tuple(families))
    camp.specs = {c: sampled for c in controllers}
    camp.records = {c: found[c] for c in controllers}
    return camp


def _cma_seed(seed: int, *keys: int) -> int:
    """A positive 31-bit seed for ``cma`` derived from (seed, keys)."""
    state = np.random.SeedSequence([seed, *keys]).generate_state(1)[0]
    return int(state % (2**31 - 2)) + 1


def search_family(
    controller: str,
    family: str,
    family_index: int,
    budget: int,
    seed: int,
    ctx: Context,
    executor: Executor,
    objective: str,
    bar: tqdm[Any] | None = None,
) -> tuple[list[ScenarioSpec], list[dict[str, Any]]]:
    """CMA-ES with restarts on one family for one controller; every evaluation, in order."""
    import cma  # deferred: only the search needs it

    dim = len(parameters(family, ctx))
    rng = np.random.default_rng([seed, family_index])
    specs: list[ScenarioSpec] = []
    records: list[dict[str, Any]] = []
    restart = 0
    while len(specs) < budget:
        x0 = rng.random(dim)
        opts = {
            "bounds": [0.0, 1.0],
            "seed": _cma_seed(seed, family_index, restart),
            "maxfevals": budget - len(specs),
            "verbose": -9,
        }
        es = cma.CMAEvolutionStrategy(x0.tolist(), SIGMA0, opts)
        while not es.stop() and len(specs) < budget:
            xs = es.ask()
            xs = xs[: budget - len(specs)]
            batch = [
                decode(family, np.clip(x, 0.0, 1.0).tolist(), ctx, seed, len(specs) + i)
                for i, x in enumerate(xs)
            ]
            recs = list(executor.map(run_job, [Job(controller, ctx.config, s) for s in batch]))
            specs += batch
            records += recs
            if bar is not None:
                bar.update(len(batch))
            if len(xs) < es.popsize:
                break  # budget spent mid-generation: cma needs a full population to tell
            es.tell(xs, [score(r, objective) for r in recs])
        restart += 1
    return specs, records


# random_campaign's first six parameters, the inputs of every campaign; a parameter list,
# the options after them its own.
def search_campaign(
    controllers: Sequence[str],
    n: int,
    seed: int,
    ctx: Context,
    executor: Executor,
    families: Sequence[str],
    objective: str = "min_gap",
    progress: bool = True,
) -> Campaign:
    """CMA-ES per controller and family; ``n`` evaluations per controller, split evenly."""
    _check(controllers, n, families)
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    per_family = [
        n // len(families) + (1 if i < n % len(families) else 0) for i in range(len(families))
    ]
    camp = Campaign("search", seed, tuple(families), tuple(controllers), objective=objective)
    with _bar(n * len(controllers), "search", progress) as bar:
        for c in controllers:
            camp.specs[c], camp.records[c] = [], []
            for i, fam in enumerate(families):
                if per_family[i] == 0:
                    continue
                specs, recs = search_family(
                    c, fam, i, per_family[i], seed, ctx, executor, objective, bar
                )
                camp.specs[c] = [*camp.specs[c], *specs]
                camp.records[c] = [*camp.records[c], *recs]
    return camp


def worst(records: Sequence[Mapping[str, Any]], k: int) -> list[int]:
    """Indices of the ``k`` worst records: collisions first (harder impact first), then
    the smallest gaps; runs outside the invariant come last (ties by index)."""
    if isinstance(records, Records):
        cols = {c: getattr(records, c) for c in COLUMNS}
    else:
        cols = {c: np.array([r[c] for r in records]) for c in COLUMNS}
    outside = cols["outside_invariant"].astype(bool)
    collided = cols["collided"].astype(bool) & ~outside
    group = np.where(outside, 2, np.where(collided, 0, 1))
    value = np.where(collided, -cols["impact_speed"].astype(float), cols["min_gap"])
    order = np.lexsort((np.arange(group.size), value, group))  # the last key sorts first
    return [int(i) for i in order[:k]]


COLUMNS = ("outside_invariant", "collided", "impact_speed", "min_gap")
"""The record entries :func:`worst` ranks by."""
