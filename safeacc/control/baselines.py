"""Controllers a user would pick instead of the Hybrid: CTH ACC, IDM and an RSS follower.

Each is a controller (``step(Observation) -> Command``, ``reset()``) and also an
advanced controller for the Switch (``solve(Observation) -> MPCResult``: ``u0`` is its
acceleration request [m/s^2], ``v_mpc`` the speed [m/s] that request reaches one
period ahead by the lag model of eq. 4-5, ``ok`` always True), so
``HybridController(config, advanced=baseline)`` puts it in the Simplex role the paper
gives the MPC (section 3.1).  Every one cruises at the configuration's road limit
``mpc.max_speed`` when nothing is ahead, so all controllers share one set speed.

* :class:`ConstantTimeHeadway` (``cth``): the industry-default ACC.  Desired gap
  d0 + h v (constant time gap, ISO 15622:2018; Rajamani, *Vehicle Dynamics and
  Control*, 2nd ed. 2012, ch. 6, where h = 1-2 s is typical), the law
  a = (1/h) (v_lead - v + lambda (d - d0 - h v)) that makes the spacing error decay as
  e^(-lambda t) (Rajamani ch. 6), the lower of that and the cruise law, clipped to
  ISO 15622's automatic-control limits: deceleration at most 5 m/s^2 below 5 m/s and
  3.5 m/s^2 above 20 m/s, acceleration at most 4 m/s^2 below 5 m/s and 2 m/s^2 above
  20 m/s (linear in between).  Like any ISO 15622 ACC it never brakes harder: the
  standard leaves emergencies to the driver.
* :class:`IntelligentDriver` (``idm``): the Intelligent Driver Model (Treiber,
  Hennecke, Helbing, "Congested traffic states in empirical observations and
  microscopic simulations", Phys. Rev. E 62, 1805, 2000), with the paper's highway
  parameters T = 1.6 s, s0 = 2 m, a = 0.73 m/s^2, b = 1.67 m/s^2, delta = 4 (its v0 =
  120 km/h is replaced by the road limit).  The IDM's own braking is unbounded as the
  gap closes; the request is clipped to the vehicle's max_brake.
* :class:`RSSFollower` (``rss``): keeps the safe longitudinal distance of
  Responsibility-Sensitive Safety (Shalev-Shwartz, Shammah, Shashua, "On a Formal Model
  of Safe and Scalable Self-driving Cars", arXiv:1708.06374, 2017, Definition 1)::

      d_min = [v_r rho + a_acc rho^2 / 2 + (v_r + rho a_acc)^2 / (2 b_min) - v_f^2 / (2 b_max)]+

  with the starting values of Intel's ad-rss-lib (doc "Parameter Discussion"):
  rho = 1 s (ego response time), a_acc = 3.5 m/s^2, b_min = 4 m/s^2, b_max = 8 m/s^2.
  It tracks the largest speed at which the current gap is d_min plus a 2 m margin
  (capped at the road limit) with the project's speed-tracking gain; when the gap is below d_min
  (a dangerous situation) its proper response is to brake at least b_min (and at
  most b_max, as ad-rss-lib's acceleration restriction does).

The Simplex variants (``simplex-cth``, ``simplex-idm``, ``simplex-rss``) are
:class:`safeacc.control.controllers.HybridController` with the baseline as the advanced
controller: the Switch and v_max make them safe whatever the baseline proposes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from safeacc.control.controllers import HybridController
from safeacc.control.interface import Command, Controller, MPCResult, Observation
from safeacc.core import hybrid
from safeacc.core.config import Config, validate
from safeacc.core.model import discretise
from safeacc.core.numeric import clip


def _interp(v: float, v_lo: float, v_hi: float, at_lo: float, at_hi: float) -> float:
    """Linear in v between (v_lo, at_lo) and (v_hi, at_hi), constant outside."""
    if v <= v_lo:
        return at_lo
    if v >= v_hi:
        return at_hi
    return at_lo + (at_hi - at_lo) * (v - v_lo) / (v_hi - v_lo)


P = TypeVar("P")
"""A baseline's parameter class."""


