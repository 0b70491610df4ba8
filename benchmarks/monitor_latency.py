"""Latency of the monitor: ``python -m benchmarks.monitor_latency [--interface ... --channel ...]``.

Run from the repository root (``make bench``).  Runs the Monitor with the MPC (the
default ``mpc.solver``, in the monitor's worker process) against bus-sim in lock-step in
one process, on two buses of the given interface and channel (``virtual`` by default;
``socketcan`` on ``vcan0`` for the kernel path), for ``--periods`` control periods
(default 6000: ten minutes of driving at 10 Hz) of the nominal sinusoid A = 12 m/s, T =
30 s, so the MPC is in use all along.  Lock-step runs faster than real time; each period
is still the real path: bus-sim sends LeadObject and EgoState, the Notifier thread
decodes them, the loop thread wakes, judges and observes the frames, sends the
observation to the MPC worker over a pipe and waits for its answer (until
``mpc_budget``), decides and sends.

What is measured, per period, in milliseconds:

* ``arrival -> SpeedCommand sent``: from the LeadObject frame's receive timestamp (the
  kernel's for socketcan; the send instant for virtual) to the return of the monitor's
  ``bus.send`` of the SpeedCommand computed from it (``PeriodRecord.latency``);
* ``tick -> SpeedCommand sent``: from the start of the period to the return of that
  ``bus.send`` (``PeriodRecord.send_time``, the quantity ``send_budget`` bounds);
* ``MPC solve (worker)``: wall time of ``MPCController.solve`` in the worker process;
* ``MPC round trip (pipe)``: from sending the observation to the worker to its answer;
* ``bus-sim round trip``: from bus-sim sending the period's LeadObject to receiving
  the SpeedCommand back (both directions of the bus included).

Baselines, measured in the same run on the same interface and channel, so that the
figures can be quoted as ratios (the ``x baseline`` column) independent of the machine:

* ``baseline: echo arrival -> reply sent``: no monitor; a ``can.Notifier`` listener
  answers each LeadObject with a codec-encoded SpeedCommand at once (decode, encode,
  send, nothing else); measured like ``arrival -> SpeedCommand sent``;
* ``baseline: echo round trip``: the sender's side of the same, measured like
  ``bus-sim round trip`` (LeadObject + EgoState sent, SpeedCommand awaited);
* ``baseline: bare MPC solve``: ``MPCController.solve`` alone (no bus, no threads) on
  the states of the lock-step trace, one after the other.

The ratios are monitor / echo for the two bus measures, and in-monitor / bare for the
MPC solve and its round trip through the worker's pipe.

Two wall-clock figures (real time on the machine as it is; never asserted by a test):

* ``--start N``: N fresh Python processes, each imports the monitor, starts it on the
  wall clock on a virtual bus with a sender of LeadObject and EgoState every 50 ms, and
  reports the time from the process's spawn to its first SpeedCommand and to its first
  decided one (not FAULT), and the import time.  Two baselines, spawned in the same
  rounds (each round one process of each kind, in turn): ``python``, the interpreter
  alone (spawn -> its first statement), and ``python-can``, the least a monitor on
  python-can can do (spawn -> the return of one ``send`` on a virtual bus, after
  ``import can``); the ratios are the monitor's first command over each;
* ``--flood RATE``: the monitor on the wall clock for ``--seconds`` with the sensor frames
  every period, first without a flood, then with RATE frames/s of other ids (0x700-0x7FF,
  8 zero bytes) on the same bus: the intervals between SpeedCommands (p50, p99, p99.9,
  max; from the SpeedCommands' bus timestamps, the kernel's receive timestamp on
  socketcan and the send instant on virtual, so the benchmark's own reading is not
  measured), the flood rate achieved, the CPU time of the process per second of run, the
  share of the window's periods with an MPC answer, the deadline misses, and the load
  average.  The window starts once the MPC has answered (``mpc_ready_s`` after the
  start).  On the virtual bus (the default) the flood is sent from a thread of the same
  process (a virtual channel exists in one process only), so its own cost competes for
  the interpreter too.  With ``--interface socketcan`` (``--channel``, default vcan0) it
  is sent by a separate process on a raw CAN socket (the standard library's, paced like
  the thread; its CPU is ``flooder_cpu_s_per_s``), and the benchmark's own receiving
  socket passes SpeedCommand only, so the kernel's ``can_filters`` keep the flood from
  the monitor's process altogether: that path is what is measured.  Other interfaces
  flood from a thread as on the virtual bus.

Not included: the wait of a wall-clock loop for its next tick.  With the monitor on its
fixed-rate clock that wait is set by when the sensor frames are scheduled relative to
the tick (bus-sim in real time sends them half a period ahead), not by the monitor.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import uuid
from collections.abc import Sequence
from typing import Any

import can
import numpy as np

from safeacc.can_bridge import BusError, Codec, FrameError, open_bus, stamp
from safeacc.control.controllers import MPCController
from safeacc.control.interface import Observation
from safeacc.core.config import Config
from safeacc.monitor.bus_sim import run_bus_sim
from safeacc.monitor.clock import LockstepClock
from safeacc.monitor.loop import Monitor
from safeacc.sim import scenarios
from safeacc.sim.simulation import Trace


def _row(name: str, values: Sequence[float]) -> dict[str, float | int | str | None]:
    ms = np.asarray(values, dtype=float) * 1e3
    if ms.size == 0:
        return {"measure": name, "n": 0, "p50_ms": np.nan, "p99_ms": np.nan, "max_ms": np.nan}
    return {
        "measure": name,
        "n": int(ms.size),
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
    }


class _Echo(can.Listener):
    """Baseline responder: each LeadObject is answered at once with a SpeedCommand."""

    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus
        self._rx, self._tx = Codec(), Codec()
        self._lead_id = self._rx.database.get_message_by_name("LeadObject").frame_id
        self.latencies: list[float] = []

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self._rx.decode(msg)
        except FrameError:
            return
        if msg.arbitration_id != self._lead_id:
            return
        reply = {"Mode": "SAFE", "TargetSpeed": 10.0, "AccelRequest": 0.0}
        self._bus.send(self._tx.encode("SpeedCommand", reply))
        self.latencies.append(time.time() - msg.timestamp)


def _echo_baseline(interface: str, channel: str, periods: int) -> tuple[list, list]:
    """(echo arrival -> reply sent, echo round trip) [s], ``periods`` exchanges."""
    responder_bus = open_bus(interface, channel)
    sender_bus = open_bus(interface, channel)
    echo = _Echo(responder_bus)
    notifier = can.Notifier(responder_bus, [echo], timeout=0.1)
    codec = Codec()
    command_id = codec.database.get_message_by_name("SpeedCommand").frame_id
    round_trips: list[float] = []
    try:
        for k in range(periods):
            gap = 20.0 + (k % 100) * 0.1
            frames = [
                codec.encode(
                    "LeadObject",
                    {
                        "Valid": 1,
                        "Distance": gap,
                        "RelativeSpeed": -1.0,
                        "SampleTime": stamp(time.time()),
                    },
                ),
                codec.encode(
                    "EgoState", {"Speed": 15.0, "Accel": 0.0, "SampleTime": stamp(time.time())}
                ),
            ]
            sent_at = time.monotonic()
            for frame in frames:
                sender_bus.send(frame)
            deadline = sent_at + 5.0
            while (msg := sender_bus.recv(max(deadline - time.monotonic(), 0.0))) is not None:
                if msg.arbitration_id == command_id:
                    round_trips.append(time.monotonic() - sent_at)
                    break
    finally:
        notifier.stop()
        responder_bus.shutdown()
        sender_bus.shutdown()
    return echo.latencies, round_trips


def _bare_mpc(config: Config, trace: Trace) -> list[float]:
    """Wall time [s] of ``MPCController.solve`` alone on every state of ``trace``."""
    mpc = MPCController(config)
    times = []
    for i in range(trace.t.size - 1):
        obs = Observation(
            float(max(trace.gap[i], 0.0)),
            float(trace.ego_speed[i]),
            float(trace.ego_accel[i]),
            float(trace.lead_speed[i]),
        )
        start = time.perf_counter()
        mpc.solve(obs)
        times.append(time.perf_counter() - start)
    return times


def run(interface: str, channel: str, periods: int) -> dict[str, object]:
    """Run the benchmark; the result table as a dict (see the module docstring).

    Raises :class:`can_bridge.BusError` when the bus cannot be opened.
    """
    config = Config()
    scenario = scenarios.sinusoid(12.0, 30.0, duration=periods * config.control.period)
    monitor_bus = open_bus(interface, channel)
    sim_bus = open_bus(interface, channel)
    try:
        clock = LockstepClock()
        with Monitor(monitor_bus, config, clock=clock) as monitor:
            trace = run_bus_sim(sim_bus, scenario, config, clock=clock)
        records = monitor.records
        stats = monitor.stats
    finally:
        monitor_bus.shutdown()
        sim_bus.shutdown()
    sim = trace.extra["bus"]
    echo_latency, echo_round_trip = _echo_baseline(interface, channel, periods)
    bare = _bare_mpc(config, trace)
    rows = [
        _row("arrival -> SpeedCommand sent", [r.latency for r in records if r.latency]),
        _row("tick -> SpeedCommand sent", [r.send_time for r in records]),
        _row("MPC solve (worker)", [r.mpc_time for r in records if r.mpc_time is not None]),
        _row("MPC round trip (pipe)", [r.advanced_time for r in records if r.advanced_time]),
        _row("bus-sim round trip", [r.round_trip for r in sim.records if r.round_trip]),
        _row("baseline: echo arrival -> reply sent", echo_latency),
        _row("baseline: echo round trip", echo_round_trip),
        _row("baseline: bare MPC solve", bare),
    ]
    baseline_of = {
        "arrival -> SpeedCommand sent": "baseline: echo arrival -> reply sent",
        "bus-sim round trip": "baseline: echo round trip",
        "MPC solve (worker)": "baseline: bare MPC solve",
        "MPC round trip (pipe)": "baseline: bare MPC solve",
    }
    by_name = {row["measure"]: row for row in rows}
    for measure, base in baseline_of.items():
        row, ref = by_name[measure], by_name[base]
        row["baseline"] = base
        for q in ("p50", "p99", "max"):
            row[f"{q}_ratio"] = row[f"{q}_ms"] / ref[f"{q}_ms"] if ref[f"{q}_ms"] > 0 else None
    return {
        "interface": interface,
        "channel": channel,
        "periods": stats.periods,
        "mode_mpc_share": trace.metrics()["time_share"]["mpc"],
        "deadline_misses": stats.deadline_misses,
        "missing_commands": sim.stats.missing_commands,
        "rows": rows,
    }


def format_table(result: dict[str, object]) -> str:
    """The result as a small Markdown table."""
    lines = [
        f"bus {result['interface']} {result['channel']}: {result['periods']} periods, "
        f"MPC chosen {result['mode_mpc_share']:.0%} of periods, "
        f"{result['deadline_misses']} deadline misses, "
        f"{result['missing_commands']} missing commands",
        "",
        "| measure | n | p50 [ms] | p99 [ms] | max [ms] | x baseline (p50 / p99 / max) |",
        "|---|---:|---:|---:|---:|---|",
    ]

    def ratio(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    for row in result["rows"]:  # type: ignore[attr-defined]
        ratios = (
            " / ".join(ratio(row[f"{q}_ratio"]) for q in ("p50", "p99", "max"))
            if "baseline" in row
            else ""
        )
        lines.append(
            f"| {row['measure']} | {row['n']} | {row['p50_ms']:.3f} | {row['p99_ms']:.3f} "
            f"| {row['max_ms']:.3f} | {ratios} |"
        )
    return "\n".join(lines)


START_CHILD = """
import sys, time
spawn = float(sys.argv[1])
import can
from safeacc.can_bridge import Codec, stamp
from safeacc.monitor.loop import Monitor
imported = time.time()
import threading, uuid, json
ch = uuid.uuid4().hex
mon, peer = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
stop = threading.Event()
def send():
    tx = Codec()
    while not stop.is_set():
        now = time.time()
        peer.send(tx.encode("LeadObject", {"Valid": 1, "Distance": 49.0, "RelativeSpeed": 0.0,
                                           "SampleTime": stamp(now)}, sampled=now))
        peer.send(tx.encode("EgoState", {"Speed": 20.0, "Accel": 0.0,
                                         "SampleTime": stamp(now)}, sampled=now))
        stop.wait(0.05)
