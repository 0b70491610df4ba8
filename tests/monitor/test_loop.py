"""The runtime monitor on python-can virtual buses: the loop, its API, the declared
uncertainty at run time (issues 4, 7).

Every test runs the real :class:`monitor.Monitor` (the real MPC in its worker process, the
real ``SafeController.decide``) on its own virtual channel (a uuid, so tests never hear
each other), mostly in lock-step with bus-sim (:class:`monitor.LockstepClock`), which makes
the runs deterministic and independent of the machine's speed.  :func:`run` and
:func:`check_invariants` are the harness of ``test_monitor_faults.py`` and
``test_monitor_false_alarms.py`` too.
"""

from __future__ import annotations

import functools
import itertools
import logging
import math
import time
import uuid
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass

import can
import pytest

from safeacc.can_bridge import Codec, stamp
from safeacc.can_bridge.receiver import SYNC_PERIODS
from safeacc.control.controllers import MPCController
from safeacc.control.interface import Observation
from safeacc.core.config import Config, ConfigError
from safeacc.monitor import LockstepClock, Monitor, MonitorOptions, run_bus_sim
from safeacc.monitor import faults as F
from safeacc.monitor.bus_sim import BusErrors, BusSim, keeps_last, monitor_messages
from safeacc.monitor.loop import PeriodRecord
from safeacc.monitor.outputs import FAULT_BITS
from safeacc.sim.scenarios import Scenario, sinusoid, sudden_brake
from safeacc.sim.simulation import Trace, simulate
from safeacc.sim.world import World
from tests.can_bridge.test_can_bridge import SAMPLES

CONFIG = Config()
BRAKE = CONFIG.safe.emergency_brake
STATUS_STEP = 0.1  # MonitorStatus VMax resolution [m/s]


def channel() -> str:
    return f"test-monitor-{uuid.uuid4().hex}"


@dataclass
class Run:
    trace: Trace
    records: list[PeriodRecord]
    stats: object
    bus: object  # safeacc.monitor.bus_sim.BusSim
    monitor: Monitor

    @property
    def metrics(self) -> dict:
        return self.trace.metrics()

    def modes(self, first: int = 0, last: float = math.inf) -> Counter:
        return Counter(r.mode for r in self.records if first <= r.index <= last)


def run(
    scenario: Scenario,
    faults: list[F.Fault] | tuple = (),
    options: MonitorOptions | None = None,
    solver: object | None = None,
    world: World | None = None,
    errors: BusErrors | None = None,
    plant: Config | None = None,
    config: Config = CONFIG,
) -> Run:
    """``scenario`` through bus-sim and a lock-step Monitor on a fresh virtual channel.

    ``config``: the monitor's (and, unless ``plant`` says otherwise, bus-sim's vehicle's)
    configuration; ``plant``: bus-sim's vehicle's if it differs (e.g. a weaker brake).
    The advanced controller's worker runs on the run's virtual time, so a slow or hung
    solve costs its injected duration in periods, whatever the machine's load."""
    ch = channel()
    with can.Bus(interface="virtual", channel=ch) as sim_bus, \
            can.Bus(interface="virtual", channel=ch) as mon_bus:  # fmt: skip
        clock = LockstepClock()
        monitor = Monitor(mon_bus, config, options, clock=clock, solver=solver)  # type: ignore[arg-type]
        with monitor:
            trace = run_bus_sim(
                sim_bus, scenario, plant or config, options, clock=clock, faults=list(faults),
                world=world, errors=errors,
            )  # fmt: skip
    return Run(trace, monitor.records, monitor.stats, trace.extra["bus"], monitor)


