"""The ACC in the monitor on python-can virtual buses (issue 14): DriverInput in, AccStatus
out, the state and the command checked each period; no phantom braking, no chatter.

The real Monitor (``acc=True``, the MPC in its worker process) in lock-step with bus-sim;
the driver is :class:`safeacc.monitor.driver.DriverSender`, the sensor sampling offset
:class:`safeacc.monitor.faults.Delay` (the LeadObject sampled that much before the
EgoState), the sensor errors at the declared bounds (:func:`bus_world`).
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import can
import numpy as np
import pytest

from safeacc.acc import layer
from safeacc.acc.comfort import figures
from safeacc.acc.controller import Action, Script, script
from safeacc.acc.machine import State
from safeacc.acc.scenarios import Traffic, cut
from safeacc.can_bridge import Codec, FrameError, stamp
from safeacc.core.config import Config
from safeacc.monitor import LockstepClock, Monitor, run_bus_sim
from safeacc.monitor import faults as F
from safeacc.monitor.bus_sim import bus_world
from safeacc.monitor.driver import (
    DriverLink,
    DriverSender,
    input_of,
    parse_script,
    send_script,
    signals_of,
)
from safeacc.monitor.loop import PeriodRecord
from safeacc.monitor.options import MonitorOptions
from safeacc.sim.scenarios import Scenario, from_profile
from safeacc.sim.simulation import Trace

CONFIG = Config()
PERIOD = CONFIG.control.period


class StatusLog(can.Listener):
    """Decodes every AccStatus on the bus (a third node: the instrument cluster)."""

    def __init__(self) -> None:
        self.codec = Codec()
        self.frames: list[dict] = []

    def on_message_received(self, msg: can.Message) -> None:
        try:
            signals = self.codec.decode(msg)
        except FrameError:
            return
        if msg.arbitration_id == self.codec.database.get_message_by_name("AccStatus").frame_id:
            self.frames.append(signals)


@contextmanager
def buses() -> Iterator[tuple[can.BusABC, can.BusABC, StatusLog]]:
    """The simulator's and the monitor's bus on a fresh virtual channel, and the log of a
    third node's (the instrument cluster's) AccStatus frames, listened to until the end."""
    ch = f"test-driver-{uuid.uuid4().hex}"
    log = StatusLog()
    with can.Bus(interface="virtual", channel=ch) as sim_bus, \
            can.Bus(interface="virtual", channel=ch) as mon_bus, \
            can.Bus(interface="virtual", channel=ch) as hud_bus:  # fmt: skip
        notifier = can.Notifier(hud_bus, [log], timeout=0.02)
        yield sim_bus, mon_bus, log
        notifier.stop()


@dataclass
class Run:
    trace: Trace
    records: list[PeriodRecord]
    monitor: Monitor
    status: list[dict]


def run(
    scenario: Scenario,
    driver: Script,
    offset: float = 0.0,
    kind: str = "adversarial",
    extra: tuple[F.Fault, ...] = (),
    config: Config = CONFIG,
) -> Run:
    world, errors = bus_world(config, kind=kind, seed=3)
    faults: list[F.Fault] = [DriverSender(script=driver, period=PERIOD), *extra]
    if offset > 0.0:
        faults.append(F.Delay(0, float("inf"), offset))
    with buses() as (sim_bus, mon_bus, log):
        clock = LockstepClock()
        monitor = Monitor(mon_bus, config, clock=clock, acc=True)
        with monitor:
            trace = run_bus_sim(
                sim_bus, scenario, config, clock=clock, faults=faults, world=world, errors=errors
            )
    return Run(trace, monitor.records, monitor, log.frames)


def following(duration: float = 40.0) -> Scenario:
    """Both at 20 m/s, 50 m apart or, when the ACC's gap reference is longer (the
    defaults' 8 m/s^2 brakes: 56.5 m), 2 m beyond it: steady following from the start."""
    p = layer.LayerParams.from_config(CONFIG)
    gap = max(50.0, layer.gap_reference(p, CONFIG.acc.time_gap_default, 20.0) + 2.0)
    return from_profile([0.0, duration], [20.0, 20.0], gap, 20.0)


