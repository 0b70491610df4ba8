"""The Switch (paper section 2.3) against a brute-force table, and its v_max guard."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from safeacc.core.switch import MODE_NAMES, MPC, SAFE, VMAX, paper_rules, switch

# Every weak ordering of (v_mpc, v_safe, v_max), as dense ranks (0 = smallest), with the
# expected source of the value and the mode.  Ties: rule 2 (v_mpc <= v_safe) wins over
# rule 1, rule 3 (v_mpc >= v_max) wins over rule 1; a value that comes from v_max is
# reported as VMAX.  Written out by hand from the paper's rules, not computed.
SWITCH_TABLE: dict[tuple[int, int, int], tuple[str, int]] = {
    # (mpc, safe, max): (source, mode)
    (0, 1, 2): ("safe", SAFE),  # v_mpc < v_safe < v_max            rule 2
    (0, 1, 1): ("safe", SAFE),  # v_mpc < v_safe = v_max            rule 2
    (0, 0, 1): ("safe", SAFE),  # v_mpc = v_safe < v_max            rule 2 (= rule 1)
    (0, 0, 0): ("safe", SAFE),  # all equal
    (1, 0, 2): ("mpc", MPC),  # v_safe < v_mpc < v_max              rule 1
    (1, 0, 1): ("max", VMAX),  # v_safe < v_mpc = v_max             rule 3 (= rule 1)
    (2, 0, 1): ("max", VMAX),  # v_safe < v_max < v_mpc             rule 3
    (1, 0, 0): ("max", VMAX),  # v_safe = v_max < v_mpc             rule 3
    # v_safe > v_max (outside the paper's assumption): the guard caps v_safe at v_max.
    (0, 2, 1): ("max", VMAX),  # v_mpc < v_max < v_safe
    (0, 1, 0): ("max", VMAX),  # v_mpc = v_max < v_safe
    (1, 2, 0): ("max", VMAX),  # v_max < v_mpc < v_safe
    (1, 1, 0): ("max", VMAX),  # v_max < v_mpc = v_safe
    (2, 1, 0): ("max", VMAX),  # v_max < v_safe < v_mpc
}

# paper_rules is the literal rules, valid only when v_safe <= v_max.  Outside that
# assumption rule 2 returns v_safe above v_max (which is why switch() guards it).
PAPER_OUTSIDE: dict[tuple[int, int, int], tuple[str, int]] = {
    (0, 2, 1): ("safe", SAFE),
    (0, 1, 0): ("safe", SAFE),
    (1, 2, 0): ("safe", SAFE),
    (1, 1, 0): ("safe", SAFE),
    (2, 1, 0): ("max", VMAX),
}

VALUE_SETS = [(0.0, 4.0, 8.0), (-3.5, 0.0, 7.25), (12.0, 12.5, 31.0), (1e-9, 2e-9, 1e9)]


def _dense_ranks(values: tuple[float, ...]) -> tuple[int, ...]:
    distinct = sorted(set(values))
    return tuple(distinct.index(v) for v in values)


def test_table_covers_every_weak_ordering() -> None:
    orderings = {_dense_ranks(c) for c in itertools.product(range(3), repeat=3)}
    assert len(orderings) == 13
    assert set(SWITCH_TABLE) == orderings


@pytest.mark.parametrize("values", VALUE_SETS)
@pytest.mark.parametrize("ranks", sorted(SWITCH_TABLE))
def test_switch_table(ranks: tuple[int, int, int], values: tuple[float, float, float]) -> None:
    v_mpc, v_safe, v_max = (values[r] for r in ranks)
    source, mode = SWITCH_TABLE[ranks]
    expected = {"mpc": v_mpc, "safe": v_safe, "max": v_max}[source]
    assert switch(v_mpc, v_safe, v_max) == (expected, mode)


@pytest.mark.parametrize("values", VALUE_SETS)
@pytest.mark.parametrize("ranks", sorted(SWITCH_TABLE))
def test_paper_rules_table(ranks: tuple[int, int, int], values: tuple[float, float, float]) -> None:
    v_mpc, v_safe, v_max = (values[r] for r in ranks)
    source, mode = PAPER_OUTSIDE.get(ranks, SWITCH_TABLE[ranks])
    expected = {"mpc": v_mpc, "safe": v_safe, "max": v_max}[source]
    assert paper_rules(v_mpc, v_safe, v_max) == (expected, mode)
    if v_safe <= v_max:  # within the assumption both functions agree
        assert paper_rules(v_mpc, v_safe, v_max) == switch(v_mpc, v_safe, v_max)


def test_paper_rules_exceed_vmax_outside_the_assumption() -> None:
    value, mode = paper_rules(1.0, 10.0, 5.0)
    assert value == 10.0 > 5.0 and mode == SAFE
    assert switch(1.0, 10.0, 5.0) == (5.0, VMAX)


def test_mode_codes() -> None:
    assert (MPC, SAFE, VMAX) == (0, 1, 2)
    assert MODE_NAMES == ("mpc", "safe", "vmax")
    assert MODE_NAMES[MPC] == "mpc" and MODE_NAMES[SAFE] == "safe" and MODE_NAMES[VMAX] == "vmax"


REALS = st.floats(allow_nan=False, allow_infinity=False)


@given(v_mpc=REALS, v_safe=REALS, v_max=REALS)
def test_switch_never_exceeds_vmax(v_mpc: float, v_safe: float, v_max: float) -> None:
    value, mode = switch(v_mpc, v_safe, v_max)
    assert value <= v_max
    assert mode in (MPC, SAFE, VMAX)
    # The value is the one of the policy the mode names ...
    assert value == {MPC: v_mpc, SAFE: v_safe, VMAX: v_max}[mode]
    # ... and is v_mpc clipped to [min(v_safe, v_max), v_max].
    assert value == min(max(v_mpc, min(v_safe, v_max)), v_max)


@given(v_mpc=st.floats(allow_nan=False), v_safe=st.floats(allow_nan=False), v_max=REALS)
def test_switch_never_exceeds_vmax_with_infinite_candidates(
    v_mpc: float, v_safe: float, v_max: float
) -> None:
    value, _ = switch(v_mpc, v_safe, v_max)
    assert value <= v_max and not math.isnan(value)
