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

Every scenario's random numbers come from its own World's seeds, never from its position
in the batch, so a scenario's result does not depend on what else is in the batch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from safeacc.sim.world import CHANNELS, WORST_SIGN, SensorError, World

CHUNK = 64
"""Periods of random sensor errors / latencies drawn per scenario at a time."""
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
