"""Mutation testing of the proved functions: every mutant must make ``safeacc prove`` fail.

Usage (``make mutants``)::

    python tools/mutate.py [--workers N] [--out results/mutants] [--only PATTERN] [--list]

It parses the modules the proofs cover (:data:`TARGETS`), and for every mutation site in
their functions makes one mutant at a time:

* a comparison flipped in strictness (< and <=, > and >=) or in direction (< and >,
  <= and >=), == and != swapped;
* + and - swapped;
* ``ops.min`` and ``ops.max`` swapped;
* a float constant moved up (x 1.1, or 0 to +0.1) and down (x 0.9, or 0 to -0.1).

Each mutant is written into a copy of the ``safeacc`` and ``proofs`` packages in a
temporary folder and proved there (``python -m safeacc prove --fail-fast``, on the default
configuration, then on :data:`EXAMPLES` while it survives).  A mutant is
*killed* when ``prove`` fails (a counterexample, unknown or a timeout are all failures,
as they are in CI) or crashes; it *survives* when every configuration is proved.

A mutant the prover does not kill is judged by behaviour, in this order:

* *killed by the checks*: the behaviour checks (:data:`JUDGE_TESTS`, named deterministic
  tests of how the core drives: the levels it climbs, the rates SAFE mode uses, what the
  Switch passes through, the differential and robustness checks) fail on it;
* *equivalent*: its traces on the driving study and a fixed falsification sample
  (:data:`DRIVE_SCRIPT`: every array of every trace, hashed) are byte-identical to the
  unmutated code's, checked by running it;
* *survived* otherwise: it changes how the car drives and nothing catches it, a hole.

A written reason makes no mutant harmless: a survivor must be listed in :data:`OPEN`
(``tools/mutants_open.toml``, the known holes, each with what it changes and the check
it lacks), so a new hole fails CI (exit 1); the report counts each group.  Written by
hand because the maintained mutation tools (mutmut, cosmic-ray) mutate whole files and
judge by a test suite, whereas here the first judge is the prover and the sites are
chosen among the functions it covers.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
TARGETS = {
    "safeacc/core/vmax.py": None,
    "safeacc/core/hybrid.py": None,
    "safeacc/core/uncertainty.py": None,
    "safeacc/core/switch.py": None,
    "safeacc/core/safe_controller.py": None,
    "safeacc/core/braking.py": None,
    "safeacc/core/tracking.py": None,
    # the ACC layer's functions that D1-D6 (proofs/driving.py) are about
    "safeacc/acc/layer.py": (
        "active_request",
        "driver_request",
        "active_selection",
        "inside",
        "envelope_measured",
        "envelope_holds",
        "comfort_limits",
    ),
}
"""Module -> functions to mutate (None: every function and method in it)."""
MODULE_CONSTANTS = {"ROUNDING_MARGIN"}
"""Module-level float constants the proved functions use, mutated like literals."""
SKIP_FUNCTIONS = {
    "from_config",
    "initial_pending",
    "pending_requests",
    "__post_init__",
    "decimal",
    "at_least",
    "at_most",
}
"""Configuration plumbing, not proved logic (its validation is tested elsewhere)."""
READING_FUNCTIONS = {
    ("safeacc/core/safe_controller.py", "bounds"),
    ("safeacc/core/vmax.py", "envelope"),
}
"""Functions with code that the defaults and the paper do not reach: the relative
reading's closing-speed bounds, and the envelope's pieces for a latency of more than
one period that is not a multiple of it.  Their survivors are also proved on
``examples/relative_reading.toml`` (that reading, a 0.15 s latency)."""
READING_EXAMPLE = ROOT / "examples" / "relative_reading.toml"
OPEN = ROOT / "tools" / "mutants_open.toml"
VERDICTS = ("killed", "killed by checks", "equivalent", "survived")
"""The groups of the report, in order (module docstring)."""
JUDGE_TESTS = (
    "tests/core/test_vmax.py",
    "tests/core/test_hybrid.py",
    "tests/core/test_safe_controller.py",
    "tests/core/test_switch.py",
    "tests/core/test_braking.py",
    "tests/control/test_controllers.py",
    "tests/proofs/test_differential.py",
    "tests/sim/test_robust.py",
    "tests/acc/test_layer.py",
)
"""The behaviour checks, the second judge of the prover's survivors: the fast tests of the
core and of the ACC layer (a survivor they kill changes behaviour the proofs do not
claim, such as how high the Safe Controller climbs or how hard SAFE mode brakes)."""
TESTS_TIMEOUT = 120.0
"""[s] of wall time for :data:`JUDGE_TESTS`, and for :data:`DRIVE_SCRIPT`, on one mutant
(about 11 s and 3 s on the unmutated code on one core)."""
DRIVE_SCRIPT = """
import hashlib
import json
import numpy as np
from safeacc.acc.controller import ACCController, script
from safeacc.core.config import Config, load_config
from safeacc.falsify import families, worlds
from safeacc.sim import scenarios
from safeacc.sim.simulation import simulate
from safeacc.sim.world import World
ARRAYS = ("t", "gap", "ego_speed", "ego_accel", "lead_speed", "target_speed",
          "accel_request", "v_max", "v_safe", "v_mpc", "mode", "emergency", "solver_ok")
