"""How the simulated world differs from the controller's model: :class:`World`.

The controller honours the uncertainty it *declares* (``[uncertainty]``); the world
decides what actually happens.  :func:`safeacc.simulate` applies a World:

* ``actuator_lag`` [s]: the plant's true tau (default: ``vehicle.actuator_lag``, the
  MPC's model value);
* ``latency`` [s]: every request reaches the actuator this long after the sample it was
  computed from (``latency_model = "fixed"``), or after a delay drawn uniformly from
  [0, latency] for each request (``"random"``, seeded); requests arrive in the order
  they were sent, and until a request arrives the previous one keeps acting;
* ``sensor``: bounded measurement error (:class:`SensorError`): none, uniform noise,
  the worst-case bias (gap read long, ego speed and acceleration read low, lead speed
  read high: every error on the side that makes the controller optimistic), or an
  adversarial error at the bound whose sign switches at random instants (seeded).

:meth:`World.inside` builds the worst world the declared bounds admit, for tests and
the robustness benchmark.  Measured speeds and the gap are never reported below 0 (a
sensor does not report a negative distance or speed); clipping a reading towards the
true range never increases its error.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from safeacc.core.config import Config

SENSOR_KINDS = ("none", "uniform", "bias", "adversarial")
LATENCY_MODELS = ("fixed", "random")
CHANNELS = ("gap", "ego_speed", "ego_accel", "lead_speed")
BOUNDS = (
    "latency",
    "gap_error",
    "ego_speed_error",
    "ego_accel_error",
    "lead_speed_error",
    "actuator_lag",
)
"""The declared bounds a world can exceed (:meth:`World.beyond`): the ``[uncertainty]``
keys, the lag range by its largest value."""
WORST_SIGN = {"gap": 1.0, "ego_speed": -1.0, "ego_accel": -1.0, "lead_speed": 1.0}
"""The sign of the error that makes the controller optimistic, per channel."""


def _check(name: str, value: float, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if value < 0.0 or (positive and value == 0.0):
        raise ValueError(f"{name} must be {'positive' if positive else '>= 0'}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class SensorError:
    """Bounded measurement error applied to what the controller observes (SI units)."""

    kind: str = "none"
    """One of :data:`SENSOR_KINDS`."""
    gap: float = 0.0
    """Bound [m] on the gap error."""
    ego_speed: float = 0.0
    """Bound [m/s] on the ego speed error."""
    ego_accel: float = 0.0
    """Bound [m/s^2] on the ego acceleration error."""
    lead_speed: float = 0.0
    """Bound [m/s] on the lead speed error."""
    seed: int = 0
    """Seed of the uniform noise and of the adversarial sign switches."""
    switch_time: float = 2.0
    """[s]: mean time between sign switches of the adversarial error (per channel)."""

    def __post_init__(self) -> None:
        if self.kind not in SENSOR_KINDS:
            kinds = ", ".join(SENSOR_KINDS)
            raise ValueError(f"sensor kind must be one of {kinds}, got {self.kind!r}")
        for name in CHANNELS:
            _check(f"sensor error {name}", getattr(self, name))
        _check("sensor switch_time", self.switch_time, positive=True)

    def bounds(self) -> dict[str, float]:
        """The error bound of each channel."""
        return {name: getattr(self, name) for name in CHANNELS}


@dataclass(frozen=True)
class World:
    """The simulated world (see the module docstring); the default is the model itself."""

    actuator_lag: float | None = None
    """True actuator lag [s]; None: ``vehicle.actuator_lag``."""
    latency: float = 0.0
    """[s]: delay from sample to actuator (fixed, or the bound of a random delay)."""
    latency_model: str = "fixed"
    """One of :data:`LATENCY_MODELS`."""
    latency_seed: int = 0
    """Seed of the random delays."""
    sensor: SensorError = field(default_factory=SensorError)
    initial_request: float | None = None
    """[m/s^2]: the request acting before the first one arrives (one sent before the run
    started, still in flight); None: the plant's initial actuator state."""

    def __post_init__(self) -> None:
        if self.initial_request is not None and not math.isfinite(self.initial_request):
            raise ValueError(f"initial_request must be finite, got {self.initial_request!r}")
        if self.actuator_lag is not None:
            _check("world actuator_lag", self.actuator_lag, positive=True)
        _check("world latency", self.latency)
        if self.latency_model not in LATENCY_MODELS:
            models = ", ".join(LATENCY_MODELS)
            raise ValueError(f"latency_model must be one of {models}, got {self.latency_model!r}")

    @classmethod
    def inside(cls, config: Config, sensor: str = "bias", lag: str = "max", seed: int = 0) -> World:
        """The world at the declared bounds: full latency, every sensor error at its bound
        (``sensor`` kind), the true lag at ``lag`` = "max" or "min" of the declared range."""
        u = config.uncertainty
        if lag not in ("max", "min"):
            raise ValueError(f"lag must be 'max' or 'min', got {lag!r}")
        return cls(
            actuator_lag=u.actuator_lag_max if lag == "max" else u.actuator_lag_min,
            latency=u.latency,
            sensor=SensorError(
                kind=sensor,
                gap=u.gap_error,
                ego_speed=u.ego_speed_error,
                ego_accel=u.ego_accel_error,
                lead_speed=u.lead_speed_error,
                seed=seed,
            ),
        )

    @classmethod
    def beyond(cls, config: Config, bound: str, excess: float) -> World:
        """:meth:`inside` (every error biased at its bound, the largest lag, the full
        latency) with a full-throttle request in flight at the start, and ``bound`` (one of
        :data:`BOUNDS`) exceeded by ``excess`` [its SI unit]: the world of the negative
        controls (``proofs/negative.py``) and of the robustness margin
        (:mod:`safeacc.falsify.margin`)."""
        if bound not in BOUNDS:
            raise ValueError(f"bound must be one of {', '.join(BOUNDS)}, got {bound!r}")
        base = dataclasses.replace(cls.inside(config), initial_request=config.vehicle.max_accel)
        if bound == "latency":
            return dataclasses.replace(base, latency=base.latency + excess)
        if bound == "actuator_lag":
            return dataclasses.replace(base, actuator_lag=(base.actuator_lag or 0.0) + excess)
        channel = bound.removesuffix("_error")
        sensor = dataclasses.replace(
            base.sensor, **{channel: getattr(base.sensor, channel) + excess}
        )
        return dataclasses.replace(base, sensor=sensor)

    def describe(self) -> dict[str, object]:
        """The world's parameters, as stored with a trace."""
        return {
            "actuator_lag": self.actuator_lag,
            "latency": self.latency,
            "latency_model": self.latency_model,
            "sensor": self.sensor.kind,
            **{f"{k}_error": v for k, v in self.sensor.bounds().items()},
        }


