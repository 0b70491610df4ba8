"""Families of lead behaviours for falsification, each a point of the unit cube -> a Scenario.

A family has named parameters with bounds (:class:`Param`).  A point x of the unit cube
[0, 1]^n (what random sampling draws and what CMA-ES searches over) decodes to
physical values; :class:`ScenarioSpec` holds those values, the ego's start state and
where they came from (seed, index, x), and rebuilds the exact
:class:`safeacc.sim.scenarios.Scenario` from them alone, so a spec written as JSON
replays bit for bit.

Families (times in s, speeds in m/s, accelerations in m/s^2; every lead speed stays
in [0, ``MAX_LEAD_SPEED``], so the lead never reverses):

* ``sinusoid``: v = base + A sin(2 pi t / T + phase), A <= base and base + A <= 40,
  T from 2 s.
* ``piecewise``: six segments of constant acceleration in [-10, 5], 0.5-12 s each.
* ``stop_and_go``: cruise, brake to a stop, stand, accelerate back, repeated.
* ``cruise_brake``: cruise, then brake (0.5-30 m/s^2) to a lower speed or a stop.
* ``cut_in``: a steady lead; at ``cut_time`` another car appears ``cut_back`` m behind
  it (so closer to the ego) at its own speed, then accelerates or brakes.  The cut-in
  instant is on the control-period grid so the simulator sees the jump at a sample.
* ``drive_cycle``: a 30-180 s window of a recorded drive cycle (the samples are
  embedded in the spec, so a replay needs no data file).

Every family also has an *event*: none, a brake to a stop at 1-30 m/s^2, or an
instant stop (an accident), ``event_time`` s after its origin (the start, or the cut-in
for ``cut_in``), anywhere up to ``STOP_TAIL`` before the end of the run.
The start state is drawn inside the Hybrid Controller's invariant: a gap of 2-120 m,
an acceleration in [-3, 3] and an ego speed below v_max(gap, acceleration) and the
road limit (``mpc.max_speed``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.core import hybrid
from safeacc.core.config import Config
from safeacc.sim import scenarios
from safeacc.sim.batch.leads import lead_grid, profile_grid
from safeacc.sim.scenarios import Scenario, ScenarioError

MAX_LEAD_SPEED = 40.0
"""[m/s]: the piecewise families saturate the lead speed here (and at 0)."""
BASE_DURATION = 60.0
"""[s]: length of a parametric scenario before any event's stopping tail."""
STOP_TAIL = 15.0
"""[s]: a run lasts at least this long after the lead has stopped."""
EVENTS = ("none", "brake", "stop")
MIN_KNOT_SPACING = 1e-9
"""[s]: profile knots closer than this are merged."""


@dataclass(frozen=True)
class Param:
    """One parameter: ``low`` + x (``high`` - ``low``), or a choice when ``choices`` is set."""

    name: str
    low: float
    high: float
    unit: str = ""
    choices: tuple[str, ...] = ()

    def decode(self, x: float) -> float | str:
        """The value at unit coordinate ``x`` in [0, 1]."""
        if not (math.isfinite(x) and 0.0 <= x <= 1.0):
            raise ScenarioError(f"{self.name}: unit coordinate must be in [0, 1], got {x!r}")
        if self.choices:
            return self.choices[min(int(x * len(self.choices)), len(self.choices) - 1)]
        return self.low + x * (self.high - self.low)


@dataclass(frozen=True)
class Cycle:
    """A drive cycle: 1 Hz (or any) samples of the lead speed."""

    name: str
    time_s: tuple[float, ...]
    speed_mps: tuple[float, ...]


def load_cycles(folder: str | Path) -> tuple[Cycle, ...]:
    """Every ``*.csv`` (``time_s,speed_mps``) of ``folder``, sorted by name."""
    paths = sorted(Path(folder).glob("*.csv"))
    if not paths:
        raise FileNotFoundError(f"no *.csv drive cycles in {folder}")
    out = []
    for path in paths:
        prof = scenarios.from_csv(path)
        out.append(Cycle(path.stem, prof.times, prof.speeds))
    return tuple(out)


