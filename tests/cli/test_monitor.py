"""``safeacc monitor`` and ``safeacc bus-sim`` as subprocesses (issue 4, part 5).

Subprocesses, because the commands configure the root logger and install signal
handlers; python-can's ``virtual`` interface keeps each process on its own bus.
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import uuid

import can
import pytest

from safeacc import Config
from safeacc.monitor import LockstepClock, Monitor, run_bus_sim
from safeacc.sim.scenarios import sudden_brake

SAFEACC = [sys.executable, "-m", "safeacc"]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
TIMEOUT = 120.0  # [s] a hung command fails the test instead of blocking the suite


def safeacc(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*SAFEACC, *args], capture_output=True, text=True, timeout=TIMEOUT, env=ENV
    )


@pytest.mark.parametrize(
    ("interface", "channel"),
    [("socketcan", "nosuchcan0"), ("no_such_interface", "x")],
)
def test_monitor_exits_1_when_the_bus_cannot_open(interface: str, channel: str) -> None:
    done = safeacc("monitor", "--interface", interface, "--channel", channel)
    assert done.returncode == 1, done.stderr
    assert "safeacc monitor: error: cannot open CAN bus" in done.stderr
    assert f"interface={interface!r}" in done.stderr and channel in done.stderr
    assert "Traceback" not in done.stderr


def test_monitor_bad_config_exits_2(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[monitor]\nstale_periods = 0\n")
    done = safeacc("monitor", "--interface", "virtual", "--config", str(path))
    assert done.returncode == 2
    assert "monitor.stale_periods" in done.stderr and "Traceback" not in done.stderr


def read_until(proc: subprocess.Popen[str], needle: str, timeout: float = TIMEOUT) -> list[str]:
    """stderr lines of ``proc`` up to the first containing ``needle``."""
    assert proc.stderr is not None
    lines: list[str] = []
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stderr, selectors.EVENT_READ)
        while True:
            if not sel.select(timeout):
                raise AssertionError(f"no {needle!r} in stderr:\n" + "".join(lines))
            line = proc.stderr.readline()
            if not line:
                raise AssertionError(f"stderr closed before {needle!r}:\n" + "".join(lines))
            lines.append(line)
            if needle in line:
                return lines


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_monitor_daemon_stops_cleanly_on_a_signal(sig: signal.Signals) -> None:
    proc = subprocess.Popen(
        [*SAFEACC, "monitor", "--interface", "virtual", "--channel", uuid.uuid4().hex],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    try:
        started = read_until(proc, "event=start ")
        proc.send_signal(sig)
        _, rest = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, rest
    assert "advanced=mpc" in started[-1] and "level=INFO" in started[-1]
    stop = [line for line in rest.splitlines() if "event=stop " in line]
    assert len(stop) == 1, rest
    b = Config().safe.emergency_brake
    assert "final_mode=EMERGENCY" in stop[0] and f"final_accel=-{b:g}" in stop[0]
    assert "periods=" in stop[0] and "logger=monitor" in stop[0]
    assert "Traceback" not in rest, rest  # the whole stderr: which thread raised


def test_bus_sim_with_monitor_prints_json_metrics() -> None:
    """The CLI's metrics are those of the same lock-step run in this process."""
    args = ["--scenario", "sudden-brake", "--amplitude", "12", "--period", "30",
            "--brake-rate", "12", "--brake-time", "6", "--duration", "12"]  # fmt: skip
    done = safeacc(
        "bus-sim", "--interface", "virtual", "--channel", uuid.uuid4().hex,
        "--with-monitor", "--json", "--log-level", "WARNING", *args,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    metrics = json.loads(done.stdout)
    assert metrics["collided"] is False and metrics["duration"] == pytest.approx(12.0)
    assert metrics["bus"]["periods"] == 120 and metrics["bus"]["missing_commands"] == 0
    ch = uuid.uuid4().hex
    with can.Bus(interface="virtual", channel=ch) as a, \
            can.Bus(interface="virtual", channel=ch) as b:  # fmt: skip
        clock = LockstepClock()
        with Monitor(b, clock=clock):
            trace = run_bus_sim(a, sudden_brake(12, 30, 12, 6.0, duration=12.0), clock=clock)
    want = trace.metrics()
    for key in ("performance", "occupancy", "min_gap", "comfort"):
        assert metrics[key] == pytest.approx(want[key], rel=1e-9), key


def test_bus_sim_with_a_fault_and_a_bad_fault_spec() -> None:
    done = safeacc(
        "bus-sim", "--interface", "virtual", "--channel", uuid.uuid4().hex, "--with-monitor",
        "--json", "--log-level", "WARNING", "--duration", "8", "--brake-time", "4",
        "--fault", "drop-lead:30:50",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["collided"] is False
    assert "fault=FaultLeadStale" in done.stderr  # the monitor's structured fault log
    bad = safeacc("bus-sim", "--interface", "virtual", "--with-monitor", "--fault", "melt:3")
    assert bad.returncode == 2 and "fault 'melt:3'" in bad.stderr


def test_bus_sim_with_bus_errors_and_an_mpc_fault() -> None:
    """The declared errors on the bus signals and a failing MPC call, from the CLI."""
    done = safeacc(
        "bus-sim", "--interface", "virtual", "--channel", uuid.uuid4().hex, "--with-monitor",
        "--json", "--log-level", "WARNING", "--duration", "6", "--brake-time", "3",
        "--bus-errors", "bias", "--mpc-fault", "mpc-fail:10:12",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["collided"] is False
    assert "event=advanced_failed" in done.stderr and "fault=FaultMpc" in done.stderr


def test_bad_mpc_fault_spec_exits_2() -> None:
    for command in ("monitor", "bus-sim"):
        done = safeacc(command, "--interface", "virtual", "--mpc-fault", "mpc-melt")
        assert done.returncode == 2, done.stderr
        assert "fault 'mpc-melt'" in done.stderr and "Traceback" not in done.stderr
