"""safeacc train: the numpy fitter, a tiny seeded DAgger run, its reproducibility, the CLI;
and (slow) the default run against the shipped weights' study."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from safeacc.cli.main import main
from safeacc.control import learned
from safeacc.control.learned import Policy
from safeacc.core.config import Config
from safeacc.falsify.families import load_cycles
from safeacc.learn import leads, study
from safeacc.learn.train import OBS_HIGH, OBS_LOW, Fitter, TrainSettings, episode, train

CONFIG = Config()
TINY = TrainSettings(seed=5, rounds=1, episodes=3, epochs=2, polish_epochs=1, hidden=8,
                     workers=1)  # fmt: skip


def test_the_fitter_learns_a_smooth_function() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(OBS_LOW, OBS_HIGH, size=(4000, 5))
    y = np.tanh(x[:, 0] / 50.0 - x[:, 1] / 20.0) * 2.0
    mean, scale = x.mean(axis=0), x.std(axis=0)
    f = Fitter(dataclasses.replace(TINY, hidden=16, batch=128), mean, scale)
    first = f.fit(x, y, 1, 5e-3)
    last = f.fit(x, y, 30, 5e-3)
    assert last < 0.1 * first
    p = f.policy(CONFIG, {})
    pred = p.act_batch(x[:50])
    assert np.abs(pred - np.clip(y[:50], CONFIG.mpc.min_accel, CONFIG.mpc.max_accel)).max() < 0.3


def test_an_episode_is_labelled_by_the_mpc_and_repeats() -> None:
    x1, y1, _ = episode(CONFIG, 0, 3, (), None)
    x2, y2, _ = episode(CONFIG, 0, 3, (), None)
    assert x1.shape[1] == 5 and x1.shape[0] == y1.shape[0] > 10
    np.testing.assert_array_equal(x1, x2)
    np.testing.assert_array_equal(y1, y2)
    assert (y1 >= CONFIG.mpc.min_accel - 1e-6).all() and (y1 <= CONFIG.mpc.max_accel + 1e-6).all()


def _same(a: Policy, b: Policy) -> bool:
    return all(
        np.array_equal(wa, wb) and np.array_equal(ba, bb)
        for (wa, ba), (wb, bb) in zip(a.layers, b.layers, strict=True)
    )


def test_a_tiny_training_is_reproducible_whatever_the_workers() -> None:
    a = train(CONFIG, (), TINY, log=lambda _: None)
    b = train(CONFIG, (), dataclasses.replace(TINY, workers=2), log=lambda _: None)
    c = train(CONFIG, (), dataclasses.replace(TINY, seed=6), log=lambda _: None)
    assert _same(a, b)
    assert not _same(a, c)
    assert [h["round"] for h in a.meta["history"]] == [0, 1]
    assert a.meta["history"][1]["driver"] == "policy"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"rounds": -1}, "rounds"), ({"episodes": 0}, "episodes"), ({"learning_rate": 0.0}, "rate")],
)
def test_bad_settings_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        TrainSettings(**kwargs)


def test_cli_train_writes_loadable_weights(tmp_path: Path) -> None:
    out = tmp_path / "w.npz"
    argv = ["train", "--out", str(out), "--rounds", "0", "--episodes", "2", "--epochs", "1",
            "--polish-epochs", "0", "--hidden", "4", "--workers", "1", "--seed", "1"]  # fmt: skip
    assert main(argv) == 0
    p = Policy.load(out)
    assert p.meta["settings"]["seed"] == 1 and p.layers[0][0].shape == (4, 5)


def test_cli_train_refuses_bad_input_writing_nothing(tmp_path: Path, capsys) -> None:
    assert main(["train", "--out", str(tmp_path / "w.txt")]) == 2
    assert "--out must be a .npz" in capsys.readouterr().err
    assert main(["train", "--out", str(tmp_path / "w.npz"), "--episodes", "0"]) == 2
    assert "episodes must be positive" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_safeacc_train_reproduces_the_shipped_weights_study(drive_cycles: Path) -> None:
    """The default ``safeacc train`` (seed 0) against the shipped weights: the held-out
    study's figures within :data:`safeacc.learn.study.TOLERANCE` (identical on the
    machine that trained them)."""
    cycles = load_cycles(drive_cycles)
    fresh = train(CONFIG, cycles, TrainSettings(), log=print)
    shipped = learned.shipped_policy()
    assert fresh.meta["held_out_cycles"] == shipped.meta["held_out_cycles"]
    n = 60
    a = study.run(CONFIG, cycles, shipped, n)["summary"]
    b = study.run(CONFIG, cycles, fresh, n)["summary"]
    assert study.compare(a, b) == []
    assert sum(cell["learned-hybrid"]["collisions_inside_invariant"] for cell in b.values()) == 0


def test_training_never_sees_a_held_out_cycle(drive_cycles: Path) -> None:
    cycles = load_cycles(drive_cycles)
    train_cycles, held = leads.split_cycles(cycles)
    assert held and train_cycles
    assert not {c.name for c in held} & {c.name for c in train_cycles}
    p = learned.shipped_policy()
    assert set(p.meta["held_out_cycles"]) == {c.name for c in held}
    assert not set(p.meta["train_cycles"]) & set(p.meta["held_out_cycles"])