@dataclass(frozen=True)
class Context:
    """What decoding needs beyond x: the configuration (v_max, period) and the cycles."""

    config: Config
    cycles: tuple[Cycle, ...] = ()
    world: tuple[Param, ...] = ()
    """The world's coordinates (:func:`safeacc.falsify.worlds.params`: the declared
    bounds, drawn per scenario), () for the model's own world."""


@dataclass(frozen=True)
class Start:
    """The ego's start state."""

    gap: float
    """[m]."""
    speed: float
    """[m/s]."""
    accel: float
    """[m/s^2]."""


START_PARAMS = (
    Param("start_gap", 2.0, 120.0, "m"),
    Param("start_accel", -3.0, 3.0, "m/s^2"),
    Param("start_speed_fraction", 0.0, 0.99, "of min(v_max, road limit)"),
)
EVENT_PARAMS = (
    Param("event", 0.0, 1.0, choices=EVENTS),
    Param("event_time", 0.0, 1.0, "s; the unit coordinate spans the run (see decode)"),
    Param("brake_rate", 1.0, 30.0, "m/s^2"),
)


def decode_start(values: Mapping[str, float | str], config: Config) -> Start:
    """A start state inside the invariant: speed = fraction * min(v_max(gap, a), road limit)."""
    gap, accel = float(values["start_gap"]), float(values["start_accel"])
    limit = hybrid.measured_vmax(hybrid.DecisionParams.from_config(config), gap, 0.0, accel)
    speed = float(values["start_speed_fraction"]) * min(limit, config.mpc.max_speed)
    return Start(gap=gap, speed=speed, accel=accel)


# --- lead trajectories the families are made of -------------------------------------


@dataclass(frozen=True)
class PhasedSinusoid(Scenario):
    """v = base + A sin(w t + phase), A <= base (never negative)."""

    base_speed: float = 0.0
    phase: float = 0.0

    def lead(self, t: float) -> tuple[float, float, float]:
        a, w, phi = self.amplitude or 0.0, 2.0 * math.pi / (self.period or 1.0), self.phase
        pos = self.base_speed * t + a / w * (math.cos(phi) - math.cos(w * t + phi))
        speed = max(self.base_speed + a * math.sin(w * t + phi), 0.0)
        return pos, speed, a * w * math.cos(w * t + phi)

    def lead_grid(self, t: np.ndarray) -> np.ndarray:
        """:meth:`lead` at the instants ``t`` [s] (:func:`safeacc.sim.batch.leads.lead_grid`)."""
        a, w, phi = self.amplitude or 0.0, 2.0 * math.pi / (self.period or 1.0), self.phase
        out = np.empty((t.size, 3))
        out[:, 0] = self.base_speed * t + a / w * (math.cos(phi) - np.cos(w * t + phi))
        out[:, 1] = np.maximum(self.base_speed + a * np.sin(w * t + phi), 0.0)
        out[:, 2] = a * w * np.cos(w * t + phi)
        return out


# Alike in shape only: a base scenario and an event as sim.scenarios.InstantStop, and in
# lead_grid the formulas of sim.batch.leads' sudden brake, but this lead's own (a missing
# rate is 1, no clip at 0), as its scalar lead has them.
@dataclass(frozen=True)
class BrakeToStop(Scenario):
    """``base`` until ``brake_time``, then braking at ``brake_rate`` to a stop."""

    base: Scenario | None = None
    brake_time: float = 0.0

    def lead(self, t: float) -> tuple[float, float, float]:
        assert self.base is not None
        if t <= self.brake_time:
            return self.base.lead(t)
        pos_b, speed_b, _ = self.base.lead(self.brake_time)
        rate = self.brake_rate or 1.0
        t_stop = speed_b / rate
        dt = t - self.brake_time
        if dt >= t_stop:  # stopped: exactly 0
            return pos_b + 0.5 * speed_b * t_stop, 0.0, 0.0
        return pos_b + speed_b * dt - 0.5 * rate * dt * dt, speed_b - rate * dt, -rate

    def lead_grid(self, t: np.ndarray) -> np.ndarray:
        """:meth:`lead` at the instants ``t`` [s] (:func:`safeacc.sim.batch.leads.lead_grid`)."""
        assert self.base is not None
        out = lead_grid(self.base, t)
        after = t > self.brake_time
        if not after.any():
            return out
        pos_b, speed_b, _ = self.base.lead(self.brake_time)
        rate = self.brake_rate or 1.0
        t_stop = speed_b / rate
        dt = t[after] - self.brake_time
        stopped = dt >= t_stop
        part = np.empty((dt.size, 3))
        part[:, 0] = np.where(
            stopped, pos_b + 0.5 * speed_b * t_stop, pos_b + speed_b * dt - 0.5 * rate * dt * dt
        )
        part[:, 1] = np.where(stopped, 0.0, speed_b - rate * dt)
        part[:, 2] = np.where(stopped, 0.0, -rate)
        out[after] = part
        return out


