"""``safeacc simulate``: one scenario, one controller; the trace and a plot."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from safeacc.cli import choices
from safeacc.cli.common import (
    add_config_flag,
    add_scenario_flags,
    add_world_flags,
    config_from_args,
    format_metrics,
    output_folder,
    scenario_from_args,
    world_from_args,
)
from safeacc.sim import jsonout


# Every safeacc.cli module registers its parser through add_subcommand (cli.main calls
# each); the opening is alike by that convention, the imports and flags are its own.
def add_subcommand(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``safeacc simulate``."""
    p = sub.add_parser("simulate", help="run one scenario; write the trace and a plot")
    p.add_argument("--controller", choices=choices.CONTROLLERS, default="hybrid")
    add_config_flag(p)
    p.add_argument(
        "--out", type=output_folder, default=Path("results/simulate"), metavar="FOLDER",
        help="where trace.csv (or .json) and trace.png go (default results/simulate)",
    )  # fmt: skip
    p.add_argument("--format", choices=("csv", "json"), default="csv")
    add_scenario_flags(p)
    add_world_flags(p)
    p.set_defaults(handler=cmd_simulate)


def cmd_simulate(args: argparse.Namespace) -> int:
    from safeacc.paper.plots import plot_trace
    from safeacc.sim.simulation import simulate

    config, recorded, world = config_from_args(args), None, None
    if args.scenario_file is not None:
        from safeacc.falsify.report import read_scenario_file
        from safeacc.falsify.worlds import world as spec_world

        replay = read_scenario_file(args.scenario_file)
        config = config if args.config else replay.config  # the campaign's configuration
        recorded = replay.outcome
        if args.world == "model":  # the campaign's world, unless --world inside is given
            world = spec_world(replay.spec, config)
    if world is None:
        world = world_from_args(args, config)
    trace = simulate(args.controller, scenario_from_args(args), config, world)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    rows = trace.rows()
    if args.format == "json":
        (out / "trace.json").write_text(
            jsonout.dumps({"metrics": trace.metrics(), "rows": rows}, indent=1)
        )
    else:
        with (out / "trace.csv").open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    plot_trace(trace, out / "trace.png")
    print(f"{trace.controller} on {trace.scenario.name}:")
    if args.controller in ("mpc", "hybrid"):
        from safeacc.control.mpc import solver_name

        print(f"MPC solver: {solver_name(config)}")
    print(format_metrics(trace.metrics()))
    print(f"wrote {out / ('trace.' + args.format)} and {out / 'trace.png'}")
    if recorded is not None and recorded.get("controller") == args.controller:
        m = trace.metrics()
        same = m["collided"] == recorded["collided"] and m["min_gap"] == recorded["min_gap"]
        print(
            f"replay of {args.scenario_file}: collided {m['collided']} (recorded "
            f"{recorded['collided']}), min gap {m['min_gap']!r} m (recorded "
            f"{recorded['min_gap']!r} m): {'reproduced' if same else 'DIFFERENT'}"
        )
    return 0
