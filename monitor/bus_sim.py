"""bus-sim: a scenario played on the bus, closing the loop through the monitor over CAN.

:class:`BusSim` is a :class:`safeacc.Controller` whose ``step`` puts the observation on
the bus (``LeadObject``, ``EgoState``) and returns the ``SpeedCommand`` the monitor
answers with.  :func:`run_bus_sim` hands it to :func:`safeacc.simulate`, so the plant
(:class:`safeacc.core.model.Plant`), the scenario's lead, the world (true lag, latency), the
collision detection, the :class:`safeacc.Trace` and its metrics are exactly those of
``safeacc simulate``; only the controller is replaced by "the bus and whatever answers
on it".

Sensor frames: ``Distance`` = gap clipped to the DBC range, ``Valid`` = 0 when there is
no object within the sensor range (``monitor.sensor_range``); ``TrackId`` = the
scenario's lead index modulo 8 (it changes at a cut-in or cut-out); ``RelativeSpeed`` =
lead - ego; ``Speed``; ``Accel`` = the plant's measured acceleration (0 standing still);
``SampleTime`` = the sample instant (:func:`can_bridge.stamp`): the simulated time k Delta
in lock-step, ``time.time()`` when the frames are sent in real time.  The codec quantises
the values to 0.01.  :class:`BusErrors` adds sensor error to the *bus signals* (Distance,
RelativeSpeed, Speed, Accel), the way the monitor's declared errors see them;
:func:`bus_world` builds the world and errors at the declared bounds.

Pacing:

* lock-step (a :class:`safeacc.monitor.clock.LockstepClock` shared with a Monitor in the same
  process): after sending period k's frames bus-sim releases the monitor's period k at
  the simulated instant k Delta, waits until every monitor has finished it (up to
  ``answer_timeout`` of wall time: only a hung monitor takes that long; a hot standby's
  period after the primary's, with the count of the primary's frames bus-sim has read)
  and takes the first SpeedCommand and MonitorStatus (the frames on the bus by then, or within
  ``ANSWER_GRACE`` for a kernel's delivery).  Deterministic, faster than real time: the monitor's
  advanced controller runs on the same virtual time (a slow or hung solve costs its
  injected duration in periods, :mod:`safeacc.monitor.advanced`).
* real time (any other case, e.g. monitor and bus-sim in two processes on vcan0): the
  monitor runs on its own fixed-rate clock, so bus-sim locks onto it: it waits for the
  monitor's first SpeedCommand (the monitor sends one every period, FAULT while it has
  no data), then sends its sensor frames ``lead_time`` (0.3 period) before each of the
  monitor's ticks and takes the first SpeedCommand that follows them.  The plant is a
  discrete simulation paced by the wall clock: period k's command, computed from period
  k's frames, drives the plant from t_k to t_k+1, as in ``simulate``.

The vehicle's contract (the DBC's file comment), implemented at the granularity of a
period: a valid SpeedCommand is applied; when none has arrived within
``monitor.command_timeout`` of the last one (real time: by the last arrival plus the
timeout; lock-step: the period's command is missing) the vehicle brakes at
``safe.emergency_brake`` for that period, and until a valid command arrives again.  In
real time a period whose command has not come when bus-sim stops waiting for it (0.9
period after sending its frames), while the last one is younger than the timeout,
keeps the last request (``held_periods``): until 2026-12-25 it braked, which on the
vcan guest's 0.25-s timeout came before the contract's and let one late command set the
monitor's FaultModel (the braking it had not asked for).
Frames from the monitor are decoded with bus-sim's own :class:`can_bridge.Codec`
(refused ones are counted and ignored).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from safeacc.can_bridge import Codec, FrameError, database, signal, stamp
from safeacc.control.interface import Command, Observation
from safeacc.core import model
from safeacc.core.config import Config, validate
from safeacc.core.numeric import clip
from safeacc.monitor.clock import LockstepClock
from safeacc.monitor.faults import Fault, apply_all
from safeacc.monitor.faults import values as values_of
from safeacc.monitor.inputs import exact_filters, input_ids
from safeacc.monitor.logfmt import event
from safeacc.monitor.options import MonitorOptions, half_step, validate_options
from safeacc.monitor.standby import WATCHED
from safeacc.sim.scenarios import Scenario
from safeacc.sim.simulation import Trace, simulate
from safeacc.sim.world import SENSOR_KINDS, World

log = logging.getLogger("monitor.bus_sim")

ANSWER_GRACE = 1.0
"""[s] of wall time, lock-step: how long after every monitor has finished the period
bus-sim still waits for its answer (on the virtual bus it is already there; a kernel
delivers a vcan frame within microseconds)."""
LEAD_TIME = 0.3
"""Real time: bus-sim sends its frames this many periods before the monitor's tick."""
RELOCK_PERIODS = 2
"""Real time: periods in a row with a SpeedCommand already waiting before bus-sim's frames
(the monitor's ticks moved) after which bus-sim locks its phase onto them again."""
BUS_CHANNELS = ("Distance", "RelativeSpeed", "Speed", "Accel")
_LEAD_SIGNALS = ("Valid", "Distance", "RelativeSpeed", "SampleTime")
WORST_SIGN = {"Distance": 1.0, "RelativeSpeed": 1.0, "Speed": -1.0, "Accel": -1.0}
"""The sign of the error that makes the monitor optimistic, per bus signal."""


