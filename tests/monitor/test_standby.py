"""The hot standby (:mod:`safeacc.monitor.standby`): a second monitor on the same bus that
decides every period, stays silent while the primary sends, and takes over when it stops.

Lock-step on the virtual bus: bus-sim, the primary and the standby on one simulated
time (the standby's clock a follower of the primary's, its period released after the
primary's), so the period of the takeover is exact whatever the machine's load.  The
primary "dies" by a bus that stops passing its sends (a process that hung or crashed, as
the bus sees it).
"""

from __future__ import annotations

import itertools
import queue
import re
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import can
import pytest

from safeacc.can_bridge import Codec, FrameError
from safeacc.monitor import LockstepClock, Monitor, MonitorOptions, run_bus_sim
from safeacc.monitor import faults as F
from safeacc.monitor.bus_sim import bus_world
from safeacc.monitor.clock import Tick
from safeacc.monitor.inputs import Watched
from safeacc.monitor.loop import PeriodRecord
from safeacc.monitor.standby import WATCHED, PrimaryWatch
from safeacc.sim.scenarios import from_profile
from safeacc.sim.simulation import Trace
from tests.monitor.test_loop import CONFIG

PERIOD = CONFIG.control.period
DEATH = 100
"""The primary's last SpeedCommand is that of period DEATH - 1."""


class Muted:
    """A python-can bus whose sends stop while ``muted`` is set (its receive side and
    everything else are the bus's); each dropped send takes ``stall`` [s] of wall time (a
    primary slowed by a loaded machine)."""

    def __init__(self, bus: can.BusABC, stall: float = 0.0) -> None:
        self.bus = bus
        self.stall = stall
        self.muted = False
        self.dropped = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.muted:
            self.dropped += 1
            time.sleep(self.stall)
            return
        self.bus.send(msg, timeout)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.bus, name)


@dataclass
class Mute(F.Fault):
    """bus-sim's side of the test: from period ``first`` on, the primary's bus is muted
    (until ``last``); the frames pass unchanged."""

    bus: Muted | None = None

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        assert self.bus is not None
        self.bus.muted = True
        return frames

    def observe(self, period: int, frames: list[can.Message]) -> None:
        if self.bus is not None and period > self.last:
            self.bus.muted = False


class CommandLog(can.Listener):
    """Every SpeedCommand on the bus through one codec of its own (an actuator's E2E
    check that is never reset): the frames, and the refused ones."""

    def __init__(self) -> None:
        self.codec = Codec()
        self.frame_id = self.codec.database.get_message_by_name("SpeedCommand").frame_id
        self.decoded: list[dict] = []
        self.refused: list[str] = []

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id != self.frame_id:
            return
        try:
            self.decoded.append(self.codec.decode(msg))
        except FrameError as exc:
            self.refused.append(exc.reason.value)


@dataclass
class Pair:
    trace: Trace
    primary: list[PeriodRecord]
    standby: list[PeriodRecord]
    standby_monitor: Monitor
    commands: CommandLog
    bus: Any = field(default=None)


def run_pair(
    death: int, back: float = float("inf"), duration: float = 20.0, stall: float = 0.0
) -> Pair:
    """Following at 20 m/s; the primary's sends stop from period ``death`` (and pass
    again after period ``back``), each taking ``stall`` [s] while they do."""
    world, errors = bus_world(CONFIG, kind="none", seed=3)
    lead = from_profile([0.0, duration], [20.0, 20.0], 60.0, 20.0)
    log = CommandLog()
    ch = f"test-standby-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=ch) as sim_bus, \
            can.Bus(interface="virtual", channel=ch) as p_bus, \
            can.Bus(interface="virtual", channel=ch) as s_bus, \
            can.Bus(interface="virtual", channel=ch) as log_bus:  # fmt: skip
        notifier = can.Notifier(log_bus, [log], timeout=0.02)
        muted = Muted(p_bus, stall)
        clock = LockstepClock()
        primary = Monitor(muted, CONFIG, clock=clock)  # type: ignore[arg-type]
        standby = Monitor(s_bus, CONFIG, MonitorOptions(standby=True), clock=clock.follower())
        with primary, standby:
            trace = run_bus_sim(
                sim_bus, lead, CONFIG, clock=clock, world=world, errors=errors,
                faults=[Mute(first=death, last=back, bus=muted)],
            )  # fmt: skip
        notifier.stop()
    return Pair(trace, primary.records, standby.records, standby, log, trace.extra["bus"])


@pytest.fixture(scope="module")
def handover() -> Pair:
    return run_pair(DEATH)


def test_the_standby_is_silent_while_the_primary_sends(handover: Pair) -> None:
    """Up to the takeover every period of the standby is decided but passive, its
    request in flight the primary's of the same period (the standby's period runs after
    the primary's); bus-sim got exactly one command a period."""
    s = handover.standby
    assert all(r.passive for r in s[:DEATH])
    for k in range(DEATH):
        assert s[k].accel_request == handover.primary[k].accel_request
    stats = handover.standby_monitor.stats
    assert stats.passive_periods == DEATH and stats.watched_refused == 0
    assert stats.watched_dropped == 0


