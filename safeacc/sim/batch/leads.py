"""Each scenario's lead on the control grid, many instants per call.

:func:`lead_grid` gives ``scenario.lead(t)`` at the instants ``t`` (an array).  For the
library's own scenario classes (:mod:`safeacc.sim.scenarios`: :class:`Sinusoid`,
:class:`SuddenBrake`, :class:`Profile`, :class:`InstantStop`) it evaluates the
same formulas with numpy, one call per scenario for all instants, which is ~60x faster
than the per-instant Python calls that dominate a batched period otherwise (docs/
batch.md).  A scenario class defined elsewhere (such as the falsifier's families,
:mod:`safeacc.falsify.families`) gets the same speed by defining a ``lead_grid(t)`` method next
to its ``lead`` (:data:`LeadGrid`); it is used only when the class that defines the
effective ``lead`` also defines it, so a subclass that overrides ``lead`` alone is not
sampled with its parent's formulas.  Any other scenario is sampled by calling its
``lead`` at each instant: exact, slower.

The numpy formulas are the scalar ones, with the same branches (``t <= brake_time``,
``t >= times[-1]``, ...) applied per instant; ``numpy.sin``/``cos`` may differ from
:mod:`math`'s by an ulp, so positions agree to ~1e-13 m (tested against ``lead`` on
random instants for every class).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import cast

import numpy as np

from safeacc.sim.scenarios import InstantStop, Profile, Scenario, Sinusoid, SuddenBrake

LeadGrid = Callable[[Scenario, np.ndarray], np.ndarray]
"""A scenario class's own ``lead_grid(self, t)``: what :func:`lead_grid` returns."""


def lead_grid(scenario: Scenario, t: np.ndarray) -> np.ndarray:
    """(len(t) x 3): the lead's (position [m], speed [m/s], acceleration [m/s^2]) at the
    instants ``t`` [s] (1-D, non-negative)."""
    kind = type(scenario)
    if kind is Sinusoid:
        return _sinusoid(scenario, t)  # type: ignore[arg-type]
    if kind is SuddenBrake:
        return _sudden_brake(scenario, t)  # type: ignore[arg-type]
    if kind is Profile:
        return profile_grid(scenario, t)  # type: ignore[arg-type]
    if kind is InstantStop:
        return _instant_stop(scenario, t)  # type: ignore[arg-type]
    own = _own_lead_grid(kind)
    if own is not None:
        return own(scenario, t)
    return np.array([scenario.lead(float(x)) for x in t], dtype=float).reshape(t.size, 3)


def lead_rows(scenarios: Sequence[Scenario], t: np.ndarray) -> np.ndarray:
    """(rows x width x 3): :func:`lead_grid` of ``scenarios[r]`` at the instants ``t[r]``
    (rows x width), the same values to the bit.  The library's :class:`Sinusoid` and
    :class:`SuddenBrake` rows (also as an :class:`InstantStop`'s base) are evaluated in
    one numpy expression over all their rows, elementwise the scalar formulas of
    :func:`_sinusoid` and :func:`_sudden_brake`; every other row by :func:`lead_grid`.
    A batch's windows refill their rows at the same periods, so one call serves them
    all: the per-row Python calls were a sixth of a batched period."""
    out = np.empty((len(scenarios), t.shape[1], 3))
    vector = np.array([_vectorised(s) for s in scenarios], dtype=bool)
    if vector.any():
        index = np.flatnonzero(vector)
        out[index] = _rows([scenarios[int(r)] for r in index], t[index])
    for r in np.flatnonzero(~vector):
        out[r] = lead_grid(scenarios[int(r)], t[r])
    return out


def _vectorised(s: Scenario) -> bool:
    """True where :func:`_rows` evaluates the scenario: a sinusoid or a sudden brake,
    plain or as an instant stop's base."""
    plain: tuple[type, ...] = (Sinusoid, SuddenBrake)
    if type(s) is InstantStop:
        return type(s.base) in plain
    return type(s) in plain