def engaged(ups: int = 5) -> Script:
    presses = [(1.0 + 0.4 * i, "speed_up") for i in range(ups)]
    return script((0.0, "main_on"), (0.5, "set"), *presses)


def test_driver_input_signals_round_trip() -> None:
    inp = Script((Action(0.0, "main_on"), Action(0.0, "gas", 1.0, 1.25))).input(0.5)
    codec = Codec()
    got = input_of(codec.decode(codec.encode("DriverInput", signals_of(inp, 500.0))))
    assert got == inp


def steady(r: Run, start: float = 10.0) -> dict:
    """The comfort figures, the EMERGENCY total, and the mode changes the ACC's chatter
    could cause: a period whose MPC proposal missed its wall-clock deadline (a loaded
    machine) is SAFE mode by design, two changes that are not the ACC's."""
    f = figures(r.trace, start=start)
    f["emergency_total"] = r.monitor.stats.emergency_periods
    first = round(start / PERIOD)
    misses = sum(1 for rec in r.records[first:] if rec.advanced not in (None, "ok"))
    minutes = (len(r.records) - first) * PERIOD / 60.0
    f["chatter_per_min"] = max(f["mode_changes"] - 2 * misses, 0) / minutes
    return f


@pytest.mark.parametrize("offset", [0.05])
def test_steady_following_with_sampling_offset_no_emergency_no_chatter(offset: float) -> None:
    """Issue 14: 20-30 ms between LeadObject and EgoState gave 38-41 EMERGENCY periods in
    75 s of steady following, and the Switch alternated ~100 times; with the ACC's gap
    reference (inside v_max with the offset budget) none, and no mode change."""
    r = run(following(), engaged(), offset=offset)
    f = steady(r)
    assert f["emergency_total"] == 0
    assert f["requests_below"] == 0
    assert f["chatter_per_min"] <= 3.0
    states = [State[s["State"]] for s in r.status]
    assert states[10:] and all(s == State.FOLLOW for s in states[10:])
    assert all(s["TargetDetected"] == 1 and s["TakeOverRequest"] == 0 for s in r.status[10:])


@pytest.mark.slow
@pytest.mark.parametrize(
    ("offset", "kind"),
    [(o, k) for o in (0.0, 0.02, 0.03, 0.04, 0.05) for k in ("bias", "uniform")],
)
def test_steady_following_offsets_within_the_budget(offset: float, kind: str) -> None:
    """Offsets up to acc.offset_budget with the errors biased at their bounds or uniform.
    With every error biased the MPC's measured closing speed errs by 0.25 m/s: before
    the gap reference allowed for the steady deficit that leaves (and for the B t_o the
    alignment adds to the speed), 40 ms gave 3 EMERGENCY periods at 34 s, 50 ms 6."""
    f = steady(run(following(), engaged(), offset=offset, kind=kind))
    assert f["emergency_total"] == 0 and f["requests_below"] == 0
    assert f["chatter_per_min"] <= 3.0


def test_empty_road_at_set_speed_no_phantom_braking() -> None:
    """Issue 14: cruising at the 32 m/s bound with no car ahead, the monitor sent -6 m/s^2
    pulses; the ACC at set speed 32 m/s sends nothing below the comfort deceleration."""
    road = from_profile([0.0, 30.0], [32.0, 32.0], 1000.0, 32.0)
    r = run(road, script((0.0, "main_on"), (0.5, "set")))
    f = steady(r, start=1.0)
    assert f["emergency_total"] == 0 and f["requests_below"] == 0
    # The adversarial errors (the measured acceleration flipping by 1 m/s^2) still move
    # the MPC's request: measured at -1.97 m/s^2 at worst on this run.
    assert min(rec.accel_request for rec in r.records[10:]) > -2.5
    assert all(s["State"] == "SPEED" and s["TargetDetected"] == 0 for s in r.status[10:])
    assert r.status[-1]["SetSpeed"] == pytest.approx(32.0, abs=0.3)  # the measured speed


