"""v_max and the admissibility test: the envelope of pending requests, the reach bound,
the declared uncertainty, the rounding margin, and the plant they are derived for."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from safeacc import Config
from safeacc.core.hybrid import DecisionParams, decimal, engage_check, lead_stop, state_bounds
from safeacc.core.model import Plant
from safeacc.core.uncertainty import Bounds, Measured
from safeacc.core.vmax import (
    ROUNDING_MARGIN,
    admissible,
    envelope,
    pending_requests,
    reach,
    room,
    starting_speeds,
    v_max,
    w_limit,
)
from safeacc.sim.world import Actuation, World

CFG = Config()
SAMPLED = DecisionParams.from_config(CFG).vmax
IDEAL = DecisionParams.from_config(CFG.replace(safe={"vmax_model": "ideal"})).vmax
B, AM, TAU_MAX, DT, LAT = 8.0, 3.0, 0.5, 0.1, 0.1
PARAMS = DecisionParams.from_config(CFG)
U = CFG.uncertainty

GAPS = st.floats(0.0, 500.0)
ACCELS = st.floats(-B, AM)
SPEEDS = st.floats(0.0, 45.0)
REQUESTS = st.floats(-B, AM)


def bounds(gap: float, speed: float, accel: float) -> Bounds:
    """The decision's bounds for measurements (gap, speed, accel) under the defaults."""
    return state_bounds(PARAMS, Measured(gap, speed, accel, 0.0))


def test_params_from_defaults() -> None:
    p = SAMPLED
    assert (p.brake, p.max_accel, p.tau, p.period, p.latency) == (B, AM, TAU_MAX, DT, LAT)
    assert p.model == "sampled" and IDEAL.model == "ideal"
    assert p.pending_count == 1
    assert p.horizon == pytest.approx(LAT + DT)
    assert p.standstill_speed == pytest.approx((AM + B) * TAU_MAX)


@pytest.mark.parametrize(
    ("latency", "period", "count"),
    [(0.0, 0.1, 0), (0.1, 0.1, 1), (0.05, 0.1, 1), (0.25, 0.1, 3), (0.3, 0.1, 3), (0.7, 0.1, 7)],
)
def test_pending_count_is_exact_on_the_declared_decimals(latency, period, count) -> None:
    assert pending_requests(latency, period) == count


@given(u=REQUESTS, pending=st.lists(REQUESTS, min_size=3, max_size=3))
def test_envelope_covers_latency_and_period_and_never_rises(u, pending) -> None:
    p = DecisionParams.from_config(CFG.replace(uncertainty={"latency": 0.25})).vmax
    segs = envelope(u, pending, p)
    assert len(segs) == 4
    assert sum(t for _, t in segs) == pytest.approx(0.25 + DT)
    assert segs[0][0] == max(u, *pending) and segs[-1] == (u, DT)
    assert all(a >= b for (a, _), (b, _) in itertools.pairwise(segs))
    assert segs[0][1] == pytest.approx(0.05)  # L - (n - 1) Delta


def test_envelope_without_latency_is_one_period_and_wrong_pending_is_refused() -> None:
    p = DecisionParams.from_config(CFG.replace(uncertainty={"latency": 0.0})).vmax
    assert envelope(1.5, [], p) == [(1.5, DT)]
    with pytest.raises(ValueError, match="pending"):
        envelope(1.5, [0.0], p)


@given(gap=st.floats(-50.0, 500.0), speed=SPEEDS, accel=ACCELS)
def test_vmax_non_negative_and_below_ideal(gap: float, speed: float, accel: float) -> None:
    b = bounds(gap, speed, accel)
    s = v_max(b, speed, SAMPLED)
    i = v_max(b, speed, IDEAL)
    assert s >= 0.0
    assert i == pytest.approx(math.sqrt(2.0 * B * max(b.gap, 0.0)), rel=1e-15)
    assert s <= i


@given(g1=GAPS, g2=GAPS, speed=SPEEDS, accel=ACCELS)
def test_vmax_monotone_in_gap(g1: float, g2: float, speed: float, accel: float) -> None:
    lo, hi = sorted((g1, g2))
    assert v_max(bounds(lo, speed, accel), speed, SAMPLED) <= v_max(
        bounds(hi, speed, accel), speed, SAMPLED
    )


@given(gap=GAPS, a1=ACCELS, a2=ACCELS)
def test_vmax_non_increasing_in_accel(gap: float, a1: float, a2: float) -> None:
    lo, hi = sorted((a1, a2))
    assert v_max(bounds(gap, 5.0, hi), 5.0, SAMPLED) <= v_max(bounds(gap, 5.0, lo), 5.0, SAMPLED)


