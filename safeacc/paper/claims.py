"""Every qualitative claim of the paper's evaluation, as data plus a small predicate.

Each :class:`Claim` quotes the paper's sentence, names its section, states the
criterion we test it by and holds a predicate over one reading's records (the MPC's
records, which do not depend on the reading, plus that reading's Safe and Hybrid
records; :class:`Data`).  :func:`evaluate` runs every claim under every reading;
:func:`best_reading` ranks the readings.

Conventions of the criteria (stated once, used throughout):

* "nominal scenarios" are the 9 sinusoids (A in {6, 9, 12} m/s, T in {10, 20, 30} s),
  "out of nominal" the 27 sudden brakes; M_p, M_o, M_c are the paper's metrics
  (:mod:`safeacc.sim.metrics`);
* a statement without a qualifier ("Safe keeps a smaller gap") must hold in every one
  of the 9 nominal scenarios; "in most cases" / "in general" means in at least 5 of 9;
  "in some cases" in at least 1;
* "much" larger or smaller means by a factor of 2 or more; "slightly" outperformed
  means within 20 %; "very small" share means at most 5 %, "non-negligible" at least 5 %;
* time-series criteria (speed variation, gap swing, tracking error) use the steady
  state, the second half of each run (t >= t_sim / 2 = 50 s), on the record's series
  sampled every 0.5 s, so the start from rest does not count;
* a comparison involving NaN (e.g. M_o of a run that collided) is false;
* a claim whose runs are missing is "n/a" (neither holds nor fails) and is not counted
  as held.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from safeacc.core.config import READINGS
from safeacc.paper.evaluate import AMPLITUDES, BRAKE_RATES, PAPER, PERIODS

Record = dict[str, Any]
CONTROLLERS = ("hybrid", "mpc", "safe")
AT = tuple[float, float]
"""(A [m/s], T [s]) of a sinusoid."""
NOMINAL: tuple[AT, ...] = tuple((a, t) for a in AMPLITUDES for t in PERIODS)
MOST = 5
"""'In most cases': at least 5 of the 9 nominal scenarios."""
MUCH = 2.0
"""'Much' larger or smaller: a factor of at least 2."""
SLIGHTLY = 0.8
"""'Slightly outperformed': at least 80 % of the better value."""
SMALL_SHARE = 0.05
"""'Very small' share (at most) and 'non-negligible' share (at least)."""
CLOSE_TRACKING = 0.1
"""'Closely follows': steady-state RMS speed error at most 10 % of the amplitude A."""
ABOVE = 0.1
"""[m/s]: one speed line is 'above' another when higher by more than this."""
REACTION_DELAY = 3.0
"""[s] after the braking onset at which 'reacting' is checked."""


class Missing(LookupError):
    """A run a claim needs is not among the records."""


def _tag(at: AT) -> str:
    return f"A{at[0]:g}T{at[1]:g}"


def _g(x: float) -> str:
    return "nan" if x != x else f"{x:.4g}"


@dataclass(frozen=True)
class Data:
    """One reading's records of the paper's grid, with accessors the predicates share."""

    records: Sequence[Record]

    def run(self, controller: str, at: AT, rate: float | None = None) -> Record:
        """The record of ``controller`` on the sinusoid ``at`` (braking at ``rate``)."""
        kind = "nominal" if rate is None else "out_of_nominal"
        for r in self.records:
            s = r["scenario"]
            if (
                r["controller"] == controller
                and s["kind"] == kind
                and (s["amplitude"], s["period"]) == at
                and s.get("brake_rate") == rate
            ):
                return r
        where = _tag(at) + (f" at {rate:g} m/s^2" if rate is not None else " nominal")
        raise Missing(f"no {controller} run {where}")

    def metric(self, controller: str, key: str, at: AT, rate: float | None = None) -> float:
        value = self.run(controller, at, rate)["metrics"][key]
        return math.nan if value is None else float(value)

    def share(self, mode: str, at: AT) -> float:
        """The Hybrid's nominal time share of ``mode``."""
        return float(self.run("hybrid", at)["metrics"]["time_share"][mode])

    def series(self, controller: str, at: AT, rate: float | None = None) -> dict[str, np.ndarray]:
        run = self.run(controller, at, rate)
        if "series" not in run:
            raise Missing(f"no series in the {controller} run {_tag(at)}")
        return {
            k: np.asarray(v, dtype=str if k == "mode" else float) for k, v in run["series"].items()
        }

    def steady(self, controller: str, at: AT) -> dict[str, np.ndarray]:
        """The nominal run's series over its second half (t >= t_sim / 2)."""
        s = self.series(controller, at)
        keep = s["t"] >= s["t"][-1] / 2.0
        return {k: v[keep] for k, v in s.items()}

    def collisions(self, controller: str, rate: float) -> list[AT]:
        """The (A, T) whose run of ``controller`` at ``rate`` [m/s^2] collides."""
        return [at for at in NOMINAL if self.run(controller, at, rate)["metrics"]["collided"]]


