"""The compiled decision (safeacc.control.compiled_decide): generated from
``hybrid.decide`` by tracing it, equal to it bit for bit, refusing what it refuses."""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safeacc.acc.batch import BatchACC
from safeacc.acc.controller import ACCController
from safeacc.acc.study import driver
from safeacc.control import compiled_decide
from safeacc.control.compiled_decide import CompiledDecide, Graph, Traced, TraceOps, source
from safeacc.control.controllers import HybridController, SafeController
from safeacc.control.interface import Controller, Observation
from safeacc.core import hybrid, switch
from safeacc.core.config import Config, load_config
from safeacc.core.hybrid import Decision, DecisionParams
from safeacc.core.numpy_ops import NUMPY
from safeacc.core.uncertainty import Measured
from safeacc.sim.batch.simulation import BatchResult, simulate_batch
from safeacc.sim.scenarios import Scenario, from_profile, sinusoid, sudden_brake
from safeacc.sim.simulation import Trace, simulate
from safeacc.sim.world import World
from tests.conftest import REPO_ROOT

pytest.importorskip("numba")

EXAMPLES = REPO_ROOT / "examples"
CONFIGS = {
    "defaults": Config(),
    "paper": load_config(EXAMPLES / "paper.toml"),
    "bounded-lead": load_config(EXAMPLES / "bounded_lead.toml"),
    "relative-reading": load_config(EXAMPLES / "relative_reading.toml"),
    # three requests in flight, the paper's v_max, the closing reading
    "latency-ideal-closing": Config().replace(
        uncertainty={"latency": 0.25}, safe={"vmax_model": "ideal", "reading": "closing"}
    ),
}
PARAMS = {name: DecisionParams.from_config(c) for name, c in CONFIGS.items()}
TWINS = {name: CompiledDecide(p) for name, p in PARAMS.items()}

speeds = st.floats(0.0, 40.0)
accels = st.floats(-12.0, 4.0)


@st.composite
def inputs(draw: st.DrawFn, name: str) -> tuple:
    p = PARAMS[name]
    return (
        draw(st.integers(0, len(p.ladder.levels) - 1)),
        tuple(draw(accels) for _ in range(p.vmax.pending_count)),
        Measured(draw(st.floats(0.0, 300.0)), draw(speeds), draw(accels), draw(speeds)),
        draw(speeds),
        draw(accels),
        draw(st.booleans()),
        draw(st.sampled_from([0.0, 0.05, 0.3])),
    )


@pytest.mark.parametrize("name", CONFIGS)
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_the_twin_equals_the_proved_function_bit_for_bit(name: str, data: st.DataObject) -> None:
    level, pending, m, v_mpc, u_mpc, ok, age = data.draw(inputs(name))
    want = hybrid.decide(PARAMS[name], level, pending, m, v_mpc, u_mpc, ok, age=age)
    got = TWINS[name](level, pending, m, v_mpc, u_mpc, ok, age)
    assert got == want
    assert [type(x) for x in got] == [type(x) for x in want]


def _same(a: Trace, b: Trace) -> bool:
    fields = ("gap", "ego_speed", "ego_accel", "accel_request", "target_speed", "v_max",
              "v_safe", "mode", "emergency")  # fmt: skip
    return all(
        np.array_equal(getattr(a, f), getattr(b, f), equal_nan=getattr(a, f).dtype.kind == "f")
        for f in fields
    )


@pytest.mark.parametrize("name", ["defaults", "bounded-lead", "latency-ideal-closing"])
@pytest.mark.parametrize("controller", ["hybrid", "safe", "acc"])
def test_closed_loops_are_identical(name: str, controller: str) -> None:
    """The Hybrid, the Safe Controller and the ACC (its decision the Safe Controller's), on a
    sinusoid, a sudden brake and a slowing lead, in the model's world and in the declared
    one with a lag that changes direction: the same trace, every column, every period."""
    config = CONFIGS[name]
    twin = config.replace(control={"decide": "compiled"})
    for sc in (sinusoid(12.0, 10.0), sudden_brake(6.0, 20.0, 8.0),
               from_profile([0.0, 60.0], [20.0, 5.0], 40.0, 25.0)):  # fmt: skip
        for world in (None, World.inside(config, sensor="bias", lag="direction")):
            a = simulate(_controller(controller, config, sc), sc, config, world)
            b = simulate(_controller(controller, twin, sc), sc, twin, world)
            assert _same(a, b), (sc.name, world)


