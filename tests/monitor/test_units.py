"""Unit tests of the runtime monitor's pieces (issues 4, 7 and 8).

* :mod:`safeacc.monitor.options`: bad options and declared errors the bus cannot honour raise
  ``ConfigError`` naming the key; the latency budget.
* :mod:`safeacc.monitor.glue`: obligations 9a/9b prove it; here a mutant fails 9a, and the
  alignment is the identity for frames of one instant (up to the clock error).
* :mod:`safeacc.monitor.plausibility`: every check is silent on clean simulated drives (the frames
  through the codec, the controller's own requests driving the lag model, the world at
  the declared bounds) and fires on the fault it is for.
* :mod:`safeacc.monitor.outputs`: values are rounded to the safe side.
* :class:`safeacc.monitor.inputs.InputStore`: frames are counted by reason and garbage never
  raises, directly and behind a ``can.Notifier`` (hypothesis).
* :mod:`safeacc.monitor.faults` and :class:`safeacc.monitor.advanced.AdvancedWorker`
  (real processes).
"""

from __future__ import annotations

import functools
import math
import threading
import time
import uuid
from collections import Counter
from dataclasses import dataclass

import can
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from safeacc.can_bridge import Codec, Reason, database, stamp
from safeacc.control.controllers import MPCController
from safeacc.control.interface import Observation
from safeacc.core.config import Config, ConfigError
from safeacc.core.model import Plant
from safeacc.monitor import advanced, glue
from safeacc.monitor import faults as F
from safeacc.monitor.advanced import AdvancedWorker
from safeacc.monitor.bus_sim import BusErrors, bus_world, dbc_filters
from safeacc.monitor.clock import WallClock
from safeacc.monitor.faults import values
from safeacc.monitor.inputs import KEEP, InputStore, can_filters
from safeacc.monitor.loop import bus_filters
from safeacc.monitor.options import MonitorOptions, load, options_from_dict, validate_options
from safeacc.monitor.outputs import FAULT_BITS, Output, floor_to
from safeacc.monitor.plausibility import DRIFT_WINDOW, EgoObserver, GapObserver
from safeacc.proofs import glue as glue_proofs
from safeacc.proofs.core import COUNTEREXAMPLE, PROVED, prove
from safeacc.sim.scenarios import sinusoid, sudden_brake, with_instant_stop
from safeacc.sim.simulation import Trace, simulate
from safeacc.sim.world import World

CONFIG = Config()
OPTIONS = MonitorOptions()
DT = CONFIG.control.period
B = CONFIG.safe.emergency_brake


# ---------------------------------------------------------------------- options


def test_default_options_are_valid_and_leave_a_frame_allowance() -> None:
    opt = validate_options(MonitorOptions(), CONFIG)
    assert opt.rel_error(CONFIG) == pytest.approx(0.3)  # lead 0.5 - ego 0.2
    assert opt.timeout(CONFIG) == pytest.approx(0.11)
    assert opt.path(CONFIG) == pytest.approx(0.06)
    assert opt.allowance(CONFIG) == pytest.approx(0.0395)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("advanced", "neural"),
        ("mpc_budget", 0.0),
        ("mpc_budget", 0.05),  # not below send_budget
        ("mpc_budget", "fast"),
        ("mpc_budget", math.nan),
        ("send_budget", 0.1),  # not below the period
        ("actuation_delay", -0.01),
        ("command_timeout", 0.05),  # below the period
        ("command_timeout", "x"),
        ("clock_error", math.inf),
        ("sensor_range", 300.0),  # beyond the DBC's Distance
        ("sensor_range", 0.0),
        ("relative_speed_error", 0.001),  # below half a RelativeSpeed step
        ("relative_speed_error", 0.4),  # ego 0.2 + 0.4 > lead 0.5
        ("stale_periods", 0),
        ("stale_periods", 2.5),
        ("stale_periods", True),
        ("history", 0),
        ("barrier_timeout", 0),
        ("lead_max_accel", 0.0),
        ("lead_max_brake", -1.0),
        ("advanced_restart", 0.0),
    ],
)
def test_bad_option_names_the_key(key: str, value: object) -> None:
    with pytest.raises(ConfigError) as info:
        options_from_dict({key: value}, CONFIG)
    expected = "uncertainty.lead_speed_error" if key == "relative_speed_error" else key
    assert info.value.key in (f"monitor.{key}", expected)
    assert info.value.key in str(info.value)


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("uncertainty", "gap_error", 0.004),  # below half the 0.01 m of Distance
        ("uncertainty", "ego_speed_error", 0.0),
        ("uncertainty", "ego_accel_error", 0.0049),
        ("uncertainty", "lead_speed_error", 0.2),  # leaves 0 for RelativeSpeed
        ("uncertainty", "latency", 0.05),  # below the monitor's own 60.5 ms path
    ],
)
def test_declared_uncertainty_the_bus_cannot_honour_is_refused(section, key, value) -> None:
    config = CONFIG.replace(**{section: {key: value}})
    with pytest.raises(ConfigError) as info:
        validate_options(MonitorOptions(), config)
    assert info.value.key == f"{section}.{key}"


def test_the_paper_idealisation_cannot_run_on_the_bus() -> None:
    """examples/paper.toml declares exact sensors and no latency: no bus can give that."""
    from safeacc.core.config import load_config

    with pytest.raises(ConfigError) as info:
        validate_options(MonitorOptions(), load_config("examples/paper.toml"))
    assert info.value.key.startswith("uncertainty.")


def test_a_standby_ticks_inside_the_vehicles_jitter_allowance() -> None:
    """The standby's phase is ``command_timeout - period`` (10 ms by default), at most half a
    period; a vehicle that allows no jitter leaves a standby no phase: refused, unless
    ``standby_delay`` (inside the period) gives it."""
    period = CONFIG.control.period
    assert MonitorOptions().standby_phase(CONFIG) == pytest.approx(0.01)
    assert MonitorOptions(command_timeout=0.25).standby_phase(CONFIG) == 0.5 * period
    validate_options(MonitorOptions(command_timeout=period), CONFIG)  # without a standby
    with pytest.raises(ConfigError) as info:
        validate_options(MonitorOptions(command_timeout=period, standby=True), CONFIG)
    assert info.value.key == "monitor.command_timeout"
    # standby_delay chooses the phase itself, inside the period
    chosen = MonitorOptions(command_timeout=period, standby=True, standby_delay=0.03)
    assert validate_options(chosen, CONFIG).standby_phase(CONFIG) == 0.03
    for bad in (0.0, period, -0.01, float("nan")):
        with pytest.raises(ConfigError) as info:
            validate_options(MonitorOptions(standby_delay=bad), CONFIG)
        assert info.value.key == "monitor.standby_delay"
    assert options_from_dict({"standby_delay": 0.04}, CONFIG).standby_phase(CONFIG) == 0.04


def test_unknown_option_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"monitor\.stale_period") as info:
        options_from_dict({"stale_period": 3}, CONFIG)
    assert info.value.key == "monitor.stale_period"
    assert "stale_periods" in str(info.value)  # the message lists the known keys