@dataclass(frozen=True)
class Outcome:
    """A claim's verdict on one reading: held (True/False, None = n/a) and the numbers."""

    holds: bool | None
    evidence: str

    @property
    def verdict(self) -> str:
        return {True: "holds", False: "fails", None: "n/a"}[self.holds]


Predicate = Callable[[Data], tuple[bool, str]]


@dataclass(frozen=True)
class Claim:
    """One qualitative statement of the paper and how we test it."""

    key: str
    section: str
    quote: str
    criterion: str
    predicate: Predicate
    controllers: tuple[str, ...]
    """The controllers it is about; a claim about the MPC alone is the same for every
    reading."""

    def check(self, data: Data) -> Outcome:
        try:
            ok, evidence = self.predicate(data)
        except Missing as exc:
            return Outcome(None, f"missing data: {exc}")
        return Outcome(bool(ok), evidence)


# --- helpers -----------------------------------------------------------------------------


def _per_scenario(
    data: Data, test: Callable[[AT], tuple[bool, str]], need: int
) -> tuple[bool, str]:
    """``test`` on each nominal scenario; holds when it holds in at least ``need`` of 9."""
    results = {at: test(at) for at in NOMINAL}
    held = [at for at, (ok, _) in results.items() if ok]
    shown = [f"{_tag(at)} {txt}" for at, (ok, txt) in results.items() if not ok]
    label = "fails in" if shown else "holds in all"
    detail = f"; {label}: " + ", ".join(shown) if shown else ""
    return len(held) >= need, f"{len(held)}/9 (need {need}){detail}"


def _compare(
    key: str,
    higher: str,
    lower: Sequence[str],
    need: int,
    factor: float = 1.0,
) -> Predicate:
    """Metric ``key`` of ``higher`` > ``factor`` x that of each of ``lower``, in ``need`` of 9."""

    def predicate(data: Data) -> tuple[bool, str]:
        def test(at: AT) -> tuple[bool, str]:
            top = data.metric(higher, key, at)
            others = [data.metric(c, key, at) for c in lower]
            ok = all(top > factor * o for o in others)
            return ok, f"{_g(top)} vs " + "/".join(_g(o) for o in others)

        return _per_scenario(data, test, need)

    return predicate


def _lower(key: str, lower: str, higher: Sequence[str], need: int) -> Predicate:
    """Metric ``key`` of ``lower`` < that of each of ``higher``, in ``need`` of 9."""

    def predicate(data: Data) -> tuple[bool, str]:
        def test(at: AT) -> tuple[bool, str]:
            low = data.metric(lower, key, at)
            others = [data.metric(c, key, at) for c in higher]
            return all(low < o for o in others), f"{_g(low)} vs " + "/".join(_g(o) for o in others)

        return _per_scenario(data, test, need)

    return predicate


def _tracking_rms(data: Data, controller: str, at: AT) -> float:
    s = data.steady(controller, at)
    return float(np.sqrt(np.mean((s["ego_speed"] - s["lead_speed"]) ** 2)))


def _speed_std(data: Data, controller: str, at: AT) -> float:
    return float(np.std(data.steady(controller, at)["ego_speed"]))


def _gap_swing(data: Data, controller: str, at: AT) -> float:
    gap = data.steady(controller, at)["gap"]
    return float(gap.max() - gap.min())


def _count_at(data: Data, controller: str, rate: float, expected: int) -> tuple[bool, str]:
    hits = data.collisions(controller, rate)
    where = ", ".join(_tag(at) for at in hits) or "none"
    return len(hits) == expected, f"{len(hits)}/9 collide at {rate:g} m/s^2 ({where})"


# --- the predicates ----------------------------------------------------------------------


