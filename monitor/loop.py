"""The runtime monitor: :class:`Monitor` reads CAN, runs the Hybrid Controller, sends commands.

Each period (``control.period``; :mod:`safeacc.monitor.clock` says when periods run), at the
tick instant "now" on the frames' time base:

1. **Inputs.**  Every LeadObject and EgoState accepted by the codec since the last period
   (CRC, alive counter within the DBC's MaxDeltaCounter, ranges) is judged against now
   by its ``SampleTime`` (:class:`can_bridge.Freshness`: not newer than the last one, or
   from the future, is refused and counted) and fed, in order, to the plausibility
   observers (:mod:`safeacc.monitor.plausibility`).  The newest of each is the input.
2. **Measurements.**  The two frames are combined at the lead frame's instant
   (:func:`safeacc.monitor.glue.align`, obligation 9a), moved to the safe side by the observers'
   reactions (the smaller gap, the larger speed and acceleration, the smaller lead speed),
   and the lead frame's age beyond what ``uncertainty.latency`` allows after the
   monitor's own path is the decision's ``age`` (:func:`safeacc.monitor.glue.age_excess`, 9b):
   ``decide`` moves the bounds forward by it (7a).  The values are passed as measured;
   the decision honours the declared errors (``[uncertainty]``).  LeadObject Valid = 0
   (no object within ``monitor.sensor_range``) is a virtual object at that range moving
   at ``mpc.max_speed``: the car cruises.
3. **The advanced proposal**, unless a fault withholds it (:data:`WITHHOLD`): the built-in
   MPC in its worker process (:class:`safeacc.monitor.advanced.AdvancedWorker`) answers by
   ``mpc_budget`` after the tick or not at all this period (FaultMpc); or, with
   ``advanced = "can"``, the latest ``AdvancedCommand.TargetSpeed`` v_c (FaultAdvancedStale
   after ``stale_periods`` without one), realised by the tracking law ``u_c = track(v_c,
   v, 0, k, -mpc.min_accel, mpc.max_accel)`` and handed to ``decide`` as the plan ``(v +
   u_c / k, u_c)`` (then ``decide``'s tracking is exactly ``k (target - v)``, and a request
   of 60 m/s means "accelerate at the limit").
4. **The decision**: ``SafeController.decide(obs, proposal, age)``, the function the
   simulator runs and the proofs verify; with no proposal the Switch takes v_safe.
5. **Fault reactions never erode the margin** (the fallback rule): in a period in which a
   fault withholds the advanced controller (:data:`WITHHOLD`, or it gave no proposal),
   while the gap may be closing (the decision's lead-speed bound below its ego-speed
   bound), the request is at most the one it replaces (the last request of the normal
   regime, then the previous fallback request): a fallback never brakes less than the
   request before it until the gap stops closing or the fault ends.
6. **Outputs**: ``SpeedCommand`` (Mode MPC / SAFE / VMAX, EMERGENCY when the emergency rule
   fires; values rounded to the safe side, :mod:`safeacc.monitor.outputs`), then
   ``MonitorStatus``.  The request sent is what the decision's memory of pending requests
   holds (``SafeController.pending``) and what the ego observer's lag model is driven by.
   On the wall clock the time from the tick to the SpeedCommand is measured against
   ``send_budget`` (FaultLatency when exceeded).

Before a LeadObject and an EgoState have ever been usable, and after an internal error,
the period sends Mode FAULT with TargetSpeed 0 and AccelRequest = -b
(``safe.emergency_brake``).  :meth:`Monitor.stop` sends a last SpeedCommand EMERGENCY
(TargetSpeed 0, AccelRequest -b) and nothing after it, and returns within about one
period whatever the advanced controller does.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

import can

from safeacc.can_bridge import Codec, FrameError, Freshness, Reason
from safeacc.control.controllers import MPCController, SafeController
from safeacc.control.interface import Observation
from safeacc.control.mpc import MPCResult
from safeacc.core.config import Config, validate
from safeacc.core.tracking import track
from safeacc.core.uncertainty import Measured
from safeacc.monitor import glue
from safeacc.monitor.advanced import AdvancedWorker, Factory, Proposal
from safeacc.monitor.clock import PeriodClock, Tick, WallClock
from safeacc.monitor.driver import DriverLink, acc_mpc_config
from safeacc.monitor.inputs import Frame, InputStore, Snapshot
from safeacc.monitor.logfmt import event
from safeacc.monitor.options import MonitorOptions, validate_options
from safeacc.monitor.outputs import MODES, Output
from safeacc.monitor.plausibility import EgoObserver, GapObserver, LeadVerdict, Violation

log = logging.getLogger("monitor")

WITHHOLD = frozenset(
    {"FaultLeadStale", "FaultEgoStale", "FaultLead", "FaultModel", "FaultLag", "FaultBrake"}
)
"""Fault bits under which the advanced controller's proposal is not asked for."""
NOTIFIER_TIMEOUT = 0.02
"""[s]: the Notifier's receive timeout, so that :meth:`Monitor.stop` stops it at once."""