@dataclass(frozen=True)
class CutIn(Scenario):
    """``before`` until ``cut_time``; from then on another car, ``cut_back`` m behind it.

    ``after`` is the new car's own trajectory from its appearance (time and position
    measured from then).  Each car moves forward only; the lead's position jumps back
    at ``cut_time`` because the car ahead of the ego changes.
    """

    before: Scenario | None = None
    after: Scenario | None = None
    cut_time: float = 0.0
    cut_back: float = 0.0

    def lead(self, t: float) -> tuple[float, float, float]:
        assert self.before is not None and self.after is not None
        if t < self.cut_time:
            return self.before.lead(t)
        origin = self.before.lead(self.cut_time)[0] - self.cut_back
        pos, speed, accel = self.after.lead(t - self.cut_time)
        return origin + pos, speed, accel

    def lead_grid(self, t: np.ndarray) -> np.ndarray:
        """:meth:`lead` at the instants ``t`` [s] (:func:`safeacc.sim.batch.leads.lead_grid`)."""
        assert self.before is not None and self.after is not None
        out = np.empty((t.size, 3))
        cut = t >= self.cut_time
        out[~cut] = lead_grid(self.before, t[~cut])
        if cut.any():
            origin = self.before.lead(self.cut_time)[0] - self.cut_back
            out[cut] = lead_grid(self.after, t[cut] - self.cut_time)
            out[cut, 0] += origin
        return out


def _accel_segments(
    v0: float, segments: Sequence[tuple[float, float]], duration: float
) -> tuple[list[float], list[float]]:
    """Knots (times, speeds) of constant-acceleration segments, speed kept in [0, MAX].

    Each segment is (acceleration [m/s^2], length [s]); a segment that reaches 0 or
    ``MAX_LEAD_SPEED`` holds that speed for the rest of its length.  The last speed is
    held up to ``duration``.  Knots closer than ``MIN_KNOT_SPACING`` are merged, so the
    lead's acceleration stays bounded by the segments' own.
    """
    times, speeds = [0.0], [v0]
    t, v = 0.0, v0
    for accel, length in segments:
        if length < MIN_KNOT_SPACING:
            continue  # changes the speed by at most |accel| * 1 ns
        end = t + length
        if accel != 0.0:
            bound = 0.0 if accel < 0.0 else MAX_LEAD_SPEED
            t_hit = t + (bound - v) / accel
            if t_hit < end - MIN_KNOT_SPACING:
                if t_hit > t + MIN_KNOT_SPACING:
                    times.append(t_hit)
                    speeds.append(bound)
                v = bound
            else:  # clipped: reaching the bound exactly at ``end`` may round past it
                v = min(max(v + accel * length, 0.0), MAX_LEAD_SPEED)
        times.append(end)
        speeds.append(v)
        t = end
    if t < duration:
        times.append(duration)
        speeds.append(v)
    return times, speeds


@dataclass(frozen=True)
class LeadProfile(scenarios.Profile):
    """A :class:`safeacc.sim.scenarios.Profile` whose interpolated speed never rounds below 0
    (interpolating towards a stop can give -1e-16 m/s)."""

    def lead(self, t: float) -> tuple[float, float, float]:
        pos, speed, accel = scenarios.Profile.lead(self, t)
        return pos, max(speed, 0.0), accel

    def lead_grid(self, t: np.ndarray) -> np.ndarray:
        """:meth:`lead` at the instants ``t`` [s] (:func:`safeacc.sim.batch.leads.lead_grid`)."""
        out = profile_grid(self, t)
        out[:, 1] = np.maximum(out[:, 1], 0.0)
        return out


