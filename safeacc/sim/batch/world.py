"""The simulated world of :mod:`safeacc.sim.world` for a batch of scenarios, each with its own
:class:`safeacc.sim.world.World`.

* :class:`BatchSensors`: each scenario's measurement error, period by period, the same
  numbers :class:`safeacc.sim.world.Sensors` gives for the same :class:`SensorError` (same
  seed, same draws in the same order: exact agreement, tested).  Errors that need
  random draws (``uniform``, ``adversarial``) are drawn per scenario from its own
  generator, :data:`CHUNK` periods at a time, so memory stays O(batch * CHUNK).
* :class:`BatchActuation`: each scenario's requests on their way to the actuator, with
  its latency (fixed, or drawn per request from its own generator) and in-order delivery:
  the pieces (input, duration) of each period that :class:`safeacc.sim.world.Actuation`
  computes, as arrays, with the same floating-point operations (exact agreement).
* :class:`BatchLags`: each scenario's true actuator lag, constant or a
  :class:`safeacc.sim.world.LagModel` (``direction``: per piece of constant input, by the
  direction the actuator moves; ``random``: one draw per period from its own generator,
  :data:`CHUNK` periods at a time; ``sequence``: the given values): the lags
  :class:`safeacc.sim.world.Lags` gives (exact agreement).
* :class:`BatchRoads`: each scenario's grade per period, constant or switching at random
  instants drawn from its own generator (:class:`safeacc.sim.world.Grades`' draws in its
  order, exact agreement), and the deceleration its brakes and tyres deliver.

Every scenario's random numbers come from its own World's seeds, never from its position
in the batch, so a scenario's result does not depend on what else is in the batch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from safeacc.sim.world import CHANNELS, WORST_SIGN, LagModel, Road, SensorError, World, grade_accel

CHUNK = 64
"""Periods of random sensor errors / latencies / lags / grades drawn per scenario at a time."""
ARRIVAL_FRACTION = 1.0 - 1e-9
"""A request arrives within the period when its delay is below this fraction of the
period (safeacc.sim.world.Actuation)."""


class _SensorStream:
    """One scenario's random sensor errors (``uniform`` or ``adversarial``), in order."""

    def __init__(self, error: SensorError, period: float) -> None:
        self.error = error
        self.period = period
        self.rng = np.random.default_rng(error.seed)
        self.active = [c for c, name in enumerate(CHANNELS) if getattr(error, name) != 0.0]
        self.bounds = np.array([getattr(error, name) for name in CHANNELS])
        # Sensors.__init__ draws the first switch instant of every channel, in order,
        # whatever the kind (so the uniform draws come after these four).
        self.sign = np.array([WORST_SIGN[name] for name in CHANNELS])
        self.next_switch = [0.0 + float(self.rng.exponential(error.switch_time)) for _ in CHANNELS]
        self.k = 0

    def take(self, count: int) -> np.ndarray:
        """Errors (count x 4) of the next ``count`` periods."""
        out = np.zeros((count, len(CHANNELS)))
        if not self.active:
            self.k += count
            return out
        if self.error.kind == "uniform":
            # Generator.uniform(-b, b) is -b + (b - -b) * random(), one double per call, in
            # the order Sensors.measure calls it (period by period, channel by channel).
            draws = self.rng.random((count, len(self.active)))
            b = self.bounds[self.active]
            out[:, self.active] = -b + (b - -b) * draws
        else:
            for i in range(count):
                t = (self.k + i) * self.period
                for c in self.active:
                    while t >= self.next_switch[c]:
                        self.sign[c] = -self.sign[c]
                        step = float(self.rng.exponential(self.error.switch_time))
                        self.next_switch[c] = self.next_switch[c] + step
                    out[i, c] = self.sign[c] * self.bounds[c]
        self.k += count
        return out


