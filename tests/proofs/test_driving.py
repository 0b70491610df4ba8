"""Obligations D1-D6 (proofs/driving.py): proved for the shipped configurations, and each
catches a mutant of the function it is about."""

from __future__ import annotations

import pytest

from safeacc.acc import layer
from safeacc.core.config import Config, load_config
from safeacc.core.numeric import Ops
from safeacc.proofs import COUNTEREXAMPLE, PROVED, driving, prove
from tests.conftest import REPO_ROOT

OBLIGATIONS = {ob.number: ob for ob in driving.OBLIGATIONS}


@pytest.mark.parametrize("config", ["default", "paper.toml"])
@pytest.mark.parametrize("number", sorted(OBLIGATIONS))
def test_proved(number: str, config: str) -> None:
    cfg = Config() if config == "default" else load_config(REPO_ROOT / "examples" / config)
    assert prove(OBLIGATIONS[number], cfg).status == PROVED


def test_d1_catches_an_acc_that_raises_the_request(monkeypatch: pytest.MonkeyPatch) -> None:
    def raises(decided, cap, brake, ops: Ops):  # the ACC's cap instead of the minimum
        return ops.max(cap, -brake)

    monkeypatch.setattr(layer, "active_request", raises)
    assert prove(OBLIGATIONS["D1"], Config()).status == COUNTEREXAMPLE


def test_d2_catches_an_override_that_ignores_the_invariant(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real = layer.driver_request

    def always(p, bounds, demand, pending, decided, ops):
        request, ok = real(p, bounds, demand, pending, decided, ops)
        return ops.ite(ok, request, demand), ok  # the driver's demand even when not admissible

    monkeypatch.setattr(layer, "driver_request", always)
    assert prove(OBLIGATIONS["D2"], Config()).status == COUNTEREXAMPLE


def test_d3_catches_engagement_above_v_max(monkeypatch: pytest.MonkeyPatch) -> None:
    def loose(p, m, age, ops):  # 2 m/s above v_max still "inside"
        bnd = layer.state_bounds(p.decision, m, age, ops)
        return m.ego_speed < layer.vmax.v_max(bnd, m.ego_speed, p.decision.vmax, ops) + 2.0

    monkeypatch.setattr(layer, "inside", loose)
    assert prove(OBLIGATIONS["D3"], Config()).status == COUNTEREXAMPLE


def test_d4_catches_safe_modes_nominal_braking_reaching_the_bus(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real = layer.driver_request

    def never(p, bounds, demand, pending, decided, ops):  # the ACC's own request never passes
        _, ok = real(p, bounds, demand, pending, decided, ops)
        return decided, ops.and_(ok, False)

    monkeypatch.setattr(layer, "driver_request", never)
    assert prove(OBLIGATIONS["D4"], Config()).status == COUNTEREXAMPLE


def test_d4_catches_a_switch_that_caps_early(monkeypatch: pytest.MonkeyPatch) -> None:
    from safeacc.core import switch

    real = switch.switch

    def early(v_mpc, v_safe, v_max, ops):  # VMAX mode 1 m/s below v_max
        target, mode = real(v_mpc, v_safe, v_max, ops)
        near = ops.and_(mode == switch.MPC, v_mpc >= v_max - 1.0)
        return ops.ite(near, v_max, target), ops.ite(near, switch.VMAX, mode)

    monkeypatch.setattr(switch, "switch", early)
    assert prove(OBLIGATIONS["D4"], Config()).status == COUNTEREXAMPLE


SLOW = {ob.number: ob for ob in driving.SLOW_OBLIGATIONS}
EXAMPLES = sorted(p.name for p in (REPO_ROOT / "examples").glob("*.toml"))


@pytest.mark.slow
@pytest.mark.parametrize("config", ["default", *EXAMPLES])
def test_d4b_proved(config: str) -> None:
    """14-16 s each (module docstring of proofs/driving.py: not in ``safeacc prove``)."""
    cfg = Config() if config == "default" else load_config(REPO_ROOT / "examples" / config)
    assert prove(SLOW["D4b"], cfg).status == PROVED


@pytest.mark.slow
def test_d4b_catches_a_capped_switch_that_targets_below_v_max(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from safeacc.core import switch

    real = switch.switch

    def low(v_mpc, v_safe, v_max, ops):  # v_safe capped: VMAX mode towards v_max - 2 m/s
        target, mode = real(v_mpc, v_safe, v_max, ops)
        return ops.ite(v_safe > v_max, v_max - 2.0, target), mode

    monkeypatch.setattr(switch, "switch", low)
    assert prove(SLOW["D4b"], Config()).status == COUNTEREXAMPLE


def test_d5_catches_an_envelope_test_that_is_not_monotone(monkeypatch: pytest.MonkeyPatch) -> None:
    real = layer.envelope_holds

    def folded(p, gap, speed, ops):  # the gap read from 100 m back: larger gaps fail
        return real(p, 100.0 - gap, speed, ops)

    monkeypatch.setattr(layer, "envelope_holds", folded)
    assert prove(OBLIGATIONS["D5"], Config()).status == COUNTEREXAMPLE


def test_d6_catches_an_envelope_without_the_sampling_offset(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import dataclasses

    real = layer.envelope_holds

    def no_offset(p, gap, speed, ops):
        return real(dataclasses.replace(p, acc=dataclasses.replace(p.acc, offset_budget=0.0)),
                    gap, speed, ops)  # fmt: skip

    monkeypatch.setattr(layer, "envelope_holds", no_offset)
    assert prove(OBLIGATIONS["D6"], Config()).status == COUNTEREXAMPLE