def check_invariants(r: Run) -> None:
    """No collision; every SpeedCommand at or below its period's v_max; one command per
    period, and what bus-sim decoded is what the monitor recorded."""
    m = r.metrics
    assert not m["collided"], f"collision at {m['collision_time']}"
    assert m["min_gap"] > 0.0
    steps = r.trace.t.size - 1
    assert len(r.records) == steps and len(r.bus.records) == steps
    assert r.bus.stats.missing_commands == 0 and r.stats.barrier_timeouts == 0
    assert r.stats.internal_errors == 0
    for rec, seen in zip(r.records, r.bus.records, strict=True):
        assert rec.index == seen.index
        assert rec.target_speed <= rec.v_max, rec
        assert rec.target_speed >= 0.0
        assert seen.command is not None and seen.status is not None
        assert seen.command["TargetSpeed"] == rec.target_speed <= rec.v_max
        assert seen.command["AccelRequest"] == rec.accel_request
        assert seen.command["Mode"] == rec.mode
        assert seen.command["TargetSpeed"] < seen.status["VMax"] + STATUS_STEP
        assert {b for b in FAULT_BITS if seen.status[b]} == set(rec.faults)
        if rec.mode == "FAULT":
            assert rec.target_speed == 0.0
            assert rec.accel_request == -r.monitor.config.safe.emergency_brake


# ---------------------------------------------------------------------- end to end

SUDDEN_BRAKE = sudden_brake(12.0, 30.0, 12.0)


@pytest.fixture(scope="module")
def nominal() -> Run:
    return run(SUDDEN_BRAKE)


@pytest.fixture(scope="module")
def reference() -> Trace:
    return simulate("hybrid", SUDDEN_BRAKE, CONFIG)


def test_end_to_end_matches_the_simulator(nominal: Run, reference: Trace) -> None:
    """Sudden brake at 12 m/s^2 (A = 12, T = 30) over CAN equals ``simulate("hybrid")``.

    Both decide with the declared uncertainty; the monitor gets the frames' values as
    they are (quantised to 0.01) and aligns the two frames' instants within the clock
    error (0.5 ms) and the stamps' 1 ms; its lead acceleration for the MPC is a
    difference of quantised speeds.  Measured (lock-step, deterministic): mean speed
    3e-6 relative, mean gap 1.2e-3 relative, min_gap 0.0013 m, min_ttc 0.009 s, mean |a|
    0.9 %.  Tolerances, about 3-10x that: mean speed 0.1 %, mean gap 0.5 %, min_gap 0.1 m,
    min_ttc 0.1 s, mean |a| 3 %.  A Safe-only loop (no MPC) misses them by far.
    """
    got, want = nominal.metrics, reference.metrics()
    check_invariants(nominal)
    assert not want["collided"]
    assert got["duration"] == want["duration"]
    assert got["mean_speed"] == pytest.approx(want["mean_speed"], rel=1e-3)
    assert got["mean_gap"] == pytest.approx(want["mean_gap"], rel=5e-3)
    assert got["min_gap"] == pytest.approx(want["min_gap"], abs=0.1)
    assert got["min_ttc"] == pytest.approx(want["min_ttc"], abs=0.1)
    assert got["mean_abs_accel"] == pytest.approx(want["mean_abs_accel"], rel=3e-2)
    assert got["emergency_share"] == want["emergency_share"] == 0.0
    s = nominal.stats
    assert s.rejected_total == 0 and s.model_violations == 0 and s.mpc_failures == 0
    assert s.periods == len(nominal.records) and s.fault_periods == 0
    assert all(not r.faults and r.age == 0.0 for r in nominal.records)
    modes = nominal.modes()
    assert modes["MPC"] > 0 and modes["SAFE"] > 0 and modes["VMAX"] > 0
    assert all(r.advanced == "ok" for r in nominal.records)


def test_end_to_end_follows_the_simulator_period_by_period(nominal: Run, reference: Trace) -> None:
    n = min(nominal.trace.t.size, reference.t.size)
    speed_diff = abs(nominal.trace.ego_speed[:n] - reference.ego_speed[:n]).max()
    gap_diff = abs(nominal.trace.gap[:n] - reference.gap[:n]).max()
    assert speed_diff < 0.5 and gap_diff < 1.0


