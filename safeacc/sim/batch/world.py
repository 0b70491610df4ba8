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

The rows need not be at the same period: every method that takes the period ``k`` takes
one per row too (an array), and :meth:`extend` appends rows built for new scenarios (a
fresh object of the same class), at their period 0.  The vector environment
(:mod:`safeacc.learn.vec_env`) runs each row in its own episode that way; the batched
simulator passes one ``k`` for all rows and never extends.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

import numpy as np

from safeacc.sim.world import CHANNELS, WORST_SIGN, LagModel, Road, SensorError, World, grade_accel

CHUNK = 64
"""Periods of random sensor errors / latencies / lags / grades drawn per scenario at a time."""
REFILL_ROWS = 256
"""Rows a :class:`Window` refills per call of its fill, so that the fill's temporaries
(a few tables of rows x :data:`CHUNK` values) stay small whatever the batch."""
ARRIVAL_FRACTION = 1.0 - 1e-9
"""A request arrives within the period when its delay is below this fraction of the
period (safeacc.sim.world.Actuation)."""


class Window:
    """Per row, the values of :attr:`width` consecutive periods of that row's stream
    (``fill(row, start)``: the values of periods start .. start + width - 1, asked in
    order), refilled when the row's period leaves its window.  Rows may be at different
    periods; rows at the same period are refilled at the same periods, every
    :attr:`width` of them from period 0.  The values' table (rows x width x shape, 8
    bytes each) is allocated at the first :meth:`at`: a stream no row of the batch has
    (the default world's sensor errors, latencies, lags, grades) costs no memory."""

    def __init__(self, rows: int, shape: tuple[int, ...] = (), width: int = CHUNK) -> None:
        self.width = width
        self.shape = shape
        self.start = np.full(rows, -width, dtype=np.int64)
        """Each row's first period in :attr:`data` (-width: none yet)."""
        self.data: np.ndarray | None = None
        """The rows' values (None until the first :meth:`at`)."""

    def _table(self) -> np.ndarray:
        if self.data is None:
            self.data = np.zeros((self.start.size, self.width, *self.shape))
        return self.data

    def keep(self, rows: np.ndarray) -> None:
        """Keep only ``rows`` (indices into the current rows), in that order."""
        self.start = self.start[rows]
        if self.data is not None:
            self.data = self.data[rows]

    def extend(self, other: Window) -> None:
        """Append ``other``'s rows."""
        if self.data is not None or other.data is not None:
            self.data = np.concatenate([self._table(), other._table()])
        self.start = np.concatenate([self.start, other.start])

    def at(
        self,
        k: int | np.ndarray,
        fill: Callable[[np.ndarray, np.ndarray], np.ndarray],
        rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """Every row's value in its period ``k`` (one for all rows, or one per row),
        refilling the windows of the rows (only those of the mask ``rows``, if given)
        that do not hold it, :data:`REFILL_ROWS` rows a call of ``fill(rows, starts)``
        (the values of the periods starts[i] .. starts[i] + width - 1 of row rows[i],
        stacked; :func:`per_row` makes one from a fill of one row); a row without a
        window gives zeros (never filled)."""
        k = np.broadcast_to(np.asarray(k, dtype=np.int64), self.start.shape)
        stale = (k < self.start) | (k >= self.start + self.width)
        if rows is not None:
            stale &= rows
        data = self._table()
        refill = np.flatnonzero(stale)
        for first in range(0, refill.size, REFILL_ROWS):  # bounded temporaries
            rows_now = refill[first : first + REFILL_ROWS]
            data[rows_now] = fill(rows_now, k[rows_now])
            self.start[rows_now] = k[rows_now]
        at = np.clip(k - self.start, 0, self.width - 1)
        return data[np.arange(k.size), at]


def per_row(
    fill: Callable[[int, int], np.ndarray],
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A :meth:`Window.at` fill from ``fill(row, start)``, one row's window at a time (the
    streams whose random draws are each row's own, in order)."""
    return lambda rows, starts: np.stack(
        [fill(int(r), int(k)) for r, k in zip(rows, starts, strict=True)]
    )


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


S = TypeVar("S")


class _Streamed(Generic[S]):
    """Per scenario a constant, or a stream of per-period values (``streams[i]``, None for
    the constant ones: ``varying`` False) read through a :class:`Window`; the rows are
    kept and appended together (:class:`BatchSensors`, :class:`_PerPeriod`)."""

    def __init__(
        self, constant: np.ndarray, streams: list[S | None], shape: tuple[int, ...] = ()
    ) -> None:
        self.constant = constant
        self.streams = streams
        self.varying = np.array([s is not None for s in streams], dtype=bool)
        self._window = Window(len(streams), shape)

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the scenarios ``rows`` (indices into the current batch), in order."""
        self.constant = self.constant[rows]
        self.streams = [self.streams[i] for i in rows]
        self.varying = self.varying[rows]
        self._window.keep(rows)

    def extend(self, other: _Streamed[S]) -> None:
        """Append the scenarios of ``other`` (a fresh one, at their period 0)."""
        self.constant = np.concatenate([self.constant, other.constant])
        self.streams = self.streams + other.streams
        self.varying = np.concatenate([self.varying, other.varying])
        self._window.extend(other._window)


class BatchSensors(_Streamed["_SensorStream"]):
    """The measurement channels of a batch (module docstring)."""

    def __init__(self, errors: Sequence[SensorError], period: float) -> None:
        self.period = period
        constant = np.zeros((len(errors), len(CHANNELS)))
        streams: list[_SensorStream | None] = []
        for i, e in enumerate(errors):
            if e.kind == "bias":
                constant[i] = [WORST_SIGN[name] * getattr(e, name) for name in CHANNELS]
            streams.append(
                _SensorStream(e, period) if e.kind in ("uniform", "adversarial") else None
            )
        super().__init__(constant, streams, (len(CHANNELS),))

    def _take(self, row: int, start: int) -> np.ndarray:
        stream = self.streams[row]
        assert stream is not None and stream.k == start  # asked in order
        return stream.take(CHUNK)

    def measure(self, k: int | np.ndarray, true: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Measured values in period ``k`` (one for all rows, or one per row) for the true
        ones (keys :data:`safeacc.sim.world.CHANNELS`); gap and speeds never below 0."""
        err = self.constant
        if self.varying.any():
            chunk = self._window.at(k, per_row(self._take), self.varying)
            err = np.where(self.varying[:, None], chunk, err)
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
        self._window = Window(b)

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the scenarios ``rows`` (indices into the current batch), in order."""
        for name in ("latency", "random", "acting", "delay", "request", "count"):
            setattr(self, name, getattr(self, name)[rows])
        self.streams = [self.streams[i] for i in rows]
        self._window.keep(rows)

    def extend(self, other: BatchActuation) -> None:
        """Append the scenarios of ``other`` (a fresh BatchActuation, at their period 0);
        the requests in flight are kept in the wider of the two tables."""
        width = max(self.delay.shape[1], other.delay.shape[1])
        for name in ("delay", "request"):
            parts = [getattr(x, name) for x in (self, other)]
            parts = [np.pad(p, ((0, 0), (0, width - p.shape[1]))) for p in parts]
            setattr(self, name, np.concatenate(parts))
        for name in ("latency", "random", "acting", "count"):
            setattr(self, name, np.concatenate([getattr(self, name), getattr(other, name)]))
        self.streams = self.streams + other.streams
        self._window.extend(other._window)

    def _take(self, row: int, start: int) -> np.ndarray:
        stream = self.streams[row]
        assert stream is not None
        return stream.take(CHUNK)

    def _delays(self, k: int | np.ndarray) -> np.ndarray:
        delay = self.latency
        if self.random.any():
            drawn = self._window.at(k, per_row(self._take), self.random)
            delay = np.where(self.random, drawn, delay)
        return delay

    def period_pieces(
        self, k: int | np.ndarray, request: np.ndarray
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """The pieces (input [m/s^2], duration [s]) of period ``k`` (one for all rows, or
        one per row) for every scenario when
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


class _PerPeriod(_Streamed["_LagStream | _GradeStream"]):
    """One value per scenario and period: a constant, or for the scenarios with a stream
    (``take(start, count)``: its values of periods start..start+count-1, asked in order)
    the stream's, :data:`CHUNK` periods at a time."""

    def _take(self, row: int, start: int) -> np.ndarray:
        stream = self.streams[row]
        assert stream is not None
        return stream.take(start, CHUNK)

    def at(self, k: int | np.ndarray) -> np.ndarray:
        """Every scenario's value in period ``k`` (one for all rows, or one per row)."""
        if not self.varying.any():
            return self.constant
        values = self._window.at(k, per_row(self._take), self.varying)
        return np.where(self.varying, values, self.constant)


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

    def extend(self, other: BatchLags) -> None:
        """Append the scenarios of ``other`` (a fresh BatchLags, at their period 0)."""
        for name in ("direction", "rise", "fall"):
            setattr(self, name, np.concatenate([getattr(self, name), getattr(other, name)]))
        self._period.extend(other._period)

    def period(self, k: int | np.ndarray) -> np.ndarray:
        """[s]: every scenario's lag in period ``k`` (one for all rows, or one per row; a
        direction lag's: nan, see :meth:`piece`)."""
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

    def extend(self, other: BatchRoads) -> None:
        """Append the scenarios of ``other`` (a fresh BatchRoads, at their period 0)."""
        self.brake = np.concatenate([self.brake, other.brake])
        self._grade.extend(other._grade)

    def grade(self, k: int | np.ndarray) -> np.ndarray:
        """[m/s^2]: what every scenario's grade adds to the acceleration in period ``k``
        (one for all rows, or one per row)."""
        return self._grade.at(k)
