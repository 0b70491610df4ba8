"""Every row of issue 8's table, the monitor parts of issue 7, rerun on the virtual bus.

Each test is the row's fault (:mod:`safeacc.monitor.faults`) in lock-step (bus-sim and the plant
as ground truth, the real Monitor), every frame CRC-valid with a correct counter unless
the row is about them.  Each ends without a collision, with every SpeedCommand at or below
its period's v_max and one per period (:func:`test_monitor_loop.check_invariants`), and,
on a free road, without braking.  Where the row's wrong belief made the old monitor
command more than the true gap allowed, the test checks the commanded speed against the
true gap: never above sqrt(2 b d_true).  Timing rows (a slow or hung MPC) run on the
run's virtual time: a 0.45 s solve costs 4.5 periods, whatever the machine's load.
"""

from __future__ import annotations

import functools
import math

import pytest

from safeacc.control.controllers import MPCController
from safeacc.monitor import MonitorOptions
from safeacc.monitor import faults as F
from safeacc.sim.scenarios import from_profile, sinusoid, with_instant_stop
from safeacc.sim.world import World
from tests.monitor.test_loop import CONFIG, SUDDEN_BRAKE, Run, check_invariants, run

B = CONFIG.safe.emergency_brake
ONSET = 370  # 37.0 s; the lead brakes at 12 m/s^2 from 37.5 s


@pytest.fixture(scope="module")
def nominal() -> Run:
    return run(SUDDEN_BRAKE)


def never_above_the_true_gap(r: Run) -> None:
    """The commanded speed never exceeds sqrt(2 b d) for the *true* gap d."""
    for x in r.records:
        assert x.target_speed <= math.sqrt(2.0 * B * max(float(r.trace.gap[x.index]), 0.0)), x


def faults_from(r: Run, first: int = 0) -> set[str]:
    return {b for x in r.records[first:] for b in x.faults}


# ---------------------------------------------------------------------- the gap lies


def test_distance_drifting_0_12_m_per_period() -> None:
    """Row 1: Distance over-reported by a further 0.12 m each period, RelativeSpeed
    honest.  Old: no violation, TargetSpeed 4.5 m/s above sqrt(2 * 12 * d), collision at
    40.4 s.  Now gap_drift / gap_rate set FaultLead, the gap is dead-reckoned from the
    frames before the drift, and the correction stays."""
    r = run(SUDDEN_BRAKE, [F.parse(f"gap-drift=0.12:{ONSET}")])
    check_invariants(r)
    never_above_the_true_gap(r)
    assert set(r.stats.violations_by_check) <= {"gap_drift", "gap_rate"}
    first = next(x.index for x in r.records if "FaultLead" in x.faults)
    assert all("FaultLead" in x.faults for x in r.records[first:])
    assert all(x.mode != "MPC" for x in r.records[first:])  # the MPC is withheld


@pytest.mark.parametrize("offset", [10.0, 20.0])
def test_a_persistent_distance_offset(offset: float) -> None:
    """Row 2: a persistent +10 m or +20 m offset.  Old: one gap_change violation, then the
    offset trusted, collision.  Now the jump is a gap_rate violation (the lead cannot open
    the gap that fast) and the correction is never given back."""
    r = run(SUDDEN_BRAKE, [F.parse(f"gap-offset={offset}:{ONSET}")])
    check_invariants(r)
    never_above_the_true_gap(r)
    assert r.stats.violations_by_check == {"gap_rate": 1}
    assert all("FaultLead" in x.faults for x in r.records[ONSET:])
    for x in r.records[ONSET:]:  # the gap decided on is at least the offset below Distance
        assert x.gap <= float(r.trace.gap[x.index]) + 1e-6


def test_a_frozen_radar() -> None:
    """Row 3: Distance and RelativeSpeed frozen at their values of 37.0 s.  Old: no
    violation, VMAX 22.36 m/s at 2.63 m true gap, collision.  Now gap_frozen within a few
    periods: the lead is unmeasured since the freeze began, the gap bound shrinks by the
    ego's travel and the car brakes."""
    r = run(SUDDEN_BRAKE, [F.parse(f"gap-frozen:{ONSET}")])
    check_invariants(r)
    never_above_the_true_gap(r)
    first = next(x.index for x in r.records if "FaultLead" in x.faults)
    assert ONSET < first <= ONSET + 10
    assert set(r.stats.violations_by_check) == {"gap_frozen"}