def _arrived(msg: can.Message) -> float:
    """``time.monotonic`` of ``msg``'s arrival: the bus's receive timestamp (kernel for
    socketcan, send time for virtual) where it has one (at most 1 s back), else now."""
    age = time.time() - msg.timestamp if msg.timestamp > 0.0 else 0.0
    return time.monotonic() - min(max(age, 0.0), 1.0)


def _in_range(value: float, message: str, name: str) -> float:
    """``value`` clipped into the DBC range of the signal."""
    s = signal(message, name)
    return clip(value, float(s.minimum), float(s.maximum))


class BusSimError(RuntimeError):
    """bus-sim cannot run: no monitor answered within the start timeout (real time)."""


# SensorError's shape (safeacc.sim.world) on the bus signals: other channels and checks,
# nothing to share.
@dataclass(frozen=True)
class BusErrors:
    """Sensor error on the bus signals, before the codec's quantisation (SI units).

    ``kind`` as :class:`safeacc.sim.world.SensorError`: "none", "uniform", "bias" (every error
    at its bound on the optimistic side: Distance and RelativeSpeed read high, Speed and
    Accel read low) or "adversarial" (at the bound, the sign switching at random instants,
    seeded).  The lead speed the monitor derives, Speed + RelativeSpeed, is off by the sum
    of the two errors.
    """

    kind: str = "none"
    distance: float = 0.0
    """[m]."""
    relative_speed: float = 0.0
    """[m/s]."""
    speed: float = 0.0
    """[m/s]."""
    accel: float = 0.0
    """[m/s^2]."""
    seed: int = 0
    switch_time: float = 2.0
    """[s]: mean time between sign switches of the adversarial error."""

    def __post_init__(self) -> None:
        if self.kind not in SENSOR_KINDS:
            raise ValueError(f"kind must be one of {', '.join(SENSOR_KINDS)}, got {self.kind!r}")
        for name in ("distance", "relative_speed", "speed", "accel"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        # > 0, as SensorError's: a mean of 0 s would draw every switch at the same instant
        # and the adversarial error's switching loop would never end.
        if not (math.isfinite(self.switch_time) and self.switch_time > 0.0):
            raise ValueError(f"switch_time must be a finite number > 0, got {self.switch_time!r}")


class _BusSensors:
    """The errors of :class:`BusErrors` over one run."""

    def __init__(self, errors: BusErrors) -> None:
        self.errors = errors
        self._rng = np.random.default_rng(errors.seed)
        self._sign = dict(WORST_SIGN)
        self._next = {name: self._draw(0.0) for name in BUS_CHANNELS}

    def _draw(self, t: float) -> float:
        return t + float(self._rng.exponential(self.errors.switch_time))

    def error(self, name: str, t: float) -> float:
        e = self.errors
        bound = {"Distance": e.distance, "RelativeSpeed": e.relative_speed,
                 "Speed": e.speed, "Accel": e.accel}[name]  # fmt: skip
        if e.kind == "none" or bound == 0.0:
            return 0.0
        if e.kind == "uniform":
            return float(self._rng.uniform(-bound, bound))
        if e.kind == "bias":
            return WORST_SIGN[name] * bound
        while t >= self._next[name]:
            self._sign[name] = -self._sign[name]
            self._next[name] = self._draw(self._next[name])
        return self._sign[name] * bound


def bus_world(
    config: Config,
    options: MonitorOptions | None = None,
    kind: str = "bias",
    lag: str = "max",
    seed: int = 0,
) -> tuple[World, BusErrors]:
    """The world at the declared bounds, for the bus: (world, bus errors).

    The world has the true lag at ``lag`` ("max" or "min") of the declared range and the
    full latency; the sensors are exact in the world and err on the bus instead, each
    signal by its declared bound less the half DBC step its quantisation adds (so the
    value the monitor receives is within the declared error): Distance by gap_error,
    Speed by ego_speed_error, Accel by ego_accel_error, RelativeSpeed by the monitor's
    relative_speed_error (so the lead speed by at most lead_speed_error).  Errors at
    their bounds in every channel at once are more than
    :meth:`safeacc.sim.world.World.inside` can say for the lead and ego speed together: there
    they are independent, and their sum, the RelativeSpeed error, would exceed
    relative_speed_error.
    """
    opts = validate_options(options or MonitorOptions(), config)
    u = config.uncertainty
    inside = World.inside(config, sensor="none", lag=lag, seed=seed)

    def less_step(bound: float, message: str, name: str) -> float:
        return max(bound - half_step(message, name), 0.0)

    errors = BusErrors(
        kind=kind,
        distance=less_step(u.gap_error, "LeadObject", "Distance"),
        relative_speed=less_step(opts.rel_error(config), "LeadObject", "RelativeSpeed"),
        speed=less_step(u.ego_speed_error, "EgoState", "Speed"),
        accel=less_step(u.ego_accel_error, "EgoState", "Accel"),
        seed=seed,
    )
    return inside, errors


@dataclass(frozen=True)
class BusPeriod:
    """What bus-sim saw on the bus in one period."""

    index: int
    frames_sent: int
    """Frames sent this period (after fault injection)."""
    command: dict[str, float | int | str] | None
    """The decoded SpeedCommand used, or None (missing)."""
    status: dict[str, float | int | str] | None
    """The decoded MonitorStatus that followed it, or None."""
    round_trip: float | None
    """[s] from sending the period's LeadObject to receiving the SpeedCommand."""
    fallback: bool = False
    """True when the vehicle braked at its own fallback this period (no command)."""


# Counters like DriverStats, MonitorStats and sim.batch.qp.QPStats, alike in shape only:
# each counts its own events, nothing to share.
@dataclass
class BusSimStats:
    """Counters of one run."""

    periods: int = 0
    frames_sent: int = 0
    missing_commands: int = 0
    fallback_periods: int = 0
    """Periods braking at the vehicle's own fallback (no valid command in time)."""
    held_periods: int = 0
    """Real time: periods without a new command, the last one younger than
    ``command_timeout``: the vehicle kept its request (the contract)."""
    late_frames: int = 0
    """SpeedCommands that arrived after their period's deadline (real time)."""
    relocks: int = 0
    """Real time: times the phase was locked again onto a monitor whose ticks moved (a
    restarted monitor, a standby that took over)."""
    rejected: dict[str, int] = field(default_factory=dict)
    """Frames from the bus that bus-sim's codec refused, by reason."""


@functools.cache
def monitor_messages() -> tuple[str, ...]:
    """The messages the monitor sends (the DBC's sender MONITOR), whose alive counters
    bus-sim supervises (read once: every timeout resets them)."""
    return tuple(m.name for m in database().messages if "MONITOR" in m.senders)


def dbc_filters() -> list[dict[str, int | bool]]:
    """python-can ``can_filters`` that pass the DBC's messages (standard ids) only: what
    bus-sim, as the vehicle's side, reads and records (on SocketCAN the kernel drops every
    other id, so a flood of foreign ids costs its process nothing)."""
    return exact_filters(m.frame_id for m in database().messages if not m.is_extended_frame)


def keeps_last(deadline: float, last_arrival: float, timeout: float, braking: bool) -> bool:
    """The vehicle's contract in real time for a period without a new command: True when
    bus-sim stopped waiting (``deadline`` [s]) before ``timeout`` [s] had run out since
    the ``last_arrival`` [s] of a command (the vehicle keeps applying it), False when it
    had (it brakes) or when it is already ``braking`` at its fallback."""
    return not braking and deadline < last_arrival + timeout


class BusSim:
    """The bus as a :class:`safeacc.Controller` (see the module docstring).

    Args:
        bus: an open python-can bus (not shut down here).
        config: the configuration (period, emergency braking of the fallback).
        options: the monitor options that describe the vehicle and sensors
            (``sensor_range``, ``command_timeout``); default values.
        clock: the monitor's :class:`LockstepClock` for lock-step, None for real time.
        faults: :class:`safeacc.monitor.faults.Fault` to apply to the frames before sending.
        errors: :class:`BusErrors` of the sensor signals (default none).
        answer_timeout: lock-step: longest wait [s] of wall time for the monitors to
            finish a period (only a hung monitor reaches it: a period waits up to
            ``safeacc.monitor.advanced.ANSWER_TIMEOUT`` for its worker).
        start_timeout: real time: longest wait [s] for the monitor's first command.
        record: a python-can ``Listener`` (e.g. ``can.Logger(path)``) handed every frame
            sent and received, stamped on the run's time base (lock-step: the simulated
            instant, so :mod:`safeacc.monitor.shadow` replays the log on its own clock).
        lead_index: which car is the lead at a simulated instant [s]
            (:meth:`safeacc.sim.scenarios.Scenario.lead_index`; None: always one): its
            value modulo 8 is the LeadObject's ``TrackId``, as a radar's object id.

    ``step`` raises :class:`BusSimError` (real time, no monitor) and python-can's
    ``CanError`` when a frame cannot be sent.
    """

    def __init__(
        self,
        bus: can.BusABC,
        config: Config | None = None,
        options: MonitorOptions | None = None,
        *,
        clock: LockstepClock | None = None,
        faults: Sequence[Fault] = (),
        errors: BusErrors | None = None,
        answer_timeout: float = 120.0,
        start_timeout: float = 30.0,
        record: can.Listener | None = None,
        lead_index: Callable[[float], int] | None = None,
    ) -> None:
        self.config = validate(config or Config())
        self._lead_index = lead_index
        self.options = validate_options(options or MonitorOptions(), self.config)
        self._bus = bus
        self._clock = clock
        self._faults = list(faults)
        self._errors = errors or BusErrors()
        self._answer_timeout = answer_timeout
        self._start_timeout = start_timeout
        self._timeout = self.options.timeout(self.config)
        self._codec = Codec()
        self._record = record
        self._auth = self.options.authenticator()
        self._wanted = set(input_ids())
        self._watched_ids = {self._codec.database.get_message_by_name(n).frame_id
                             for n in WATCHED}  # fmt: skip
        self._watched_seen = 0  # lock-step: the leader's watched frames (_count_watched)
        self._early: deque[tuple[can.Message, float]] = deque()  # read, not yet taken
        self.records: list[BusPeriod] = []
        self.stats = BusSimStats()
        self._rejected: Counter[str] = Counter()
        self._sensors = _BusSensors(self._errors)
        self._k = 0
        self._sent = 0
        self._t0 = 0.0
        self._late_run = 0  # periods in a row with a command waiting (_follow_phase)
        self._late_arrival = 0.0
        self._last_accel = 0.0
        self._last_arrival = -math.inf
        self._fallback = False
        self._last_command: Command | None = None  # the last applied (a hold keeps it)

    def reset(self) -> None:
        """Start a new run (called by :func:`safeacc.simulate`)."""
        self.records, self.stats, self._rejected = [], BusSimStats(), Counter()
        self._k, self._last_accel, self._fallback = 0, 0.0, False
        self._last_arrival, self._last_command = -math.inf, None
        self._late_run = 0
        self._sensors = _BusSensors(self._errors)
        for fault in self._faults:
            fault.reset()

    # ------------------------------------------------------------------ receiving

    def _recv(
        self, deadline: float, now: float | None = None
    ) -> tuple[str, dict[str, float | int | str], float] | None:
        """(message name, signals, ``time.monotonic`` of its arrival) of the next decodable
        frame before ``deadline`` (monotonic), or None.  The arrival is the bus's receive
        timestamp (kernel for socketcan, send time for virtual) where it has one."""
        while True:
            if self._early:
                msg, arrived = self._early.popleft()
            else:
                received = self._bus.recv(timeout=max(deadline - time.monotonic(), 0.0))
                if received is None:
                    return None
                msg, arrived = received, _arrived(received)
            if now is not None:  # the monitor's answer: lock-step, just after the instant
                self._log(msg, now + 1e-4 if self._clock is not None else msg.timestamp)
            # A stamped frame (another node's DriverInput) is checked against the epoch of
            # the run's instant: lock-step, the period's; real time, the wall clock's.
            at = now if self._clock is not None else time.time()
            try:
                signals = self._codec.decode(msg, now=at)
            except FrameError as exc:
                self._rejected[exc.reason.value] += 1
                log.debug(event("frame_refused", id=hex(msg.arbitration_id),
                                reason=exc.reason.value, detail=str(exc)))  # fmt: skip
                continue
            name = self._codec.database.get_message_by_frame_id(msg.arbitration_id).name
            return name, signals, arrived

    def _count_watched(self) -> int:
        """Lock-step, once the leading monitor has finished the period: read what is on
        the bus now (its answer, kept for :meth:`_recv`) and return how many frames of
        the messages a standby watches were read here in all: the follower's store waits
        for that many (:meth:`safeacc.monitor.clock.LockstepClock.settle`).  On the
        virtual bus a send is in every other bus's queue when it returns, so the count is
        exact; on a kernel bus a frame still in delivery is not counted, and on a bus that
        python-can filters in software ``recv(timeout=0)`` stops at a filtered frame (the
        lock-step buses have no filters)."""
        while (msg := self._bus.recv(timeout=0.0)) is not None:
            self._early.append((msg, _arrived(msg)))
            if msg.arbitration_id in self._watched_ids and not msg.is_extended_id:
                self._watched_seen += 1
        return self._watched_seen

    def _start_links(self) -> None:
        """Real time, before the lock: decode and drop what the socket holds from before the
        drive, then forget the monitor's alive counters, so that its next frames are taken
        with any counter (E2E at start-up).  The monitor sends from its own start, and
        bus-sim's start in a slow guest takes seconds, in which a full socket buffer drops
        frames: a backlog across such a drop left the references before the gap, and every
        later frame of each message read COUNTER_SKIPPED until the 4-bit counter came
        round (1.3 s; until 2026-12-25, 14-37 frames a run in the guest)."""
        self._drain()
        for name in monitor_messages():
            self._codec.reset(name)

    def _lock_phase(self) -> None:
        """Real time: put the first sensor send ``LEAD_TIME`` periods before a monitor tick."""
        self._start_links()
        deadline = time.monotonic() + self._start_timeout
        period = self.config.control.period
        while (frame := self._recv(deadline)) is not None:
            if frame[0] == "SpeedCommand":
                self._t0 = frame[2] + (1.0 - LEAD_TIME) * period
                log.info(event("phase_locked", lead_s=LEAD_TIME * period))
                return
        raise BusSimError(
            f"no SpeedCommand from a monitor on {self._bus.channel_info} within "
            f"{self._start_timeout} s: start `safeacc monitor` on the same bus first"
        )

    def _drain(self, now: float | None = None) -> int:
        """Decode (for the counters) and drop the frames already received; count commands
        (the arrival of the last one in ``_late_arrival``); ``now`` [s]: lock-step, the
        instant they are recorded at (the period they answered)."""
        late = 0
        while (frame := self._recv(time.monotonic(), now)) is not None:
            if frame[0] == "SpeedCommand":
                late += 1
                self._late_arrival = frame[2]
        return late

    def _follow_phase(self, k: int, late: int) -> None:
        """Real time: after :data:`RELOCK_PERIODS` periods in a row that found a command
        waiting, put period k + 1's frames ``LEAD_TIME`` periods before the next tick of
        the monitor that now sends (its ticks follow its last command's arrival)."""
        self._late_run = self._late_run + 1 if late else 0
        if self._late_run < RELOCK_PERIODS:
            return
        period = self.config.control.period
        self._t0 = self._late_arrival + (1.0 - LEAD_TIME) * period - (k + 1) * period
        self._late_run = 0
        self.stats.relocks += 1
        log.info(event("phase_relocked", period=k))

    def _log(self, msg: can.Message, at: float) -> None:
        """Hand ``msg`` to the recorder, stamped ``at`` [s] on the run's time base."""
        if self._record is not None:
            copy = can.Message(
                timestamp=at, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                dlc=msg.dlc, data=bytes(msg.data), channel=msg.channel,
            )  # fmt: skip
            self._record.on_message_received(copy)

    def _answer(
        self, deadline: float, now: float
    ) -> tuple[dict[str, float | int | str] | None, dict[str, float | int | str] | None, float]:
        """(SpeedCommand, the MonitorStatus after it, arrival of the command) by deadline;
        ``now`` [s]: the period's instant on the run's time base (for the recorder)."""
        command, arrived = None, math.nan
        while (frame := self._recv(deadline, now)) is not None:
            name, signals, at = frame
            if name == "SpeedCommand" and command is None:
                command, arrived = signals, at
                deadline = max(deadline, at + 0.5 * self.config.control.period)
            elif name == "MonitorStatus" and command is not None:
                return command, signals, arrived
        return command, None, arrived

    # ------------------------------------------------------------------ one period

    def _sensor_frames(self, obs: Observation, t: float, track: int) -> list[can.Message]:
        e = self._sensors
        gap = obs.gap + e.error("Distance", t)
        valid = 0.0 <= obs.gap <= self.options.sensor_range
        sample = stamp(t)
        lead = self._codec.encode(
            "LeadObject",
            {
                "Valid": int(valid),
                "TrackId": track % 8,
                "Distance": _in_range(gap if valid else 0.0, "LeadObject", "Distance"),
                "RelativeSpeed": _in_range(
                    obs.lead_speed - obs.ego_speed + e.error("RelativeSpeed", t) if valid else 0.0,
                    "LeadObject",
                    "RelativeSpeed",
                ),
                "SampleTime": sample,
            },
            sampled=t,
        )
        frames = [lead]
        if self.options.second_lead:  # the same lead, seen by the second source
            signals = {k: v for k, v in values_of(lead).items() if k in _LEAD_SIGNALS}
            frames.append(self._codec.encode("LeadCamera", signals, sampled=t))
        speed = obs.ego_speed + e.error("Speed", t)
        accel = obs.ego_accel + e.error("Accel", t)
        ego = self._codec.encode(
            "EgoState",
            {
                "Speed": _in_range(speed, "EgoState", "Speed"),
                "Accel": _in_range(accel, "EgoState", "Accel"),
                "SampleTime": sample,
            },
            sampled=t,
        )
        if self._auth is None:
            return [*frames, ego]
        return [lead, self._auth.frame("LeadObject", lead, t), *frames[1:],
                ego, self._auth.frame("EgoState", ego, t)]  # fmt: skip

    def step(self, obs: Observation) -> Command:
        """Send the period's sensor frames and return the monitor's answer as a Command."""
        k, period = self._k, self.config.control.period
        self._k += 1
        if self._clock is None:
            if k == 0:
                self._lock_phase()
            due = self._t0 + k * period
            delay = due - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)
            late = self._drain()
            self.stats.late_frames += late
            self._follow_phase(k, late)
            at = time.time()
            deadline = due + 0.9 * period
            if not self._fallback and math.isfinite(self._last_arrival):
                deadline = min(deadline, self._last_arrival + self._timeout)
        else:
            at = k * period
            # Every monitor finished the last period (settle below), so a command on the
            # bus now answered it (a hot standby's beside the primary's): late, not this
            # period's answer.  Until 2026-12-25 this was judged by comparing its arrival
            # stamp with this period's send; the stamp, converted from the bus's wall-clock
            # timestamp, read across a thread switch, made a prompt answer look earlier
            # than the send on a loaded machine: a missing command (test-slow, 1 in 3390).
            self.stats.late_frames += self._drain(max(at - period, 0.0))
        track = self._lead_index(k * period) if self._lead_index is not None else 0
        frames = apply_all(self._faults, k, self._sensor_frames(obs, at, track), at)
        sent_at = time.monotonic()
        for frame in frames:
            self._bus.send(frame)
            self._log(frame, at)
        # the monitor's bus passes its input ids only (monitor.inputs.can_filters)
        self._sent += sum(f.arbitration_id in self._wanted and not f.is_extended_id
                          for f in frames)  # fmt: skip
        if self._clock is not None:
            self._clock.tick(self._sent, at)
            # Lock-step: once the clock settles every monitor has finished the period, so
            # what it sent is on the bus; the simulated time does not move meanwhile, so
            # however long a loaded machine takes for the period, no command is missing
            # for it (a wall-clock deadline here made one missing at 5 s).
            if not self._clock.settle(self._answer_timeout, self._count_watched):
                log.warning(event("monitor_late", period=k))  # a monitor still in its period
            deadline = time.monotonic() + ANSWER_GRACE
        command, status, arrived = self._answer(deadline, at)
        held = (
            command is None
            and self._clock is None
            and keeps_last(deadline, self._last_arrival, self._timeout, self._fallback)
        )
        if command is not None:
            self._last_arrival = arrived
        self.records.append(
            BusPeriod(
                index=k,
                frames_sent=len(frames),
                command=command,
                status=status,
                round_trip=arrived - sent_at if command is not None else None,
                fallback=command is None and not held,
            )
        )
        self.stats.periods += 1
        self.stats.frames_sent += len(frames)
        self.stats.rejected = dict(self._rejected)
        if held:
            assert self._last_command is not None  # a command arrived (_last_arrival)
            self.stats.missing_commands += 1
            self.stats.held_periods += 1
            log.warning(event("command_missing", period=k, action="hold"))
            return self._last_command
        return self._command(command, status)

    def _command(
        self,
        command: dict[str, float | int | str] | None,
        status: dict[str, float | int | str] | None,
    ) -> Command:
        if command is None:
            # E2E after a timeout: the monitor's next valid frames are taken with any
            # counter (a monitor that restarted starts its counters again)
            for name in monitor_messages():
                self._codec.reset(name)
            self.stats.missing_commands += 1
            self.stats.fallback_periods += 1
            self._fallback = True
            self._last_accel = -self.config.safe.emergency_brake
            log.warning(event("command_missing", period=self._k - 1, action="brake"))
            return Command(math.nan, self._last_accel, "fallback", math.nan)
        self._fallback = False
        self._last_accel = float(command["AccelRequest"])
        mode = str(command["Mode"])
        faults = {k: int(v) for k, v in (status or {}).items() if k.startswith("Fault")}
        self._last_command = Command(
            target_speed=float(command["TargetSpeed"]),
            accel_request=self._last_accel,
            mode=mode.lower(),
            v_max=float(status["VMax"]) if status else math.nan,
            v_safe=float(status["VSafe"]) if status else math.nan,
            v_mpc=float(status["VAdvanced"]) if status else math.nan,
            emergency=mode == "EMERGENCY",
            solver_ok=not faults.get("FaultMpc", 0),
            diagnostics={"faults": faults},
        )
        return self._last_command


