"""The runtime monitor: :class:`Monitor` reads CAN, runs the Hybrid Controller, sends commands.

Each period (``control.period``; :mod:`safeacc.monitor.clock` says when periods run), at the
tick instant "now" on the frames' time base:

1. **Inputs.**  Every frame of an input id queued since the last period (at most 16 per
   id, :mod:`safeacc.monitor.inputs`) goes through the receiver
   (:class:`safeacc.can_bridge.receiver.Receiver`: CRC over the freshness epoch, ranges,
   from the future, alive counter within the DBC's MaxDeltaCounter or, after a
   discontinuity, a new sequence confirmed in ``SYNC_PERIODS`` periods, SampleTime newer
   than the last accepted, the MAC under SecOC); a refused frame is counted and changes
   nothing, and one of a second sender counts towards FaultSender, under which the id's
   frames are not used.  The accepted LeadObjects and EgoStates are fed, in order, to the
   plausibility observers (:mod:`safeacc.monitor.plausibility`).  The newest of each is
   the input.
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
4. **The decision**: :func:`safeacc.core.hybrid.decide` (:class:`SafeLayer`, the memory
   of ``SafeController`` without the MPC's modules), the function the simulator runs and
   the proofs verify; with no proposal the Switch takes v_safe.
5. **Fault reactions never erode the margin** (the fallback rule): in a period in which a
   fault withholds the advanced controller (:data:`WITHHOLD`, or it gave no proposal),
   while the gap may be closing (the decision's lead-speed bound below its ego-speed
   bound), the request is at most the one it replaces (the last request of the normal
   regime, then the previous fallback request): a fallback never brakes less than the
   request before it until the gap stops closing or the fault ends.
6. **Outputs**: ``SpeedCommand`` (Mode MPC / SAFE / VMAX, EMERGENCY when the emergency rule
   fires; values rounded to the safe side, :mod:`safeacc.monitor.outputs`), then
   ``MonitorStatus``.  The request sent is what the decision's memory of pending requests
   holds (``SafeLayer.pending``) and what the ego observer's lag model is driven by.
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
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, cast

import can

from safeacc.can_bridge import Codec, FrameError, Reason
from safeacc.can_bridge.receiver import Receiver
from safeacc.control.interface import MPCResult, Observation
from safeacc.core import hybrid, uncertainty
from safeacc.core.config import Config, validate
from safeacc.core.tracking import track
from safeacc.core.uncertainty import Measured
from safeacc.monitor import glue
from safeacc.monitor.advanced import AdvancedWorker, Factory, Plan, Proposal, default_factory
from safeacc.monitor.clock import PeriodClock, Tick, WallClock
from safeacc.monitor.inputs import INPUTS, Frame, InputStore, Received, can_filters
from safeacc.monitor.logfmt import event
from safeacc.monitor.options import MonitorOptions, validate_options
from safeacc.monitor.outputs import MODES, Output

if TYPE_CHECKING:
    from safeacc.monitor.driver import DriverLink

from safeacc.monitor.plausibility import EgoObserver, GapObserver, LeadVerdict, Violation
from safeacc.monitor.standby import WATCHED, PrimaryWatch

log = logging.getLogger("monitor")

WITHHOLD = frozenset(
    {
        "FaultLeadStale",
        "FaultEgoStale",
        "FaultLead",
        "FaultModel",
        "FaultLag",
        "FaultBrake",
        "FaultSender",
    }
)
"""Fault bits under which the advanced controller's proposal is not asked for."""
PERMANENT = frozenset({"FaultLag", "FaultBrake"})
"""Fault bits that are permanent by their nature (the vehicle's own lag and brake, latched
by the ego observer): while one holds, MonitorStatus asks the driver to take over, as it
does while the car ahead has left the declared class (``LeadVerdict.beyond``)."""
NOTIFIER_TIMEOUT = 0.02
"""[s]: the Notifier's receive timeout, so that :meth:`Monitor.stop` stops it at once."""


def bus_filters(options: MonitorOptions) -> list[dict[str, int | bool]]:
    """python-can ``can_filters`` of a monitor with ``options``: its input ids, and a
    standby's watched messages.  :meth:`Monitor.start` sets them; opening the bus with them
    (``safeacc monitor`` does) keeps foreign frames out of the socket from its start."""
    return can_filters(WATCHED if options.standby else ())


@dataclass(frozen=True)
class CommandPlan:
    """An ``AdvancedCommand`` as a plan for ``decide`` (:class:`safeacc.monitor.advanced.Plan`)."""

    ok: bool
    v_mpc: float
    """[m/s]."""
    u0: float
    """[m/s^2]."""