def test_declared_uncertainty_lowers_vmax() -> None:
    ideal = DecisionParams.from_config(Config().replace(uncertainty={
        "latency": 0.0, "gap_error": 0.0, "ego_speed_error": 0.0, "ego_accel_error": 0.0,
        "actuator_lag_min": 0.3, "actuator_lag_max": 0.3,
    })).vmax  # fmt: skip
    exact = Bounds(30.0, 10.0, 0.0, 0.0)
    assert v_max(bounds(30.0, 10.0, 0.0), 10.0, SAMPLED) < v_max(exact, 10.0, ideal)


@given(gap=st.floats(1.0, 500.0), accel=ACCELS, pending=REQUESTS)
def test_reach_at_vmax_is_the_gap(gap: float, accel: float, pending: float) -> None:
    """At the measured speed v_max the worst request's reach is the gap (v_max is tight)."""
    b0 = bounds(gap, 0.0, accel)
    vm = v_max(b0, 0.0, SAMPLED)
    assume(vm > 1e-3)
    b = bounds(gap, vm, accel)
    r = reach(b.speed, b.accel, envelope(AM, [pending], SAMPLED), SAMPLED)
    assert r == pytest.approx(b.gap - ROUNDING_MARGIN, rel=1e-9)


@given(gap=GAPS, frac=st.floats(0.0, 1.0), accel=ACCELS, u=REQUESTS, pending=REQUESTS)
def test_every_request_admissible_below_vmax(gap, frac, accel, u, pending) -> None:
    vm = v_max(bounds(gap, 0.0, accel), 0.0, SAMPLED)
    assume(vm > 0.0)
    speed = frac * vm * (1.0 - 1e-9)
    assert admissible(bounds(gap, speed, accel), u, [pending], SAMPLED)


@given(gap=GAPS, speed=SPEEDS, accel=ACCELS, u1=REQUESTS, u2=REQUESTS, p=REQUESTS)
def test_reach_monotone_in_request(gap, speed, accel, u1, u2, p) -> None:
    lo, hi = sorted((u1, u2))
    b = bounds(gap, speed, accel)
    r_lo = reach(b.speed, b.accel, envelope(lo, [p], SAMPLED), SAMPLED)
    r_hi = reach(b.speed, b.accel, envelope(hi, [p], SAMPLED), SAMPLED)
    assert r_lo <= r_hi * (1 + 1e-12)


def test_w_limit_is_continuous_at_its_branch_point() -> None:
    w_s, t = SAMPLED.standstill_speed, SAMPLED.horizon
    d_star = w_s * w_s / (2 * B) + (1 + AM / B) * (w_s * t + 0.5 * AM * t * t) + ROUNDING_MARGIN
    for eps in (1e-6, 1e-9):
        assert w_limit(d_star - eps, SAMPLED) == pytest.approx(w_s, abs=1e-4)
        assert w_limit(d_star + eps, SAMPLED) == pytest.approx(w_s, abs=1e-4)


def test_rounding_margin_refuses_the_one_ulp_boundary() -> None:
    """Issue 7, 8: from gap = R plus one ulp the float test must say no (exactly it is 0 m
    of room, and the plant would touch)."""
    b = Bounds(0.0, 20.0, -B, 0.0)
    w, start = starting_speeds(b.speed, b.accel, envelope(-B, [-B], SAMPLED), SAMPLED)
    r = reach(b.speed, b.accel, envelope(-B, [-B], SAMPLED), SAMPLED)
    assert w == pytest.approx(20.0) and start >= w
    edge = b._replace(gap=math.nextafter(r, math.inf))
    assert not admissible(edge, -B, [-B], SAMPLED)
    assert admissible(b._replace(gap=r + 2 * ROUNDING_MARGIN), -B, [-B], SAMPLED)


def test_the_admissibility_room_is_the_documented_1_nm() -> None:
    """The decision's boundary, R + mu < d with mu = 1 nm (module docstring; obligation
    6c proves any mu >= 0.3 nm sufficient): a request with 1.05 nm of room is taken, one
    with 0.95 nm is refused.  A margin of 1.1 or 0.9 nm is as safe, but moves decisions
    (the traces of tools/mutate.py's study differ), so the boundary is pinned here."""
    b = Bounds(0.0, 20.0, -B, 0.0)
    r = reach(b.speed, b.accel, envelope(-B, [-B], SAMPLED), SAMPLED)
    assert admissible(b._replace(gap=r + 1.05e-9), -B, [-B], SAMPLED)
    assert not admissible(b._replace(gap=r + 0.95e-9), -B, [-B], SAMPLED)