def _profile(
    name: str, times: Sequence[float], speeds: Sequence[float], start: Start
) -> LeadProfile:
    prof = scenarios.from_profile(
        times,
        speeds,
        initial_gap=start.gap,
        initial_ego_speed=start.speed,
        initial_ego_accel=start.accel,
        name=name,
    )
    return LeadProfile(**{f.name: getattr(prof, f.name) for f in dataclasses.fields(prof)})


# --- the families -------------------------------------------------------------------
# Each family below has Family's members (name, doc, params, base), alike in shape only:
# its own parameters and trajectory.


class Family:
    """A family: its parameters (given a context) and how values build a Scenario."""

    name = ""
    doc = ""

    def params(self, ctx: Context) -> tuple[Param, ...]:
        """The family's own parameters (without start and event)."""
        raise NotImplementedError

    def source(self, values: Mapping[str, float | str], ctx: Context) -> dict[str, Any] | None:
        """Data the spec must embed (drive-cycle samples); None for parametric families."""
        return None

    def base(
        self, values: Mapping[str, Any], start: Start, source: Mapping[str, Any] | None
    ) -> Scenario:
        """The lead's trajectory before the event."""
        raise NotImplementedError

    def event_origin(self, values: Mapping[str, Any]) -> float:
        """[s]: event_time counts from here (0, or the cut-in instant)."""
        return 0.0

    def snap(self, values: dict[str, float | str], ctx: Context) -> None:
        """Adjust decoded values in place where the simulator needs it (default: none)."""


class SinusoidFamily(Family):
    name = "sinusoid"
    doc = "v = base + A sin(2 pi t / T + phase), A = fraction * min(base, MAX - base)"

    def params(self, ctx: Context) -> tuple[Param, ...]:
        return (
            Param("base_speed", 0.0, 32.0, "m/s"),
            Param("amplitude_fraction", 0.0, 1.0, "of base_speed"),
            Param("period", 2.0, 60.0, "s"),
            Param("phase", 0.0, 2.0 * math.pi, "rad"),
        )

    def base(self, values: Mapping[str, Any], start: Start, source: Any) -> Scenario:
        base = float(values["base_speed"])
        amp = float(values["amplitude_fraction"]) * min(base, MAX_LEAD_SPEED - base)
        return PhasedSinusoid(
            name=self.name,
            duration=BASE_DURATION,
            amplitude=amp,
            period=float(values["period"]),
            initial_gap=start.gap,
            initial_ego_speed=start.speed,
            initial_ego_accel=start.accel,
            base_speed=base,
            phase=float(values["phase"]),
        )


class PiecewiseFamily(Family):
    name = "piecewise"
    doc = "six segments of constant acceleration"
    segments = 6

    def params(self, ctx: Context) -> tuple[Param, ...]:
        out = [Param("initial_speed", 0.0, 36.0, "m/s")]
        for i in range(self.segments):
            out.append(Param(f"accel_{i}", -10.0, 5.0, "m/s^2"))
            out.append(Param(f"length_{i}", 0.5, 12.0, "s"))
        return tuple(out)

    def base(self, values: Mapping[str, Any], start: Start, source: Any) -> Scenario:
        segs = [
            (float(values[f"accel_{i}"]), float(values[f"length_{i}"]))
            for i in range(self.segments)
        ]
        times, speeds = _accel_segments(float(values["initial_speed"]), segs, BASE_DURATION)
        return _profile(self.name, times, speeds, start)


