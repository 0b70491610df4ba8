"""Replaying a closed-loop counterexample in the simulator.

The counterexample gives a state at a sample (gap d_0, speed v_0, actuator state a_0)
and the request u the controller let through.  The replay starts the simulated plant
there behind a car ahead that has just stopped dead (the worst case of the assumption
class), in the worst world the declared uncertainty admits (every sensor error biased
at its bound, the lag at its largest, the latency with u in flight:
:meth:`safeacc.sim.world.World.inside`); in the first period an advanced controller
requests u (safety must not depend on it, so the worst one is fair), afterwards the
Hybrid Controller drives.  It reports what the plant does: a collision, or the smallest
gap it kept.

The simulator (and numpy with it) is imported when a counterexample is replayed, not
with this module: proving needs none of it.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from safeacc.core.config import Config, ConfigError

if TYPE_CHECKING:
    from safeacc.control.interface import Command, Observation

REPLAY_SECONDS = 15.0


class FirstRequest:
    """The Hybrid Controller, except that its first command requests ``accel`` [m/s^2]."""

    def __init__(self, config: Config, accel: float) -> None:
        from safeacc.control.controllers import HybridController  # (module docstring)

        self.hybrid = HybridController(config)
        self.accel = accel
        self.first = True

    def reset(self) -> None:
        self.hybrid.reset()
        self.first = True

    def step(self, observation: Observation) -> Command:
        cmd = self.hybrid.step(observation)
        if self.first:
            self.first = False
            return dataclasses.replace(cmd, accel_request=self.accel)
        return cmd


def replay_stop(cex: dict[str, float], config: Config) -> str:
    """Describe the simulated outcome of the counterexample state (see module docstring)."""
    from safeacc.sim import scenarios
    from safeacc.sim.simulation import simulate
    from safeacc.sim.world import World

    gap, speed, accel = cex["d0"], max(cex["v0"], 0.0), cex["a0"]
    if gap <= 0.0:
        return f"replay skipped: the counterexample's gap {gap:.3f} m is not positive"
    sc = scenarios.from_profile(
        [0.0, REPLAY_SECONDS],
        [0.0, 0.0],
        initial_gap=gap,
        initial_ego_speed=speed,
        name="counterexample replay",
        initial_ego_accel=accel,
    )
    try:
        world = dataclasses.replace(World.inside(config), initial_request=cex["u"])
        trace = simulate(FirstRequest(config, cex["u"]), sc, config, world)
    except ConfigError as exc:
        return f"replay not run: the simulator refuses this configuration ({exc})"
    m = trace.metrics()
    start = (
        f"from gap {gap:.3f} m, speed {speed:.3f} m/s, acceleration {accel:.3f} m/s^2, "
        f"first request {cex['u']:.3f} m/s^2"
    )
    if trace.collided:
        return (
            f"replay {start}, lead stopped: COLLISION at t = {trace.collision_time:.2f} s "
            f"(ego speed {trace.ego_speed[-1]:.2f} m/s at impact)"
        )
    return f"replay {start}, lead stopped: no collision, smallest gap {m['min_gap']:.3f} m"