digest = hashlib.sha256()
def traced(t):
    for name in ARRAYS:
        digest.update(name.encode() + np.ascontiguousarray(getattr(t, name)).tobytes())
    digest.update(repr((t.collided, t.collision_time)).encode())
    return t
out = []
DRIVER = script((0.0, "main_on"), (0.5, "set"), (3.0, "speed_up"))
for cfg in (Config(), load_config("examples/paper.toml")):
    world = World.inside(cfg)
    leads = [
        scenarios.sinusoid(6.0, 20.0, duration=40.0),
        scenarios.with_instant_stop(scenarios.sinusoid(12.0, 10.0, duration=40.0), 20.0),
        scenarios.sudden_brake(12.0, 30.0, 8.0),
    ]
    for lead in leads:
        for controller in ("hybrid", "safe", "acc"):
            ctrl = ACCController(cfg, DRIVER) if controller == "acc" else controller
            t = traced(simulate(ctrl, lead, cfg, world))
            modes = {m: int(np.sum(t.mode == m)) for m in ("mpc", "safe", "vmax")}
            speed, gap = round(float(np.mean(t.ego_speed)), 6), round(float(np.min(t.gap)), 6)
            row = [controller, lead.name, bool(t.collided), speed, int(np.sum(t.emergency))]
            out.append([*row, modes, gap])
            if isinstance(ctrl, ACCController):
                states = [(r.state, r.request, r.take_over, r.fcw) for r in ctrl.records]
                digest.update(repr(states).encode())
cfg = Config()
ctx = families.Context(cfg, (), worlds.params(cfg))
for index in range(16):
    spec = families.sample(0, index, ctx)
    traced(simulate("hybrid", spec.scenario(), cfg, worlds.world(spec, cfg)))
