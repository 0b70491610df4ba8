"""Lead-vehicle scenarios (paper section 3): what the car ahead does, and the start state.

* :func:`sinusoid`: nominal conditions, v_a(t) = A sin(2 pi t / T) + 12 m/s.
* :func:`sudden_brake`: out of nominal conditions; the same sinusoid until
  ``brake_time`` (default the second speed peak, 1.25 T), then the lead brakes at
  ``brake_rate`` until it stops, and stays stopped.  The ego is not told.
* :func:`from_profile` / :func:`from_csv`: any non-negative lead speed profile, for
  instance the drive cycles in ``shared/data/drive-cycles`` (``time_s,speed_mps``),
  linearly interpolated.
* :func:`with_instant_stop`: the lead stops dead at a given time (an accident).

The paper starts every run with the ego at rest 10 m behind the lead; so do these.
numpy is imported by :func:`from_profile`, its only user, so the proofs (which import
:data:`INITIAL_GAP`) load no numpy.
"""

from __future__ import annotations

import bisect
import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from safeacc.sim.files import MIB, InputError, read_text

if TYPE_CHECKING:
    import numpy as np

INITIAL_GAP = 10.0
"""[m], paper section 3."""
BASE_SPEED = 12.0
"""[m/s], the sinusoid's mean."""
MAX_DURATION = 86_400.0
"""[s]: the longest scenario accepted (a day; a run keeps one row per control period)."""
MAX_CSV_BYTES = 4 * MIB
"""The largest lead-profile CSV read (the longest shipped drive cycle is 28 kB)."""
MAX_PROFILE_SAMPLES = 100_000
"""The most samples a lead profile may have (27.8 hours at 1 Hz)."""


class ScenarioError(InputError):
    """A scenario's parameters or profile are invalid; the message says which."""


@dataclass(frozen=True)
class Scenario:
    """A lead-vehicle trajectory plus the ego's start state.

    Subclasses implement :meth:`lead`.  Times in s from the start, positions in m from
    the lead's start position, speeds in m/s, accelerations in m/s^2.
    """

    name: str
    duration: float
    """Length of the run [s]."""
    kind: str = "profile"
    """"nominal", "out_of_nominal" or "profile"."""
    amplitude: float | None = None
    """A [m/s] of a sinusoid scenario."""
    period: float | None = None
    """T [s] of a sinusoid scenario."""
    brake_rate: float | None = None
    """[m/s^2] of a sudden-brake scenario."""
    initial_gap: float = INITIAL_GAP
    """[m]."""
    initial_ego_speed: float = 0.0
    """[m/s]."""
    initial_ego_accel: float = 0.0
    """[m/s^2]."""

    def lead(self, t: float) -> tuple[float, float, float]:
        """(position [m], speed [m/s], acceleration [m/s^2]) of the lead at time ``t`` [s]."""
        raise NotImplementedError

    def lead_index(self, t: float) -> int:
        """Which car is the lead at ``t`` [s]: 0 for a scenario with one lead; a scenario
        whose lead changes (:class:`safeacc.acc.scenarios.Traffic`) counts the changes,
        as a radar's object id does (bus-sim's LeadObject ``TrackId``)."""
        return 0

    def describe(self) -> dict[str, object]:
        """The scenario's identity, as stored in metrics records."""
        return {
            "kind": self.kind,
            "amplitude": self.amplitude,
            "period": self.period,
            "brake_rate": self.brake_rate,
            "name": self.name,
        }


def _check_positive(name: str, value: float) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ScenarioError(f"{name} must be a positive number, got {value!r}")
    return float(value)


def _check_duration(name: str, value: float) -> float:
    """``value`` [s] if it is positive and at most :data:`MAX_DURATION`."""
    if _check_positive(name, value) > MAX_DURATION:
        raise ScenarioError(f"{name}: {value!r} s is over the limit of {MAX_DURATION:g} s")
    return float(value)