def test_load_reads_the_monitor_table(tmp_path) -> None:
    path = tmp_path / "m.toml"
    path.write_text(
        "[control]\nperiod = 0.2\n\n[uncertainty]\nlatency = 0.25\n\n"
        '[monitor]\nadvanced = "can"\nstale_periods = 4\ncommand_timeout = 0.3\n'
    )
    config, opt = load(path)
    assert config.control.period == 0.2
    assert opt.advanced == "can" and opt.stale_periods == 4
    assert opt.command_timeout == 0.3 and opt.timeout(config) == 0.3
    assert load(None) == (Config(), MonitorOptions())


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[monitor]\nmpc_budget = 0.5\n", "monitor.mpc_budget"),
        ("[monitor]\nbogus = 1\n", "monitor.bogus"),
        ("monitor = 3\n", "monitor"),
        ("[monitor\n", None),
    ],
)
def test_load_errors_name_the_key(tmp_path, text: str, key: str | None) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load(path)
    assert info.value.key == (key or str(path))


# ---------------------------------------------------------------------- glue

PARAMS = glue.GlueParams.from_config(CONFIG, OPTIONS)


def test_frames_of_one_instant_are_aligned_with_only_the_clock_error() -> None:
    offset = glue.offset_bounds(10.0, 10.0, PARAMS)
    width = 1e-3 + 2 * OPTIONS.clock_error
    assert offset == pytest.approx((-width, width))
    m = glue.align(30.0, -2.0, 20.0, -1.0, offset, PARAMS)
    assert m.gap == 30.0  # either frame may be the earlier one: the ego may have braked
    assert m.ego_speed == pytest.approx(20.0 + CONFIG.vehicle.max_brake * width)
    assert m.lead_speed == pytest.approx(18.0 - CONFIG.vehicle.max_brake * width)
    assert m.ego_accel == pytest.approx(-1.0 + PARAMS.accel_rate * width)
    tight = glue.align(30.0, -2.0, 20.0, -1.0, offset, PARAMS, accel_rate=5.0)
    assert tight.ego_accel == pytest.approx(-1.0 + 5.0 * width)
    mg = glue.Margins(gap=1.0, speed=0.5, accel=0.25, lead_speed=30.0)
    moved = glue.align(30.0, -2.0, 20.0, -1.0, offset, PARAMS, margins=mg)
    assert moved.gap == 29.0 and moved.lead_speed == 0.0  # never below 0
    assert moved.ego_speed == pytest.approx(m.ego_speed + 0.5)


def test_an_older_ego_frame_raises_the_speed_and_lowers_the_lead_speed() -> None:
    offset = glue.offset_bounds(10.1, 10.0, PARAMS)  # the ego frame is 0.1 s older
    m = glue.align(30.0, 0.0, 20.0, 0.0, offset, PARAMS)
    assert m.ego_speed == pytest.approx(20.0 + CONFIG.vehicle.max_accel * offset[1])
    assert m.lead_speed == pytest.approx(20.0 - CONFIG.vehicle.max_brake * offset[1])


def test_age_excess_counts_the_path_after_the_tick() -> None:
    allowance = OPTIONS.allowance(CONFIG)
    assert glue.age_excess(10.0, 10.0 - allowance + 1e-6, PARAMS) == 0.0
    assert glue.age_excess(10.0, 10.0 - allowance - 0.02, PARAMS) == pytest.approx(0.02)


def test_obligation_8a_fails_for_a_glue_that_forgets_the_time_offset(monkeypatch) -> None:
    """A mutant that moves no frame in time (a frame of another instant taken as is)."""
    ob = glue_proofs.OBLIGATIONS[1]
    assert prove(ob, CONFIG).status == PROVED

    def naive(gap, rel, speed, accel, offset, p, ops, margins=None, accel_rate=None):
        return glue.Measured(gap, speed, accel, ops.max(speed + rel, 0.0))

    monkeypatch.setattr(glue_proofs, "align", naive)
    assert prove(ob, CONFIG).status == COUNTEREXAMPLE


def test_obligation_8b_fails_when_the_path_is_left_out(monkeypatch) -> None:
    ob = glue_proofs.OBLIGATIONS[2]
    assert prove(ob, CONFIG).status == PROVED

    def naive(now, lead_stamp, p, ops):
        return ops.max(now - lead_stamp - p.latency, 0.0)

    monkeypatch.setattr(glue_proofs, "age_excess", naive)
    assert prove(ob, CONFIG).status == COUNTEREXAMPLE


# ---------------------------------------------------------------------- plausibility


@dataclass
class Frames:
    """A simulated drive as the monitor's observers see it."""

    t: np.ndarray
    distance: np.ndarray
    rel: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    requests: np.ndarray


def frames_of(trace: Trace, errors: BusErrors | None = None) -> Frames:
    """The trace's frames through the codec (quantised), with optional bus errors."""
    tx, rx = Codec(), Codec()
    e = errors or BusErrors()
    rng = np.random.default_rng(e.seed)
    cols: dict[str, list[float]] = {k: [] for k in ("distance", "rel", "speed", "accel")}
    n = trace.t.size - 1
    for k in range(n):

        def err(bound: float, sign: float) -> float:
            if e.kind == "bias":
                return sign * bound
            if e.kind == "uniform":
                return float(rng.uniform(-bound, bound))
            return 0.0

        gap = float(trace.gap[k]) + err(e.distance, 1.0)
        rel = float(trace.lead_speed[k] - trace.ego_speed[k]) + err(e.relative_speed, 1.0)
        speed = max(float(trace.ego_speed[k]) + err(e.speed, -1.0), 0.0)
        accel = float(trace.ego_accel[k]) + err(e.accel, -1.0)
        at = stamp(k * DT)
        lead = rx.decode(
            tx.encode(
                "LeadObject", {"Valid": 1, "Distance": gap, "RelativeSpeed": rel, "SampleTime": at}
            )
        )
        ego = rx.decode(tx.encode("EgoState", {"Speed": speed, "Accel": accel,
                                               "SampleTime": at}))  # fmt: skip
        cols["distance"].append(float(lead["Distance"]))
        cols["rel"].append(float(lead["RelativeSpeed"]))
        cols["speed"].append(float(ego["Speed"]))
        cols["accel"].append(float(ego["Accel"]))
    requests = np.asarray(trace.accel_request[:n], dtype=float)
    return Frames(trace.t[:n], *(np.asarray(cols[k]) for k in cols), requests)


def observe(frames: Frames, config: Config = CONFIG, options: MonitorOptions = OPTIONS,
            change=None) -> tuple[list, EgoObserver, GapObserver, list]:  # fmt: skip
    """Feed the frames to fresh observers as the monitor does; (violations by period, the
    observers, the lead verdicts).  ``change(k, frame dict)`` may alter period k's frame."""
    ego = EgoObserver(config, options)
    gap = GapObserver(config, options, ego)
    found, verdicts = [], []
    for k, t in enumerate(frames.t):
        f = {"distance": frames.distance[k], "rel": frames.rel[k], "speed": frames.speed[k],
             "accel": frames.accel[k], "valid": True, "track": 0}  # fmt: skip
        if change is not None:
            change(k, f)
        out = ego.update(float(t), float(f["speed"]), float(f["accel"]))
        verdict, more = gap.update(
            float(t), f["valid"], float(f["distance"]), float(f["rel"]), f["track"]
        )
        found.append(out + more)
        verdicts.append(verdict)
        ego.requests.add(float(t), float(frames.requests[k]))
    return found, ego, gap, verdicts


