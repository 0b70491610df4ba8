"""The compiled MPC step (``mpc.solver = "compiled"``) against DAQP, the reference.

The fixed set of observations: the MPC inputs of closed-loop Hybrid drives (the
benchmark's kind, shortened) replayed in order, so the warm starts are those of a drive,
plus a queue behind a stopped car and programs whose warm start is wrong or dependent.
"""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import safeacc.control
from safeacc import Config, HybridController, Observation, simulate
from safeacc.cli.main import main
from safeacc.control.interface import MPCResult
from safeacc.control.mpc import MPC, solver_name
from safeacc.sim.scenarios import sinusoid, sudden_brake

pytest.importorskip("numba")

CONFIG = Config()
COMPILED = CONFIG.replace(mpc={"solver": "compiled"})
N = CONFIG.mpc.horizon
EQUAL = 1e-9
"""|u0 compiled - u0 DAQP| and |v_mpc compiled - v_mpc DAQP| bound [m/s^2, m/s] (measured:
7.4e-13 on the benchmark's 3,225 closed-loop steps)."""


@pytest.fixture(scope="module")
def drives() -> list[list[tuple[float, ...]]]:
    """The MPC observations of three closed-loop Hybrid drives (DAQP in the loop)."""
    out = []
    for scenario in (
        sinusoid(12.0, 30.0, duration=20.0),
        sudden_brake(12.0, 30.0, 12.0, duration=25.0),  # ends in the queue
        sudden_brake(9.0, 20.0, 4.0, duration=25.0),
    ):
        ctrl = HybridController(CONFIG)
        seen: list[tuple[float, ...]] = []
        solve = ctrl.mpc.solve

        def recording(obs: Observation, seen: list = seen, solve=solve) -> MPCResult:
            seen.append((obs.gap, obs.ego_speed, obs.ego_accel, obs.lead_speed, obs.lead_accel))
            return solve(obs)

        ctrl.mpc.solve = recording  # type: ignore[method-assign]
        simulate(ctrl, scenario, CONFIG)
        out.append(seen)
    return out


def _assert_equal(a: MPCResult, b: MPCResult, obs: tuple[float, ...]) -> None:
    assert a.ok and b.ok, (obs, a.status, b.status)
    assert abs(a.u0 - b.u0) <= EQUAL, (obs, a.u0, b.u0)
    assert abs(a.v_mpc - b.v_mpc) <= EQUAL, (obs, a.v_mpc, b.v_mpc)


def test_compiled_equals_daqp_on_closed_loop_drives(drives: list[list[tuple[float, ...]]]) -> None:
    """Replayed in order, a fresh solver per drive: equal within 1e-9 at every step; most
    steps certified by the compiled path on their warm start (iterations 1), some after
    updates, the queue included."""
    rounds: list[int] = []
    for observations in drives:
        daqp, compiled = MPC(CONFIG), MPC(COMPILED)
        assert compiled.solver_name == "compiled"
        for obs in observations:
            before = compiled.fallbacks
            a, b = daqp.solve(*obs), compiled.solve(*obs)
            _assert_equal(a, b, obs)
            rounds.append(b.iterations if compiled.fallbacks == before else 0)
    counts = np.bincount(np.asarray(rounds))
    assert counts[1] > 0.7 * len(rounds)  # certified on the warm start
    assert counts[2:].sum() > 0  # certified after active-set updates


def test_the_kernels_v_mpc_is_the_models_speed_one_period_ahead_bit_for_bit(
    drives: list[list[tuple[float, ...]]],
) -> None:
    """The compiled step computes v_mpc itself (``MPC._v1`` in its workspace): the same
    number, to the last bit, as the model's a_v v + a_a a + b_v u0 in Python."""
    a_v, a_a, b_v = MPC(CONFIG)._v1
    for observations in drives:
        compiled = MPC(COMPILED)
        for obs in observations:
            res = compiled.solve(*obs)
            assert res.v_mpc == a_v * obs[1] + a_a * obs[2] + b_v * res.u0, obs


def test_compiled_build_is_the_program_daqp_solves() -> None:
    """The kernel's fill writes the program ``MPC.build`` returns, as the numpy fill."""
    daqp, compiled = MPC(CONFIG), MPC(COMPILED)
    for obs in (
        (30.0, 20.0, 0.0, 20.0, 0.0),
        (12.0, 15.0, -1.0, 10.0, -4.0),
        (2.0, 0.0, 0.0, 0.0, 0.0),
    ):
        compiled.solve(*obs)  # the compiled fill
        filled = [v.copy() for v in (compiled._q, compiled._l, compiled._u)]
        ref = daqp.build(*obs)
        for got, want in zip(filled, (ref.q, ref.lower, ref.upper), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-10)


