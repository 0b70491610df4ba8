"""``safeacc train``: behaviour cloning of the MPC Controller with DAgger, seeded.

Why imitation and not reinforcement learning: the MPC is an expert that can label any
state (its program has one optimum, so its first input is a function of the
observation), the label is exactly what the Hybrid expects of its advanced controller,
and a regression is deterministic and converges in minutes on 2 cores.  PPO or SAC on the
paper's reward would have to discover the MPC's trade-off from a sparse collision
penalty, with results that vary from seed to seed; here the same seed gives the same
weights (below).  The network is small enough that its fit is written in numpy
(:class:`Fitter`, Adam on the mean squared error), so training needs no torch and the
base install can run ``safeacc train``.

The procedure (Ross, Gordon and Bagnell 2011, DAgger):

1. round 0: the MPC drives ``episodes`` training episodes (:mod:`safeacc.learn.leads`:
   the ``mixed`` lead sources, a world drawn from model / inside / random per episode,
   the training drive cycles only); every observation is labelled with the MPC's
   first input u0;
2. a network (5 -> ``hidden`` -> ``hidden`` -> 1, tanh) is fitted to all labels so far
   by Adam on the mean squared error [m^2/s^4] (:class:`Fitter`);
3. rounds 1..``rounds``: the *network* drives ``episodes`` new episodes (so the data
   cover the states its own mistakes lead to) and the MPC labels every observation;
   the network is fitted again on everything; after the last round,
   ``polish_epochs`` more passes at a tenth of the learning rate;
4. the weights are written as ``.npz`` for :class:`safeacc.control.learned.Policy`.

Determinism: each episode's scenario and world come from
``default_rng([TRAIN_STREAM, seed, round * 1_000_000 + episode])``, whatever the number
of workers, and the fitter's initial weights and minibatch order from
``default_rng([TRAIN_STREAM, seed, FIT_STREAM])``.  On one machine two runs give
identical weights; on another, the BLAS behind numpy's matrix products may round
differently and the difference grows through training, hence the study's tolerance
(:mod:`safeacc.learn.study`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
import multiprocessing
import os
import resource
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from safeacc.control.controllers import MPCController
from safeacc.control.learned import OBS_FIELDS, LearnedController, Policy
from safeacc.core.config import Config, validate
from safeacc.falsify.families import Context, Cycle
from safeacc.learn import leads
from safeacc.sim.executors import one_blas_thread
from safeacc.sim.simulation import ClosedLoop

OBS_LOW = np.array([0.0, 0.0, -15.0, 0.0, -15.0])
OBS_HIGH = np.array([200.0, 45.0, 6.0, 45.0, 15.0])
"""The network's input range (:data:`safeacc.control.learned.OBS_FIELDS`, SI units):
beyond it the MPC's answer no longer changes much (a gap beyond 200 m, accelerations
beyond the vehicle's), so the inputs are clipped there."""
ROUND_STRIDE = 1_000_000
"""Episode numbers of round r start at r * ROUND_STRIDE."""
FIT_STREAM = 7
"""Last word of the fitter's generator seed (initial weights, minibatch order)."""