class BatchSensors:
    """The measurement channels of a batch (module docstring)."""

    def __init__(self, errors: Sequence[SensorError], period: float) -> None:
        self.period = period
        b = len(errors)
        self.constant = np.zeros((b, len(CHANNELS)))
        self.streams: list[_SensorStream | None] = []
        for i, e in enumerate(errors):
            if e.kind == "bias":
                self.constant[i] = [WORST_SIGN[name] * getattr(e, name) for name in CHANNELS]
            self.streams.append(
                _SensorStream(e, period) if e.kind in ("uniform", "adversarial") else None
            )
        self.random = np.array([s is not None for s in self.streams], dtype=bool)
        self._chunk = np.zeros((b, 0, len(CHANNELS)))
        self._start = 0

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the scenarios ``rows`` (indices into the current batch), in order."""
        self.constant = self.constant[rows]
        self.streams = [self.streams[i] for i in rows]
        self.random = self.random[rows]
        self._chunk = self._chunk[rows]

    def measure(self, k: int, true: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Measured values in period ``k`` (all rows at the same period) for the true ones
        (keys :data:`safeacc.sim.world.CHANNELS`); gap and speeds never below 0."""
        err = self.constant
        if self.random.any():
            if not self._start <= k < self._start + self._chunk.shape[1]:
                self._start = k
                self._chunk = np.zeros((len(self.streams), CHUNK, len(CHANNELS)))
                for i, s in enumerate(self.streams):
                    if s is not None:
                        self._chunk[i] = s.take(CHUNK)
            err = np.where(self.random[:, None], self._chunk[:, k - self._start], err)
        out = {}
        for c, name in enumerate(CHANNELS):
            value = true[name] + err[:, c]
            out[name] = value if name == "ego_accel" else np.maximum(value, 0.0)
        return out


class _LatencyStream:
    """One scenario's random latencies, uniform in [0, latency], in order."""

    def __init__(self, world: World) -> None:
        self.latency = world.latency
        self.rng = np.random.default_rng(world.latency_seed)

    def take(self, count: int) -> np.ndarray:
        # Generator.uniform(0, L) is 0 + (L - 0) * random(): exactly L * random().
        return self.latency * self.rng.random(count)