def test_the_standby_takes_over_in_the_period_the_primary_misses(handover: Pair) -> None:
    """The primary's last command is that of period DEATH - 1; in period DEATH the
    standby finds no command of the primary since its last tick and sends that period's:
    no period without a command for the vehicle; no collision, every command of the
    standby at or below its v_max."""
    stats = handover.standby_monitor.stats
    assert stats.takeover_period == DEATH
    assert not any(r.passive for r in handover.standby[DEATH:])
    assert handover.bus.stats.missing_commands == 0
    assert all(r.command is not None for r in handover.bus.records)
    assert not handover.trace.metrics()["collided"]
    for r in handover.standby[DEATH:]:
        assert r.target_speed <= r.v_max
        assert r.mode != "EMERGENCY"


def test_the_vehicle_sees_one_alive_counter_sequence(handover: Pair) -> None:
    """An actuator's E2E check that is never reset accepts every SpeedCommand, the
    standby's first included: its counter continues the primary's last."""
    log = handover.commands
    assert log.refused == []
    steps = handover.trace.t.size - 1
    assert len(log.decoded) == steps + 1  # one a period, plus the final EMERGENCY
    counters = [int(c["Counter"]) for c in log.decoded]
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))


def test_a_primary_that_comes_back_gets_the_bus_back() -> None:
    """The primary's sends stop after period 39 and pass again from period 61 (a stall,
    its counters moved on meanwhile): the standby takes over in period 40 and, after two
    of the primary's commands in sequence (61 and 62, taken at its ticks of the same
    periods), yields at 62 and is passive from then on: two senders in period 61 only,
    and a command in every period.  The muted primary is slowed (10 ms a send, 30 ms a
    period, where bus-sim alone takes about 1 ms): bus-sim settles the primary before it
    releases the standby's period, so the verdicts do not depend on the machine's load."""
    r = run_pair(40, back=60, duration=10.0, stall=0.01)
    stats = r.standby_monitor.stats
    flags = "".join("P" if x.passive else "A" for x in r.standby)
    assert re.fullmatch("P{40}A{22}P+", flags), flags
    assert stats.takeovers == 1 and stats.yields == 1 and stats.takeover_period == 40
    assert r.bus.stats.missing_commands == 0
    assert not r.trace.metrics()["collided"]


def _command(codec: Codec, accel: float, arrival: float) -> Watched:
    msg = codec.encode("SpeedCommand", {"Mode": "MPC", "TargetSpeed": 10.0, "AccelRequest": accel})
    return Watched(msg, arrival)


def test_primary_watch_counts_accepted_commands_and_refused_frames() -> None:
    """``observe`` returns the primary's SpeedCommands it accepted; a frame with a bad CRC
    is counted and changes nothing."""
    sender = Codec()
    watch = PrimaryWatch()
    assert watch.observe([], None) == 0 and watch.last_arrival is None
    assert watch.observe([_command(sender, -1.0, 1.0)], None) == 1
    assert watch.last_accel == -1.0 and watch.last_arrival == 1.0
    bad = _command(sender, -2.0, 2.0)
    bad.msg.data[0] ^= 0xFF
    assert watch.observe([bad], None) == 0
    assert watch.refused == 1 and watch.last_accel == -1.0 and watch.last_arrival == 1.0
    assert watch.observe([_command(sender, -3.0, 5.0)], 4.9) == 1  # lock-step: the instant
    assert watch.last_arrival == 4.9 and watch.counters["SpeedCommand"] == 2


def test_the_takeover_continues_the_counters() -> None:
    sender, mine = Codec(), Codec()
    watch = PrimaryWatch()
    for _ in range(5):
        watch.observe([_command(sender, 0.0, 1.0)], None)
    watch.take_over(mine, 7)
    assert watch.active
    frame = mine.encode("SpeedCommand", {"Mode": "SAFE", "TargetSpeed": 0.0, "AccelRequest": 0.0})
    assert Codec().decode(frame)["Counter"] == 5
    # the primary again: one is not enough, and a sending standby's count is not answered
    assert watch.observe([_command(sender, 0.0, 2.0)], None) == 0
    assert watch.active and watch.last_arrival == 1.0
    assert watch.observe([_command(sender, 0.0, 2.1)], None) == 1  # the second: yield
    assert watch.yields == 1 and not watch.active and watch.last_arrival == 2.1