def _stopping_distance(speed, actuator, u, pending, tau, latency) -> float:
    """The plant with lag ``tau``: ``pending`` acting for ``latency``, then ``u`` for a
    period, then braking at b until it stops (requests arrive ``latency`` late)."""
    p = Plant(tau=tau, max_accel=AM, max_brake=B, speed=speed, actuator=actuator)
    act = Actuation(World(latency=latency), DT, pending)
    for request in [u, *[-B] * 600]:
        for ui, t in act.period(request):
            p.step(ui, t)
    assert p.speed == 0.0
    return p.position


@given(
    gap=st.floats(0.5, 300.0),
    frac=st.floats(0.0, 1.0),
    accel=ACCELS,
    u=REQUESTS,
    pending=REQUESTS,
    lag=st.sampled_from((U.actuator_lag_min, 0.3, U.actuator_lag_max)),
    errs=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
)
def test_below_vmax_the_plant_stops_within_the_gap(gap, frac, accel, u, pending, lag, errs) -> None:
    """The derivation checked on the exact plant: any true state consistent with the
    measurements, any lag in the range, the pending request acting through the latency."""
    e_gap, e_speed, e_accel = errs
    vm = v_max(bounds(gap, 0.0, accel), 0.0, SAMPLED)
    speed_m = frac * vm
    true_gap = gap - e_gap * U.gap_error
    true_speed = max(speed_m - e_speed * U.ego_speed_error, 0.0)
    true_accel = min(max(accel - e_accel * U.ego_accel_error, -B), AM)
    assert admissible(bounds(gap, speed_m, accel), u, [pending], SAMPLED) or vm == 0.0
    assume(vm > 0.0)
    dist = _stopping_distance(true_speed, true_accel, u, pending, lag, U.latency)
    assert dist < true_gap


def test_ideal_vmax_is_unsafe_for_the_lagged_plant() -> None:
    """Why "sampled" is the default: at the ideal v_max the lagged car overruns the gap."""
    gap = 30.0
    speed = 0.999 * math.sqrt(2 * B * gap)
    assert _stopping_distance(speed, 0.0, -B, 0.0, 0.3, 0.0) > gap


BOUNDED = CFG.replace(uncertainty={"lead_brake_max": 10.0})
BOUNDED_P = DecisionParams.from_config(BOUNDED)


def test_lead_stop_rounds_one_over_twice_the_lead_brake_down() -> None:
    from fractions import Fraction

    assert lead_stop(0.0) == 0.0 and SAMPLED.lead_stop == 0.0
    assert BOUNDED_P.vmax.lead_stop == 0.05 == BOUNDED_P.nominal.lead_stop
    for b_lead in (8.0, 9.0, 11.0, 12.3):
        k = lead_stop(b_lead)
        assert decimal(k) <= Fraction(1, 2) / decimal(b_lead)
        assert k == pytest.approx(0.5 / b_lead, rel=1e-15)


@given(GAPS, SPEEDS, st.floats(0.0, 45.0))
def test_room_is_the_gap_plus_the_lead_stopping_distance(gap, speed, lead) -> None:
    """vmax.room: the gap when the car ahead may stop dead (the defaults, exactly), the gap
    plus k v_l^2 for the lead speed bound when its braking is bounded."""
    m = Measured(gap, speed, 0.0, lead)
    b0, b1 = state_bounds(PARAMS, m), state_bounds(BOUNDED_P, m)
    assert room(b0, SAMPLED) == b0.gap
    lead_low = max(lead - U.lead_speed_error, 0.0)
    assert b1.lead_speed == lead_low
    assert room(b1, BOUNDED_P.vmax) == b1.gap + 0.05 * lead_low * lead_low
    # an old measurement earns no credit: the lead may have braked since
    old = state_bounds(BOUNDED_P, m, 0.3)
    assert room(old, BOUNDED_P.vmax) == old.gap


