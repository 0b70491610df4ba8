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
  so the ages of the inputs are exactly those of the simulation.  A follower's periods
  (a hot standby beside the primary, :mod:`safeacc.monitor.standby`) are released after
  the leader's monitor has finished the same period, with the number of the leader's
  watched frames the simulator has seen, so the standby judges each period's answer of
  the primary in that same period.

A hot standby on the wall clock follows the primary's phase with :meth:`WallClock.align`:
its next tick is due when the vehicle would stop waiting for the primary's next command.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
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
    watched: int | None = None
    """Lock-step followers only: the leader's frames of the watched messages the
    simulator has seen in all, to wait for (None: none to wait for)."""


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

    def align(self, due: float) -> None:
        """Make the next period due at ``due`` [s, ``time.time()`` base] and the later
        ones a period apart (a hot standby following the primary's commands); lock-step
        ignores it (its periods are released)."""


class WallClock:
    """Fixed rate on ``monotonic``: period k at ``t0 + k period`` [s].

    Args:
        period: [s] the control period.
        monotonic, now: the monotonic clock the periods are timed on and the clock of
            the ticks' ``time`` (the frames' time base); tests pass virtual ones.
    """

    wall = True

    def __init__(
        self,
        period: float,
        monotonic: Callable[[], float] = time.monotonic,
        now: Callable[[], float] = time.time,
    ) -> None:
        if not period > 0.0:
            raise ValueError(f"period must be positive, got {period!r}")
        self.period = period
        self._monotonic = monotonic
        self._now = now
        self._t0 = 0.0
        self._next = 0

    def start(self) -> None:
        self._t0 = self._monotonic()
        self._next = 0

    def wait(self, stop: threading.Event) -> Tick | None:
        due = self._t0 + self._next * self.period
        delay = due - self._monotonic()
        if delay > 0.0 and stop.wait(delay):
            return None
        if stop.is_set():
            return None
        late = int((self._monotonic() - due) // self.period)
        skipped = max(late, 0)
        tick = Tick(self._next + skipped, None, skipped, self._now())
        self._next = tick.index + 1
        return tick

    def wake(self) -> None:
        """Nothing to do: :meth:`wait` sleeps on the stop event itself."""

    def align(self, due: float) -> None:
        """The next period (index as counted) is due at ``due`` [s, the ticks' time
        base], converted to the monotonic clock; the later ones follow a period apart."""
        self._t0 = self._monotonic() + (due - self._now()) - self._next * self.period


class LockstepClock:
    """Periods released one by one by a simulator (see the module docstring)."""

    wall = False

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._pending: deque[tuple[int, float, int | None]] = deque()
        self._held: deque[tuple[int, float]] = deque()  # a follower's, until settle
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
        """Release the next period (the followers' comes with :meth:`settle`);
        ``frames_sent`` = frames sent to the monitor so far, ``at`` [s] the simulated
        instant of the period."""
        self._release(frames_sent, at, None)
        for clock in self._followers:
            clock._held.append((frames_sent, at))

    def _release(self, frames_sent: int, at: float, watched: int | None) -> None:
        with self._cond:
            self._pending.append((frames_sent, at, watched))
            self._cond.notify_all()

    def settle(self, timeout: float, watched: Callable[[], int] | None = None) -> bool:
        """Block until this clock's monitor has run every period released to it and waits
        for the next; then release the followers' periods held by :meth:`tick`, each
        with ``watched()`` (the simulator's count, read after the leader finished, of the
        leader's frames of the watched messages: the follower waits for them) and block
        until they are idle too.  At most ``timeout`` [s] of wall time each; False on a
        timeout.  The simulator calls it before it sends the next period's frames, so no
        monitor sees them in a period before theirs, a standby judges the primary's
        answer to a period in that period, and a monitor whose command was not the
        answer (a muted primary beside a standby that sends) still finishes each period
        before the next starts: what it sends after the period does not depend on how
        busy the machine is."""
        idle = self._idle(timeout)
        if not self._followers:
            return idle
        count = watched() if watched is not None else None
        for clock in self._followers:
            while clock._held:
                clock._release(*clock._held.popleft(), count)
            idle = clock._idle(timeout) and idle
        return idle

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
            frames, at, watched = self._pending.popleft()
            tick = Tick(self._next, frames, 0, at, wall=False, watched=watched)
            self._next += 1
            self._returned += 1
            return tick

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def align(self, due: float) -> None:
        """Nothing to do: the simulator releases the periods."""
