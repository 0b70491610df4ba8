"""The advanced controller off the safety loop: :class:`AdvancedWorker`, a process.

The safety loop must never wait for the unverified controller.  A thread is not enough in
CPython: a solver's C code that holds the GIL (OSQP, DAQP, any extension that does not
release it) stops every other thread of the process for as long as it runs, and a hung
thread can neither be interrupted nor killed.  So the advanced controller runs in its own
process, started from a ``forkserver`` (one server per monitor process, preloaded with the
solver's modules, so a worker starts in milliseconds), and talks to the loop over a pipe:

* :meth:`AdvancedWorker.propose` sends one observation (tagged with a sequence number) and
  waits for the answer until a deadline on the wall clock (``monitor.mpc_budget`` after the
  tick), then returns whatever it has: the result, or none with the reason (``failed``,
  ``exception``, ``late``, ``busy``, ``restarting``, ``dead``).  An answer that comes after
  its deadline is read and dropped later; it is never used.
* While the worker is still busy with an earlier observation the loop waits for that
  answer (to drop it) until the deadline and does not queue another before it came
  (``busy``); when it has been busy for ``monitor.advanced_restart`` seconds it is
  terminated and a new one started in the background (``restarting``), so a hung solver
  costs that long without proposals, never a late command.
* :meth:`AdvancedWorker.stop` terminates the process without waiting for it.

**Which clock.**  On the wall clock (deployment) every duration above is measured with
``time.perf_counter``.  In lock-step (tests, replays) the worker runs on *virtual time*:
the loop waits for every answer (a real solve takes milliseconds), and the answer says
how long the solve took on the monitor's clock, its *cost*: 0 for a real solver, the
injected duration for a fault of :mod:`safeacc.monitor.faults` (which then does not
sleep or hold the interpreter lock for real).  Late, busy and restarting are judged on
that cost against the tick instants, and a restart waits for its new worker, so a
lock-step run gives the same statuses whatever the machine's load.

The solver is built in the worker by a *factory*: a picklable callable without arguments
that returns an object with ``solve(Observation) -> MPCResult`` (default
``functools.partial(MPCController, config)``, or the learned policy's for ``advanced =
"learned"``: :func:`default_factory`); a factory of fault injection
(:mod:`safeacc.monitor.faults`) wraps it.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, cast

from safeacc.monitor.logfmt import event

if TYPE_CHECKING:
    from multiprocessing.connection import Connection

    from safeacc.control.interface import Observation
    from safeacc.core.config import Config

log = logging.getLogger("monitor.advanced")

PRELOAD = ["safeacc.monitor.advanced", "safeacc.control.controllers", "safeacc.control.learned"]
"""Modules the forkserver imports once, before it forks any worker (the monitor's own
process never imports the MPC: its first command does not wait for it)."""


# Property stubs like core.uncertainty.HasMeasurements' in shape only: other members.
class Plan(Protocol):
    """What ``decide`` takes from a proposal: ``MPCResult``'s ``ok``, ``v_mpc`` [m/s] and
    ``u0`` [m/s^2] (``safeacc.control.interface.MPCResult`` is one)."""

    @property
    def ok(self) -> bool: ...
    @property
    def v_mpc(self) -> float: ...
    @property
    def u0(self) -> float: ...


def _build_mpc(config: Config) -> Solver:
    from safeacc.control.controllers import MPCController

    return cast(Solver, MPCController(config))


def _build_learned(config: Config) -> Solver:
    from safeacc.control.learned import LearnedAdvanced

    return cast(Solver, LearnedAdvanced(config))


def default_factory(advanced: str, config: Config) -> Factory:
    """The worker's solver for ``[monitor] advanced``: ``MPCController(config)``, or for
    "learned" the learned policy (:class:`safeacc.control.learned.LearnedAdvanced`),
    imported where it is built (in the worker), so the monitor's process does not load
    it (picklable)."""
    if advanced == "learned":
        return functools.partial(_build_learned, config)
    return functools.partial(_build_mpc, config)


START_TIMEOUT = 120.0
"""[s]: how long :meth:`AdvancedWorker.start` waits for the first worker (imports under
software emulation are slow); a timeout only."""


ANSWER_TIMEOUT = 60.0
"""[s] of wall time: virtual time only, how long the loop waits for an answer before it
takes the solve as hung (a timeout only; a real solve takes milliseconds)."""


class Solver(Protocol):
    """What the worker runs: ``MPCController.solve``.

    A solver may also have ``resume(first_call)`` (the call count of the workers before
    this one), ``use_virtual_time()`` (do not sleep, report the duration instead) and
    ``last_cost`` ([s]: the duration of the last solve on the monitor's clock under
    virtual time; 0 when absent): the hooks of :class:`safeacc.monitor.faults.SolverFault`.
    """

    def solve(self, obs: Observation) -> Plan:
        """One proposal for ``obs``; failures are reported in the result."""


Factory = Callable[[], Solver]


@dataclass(frozen=True)
class Proposal:
    """What :meth:`AdvancedWorker.propose` returns."""

    result: Plan | None
    """The solver's result when ``status`` is "ok" (its ``ok`` is then True)."""
    status: str
    """"ok", "failed" (the solver reported a failure), "exception", "late", "busy",
    "restarting" or "dead"."""
    elapsed: float | None
    """[s] wall time from the request to the answer, None when none came in time."""
    detail: str = ""
    solve_time: float | None = None
    """[s] the solve's own wall time in the worker, None when none came in time."""


