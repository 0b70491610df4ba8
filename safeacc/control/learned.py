"""The learned controller: a small network that imitates the MPC, run in numpy.

The paper's future work (sections 3.1 and 4): "this hybrid control principle can be
applied by replacing ... the MPC Controller by other adaptive controllers", including a
controller learned from data, kept safe by the same Safe Controller and Switch.  The
network (:class:`Policy`, trained by ``safeacc train``, :mod:`safeacc.learn.train`) maps
what every controller observes (:class:`safeacc.control.interface.Observation`: gap [m],
ego speed [m/s], ego acceleration [m/s^2], lead speed [m/s], lead acceleration [m/s^2])
to an acceleration request [m/s^2] in [mpc.min_accel, mpc.max_accel].

* ``learned`` (:class:`LearnedController`): the policy alone; nothing is proved about it.
* ``learned-hybrid``: :class:`safeacc.control.controllers.HybridController` with
  :class:`LearnedAdvanced` as its advanced controller, the Simplex role of the MPC.  The
  proofs hold for any proposal of the advanced controller (obligation 5c: "for any MPC
  output"), so they hold for this one.

Like the MPC (:mod:`safeacc.control.mpc`), the proposal's v_mpc is the speed one period
ahead under the request, by the model's exact discretisation (eq. 4-5), so the Switch
compares the learned proposal with v_safe and v_max exactly as it compares the MPC's.

Inference is written by hand in numpy (two tanh layers and a linear output) because it
is a few matrix products: onnxruntime or torch would add a dependency of tens to
hundreds of MB and a per-call overhead larger than the whole forward pass (measured by
:func:`safeacc.learn.study.inference_time`, in ``safeacc learn-study``'s output).  The
input normalisation is folded into the first layer when the weights are loaded.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from safeacc.control.controllers import HybridController
from safeacc.control.interface import Command, MPCResult, Observation
from safeacc.core import hybrid
from safeacc.core.config import Config, validate
from safeacc.core.hybrid import DecisionParams
from safeacc.core.model import discretise

WEIGHTS = Path(__file__).with_name("learned.npz")
"""The shipped weights (``safeacc train`` writes them; package data)."""
OBS_FIELDS = ("gap", "ego_speed", "ego_accel", "lead_speed", "lead_accel")
"""The policy's inputs, in order (SI units), the fields of ``Observation``."""


class Actor(Protocol):
    """Anything that maps an observation to a request [m/s^2]: a :class:`Policy`, or the
    environment's held action (:class:`safeacc.learn.env.HeldAction`)."""

    def act(self, obs: Observation) -> float:
        """The acceleration request [m/s^2] for ``obs``."""


class PolicyError(ValueError):
    """A weights file is missing or malformed; the message names the file and the entry."""


