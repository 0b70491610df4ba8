"""Obligations 7a, 9a, 9b: the glue between measurements taken at other instants and the
decision.

7a, old measurements.  The runtime monitor may decide on a frame older than the latency
allows (a late, lost or queued frame); ``hybrid.decide`` then moves the bounds forward by
the excess ``age`` (:func:`safeacc.core.uncertainty.propagate`, through
``hybrid.state_bounds``).  7a proves that sound for every true evolution the proofs'
world allows over that time.

9a, 9b, the runtime monitor's glue between CAN frames and the decision.  The monitor
combines a LeadObject and an EgoState sampled at different instants into one set of
measurements at the lead frame's instant (:func:`safeacc.monitor.glue.align`, with the
offset interval of :func:`safeacc.monitor.glue.offset_bounds`), and counts the lead
frame's age against the latency (:func:`safeacc.monitor.glue.age_excess`);
``hybrid.decide`` then moves the bounds forward by that age (7a).  9a proves the
alignment sound, 9b the time accounting.  Both run the monitor's own functions on z3
terms; the monitor's own keys (clock error, budgets, timeouts, ``relative_speed_error``)
are left free within what :mod:`safeacc.monitor.options` accepts.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import z3

from safeacc.core import hybrid, uncertainty, vmax
from safeacc.core.config import Config
from safeacc.monitor.glue import GlueParams, Margins, age_excess, align, offset_bounds
from safeacc.monitor.options import MonitorOptions
from safeacc.proofs.core import Obligation, Query
from safeacc.proofs.symbols import exact, fresh_ops, q, reals
from safeacc.proofs.world import Loop, World
from safeacc.proofs.z3ops import real


def propagated(config: Config, world: World | None = None) -> Query:
    """Assume a true state (gap d, speed v >= 0, actuator state a in [-b, a_m]) with
    measurements within the declared errors, and its evolution over t >= 0 seconds: the
    ego's actuator is at most a_m and the grade adds at most push, so its speed v_t <= v +
    (a_m + push) t and its travel s <= v t + (a_m + push) t^2 / 2 (s >= 0, v_t >= 0, a_t in
    [-b, a_m]; at t = 0 the state itself); the lead travels l >= 0, its speed L >= 0 at
    the measurement and L_t >= 0 at t (L at t = 0).
    Claim: the bounds ``hybrid.state_bounds`` computes from the measurements with
    ``age = t`` hold for the state at t: d + l - s >= gap bound, v_t <= speed bound,
    a_t <= acceleration bound, and the room d + l - s + L_t^2 / (2 b_L) before the car
    ahead's stopping point (the gap when it may stop dead) >= the code's room."""
    lp = Loop(config, world)
    ops = fresh_ops()
    d, v, a, t, s, vt, at, lead = reals("d v a t travel v_t a_t lead_travel")
    speed0, speed_t = reals("lead_speed lead_speed_t")
    gap, vm, am, lm = reals("gap_m v_m a_m lead_m")
    obs = SimpleNamespace(gap=gap, ego_speed=vm, ego_accel=am, lead_speed=lm)
    bnd = hybrid.state_bounds(lp.params, uncertainty.measured(obs, ops), t, ops)
    b, a_m = lp.b, lp.a_m
    rise = a_m + lp.push
    assume = [
        v >= 0,
        a >= -b,
        a <= a_m,
        *lp.measurement(obs, d, v, a, speed0),
        speed_t >= 0,
        z3.Implies(t == 0, speed_t == speed0),
        t >= 0,
        s >= 0,
        s <= v * t + rise * t * t / 2,
        vt >= 0,
        vt <= v + rise * t,
        at >= -b,
        at <= a_m,
        lead >= 0,
        z3.Implies(t == 0, z3.And(s == 0, vt == v, at == a)),
    ]
    room = real(vmax.room(bnd, lp.vp, ops))
    claim = z3.And(
        d + lead - s >= real(bnd.gap),
        vt <= real(bnd.speed),
        at <= real(bnd.accel),
        d + lead - s + lp.lead_credit(speed_t) >= room,
    )
    show = {"d": d, "v": v, "a": a, "t": t, "travel": s, "v_t": vt, "a_t": at}
    return Query(ops, assume, claim, show)


def _params(config: Config) -> GlueParams:
    """The glue's constants for ``config`` as exact rationals of their declared values
    (the monitor's keys, which 9b leaves free, at their defaults)."""
    p = GlueParams.from_config(config, MonitorOptions())
    u, v = config.uncertainty, config.vehicle
    rate = (exact(v.max_accel) + exact(config.safe.emergency_brake)) / exact(u.actuator_lag_min)
    return dataclasses.replace(
        p,
        max_accel=q(exact(v.max_accel)),
        max_brake=q(exact(v.max_brake)),
        accel_rate=q(rate),
        clock_error=q(exact(p.clock_error)),
        resolution=q(exact(p.resolution)),
        path=q(exact(p.path)),
        latency=q(exact(u.latency)),
    )


def aligned_sound(config: Config) -> Query:
    """Assume the true offset t = t_l - t_e lies in [lo, hi]; the true ego speed v_e >= 0
    at t_e and v_l >= 0 at t_l differ as the ego can move in |t| (up by at most a_m t,
    down by at most B t for t >= 0; the reverse for t < 0; equal for t = 0); the true
    actuator states a_e, a_l are in [-b, a_m] and differ by at most r |t| for the rate r
    the glue is given (any r >= 0; the monitor gives J = (a_m + b) / tau_min or the
    lag model's tighter bound over the requests acting); the lead's
    true speed L >= 0 and the true gap d at t_l.  The frames, on the side each bound
    needs: d >= Distance - gap_error, |Speed - v_e| <= ego_speed_error, a_e <= Accel +
    ego_accel_error (also while standing still, when Accel reads 0 and a_e <= 0), L - v_l
    >= RelativeSpeed - e_r with 0 <= e_r <= lead_speed_error - ego_speed_error; any
    margins >= 0.
    Claim: the bounds ``hybrid.state_bounds`` computes from ``align(...)`` hold at t_l:
    d >= gap bound, v_l <= speed bound, a_l <= acceleration bound, L >= lead speed bound,
    and the room d + L^2 / (2 b_L) (d when the car ahead may stop dead) >= the code's."""
    lp = Loop(config)
    ops = fresh_ops()
    g = _params(config)
    w = lp.world
    u = config.uncertainty
    lo, hi, t = reals("lo hi t")
    v_e, v_l, a_e, a_l, lead, d = reals("v_e v_l a_e a_l lead d")
    dist, rel, speed, accel, e_r = reals("Distance RelativeSpeed Speed Accel e_r")
    mg = Margins(*reals("margin_gap margin_speed margin_accel margin_lead"))
    rate = z3.Real("accel_rate")
    m = align(dist, rel, speed, accel, (lo, hi), g, ops, mg, rate)
    bnd = hybrid.state_bounds(lp.params, m, 0.0, ops)
    b, a_m, brake = lp.b, lp.a_m, real(g.max_brake)
    abs_t = z3.If(t >= 0, t, -t)
    assume = [
        lo <= t,
        t <= hi,
        v_e >= 0,
        v_l >= 0,
        z3.Implies(t >= 0, z3.And(v_l <= v_e + a_m * t, v_l >= v_e - brake * t)),
        z3.Implies(t < 0, z3.And(v_e <= v_l - a_m * t, v_e >= v_l + brake * t)),
        z3.Implies(t == 0, z3.And(v_l == v_e, a_l == a_e)),
        a_e >= -b,
        a_e <= a_m,
        a_l >= -b,
        a_l <= a_m,
        a_l - a_e <= rate * abs_t,
        a_e - a_l <= rate * abs_t,
        lead >= 0,
        d >= dist - q(w.gap_error),
        speed >= 0,
        speed - v_e <= q(w.speed_error),
        v_e - speed <= q(w.speed_error),
        a_e <= accel + q(w.accel_error),
        e_r >= 0,
        e_r <= q(exact(u.lead_speed_error)) - q(w.speed_error),
        lead - v_l >= rel - e_r,
        *(x >= 0 for x in (mg.gap, mg.speed, mg.accel, mg.lead_speed)),
        rate >= 0,
    ]
    claim = z3.And(
        d >= real(bnd.gap),
        v_l <= real(bnd.speed),
        a_l <= real(bnd.accel),
        lead >= real(bnd.lead_speed),
        d + lp.lead_credit(lead) >= real(vmax.room(bnd, lp.vp, ops)),
    )
    show = {"lo": lo, "hi": hi, "t": t, "Speed": speed, "v_e": v_e, "v_l": v_l,
            "Accel": accel, "a_e": a_e, "a_l": a_l, "RelativeSpeed": rel, "lead": lead}  # fmt: skip
    return Query(ops, assume, claim, show)


def timing_sound(config: Config) -> Query:
    """Assume any monitor keys :mod:`safeacc.monitor.options` accepts (clock_error ce,
    send_budget, actuation_delay >= 0, command_timeout >= control.period Delta); the lead
    frame's stamp T_l [s] and the ego frame's T_e, each the start of the millisecond its
    sample fell in on a clock within ce of the monitor's: the true samples s_l in [T_l -
    ce, T_l + res + ce], s_e likewise; the decision at ``now``; the SpeedCommand handed to
    the bus by now + send_budget and applied by the vehicle within actuation_delay, at
    instant ``applied``; the vehicle keeps it at most command_timeout after that unless a
    newer one arrives (instant ``until``).
    Claim: s_l - s_e lies in ``offset_bounds(T_l, T_e)``; ``age = age_excess(now, T_l)``
    is >= 0, the command is applied by s_l + age + L (so the decision's reasoning
    instant, s_l + age, is no earlier than the instant the actuator receives the command
    minus the latency L), and it stops acting by s_l + age + L + Delta, the end of the
    envelope the admissibility test covers."""
    ops = fresh_ops()
    now, t_l, t_e, s_l, s_e, applied, until = reals("now T_l T_e s_l s_e applied until")
    ce, send, act, timeout = reals("clock_error send_budget actuation_delay command_timeout")
    period = q(exact(config.control.period))
    g = dataclasses.replace(_params(config), clock_error=ce, path=send + act + (timeout - period))
    lo, hi = offset_bounds(t_l, t_e, g, ops)
    age = age_excess(now, t_l, g, ops)
    latency, res = real(g.latency), real(g.resolution)
    assume = [
        ce >= 0,
        send > 0,
        act >= 0,
        timeout >= period,
        s_l >= t_l - ce,
        s_l <= t_l + res + ce,
        s_e >= t_e - ce,
        s_e <= t_e + res + ce,
        applied <= now + send + act,
        until <= applied + timeout,
    ]
    claim = z3.And(
        real(lo) <= s_l - s_e,
        s_l - s_e <= real(hi),
        real(age) >= 0,
        applied <= s_l + real(age) + latency,
        until <= s_l + real(age) + latency + period,
    )
    show = {"now": now, "T_l": t_l, "s_l": s_l, "applied": applied, "until": until}
    return Query(ops, assume, claim, show)


OBLIGATIONS = (
    Obligation("7a", "glue: old measurements moved forward stay sound", propagated),
    Obligation("9a", "monitor glue: frames at two instants aligned soundly", aligned_sound),
    Obligation("9b", "monitor glue: frame ages counted against the latency", timing_sound),
)