def test_the_pending_requests_are_those_sent(nominal: Run) -> None:
    """The decision's memory of pending requests holds what went on the bus (quantised),
    including the fail-safe requests sent without a decision."""
    safe = nominal.monitor._safe
    n = len(safe.pending)
    assert n == 1  # latency 0.1 s, period 0.1 s
    assert safe.pending == tuple(r.accel_request for r in nominal.records[::-1][:n])


def test_inside_the_declared_world_the_monitor_is_as_safe_as_proved() -> None:
    """The world at the declared bounds on the bus (bus_world: the largest lag, the full
    latency, every bus signal biased at its declared error): no collision, no fault."""
    from safeacc.monitor.bus_sim import bus_world

    world, errors = bus_world(CONFIG)
    r = run(SUDDEN_BRAKE, world=world, errors=errors)
    check_invariants(r)
    assert not any(x.faults for x in r.records)


# ---------------------------------------------------------------------- inputs lost

WINDOW = (370, 399)  # periods 37.0-39.9 s: the lead brakes at 12 m/s^2 from 37.5 s
FIRST, LAST = WINDOW


def stale_then_recovers(r: Run, bits: set[str], emergency: bool = True) -> None:
    """In the window the stale bits come after ``stale_periods``, the inputs' age grows
    (FaultLatency), the advanced controller is not used; after it everything clears."""
    in_window = [x for x in r.records if FIRST <= x.index <= LAST]
    n = MonitorOptions().stale_periods
    for x in in_window:
        if x.index >= FIRST + n:
            assert bits <= x.faults, x
            assert "FaultLatency" in x.faults  # an input older than the latency allows
            assert x.age > 0.0 or "FaultLeadStale" not in bits  # (the lead's age)
            assert x.mode != "MPC"
    if emergency:  # the lead may have stopped dead: the gap bound reaches 0
        assert any(x.gap <= 0.0 and x.mode == "EMERGENCY" for x in in_window)
    after = [x for x in r.records if LAST + 3 <= x.index <= LAST + 10]
    assert after and all(not (bits & x.faults) and x.age == 0.0 for x in after)
    assert all(x.mode != "EMERGENCY" and x.gap > 5.0 for x in after)


def test_dropped_frames_lead_to_emergency_and_recover() -> None:
    """LeadObject and EgoState lost for 3 s while the lead brakes hard."""
    drops = [F.parse(f"drop-lead:{FIRST}:{LAST}"), F.parse(f"drop-ego:{FIRST}:{LAST}")]
    r = run(SUDDEN_BRAKE, drops)
    check_invariants(r)
    stale_then_recovers(r, {"FaultLeadStale", "FaultEgoStale"})
    # the counters jumped by 31 (15 mod 16, beyond MaxDeltaCounter), after 3 s without a
    # frame: longer than the receiver's resync time, so the first new frames start a new
    # sequence, taken once it is confirmed (SYNC_PERIODS - 1 of each id UNCONFIRMED)
    assert r.stats.rejected == {"UNCONFIRMED": 2 * (SYNC_PERIODS - 1)}
    # the gap bound while blind: the last gap moved forward by the age (7a): the most
    # the ego can cover at a_m from the speed bound
    last = r.records[FIRST - 1]
    k0 = FIRST - 1
    v0 = round(float(r.trace.ego_speed[k0]), 2) + CONFIG.uncertainty.ego_speed_error
    a_m = CONFIG.vehicle.max_accel
    for x in r.records[FIRST + 1 : FIRST + 8]:
        t = x.age
        assert t == pytest.approx((x.index - k0) * 0.1 - MonitorOptions().allowance(CONFIG))
        assert x.gap == pytest.approx(last.gap - v0 * t - 0.5 * a_m * t * t, abs=0.02)