print(json.dumps({"summary": out, "digest": digest.hexdigest()}))
"""
"""How the car drives, for the behaviour judge of the prover's survivors: the Hybrid,
the Safe Controller and the ACC (a driver who engages at once, sets and raises the set
speed; its states, requests, take-over requests and warnings hashed too) on three leads
(a sinusoid, one with an instant stop, a sudden brake), on the defaults in the declared
world and on the paper's idealisation, plus the
Hybrid on the first 16 scenarios of the falsifier's random campaign with seed 0 in the
declared world (every family, a world drawn per scenario).  It prints a summary
(collided, mean speed [m/s], emergency periods, periods per mode, smallest gap [m],
rounded to 1e-6) and the SHA-256 of every array of every trace: a survivor with the same
digest as the unmutated code is *equivalent*; one whose summary differs drives
differently."""
EXAMPLES = [
    ROOT / "examples" / "paper.toml",
    ROOT / "examples" / "realistic_brakes.toml",
    ROOT / "examples" / "bounded_lead.toml",
]
"""Configurations a surviving mutant is also proved on: the idealisation (no latency, a
point lag, the out-of-nominal reach without lag terms) and the declared passenger car
(brakes of 8 m/s^2, a 6 % downhill: the grade's terms, which the flat defaults do not
reach) and the defaults with the car ahead's braking bounded (the room's credit for its
stopping distance, ``vmax.room``, which the others do not reach).
``examples/relative_reading.toml`` (the relative reading, a two-request latency) takes
60-100 s to prove, too long for every survivor in CI: ``--examples all`` adds it and
every other example."""


@dataclass(frozen=True)
class Mutant:
    """One mutation: where it is, what it does, and a stable identity."""

    path: str
    function: str
    line: int
    operator: str
    before: str
    after: str
    index: int
    """Occurrence of this (function, operator, before) in the file, for a stable id."""

    @property
    def ident(self) -> str:
        where = f"{self.path}::{self.function}::{self.operator}"
        return f"{where}::{self.before}->{self.after}#{self.index}"


_FLIP = {
    ast.Lt: (ast.LtE, ast.Gt),
    ast.LtE: (ast.Lt, ast.GtE),
    ast.Gt: (ast.GtE, ast.Lt),
    ast.GtE: (ast.Gt, ast.LtE),
    ast.Eq: (ast.NotEq,),
    ast.NotEq: (ast.Eq,),
}
_SYMBOL = {
    ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!=",
    ast.Add: "+", ast.Sub: "-",
}  # fmt: skip


def _constant_moves(value: float) -> list[tuple[str, float]]:
    if value == 0.0:
        return [("constant up", 0.1), ("constant down", -0.1)]
    return [("constant up", value * 1.1), ("constant down", value * 0.9)]


class _Sites(ast.NodeVisitor):
    """Finds every mutation site (node ids in visiting order) of the target functions."""

    def __init__(self, functions: set[str] | None) -> None:
        self.functions = functions
        self.current: str | None = None
        self.sites: list[tuple[int, str, str, str, str]] = []  # node idx, fn, op, before, after
        self._counter = 0

    def _in_target(self) -> bool:
        if self.current is None or self.current in SKIP_FUNCTIONS:
            return False
        if self.current in MODULE_CONSTANTS:
            return True
        return self.functions is None or self.current in self.functions

    def visit_Assign(self, node: ast.Assign) -> None:
        names = {t.id for t in node.targets if isinstance(t, ast.Name)}
        if self.current is None and names & MODULE_CONSTANTS:
            outer, self.current = self.current, sorted(names & MODULE_CONSTANTS)[0]
            self.generic_visit(node)
            self.current = outer
            return
        self.generic_visit(node)

    def generic_visit(self, node: ast.AST) -> None:
        idx = self._counter
        self._counter += 1
        node._mutation_index = idx  # type: ignore[attr-defined]
        if self._in_target():
            self._collect(idx, node)
        super().generic_visit(node)

    def visit_FunctionDef(self, node: ast.FunctionDef) -> None:
        outer, self.current = self.current, node.name
        self.generic_visit(node)
        self.current = outer

    def visit_AsyncFunctionDef(self, node: ast.AsyncFunctionDef) -> None:  # pragma: no cover
        self.visit_FunctionDef(node)  # type: ignore[arg-type]

    def _collect(self, idx: int, node: ast.AST) -> None:
        fn = self.current or ""
        if isinstance(node, ast.Compare) and len(node.ops) == 1:
            op = type(node.ops[0])
            for new in _FLIP.get(op, ()):
                self.sites.append((idx, fn, "comparison", _SYMBOL[op], _SYMBOL[new]))
        elif isinstance(node, ast.BinOp) and type(node.op) in (ast.Add, ast.Sub):
            new = "-" if isinstance(node.op, ast.Add) else "+"
            self.sites.append((idx, fn, "arithmetic", _SYMBOL[type(node.op)], new))
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr in ("min", "max")
            and isinstance(node.func.value, ast.Name)
            and node.func.value.id == "ops"
        ):
            new = "max" if node.func.attr == "min" else "min"
            self.sites.append((idx, fn, "min/max", node.func.attr, new))
        elif isinstance(node, ast.Constant) and type(node.value) is float:
            for name, moved in _constant_moves(node.value):
                self.sites.append((idx, fn, name, repr(node.value), repr(moved)))


class _Apply(ast.NodeTransformer):
    def __init__(self, target: int, after: str) -> None:
        self.target, self.after = target, after

    def generic_visit(self, node: ast.AST) -> ast.AST:
        node = super().generic_visit(node)
        if getattr(node, "_mutation_index", None) != self.target:
            return node
        inverse = {v: k for k, v in _SYMBOL.items()}
        if isinstance(node, ast.Compare):
            node.ops = [inverse[self.after]()]
        elif isinstance(node, ast.BinOp):
            node.op = inverse[self.after]()
        elif isinstance(node, ast.Call):
            node.func.attr = self.after  # type: ignore[attr-defined]
        elif isinstance(node, ast.Constant):
            node.value = float(self.after)
        return node


def mutants(path: str, functions: set[str] | None) -> list[tuple[Mutant, str]]:
    """Every mutant of ``path`` with its mutated source."""
    source = (ROOT / path).read_text()
    finder = _Sites(functions)
    tree = ast.parse(source)
    finder.visit(tree)
    out: list[tuple[Mutant, str]] = []
    seen: dict[tuple[str, str, str, str], int] = {}
    for idx, fn, op, before, after in finder.sites:
        key = (fn, op, before, after)
        seen[key] = seen.get(key, 0) + 1
        fresh = ast.parse(source)
        _Sites(functions).visit(fresh)  # number the nodes the same way
        mutated = ast.unparse(_Apply(idx, after).visit(fresh))
        node = next(n for n in ast.walk(fresh) if getattr(n, "_mutation_index", -1) == idx)
        line = getattr(node, "lineno", 0)
        out.append((Mutant(path, fn, line, op, before, after, seen[key]), mutated))
    return out


def _prove(workdir: Path, config: Path | None, timeout: float) -> tuple[bool, str]:
    cmd = [sys.executable, "-m", "safeacc", "prove", "--fail-fast", "--jobs", "1"]
    cmd += ["--timeout", str(timeout)]  # one process: the workers are the mutants
    if config is not None:
        cmd += ["--config", str(config)]
    env = dict(os.environ, PYTHONPATH=str(workdir))
    try:
        proc = subprocess.run(
            cmd, cwd=workdir, env=env, capture_output=True, text=True, timeout=30 * timeout
        )
    except subprocess.TimeoutExpired:
        return False, "prove did not finish"
    if proc.returncode == 0:
        return True, "proved"
    lines = [ln for ln in proc.stdout.splitlines() if "FAIL" in ln]
    if lines:
        return False, lines[0].split()[0] + " " + " ".join(lines[0].split()[-3:-1])
    return False, (proc.stderr.strip().splitlines() or ["crashed"])[-1][:160]


def _drives(workdir: Path) -> dict[str, Any] | str:
    """:data:`DRIVE_SCRIPT`'s output for the code in ``workdir``, or the error."""
    env = dict(os.environ, PYTHONPATH=str(workdir))
    try:
        proc = subprocess.run(
            [sys.executable, "-c", DRIVE_SCRIPT], cwd=workdir, env=env, capture_output=True,
            text=True, timeout=TESTS_TIMEOUT,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        return f"did not finish in {TESTS_TIMEOUT:.0f} s"
    if proc.returncode != 0:
        return "crashed: " + (proc.stderr.strip().splitlines() or ["?"])[-1][:160]
    result: dict[str, Any] = json.loads(proc.stdout)
    return result


def _tests(workdir: Path) -> bool:
    """True when the behaviour checks pass on the mutant within :data:`TESTS_TIMEOUT` (a
    check that does not finish fails, as it would in CI)."""
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *JUDGE_TESTS]
    env = dict(os.environ, PYTHONPATH=str(workdir))
    try:
        proc = subprocess.run(
            cmd, cwd=workdir, env=env, capture_output=True, text=True, timeout=TESTS_TIMEOUT
        )
    except subprocess.TimeoutExpired:
        return False
    return proc.returncode == 0


