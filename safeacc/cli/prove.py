"""``safeacc prove``: run every obligation, print a table."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

from safeacc.cli.common import add_config_flag, config_from_args, count, output_file

if TYPE_CHECKING:
    from safeacc.proofs.core import Result


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_flag(p)
    p.add_argument("--json", type=output_file, metavar="OUT", help="also write the results as JSON")
    p.add_argument("--timeout", type=float, default=60.0, help="z3 time limit per obligation [s]")
    p.add_argument("--only", help="run only the obligations whose number starts with this")
    p.add_argument(
        "--fail-fast", action="store_true", help="stop at the first obligation that fails"
    )
    p.add_argument(
        "--slow", action="store_true",
        help="also the slow obligations (D4b, about 15 s each; make test-slow runs them)",
    )  # fmt: skip
    p.add_argument(
        "--jobs", type=count(1), default=2, metavar="N",
        help="prove in N processes (default 2; 1: in this process)",
    )  # fmt: skip


def render(results: Sequence[Result]) -> str:
    """The results table, then the details of every counterexample or failure."""
    width = max(len(r.title) for r in results)
    lines = [f"{'#':3s} {'obligation':{width}s}  {'result':26s} {'seconds':>7s}"]
    for r in results:
        status = r.status + (" (expected)" if r.passed and r.status != "proved" else "")
        if not r.passed:
            status += " FAIL"
        lines.append(f"{r.number:3s} {r.title:{width}s}  {status:26s} {r.seconds:7.2f}")
    for r in results:
        if r.status == "proved":
            continue
        lines.append("")
        lines.append(f"{r.number} {r.title}: {r.status}" + (" (expected)" if r.passed else ""))
        if r.reason:
            lines.append(f"  reason: {r.reason}")
        for name, v in r.counterexample.items():
            lines.append(f"  {name} = {v:.6g}")
        if r.replay:
            lines.append(f"  {r.replay}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from safeacc.proofs.registry import run_all

    config = config_from_args(args)  # a bad file: safeacc.cli.main reports it, exit 2
    start = time.perf_counter()
    results = run_all(
        config, timeout_s=args.timeout, only=args.only, fail_fast=args.fail_fast,
        jobs=args.jobs, slow=args.slow,
    )  # fmt: skip
    if not results:
        print(f"safeacc prove: error: no obligation matches --only {args.only}", file=sys.stderr)
        return 2
    print(f"configuration: {args.config or 'built-in defaults (declared uncertainty)'}")
    print(render(results))
    passed = sum(r.passed for r in results)
    print(f"\n{passed} of {len(results)} obligations passed in {time.perf_counter() - start:.1f} s")
    if args.json:
        args.json.write_text(json.dumps([r.to_json() for r in results], indent=1))
    return 0 if passed == len(results) else 1


def add_subcommand(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``prove`` on the ``safeacc`` command."""
    p = sub.add_parser("prove", help="prove the Safe Controller, the Switch and the closed loop")
    add_arguments(p)
    p.set_defaults(handler=run)