if __name__ == "__main__":
    monitor = Monitor(mon).start()
    started = time.time()
    threading.Thread(target=send, daemon=True).start()
    rx, first, decided = Codec(), None, None
    while decided is None:
        msg = peer.recv(10.0)
        if msg is None:
            break
        if msg.arbitration_id != 0x200:
            continue
        mode = rx.decode(msg)["Mode"]
        first = first or time.time()
        decided = time.time() if mode != "FAULT" else None
    stop.set()
    monitor.stop()
    print(json.dumps({"import_s": imported - spawn, "start_s": started - spawn,
                      "first_command_s": first - spawn if first else None,
                      "first_decided_s": decided - spawn if decided else None}))
"""


PYTHON_CHILD = """
import sys, time
print(time.time() - float(sys.argv[1]))
"""
"""``--start``'s first baseline: spawn -> the interpreter's first statement [s]."""

CAN_CHILD = """
import sys, time
spawn = float(sys.argv[1])
import can
bus = can.Bus(interface="virtual", channel="start-baseline")
bus.send(can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False))
print(time.time() - spawn)
bus.shutdown()
"""
"""``--start``'s second baseline: spawn -> the return of one ``send`` after ``import
can`` on a virtual bus [s]: what a monitor on python-can cannot go below."""


def _spawn(child: str) -> tuple[str, float]:
    """Run ``child`` in a fresh interpreter with its spawn instant (``time.time()``) as
    its argument; its last line of output and its CPU time [s] (user + system)."""
    import resource
    import subprocess

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    before, spawn = cpu(), time.time()
    out = subprocess.run(
        [sys.executable, "-c", child, repr(spawn)], capture_output=True, text=True,
        check=True, timeout=120,
    )  # fmt: skip
    return out.stdout.strip().splitlines()[-1], cpu() - before


def _spread(values: Sequence[float]) -> dict[str, float]:
    """The median and the largest of ``values``."""
    return {"median": float(np.median(values)), "max": float(max(values))}


def start_times(runs: int) -> dict[str, Any]:
    """``--start``: spawn -> first command of ``runs`` fresh processes, and the two
    baselines spawned in the same rounds (module docstring)."""
    import os

    children = {"monitor": START_CHILD, "python": PYTHON_CHILD, "can_send": CAN_CHILD}
    lines: dict[str, list[str]] = {kind: [] for kind in children}
    cpu: dict[str, list[float]] = {kind: [] for kind in children}
    load = os.getloadavg()
    for _ in range(runs):
        for kind, child in children.items():
            line, used = _spawn(child)
            lines[kind].append(line)
            cpu[kind].append(used)
    rows = [json.loads(line) for line in lines["monitor"]]
    python = [float(line) for line in lines["python"]]
    bare_can = [float(line) for line in lines["can_send"]]
    first = float(np.median([r["first_command_s"] for r in rows]))
    keys = ("import_s", "start_s", "first_command_s", "first_decided_s")
    return {
        "runs": runs,
        "load_average": load,
        "load_average_end": os.getloadavg(),
        **{k: _spread([r[k] for r in rows]) for k in keys},
        "baseline_python_s": _spread(python),
        "baseline_can_send_s": _spread(bare_can),
        # the whole child's CPU: the monitor's runs on until its first decided command
        "cpu_s": {kind: _spread(v) for kind, v in cpu.items()},
        "first_command_over_python": first / float(np.median(python)),
        "first_command_over_can_send": first / float(np.median(bare_can)),
    }


FLOOD_CHILD = """
import json, signal, socket, struct, sys, time
channel, rate = sys.argv[1], float(sys.argv[2])
s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, b"")  # it receives nothing
s.bind((channel,))
frames = [struct.pack("=IB3x8s", 0x700 + i % 0x100, 8, bytes(8)) for i in range(256)]
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
sent, begin = 0, time.perf_counter()
print("ready", flush=True)
while not stop:
    delay = begin + sent / rate - time.perf_counter()
    if delay > 0.0:
        time.sleep(delay)
    try:
        s.send(frames[sent % len(frames)])
    except OSError:  # ENOBUFS: try again
        continue
    sent += 1