CLEAN = {
    "sudden-brake": sudden_brake(12.0, 30.0, 12.0),
    "sinusoid-fast": sinusoid(12.0, 10.0, duration=40.0),  # lead accelerations up to 7.5
    "sinusoid": sinusoid(8.0, 20.0, duration=40.0),
}


@pytest.fixture(scope="module")
def clean_traces() -> dict[str, Trace]:
    return {name: simulate("hybrid", sc, CONFIG) for name, sc in CLEAN.items()}


@pytest.mark.parametrize("name", sorted(CLEAN))
def test_observers_are_silent_on_a_clean_drive(name: str, clean_traces) -> None:
    found, ego, gap, verdicts = observe(frames_of(clean_traces[name]))
    assert Counter(v.check for vs in found for v in vs) == Counter()
    assert not any(v.faults for v in verdicts) and not ego.faults and gap.cut_ins == 0
    assert gap.correction == 0.0


@pytest.mark.parametrize("kind", ["bias", "uniform"])
def test_observers_are_silent_inside_the_declared_errors(kind: str) -> None:
    """The world at the declared bounds: the largest lag, the full latency, every bus
    signal off by its declared error (less the quantisation)."""
    world, errors = bus_world(CONFIG, kind=kind)
    trace = simulate("hybrid", sudden_brake(12.0, 30.0, 12.0), CONFIG, world)
    found, ego, gap, _verdicts = observe(frames_of(trace, errors))
    assert Counter(v.check for vs in found for v in vs) == Counter()
    assert gap.correction == 0.0 and not ego.faults


def test_a_lead_that_stops_dead_is_a_cut_in_not_a_fault() -> None:
    trace = simulate("hybrid", with_instant_stop(sinusoid(12, 30, duration=60), 39.05))
    found, _ego, gap, _verdicts = observe(frames_of(trace))
    assert Counter(v.check for vs in found for v in vs) == Counter()
    assert gap.correction == 0.0


def checks(found: list) -> Counter:
    return Counter(v.check for vs in found for v in vs)


def test_gap_drift_is_caught_and_the_gap_dead_reckoned(clean_traces) -> None:
    """Distance over-reported by a further 0.12 m each period from period 200."""
    frames = frames_of(clean_traces["sinusoid"])

    def drift(k, f):
        if k >= 200:
            f["distance"] += 0.12 * (k - 199)

    found, _ego, _gap, verdicts = observe(frames, change=drift)
    first = next(k for k, vs in enumerate(found) if vs)
    assert 200 <= first <= 220 and checks(found).keys() <= {"gap_drift", "gap_rate"}
    for k in range(first, len(found)):  # the gap handed on is the dead-reckoned one
        used = frames.distance[k] + 0.12 * (k - 199) - verdicts[k].gap_margin
        assert used <= frames.distance[k] + CONFIG.uncertainty.gap_error + 1e-9
        assert "FaultLead" in verdicts[k].faults


@pytest.mark.parametrize("offset", [10.0, 20.0])
def test_a_persistent_offset_is_never_trusted(offset: float, clean_traces) -> None:
    frames = frames_of(clean_traces["sudden-brake"])

    def jump(k, f):
        if k >= 300:
            f["distance"] += offset

    found, _ego, _gap, verdicts = observe(frames, change=jump)
    assert checks(found) == Counter({"gap_rate": 1})
    assert found[300] and found[300][0].check == "gap_rate"
    for k in range(300, len(found)):  # the correction stays for the rest of the drive
        assert verdicts[k].gap_margin >= offset - 2 * CONFIG.uncertainty.gap_error
        assert "FaultLead" in verdicts[k].faults


def test_a_frozen_radar_is_caught_and_the_lead_taken_as_unmeasured(clean_traces) -> None:
    frames = frames_of(clean_traces["sudden-brake"])
    k0 = 370
    held = (frames.distance[k0], frames.rel[k0])

    def freeze(k, f):
        if k >= k0:
            f["distance"], f["rel"] = held

    found, _ego, _gap, verdicts = observe(frames, change=freeze)
    first = next(k for k, vs in enumerate(found) if vs)
    assert k0 < first <= k0 + 10 and checks(found).keys() == {"gap_frozen"}
    for k in range(first, len(found)):
        v = verdicts[k]
        assert v.frozen and v.lead_cap == 0.0 and "FaultLead" in v.faults
        used = held[0] - v.gap_margin
        # the first frozen Distance less the most the ego can have travelled since
        assert used <= held[0] - (frames.t[k] - frames.t[k0]) * min(frames.speed[k0 : k + 1])


def test_an_isolated_shrink_is_a_cut_in_repeated_ones_a_fault(clean_traces) -> None:
    frames = frames_of(clean_traces["sinusoid"])

    def cut_in(k, f):
        if k >= 200:
            f["distance"] -= 8.0

    found, _, gap, _ = observe(frames, change=cut_in)
    assert checks(found) == Counter() and gap.cut_ins == 1

    def rel_lies(k, f):
        if k >= 200:
            f["rel"] += 3.0  # RelativeSpeed says the lead drives away, the gap says not

    found, _ego, gap, _verdicts = observe(frames, change=rel_lies)
    assert "gap_shrink" in checks(found)


def _cut_out(at: int, track: bool, jump: float = 60.0, faster: float = 5.0):
    """From period ``at`` on a car ``jump`` m farther and ``faster`` m/s faster is the
    lead (the old one left the lane); ``track``: the frames say so by a new TrackId."""
    t0 = at * CONFIG.control.period

    def change(k, f):
        if k >= at:
            f["distance"] += jump + faster * (k * CONFIG.control.period - t0)
            f["rel"] += faster
            f["track"] = 1 if track else 0

    return change


def test_a_new_track_id_is_a_new_object_not_a_fault(clean_traces) -> None:
    """Issue 14: a cut-out read as FaultLead (gap_rate, then lead_accel for 3 periods on
    the bus). With the fusion's TrackId changed at the jump it is a new track."""
    frames = frames_of(clean_traces["sinusoid"])
    found, _ego, gap, verdicts = observe(frames, change=_cut_out(200, track=True))
    assert checks(found) == Counter() and not any(v.faults for v in verdicts)
    assert gap.track_changes == 1 and gap.correction == 0.0 and gap.cut_ins == 0
    assert [k for k, v in enumerate(verdicts) if v.new_track] == [200]
    # the same frames without the TrackId change: the jump is implausible
    found, _ego, gap, verdicts = observe(frames, change=_cut_out(200, track=False))
    assert {"gap_rate", "lead_accel"} <= set(checks(found))
    assert gap.track_changes == 0 and any("FaultLead" in v.faults for v in verdicts)