def test_the_last_16_frames_replayed_in_a_loop() -> None:
    """Row 4: the 4-bit counter goes on seamlessly (no counter refusal at all), but the
    replayed SampleTimes go back: every replayed frame is refused (NOT_FRESH, or FROM_FUTURE
    once its stamp, 1.6 s old and more, reads as the next wrap), the lead is stale and the
    bound shrinks: a failed sensor, braking is right."""
    r = run(SUDDEN_BRAKE, [F.parse(f"replay-lead=16:{ONSET}")])
    check_invariants(r)
    never_above_the_true_gap(r)
    rejected = r.stats.rejected
    assert set(rejected) <= {"NOT_FRESH", "FROM_FUTURE"} and "NOT_FRESH" in rejected
    assert sum(rejected.values()) == len(r.records) - ONSET
    assert all("FaultLeadStale" in x.faults for x in r.records[ONSET + 4 :])


def test_a_constant_0_2_m_distance_bias_is_inside_the_declared_error(nominal: Run) -> None:
    """Row 6: old: collision (the margins were half a DBC step).  0.2 m is inside the
    declared gap_error (0.5 m): nothing to detect, and the decision honours it."""
    r = run(SUDDEN_BRAKE, [F.parse("gap-offset=0.2")])
    check_invariants(r)
    assert not faults_from(r)
    assert r.metrics["min_gap"] == pytest.approx(nominal.metrics["min_gap"] - 0.2, abs=0.1)


# ---------------------------------------------------------------------- the ego lies


def test_one_egostate_with_an_impossible_acceleration() -> None:
    """Row 5: the lead stops dead; one EgoState says -b (the emergency rate) while the car
    is still 2.5-4 m/s^2 short of it, where the lag model driven by the monitor's own
    requests allows far less braking.  Old (b = 12): MPC -6 where VMAX -11.4 was needed,
    collision.  Now ego_accel (FaultModel): the acceleration the lag model allows is used,
    the MPC withheld that period."""
    b = CONFIG.safe.emergency_brake
    lead = with_instant_stop(sinusoid(12.0, 30.0, duration=60.0), 39.0)
    clean = run(lead)
    k = next(x.index for x in clean.records[395:]
             if -b + 2.5 < clean.trace.ego_accel[x.index] < -b + 4.0)  # fmt: skip
    r = run(lead, [F.parse(f"ego-accel={-b:g}:{k}:{k}")])
    check_invariants(r)
    assert r.stats.violations_by_check == {"ego_accel": 1}
    assert "FaultModel" in r.records[k].faults and r.records[k].mode != "MPC"
    assert r.records[k].violations[0].check == "ego_accel"


# ---------------------------------------------------------------------- availability


def test_an_empty_road_is_cruising_not_an_emergency() -> None:
    """Row 7: LeadObject Valid = 0 (no object within the sensor range).  Old: EMERGENCY
    at -12 m/s^2 after 1.4 s, down to standstill.  Now the gap is at least the declared
    sensor range: the car accelerates to the road's speed (mpc.max_speed) and cruises."""
    free = from_profile([0.0, 60.0], [40.0, 40.0], initial_gap=300.0, name="empty road")
    r = run(free)
    check_invariants(r)
    assert r.stats.lead_invalid == len(r.records)
    assert not faults_from(r)
    assert all(x.mode in ("MPC", "SAFE", "VMAX") for x in r.records)
    assert min(x.accel_request for x in r.records) >= CONFIG.mpc.min_accel  # no braking
    assert max(r.trace.ego_speed) > CONFIG.mpc.max_speed - 0.5


