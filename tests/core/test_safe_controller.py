"""The Safe Controller's speed-level automaton: ladder bounds and sampled-time steps."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from safeacc import Config, Observation, SafeController, simulate
from safeacc.core.braking import LaggedRate
from safeacc.core.config import READINGS
from safeacc.core.hybrid import DecisionParams
from safeacc.core.safe_controller import Ladder, level_step, safe_step
from safeacc.sim.scenarios import sudden_brake

LEVELS = (0.0, 4.0, 8.0, 12.0, 16.0, 20.0, 24.0, 28.0, 32.0)
LAG = 0.5
"""uncertainty.actuator_lag_max of the defaults [s]: the ladder's braking accounts for it."""


def _b(v: float, rate: float = 3.0, lag: float = LAG) -> float:
    """B(v) of the lag-aware braking function [m] (safeacc.core.braking.LaggedRate)."""
    return v * v / (2.0 * rate) + v * lag


def _ladder(reading: str = "absolute", config: Config | None = None) -> Ladder:
    config = (config or Config()).replace(safe={"reading": reading})
    return DecisionParams.from_config(config).ladder


@pytest.mark.parametrize("reading", READINGS)
def test_ladder_from_defaults(reading: str) -> None:
    lad = _ladder(reading)
    assert lad.levels == LEVELS
    assert lad.top == 8
    assert lad.reading == reading
    assert lad.functions == LaggedRate(accel=3.0, brake=3.0, lag=LAG)


def test_absolute_bounds_formulas() -> None:
    b, d = _ladder("absolute").bounds(lead_speed=7.0)  # the lead speed does not enter
    for i, v in enumerate(LEVELS):
        assert b[i] == pytest.approx(_b(v), rel=1e-15)
    assert d[0] == 0.0
    for i in range(1, len(LEVELS)):
        climb = (LEVELS[i] ** 2 - LEVELS[i - 1] ** 2) / 6.0
        assert d[i] == pytest.approx(climb + _b(LEVELS[i]), rel=1e-15)
    # Hand values: B_3 = 144 / 6 + 12 * 0.5 = 30 m, D_3 = (144 - 64) / 6 + 30 = 43.33 m.
    assert b[3] == 30.0
    assert d[3] == pytest.approx(43.0 + 1.0 / 3.0)


def test_lagged_braking_bounds_the_lagged_plant() -> None:
    """B(v) + b tau^2 / 2 covers the lagged plant's stopping distance at the nominal rate
    from a steady speed, for every lag up to the largest; the lag-free v^2 / (2 b) does not."""
    from safeacc.core.model import Plant

    for v in (4.0, 12.0, 32.0):
        for tau in (0.2, 0.3, 0.5):
            plant = Plant(tau=tau, max_accel=3.0, max_brake=12.0, speed=v, actuator=0.0)
            plant.step(-3.0, 60.0)
            assert plant.speed == 0.0
            assert plant.position <= _b(v) + 3.0 * LAG * LAG / 2.0
        assert plant.position > v * v / 6.0


@pytest.mark.parametrize("reading", READINGS)
def test_room_to_climb_with_defaults(reading: str) -> None:
    b, d = _ladder(reading).bounds(lead_speed=0.0)
    for i in range(len(LEVELS) - 1):
        assert d[i + 1] > b[i]
        assert d[i + 1] >= b[i + 1]
        assert b[i + 1] > b[i]


def test_closing_reading_bounds_are_absolute_and_speed_adds_lead() -> None:
    assert _ladder("closing").bounds(9.0) == _ladder("absolute").bounds(0.0)
    lad = _ladder("closing")
    assert lad.speed(3, 5.5) == 12.0 + 5.5
    assert _ladder("absolute").speed(3, 5.5) == 12.0
    assert _ladder("relative").speed(3, 5.5) == 12.0


@given(lead=st.floats(0.0, 40.0))
def test_relative_bounds_use_closing_speed(lead: float) -> None:
    b, d = _ladder("relative").bounds(lead)
    rel = [max(v - lead, 0.0) for v in LEVELS]
    for i in range(len(LEVELS)):
        assert b[i] == pytest.approx(_b(rel[i]), rel=1e-12, abs=1e-12)
    for i in range(1, len(LEVELS)):
        expect = (rel[i] ** 2 - rel[i - 1] ** 2) / 6.0 + _b(rel[i])
        assert d[i] == pytest.approx(expect, rel=1e-12, abs=1e-12)
        assert d[i] >= b[i - 1]
        if rel[i] > 0.0:
            assert d[i] > b[i - 1]