def test_a_cut_in_with_a_new_track_id_and_churn_within_the_window(clean_traces) -> None:
    frames = frames_of(clean_traces["sinusoid"])

    def cut_in(k, f):
        if k >= 200:
            f["distance"] -= 8.0
            f["track"] = 3

    found, _ego, gap, verdicts = observe(frames, change=cut_in)
    assert checks(found) == Counter() and gap.track_changes == 1 and gap.cut_ins == 0

    def churn(k, f):  # back to the old object 2 s later: not believed
        cut_in(k, f)
        if k >= 220:
            f["distance"] += 8.0
            f["track"] = 0

    found, _ego, gap, verdicts = observe(frames, change=churn)
    assert checks(found)["track_churn"] == 1 and gap.track_changes == 1
    assert "gap_rate" in checks(found) and "FaultLead" in verdicts[220].faults
    # the same return after the drift window is believed
    late = 200 + round(DRIFT_WINDOW / CONFIG.control.period) + 1

    def slow(k, f):
        cut_in(k, f)
        if k >= late:
            f["distance"] += 8.0
            f["track"] = 0

    found, _ego, gap, verdicts = observe(frames, change=slow)
    assert checks(found) == Counter() and gap.track_changes == 2


_APART = round(DRIFT_WINDOW / CONFIG.control.period) + 1
"""Periods between two TrackId changes that are both believed."""


@given(
    first=st.integers(5, 60),
    cars=st.lists(st.tuples(st.floats(-5.0, 60.0), st.floats(0.0, 5.0)), min_size=1, max_size=6),
)
def test_new_tracks_apart_raise_no_check(clean_traces, first: int, cars: list) -> None:
    """Fuzzed traffic: every ``_APART`` periods from ``first`` another car becomes the lead
    (its gap ``jump`` m beyond the last one's, -5 m a cut-in, and ``faster`` m/s faster, so
    the frames stay inside the declared class), each with its own TrackId: no check
    fails, every change is a new track, nothing is corrected."""
    frames = frames_of(clean_traces["sinusoid"])
    dt = CONFIG.control.period
    starts = [first + i * _APART for i in range(len(cars)) if first + i * _APART < len(frames.t)]

    def traffic(k, f):
        for i, at in enumerate(starts):
            if k >= at:
                jump, faster = cars[i]
                f["distance"] += jump + faster * (k - at) * dt
                f["rel"] += faster
                f["track"] = (i + 1) % 8

    jumps = [sum(c[0] for c in cars[: i + 1]) for i in range(len(starts))]
    assume(min(frames.distance[at] + j for at, j in zip(starts, jumps, strict=True)) > 1.0)
    found, _ego, gap, verdicts = observe(frames, change=traffic)
    assert checks(found) == Counter() and not any(v.faults for v in verdicts)
    assert gap.track_changes == len(starts) and gap.correction == 0.0


def test_valid_0_is_an_empty_road_and_a_new_track_after_it(clean_traces) -> None:
    frames = frames_of(clean_traces["sinusoid"])

    def gone(k, f):
        if 100 <= k < 150:
            f["valid"] = False

    found, _ego, gap, verdicts = observe(frames, change=gone)
    assert checks(found) == Counter() and not any(v.faults for v in verdicts)
    assert gap.cut_ins == 1  # the object seen again is closer than the range: a cut-in


def test_negative_and_jumping_lead_speeds(clean_traces) -> None:
    frames = frames_of(clean_traces["sudden-brake"])

    def negative(k, f):
        if k >= 500:  # both stopped: RelativeSpeed -1 means a lead reversing
            f["rel"] -= 1.0

    found, *_, verdicts = observe(frames, change=negative)
    assert "lead_speed_negative" in checks(found)
    assert all(verdicts[k].lead_cap == 0.0 for k in range(500, len(found)))

    def jump(k, f):
        if k >= 200:
            f["rel"] += 5.0

    found, *_, verdicts = observe(frames, change=jump)
    assert checks(found)["lead_accel"] >= 1
    assert verdicts[200].lead_cap is not None


def test_an_impossible_acceleration_is_refuted_by_the_lag_model() -> None:
    """One EgoState claims -b (the emergency rate) while the car is still 2.5-4 m/s^2 short
    of it: the requests and the lag allowed far less braking."""
    trace = simulate("hybrid", with_instant_stop(sinusoid(12, 30, duration=60), 39.0), CONFIG)
    frames = frames_of(trace)
    k = next(i for i in range(390, 430) if -B + 2.5 < frames.accel[i] < -B + 4.0)

    def lie(i, f):
        if i == k:
            f["accel"] = -B

    found, _ego, *_ = observe(frames, change=lie)
    assert checks(found) == Counter({"ego_accel": 1}) and found[k][0].check == "ego_accel"
    # the observer keeps the larger acceleration: the one the lag model allows
    probe = EgoObserver(CONFIG, OPTIONS)
    for i in range(k + 1):
        speed, accel = frames.speed[i], (-B if i == k else frames.accel[i])
        probe.update(float(frames.t[i]), float(speed), float(accel))
        probe.requests.add(float(frames.t[i]), float(frames.requests[i]))
    assert probe.accel_margin(-B) > B + frames.accel[k] - 1.0
    assert "FaultModel" in probe.faults


def test_a_slower_lag_is_found_and_compensated() -> None:
    trace = simulate("hybrid", sudden_brake(12.0, 30.0, 12.0), CONFIG, World(actuator_lag=1.0))
    found, ego, *_ = observe(frames_of(trace))
    assert "lag_slow" in checks(found) and ego.lag_estimate is not None
    assert ego.lag_estimate > CONFIG.uncertainty.actuator_lag_max
    assert "FaultLag" in ego.faults
    assert ego.compensation(20.0, 0.0) == pytest.approx(
        B * (ego.lag_estimate - CONFIG.uncertainty.actuator_lag_max)
    )


def test_a_weak_brake_is_found_and_compensated() -> None:
    """Full braking (every request -b) on a car that brakes 4 m/s^2 less than b at most."""
    weak = B - 4.0
    plant = Plant(tau=0.3, max_accel=3.0, max_brake=weak, speed=25.0)
    ego = EgoObserver(CONFIG, OPTIONS)
    found = []
    for k in range(20):
        speed, accel = round(plant.speed, 2), round(plant.accel, 2)
        found += ego.update(k * DT, speed, accel)
        ego.requests.add(k * DT, -B)
        plant.step(-B, DT)
    # the speed, too, falls slower than the declared car allows
    assert Counter(v.check for v in found).keys() == {"brake_weak", "ego_speed"}
    assert "FaultBrake" in ego.faults
    assert ego.brake_estimate is not None and weak - 1.0 < ego.brake_estimate <= weak + 0.01
    w = 20.0 + (0.0 + B) * CONFIG.uncertainty.actuator_lag_max
    assert ego.compensation(20.0, 0.0) == pytest.approx(w * (math.sqrt(B / ego.brake_estimate) - 1))
    # a later full-braking episode that reaches b clears it
    strong = Plant(tau=0.3, max_accel=3.0, max_brake=CONFIG.vehicle.max_brake, speed=25.0)
    for k in range(20, 40):
        ego.update(k * DT, round(strong.speed, 2), round(strong.accel, 2))
        ego.requests.add(k * DT, -B)
        strong.step(-B, DT)
    assert ego.brake_estimate is None and "FaultBrake" not in ego.faults


