"""The Safe Controller's speed-level automaton (paper section 2.2).

Speed levels 0 = v_0 < v_1 < ... < v_n and the braking / accelerating functions of the
nominal conditions give the ladder's bounds

    B_i = B(v_i)                          braking distance from level i
    D_i = A(v_{i-1}, v_i) + B(v_i)        distance needed to climb to level i and stop

In the paper's continuous-time automaton the car at level i climbs to i + 1 the
instant d = D_{i+1} and drops to i - 1 the instant d = B_i; both guards are equalities,
and the theorem is that B(v_level) <= d is preserved.

Sampled-time semantics (what the code runs)
-------------------------------------------
A sampled loop sees d only every period, so an equality guard would almost never fire.
At each sample, with the gap d just measured:

* if d < B_i, the level drops to the highest j < i with B_j <= d (level 0 always
  qualifies, B_0 = 0): more than one level at once if the gap shrank that much;
* else if i < n and d >= D_{i+1}, the level climbs by one;
* else it stays.

So B(v_level) <= d holds at every sample after the step (proof obligation 3b), and a
climb needs D_{i+1} > B_{i+1}, the room to accelerate and then brake.

Three readings of Control(d, v_e - v_a)
---------------------------------------
The paper writes the nominal policy as v_safe = Control(d, v_e - v_a) without fixing
how the relative speed enters.  ``safe.reading`` chooses:

* ``"absolute"`` (c, default): the levels are ego speeds and the bounds B_i, D_i are
  absolute, at the nominal rates, as in the MEMOCODE 2020 controller; the car ahead
  is treated as an obstacle that may brake to a stop, v_e - v_a does not enter.
* ``"closing"`` (a): the levels are closing speeds, v_safe = v_a + v_level.
* ``"relative"`` (b): the levels are ego speeds and the bounds are evaluated on the
  closing speed, B(max(v_i - v_a, 0)) and A(max(v_{i-1} - v_a, 0), max(v_i - v_a, 0)) +
  B(max(v_i - v_a, 0)).

Whatever the reading, the Hybrid Controller caps v_safe at v_max, so safety does not
depend on it (see :mod:`safeacc.core.hybrid`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from safeacc.core.braking import SpeedChange
from safeacc.core.numeric import FLOAT, Num, Ops


@dataclass(frozen=True)
class Ladder:
    """The automaton's constants: levels [m/s] and the nominal B/A functions (built in
    :meth:`safeacc.core.hybrid.DecisionParams.from_config`)."""

    levels: tuple[float, ...]
    functions: SpeedChange
    reading: str

    @property
    def top(self) -> int:
        """n: the index of the highest level."""
        return len(self.levels) - 1

    def bounds(self, lead_speed: Num, ops: Ops = FLOAT) -> tuple[list[Num], list[Num]]:
        """(B_0..B_n, D_0..D_n) [m] for this reading; D_0 is unused and 0.

        Only the ``"relative"`` reading depends on the lead speed [m/s].
        """
        f = self.functions
        if self.reading == "relative":
            speeds = [ops.max(v - lead_speed, 0.0) for v in self.levels]
        else:
            speeds = list(self.levels)
        b = [f.braking(v, 0.0) for v in speeds]
        d = [0.0] + [f.accelerating(speeds[i - 1], speeds[i]) + b[i] for i in range(1, len(speeds))]
        return b, d

    def speed(self, level: Num, lead_speed: Num, ops: Ops = FLOAT) -> Num:
        """v_safe [m/s] at ``level`` for this reading."""
        v = ops.cases(level, len(self.levels), lambda i: self.levels[i])
        if self.reading == "closing":
            return lead_speed + v
        return v


def level_step(
    level: Num, gap: Num, bounds_b: Sequence[Num], bounds_d: Sequence[Num], ops: Ops = FLOAT
) -> Num:
    """One sampled-time step of the automaton: the new level index for gap ``gap`` [m].

    ``bounds_b`` and ``bounds_d`` are B_0..B_n and D_0..D_n of :meth:`Ladder.bounds`.
    """
    top = len(bounds_b) - 1

    def from_level(i: int) -> Num:
        # Highest j < i with B_j <= gap (B_0 = 0 <= gap for any gap >= 0; level 0 otherwise).
        drop: Num = 0
        for j in range(1, i):
            drop = ops.ite(gap >= bounds_b[j], j, drop)
        climb = ops.ite(gap >= bounds_d[i + 1], i + 1, i) if i < top else i
        return ops.ite(gap < bounds_b[i], drop, climb)

    return ops.cases(level, top + 1, from_level)


def safe_step(
    ladder: Ladder, level: Num, gap: Num, lead_speed: Num, ops: Ops = FLOAT
) -> tuple[Num, Num]:
    """(new level, v_safe [m/s]) for the measured gap [m] and lead speed [m/s]."""
    bounds_b, bounds_d = ladder.bounds(lead_speed, ops)
    new_level = level_step(level, gap, bounds_b, bounds_d, ops)
    return new_level, ladder.speed(new_level, lead_speed, ops)
