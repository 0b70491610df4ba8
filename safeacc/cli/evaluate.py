"""``safeacc evaluate``: the paper's grid, its figures, tables and claims, and the studies."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from safeacc.cli import choices
from safeacc.cli.common import (
    add_config_flag,
    config_from_args,
    count,
    input_folder,
    output_folder,
)
from safeacc.sim import jsonout


# Every safeacc.cli module registers its parser through add_subcommand (cli.main calls
# each); the opening is alike by that convention, the imports and flags are its own.
def add_subcommand(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``safeacc evaluate``."""
    p = sub.add_parser("evaluate", help="the paper's whole evaluation grid, figures and report")
    add_config_flag(p)
    p.add_argument(
        "--out", type=output_folder, default=Path("results"), metavar="FOLDER",
        help="where report.md, metrics.json and the figures go (default results)",
    )  # fmt: skip
    cycles = p.add_mutually_exclusive_group()
    cycles.add_argument(
        "--cycles", type=input_folder, metavar="FOLDER",
        help="folder of lead speed profiles (time_s,speed_mps; default: the 55 drive cycles "
        "shipped in the package)",
    )  # fmt: skip
    cycles.add_argument("--no-cycles", action="store_true", help="the paper's grid only")
    p.add_argument("--workers", type=count(1), default=None, help="processes (default: every core)")
    p.add_argument(
        "--executor", choices=choices.EXECUTORS, default="local",
        help="local processes, or Ray (a local instance, or the cluster at --address)",
    )  # fmt: skip
    p.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    p.set_defaults(handler=cmd_evaluate)


def cmd_evaluate(args: argparse.Namespace) -> int:
    """The paper's grid, its figures, tables and claims, and the two studies (report.md)."""
    from safeacc import data
    from safeacc.paper import baseline_study, evaluate, plots, report, robustness, sensitivity
    from safeacc.sim.executors import make_executor

    config = config_from_args(args)
    source = f"`{args.config}`" if args.config else "the package defaults"
    cycles = [] if args.no_cycles else evaluate.cycle_scenarios(args.cycles or data.drive_cycles())
    out: Path = args.out
    jobs = (
        evaluate.build_jobs(config, cycles)
        + sensitivity.build_jobs(config)
        + robustness.build_jobs(config)
        + baseline_study.build_jobs(config)
    )
    unique = len({job.simulation() for job in jobs})
    start = time.perf_counter()
    with make_executor(args.executor, args.address, args.workers) as executor:
        results = evaluate.run_all(jobs, mapper=executor.map)
    elapsed = time.perf_counter() - start
    records = [r.record() for r in results]
    out.mkdir(parents=True, exist_ok=True)  # only now: a bad flag leaves nothing behind
    evaluate.write_metrics(records, out)
    (out / "records.json").write_text(jsonout.dumps(records))
    figures = plots.paper_figures([r.trace for r in results if r.trace is not None], out)
    studies = [
        report.StudyFigure(
            "sensitivity.png",
            "MPC collisions per lead braking rate against each assumption (dotted: the paper)",
        ),
        report.StudyFigure(
            "robustness.png",
            "The price of robustness: change of the nominal means against the idealisation",
        ),
    ]
    plots.sensitivity_figure(sensitivity.summarise(config, records), out / studies[0].file)
    plots.robustness_figure(robustness.summarise(records), out / studies[1].file)
    run_time = (
        f"{len(records)} records from {unique} distinct simulations in {elapsed:.1f} s "
        f"on {args.workers or os.cpu_count()} {args.executor} workers (simulation only; figures "
        "and report extra)."
    )
    text = report.render(records, config, figures, studies, source, run_time)
    (out / "report.md").write_text(text)
    print(
        f"{unique} simulations ({len(records)} records) in {elapsed:.1f} s; wrote "
        f"{out}/report.md, metrics.json, metrics.csv, records.json and "
        f"{len(figures) + len(studies)} figures"
    )
    return 0
