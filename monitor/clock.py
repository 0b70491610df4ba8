"""When the monitor's periods run: a wall-clock fixed rate, or lock-step with a simulator.

* :class:`WallClock` (deployment, and bus-sim in another process): period k is due at
  ``t0 + k Delta`` on the monotonic clock.  A period that starts more than a whole
  period late (the previous one overran) is skipped and counted, so the loop never
  bursts to catch up.  The tick's ``time`` is ``time.time()`` when it runs: the time
  base the senders stamp their frames on (one machine; a vehicle synchronises them).
* :class:`LockstepClock` (tests, benchmark): a simulator in the same process releases
  each period with :meth:`LockstepClock.tick`, after it has sent that period's frames,
  and says how many frames it has sent in all; the monitor then waits until its
  Notifier has handled that many before it runs the period.  So every period sees
  exactly the frames of its own simulated instant, whatever the thread scheduling, and
  the run is deterministic and faster than real time.  The simulator also gives the
  simulated instant; it is the tick's ``time`` and the time base of the frames' stamps,
  so the ages of the inputs are exactly those of the simulation.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class Tick:
    """A period to run."""

    index: int
    """Period number k (0, 1, ...)."""
    frames: int | None
    """Lock-step only: frames the simulator has sent in all, to wait for; else None."""
    skipped: int = 0
    """Wall clock only: whole periods skipped before this one because the loop was late."""
    time: float = 0.0
    """[s]: the instant of the tick on the frames' time base (``time.time()`` on the wall
    clock, the simulated time in lock-step)."""
    wall: bool = True
    """True on the wall clock: the monitor's own timing is measured and checked."""


class PeriodClock(Protocol):
    """The schedule of the monitor's periods."""

    wall: bool
    """True for the wall clock; False for virtual time (lock-step), on which the advanced
    controller's worker runs too (:mod:`safeacc.monitor.advanced`)."""

    def start(self) -> None:
        """Called once by the loop thread before the first :meth:`wait`."""

    def wait(self, stop: threading.Event) -> Tick | None:
        """Block until the next period is due; None once ``stop`` is set."""

    def wake(self) -> None:
        """Make a blocked :meth:`wait` look at ``stop`` again (called by Monitor.stop)."""


class WallClock:
    """Fixed rate on ``time.monotonic``: period k at ``t0 + k period`` [s]."""

    wall = True

    def __init__(self, period: float) -> None:
        if not period > 0.0:
            raise ValueError(f"period must be positive, got {period!r}")
        self.period = period
        self._t0 = 0.0
        self._next = 0

    def start(self) -> None:
        self._t0 = time.monotonic()
        self._next = 0

    def wait(self, stop: threading.Event) -> Tick | None:
        due = self._t0 + self._next * self.period
        delay = due - time.monotonic()
        if delay > 0.0 and stop.wait(delay):
            return None
        if stop.is_set():
            return None
        late = int((time.monotonic() - due) // self.period)
        skipped = max(late, 0)
        tick = Tick(self._next + skipped, None, skipped, time.time())
        self._next = tick.index + 1
        return tick

    def wake(self) -> None:
        """Nothing to do: :meth:`wait` sleeps on the stop event itself."""


class LockstepClock:
    """Periods released one by one by a simulator (see the module docstring)."""

    wall = False

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._pending: deque[tuple[int, float]] = deque()
        self._next = 0
        self._followers: list[LockstepClock] = []
        self._entered = 0  # calls of wait(): one more than the ticks returned when idle
        self._returned = 0

    def follower(self) -> LockstepClock:
        """A clock released with this one, for a second monitor on the same simulated
        bus (a hot standby beside the primary, :mod:`safeacc.monitor.standby`); the
        simulator waits for it with :meth:`settle`."""
        clock = LockstepClock()
        self._followers.append(clock)
        return clock

    def tick(self, frames_sent: int, at: float) -> None:
        """Release the next period (of the followers too); ``frames_sent`` = frames sent
        to the monitor so far, ``at`` [s] the simulated instant of the period."""
        with self._cond:
            self._pending.append((frames_sent, at))
            self._cond.notify_all()
        for clock in self._followers:
            clock.tick(frames_sent, at)

    def settle(self, timeout: float) -> bool:
        """Block until this clock's monitor and every follower's have run all the periods
        released to them and wait for the next (at most ``timeout`` [s] of wall time
        each); False on a timeout.  The simulator calls it before it sends the next
        period's frames, so no monitor sees them in a period before theirs, and a monitor
        whose command was not the answer (a muted primary beside a standby that sends)
        still finishes each period before the next starts: what it sends after the
        period does not depend on how busy the machine is."""
        return all(clock._idle(timeout) for clock in (self, *self._followers))

    def _idle(self, timeout: float) -> bool:
        with self._cond:
            return self._cond.wait_for(
                lambda: not self._pending and self._entered == self._returned + 1, timeout
            )

    def start(self) -> None:
        """Nothing to do: periods start when released."""

    def wait(self, stop: threading.Event) -> Tick | None:
        with self._cond:
            self._entered += 1
            self._cond.notify_all()
            self._cond.wait_for(lambda: stop.is_set() or bool(self._pending))
            if stop.is_set():
                return None
            frames, at = self._pending.popleft()
            tick = Tick(self._next, frames, 0, at, wall=False)
            self._next += 1
            self._returned += 1
            return tick

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()
