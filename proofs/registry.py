"""Every obligation, in order, and running them for a configuration."""

from __future__ import annotations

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
    config: Config, timeout_s: float = 60.0, only: str | None = None, fail_fast: bool = False
) -> list[Result]:
    """Prove every obligation (or those whose number starts with ``only``) for ``config``;
    with ``fail_fast``, stop after the first that does not pass."""
    results: list[Result] = []
    for ob in OBLIGATIONS:
        if only and not ob.number.startswith(only):
            continue
        results.append(prove(ob, config, timeout_s))
        if fail_fast and not results[-1].passed:
            break
    return results