class StopAndGoFamily(Family):
    name = "stop_and_go"
    doc = "cruise, brake to a stop, stand, accelerate back; repeated"

    def params(self, ctx: Context) -> tuple[Param, ...]:
        return (
            Param("cruise_speed", 2.0, 30.0, "m/s"),
            Param("cruise_time", 0.0, 15.0, "s"),
            Param("decel", 0.5, 8.0, "m/s^2"),
            Param("stand_time", 0.0, 10.0, "s"),
            Param("accel", 0.3, 3.0, "m/s^2"),
        )

    def base(self, values: Mapping[str, Any], start: Start, source: Any) -> Scenario:
        v = float(values["cruise_speed"])
        decel, accel = float(values["decel"]), float(values["accel"])
        cycle = [
            (0.0, float(values["cruise_time"])),
            (-decel, v / decel),
            (0.0, float(values["stand_time"])),
            (accel, v / accel),
        ]
        segs: list[tuple[float, float]] = []
        total = 0.0
        while total < BASE_DURATION:
            for seg in cycle:
                segs.append(seg)
                total += seg[1]
        times, speeds = _accel_segments(v, segs, BASE_DURATION)
        # Accelerating back ends exactly at v only up to rounding: clip each knot.
        speeds = [min(max(s, 0.0), v) for s in speeds]
        return _profile(self.name, times, speeds, start)


class CruiseBrakeFamily(Family):
    name = "cruise_brake"
    doc = "cruise, then brake to a lower speed (or a stop) and hold it"

    def params(self, ctx: Context) -> tuple[Param, ...]:
        return (
            Param("cruise_speed", 0.0, 36.0, "m/s"),
            Param("brake_time", 0.0, 40.0, "s"),
            Param("rate", 0.5, 30.0, "m/s^2"),
            Param("final_fraction", 0.0, 1.0, "of cruise_speed"),
        )

    def base(self, values: Mapping[str, Any], start: Start, source: Any) -> Scenario:
        v = float(values["cruise_speed"])
        rate = float(values["rate"])
        final = float(values["final_fraction"]) * v
        segs = [(0.0, float(values["brake_time"])), (-rate, (v - final) / rate)]
        times, speeds = _accel_segments(v, segs, BASE_DURATION)
        return _profile(self.name, times, speeds, start)


class CutInFamily(Family):
    name = "cut_in"
    doc = "a steady lead; a new car appears cut_back m behind it at cut_time"

    def params(self, ctx: Context) -> tuple[Param, ...]:
        return (
            Param("lead_speed", 0.0, 36.0, "m/s"),
            Param("cut_time", 1.0, 40.0, "s"),
            Param("cut_back", 1.0, 40.0, "m"),
            Param("cut_speed", 0.0, 36.0, "m/s"),
            Param("cut_accel", -6.0, 2.0, "m/s^2"),
        )

    def snap(self, values: dict[str, float | str], ctx: Context) -> None:
        # The simulator samples at k * period; put the jump exactly on a sample.
        dt = ctx.config.control.period
        values["cut_time"] = round(float(values["cut_time"]) / dt) * dt

    def event_origin(self, values: Mapping[str, Any]) -> float:
        return float(values["cut_time"])

    def base(self, values: Mapping[str, Any], start: Start, source: Any) -> Scenario:
        v = float(values["lead_speed"])
        before = _profile("lead", [0.0, BASE_DURATION], [v, v], start)
        cut_time = float(values["cut_time"])
        times, speeds = _accel_segments(
            float(values["cut_speed"]),
            [(float(values["cut_accel"]), BASE_DURATION)],
            BASE_DURATION,
        )
        after = _profile("cut-in car", times, speeds, start)
        return CutIn(
            name=self.name,
            duration=BASE_DURATION,
            initial_gap=start.gap,
            initial_ego_speed=start.speed,
            initial_ego_accel=start.accel,
            before=before,
            after=after,
            cut_time=cut_time,
            cut_back=float(values["cut_back"]),
        )