# ---------------------------------------------------------------------- outputs

TARGET_MAX = 80.0
_rx = Codec()


def sent(output: Output) -> tuple[dict, dict]:
    tx = Codec()
    command = _rx.decode(tx.encode("SpeedCommand", output.speed_command()))
    status = _rx.decode(tx.encode("MonitorStatus", output.monitor_status()))
    _rx.reset()
    return command, status


def output(target: float, accel: float, v_max: float, **kw: object) -> Output:
    fields = {"v_safe": 10.0, "v_advanced": 0.0, "faults": frozenset(), "rejected_frames": 0}
    fields.update(kw)
    return Output("VMAX", target, accel, v_max, **fields)  # type: ignore[arg-type]


@given(
    target=st.floats(-10.0, 120.0),
    v_max=st.floats(0.0, 120.0),
    accel=st.floats(-30.0, 30.0),
)
def test_outputs_are_rounded_to_the_safe_side(target: float, v_max: float, accel: float) -> None:
    command, status = sent(output(target, accel, v_max, v_safe=v_max, v_advanced=target))
    assert 0.0 <= command["TargetSpeed"] <= v_max
    wanted = min(max(target, 0.0), v_max, TARGET_MAX)
    assert command["TargetSpeed"] > wanted - 0.01 - 1e-9
    if -20.0 <= accel <= 20.0:
        assert command["AccelRequest"] <= accel
        assert command["AccelRequest"] > accel - 0.01 - 1e-9
    else:
        assert command["AccelRequest"] == (20.0 if accel > 20.0 else -20.0)
    assert status["VMax"] <= v_max and status["VMax"] > min(v_max, 102.3) - 0.1 - 1e-9
    assert status["VSafe"] <= v_max


@pytest.mark.parametrize("v_max", [0.0, 0.01, 12.34, 12.345, 21.86, 79.999])
def test_target_never_above_v_max_at_grid_points(v_max: float) -> None:
    command, status = sent(output(v_max + 0.004, -1.0, v_max))
    assert command["TargetSpeed"] <= v_max
    assert status["VMax"] <= v_max


def test_emergency_brake_is_exact_and_nan_v_max_means_zero() -> None:
    command, _ = sent(output(5.0, -12.0, 20.0))
    assert command["AccelRequest"] == -12.0
    command, status = sent(output(5.0, -3.0, math.nan))
    assert command["TargetSpeed"] == 0.0 and status["VMax"] == 0.0


def test_status_saturates_and_carries_the_fault_bits() -> None:
    faults = frozenset({"FaultMpc", "FaultLeadStale", "FaultLead", "FaultBrake"})
    _, status = sent(output(50.0, 0.0, 500.0, v_advanced=150.0, rejected_frames=70000,
                            faults=faults))  # fmt: skip
    assert status["VMax"] == 102.3 and status["VAdvanced"] == 102.3  # the DBC maximum
    assert status["RejectedFrames"] == 255
    assert {b for b in FAULT_BITS if status[b]} == faults
    assert set(FAULT_BITS) == {
        s.name
        for s in database().get_message_by_name("MonitorStatus").signals
        if s.name.startswith("Fault")
    } | {"TakeOverRequest"}


def test_every_grid_value_decodes_at_or_below_the_request() -> None:
    """Exhaustive over the 0.01 grid: the decoded frame never exceeds the float request.

    (The float product ``n * 0.01`` can lie one ulp below the decoded value, e.g.
    ``-1799 * 0.01``; a request exactly there must not decode above itself.)
    """
    tx, rx = Codec(), Codec()
    for n in range(-2000, 2001):
        value = n * 0.01
        out = output(abs(value), value, abs(value))
        command = out.speed_command()
        got = rx.decode(tx.encode("SpeedCommand", command))
        assert got["AccelRequest"] <= value and got["TargetSpeed"] <= abs(value)
        assert got["AccelRequest"] == command["AccelRequest"]  # recorded == decoded
        assert got["TargetSpeed"] == command["TargetSpeed"]
        assert value - got["AccelRequest"] < 0.01 and abs(value) - got["TargetSpeed"] < 0.01


@given(st.floats(-1000.0, 1000.0), st.sampled_from([0.01, 0.1, 1.0]))
def test_floor_to(value: float, step: float) -> None:
    low = floor_to(value, step)
    assert low <= value < low + step + 1e-9
    assert abs(low / step - round(low / step)) < 1e-6


# ---------------------------------------------------------------------- inputs

LEAD = {"Valid": 1, "Distance": 20.0, "RelativeSpeed": -1.0, "SampleTime": 0.0}
EGO = {"Speed": 10.0, "Accel": 0.5, "SampleTime": 0.0}


def test_input_store_queues_inputs_and_counts_the_rest() -> None:
    tx, store = Codec(), InputStore()
    assert store.take() == [] and store.snapshot().frames_seen == 0
    lead = tx.encode("LeadObject", LEAD)
    store.on_message_received(lead)
    store.on_message_received(tx.encode("EgoState", EGO))
    store.on_message_received(tx.encode("AdvancedCommand", {"TargetSpeed": 60.0}))
    store.on_message_received(tx.encode("SpeedCommand", {"Mode": "SAFE", "TargetSpeed": 3.0,
                                                         "AccelRequest": 0.0}))  # fmt: skip
    store.on_message_received(can.Message(arbitration_id=0x7FF, is_extended_id=False,
                                          data=bytes(8)))  # fmt: skip
    store.on_message_received(can.Message(arbitration_id=0x130, is_extended_id=True,
                                          data=bytes(8)))  # fmt: skip
    bad_crc = bytearray(lead.data)
    bad_crc[0] ^= 0x55  # judged by the loop's receiver, not here: queued
    store.on_message_received(can.Message(arbitration_id=0x120, is_extended_id=False,
                                          data=bytes(bad_crc)))  # fmt: skip
    taken = store.take()
    assert [r.name for r in taken] == ["LeadObject", "LeadObject", "EgoState", "AdvancedCommand"]
    assert taken[0].msg is lead and taken[0].arrival > 0.0
    snap = store.snapshot()
    assert snap.ignored == 1 and snap.frames_seen == 7
    assert snap.rejected == {Reason.UNKNOWN_ID: 1, Reason.MALFORMED: 1}
    assert store.take() == []  # taken once
    store.refuse(Reason.NOT_FRESH)
    assert store.rejected_total == 3


def test_input_store_reads_a_bounded_number_of_frames_per_period() -> None:
    """A flood on an input id itself: at most KEEP frames of it per period, the newest;
    the dropped ones are counted (QUEUE_FULL)."""
    tx, store = Codec(), InputStore()
    frames = [tx.encode("EgoState", EGO) for _ in range(KEEP + 5)]
    for msg in frames:
        store.on_message_received(msg)
    store.on_message_received(tx.encode("LeadObject", LEAD))
    taken = store.take()
    assert [r.msg for r in taken if r.name == "EgoState"] == frames[5:]
    assert [r.name for r in taken].count("LeadObject") == 1
    assert store.snapshot().rejected == {Reason.QUEUE_FULL: 5}
    # the first EgoState kept after the drop says so (its counter may jump), no other
    assert [r.after_drop for r in taken] == [r.name == "EgoState" and r.msg is frames[5]
                                             for r in taken]  # fmt: skip
    store.on_message_received(frames[0])
    assert [r.after_drop for r in store.take()] == [False]  # a new period, nothing dropped


