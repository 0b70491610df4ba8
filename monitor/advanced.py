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

The solver is built in the worker by a *factory*: a picklable callable without arguments
that returns an object with ``solve(Observation) -> MPCResult`` (default
``functools.partial(MPCController, config)``, or the learned policy's for ``advanced =
"learned"``: :func:`default_factory`); a factory of fault injection
(:mod:`safeacc.monitor.faults`) wraps it.
"""

from __future__ import annotations

import functools
import logging
import multiprocessing
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Protocol

from safeacc.control.interface import Observation
from safeacc.control.mpc import MPCResult
from safeacc.core.config import Config
from safeacc.monitor.logfmt import event

log = logging.getLogger("monitor.advanced")

PRELOAD = ["safeacc.monitor.advanced", "safeacc.control.controllers", "safeacc.control.learned"]
"""Modules the forkserver imports once, before it forks any worker."""
START_TIMEOUT = 120.0
"""[s]: how long :meth:`AdvancedWorker.start` waits for the first worker (imports under
software emulation are slow); a timeout only."""


class Solver(Protocol):
    """What the worker runs: ``MPCController.solve``."""

    def solve(self, obs: Observation) -> MPCResult:
        """One proposal for ``obs``; failures are reported in the result."""


Factory = Callable[[], Solver]


def default_factory(advanced: str, config: Config) -> Factory:
    """The worker's solver for ``[monitor] advanced``: the MPC, or for "learned" the
    learned policy (:class:`safeacc.control.learned.LearnedAdvanced`)."""
    if advanced == "learned":
        from safeacc.control.learned import LearnedAdvanced

        return functools.partial(LearnedAdvanced, config)
    from safeacc.control.controllers import MPCController

    return functools.partial(MPCController, config)


@dataclass(frozen=True)
class Proposal:
    """What :meth:`AdvancedWorker.propose` returns."""

    result: MPCResult | None
    """The solver's result when ``status`` is "ok" (its ``ok`` is then True)."""
    status: str
    """"ok", "failed" (the solver reported a failure), "exception", "late", "busy",
    "restarting" or "dead"."""
    elapsed: float | None
    """[s] wall time from the request to the answer, None when none came in time."""
    detail: str = ""
    solve_time: float | None = None
    """[s] the solve's own wall time in the worker, None when none came in time."""


def _serve(conn: Connection, factory: Factory, first_call: int) -> None:
    """The worker: build the solver, then answer (seq, observation) until told to stop.

    ``first_call`` is the number of observations earlier workers were sent; a solver with
    a ``resume(first_call)`` method is told it (fault injection counts calls across
    restarts, :class:`safeacc.monitor.faults.SolverFault`)."""
    try:
        solver = factory()
        resume = getattr(solver, "resume", None)
        if resume is not None:
            resume(first_call)
    except Exception as exc:  # reported to the loop, which runs without proposals
        conn.send(("failed-start", repr(exc)))
        return
    conn.send(("ready", None))
    while True:
        try:
            message = conn.recv()
        except EOFError:
            return
        if message is None:
            return
        seq, obs = message
        start = time.perf_counter()
        try:
            result: Any = solver.solve(obs)
        except Exception as exc:
            conn.send((seq, None, repr(exc), time.perf_counter() - start))
            continue
        conn.send((seq, result, "", time.perf_counter() - start))


class _Process:
    """One worker process and its end of the pipe."""

    def __init__(self, ctx: Any, factory: Factory, first_call: int = 0) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child, factory, first_call), daemon=True)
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
                "`if __name__ == \"__main__\":` (multiprocessing re-imports the main module)"
            )
        return self.ready

    def kill(self) -> None:
        try:
            self.conn.close()
        finally:
            if self.proc.is_alive():
                self.proc.kill()
            self.proc.join(0.05)