def test_transitions_on_the_bus_each_period() -> None:
    """Engage, set speed +, time gap, override, brake cancel, resume, main off: the
    AccStatus of every period and the SpeedCommand it goes with."""
    drive = script(
        (0.0, "main_on"), (0.5, "set"), (1.0, "speed_up"), (1.4, "speed_up"),
        (3.0, "gap_button"), Action(5.0, "gas", 1.0, 1.0), Action(8.0, "brake", 1.0, -2.0),
        (11.0, "resume"), (14.0, "main_off"),
    )  # fmt: skip
    r = run(following(16.0), drive, kind="none")
    assert len(r.status) == len(r.records)
    sent = {rec.index: rec for rec in r.records}
    for k, s in enumerate(r.status):
        t = k * PERIOD
        rec = sent[k]
        if k == 0:
            continue  # the first period is FAULT (no frames yet)
        expected = (
            State.STANDBY if t < 0.5
            else State.FOLLOW if t < 5.0
            else State.OVERRIDE if t < 6.0
            else State.FOLLOW if t < 8.0
            else State.STANDBY if t < 11.0
            else State.FOLLOW if t < 14.0
            else State.OFF
        )  # fmt: skip
        assert State[s["State"]] == expected, (t, s)
        if expected in (State.STANDBY, State.OFF, State.OVERRIDE) and s["DriverDemand"]:
            demand = 1.0 if expected == State.OVERRIDE else (-2.0 if 8.0 <= t < 9.0 else 0.0)
            assert rec.accel_request == pytest.approx(demand, abs=0.006), (t, rec)
        if expected == State.OVERRIDE:
            assert s["DriverDemand"] == 1  # the driver's +1 m/s^2 is never braked against
        if 0.5 < t < 14.0:
            want = 22.0 if t >= 1.4 else 21.0 if t >= 1.0 else 20.0
            assert s["SetSpeed"] == pytest.approx(want, abs=0.3)  # set at the measured speed
        gaps = CONFIG.acc.time_gaps
        assert (
            s["TimeGap"]
            == pytest.approx(gaps[(CONFIG.acc.time_gap_default + (t >= 3.0)) % len(gaps)])
            or expected == State.OFF
        )
    assert not r.trace.collided


def test_a_cut_out_on_the_bus_is_a_new_target_not_a_fault() -> None:
    """Issue 14: the lead leaves the lane at 15 s and the next car, 100 m ahead at 25 m/s,
    becomes the lead; bus-sim's LeadObject says so by its TrackId (a radar's object id).
    Before the monitor read it, the jump was FaultLead (gap_rate, then lead_accel: 4
    periods). The ACC follows the new target and accelerates at its comfort limit."""
    sc = cut("cut-out", 20.0, following().initial_gap, 15.0, 100.0, 25.0, duration=40.0)
    r = run(sc, engaged(10))
    assert r.monitor.stats.track_changes == 1
    assert r.monitor.stats.violations_by_check == {}
    assert not any("FaultLead" in rec.faults for rec in r.records)
    assert all(s["State"] == "FOLLOW" and s["TargetDetected"] == 1 for s in r.status[10:])
    after = list(zip(r.records[150:], r.trace.ego_speed[150:], strict=False))
    # 0.006: half the AccelRequest's DBC resolution
    assert all(rec.accel_request <= CONFIG.acc.comfort(v)[0] + 0.006 for rec, v in after)
    assert max(rec.accel_request for rec, _ in after) > 1.5  # resumes, not held
    assert r.trace.ego_speed[-1] == pytest.approx(25.0, abs=0.5)
    assert not r.trace.collided