print(json.dumps({"sent": sent, "seconds": time.perf_counter() - begin,
                  "cpu_s": time.process_time()}))
"""


def flood(
    rate: float, seconds: float, interface: str = "virtual", channel: str | None = None
) -> dict[str, object]:
    """``--flood``: SpeedCommand intervals under ``rate`` frames/s of other ids.

    Raises :class:`can_bridge.BusError` when the bus cannot be opened.
    """
    import os
    import subprocess
    import threading

    kernel = interface == "socketcan"  # the flood from another process (module docstring)
    ch = channel or ("vcan0" if kernel else uuid.uuid4().hex)
    commands_only = [{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}]
    mon_bus = open_bus(interface, ch)
    peer = open_bus(interface, ch, can_filters=commands_only if kernel else None)
    flood_bus = None if kernel else open_bus(interface, ch)
    stop = threading.Event()
    junk = [can.Message(arbitration_id=0x700 + i % 0x100, is_extended_id=False, data=bytes(8))
            for i in range(256)]  # fmt: skip

    flooded = [0]

    def flooder() -> None:
        begin = time.perf_counter()
        while rate > 0.0 and flood_bus is not None and not stop.is_set():
            due = begin + flooded[0] / rate
            delay = due - time.perf_counter()
            if delay > 0.0:
                time.sleep(delay)
            flood_bus.send(junk[flooded[0] % len(junk)])
            flooded[0] += 1

    def sensors() -> None:
        tx = Codec()
        while not stop.is_set():
            now = time.time()
            peer.send(tx.encode("LeadObject", {"Valid": 1, "Distance": 49.0,
                                               "RelativeSpeed": 0.0, "SampleTime": stamp(now)},
                                sampled=now))  # fmt: skip
            peer.send(
                tx.encode(
                    "EgoState", {"Speed": 20.0, "Accel": 0.0, "SampleTime": stamp(now)}, sampled=now
                )
            )
            stop.wait(0.1)

    arrivals: list[float] = []
    child: dict[str, float] = {}
    started = time.monotonic()
    with Monitor(mon_bus, Config()) as monitor:
        threading.Thread(target=sensors, daemon=True).start()
        while time.monotonic() < started + 300.0:  # the MPC answers (its worker is up)
            history = monitor.records
            if history and history[-1].mpc_time is not None:
                break
            time.sleep(0.1)
        ready = time.monotonic() - started
        proc = None
        if kernel and rate > 0.0:
            proc = subprocess.Popen(
                [sys.executable, "-c", FLOOD_CHILD, ch, repr(rate)],
                stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
            assert proc.stdout is not None
            proc.stdout.readline()  # "ready": flooding
        elif not kernel:
            threading.Thread(target=flooder, daemon=True).start()
        before = monitor.stats
        cpu0, begin, end = time.process_time(), time.time(), time.monotonic() + seconds
        while time.monotonic() < end:
            msg = peer.recv(0.5)
            if msg is not None and msg.arbitration_id == 0x200 and msg.timestamp >= begin:
                arrivals.append(msg.timestamp)  # the bus's: not when this thread reads it
        cpu = time.process_time() - cpu0
        after = monitor.stats
        n = after.periods - before.periods
        answered = [r.mpc_time is not None for r in (monitor.records[-n:] if n else [])]
        stop.set()
        if proc is not None:
            proc.terminate()
            child = json.loads(proc.communicate(timeout=60)[0].strip().splitlines()[-1])
    for bus in (mon_bus, peer, flood_bus):
        if bus is not None:
            bus.shutdown()
    gaps = np.diff(np.asarray(arrivals[10:])) * 1e3  # after the start-up
    achieved = child["sent"] / child["seconds"] if child else flooded[0] / seconds
    return {
        "interface": interface, "channel": ch, "flood_from": "process" if kernel else "thread",
        "rate_per_s": rate, "achieved_per_s": achieved, "seconds": seconds,
        "mpc_ready_s": ready, "commands": len(arrivals),
        "interval_ms": {q: float(np.percentile(gaps, p)) for q, p in
                        (("p50", 50), ("p99", 99), ("p99.9", 99.9), ("max", 100))},
        "mpc_answered_share": float(np.mean(answered)) if answered else None,
        "deadline_misses": after.deadline_misses - before.deadline_misses,
        "cpu_s_per_s": cpu / seconds,
        "flooder_cpu_s_per_s": child["cpu_s"] / child["seconds"] if child else None,
        "load_average": os.getloadavg(),
    }  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); 1 when the bus cannot be opened."""
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.monitor_latency", description=__doc__.split("\n")[0]
    )
    p.add_argument("--interface", default="virtual")
    p.add_argument("--channel", default=None, help="default: a fresh virtual channel / vcan0")
    p.add_argument("--periods", type=int, default=6000)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument(
        "--start",
        type=int,
        default=None,
        metavar="N",
        help="measure spawn -> first command of N fresh processes instead",
    )
    p.add_argument(
        "--flood",
        type=float,
        default=None,
        metavar="RATE",
        help="measure the command intervals under RATE frames/s of other ids",
    )
    p.add_argument("--seconds", type=float, default=30.0, help="--flood: how long [s]")
    args = p.parse_args(argv)
    if args.start is not None:
        print(json.dumps(start_times(args.start)))
        return 0
    if args.flood is not None:
        try:
            for rate in (0.0, args.flood):  # the same run without the flood first
                print(json.dumps(flood(rate, args.seconds, args.interface, args.channel)))
        except BusError as exc:
            print(f"benchmarks.monitor_latency: error: {exc}", file=sys.stderr)
            return 1
        return 0
    channel = args.channel or ("vcan0" if args.interface == "socketcan" else uuid.uuid4().hex)
    try:
        result = run(args.interface, channel, args.periods)
    except BusError as exc:
        print(f"benchmarks.monitor_latency: error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(result) if args.json else format_table(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