class DriveCycleFamily(Family):
    name = "drive_cycle"
    doc = "a window of a recorded drive cycle"

    def params(self, ctx: Context) -> tuple[Param, ...]:
        if not ctx.cycles:
            raise ScenarioError("the drive_cycle family needs drive cycles (--cycles DIR)")
        return (
            Param("cycle", 0.0, 1.0, choices=tuple(c.name for c in ctx.cycles)),
            Param("window_start_fraction", 0.0, 1.0, "of the cycle's free start range"),
            Param("window_length", 30.0, 180.0, "s"),
        )

    def source(self, values: Mapping[str, float | str], ctx: Context) -> dict[str, Any]:
        cycle = next(c for c in ctx.cycles if c.name == values["cycle"])
        t = np.asarray(cycle.time_s)
        length = float(values["window_length"])
        latest = max(t[-1] - length, 0.0)
        t0 = float(values["window_start_fraction"]) * latest
        first = int(np.searchsorted(t, t0, side="right")) - 1
        last = int(np.searchsorted(t, t[first] + length, side="left"))
        last = min(max(last, first + 1), t.size - 1)
        return {
            "cycle": cycle.name,
            "first_sample": first,
            "time_s": [float(x - t[first]) for x in t[first : last + 1]],
            "speed_mps": list(cycle.speed_mps[first : last + 1]),
        }

    def base(
        self, values: Mapping[str, Any], start: Start, source: Mapping[str, Any] | None
    ) -> Scenario:
        if source is None:
            raise ScenarioError("a drive_cycle spec needs its embedded samples ('source')")
        return _profile(
            f"{source['cycle']}@{source['first_sample']}",
            source["time_s"],
            source["speed_mps"],
            start,
        )


FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        SinusoidFamily(),
        PiecewiseFamily(),
        StopAndGoFamily(),
        CruiseBrakeFamily(),
        CutInFamily(),
        DriveCycleFamily(),
    )
}
"""Every family by name."""
PARAMETRIC = tuple(name for name in FAMILIES if name != "drive_cycle")
"""The families that need no data."""


def family(name: str) -> Family:
    """The family called ``name``; :class:`ScenarioError` listing the known ones otherwise."""
    try:
        return FAMILIES[name]
    except KeyError:
        raise ScenarioError(
            f"unknown scenario family {name!r}; expected one of {', '.join(FAMILIES)}"
        ) from None


def parameters(name: str, ctx: Context) -> tuple[Param, ...]:
    """All unit-cube coordinates of family ``name``: its own, the event's, the start's."""
    return family(name).params(ctx) + EVENT_PARAMS + START_PARAMS + ctx.world