def _serve(conn: Connection, factory: Factory, first_call: int, virtual: bool) -> None:
    """The worker: build the solver, then answer (seq, observation) until told to stop.

    ``first_call`` is the number of observations earlier workers were sent; a solver with
    a ``resume(first_call)`` method is told it (fault injection counts calls across
    restarts, :class:`safeacc.monitor.faults.SolverFault`).  ``virtual``: the solver is told
    to run on virtual time (module docstring).  Each answer is (seq, result or None,
    error text, solve wall time [s], cost [s])."""
    try:
        _answer(conn, factory, first_call, virtual)
    except (BrokenPipeError, EOFError, OSError):
        return  # the monitor closed its end (stopped, or replaced this worker): nothing to say


def _answer(conn: Connection, factory: Factory, first_call: int, virtual: bool) -> None:
    """The body of :func:`_serve`."""
    try:
        solver = factory()
        resume = getattr(solver, "resume", None)
        if resume is not None:
            resume(first_call)
        if virtual and hasattr(solver, "use_virtual_time"):
            solver.use_virtual_time()
    except Exception as exc:  # reported to the loop, which runs without proposals
        conn.send(("failed-start", repr(exc)))
        return
    conn.send(("ready", None))
    while True:
        message = conn.recv()
        if message is None:
            return
        seq, obs = message
        start = time.perf_counter()
        result: Any = None
        error = ""
        try:
            result = solver.solve(obs)
        except Exception as exc:
            error = repr(exc)
        cost = float(getattr(solver, "last_cost", 0.0)) if virtual else 0.0
        conn.send((seq, result, error, time.perf_counter() - start, cost))


def _context() -> Any:
    """The forkserver context, preloaded with :data:`PRELOAD`.  multiprocessing is imported
    here, by the thread that starts a worker, not with this module: on the wall clock the
    monitor's first command does not wait for it."""
    import multiprocessing

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    return ctx


class _Process:
    """One worker process and its end of the pipe."""

    def __init__(self, factory: Factory, first_call: int, virtual: bool) -> None:
        ctx = _context()
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_serve, args=(child, factory, first_call, virtual), daemon=True
        )
        self.proc.start()
        child.close()
        self.ready = False
        self.failed = ""

    def poll_ready(self, timeout: float) -> bool:
        try:
            if not self.ready and not self.failed and self.conn.poll(timeout):
                kind, detail = self.conn.recv()
                if kind == "ready":
                    self.ready = True
                else:
                    self.failed = f"the solver factory raised {detail}"
        except (EOFError, OSError):
            self.failed = (
                f"the worker process exited during start-up (exit code {self.proc.exitcode}); "
                "a script that starts a Monitor must do so under "
                '`if __name__ == "__main__":` (multiprocessing re-imports the main module)'
            )
        return self.ready

    def kill(self) -> None:
        try:
            self.conn.close()
        finally:
            if self.proc.is_alive():
                self.proc.kill()
            self.proc.join(0.05)