@pytest.mark.parametrize(
    "sides",
    [np.ones(2 * N), -np.ones(2 * N), np.r_[np.ones(N), np.zeros(N)], np.zeros(2 * N)],
    ids=["all upper", "all lower", "every input at its upper bound", "none"],
)
def test_a_wrong_or_dependent_warm_start_is_corrected_or_falls_back(sides: np.ndarray) -> None:
    """From any working set the answer is DAQP's: certified after updates, or by the
    DAQP fallback (a dependent set), which also resets the working set."""
    obs = (12.0, 15.0, -1.0, 10.0, -4.0)
    compiled = MPC(COMPILED)
    compiled._sides[:] = sides
    _assert_equal(MPC(CONFIG).solve(*obs), compiled.solve(*obs), obs)
    assert set(np.unique(compiled._sides)) <= {-1.0, 0.0, 1.0}
    _assert_equal(MPC(CONFIG).solve(*obs), compiled.solve(*obs), obs)  # warm now


def test_a_dependent_working_set_goes_to_daqp() -> None:
    """More active constraints than inputs: not certified; DAQP's answer and its status."""
    obs = (30.0, 20.0, 0.0, 20.0, 0.0)
    compiled = MPC(COMPILED)
    compiled._sides[:] = 1.0
    res = compiled.solve(*obs)
    ref = MPC(CONFIG).solve(*obs)
    _assert_equal(ref, res, obs)
    assert compiled.fallbacks == 1
    assert res.iterations == ref.iterations  # DAQP's own count: it solved this step


def test_negative_measured_lead_speed_uses_the_numpy_fill() -> None:
    obs = (25.0, 10.0, 0.0, -0.5, -1.0)
    _assert_equal(MPC(CONFIG).solve(*obs), MPC(COMPILED).solve(*obs), obs)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_observation_is_refused_before_the_kernel(bad: float) -> None:
    compiled, twin = MPC(COMPILED), MPC(COMPILED)
    obs = (30.0, 20.0, 0.0, 20.0, 0.0)
    compiled.solve(*obs), twin.solve(*obs)
    res = compiled.solve(bad, 20.0, 0.0, 20.0, 0.0)
    assert not res.ok and res.status == "non-finite observation"
    np.testing.assert_array_equal(compiled._sides, twin._sides)  # the warm start kept
    a, b = compiled.solve(*obs), twin.solve(*obs)
    assert (a.u0, a.iterations) == (b.u0, b.iterations)


def test_without_numba_the_compiled_choice_runs_daqp(monkeypatch: pytest.MonkeyPatch) -> None:
    """numba missing: DAQP alone, and ``solver_name`` says so."""
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba raises ImportError
    monkeypatch.delitem(sys.modules, "safeacc.control.compiled_qp", raising=False)
    monkeypatch.delattr(safeacc.control, "compiled_qp", raising=False)
    mpc = MPC(COMPILED)
    assert mpc.solver_name.startswith("daqp (compiled unavailable")
    obs = (12.0, 15.0, -1.0, 10.0, -4.0)
    a, b = mpc.solve(*obs), MPC(CONFIG).solve(*obs)
    assert (a.u0, a.iterations) == (b.u0, b.iterations)  # the same DAQP, bit for bit


def test_solver_name_is_reported_without_building_an_mpc(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert solver_name(COMPILED) == MPC(COMPILED).solver_name == "compiled"
    assert solver_name(CONFIG) == "daqp"
    args = ["simulate", "--scenario", "sudden-brake", "--duration", "3", "--out", str(tmp_path)]
    assert main(args) == 0
    assert "MPC solver: daqp\n" in capsys.readouterr().out
    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    assert solver_name(COMPILED).startswith("daqp (compiled unavailable")


def test_the_step_kernels_load_with_the_mpc_not_at_import() -> None:
    """Importing the kernels loads neither ``step`` nor ``solve_filled`` (the batched
    simulator's workers never call them); an MPC's set-up loads each for its one
    signature and allows no other: an int observation is converted, not compiled for."""
    probe = (
        "import safeacc.control.compiled_qp as q\n"
        "before = (len(q.step.signatures), len(q.solve_filled.signatures))\n"
        "from safeacc import Config\n"
        "from safeacc.control.mpc import MPC\n"
        "mpc = MPC(Config().replace(mpc={'solver': 'compiled'}))\n"
        "res = mpc.solve(20, 10, 0, 10, 0)\n"
        "print(before, len(q.step.signatures), len(q.solve_filled.signatures), res.status)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=300
    ).stdout.split("\n")[-2]
    assert out == "(0, 0) 1 1 solved"