class Sensors:
    """The measurement channel of one run: true values in, measured values out."""

    def __init__(self, error: SensorError) -> None:
        self.error = error
        self._rng = np.random.default_rng(error.seed)
        self._sign = dict(WORST_SIGN)
        self._next_switch = {name: self._draw_switch(0.0) for name in CHANNELS}

    def _draw_switch(self, t: float) -> float:
        return t + float(self._rng.exponential(self.error.switch_time))

    def measure(self, t: float, true: dict[str, float]) -> dict[str, float]:
        """Measured values at time ``t`` [s] for the true values (keys :data:`CHANNELS`)."""
        e = self.error
        out: dict[str, float] = {}
        for name in CHANNELS:
            bound = getattr(e, name)
            if e.kind == "none" or bound == 0.0:
                err = 0.0
            elif e.kind == "uniform":
                err = float(self._rng.uniform(-bound, bound))
            elif e.kind == "bias":
                err = WORST_SIGN[name] * bound
            else:  # adversarial: at the bound, the sign switching at random instants
                while t >= self._next_switch[name]:
                    self._sign[name] = -self._sign[name]
                    self._next_switch[name] = self._draw_switch(self._next_switch[name])
                err = self._sign[name] * bound
            value = true[name] + err
            out[name] = max(value, 0.0) if name != "ego_accel" else value
        return out


class Actuation:
    """The requests on their way to the actuator: latency and in-order delivery.

    :meth:`period` takes the request issued at the start of a period and returns the
    pieces (input [m/s^2], duration [s]) the actuator applies during that period.
    """

    def __init__(self, world: World, period: float, initial_input: float) -> None:
        self._world = world
        self._dt = period
        self._acting = initial_input
        self._queue: deque[list[float]] = deque()  # [delay from this period's start, u]
        self._rng = np.random.default_rng(world.latency_seed)

    def period(self, request: float) -> list[tuple[float, float]]:
        """The pieces of the period that starts now, when ``request`` is issued now."""
        w = self._world
        delay = w.latency
        if w.latency_model == "random" and delay > 0.0:
            delay = float(self._rng.uniform(0.0, delay))
        if self._queue:  # in order: never before the request issued before it
            delay = max(delay, self._queue[-1][0])
        self._queue.append([delay, request])
        pieces: list[tuple[float, float]] = []
        t = 0.0
        dt = self._dt
        while self._queue and self._queue[0][0] < dt * (1.0 - 1e-9):
            arrival, u = self._queue.popleft()
            if arrival > t:
                pieces.append((self._acting, arrival - t))
                t = arrival
            self._acting = u
        pieces.append((self._acting, dt - t))
        for item in self._queue:
            item[0] = max(item[0] - dt, 0.0)
        return pieces