def _mpc_tracks_lead(data: Data) -> tuple[bool, str]:
    rms = {at: _tracking_rms(data, "mpc", at) for at in NOMINAL}
    better = all(rms[(a, 30.0)] < rms[(a, 10.0)] for a in AMPLITUDES)
    close = all(rms[(a, 30.0)] <= CLOSE_TRACKING * a for a in AMPLITUDES)
    text = "; ".join(
        f"A{a:g}: T10 {rms[(a, 10.0)]:.2f}, T30 {rms[(a, 30.0)]:.2f} m/s" for a in AMPLITUDES
    )
    return better and close, f"RMS(v_e - v_a) {text}"


def _crosses_vmax(data: Data) -> tuple[bool, str]:
    over = {at: data.metric("mpc", "max_speed_over_vmax", at) for at in NOMINAL}
    ideal = {at: data.metric("mpc", "max_speed_over_ideal_vmax", at) for at in NOMINAL}
    hits = [at for at, x in over.items() if x > 0.0]
    hits_ideal = [at for at, x in ideal.items() if x > 0.0]
    worst = max(over, key=lambda k: over[k])
    return bool(hits), (
        f"v_e > v_max in {len(hits)}/9 ({', '.join(map(_tag, hits)) or 'none'}; largest "
        f"{over[worst]:.2f} m/s at {_tag(worst)}); v_e > sqrt(2 b d) in {len(hits_ideal)}/9"
    )


def _safe_less_speed_variation(data: Data) -> tuple[bool, str]:
    def test(at: AT) -> tuple[bool, str]:
        s, m = _speed_std(data, "safe", at), _speed_std(data, "mpc", at)
        return s < m, f"{s:.2f} vs {m:.2f} m/s"

    return _per_scenario(data, test, len(NOMINAL))


def _mp_gap_grows_with_a(data: Data) -> tuple[bool, str]:
    def gap(a: float) -> float:
        return float(
            np.mean(
                [
                    abs(
                        data.metric("safe", "performance", at)
                        - data.metric("mpc", "performance", at)
                    )
                    for at in ((a, t) for t in PERIODS)
                ]
            )
        )

    diff = [gap(a) for a in AMPLITUDES]
    ok = all(x < y for x, y in itertools.pairwise(diff))
    return ok, "mean |M_p Safe - M_p MPC| " + ", ".join(
        f"A{a:g} {d:.4f}" for a, d in zip(AMPLITUDES, diff, strict=True)
    )


def _mpc_smaller_gap_swing(data: Data) -> tuple[bool, str]:
    ratio = {
        at: _gap_swing(data, "mpc", at) / max(_gap_swing(data, "safe", at), 1e-9) for at in NOMINAL
    }
    much = [at for at in NOMINAL if ratio[at] <= 1.0 / MUCH]
    trend = ratio[(12.0, 30.0)] < ratio[(6.0, 10.0)]
    return len(much) == len(NOMINAL) and trend, (
        f"swing MPC/Safe <= 1/{MUCH:g} in {len(much)}/9 ("
        + ", ".join(f"{_tag(at)} {ratio[at]:.2f}" for at in NOMINAL)
        + f"); A12T30 {ratio[(12.0, 30.0)]:.2f} vs A6T10 {ratio[(6.0, 10.0)]:.2f}"
    )


def _safe_much_more_comfortable_small(data: Data) -> tuple[bool, str]:
    at = (6.0, 10.0)
    s, m = data.metric("safe", "comfort", at), data.metric("mpc", "comfort", at)
    return s >= MUCH * m, f"A6T10: M_c Safe {_g(s)} vs MPC {_g(m)} (ratio {_g(s / m)})"


def _safe_less_comfortable_t30(data: Data) -> tuple[bool, str]:
    pairs = {
        a: (data.metric("safe", "comfort", (a, 30.0)), data.metric("mpc", "comfort", (a, 30.0)))
        for a in AMPLITUDES
    }
    ok = all(s < m for s, m in pairs.values())
    return ok, "T30 M_c Safe vs MPC: " + ", ".join(
        f"A{a:g} {_g(s)} vs {_g(m)}" for a, (s, m) in pairs.items()
    )


