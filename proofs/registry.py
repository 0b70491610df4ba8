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
    ladder,
    monitor_glue,
    plant,
    rounding,
    safe_mode,
    switch,
    vmax_meaning,
)
from safeacc.proofs.core import Obligation, Result, prove

OBLIGATIONS: tuple[Obligation, ...] = (
    *functions.OBLIGATIONS,
    *ladder.OBLIGATIONS,
    *automaton.OBLIGATIONS,
    *switch.OBLIGATIONS,
    *plant.OBLIGATIONS,
    *controller.OBLIGATIONS,
    *closed_loop.OBLIGATIONS,
    *safe_mode.OBLIGATIONS,
    *vmax_meaning.OBLIGATIONS,
    *rounding.OBLIGATIONS,
    *glue.OBLIGATIONS,
    *monitor_glue.OBLIGATIONS,
    *behaviour.OBLIGATIONS,
    *driving.OBLIGATIONS,
)


def run_all(
    config: Config,
    timeout_s: float = 60.0,
    only: str | None = None,
    fail_fast: bool = False,
    jobs: int = 1,
) -> list[Result]:
    """Prove every obligation (or those whose number starts with ``only``) for ``config``,
    in order; with ``fail_fast``, stop after the first that does not pass.  ``jobs`` > 1
    proves them in that many processes, each obligation in a fresh one (:func:`_parallel`):
    the same statuses, in the same order, as one process; the values z3 picks for an
    expected counterexample (4c) may differ from one process's, where they depend on the
    obligations proved before.  Either is deterministic."""
    chosen = [ob for ob in OBLIGATIONS if not only or ob.number.startswith(only)]
    if jobs <= 1 or len(chosen) < 2:
        results: list[Result] = []
        for ob in chosen:
            results.append(prove(ob, config, timeout_s))
            if fail_fast and not results[-1].passed:
                break
        return results
    return _parallel(chosen, config, timeout_s, fail_fast, jobs)


def _prove_at(index: int, config: Config, timeout_s: float) -> Result:
    return prove(OBLIGATIONS[index], config, timeout_s)


def _parallel(
    chosen: list[Obligation], config: Config, timeout_s: float, fail_fast: bool, jobs: int
) -> list[Result]:
    # One forked worker per obligation (maxtasksperchild=1): each starts from this
    # process's state, with z3 and the obligations imported, so what z3 answers (a
    # counterexample's values too) does not depend on which obligations a worker proved
    # before: the same output for any schedule.  (concurrent.futures cannot recycle
    # forked workers.)  Elsewhere than on POSIX the platform's default start method.
    method = "fork" if "fork" in mp.get_all_start_methods() else None
    index = {id(ob): i for i, ob in enumerate(OBLIGATIONS)}
    with mp.get_context(method).Pool(jobs, maxtasksperchild=1) as pool:
        # The last obligations (the driving ones) take longest: submitted first, they
        # do not end the run alone.
        pending = {
            id(ob): pool.apply_async(_prove_at, (index[id(ob)], config, timeout_s))
            for ob in reversed(chosen)
        }
        results = []
        for ob in chosen:
            results.append(pending[id(ob)].get())
            if fail_fast and not results[-1].passed:
                break
    return results
