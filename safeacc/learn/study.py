"""The learned controllers against the MPC and the Hybrid, on scenarios never trained on.

The paper's future work (section 4) replaces the MPC Controller by a learned one behind
the same Safe Controller and Switch.  This study asks what that gives on held-out
scenarios (:mod:`safeacc.learn.leads` has the split), for ``learned`` (the policy
alone), ``learned-hybrid`` (behind the Switch), ``mpc`` and ``hybrid``:

* ``ccr``: Euro NCAP AEB Car-to-Car Rear, CCRs / CCRm / CCRb (30 runs), never trained on;
* ``cycles``: the held-out drive cycles, whole, from the paper's start (10 m, at rest);
* ``families``: the falsifier's adversarial families (every family, ``drive_cycle``
  windows from the held-out cycles only) drawn by the campaign's own
  ``families.sample(TEST_SEED, i)`` (another stream than training's), start states
  inside the invariant;

each in two worlds: ``model`` (the plant is the controllers' model) and ``declared``
(:func:`safeacc.learn.leads.declared`: every declared bound at once, the largest lag, a
bias sensor error, on a flat road), where the proofs still claim safety.

Per (set, world, controller): the runs, the collisions, those *inside the invariant*
(the start inside it and, for a cut-in, the ego still inside it at the cut-in,
:func:`safeacc.falsify.campaign.outside_invariant`; only there is safety claimed), the
paper's M_p / M_o / M_c (section 2.3, :mod:`safeacc.sim.metrics`) and the mean absolute
jerk, on the runs *none* of the four controllers collided in (so every controller is
scored on the same scenarios), and for the two Switch-guarded controllers how often
the Switch overrode the proposal (a mode other than the advanced controller's or the
emergency rule, as a share of the commanded periods; and the share cut for safety,
:func:`override_shares`) and what that costs: the M_p of the guarded controller
relative to its proposer alone on those runs.

Reproduction: :func:`compare` checks a retrained policy's summary against the shipped
one's within :data:`TOLERANCE`.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.control.controllers import HybridController, MPCController
from safeacc.control.interface import Controller
from safeacc.control.learned import LearnedController, Policy, learned_hybrid
from safeacc.core import hybrid
from safeacc.core.config import Config, validate
from safeacc.falsify import families
from safeacc.falsify.campaign import outside_invariant
from safeacc.falsify.families import Context, Cycle, ScenarioSpec
from safeacc.learn import leads
from safeacc.sim import jsonout, scenarios
from safeacc.sim.scenarios import Scenario
from safeacc.sim.simulation import Trace, simulate
from safeacc.sim.world import World

CONTROLLERS = ("learned", "learned-hybrid", "mpc", "hybrid")
PROPOSER = {"learned-hybrid": "learned", "hybrid": "mpc"}
"""A Switch-guarded controller -> the controller whose proposals it guards."""
SETS = ("ccr", "cycles", "families")
WORLDS = ("model", "declared")
FAMILY_RUNS = 240
"""Falsification-family scenarios per world (40 of each of the 6 families)."""
TOLERANCE = {"collisions": 2, "relative": 0.03, "share": 0.02}
"""A retrained policy reproduces the shipped one's study when, in every (set, world,
controller) cell: the collisions differ by at most ``collisions`` (and learned-hybrid
has none inside the invariant), M_p, M_o and M_c by at most ``relative`` (relative),
and the override shares by at most ``share`` (absolute)."""


@dataclass(frozen=True)
class Case:
    """One held-out scenario in one world."""

    set: str
    world: str
    scenario: Scenario
    spec: ScenarioSpec | None = None


def _world(name: str, config: Config) -> World:
    return World() if name == "model" else leads.declared(config, "bias", "max")


def cases(
    config: Config,
    cycles: Sequence[Cycle],
    n_families: int = FAMILY_RUNS,
    sets: Sequence[str] = SETS,
    extra: Mapping[str, Sequence[Scenario]] | None = None,
) -> list[Case]:
    """Every held-out (scenario, world) of the study's ``sets``; ``cycles``: all the
    drive cycles (the held-out ones are kept); ``extra``: more named sets (``safeacc
    learn-study`` adds ``paper``, the paper's grid, which is *not* held out: training
    draws the paper's kind of scenario, though never these points)."""
    for name in sets:
        if name not in SETS:
            raise ValueError(f"sets must be some of {', '.join(SETS)}, got {name!r}")
    _, held = leads.split_cycles(cycles)
    ccr = leads.ccr_scenarios()
    whole = [scenarios.from_profile(list(c.time_s), list(c.speed_mps), name=c.name) for c in held]
    names = tuple(families.FAMILIES) if held else families.PARAMETRIC
    ctx = Context(config, held)
    specs = [families.sample(leads.TEST_SEED, i, ctx, names) for i in range(n_families)]
    out: list[Case] = []
    for world in WORLDS:
        if "ccr" in sets:
            out += [Case("ccr", world, s) for s in ccr]
        if "cycles" in sets:
            out += [Case("cycles", world, s) for s in whole]
        if "families" in sets:
            out += [Case("families", world, sp.scenario(), sp) for sp in specs]
        for name, group in (extra or {}).items():
            out += [Case(name, world, s) for s in group]
    return out


def make(name: str, config: Config, policy: Policy) -> Controller:
    """The study's controller ``name`` (:data:`CONTROLLERS`) with ``policy``."""
    if name == "learned":
        return LearnedController(config, policy)
    if name == "learned-hybrid":
        return learned_hybrid(config, policy)
    if name == "mpc":
        return MPCController(config)
    if name == "hybrid":
        return HybridController(config)
    raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)}, got {name!r}")