def _both_react(data: Data) -> tuple[bool, str]:
    rate = 12.0
    late: list[str] = []
    for c in ("mpc", "safe"):
        for at in NOMINAL:
            run = data.run(c, at, rate)
            s = data.series(c, at, rate)
            onset = float(run["scenario"]["brake_time"])
            t = s["t"]
            if t[-1] < onset + REACTION_DELAY:
                continue  # collided (or ended) before: not a failure to react
            v0 = float(np.interp(onset, t, s["ego_speed"]))
            v1 = float(np.interp(onset + REACTION_DELAY, t, s["ego_speed"]))
            if not v1 < v0:
                late.append(f"{c} {_tag(at)} ({v0:.1f} -> {v1:.1f} m/s)")
    return not late, (
        f"ego speed {REACTION_DELAY:g} s after the onset below the speed at the onset in "
        f"{18 - len(late)}/18 runs" + (": not in " + ", ".join(late) if late else "")
    )


def _never_collides(controller: str) -> Predicate:
    def predicate(data: Data) -> tuple[bool, str]:
        hits = [
            f"{_tag(at)} nominal"
            for at in NOMINAL
            if data.run(controller, at)["metrics"]["collided"]
        ]
        for rate in BRAKE_RATES:
            hits += [f"{_tag(at)} at {rate:g}" for at in data.collisions(controller, rate)]
        return not hits, f"{len(hits)}/36 runs collide" + (f" ({', '.join(hits)})" if hits else "")

    return predicate


def _count(rate: float, expected: int) -> Predicate:
    return lambda data: _count_at(data, "mpc", rate, expected)


def _collides_for_large_t(data: Data) -> tuple[bool, str]:
    hits = data.collisions("mpc", 12.0)
    ok = bool(hits) and all(t >= 20.0 for _, t in hits) and any(t == 30.0 for _, t in hits)
    return ok, f"MPC collides at 12 m/s^2 in {', '.join(map(_tag, hits)) or 'none'}"


def _collides_after_40(data: Data) -> tuple[bool, str]:
    m = data.run("mpc", (12.0, 30.0), 12.0)["metrics"]
    t = m["collision_time"]
    if not m["collided"]:
        return False, "A12T30 at 12 m/s^2: no collision"
    onset = data.run("mpc", (12.0, 30.0), 12.0)["scenario"].get("brake_time")
    return t > 40.0, f"A12T30 at 12 m/s^2 collides at {t:.2f} s (braking onset {onset:g} s)"


def _mpc_better_mp_mo(data: Data) -> tuple[bool, str]:
    mp = sum(
        data.metric("mpc", "performance", at) > data.metric("safe", "performance", at)
        for at in NOMINAL
    )
    mo = sum(
        data.metric("mpc", "occupancy", at) > data.metric("safe", "occupancy", at) for at in NOMINAL
    )
    return (
        mp >= MOST and mo >= MOST,
        f"M_p MPC > Safe in {mp}/9, M_o MPC > Safe in {mo}/9 (need {MOST} each)",
    )


def _vsafe_above_vmpc(data: Data) -> tuple[bool, str]:
    safe_share = {at: data.share("safe", at) for at in NOMINAL}
    falling = total = 0
    for at in NOMINAL:
        s = data.series("hybrid", at)
        dv = np.diff(s["lead_speed"])
        chosen = s["mode"][:-1] == "safe"
        total += int(chosen.sum())
        falling += int((chosen & (dv < 0.0)).sum())
    used = [at for at, x in safe_share.items() if x > 0.0]
    frac = falling / total if total else math.nan
    ok = bool(used) and frac > 0.5
    return ok, (
        f"Hybrid picks v_safe in {len(used)}/9 nominal runs (mean share "
        f"{np.mean(list(safe_share.values())):.0%}); lead speed falling in {_g(100 * frac)} % "
        "of those samples"
    )


def _hybrid_tracks_lead(data: Data) -> tuple[bool, str]:
    rms = {c: {a: _tracking_rms(data, c, (a, 30.0)) for a in AMPLITUDES} for c in CONTROLLERS}
    ok = all(rms["hybrid"][a] <= CLOSE_TRACKING * a for a in AMPLITUDES)
    return ok, "T30 RMS(v_e - v_a) Hybrid/MPC/Safe: " + ", ".join(
        f"A{a:g} " + "/".join(f"{rms[c][a]:.2f}" for c in CONTROLLERS) + " m/s" for a in AMPLITUDES
    )


def _hybrid_above_mpc(data: Data) -> tuple[bool, str]:
    at = (9.0, 30.0)
    h, m = data.series("hybrid", at), data.series("mpc", at)
    n = min(h["t"].size, m["t"].size)
    t = h["t"][:n]
    window = (t >= 15.0) & (t <= 25.0)
    diff = (h["ego_speed"][:n] - m["ego_speed"][:n])[window]
    best = float(diff.max()) if diff.size else math.nan
    return best > ABOVE, f"A9T30, 15-25 s: max(v_hybrid - v_mpc) = {_g(best)} m/s"