class AdvancedWorker:
    """The advanced controller in a worker process (module docstring).

    Args:
        factory: builds the solver in the worker (picklable).
        restart_after: [s] a worker busy this long with one observation is replaced.
    """

    def __init__(self, factory: Factory, restart_after: float) -> None:
        self._factory = factory
        self._restart_after = restart_after
        self._ctx = multiprocessing.get_context("forkserver")
        self._ctx.set_forkserver_preload(PRELOAD)
        self._lock = threading.Lock()
        self._worker: _Process | None = None
        self._pending: tuple[int, float] | None = None  # (seq, sent at) awaiting an answer
        self._seq = 0
        self._restarting = False
        self.restarts = 0

    def start(self, timeout: float = START_TIMEOUT) -> None:
        """Start the first worker and wait until it is ready.

        Raises:
            RuntimeError: the worker did not get ready within ``timeout`` [s] (the reason
                is in the message).
        """
        self._worker = _Process(self._ctx, self._factory)
        if not self._worker.poll_ready(timeout):
            reason = self._worker.failed or f"not ready within {timeout} s"
            self.stop()
            raise RuntimeError(f"the advanced controller's worker did not start: {reason}")

    def stop(self) -> None:
        """Terminate the worker now (never waits for a solve)."""
        with self._lock:
            worker, self._worker = self._worker, None
        if worker is not None:
            worker.kill()

    def _restart(self) -> None:
        """Replace a hung worker, in a background thread."""
        with self._lock:
            old, self._worker = self._worker, None
            self._pending = None
            self._restarting = True
            self.restarts += 1
            calls = self._seq

        def run() -> None:
            if old is not None:
                old.kill()
            new = _Process(self._ctx, self._factory, calls)
            new.poll_ready(START_TIMEOUT)
            with self._lock:
                if self._restarting:
                    self._worker = new
                    self._restarting = False
                    return
            new.kill()  # stopped meanwhile

        threading.Thread(target=run, name="safeacc-advanced-restart", daemon=True).start()

    def _drain(self, worker: _Process, deadline: float) -> None:
        """Read (and drop) the answer to an earlier observation that came after its own
        deadline, waiting for it until ``deadline`` at most."""
        while self._pending is not None and worker.conn.poll(
            max(deadline - time.perf_counter(), 0.0)
        ):
            seq = worker.conn.recv()[0]
            if seq == self._pending[0]:
                self._pending = None

    def propose(self, obs: Observation, deadline: float) -> Proposal:
        """The worker's proposal for ``obs`` if it comes before ``deadline``
        (``time.perf_counter`` instant); never blocks beyond it."""
        with self._lock:
            worker = self._worker
            if worker is None:
                return Proposal(None, "restarting" if self._restarting else "dead", None)
        if not worker.ready and not worker.poll_ready(0.0):
            return Proposal(None, "dead", None, worker.failed)
        try:
            self._drain(worker, deadline)
            if self._pending is not None:
                if time.perf_counter() - self._pending[1] > self._restart_after:
                    log.error(event("advanced_restart", busy_s=time.perf_counter() -
                                    self._pending[1]))  # fmt: skip
                    self._restart()
                    return Proposal(None, "restarting", None)
                return Proposal(None, "busy", None)
            self._seq += 1
            seq, sent = self._seq, time.perf_counter()
            worker.conn.send((seq, obs))
            self._pending = (seq, sent)
            while worker.conn.poll(max(deadline - time.perf_counter(), 0.0)):
                answer_seq, result, error, solve_s = worker.conn.recv()
                if answer_seq != seq:
                    continue
                self._pending = None
                elapsed = time.perf_counter() - sent
                if error:
                    return Proposal(None, "exception", elapsed, error, solve_s)
                if result is None or not result.ok:
                    status = getattr(result, "status", "no result")
                    return Proposal(None, "failed", elapsed, str(status), solve_s)
                return Proposal(result, "ok", elapsed, "", solve_s)
            return Proposal(None, "late", None)
        except (EOFError, OSError, BrokenPipeError) as exc:  # the worker died
            log.error(event("advanced_died", error=repr(exc)))
            self._restart()
            return Proposal(None, "restarting", None, repr(exc))
