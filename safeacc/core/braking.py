"""Braking and accelerating functions B(v, v') and A(v, v') (paper section 2.2).

B(v, v') is the distance [m] the vehicle travels while braking from speed v down to
v' <= v; A(v, v') the distance while accelerating from v up to v' >= v (speeds in m/s).
B(v) = B(v, 0) is the braking distance to standstill.  The Safe Controller needs only
these two functions, so any vehicle model that provides them plugs in.

Properties every implementation must have (fuzzed by the tests, proved by the proofs
for the symbolic definitions): B(v, v') = 0 iff v = v' and A(v, v') = 0 iff v = v';
additivity B(v, v'') = B(v, v') + B(v', v'') (and likewise A); strict monotonicity
(B grows with v and shrinks with v'; A shrinks with v and grows with v').

Implementations are written against :mod:`safeacc.core.numeric`'s operations, so the proofs
evaluate the same definitions on z3 terms.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from safeacc.core.numeric import Num


class SpeedChange(Protocol):
    """The two functions of one vehicle in one set of conditions."""

    def braking(self, v_from: Num, v_to: Num) -> Num:
        """B(v_from, v_to) [m] for speeds v_from >= v_to >= 0 [m/s]."""

    def accelerating(self, v_from: Num, v_to: Num) -> Num:
        """A(v_from, v_to) [m] for speeds 0 <= v_from <= v_to [m/s]."""


@dataclass(frozen=True)
class LaggedRate:
    """Constant rates reached through an actuator lag tau: the Safe Controller's functions.

    A car with lag tau braking at rate b from a steady speed v (acceleration 0) has the
    braking-equivalent speed w = v + b tau, which falls at exactly b while it moves, and
    its speed stays below w, so it stops within (v + b tau)^2 / (2 b) = v^2 / (2 b) +
    v tau + b tau^2 / 2 (:mod:`safeacc.core.vmax`).  B(v, v') = (v^2 - v'^2) / (2 b) + (v - v')
    tau is that bound in the difference form that keeps the paper's properties (B(v, v) =
    0, additivity, strict monotonicity; its constant b tau^2 / 2 is left to SAFE mode's
    nominal reach test in :func:`safeacc.core.hybrid.decide`): "B accounting for the lag"
    (issue 9, item 6).  Accelerating through the lag the car's speed stays below v + a
    tau, which rises at exactly the rate, so A(v, v') = (v'^2 - v^2) / (2 a) bounds the
    distance; the climb's braking is B's.  ``accel``, ``brake`` [m/s^2] > 0, ``lag``
    [s] >= 0 (the largest declared lag; 0 gives the constant-rate functions (v^2 - v'^2) / (2 b) and
    (v'^2 - v^2) / (2 a)).
    """

    accel: float
    brake: float
    lag: float

    def __post_init__(self) -> None:
        if not (self.accel > 0.0 and self.brake > 0.0 and self.lag >= 0.0):
            raise ValueError(
                f"rates must be positive and the lag >= 0, got accel={self.accel}, "
                f"brake={self.brake}, lag={self.lag}"
            )

    def braking(self, v_from: Num, v_to: Num) -> Num:
        return (v_from * v_from - v_to * v_to) / (2.0 * self.brake) + (v_from - v_to) * self.lag

    def accelerating(self, v_from: Num, v_to: Num) -> Num:
        return (v_to * v_to - v_from * v_from) / (2.0 * self.accel)


IMPLEMENTATIONS: dict[str, type] = {"lagged_rate": LaggedRate}
"""Every implementation, by name, so the tests check the properties of each."""