def test_a_bounded_lead_brake_raises_vmax_by_its_stopping_distance() -> None:
    """At 20 m/s behind a car at 20 m/s: v_max is W(room) less the same shift as without
    the bound, and admissibility is the reach below the room."""
    m = Measured(30.0, 20.0, 0.0, 20.0)
    free, bounded = state_bounds(PARAMS, m), state_bounds(BOUNDED_P, m)
    v0, v1 = v_max(free, 20.0, SAMPLED), v_max(bounded, 20.0, BOUNDED_P.vmax)
    credit = 0.05 * 19.5 * 19.5
    shift = w_limit(free.gap, SAMPLED) - v0
    assert v1 == pytest.approx(w_limit(free.gap + credit, SAMPLED) - shift, abs=1e-12)
    assert v0 < 20.0 < v1  # 30 m at 20 m/s: outside the stop-dead envelope, inside this one
    assert not admissible(free, AM, [AM], SAMPLED)
    assert admissible(bounded, AM, [AM], BOUNDED_P.vmax)
    r = reach(bounded.speed, bounded.accel, envelope(AM, [AM], BOUNDED_P.vmax), BOUNDED_P.vmax)
    assert r < room(bounded, BOUNDED_P.vmax) < r + 30.0


def test_engaging_needs_a_positive_gap_even_behind_a_car_pulling_away() -> None:
    """With the credit the reach test alone would pass at a gap bound <= 0 behind a fast
    car ahead; the engage check also asks for a positive gap bound (5m, 5p)."""
    away = 10.0
    assert engage_check(BOUNDED_P, Measured(0.55, 0.0, 0.0, away))  # gap bound 0.05 m
    assert not engage_check(BOUNDED_P, Measured(0.5, 0.0, 0.0, away))  # gap bound 0
    assert admissible(state_bounds(BOUNDED_P, Measured(0.5, 0.0, 0.0, away)), -B, [AM],
                      BOUNDED_P.vmax)  # fmt: skip
    assert not engage_check(PARAMS, Measured(0.55, 0.0, 0.0, away))


def _gap_history(speed, actuator, u, pending, tau, gap, lead, lead_brake) -> float:
    """The smallest gap [m] at the ends of the plant's steps: the ego as in
    :func:`_stopping_distance`, the car ahead from ``gap`` ahead at ``lead`` m/s braking
    at ``lead_brake`` m/s^2 (the hardest its declared class allows) until it stops."""
    p = Plant(tau=tau, max_accel=AM, max_brake=B, speed=speed, actuator=actuator)
    act = Actuation(World(latency=U.latency), DT, pending)
    t, smallest = 0.0, gap
    for request in [u, *[-B] * 600]:
        for ui, step in act.period(request):
            p.step(ui, step)
            t += step
            moving = min(t, lead / lead_brake)
            ahead = gap + lead * moving - 0.5 * lead_brake * moving * moving
            smallest = min(smallest, ahead - p.position)
    assert p.speed == 0.0
    return smallest


@given(
    gap=st.floats(0.6, 300.0),
    lead=st.floats(0.0, 45.0),
    frac=st.floats(0.9, 1.0),  # near the boundary, where a wrong credit would show
    accel=ACCELS,
    u=REQUESTS,
    pending=REQUESTS,
    lag=st.sampled_from((U.actuator_lag_min, 0.3, U.actuator_lag_max)),
    errs=st.tuples(*[st.floats(-1, 1)] * 4),
)
def test_below_vmax_with_a_bounded_lead_the_gap_stays_positive(
    gap, lead, frac, accel, u, pending, lag, errs
) -> None:
    """5o and 5p on the exact plant: below the credited v_max (the car ahead's braking
    bounded at 10 m/s^2), with any true state consistent with the measurements, the car
    ahead braking at 10 m/s^2 from now on and the ego braking at b after the request,
    the gap stays positive at every step, not only where both have stopped."""
    e_gap, e_speed, e_accel, e_lead = errs
    m = Measured(gap, 0.0, accel, lead)
    vm = v_max(state_bounds(BOUNDED_P, m), 0.0, BOUNDED_P.vmax)
    speed_m = frac * vm
    measured = state_bounds(BOUNDED_P, m._replace(ego_speed=speed_m))
    assert admissible(measured, u, [pending], BOUNDED_P.vmax) or vm == 0.0
    assume(vm > 0.0 and measured.gap > 0.0)
    true_gap = gap - e_gap * U.gap_error
    true_speed = max(speed_m - e_speed * U.ego_speed_error, 0.0)
    true_accel = min(max(accel - e_accel * U.ego_accel_error, -B), AM)
    true_lead = max(lead - e_lead * U.lead_speed_error, 0.0)
    smallest = _gap_history(true_speed, true_accel, u, pending, lag, true_gap, true_lead, 10.0)
    assert smallest > 0.0