def test_input_store_passes_only_input_ids_to_the_bus_filters() -> None:
    names = {m.frame_id: m.name for m in database().messages}
    passed = {names[f["can_id"]] for f in can_filters()}
    assert passed == {"LeadObject", "LeadObjectMac", "LeadCamera", "EgoState", "EgoStateMac",
                      "AdvancedCommand", "DriverInput"}  # fmt: skip
    assert all(f["can_mask"] == 0x7FF and f["extended"] is False for f in can_filters())


def test_a_monitors_bus_filters_pass_a_standby_its_primarys_messages_too() -> None:
    names = {m.frame_id: m.name for m in database().messages}
    primary = {names[f["can_id"]] for f in bus_filters(MonitorOptions())}
    standby = {names[f["can_id"]] for f in bus_filters(MonitorOptions(standby=True))}
    assert primary == {names[f["can_id"]] for f in can_filters()}
    assert standby - primary == {"SpeedCommand", "MonitorStatus", "AccStatus"}


def test_bus_sims_filters_pass_the_dbcs_messages_and_drop_foreign_ids() -> None:
    """bus-sim's bus (the CLI opens it with ``dbc_filters``): on a virtual bus python-can
    applies the filters itself, as the kernel does on SocketCAN."""
    ch = uuid.uuid4().hex
    ids = [m.frame_id for m in database().messages]
    with can.Bus(interface="virtual", channel=ch, can_filters=dbc_filters()) as rx, \
            can.Bus(interface="virtual", channel=ch) as tx:  # fmt: skip
        for frame_id in [0x700, *ids, 0x7FF, 0x121 | 0x400]:
            tx.send(can.Message(arbitration_id=frame_id, is_extended_id=False, data=bytes(8)))
        tx.send(can.Message(arbitration_id=0x120, is_extended_id=True, data=bytes(8)))
        sentinel = can.Message(arbitration_id=ids[0], is_extended_id=False, data=b"\x01")
        tx.send(sentinel)  # read up to it: no verdict waits on a timeout
        got = []
        while (msg := rx.recv(timeout=60.0)) is not None and msg.data != sentinel.data:
            got.append(msg.arbitration_id)  # (60 s bounds a lost sentinel only)
    assert msg is not None and got == ids


def test_input_store_survives_bus_errors_and_odd_timestamps() -> None:
    store, tx = InputStore(), Codec()
    store.on_error(OSError("bus gone"))
    assert store.bus_errors == 1
    for stamp_ in (0.0, -5.0, math.nan, math.inf):
        msg = tx.encode("EgoState", EGO)
        msg.timestamp = stamp_
        store.on_message_received(msg)
    msg = tx.encode("EgoState", EGO)
    msg.timestamp = None  # type: ignore[assignment]
    store.on_message_received(msg)
    taken = store.take()
    assert store.snapshot().frames_seen == 5 and len(taken) == 5
    assert all(math.isfinite(r.arrival) and r.arrival > 0.0 for r in taken)


KNOWN_IDS = [m.frame_id for m in database().messages]

garbage = st.builds(
    lambda ident, ext, remote, error, fd, data, dlc, stamp_: can.Message(
        arbitration_id=ident,
        is_extended_id=ext,
        is_remote_frame=remote,
        is_error_frame=error,
        is_fd=fd,
        data=data,
        dlc=dlc,
        timestamp=stamp_,
        check=False,
    ),
    st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x1FFFFFFF)),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.binary(min_size=0, max_size=64),
    st.integers(0, 64),
    st.one_of(st.just(0.0), st.floats(allow_nan=True, allow_infinity=True)),
)


@given(st.lists(garbage, min_size=1, max_size=20))
def test_input_store_never_raises_on_garbage(messages: list[can.Message]) -> None:
    store = InputStore()
    for msg in messages:
        store.on_message_received(msg)
    taken = len(store.take())
    snap = store.snapshot()
    assert snap.frames_seen == len(messages)
    assert snap.rejected_total + taken + snap.ignored == len(messages)
    assert snap.rejected_total == sum(snap.rejected.values())


@settings(max_examples=15)  # each example opens two buses and a Notifier
@given(st.lists(garbage, min_size=1, max_size=10))
def test_input_store_behind_a_notifier(messages: list[can.Message]) -> None:
    """Garbage on a real (virtual) bus: the Notifier thread keeps running and counts it."""
    channel = uuid.uuid4().hex
    store = InputStore()
    tx = Codec()
    with can.Bus(interface="virtual", channel=channel) as rx_bus, \
            can.Bus(interface="virtual", channel=channel) as tx_bus:  # fmt: skip
        notifier = can.Notifier(rx_bus, [store], timeout=0.05)
        try:
            # no EgoState among the garbage, so the valid one at the end must be accepted
            sendable = [m for m in messages if m.arbitration_id != 0x130]
            for msg in sendable:
                tx_bus.send(msg)
            tx_bus.send(tx.encode("EgoState", {**EGO, "Speed": 3.0}))
            assert store.wait_frames(len(sendable) + 1, timeout=10.0)
        finally:
            notifier.stop()
    assert store.snapshot().frames_seen == len(sendable) + 1
    last = store.take()[-1]
    assert last.name == "EgoState" and Codec().check(last.msg).signals["Speed"] == 3.0
    assert store.bus_errors == 0


def test_wait_frames() -> None:
    store = InputStore()
    assert not store.wait_frames(1, timeout=0.01)
    store.on_message_received(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""))
    assert store.wait_frames(1, timeout=0.0)
    assert not store.wait_frames(2, timeout=0.0)


def test_wait_frames_counts_the_watched_messages_apart() -> None:
    """A standby's store: the watched frames (the primary's SpeedCommand) are not counted
    among the other ids' and are waited for on their own count; more than KEEP between
    two takes drop the oldest, counted."""
    store = InputStore(("SpeedCommand",))
    primary = Codec()
    command = {"Mode": "MPC", "TargetSpeed": 10.0, "AccelRequest": 0.0}
    store.on_message_received(primary.encode("SpeedCommand", command))
    assert store.wait_frames(0, timeout=0.0, watched=1)
    assert not store.wait_frames(1, timeout=0.0, watched=1)
    assert not store.wait_frames(0, timeout=0.0, watched=2)
    for _ in range(KEEP + 2):
        store.on_message_received(primary.encode("SpeedCommand", command))
    taken = store.take_watched()
    assert len(taken) == KEEP and store.watched_dropped == 3
    assert store.take_watched() == [] and store.snapshot().frames_seen == 0


class VirtualTime:
    """A monotonic clock and a wall clock that move only when told (``advance``)."""

    def __init__(self) -> None:
        self.mono, self.wall = 100.0, 5000.0

    def advance(self, dt: float) -> None:
        self.mono += dt
        self.wall += dt


