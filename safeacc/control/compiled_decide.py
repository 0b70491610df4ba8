"""The compiled decision (``control.decide = "compiled"``): a numba twin of
:func:`safeacc.core.hybrid.decide`, generated from that very function by tracing it.

The proofs run ``decide`` on z3 terms and the controllers on floats, both through the
:class:`~safeacc.core.numeric.Ops` interface.  This module runs it a third time, on
:class:`TraceOps`: each operation on a traced value appends one line of straight-line
Python (``t12 = _min(t7, t11)``), each configuration constant becomes a literal (its
``repr``, exact), and the result is one function of the inputs that numba compiles.  So
nothing is written twice: a change of ``decide``, v_max, the Switch or the automaton
changes the generated code with it, and a traced value that reaches Python control flow
(an ``if`` on a measurement, which the Ops rules forbid) stops the generation with a
``TypeError`` instead of freezing one branch.

Why it is faithful, operation by operation: on floats :class:`~safeacc.core.numeric.FloatOps`
already evaluates both sides of every ``ite`` (they are arguments of a call), so the
straight-line code computes what the float path computes, in the same order, with the
same IEEE operations (numba without ``fastmath``: no reassociation, no fused
multiply-add); ``min`` and ``max`` keep FloatOps' NaN rule; the one lazy operation,
``cases``, becomes the same chain of ``ite`` the proofs use (every body evaluated, the
one of the index selected).  The float path's refusals stay Python: :class:`CompiledDecide`
checks each input with ``FloatOps.finite`` (the same names and messages) and the level's
range before the call.  What is *not* proved is the equality itself: it is tested, bit
for bit, on random inputs across configurations and on closed-loop simulations
(``tests/control/test_compiled_decide.py``).

The generated module is written to ``$SAFEACC_CACHE`` (default
``~/.cache/safeacc/decide``), named by the hash of its source, and compiled with
``cache=True``, so a configuration compiles once per machine (about 2-4 s), and a later
process loads it.  The folder keeps one module per configuration (with numba's files,
about 0.2 MB each), the :data:`CACHE_KEEP` most recently written or loaded: writing a
new one removes the least recently used beyond them, numba's files with them.  Numba is
imported only by the generated module: neither ``safeacc``'s start nor the float path
pays for it.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.util
import math
import operator
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.core import hybrid
from safeacc.core.config import Config
from safeacc.core.hybrid import Decision, DecisionParams
from safeacc.core.numeric import FLOAT
from safeacc.core.numpy_ops import NUMPY
from safeacc.core.uncertainty import Bounds, Measured

_FOLD: dict[str, Callable[[Any, Any], Any]] = {
    "+": operator.add, "-": operator.sub, "*": operator.mul, "/": operator.truediv,
    "<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge,
    "==": operator.eq, "!=": operator.ne,
}  # fmt: skip


def _binary(symbol: str, reflected: bool = False) -> Callable[[Traced, Any], Any]:
    """The operator method ``symbol`` of :class:`Traced` (``reflected``: ``__radd__`` and
    the like, the traced value on the right)."""

    def method(self: Traced, other: Any) -> Any:
        a, b = (other, self) if reflected else (self, other)
        return self.graph.binop(symbol, a, b)

    return method


class Traced:
    """A value of the traced function: the name of the line that computes it."""

    __slots__ = ("graph", "name")

    def __init__(self, graph: Graph, name: str) -> None:
        self.graph, self.name = graph, name

    def __bool__(self) -> bool:
        raise TypeError(
            "a traced value reached Python control flow (use ops.ite / ops.and_ / ops.or_)"
        )

    def __neg__(self) -> Any:
        return self.graph.line(f"(-{self.name})")

    # One line of code per operator (a binary operation: Graph.binop; reflected: the
    # constant on the left).
    __add__, __radd__ = _binary("+"), _binary("+", reflected=True)
    __sub__, __rsub__ = _binary("-"), _binary("-", reflected=True)
    __mul__, __rmul__ = _binary("*"), _binary("*", reflected=True)
    __truediv__, __rtruediv__ = _binary("/"), _binary("/", reflected=True)
    __lt__, __le__, __gt__, __ge__ = _binary("<"), _binary("<="), _binary(">"), _binary(">=")
    __eq__, __ne__ = _binary("=="), _binary("!=")
    __hash__ = object.__hash__


def _literal(x: Any) -> str:
    """A constant of the trace as Python source (exact: ``repr`` of a float round-trips)."""
    if isinstance(x, bool):
        return repr(x)
    if isinstance(x, int | float):
        return repr(float(x))
    raise TypeError(f"cannot trace a constant of type {type(x).__name__}: {x!r}")


class Graph:
    """The straight-line code of one trace: its lines, each computed once (an expression
    seen before returns the same value)."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self._seen: dict[str, Traced] = {}

    def ref(self, x: Any) -> str:
        return x.name if isinstance(x, Traced) else _literal(x)

    def line(self, expr: str) -> Traced:
        if expr not in self._seen:
            value = Traced(self, f"t{len(self.lines)}")
            self.lines.append(f"{value.name} = {expr}")
            self._seen[expr] = value
        return self._seen[expr]

    def binop(self, op: str, a: Any, b: Any) -> Any:
        if not isinstance(a, Traced) and not isinstance(b, Traced):
            return _FOLD[op](a, b)  # both constants: what the float path computes
        return self.line(f"({self.ref(a)} {op} {self.ref(b)})")