@dataclass(frozen=True)
class ScenarioSpec:
    """Everything that rebuilds one scenario exactly (JSON-able via :meth:`to_json`)."""

    family: str
    params: dict[str, float | str]
    """Physical values (units in :func:`parameters`), including the event's."""
    start: Start
    seed: int | None = None
    index: int | None = None
    """(seed, index) of a random campaign, or the search's evaluation number."""
    x: tuple[float, ...] = ()
    """The unit-cube point the values were decoded from (provenance)."""
    source: dict[str, Any] | None = field(default=None, repr=False)
    """Embedded data (drive-cycle window samples), else None."""

    def scenario(self) -> Scenario:
        """The Scenario, from the stored values alone."""
        fam = family(self.family)
        base = fam.base(self.params, self.start, self.source)
        event = self.params.get("event", "none")
        if event == "none":
            sc = base
        else:
            t_e = fam.event_origin(self.params) + float(self.params["event_time"])
            if event == "stop":
                sc = scenarios.with_instant_stop(
                    dataclasses.replace(base, duration=max(base.duration, t_e + STOP_TAIL)), t_e
                )
            elif event == "brake":
                rate = float(self.params["brake_rate"])
                speed = base.lead(t_e)[1]
                sc = BrakeToStop(
                    name=base.name,
                    duration=max(base.duration, t_e + speed / rate + STOP_TAIL),
                    kind=base.kind,
                    brake_rate=rate,
                    initial_gap=base.initial_gap,
                    initial_ego_speed=base.initial_ego_speed,
                    initial_ego_accel=base.initial_ego_accel,
                    base=base,
                    brake_time=t_e,
                )
            else:
                raise ScenarioError(f"event must be one of {', '.join(EVENTS)}, got {event!r}")
        label = f"{self.family}" + (f" #{self.index}" if self.index is not None else "")
        return dataclasses.replace(sc, name=label)

    def to_json(self) -> dict[str, Any]:
        return {
            "family": self.family,
            "params": dict(self.params),
            "start": dataclasses.asdict(self.start),
            "seed": self.seed,
            "index": self.index,
            "x": list(self.x),
            "source": self.source,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ScenarioSpec:
        """The spec of :meth:`to_json`; :class:`ScenarioError` naming a missing key."""
        try:
            start = data["start"]
            spec = cls(
                family=str(data["family"]),
                params=dict(data["params"]),
                start=Start(
                    gap=float(start["gap"]),
                    speed=float(start["speed"]),
                    accel=float(start["accel"]),
                ),
                seed=data.get("seed"),
                index=data.get("index"),
                x=tuple(float(v) for v in data.get("x", ())),
                source=data.get("source"),
            )
        except (KeyError, TypeError) as exc:
            raise ScenarioError(f"scenario spec: missing or malformed entry {exc}") from None
        family(spec.family)
        return spec


def decode(
    name: str, x: Sequence[float], ctx: Context, seed: int | None = None, index: int | None = None
) -> ScenarioSpec:
    """The spec of family ``name`` at unit-cube point ``x`` (length = len(parameters))."""
    params = parameters(name, ctx)
    if len(x) != len(params):
        raise ScenarioError(f"{name}: expected {len(params)} coordinates, got {len(x)}")
    values = {p.name: p.decode(float(xi)) for p, xi in zip(params, x, strict=True)}
    start = decode_start(values, ctx.config)
    for p in START_PARAMS:
        del values[p.name]
    world = {p.name: values.pop(p.name) for p in ctx.world}  # the family's are the rest
    fam = family(name)
    fam.snap(values, ctx)
    source = fam.source(values, ctx)
    # The event may come at any time from its origin up to STOP_TAIL before the end.
    origin = fam.event_origin(values)
    span = max(fam.base(values, start, source).duration - origin - STOP_TAIL, 0.0)
    values["event_time"] = float(values["event_time"]) * span
    return ScenarioSpec(
        family=name,
        params=values | world,
        start=start,
        seed=seed,
        index=index,
        x=tuple(float(v) for v in x),
        source=source,
    )


def sample(seed: int, index: int, ctx: Context, names: Sequence[str] = PARAMETRIC) -> ScenarioSpec:
    """Scenario ``index`` of a random campaign: family ``names[index % len]``, x uniform.

    Deterministic in (seed, index) alone (numpy's SeedSequence of both), whatever else
    is drawn, so any executor and any number of workers build the same scenarios.
    """
    name = names[index % len(names)]
    rng = np.random.default_rng([seed, index])
    return decode(name, rng.random(len(parameters(name, ctx))).tolist(), ctx, seed, index)


def lead_brakes_beyond(
    spec: ScenarioSpec, bound: float, period: float, scenario: Scenario | None = None
) -> bool:
    """True when the car ahead of ``spec``'s scenario brakes harder than ``bound`` [m/s^2]
    (``uncertainty.lead_brake_max``; 0: no bound, never beyond) somewhere in the run: its
    speed falls by more than ``bound`` x ``period`` between two samples ``period`` [s]
    apart.  That is an average over the period, so a run is counted beyond the bound only
    when it certainly is (a campaign then never hides a collision inside the declared
    class behind it); an instant stop always is.  For ``cut_in`` the period across the
    cut (another car, not a brake) is skipped: the invariant check at the cut sample
    (:func:`safeacc.falsify.campaign.outside_invariant`) covers it.  ``scenario``: the
    spec's, when the caller has built it already."""
    if bound <= 0.0:
        return False
    scenario = scenario or spec.scenario()
    # the cut-in instant is on the sample grid (CutInFamily): the step onto it is the jump
    cut = round(float(spec.params["cut_time"]) / period) if spec.family == "cut_in" else -1
    steps = int(scenario.duration / period)
    before = scenario.lead(0.0)[1]
    for k in range(1, steps + 1):
        now = scenario.lead(k * period)[1]
        if k != cut and before - now > bound * period * (1.0 + 1e-9):
            return True
        before = now
    return False
