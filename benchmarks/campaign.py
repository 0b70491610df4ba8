"""A random falsification campaign at scale: ``python -m benchmarks.campaign [--n N]``.

Run from the repository root (``make bench``).  What ``safeacc falsify --backend batch``
runs (:func:`safeacc.falsify.campaign.random_campaign`), timed:

1. **Baseline**: the first ``--baseline`` scenarios (default 300) one by one
   (``backend="single"``, one ``safeacc.simulate`` per scenario) on the same executor, in
   the same run: scenarios per minute.
2. **Hybrid**: ``--n`` scenarios (default 1,000,000) of seed ``--seed`` on the batched
   simulator, ``--batch-size`` per executor item, ``--workers`` local processes (default
   2): wall time (executor up), scenarios per minute, the ratio to the baseline, the
   workers' CPU time; collisions with their 95 % Clopper-Pearson interval, over all runs
   and inside the invariant (runs whose cut-in did not put the ego at or above v_max),
   the smallest gap.
3. **MPC**: the same for the MPC on the first ``--mpc-n`` of the same scenarios (default
   200,000, or ``--n`` if smaller: the MPC alone costs about as much as the Hybrid, so
   the whole million would double the run; the subsample is the first scenarios of the
   seed, the same as the Hybrid's first ones).
4. **Agreement**: the batched records of the baseline scenarios against the one-by-one
   ones (collision mismatches, largest min-gap difference), and the worst cases replayed
   one by one when the outputs are written (``summary.json``'s ``worst_replays``).

The campaign's outputs (summary, records, histogram, worst cases) go to ``--out``
(default ``results/campaign``), the figures also to ``--out``/benchmark.json.  The scenarios
are those of ``safeacc falsify``: every family, with the drive cycles of ``--cycles``
(default ``../shared/data/drive-cycles`` when present), 60 s runs (longer after a stop).
The machine is shared: its load average is printed at the start and the end, and the
ratio to the baseline measured in the same run is the figure to compare.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.cli.falsify import DEFAULT_CYCLES
from safeacc.core.config import Config
from safeacc.falsify.batch import BATCH_CHUNK, Records
from safeacc.falsify.campaign import Campaign, random_campaign
from safeacc.falsify.families import FAMILIES, PARAMETRIC, Context, load_cycles
from safeacc.falsify.report import clopper_pearson, columns, write
from safeacc.sim import jsonout
from safeacc.sim.executors import make_executor

MPC_N = 200_000
"""Default MPC subsample: the first scenarios of the Hybrid's campaign."""


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f}, {five:.2f}, {fifteen:.2f}"


def _cpu_s() -> float:
    """[s]: CPU time of this process and of its finished children (the workers)."""
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        usage = resource.getrusage(who)
        total += usage.ru_utime + usage.ru_stime
    return total


def _rates(cols: Records) -> dict[str, Any]:
    """Collisions (all runs, inside the invariant) with 95 % intervals; smallest gaps [m]."""
    inside = ~cols.outside_invariant
    out: dict[str, Any] = {}
    for label, mask in (("all", np.ones(len(cols), dtype=bool)), ("inside", inside)):
        n, k = int(mask.sum()), int(cols.collided[mask].sum())
        out[label] = {
            "scenarios": n,
            "collisions": k,
            "rate": k / n if n else None,
            "ci95": list(clopper_pearson(k, n)) if n else None,
            "min_gap_m": float(cols.min_gap[mask].min()) if n else None,
        }
    return out