def usable(plan: Plan | None) -> bool:
    """``safeacc.control.controllers.usable``: a proposal enters the decision when it
    reports success and both its numbers are finite."""
    return plan is not None and plan.ok and math.isfinite(plan.v_mpc) and math.isfinite(plan.u0)


class SafeLayer:
    """The proved layer's memory and decision: ``safeacc.control.controllers.SafeController``
    without the MPC's modules (so the first command does not wait for them): the automaton
    level and the last ``pending_count`` requests, and :func:`safeacc.core.hybrid.decide`."""

    def __init__(self, config: Config) -> None:
        self.params = hybrid.DecisionParams.from_config(config)
        self.level = 0
        self.pending: tuple[float, ...] = self.params.initial_pending()

    def decide(self, obs: Observation, plan: Plan | None, age: float = 0.0) -> hybrid.Decision:
        """``decide`` on ``obs`` with the plan (None: no proposal); keeps the new level and
        remembers the request."""
        ok = usable(plan)
        d = hybrid.decide(
            self.params, self.level, self.pending, uncertainty.measured(obs),
            plan.v_mpc if ok and plan else 0.0, plan.u0 if ok and plan else 0.0, ok, age=age,
        )  # fmt: skip
        self.level = int(d.level)
        self.remember(float(d.accel))
        return d

    def remember(self, request: float) -> None:
        """Record a request [m/s^2] sent to the actuator."""
        if self.pending:
            self.pending = (request, *self.pending[:-1])


@dataclass(frozen=True)
class Decided:
    """What a period's decision adds to its record (:meth:`Monitor._send_output`)."""

    gap: float = math.nan
    """[m]: the decision's gap bound."""
    age: float = 0.0
    """[s]: the lead frame's age beyond the latency (``glue.age_excess``)."""
    proposal: Proposal | None = None
    """The advanced controller's proposal, None when it was not asked."""
    held: bool = False
    """The fallback held the last normal request (the request was capped by it)."""


# Output's fields and more, not an Output: a record holds the values as sent (quantised)
# with the period's index, time, gap and age; Output holds them before quantisation.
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
    passive: bool = False
    """A standby's period while the primary sends (:mod:`safeacc.monitor.standby`):
    nothing was sent; ``accel_request`` is the primary's last request."""


# Counters shaped like sim.batch.qp.QPStats only: each counts its own events.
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
    foreign_frames: dict[str, int] = field(default_factory=dict)
    """Frames of a second sender (:mod:`safeacc.can_bridge.receiver`), by message."""
    sender_faults: int = 0
    """Times FaultSender was set (it clears after ``monitor.recovery``)."""
    unused_frames: int = 0
    """Accepted frames not used because FaultSender held for their id."""
    fault_sets: dict[str, int] = field(default_factory=dict)
    """How often each MonitorStatus fault bit was set (each is logged when set and when
    cleared)."""
    second_missing_periods: int = 0
    """``second_lead``: periods without a LeadCamera frame to cross-check against."""
    engaged_inside: bool | None = None
    """At the first decision: were the measurements inside the invariant
    (:func:`safeacc.core.hybrid.engage_check`, obligation 5m)?  None before it."""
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
    track_changes: int = 0
    """LeadObject TrackId changes taken as a new lead object (a cut-in or cut-out)."""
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
    passive_periods: int = 0
    """``standby``: periods decided but not sent while the primary was alive."""
    takeover_period: int | None = None
    """``standby``: the period of its last takeover (None: never taken over)."""
    takeovers: int = 0
    """``standby``: times it took over."""
    yields: int = 0
    """``standby``: times it gave the bus back to a primary that sent again."""
    watched_refused: int = 0
    """``standby``: the primary's frames refused by the E2E check."""
    watched_dropped: int = 0
    """``standby``: the primary's frames dropped unread (more than ``inputs.KEEP`` between
    two ticks)."""