def _rows(chosen: list[Scenario], t: np.ndarray) -> np.ndarray:
    """(len(chosen) x width x 3) for scenarios that are :func:`_vectorised`."""
    stop = np.array([s.stop_time if isinstance(s, InstantStop) else math.inf for s in chosen])
    bases = [s.base if isinstance(s, InstantStop) else s for s in chosen]
    base = cast("list[Sinusoid]", bases)
    a = np.array([s.amplitude or 0.0 for s in base])[:, None]
    w = np.array([2.0 * math.pi / (s.period or 1.0) for s in base])[:, None]
    v0 = np.array([s.base_speed for s in base])[:, None]
    out = _wave(a, w, v0, t)
    braking = [i for i, s in enumerate(base) if type(s) is SuddenBrake]
    for i in braking:  # the brake's scalars per row, then its instants at once
        s = cast("SuddenBrake", base[i])
        after = t[i] > s.brake_time
        if after.any():
            out[i, after] = _braking(s, t[i, after])
    stopped = np.isfinite(stop)
    if stopped.any():
        after = t >= stop[:, None]
        where = np.flatnonzero(stopped)
        frozen = np.zeros(len(chosen))
        frozen[where] = [base[i].lead(float(stop[i]))[0] for i in where]
        out[..., 0] = np.where(after, frozen[:, None], out[..., 0])
        out[..., 1:] = np.where(after[..., None], 0.0, out[..., 1:])
    return out


def _own_lead_grid(kind: type) -> LeadGrid | None:
    """The ``lead_grid`` of the class in ``kind``'s MRO that defines ``lead``, if any."""
    for klass in kind.__mro__:
        if "lead" in vars(klass):
            return vars(klass).get("lead_grid")
    return None


def _sinusoid(s: Sinusoid, t: np.ndarray) -> np.ndarray:
    a, w = s.amplitude or 0.0, 2.0 * math.pi / (s.period or 1.0)
    return _wave(a, w, s.base_speed, t)


def _wave(
    a: float | np.ndarray, w: float | np.ndarray, v0: float | np.ndarray, t: np.ndarray
) -> np.ndarray:
    """(*t.shape x 3): ``Sinusoid.lead``'s formulas at the instants ``t`` for amplitude
    ``a``, angular frequency ``w`` and base speed ``v0`` (numbers, or columns broadcast
    against rows of ``t``: the same elementwise operations either way)."""
    out = np.empty((*t.shape, 3))
    out[..., 0] = v0 * t + a / w * (1.0 - np.cos(w * t))
    out[..., 1] = np.maximum(v0 + a * np.sin(w * t), 0.0)
    out[..., 2] = a * w * np.cos(w * t)
    return out


def _sudden_brake(s: SuddenBrake, t: np.ndarray) -> np.ndarray:
    out = _sinusoid(s, t)
    after = t > s.brake_time
    if after.any():
        out[after] = _braking(s, t[after])
    return out


def _braking(s: SuddenBrake, t: np.ndarray) -> np.ndarray:
    """(len(t) x 3): the lead of ``s`` at the instants ``t``, all after its brake time."""
    pos_b, speed_b, _ = Sinusoid.lead(s, s.brake_time)
    rate = s.brake_rate or 0.0
    t_stop = speed_b / rate
    dt = t - s.brake_time
    stopped = dt >= t_stop
    part = np.empty((dt.size, 3))
    part[:, 0] = np.where(
        stopped, pos_b + 0.5 * speed_b * t_stop, pos_b + speed_b * dt - 0.5 * rate * dt * dt
    )
    part[:, 1] = np.where(stopped, 0.0, np.maximum(speed_b - rate * dt, 0.0))
    part[:, 2] = np.where(stopped, 0.0, -rate)
    return part


def profile_grid(s: Profile, t: np.ndarray) -> np.ndarray:
    """:meth:`safeacc.sim.scenarios.Profile.lead`'s formulas at the instants ``t`` (also for
    a subclass that post-processes them)."""
    ts, vs, ps = (np.asarray(x) for x in (s.times, s.speeds, s.positions))
    out = np.empty((t.size, 3))
    end = t >= ts[-1]
    out[end, 0] = ps[-1] + vs[-1] * (t[end] - ts[-1])
    out[end, 1] = vs[-1]
    out[end, 2] = 0.0
    inside = ~end
    ti = t[inside]
    i = np.maximum(np.searchsorted(ts, ti, side="right") - 1, 0)  # bisect_right - 1
    h = ts[i + 1] - ts[i]
    slope = (vs[i + 1] - vs[i]) / h
    dt = ti - ts[i]
    out[inside, 0] = ps[i] + vs[i] * dt + 0.5 * slope * dt * dt
    out[inside, 1] = vs[i] + slope * dt
    out[inside, 2] = slope
    return out


def _instant_stop(s: InstantStop, t: np.ndarray) -> np.ndarray:
    if s.base is None:
        raise ValueError(f"{s.name}: an InstantStop scenario needs a base scenario")
    out = lead_grid(s.base, t)
    after = t >= s.stop_time
    out[after, 0] = s.base.lead(s.stop_time)[0]
    out[after, 1:] = 0.0
    return out