def run_bus_sim(
    bus: can.BusABC,
    scenario: Scenario,
    config: Config | None = None,
    options: MonitorOptions | None = None,
    *,
    clock: LockstepClock | None = None,
    faults: Sequence[Fault] = (),
    world: World | None = None,
    errors: BusErrors | None = None,
    record: can.Listener | None = None,
    **kwargs: Any,
) -> Trace:
    """Play ``scenario`` on ``bus`` against whatever monitor answers; return the Trace.

    ``clock``: the Monitor's :class:`LockstepClock` for lock-step, None for real time.
    ``world``: what differs from the model (:class:`safeacc.sim.world.World`: the plant's true
    lag, the latency of the commands, sensor error on the observation); ``errors``:
    sensor error on the bus signals (:class:`BusErrors`; :func:`bus_world` gives both at
    the declared bounds).  ``record``: a recorder of every frame (:class:`BusSim`).
    ``kwargs`` go to :class:`BusSim` (``answer_timeout``, ``start_timeout``).  The trace's
    ``extra`` holds ``"bus"``: the :class:`BusSim` (its ``records`` and ``stats``).
    Raises :class:`BusSimError` (real time, no monitor) and ``can.CanError`` (a frame
    cannot be sent).
    """
    sim = BusSim(
        bus, config, options, clock=clock, faults=faults, errors=errors, record=record,
        lead_index=scenario.lead_index, **kwargs,
    )  # fmt: skip
    if clock is None:  # real time: nothing may load mid-run
        model.preload()
    trace = simulate(sim, scenario, sim.config, world)
    extra = {**trace.extra, "bus": sim}
    return dataclasses.replace(trace, controller="bus-sim", extra=extra)
