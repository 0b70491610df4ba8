"""Lead-vehicle scenarios: formulas, integrals of speed, validation errors, CSV loading."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from safeacc import ScenarioError
from safeacc.sim import scenarios
from safeacc.sim.scenarios import Scenario, from_csv, from_profile, sinusoid, sudden_brake


def _integral_of_speed(sc: Scenario, t_end: float, n: int = 20001) -> float:
    ts = np.linspace(0.0, t_end, n)
    vs = np.array([sc.lead(t)[1] for t in ts])
    return float(np.trapezoid(vs, ts))


@pytest.mark.parametrize(("a", "period"), [(6.0, 10.0), (12.0, 30.0), (9.0, 20.0)])
def test_sinusoid_formulas(a: float, period: float) -> None:
    sc = sinusoid(a, period)
    assert sc.kind == "nominal" and sc.amplitude == a and sc.period == period
    assert sc.initial_gap == 10.0 and sc.initial_ego_speed == 0.0 and sc.duration == 100.0
    for t in (0.0, 1.3, period / 4, period / 2, 7.7, 55.0):
        _, v, acc = sc.lead(t)
        assert v == pytest.approx(a * math.sin(2 * math.pi * t / period) + 12.0, abs=1e-12)
        assert acc == pytest.approx(a * 2 * math.pi / period * math.cos(2 * math.pi * t / period))
    # Position is the integral of speed (trapezoid with 20001 samples: error < 1e-5 m).
    for t_end in (period / 3, period, 2.5 * period):
        assert sc.lead(t_end)[0] == pytest.approx(_integral_of_speed(sc, t_end), abs=1e-5)
    assert sc.lead(0.0)[0] == 0.0


def test_sudden_brake_defaults_and_formulas() -> None:
    a, period, rate = 12.0, 30.0, 8.0
    sc = sudden_brake(a, period, rate)
    t_b = 1.25 * period
    assert sc.kind == "out_of_nominal" and sc.brake_rate == rate
    assert sc.brake_time == t_b  # the second speed peak
    assert sc.duration == t_b + 30.0
    assert sc.lead(t_b)[1] == pytest.approx(24.0)  # 12 + A at the peak
    # Before the brake: the sinusoid.
    ref = sinusoid(a, period)
    for t in (0.0, 10.0, t_b):
        assert sc.lead(t) == pytest.approx(ref.lead(t))
    # Braking at the rate until it stops after 24 / 8 = 3 s.
    for dt in (0.5, 1.0, 2.9):
        _, v, acc = sc.lead(t_b + dt)
        assert v == pytest.approx(24.0 - rate * dt) and acc == -rate
    t_stop = t_b + 24.0 / rate
    pos_stop = sc.lead(t_stop)[0]
    assert pos_stop == pytest.approx(ref.lead(t_b)[0] + 24.0**2 / (2 * rate))
    for t in (t_stop, t_stop + 0.01, t_stop + 5.0, sc.duration, sc.duration + 100.0):
        pos, v, acc = sc.lead(t)
        assert v == 0.0 and acc == 0.0 and pos == pytest.approx(pos_stop, abs=1e-9)
    assert sc.lead(sc.duration)[0] == pytest.approx(_integral_of_speed(sc, sc.duration), abs=1e-4)


def test_sudden_brake_explicit_time_and_duration() -> None:
    sc = sudden_brake(6.0, 10.0, 4.0, brake_time=3.0, duration=50.0)
    assert sc.brake_time == 3.0 and sc.duration == 50.0
    _, v3, _ = sc.lead(3.0)
    assert sc.lead(3.5)[1] == pytest.approx(v3 - 2.0)
    assert sc.lead(0.0)[1] == 12.0


@given(
    a=st.floats(0.0, 12.0),
    period=st.floats(5.0, 40.0),
    rate=st.floats(0.5, 12.0),
    t=st.floats(0.0, 100.0),
)
def test_sudden_brake_never_reverses(a: float, period: float, rate: float, t: float) -> None:
    sc = sudden_brake(a, period, rate)
    pos, v, _ = sc.lead(t)
    assert v >= 0.0
    assert sc.lead(t + 0.5)[0] >= pos - 1e-9


@pytest.mark.parametrize(
    ("call", "word"),
    [
        (lambda: sinusoid(6.0, 0.0), "period"),
        (lambda: sinusoid(6.0, -10.0), "period"),
        (lambda: sinusoid(13.0, 10.0), "amplitude"),
        (lambda: sinusoid(-1.0, 10.0), "amplitude"),
        (lambda: sinusoid(math.nan, 10.0), "amplitude"),
        (lambda: sinusoid(6.0, 10.0, duration=0.0), "duration"),
        (lambda: sinusoid(6.0, 10.0, initial_gap=0.0), "initial_gap"),
        (lambda: sinusoid(6.0, 10.0, initial_ego_speed=-1.0), "initial_ego_speed"),
        (lambda: sudden_brake(6.0, 10.0, 0.0), "brake_rate"),
        (lambda: sudden_brake(6.0, 10.0, -4.0), "brake_rate"),
        (lambda: sudden_brake(6.0, 10.0, 4.0, brake_time=-1.0), "brake_time"),
        (lambda: sudden_brake(6.0, 10.0, 4.0, brake_time=math.inf), "brake_time"),
    ],
)
def test_parametric_scenario_errors(call, word: str) -> None:
    with pytest.raises(ScenarioError, match=word):
        call()


def test_from_profile_interpolates_and_integrates() -> None:
    sc = from_profile([10.0, 12.0, 14.0, 15.0], [0.0, 4.0, 4.0, 0.0], initial_gap=7.0)
    assert sc.kind == "profile" and sc.duration == 5.0  # times shifted to start at 0
    assert sc.initial_gap == 7.0 and sc.initial_ego_speed == 0.0
    assert sc.lead(1.0) == pytest.approx((1.0, 2.0, 2.0))
    assert sc.lead(3.0) == pytest.approx((4.0 + 4.0, 4.0, 0.0))
    assert sc.lead(4.5) == pytest.approx((12.0 + 1.5, 2.0, -4.0))
    assert sc.lead(5.0)[:2] == pytest.approx((14.0, 0.0))
    assert sc.lead(9.0) == pytest.approx((14.0, 0.0, 0.0))  # held at the last value
    for t in (0.3, 2.2, 4.9):
        assert sc.lead(t)[0] == pytest.approx(_integral_of_speed(sc, t, 40001), abs=1e-6)


@pytest.mark.parametrize(
    ("times", "speeds", "word"),
    [
        ([0.0, 1.0, 2.0], [1.0, -0.5, 1.0], "negative"),
        ([0.0, 1.0, 2.0], [1.0, math.nan, 1.0], "speed_mps\\[1\\]"),
        ([0.0, math.nan, 2.0], [1.0, 1.0, 1.0], "time_s\\[1\\]"),
        ([0.0, 1.0, 2.0], [1.0, math.inf, 1.0], "not finite"),
        ([0.0, 2.0, 1.0], [1.0, 1.0, 1.0], "strictly increasing"),
        ([0.0, 1.0, 1.0], [1.0, 1.0, 1.0], "strictly increasing"),
        ([0.0, 1.0, 2.0], [1.0, 1.0], "3 times but 2 speeds"),
        ([0.0], [1.0], "at least 2"),
        ([], [], "at least 2"),
    ],
)
def test_from_profile_errors(times: list[float], speeds: list[float], word: str) -> None:
    with pytest.raises(ScenarioError, match=word):
        from_profile(times, speeds)


def test_from_profile_start_errors() -> None:
    with pytest.raises(ScenarioError, match="initial_gap"):
        from_profile([0.0, 1.0], [1.0, 1.0], initial_gap=-1.0)
    with pytest.raises(ScenarioError, match="initial_ego_speed"):
        from_profile([0.0, 1.0], [1.0, 1.0], initial_ego_speed=math.nan)


def test_from_csv(tmp_path: Path) -> None:
    path = tmp_path / "cycle.csv"
    path.write_text("time_s,speed_mps\n0,0.0\n1,2.0\n\n2,2.0\n")
    sc = from_csv(path, initial_gap=12.0)
    assert sc.name == "cycle" and sc.initial_gap == 12.0 and sc.duration == 2.0
    assert sc.speeds == (0.0, 2.0, 2.0)
    assert sc.lead(2.0)[0] == pytest.approx(3.0)


@pytest.mark.parametrize(
    ("text", "word"),
    [
        ("", "empty"),
        ("time,speed\n0,1\n1,1\n", "header"),
        ("speed_mps,time_s\n0,1\n1,1\n", "header"),
        ("0,1\n1,1\n", "header"),
        ("time_s,speed_mps\n", "no data rows"),
        ("time_s,speed_mps\n0,1\n1,abc\n", ":3:"),
        ("time_s,speed_mps\n0,1\n1,1,1\n", ":3: expected 2 columns"),
        ("time_s,speed_mps\n0,1\n1\n", ":3: expected 2 columns"),
        ("time_s,speed_mps\n0,1\n1,-2\n", "negative"),
        ("time_s,speed_mps\n0,1\n0,1\n", "strictly increasing"),
        ("time_s,speed_mps\n0,1\n", "at least 2"),
    ],
)
def test_from_csv_errors(tmp_path: Path, text: str, word: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=word):
        from_csv(path)


def test_from_csv_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"absent\.csv: no such file"):
        from_csv(tmp_path / "absent.csv")


def test_with_instant_stop() -> None:
    base = sinusoid(6.0, 10.0, duration=60.0)
    sc = scenarios.with_instant_stop(base, 12.3)
    assert sc.duration == base.duration and sc.initial_gap == base.initial_gap
    assert sc.kind == base.kind and "instant stop" in sc.name
    for t in (0.0, 5.0, 12.29):
        assert sc.lead(t) == base.lead(t)
    stop_pos = base.lead(12.3)[0]
    for t in (12.3, 13.0, 60.0):
        assert sc.lead(t) == (stop_pos, 0.0, 0.0)
    with pytest.raises(ScenarioError, match="stop_time"):
        scenarios.with_instant_stop(base, 61.0)
    with pytest.raises(ScenarioError, match="stop_time"):
        scenarios.with_instant_stop(base, -1.0)
    with pytest.raises(ScenarioError, match="stop_time"):
        scenarios.with_instant_stop(base, math.nan)


def test_describe() -> None:
    d = sudden_brake(9.0, 20.0, 4.0).describe()
    assert d == {
        "kind": "out_of_nominal",
        "amplitude": 9.0,
        "period": 20.0,
        "brake_rate": 4.0,
        "name": "sudden brake A=9 T=20 rate=4",
    }


def test_drive_cycles_load(drive_cycles: Path) -> None:
    paths = sorted(drive_cycles.glob("*.csv"))
    for path in paths:
        sc = from_csv(path)
        assert sc.duration > 0.0 and min(sc.speeds) >= 0.0
        assert sc.initial_gap == 10.0 and sc.initial_ego_speed == 0.0


def test_from_csv_refuses_what_is_not_a_profile_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="is a folder, not a lead-profile CSV"):
        from_csv(tmp_path)
    binary = tmp_path / "cycle.csv"
    binary.write_bytes(b"time_s,speed_mps\n0,1\n\x00\x01\x02")
    with pytest.raises(ScenarioError, match=r"cycle\.csv:3: a binary file"):
        from_csv(binary)
    binary.write_bytes(b"time_s,speed_mps\n\xff\xfe,1\n")
    with pytest.raises(ScenarioError, match=r"cycle\.csv:2: not UTF-8 text"):
        from_csv(binary)


def test_from_csv_bounds_the_file_and_the_rows(tmp_path: Path) -> None:
    big = tmp_path / "big.csv"
    with big.open("w") as fh:  # over the byte limit: refused before it is read
        fh.write("time_s,speed_mps\n")
        fh.write("".join(f"{i},1\n" for i in range(scenarios.MAX_CSV_BYTES // 4)))
    with pytest.raises(ScenarioError, match=r"big\.csv: .* bytes, over the limit of 4,194,304"):
        from_csv(big)
    rows = tmp_path / "rows.csv"  # under the byte limit, over the row limit
    rows.write_text("time_s,speed_mps\n" + "".join(
        f"{i},1\n" for i in range(scenarios.MAX_PROFILE_SAMPLES + 1)
    ))  # fmt: skip
    limit = f"{scenarios.MAX_PROFILE_SAMPLES:,}"
    line = scenarios.MAX_PROFILE_SAMPLES + 2
    with pytest.raises(ScenarioError, match=rf"rows\.csv:{line}: more than {limit} samples"):
        from_csv(rows)


def test_from_profile_names_the_file_and_line_of_a_bad_sample(tmp_path: Path) -> None:
    path = tmp_path / "cycle.csv"
    path.write_text("time_s,speed_mps\n0,1\n\n1,1\n1,2\n")
    with pytest.raises(ScenarioError, match=r"cycle\.csv:5: time_s = 1\.0 after 1\.0"):
        from_csv(path)
    with pytest.raises(ScenarioError, match="over the limit of 86400 s"):
        from_profile([0.0, scenarios.MAX_DURATION + 1.0], [1.0, 1.0])
    with pytest.raises(ScenarioError, match=r"duration: .* over the limit"):
        sinusoid(6.0, 10.0, duration=scenarios.MAX_DURATION * 2)