def test_dropped_lead_only() -> None:
    """The ego still measured: its newer frames are aligned to the old lead frame."""
    r = run(SUDDEN_BRAKE, [F.parse(f"drop-lead:{FIRST}:{LAST}")])
    check_invariants(r)
    stale_then_recovers(r, {"FaultLeadStale"})
    assert all("FaultEgoStale" not in x.faults for x in r.records)


def test_stale_ego_only() -> None:
    """EgoState lost while the lead is still seen: FaultEgoStale, the MPC is not used, and
    the old ego frame is moved to the lead's instant at the vehicle's rates."""
    r = run(SUDDEN_BRAKE, [F.parse(f"drop-ego:{FIRST}:{LAST}")])
    check_invariants(r)
    stale_then_recovers(r, {"FaultEgoStale"}, emergency=False)
    assert all("FaultLeadStale" not in x.faults for x in r.records)
    assert any(x.mode == "EMERGENCY" for x in r.records if FIRST <= x.index <= LAST)


@pytest.mark.parametrize(
    ("kind", "reason", "stale"),
    [
        ("corrupt-crc", "CRC_MISMATCH", True),
        ("lead-out-of-range", "OUT_OF_RANGE", True),
        ("repeat-counter", "COUNTER_REPEATED", False),
    ],
)
def test_rejected_frames(kind: str, reason: str, stale: bool, nominal: Run) -> None:
    r = run(SUDDEN_BRAKE, [F.parse(f"{kind}:{FIRST}:{LAST}")])
    check_invariants(r)
    periods = LAST - FIRST + 1
    per_period = 1
    assert r.stats.rejected[reason] == periods * per_period
    # no LeadObject taken for longer than the resync time: a new sequence, confirmed
    assert r.stats.rejected.get("UNCONFIRMED", 0) == (SYNC_PERIODS - 1 if stale else 0)
    assert set(r.stats.rejected) <= {reason, "COUNTER_SKIPPED", "UNCONFIRMED"}
    assert r.stats.rejected_total == sum(r.stats.rejected.values())
    for x, seen in zip(r.records, r.bus.records, strict=True):
        if FIRST <= x.index <= LAST:
            assert "FaultRejected" in x.faults
        if x.index == LAST:
            assert seen.status["RejectedFrames"] >= periods * per_period
    assert r.bus.records[-1].status["RejectedFrames"] == r.stats.rejected_total
    assert all("FaultRejected" not in x.faults for x in r.records[LAST + 3 :])
    if stale:
        stale_then_recovers(r, {"FaultLeadStale"})
    else:
        # the valid frames still arrive: the drive is the nominal one, period by period
        assert all("FaultLeadStale" not in x.faults for x in r.records)
        assert [x.target_speed for x in r.records] == [x.target_speed for x in nominal.records]
        assert r.metrics["min_gap"] == nominal.metrics["min_gap"]


def test_frames_of_other_ids_never_reach_the_monitor(nominal: Run) -> None:
    """20 frames of unknown ids per period: the bus's filters (python-can can_filters; the
    kernel's on SocketCAN) pass the input ids only, so nothing is even counted and the drive
    is the nominal one."""
    r = run(SUDDEN_BRAKE, [F.parse(f"unknown-flood:{FIRST}:{LAST}")])
    check_invariants(r)
    assert r.stats.rejected == {} and r.stats.ignored_frames == 0
    assert all("FaultRejected" not in x.faults for x in r.records)
    assert [x.accel_request for x in r.records] == [x.accel_request for x in nominal.records]


# ---------------------------------------------------------------------- the advanced controller


