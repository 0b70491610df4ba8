"""Hot standby (issue 15): a second monitor that takes over when the first stops sending.

A monitor started with ``[monitor] standby = true`` (``safeacc monitor --standby``) runs
every period as the primary does: the same inputs through the same receiver, the
plausibility observers, the advanced controller's worker and the proved decision, so
its state is warm; but it sends nothing while the primary's stream is alive.  It
watches the primary's SpeedCommand, MonitorStatus and AccStatus on the bus
(:class:`PrimaryWatch`: its own codec's E2E check, CRC and alive counter; a refused
frame changes nothing), and its memory of the requests in flight (the decision's
``pending``, the ego observer's request history) holds the primary's AccelRequest of the
same period, what the actuator got, not its own.

**Its ticks follow the primary's.**  The vehicle keeps a command ``command_timeout``
(the DBC's vehicle contract: one period plus 10 ms by default) and then brakes.  On the
wall clock the standby's next tick is due a period and a phase after the arrival of the
primary's last accepted SpeedCommand (:meth:`safeacc.monitor.clock.WallClock.align`); the
phase (``[monitor] standby_delay``,
:meth:`safeacc.monitor.options.MonitorOptions.standby_phase`) is by default the
vehicle's jitter allowance ``command_timeout - control.period``, at most half a period,
so with the defaults the tick comes when the vehicle would stop waiting for the
primary's next command (10 ms after it is due); in lock-step (one simulator,
both monitors on its virtual time) the standby's period is released after the primary
has finished the same period, with the count of the primary's frames to wait for
(:meth:`safeacc.monitor.clock.LockstepClock.settle`).  So at each tick the standby asks
one question: has a SpeedCommand of the primary come since my last tick?  (Counted,
not judged by its timestamp: a frame stamped before the last tick may reach the
standby's queue after it.)

**Takeover.**  At its first tick without one, once it has seen the primary's stream at
all, the standby takes over: it sends at once, in that tick, SpeedCommand and the
status messages with alive counters that continue the primary's (the vehicle's E2E check
sees one sequence), logs ``takeover`` and keeps its period in
``MonitorStats.takeover_period``; it then sends every period on its own clock.  So the
command the primary missed is replaced within that period: in lock-step no period is
without a command; on the wall clock the vehicle waits a period and the phase plus the
standby's own tick-to-send time (with the defaults its timeout fires for that time).
A primary whose command comes more than the phase late is taken over while it lives.
Nothing is proved about the handover; its accounting is the primary's (the standby's
decision already ran on the actuator's requests).

A standby that has never seen the primary stays silent (so two monitors started at
once never both send while the primary imports; start the primary first; until one of
them sends, the vehicle's own timeout brakes).  **A primary that sends again** (it
stalled, then resumed) gets the bus back: at its tick after :data:`YIELD_AFTER` of its
SpeedCommands in sequence the standby yields (logged ``yielded``,
``MonitorStats.yields``) and watches again, so two senders overlap for one period
instead of for the rest of the drive (the primary does not watch the bus; a restarted
monitor should come up as the standby).  Without SecOC on SpeedCommand a node that forges
the primary's frames keeps the standby silent, or makes it yield.
"""

from __future__ import annotations

import logging

from safeacc.can_bridge import Codec, FrameError
from safeacc.monitor.inputs import Watched
from safeacc.monitor.logfmt import event

log = logging.getLogger("monitor.standby")

WATCHED = ("SpeedCommand", "MonitorStatus", "AccStatus")
"""The primary's messages a standby watches (their alive counters continue after it)."""
YIELD_AFTER = 2
"""A standby that sends yields once it has accepted this many SpeedCommands of the
primary in sequence (its E2E check after the takeover takes a first frame with any
counter, as after a timeout; the second must continue it)."""


class PrimaryWatch:
    """The standby's view of the primary's stream (module docstring)."""

    def __init__(self) -> None:
        self._codec = Codec()
        self.last_arrival: float | None = None
        """[s]: the arrival of the primary's last accepted SpeedCommand (None: none yet)."""
        self.last_accel: float | None = None
        """[m/s^2]: its AccelRequest."""
        self.counters: dict[str, int] = {}
        """The last accepted alive counter of each watched message."""
        self.refused = 0
        """Watched frames refused by the E2E check (counted, never used)."""
        self.active = False
        """True while the standby sends (from a takeover to a yield)."""
        self.takeovers = 0
        self.yields = 0
        """Times the standby gave the bus back to a primary that sends again."""
        self._resumed = 0  # the primary's SpeedCommands accepted since the takeover

    def observe(self, frames: list[Watched], at: float | None) -> int:
        """Take the watched frames of a period; ``at`` [s]: the instant they count at
        (lock-step: the period's, which they answered), None for each frame's own
        arrival.  Returns how many of the primary's SpeedCommands it accepted as the
        primary's stream (not those a sending standby counts towards its yield)."""
        answered = 0
        for w in frames:
            try:
                signals = self._codec.decode(w.msg)
            except FrameError:
                self.refused += 1
                continue
            name = self._codec.database.get_message_by_frame_id(w.msg.arbitration_id).name
            self.counters[name] = int(signals["Counter"])
            if name != "SpeedCommand":
                continue
            if self.active:  # the primary sends again: two in sequence give it the bus back
                self._resumed += 1
                if self._resumed < YIELD_AFTER:
                    continue
                self.active = False
                self.yields += 1
                log.warning(event("yielded", count=self.yields))
            self.last_arrival = w.arrival if at is None else at
            self.last_accel = float(signals["AccelRequest"])
            answered += 1
        return answered

    def take_over(self, codec: Codec, period: int) -> None:
        """Take over: ``codec`` (the standby's sending one) continues the primary's alive
        counters."""
        self.active = True
        self.takeovers += 1
        self._resumed = 0
        self._codec.reset()  # a primary that resumes may have moved its counters on
        for name, counter in self.counters.items():
            codec.continue_after(name, counter)
        log.warning(event("takeover", period=period, last_arrival=self.last_arrival))
