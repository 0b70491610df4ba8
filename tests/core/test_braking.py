"""Braking and accelerating functions B(v, v'), A(v, v'): the properties of every implementation.

Floating point: speeds are drawn as 0 or in [1e-6, 100] m/s.  Below ~1e-154 m/s the
square v^2 underflows to 0, so "B(v, 0) = 0 iff v = 0" cannot hold for such values in
any implementation that squares the speed; a micrometre per second is far below any
physical resolution.  Sums of terms of size ~v^2 / (2 b) carry rounding errors of a few
ulps of that size, hence the tolerances 1e-9 relative to the largest term.  Strict
monotonicity is checked for speeds whose squares differ by at least 1e-9 of the largest
square: B(82, 1e-6) and B(82, 0) differ by 5e-13 m, below one ulp of 3164 m, so they are
the same float; that is rounding, not a property of B.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from safeacc.core.braking import IMPLEMENTATIONS, LaggedRate, SpeedChange

SPEED = st.one_of(st.just(0.0), st.floats(1e-6, 100.0))
RATE = st.floats(0.1, 20.0)
REL = 1e-9


def _instances(cls: type) -> st.SearchStrategy[SpeedChange]:
    """Instances of an implementation: every float field drawn as a positive rate."""
    assert dataclasses.is_dataclass(cls), f"{cls.__name__}: teach the tests how to build it"
    kwargs = {f.name: RATE for f in dataclasses.fields(cls)}
    return st.builds(cls, **kwargs)


IMPLS = sorted(IMPLEMENTATIONS.items())


def test_registry_lists_lagged_rate() -> None:
    assert IMPLEMENTATIONS["lagged_rate"] is LaggedRate
    assert all(isinstance(cls, type) for cls in IMPLEMENTATIONS.values())


def _separated(lo: float, hi: float, top: float) -> bool:
    """The exact distances for lo and hi differ by more than the rounding at speed top."""
    return hi * hi - lo * lo > REL * top * top


@pytest.mark.parametrize(("name", "cls"), IMPLS)
@given(data=st.data())
def test_zero_iff_equal(name: str, cls: type, data: st.DataObject) -> None:
    f = data.draw(_instances(cls))
    v, w = data.draw(SPEED), data.draw(SPEED)
    lo, hi = min(v, w), max(v, w)
    assert f.braking(v, v) == 0.0
    assert f.accelerating(v, v) == 0.0
    if lo != hi:
        assert f.braking(hi, lo) > 0.0
        assert f.accelerating(lo, hi) > 0.0


@pytest.mark.parametrize(("name", "cls"), IMPLS)
@given(data=st.data())
def test_additivity(name: str, cls: type, data: st.DataObject) -> None:
    f = data.draw(_instances(cls))
    v1, v2, v3 = sorted(data.draw(st.tuples(SPEED, SPEED, SPEED)))
    scale = max(abs(f.braking(v3, 0.0)), abs(f.accelerating(0.0, v3)), 1e-300)
    b = f.braking(v3, v2) + f.braking(v2, v1)
    assert abs(f.braking(v3, v1) - b) <= REL * scale
    a = f.accelerating(v1, v2) + f.accelerating(v2, v3)
    assert abs(f.accelerating(v1, v3) - a) <= REL * scale


@pytest.mark.parametrize(("name", "cls"), IMPLS)
@given(data=st.data())
def test_strict_monotonicity(name: str, cls: type, data: st.DataObject) -> None:
    f = data.draw(_instances(cls))
    lo, mid, hi = sorted(data.draw(st.tuples(SPEED, SPEED, SPEED)))
    assume(_separated(lo, mid, hi) and _separated(mid, hi, hi))
    # B grows with the starting speed and shrinks with the final speed.
    assert f.braking(hi, lo) > f.braking(mid, lo)
    assert f.braking(hi, lo) > f.braking(hi, mid)
    # A shrinks with the starting speed and grows with the final speed.
    assert f.accelerating(lo, hi) > f.accelerating(mid, hi)
    assert f.accelerating(lo, hi) > f.accelerating(lo, mid)
    # B(v) = B(v, 0) grows with v.
    assert f.braking(hi, 0.0) > f.braking(mid, 0.0)


@pytest.mark.parametrize(("name", "cls"), IMPLS)
@given(data=st.data())
def test_values_are_finite_and_non_negative(name: str, cls: type, data: st.DataObject) -> None:
    f = data.draw(_instances(cls))
    lo, hi = sorted(data.draw(st.tuples(SPEED, SPEED)))
    for x in (f.braking(hi, lo), f.accelerating(lo, hi)):
        assert math.isfinite(x) and x >= 0.0


def test_constant_rate_values() -> None:
    """Without a lag the functions are the constant-rate distances."""
    f = LaggedRate(accel=3.0, brake=3.0, lag=0.0)
    assert f.braking(12.0, 0.0) == 24.0
    assert f.braking(12.0, 6.0) == 18.0
    assert f.accelerating(4.0, 8.0) == 8.0
    g = LaggedRate(accel=2.0, brake=12.0, lag=0.0)
    assert g.braking(12.0, 0.0) == 6.0
    assert g.accelerating(0.0, 4.0) == 4.0


@pytest.mark.parametrize(
    ("accel", "brake", "lag"),
    [(0.0, 3.0, 0.3), (3.0, 0.0, 0.3), (-1.0, 3.0, 0.3), (math.nan, 3.0, 0.3), (3.0, 3.0, -0.1)],
)
def test_lagged_rate_refuses_bad_parameters(accel: float, brake: float, lag: float) -> None:
    with pytest.raises(ValueError):
        LaggedRate(accel=accel, brake=brake, lag=lag)