def _safe_most_comfortable_small(data: Data) -> tuple[bool, str]:
    at = (6.0, 10.0)
    s, m, h = (data.metric(c, "comfort", at) for c in ("safe", "mpc", "hybrid"))
    return s > m and s > h, f"A6T10 M_c: Safe {_g(s)}, MPC {_g(m)}, Hybrid {_g(h)}"


LARGE: tuple[AT, ...] = tuple((a, t) for a in (9.0, 12.0) for t in (20.0, 30.0))
"""'When they become larger': A >= 9 m/s and T >= 20 s."""


def _hybrid_comfort_large(data: Data) -> tuple[bool, str]:
    cells, ok = [], True
    for at in LARGE:
        s, h, m = (data.metric(c, "comfort", at) for c in ("safe", "hybrid", "mpc"))
        good = s < h < m and h >= SLIGHTLY * m
        ok &= good
        cells.append(f"{_tag(at)} S {_g(s)} H {_g(h)} M {_g(m)}{'' if good else ' (no)'}")
    return ok, "; ".join(cells)


def _shares(data: Data) -> dict[str, float]:
    return {
        m: float(np.mean([data.share(m, at) for at in NOMINAL])) for m in ("mpc", "safe", "vmax")
    }


def _share_text(sh: dict[str, float]) -> str:
    return f"nominal mean: MPC {sh['mpc']:.1%}, Safe {sh['safe']:.1%}, v_max {sh['vmax']:.1%}"


def _mpc_largest_share(data: Data) -> tuple[bool, str]:
    sh = _shares(data)
    per = sum(
        data.share("mpc", at) > max(data.share("safe", at), data.share("vmax", at))
        for at in NOMINAL
    )
    return sh["mpc"] > max(sh["safe"], sh["vmax"]), f"{_share_text(sh)}; MPC largest in {per}/9"


def _safe_share_non_negligible(data: Data) -> tuple[bool, str]:
    sh = _shares(data)
    return sh["safe"] >= SMALL_SHARE, _share_text(sh)


def _vmax_share_small(data: Data) -> tuple[bool, str]:
    sh = _shares(data)
    top = max(NOMINAL, key=lambda at: data.share("vmax", at))
    return sh[
        "vmax"
    ] <= SMALL_SHARE, f"{_share_text(sh)}; largest {data.share('vmax', top):.1%} at {_tag(top)}"


def _upward_closed(data: Data) -> tuple[bool, str]:
    hits = set(data.collisions("mpc", 12.0))
    closed = all((a2, t2) in hits for (a, t) in hits for (a2, t2) in NOMINAL if a2 >= a and t2 >= t)
    where = ", ".join(_tag(at) for at in NOMINAL if at in hits) or "none"
    return bool(hits) and closed, f"MPC collides at 12 m/s^2 in {where}" + (
        "" if closed else " (not closed under larger A and T)"
    )