def _copy_tree(work: Path) -> None:
    for folder in ("safeacc", "proofs", "tests", "examples", "monitor", "can_bridge"):
        shutil.copytree(
            ROOT / folder,
            work / folder,
            symlinks=True,  # safeacc/proofs, monitor, can_bridge link to the folders
            ignore=shutil.ignore_patterns("__pycache__"),
        )
    shutil.copy(ROOT / "pyproject.toml", work / "pyproject.toml")


def baseline_drive() -> dict[str, Any] | str:
    """:data:`DRIVE_SCRIPT`'s summary for the unmutated code."""
    with tempfile.TemporaryDirectory(prefix="safeacc-baseline-") as tmp:
        _copy_tree(Path(tmp))
        return _drives(Path(tmp))


def run_one(
    mutant: Mutant,
    source: str,
    timeout: float,
    examples: list[Path],
    baseline: dict[str, Any],
) -> dict[str, object]:
    """Prove one mutant on the default configuration and ``examples``; a survivor is then
    judged by the behaviour checks (:data:`JUDGE_TESTS`) and, when they pass, by its
    traces (:data:`DRIVE_SCRIPT` against ``baseline``): equivalent or survived."""
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="safeacc-mutant-") as tmp:
        work = Path(tmp)
        _copy_tree(work)
        (work / mutant.path).write_text(source)
        verdict = "survived"
        detail = ""
        reading = (mutant.path, mutant.function) in READING_FUNCTIONS
        if reading and READING_EXAMPLE not in examples:
            examples = [*examples, READING_EXAMPLE]
        for config in (None, *examples):
            proved, detail = _prove(work, config, timeout)
            if not proved:
                name = "defaults" if config is None else config.name
                verdict, detail = "killed", f"{name}: {detail}"
                break
        drives_differently = None
        if verdict == "survived" and not _tests(work):
            verdict, detail = "killed by checks", "a behaviour check failed"
        elif verdict == "survived":
            drive = _drives(work)
            same = isinstance(drive, dict) and drive["digest"] == baseline["digest"]
            drives_differently = not isinstance(drive, dict) or (
                drive["summary"] != baseline["summary"]
            )
            if same:
                verdict, detail = "equivalent", "every trace byte-identical"
            else:
                detail = "traces differ" + (" (drives differently)" if drives_differently else "")
    return {
        **asdict(mutant),
        "id": mutant.ident,
        "verdict": verdict,
        "detail": detail,
        "drives_differently": drives_differently,
        "seconds": round(time.perf_counter() - start, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "mutants")
    parser.add_argument(
        "--only",
        action="append",
        default=None,
        help="only mutants whose id contains this (repeatable: any of them)",
    )
    parser.add_argument("--timeout", type=float, default=60.0, help="z3 seconds per obligation")
    parser.add_argument("--list", action="store_true", help="list the mutants and stop")
    parser.add_argument(
        "--examples",
        choices=("paper", "all"),
        default="paper",
        help="configurations a survivor is proved on besides the defaults (default: paper)",
    )
    args = parser.parse_args(argv)
    todo = [
        (m, src)
        for path, fns in TARGETS.items()
        for m, src in mutants(path, fns)
        if args.only is None or any(part in m.ident for part in args.only)
    ]
    if args.list:
        for m, _ in todo:
            print(f"{m.path}:{m.line} {m.ident}")
        print(f"{len(todo)} mutants")
        return 0
    known = tomllib.loads(OPEN.read_text()).get("open", {}) if OPEN.exists() else {}
    start = time.perf_counter()
    baseline = baseline_drive()
    if not isinstance(baseline, dict):
        print(f"the unmutated code's drive study failed: {baseline}")
        return 1
    with ThreadPoolExecutor(max_workers=args.workers) as pool:
        examples = EXAMPLES if args.examples == "paper" else sorted(ROOT.glob("examples/*.toml"))
        results = list(
            pool.map(lambda ms: run_one(ms[0], ms[1], args.timeout, examples, baseline), todo)
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "mutants.json").write_text(json.dumps(results, indent=1))
    groups = {v: [r for r in results if r["verdict"] == v] for v in VERDICTS}
    print(f"{len(results)} mutants in {time.perf_counter() - start:.0f} s: "
          + ", ".join(f"{len(rs)} {v}" for v, rs in groups.items()))  # fmt: skip
    for r in groups["equivalent"]:
        print(f"  equivalent {r['path']}:{r['line']} {r['id']}")
    for r in groups["survived"]:
        drives = " DRIVES DIFFERENTLY" if r["drives_differently"] else ""
        print(f"  survivor {r['path']}:{r['line']} {r['id']}{drives}")
        print(f"    {known.get(r['id'], 'NOT LISTED: a new hole')}")
    new = [r for r in groups["survived"] if r["id"] not in known]
    if new:
        print(f"{len(new)} survivor(s) not in {OPEN.relative_to(ROOT)}: a new hole")
    # a listed hole that no longer survives (killed now, or gone) is a stale entry: the
    # list must say what is open today, so it fails too (only on a run of every mutant)
    survivors = {r["id"] for r in groups["survived"]}
    stale = [] if args.only is not None else sorted(set(known) - survivors)
    for ident in stale:
        print(f"  stale entry in {OPEN.relative_to(ROOT)}: {ident} no longer survives")
    return 1 if new or stale else 0


if __name__ == "__main__":
    sys.exit(main())