def _controller(kind: str, config: Config, sc: Scenario) -> Controller:
    if kind == "acc":
        return ACCController(config, driver(sc.initial_ego_speed))
    return HybridController(config) if kind == "hybrid" else SafeController(config)


def test_the_controllers_report_which_decision_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    twin = Config().replace(control={"decide": "compiled"})
    assert SafeController(twin).decide_name == "compiled"
    assert SafeController(Config()).decide_name == "python"
    monkeypatch.setattr(compiled_decide, "unavailable", lambda: "No module named 'numba'")
    fallback = SafeController(twin)
    assert fallback.decide_name == "python (compiled unavailable: No module named 'numba')"
    assert fallback.decide(_obs(), None) == SafeController(Config()).decide(_obs(), None)


def _obs() -> Observation:
    return Observation(30.0, 15.0, 0.0, 14.0)


@pytest.mark.parametrize(
    "change",
    [
        (2, "gap", math.nan, "gap must be a finite number"),
        (2, "ego_speed", math.inf, "ego_speed must be a finite number"),
        (3, None, math.nan, "v_mpc must be a finite number"),
        (1, None, (math.nan,), "pending[0] must be a finite number"),
        (6, None, -math.inf, "age must be a finite number"),
        (0, None, 9, "index 9 is outside range(9)"),
        (1, None, (0.0, 0.0), "1 pending requests expected"),
        (2, "gap", True, "gap must be a finite number, got True"),
    ],
)
def test_it_refuses_what_the_proved_function_refuses(change: tuple) -> None:
    """The same ``ValueError`` (the same message) for every input the float path refuses."""
    where, field, value, message = change
    args = [3, (-1.0,), Measured(40.0, 20.0, 0.1, 19.0), 20.1, 0.2, True, 0.0]
    if field is not None:
        args[where] = args[where]._replace(**{field: value})
    else:
        args[where] = value
    p = PARAMS["defaults"]
    with pytest.raises(ValueError, match=re.escape(message)) as a:
        hybrid.decide(p, *args[:6], age=args[6])
    with pytest.raises(ValueError) as b:
        TWINS["defaults"](*args)
    assert str(b.value) == str(a.value)


def test_the_twin_follows_the_code_it_traces(monkeypatch: pytest.MonkeyPatch) -> None:
    """A change of the traced code (here the Switch without its guard, the paper's three
    rules alone) changes the generated code, and the twin computes the changed function."""
    p = PARAMS["defaults"]
    before = source(p)

    def unguarded(v_mpc, v_safe, v_max, ops):  # type: ignore[no-untyped-def]
        return switch.paper_rules(v_mpc, v_safe, v_max, ops)

    monkeypatch.setattr(hybrid.switch, "switch", unguarded)
    assert source(p) != before
    mutant = CompiledDecide(p)
    # v_safe (4 m/s) above v_max (3.9): the guard's mode VMAX, the paper's rules alone SAFE
    args = (1, (-1.0,), Measured(9.0, 4.4, 2.7, 16.0), 0.0, 0.0, False)
    assert TWINS["defaults"](*args).mode == switch.VMAX
    assert hybrid.decide(p, *args) == mutant(*args)
    assert mutant(*args).mode != TWINS["defaults"](*args).mode


def test_python_control_flow_on_a_traced_value_stops_the_generation() -> None:
    g = Graph()
    x = Traced(g, "x")
    with pytest.raises(TypeError, match="Python control flow"):
        max(x, 0.0)  # Python's max compares and branches
    ops = TraceOps(g)
    assert ops.ite(True, x, 1.0) is x and ops.and_(x, False) is False
    assert (x + 1.0).name == (x + 1.0).name  # an expression is computed once
    lines = len(g.lines)
    assert ops.min(6.0, 7.0) == 6.0 and g.binop("+", 1.0, 2.0) == 3.0  # constants: folded
    assert len(g.lines) == lines