def test_wall_clock_skips_late_periods_and_follows_an_aligned_phase() -> None:
    """On virtual time (no tick waits: each is due when asked): a period more than a
    whole period late is skipped and counted; ``align`` puts the next tick at the instant
    given on the ticks' time base and the later ones a period apart."""
    t = VirtualTime()
    clock = WallClock(0.1, lambda: t.mono, lambda: t.wall)
    stop = threading.Event()
    clock.start()
    first = clock.wait(stop)
    assert first is not None and (first.index, first.skipped, first.time) == (0, 0, 5000.0)
    t.advance(0.25)  # period 1 was due at +0.1 and 2 at +0.2
    late = clock.wait(stop)
    assert late is not None and (late.index, late.skipped) == (2, 1)
    clock.align(t.wall + 0.03)  # period 3 due 30 ms from now, not 50 ms
    t.advance(0.03 + 0.099)  # just before period 4 on the new phase: period 3, on time
    on_time = clock.wait(stop)
    assert on_time is not None and (on_time.index, on_time.skipped) == (3, 0)
    t.advance(0.002)  # 0.131 after the alignment: period 4 (due at 0.13) is due
    nxt = clock.wait(stop)
    assert nxt is not None and (nxt.index, nxt.skipped) == (4, 0)
    t.advance(0.2)  # period 5 due at 0.23, 6 at 0.33 after the alignment; now 0.331
    skipped = clock.wait(stop)
    assert skipped is not None and (skipped.index, skipped.skipped) == (6, 1)


# ---------------------------------------------------------------------- faults


def frame(name: str, counter_codec: Codec, **signals) -> can.Message:
    base = {"LeadObject": LEAD, "EgoState": EGO}[name]
    return counter_codec.encode(name, {**base, **signals})


def test_fault_specs_are_parsed_and_refused_with_the_reason() -> None:
    assert isinstance(F.parse("gap-drift=0.2:370"), F.SetSignal)
    assert F.parse("gap-drift=0.2:370").drift == 0.2
    assert F.parse("drop-lead-every:5:9").every == 2
    delay = F.parse("delay-lead=0.05", period=0.2)
    assert isinstance(delay, F.Delay) and delay.period_s == 0.2
    for bad, needle in [("melt", "KIND"), ("drop-lead=3", "no VALUE"),
                        ("gap-drift=x", "number"), ("gap-drift=nan", "finite"),
                        ("drop-lead:9:3", "FIRST <= LAST"), ("drop-lead:a", "period")]:  # fmt: skip
        with pytest.raises(ValueError, match=needle):
            F.parse(bad)
    with pytest.raises(ValueError, match="SECONDS"):
        F.parse_solver("mpc-slow=-1", MPCController)
    with pytest.raises(ValueError, match="no VALUE"):
        F.parse_solver("mpc-fail=1", MPCController)


def test_frame_faults_change_exactly_what_they_say() -> None:
    tx = Codec()
    drift = F.parse("gap-drift=0.12:2")
    out = [drift.apply(k, [frame("LeadObject", tx, SampleTime=k * 100.0)])[0] for k in range(5)]
    assert [round(values(f)["Distance"], 2) for f in out] == [20.0, 20.0, 20.12, 20.24, 20.36]
    assert [values(f)["Counter"] for f in out] == [0, 1, 2, 3, 4]  # counters untouched
    Codec().decode(out[3])  # and a valid CRC

    stray = F.parse("stray-lead")
    pair = stray.apply(0, [frame("LeadObject", tx)])
    assert len(pair) == 2 and values(pair[1])["Counter"] == (values(pair[0])["Counter"] + 8) % 16

    replay = F.parse("replay-lead=3:4")
    sent_ = [replay.apply(k, [frame("LeadObject", tx, SampleTime=k * 100.0)])[0]
             for k in range(9)]  # fmt: skip
    loop = [bytes(f.data) for f in (sent_[1], sent_[2], sent_[3]) * 2]
    assert [bytes(f.data) for f in sent_[4:]] == loop[:5]  # bit for bit, in a loop

    frozen = F.parse("gap-frozen:1")
    out = [frozen.apply(k, [frame("LeadObject", tx, Distance=20.0 + k,
                                  SampleTime=k * 100.0)])[0] for k in range(4)]  # fmt: skip
    assert [values(f)["Distance"] for f in out] == [20.0, 21.0, 21.0, 21.0]
    assert [values(f)["SampleTime"] for f in out] == [0.0, 100.0, 200.0, 300.0]

    delay = F.parse("delay-lead=0.02")
    out = [delay.apply(k, [frame("LeadObject", tx, Distance=20.0 + k,
                                 SampleTime=k * 100.0)]) for k in range(3)]  # fmt: skip
    assert out[0] == []  # no state 20 ms before the first period: the stream starts late
    assert values(out[2][0])["Distance"] == pytest.approx(21.8)
    assert values(out[2][0])["SampleTime"] == pytest.approx(180.0)

    queued = F.parse("queue-lead=0.276:0:0")
    first = queued.apply(0, [frame("LeadObject", tx, SampleTime=100.0)])[0]
    assert values(first)["SampleTime"] == (100 - 276) % 65536


def test_solver_faults_misbehave_on_their_calls_only() -> None:
    obs = Observation(30.0, 10.0, 0.0, 10.0)
    fail = F.parse_solver("mpc-fail:1:1", functools.partial(MPCController, CONFIG))()
    assert [fail.solve(obs).ok for _ in range(3)] == [True, False, True]
    boom = F.parse_solver("mpc-raise:0:0", functools.partial(MPCController, CONFIG))()
    with pytest.raises(RuntimeError, match="injected"):
        boom.solve(obs)
    assert boom.solve(obs).ok
    slow = F.parse_solver("mpc-slow=0.05:5:5", functools.partial(MPCController, CONFIG))()
    slow.resume(5)  # a restarted worker goes on with the count
    start = time.perf_counter()
    assert slow.solve(obs).ok and time.perf_counter() - start >= 0.05


def test_nested_solver_faults_resume_the_count_in_every_layer() -> None:
    """Two --mpc-fault flags nest their wrappers; a restarted worker must go on with the
    count in both, or the inner fault would strike again in every new worker."""
    obs = Observation(30.0, 10.0, 0.0, 10.0)
    inner = F.parse_solver("mpc-fail:2:2", functools.partial(MPCController, CONFIG))
    both = F.parse_solver("mpc-raise:9:9", inner)()
    both.resume(3)  # the new worker after three calls: the inner fault is behind it
    assert [both.solve(obs).ok for _ in range(4)] == [True] * 4
    fresh = F.parse_solver("mpc-raise:9:9", inner)()
    assert [fresh.solve(obs).ok for _ in range(4)] == [True, True, False, True]


# ---------------------------------------------------------------------- the advanced worker

OBS = Observation(30.0, 10.0, 0.0, 10.0)


def base_factory():
    return functools.partial(MPCController, CONFIG)


def test_worker_answers_within_the_deadline_and_stops() -> None:
    worker = AdvancedWorker(base_factory(), restart_after=1.0)
    worker.start()
    try:
        p = worker.propose(OBS, time.perf_counter(), 5.0)
        assert p.status == "ok" and p.result is not None and p.result.ok
        assert p.elapsed is not None and p.solve_time is not None
    finally:
        worker.stop()
    assert worker.propose(OBS, time.perf_counter(), 0.1).status == "dead"


