"""The vector environment on the batched simulator (safeacc.learn.vec_env): its spaces,
gymnasium's vector machinery on it, row-by-row agreement with the single environment,
seeding and autoreset.

Gymnasium (1.x) has no checker for vector environments (``check_env`` refuses them), so
what it offers is used instead: ``make_vec`` through the registration's vector entry
point, its vector wrappers (which read ``metadata["autoreset_mode"]``), its ``batch_space``
spaces, and ``SyncVectorEnv`` over the single environment as the reference.

Agreement tolerance (:func:`_assert_rows_agree`): observations to 1e-5 relative + 1e-5
absolute in float32, rewards to 1e-9 absolute, terminations, truncations, the Switch's
modes and the episodes' scenarios exactly.  Not bit for bit because the batched plant's
numpy exp/expm1/log may differ from math's in the last bit and its stop instant is a
bisection where the scalar plant uses brentq (safeacc.sim.batch.plant); measured on these
runs the observations agree to float32 rounding and the rewards to ~1e-18.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.vector import AutoresetMode, SyncVectorEnv  # noqa: E402
from gymnasium.wrappers.vector import RecordEpisodeStatistics  # noqa: E402

import safeacc  # noqa: E402, F401  (registers the environment)
from safeacc.core.config import Config  # noqa: E402
from safeacc.learn import leads  # noqa: E402
from safeacc.learn.env import CarFollowingEnv  # noqa: E402
from safeacc.learn.registration import ENV_ID  # noqa: E402
from safeacc.learn.vec_env import CarFollowingVecEnv  # noqa: E402
from safeacc.sim import scenarios  # noqa: E402

CONFIG = Config()
OBS_RTOL = OBS_ATOL = 1e-5
REWARD_ATOL = 1e-9


def _actions(rng: np.random.Generator, n: int) -> np.ndarray:
    m = CONFIG.mpc
    return rng.uniform(m.min_accel - 1.0, m.max_accel + 1.0, (n, 1)).astype(np.float32)


def test_spaces_are_the_single_environments_batched() -> None:
    env = CarFollowingVecEnv(4, CONFIG, lead="paper")
    single = CarFollowingEnv(CONFIG)
    assert env.single_observation_space == single.observation_space
    assert env.single_action_space == single.action_space
    assert env.observation_space.shape == (4, 5)
    assert env.action_space.shape == (4, 1)
    assert env.action_space.dtype == np.float32 == env.observation_space.dtype
    np.testing.assert_array_equal(env.action_space.low, np.float32(CONFIG.mpc.min_accel))
    np.testing.assert_array_equal(env.action_space.high, np.float32(CONFIG.mpc.max_accel))
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    rng = np.random.default_rng(0)
    for _ in range(50):
        obs, rewards, terminated, truncated, _ = env.step(_actions(rng, 4))
        assert env.observation_space.contains(obs)
        assert rewards.shape == terminated.shape == truncated.shape == (4,)
        assert rewards.dtype == np.float64 and terminated.dtype == truncated.dtype == np.bool_


def test_make_vec_uses_the_vector_entry_point_and_keeps_sync() -> None:
    env = gym.make_vec(ENV_ID, num_envs=3, lead="paper", switch=True)
    assert isinstance(env.unwrapped, CarFollowingVecEnv)
    assert env.num_envs == 3 and env.unwrapped.switch
    env.reset(seed=1)
    env.step(env.action_space.sample())
    env.close()
    sync = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync")
    assert isinstance(sync, SyncVectorEnv)
    sync.close()


def test_gymnasiums_episode_statistics_wrapper_runs_on_it() -> None:
    env = RecordEpisodeStatistics(CarFollowingVecEnv(2, CONFIG, lead="paper"))
    env.reset(seed=0, options={"scenarios": [_short(5.0), _short(8.0)]})
    lengths = []
    for _ in range(90):
        _, _, _, _, info = env.step(np.zeros((2, 1), np.float32))
        if "episode" in info:
            lengths += info["episode"]["l"][info["_episode"]].tolist()
    assert 50 in lengths and 80 in lengths  # 5 s and 8 s at 0.1 s per period


def _short(duration: float, gap: float = 20.0) -> scenarios.Scenario:
    return scenarios.sinusoid(4.0, 15.0, duration=duration, initial_gap=gap)


def _assert_rows_agree(a: tuple, b: tuple, step: int) -> None:
    obs_a, rew_a, term_a, trunc_a, info_a = a
    obs_b, rew_b, term_b, trunc_b, info_b = b
    np.testing.assert_allclose(obs_a, obs_b, rtol=OBS_RTOL, atol=OBS_ATOL, err_msg=str(step))
    np.testing.assert_allclose(rew_a, rew_b, rtol=0.0, atol=REWARD_ATOL, err_msg=str(step))
    np.testing.assert_array_equal(term_a, term_b, err_msg=str(step))
    np.testing.assert_array_equal(trunc_a, trunc_b, err_msg=str(step))
    for key in ("mode", "overridden", "capped", "emergency", "scenario"):
        assert (key in info_a) == (key in info_b), (step, key)
        if key in info_a:
            np.testing.assert_array_equal(info_a[f"_{key}"], info_b[f"_{key}"])
            mask = info_a[f"_{key}"]
            assert list(info_a[key][mask]) == list(info_b[key][mask]), (step, key)
    if "metrics" in info_b:
        np.testing.assert_array_equal(info_a["_metrics"], info_b["_metrics"])
        for name in ("performance", "occupancy", "accel_variance", "min_gap", "duration"):
            mask = info_b["_metrics"]
            np.testing.assert_allclose(
                info_a["metrics"][name][mask], info_b["metrics"][name][mask], rtol=1e-6,
                atol=1e-9, err_msg=f"{step} {name}",
            )  # fmt: skip


@pytest.mark.parametrize(("world", "switch"), [("random", False), ("random", True),
                                               ("inside", True), ("model", False)])  # fmt: skip
def test_each_row_is_the_single_environment(world: str, switch: bool) -> None:
    """Row i, seeded as SyncVectorEnv seeds environment i and given the same actions,
    gives the single environment's episodes (through several autoresets)."""
    n, steps = 6, 800
    vec = CarFollowingVecEnv(n, CONFIG, lead="mixed", world=world, switch=switch)
    ref = SyncVectorEnv(
        [lambda: CarFollowingEnv(CONFIG, lead="mixed", world=world, switch=switch)] * n
    )
    obs_a, info_a = vec.reset(seed=7)
    obs_b, info_b = ref.reset(seed=7)
    np.testing.assert_allclose(obs_a, obs_b, rtol=OBS_RTOL, atol=OBS_ATOL)
    assert list(info_a["scenario"]) == list(info_b["scenario"])
    rng = np.random.default_rng(1)
    ends = 0
    for step in range(steps):
        actions = _actions(rng, n)
        a, b = vec.step(actions), ref.step(actions)
        _assert_rows_agree(a, b, step)
        ends += int(a[2].sum() + a[3].sum())
    assert ends >= 3  # autoresets inside the compared run