@dataclass(frozen=True)
class PeriodRecord:
    """What one period decided and sent (SI units)."""

    index: int
    """Period number k."""
    time: float
    """[s]: the tick instant on the frames' time base."""
    mode: str
    """SpeedCommand.Mode sent (one of :data:`safeacc.monitor.outputs.MODES`)."""
    target_speed: float
    """TargetSpeed as sent [m/s] (quantised)."""
    accel_request: float
    """AccelRequest as sent [m/s^2] (quantised)."""
    v_max: float
    """v_max of this period [m/s] (0 in FAULT)."""
    v_safe: float
    """[m/s]."""
    v_advanced: float
    """The advanced controller's speed before capping [m/s] (0 when none)."""
    gap: float
    """The decision's lower bound on the gap [m] (nan in FAULT)."""
    age: float
    """[s]: the age excess handed to the decision (0 when the inputs were on time)."""
    faults: frozenset[str]
    """MonitorStatus fault bits set."""
    violations: tuple[Violation, ...]
    """Plausibility violations found this period."""
    advanced: str | None
    """The advanced controller's status (:class:`safeacc.monitor.advanced.Proposal`), None when
    it was not asked."""
    mpc_time: float | None
    """[s] wall time of the solve in the worker, None without an answer."""
    advanced_time: float | None
    """[s] wall time from sending the observation to the worker to its answer (solve and
    the round trip of the pipe), None without an answer."""
    held: bool
    """True when the fallback rule lowered the request (module docstring, step 5)."""
    send_time: float
    """[s] wall time from the start of the period to the SpeedCommand's ``bus.send``."""
    latency: float | None
    """[s] from the arrival of the newest LeadObject used (its bus timestamp) to the
    return of the SpeedCommand's ``bus.send`` (None without a new LeadObject)."""