class TraceOps:
    """:class:`~safeacc.core.numeric.Ops` that records the operations (module docstring);
    on two constants each operation is FloatOps' own."""

    def __init__(self, graph: Graph) -> None:
        self.g = graph

    def ite(self, cond: Any, then: Any, other: Any) -> Any:
        if not isinstance(cond, Traced):
            return FLOAT.ite(cond, then, other)
        return self.g.line(f"({self.g.ref(then)} if {cond.name} else {self.g.ref(other)})")

    def min(self, a: Any, b: Any) -> Any:
        if not isinstance(a, Traced) and not isinstance(b, Traced):
            return FLOAT.min(a, b)
        return self.g.line(f"_min({self.g.ref(a)}, {self.g.ref(b)})")

    def max(self, a: Any, b: Any) -> Any:
        if not isinstance(a, Traced) and not isinstance(b, Traced):
            return FLOAT.max(a, b)
        return self.g.line(f"_max({self.g.ref(a)}, {self.g.ref(b)})")

    def sqrt(self, x: Any) -> Any:
        if not isinstance(x, Traced):
            return FLOAT.sqrt(x)
        return self.g.line(f"math.sqrt({x.name})")

    def _join(self, word: str, absorbing: bool, conds: Sequence[Any]) -> Any:
        if any(c is absorbing for c in conds if not isinstance(c, Traced)):
            return absorbing
        traced = [c for c in conds if isinstance(c, Traced)]
        if not traced:
            return not absorbing
        if len(traced) == 1:
            return traced[0]
        return self.g.line("(" + f" {word} ".join(c.name for c in traced) + ")")

    def and_(self, *conds: Any) -> Any:
        return self._join("and", False, conds)

    def or_(self, *conds: Any) -> Any:
        return self._join("or", True, conds)

    def not_(self, cond: Any) -> Any:
        if not isinstance(cond, Traced):
            return FLOAT.not_(cond)
        return self.g.line(f"(not {cond.name})")

    def cases(self, index: Any, count: int, body: Callable[[int], Any]) -> Any:
        if not isinstance(index, Traced):
            return FLOAT.cases(index, count, body)
        out = body(count - 1)
        for i in range(count - 2, -1, -1):
            out = self.ite(index == i, body(i), out)
        return out

    def finite(self, x: Any, name: str) -> Any:
        return x  # checked in Python before the call (CompiledDecide)


_HEADER = '''"""Generated by safeacc.control.compiled_decide from safeacc.core.hybrid.decide
(do not edit: it is written again from the function it traces)."""
import math

import numba


@numba.njit(inline="always")
def _min(a, b):
    return a if a <= b else (b if b < a else math.nan)


@numba.njit(inline="always")
def _max(a, b):
    return a if a >= b else (b if b > a else math.nan)


@numba.njit(cache=True, nogil=True, error_model="numpy")
'''


_FLAGS = (5, 11)
"""The flattened Decision's truth values (emergency, inside); the rest are numbers."""
_NUMBERS = tuple(i for i in range(13) if i not in _FLAGS)


def source(p: DecisionParams) -> str:
    """The generated module for ``p``: one function ``decide(level, u0, ..., gap, speed,
    accel, lead_speed, v_mpc, u_mpc, mpc_ok, age)`` returning the fields of a
    :class:`~safeacc.core.hybrid.Decision` flattened (the bounds' four in place of one)."""
    g = Graph()
    ops = TraceOps(g)
    n = p.vmax.pending_count
    names = ["level", *[f"u{i}" for i in range(n)], *Measured._fields, "v_mpc", "u_mpc",
             "mpc_ok", "age"]  # fmt: skip
    x = {name: Traced(g, name) for name in names}
    d = hybrid.decide(
        p, x["level"], tuple(x[f"u{i}"] for i in range(n)),
        Measured(*(x[f] for f in Measured._fields)), x["v_mpc"], x["u_mpc"], x["mpc_ok"],
        ops, age=x["age"],
    )  # fmt: skip
    outputs = [*d[:7], *d.bounds, d.inside, d.proposal]
    body = [f"def decide({', '.join(names)}):", *(f"    {line}" for line in g.lines)]
    body.append(f"    return ({', '.join(g.ref(o) for o in outputs)},)")
    pending = "".join(f"pending[i, {j}], " for j in range(n))
    rows = [
        "", "",
        '@numba.njit(cache=True, nogil=True, error_model="numpy")',
        "def decide_rows(level, pending, gap, ego_speed, ego_accel, lead_speed, v_mpc, u_mpc,",
        "                mpc_ok, age, out, flags):",
        "    for i in range(gap.shape[0]):",
        f"        r = decide(level[i], {pending}gap[i], ego_speed[i], ego_accel[i],",
        "                   lead_speed[i], v_mpc[i], u_mpc[i], mpc_ok[i], age[i])",
        *(f"        out[i, {k}] = r[{j}]" for k, j in enumerate(_NUMBERS)),
        *(f"        flags[i, {k}] = r[{j}]" for k, j in enumerate(_FLAGS)),
    ]  # fmt: skip
    return _HEADER + "\n".join(body + rows) + "\n"