class BatchActuation:
    """The requests of a batch on their way to the actuator (module docstring).

    ``initial`` [m/s^2]: the request acting before the first one arrives, per scenario.
    """

    def __init__(self, worlds: Sequence[World], period: float, initial: np.ndarray) -> None:
        self.period = period
        b = len(worlds)
        self.latency = np.array([w.latency for w in worlds], dtype=float)
        self.streams = [
            _LatencyStream(w) if w.latency_model == "random" and w.latency > 0.0 else None
            for w in worlds
        ]
        self.random = np.array([s is not None for s in self.streams], dtype=bool)
        # Requests in flight: at most one per period of the largest latency, plus the new.
        size = math.ceil(float(self.latency.max(initial=0.0)) / period) + 2
        self.acting = np.asarray(initial, dtype=float).copy()
        self.delay = np.zeros((b, size))
        self.request = np.zeros((b, size))
        self.count = np.zeros(b, dtype=np.int64)
        self._chunk = np.zeros((b, 0))
        self._start = 0

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the scenarios ``rows`` (indices into the current batch), in order."""
        for name in ("latency", "random", "acting", "delay", "request", "count", "_chunk"):
            setattr(self, name, getattr(self, name)[rows])
        self.streams = [self.streams[i] for i in rows]

    def _delays(self, k: int) -> np.ndarray:
        delay = self.latency
        if self.random.any():
            if not self._start <= k < self._start + self._chunk.shape[1]:
                self._start = k
                self._chunk = np.zeros((len(self.streams), CHUNK))
                for i, s in enumerate(self.streams):
                    if s is not None:
                        self._chunk[i] = s.take(CHUNK)
            delay = np.where(self.random, self._chunk[:, k - self._start], delay)
        return delay

    def period_pieces(self, k: int, request: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """The pieces (input [m/s^2], duration [s]) of period ``k`` for every scenario when
        ``request`` is issued now; durations may be 0 (a piece a scenario does not have)."""
        rows = np.arange(self.count.size)
        delay = self._delays(k)
        has = self.count > 0
        last = self.delay[rows, np.maximum(self.count - 1, 0)]
        delay = np.where(has, np.maximum(delay, last), delay)  # in order
        if np.any(self.count >= self.delay.shape[1]):
            raise RuntimeError("BatchActuation: more requests in flight than periods of latency")
        self.delay[rows, self.count] = delay
        self.request[rows, self.count] = request
        self.count += 1
        dt = self.period
        threshold = dt * ARRIVAL_FRACTION
        t = np.zeros(rows.size)
        arrived = np.zeros(rows.size, dtype=np.int64)
        pieces = []
        for j in range(self.delay.shape[1]):
            arrives = (j < self.count) & (self.delay[:, j] < threshold)
            if not arrives.any():
                break
            later = arrives & (self.delay[:, j] > t)
            pieces.append((self.acting, np.where(later, self.delay[:, j] - t, 0.0)))
            t = np.where(later, self.delay[:, j], t)
            self.acting = np.where(arrives, self.request[:, j], self.acting)
            arrived += arrives
        pieces.append((self.acting, dt - t))
        # Drop what arrived; what is still in flight is dt closer.
        index = np.arange(self.delay.shape[1])[None, :] + arrived[:, None]
        inside = index < self.count[:, None]
        index = np.minimum(index, self.delay.shape[1] - 1)
        self.delay = np.where(
            inside, np.maximum(np.take_along_axis(self.delay, index, 1) - dt, 0.0), 0.0
        )
        self.request = np.where(inside, np.take_along_axis(self.request, index, 1), 0.0)
        self.count -= arrived
        return [(u, d) for u, d in pieces if np.any(d > 0.0)]


class _PerPeriod:
    """One value per scenario and period: a constant, or for the scenarios with a stream
    (``take(start, count)``: its values of periods start..start+count-1, asked in order)
    the stream's, :data:`CHUNK` periods at a time."""

    def __init__(self, constant: np.ndarray, streams: list[_LagStream | _GradeStream | None]):
        self.constant = constant
        self.streams = streams
        self.varying = np.array([s is not None for s in streams], dtype=bool)
        self._chunk = np.zeros((len(streams), 0))
        self._start = 0

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the scenarios ``rows`` (indices into the current batch), in order."""
        self.constant = self.constant[rows]
        self.streams = [self.streams[i] for i in rows]
        self.varying = self.varying[rows]
        self._chunk = self._chunk[rows]

    def at(self, k: int) -> np.ndarray:
        """Every scenario's value in period ``k`` (all rows at the same period)."""
        if not self.varying.any():
            return self.constant
        if not self._start <= k < self._start + self._chunk.shape[1]:
            self._start = k
            self._chunk = np.zeros((len(self.streams), CHUNK))
            for i, s in enumerate(self.streams):
                if s is not None:
                    self._chunk[i] = s.take(k, CHUNK)
        return np.where(self.varying, self._chunk[:, k - self._start], self.constant)


class _LagStream:
    """One scenario's lag per period: drawn (``random``, :class:`safeacc.sim.world.Lags`' one
    draw per period, in order) or given (``sequence``, the last value held)."""

    def __init__(self, lag: LagModel) -> None:
        self.lag = lag
        self.rng = np.random.default_rng(lag.seed)
        self.values = np.asarray(lag.values, dtype=float)

    def take(self, start: int, count: int) -> np.ndarray:
        m = self.lag
        if m.kind == "random":
            # Generator.uniform(lo, hi) is lo + (hi - lo) * random(), one double per call.
            return m.low + (m.high - m.low) * self.rng.random(count)
        periods = np.arange(start, start + count)
        return self.values[np.minimum(periods, self.values.size - 1)]


