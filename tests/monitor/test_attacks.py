"""Issue 15's faults on the virtual bus: junk that once poisoned the receiver, a second
sender, a replay after the freshness wrapped, a frozen EgoState, a flood of other ids, a
flood on the LeadObject id itself.

Each runs in lock-step (bus-sim and the plant as ground truth, the real Monitor, the
schedule on virtual time) and ends without a collision, with every SpeedCommand at or
below its period's v_max and one per period (:func:`test_loop.check_invariants`).
"""

from __future__ import annotations

import math

import can
import pytest

from safeacc.can_bridge import database
from safeacc.core import hybrid
from safeacc.core.uncertainty import Measured
from safeacc.monitor import MonitorOptions
from safeacc.monitor import faults as F
from safeacc.sim.scenarios import sudden_brake
from tests.monitor.test_faults import ONSET, never_above_the_true_gap
from tests.monitor.test_loop import CONFIG, SUDDEN_BRAKE, Run, check_invariants, run

RECOVERY = MonitorOptions().recovery
PERIOD = CONFIG.control.period
LEAD_ID = database().get_message_by_name("LeadObject").frame_id


@pytest.fixture(scope="module")
def nominal() -> Run:
    return run(SUDDEN_BRAKE)


def test_junk_with_the_genuine_next_counter_changes_nothing(nominal: Run) -> None:
    """Before every LeadObject a CRC-valid one with Distance 300 m and the genuine frame's
    own counter (old: the genuine frames read as repeated for 371 of 372 periods, and the
    car braked to a standstill).  Now the junk is refused and moves nothing: the drive is
    the nominal one, request by request."""
    r = run(SUDDEN_BRAKE, [F.parse("junk-next:1")])
    check_invariants(r)
    assert r.stats.rejected == {"OUT_OF_RANGE": len(r.records) - 1}
    assert all("FaultLeadStale" not in x.faults for x in r.records[1:])
    assert all("FaultRejected" in x.faults for x in r.records[1:])
    assert [x.accel_request for x in r.records] == [x.accel_request for x in nominal.records]
    assert [x.mode for x in r.records] == [x.mode for x in nominal.records]


def test_a_second_sender_on_the_lead_id_is_a_fault_with_the_safe_fallback() -> None:
    """A masquerade: a second sender on the LeadObject id that follows the genuine counter
    sequence with a slowly shrinking fake gap while the real lead brakes hard (old: the
    genuine frames were refused as duplicates, and the car collided).  Now the genuine
    frames repeat a counter with other data: two of them set FaultSender, the id's frames
    are not used while it holds, the lead ages and the car brakes: no collision."""
    first = ONSET - 20
    r = run(SUDDEN_BRAKE, [F.parse(f"masquerade:{first}")])
    check_invariants(r)
    never_above_the_true_gap(r)
    assert r.stats.sender_faults == 1
    assert r.stats.foreign_frames == {"LeadObject": len(r.records) - first}
    assert r.stats.unused_frames > 0
    held = [x for x in r.records if x.index > first]
    assert all("FaultSender" in x.faults and x.mode != "MPC" for x in held)
    assert all("FaultSender" not in x.faults for x in r.records[:first])
    assert r.bus.records[-1].status["FaultSender"] == 1


def test_a_second_sender_that_stops_is_forgotten_after_the_recovery_time() -> None:
    first, last = 200, 230
    r = run(SUDDEN_BRAKE, [F.parse(f"masquerade:{first}:{last}")])
    check_invariants(r)
    clear = last + math.ceil(RECOVERY / PERIOD) + 1
    assert all("FaultSender" in x.faults for x in r.records[first + 1 : last + 1])
    assert all("FaultSender" not in x.faults for x in r.records[clear:])
    assert all(x.mode != "EMERGENCY" for x in r.records[clear + 5 :])
    assert r.stats.sender_faults == 1 and r.stats.fault_sets["FaultSender"] == 1


def test_a_stretch_replayed_a_whole_wrap_later_is_refused() -> None:
    """The LeadObjects of 65.6 s earlier, bit for bit, instead of the genuine ones: their
    16-bit SampleTime reads 64 ms old (old: accepted as fresh, and a collision while the
    real lead braked).  The CRC covers the freshness epoch: refused, the lead goes stale,
    the car brakes."""
    first = 656
    r = run(SUDDEN_BRAKE, [F.parse(f"replay-old=65.6:{first}")])
    check_invariants(r)
    refused = sum(r.stats.rejected.values())
    assert refused == len(r.records) - first
    assert r.stats.rejected.get("CRC_MISMATCH", 0) >= refused - 1
    stale = MonitorOptions().stale_periods
    assert all("FaultLeadStale" in x.faults for x in r.records[first + stale :])


