"""The package's import graph: one way through, no cycles.

Every import of every module of ``safeacc`` counts, the ones inside functions (lazy) and
under ``if TYPE_CHECKING:`` too, read from the source with :mod:`ast`.  The arrows go
cli -> paper / falsify -> sim -> control -> core; monitor and can_bridge build on core
(the monitor on control and sim too), proofs on all of them (it proves the monitor's
glue), and nothing under them imports them back.
"""

from __future__ import annotations

import ast
import os
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "safeacc"

MAY_IMPORT: dict[str, set[str]] = {
    "core": set(),
    "control": {"core"},
    "sim": {"core", "control"},
    "falsify": {"core", "control", "sim", "acc"},  # the ACC with a scripted driver
    "paper": {"core", "control", "sim"},
    "learn": {"core", "control", "sim", "falsify", "paper"},  # the environment, training, study
    # the ISO 15622 layer over the proved Switch; its study (acc.study) replays on the bus
    # like paper's studies, so the acc folder and monitor depend on each other (no module
    # cycle: monitor.driver imports acc's layer, acc.study the monitor)
    "acc": {"core", "control", "sim", "paper", "monitor", "can_bridge"},
    "can_bridge": {"core"},
    "proofs": {"core", "control", "sim", "monitor", "can_bridge", "acc"},  # their glue too
    "monitor": {"core", "control", "sim", "can_bridge", "acc"},  # it runs the ACC
    "cli": {
        "core",
        "control",
        "sim",
        "falsify",
        "paper",
        "proofs",
        "monitor",
        "can_bridge",
        "acc",
        "learn",
    },
}
"""Per subpackage, the other subpackages its modules may import.  ``safeacc`` itself (the
lazy public names) and ``safeacc.data`` (standard library only) may be imported by any."""
ANYONE = {"", "data"}
"""The subpackage part of ``safeacc`` and ``safeacc.data``: importable from anywhere."""


def module_name(path: Path) -> str:
    parts = ["safeacc", *path.relative_to(ROOT).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    """Every module of the package, by name (the linked proofs/, monitor/, can_bridge/
    folders as safeacc.*)."""
    found = {}
    for folder, _, files in os.walk(ROOT, followlinks=True):
        for file in files:
            if file.endswith(".py"):
                path = Path(folder) / file
                found[module_name(path)] = path
    return dict(sorted(found.items()))


MODULES = modules()


def _resolve(module: str, level: int, importer: str, is_package: bool) -> str:
    if not level:
        return module
    base = importer.split(".") if is_package else importer.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join([*base, module] if module else base)


def imports(name: str) -> Iterator[str]:
    """The modules of ``safeacc`` (and any other top-level names) ``name`` imports."""
    path = MODULES[name]
    tree = ast.parse(path.read_text(), str(path))
    is_package = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node.module or "", node.level, name, is_package)
            if base == "__future__":
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                yield sub if sub in MODULES else base


def graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports (a package means its ``__init__``)."""
    return {
        name: {target for target in imports(name) if target in MODULES and target != name}
        for name in MODULES
    }


def subpackage(module: str) -> str:
    """The layer of ``module``: its subpackage; an entry point (a package's ``__main__``,
    run as ``python -m``, never imported: ``python -m safeacc.monitor`` starts the monitor
    without the other commands) is the command line's wherever it lives."""
    parts = module.split(".")
    if parts[-1] == "__main__":
        return "cli"
    return parts[1] if len(parts) > 1 else ""


def test_nothing_imports_an_entry_point() -> None:
    wrong = [(m, t) for m, targets in graph().items() for t in targets if t.endswith("__main__")]
    assert not wrong, wrong


def test_every_module_is_found() -> None:
    for name in (
        "safeacc.core.vmax",
        "safeacc.proofs.registry",
        "safeacc.monitor.loop",
        "safeacc.can_bridge.codec",
        "safeacc.sim.batch.simulation",
        "safeacc.cli.main",
    ):
        assert name in MODULES  # fmt: skip
    assert "safeacc.core.config" in graph()["safeacc.core.hybrid"]


def test_the_old_top_level_names_are_not_imported() -> None:
    old = {"proofs", "monitor", "can_bridge"}
    wrong = [(m, t) for m in MODULES for t in imports(m) if t.split(".")[0] in old]
    assert not wrong, f"import them as safeacc.*: {wrong}"


def test_the_arrows_go_one_way() -> None:
    wrong = []
    for module, targets in graph().items():
        mine = subpackage(module)
        allowed = MAY_IMPORT.get(mine)
        if allowed is None or mine in ANYONE:
            continue  # safeacc/__init__, safeacc.data, a subpackage not in MAY_IMPORT
        for target in targets:
            theirs = subpackage(target)
            if theirs != mine and theirs not in ANYONE and theirs not in allowed:
                wrong.append(f"{module} -> {target}")
    assert not wrong, "imports against the layering:\n" + "\n".join(sorted(wrong))


def strongly_connected(edges: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's strongly connected components of more than one module (or a self-loop)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_strongly_connected_finds_a_cycle() -> None:
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert strongly_connected(edges) == [{"a", "b", "c"}]
    assert strongly_connected({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles() -> None:
    cycles = strongly_connected(graph())
    assert not cycles, "import cycles:\n" + "\n".join(", ".join(sorted(c)) for c in cycles)


def test_inside_a_subpackage_names_come_from_their_module() -> None:
    """A module imports a sibling's name from the sibling, not from the package's
    ``__init__`` (which would tie the package's import order to its users)."""
    wrong = []
    for name, path in MODULES.items():
        package = name.rsplit(".", 1)[0] if path.name != "__init__.py" else name
        if package == "safeacc":
            continue  # safeacc/__init__ and __main__: the public names, lazily
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and not node.level and node.module == package:
                wrong += [
                    f"{name}: from {package} import {a.name}"
                    for a in node.names
                    if f"{package}.{a.name}" not in MODULES
                ]
    assert not wrong, "\n".join(wrong)
