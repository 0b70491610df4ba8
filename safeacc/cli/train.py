"""``safeacc train``: the learned controller's policy, by behaviour cloning of the MPC
with DAgger (:mod:`safeacc.learn.train`), seeded; ``safeacc learn-study``: the learned
controllers against the MPC and the Hybrid on held-out scenarios
(:mod:`safeacc.learn.study`)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from safeacc.cli.common import CONFIG_HELP

DEFAULT_CYCLES = Path("../shared/data/drive-cycles")
"""Drive cycles used when ``--cycles`` is not given and this folder exists (as falsify)."""
DEFAULT_OUT = Path("results/learn/learned.npz")
"""Where ``safeacc train`` writes the weights (``make train``: the shipped file)."""


def add_subcommand(sub: argparse._SubParsersAction) -> None:
    """Register ``safeacc train`` and ``safeacc learn-study`` (importing nothing of the
    training: the defaults, the shipped weights', are :class:`safeacc.learn.train.
    TrainSettings`'s, filled in by the handler)."""
    p = sub.add_parser("train", help="train the learned controller (imitation of the MPC)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"weights file (.npz); "
                   f"default {DEFAULT_OUT}")  # fmt: skip
    p.add_argument("--config", type=Path, help=CONFIG_HELP)
    p.add_argument("--cycles", type=Path, help=f"drive cycles (default {DEFAULT_CYCLES})")
    p.add_argument("--rounds", type=int, default=None, help="DAgger rounds after the MPC's")
    p.add_argument("--episodes", type=int, default=None, help="episodes per round")
    p.add_argument("--epochs", type=int, default=None, help="passes per round")
    p.add_argument("--polish-epochs", type=int, default=None)
    p.add_argument("--hidden", type=int, default=None, help="neurons per hidden layer")
    p.add_argument("--workers", type=int, default=None)
    p.set_defaults(handler=cmd_train)

    s = sub.add_parser("learn-study", help="learned vs MPC controllers on held-out scenarios")
    s.add_argument("--weights", type=Path, help="weights file (default: the shipped policy)")
    s.add_argument("--config", type=Path, help=CONFIG_HELP)
    s.add_argument("--cycles", type=Path, help=f"drive cycles (default {DEFAULT_CYCLES})")
    s.add_argument(
        "--families",
        type=int,
        default=None,
        help="falsification-family scenarios per world (default: the study's)",
    )
    s.add_argument("--workers", type=int, default=2)
    s.add_argument("--out", type=Path, default=Path("results/learn"))
    s.set_defaults(handler=cmd_study)


def _cycles(arg: Path | None) -> Path | None:
    if arg is not None:
        return arg
    return DEFAULT_CYCLES if DEFAULT_CYCLES.is_dir() else None


def cmd_train(args: argparse.Namespace) -> int:
    from safeacc.core.config import Config, load_config
    from safeacc.falsify.families import load_cycles
    from safeacc.learn.train import TrainSettings, train

    names = ("seed", "rounds", "episodes", "epochs", "polish_epochs", "hidden", "workers")
    given = {n: getattr(args, n) for n in names if getattr(args, n) is not None}
    try:
        settings = TrainSettings(**given)
    except ValueError as exc:
        print(f"safeacc train: error: {exc}", file=sys.stderr)
        return 2
    if args.out.suffix != ".npz":
        print(f"safeacc train: error: --out must be a .npz file, got {args.out}", file=sys.stderr)
        return 2
    config = load_config(args.config) if args.config else Config()
    folder = _cycles(args.cycles)
    cycles = load_cycles(folder) if folder is not None else ()
    if folder is None:
        print(f"no drive cycles ({DEFAULT_CYCLES} absent, no --cycles): parametric leads only")
    start = time.perf_counter()
    policy = train(config, cycles, settings)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    policy.save(args.out)
    print(f"wrote {args.out} ({time.perf_counter() - start:.0f} s, "
          f"{policy.meta['cpu_s']:.0f} s CPU)")  # fmt: skip
    return 0


def cmd_study(args: argparse.Namespace) -> int:
    from safeacc.control.learned import Policy, PolicyError
    from safeacc.core.config import Config, load_config
    from safeacc.falsify.families import load_cycles
    from safeacc.learn import study

    if args.workers < 1:
        print(f"safeacc learn-study: error: --workers must be >= 1, got {args.workers}",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        policy = Policy.load(args.weights)
    except PolicyError as exc:
        print(f"safeacc learn-study: error: {exc}", file=sys.stderr)
        return 2
    config = load_config(args.config) if args.config else Config()
    folder = _cycles(args.cycles)
    cycles = load_cycles(folder) if folder is not None else ()
    n = args.families if args.families is not None else study.FAMILY_RUNS
    if n < 0:
        print(f"safeacc learn-study: error: --families must be >= 0, got {n}", file=sys.stderr)
        return 2
    from safeacc.paper.evaluate import paper_grid

    result = study.run(config, cycles, policy, n, args.workers, extra={"paper": paper_grid()})
    study.write(result, args.out)
    print(study.table(result["summary"]))
    inf = result["inference"]
    print(f"Policy.act: {inf['wall_us']:.2f} us wall, {inf['cpu_us']:.2f} us CPU per call "
          f"(load average {inf['load_average_1min']:.1f})")  # fmt: skip
    print(f"wrote {args.out / 'study.json'}, {args.out / 'study.md'}, {args.out / 'study.png'}")
    return 0