def test_a_standby_that_never_saw_a_primary_stays_silent() -> None:
    """No primary on the bus, inputs arriving: the standby decides every period and sends
    nothing (the vehicle's own timeout brakes), never taking over a stream it has not
    seen."""
    ch = f"test-standby-{uuid.uuid4().hex}"
    codec = Codec()
    with can.Bus(interface="virtual", channel=ch) as sensors, \
            can.Bus(interface="virtual", channel=ch) as s_bus, \
            can.Bus(interface="virtual", channel=ch) as listener:  # fmt: skip
        clock = LockstepClock()
        standby = Monitor(s_bus, CONFIG, MonitorOptions(standby=True), clock=clock)
        sent = 0
        with standby:
            for k in range(10):
                t = k * PERIOD
                stamp = round(t * 1000.0) % 65536
                sensors.send(codec.encode("LeadObject", {"Valid": 1, "Distance": 60.0,
                             "RelativeSpeed": 0.0, "SampleTime": stamp}, t))  # fmt: skip
                sensors.send(codec.encode("EgoState", {"Speed": 20.0, "Accel": 0.0,
                             "SampleTime": stamp}, t))  # fmt: skip
                sent += 2
                clock.tick(sent, t)
            for _ in range(500):  # a bound on the wait only (wall time), not a verdict
                if standby.stats.periods >= 10:
                    break
                time.sleep(0.01)
        stats = standby.stats
        assert stats.periods == 10 and stats.passive_periods == 10
        assert stats.takeover_period is None
        outputs = {codec.database.get_message_by_name(n).frame_id for n in WATCHED}
        seen = []
        while (msg := listener.recv(timeout=0.0)) is not None:
            seen.append(msg.arbitration_id)
        assert len(seen) == 20 and not outputs & set(seen)  # the sensors' only, none at stop


class ScriptedClock:
    """A wall-clock schedule (``wall = True``: the standby's wall-clock path) whose ticks
    the test hands over one by one, each with the number of watched frames to wait for;
    it records what ``align`` is told and counts the loop's calls of ``wait``."""

    wall = True

    def __init__(self) -> None:
        self.ticks: queue.Queue[Tick] = queue.Queue()
        self.aligned: list[float] = []
        self.waits = 0
        self._cond = threading.Condition()

    def start(self) -> None:
        """Nothing to do: the test hands the ticks over."""

    def wait(self, stop: threading.Event) -> Tick | None:
        with self._cond:
            self.waits += 1
            self._cond.notify_all()
        while not stop.is_set():
            try:
                return self.ticks.get(timeout=0.05)
            except queue.Empty:
                continue
        return None

    def wake(self) -> None:
        """Nothing to do: :meth:`wait` looks at ``stop`` every 50 ms."""

    def align(self, due: float) -> None:
        self.aligned.append(due)

    def run(self, tick: Tick) -> None:
        """Hand ``tick`` over and block until the loop has finished its period (a bound
        on the wait only, 60 s of wall time, not a verdict)."""
        with self._cond:
            done = self.waits + 1
            self.ticks.put(tick)
            assert self._cond.wait_for(lambda: self.waits >= done, 60.0)


def test_on_the_wall_clock_the_standby_ticks_the_vehicles_timeout_after_each_command() -> None:
    """The wall-clock path, on a scripted schedule: after each period with a command of
    the primary the standby's next tick is put a period and ``standby_phase`` after that
    command's arrival (its bus timestamp): with the defaults the vehicle's timeout, the
    instant it would stop waiting; at the
    first tick with none since the last it takes over and sends in that tick, its
    counter continuing the primary's."""
    ch = f"test-standby-{uuid.uuid4().hex}"
    primary, observer = Codec(), Codec()
    command = {"Mode": "MPC", "TargetSpeed": 20.0, "AccelRequest": 0.5}
    with can.Bus(interface="virtual", channel=ch, preserve_timestamps=True) as p_bus, \
            can.Bus(interface="virtual", channel=ch) as s_bus, \
            can.Bus(interface="virtual", channel=ch) as listener:  # fmt: skip
        clock = ScriptedClock()
        standby = Monitor(s_bus, CONFIG, MonitorOptions(standby=True), clock=clock)  # type: ignore[arg-type]
        due = PERIOD + standby.options.standby_phase(CONFIG)  # after each command
        assert due == pytest.approx(standby.options.timeout(CONFIG))  # the defaults: its timeout
        arrivals = [5000.0 + k * PERIOD + 0.002 for k in range(5)]
        with standby:
            for k, arrival in enumerate(arrivals):
                frame = primary.encode("SpeedCommand", command)
                frame.timestamp = arrival
                p_bus.send(frame)
                clock.run(Tick(k, 0, 0, arrival + 0.01, wall=True, watched=k + 1))
            assert clock.aligned == pytest.approx([a + due for a in arrivals], abs=1e-9)
            assert standby.stats.takeover_period is None
            clock.run(Tick(5, 0, 0, arrivals[-1] + due, wall=True, watched=5))
            assert standby.stats.takeover_period == 5 and len(clock.aligned) == 5
            speed_id = observer.database.get_message_by_name("SpeedCommand").frame_id
            counters = []
            while (msg := listener.recv(timeout=0.0)) is not None:
                if msg.arbitration_id == speed_id:  # one E2E check over both senders
                    counters.append(int(observer.decode(msg)["Counter"]))
        assert counters == [0, 1, 2, 3, 4, 5]  # the primary's five, then the standby's
