"""Start-up and proof time: ``python -m benchmarks.start [--repeats R] [--json OUT]``.

Run from the repository root (``make bench``).  Each command runs in a fresh interpreter
``--repeats`` times (default 3), interleaved (one of each per round, so a change of the
machine's load hits all of them alike); the fastest wall time counts, with the CPU time
(user + system, from the children's ``getrusage``) of that same run beside it:

1. ``safeacc prove`` on the defaults (issue 17's target: <= 1.5 s wall);
2. ``safeacc prove --config examples/relative_reading.toml`` (target: <= 10 s), with its
   slowest obligation (from ``--json``);
3. the baseline: ``python -c "import safeacc.cli.prove"``: the interpreter and the
   imports the proofs need, without proving anything;
4. ``python -c pass``: the interpreter alone.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

DEFAULT_REPEATS = 3
RELATIVE_CONFIG = Path("examples/relative_reading.toml")


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd: Sequence[str]) -> tuple[float, float]:
    """(wall [s], CPU [s]) of one run of ``cmd``, which must succeed."""
    cpu = _children_cpu()
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    return time.perf_counter() - start, _children_cpu() - cpu


def run(repeats: int = DEFAULT_REPEATS) -> dict[str, Any]:
    """Every measure, ``repeats`` interleaved rounds; the fastest run of each."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        relative_json = Path(tmp) / "relative.json"
        commands = {
            "prove_default": [py, "-m", "safeacc", "prove"],
            "prove_one_process": [py, "-m", "safeacc", "prove", "--jobs", "1"],
            "prove_relative": [
                py, "-m", "safeacc", "prove", "--config", str(RELATIVE_CONFIG),
                "--json", str(relative_json),
            ],
            "import_prove": [py, "-c", "import safeacc.cli.prove"],
            "python": [py, "-c", "pass"],
        }  # fmt: skip
        runs: dict[str, list[tuple[float, float]]] = {k: [] for k in commands}
        load_start = list(os.getloadavg())
        for _ in range(repeats):
            for name, cmd in commands.items():
                runs[name].append(timed(cmd))
        load_end = list(os.getloadavg())
        obligations = json.loads(relative_json.read_text())
    slowest = max(obligations, key=lambda r: r["seconds"])
    out: dict[str, Any] = {
        "meta": {"repeats": repeats, "loadavg_start": load_start, "loadavg_end": load_end,
                 "cpu_count": os.cpu_count(), "python": sys.version.split()[0]},
    }  # fmt: skip
    for name, values in runs.items():
        wall, cpu = min(values)
        out[name] = {"wall_s": wall, "cpu_s": cpu, "all_wall_s": [w for w, _ in values]}
    out["prove_relative"]["slowest_obligation"] = {
        "number": slowest["number"],
        "seconds": slowest["seconds"],
        "share": slowest["seconds"] / sum(r["seconds"] for r in obligations),
    }
    return out


def format_report(r: dict[str, Any]) -> str:
    m = r["meta"]
    lines = [
        f"benchmarks.start: fastest of {m['repeats']}, load average {m['loadavg_start'][0]:.2f} "
        f"at the start, {m['loadavg_end'][0]:.2f} at the end",
        "",
        "| command | wall [s] | CPU [s] |",
        "|---|---|---|",
    ]
    labels = {
        "prove_default": "`safeacc prove` (defaults, 2 processes)",
        "prove_one_process": "`safeacc prove --jobs 1` (baseline: one process)",
        "prove_relative": f"`safeacc prove --config {RELATIVE_CONFIG}`",
        "import_prove": "`python -c 'import safeacc.cli.prove'` (baseline: imports only)",
        "python": "`python -c pass` (the interpreter)",
    }
    for key, label in labels.items():
        lines.append(f"| {label} | {r[key]['wall_s']:.2f} | {r[key]['cpu_s']:.2f} |")
    s = r["prove_relative"]["slowest_obligation"]
    lines += ["", f"relative reading: obligation {s['number']} takes {s['seconds']:.1f} s "
              f"({s['share']:.0%} of the obligations' time)"]  # fmt: skip
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.start", description=__doc__)
    parser.add_argument("--repeats", type=int, default=DEFAULT_REPEATS)
    parser.add_argument("--json", metavar="OUT", type=Path, help="also write the results here")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    result = run(args.repeats)
    print(format_report(result))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