def _timed(
    controller: str,
    n: int,
    args: argparse.Namespace,
    ctx: Context,
    backend: str,
    families: list[str],
) -> tuple[Campaign, dict[str, Any]]:
    with make_executor("local", workers=args.workers) as ex:
        cpu0, t0 = _cpu_s(), time.perf_counter()
        camp = random_campaign(
            [controller], n, args.seed, ctx, ex, families, progress=not args.quiet,
            backend=backend, chunk=args.batch_size,
        )  # fmt: skip
        wall = time.perf_counter() - t0
    cpu = _cpu_s() - cpu0  # the workers have exited: their time is counted
    return camp, {
        "controller": controller,
        "backend": backend,
        "scenarios": n,
        "wall_s": wall,
        "per_minute": 60.0 * n / wall,
        "cpu_s": cpu,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1_000_000, help="Hybrid scenarios")
    p.add_argument(
        "--mpc-n", type=int, default=MPC_N, help=f"MPC scenarios (default {MPC_N:,} or --n)"
    )
    p.add_argument("--baseline", type=int, default=300, help="one-by-one scenarios")
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--batch-size", type=int, default=BATCH_CHUNK)
    p.add_argument("--cycles", type=Path, default=None)
    p.add_argument("--out", type=Path, default=Path("results/campaign"))
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    mpc_n = min(args.mpc_n, args.n)
    if not 1 <= args.baseline <= min(args.n, mpc_n):
        p.error("--baseline must be between 1 and both --n and --mpc-n")
    cycles_dir = args.cycles or (DEFAULT_CYCLES if DEFAULT_CYCLES.is_dir() else None)
    cycles = load_cycles(cycles_dir) if cycles_dir else ()
    families = list(FAMILIES) if cycles else list(PARAMETRIC)
    ctx = Context(Config(), cycles)
    report: dict[str, Any] = {"load_start": _load(), "families": families, "seed": args.seed}
    print(f"load average at the start: {report['load_start']}", flush=True)
    start = time.perf_counter()

    base, report["baseline"] = _timed("hybrid", args.baseline, args, ctx, "single", families)
    print(f"baseline, one by one: {report['baseline']['per_minute']:.0f} per minute", flush=True)
    hyb, report["hybrid"] = _timed("hybrid", args.n, args, ctx, "batch", families)
    mpc, report["mpc"] = _timed("mpc", mpc_n, args, ctx, "batch", families)
    for name, camp in (("hybrid", hyb), ("mpc", mpc)):
        cols = columns(camp.records[name], families)
        report[name] |= _rates(cols)
        report[name]["ratio_to_one_by_one"] = (
            report[name]["per_minute"] / report["baseline"]["per_minute"]
        )
    one = columns(base.records["hybrid"], families)
    batched = columns(hyb.records["hybrid"], families)[: args.baseline]
    report["agreement"] = {
        "scenarios": args.baseline,
        "collision_mismatches": sum(
            a["collided"] != b["collided"] for a, b in zip(batched, one, strict=True)
        ),
        "max_min_gap_difference_m": max(
            abs(a["min_gap"] - b["min_gap"]) for a, b in zip(batched, one, strict=True)
        ),
    }
    t_write = time.perf_counter()
    both = Campaign(
        "random", args.seed, tuple(families), ("hybrid", "mpc"),
        specs={"hybrid": hyb.specs["hybrid"], "mpc": mpc.specs["mpc"]},
        records={"hybrid": hyb.records["hybrid"], "mpc": mpc.records["mpc"]},
        backends={"hybrid": "batch", "mpc": "batch"},
    )  # fmt: skip
    meta = {"n": args.n, "mpc_n": mpc_n, "backend": "batch", "workers": args.workers}
    summary = write(both, args.out, ctx.config, meta)
    report["write_s"] = time.perf_counter() - t_write
    report["worst_replays"] = {
        c: summary["controllers"][c]["worst_replays"] for c in ("hybrid", "mpc")
    }
    report["total_s"] = time.perf_counter() - start
    report["peak_rss_main_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    report["load_end"] = _load()
    (args.out / "benchmark.json").write_text(jsonout.dumps(report, indent=1))
    _print(report)


def _print(r: dict[str, Any]) -> None:
    b = r["baseline"]
    print(f"Hybrid one by one ({b['scenarios']} scenarios): {b['per_minute']:.0f} per minute")
    for name in ("hybrid", "mpc"):
        s = r[name]
        which = " (the first of the Hybrid's)" if name == "mpc" else ""
        print(
            f"{name}: {s['scenarios']} scenarios{which} in {s['wall_s']:.1f} s, "
            f"{s['per_minute']:.0f} per minute ({s['ratio_to_one_by_one']:.1f}x the Hybrid one "
            f"by one), "
            f"CPU {s['cpu_s']:.0f} s"
        )
        for label in ("all", "inside"):
            c = s[label]
            lo, hi = c["ci95"]
            print(
                f"  {label:6s} {c['collisions']} / {c['scenarios']} collisions "
                f"(95 % CI {100 * lo:.5f}-{100 * hi:.5f} %), min gap {c['min_gap_m']:.3f} m"
            )
        for w in r["worst_replays"][name]:
            print(
                f"  {w['file']}: collided {w['collided_batch']} / one by one "
                f"{w['collided_one_by_one']}, min gap {w['min_gap_batch']:.4f} / "
                f"{w['min_gap_one_by_one']:.4f} m"
            )
    a = r["agreement"]
    print(
        f"agreement on {a['scenarios']}: {a['collision_mismatches']} collision mismatches, "
        f"min gaps within {a['max_min_gap_difference_m']:.2e} m"
    )
    print(f"outputs written in {r['write_s']:.1f} s; total {r['total_s']:.1f} s; "
          f"peak RSS of this process {r['peak_rss_main_mib']:.0f} MiB")  # fmt: skip
    print(f"load average at the end: {r['load_end']}")


if __name__ == "__main__":
    main()
