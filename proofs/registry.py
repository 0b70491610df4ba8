"""Every obligation, in order, and running them for a configuration."""

from __future__ import annotations

import multiprocessing as mp

from safeacc.core.config import Config
from safeacc.proofs import (
    automaton,
    behaviour,
    closed_loop,
    controller,
    driving,
    functions,
    glue,
    plant,
    rounding,
    safe_mode,
    switch,
    vmax_meaning,
)
from safeacc.proofs.core import Obligation, Result, prove

OBLIGATIONS: tuple[Obligation, ...] = (
    *functions.OBLIGATIONS,
    *automaton.OBLIGATIONS,
    *switch.OBLIGATIONS,
    *plant.OBLIGATIONS,
    *controller.OBLIGATIONS,
    *closed_loop.OBLIGATIONS,
    *safe_mode.OBLIGATIONS,
    *vmax_meaning.OBLIGATIONS,
    *rounding.OBLIGATIONS,
    *glue.OBLIGATIONS,
    *behaviour.OBLIGATIONS,
    *driving.OBLIGATIONS,
)

EXTENDED: tuple[Obligation, ...] = (*OBLIGATIONS, *driving.SLOW_OBLIGATIONS)
"""Every obligation and then the slow ones (``run_all(..., slow=True)``)."""


def run_all(
    config: Config,
    timeout_s: float = 60.0,
    only: str | None = None,
    fail_fast: bool = False,
    jobs: int = 1,
    slow: bool = False,
) -> list[Result]:
    """Prove every obligation (or those whose number starts with ``only``) for ``config``,
    in order, with ``slow`` the slow ones too (:data:`EXTENDED`); with ``fail_fast``, stop
    after the first that does not pass.  ``jobs`` > 1
    proves them in that many processes, each with a fixed share (:func:`_parallel`): the
    same statuses, in the same order, as one process; the values z3 picks for an expected
    counterexample (4c) may differ from one process's, where they depend on the
    obligations proved before.  Either is deterministic."""
    pool = EXTENDED if slow else OBLIGATIONS
    chosen = [i for i, ob in enumerate(pool) if not only or ob.number.startswith(only)]
    if jobs <= 1 or len(chosen) < 2:
        return _prove_share(chosen, config, timeout_s, fail_fast)
    return _parallel(chosen, config, timeout_s, fail_fast, jobs)


def _prove_share(
    indices: list[int], config: Config, timeout_s: float, fail_fast: bool
) -> list[Result]:
    """The obligations at ``indices`` of :data:`EXTENDED`, in order (``fail_fast``: up
    to the first that does not pass)."""
    results: list[Result] = []
    for i in indices:
        results.append(prove(EXTENDED[i], config, timeout_s))
        if fail_fast and not results[-1].passed:
            break
    return results


def _parallel(
    chosen: list[int], config: Config, timeout_s: float, fail_fast: bool, jobs: int
) -> list[Result]:
    # A fixed share of the obligations per worker, each worker a fresh fork of this process
    # (maxtasksperchild=1) proving its share in order: what z3 answers (a counterexample's
    # values too) depends on the share alone, not on the schedule, so every run prints the
    # same.  Forked, the workers start with z3 and the obligations imported.  The shares
    # deal the obligations from the last (the driving ones take longest) round the workers.
    method = "fork" if "fork" in mp.get_all_start_methods() else None
    dealt = chosen[::-1]
    shares = [sorted(dealt[k::jobs]) for k in range(jobs)]
    with mp.get_context(method).Pool(jobs, maxtasksperchild=1) as pool:
        parts = pool.starmap(_prove_share, [(s, config, timeout_s, fail_fast) for s in shares])
    found = {r.number: r for part in parts for r in part}
    results = []
    for i in chosen:  # in order, up to the first failure (every share stops at its own)
        number = EXTENDED[i].number
        if number not in found:
            break
        results.append(found[number])
        if fail_fast and not results[-1].passed:
            break
    return results