def _check_start(initial_gap: float, initial_ego_speed: float) -> None:
    _check_positive("initial_gap", initial_gap)
    if not (math.isfinite(initial_ego_speed) and initial_ego_speed >= 0.0):
        raise ScenarioError(f"initial_ego_speed must be >= 0, got {initial_ego_speed!r}")


@dataclass(frozen=True)
class Sinusoid(Scenario):
    """v_a(t) = A sin(2 pi t / T) + base (nominal conditions)."""

    base_speed: float = BASE_SPEED

    def lead(self, t: float) -> tuple[float, float, float]:
        a, w = self.amplitude or 0.0, 2.0 * math.pi / (self.period or 1.0)
        pos = self.base_speed * t + a / w * (1.0 - math.cos(w * t))
        return pos, max(self.base_speed + a * math.sin(w * t), 0.0), a * w * math.cos(w * t)


@dataclass(frozen=True)
class SuddenBrake(Sinusoid):
    """The sinusoid until ``brake_time``, then braking at ``brake_rate`` to a stop."""

    brake_time: float = 0.0

    def lead(self, t: float) -> tuple[float, float, float]:
        if t <= self.brake_time:
            return Sinusoid.lead(self, t)
        pos_b, speed_b, _ = Sinusoid.lead(self, self.brake_time)
        rate = self.brake_rate or 0.0
        t_stop = speed_b / rate
        if t - self.brake_time >= t_stop:  # stopped: exactly 0, never a rounding below
            return pos_b + 0.5 * speed_b * t_stop, 0.0, 0.0
        dt = t - self.brake_time
        speed = max(speed_b - rate * dt, 0.0)
        return pos_b + speed_b * dt - 0.5 * rate * dt * dt, speed, -rate


@dataclass(frozen=True)
class Profile(Scenario):
    """A sampled speed profile, linearly interpolated; held at its last value."""

    times: tuple[float, ...] = field(default=(), repr=False)
    speeds: tuple[float, ...] = field(default=(), repr=False)
    positions: tuple[float, ...] = field(default=(), repr=False)
    """Cumulative distance [m] at each sample (exact for the linear interpolation)."""

    def lead(self, t: float) -> tuple[float, float, float]:
        ts, vs, ps = self.times, self.speeds, self.positions
        if t >= ts[-1]:
            return ps[-1] + vs[-1] * (t - ts[-1]), vs[-1], 0.0
        i = max(bisect.bisect_right(ts, t) - 1, 0)
        h = ts[i + 1] - ts[i]
        slope = (vs[i + 1] - vs[i]) / h
        dt = t - ts[i]
        return ps[i] + vs[i] * dt + 0.5 * slope * dt * dt, vs[i] + slope * dt, slope


@dataclass(frozen=True)
class InstantStop(Scenario):
    """Another scenario whose lead stops dead at ``stop_time`` (an accident)."""

    base: Scenario | None = None
    stop_time: float = 0.0

    def lead(self, t: float) -> tuple[float, float, float]:
        assert self.base is not None
        if t < self.stop_time:
            return self.base.lead(t)
        return self.base.lead(self.stop_time)[0], 0.0, 0.0


def sinusoid(
    amplitude: float,
    period: float,
    base_speed: float = BASE_SPEED,
    duration: float = 100.0,
    initial_gap: float = INITIAL_GAP,
    initial_ego_speed: float = 0.0,
) -> Sinusoid:
    """Nominal scenario: v_a = A sin(2 pi t / T) + base_speed [m/s], for ``duration`` s."""
    _check_positive("period", period)
    _check_duration("duration", duration)
    _check_start(initial_gap, initial_ego_speed)
    if not (math.isfinite(amplitude) and 0.0 <= amplitude <= base_speed):
        raise ScenarioError(
            f"amplitude must be in [0, base_speed={base_speed}] so the lead never reverses, "
            f"got {amplitude!r}"
        )
    return Sinusoid(
        name=f"sinusoid A={amplitude:g} T={period:g}",
        duration=float(duration),
        kind="nominal",
        amplitude=float(amplitude),
        period=float(period),
        initial_gap=float(initial_gap),
        initial_ego_speed=float(initial_ego_speed),
        base_speed=float(base_speed),
    )