def traffic(seed: int, duration: float = 45.0) -> Traffic:
    """Steady following at 20 m/s, then at 12 s and 28 s another car becomes the lead: a
    cut-in 5-15 m in front of the lead (its speed within 2 m/s of the lead's) or a
    cut-out (the next car 20-60 m beyond the lead, up to 5 m/s faster), random by
    ``seed``; every new lead within the sensor range."""
    rng = np.random.default_rng(seed)
    gap = following().initial_gap
    times, starts, speeds = [0.0], [0.0], [20.0]
    for at in (12.0, 28.0):
        lead_pos, lead_speed = starts[-1] + speeds[-1] * at, speeds[-1]
        if rng.random() < 0.5:
            pos, speed = lead_pos - rng.uniform(5.0, 15.0), lead_speed + rng.uniform(-2.0, 2.0)
        else:
            pos, speed = lead_pos + rng.uniform(20.0, 60.0), lead_speed + rng.uniform(0.0, 5.0)
        times.append(at)
        starts.append(pos - speed * at)
        speeds.append(speed)
    return Traffic(
        name=f"traffic {seed}", duration=duration, initial_gap=gap, initial_ego_speed=20.0,
        times=tuple(times), starts=tuple(starts), speeds=tuple(speeds),
    )  # fmt: skip


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_cut_ins_and_cut_outs_on_the_bus_are_no_lead_fault(seed: int) -> None:
    """Two target changes a drive, each announced by the TrackId, in the declared world
    at its bounds: the lead stream stays plausible (no violation, no FaultLead), both
    changes are tracks, no collision. A cut-in inside the envelope may fire the
    emergency rule: that is the other car breaking the invariant, not a sensor fault."""
    sc = traffic(seed)
    r = run(sc, engaged(10))
    assert r.monitor.stats.violations_by_check == {}
    assert not any("FaultLead" in rec.faults for rec in r.records)
    assert r.monitor.stats.track_changes == 2
    assert not r.trace.collided
    assert all(s["TargetDetected"] == 1 for s in r.status[10:])


def test_stale_driver_input_disengages_with_a_take_over_request() -> None:
    drop = F.Drop(150, float("inf"), "DriverInput")
    r = run(following(25.0), engaged(), kind="none", extra=(drop,))
    limit = 150 + r.monitor.options.stale_periods + 2
    assert all(State[s["State"]] == State.FOLLOW for s in r.status[20:150])
    assert any(s["TakeOverRequest"] == 1 for s in r.status[150:limit])
    assert all(State[s["State"]] == State.STANDBY for s in r.status[limit:])
    assert r.monitor.driver is not None and r.monitor.driver.stats.stale_periods > 0
    assert not r.trace.collided


def test_a_lead_braking_beyond_the_declared_class_asks_the_driver_to_take_over() -> None:
    """examples/bounded_lead.toml's world (b_L = 10 m/s^2): following at 20 m/s, the car
    ahead brakes at 20 m/s^2 after 20 s. From the first frame that shows it (the
    monitor's ``lead_brake``), AccStatus carries TakeOverRequest and FCW, the ACC stays
    engaged (the proved decision brakes without the credit); inside the class before,
    neither."""
    bounded = CONFIG.replace(uncertainty={"lead_brake_max": 10.0})
    p = layer.LayerParams.from_config(bounded)
    gap = layer.gap_reference(p, bounded.acc.time_gap_default, 20.0) + 2.0
    lead = from_profile([0.0, 20.0, 21.0, 30.0], [20.0, 20.0, 0.0, 0.0], gap, 20.0)
    r = run(lead, engaged(0), kind="none", config=bounded)
    k = next(i for i, x in enumerate(r.records) if any(
        v.check == "lead_brake" for v in x.violations))  # fmt: skip
    assert 200 <= r.records[k].index <= 203
    assert all(s["TakeOverRequest"] == 0 and s["FCW"] == 0 for s in r.status[20:200])
    for s in r.status[k : k + 5]:
        assert s["TakeOverRequest"] == 1 and s["FCW"] == 1
        assert State[s["State"]] in (State.FOLLOW, State.HOLD)