@dataclass
class MonitorStats:
    """Counters since :meth:`Monitor.start` (a copy: see :attr:`Monitor.stats`)."""

    periods: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    """Refused received frames by :class:`can_bridge.Reason` value."""
    rejected_total: int = 0
    lost: dict[str, int] = field(default_factory=dict)
    """Frames the alive counters say were lost (within MaxDeltaCounter), by message."""
    lead_invalid: int = 0
    """LeadObject frames with Valid = 0 (no object within the sensor range)."""
    ignored_frames: int = 0
    """Valid frames of messages the monitor does not consume."""
    deadline_misses: int = 0
    """Advanced proposals that did not come by their deadline."""
    mpc_failures: int = 0
    """Proposals that failed (solver status not solved, or an exception)."""
    advanced_busy: int = 0
    """Periods without a proposal because the worker was busy or restarting."""
    advanced_restarts: int = 0
    model_violations: int = 0
    """Failed plausibility checks (one period may fail several)."""
    violations_by_check: dict[str, int] = field(default_factory=dict)
    cut_ins: int = 0
    """Isolated unexplained shrinks of the gap, taken without a fault (a cut-in)."""
    lead_stale_periods: int = 0
    ego_stale_periods: int = 0
    advanced_stale_periods: int = 0
    late_periods: int = 0
    """Periods whose inputs were older than the latency allows (age > 0)."""
    send_late: int = 0
    """Wall clock: periods whose SpeedCommand left later than ``send_budget``."""
    held_periods: int = 0
    """Periods in which the fallback rule lowered the request."""
    fault_periods: int = 0
    """Periods sent with Mode FAULT."""
    emergency_periods: int = 0
    skipped_periods: int = 0
    """Wall clock: periods skipped because the loop ran more than a period late."""
    barrier_timeouts: int = 0
    """Lock-step: periods run before all their frames had arrived."""
    internal_errors: int = 0
    send_errors: int = 0
    bus_errors: int = 0
    """Exceptions of the bus's receive path inside the Notifier."""