def starts_inside(trace: Trace) -> bool:
    """True when the run starts strictly below v_max (the Hybrid's invariant)."""
    params = hybrid.DecisionParams.from_config(trace.config)
    gap, speed = float(trace.gap[0]), float(trace.ego_speed[0])
    return gap > 0.0 and speed < hybrid.measured_vmax(params, gap, speed, float(trace.ego_accel[0]))


def override_shares(trace: Trace) -> tuple[float, float]:
    """(replaced, capped): the shares of commanded periods in which the Switch did not
    pass the advanced controller's proposal (any other mode, or the emergency rule), and
    in which it cut it for safety (mode vmax: the proposal reached v_max, section 2.3's
    third rule; or the emergency rule).  Mode safe, the second rule, *raises* a proposal
    below v_safe to v_safe: an override for efficiency, counted in the first only."""
    commanded = trace.mode != ""
    if not commanded.any():
        return 0.0, 0.0
    emergency = trace.emergency.astype(bool)
    replaced = (trace.mode != "mpc") | emergency
    capped = (trace.mode == "vmax") | emergency
    return float(replaced[commanded].mean()), float(capped[commanded].mean())


def record(case: Case, name: str, config: Config, policy: Policy) -> dict[str, Any]:
    """One run's record (JSON-able)."""
    trace = simulate(make(name, config, policy), case.scenario, config, _world(case.world, config))
    m = trace.metrics()
    inside = starts_inside(trace) and not (
        case.spec is not None and outside_invariant(trace, case.spec)
    )
    replaced, capped = override_shares(trace) if name in PROPOSER else (None, None)
    return {
        "set": case.set,
        "world": case.world,
        "scenario": case.scenario.name,
        "controller": name,
        "collided": bool(trace.collided),
        "inside_invariant": inside,
        "performance": float(m["performance"]),
        "occupancy": float(m["occupancy"]),
        "comfort": float(m["comfort"]),
        "accel_variance": float(m["accel_variance"]),
        "mean_abs_jerk": float(m["mean_abs_jerk"]),
        "min_gap": float(m["min_gap"]),
        "replaced_share": replaced,
        "capped_share": capped,
    }


def _chunk(args: tuple[list[tuple[Case, str]], Config, Policy]) -> list[dict[str, Any]]:
    jobs, config, policy = args
    return [record(case, name, config, policy) for case, name in jobs]


