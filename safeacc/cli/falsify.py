"""``safeacc falsify``: random or CMA-ES falsification campaigns against controllers."""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

from safeacc.cli import choices
from safeacc.cli.common import add_config_flag, config_from_args, count, input_folder, output_folder
from safeacc.sim import jsonout

CHECKPOINT = "checkpoint"
"""The folder of ``--out`` that keeps a random campaign's finished chunks until it is written."""
MARGIN_SCENARIOS = 10
"""The campaign's worst scenarios the robustness margin is searched on."""


def _controllers(names: list[str] | None) -> list[str]:
    chosen = names or ["hybrid"]
    if "all" in chosen:
        return list(choices.FALSIFIED)
    return list(dict.fromkeys(chosen))  # drop repeats, keep the order


def _families(arg: str | None, cycles_available: bool) -> list[str]:
    from safeacc.falsify.families import FAMILIES, PARAMETRIC
    from safeacc.sim.scenarios import ScenarioError

    if arg is None:
        return list(FAMILIES) if cycles_available else list(PARAMETRIC)
    names = [s.strip() for s in arg.split(",") if s.strip()]
    for name in names:
        if name not in FAMILIES:
            raise ScenarioError(
                f"--families: unknown family {name!r}; expected some of {', '.join(FAMILIES)}"
            )
    if "drive_cycle" in names and not cycles_available:
        raise ScenarioError("--families drive_cycle needs --cycles DIR (no drive cycles found)")
    return names


def cmd_falsify(args: argparse.Namespace) -> int:
    """The campaign, its outputs and the summary lines (bad input: safeacc.cli.main, 2)."""
    from safeacc import data
    from safeacc.falsify import margin as falsify_margin
    from safeacc.falsify import worlds
    from safeacc.falsify.campaign import random_campaign, search_campaign, worst
    from safeacc.falsify.families import Context, load_cycles
    from safeacc.falsify.report import write
    from safeacc.sim.executors import make_executor
    from safeacc.sim.files import InputError

    if args.resume and args.search:
        raise InputError("--resume continues a random campaign; a search cannot resume")
    config = config_from_args(args)
    cycles_dir = None if args.no_cycles else (args.cycles or data.drive_cycles())
    cycles = load_cycles(cycles_dir) if cycles_dir is not None else ()
    families = _families(args.families, bool(cycles))
    controllers = _controllers(args.controller)
    ctx = Context(config, cycles, worlds.params(config) if args.world == "declared" else ())
    start = time.perf_counter()
    with make_executor(args.executor, args.address, args.workers) as ex:
        started = time.perf_counter()  # the executor is up (Ray's start-up takes seconds)
        if args.search:
            camp = search_campaign(
                controllers, args.n, args.seed, ctx, ex, families, args.objective, not args.quiet
            )
        else:
            try:
                camp = random_campaign(
                    controllers, args.n, args.seed, ctx, ex, families, not args.quiet,
                    backend=args.backend, chunk=args.batch_size,
                    checkpoint=args.out / CHECKPOINT, resume=args.resume,
                )  # fmt: skip
            except KeyboardInterrupt:
                print(
                    f"\nsafeacc falsify: interrupted; the finished chunks are in "
                    f"{args.out / CHECKPOINT}: the same command with --resume continues",
                    file=sys.stderr,
                )
                return 130
        workers = ex.workers
        done = time.perf_counter()
        margins, margin_s = None, 0.0
        if args.margin:
            hyb = "hybrid" if "hybrid" in camp.records else camp.controllers[0]
            picks = worst(camp.records[hyb], MARGIN_SCENARIOS)
            chosen = [camp.specs[hyb][i].scenario() for i in picks]
            margins = falsify_margin.margin(config, chosen, ex, controller=hyb)
            margin_s = time.perf_counter() - done
    wall = time.perf_counter() - start - margin_s
    busy = done - started
    runs = sum(len(r) for r in camp.records.values())
    ran = runs - camp.resumed  # the runs read from a checkpoint took no time here
    meta = {
        "n": args.n,
        "backend": args.backend,
        "world": args.world,
        "batch_size": args.batch_size,
        "executor": args.executor,
        "address": args.address,
        "workers": workers,
        "config": str(args.config) if args.config else "defaults",
        "cycles": str(cycles_dir) if cycles else None,
        "runs": runs,
        "wall_time_s": wall,
        "executor_overhead_s": wall - busy,
        "resumed_runs": camp.resumed,
        "runs_per_minute": 60.0 * ran / busy,
        "margin_search_s": margin_s,
    }
    summary = write(camp, args.out, config, meta, args.worst)
    shutil.rmtree(args.out / CHECKPOINT, ignore_errors=True)  # written: no longer needed
    if margins is not None:
        summary["robustness_margin"] = margins
        (args.out / "summary.json").write_text(jsonout.dumps(summary, indent=1))
        for bound, m in margins.items():
            broke = m["breaking_value"]
            print(
                f"  margin {bound:17s} declared {m['declared']:g}: "
                + ("collides INSIDE the declared bounds" if m["collides_inside_the_bounds"]
                   else f"safe up to +{m['safe_excess']:.3g}, "
                   + (f"collides at {broke:.3g} ({m['breaking_scenario']})"
                      if broke is not None else "never collided up to the search's limit"))
            )  # fmt: skip
    print(
        f"{ran} runs"
        + (f" (and {camp.resumed} read from the checkpoint)" if camp.resumed else "")
        + f" in {busy:.1f} s ({60.0 * ran / busy:.0f} per minute) on {workers} "
        f"{args.executor} worker(s), {wall - busy:.1f} s to start and stop the executor; "
        f"wrote {args.out}/summary.json"
    )
    for name, s in summary["controllers"].items():
        inside, outside = s["inside_invariant"], s["outside_invariant"]
        ci = inside.get("ci95")
        ci_text = f" (95 % CI {ci[0]:.4f}-{ci[1]:.4f})" if ci else ""
        gap = s["min_gap_inside_invariant"]
        print(
            f"  {name:12s} inside the invariant {inside['collisions']:5d} / "
            f"{inside['scenarios']} collisions{ci_text}, min gap "
            f"{'-' if gap is None else f'{gap:.3f} m'}; cut-ins outside it: "
            f"{outside['collisions']} / {outside['scenarios']}"
        )
    return 0