CLAIMS: tuple[Claim, ...] = (
    Claim(
        "mpc-tracks-lead", "2.3",
        "the MPC Controller closely follows the speed of the vehicle ahead, in particular when "
        "the period of the speed function increases, e.g., T = 30 s",
        "MPC's steady-state RMS(v_e - v_a) is smaller at T = 30 than at T = 10 for every A, and "
        f"at most {CLOSE_TRACKING:.0%} of A at T = 30",
        _mpc_tracks_lead, ("mpc",),
    ),
    Claim(
        "mpc-crosses-vmax", "2.3",
        "the speed of the MPC Controller cannot avoid unsafe situations as shown in Fig. "
        "velocity-plot when the orange line (v_mpc) crosses the red line (v_max)",
        "in at least 1 nominal scenario the MPC's ego speed exceeds the v_max of its trace (the "
        "configured v_max model) at some sample",
        _crosses_vmax, ("mpc",),
    ),
    Claim(
        "safe-less-speed-variation", "2.3",
        "the Safe Controller is less sensitive to speed changes of the vehicle ahead and allows "
        "smaller speed variation due to safety constraints",
        "steady-state standard deviation of the ego speed: Safe < MPC in every nominal scenario",
        _safe_less_speed_variation, ("safe", "mpc"),
    ),
    Claim(
        "safe-higher-mp", "2.3",
        "in most cases, the Safe Controller produces higher average speeds than the MPC "
        "Controller and thus maintains slightly higher ratios",
        f"M_p Safe > M_p MPC in at least {MOST} of 9 nominal scenarios",
        _compare("performance", "safe", ("mpc",), MOST), ("safe", "mpc"),
    ),
    Claim(
        "mp-difference-grows-with-a", "2.3",
        "the differences increase when the amplitude of the speed function becomes larger, e.g., "
        "A = 12",
        "the mean over T of |M_p Safe - M_p MPC| strictly increases from A = 6 to 9 to 12",
        _mp_gap_grows_with_a, ("safe", "mpc"),
    ),
    Claim(
        "mpc-smaller-gap-swing", "2.3",
        "the amplitude variation for the MPC Controller is much smaller, especially when the "
        "period and the amplitude of the speed function are larger",
        f"steady-state gap swing (max - min) of the MPC at most 1/{MUCH:g} of the Safe "
        "Controller's in every nominal scenario, and the ratio smaller at A = 12, T = 30 than "
        "at A = 6, T = 10",
        _mpc_smaller_gap_swing, ("safe", "mpc"),
    ),
    Claim(
        "safe-smaller-mean-gap", "2.3",
        "the Safe Controller maintains a smaller relative distance on average than the MPC "
        "Controller",
        "mean gap (1/t_sim) integral d dt: Safe < MPC in every nominal scenario",
        _lower("mean_gap", "safe", ("mpc",), len(NOMINAL)), ("safe", "mpc"),
    ),
    Claim(
        "safe-higher-mo", "2.3",
        "This observation is confirmed by the higher occupancy metrics for the Safe Controller "
        "provided in Table metrics-10",
        "M_o Safe > M_o MPC in every nominal scenario",
        _compare("occupancy", "safe", ("mpc",), len(NOMINAL)), ("safe", "mpc"),
    ),
    Claim(
        "safe-much-more-comfortable-small", "2.3",
        "comfort for the Safe Controller is much higher than for the MPC Controller when the "
        "period and the amplitude of the speed function are small",
        f"at A = 6, T = 10: M_c Safe >= {MUCH:g} x M_c MPC",
        _safe_much_more_comfortable_small, ("safe", "mpc"),
    ),
    Claim(
        "safe-less-comfortable-t30", "2.3",
        "for larger periods, e.g. T = 30, the Safe Controller is less comfortable",
        "at T = 30: M_c Safe < M_c MPC for every A",
        _safe_less_comfortable_t30, ("safe", "mpc"),
    ),
    Claim(
        "both-react", "2.3",
        "both controllers react to a sudden brake of the vehicle ahead",
        f"at 12 m/s^2, in every scenario, the ego speed of MPC and of Safe {REACTION_DELAY:g} s "
        "after the braking onset is below its speed at the onset (runs that collided before are "
        "not counted against)",
        _both_react, ("safe", "mpc"),
    ),
    Claim(
        "safe-never-collides", "2.3, 3.1",
        "The Safe Controller always maintains a safe distance between the two vehicles, thus "
        "avoiding collision",
        "no Safe run collides: 9 nominal and 27 out-of-nominal scenarios",
        _never_collides("safe"), ("safe",),
    ),
    Claim(
        "mpc-2-of-9-at-12", "2.3, 3.2",
        "the MPC Controller is unsafe in two out of nine cases / There are two out of nine "
        "settings where the MPC control policy results in collision",
        "exactly 2 of the 9 MPC runs at 12 m/s^2 collide",
        _count(12.0, 2), ("mpc",),
    ),
    Claim(
        "mpc-collides-large-t", "2.3",
        "in particular, when the period of the speed function becomes large",
        "at 12 m/s^2 the MPC collides somewhere, only where T >= 20 s, and at least once at T = "
        "30 s",
        _collides_for_large_t, ("mpc",),
    ),
    Claim(
        "mpc-collides-after-40s", "2.3",
        "we can see that a collision occurs after 40 seconds when T= 30 s and A = 12 m/s",
        "the MPC run A = 12, T = 30 at 12 m/s^2 collides, at t > 40 s",
        _collides_after_40, ("mpc",),
    ),
    Claim(
        "mpc-better-mp-mo", "3.1",
        "in most cases the MPC Controller is slightly better in terms of performance and occupancy",
        f"M_p MPC > M_p Safe and M_o MPC > M_o Safe, each in at least {MOST} of 9 (section 2.3 "
        "says the opposite; both are tested)",
        _mpc_better_mp_mo, ("safe", "mpc"),
    ),
    Claim(
        "safe-more-comfortable", "3.1",
        "As expected the Safe Controller preserves safety in all scenarios and assures more "
        "comfortable driving",
        f"M_c Safe > M_c MPC in at least {MOST} of 9 (the safety half is safe-never-collides)",
        _compare("comfort", "safe", ("mpc",), MOST), ("safe", "mpc"),
    ),
    Claim(
        "vsafe-above-vmpc", "3.1",
        "In nominal conditions it can happen that v_mpc <= v_safe. This is the case when the "
        "distance d is large enough and the speed of the vehicle ahead is decreasing",
        "the Hybrid picks v_safe in at least 1 nominal run, and the lead's speed is falling at "
        "more than half of the samples where it does",
        _vsafe_above_vmpc, ("hybrid",),
    ),
    Claim(
        "safe-improves-occupancy", "3.1",
        "our Safe Controller contributes not only to safety but also to a large extent to "
        "performance and comfort and even in some cases to improve occupancy",
        "occupancy part: M_o Hybrid > M_o MPC in at least 1 of 9 nominal scenarios",
        _compare("occupancy", "hybrid", ("mpc",), 1), ("hybrid", "mpc"),
    ),
    Claim(
        "hybrid-tracks-lead", "3.2",
        "It shows that the Hybrid Controller can also track the speed of the vehicle ahead "
        "closely, taking the best from the two controllers",
        "'closely' as for the MPC: the Hybrid's steady-state RMS(v_e - v_a) at T = 30 at most "
        f"{CLOSE_TRACKING:.0%} of A for every A (the MPC's and Safe's are shown)",
        _hybrid_tracks_lead, ("hybrid",),
    ),
    Claim(
        "hybrid-above-mpc-a9-t30", "3.2",
        "the purple line can be above the orange line, for instance during simulation time "
        "around 20 seconds when T = 30 and A =9",
        f"at A = 9, T = 30 the Hybrid's speed exceeds the MPC's by more than {ABOVE:g} m/s at "
        "some sample in 15 s <= t <= 25 s",
        _hybrid_above_mpc, ("hybrid", "mpc"),
    ),
    Claim(
        "hybrid-best-mp", "3.2",
        "Note that the Hybrid Controller outperforms the two other controllers",
        "M_p Hybrid > M_p MPC and > M_p Safe in every nominal scenario",
        _compare("performance", "hybrid", ("mpc", "safe"), len(NOMINAL)), ("hybrid", "safe", "mpc"),
    ),
    Claim(
        "hybrid-smaller-gap", "3.2",
        "As expected the distance maintained by the Hybrid Controller is in general smaller",
        f"mean gap Hybrid < mean gap MPC and Safe in at least {MOST} of 9",
        _lower("mean_gap", "hybrid", ("mpc", "safe"), MOST), ("hybrid", "safe", "mpc"),
    ),
    Claim(
        "hybrid-best-mo", "3.2",
        "The Hybrid Controller achieves higher occupancy than the other two controllers",
        "M_o Hybrid > M_o MPC and > M_o Safe in every nominal scenario",
        _compare("occupancy", "hybrid", ("mpc", "safe"), len(NOMINAL)), ("hybrid", "safe", "mpc"),
    ),
    Claim(
        "safe-most-comfortable-small", "3.2",
        "when the period and the amplitude of the speed function are small, the Safe Controller "
        "produces the most comfortable driving policies",
        "at A = 6, T = 10: M_c Safe > M_c MPC and > M_c Hybrid",
        _safe_most_comfortable_small, ("hybrid", "safe", "mpc"),
    ),
    Claim(
        "hybrid-comfort-large", "3.2",
        "when they become larger, the Hybrid Controller is better than the Safe Controller and "
        "is slightly outperformed by the MPC Controller",
        "for A >= 9 and T >= 20 (4 scenarios): M_c Safe < M_c Hybrid < M_c MPC and M_c Hybrid "
        f">= {SLIGHTLY:g} x M_c MPC",
        _hybrid_comfort_large, ("hybrid", "safe", "mpc"),
    ),
    Claim(
        "mpc-largest-share", "3.2",
        "We can see that the MPC Controller contributes more than the other two",
        "the Hybrid's mean nominal time share of MPC exceeds those of v_safe and of v_max",
        _mpc_largest_share, ("hybrid",),
    ),
    Claim(
        "safe-share-non-negligible", "3.2",
        "while the contribution of the Safe Controller is non-negligible",
        f"the Hybrid's mean nominal time share of v_safe >= {SMALL_SHARE:.0%}",
        _safe_share_non_negligible, ("hybrid",),
    ),
    Claim(
        "vmax-share-small", "3.2",
        "The maximal safe speed v_max is applied to a very small percentage of cases to ensure "
        "safety",
        f"the Hybrid's mean nominal time share of v_max <= {SMALL_SHARE:.0%}",
        _vmax_share_small, ("hybrid",),
    ),
    Claim(
        "mpc-unsafe-larger-a-t", "3.2",
        "Note that the MPC Controller becomes unsafe for increasing amplitude and period of the "
        "speed of the vehicle ahead",
        "at 12 m/s^2 the colliding (A, T) are non-empty and closed upwards: if (A, T) collides, "
        "so does every (A', T') with A' >= A, T' >= T",
        _upward_closed, ("mpc",),
    ),
    Claim(
        "mpc-safe-at-4", "3.2, Annex A",
        "the MPC Controller is safe for all scenarios with braking rate 4 m/s^2",
        "0 of the 9 MPC runs at 4 m/s^2 collide",
        _count(4.0, 0), ("mpc",),
    ),
    Claim(
        "mpc-1-of-9-at-8", "3.2, Annex A",
        "while it is fails to be safe in one out of nine scenarios with braking rate 8 m/s^2",
        "exactly 1 of the 9 MPC runs at 8 m/s^2 collides",
        _count(8.0, 1), ("mpc",),
    ),
    Claim(
        "hybrid-never-collides", "1",
        "We show that the combined use of v_mpc, v_safe and v_max ensures both efficiency and "
        "safety in nominal conditions and moreover safety is preserved in out-of-nominal "
        "situations",
        "no Hybrid run collides: 9 nominal and 27 out-of-nominal scenarios",
        _never_collides("hybrid"), ("hybrid",),
    ),
)  # fmt: skip