# Shaped like other dataclasses of defaults (baselines' CTHParams, the counters of the
# monitor and of sim.batch.qp.QPStats) only: its own settings, nothing to share.
@dataclass(frozen=True)
class TrainSettings:
    """What ``safeacc train`` does (the defaults are the shipped weights')."""

    seed: int = 0
    rounds: int = 4
    """DAgger rounds after the MPC's own."""
    episodes: int = 300
    """Episodes per round."""
    epochs: int = 8
    """Passes over all the data after each round."""
    polish_epochs: int = 10
    """Passes after the last round at a tenth of the learning rate."""
    hidden: int = 64
    batch: int = 256
    learning_rate: float = 5e-3
    workers: int = 2

    def __post_init__(self) -> None:
        for name in ("rounds", "polish_epochs", "epochs", "workers"):
            if getattr(self, name) < (0 if name in ("rounds", "polish_epochs") else 1):
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("episodes", "hidden", "batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not self.learning_rate > 0.0:
            raise ValueError(f"learning_rate must be positive, got {self.learning_rate}")


def episode(
    config: Config, seed: int, number: int, cycles: tuple[Cycle, ...], policy: Policy | None
) -> tuple[np.ndarray, np.ndarray, bool]:
    """One training episode: (observations (n x 5), MPC labels (n,), collided).

    ``policy`` None: the MPC drives; else the policy drives and a second MPC labels."""
    rng = leads.episode_rng(seed, number)
    scenario = leads.draw_lead("mixed", rng, Context(config, cycles))
    world = leads.draw_world(leads.WORLDS[int(rng.integers(len(leads.WORLDS)))], rng, config)
    expert = MPCController(config)
    driver = expert if policy is None else LearnedController(config, policy)
    loop = ClosedLoop(scenario, config, world)
    obs_rows: list[tuple[float, ...]] = []
    labels: list[float] = []
    while (obs := loop.sense()) is not None:
        cmd = driver.step(obs)
        if policy is None:
            label = cmd.accel_request if cmd.solver_ok else None
        else:
            res = expert.solve(obs)
            label = res.u0 if res.ok else None
        if label is not None:
            obs_rows.append((obs.gap, obs.ego_speed, obs.ego_accel, obs.lead_speed,
                             obs.lead_accel))  # fmt: skip
            labels.append(label)
        loop.act(cmd)
    x = np.asarray(obs_rows, dtype=float).reshape(-1, len(OBS_FIELDS))
    return x, np.asarray(labels, dtype=float), loop.collided


def _episodes(
    args: tuple[Config, int, Sequence[int], tuple[Cycle, ...], Policy | None],
) -> tuple[np.ndarray, np.ndarray, int]:
    config, seed, numbers, cycles, policy = args
    xs, ys, hits = [], [], 0
    for n in numbers:
        x, y, hit = episode(config, seed, n, cycles, policy)
        xs.append(x)
        ys.append(y)
        hits += hit
    return np.concatenate(xs), np.concatenate(ys), hits


def collect(
    config: Config,
    settings: TrainSettings,
    round_: int,
    cycles: tuple[Cycle, ...],
    policy: Policy | None,
    pool: Executor,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Round ``round_``'s episodes, in order: (observations, labels, collisions)."""
    numbers = [round_ * ROUND_STRIDE + e for e in range(settings.episodes)]
    chunk = max(1, -(-len(numbers) // (4 * settings.workers)))
    jobs = [
        (config, settings.seed, numbers[i : i + chunk], cycles, policy)
        for i in range(0, len(numbers), chunk)
    ]
    parts = list(pool.map(_episodes, jobs))
    x = np.concatenate([p[0] for p in parts])
    y = np.concatenate([p[1] for p in parts])
    return x, y, sum(p[2] for p in parts)


class Fitter:
    """The network (5 -> ``hidden`` -> ``hidden`` -> 1, tanh) and its Adam optimiser
    (Kingma and Ba 2015, their default betas), in numpy, kept across rounds.

    Float64 throughout; the initial weights (Glorot uniform) and the minibatch order
    come from ``default_rng([TRAIN_STREAM, seed, FIT_STREAM])``, so the same seed and
    data give the same weights.
    """

    BETA1, BETA2, EPS = 0.9, 0.999, 1e-8

    def __init__(self, settings: TrainSettings, mean: np.ndarray, scale: np.ndarray) -> None:
        self.settings = settings
        self.mean, self.scale = mean, scale
        self.rng = np.random.default_rng([leads.TRAIN_STREAM, settings.seed, FIT_STREAM])
        sizes = (len(OBS_FIELDS), settings.hidden, settings.hidden, 1)
        self.params: list[np.ndarray] = []
        for n_in, n_out in itertools.pairwise(sizes):
            limit = math.sqrt(6.0 / (n_in + n_out))
            self.params.append(self.rng.uniform(-limit, limit, size=(n_out, n_in)))
            self.params.append(np.zeros(n_out))
        self._m = [np.zeros_like(p) for p in self.params]
        self._v = [np.zeros_like(p) for p in self.params]
        self._t = 0
        self.lr = settings.learning_rate

    def _step(self, x: np.ndarray, y: np.ndarray) -> float:
        """One Adam step on the minibatch (x normalised, y [m/s^2]); its mean loss."""
        w0, b0, w1, b1, w2, b2 = self.params
        h0 = np.tanh(x @ w0.T + b0)
        h1 = np.tanh(h0 @ w1.T + b1)
        err = (h1 @ w2.T + b2)[:, 0] - y
        n = y.shape[0]
        g_out = (2.0 / n) * err[:, None]
        g_w2, g_b2 = g_out.T @ h1, g_out.sum(axis=0)
        g_h1 = (g_out @ w2) * (1.0 - h1 * h1)
        g_w1, g_b1 = g_h1.T @ h0, g_h1.sum(axis=0)
        g_h0 = (g_h1 @ w1) * (1.0 - h0 * h0)
        g_w0, g_b0 = g_h0.T @ x, g_h0.sum(axis=0)
        self._t += 1
        lr = self.lr
        c1, c2 = 1.0 - self.BETA1**self._t, 1.0 - self.BETA2**self._t
        grads = (g_w0, g_b0, g_w1, g_b1, g_w2, g_b2)
        for p, g, m, v in zip(self.params, grads, self._m, self._v, strict=True):
            m *= self.BETA1
            m += (1.0 - self.BETA1) * g
            v *= self.BETA2
            v += (1.0 - self.BETA2) * g * g
            p -= lr * (m / c1) / (np.sqrt(v / c2) + self.EPS)
        return float(err @ err) / n

    def fit(self, x: np.ndarray, y: np.ndarray, epochs: int, learning_rate: float) -> float:
        """Fit on (x, y) for ``epochs`` passes; the last pass's mean loss [m^2/s^4]."""
        xn = (np.clip(x, OBS_LOW, OBS_HIGH) - self.mean) / self.scale
        n, b = xn.shape[0], self.settings.batch
        self.lr = learning_rate
        last = math.nan
        for _ in range(epochs):
            order = self.rng.permutation(n)
            total = 0.0
            for i in range(0, n, b):
                idx = order[i : i + b]
                total += self._step(xn[idx], y[idx]) * idx.size
            last = total / n
        return last

    def policy(self, config: Config, meta: dict[str, Any]) -> Policy:
        """The current weights as a :class:`Policy` (copies)."""
        p = [a.copy() for a in self.params]
        layers = [(p[0], p[1]), (p[2], p[3]), (p[4], p[5])]
        return Policy(layers, self.mean, self.scale, OBS_LOW, OBS_HIGH,
                      config.mpc.min_accel, config.mpc.max_accel, meta)  # fmt: skip


@contextlib.contextmanager
def single_threaded_pool(workers: int) -> Iterator[ProcessPoolExecutor]:
    """``workers`` fresh processes (``spawn``) whose BLAS runs on one thread.

    On a shared machine a multi-threaded BLAS is slower for these small products (a
    256 x 64 minibatch): measured 35 s against 1.3 s of wall time for one pass over
    97 000 samples with the 2 cores busy with other jobs; one thread also fixes the
    rounding.  The fit runs in the pool too, since this process's numpy may already be
    multi-threaded."""
    with (
        one_blas_thread(),
        ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool,
    ):
        pool.submit(int).result()  # start a worker now, with the variables set
        yield pool


def _fit(
    job: tuple[Fitter, np.ndarray, np.ndarray, int, float],
) -> tuple[Fitter, float]:
    fitter, x, y, epochs, learning_rate = job
    loss = fitter.fit(x, y, epochs, learning_rate)
    return fitter, loss


def train(
    config: Config | None,
    cycles: Sequence[Cycle],
    settings: TrainSettings | None = None,
    log: Any = print,
) -> Policy:
    """Train the policy (module docstring); ``cycles``: all drive cycles (the held-out
    ones are removed here)."""
    config = validate(config or Config())
    settings = settings or TrainSettings()
    train_cycles, held = leads.split_cycles(cycles)
    log(f"drive cycles: {len(train_cycles)} for training, {len(held)} held out")
    start, cpu0 = time.perf_counter(), _cpu_seconds()
    history: list[dict[str, Any]] = []
    with single_threaded_pool(settings.workers) as pool:
        x, y, hits = collect(config, settings, 0, train_cycles, None, pool)
        mean = np.clip(x, OBS_LOW, OBS_HIGH).mean(axis=0)
        scale = np.clip(x, OBS_LOW, OBS_HIGH).std(axis=0) + 1e-6
        fitter = Fitter(settings, mean, scale)
        xs, ys = [x], [y]
        policy: Policy | None = None
        for r in range(settings.rounds + 1):
            if r > 0:
                x, y, hits = collect(config, settings, r, train_cycles, policy, pool)
                xs.append(x)
                ys.append(y)
            x_all, y_all = np.concatenate(xs), np.concatenate(ys)
            job = (fitter, x_all, y_all, settings.epochs, settings.learning_rate)
            fitter, loss = pool.submit(_fit, job).result()
            if r == settings.rounds and settings.polish_epochs:
                job = (fitter, x_all, y_all, settings.polish_epochs, settings.learning_rate / 10)
                fitter, loss = pool.submit(_fit, job).result()
            policy = fitter.policy(config, {})
            entry = {
                "round": r,
                "driver": "mpc" if r == 0 else "policy",
                "samples": int(x.shape[0]),
                "collisions": int(hits),
                "total_samples": int(sum(a.shape[0] for a in xs)),
                "loss": loss,
                "wall_s": time.perf_counter() - start,
            }
            history.append(entry)
            log(
                f"round {r} ({entry['driver']} drove {settings.episodes} episodes, "
                f"{hits} collided): {entry['samples']} new samples, "
                f"{entry['total_samples']} in all, loss {loss:.4g} m^2/s^4, "
                f"{entry['wall_s']:.0f} s"
            )
    meta = {
        "method": "behaviour cloning of the MPC with DAgger",
        "settings": dataclasses.asdict(settings),
        "history": history,
        "train_cycles": [c.name for c in train_cycles],
        "held_out_cycles": [c.name for c in held],
        "wall_s": time.perf_counter() - start,
        "cpu_s": _cpu_seconds() - cpu0,
        "load_average": list(os.getloadavg()),
    }
    assert policy is not None
    policy.meta.update(meta)
    return policy


def _cpu_seconds() -> float:
    """CPU time [s] of this process and its finished children (the workers)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