def _discard(worker: _Process | None) -> None:
    """Kill a worker that was started after a stop (in a background thread).  A failure
    then (the interpreter may be exiting) is logged at DEBUG: nobody waits for it, and a
    thread that raised would print a traceback."""
    if worker is None:
        return
    try:
        worker.kill()
    except Exception as exc:  # whatever closing a pipe or a process raises at exit
        log.debug(event("advanced_discard_failed", error=repr(exc)))


@dataclass
class _InFlight:
    """An observation sent to the worker whose answer the loop has not used."""

    seq: int
    sent: float
    """[s] when it was sent, on the worker's clock (``perf_counter`` or virtual)."""
    ready: float = math.inf
    """[s] virtual time only: when its answer is there (sent + its cost)."""


def _outcome(answer: tuple[Any, ...], elapsed: float) -> Proposal:
    """The proposal of a worker's answer that came in time."""
    _, result, error, solve_s, _ = answer
    if error:
        return Proposal(None, "exception", elapsed, error, solve_s)
    if result is None or not result.ok:
        return Proposal(None, "failed", elapsed, str(getattr(result, "status", "no result")),
                        solve_s)  # fmt: skip
    if not (math.isfinite(result.v_mpc) and math.isfinite(result.u0)):
        return Proposal(None, "failed", elapsed, "non-finite proposal", solve_s)
    return Proposal(result, "ok", elapsed, "", solve_s)