def test_every_second_leadobject_lost(nominal: Run) -> None:
    """Row 8: old: all 99 remaining frames refused as COUNTER_SKIPPED, emergency stop.  Now
    a counter that advanced by 2 is "one frame lost" (MaxDeltaCounter 3); the frame is a
    period older in the other periods, used with its age (FaultLatency)."""
    r = run(SUDDEN_BRAKE, [F.parse(f"drop-lead-every=2:{ONSET}")])
    check_invariants(r)
    assert r.stats.rejected == {} and r.stats.lost == {"LeadObject": (len(r.records) - ONSET) // 2}
    late = [x for x in r.records[ONSET:] if "FaultLatency" in x.faults]
    assert len(late) == (len(r.records) - ONSET) // 2 and all(x.age > 0 for x in late)
    # no emergency stop: the car follows the lead down as in the nominal run
    assert r.metrics["min_gap"] > nominal.metrics["min_gap"] - 0.5
    assert r.modes(ONSET)["EMERGENCY"] < 10


def test_a_stray_frame_every_period(nominal: Run) -> None:
    """Row 9: one extra CRC-valid LeadObject per period with a stray counter.  Old: all 200
    genuine frames refused.  The strays are refused and move nothing, but a CRC-valid
    frame out of the sequence while the genuine stream is alive is a second sender on the
    id (issue 15): from the second stray FaultSender holds, the lead frames are not used,
    and the car brakes (the safe fallback); before it the drive is the nominal one."""
    r = run(SUDDEN_BRAKE, [F.parse(f"stray-lead:{ONSET}")])
    check_invariants(r)
    never_above_the_true_gap(r)
    assert r.stats.rejected == {"COUNTER_SKIPPED": len(r.records) - ONSET}
    assert r.stats.foreign_frames == {"LeadObject": len(r.records) - ONSET}
    assert all("FaultSender" in x.faults for x in r.records[ONSET + 1 :])
    upto = ONSET + 1
    assert [x.target_speed for x in r.records[:upto]] == [
        x.target_speed for x in nominal.records[:upto]
    ]


# ---------------------------------------------------------------------- the MPC


def mpc(spec: str):
    return F.parse_solver(spec, functools.partial(MPCController, CONFIG))


SHORT = sinusoid(12.0, 30.0, duration=10.0)


def test_an_mpc_solve_of_0_45_s() -> None:
    """Row 10: old: 0.55 s without any SpeedCommand, the last one on the bus MPC +3.0.  Now
    the safety loop sends every period; the proposal is late, then the worker is busy for
    the rest of the solve (4.5 periods of virtual time), then the MPC is back."""
    r = run(SHORT, solver=mpc("mpc-slow=0.45:40:40"))
    check_invariants(r)
    without = [x for x in r.records if x.advanced != "ok"]
    assert [x.advanced for x in without] == ["late"] + ["busy"] * 4
    assert [x.index for x in without] == list(range(40, 45))
    assert all("FaultMpc" in x.faults and x.mode != "MPC" for x in without)


def test_an_mpc_hang_of_8_s() -> None:
    """Row 11: old: 6 s of silence, stop() took 5 s and the loop thread still sent SAFE
    -2.41 after the final EMERGENCY.  Now the loop never waits: after advanced_restart
    (1 s) the hung worker is killed and a new one started; every period is commanded."""
    r = run(sinusoid(12.0, 30.0, duration=12.0), solver=mpc("mpc-hang=8:30:30"))
    check_invariants(r)
    statuses = [x.advanced for x in r.records]
    assert statuses[:30] == ["ok"] * 30
    assert statuses[30:43] == ["late"] + ["busy"] * 10 + ["restarting", "ok"]
    assert all(s == "ok" for s in statuses[42:]) and r.stats.advanced_restarts == 1


def test_a_solver_holding_the_gil_costs_only_its_proposals() -> None:
    """The solver's C code holds the interpreter lock for 0.3 s: in a thread it would
    stop the safety loop; in the worker process it costs its proposals (here on virtual
    time: late, busy until 4.3 s); the real-time path is the vcan guest's."""
    r = run(SHORT, solver=mpc("mpc-gil=0.3:40:40"))
    check_invariants(r)
    assert [x.advanced for x in r.records[40:44]] == ["late", "busy", "busy", "ok"]


# ---------------------------------------------------------------------- fault reactions


def test_a_fallback_never_brakes_less_while_the_gap_closes(nominal: Run) -> None:
    """Row 12: lead_speed_negative trips while closing on a stopped lead (a -0.6 m/s
    RelativeSpeed bias, beyond the declared errors).  Old: the hold-off replaced the
    MPC's -6 m/s^2 by SAFE -3, closest gap 2.67 m -> 0.33 m.  The rule: in a period a
    fault withholds the advanced controller, while the gap may be closing, the request
    is at most the one it replaces."""
    trip = ONSET + 10
    r = run(SUDDEN_BRAKE, [F.parse(f"rel-bias=-0.6:{trip}")])
    check_invariants(r)
    assert "lead_speed_negative" in r.stats.violations_by_check
    held = [x for x in r.records if x.held]
    assert held and r.stats.held_periods == len(held)
    before = r.records[trip - 1].accel_request
    for x in r.records[trip:]:
        if "FaultLead" not in x.faults:
            break
        assert x.accel_request <= before + 1e-9, x
        before = x.accel_request
    assert r.metrics["min_gap"] >= nominal.metrics["min_gap"] - 0.1


# ---------------------------------------------------------------------- issue 7: latency


def test_a_leadobject_20_ms_late_is_inside_the_budget(nominal: Run) -> None:
    """Old: 20 ms took the closest gap from 2.67 m to 0.33 m.  The frame's age is counted
    from its SampleTime: 20 ms is within the 39.5 ms the latency leaves for it."""
    r = run(SUDDEN_BRAKE, [F.parse("delay-lead=0.02")])
    check_invariants(r)
    assert all(x.age == 0.0 for x in r.records)
    assert faults_from(r, 1) == set()  # (period 0 has no frame yet: FAULT)
    assert r.metrics["min_gap"] == pytest.approx(nominal.metrics["min_gap"], abs=0.15)


def test_a_leadobject_100_ms_late_is_moved_forward() -> None:
    """Old: 100 ms collided.  Now its age beyond the budget is the decision's age: the
    bounds are moved forward by it, FaultLatency every period."""
    r = run(SUDDEN_BRAKE, [F.parse("delay-lead=0.1")])
    check_invariants(r)
    allowance = MonitorOptions().allowance(CONFIG)
    for x in r.records[2:]:
        assert "FaultLatency" in x.faults and x.age == pytest.approx(0.1 - allowance, abs=1e-3)


def test_a_frame_queued_at_start_up_is_not_fresh() -> None:
    """Old: a frame queued for 276 ms at start-up was used as fresh."""
    r = run(SUDDEN_BRAKE, [F.parse("queue-lead=0.276:0:0")])
    check_invariants(r)
    first = r.records[0]
    assert first.age == pytest.approx(0.276 - MonitorOptions().allowance(CONFIG), abs=1e-3)
    assert "FaultLatency" in first.faults


# ---------------------------------------------------------------------- issue 7: the world


def test_a_vehicle_slower_than_the_declared_lag() -> None:
    """True lag 1.0 s, declared at most 0.5 s: lag_slow (FaultLag) from the first hard
    transient on, latched; the ego speed handed to the decision is raised by (a + b)(tau
    - tau_max) and the advanced controller withheld."""
    r = run(SUDDEN_BRAKE, world=World(actuator_lag=1.0))
    check_invariants(r)
    assert "lag_slow" in r.stats.violations_by_check
    first = next(x.index for x in r.records if "FaultLag" in x.faults)
    assert all("FaultLag" in x.faults and x.mode != "MPC" for x in r.records[first:])
    assert all("TakeOverRequest" in x.faults for x in r.records[first:])  # permanent
    assert all("TakeOverRequest" not in x.faults for x in r.records[:first])
    assert r.monitor._ego.lag_estimate > CONFIG.uncertainty.actuator_lag_max


def test_a_brake_weaker_than_the_emergency_rate() -> None:
    """The vehicle brakes at 0.65 b at most, the decision assumes b: brake_weak
    (FaultBrake) in the first full-braking episode, with the deceleration seen (b_obs)
    latched; the lead stopping dead is still survived here."""
    rate = 0.65 * CONFIG.safe.emergency_brake
    weak = CONFIG.replace(
        vehicle={"max_brake": rate},
        safe={"emergency_brake": rate},
        mpc={"min_accel": -rate},
        uncertainty={"brake_min": rate},
    )
    lead = with_instant_stop(sinusoid(12.0, 30.0, duration=60.0), 39.0)
    r = run(lead, plant=weak)
    check_invariants(r)
    assert "brake_weak" in r.stats.violations_by_check
    first = next(x.index for x in r.records if "FaultBrake" in x.faults)
    assert all("FaultBrake" in x.faults for x in r.records[first:])
    assert all("TakeOverRequest" in x.faults for x in r.records[first:])
    estimate = r.monitor._ego.brake_estimate
    assert estimate is not None and rate - 2.0 < estimate <= rate + 0.01


BOUNDED_LEAD = CONFIG.replace(uncertainty={"lead_brake_max": 10.0})
"""The defaults with the car ahead's braking bounded at 10 m/s^2 (the room's credit)."""


def _following_then(brake_rate: float | None) -> Run:
    """Lock-step, examples/bounded_lead.toml's world: behind a car at 20 m/s that brakes
    to a stop at ``brake_rate`` m/s^2 after 20 s (None: it stops dead)."""
    if brake_rate is None:
        lead = with_instant_stop(from_profile([0.0, 40.0], [20.0, 20.0], 40.0, 20.0), 20.0)
    else:
        times = [0.0, 20.0, 20.0 + 20.0 / brake_rate, 40.0]
        lead = from_profile(times, [20.0, 20.0, 0.0, 0.0], 40.0, 20.0)
    return run(lead, config=BOUNDED_LEAD)


def test_a_lead_braking_inside_the_declared_class_is_no_fault() -> None:
    """The car ahead braking at 9.5 m/s^2 (b_L = 10 declared): no ``lead_brake``, the
    car stops behind it, every command at or below v_max."""
    r = _following_then(9.5)
    check_invariants(r)
    assert "lead_brake" not in r.stats.violations_by_check
    assert not any("TakeOverRequest" in x.faults for x in r.records)


def test_a_lead_that_stops_dead_leaves_the_declared_class_and_the_credit_is_withdrawn() -> None:
    """The car ahead stops dead (an accident), outside what b_L = 10 m/s^2 declares: the
    model monitor finds ``lead_brake`` (FaultLead) in the frame that shows it, and from
    then on the decision takes the car ahead that may stop dead (no credit for its
    stopping distance: v_max is the defaults' for that gap and speed)."""
    r = _following_then(None)
    assert r.stats.violations_by_check.get("lead_brake", 0) >= 1
    k = next(i for i, x in enumerate(r.records) if any(
        v.check == "lead_brake" for v in x.violations))  # fmt: skip
    assert r.records[k].index * CONFIG.control.period >= 20.0
    assert "FaultLead" in r.records[k].faults
    assert r.records[k].mode == "EMERGENCY"  # no credit, far inside the stop-dead envelope


def test_a_lead_braking_beyond_the_class_withdraws_the_credit_while_it_still_moves() -> None:
    """The car ahead brakes at 20 m/s^2 (b_L = 10 declared): ``lead_brake`` in the first
    frame that shows it, and v_max from then on is the one without the credit for the
    car ahead's stopping distance (the defaults' world), while its speed would still earn
    one; the emergency rule brakes, and MonitorStatus asks the driver to take over while
    the verdict holds (``recovery`` seconds after the last such frame), not longer."""
    from safeacc.core import hybrid

    r = _following_then(20.0)
    p = hybrid.DecisionParams.from_config(BOUNDED_LEAD)
    k = next(i for i, x in enumerate(r.records) if any(
        v.check == "lead_brake" for v in x.violations))  # fmt: skip
    assert 20.0 <= r.records[k].index * CONFIG.control.period <= 20.3
    for rec in r.records[k : k + 5]:
        i = rec.index
        state = (r.trace.gap[i], r.trace.ego_speed[i], r.trace.ego_accel[i])
        credited = hybrid.measured_vmax(p, *state, r.trace.lead_speed[i])
        assert r.trace.lead_speed[i] > 5.0 and rec.v_max < credited - 1.0
        assert rec.v_max <= hybrid.measured_vmax(p, *state, 0.0) + 0.5
        assert "FaultLead" in rec.faults and rec.mode == "EMERGENCY"
        assert "TakeOverRequest" in rec.faults
    assert not any("TakeOverRequest" in x.faults for x in r.records[:k])
    last = max(i for i, x in enumerate(r.records) if any(
        v.check == "lead_brake" for v in x.violations))  # fmt: skip
    clear = last + round(r.monitor.options.recovery / CONFIG.control.period) + 2
    assert clear < len(r.records)
    assert not any("TakeOverRequest" in x.faults for x in r.records[clear:])
