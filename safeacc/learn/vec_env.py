"""``safeacc/CarFollowing-v0`` vectorised on the batched simulator: :class:`CarFollowingVecEnv`.

``num_envs`` rows, each its own episode of the car-following task of
:mod:`safeacc.learn.env`, advance together on the batched simulator's loop
(:class:`safeacc.sim.batch.simulation.BatchLoop`, the one :func:`simulate_batch` runs): the
lagged plant with standstill, the grade and the tyres (:mod:`safeacc.sim.batch.plant`),
the world's latency, sensor error, lag and road (:mod:`safeacc.sim.batch.world`, every
World the single environment's ``world`` option draws), the exact collision check, and
with ``switch=True`` the proved Switch: :func:`safeacc.core.hybrid.decide`, the function
the proofs verify, on :class:`safeacc.core.numpy_ops.NumpyOps`, with the agent's action as
the advanced controller's proposal (obligation 5c: for any proposal; the paper's future
work, sections 3.1 and 4).

Everything a row gives is what :class:`safeacc.learn.env.CarFollowingEnv` gives for the
same episode and the same actions, with the same semantics (that module's docstring):

* **Spaces**: :attr:`single_observation_space` and :attr:`single_action_space` are the
  single environment's (``Box`` of 5 and of 1, float32); :attr:`observation_space` and
  :attr:`action_space` are their batches (``num_envs`` x 5, ``num_envs`` x 1).
* **Observation, reward, termination** (a collision), **truncation** (the scenario's
  end), the final observation (the true final state): the single environment's, per row
  (:func:`safeacc.learn.env.period_reward`, the same function).
* **Info**: gymnasium's vector form (each key an array over the rows, with a mask
  ``_key``): the single environment's keys (``mode``, ``emergency``, ``overridden``,
  ``capped``, ``accel_request``, ``proposal`` on a step; ``scenario``, ``switch`` on a
  reset; ``metrics`` on a row's last step, with the keys of ``Trace.metrics()`` from the
  batched simulator's exact running sums, :meth:`BatchResult.metrics`).
* **Autoreset**: gymnasium's ``NEXT_STEP`` mode (``metadata["autoreset_mode"]``), as
  ``SyncVectorEnv``: the step after a row's episode ended resets that row (its action is
  ignored; reward 0, not terminated nor truncated, the reset's observation and info).
* **Seeding**: each row has its own generator, as each environment of a
  ``SyncVectorEnv``: ``reset(seed=s)`` seeds row i with ``s + i`` (or ``seed`` a list,
  one per row); every episode's scenario and world of row i are drawn from row i's
  generator (:func:`safeacc.learn.leads.draw_lead`, :func:`~safeacc.learn.leads.draw_world`)
  in the single environment's order.  So ``reset(seed=s)`` gives, row by row, the
  episodes of ``SyncVectorEnv`` over ``CarFollowingEnv`` reset with ``seed=s``
  (``tests/learn/test_vec_env.py`` checks it), and the same seed the same run.
* **Options** (constructor, as the single environment's: ``lead``, ``world``,
  ``switch``, ``cycles``, the weights; ``reset(options=...)`` for the episodes that reset
  starts, as ``SyncVectorEnv`` passes its options to every environment's reset):
  ``lead``, ``world``, and ``scenarios`` / ``worlds`` (one Scenario / World per row).
  ``switch`` is fixed per vector environment (one controller steps every row).

Agreement with the single environment: not bit for bit.  The arithmetic of a period is
the batched simulator's, which agrees with the one-by-one simulator to rounding
(:mod:`safeacc.sim.batch.simulation`'s docstring: ``exp``/``expm1``/``log`` of numpy and of
:mod:`math` may differ in the last bit, the stop instant is a bisection to 2^-60 of a
period where the scalar plant uses ``brentq`` to 1e-12 s, the lead is sampled by numpy);
under the same actions a row's observations and rewards match the single environment's
to ~1e-9 relative, its terminations exactly, except where the Switch's choice is a tie
decided by rounding (tested on random worlds with and without the Switch,
``tests/learn/test_vec_env.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from safeacc.control.interface import Observation
from safeacc.core.config import Config
from safeacc.core.switch import MODE_NAMES, MPC, VMAX
from safeacc.core.uncertainty import Measured
from safeacc.falsify.families import Cycle
from safeacc.learn import leads
from safeacc.learn.env import CarFollowingEnv, period_reward
from safeacc.sim.batch.controllers import BatchController
from safeacc.sim.batch.simulation import BatchLoop
from safeacc.sim.scenarios import Scenario
from safeacc.sim.world import World

_MODES = np.array(MODE_NAMES, dtype=object)
RESET_OPTIONS = ("lead", "world", "scenarios", "worlds")
"""The keys ``reset(options=...)`` accepts."""


class HeldActions:
    """The agent's actions as the batched advanced controller's policy (``act_batch``):
    :class:`safeacc.sim.batch.controllers.BatchController` asks it each period for the rows
    that step, in their order."""

    def __init__(self) -> None:
        self.value = np.zeros(0)

    def act(self, obs: Observation) -> float:
        """Not used (the rows step together); :class:`safeacc.control.learned.Actor`'s."""
        raise TypeError("HeldActions acts on batches only (act_batch)")

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """The held requests [m/s^2], one per row of ``obs``."""
        if self.value.shape != (len(obs),):
            raise RuntimeError(f"{self.value.size} held actions for {len(obs)} rows")
        return self.value


class CarFollowingVecEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """``num_envs`` car-following episodes on the batched simulator (module docstring);
    the other arguments are :class:`safeacc.learn.env.CarFollowingEnv`'s."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}  # noqa: RUF012

    # CarFollowingEnv's parameters after num_envs, passed on to it: spelled out so that the
    # signature shows their types and defaults (make_vec passes them by name).
    def __init__(
        self,
        num_envs: int = 1,
        config: Config | None = None,
        lead: str = "mixed",
        world: str = "model",
        switch: bool = False,
        cycles: Sequence[Cycle] | str | Path | None = None,
        w_performance: float = 1.0,
        w_occupancy: float = 1.0,
        w_comfort: float = 1.0,
        collision_penalty: float = 10.0,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        # The single environment checks the options and holds the task's settings.
        self.single = CarFollowingEnv(
            config, lead, world, switch, cycles, w_performance, w_occupancy, w_comfort,
            collision_penalty,
        )  # fmt: skip
        self.config = self.single.config
        self.lead, self.world, self.switch = lead, world, bool(switch)
        self.num_envs = num_envs
        self.single_observation_space = self.single.observation_space
        self.single_action_space = self.single.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._rngs: list[np.random.Generator] = [seeding.np_random()[0] for _ in range(num_envs)]
        self._held = HeldActions()
        self._loop: BatchLoop | None = None
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self.scenarios: list[Scenario | None] = [None] * num_envs
        """Each row's current episode's scenario."""
        self.episode_worlds: list[World | None] = [None] * num_envs
        """Each row's current episode's world."""
        self._lead_distance = np.zeros(num_envs)
        """[m]: each row's lead's distance over its scenario (the performance term's D_a)."""
        self._duration = np.ones(num_envs)
        """[s]: each row's scenario's duration."""
        self._m = Measured(*(np.zeros(0) for _ in range(4)))
        """What the live rows observed in their current period (the Switch decides on it)."""
        self._lead = self._lead_accel = np.zeros(0)
        """The live rows' leads at their period (live x 3), and the lead's acceleration."""

    # ------------------------------------------------------------------ episodes

    def _draw(
        self, rows: Sequence[int], opts: dict[str, Any]
    ) -> tuple[list[Scenario], list[World]]:
        """The next episode of each of ``rows`` (the single environment's reset)."""
        lead, world = opts.get("lead", self.lead), opts.get("world", self.world)
        self.single._check_lead(lead)
        self.single._check_world(world)
        given_s, given_w = opts.get("scenarios"), opts.get("worlds")
        out_s, out_w = [], []
        for i in rows:
            rng = self._rngs[i]
            scenario = (given_s[i] if given_s is not None else None) or leads.draw_lead(
                lead, rng, self.single._ctx
            )
            the_world = (given_w[i] if given_w is not None else None) or leads.draw_world(
                world, rng, self.config
            )
            self.scenarios[i], self.episode_worlds[i] = scenario, the_world
            self._lead_distance[i] = scenario.lead(scenario.duration)[0]
            self._duration[i] = scenario.duration
            out_s.append(scenario)
            out_w.append(the_world)
        return out_s, out_w

    def _reset_info(self, rows: np.ndarray, infos: dict[str, Any]) -> dict[str, Any]:
        for i in rows.tolist():
            scenario = self.scenarios[i]
            assert scenario is not None
            infos = self._add_info(infos, {"scenario": scenario.name, "switch": self.switch}, i)
        return infos

    def _started(self, loop: BatchLoop, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sample the new runs in the live ``rows`` at period 0; (gap, lead) of every row."""
        gap, lead = loop.observe(rows)
        if loop.ended[rows].any():
            i = int(loop.live[rows[loop.ended[rows]][0]])
            name = self.scenarios[i].name  # type: ignore[union-attr]
            raise ValueError(f"scenario {name!r} has no control period to act in")
        return gap, lead

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode in every row (module docstring: seeding, options)."""
        n = self.num_envs
        if seed is not None:
            seeds = [seed + i for i in range(n)] if isinstance(seed, int) else list(seed)
            if len(seeds) != n:
                raise ValueError(f"{len(seeds)} seeds for {n} rows")
            super().reset(seed=seeds[0])
            for i, s in enumerate(seeds):
                if s is not None:
                    self._rngs[i] = seeding.np_random(int(s))[0]
        opts = dict(options or {})
        unknown = set(opts) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        for key in ("scenarios", "worlds"):
            if key in opts and len(opts[key]) != n:
                raise ValueError(f"options[{key!r}] must have one entry per row ({n})")
        scenarios, worlds = self._draw(range(n), opts)
        ctrl = BatchController(
            "learned-hybrid" if self.switch else "learned", self.config, n, policy=self._held
        )
        loop = BatchLoop(ctrl, scenarios, self.config, worlds, False, np.full(n, math.inf))
        self._loop = loop
        self._autoreset[:] = False
        gap, lead = self._started(loop, np.arange(n))
        self._m = loop.measure(gap, lead)
        self._lead, self._lead_accel = lead, lead[:, 2]
        return self._observations(self._m, self._lead_accel), self._reset_info(np.arange(n), {})

    @staticmethod
    def _observations(m: Measured, lead_accel: np.ndarray) -> np.ndarray:
        columns = [m.gap, m.ego_speed, m.ego_accel, m.lead_speed, lead_accel]
        return np.stack(columns, axis=1).astype(np.float32)

    # ------------------------------------------------------------------ one period

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One period of every row (the rows whose episode ended last step reset instead)."""
        loop = self._loop
        if loop is None:
            raise RuntimeError("CarFollowingVecEnv.step before reset")
        n = self.num_envs
        u = np.asarray(actions, dtype=float).reshape(n, -1)[:, 0]
        live = loop.live  # the rows that step (sorted): every row not reset now
        if not np.isfinite(u[live]).all():
            raise ValueError(f"actions must be finite, got {actions!r}")
        m_cfg = self.config.mpc
        self._held.value = np.clip(u[live], m_cfg.min_accel, m_cfg.max_accel)
        obs = np.zeros((n, 5), dtype=np.float32)
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        infos: dict[str, Any] = {}
        if live.size:
            cmd = loop.command(self._m, self._lead_accel)
            loop.advance(cmd, self._lead)
            moving = ~loop.ended  # not collided inside the period
            loop.k[moving] += 1
            gap, lead = loop.observe(np.flatnonzero(moving))
            acc = loop.acc  # the rows' last samples: the period's end, or the contact
            ended = loop.ended.copy()
            collided = loop.out_collided[live] & ended
            rewards[live] = period_reward(
                self.single.weights, self.config, self._lead_distance[live],
                self._duration[live], acc.prev_gap, acc.prev_speed, acc.prev_accel, collided,
            )  # fmt: skip
            terminated[live] = collided
            truncated[live] = ended & ~collided
            infos = self._step_info(live, cmd)
            if ended.any():
                rows = np.flatnonzero(ended)
                final = np.stack(
                    [np.maximum(acc.prev_gap[rows], 0.0), acc.prev_speed[rows],
                     acc.prev_accel[rows], acc.prev_lead[rows], np.zeros(rows.size)], axis=1,
                )  # fmt: skip
                obs[live[rows]] = final.astype(np.float32)
                result = loop.result()
                for i in live[rows].tolist():
                    infos = self._add_info(infos, {"metrics": result.metrics(i)}, i)
                loop.drop()
                gap, lead = gap[~ended], lead[~ended]
        reset_rows = np.flatnonzero(self._autoreset)
        if reset_rows.size:
            scenarios, worlds = self._draw(reset_rows.tolist(), {})
            loop.add(reset_rows, scenarios, worlds)
            gap, lead = self._started(loop, np.flatnonzero(np.isin(loop.live, reset_rows)))
            infos = self._reset_info(reset_rows, infos)
        if loop.live.size:
            self._m = loop.measure(gap, lead)
            self._lead, self._lead_accel = lead, lead[:, 2]
            obs[loop.live] = self._observations(self._m, self._lead_accel)
        self._autoreset = terminated | truncated
        return obs, rewards, terminated, truncated, infos

    def _step_info(self, live: np.ndarray, cmd: dict[str, np.ndarray]) -> dict[str, Any]:
        """The single environment's per-step info of the rows ``live``, as vector info."""
        n = self.num_envs
        mask = np.zeros(n, dtype=bool)
        mask[live] = True
        mode = cmd["mode"].astype(np.int64)
        emergency = cmd["emergency"].astype(bool)
        shielded = self.switch
        values = {
            "mode": _MODES[mode],
            "emergency": emergency,
            "overridden": shielded & ((mode != MPC) | emergency),
            "capped": shielded & ((mode == VMAX) | emergency),
            "accel_request": cmd["accel_request"].astype(float),
            "proposal": self._held.value.copy(),
        }
        infos: dict[str, Any] = {}
        for key, value in values.items():
            full = (
                np.full(n, None, dtype=object)
                if value.dtype == object
                else np.zeros(n, dtype=value.dtype)
            )
            full[live] = value
            infos[key], infos[f"_{key}"] = full, mask.copy()
        return infos