def sudden_brake(
    amplitude: float,
    period: float,
    brake_rate: float,
    brake_time: float | None = None,
    base_speed: float = BASE_SPEED,
    duration: float | None = None,
    initial_gap: float = INITIAL_GAP,
    initial_ego_speed: float = 0.0,
) -> SuddenBrake:
    """Out-of-nominal scenario: the sinusoid, then braking at ``brake_rate`` [m/s^2] to a stop.

    ``brake_time`` [s] defaults to the second speed peak, 1.25 T; ``duration`` [s] to
    ``brake_time`` + 30 s, long enough for both cars to come to rest.
    """
    base = sinusoid(amplitude, period, base_speed, 1.0, initial_gap, initial_ego_speed)
    rate = _check_positive("brake_rate", brake_rate)
    t_b = 1.25 * period if brake_time is None else brake_time
    if not (math.isfinite(t_b) and t_b >= 0.0):
        raise ScenarioError(f"brake_time must be >= 0, got {brake_time!r}")
    total = _check_duration("duration", t_b + 30.0 if duration is None else duration)
    return SuddenBrake(
        name=f"sudden brake A={amplitude:g} T={period:g} rate={rate:g}",
        duration=float(total),
        kind="out_of_nominal",
        amplitude=base.amplitude,
        period=base.period,
        brake_rate=rate,
        initial_gap=base.initial_gap,
        initial_ego_speed=base.initial_ego_speed,
        base_speed=base.base_speed,
        brake_time=float(t_b),
    )


def from_profile(
    time_s: Sequence[float] | np.ndarray,
    speed_mps: Sequence[float] | np.ndarray,
    initial_gap: float = INITIAL_GAP,
    initial_ego_speed: float = 0.0,
    name: str = "profile",
    initial_ego_accel: float = 0.0,
    origin: tuple[str, Sequence[int]] | None = None,
) -> Profile:
    """A scenario from any non-negative lead speed profile (times in s, speeds in m/s).

    Times must be finite and strictly increasing (they are shifted to start at 0), the
    profile at most :data:`MAX_DURATION` long with at most :data:`MAX_PROFILE_SAMPLES`
    samples; speeds finite and non-negative.  Raises :class:`ScenarioError` naming the
    sample, or, with ``origin`` = (file, line of each sample), the file and line.
    """
    import numpy as np  # (module docstring)

    t = np.asarray(time_s, dtype=float).ravel()
    v = np.asarray(speed_mps, dtype=float).ravel()

    def at(i: int, label: str) -> str:
        if origin is None:
            return f"{name}: {label}[{i}]"
        return f"{origin[0]}:{origin[1][i]}: {label}"

    where = name if origin is None else origin[0]
    if t.size != v.size:
        raise ScenarioError(f"{where}: {t.size} times but {v.size} speeds")
    if t.size < 2:
        raise ScenarioError(f"{where}: a profile needs at least 2 samples, got {t.size}")
    if t.size > MAX_PROFILE_SAMPLES:
        raise ScenarioError(
            f"{where}: {t.size:,} samples, over the limit of {MAX_PROFILE_SAMPLES:,}"
        )
    for label, arr in (("time_s", t), ("speed_mps", v)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ScenarioError(f"{at(bad[0], label)} is not finite ({float(arr[bad[0]])!r})")
    neg = np.flatnonzero(v < 0.0)
    if neg.size:
        raise ScenarioError(f"{at(neg[0], 'speed_mps')} = {float(v[neg[0]])!r} is negative")
    step = np.diff(t)
    nonincr = np.flatnonzero(step <= 0.0)
    if nonincr.size:
        i = nonincr[0] + 1
        raise ScenarioError(
            f"{at(i, 'time_s')} = {float(t[i])!r} after {float(t[i - 1])!r}: times must be "
            "strictly increasing"
        )
    _check_start(initial_gap, initial_ego_speed)
    t = t - t[0]
    if t[-1] > MAX_DURATION:
        raise ScenarioError(
            f"{where}: the profile lasts {t[-1]:g} s, over the limit of {MAX_DURATION:g} s"
        )
    positions = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * step)])
    return Profile(
        name=name,
        duration=float(t[-1]),
        kind="profile",
        initial_gap=float(initial_gap),
        initial_ego_speed=float(initial_ego_speed),
        initial_ego_accel=float(initial_ego_accel),
        times=tuple(t.tolist()),
        speeds=tuple(v.tolist()),
        positions=tuple(positions.tolist()),
    )