class Monitor:
    """The Simplex-style runtime monitor on a CAN bus (see the module docstring).

    Args:
        bus: an open python-can bus; the monitor never shuts it down (its owner does).
        config: the safeacc configuration (default: the package defaults).
        options: :class:`safeacc.monitor.options.MonitorOptions` (default values).
        clock: when periods run; default a :class:`safeacc.monitor.clock.WallClock` at
            ``control.period``; a :class:`safeacc.monitor.clock.LockstepClock` for simulation.
        solver: for ``advanced = "mpc"``, a picklable factory of the solver run in the
            worker process (default ``functools.partial(MPCController, config)``).
        acc: run the ACC (:mod:`safeacc.monitor.driver`): read DriverInput, send AccStatus,
            ask the advanced controller with the driver's references only while the ACC
            is active, pass the driver's admissible demand otherwise.

    Raises:
        safeacc.ConfigError: invalid configuration or options.
    """

    def __init__(
        self,
        bus: can.BusABC,
        config: Config | None = None,
        options: MonitorOptions | None = None,
        *,
        clock: PeriodClock | None = None,
        solver: Factory | None = None,
        acc: bool = False,
    ) -> None:
        self.config = validate(config or Config())
        self.options = validate_options(options or MonitorOptions(), self.config)
        self._bus = bus
        self._period_s = self.config.control.period
        self._clock: PeriodClock = clock or WallClock(self._period_s)
        mpc_config = acc_mpc_config(self.config) if acc else self.config
        self._factory: Factory = solver or functools.partial(MPCController, mpc_config)
        self._advanced: AdvancedWorker | None = None
        self._glue = glue.GlueParams.from_config(self.config, self.options)
        self._safe = SafeController(self.config)
        self._codec = Codec()
        self._store = InputStore(self._codec)
        self._fresh = Freshness(self.options.clock_error)
        self._ego = EgoObserver(self.config, self.options)
        self._gap = GapObserver(self.config, self.options, self._ego)
        self._records: deque[PeriodRecord] = deque(maxlen=self.options.history)
        self._stats = MonitorStats()
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._closed = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._notifier: can.Notifier | None = None
        self._seen: dict[str, int] = {"LeadObject": 0, "EgoState": 0, "AdvancedCommand": 0}
        self._lead: tuple[Frame, float, LeadVerdict] | None = None
        self._new_lead: Frame | None = None  # the LeadObject taken this period, if any
        self._ego_frame: tuple[Frame, float] | None = None
        self._lead_speed: tuple[float, float] | None = None  # (instant, speed) for lead_accel
        self._lead_accel = 0.0
        self._advanced_age: int | None = None
        self._hold: float | None = None
        self._last_normal: float | None = None  # request of the last normal period
        self._faults: frozenset[str] = frozenset()
        self._rejected_seen = 0
        # The ACC (issue 14, safeacc.monitor.driver): DriverInput in, AccStatus out.
        self.driver = DriverLink(self.config, self.options) if acc else None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> Monitor:
        """Start the advanced worker (waiting until it is ready), the Notifier and the
        loop thread; returns self.

        The built-in MPC runs in a worker process (:mod:`safeacc.monitor.advanced`); as with any
        use of :mod:`multiprocessing`, a script that starts a Monitor must do so under
        ``if __name__ == "__main__":``.

        Raises:
            RuntimeError: already started, or the advanced worker did not start.
        """
        if self._thread is not None:
            raise RuntimeError("monitor already started")
        self._stop.clear()
        self._closed = False
        if self.options.advanced == "mpc":
            self._advanced = AdvancedWorker(self._factory, self.options.advanced_restart)
            self._advanced.start()
        log.info(
            event(
                "start",
                channel=self._bus.channel_info,
                advanced=self.options.advanced,
                period_s=self._period_s,
                mpc_budget_s=self.options.mpc_budget,
                send_budget_s=self.options.send_budget,
                allowance_s=self.options.allowance(self.config),
                clock=type(self._clock).__name__,
            )
        )
        self._notifier = can.Notifier(self._bus, [self._store], timeout=NOTIFIER_TIMEOUT)
        self._thread = threading.Thread(target=self._run, name="safeacc-monitor", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the loop, send the final EMERGENCY SpeedCommand, stop the Notifier and the
        advanced worker.

        Nothing is sent after the final command, and the call returns within about one
        period whatever the advanced controller does (the loop never waits for it).
        Idempotent; does nothing if never started.  The bus stays open.
        """
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stop.set()
        self._clock.wake()
        thread.join(self._period_s)
        brake = self.config.safe.emergency_brake
        final: dict[str, float | str] = {
            "Mode": "EMERGENCY", "TargetSpeed": 0.0, "AccelRequest": -brake
        }
        with self._send_lock:
            self._closed = True  # the loop thread, if still running, sends nothing more
            self._transmit("SpeedCommand", final)
        if thread.is_alive():
            log.error(event("stop_timeout", waited_s=self._period_s))
        if self._notifier is not None:
            self._notifier.stop(NOTIFIER_TIMEOUT)
            self._notifier = None
        if self._advanced is not None:
            self._stats.advanced_restarts = self._advanced.restarts
            self._advanced.stop()
            self._advanced = None
        stats = self.stats
        log.info(
            event(
                "stop",
                periods=stats.periods,
                rejected=stats.rejected_total,
                deadline_misses=stats.deadline_misses,
                model_violations=stats.model_violations,
                final_mode="EMERGENCY",
                final_accel=-brake,
            )
        )

    def __enter__(self) -> Monitor:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        """True between :meth:`start` and :meth:`stop`."""
        return self._thread is not None

    @property
    def stats(self) -> MonitorStats:
        """A snapshot of the counters (including the frame counters of the store)."""
        snap = self._store.snapshot()
        with self._lock:
            s = MonitorStats(**vars(self._stats))
            s.violations_by_check = dict(self._stats.violations_by_check)
        s.rejected = {reason.value: n for reason, n in snap.rejected.items()}
        s.rejected_total = snap.rejected_total
        s.lost = dict(snap.lost)
        s.lead_invalid = snap.lead_invalid
        s.ignored_frames = snap.ignored
        s.bus_errors = self._store.bus_errors
        s.cut_ins = self._gap.cut_ins
        if self._advanced is not None:
            s.advanced_restarts = self._advanced.restarts
        return s

    @property
    def records(self) -> list[PeriodRecord]:
        """The last ``options.history`` periods, oldest first (a copy)."""
        with self._lock:
            return list(self._records)

    # ------------------------------------------------------------------ the loop

    def _run(self) -> None:
        self._clock.start()
        while True:
            tick = self._clock.wait(self._stop)
            if tick is None:
                return
            if tick.frames is not None and not self._store.wait_frames(
                tick.frames, self.options.barrier_timeout
            ):
                self._count("barrier_timeouts")
                log.warning(event("barrier_timeout", period=tick.index, frames=tick.frames))
            start = time.perf_counter()
            try:
                self._period(tick, start)
            except Exception as exc:  # never let the loop die: stop the car instead
                self._count("internal_errors")
                log.exception(event("internal_error", period=tick.index, error=repr(exc)))
                faults = frozenset(self._faults)
                output = self._fault_output(faults, self._rejected_seen)
                self._send_output(output, tick, start, None)

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            setattr(self._stats, name, getattr(self._stats, name) + n)

    def _accept(self, name: str, frame: Frame, now: float, faults: set[str]) -> float | None:
        """The frame's sample instant [s] if it is fresh (else counted as refused)."""
        try:
            return self._fresh.check(name, float(frame.signals["SampleTime"]), now)
        except FrameError as exc:
            self._store.refuse(exc.reason)
            faults.add("FaultRejected")
            if exc.reason is Reason.FROM_FUTURE:
                faults.add("FaultLatency")
            if log.isEnabledFor(logging.DEBUG):
                log.debug(event("frame_refused", reason=exc.reason.value, detail=str(exc)))
            return None

    def _inputs(self, snap: Snapshot, now: float, faults: set[str]) -> list[Violation]:
        """Step 1: judge and observe the new frames; the violations found."""
        found: list[Violation] = []
        self._new_lead = None
        for frame in snap.since("EgoState", self._seen["EgoState"]):
            self._seen["EgoState"] = frame.seq
            t = self._accept("EgoState", frame, now, faults)
            if t is None:
                continue
            s = frame.signals
            found += self._ego.update(t, float(s["Speed"]), float(s["Accel"]))
            self._ego_frame = (frame, t)
        for frame in snap.since("LeadObject", self._seen["LeadObject"]):
            self._seen["LeadObject"] = frame.seq
            t = self._accept("LeadObject", frame, now, faults)
            if t is None:
                continue
            s = frame.signals
            valid = int(s["Valid"]) == 1
            verdict, more = self._gap.update(
                t, valid, float(s["Distance"]), float(s["RelativeSpeed"])
            )
            found += more
            self._track_lead_accel(t, frame, valid)
            self._lead = (frame, t, verdict)
            self._new_lead = frame
        return found

    def _track_lead_accel(self, t: float, frame: Frame, valid: bool) -> None:
        """The lead's acceleration for the MPC: the backward difference of the lead speeds
        of two LeadObjects one period apart (0 otherwise)."""
        ego = self._ego_frame
        if not valid or ego is None:
            self._lead_speed, self._lead_accel = None, 0.0
            return
        speed = float(ego[0].signals["Speed"]) + float(frame.signals["RelativeSpeed"])
        prev, self._lead_speed = self._lead_speed, (t, speed)
        dt = t - prev[0] if prev is not None else math.inf
        self._lead_accel = (speed - prev[1]) / dt if prev and dt < 1.5 * self._period_s else 0.0

    def _period(self, tick: Tick, start: float) -> None:
        now = tick.time
        snap = self._store.snapshot()
        periods = 1 + tick.skipped
        if tick.skipped:
            self._count("skipped_periods", tick.skipped)
            log.warning(event("periods_skipped", period=tick.index, skipped=tick.skipped))
        faults: set[str] = set()
        violations = self._inputs(snap, now, faults)
        self._note_violations(tick.index, violations)
        faults |= self._input_faults(snap, now, periods)
        rejected = self._store.rejected_total
        self._rejected_seen = rejected
        if self._lead is None or self._ego_frame is None:
            output = self._fault_output(frozenset(faults), rejected)
            self._send_output(output, tick, start, None, violations=violations)
            self._last_normal, self._hold = None, None
            return
        lead, t_l, verdict = self._lead
        ego, t_e = self._ego_frame
        faults |= verdict.faults | self._ego.faults
        m, mpc_obs = self._measurements(lead, t_l, verdict, ego, t_e)
        age = float(glue.age_excess(now, t_l, self._glue))
        ego_late = float(glue.age_excess(now, t_e, self._glue)) > 0.0
        if age > 0.0 or ego_late:
            faults.add("FaultLatency")
            self._count("late_periods")
        withheld = bool(faults & WITHHOLD)
        drv = self.driver
        asked: Observation | None = mpc_obs
        if drv is not None:
            valid = int(lead.signals["Valid"]) == 1
            accept = functools.partial(self._accept, "DriverInput", now=now, faults=faults)
            stop = bool(faults & (WITHHOLD - {"FaultLead"}))
            drv.begin(snap, now, accept, Measured(*m), valid, stop, age)
            asked = drv.observation(mpc_obs)
        proposal, v_advanced = self._proposal(
            mpc_obs if asked is None else asked, snap, withheld or asked is None, faults, start
        )
        result = proposal.result if proposal is not None else None
        if drv is not None:
            result = drv.plan(result, Measured(*m), age, self._safe.level)
        pending = self._safe.pending
        d = self._safe.decide(Observation(*m, self._lead_accel), result, age=age)
        request = float(d.accel)
        mode = MODES[int(d.mode)]
        if drv is not None:
            sel = drv.select(d, result, pending)
            request, mode = sel.request, MODES[sel.mode]
        fallback = withheld or (proposal is not None and result is None)
        held = False
        closing = float(d.bounds.lead_speed) < float(d.bounds.speed)
        if fallback and closing:
            if self._hold is None:
                self._hold = self._last_normal
            if self._hold is not None and request > self._hold:
                request, held = self._hold, True
            self._hold = request if self._hold is not None else None
        else:
            self._hold = None
        mode = "EMERGENCY" if d.emergency else mode
        output = Output(
            mode=mode,
            target_speed=float(d.target),
            accel_request=request,
            v_max=float(d.v_max),
            v_safe=float(d.v_safe),
            v_advanced=v_advanced,
            faults=frozenset(faults),
            rejected_frames=rejected,
        )
        sent = self._send_output(
            output, tick, start, self._new_lead,
            decided=True, gap=float(d.bounds.gap), age=age, violations=violations,
            proposal=proposal, held=held,
        )  # fmt: skip
        self._last_normal = None if fallback else sent
        if held:
            self._count("held_periods")
        if drv is not None:
            drv.sent(sent)
            self._send("AccStatus", drv.status())

    def _measurements(
        self, lead: Frame, t_l: float, verdict: LeadVerdict, ego: Frame, t_e: float
    ) -> tuple[tuple[float, float, float, float], Observation]:
        """Step 2: the decision's measurements, and the plain ones for the MPC."""
        ls, es = lead.signals, ego.signals
        speed, accel = float(es["Speed"]), float(es["Accel"])
        if int(ls["Valid"]) == 1:
            gap, rel = float(ls["Distance"]), float(ls["RelativeSpeed"])
        else:  # no object within the range: a virtual one there, at the road's speed
            gap, rel = self.options.sensor_range, self.config.mpc.max_speed - speed
        accel_margin = self._ego.accel_margin(accel)
        speed_margin = self._ego.speed_margin(speed)
        u = self.config.uncertainty
        b, a_m = self.config.safe.emergency_brake, self.config.vehicle.max_accel
        accel_bound = min(max(accel + accel_margin + u.ego_accel_error, -b), a_m)
        speed_bound = speed + speed_margin + u.ego_speed_error
        speed_margin += self._ego.compensation(speed_bound, accel_bound)
        lead_speed = max(speed + rel, 0.0)
        cap = verdict.lead_cap
        margins = glue.Margins(
            gap=verdict.gap_margin,
            speed=speed_margin,
            accel=accel_margin,
            lead_speed=max(lead_speed - cap, 0.0) if cap is not None else 0.0,
        )
        offset = glue.offset_bounds(t_l, t_e, self._glue)
        slack = self._glue.resolution + 2.0 * self._glue.clock_error
        rate = self._ego.accel_rate(min(t_l, t_e) - slack, max(t_l, t_e) + slack)
        m = glue.align(
            gap, rel, speed, accel, offset, self._glue, margins=margins, accel_rate=rate
        )
        mpc_obs = Observation(gap, speed, accel, lead_speed, self._lead_accel)
        return (float(m.gap), float(m.ego_speed), float(m.ego_accel), float(m.lead_speed)), (
            mpc_obs
        )

    def _note_violations(self, period: int, violations: list[Violation]) -> None:
        if not violations:
            return
        with self._lock:
            self._stats.model_violations += len(violations)
            by_check = self._stats.violations_by_check
            for v in violations:
                by_check[v.check] = by_check.get(v.check, 0) + 1
        for v in violations:
            log.warning(event("plausibility", period=period, check=v.check, detail=v.detail))

    def _input_faults(self, snap: Snapshot, now: float, periods: int) -> set[str]:
        """Stale and rejected-frame bits (the advanced controller's are added later)."""
        limit = self.options.stale_periods * self._period_s
        faults: set[str] = set()
        if self._lead is None or now - self._lead[1] > limit + 1e-9:
            faults.add("FaultLeadStale")
            self._count("lead_stale_periods")
        if self._ego_frame is None or now - self._ego_frame[1] > limit + 1e-9:
            faults.add("FaultEgoStale")
            self._count("ego_stale_periods")
        if snap.rejected_total > self._rejected_seen:
            faults.add("FaultRejected")
        if self.options.advanced == "can":
            fresh = bool(snap.since("AdvancedCommand", self._seen["AdvancedCommand"]))
            latest = snap.latest("AdvancedCommand")
            if latest is not None:
                self._seen["AdvancedCommand"] = latest.seq
            if fresh:
                self._advanced_age = 0
            elif self._advanced_age is not None:
                self._advanced_age += periods
            if self._advanced_age is None or self._advanced_age >= self.options.stale_periods:
                faults.add("FaultAdvancedStale")
                self._count("advanced_stale_periods")
        return faults

    def _proposal(
        self, obs: Observation, snap: Snapshot, withheld: bool, faults: set[str], start: float
    ) -> tuple[Proposal | None, float]:
        """Step 3: (the proposal, or None when not asked for; VAdvanced [m/s])."""
        if self.options.advanced == "can":
            latest = snap.latest("AdvancedCommand")
            target = float(latest.signals["TargetSpeed"]) if latest is not None else 0.0
            if withheld or "FaultAdvancedStale" in faults:
                return None, target
            return Proposal(self._advanced_plan(obs, target), "ok", 0.0), target
        if withheld or self._advanced is None:
            return None, 0.0
        proposal = self._advanced.propose(obs, start + self.options.mpc_budget)
        if proposal.status == "ok":
            assert proposal.result is not None
            return proposal, max(proposal.result.v_mpc, 0.0)
        faults.add("FaultMpc")
        counter = {
            "failed": "mpc_failures",
            "exception": "mpc_failures",
            "late": "deadline_misses",
        }.get(proposal.status, "advanced_busy")
        self._count(counter)
        if proposal.status != "busy" or log.isEnabledFor(logging.DEBUG):
            log.warning(event("advanced_" + proposal.status, detail=proposal.detail or "-"))
        return proposal, 0.0

    def _advanced_plan(self, obs: Observation, target: float) -> MPCResult:
        """The AdvancedCommand as a plan for ``decide`` (module docstring, step 3)."""
        gain = self.config.control.tracking_gain
        m = self.config.mpc
        u = float(track(target, obs.ego_speed, 0.0, gain, -m.min_accel, m.max_accel))
        return MPCResult(
            ok=True,
            v_mpc=obs.ego_speed + u / gain,
            u0=u,
            status="advanced command",
            iterations=0,
            solve_time_s=0.0,
        )

    def _fault_output(self, faults: frozenset[str], rejected: int) -> Output:
        with self._lock:
            self._stats.fault_periods += 1
        brake = self.config.safe.emergency_brake
        return Output("FAULT", 0.0, -brake, 0.0, 0.0, 0.0, faults, rejected)

    def _send_output(
        self,
        output: Output,
        tick: Tick,
        start: float,
        lead: Frame | None,
        *,
        decided: bool = False,
        gap: float = math.nan,
        age: float = 0.0,
        violations: list[Violation] | tuple[Violation, ...] = (),
        proposal: Proposal | None = None,
        held: bool = False,
    ) -> float:
        """Send SpeedCommand, then MonitorStatus; record the request; the request sent."""
        command = output.speed_command()
        sent_accel = float(command["AccelRequest"])
        # The memory of pending requests and the lag model hold what was actually sent.
        if decided:
            self._safe.pending = (sent_accel, *self._safe.pending[1:])
        else:
            self._safe.remember(sent_accel)
        self._ego.requests.add(tick.time, sent_accel)
        self._send("SpeedCommand", command)
        send_time = time.perf_counter() - start
        sent_at = time.time()
        faults = output.faults
        if tick.wall and send_time > self.options.send_budget:
            faults = faults | {"FaultLatency"}
            self._count("send_late")
            log.warning(event("send_late", period=tick.index, send_s=send_time,
                              budget_s=self.options.send_budget))  # fmt: skip
        status = dataclasses.replace(output, faults=faults)
        self._send("MonitorStatus", status.monitor_status())
        self._log_faults(tick.index, faults)
        record = PeriodRecord(
            index=tick.index,
            time=tick.time,
            mode=output.mode,
            target_speed=float(command["TargetSpeed"]),
            accel_request=sent_accel,
            v_max=output.v_max,
            v_safe=output.v_safe,
            v_advanced=output.v_advanced,
            gap=gap,
            age=age,
            faults=faults,
            violations=tuple(violations),
            advanced=proposal.status if proposal is not None else None,
            mpc_time=proposal.solve_time if proposal is not None else None,
            advanced_time=proposal.elapsed if proposal is not None else None,
            held=held,
            send_time=send_time,
            latency=sent_at - lead.arrival if lead is not None else None,
        )
        with self._lock:
            self._records.append(record)
            self._stats.periods += 1
            if output.mode == "EMERGENCY":
                self._stats.emergency_periods += 1
        if log.isEnabledFor(logging.DEBUG):  # the line costs more than the decision
            log.debug(
                event(
                    "period", k=tick.index, mode=output.mode, target=record.target_speed,
                    accel=record.accel_request, v_max=output.v_max, v_safe=output.v_safe,
                    gap=gap, age=age, faults=",".join(sorted(faults)) or "-",
                )
            )  # fmt: skip
        return sent_accel

    def _send(self, name: str, signals: Mapping[str, float | int | str]) -> None:
        with self._send_lock:
            if self._closed:
                return  # stop() has sent the final command: nothing may follow it
            self._transmit(name, signals)

    def _transmit(self, name: str, signals: Mapping[str, float | int | str]) -> None:
        try:
            self._bus.send(self._codec.encode(name, signals))
        except (can.CanError, OSError) as exc:
            self._count("send_errors")
            log.error(event("send_failed", message=name, error=repr(exc)))

    def _log_faults(self, period: int, faults: frozenset[str]) -> None:
        for bit in sorted(faults - self._faults):
            log.warning(event("fault_set", period=period, fault=bit))
        for bit in sorted(self._faults - faults):
            log.info(event("fault_cleared", period=period, fault=bit))
        self._faults = faults