class Monitor:
    """The Simplex-style runtime monitor on a CAN bus (see the module docstring).

    Args:
        bus: an open python-can bus; the monitor never shuts it down (its owner does).
        config: the safeacc configuration (default: the package defaults).
        options: :class:`safeacc.monitor.options.MonitorOptions` (default values).
        clock: when periods run; default a :class:`safeacc.monitor.clock.WallClock` at
            ``control.period``; a :class:`safeacc.monitor.clock.LockstepClock` for simulation.
        solver: for ``advanced = "mpc"``, a picklable factory of the solver run in the
            worker process (default :func:`safeacc.monitor.advanced.default_factory`: the MPC,
            or the learned policy for ``advanced = "learned"``, imported in the worker only).
        acc: run the ACC (:mod:`safeacc.monitor.driver`): read DriverInput, send AccStatus,
            ask the advanced controller with the driver's references only while the ACC
            is active, pass the driver's admissible demand otherwise.
        record: a python-can ``Listener`` (e.g. ``can.Logger(path)``) handed every frame
            received (of the input ids the bus passes) and every frame sent.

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
        record: can.Listener | None = None,
    ) -> None:
        self.config = validate(config or Config())
        self.options = validate_options(options or MonitorOptions(), self.config)
        self._bus = bus
        self._record = record
        self._period_s = self.config.control.period
        self._clock: PeriodClock = clock or WallClock(self._period_s)
        if acc:  # the ACC's modules (its layer names the MPC's types): only when it runs
            from safeacc.monitor.driver import DriverLink, acc_mpc_config

            mpc_config = acc_mpc_config(self.config)
        else:
            mpc_config = self.config
        self._factory: Factory = solver or default_factory(self.options.advanced, mpc_config)
        self._advanced: AdvancedWorker | None = None
        self._glue = glue.GlueParams.from_config(self.config, self.options)
        self._safe = SafeLayer(self.config)
        self._codec = Codec()
        standby = self.options.standby
        self._watch = PrimaryWatch() if standby else None
        # [s]: a standby's next tick after the primary's last command (_watch_primary)
        self._follow = self._period_s + self.options.standby_phase(self.config)
        self._store = InputStore(WATCHED if standby else ())
        self._receiver = Receiver(
            self._codec,
            self.options.clock_error,
            self.options.stale_periods * self._period_s,
            self.options.authenticator(),
        )
        self._foreign: dict[str, deque[float]] = {name: deque() for name in INPUTS}
        self._sender_until: dict[str, float] = {}  # FaultSender holds until this instant
        self._advanced_frame: Frame | None = None
        self._advanced_fresh = False
        self._camera: tuple[Frame, float] | None = None  # the newest LeadCamera, its instant
        self._driver_frames: list[tuple[Frame, float | None]] = []  # this period's accepted
        self._ego = EgoObserver(self.config, self.options)
        self._gap = GapObserver(self.config, self.options, self._ego)
        self._records: deque[PeriodRecord] = deque(maxlen=self.options.history)
        self._stats = MonitorStats()
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._closed = False
        self._stop = threading.Event()
        self._first_out = threading.Event()  # the first period's commands are sent
        self._thread: threading.Thread | None = None
        self._notifier: can.Notifier | None = None
        self._lead: tuple[Frame, float, LeadVerdict] | None = None
        self._new_lead: Frame | None = None  # the LeadObject taken this period, if any
        self._ego_frame: tuple[Frame, float] | None = None
        self._lead_speed: tuple[float, float] | None = None  # (instant, speed) for lead_accel
        self._lead_accel = 0.0
        self._advanced_age: int | None = None
        self._advanced_status = ""
        self._hold: float | None = None
        self._last_normal: float | None = None  # request of the last normal period
        self._faults: frozenset[str] = frozenset()
        self._rejected_seen = 0
        # The ACC (issue 14, safeacc.monitor.driver): DriverInput in, AccStatus out.
        self.driver: DriverLink | None = DriverLink(self.config, self.options) if acc else None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> Monitor:
        """Start the Notifier and the loop thread, and the advanced worker in the
        background (on the wall clock its process is started once the first period's
        commands are out, and the loop runs the proved layer alone until the worker is
        ready: FaultMpc, status "starting"; under virtual time the worker is waited for,
        so lock-step runs do not depend on how fast it starts); returns self.

        The built-in MPC runs in a worker process (:mod:`safeacc.monitor.advanced`); as with any
        use of :mod:`multiprocessing`, a script that starts a Monitor must do so under
        ``if __name__ == "__main__":`` (a worker that cannot start is logged, and the loop
        goes on without proposals).

        Raises:
            RuntimeError: already started; under virtual time, the worker did not start.
        """
        if self._thread is not None:
            raise RuntimeError("monitor already started")
        self._stop.clear()
        self._first_out.clear()
        self._closed = False
        if self.options.advanced in ("mpc", "learned"):  # the proved layer runs meanwhile
            self._advanced = AdvancedWorker(
                self._factory, self.options.advanced_restart, virtual=not self._clock.wall
            )
            self._advanced.start(wait=False, after=self._first_out)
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
        try:  # only the input ids pass (the kernel drops the rest on SocketCAN)
            self._bus.set_filters(cast(Any, bus_filters(self.options)))
        except (can.CanError, OSError, NotImplementedError) as exc:
            log.warning(event("filters_not_set", error=repr(exc)))
        listeners: list[can.Listener] = [self._store]
        if self._record is not None:
            listeners.append(self._record)
        self._notifier = can.Notifier(self._bus, listeners, timeout=NOTIFIER_TIMEOUT)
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
            "Mode": "EMERGENCY",
            "TargetSpeed": 0.0,
            "AccelRequest": -brake,
        }
        with self._send_lock:
            self._closed = True  # the loop thread, if still running, sends nothing more
            sent_final = not self._passive()  # a standby that has not taken over stays silent
            if sent_final:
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
        self._first_out.set()  # a worker start still waiting for it ends (stopped)
        stats = self.stats
        log.info(
            event(
                "stop",
                periods=stats.periods,
                rejected=stats.rejected_total,
                deadline_misses=stats.deadline_misses,
                model_violations=stats.model_violations,
                final_mode="EMERGENCY" if sent_final else "none",
                final_accel=-brake if sent_final else "none",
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
            s.fault_sets = dict(self._stats.fault_sets)
            s.foreign_frames = dict(self._stats.foreign_frames)
        s.rejected = {reason.value: n for reason, n in snap.rejected.items()}
        s.rejected_total = snap.rejected_total
        s.lost = dict(self._receiver.lost)
        s.ignored_frames = snap.ignored
        s.bus_errors = self._store.bus_errors
        s.cut_ins = self._gap.cut_ins
        s.track_changes = self._gap.track_changes
        if self._watch is not None:
            s.takeovers, s.yields = self._watch.takeovers, self._watch.yields
            s.watched_refused = self._watch.refused
            s.watched_dropped = self._store.watched_dropped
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
                tick.frames, self.options.barrier_timeout, tick.watched
            ):
                self._count("barrier_timeouts")
                log.warning(event("barrier_timeout", period=tick.index, frames=tick.frames))
            start = time.perf_counter()
            try:
                self._watch_primary(tick)
                self._period(tick, start)
            except Exception as exc:  # never let the loop die: stop the car instead
                self._count("internal_errors")
                log.exception(event("internal_error", period=tick.index, error=repr(exc)))
                faults = frozenset(self._faults)
                output = self._fault_output(faults, self._rejected_seen)
                self._send_output(output, tick, start, None)
                self._send_acc_status()
            self._first_out.set()  # the advanced worker's start may go on (start())

    def _passive(self) -> bool:
        """A standby that is not sending (before a takeover, after a yield): it decides
        but sends nothing."""
        return self._watch is not None and not self._watch.active

    def _watch_primary(self, tick: Tick) -> None:
        """A standby's step 0 (:mod:`safeacc.monitor.standby`): the primary's frames of
        the period; while passive, on the wall clock, the next tick put a period and
        ``options.standby_phase`` (``standby_delay``) after the primary's last command;
        the takeover at the first tick without a command since the last (once the
        primary has been seen)."""
        watch = self._watch
        if watch is None:
            return
        # Lock-step: the standby's period runs after the primary's, whose answer it holds.
        answered = watch.observe(self._store.take_watched(), None if tick.wall else tick.time)
        if watch.active or watch.last_arrival is None:
            return
        if answered:
            self._clock.align(watch.last_arrival + self._follow)
            return
        watch.take_over(self._codec, tick.index)
        with self._lock:
            self._stats.takeover_period = tick.index

    def _send_acc_status(self) -> None:
        """With the ACC, its AccStatus in a period without a decision (no LeadObject or
        EgoState yet, or an internal error): the state as it stands, so the status stays
        periodic (one per period, as its receivers' timeouts expect)."""
        if self.driver is not None:
            self._send("AccStatus", self.driver.status())

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            setattr(self._stats, name, getattr(self._stats, name) + n)

    def _receive(self, frames: list[Received], now: float, faults: set[str]) -> dict[str, list]:
        """Step 1a: the period's frames through the receiver; the accepted ones by message
        (without those of an id under FaultSender)."""
        accepted: dict[str, list[tuple[Frame, float | None]]] = {n: [] for n in INPUTS}
        for r in frames:
            try:
                a = self._receiver.accept(r.msg, now, r.after_drop)
            except FrameError as exc:
                self._store.refuse(exc.reason)
                faults.add("FaultRejected")
                if exc.reason is Reason.FROM_FUTURE:
                    faults.add("FaultLatency")
                if exc.foreign:
                    self._note_foreign(r.name, now)
                if log.isEnabledFor(logging.DEBUG):
                    log.debug(event("frame_refused", reason=exc.reason.value, detail=str(exc)))
                continue
            if a.name in accepted:
                accepted[a.name].append((Frame(a.signals, r.arrival), a.instant))
        for name in INPUTS:
            until = self._sender_until.get(name)
            if until is None:
                continue
            if now > until:
                del self._sender_until[name]
                log.info(event("sender_fault_cleared", message=name))
                continue
            faults.add("FaultSender")
            if accepted[name]:
                self._count("unused_frames", len(accepted[name]))
                accepted[name] = []
        return accepted

    def _note_foreign(self, name: str, now: float) -> None:
        """A frame of a second sender on ``name``'s id: two within ``sender_window`` set
        FaultSender until ``recovery`` after the last one."""
        with self._lock:
            counts = self._stats.foreign_frames
            counts[name] = counts.get(name, 0) + 1
        seen = self._foreign[name]
        seen.append(now)
        while seen and seen[0] < now - self.options.sender_window:
            seen.popleft()
        if name in self._sender_until:
            self._sender_until[name] = now + self.options.recovery
        elif len(seen) >= 2:
            self._sender_until[name] = now + self.options.recovery
            self._count("sender_faults")
            log.warning(event("sender_fault", message=name, detail="a second sender on the id"))

    def _inputs(self, frames: list[Received], now: float, faults: set[str]) -> list[Violation]:
        """Step 1: judge and observe the new frames; the violations found."""
        accepted = self._receive(frames, now, faults)
        found: list[Violation] = []
        self._new_lead = None
        for frame, t in accepted["EgoState"]:
            assert t is not None
            s = frame.signals
            found += self._ego.update(t, float(s["Speed"]), float(s["Accel"]))
            self._ego_frame = (frame, t)
        for frame, t in accepted["LeadObject"]:
            assert t is not None
            s = frame.signals
            valid = int(s["Valid"]) == 1
            if not valid:
                self._count("lead_invalid")
            verdict, more = self._gap.update(
                t, valid, float(s["Distance"]), float(s["RelativeSpeed"]), int(s["TrackId"])
            )
            found += more
            if verdict.new_track:  # a new object: no acceleration from the old one's speed
                self._lead_speed = None  # to the new one's
            self._track_lead_accel(t, frame, valid)
            self._lead = (frame, t, verdict)
            self._new_lead = frame
        for frame, t in accepted["LeadCamera"]:
            assert t is not None
            self._camera = (frame, t)
        self._driver_frames = accepted["DriverInput"]
        commands = accepted["AdvancedCommand"]
        self._advanced_fresh = bool(commands)
        if commands:
            self._advanced_frame = commands[-1][0]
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
        frames = self._store.take()
        periods = 1 + tick.skipped
        if tick.skipped:
            self._count("skipped_periods", tick.skipped)
            log.warning(event("periods_skipped", period=tick.index, skipped=tick.skipped))
        faults: set[str] = set()
        violations = self._inputs(frames, now, faults)
        self._note_violations(tick.index, violations)
        rejected = self._store.rejected_total
        faults |= self._input_faults(rejected, now, periods)
        if self._lead is None or self._ego_frame is None:
            output = self._fault_output(frozenset(faults), rejected)
            self._send_output(output, tick, start, None, violations)
            self._last_normal, self._hold = None, None
            self._send_acc_status()
            return
        lead, t_l, verdict = self._lead
        ego, t_e = self._ego_frame
        faults |= verdict.faults | self._ego.faults
        if faults & PERMANENT or verdict.beyond:
            faults.add("TakeOverRequest")
        extra = self._cross_check(tick.index, lead, t_l, float(ego.signals["Speed"]), now)
        if extra is not None:
            faults.add("FaultLead")
            violations = [*violations, extra[2]]
        gap_extra, lead_extra = (extra[0], extra[1]) if extra is not None else (0.0, 0.0)
        m, mpc_obs = self._measurements(lead, t_l, verdict, ego, t_e, gap_extra, lead_extra)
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
            stop = bool(faults & (WITHHOLD - {"FaultLead"}))
            drv.begin(self._driver_frames, now, Measured(*m), valid, stop, age)
            asked = drv.observation(mpc_obs)
        proposal, v_advanced = self._proposal(
            mpc_obs if asked is None else asked, withheld or asked is None, faults, tick, start
        )
        result = proposal.result if proposal is not None else None
        if drv is not None:
            plan = cast("MPCResult | None", result)
            result = drv.plan(plan, Measured(*m), age, self._safe.level)
        pending = self._safe.pending
        d = self._safe.decide(Observation(*m, self._lead_accel), result, age=age)
        request = float(d.accel)
        mode = MODES[int(d.mode)]
        if drv is not None:
            sel = drv.select(d, cast("MPCResult | None", result), pending, verdict.beyond)
            request, mode = sel.request, MODES[sel.mode]
        if self._stats.engaged_inside is None:
            self._engage(tick.index, m, age, d)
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
            output, tick, start, self._new_lead, violations,
            Decided(gap=float(d.bounds.gap), age=age, proposal=proposal, held=held),
        )  # fmt: skip
        self._last_normal = None if fallback else sent
        if held:
            self._count("held_periods")
        if drv is not None:
            drv.sent(sent)
            self._send("AccStatus", drv.status())

    def _engage(
        self, period: int, m: tuple[float, float, float, float], age: float, d: hybrid.Decision
    ) -> None:
        """The first decision after start, with no history (the requests in flight unknown:
        the worst, a_m): :func:`safeacc.core.hybrid.engage_check` says whether the first
        measurements are inside the invariant, where the controller may take over and
        keeps it from then on (obligations 5m, 5d); logged and kept in
        ``stats.engaged_inside``.  Outside it the decision brakes as hard as it needs."""
        inside = bool(hybrid.engage_check(self._safe.params, Measured(*m), age))
        with self._lock:
            self._stats.engaged_inside = inside
        log.info(event("engage", period=period, inside=inside, speed=m[1],
                       v_max=float(d.v_max), emergency=bool(d.emergency)))  # fmt: skip

    def _cross_check(
        self, period: int, lead: Frame, t_l: float, speed: float, now: float
    ) -> tuple[float, float, Violation] | None:
        """Step 2a, with ``second_lead``: the newest LeadCamera against the LeadObject used.

        Both measure one gap and one relative speed, each within its declared error, at
        instants ``dt`` apart; they agree when the Distances differ by at most the two gap
        errors plus the most the gap can move in ``dt``, and the RelativeSpeeds by the two
        errors plus the most the relative speed can change (the lead's and the ego's
        rates).  A camera that sees nothing (Valid = 0) says nothing; a radar that sees
        nothing (the virtual object at ``sensor_range``) disagrees with a camera object
        nearer than that.  On disagreement: (the gap margin [m], the lead-speed margin
        [m/s]) that make the decision take the smaller of the two, and the violation
        (``second_disagree``, FaultLead); None when they agree or there is nothing to
        compare (no camera frame within a period of the lead's, counted)."""
        cam = self._camera
        if not self.options.second_lead:
            return None
        if (
            cam is None
            or abs(t_l - cam[1]) > self._period_s + 1e-9
            or now - cam[1] > (self.options.stale_periods * self._period_s + 1e-9)
        ):
            self._count("second_missing_periods")
            return None
        frame, t_c = cam
        cs, ls = frame.signals, lead.signals
        if int(cs["Valid"]) != 1:
            return None
        dt = abs(t_l - t_c)
        e_g2, e_r2 = self.options.second_errors(self.config)
        e_g, e_r = self.config.uncertainty.gap_error, self.options.rel_error(self.config)
        d_c, r_c = float(cs["Distance"]), float(cs["RelativeSpeed"])
        if int(ls["Valid"]) == 1:
            d_r, r_r = float(ls["Distance"]), float(ls["RelativeSpeed"])
        else:
            d_r, r_r = self.options.sensor_range, self.config.mpc.max_speed - speed
        o, v = self.options, self.config.vehicle
        rate = o.lead_max_accel + o.lead_max_brake + v.max_accel + v.max_brake
        move = (max(abs(r_r), abs(r_c)) + e_r + e_r2) * dt + 0.5 * rate * dt * dt
        gap_tol, rel_tol = e_g + e_g2 + move, e_r + e_r2 + rate * dt
        if abs(d_r - d_c) <= gap_tol and abs(r_r - r_c) <= rel_tol:
            return None
        detail = (f"LeadObject {d_r:.2f} m, {r_r:+.2f} m/s vs LeadCamera {d_c:.2f} m, "
                  f"{r_c:+.2f} m/s ({dt * 1000.0:.0f} ms apart): more than +-{gap_tol:.2f} m, "
                  f"+-{rel_tol:.2f} m/s")  # fmt: skip
        found = Violation("second_disagree", detail)
        self._note_violations(period, [found])
        return max(d_r - (d_c - move), 0.0), max(r_r - (r_c - rate * dt), 0.0), found

    def _measurements(
        self,
        lead: Frame,
        t_l: float,
        verdict: LeadVerdict,
        ego: Frame,
        t_e: float,
        gap_extra: float = 0.0,
        lead_extra: float = 0.0,
    ) -> tuple[tuple[float, float, float, float], Observation]:
        """Step 2: the decision's measurements, and the plain ones for the MPC
        (``gap_extra`` [m] and ``lead_extra`` [m/s]: the cross-check's margins)."""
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
        if int(ls["Valid"]) != 1:
            # nothing seen within the range: an object standing just beyond it is possible,
            # so the virtual one earns no credit for a stopping distance (vmax.room, when
            # uncertainty.lead_brake_max is declared; without it the lead speed is unused)
            cap = 0.0
        margins = glue.Margins(
            gap=max(verdict.gap_margin, gap_extra),
            speed=speed_margin,
            accel=accel_margin,
            lead_speed=max(max(lead_speed - cap, 0.0) if cap is not None else 0.0, lead_extra),
        )
        offset = glue.offset_bounds(t_l, t_e, self._glue)
        slack = self._glue.resolution + 2.0 * self._glue.clock_error
        rate = self._ego.accel_rate(min(t_l, t_e) - slack, max(t_l, t_e) + slack)
        m = glue.align(gap, rel, speed, accel, offset, self._glue, margins=margins, accel_rate=rate)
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

    def _input_faults(self, rejected: int, now: float, periods: int) -> set[str]:
        """Stale and rejected-frame bits (the advanced controller's are added later)."""
        limit = self.options.stale_periods * self._period_s
        faults: set[str] = set()
        if self._lead is None or now - self._lead[1] > limit + 1e-9:
            faults.add("FaultLeadStale")
            self._count("lead_stale_periods")
        if self._ego_frame is None or now - self._ego_frame[1] > limit + 1e-9:
            faults.add("FaultEgoStale")
            self._count("ego_stale_periods")
        if rejected > self._rejected_seen:
            faults.add("FaultRejected")
        self._rejected_seen = rejected
        if self.options.advanced == "can":
            if self._advanced_fresh:
                self._advanced_age = 0
            elif self._advanced_age is not None:
                self._advanced_age += periods
            if self._advanced_age is None or self._advanced_age >= self.options.stale_periods:
                faults.add("FaultAdvancedStale")
                self._count("advanced_stale_periods")
        return faults

    def _proposal(
        self,
        obs: Observation,
        withheld: bool,
        faults: set[str],
        tick: Tick,
        start: float,
    ) -> tuple[Proposal | None, float]:
        """Step 3: (the proposal, or None when not asked for; VAdvanced [m/s])."""
        if self.options.advanced == "can":
            latest = self._advanced_frame
            target = float(latest.signals["TargetSpeed"]) if latest is not None else 0.0
            if withheld or "FaultAdvancedStale" in faults:
                return None, target
            return Proposal(self._advanced_plan(obs, target), "ok", 0.0), target
        if withheld or self._advanced is None:
            return None, 0.0
        now = start if tick.wall else tick.time
        proposal = self._advanced.propose(obs, now, self.options.mpc_budget)
        previous, self._advanced_status = self._advanced_status, proposal.status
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
        repeated = proposal.status == previous and proposal.status in ("busy", "starting", "dead")
        if not repeated or log.isEnabledFor(logging.DEBUG):
            log.warning(event("advanced_" + proposal.status, detail=proposal.detail or "-"))
        return proposal, 0.0

    def _advanced_plan(self, obs: Observation, target: float) -> Plan:
        """The AdvancedCommand as a plan for ``decide`` (module docstring, step 3)."""
        gain = self.config.control.tracking_gain
        m = self.config.mpc
        u = float(track(target, obs.ego_speed, 0.0, gain, -m.min_accel, m.max_accel))
        return CommandPlan(ok=True, v_mpc=obs.ego_speed + u / gain, u0=u)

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
        violations: Sequence[Violation] = (),
        decided: Decided | None = None,
    ) -> float:
        """Send SpeedCommand, then MonitorStatus; remember and record the request sent;
        return it [m/s^2].  ``decided``: the decision's details, None in a period without
        one (no inputs yet, an internal error)."""
        command = output.speed_command()
        sent_accel = float(command["AccelRequest"])
        passive = self._passive()
        if passive:  # the actuator's request is the primary's
            self._count("passive_periods")
            primary = self._watch.last_accel if self._watch is not None else None
            sent_accel = sent_accel if primary is None else primary
        self._remember_sent(sent_accel, tick.time, decided is not None)
        self._send("SpeedCommand", command)
        send_time = time.perf_counter() - start
        sent_at = time.time()
        faults = self._late_send(output.faults, tick, send_time)
        self._send("MonitorStatus", dataclasses.replace(output, faults=faults).monitor_status())
        self._log_faults(tick.index, faults)
        d = decided if decided is not None else Decided()
        proposal = d.proposal
        record = PeriodRecord(
            index=tick.index,
            time=tick.time,
            mode=output.mode,
            target_speed=float(command["TargetSpeed"]),
            accel_request=sent_accel,
            v_max=output.v_max,
            v_safe=output.v_safe,
            v_advanced=output.v_advanced,
            gap=d.gap,
            age=d.age,
            faults=faults,
            violations=tuple(violations),
            advanced=proposal.status if proposal is not None else None,
            mpc_time=proposal.solve_time if proposal is not None else None,
            advanced_time=proposal.elapsed if proposal is not None else None,
            held=d.held,
            send_time=send_time,
            latency=sent_at - lead.arrival if lead is not None else None,
            passive=passive,
        )
        self._keep_record(record)
        return sent_accel

    def _remember_sent(self, accel: float, at: float, decided: bool) -> None:
        """The memory of pending requests and the lag model hold what was actually sent
        (``accel`` [m/s^2] at ``at`` [s]): a decision has already pushed its own request,
        which the sent one replaces; a period without one pushes it."""
        if decided:
            self._safe.pending = (accel, *self._safe.pending[1:])
        else:
            self._safe.remember(accel)
        self._ego.requests.add(at, accel)

    def _late_send(self, faults: frozenset[str], tick: Tick, send_time: float) -> frozenset[str]:
        """``faults`` with FaultLatency when the wall clock's SpeedCommand left later than
        ``send_budget`` after the period's start (``send_time`` [s]); counted and logged."""
        if not (tick.wall and send_time > self.options.send_budget):
            return faults
        self._count("send_late")
        log.warning(event("send_late", period=tick.index, send_s=send_time,
                          budget_s=self.options.send_budget))  # fmt: skip
        return faults | {"FaultLatency"}

    def _keep_record(self, record: PeriodRecord) -> None:
        """Keep the period's record and count it (and log it at DEBUG)."""
        with self._lock:
            self._records.append(record)
            self._stats.periods += 1
            if record.mode == "EMERGENCY":
                self._stats.emergency_periods += 1
        if log.isEnabledFor(logging.DEBUG):  # the line costs more than the decision
            log.debug(
                event(
                    "period", k=record.index, mode=record.mode, target=record.target_speed,
                    accel=record.accel_request, v_max=record.v_max, v_safe=record.v_safe,
                    gap=record.gap, age=record.age,
                    faults=",".join(sorted(record.faults)) or "-",
                )
            )  # fmt: skip

    def _send(self, name: str, signals: Mapping[str, float | int | str]) -> None:
        with self._send_lock:
            if self._closed or self._passive():
                return  # stop() has sent the final command, or the primary is in charge
            self._transmit(name, signals)

    def _transmit(self, name: str, signals: Mapping[str, float | int | str]) -> None:
        try:
            msg = self._codec.encode(name, signals)
            self._bus.send(msg)
            if self._record is not None:
                msg.timestamp = time.time()
                self._record.on_message_received(msg)
        except (can.CanError, OSError) as exc:
            self._count("send_errors")
            log.error(event("send_failed", message=name, error=repr(exc)))

    def _log_faults(self, period: int, faults: frozenset[str]) -> None:
        with self._lock:
            for bit in faults - self._faults:
                self._stats.fault_sets[bit] = self._stats.fault_sets.get(bit, 0) + 1
        for bit in sorted(faults - self._faults):
            log.warning(event("fault_set", period=period, fault=bit))
        for bit in sorted(self._faults - faults):
            log.info(event("fault_cleared", period=period, fault=bit))
        self._faults = faults
