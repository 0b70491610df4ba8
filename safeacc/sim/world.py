"""How the simulated world differs from the controller's model: :class:`World`.

The controller honours the uncertainty it *declares* (``[uncertainty]``); the world
decides what actually happens.  :func:`safeacc.simulate` applies a World:

* ``actuator_lag`` [s]: the plant's true tau, constant (default: ``vehicle.actuator_lag``,
  the MPC's model value), or ``lag`` (:class:`LagModel`): a lag that changes while the
  car drives, faster when the actuator applies than when it releases
  (``"direction"``), drawn anew every period (``"random"``), or a given sequence per
  period (``"sequence"``, what the falsifier searches);
* ``road`` (:class:`Road`): the grade, constant or changing at random instants inside a
  range, and the tyres' friction (the largest deceleration they deliver);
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
    "actuator_lag_min",
    "grade",
    "brake",
)
"""The declared bounds a world can exceed (:meth:`World.beyond`): the ``[uncertainty]``
keys, the lag range by its largest value (the release slower) and by its smallest (the
apply faster), the grade by a steeper downhill and the brakes by less friction."""
LAG_KINDS = ("direction", "random", "sequence")
GRAVITY = 9.80665
"""g [m/s^2]."""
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
class LagModel:
    """A true actuator lag tau(t) that changes while the car drives (SI units).

    * ``"direction"``: ``rise`` [s] while the actuator state rises towards the request,
      ``fall`` [s] while it falls (brake-by-wire applies faster than a vacuum booster
      releases; the engine answers differently from the brakes).  With rise = tau_min and
      fall = tau_max this is the worst case of every lag inside [tau_min, tau_max]: it
      bounds the actuator state from above (the comparison principle), so the car's
      position too;
    * ``"random"``: a lag drawn uniformly from [``low``, ``high``] every control period
      (seeded by ``seed``);
    * ``"sequence"``: ``values[k]`` [s] in period k, the last one held after the end (what
      the falsifier's search chooses).
    """

    kind: str
    rise: float = 0.0
    fall: float = 0.0
    low: float = 0.0
    high: float = 0.0
    seed: int = 0
    values: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in LAG_KINDS:
            raise ValueError(f"lag kind must be one of {', '.join(LAG_KINDS)}, got {self.kind!r}")
        if self.kind == "direction":
            _check("lag rise", self.rise, positive=True)
            _check("lag fall", self.fall, positive=True)
        elif self.kind == "random":
            _check("lag low", self.low, positive=True)
            if not _check("lag high", self.high, positive=True) >= self.low:
                raise ValueError(f"lag high {self.high} must be >= lag low {self.low}")
        else:
            if not self.values:
                raise ValueError("a lag sequence needs at least one value")
            for i, v in enumerate(self.values):
                _check(f"lag values[{i}]", v, positive=True)

    def describe(self) -> dict[str, object]:
        """The model's parameters, as stored with a trace."""
        if self.kind == "direction":
            return {"kind": self.kind, "rise": self.rise, "fall": self.fall}
        if self.kind == "random":
            return {"kind": self.kind, "low": self.low, "high": self.high, "seed": self.seed}
        return {"kind": self.kind, "values": list(self.values)}


@dataclass(frozen=True)
class Road:
    """The road under the car: its grade and the friction the tyres have on it.

    The grade (rise over run, positive uphill) lies in [``grade_low``, ``grade_high``]:
    constant when the two are equal, otherwise drawn anew at random instants (exponential
    gaps of mean ``switch_time`` [s], seeded by ``seed``).  It adds -g sin(atan(grade))
    [m/s^2] to the car's acceleration (the declared bound g |grade| is a little above).
    ``friction`` [m/s^2]: the largest deceleration the tyres deliver (None: unlimited,
    only the brakes' ``vehicle.max_brake`` limits it).
    """

    grade_low: float = 0.0
    grade_high: float = 0.0
    switch_time: float = 5.0
    seed: int = 0
    friction: float | None = None

    def __post_init__(self) -> None:
        for name in ("grade_low", "grade_high"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and -1 < value < 1):
                raise ValueError(f"road {name} must be a finite grade in (-1, 1), got {value!r}")
        if self.grade_low > self.grade_high:
            raise ValueError(
                f"road grade_low {self.grade_low} is above grade_high {self.grade_high}"
            )
        _check("road switch_time", self.switch_time, positive=True)
        if self.friction is not None:
            _check("road friction", self.friction, positive=True)

    @property
    def flat(self) -> bool:
        """True for the default road: flat, unlimited friction."""
        return self == Road()

    def describe(self) -> dict[str, object]:
        """The road's parameters, as stored with a trace."""
        return {
            "grade_low": self.grade_low,
            "grade_high": self.grade_high,
            "friction": self.friction,
        }


def grade_accel(grade: float) -> float:
    """[m/s^2]: what a road of ``grade`` (rise over run, + uphill) adds to the acceleration."""
    return -GRAVITY * grade / math.sqrt(1.0 + grade * grade) if grade else 0.0


@dataclass(frozen=True)
class World:
    """The simulated world (see the module docstring); the default is the model itself."""

    actuator_lag: float | None = None
    """True actuator lag [s], constant; None: ``vehicle.actuator_lag`` (or ``lag``)."""
    lag: LagModel | None = None
    """A true lag that changes (:class:`LagModel`); exclusive with ``actuator_lag``."""
    road: Road = field(default_factory=Road)
    """The grade and the friction (:class:`Road`); the default is flat and unlimited."""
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
            if self.lag is not None:
                raise ValueError("a world has a constant actuator_lag or a changing lag, not both")
        _check("world latency", self.latency)
        if self.latency_model not in LATENCY_MODELS:
            models = ", ".join(LATENCY_MODELS)
            raise ValueError(f"latency_model must be one of {models}, got {self.latency_model!r}")

    @classmethod
    def inside(
        cls, config: Config, sensor: str = "bias", lag: str = "direction", seed: int = 0
    ) -> World:
        """The world at the declared bounds: full latency, every sensor error at its bound
        (``sensor`` kind), the steepest declared downhill, the tyres delivering no more than
        ``brake_min``, and the true lag: ``"direction"`` (the default, the worst case: the
        actuator applies at the fastest declared lag and releases at the slowest, which
        bounds every lag that changes inside the range), or constant at the range's
        ``"max"`` or ``"min"``."""
        u = config.uncertainty
        if lag not in ("direction", "max", "min"):
            raise ValueError(f"lag must be 'direction', 'max' or 'min', got {lag!r}")
        changing = LagModel("direction", rise=u.actuator_lag_min, fall=u.actuator_lag_max)
        return cls(
            actuator_lag={"max": u.actuator_lag_max, "min": u.actuator_lag_min}.get(lag),
            lag=changing if lag == "direction" else None,
            latency=u.latency,
            road=Road(grade_low=u.grade_min, grade_high=u.grade_min, friction=u.brake_min),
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
        lag = base.lag
        assert lag is not None  # inside() is the direction-dependent lag
        if bound == "latency":
            return dataclasses.replace(base, latency=base.latency + excess)
        if bound == "actuator_lag":
            return dataclasses.replace(base, lag=dataclasses.replace(lag, fall=lag.fall + excess))
        if bound == "actuator_lag_min":
            rise = max(lag.rise - excess, 1e-3)
            return dataclasses.replace(base, lag=dataclasses.replace(lag, rise=rise))
        if bound == "grade":
            steeper = base.road.grade_low - excess
            road = dataclasses.replace(base.road, grade_low=steeper, grade_high=steeper)
            return dataclasses.replace(base, road=road)
        if bound == "brake":
            friction = base.road.friction or config.vehicle.max_brake
            road = dataclasses.replace(base.road, friction=max(friction - excess, 0.1))
            return dataclasses.replace(base, road=road)
        channel = bound.removesuffix("_error")
        sensor = dataclasses.replace(
            base.sensor, **{channel: getattr(base.sensor, channel) + excess}
        )
        return dataclasses.replace(base, sensor=sensor)

    def describe(self) -> dict[str, object]:
        """The world's parameters, as stored with a trace (the changing lag and the road
        only when they are not the default)."""
        out: dict[str, object] = {
            "actuator_lag": self.actuator_lag,
            "latency": self.latency,
            "latency_model": self.latency_model,
            "sensor": self.sensor.kind,
            **{f"{k}_error": v for k, v in self.sensor.bounds().items()},
        }
        if self.lag is not None:
            out["lag"] = self.lag.describe()
        if not self.road.flat:
            out["road"] = self.road.describe()
        return out


class Lags:
    """The true actuator lag of one run: :meth:`tau` for each piece of constant input."""

    def __init__(self, world: World, model_lag: float) -> None:
        self._constant = world.actuator_lag or model_lag
        self._model = world.lag
        self._rng = np.random.default_rng(world.lag.seed if world.lag is not None else 0)
        self._period = -1
        self._drawn = self._constant

    def tau(self, period: int, actuator: float, applied: float) -> float:
        """[s]: the lag while the actuator state goes from ``actuator`` towards the applied
        input ``applied`` [m/s^2], in control period ``period`` (0, 1, ...)."""
        m = self._model
        if m is None:
            return self._constant
        if m.kind == "direction":
            return m.rise if applied > actuator else m.fall
        if m.kind == "sequence":
            return m.values[min(period, len(m.values) - 1)]
        while self._period < period:  # "random": one draw per period, in order
            self._drawn = float(self._rng.uniform(m.low, m.high))
            self._period += 1
        return self._drawn


class Grades:
    """The road's grade during one run: :meth:`accel` at an instant."""

    def __init__(self, road: Road) -> None:
        self._road = road
        self._rng = np.random.default_rng(road.seed)
        self._grade = road.grade_low if road.grade_low == road.grade_high else self._draw()
        self._next = self._gap() if road.grade_low < road.grade_high else math.inf

    def _draw(self) -> float:
        return float(self._rng.uniform(self._road.grade_low, self._road.grade_high))

    def _gap(self) -> float:
        return float(self._rng.exponential(self._road.switch_time))

    def accel(self, t: float) -> float:
        """[m/s^2]: what the grade adds to the acceleration from instant ``t`` [s] on (times
        asked in increasing order)."""
        while t >= self._next:
            self._grade = self._draw()
            self._next += self._gap()
        return grade_accel(self._grade)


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