def run(
    config: Config | None,
    cycles: Sequence[Cycle],
    policy: Policy,
    n_families: int = FAMILY_RUNS,
    workers: int = 2,
    sets: Sequence[str] = SETS,
    extra: Mapping[str, Sequence[Scenario]] | None = None,
) -> dict[str, Any]:
    """The study: {"records": [...], "summary": {...}, "inference": :func:`inference_time`,
    "policy": the weights' meta}."""
    config = validate(config or Config())
    jobs = [(c, name) for c in cases(config, cycles, n_families, sets, extra)
            for name in CONTROLLERS]  # fmt: skip
    size = max(1, -(-len(jobs) // (8 * workers)))
    parts = [(jobs[i : i + size], config, policy) for i in range(0, len(jobs), size)]
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            done = list(pool.map(_chunk, parts))
    else:
        done = [_chunk(p) for p in parts]
    records = [r for part in done for r in part]
    return {
        "records": records,
        "summary": summarise(records),
        "inference": inference_time(policy),
        "policy": policy.meta,
    }


def inference_time(policy: Policy, calls: int = 20_000, repeats: int = 7) -> dict[str, float]:
    """[us] per :meth:`Policy.act` call: the best of ``repeats`` loops of ``calls``, in
    wall time and in this process's CPU time (less sensitive to a shared machine), with
    the load average at the time."""
    from safeacc.control.interface import Observation

    obs = Observation(30.0, 12.0, 0.5, 10.0, -1.0)
    out: dict[str, float] = {}
    for name, clock in (("wall_us", time.perf_counter), ("cpu_us", time.process_time)):
        best = math.inf
        for _ in range(repeats):
            start = clock()
            for _ in range(calls):
                policy.act(obs)
            best = min(best, (clock() - start) / calls)
        out[name] = best * 1e6
    out["load_average_1min"] = os.getloadavg()[0]
    return out


def _mean(values: Sequence[float]) -> float | None:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else None


def summarise(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per ``"set/world"`` and controller: the figures of the module docstring."""
    out: dict[str, Any] = {}
    order = list(dict.fromkeys(r["set"] for r in records))
    keys = sorted({(r["set"], r["world"]) for r in records},
                  key=lambda k: (order.index(k[0]), WORLDS.index(k[1])))  # fmt: skip
    for set_, world in keys:
        rows = [r for r in records if r["set"] == set_ and r["world"] == world]
        by = {c: {r["scenario"]: r for r in rows if r["controller"] == c} for c in CONTROLLERS}
        scen = list(by[CONTROLLERS[0]])
        common = [s for s in scen if not any(by[c][s]["collided"] for c in CONTROLLERS)]
        cell: dict[str, Any] = {"runs": len(scen), "common_runs": len(common)}
        for c in CONTROLLERS:
            rs = list(by[c].values())
            ok = [by[c][s] for s in common]
            entry: dict[str, Any] = {
                "collisions": sum(r["collided"] for r in rs),
                "runs_inside_invariant": sum(r["inside_invariant"] for r in rs),
                "collisions_inside_invariant": sum(
                    r["collided"] and r["inside_invariant"] for r in rs
                ),
                "M_p": _mean([r["performance"] for r in ok]),
                "M_o": _mean([r["occupancy"] for r in ok]),
                "M_c": _mean([r["comfort"] for r in ok]),
                "mean_abs_jerk": _mean([r["mean_abs_jerk"] for r in ok]),
                "min_gap": min((r["min_gap"] for r in rs), default=None),
            }
            if c in PROPOSER:
                entry["replaced_share"] = _mean([r["replaced_share"] for r in rs])
                entry["capped_share"] = _mean([r["capped_share"] for r in rs])
                pairs = [(by[c][s]["performance"], by[PROPOSER[c]][s]["performance"])
                         for s in common]  # fmt: skip
                pairs = [(a, b) for a, b in pairs if math.isfinite(a) and math.isfinite(b)]
                base = sum(b for _, b in pairs)
                entry["M_p_vs_proposer"] = (
                    sum(a for a, _ in pairs) / base - 1.0 if pairs and base > 0.0 else None
                )
            cell[c] = entry
        out[f"{set_}/{world}"] = cell
    return out


def _fmt(v: Any, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _shares(e: Mapping[str, Any]) -> str:
    if e.get("replaced_share") is None:
        return "-"
    return f"{e['replaced_share']:.2f} / {e['capped_share']:.2f}"


def table(summary: Mapping[str, Any]) -> str:
    """The summary as a Markdown table."""
    lines = [
        "| set / world | controller | collisions (inside inv.) / runs | M_p | M_o | M_c "
        "| jerk [m/s^3] | replaced / capped | M_p vs proposer |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, cell in summary.items():
        for c in CONTROLLERS:
            e = cell[c]
            lines.append(
                f"| {key} ({cell['common_runs']} common) | {c} | {e['collisions']} "
                f"({e['collisions_inside_invariant']}) / {cell['runs']} | "
                f"{_fmt(e['M_p'], '.3f')} | {_fmt(e['M_o'], '.3f')} | {_fmt(e['M_c'], '.3g')} | "
                f"{_fmt(e['mean_abs_jerk'], '.3f')} | {_shares(e)} | "
                f"{_fmt(e.get('M_p_vs_proposer'), '+.2%')} |"
            )
    return "\n".join(lines)


def plot(summary: Mapping[str, Any], path: Path) -> None:
    """Collisions (bare and inside the invariant) and M_p per cell, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(summary)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    width = 0.2
    x = np.arange(len(keys))
    for i, c in enumerate(CONTROLLERS):
        hits = [summary[k][c]["collisions"] for k in keys]
        inside = [summary[k][c]["collisions_inside_invariant"] for k in keys]
        axes[0].bar(x + (i - 1.5) * width, hits, width, label=c, alpha=0.45, color=f"C{i}")
        axes[0].bar(x + (i - 1.5) * width, inside, width, color=f"C{i}")
        mp = [summary[k][c]["M_p"] or 0.0 for k in keys]
        axes[1].bar(x + (i - 1.5) * width, mp, width, label=c, color=f"C{i}")
    axes[0].set_title("collisions (solid: inside the invariant)")
    axes[1].set_title("M_p on the runs no controller collided in")
    for ax in axes:
        ax.set_xticks(x, keys, rotation=20)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write(result: Mapping[str, Any], out: Path) -> None:
    """``study.json`` (records and summary), ``study.md`` (the table) and ``study.png``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "study.json").write_text(jsonout.dumps(dict(result), indent=1))
    (out / "study.md").write_text(table(result["summary"]) + "\n")
    plot(result["summary"], out / "study.png")


def compare(shipped: Mapping[str, Any], retrained: Mapping[str, Any]) -> list[str]:
    """Where ``retrained``'s summary is beyond :data:`TOLERANCE` of ``shipped``'s (one
    line each; empty when it reproduces)."""
    bad: list[str] = []
    for key, cell in shipped.items():
        other = retrained.get(key)
        if other is None:
            bad.append(f"{key}: missing")
            continue
        for c in CONTROLLERS:
            a, b = cell[c], other[c]
            if abs(a["collisions"] - b["collisions"]) > TOLERANCE["collisions"]:
                bad.append(f"{key} {c}: collisions {a['collisions']} vs {b['collisions']}")
            for m in ("M_p", "M_o", "M_c"):
                if a[m] is None or b[m] is None:
                    continue
                if abs(b[m] - a[m]) > TOLERANCE["relative"] * abs(a[m]):
                    bad.append(f"{key} {c}: {m} {a[m]:.4g} vs {b[m]:.4g}")
            for share in ("replaced_share", "capped_share"):
                if a.get(share) is None:
                    continue
                if abs(a[share] - (b.get(share) or 0.0)) > TOLERANCE["share"]:
                    bad.append(f"{key} {c}: {share} {a[share]:.3f} vs {b.get(share)}")
        if other["learned-hybrid"]["collisions_inside_invariant"]:
            bad.append(f"{key} learned-hybrid: collisions inside the invariant")
    return bad


def load_summary(path: Path) -> dict[str, Any]:
    """The summary of a ``study.json``."""
    return json.loads(Path(path).read_text())["summary"]