class Baseline(Generic[P]):
    """What the three baselines share: their parameters and the request -> proposal /
    command plumbing.

    Subclasses implement :meth:`request` (acceleration [m/s^2] for an observation,
    already within the baseline's own limits) and set ``name`` and ``params_type`` (the
    parameters taken when none are given).
    """

    name = "baseline"
    params_type: type[P]

    def __init__(self, config: Config | None = None, params: P | None = None) -> None:
        self.config = validate(config or Config())
        disc = discretise(self.config.vehicle.actuator_lag, self.config.control.period)
        # v one period ahead = v + A[1, 2] a + B[1] u (eq. 4-5), as the MPC's v_mpc.
        self._v_from_accel = float(disc.A[1, 2])
        self._v_from_input = float(disc.B[1])
        self._params = hybrid.DecisionParams.from_config(self.config)
        self.set_speed = self.config.mpc.max_speed
        """[m/s]: the road limit, cruised at when nothing is ahead."""
        self.params = params or self.params_type()

    def reset(self) -> None:
        """The baselines are memoryless: nothing to forget."""

    def request(self, obs: Observation) -> float:
        """The acceleration request [m/s^2] for ``obs``."""
        raise NotImplementedError

    def solve(self, obs: Observation) -> MPCResult:
        """The proposal for the Switch: ``u0`` the request, ``v_mpc`` its speed one period on."""
        u = self.request(obs)
        v1 = obs.ego_speed + self._v_from_accel * obs.ego_accel + self._v_from_input * u
        return MPCResult(ok=True, v_mpc=v1, u0=u, status=self.name, iterations=0, solve_time_s=0.0)

    def step(self, obs: Observation) -> Command:
        res = self.solve(obs)
        return Command(
            target_speed=max(res.v_mpc, 0.0),
            accel_request=res.u0,
            mode=self.name,
            v_max=hybrid.measured_vmax(self._params, obs.gap, obs.ego_speed, obs.ego_accel),
            v_mpc=res.v_mpc,
        )


# CTHParams, IDMParams and RSSParams are alike in shape only, as dataclasses of documented
# numbers are (settings and counters elsewhere too, e.g. sim.batch.qp.QPStats): each holds
# a different published model's constants.
@dataclass(frozen=True)
class CTHParams:
    """Constant-time-headway ACC parameters (see the module docstring)."""

    time_gap: float = 1.5
    """h [s]: ISO 15622 asks for at least one selectable gap in 1.5-2.2 s; Rajamani 1-2 s."""
    standstill_gap: float = 2.0
    """d0 [m]: the gap kept at standstill."""
    spacing_rate: float = 0.4
    """lambda [1/s]: decay rate of the spacing error (our choice: 2.5 s time constant)."""
    accel_low_speed: float = 4.0
    """[m/s^2]: ISO 15622 acceleration limit below ``low_speed``."""
    accel_high_speed: float = 2.0
    """[m/s^2]: ISO 15622 acceleration limit above ``high_speed``."""
    decel_low_speed: float = 5.0
    """[m/s^2]: ISO 15622 deceleration limit below ``low_speed``."""
    decel_high_speed: float = 3.5
    """[m/s^2]: ISO 15622 deceleration limit above ``high_speed``."""
    low_speed: float = 5.0
    """[m/s]."""
    high_speed: float = 20.0
    """[m/s]."""


class ConstantTimeHeadway(Baseline[CTHParams]):
    """ISO 15622-style ACC: gap d0 + h v, Rajamani's spacing law, ISO limits."""

    name = "cth"
    params_type = CTHParams

    def limits(self, speed: float) -> tuple[float, float]:
        """(largest deceleration, largest acceleration) [m/s^2] at ``speed`` [m/s], both > 0."""
        p = self.params
        decel = _interp(speed, p.low_speed, p.high_speed, p.decel_low_speed, p.decel_high_speed)
        accel = _interp(speed, p.low_speed, p.high_speed, p.accel_low_speed, p.accel_high_speed)
        return decel, min(accel, self.config.vehicle.max_accel)

    def request(self, obs: Observation) -> float:
        p = self.params
        v = obs.ego_speed
        spacing_error = obs.gap - p.standstill_gap - p.time_gap * v
        follow = (obs.lead_speed - v + p.spacing_rate * spacing_error) / p.time_gap
        cruise = self.config.control.tracking_gain * (self.set_speed - v)
        decel, accel = self.limits(v)
        return float(clip(min(follow, cruise), -decel, accel))


@dataclass(frozen=True)
class IDMParams:
    """Intelligent Driver Model parameters (Treiber, Hennecke, Helbing 2000, highway set)."""

    time_gap: float = 1.6
    """T [s]: safe time headway."""
    min_gap: float = 2.0
    """s0 [m]: jam distance."""
    accel: float = 0.73
    """a [m/s^2]: maximum acceleration."""
    comfortable_brake: float = 1.67
    """b [m/s^2]: desired (comfortable) deceleration."""
    exponent: float = 4.0
    """delta: acceleration exponent."""