def test_the_module_lives_in_the_cache_named_by_its_source(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SAFEACC_CACHE", str(tmp_path))
    twin = CompiledDecide(PARAMS["defaults"])
    assert twin.path.parent == tmp_path and twin.path.read_text() == source(PARAMS["defaults"])
    assert twin.path.name.startswith("decide_") and twin.path.suffix == ".py"


def test_the_cache_keeps_the_most_recently_used_modules(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """70 modules, each with numba's files: pruning to 64 removes the six used longest
    ago, files and all.  Then, by ``_module_file``: a module loaded again counts as used
    now, and writing a new one prunes the folder to :data:`CACHE_KEEP`."""
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    for i in range(70):
        module = tmp_path / f"decide_{i:020d}.py"
        module.write_text("")
        (cache / f"{module.stem}.decide-1.py311.nbi").write_text("")
        (cache / f"{module.stem}.decide-1.py311.1.nbc").write_text("")
        os.utime(module, (1000.0 + i, 1000.0 + i))  # module i used at 1000 + i s
    assert compiled_decide.prune(tmp_path) == 6
    left = sorted(p.stem for p in tmp_path.glob("decide_*.py"))
    assert left == [f"decide_{i:020d}" for i in range(6, 70)]
    assert len(list(cache.iterdir())) == 2 * 64 and not list(cache.glob("decide_*0005.*"))
    monkeypatch.setenv("SAFEACC_CACHE", str(tmp_path))
    texts = [f"# module {i}\n" for i in range(3)]
    paths = [compiled_decide._module_file(t) for t in texts]  # the newest: 67 now, 3 gone
    assert len(list(tmp_path.glob("decide_*.py"))) == 64
    for when, path in enumerate(paths):
        os.utime(path, (1.0 + when, 1.0 + when))  # used longest ago of all, 0 first
    assert compiled_decide._module_file(texts[0]) == paths[0]  # loaded again: renewed
    newest = compiled_decide._module_file("# module 3\n")  # written: the oldest goes
    left = {p.name for p in tmp_path.glob("decide_*.py")}
    assert len(left) == 64 and {paths[0].name, paths[2].name, newest.name} <= left
    assert paths[1].name not in left


@pytest.mark.parametrize("name", ["defaults", "latency-ideal-closing"])
def test_rows_equal_the_proved_function_on_arrays(name: str) -> None:
    """One row a scenario, as the batched simulators call ``decide`` with NUMPY: every
    field equal, element by element; a non-finite element refused with NUMPY's message."""
    p, n = PARAMS[name], 3000
    rng = np.random.default_rng(7)
    level = rng.integers(0, len(p.ladder.levels), n)
    pending = tuple(rng.uniform(-12.0, 4.0, n) for _ in range(p.vmax.pending_count))
    m = Measured(rng.uniform(0.0, 300.0, n), rng.uniform(0.0, 40.0, n),
                 rng.uniform(-12.0, 4.0, n), rng.uniform(0.0, 40.0, n))  # fmt: skip
    v_mpc, u_mpc, ok = rng.uniform(0.0, 40.0, n), rng.uniform(-12.0, 4.0, n), rng.random(n) < 0.8
    want = hybrid.decide(p, level, pending, m, v_mpc, u_mpc, ok, ops=NUMPY)
    got = TWINS[name].rows(level, pending, m, v_mpc, u_mpc, ok)
    for field, w, g in zip(Decision._fields, want, got, strict=True):
        for a, b in zip(w, g, strict=True) if field == "bounds" else [(w, g)]:
            assert np.array_equal(np.broadcast_to(a, (n,)), b), field
    bad = m._replace(gap=np.where(np.arange(n) == 5, np.nan, m.gap))
    with pytest.raises(ValueError, match="gap must be a finite number, got nan at element 5"):
        TWINS[name].rows(level, pending, bad, v_mpc, u_mpc, ok)


def _batch_arrays(result: BatchResult) -> dict[str, np.ndarray]:
    out = {k: v for k, v in vars(result).items() if isinstance(v, np.ndarray)}
    out.update({f"record.{k}": v for k, v in (result.record or {}).items()})
    return out


@pytest.mark.parametrize("controller", ["hybrid", "safe", "acc"])
def test_the_batched_simulators_with_the_twin_are_identical(controller: str) -> None:
    """``control.decide = "compiled"`` in the batched simulator (the Hybrid, the Safe
    Controller, the ACC's batch): every metric and every recorded column identical."""
    config = CONFIGS["defaults"]
    twin = config.replace(control={"decide": "compiled"})
    scenarios = [sudden_brake(6.0, 20.0, 8.0), from_profile([0.0, 40.0], [20.0, 5.0], 40.0, 25.0)]
    world = World.inside(config, sensor="bias", lag="direction")

    def run(c: Config) -> BatchResult:
        ctl = (
            BatchACC(c, [driver(s.initial_ego_speed) for s in scenarios])
            if controller == "acc"
            else controller
        )
        return simulate_batch(ctl, scenarios, c, world, record=True)

    a, b = _batch_arrays(run(config)), _batch_arrays(run(twin))
    assert a.keys() == b.keys() and a
    for key in a:
        assert np.array_equal(a[key], b[key], equal_nan=a[key].dtype.kind == "f"), key