def test_corrupt_driver_input_is_refused_and_counted() -> None:
    bad = F.CorruptCrc(20, 40, "DriverInput")
    r = run(following(8.0), engaged(), kind="none", extra=(bad,))
    assert r.monitor.stats.rejected.get("CRC_MISMATCH", 0) >= 15
    assert any(s["TakeOverRequest"] == 1 for s in r.status[20:45])


def test_monitor_without_acc_sends_no_acc_status() -> None:
    with buses() as (sim_bus, mon_bus, log):
        clock = LockstepClock()
        monitor = Monitor(mon_bus, CONFIG, clock=clock)
        with monitor:
            run_bus_sim(sim_bus, following(2.0), CONFIG, clock=clock)
    assert monitor.driver is None and log.frames == []


def test_driver_link_starts_off() -> None:
    link = DriverLink(CONFIG, MonitorOptions())
    assert link.memory.state == State.OFF
    assert link.status()["State"] == "OFF" and link.status()["SetSpeed"] == 0.0


def test_script_text_and_real_time_sender() -> None:
    drive = parse_script("0:main_on 0.5:set 1:gas:0.5:1.25")
    assert drive.input(0.6).set and drive.input(1.2).gas_pressed
    assert drive.input(1.2).driver_accel == 1.25
    with pytest.raises(ValueError, match="'2:fly'"):
        parse_script("2:fly")
    ch = f"test-driver-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=ch) as tx, \
            can.Bus(interface="virtual", channel=ch) as rx:  # fmt: skip
        sent = send_script(tx, drive, 0.3, period=0.05)
        codec = Codec()
        frames = [rx.recv(1.0) for _ in range(sent)]
    # The CRC covers the stamp's epoch on the wall clock (65.536-s wraps since 1970): a
    # receiver on that clock accepts the frames (with epoch 0 it refused every one).
    decoded = [input_of(codec.decode(f, now=time.time())) for f in frames if f is not None]
    assert sent == 7 and len(decoded) == sent and all(d.main_switch for d in decoded)


@pytest.mark.parametrize("at", [0.25, 70.25, 1.8e9])
def test_the_scripted_driver_stamps_its_frames_on_the_period_instant(at: float) -> None:
    """bus-sim's driver: its DriverInput carries the EgoState's SampleTime, and its CRC the
    epoch of the period's instant: accepted by a receiver at that instant, also after the
    first wrap of the time base (70.25 s and the wall clock: refused before)."""
    ego = Codec().encode("EgoState", {"Speed": 20.0, "Accel": 0.0, "SampleTime": stamp(at)},
                         sampled=at)  # fmt: skip
    sender = DriverSender(script=parse_script("0:main_on"))
    frames = sender.apply(2, [ego], at)
    checked = Codec().check(frames[-1], now=at)
    assert checked.name == "DriverInput" and checked.signals["MainSwitch"] == 1
    assert checked.signals["SampleTime"] == stamp(at)


def test_hold_resume_and_cancel_on_the_bus() -> None:
    """The lead stops: HOLD (at most -hold_brake sent) until the driver's resume, then
    FOLLOW; the cancel button goes to STANDBY."""
    lead = from_profile([0.0, 3.0, 8.0, 20.0, 25.0, 40.0], [12.0, 12.0, 0.0, 0.0, 8.0, 8.0],
                        35.0, 12.0)  # fmt: skip
    drive = script((0.0, "main_on"), (0.5, "set"), (22.0, "resume"), (32.0, "cancel"))
    r = run(lead, drive, kind="none")
    states = [State[s["State"]] for s in r.status]
    held = [k for k, s in enumerate(states) if s == State.HOLD]
    assert held and held[0] * PERIOD < 20.0
    for k in held:
        assert r.records[k].accel_request <= -CONFIG.acc.hold_brake + 0.006
    assert all(states[k] == State.HOLD for k in range(held[0], 220))  # no drive-off by itself
    assert all(states[k] == State.FOLLOW for k in range(221, 320))
    assert all(s == State.STANDBY for s in states[321:])
    assert not r.trace.collided and r.trace.ego_speed[319] > 3.0