def test_advanced_controller_asking_60_is_capped() -> None:
    """advanced = "can": a rogue controller asks 60 m/s every period."""
    r = run(SUDDEN_BRAKE, [F.parse("advanced-60")], MonitorOptions(advanced="can"))
    check_invariants(r)
    moving = [x for x, v in zip(r.records, r.trace.ego_speed, strict=False) if v > 0.5]
    assert all(x.v_advanced == 60.0 for x in r.records)
    assert all(x.target_speed <= x.v_max < 60.0 for x in r.records)
    assert r.stats.advanced_stale_periods == 0
    assert all(not x.faults for x in r.records)
    assert Counter(x.mode for x in moving)["VMAX"] > len(moving) // 2
    assert all(p.status["VAdvanced"] == pytest.approx(60.0) for p in r.bus.records)


def test_advanced_can_without_a_controller_is_stale() -> None:
    r = run(sinusoid(12.0, 30.0, duration=10.0), [], MonitorOptions(advanced="can"))
    check_invariants(r)
    assert all("FaultAdvancedStale" in x.faults for x in r.records)
    assert all(x.mode != "MPC" for x in r.records)
    assert r.stats.advanced_stale_periods == len(r.records)
    assert r.stats.held_periods == 0  # no advanced request ever to replace
    assert r.metrics["mean_speed"] > 5.0  # the Safe Controller drives


def test_advanced_controller_that_stops_sending_goes_stale() -> None:
    r = run(
        sinusoid(12.0, 30.0, duration=10.0),
        [F.AdvancedSender(0, 39, 15.0)],
        MonitorOptions(advanced="can"),
    )
    check_invariants(r)
    n = MonitorOptions().stale_periods
    assert all("FaultAdvancedStale" not in x.faults for x in r.records[:40])
    assert all("FaultAdvancedStale" in x.faults for x in r.records[39 + n :])
    assert any(x.mode == "MPC" for x in r.records[:40])  # the request was used
    assert all(x.mode != "MPC" for x in r.records[39 + n :])


SHORT = sinusoid(12.0, 30.0, duration=8.0)


def mpc(spec: str):
    return F.parse_solver(spec, functools.partial(MPCController, CONFIG))


def test_mpc_failures_are_reported_and_discarded() -> None:
    solver = mpc("mpc-raise:6:6")
    solver = F.parse_solver("mpc-fail:5:5", solver)
    solver = F.parse_solver("mpc-fail:20:20", solver)
    r = run(SHORT, solver=solver)
    check_invariants(r)
    asked = [x for x in r.records if x.advanced is not None]
    assert [x.advanced for x in asked if x.advanced != "ok"] == ["failed", "exception", "failed"]
    for i in (5, 6, 20):
        assert "FaultMpc" in asked[i].faults and asked[i].mode != "MPC"
    assert r.stats.mpc_failures == 3 and r.stats.internal_errors == 0
    assert r.modes()["MPC"] > 0


def test_a_slow_mpc_costs_a_few_periods_of_proposals_never_a_command() -> None:
    """A 0.15 s solve (virtual time): that period and the next go without a proposal
    (late, then busy until 2.15 s), every period still gets its SpeedCommand, and the
    MPC is back after it."""
    r = run(SHORT, solver=mpc("mpc-slow=0.15:20:20"))
    check_invariants(r)
    statuses = [x.advanced for x in r.records]
    assert statuses[20:22] == ["late", "busy"]
    assert all(s == "ok" for s in statuses[:20]) and all(s == "ok" for s in statuses[22:])
    assert r.stats.deadline_misses == 1 and r.stats.advanced_busy == 1


# ---------------------------------------------------------------------- Monitor API


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    ch = channel()
    with can.Bus(interface="virtual", channel=ch) as mon, \
            can.Bus(interface="virtual", channel=ch) as peer:  # fmt: skip
        yield mon, peer


def received(bus: can.BusABC, codec: Codec, timeout: float = 5.0) -> Iterator[tuple[str, dict]]:
    """Decoded frames of ``bus`` until none arrives for ``timeout`` [s]."""
    while (msg := bus.recv(timeout)) is not None:
        name = codec.database.get_message_by_frame_id(msg.arbitration_id).name
        yield name, codec.decode(msg)


