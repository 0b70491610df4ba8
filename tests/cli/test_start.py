"""What ``safeacc prove`` and the MPC load: only what they need (issue 17, fast start).

Each check runs in a fresh interpreter (``sys.modules`` of this one is full)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("scipy", "osqp", "matplotlib", "numba", "cvxopt", "ray", "safeacc.falsify")


def _loaded_after(code: str) -> set[str]:
    """The heavy top-level packages (and safeacc.falsify) loaded after running ``code``."""
    probe = (
        f"import sys, json\n{code}\n"
        f"print(json.dumps(sorted(h for h in {HEAVY!r} if h in sys.modules)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=120
    )
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_prove_parser_and_obligations_load_no_solver_or_plotting() -> None:
    code = (
        "from safeacc.cli import main\n"
        "main.build_parser().parse_args(['prove'])\n"
        "import safeacc.proofs.registry"
    )
    assert _loaded_after(code) == set()


@pytest.mark.parametrize("solver", ["daqp", "compiled"])
def test_mpc_on_daqp_or_compiled_needs_no_scipy(solver: str) -> None:
    code = (
        "from safeacc.core.config import Config\n"
        "from safeacc.control.mpc import MPC\n"
        f"m = MPC(Config().replace(mpc={{'solver': {solver!r}}}))\n"
        "assert m.solve(30.0, 20.0, 0.0, 20.0, 0.0).ok"
    )
    loaded = _loaded_after(code)
    assert "osqp" not in loaded
    if solver == "daqp":  # (numba itself loads scipy where it is installed)
        assert "scipy" not in loaded
    assert ("numba" in loaded) == (solver == "compiled" and _has_numba())


def _has_numba() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def test_every_command_is_still_listed() -> None:
    from safeacc.cli import main

    text = main.build_parser().format_help()
    for command in main.COMMANDS:
        assert command.__name__.rsplit(".", 1)[1].replace("_", "-") in text


def test_the_monitor_loads_neither_numpy_nor_the_mpc_without_the_acc() -> None:
    """Issue 15 (never silent at start): the monitor's process imports the proved layer,
    python-can and the codec; the MPC (and numpy) only in its worker, or with the ACC."""
    probe = (
        "import sys, safeacc.monitor.loop\n"
        "print(sorted(m for m in ('numpy', 'safeacc.control.mpc', 'safeacc.acc.layer') "
        "if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "[]"