def cache_dir() -> Path:
    """Where the generated modules live: ``$SAFEACC_CACHE``, else ``~/.cache/safeacc/decide``."""
    root = os.environ.get("SAFEACC_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "safeacc" / "decide"


CACHE_KEEP = 64
"""Generated modules the cache folder keeps (module docstring): about 13 MB with numba's
files."""


def _module_file(text: str) -> Path:
    """The module's file, written once (atomically: parallel processes may race) and its
    time of use renewed; in a temporary folder when the cache is not writable (then
    numba compiles it each time).  Writing one prunes the folder (:func:`prune`)."""
    name = f"decide_{hashlib.sha256(text.encode()).hexdigest()[:20]}.py"
    for folder in (cache_dir(), Path(tempfile.gettempdir()) / "safeacc-decide"):
        path = folder / name
        try:
            if path.is_file() and path.read_text() == text:
                os.utime(path)  # used: the last to be pruned
            else:
                folder.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
                with os.fdopen(fd, "w") as f:
                    f.write(text)
                os.replace(tmp, path)
                prune(folder)
            return path
        except OSError:
            continue
    raise OSError(f"cannot write the compiled decision's module {name}")


def prune(folder: Path, keep: int = CACHE_KEEP) -> int:
    """Remove the generated modules of ``folder`` beyond the ``keep`` most recently used
    (by modification time: written, or renewed when loaded), each with numba's index and
    object files (``__pycache__/<module>.*``); the number removed.  A file another process
    removed first is skipped."""
    used = []
    for path in folder.glob("decide_*.py"):
        with contextlib.suppress(OSError):
            used.append((path.stat().st_mtime, path))
    used.sort(reverse=True)
    for _, path in used[keep:]:
        for f in (path, *(folder / "__pycache__").glob(f"{path.stem}.*")):
            with contextlib.suppress(OSError):
                f.unlink()
    return max(len(used) - keep, 0)


_LOADED: dict[Path, tuple[Callable[..., tuple[Any, ...]], Callable[..., None]]] = {}


def _load(path: Path) -> tuple[Callable[..., tuple[Any, ...]], Callable[..., None]]:
    """The generated module's ``decide`` and ``decide_rows``, imported once a process."""
    if path not in _LOADED:
        spec = importlib.util.spec_from_file_location(f"safeacc_generated_{path.stem}", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # numba's disk cache imports it by name
        spec.loader.exec_module(module)
        _LOADED[path] = module.decide, module.decide_rows
    return _LOADED[path]


_DECISION, _BOUNDS = Decision._make, Bounds._make  # tuple.__new__: no keyword handling


class CompiledDecide:
    """``hybrid.decide`` for one :class:`DecisionParams`, compiled (module docstring):
    called as ``decide(level, pending, m, v_mpc, u_mpc, mpc_ok, age)``, with FloatOps'
    refusals (a non-finite input, a level outside the ladder: ``ValueError``)."""

    def __init__(self, p: DecisionParams) -> None:
        self.params = p
        self.path = _module_file(source(p))
        self._fn, self._rows = _load(self.path)
        self._levels = len(p.ladder.levels)

    def __call__(
        self,
        level: int,
        pending: Sequence[float],
        m: Measured,
        v_mpc: float,
        u_mpc: float,
        mpc_ok: bool,
        age: float = 0.0,
    ) -> Decision:
        gap, speed, accel, lead_speed = m
        try:  # the common case in one test: floats (not bools, not ints), all finite
            plain = (
                isinstance(gap, float) and isinstance(speed, float) and isinstance(accel, float)
                and isinstance(lead_speed, float) and isinstance(v_mpc, float)
                and isinstance(u_mpc, float) and isinstance(age, float)
                and all(isinstance(u, float) for u in pending)
                and math.isfinite(gap + speed + accel + lead_speed + v_mpc + u_mpc + age
                                  + sum(pending))
            )  # fmt: skip
        except TypeError:
            plain = False
        if not plain:
            self._refuse(level, pending, m, v_mpc, u_mpc, age)
        if not 0 <= level < self._levels:  # FloatOps.cases, then vmax.envelope
            raise ValueError(f"index {level} is outside range({self._levels})")
        v = self.params.vmax
        if len(pending) != v.pending_count:
            raise ValueError(
                f"{v.pending_count} pending requests expected (latency {v.latency} s, "
                f"period {v.period} s), got {len(pending)}"
            )
        r = self._fn(  # level and mpc_ok converted: one compiled signature
            float(level), *pending, gap, speed, accel, lead_speed, v_mpc, u_mpc, bool(mpc_ok), age
        )
        return _DECISION((
            int(r[0]), r[1], r[2], r[3], int(r[4]), r[5], r[6], _BOUNDS(r[7:11]), r[11], r[12]
        ))  # fmt: skip

    def rows(
        self,
        level: np.ndarray,
        pending: Sequence[np.ndarray],
        m: Measured,
        v_mpc: np.ndarray,
        u_mpc: np.ndarray,
        mpc_ok: np.ndarray,
        age: float = 0.0,
    ) -> Decision:
        """``hybrid.decide`` on arrays, one row a scenario (the batched simulators' call
        with :data:`~safeacc.core.numpy_ops.NUMPY`): a :class:`Decision` of arrays, the
        level and the mode as integers.  An input that is not finite everywhere goes to
        ``decide`` on numpy itself, which refuses it with its own message."""
        numbers = np.broadcast_arrays(*m, v_mpc, u_mpc, age, *pending)
        gap, speed, accel, lead, v, u, a = (np.ascontiguousarray(x, dtype=float)
                                            for x in numbers[:7])  # fmt: skip
        flat = np.stack([gap, speed, accel, lead, v, u, a, *numbers[7:]])
        if not np.isfinite(flat).all():
            return hybrid.decide(self.params, level, pending, m, v_mpc, u_mpc, mpc_ok,
                                 ops=NUMPY, age=age)  # fmt: skip
        n = gap.shape[0]
        out, flags = np.empty((n, len(_NUMBERS))), np.empty((n, len(_FLAGS)), dtype=bool)
        self._rows(
            np.broadcast_to(np.asarray(level, dtype=np.int64), (n,)),
            np.ascontiguousarray(flat[7:].T), gap, speed, accel, lead, v, u,
            np.broadcast_to(np.asarray(mpc_ok, dtype=bool), (n,)), a, out, flags,
        )  # fmt: skip
        return Decision(
            out[:, 0].astype(np.int64), out[:, 1], out[:, 2], out[:, 3],
            out[:, 4].astype(np.int64), flags[:, 0], out[:, 5],
            Bounds(out[:, 6], out[:, 7], out[:, 8], out[:, 9]), flags[:, 1], out[:, 10],
        )  # fmt: skip

    def _refuse(
        self,
        level: int,
        pending: Sequence[float],
        m: Measured,
        v_mpc: float,
        u_mpc: float,
        age: float,
    ) -> None:
        """FloatOps' checks of ``decide``, in its order (``ValueError`` naming the input)."""
        finite = FLOAT.finite
        for name, x in zip(Measured._fields, m, strict=True):
            finite(x, name)
        finite(v_mpc, "v_mpc"), finite(u_mpc, "u_mpc")
        for i, u in enumerate(pending):
            finite(u, f"pending[{i}]")
        finite(age, "age")


def unavailable() -> str | None:
    """Why the compiled decision cannot run here (numba missing), or None."""
    if importlib.util.find_spec("numba") is None:
        return "No module named 'numba'"
    return None


def choose(
    config: Config, params: DecisionParams, rows: bool = False
) -> tuple[Callable[..., Decision], str]:
    """(the decision ``control.decide`` asks for, its name): ``hybrid.decide`` on
    ``params`` ("python"), or its compiled twin ("compiled"; "python (compiled
    unavailable: ...)" without numba); called as ``decide(level, pending, m, v_mpc,
    u_mpc, mpc_ok, age=...)``, on floats, or with ``rows`` on arrays (one row a scenario,
    as with :data:`~safeacc.core.numpy_ops.NUMPY`)."""
    python = functools.partial(hybrid.decide, params, ops=NUMPY if rows else FLOAT)
    if config.control.decide != "compiled":
        return python, "python"
    missing = unavailable()
    if missing is not None:
        return python, f"python (compiled unavailable: {missing})"
    twin = _twin(params)
    return (twin.rows if rows else twin), "compiled"


# One twin per configuration a process (a controller is made per scenario: no new trace).
_twin = functools.lru_cache(maxsize=None)(CompiledDecide)