def reading_data(records: Sequence[Record], reading: str) -> Data:
    """The MPC's records of the paper's grid plus ``reading``'s Safe and Hybrid records."""
    grid = [
        r for r in records if r.get("study", PAPER) == PAPER and r["scenario"]["kind"] != "profile"
    ]
    return Data([r for r in grid if r["controller"] == "mpc" or r["reading"] == reading])


def readings_present(records: Sequence[Record]) -> list[str]:
    """The readings with Hybrid records on the paper's grid, in :data:`READINGS` order."""
    found = {
        r["reading"]
        for r in records
        if r.get("study", PAPER) == PAPER and r["controller"] == "hybrid"
    }
    return [k for k in READINGS if k in found]


def evaluate(
    records: Sequence[Record], claims: Sequence[Claim] = CLAIMS
) -> dict[str, list[Outcome]]:
    """Per reading present in ``records``: each claim's outcome, in ``claims`` order."""
    return {
        reading: [c.check(reading_data(records, reading)) for c in claims]
        for reading in readings_present(records)
    }


def held(outcomes: Sequence[Outcome]) -> int:
    """How many claims hold (n/a does not count)."""
    return sum(o.holds is True for o in outcomes)


def mpc_share(records: Sequence[Record], reading: str) -> float:
    """The Hybrid's mean nominal MPC time share under ``reading`` (the tie-break)."""
    data = reading_data(records, reading)
    rows = [
        r
        for r in data.records
        if r["controller"] == "hybrid" and r["scenario"]["kind"] == "nominal"
    ]
    return float(np.mean([r["metrics"]["time_share"]["mpc"] for r in rows])) if rows else 0.0


def best_reading(
    records: Sequence[Record], table: dict[str, list[Outcome]]
) -> tuple[str, list[str]]:
    """(the reading holding most claims, the readings tied with it on that count).

    Ties are broken by the Hybrid's mean nominal MPC time share (higher first): the
    paper's time-percentage table, MPC most of the time, is the reason for the hybrid
    design, so the reading closest to it wins; then by :data:`READINGS` order.
    """
    order = list(table)
    best = max(order, key=lambda k: (held(table[k]), mpc_share(records, k), -order.index(k)))
    tied = [k for k in order if k != best and held(table[k]) == held(table[best])]
    return best, tied
