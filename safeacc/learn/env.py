"""``safeacc/CarFollowing-v0``: the car-following task as a gymnasium environment.

One episode is one lead scenario, run on the simulator's own closed loop
(:class:`safeacc.sim.simulation.ClosedLoop`: the lagged plant, the world's latency and
sensor error, the exact collision check), so what the world adds reaches the agent.

* **Observation** (``Box`` of 5, float32): what every controller observes,
  :class:`safeacc.control.interface.Observation`: gap [m], ego speed [m/s], ego
  acceleration [m/s^2], lead speed [m/s] as measured in the episode's world (with its
  sensor error; the latency acts on the requests), and the lead's acceleration [m/s^2].
  After the last period the observation is the true final state.
* **Action** (``Box`` of 1): the acceleration request [m/s^2], clipped to
  [mpc.min_accel, mpc.max_accel].
* **Switch** (``switch=True``): the action is the proposal of the Hybrid Controller's
  advanced controller (:func:`safeacc.control.learned.learned_hybrid`): the Safe
  Controller, v_max and the Switch decide the request actually sent, the proved loop
  (obligation 5c: for any proposal).  ``info["overridden"]`` says whether the Switch
  replaced the proposal (a mode other than the advanced controller's, or the
  emergency rule), ``info["capped"]`` whether it cut it for safety (mode vmax, or the
  emergency rule).
* **Reward** per period, from the paper's metrics (section 2.3,
  :mod:`safeacc.sim.metrics`), each term summing over an episode to (about) its metric:
  ``w_performance * v_e dt / D_a`` (sum: M_p, with D_a the lead's distance over the
  scenario), ``+ w_occupancy * (dt / t_sim) * d_c / max(d, 1 m)`` (sum: d_c M_o, d_c =
  mpc.gap_target, the 1/d integrand bounded at 1 m), ``- w_comfort * (dt / t_sim) *
  a^2 / a_n^2`` (sum: the second moment of the acceleration over a_n^2, a bound on
  the variance whose inverse is M_c; a_n = safe.nominal_accel), and
  ``- collision_penalty`` at a collision, which terminates the episode.  The
  scenario's end truncates it.  ``info["metrics"]`` holds the exact metrics of the
  whole episode (``Trace.metrics()``) on its last step.
* **Options** (constructor, or ``reset(options=...)`` for one episode): ``lead`` (a
  source of :data:`safeacc.learn.leads.LEADS`), ``world`` (:data:`safeacc.learn.leads.WORLDS`),
  ``switch``, and ``scenario`` / ``world_object`` to give the episode's Scenario and
  World themselves.
* **Seeding**: ``reset(seed=s)`` seeds gymnasium's generator; every episode's scenario
  and world are drawn from it, so the same seed gives the same episodes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safeacc.control.interface import Controller, Observation
from safeacc.control.learned import LearnedController, learned_hybrid
from safeacc.core.config import Config, validate
from safeacc.falsify.families import Context, Cycle, load_cycles
from safeacc.learn import leads
from safeacc.sim.scenarios import Scenario
from safeacc.sim.simulation import ClosedLoop
from safeacc.sim.world import World

DEFAULT_CYCLES = Path("../shared/data/drive-cycles")
"""Drive cycles read when ``cycles`` is not given and this folder exists (as ``falsify``)."""
MIN_OCCUPANCY_GAP = 1.0
"""[m]: the occupancy term's 1/d is bounded here."""


class HeldAction:
    """The agent's action as a policy (``act(obs)``): the controllers ask it each period."""

    def __init__(self) -> None:
        self.value = 0.0

    def act(self, obs: Observation) -> float:
        return self.value


def observation_array(obs: Observation) -> np.ndarray:
    """The observation as the environment's float32 vector."""
    return np.array(
        [obs.gap, obs.ego_speed, obs.ego_accel, obs.lead_speed, obs.lead_accel], dtype=np.float32
    )


def period_reward(
    weights: tuple[float, float, float, float],
    config: Config,
    lead_distance: float | np.ndarray,
    duration: float | np.ndarray,
    gap: float | np.ndarray,
    speed: float | np.ndarray,
    accel: float | np.ndarray,
    collided: bool | np.ndarray,
) -> np.ndarray:
    """The reward of one period (module docstring) ending in the state ``gap`` [m],
    ``speed`` [m/s], ``accel`` [m/s^2], of an episode of ``duration`` [s] whose lead
    drives ``lead_distance`` [m]; ``weights`` (w_performance, w_occupancy, w_comfort,
    collision_penalty).  Numbers or arrays (one element per episode: the vector
    environment's rows), the same arithmetic."""
    w_p, w_o, w_c, penalty = weights
    dt = config.control.period
    moving = np.asarray(lead_distance) > 0.0
    reward = np.where(moving, w_p * speed * dt / np.where(moving, lead_distance, 1.0), 0.0)
    reward = reward + w_o * (dt / duration) * config.mpc.gap_target / np.maximum(
        gap, MIN_OCCUPANCY_GAP
    )
    reward = reward - w_c * (dt / duration) * accel * accel / config.safe.nominal_accel**2
    return np.where(collided, reward - penalty, reward)