class IntelligentDriver(Baseline[IDMParams]):
    """The IDM, a = a [1 - (v/v0)^delta - (s*/s)^2], clipped to the vehicle's braking."""

    name = "idm"
    params_type = IDMParams

    def desired_gap(self, speed: float, closing_speed: float) -> float:
        """s* [m] = s0 + v T + v dv / (2 sqrt(a b)), never below s0."""
        p = self.params
        brake_term = 2.0 * math.sqrt(p.accel * p.comfortable_brake)
        dyn = speed * p.time_gap + speed * closing_speed / brake_term
        return p.min_gap + max(dyn, 0.0)

    def request(self, obs: Observation) -> float:
        p = self.params
        v = obs.ego_speed
        s_star = self.desired_gap(v, v - obs.lead_speed)
        # The gap is positive while the simulator runs (it stops at contact).
        idm = p.accel * (1.0 - (v / self.set_speed) ** p.exponent - (s_star / obs.gap) ** 2)
        return float(clip(idm, -self.config.vehicle.max_brake, p.accel))


@dataclass(frozen=True)
class RSSParams:
    """RSS longitudinal parameters (ad-rss-lib's starting values, see the module docstring)."""

    response_time: float = 1.0
    """rho [s]: the ego's response time."""
    max_accel: float = 3.5
    """a_acc [m/s^2]: largest acceleration assumed during the response time."""
    min_brake: float = 4.0
    """b_min [m/s^2]: braking the rear car is sure to apply after its response time."""
    max_brake: float = 8.0
    """b_max [m/s^2]: hardest braking assumed of the car ahead."""
    margin: float = 2.0
    """[m]: the speed target keeps the gap this far above d_min (our choice), so that
    following a steady lead does not chatter on the boundary of the proper response."""


class RSSFollower(Baseline[RSSParams]):
    """Tracks the speed at which the gap is RSS's d_min; brakes in [b_min, b_max] below d_min."""

    name = "rss"
    params_type = RSSParams

    def safe_distance(self, rear_speed: float, front_speed: float) -> float:
        """d_min [m] of RSS Definition 1 for the rear (ego) and front (lead) speeds [m/s]."""
        p = self.params
        rho = p.response_time
        reach = rear_speed * rho + 0.5 * p.max_accel * rho * rho
        reach += (rear_speed + rho * p.max_accel) ** 2 / (2.0 * p.min_brake)
        return max(reach - front_speed**2 / (2.0 * p.max_brake), 0.0)

    def safe_speed(self, gap: float, front_speed: float) -> float:
        """The largest rear speed [m/s] with d_min <= ``gap`` [m] (0 if none)."""
        p = self.params
        rho, b = p.response_time, p.min_brake
        # d_min = y^2 / (2 b) + rho y - a rho^2 / 2 - v_f^2 / (2 b_max) with y = v + rho a.
        c = gap + 0.5 * p.max_accel * rho * rho + front_speed**2 / (2.0 * p.max_brake)
        y = b * (-rho + math.sqrt(max(rho * rho + 2.0 * c / b, 0.0)))
        return max(y - rho * p.max_accel, 0.0)

    def request(self, obs: Observation) -> float:
        p = self.params
        v = obs.ego_speed
        target = min(self.safe_speed(obs.gap - p.margin, obs.lead_speed), self.set_speed)
        u = self.config.control.tracking_gain * (target - v)
        top = min(p.max_accel, self.config.vehicle.max_accel)
        if obs.gap < self.safe_distance(v, obs.lead_speed) and v > 0.0:
            return float(clip(u, -p.max_brake, -p.min_brake))  # the proper response
        return float(clip(u, -p.max_brake, top))


def simplex(baseline: type[Baseline]) -> Callable[[Config | None], Controller]:
    """A factory of the Hybrid Controller with ``baseline`` as its advanced controller."""

    def make(config: Config | None = None) -> Controller:
        config = validate(config or Config())
        return HybridController(config, advanced=baseline(config))

    make.__name__ = f"simplex_{baseline.name}"
    return make


BASELINES: dict[str, Callable[[Config | None], Controller]] = {
    "cth": ConstantTimeHeadway,
    "idm": IntelligentDriver,
    "rss": RSSFollower,
    "simplex-cth": simplex(ConstantTimeHeadway),
    "simplex-idm": simplex(IntelligentDriver),
    "simplex-rss": simplex(RSSFollower),
}
"""Controller name -> factory taking a configuration (registered in safeacc.sim.simulation)."""