def test_a_frozen_egostate_does_not_latch() -> None:
    """EgoState's Speed and Accel frozen for 12 s while the lead brakes hard and the car
    brakes at the emergency rate: the lag model refutes the frames (ego_frozen, FaultModel),
    but a frozen reading is no evidence of a slow lag or a weak brake (old: both latched,
    EMERGENCY until the end of the drive).  Once the frames move again every fault clears."""
    first, last = ONSET + 10, ONSET + 130
    r = run(SUDDEN_BRAKE, [F.parse(f"ego-frozen:{first}:{last}")])
    check_invariants(r)
    assert "ego_frozen" in r.stats.violations_by_check
    assert not {"lag_slow", "brake_weak"} & set(r.stats.violations_by_check)
    assert any("FaultModel" in x.faults for x in r.records[first:last])
    assert all(not x.faults & {"FaultLag", "FaultBrake"} for x in r.records)
    clear = last + 10
    assert all(not x.faults and x.mode != "EMERGENCY" for x in r.records[clear:])


def test_a_flood_of_other_ids_costs_no_period(nominal: Run) -> None:
    """800 frames of other ids per period (8,000 frames/s) from the start: the bus filters
    drop them before the monitor's queue; on the virtual schedule every period has its
    command, and the drive is the nominal one."""
    r = run(SUDDEN_BRAKE, [F.parse("unknown-flood=800")])
    check_invariants(r)
    assert r.stats.rejected == {} and r.stats.barrier_timeouts == 0
    assert [x.index for x in r.records] == list(range(len(r.records)))
    assert [x.accel_request for x in r.records] == [x.accel_request for x in nominal.records]


def test_a_monitor_started_mid_drive_brakes_only_as_the_invariant_needs() -> None:
    """A (re)started monitor meets the car at 25 m/s, 66 m behind a lead at 25 m/s, with
    no history (the requests in flight unknown: the worst, a_m).  Old: EMERGENCY from
    there.  ``engage_check`` finds the first measurements inside the invariant; the
    decision tracks v_max (with the defaults' 8 m/s^2 brakes: -0.13 m/s^2 in the first
    period; with the paper's 12, the same holds 49 m behind), never at the emergency
    rate, and follows.  30 m behind is outside it: the emergency rate there has its
    cause, and the car does not collide."""

    def start(gap: float) -> Run:
        scenario = sudden_brake(0.0, 30.0, 12.0, base_speed=25.0, duration=5.0,
                                initial_gap=gap, initial_ego_speed=25.0)  # fmt: skip
        r = run(scenario)
        check_invariants(r)
        assert r.records[0].mode != "FAULT"  # decided from the first period's frames
        return r

    inside = start(66.0)
    assert inside.stats.engaged_inside is True
    assert all(x.mode != "EMERGENCY" for x in inside.records)
    first = inside.records[0]
    assert first.mode == "VMAX" and -CONFIG.safe.emergency_brake < first.accel_request < 0.0
    outside = start(30.0)
    assert outside.stats.engaged_inside is False
    assert outside.records[0].mode == "EMERGENCY"


def first_inside_gap(speed: float) -> float:
    """[m]: the least whole gap at which ``engage_check`` takes a car at ``speed`` behind a
    lead at that speed (nothing measured to accelerate) inside the invariant."""
    p = hybrid.DecisionParams.from_config(CONFIG)
    gap = 1.0
    while not hybrid.engage_check(p, Measured(gap, speed, 0.0, speed)):
        gap += 1.0
    return gap


