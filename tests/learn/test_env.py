"""The gymnasium environment safeacc/CarFollowing-v0: the checker, seeding, options,
reward, the Switch in the loop, and its registration without an early gymnasium import."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import safeacc  # noqa: E402, F401  (registers the environment)
from safeacc.core.config import Config  # noqa: E402
from safeacc.learn import leads  # noqa: E402
from safeacc.learn.env import CarFollowingEnv  # noqa: E402
from safeacc.learn.registration import ENV_ID  # noqa: E402
from safeacc.sim import scenarios  # noqa: E402

CONFIG = Config()


def _rollout(env: CarFollowingEnv, seed: int, action: float, steps: int = 80) -> list:
    obs, info = env.reset(seed=seed)
    out = [(obs.copy(), info["scenario"])]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(np.array([action], np.float32))
        out.append((obs.copy(), float(reward), terminated, truncated))
        if terminated or truncated:
            break
    return out


@pytest.mark.parametrize("switch", [False, True])
def test_check_env_passes(switch: bool) -> None:
    check_env(CarFollowingEnv(CONFIG, lead="mixed", world="random", switch=switch),
              skip_render_check=True)  # fmt: skip


def test_make_by_id_after_import_safeacc() -> None:
    env = gym.make(ENV_ID, lead="paper")
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert env.action_space.low[0] == CONFIG.mpc.min_accel
    assert env.action_space.high[0] == CONFIG.mpc.max_accel
    env.close()


def test_same_seed_same_episodes_other_seed_other() -> None:
    a = _rollout(CarFollowingEnv(CONFIG, world="random"), 11, 0.5)
    b = _rollout(CarFollowingEnv(CONFIG, world="random"), 11, 0.5)
    c = _rollout(CarFollowingEnv(CONFIG, world="random"), 12, 0.5)
    assert a[0][1] == b[0][1]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:] == y[1:]
    assert not np.array_equal(a[0][0], c[0][0]) or a[0][1] != c[0][1]


def test_options_choose_the_lead_and_the_world() -> None:
    env = CarFollowingEnv(CONFIG)
    env.reset(seed=0, options={"lead": "cut_in", "world": "inside"})
    assert env.scenario is not None and env.scenario.name.startswith("cut_in")
    assert env.episode_world is not None and env.episode_world.sensor.kind != "none"
    env.reset(seed=0, options={"lead": "paper"})
    assert env.episode_world is not None and env.episode_world.sensor.kind == "none"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"lead": "nope"}, "lead must be one of"),
        ({"world": "moon"}, "world must be one of"),
        ({"collision_penalty": -1.0}, "collision_penalty must be"),
    ],
)
def test_bad_constructor_arguments_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        CarFollowingEnv(CONFIG, **kwargs)


def test_bad_reset_options_and_step_before_reset_are_refused() -> None:
    env = CarFollowingEnv(CONFIG)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(1, np.float32))
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"speed": 3})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.array([np.nan], np.float32))


def _ccrs() -> scenarios.Scenario:
    return next(s for s in leads.ccr_scenarios() if s.name == "CCRs 50 km/h")


def test_full_throttle_into_a_stopped_car_collides_and_is_penalised() -> None:
    env = CarFollowingEnv(CONFIG, collision_penalty=10.0)
    env.reset(seed=0, options={"scenario": _ccrs()})
    total, terminated, truncated = 0.0, False, False
    while not (terminated or truncated):
        _, reward, terminated, truncated, _ = env.step(np.array([CONFIG.mpc.max_accel]))
        total += float(reward)
    assert terminated and not truncated
    assert total < -9.0  # the penalty dominates the few periods' efficiency reward


def test_behind_the_switch_the_same_throttle_is_overridden_and_safe() -> None:
    env = CarFollowingEnv(CONFIG, switch=True)
    env.reset(seed=0, options={"scenario": _ccrs()})
    terminated = truncated = False
    overridden = 0
    info: dict = {}
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(np.array([CONFIG.mpc.max_accel]))
        overridden += info["overridden"]
    assert truncated and not terminated  # the scenario's end, no collision
    assert overridden > 0
    m = info["metrics"]
    assert not m["collided"] and m["min_gap"] > 0.0


def test_episode_metrics_match_the_reward_terms() -> None:
    """Summed over an episode, the performance term is M_p (its definition)."""
    env = CarFollowingEnv(CONFIG, w_occupancy=0.0, w_comfort=0.0, collision_penalty=0.0)
    env.reset(seed=0, options={"scenario": scenarios.sinusoid(6.0, 20.0, duration=30.0)})
    total, done, info = 0.0, False, {}
    while not done:
        _, reward, terminated, truncated, info = env.step(np.array([0.3]))
        total += float(reward)
        done = terminated or truncated
    assert total == pytest.approx(info["metrics"]["performance"], rel=0.02)


def _run(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)  # fmt: skip
    return out.stdout.strip()


def test_import_safeacc_does_not_import_gymnasium_yet_registers_it_later() -> None:
    code = (
        "import sys, safeacc\n"
        "print('gymnasium' in sys.modules)\n"
        "import gymnasium\n"
        f"print(gymnasium.spec('{ENV_ID}').entry_point)\n"
    )
    assert _run(code).splitlines() == ["False", "safeacc.learn.env:CarFollowingEnv"]


def test_registered_when_gymnasium_comes_first() -> None:
    code = f"import gymnasium, safeacc\nprint(gymnasium.spec('{ENV_ID}').id)\n"
    assert _run(code) == ENV_ID