@pytest.mark.parametrize("virtual", [False, True])
def test_worker_failures_are_reported_not_raised(virtual: bool) -> None:
    factory = F.parse_solver("mpc-fail:0:0", base_factory())
    factory = F.parse_solver("mpc-raise:1:1", factory)
    worker = AdvancedWorker(factory, restart_after=1.0, virtual=virtual)
    worker.start()

    def now(k: int) -> float:  # the tick: virtual instants, or the wall clock's
        return 0.1 * k if virtual else time.perf_counter()

    try:
        assert worker.propose(OBS, now(0), 5.0).status == "failed"
        p = worker.propose(OBS, now(1), 5.0)
        assert p.status == "exception" and "injected" in p.detail
        assert worker.propose(OBS, now(2), 5.0).status == "ok"
    finally:
        worker.stop()


def test_a_hung_worker_on_virtual_time_is_late_busy_restarted_and_back() -> None:
    """Under virtual time an injected 30 s hang costs 30 s of the ticks' time without
    sleeping: late at its tick, busy until restart_after has passed, restarted (the new
    worker waited for), then answering; the same statuses whatever the machine's load."""
    factory = F.parse_solver("mpc-hang=30:1:1", base_factory())
    worker = AdvancedWorker(factory, restart_after=0.25, virtual=True)
    worker.start()
    try:
        ticks = [0.1 * k for k in range(8)]
        statuses = [worker.propose(OBS, t, 0.03).status for t in ticks]
        assert statuses == ["ok", "late", "busy", "busy", "restarting", "ok", "ok", "ok"]
        assert worker.restarts == 1  # calls 2, 3 of the new worker are fine: the count went on
    finally:
        worker.stop()


def test_a_slow_solve_on_virtual_time_is_late_then_busy_until_its_cost() -> None:
    factory = F.parse_solver("mpc-slow=0.15:0:0", base_factory())
    worker = AdvancedWorker(factory, restart_after=1.0, virtual=True)
    worker.start()
    try:
        statuses = [worker.propose(OBS, t, 0.03).status for t in (0.0, 0.1, 0.2)]
        assert statuses == ["late", "busy", "ok"] and worker.restarts == 0
    finally:
        worker.stop()


def test_a_hung_worker_on_the_wall_clock_is_restarted_and_stop_does_not_wait() -> None:
    """The wall-clock path (deployment): the 30 s hang is certainly late at a 50 ms
    deadline and busy after it; after restart_after the worker is replaced in the
    background.  Only orders of magnitude are compared (30 s against 0.35 s)."""
    factory = F.parse_solver("mpc-hang=30:0:0", base_factory())
    worker = AdvancedWorker(factory, restart_after=0.3)
    worker.start()
    try:
        assert worker.propose(OBS, time.perf_counter(), 0.05).status == "late"
        assert worker.propose(OBS, time.perf_counter(), 0.05).status == "busy"
        time.sleep(0.35)
        assert worker.propose(OBS, time.perf_counter(), 0.05).status == "restarting"
        deadline = time.perf_counter() + 60.0
        status = "restarting"
        while status != "ok" and time.perf_counter() < deadline:
            time.sleep(0.05)
            status = worker.propose(OBS, time.perf_counter(), 1.0).status
        assert status == "ok" and worker.restarts == 1  # call 1 of the new worker is fine
    finally:
        worker.stop()


def test_a_worker_started_in_the_background_is_starting_then_answers() -> None:
    worker = AdvancedWorker(base_factory(), restart_after=1.0)
    worker.start(wait=False)
    try:
        deadline = time.perf_counter() + 60.0
        status = worker.propose(OBS, time.perf_counter(), 0.0).status
        assert status in ("starting", "ok", "late")
        while status != "ok" and time.perf_counter() < deadline:
            time.sleep(0.05)
            status = worker.propose(OBS, time.perf_counter(), 1.0).status
        assert status == "ok"
    finally:
        worker.stop()


def _join_start_thread() -> None:
    """Wait for the background start thread (a guard against a hang, not a timing)."""
    for thread in threading.enumerate():
        if thread.name == "safeacc-advanced-start":
            thread.join(60.0)
            assert not thread.is_alive()


def test_a_background_start_that_raises_is_dead_with_the_reason(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """``multiprocessing`` raising in the start thread (CI once: a SIGTERM while the
    thread started the worker, a traceback on stderr): no exception leaves the thread,
    the worker is "dead" with the reason, and it is logged."""
    escaped: list[threading.ExceptHookArgs] = []
    monkeypatch.setattr(threading, "excepthook", escaped.append)

    def cannot(*_: object) -> None:
        raise OSError("no processes left")

    monkeypatch.setattr(advanced, "_Process", cannot)
    worker = AdvancedWorker(base_factory(), restart_after=1.0)
    with caplog.at_level("ERROR", logger="monitor.advanced"):
        worker.start(wait=False)
        _join_start_thread()
    proposal = worker.propose(OBS, time.perf_counter(), 0.0)
    assert proposal.status == "dead" and "no processes left" in proposal.detail
    assert not escaped and "event=advanced_start_failed" in caplog.text
    worker.stop()


def test_a_background_start_that_raises_after_a_stop_is_silent(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """The same failure after :meth:`AdvancedWorker.stop` (the interpreter exiting):
    nothing escapes the thread and nothing is logged."""
    escaped: list[threading.ExceptHookArgs] = []
    monkeypatch.setattr(threading, "excepthook", escaped.append)
    entered, release = threading.Event(), threading.Event()

    def late(*_: object) -> None:
        entered.set()
        release.wait(60.0)
        raise RuntimeError("the forkserver is gone")

    monkeypatch.setattr(advanced, "_Process", late)
    worker = AdvancedWorker(base_factory(), restart_after=1.0)
    with caplog.at_level("ERROR", logger="monitor.advanced"):
        worker.start(wait=False)
        assert entered.wait(60.0)
        worker.stop()
        release.set()
        _join_start_thread()
    assert not escaped and "advanced_start_failed" not in caplog.text
    assert worker.propose(OBS, time.perf_counter(), 0.0).status == "dead"


def test_a_worker_that_cannot_start_is_an_error() -> None:
    worker = AdvancedWorker(functools.partial(MPCController, "not a config"), 1.0)
    with pytest.raises(RuntimeError, match="did not start: the solver factory raised"):
        worker.start()


def test_bus_errors_are_checked() -> None:
    with pytest.raises(ValueError, match="kind"):
        BusErrors(kind="gaussian")
    with pytest.raises(ValueError, match="distance"):
        BusErrors(distance=-1.0)
    with pytest.raises(ValueError, match="switch_time must be a finite number > 0"):
        BusErrors(kind="adversarial", switch_time=0.0)
    world, errors = bus_world(CONFIG)
    assert world.latency == CONFIG.uncertainty.latency
    assert world.actuator_lag == CONFIG.uncertainty.actuator_lag_max
    assert errors.distance == pytest.approx(0.495) and errors.relative_speed == pytest.approx(0.295)
    assert errors.speed == pytest.approx(0.195) and errors.accel == pytest.approx(0.495)