@pytest.mark.parametrize(
    ("speed", "below", "above"), [(25.0, None, None), (15.0, 4.0, 12.0), (30.0, 4.0, 12.0)]
)
def test_a_monitor_engaged_inside_the_invariant_never_brakes_at_the_emergency_rate(
    speed: float, below: float | None, above: float | None
) -> None:
    """A monitor started mid-drive at ``speed``, behind a lead at the same constant speed,
    over a sweep of the initial gap (25 m/s: 30-80 m; 15 and 30 m/s: around where
    ``engage_check`` starts to take the state inside), 1 m apart.  Old: at 48 m (25 m/s,
    b = 12 m/s^2) the first two periods braked towards v_max, and in the third the
    measured speed was still above v_max while the MPC's v_mpc (its plan one period
    ahead, slowed by the lag) was below it: the Switch chose MPC mode, its input (+3
    m/s^2) failed the admissibility test, and the emergency rule sent -b, without a
    cause (0 m/s^2 was admissible).  Now above v_max the MPC's plan is not taken: the
    v_max policy brings the speed back under v_max.  Whenever the monitor engaged
    inside: no EMERGENCY period, no collision, no command above v_max."""
    if below is None or above is None:
        gaps = range(30, 81)
    else:
        start = first_inside_gap(speed)
        gaps = range(int(start - below), int(start + above) + 1)
    engaged = 0
    for gap in gaps:
        scenario = sudden_brake(0.0, 30.0, 12.0, base_speed=speed, duration=3.0,
                                initial_gap=float(gap), initial_ego_speed=speed)  # fmt: skip
        r = run(scenario)
        check_invariants(r)
        if not r.stats.engaged_inside:
            continue
        engaged += 1
        modes = [(x.mode, x.accel_request) for x in r.records]
        assert all(x.mode != "EMERGENCY" for x in r.records), (gap, modes)
        assert r.stats.emergency_periods == 0, (gap, modes)
    assert engaged > 5  # the sweep reaches inside the invariant
    assert engaged < len(gaps)  # and starts outside it


@pytest.fixture(scope="module")
def secoc(tmp_path_factory) -> MonitorOptions:
    pytest.importorskip("cryptography", reason="the secoc extra is not installed")
    key = tmp_path_factory.mktemp("key") / "key.hex"
    key.write_text(bytes(range(16)).hex() + "\n")
    return MonitorOptions(profile="secoc", key_file=str(key))


def test_the_secoc_profile_drives_as_the_e2e_one(secoc: MonitorOptions, nominal: Run) -> None:
    """bus-sim sends a MAC frame after every LeadObject and EgoState; the monitor verifies
    them all, and the drive is the nominal one request by request."""
    r = run(SUDDEN_BRAKE, options=secoc)
    check_invariants(r)
    assert r.stats.rejected == {}
    assert [x.accel_request for x in r.records] == [x.accel_request for x in nominal.records]


def test_under_secoc_a_sender_without_the_key_is_refused(secoc: MonitorOptions) -> None:
    """The masquerade again, without the key: its frames fail the MAC (AUTH_FAILED, a
    second sender's), FaultSender and the safe fallback as before; and junk with the
    next counter is still refused without a trace."""
    first = ONSET - 20
    r = run(SUDDEN_BRAKE, [F.parse(f"masquerade:{first}")], options=secoc)
    check_invariants(r)
    never_above_the_true_gap(r)
    assert r.stats.rejected.get("AUTH_FAILED", 0) >= len(r.records) - first - 1
    assert r.stats.sender_faults == 1


def test_the_secoc_profile_needs_a_usable_key_file(tmp_path) -> None:
    from safeacc.core.config import ConfigError
    from safeacc.monitor.loop import Monitor
    from safeacc.monitor.options import validate_options

    bad = tmp_path / "key.hex"
    bad.write_text("not hex\n")
    with pytest.raises(ConfigError, match=r"monitor\.key_file.*key\.hex:1: not a hex string"):
        Monitor(None, CONFIG, MonitorOptions(profile="secoc", key_file=str(bad)))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"monitor\.key_file.*needs a key file"):
        validate_options(MonitorOptions(profile="secoc"), CONFIG)
    with pytest.raises(ConfigError, match=r"monitor\.profile.*one of e2e, secoc"):
        validate_options(MonitorOptions(profile="hmac"), CONFIG)


SECOND = MonitorOptions(second_lead=True)


def test_a_second_range_source_changes_nothing_while_it_agrees(nominal: Run) -> None:
    r = run(SUDDEN_BRAKE, options=SECOND)
    check_invariants(r)
    assert r.stats.violations_by_check == {} and r.stats.second_missing_periods == 0
    assert [x.accel_request for x in r.records] == [x.accel_request for x in nominal.records]


def test_a_drift_below_the_thresholds_needs_the_second_source() -> None:
    """Distance drifting 0.055 m per period (within what one radar's declared errors and
    the model allow, issue 15's "90 % of the threshold"): with one range source nothing is
    flagged and the car collides (measured; the limit the README states); with the
    camera the two disagree 18 periods after the onset, the smaller gap is used, and the
    car stops in time."""
    drift = "gap-drift=0.055:300"
    one = run(SUDDEN_BRAKE, [F.parse(drift)])
    assert one.metrics["collided"] and one.stats.violations_by_check == {}
    two = run(SUDDEN_BRAKE, [F.parse(drift)], SECOND)
    check_invariants(two)
    never_above_the_true_gap(two)
    flagged = [x.index for x in two.records if any(v.check == "second_disagree"
                                                   for v in x.violations)]  # fmt: skip
    assert flagged and flagged[0] == 318
    assert all("FaultLead" in x.faults for x in two.records if x.index in flagged)


