"""The README's table of issue 17's targets, from the JSON of one ``make bench`` run.

``python -m benchmarks.readme --dir results/bench [--readme README.md]`` reads
``controllers.json`` (:mod:`benchmarks.controllers`), ``batch.json``
(:mod:`benchmarks.batch`) and ``start.json`` (:mod:`benchmarks.start`) from ``--dir``
and replaces the README's text between the lines :data:`BEGIN` and :data:`END` with the
table: one row per target, its measured figure, the baseline of the same run it is
compared with, the ratio, met or not, the load average and the CPU time of the
measurement.  Nothing is written when a file is missing or the markers are not there.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

BEGIN = "<!-- benchmarks.readme: begin -->"
END = "<!-- benchmarks.readme: end -->"
FILES = ("controllers", "batch", "start")


def _load(meta: dict[str, Any]) -> str:
    start, end = meta.get("loadavg_start") or [], meta.get("loadavg_end") or []
    return f"{start[0]:.1f} -> {end[0]:.1f}" if start and end else "n/a"


def _met(ok: bool) -> str:
    return "**met**" if ok else "not met"


def rows(c: dict[str, Any], b: dict[str, Any], s: dict[str, Any]) -> list[list[str]]:
    """[target, measured, baseline, ratio, met, load, CPU] per target."""
    mpc, ctl = c["mpc"], c["controllers"]
    cp, daqp, cvx, cpu = mpc["compiled"], mpc["daqp"], mpc["cvxopt"], mpc["cpu_s"]
    r = mpc["ratios"]
    c_load = _load(c["meta"])
    hy, hy_daqp = ctl["hybrid_step_compiled"], ctl["hybrid_step"]
    t, base = b["target"], b["baseline"]
    per_cpu = b["ratios"]["batched_over_one_by_one_per_cpu"]
    warm, with_start = b["target_warm"], b["ratios"]["batched_with_start_over_one_by_one_per_cpu"]
    largest = max(b["sizes"], key=lambda x: x["scenarios"]) if b.get("sizes") else None
    kib = largest["traced_peak_mib"] * 1024 / largest["scenarios"] if largest else float("nan")
    b_load = _load(b["meta"])
    pd, pr = s["prove_default"], s["prove_relative"]
    s_load = _load(s["meta"])
    slow = pr["slowest_obligation"]
    out = [
        ["MPC step, median <= 2.5 µs", f"{cp['median_us']:.2f} µs ({cp['solver_name']})",
         f"DAQP `MPC.solve` {daqp['median_us']:.2f} µs",
         f"{r['daqp_over_compiled']['median']:.1f}x",
         _met(cp["median_us"] <= 2.5), c_load,
         f"{1e6 * cpu['compiled'] / mpc['steps']:.2f} / {1e6 * cpu['daqp'] / mpc['steps']:.2f} µs "
         "mean a step (compiled / DAQP, clock reads included)"],
        ["MPC step, p99 <= 10 µs", f"{cp['p99_us']:.2f} µs", f"DAQP {daqp['p99_us']:.2f} µs",
         f"{r['daqp_over_compiled']['p99']:.1f}x", _met(cp["p99_us"] <= 10.0), c_load, ""],
        [">= 150x cvxopt (median)", f"{cp['median_us']:.2f} µs",
         f"cvxopt `qp`, cold, {cvx['median_us']:.0f} µs",
         f"{r['cvxopt_over_compiled']['median']:.0f}x",
         _met(r["cvxopt_over_compiled"]["median"] >= 150.0), c_load,
         f"cvxopt {1e6 * cpu['cvxopt'] / mpc['steps']:.0f} µs mean a step"],
        ["equal to DAQP within 1e-9", f"max abs(u0 diff) {cp['vs_daqp']['max']:.1e} m/s²",
         f"DAQP on the same {cp['vs_daqp']['steps']} steps", "",
         _met(cp["vs_daqp"]["max"] <= 1e-9), "", f"{cp['fallbacks']} DAQP fallbacks"],
        ["Hybrid step, median <= 8 µs", f"{hy['median_us']:.1f} µs (compiled MPC and decision)",
         f"Hybrid on DAQP {hy_daqp['median_us']:.1f} µs",
         f"{hy_daqp['median_us'] / hy['median_us']:.2f}x", _met(hy["median_us"] <= 8.0), c_load,
         f"{1e6 * ctl['cpu_s']['hybrid_step_compiled'] / mpc['steps']:.1f} µs mean a step"],
        ["batched >= 25x one by one per CPU-second",
         f"{warm['per_cpu_minute']:,.0f} scenarios per CPU-minute on warm workers (QP "
         f"{t['qp'].get('method', '?')})",
         f"one by one {base['parallel_per_cpu_minute']:,.0f} per CPU-minute on warm workers",
         f"{per_cpu:.1f}x", _met(per_cpu >= 25.0), b_load,
         f"{warm['work_cpu_seconds']:.1f} s for {warm['scenarios']:,}; the workers' start "
         f"{warm['start_cpu_seconds']:.1f} s more (with it {with_start:.1f}x)"],
        [">= 60,000 sixty-second scenarios per minute (2 cores)",
         f"{t['per_minute']:,.0f} per minute on {t['workers']} workers",
         f"one by one {base['parallel_per_minute']:,.0f} on {base['parallel_workers']}",
         f"{b['ratios']['batched_workers_over_parallel_one_by_one']:.1f}x",
         _met(t["per_minute"] >= 60_000), b_load, ""],
        *_compiled_decide_row(b, b_load),
        ["memory <= 5 KiB per scenario",
         f"{kib:.1f} KiB (traced peak, batch of {largest['scenarios'] if largest else '?'})",
         "", "", _met(kib <= 5.0), b_load, ""],
        ["`safeacc prove` (defaults) <= 1.5 s wall", f"{pd['wall_s']:.2f} s",
         f"imports alone {s['import_prove']['wall_s']:.2f} s, python {s['python']['wall_s']:.2f} s",
         "", _met(pd["wall_s"] <= 1.5), s_load, f"{pd['cpu_s']:.2f} s"],
        ["relative reading <= 10 s", f"{pr['wall_s']:.1f} s", f"obligation {slow['number']}: "
         f"{slow['seconds']:.1f} s ({slow['share']:.0%})", "", _met(pr["wall_s"] <= 10.0), s_load,
         f"{pr['cpu_s']:.1f} s"],
    ]  # fmt: skip
    return out


def _compiled_decide_row(b: dict[str, Any], load: str) -> list[list[str]]:
    """The 60,000 a minute again with ``control.decide = "compiled"`` (none without numba)."""
    tc = b.get("target_compiled_decide")
    if tc is None:
        return []
    base = b["baseline"]
    return [[
        "the same, `control.decide = \"compiled\"`",
        f"{tc['per_minute']:,.0f} per minute on {tc['workers']} workers",
        f"one by one {base['parallel_per_minute']:,.0f} on {base['parallel_workers']} (python)",
        f"{tc['per_minute'] / base['parallel_per_minute']:.1f}x",
        _met(tc["per_minute"] >= 60_000), load,
        f"{tc['cpu_seconds']:.1f} s for {tc['scenarios']:,}",
    ]]  # fmt: skip


def table(c: dict[str, Any], b: dict[str, Any], s: dict[str, Any]) -> str:
    head = ["target (issue 17)", "measured", "baseline (same run)", "ratio", "",
            "load avg start -> end", "CPU time"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(row) + " |" for row in rows(c, b, s)]
    quick = any(d["meta"].get("quick") for d in (c, b))
    lines += [
        "",
        f"Sizes of this run: {c['mpc']['steps']} MPC steps, fastest of {c['mpc']['repeats']}; "
        f"{b['target']['scenarios']:,} batched scenarios against {b['baseline']['scenarios']} "
        f"one by one; `safeacc prove` fastest of {s['meta']['repeats']}"
        f"{' (--quick: figures not meaningful)' if quick else ''}. Wall times on a shared "
        "2-core machine: read them with the load and the CPU time; ratios are within one run.",
    ]
    return "\n".join(lines)


def replace_section(text: str, body: str) -> str:
    """``text`` with the lines between BEGIN and END replaced by ``body``."""
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f"the README needs one {BEGIN!r} line before one {END!r} line")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{body}\n{END}{tail}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.readme", description=__doc__)
    parser.add_argument("--dir", type=Path, default=Path("results/bench"))
    parser.add_argument("--readme", type=Path, default=Path("README.md"))
    args = parser.parse_args(argv)
    data = {}
    for name in FILES:
        path = args.dir / f"{name}.json"
        if not path.is_file():
            print(f"benchmarks.readme: error: {path} is missing", file=sys.stderr)
            return 2
        data[name] = json.loads(path.read_text())
    try:
        text = replace_section(args.readme.read_text(), table(*(data[n] for n in FILES)))
    except (ValueError, KeyError, FileNotFoundError) as exc:
        print(f"benchmarks.readme: error: {exc}", file=sys.stderr)
        return 2
    args.readme.write_text(text)
    print(f"benchmarks.readme: {args.readme} updated from {args.dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