def test_same_seed_same_run_other_seed_other() -> None:
    def run(seed: Any) -> list[np.ndarray]:
        env = CarFollowingVecEnv(4, CONFIG, world="random", switch=True)
        out = [env.reset(seed=seed)[0]]
        rng = np.random.default_rng(3)
        for _ in range(120):
            obs, rewards, terminated, truncated, _ = env.step(_actions(rng, 4))
            out += [obs, rewards, terminated, truncated]
        return out

    a, b, c = run(11), run(11), run(12)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])
    d = run([11, 12, 13, 14])  # a list seeds row by row: the int seed s is s, s+1, ...
    for x, y in zip(a, d, strict=True):
        np.testing.assert_array_equal(x, y)


def test_autoreset_next_step() -> None:
    """A row whose episode ended resets on the next step: its action is ignored, reward 0,
    neither terminated nor truncated, a fresh episode's observation and reset info."""
    env = CarFollowingVecEnv(3, CONFIG, lead="paper")
    ccrs = next(s for s in leads.ccr_scenarios() if s.name == "CCRs 50 km/h")
    env.reset(seed=0, options={"scenarios": [_short(0.5), ccrs, _short(30.0)]})
    full = np.full((3, 1), CONFIG.mpc.max_accel, np.float32)
    for _ in range(4):
        _, _, terminated, truncated, _ = env.step(full)
        assert not (terminated.any() or truncated.any())
    obs, rewards, terminated, truncated, info = env.step(full)  # period 5: row 0's end
    assert truncated.tolist() == [True, False, False] and not terminated.any()
    assert info["_metrics"].tolist() == [True, False, False]
    assert info["metrics"]["duration"][0] == pytest.approx(0.5)
    np.testing.assert_allclose(obs[0, 4], 0.0)  # the final observation: the true state
    actions = full.copy()
    actions[0] = np.nan  # ignored: row 0 resets
    obs, rewards, terminated, truncated, info = env.step(actions)
    assert rewards[0] == 0.0 and not terminated[0] and not truncated[0]
    assert info["_scenario"].tolist() == [True, False, False]
    assert info["_mode"].tolist() == [False, True, True]
    assert env.scenarios[0] is not None and env.scenarios[0].duration != 0.5  # a new draw
    assert env.observation_space.contains(obs)
    # Row 1 drives at full throttle into the stopped car: a collision, penalised.
    total = 0.0
    for _ in range(200):
        obs, rewards, terminated, truncated, info = env.step(full)
        total += rewards[1]
        if terminated[1]:
            break
    assert terminated[1] and not truncated[1]
    assert total < -9.0 and info["metrics"]["collided"][1]
    _, rewards, terminated, _, info = env.step(full)
    assert rewards[1] == 0.0 and not terminated[1] and info["_scenario"][1]


def test_behind_the_switch_no_collision_and_overrides_reported() -> None:
    env = CarFollowingVecEnv(2, CONFIG, switch=True)
    ccrs = next(s for s in leads.ccr_scenarios() if s.name == "CCRs 50 km/h")
    env.reset(seed=0, options={"scenarios": [ccrs, ccrs]})
    overridden = 0
    for _ in range(round(ccrs.duration / CONFIG.control.period)):
        _, _, terminated, truncated, info = env.step(np.full((2, 1), CONFIG.mpc.max_accel))
        assert not terminated.any()
        overridden += int(info["overridden"].sum())
    assert truncated.all() and overridden > 0
    assert not info["metrics"]["collided"].any()


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="num_envs"):
        CarFollowingVecEnv(0, CONFIG)
    with pytest.raises(ValueError, match="lead must be one of"):
        CarFollowingVecEnv(2, CONFIG, lead="nope")
    env = CarFollowingVecEnv(2, CONFIG)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros((2, 1), np.float32))
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"switch": True})
    with pytest.raises(ValueError, match="one entry per row"):
        env.reset(seed=0, options={"scenarios": [_short(5.0)]})
    with pytest.raises(ValueError, match="2 rows"):
        env.reset(seed=[1, 2, 3])
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([[0.0], [math.nan]], np.float32))