def test_a_sender_that_stalls_and_catches_up_is_not_a_second_sender() -> None:
    """The sensors send nothing for 5 s, then catch up at 20 periods' frames a period (a
    sensor ECU after a hiccup; bus-sim's plant did it in the vcan guest).  The monitor keeps
    at most KEEP frames of an id a period and drops the oldest (QUEUE_FULL): the counter
    jump those drops leave is its own doing, not a second sender (old: COUNTER_SKIPPED,
    read as foreign, FaultSender for `recovery`).  The frames after a drop wait for their
    sequence to be confirmed in a later period (UNCONFIRMED: the 16 of each id in each of
    the two catch-up periods that dropped; the third confirms it); the stale inputs brake
    the car safely and the frames are used again as soon as the queue is drained."""
    first, last = 150, 200
    r = run(SUDDEN_BRAKE, [F.parse(f"stall=20:{first}:{last}")])
    check_invariants(r)
    assert r.stats.rejected == {"QUEUE_FULL": 16, "UNCONFIRMED": 64}  # 2 ids, 2 periods
    assert r.stats.foreign_frames == {} and r.stats.sender_faults == 0
    assert all("FaultSender" not in x.faults for x in r.records)
    assert any("FaultLeadStale" in x.faults for x in r.records[first:last])
    caught_up = last + 3  # 51 periods queued, 20 a period: drained by last + 3
    assert "FaultLeadStale" in r.records[caught_up - 1].faults
    assert all("FaultLeadStale" not in x.faults for x in r.records[caught_up:])


FLOOD = ONSET - 20


def test_a_flood_on_the_lead_id_never_reaches_the_decision() -> None:
    """A flood on the LeadObject id itself: after each genuine frame, 20 CRC-valid, fresh
    ones of a second sender with its own counter sequence (8 ahead of the genuine one)
    and the masquerade's fake gap, larger than the true one while the real lead brakes
    hard.  The queue keeps the newest 16 a period: the genuine frame is never read.  Old:
    the first frame kept after the drop resynchronised the counter, the others continued
    it, the fake gap was decided on (TargetSpeed up to 13.5 m/s above sqrt(2 b d) for the
    true gap d) and the car collided.  Now the drop restarts the confirmation every period:
    every flood frame is refused UNCONFIRMED, FaultRejected from the onset, the lead goes
    stale and the car brakes within the true gap's bound."""
    r = run(SUDDEN_BRAKE, [F.parse(f"flood-lead=20:{FLOOD}")])
    check_invariants(r)
    never_above_the_true_gap(r)
    periods = len(r.records) - FLOOD
    assert r.stats.rejected == {"QUEUE_FULL": 5 * periods, "UNCONFIRMED": 16 * periods}
    assert r.stats.foreign_frames == {}  # the genuine frames never reach the receiver
    assert all("FaultRejected" in x.faults and x.mode != "MPC" for x in r.records[FLOOD:])
    stale = MonitorOptions().stale_periods
    assert all("FaultLeadStale" in x.faults for x in r.records[FLOOD + stale :])
    assert r.bus.records[-1].status["RejectedFrames"] == 255  # saturated


class GenuineLast(F.Fault):
    """The genuine LeadObject after the flood's frames (it arbitrates late): it survives
    the monitor's queue."""

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        genuine = [f for f in frames if f.arbitration_id == LEAD_ID][:1]
        return [f for f in frames if f not in genuine] + genuine


def test_a_flood_with_the_genuine_frames_among_it_is_a_second_sender() -> None:
    """The same flood with each genuine frame after it: two interleaved counter sequences
    after every drop; each genuine frame breaks the flood's pending sequence, a second
    sender's, never a resynchronisation: FaultSender from the onset, no forged value
    used, the car brakes."""
    r = run(SUDDEN_BRAKE, [F.parse(f"flood-lead=20:{FLOOD}"), GenuineLast(FLOOD)])
    check_invariants(r)
    never_above_the_true_gap(r)
    periods = len(r.records) - FLOOD
    assert r.stats.rejected == {"QUEUE_FULL": 5 * periods, "UNCONFIRMED": 16 * periods}
    assert r.stats.foreign_frames == {"LeadObject": periods} and r.stats.sender_faults == 1
    assert all("FaultSender" in x.faults for x in r.records[FLOOD + 1 :])
    stale = MonitorOptions().stale_periods
    assert all("FaultLeadStale" in x.faults for x in r.records[FLOOD + stale :])