class Policy:
    """An MLP observation -> acceleration request [m/s^2], on numpy.

    ``layers``: (W, b) pairs, W of shape (out, in); tanh after every layer but the last,
    whose output is one number.  Inputs are clipped to [``obs_low``, ``obs_high``], then
    normalised as (x - ``obs_mean``) / ``obs_scale``; the output is clipped to
    [``u_min``, ``u_max``].  ``meta``: how the weights were made (seed, data, losses).
    """

    def __init__(
        self,
        layers: list[tuple[np.ndarray, np.ndarray]],
        obs_mean: np.ndarray,
        obs_scale: np.ndarray,
        obs_low: np.ndarray,
        obs_high: np.ndarray,
        u_min: float,
        u_max: float,
        meta: Mapping[str, Any] | None = None,
    ) -> None:
        n_in = len(OBS_FIELDS)
        for name, vec in (("obs_mean", obs_mean), ("obs_scale", obs_scale),
                          ("obs_low", obs_low), ("obs_high", obs_high)):  # fmt: skip
            if np.shape(vec) != (n_in,) or not np.isfinite(vec).all():
                raise PolicyError(f"{name} must be {n_in} finite numbers, got {vec!r}")
        if not (np.asarray(obs_scale) > 0.0).all():
            raise PolicyError(f"obs_scale must be positive, got {obs_scale!r}")
        if not (math.isfinite(u_min) and math.isfinite(u_max) and u_min < u_max):
            raise PolicyError(f"u_min < u_max must be finite, got {u_min!r}, {u_max!r}")
        width = n_in
        for i, (w, b) in enumerate(layers):
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                raise PolicyError(f"layer {i}: W {w.shape} and b {b.shape} do not chain")
            if not (np.isfinite(w).all() and np.isfinite(b).all()):
                raise PolicyError(f"layer {i}: weights are not finite")
            width = w.shape[0]
        if not layers or width != 1:
            raise PolicyError("the last layer must have one output")
        self.layers = [(np.asarray(w, float), np.asarray(b, float)) for w, b in layers]
        self.obs_mean = np.asarray(obs_mean, dtype=float)
        self.obs_scale = np.asarray(obs_scale, dtype=float)
        self.obs_low = np.asarray(obs_low, dtype=float)
        self.obs_high = np.asarray(obs_high, dtype=float)
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.meta: dict[str, Any] = dict(meta or {})
        # Folded normalisation: W0 ((x - m) / s) + b0 = (W0 / s) x + (b0 - (W0 / s) m).
        w0, b0 = self.layers[0]
        w0f = w0 / self.obs_scale
        self._folded = [(w0f, b0 - w0f @ self.obs_mean), *self.layers[1:]]
        # For act(): each layer as one product with its bias appended, [W b] [h; 1], on
        # buffers whose last entry stays 1, so a layer is two numpy calls (dot, tanh).
        self._aug = [np.hstack([w, b[:, None]]) for w, b in self._folded]
        self._bufs = [np.ones(n_in + 1), *(np.ones(w.shape[0] + 1) for w in self._aug[:-1])]
        self._views = [buf[:-1] for buf in self._bufs]
        self._bounds = tuple(zip(self.obs_low.tolist(), self.obs_high.tolist(), strict=True))

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled as its constructor's arguments: the buffers of :meth:`act` are views of
        each other, which pickling would turn into separate copies."""
        args = (self.layers, self.obs_mean, self.obs_scale, self.obs_low, self.obs_high,
                self.u_min, self.u_max, self.meta)  # fmt: skip
        return (Policy, args)

    # ------------------------------------------------------------------ inference

    def act(self, obs: Observation) -> float:
        """The request [m/s^2] for one observation (preallocated buffers, no arrays made)."""
        (g0, g1), (v0, v1), (a0, a1), (l0, l1), (c0, c1) = self._bounds
        self._views[0][:] = (
            min(max(obs.gap, g0), g1),
            min(max(obs.ego_speed, v0), v1),
            min(max(obs.ego_accel, a0), a1),
            min(max(obs.lead_speed, l0), l1),
            min(max(obs.lead_accel, c0), c1),
        )
        bufs, views, aug = self._bufs, self._views, self._aug
        for k in range(len(aug) - 1):
            out = views[k + 1]
            np.dot(aug[k], bufs[k], out=out)
            np.tanh(out, out=out)
        u = float(np.dot(aug[-1][0], bufs[-1]))
        return min(max(u, self.u_min), self.u_max)

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """Requests [m/s^2] for observations ``obs`` of shape (n, 5) (:data:`OBS_FIELDS`)."""
        h = np.clip(np.asarray(obs, dtype=float), self.obs_low, self.obs_high)
        for w, b in self._folded[:-1]:
            h = np.tanh(h @ w.T + b)
        w_out, b_out = self._folded[-1]
        return np.clip(h @ w_out[0] + b_out[0], self.u_min, self.u_max)

    # ------------------------------------------------------------------ storage

    def save(self, path: str | Path) -> None:
        """Write the weights as ``.npz`` (numpy arrays and the meta as JSON text)."""
        arrays: dict[str, Any] = {
            "obs_mean": self.obs_mean,
            "obs_scale": self.obs_scale,
            "obs_low": self.obs_low,
            "obs_high": self.obs_high,
            "u_bounds": np.array([self.u_min, self.u_max]),
            "meta": np.array(json.dumps(self.meta, sort_keys=True)),
        }
        for i, (w, b) in enumerate(self.layers):
            arrays[f"W{i}"], arrays[f"b{i}"] = w, b
        with Path(path).open("wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path: str | Path | None = None) -> Policy:
        """The weights at ``path`` (default: the shipped :data:`WEIGHTS`)."""
        path = Path(path) if path is not None else WEIGHTS
        if not path.is_file():
            raise PolicyError(f"{path}: no trained weights (run `safeacc train`)")
        try:
            with np.load(path, allow_pickle=False) as data:
                n = sum(1 for k in data.files if k.startswith("W"))
                layers = [(data[f"W{i}"], data[f"b{i}"]) for i in range(n)]
                lo, hi = (float(v) for v in data["u_bounds"])
                return cls(
                    layers,
                    data["obs_mean"],
                    data["obs_scale"],
                    data["obs_low"],
                    data["obs_high"],
                    lo,
                    hi,
                    json.loads(str(data["meta"])),
                )
        except (KeyError, ValueError, OSError) as exc:
            if isinstance(exc, PolicyError):
                raise PolicyError(f"{path}: {exc}") from None
            raise PolicyError(f"{path}: malformed weights file ({exc})") from None


_SHIPPED: Policy | None = None


def shipped_policy() -> Policy:
    """The shipped policy, loaded once per process."""
    global _SHIPPED
    if _SHIPPED is None:
        _SHIPPED = Policy.load()
    return _SHIPPED


class LearnedAdvanced:
    """The policy as the Hybrid's advanced controller: ``solve(obs) -> MPCResult``.

    ``v_mpc`` is the speed one period ahead under the request, from the model's exact
    discretisation (eq. 4-5) as the MPC computes its own.  The forward pass cannot fail
    on an ``Observation`` (its fields are finite), so ``ok`` is always True.
    """

    def __init__(self, config: Config | None = None, policy: Actor | None = None) -> None:
        self.config = validate(config or Config())
        self.policy = policy if policy is not None else shipped_policy()
        disc = discretise(self.config.vehicle.actuator_lag, self.config.control.period)
        self._v1 = (float(disc.A[1, 1]), float(disc.A[1, 2]), float(disc.B[1]))
        m = self.config.mpc
        self._lo, self._hi = m.min_accel, m.max_accel

    def reset(self) -> None:
        """The policy has no memory."""

    def proposal(self, u: float, speed: float, accel: float) -> tuple[float, float]:
        """(v_mpc [m/s], u0 [m/s^2]) for a policy output ``u`` at ``speed`` and ``accel``."""
        u0 = min(max(u, self._lo), self._hi)
        a_v, a_a, b_v = self._v1
        return a_v * speed + a_a * accel + b_v * u0, u0

    # The batched MPC's parameters (sim.batch.mpc's build and solve): the observation
    # columns by the same names, a parameter list only.
    def solve_batch(
        self,
        gap: np.ndarray,
        speed: np.ndarray,
        accel: np.ndarray,
        lead_speed: np.ndarray,
        lead_accel: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(v_mpc [m/s], u0 [m/s^2]) for arrays of observations (the batched simulator's)."""
        act_batch = getattr(self.policy, "act_batch", None)
        if act_batch is None:
            raise TypeError("solve_batch needs a policy with act_batch (a Policy's weights)")
        u = act_batch(np.stack([gap, speed, accel, lead_speed, lead_accel], axis=1))
        u0 = np.clip(u, self._lo, self._hi)
        a_v, a_a, b_v = self._v1
        return a_v * speed + a_a * accel + b_v * u0, u0

    def solve(self, obs: Observation) -> MPCResult:
        v1, u0 = self.proposal(self.policy.act(obs), obs.ego_speed, obs.ego_accel)
        return MPCResult(True, v1, u0, "learned", 0, 0.0)


