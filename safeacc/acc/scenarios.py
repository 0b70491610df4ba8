"""Scenarios for the ACC: cut-in and cut-out (:class:`Traffic`), Euro NCAP CCR (:func:`ccr`).

:class:`Traffic` is a sequence of cars in the ego's lane, each at a constant speed: car
i is the lead from ``times[i]`` on, at position ``starts[i] + speeds[i] t`` [m from the
first lead's start position].  A car that becomes the lead closer than the one before
cut in; farther, the one before cut out.  The gap jumps at the change, as a radar's
object does.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

from safeacc.sim.scenarios import Scenario, ScenarioError, from_profile


@dataclass(frozen=True)
class Traffic(Scenario):
    """Cars at constant speeds taking turns as the lead (module docstring)."""

    times: tuple[float, ...] = field(default=(0.0,))
    """[s]: from when each car is the lead (the first 0)."""
    starts: tuple[float, ...] = field(default=(0.0,))
    """[m]: each car's position at t = 0."""
    speeds: tuple[float, ...] = field(default=(0.0,))
    """[m/s]: each car's constant speed."""

    def __post_init__(self) -> None:
        n = len(self.times)
        if not (n == len(self.starts) == len(self.speeds)) or n == 0 or self.times[0] != 0.0:
            raise ScenarioError(f"{self.name}: times, starts, speeds need one entry per car")
        if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ScenarioError(f"{self.name}: times must be strictly increasing")
        if any(v < 0.0 for v in self.speeds):
            raise ScenarioError(f"{self.name}: speeds must be >= 0")

    def lead(self, t: float) -> tuple[float, float, float]:
        i = self.lead_index(t)
        return self.starts[i] + self.speeds[i] * t, self.speeds[i], 0.0

    def lead_index(self, t: float) -> int:
        return bisect.bisect_right(self.times, t) - 1


def cut(
    name: str, speed: float, gap: float, at: float, new_gap: float, new_speed: float,
    duration: float = 60.0,
) -> Traffic:  # fmt: skip
    """The ego at ``speed`` [m/s] ``gap`` [m] behind a car at the same speed; at ``at`` [s]
    another car at ``new_speed`` becomes the lead ``new_gap`` [m] ahead of the ego (if the
    ego kept ``speed``): a cut-in when ``new_gap < gap``, a cut-out when larger."""
    start = new_gap - gap + (speed - new_speed) * at
    return Traffic(
        name=name, duration=duration, initial_gap=gap, initial_ego_speed=speed,
        times=(0.0, at), starts=(0.0, start), speeds=(speed, new_speed),
    )  # fmt: skip


CCR_KINDS = ("CCRs", "CCRm", "CCRb")


def ccr(kind: str, ego_speed: float, duration: float = 40.0) -> Scenario:
    """A Euro NCAP car-to-car rear test (AEB C2C test protocol): CCRs, the ego at
    ``ego_speed`` [m/s] towards a stationary target; CCRm, towards a target at 20 km/h;
    CCRb, both at 50 km/h 40 m apart, the target braking at 6 m/s^2 after 2 s.  The
    runs start 150 m (CCRs, CCRm) before the target, at the edge of the sensor range
    (the protocols start at a time-to-collision of 4 s and more; the ACC is engaged
    before)."""
    if kind == "CCRs":
        return from_profile([0.0, duration], [0.0, 0.0], 150.0, ego_speed, f"CCRs {ego_speed:g}")
    if kind == "CCRm":
        v = 20.0 / 3.6
        return from_profile([0.0, duration], [v, v], 150.0, ego_speed, f"CCRm {ego_speed:g}")
    if kind == "CCRb":
        v = 50.0 / 3.6
        stop = 2.0 + v / 6.0
        return from_profile(
            [0.0, 2.0, stop, duration], [v, v, 0.0, 0.0], 40.0, v, "CCRb 50 km/h 40 m 6 m/s^2"
        )
    raise ScenarioError(f"kind must be one of {', '.join(CCR_KINDS)}, got {kind!r}")