CSV_HEADER = ("time_s", "speed_mps")


def from_csv(
    path: str | Path, initial_gap: float = INITIAL_GAP, initial_ego_speed: float = 0.0
) -> Profile:
    """A scenario from a CSV file with header ``time_s,speed_mps`` (SI units).

    Raises :class:`ScenarioError` naming the file (and the line) for a missing file, a
    folder, a file over :data:`MAX_CSV_BYTES` or with more than
    :data:`MAX_PROFILE_SAMPLES` rows, a binary file, a missing or wrong header, an
    empty file, a malformed number or an invalid profile.
    """
    path = Path(path)
    try:
        text = read_text(path, "a lead-profile CSV (time_s,speed_mps)", MAX_CSV_BYTES)
    except InputError as exc:
        raise ScenarioError(str(exc)) from None
    times: list[float] = []
    speeds: list[float] = []
    lines: list[int] = []
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader, None)
        if header is None:
            raise ScenarioError(f"{path}: the file is empty (expected header time_s,speed_mps)")
        if tuple(h.strip() for h in header) != CSV_HEADER:
            raise ScenarioError(
                f"{path}:1: header must be time_s,speed_mps, got {','.join(header)[:80]!r}"
            )
        for row in reader:
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != 2:
                raise ScenarioError(f"{path}:{reader.line_num}: expected 2 columns, got {len(row)}")
            if len(times) == MAX_PROFILE_SAMPLES:
                raise ScenarioError(
                    f"{path}:{reader.line_num}: more than {MAX_PROFILE_SAMPLES:,} samples, the "
                    "limit of a lead profile"
                )
            try:
                times.append(float(row[0]))
                speeds.append(float(row[1]))
                lines.append(reader.line_num)
            except ValueError as exc:
                raise ScenarioError(f"{path}:{reader.line_num}: {exc}") from None
    except csv.Error as exc:
        raise ScenarioError(f"{path}:{reader.line_num}: not CSV ({exc})") from None
    if not times:
        raise ScenarioError(f"{path}: no data rows after the header")
    return from_profile(
        times, speeds, initial_gap, initial_ego_speed, name=path.stem, origin=(str(path), lines)
    )


def with_instant_stop(scenario: Scenario, stop_time: float) -> InstantStop:
    """``scenario`` with the lead stopping dead at ``stop_time`` [s] and staying stopped."""
    if not (math.isfinite(stop_time) and 0.0 <= stop_time <= scenario.duration):
        raise ScenarioError(
            f"stop_time must be in [0, duration={scenario.duration}], got {stop_time!r}"
        )
    # The base's Scenario fields passed on one by one, not dataclasses.replace: that would
    # return the base's own class, and this is an InstantStop around it.  (Keyword calls
    # elsewhere, e.g. core.hybrid's UncertaintyParams or monitor.loop's PeriodRecord, share
    # only this shape.)
    return InstantStop(
        name=f"{scenario.name} + instant stop at {stop_time:g} s",
        duration=scenario.duration,
        kind=scenario.kind,
        amplitude=scenario.amplitude,
        period=scenario.period,
        brake_rate=scenario.brake_rate,
        initial_gap=scenario.initial_gap,
        initial_ego_speed=scenario.initial_ego_speed,
        initial_ego_accel=scenario.initial_ego_accel,
        base=scenario,
        stop_time=float(stop_time),
    )