class BatchLags:
    """The true actuator lags of a batch (module docstring); ``model_lag`` [s] is the
    lag of a World without one (``vehicle.actuator_lag``)."""

    def __init__(self, worlds: Sequence[World], model_lag: float) -> None:
        lags = [w.lag for w in worlds]
        self.direction = np.array([m is not None and m.kind == "direction" for m in lags])
        self.rise = np.array([m.rise if m is not None else math.nan for m in lags], dtype=float)
        self.fall = np.array([m.fall if m is not None else math.nan for m in lags], dtype=float)
        constant = np.array([w.actuator_lag or model_lag for w in worlds], dtype=float)
        streams: list[_LagStream | _GradeStream | None] = [
            _LagStream(m) if m is not None and m.kind in ("random", "sequence") else None
            for m in lags
        ]
        self._period = _PerPeriod(constant, streams)

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the scenarios ``rows`` (indices into the current batch), in order."""
        self.direction, self.rise, self.fall = (
            self.direction[rows],
            self.rise[rows],
            self.fall[rows],
        )
        self._period.keep(rows)

    def period(self, k: int) -> np.ndarray:
        """[s]: every scenario's lag in period ``k`` (a direction lag's: nan, see :meth:`piece`)."""
        return np.where(self.direction, math.nan, self._period.at(k))

    def piece(self, period: np.ndarray, actuator: np.ndarray, applied: np.ndarray) -> np.ndarray:
        """[s]: the lags of a piece of constant input, the actuator state going from
        ``actuator`` towards ``applied`` [m/s^2] (the input limited to the vehicle), in a
        period whose lags are ``period`` (:meth:`period`)."""
        moving = np.where(applied > actuator, self.rise, self.fall)
        return np.where(self.direction, moving, period)

    def piece_of(self, row: int, period: float, actuator: float, applied: float) -> float:
        """:meth:`piece` of the scenario ``row`` alone (the one-by-one collision replay)."""
        if not self.direction[row]:
            return period
        return float(self.rise[row] if applied > actuator else self.fall[row])


class _GradeStream:
    """One scenario's switching grade: :class:`safeacc.sim.world.Grades`' draws in its order
    (the first grade, the first gap, then a grade and a gap at each switch)."""

    def __init__(self, road: Road, period: float) -> None:
        self.road = road
        self.period = period
        self.rng = np.random.default_rng(road.seed)
        self.grade = self._draw()
        self.next = float(self.rng.exponential(road.switch_time))

    def _draw(self) -> float:
        return float(self.rng.uniform(self.road.grade_low, self.road.grade_high))

    def take(self, start: int, count: int) -> np.ndarray:
        times = np.arange(start, start + count) * self.period  # the floats k * dt of simulate
        out = np.empty(count)
        i = 0
        while i < count:
            j = int(np.searchsorted(times, self.next, side="left"))  # the first t >= next
            out[i:j] = grade_accel(self.grade)
            if j >= count:
                break
            while times[j] >= self.next:
                self.grade = self._draw()
                self.next += float(self.rng.exponential(self.road.switch_time))
            i = j
        return out


class BatchRoads:
    """The roads of a batch (module docstring): each scenario's grade per period and the
    deceleration its brakes deliver; ``max_brake`` [m/s^2] is the vehicle's."""

    def __init__(self, roads: Sequence[Road], period: float, max_brake: float) -> None:
        self.brake = np.array(
            [max_brake if r.friction is None else min(max_brake, r.friction) for r in roads],
            dtype=float,
        )
        """[m/s^2]: min(vehicle.max_brake, friction), :meth:`safeacc.core.model.Plant.limit`'s."""
        constant = np.array([grade_accel(r.grade_low) for r in roads], dtype=float)
        streams: list[_LagStream | _GradeStream | None] = [
            _GradeStream(r, period) if r.grade_low < r.grade_high else None for r in roads
        ]
        self._grade = _PerPeriod(constant, streams)

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the scenarios ``rows`` (indices into the current batch), in order."""
        self.brake = self.brake[rows]
        self._grade.keep(rows)

    def grade(self, k: int) -> np.ndarray:
        """[m/s^2]: what every scenario's grade adds to the acceleration in period ``k``."""
        return self._grade.at(k)