def next_frames(bus: can.BusABC, codec: Codec, names: set[str]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for name, signals in received(bus, codec):
        if name in names:
            out[name] = signals
        if set(out) == names:
            return out
    raise AssertionError(f"no {names - set(out)} on the bus")


def test_before_any_input_the_mode_is_fault(buses) -> None:
    mon, peer = buses
    clock = LockstepClock()
    codec = Codec()
    with Monitor(mon, CONFIG, clock=clock) as monitor:
        assert monitor.running
        clock.tick(0, 0.0)
        first = next_frames(peer, codec, {"SpeedCommand", "MonitorStatus"})
        tx = Codec()  # only an EgoState: still nothing to decide on
        peer.send(tx.encode("EgoState", {"Speed": 5.0, "Accel": 0.0, "SampleTime": stamp(0.1)}))
        clock.tick(1, 0.1)
        second = next_frames(peer, codec, {"SpeedCommand", "MonitorStatus"})
    for frames in (first, second):
        cmd, status = frames["SpeedCommand"], frames["MonitorStatus"]
        assert cmd["Mode"] == "FAULT" and cmd["TargetSpeed"] == 0.0
        assert cmd["AccelRequest"] == -BRAKE
        assert status["FaultLeadStale"] == 1 and status["VMax"] == 0.0
    assert first["MonitorStatus"]["FaultEgoStale"] == 1
    assert second["MonitorStatus"]["FaultEgoStale"] == 0
    assert [x.mode for x in monitor.records] == ["FAULT", "FAULT"]
    assert monitor.stats.fault_periods == 2 and not monitor.running
    # the fail-safe requests are in the decision's memory of pending requests
    assert monitor._safe.pending == (-BRAKE,)


def test_first_valid_inputs_leave_fault(buses) -> None:
    mon, peer = buses
    clock, codec, tx = LockstepClock(), Codec(), Codec()
    with Monitor(mon, CONFIG, clock=clock) as monitor:
        at = stamp(5.0)
        peer.send(tx.encode("LeadObject", {"Valid": 1, "Distance": 30.0, "RelativeSpeed": 0.0,
                                           "SampleTime": at}))  # fmt: skip
        peer.send(tx.encode("EgoState", {"Speed": 10.0, "Accel": 0.0, "SampleTime": at}))
        clock.tick(2, 5.0)
        frames = next_frames(peer, codec, {"SpeedCommand", "MonitorStatus"})
    assert frames["SpeedCommand"]["Mode"] in {"MPC", "SAFE", "VMAX"}
    assert 0.0 < frames["SpeedCommand"]["TargetSpeed"] <= monitor.records[0].v_max
    assert frames["MonitorStatus"]["FaultLeadStale"] == 0


def test_a_frame_from_the_future_or_replayed_is_refused(buses) -> None:
    mon, peer = buses
    clock, codec, tx = LockstepClock(), Codec(), Codec()
    lead = {"Valid": 1, "Distance": 30.0, "RelativeSpeed": 0.0}
    with Monitor(mon, CONFIG, clock=clock) as monitor:
        peer.send(tx.encode("LeadObject", {**lead, "SampleTime": stamp(5.0)}))
        peer.send(tx.encode("EgoState", {"Speed": 10.0, "Accel": 0.0, "SampleTime": stamp(5.0)}))
        clock.tick(2, 5.0)
        next_frames(peer, codec, {"SpeedCommand", "MonitorStatus"})
        peer.send(tx.encode("LeadObject", {**lead, "SampleTime": stamp(5.3)}))  # future
        peer.send(tx.encode("LeadObject", {**lead, "SampleTime": stamp(4.9)}))  # older
        clock.tick(4, 5.1)
        status = next_frames(peer, codec, {"SpeedCommand", "MonitorStatus"})["MonitorStatus"]
    assert monitor.stats.rejected == {"FROM_FUTURE": 1, "NOT_FRESH": 1}
    assert status["FaultRejected"] == 1 and status["FaultLatency"] == 1


def test_stop_sends_a_last_emergency_command_and_nothing_after(buses) -> None:
    """Wall clock (the default): periods run by themselves; stop() -> EMERGENCY, last."""
    mon, peer = buses
    codec = Codec()
    monitor = Monitor(mon, CONFIG)
    monitor.start()
    try:
        first = next_frames(peer, codec, {"SpeedCommand"})["SpeedCommand"]
        assert first["Mode"] == "FAULT"
        with pytest.raises(RuntimeError, match="already started"):
            monitor.start()
    finally:
        monitor.stop()
    assert not monitor.running
    frames = list(received(peer, codec, timeout=0.5))
    commands = [s for n, s in frames if n == "SpeedCommand"]
    assert commands, "no SpeedCommand after stop()"
    assert commands[-1] == {**commands[-1], "Mode": "EMERGENCY", "TargetSpeed": 0.0,
                            "AccelRequest": -BRAKE}  # fmt: skip
    assert frames[-1][0] == "SpeedCommand"  # nothing after the final command
    monitor.stop()  # idempotent: no second final command
    assert peer.recv(0.2) is None
    assert monitor.stats.periods >= 1


def test_stop_does_not_wait_for_a_hung_mpc(buses) -> None:
    """The MPC hangs for 30 s in its first solve; stop() still returns before the hang
    would have ended (a comparison of 30 s against a period, not a timing threshold),
    and the final EMERGENCY is the last frame."""
    mon, peer = buses
    codec, tx = Codec(), Codec()
    monitor = Monitor(mon, CONFIG, solver=mpc("mpc-hang=30:0:0"))
    monitor.start()
    try:  # until the worker (started in the background) has taken the hanging call
        for _ in range(600):
            now = time.time()
            at = stamp(now)
            peer.send(tx.encode("LeadObject", {"Valid": 1, "Distance": 30.0,
                                               "RelativeSpeed": 0.0, "SampleTime": at},
                                sampled=now))  # fmt: skip
            peer.send(tx.encode("EgoState", {"Speed": 10.0, "Accel": 0.0, "SampleTime": at},
                                sampled=now))  # fmt: skip
            time.sleep(0.1)
            if any(r.advanced in ("late", "busy") for r in monitor.records):
                break
    finally:
        start = time.monotonic()
        monitor.stop()
        took = time.monotonic() - start
    assert took < 15.0, f"stop() waited {took:.1f} s for the hung solve"
    frames = [n_s for n_s in received(peer, codec, timeout=0.5)]
    assert frames[-1][0] == "SpeedCommand" and frames[-1][1]["Mode"] == "EMERGENCY"
    assert any(r.advanced in ("late", "busy") for r in monitor.records)
    assert all(r.mode != "MPC" for r in monitor.records)


def test_stop_logs_a_structured_line(buses, caplog) -> None:
    mon, _ = buses
    clock = LockstepClock()
    with caplog.at_level(logging.INFO, logger="monitor"), Monitor(mon, CONFIG, clock=clock):
        clock.tick(0, 0.0)
    lines = [r.getMessage() for r in caplog.records if r.name == "monitor"]
    assert any(line.startswith("event=start ") and "allowance_s=" in line for line in lines)
    stop = [line for line in lines if line.startswith("event=stop ")]
    b = CONFIG.safe.emergency_brake
    assert len(stop) == 1 and "final_mode=EMERGENCY" in stop[0] and f"final_accel=-{b:g}" in stop[0]


def test_stop_without_start_does_nothing(buses) -> None:
    mon, peer = buses
    Monitor(mon, CONFIG).stop()
    assert peer.recv(0.2) is None


def test_bad_options_are_refused(buses) -> None:
    mon, _ = buses
    with pytest.raises(ConfigError) as info:
        Monitor(mon, CONFIG, MonitorOptions(stale_periods=0))
    assert info.value.key == "monitor.stale_periods"
    with pytest.raises(ConfigError) as info:
        Monitor(mon, CONFIG, MonitorOptions(mpc_budget=1.0))
    assert info.value.key == "monitor.mpc_budget"
    with pytest.raises(ConfigError) as info:  # the bus cannot be more exact than 0.005 m
        Monitor(mon, CONFIG.replace(uncertainty={"gap_error": 0.0}))
    assert info.value.key == "uncertainty.gap_error"


def test_a_decision_on_an_old_frame_reaches_the_emergency_rate() -> None:
    """The decision's bounds moved forward by the age (7a): with the inputs old enough the
    gap bound is gone and the request is -b, as the stale-input fault needs."""
    from safeacc.control.controllers import SafeController

    safe = SafeController(CONFIG)
    obs = Observation(40.0, 15.0, 0.0, 15.0)
    assert not safe.decide(obs, None).emergency
    ages = [0.1 * k for k in range(1, 20)]
    bounds = [float(SafeController(CONFIG).decide(obs, None, age=a).bounds.gap) for a in ages]
    assert all(b2 < b1 for b1, b2 in itertools.pairwise(bounds))
    d = SafeController(CONFIG).decide(obs, None, age=2.0)
    assert d.emergency and float(d.v_max) == 0.0 and float(d.accel) == -BRAKE


@pytest.mark.parametrize(
    ("timeout", "deadline", "braking", "keeps"),
    [
        (0.25, 10.09, False, True),  # the guest's contract: the last command still holds
        (0.25, 10.25, False, False),  # waited the whole timeout: brake
        (0.11, 10.11, False, False),  # the defaults: bus-sim waits until the timeout
        (0.25, 10.09, True, False),  # braking at the fallback already: until a command
    ],
)
def test_a_late_command_keeps_the_last_request_within_the_timeout(
    timeout: float, deadline: float, braking: bool, keeps: bool
) -> None:
    """bus-sim in real time, a period without a new command, the last one arrived at
    10.0 s: the vehicle keeps applying it while the contract's ``command_timeout`` has not
    run out when bus-sim stops waiting (``deadline``), and brakes once it has."""
    assert keeps_last(deadline, 10.0, timeout, braking) is keeps


def test_bus_sim_starts_the_monitors_links_after_its_backlog() -> None:
    """bus-sim in real time, before its lock: the socket holds the monitor's frames from
    before the drive, across a drop (a full socket buffer while bus-sim started in a slow
    guest: counters 0-7, then 11-12).  Its next frames (13) are taken, and nothing
    after the backlog is refused; before, the references stayed at 7 and every frame of
    each message read COUNTER_SKIPPED until the counter came round (1.3 s)."""
    assert set(monitor_messages()) == {"SpeedCommand", "MonitorStatus", "AccStatus"}
    name = channel()
    monitor_bus = can.Bus(interface="virtual", channel=name)
    sim_bus = can.Bus(interface="virtual", channel=name)
    try:
        sim = BusSim(sim_bus, CONFIG)
        codec = Codec()
        signals = {m: SAMPLES[m] for m in monitor_messages()}

        def period(send: bool) -> None:
            for message, values in signals.items():
                frame = codec.encode(message, values)
                if send:
                    monitor_bus.send(frame)

        for k in range(13):
            period(send=k < 8 or k >= 11)  # 8, 9, 10 dropped
        sim._start_links()
        refused_before = sum(sim._rejected.values())
        period(send=True)
        got = [sim._recv(time.monotonic() + 5.0) for _ in signals]  # queued already
        assert [g[0] for g in got if g is not None] == list(signals)
        assert [g[1]["Counter"] for g in got if g is not None] == [13, 13, 13]
        assert sum(sim._rejected.values()) == refused_before  # counted, the backlog's only
    finally:
        monitor_bus.shutdown()
        sim_bus.shutdown()
