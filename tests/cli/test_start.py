"""What ``safeacc prove``, the MPC and the monitor load: only what they need (issue 17,
fast start; issue 15, never silent at start).

Each check runs in a fresh interpreter (``sys.modules`` of this one is full) and asserts
on the modules loaded, never on time."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HANG_S = 900.0
"""[s]: a probe that runs longer has hung; a guard, not a verdict on speed (a busy CI
machine takes up to 19 s for the longest probe)."""
HEAVY = ("scipy", "osqp", "matplotlib", "numba", "cvxopt", "ray", "safeacc.falsify")
PROVE_NEEDS_NONE_OF = (
    "numpy",
    "can",
    "cantools",
    "safeacc.control.mpc",
    "safeacc.sim.simulation",
    "importlib.metadata",
)
"""What the obligations do not need: the simulator (a counterexample's replay imports it),
the MPC, the CAN bus and the DBC (the monitor's glue is proved without a frame), the
distribution's metadata (``--version`` only)."""


def _loaded_after(code: str) -> set[str]:
    """The heavy top-level packages (and safeacc.falsify) loaded after running ``code``."""
    probe = (
        f"import sys, json\n{code}\n"
        f"print(json.dumps(sorted(h for h in {HEAVY!r} if h in sys.modules)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=HANG_S
    )
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_prove_parser_and_obligations_load_no_solver_or_plotting() -> None:
    code = (
        "from safeacc.cli import main\n"
        "main.build_parser().parse_args(['prove'])\n"
        "import safeacc.proofs.registry"
    )
    assert _loaded_after(code) == set()


def test_proving_every_obligation_loads_no_bus_codec_numpy_or_simulator() -> None:
    """``safeacc prove --jobs 1`` on the defaults, in the probe's own process (the
    obligations' lazy imports too: the ACC layer's, the glue's)."""
    probe = (
        "import contextlib, io, json, sys\n"
        "from safeacc.cli import main\n"
        "args = main.build_parser().parse_args(['prove', '--jobs', '1'])\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    status = args.handler(args)\n"
        f"print(json.dumps([status, sorted(m for m in {HEAVY + PROVE_NEEDS_NONE_OF!r} "
        "if m in sys.modules)]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=HANG_S
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [0, []]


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
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=HANG_S
    )
    assert out.stdout.strip() == "[]"


_FIRST_COMMAND = """
import json, sys, uuid
import can
from safeacc.monitor.loop import Monitor
from safeacc.monitor.options import MonitorOptions
channel = uuid.uuid4().hex
bus, peer = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
if __name__ == "__main__":
    monitor = Monitor(bus, options=MonitorOptions(advanced="can")).start()
    first = peer.recv(30.0)
    loaded = sorted(m for m in sys.argv[1:] if m in sys.modules)
    monitor.stop()
    bus.shutdown()
    peer.shutdown()
    from safeacc.can_bridge import database
    print(json.dumps([database().get_message_by_frame_id(first.arbitration_id).name, loaded]))
"""


def test_the_monitors_first_command_needs_the_bus_and_the_codec_only() -> None:
    """Issue 15: from the start to the first SpeedCommand (FAULT: no input yet) on the
    wall clock, the monitor's process loads python-can, the codec (cantools, the DBC)
    and the proved layer; not numpy, the MPC, multiprocessing (the advanced controller's
    worker is started from a background thread; ``advanced = "can"`` has none), a TOML
    parser (no file) or the simulator."""
    needed = ("can", "cantools", "safeacc.can_bridge.codec", "safeacc.core.hybrid")
    not_needed = ("numpy", "safeacc.control.mpc", "multiprocessing", "tomllib", "safeacc.sim")
    out = subprocess.run(
        [sys.executable, "-c", _FIRST_COMMAND, *needed, *not_needed],
        capture_output=True, text=True, check=True, timeout=HANG_S,
    )  # fmt: skip
    assert json.loads(out.stdout.strip().splitlines()[-1]) == ["SpeedCommand", sorted(needed)]