def _default_bounds() -> tuple[list[float], list[float]]:
    return _ladder("absolute").bounds(0.0)


@pytest.mark.parametrize(
    ("level", "gap", "expected"),
    [
        (5, 11.0, 1),  # B_5 = 76.7 > 11: drop to the highest j with B_j <= 11 (B_1 = 4.67)
        (8, 0.5, 0),  # from the top straight to 0
        (8, 3.0, 0),  # B_1 = 4.67 > 3
        (8, 5.0, 1),  # B_1 = 4.67 <= 5 < B_2 = 14.67
        (3, 30.0, 3),  # d = B_3 exactly: stays (the guard is d < B_i)
        (3, 29.999, 2),  # just below B_3: drops
        (3, 43.0, 3),  # B_3 <= d < D_4 = 69.3: stays
        (2, 40.0, 2),  # D_3 = 43.3 > 40: stays
        (2, 43.5, 3),  # d >= D_3: climbs one
        (0, 1000.0, 1),  # climbs only one level per step
        (0, 0.0, 0),  # D_1 = 7.33 > 0
        (8, 1000.0, 8),  # top: stays
        (4, 100.0, 4),  # D_5 = 100.67 > 100 >= B_4 = 50.67
        (4, 101.0, 5),
        (3, -1.0, 0),  # negative gap (contact): level 0
    ],
)
def test_level_step_hand_cases(level: int, gap: float, expected: int) -> None:
    b, d = _default_bounds()
    assert level_step(level, gap, b, d) == expected


def test_level_step_refuses_levels_outside_the_ladder() -> None:
    b, d = _default_bounds()
    with pytest.raises(ValueError):
        level_step(9, 10.0, b, d)
    with pytest.raises(ValueError):
        level_step(-1, 10.0, b, d)


STEPS = st.lists(st.tuples(st.floats(0.0, 300.0), st.floats(0.0, 40.0)), min_size=1, max_size=80)


@pytest.mark.parametrize("reading", READINGS)
@given(start=st.integers(0, 8), trace=STEPS)
def test_invariant_on_random_traces(
    reading: str, start: int, trace: list[tuple[float, float]]
) -> None:
    """After every step B(v_level) <= d, and the level climbs at most one per step."""
    lad = _ladder(reading)
    level = start
    for gap, lead in trace:
        new, v_safe = safe_step(lad, level, gap, lead)
        b, _ = lad.bounds(lead)
        assert 0 <= new <= lad.top
        assert b[new] <= gap
        assert new <= level + 1
        if new > level:
            assert b[level] <= gap  # no climb out of a level whose guard fails
        if new < level:
            # drops to the highest level that fits, not lower
            assert all(b[j] > gap for j in range(new + 1, level))
        expected_speed = LEVELS[new] + (lead if reading == "closing" else 0.0)
        assert v_safe == expected_speed
        level = new


@given(trace=st.lists(st.floats(0.0, 300.0), min_size=1, max_size=80))
def test_invariant_with_other_levels_and_rates(trace: list[float]) -> None:
    config = Config().replace(
        safe={"levels": (0.0, 2.5, 7.0, 15.0, 30.0), "nominal_accel": 2.0, "nominal_brake": 5.0}
    )
    lad = DecisionParams.from_config(config).ladder
    b, d = lad.bounds(0.0)
    assert b == pytest.approx([_b(v, 5.0) for v in (0.0, 2.5, 7.0, 15.0, 30.0)], rel=1e-15)
    level = 0
    for gap in trace:
        new = level_step(level, gap, b, d)
        assert b[new] <= gap and new <= level + 1
        level = new


def test_safe_controller_keeps_the_invariant_in_closed_loop() -> None:
    """The automaton level reported by the controller satisfies B(v_level) <= gap."""
    b, _ = _default_bounds()
    ctrl = SafeController()
    trace = simulate(ctrl, sudden_brake(12.0, 30.0, 12.0))
    assert not trace.collided
    assert ctrl.level >= 0
    # Re-run step by step to read the level of every period.
    ctrl.reset()
    assert ctrl.level == 0
    levels = []
    for i in range(trace.t.size - 1):
        obs = Observation(
            float(trace.gap[i]),
            float(trace.ego_speed[i]),
            float(trace.ego_accel[i]),
            float(trace.lead_speed[i]),
            0.0,
        )
        cmd = ctrl.step(obs)
        assert cmd.target_speed == pytest.approx(trace.target_speed[i], abs=1e-12)
        levels.append(cmd.diagnostics["level"])
        assert b[cmd.diagnostics["level"]] <= trace.gap[i]
    assert max(levels) >= 2  # the run climbs the ladder: the check is not vacuous