class CarFollowingEnv(gym.Env[np.ndarray, np.ndarray]):
    """The car-following task (module docstring)."""

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's class attribute)

    def __init__(
        self,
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
        self.config = validate(config or Config())
        self._check_lead(lead)
        self._check_world(world)
        self.lead, self.world, self.switch = lead, world, bool(switch)
        if cycles is None:
            cycles = DEFAULT_CYCLES if DEFAULT_CYCLES.is_dir() else ()
        all_cycles = load_cycles(cycles) if isinstance(cycles, str | Path) else tuple(cycles)
        self.train_cycles, _ = leads.split_cycles(all_cycles)
        """Only the training cycles are ever driven here (:mod:`safeacc.learn.leads`)."""
        self._ctx = Context(self.config, self.train_cycles)
        named = {"w_performance": w_performance, "w_occupancy": w_occupancy,
                 "w_comfort": w_comfort, "collision_penalty": collision_penalty}  # fmt: skip
        for name, w in named.items():
            if not (math.isfinite(w) and w >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {w!r}")
        self.weights = (w_performance, w_occupancy, w_comfort, collision_penalty)
        m = self.config.mpc
        self.action_space = spaces.Box(
            np.float32(m.min_accel), np.float32(m.max_accel), shape=(1,), dtype=np.float32
        )
        inf = np.float32(np.inf)
        self.observation_space = spaces.Box(
            low=np.array([0.0, 0.0, -inf, 0.0, -inf], dtype=np.float32),
            high=np.full(5, inf, dtype=np.float32),
            dtype=np.float32,
        )
        self._held = HeldAction()
        self._bare = LearnedController(self.config, policy=self._held)
        self._shielded = learned_hybrid(self.config, policy=self._held)
        self._loop: ClosedLoop | None = None
        self._obs: Observation | None = None
        self._ctrl: Controller = self._bare
        self.scenario: Scenario | None = None
        self.episode_world: World | None = None

    @staticmethod
    def _check_lead(lead: str) -> None:
        if lead not in leads.LEADS:
            raise ValueError(f"lead must be one of {', '.join(leads.LEADS)}, got {lead!r}")

    @staticmethod
    def _check_world(world: str) -> None:
        if world not in leads.WORLDS:
            raise ValueError(f"world must be one of {', '.join(leads.WORLDS)}, got {world!r}")

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = set(opts) - {"lead", "world", "switch", "scenario", "world_object"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        lead = opts.get("lead", self.lead)
        world = opts.get("world", self.world)
        self._check_lead(lead)
        self._check_world(world)
        switch = bool(opts.get("switch", self.switch))
        rng = self.np_random
        scenario = opts.get("scenario") or leads.draw_lead(lead, rng, self._ctx)
        the_world = opts.get("world_object") or leads.draw_world(world, rng, self.config)
        self.scenario, self.episode_world = scenario, the_world
        self._ctrl = self._shielded if switch else self._bare
        self._ctrl.reset()
        self._loop = ClosedLoop(scenario, self.config, the_world)
        self._lead_distance = scenario.lead(scenario.duration)[0]
        obs = self._loop.sense()
        if obs is None:  # a scenario that starts in contact or lasts no period
            raise ValueError(f"scenario {scenario.name!r} has no control period to act in")
        self._obs = obs
        return observation_array(obs), {"scenario": scenario.name, "switch": switch}

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        if self._loop is None or self._obs is None:
            raise RuntimeError("CarFollowingEnv.step before reset (or after the episode ended)")
        u = float(np.asarray(action, dtype=float).reshape(-1)[0])
        if not math.isfinite(u):
            raise ValueError(f"action must be finite, got {action!r}")
        m = self.config.mpc
        self._held.value = min(max(u, m.min_accel), m.max_accel)
        cmd = self._ctrl.step(self._obs)
        loop = self._loop
        loop.act(cmd)
        nxt = loop.sense()
        cols = loop.cols
        gap, speed, accel = cols["gap"][-1], cols["ego_speed"][-1], cols["ego_accel"][-1]
        duration = self.scenario.duration if self.scenario else 1.0
        terminated = loop.collided
        reward = float(
            period_reward(self.weights, self.config, self._lead_distance, duration,
                          gap, speed, accel, terminated)
        )  # fmt: skip
        truncated = nxt is None and not terminated
        shielded = self._ctrl is self._shielded
        info: dict[str, Any] = {
            "mode": cmd.mode,
            "emergency": cmd.emergency,
            "overridden": shielded and (cmd.mode != "mpc" or cmd.emergency),
            "capped": shielded and (cmd.mode == "vmax" or cmd.emergency),
            "accel_request": cmd.accel_request,
            "proposal": self._held.value,
        }
        if nxt is None:
            trace = loop.trace("learned-hybrid" if self._ctrl is self._shielded else "learned")
            info["metrics"] = trace.metrics()
            final = Observation(max(gap, 0.0), speed, accel, cols["lead_speed"][-1], 0.0)
            self._obs, self._loop = None, None
            return observation_array(final), reward, terminated, truncated, info
        self._obs = nxt
        return observation_array(nxt), reward, False, False, info