def add_subcommand(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``safeacc falsify``."""
    p = sub.add_parser("falsify", help="falsification campaigns (random or CMA-ES search)")
    p.add_argument(
        "--controller",
        action="append",
        choices=(*choices.FALSIFIED, "all"),
        help="controller to falsify (repeatable; 'all' for every one; default hybrid; acc: "
        "the ACC with a scripted driver per scenario, safeacc.falsify.drivers)",
    )
    p.add_argument(
        "--n",
        type=count(1),
        default=1000,
        help="scenarios per controller (search: evaluations, split over families)",
    )
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    p.add_argument(
        "--margin", action="store_true",
        help="also search the robustness margin: the smallest excess over each declared "
        "uncertainty bound that makes the Hybrid collide (safeacc.falsify.margin)",
    )  # fmt: skip
    p.add_argument(
        "--out", type=output_folder, default=Path("results/falsify"), metavar="FOLDER",
        help="where summary.json, the records and the worst cases go (default results/falsify)",
    )  # fmt: skip
    p.add_argument(
        "--search",
        action="store_true",
        help="CMA-ES search minimising --objective instead of random sampling",
    )
    p.add_argument("--objective", choices=choices.OBJECTIVES, default="min_gap")
    p.add_argument(
        "--world", choices=choices.WORLDS, default="declared",
        help="declared (default): each scenario also draws its world inside the declared "
        "[uncertainty] (a lag changing inside its range, the grade, the tyres down to "
        "brake_min, every sensor error at its bound, the latency; safeacc.falsify.worlds); "
        "model: the model's own world (exact measurements, the model's lag, a flat road)",
    )  # fmt: skip
    p.add_argument(
        "--families",
        default=None,
        help=f"comma-separated subset of {','.join(choices.FAMILIES)} (default all)",
    )
    cycles = p.add_mutually_exclusive_group()
    cycles.add_argument(
        "--cycles", type=input_folder, default=None, metavar="FOLDER",
        help="drive-cycle folder (default: the 55 drive cycles shipped in the package)",
    )  # fmt: skip
    cycles.add_argument(
        "--no-cycles", action="store_true", help="no drive cycles: the parametric families only"
    )
    add_config_flag(p)
    p.add_argument("--executor", choices=choices.EXECUTORS, default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (--executor ray)")
    p.add_argument(
        "--workers", type=count(1), default=None, help="parallel workers (default: cores)"
    )
    p.add_argument("--worst", type=count(0), default=5, help="worst cases kept per controller")
    p.add_argument(
        "--backend", choices=choices.BACKENDS, default="batch",
        help=f"batch (default): {', '.join(choices.BATCHABLE)} on the batched simulator "
        "(random mode), the baselines one by one; single: every controller one by one",
    )  # fmt: skip
    p.add_argument(
        "--batch-size", type=count(1), default=choices.BATCH_CHUNK,
        help=f"scenarios per batch (one executor item; default {choices.BATCH_CHUNK})",
    )  # fmt: skip
    p.add_argument(
        "--resume", action="store_true",
        help=f"continue the random campaign interrupted in --out (its {CHECKPOINT}/ folder), "
        "given the same flags; the result is the uninterrupted campaign's",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=cmd_falsify)