class LearnedController:
    """The learned policy alone (``learned``): its request every period, nothing proved.

    Mode "mpc" (the advanced controller's mode code, as for the MPC alone); ``v_max`` is
    reported for the metrics, never enforced.
    """

    def __init__(self, config: Config | None = None, policy: Actor | None = None) -> None:
        self.advanced = LearnedAdvanced(config, policy)
        self.config = self.advanced.config
        self._params = DecisionParams.from_config(self.config)

    def reset(self) -> None:
        self.advanced.reset()

    def step(self, obs: Observation) -> Command:
        res = self.advanced.solve(obs)
        return Command(
            target_speed=res.v_mpc,
            accel_request=res.u0,
            mode="mpc",
            v_max=hybrid.measured_vmax(self._params, obs.gap, obs.ego_speed, obs.ego_accel),
            v_mpc=res.v_mpc,
            solver_ok=res.ok,
        )


def learned_hybrid(config: Config | None = None, policy: Actor | None = None) -> HybridController:
    """``learned-hybrid``: the Hybrid Controller with the policy as its advanced controller."""
    config = validate(config or Config())
    return HybridController(config, advanced=LearnedAdvanced(config, policy))


LEARNED = {"learned": LearnedController, "learned-hybrid": learned_hybrid}
"""Controller names -> factories taking a Config (registered in
:data:`safeacc.sim.simulation.CONTROLLERS`)."""