class AdvancedWorker:
    """The advanced controller in a worker process (module docstring).

    Args:
        factory: builds the solver in the worker (picklable).
        restart_after: [s] a worker busy this long with one observation is replaced.
        virtual: run on virtual time (lock-step; module docstring), else the wall clock.
    """

    def __init__(self, factory: Factory, restart_after: float, virtual: bool = False) -> None:
        self._factory = factory
        self._restart_after = restart_after
        self.virtual = virtual
        self._lock = threading.Lock()
        self._worker: _Process | None = None
        self._inflight: _InFlight | None = None
        self._seq = 0
        self._restarting = False
        self._starting = False
        self.restarts = 0
        self.start_error = ""
        """Why the last worker could not be started in the background ("" if it could)."""

    def start(
        self,
        wait: bool = True,
        timeout: float = START_TIMEOUT,
        after: threading.Event | None = None,
    ) -> None:
        """Start the first worker; with ``wait`` (always under virtual time) block until
        it is ready, else return at once: the process is started in a background thread
        (starting the forkserver, which imports the MPC, takes seconds), once ``after`` is
        set if given (the monitor sets it when its first command is out, so that command
        does not share the processor with the start), and :meth:`propose` answers
        "starting" until it is ready.

        Raises:
            RuntimeError: waited, and the worker did not get ready within ``timeout`` [s]
                (the reason is in the message).
        """
        if not (wait or self.virtual):
            with self._lock:
                self._starting = True

            def run() -> None:
                if after is not None:
                    after.wait()
                    with self._lock:
                        if not self._starting:
                            return  # stopped meanwhile
                worker = self._spawn(0)
                with self._lock:
                    if self._starting:
                        self._worker, self._starting = worker, False
                        return
                _discard(worker)  # stopped meanwhile

            threading.Thread(target=run, name="safeacc-advanced-start", daemon=True).start()
            return
        self._worker = _Process(self._factory, 0, self.virtual)
        if not self._worker.poll_ready(timeout):
            reason = self._worker.failed or f"not ready within {timeout} s"
            self.stop()
            raise RuntimeError(f"the advanced controller's worker did not start: {reason}")

    def _spawn(self, first_call: int) -> _Process | None:
        """A new worker process, or None when none can be started
        (``multiprocessing`` raised: no memory, no processes left, or the interpreter
        exiting after a stop): then :meth:`propose` answers "dead" with the reason,
        logged unless the worker was stopped meanwhile, and the proved layer drives.  On
        the wall clock it runs in the start and restart threads, where an exception
        would print a traceback and leave the state "starting"."""
        try:
            return _Process(self._factory, first_call, self.virtual)
        except Exception as exc:  # whatever Process.start raises: the monitor runs on
            with self._lock:
                wanted = self._starting or self._restarting
                self.start_error = repr(exc)
            if wanted:
                log.error(event("advanced_start_failed", error=repr(exc)))
            return None

    def stop(self) -> None:
        """Terminate the worker now (never waits for a solve)."""
        with self._lock:
            worker, self._worker = self._worker, None
            self._restarting = self._starting = False
        if worker is not None:
            worker.kill()

    def _restart(self) -> None:
        """Replace a hung or dead worker: in a background thread on the wall clock; at
        once, waiting for the new one, under virtual time."""
        with self._lock:
            old, self._worker = self._worker, None
            self._inflight = None
            self._restarting = True
            self.restarts += 1
            calls = self._seq

        def run() -> None:
            if old is not None:
                old.kill()
            new = self._spawn(calls)
            if new is not None:
                new.poll_ready(START_TIMEOUT)
            with self._lock:
                if self._restarting:
                    self._worker = new
                    self._restarting = False
                    return
            _discard(new)  # stopped meanwhile

        if self.virtual:
            run()
        else:
            threading.Thread(target=run, name="safeacc-advanced-restart", daemon=True).start()

    def propose(self, obs: Observation, now: float, budget: float) -> Proposal:
        """The worker's proposal for ``obs`` if it comes within ``budget`` [s] of ``now``
        (the tick: a ``time.perf_counter`` instant on the wall clock, the tick's instant
        under virtual time); on the wall clock it never blocks beyond ``now + budget``."""
        with self._lock:
            worker = self._worker
            if worker is None:
                status = "starting" if self._starting else "dead"
                if self._restarting:
                    return Proposal(None, "restarting", None)
                return Proposal(None, status, None, self.start_error if status == "dead" else "")
        if not worker.ready and not worker.poll_ready(0.0):
            return Proposal(None, "dead" if worker.failed else "starting", None, worker.failed)
        try:
            if self.virtual:
                return self._propose_virtual(worker, obs, now, budget)
            return self._propose_wall(worker, obs, now + budget)
        except (EOFError, OSError, BrokenPipeError) as exc:  # the worker died
            log.error(event("advanced_died", error=repr(exc)))
            self._restart()
            return Proposal(None, "restarting", None, repr(exc))

    def _hung(self, now: float) -> Proposal | None:
        """ "restarting" (and the restart) when the observation in flight has kept the
        worker busy for ``restart_after``, "busy" while it keeps it busy, else None."""
        flight = self._inflight
        if flight is None:
            return None
        if now - flight.sent > self._restart_after:
            log.error(event("advanced_restart", busy_s=now - flight.sent))
            self._restart()
            return Proposal(None, "restarting", None)
        return Proposal(None, "busy", None)

    def _propose_wall(self, worker: _Process, obs: Observation, deadline: float) -> Proposal:
        self._drain(worker, deadline)
        waiting = self._hung(time.perf_counter())
        if waiting is not None:
            return waiting
        self._seq += 1
        seq, sent = self._seq, time.perf_counter()
        worker.conn.send((seq, obs))
        self._inflight = _InFlight(seq, sent)
        while worker.conn.poll(max(deadline - time.perf_counter(), 0.0)):
            answer = worker.conn.recv()
            if answer[0] == seq:
                self._inflight = None
                return _outcome(answer, time.perf_counter() - sent)
        return Proposal(None, "late", None)

    def _drain(self, worker: _Process, deadline: float) -> None:
        """Read (and drop) the answer to an earlier observation that came after its own
        deadline, waiting for it until ``deadline`` at most."""
        while self._inflight is not None and worker.conn.poll(
            max(deadline - time.perf_counter(), 0.0)
        ):
            if worker.conn.recv()[0] == self._inflight.seq:
                self._inflight = None

    def _propose_virtual(
        self, worker: _Process, obs: Observation, now: float, budget: float
    ) -> Proposal:
        if self._inflight is not None and now >= self._inflight.ready:
            self._inflight = None  # its answer came (and was dropped) before this tick
        waiting = self._hung(now)
        if waiting is not None:
            return waiting
        self._seq += 1
        seq, sent = self._seq, time.perf_counter()
        worker.conn.send((seq, obs))
        answer = None
        while worker.conn.poll(ANSWER_TIMEOUT):
            answer = worker.conn.recv()
            if answer[0] == seq:
                break
        cost = math.inf if answer is None else answer[4]
        if cost > budget:
            self._inflight = _InFlight(seq, now, now + cost)
            return Proposal(None, "late", None)
        return _outcome(answer, time.perf_counter() - sent)  # type: ignore[arg-type]
