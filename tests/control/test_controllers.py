"""The one controller interface: step(observation) -> Command, for MPC, Safe and Hybrid."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

import safeacc
from safeacc import (
    Command,
    Config,
    HybridController,
    MPCController,
    Observation,
    SafeController,
)
from safeacc.control.interface import MPCResult
from safeacc.core.hybrid import DecisionParams, state_bounds
from safeacc.core.uncertainty import Measured
from safeacc.core.vmax import v_max

CONFIG = Config()
B, AM = CONFIG.safe.emergency_brake, CONFIG.vehicle.max_accel

OBSERVATIONS = st.builds(
    Observation,
    gap=st.floats(0.0, 150.0),
    ego_speed=st.floats(0.0, 35.0),
    ego_accel=st.floats(-12.0, 3.0),
    lead_speed=st.floats(0.0, 35.0),
    lead_accel=st.floats(-12.0, 3.0),
)

CLASSES = {"mpc": MPCController, "safe": SafeController, "hybrid": HybridController}


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_step_returns_a_command(name: str) -> None:
    ctrl = CLASSES[name](CONFIG)
    obs = Observation(gap=15.0, ego_speed=8.0, ego_accel=0.0, lead_speed=10.0, lead_accel=0.0)
    cmd = ctrl.step(obs)
    assert isinstance(cmd, Command)
    for field in ("target_speed", "accel_request", "v_max"):
        assert isinstance(getattr(cmd, field), float)
        assert math.isfinite(getattr(cmd, field))
    assert cmd.mode in ("mpc", "safe", "vmax")
    if name == "mpc":
        assert cmd.mode == "mpc"
    params = DecisionParams.from_config(CONFIG)
    bounds = state_bounds(params, Measured(15.0, 8.0, 0.0, 10.0))
    assert cmd.v_max == v_max(bounds, 8.0, params.vmax)
    ctrl.reset()


def test_public_names() -> None:
    for name in ("MPCController", "SafeController", "HybridController", "Observation"):
        assert hasattr(safeacc, name)
    assert Observation(1.0, 2.0, 3.0, 4.0).lead_accel == 0.0


@pytest.mark.parametrize("field", ["gap", "ego_speed", "ego_accel", "lead_speed", "lead_accel"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "1.0", None])
def test_observation_rejects_non_finite(field: str, bad: object) -> None:
    values = {"gap": 10.0, "ego_speed": 1.0, "ego_accel": 0.0, "lead_speed": 1.0, "lead_accel": 0.0}
    values[field] = bad  # type: ignore[assignment]
    with pytest.raises(ValueError, match=field):
        Observation(**values)


_SAFE = SafeController(CONFIG)
_HYBRID = HybridController(CONFIG)


@pytest.mark.parametrize("ctrl", [_SAFE, _HYBRID], ids=["safe", "hybrid"])
@given(obs=OBSERVATIONS, level=st.integers(0, 8))
def test_target_never_above_vmax(
    ctrl: SafeController | HybridController, obs: Observation, level: int
) -> None:
    # Any automaton level and any solver warm start: the state a long drive may leave.
    (ctrl if isinstance(ctrl, SafeController) else ctrl.safe).level = level
    cmd = ctrl.step(obs)
    assert cmd.target_speed <= cmd.v_max
    assert cmd.v_safe == cmd.v_safe  # computed (not nan)
    assert -B <= cmd.accel_request <= AM
    assert cmd.mode in ("safe", "vmax") or (cmd.mode == "mpc" and cmd.solver_ok)
    if cmd.emergency:
        assert cmd.accel_request == -B
    if cmd.mode == "mpc" and not cmd.emergency:
        assert cmd.target_speed == cmd.v_mpc


def test_hybrid_follows_the_mpc_when_it_is_within_bounds() -> None:
    ctrl = HybridController(CONFIG)
    obs = Observation(gap=20.5, ego_speed=10.0, ego_accel=0.0, lead_speed=10.0)
    cmd = ctrl.step(obs)
    res = MPCController(CONFIG).solve(obs)
    assert cmd.mode == "mpc" and not cmd.emergency
    assert cmd.accel_request == pytest.approx(res.u0, abs=1e-9)
    assert cmd.target_speed == pytest.approx(res.v_mpc, abs=1e-9)


def test_emergency_braking_when_vmax_is_reached() -> None:
    for ctrl in (SafeController(CONFIG), HybridController(CONFIG)):
        obs = Observation(gap=5.0, ego_speed=20.0, ego_accel=0.0, lead_speed=0.0)
        cmd = ctrl.step(obs)
        assert cmd.v_max < 20.0
        assert cmd.emergency and cmd.accel_request == -B
        assert cmd.target_speed <= cmd.v_max


def test_safe_controller_uses_nominal_rates() -> None:
    ctrl = SafeController(CONFIG)
    ctrl.level = 8  # v_safe = 32 m/s, far above the current speed
    cmd = ctrl.step(Observation(gap=1000.0, ego_speed=10.0, ego_accel=0.0, lead_speed=30.0))
    assert cmd.mode == "safe" and cmd.target_speed == 32.0
    assert cmd.accel_request == CONFIG.safe.nominal_accel
    assert cmd.diagnostics["level"] == 8


class _Lying:
    """An advanced controller that reports success with a non-finite proposal."""

    def __init__(self, v_mpc: float, u0: float) -> None:
        self.v_mpc, self.u0 = v_mpc, u0

    def solve(self, obs):
        return MPCResult(True, self.v_mpc, self.u0, "solved", 1, 0.0)

    def reset(self) -> None:
        pass


@pytest.mark.parametrize(
    ("v_mpc", "u0"), [(math.nan, 0.0), (10.0, math.nan), (math.inf, 1.0), (5.0, -math.inf)]
)
def test_a_non_finite_proposal_flagged_ok_is_a_counted_failure_not_an_error(v_mpc, u0):
    """Issue 13: a NaN proposal with its success flag set is a failed proposal."""
    c = HybridController(Config(), advanced=_Lying(v_mpc, u0))
    cmd = c.step(Observation(gap=30.0, ego_speed=10.0, ego_accel=0.0, lead_speed=10.0))
    assert not cmd.solver_ok
    assert cmd.diagnostics["solver_status"] == "non-finite proposal"
    assert math.isfinite(cmd.accel_request) and math.isfinite(cmd.target_speed)
    assert cmd.target_speed <= cmd.v_max
