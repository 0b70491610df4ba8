"""Agreement of a batched run with the one-by-one simulator, scenario by scenario.

Used by the differential tests (``tests/sim/batch/test_batch.py``) and by the benchmark
(``benchmarks/batch.py``), so both apply the same criteria (:attr:`Agreement.ok`):

* the same collision outcome;
* min gaps within :data:`GAP_TOL` (1 cm);
* every acceleration request within :data:`REQUEST_TOL` (1e-3 m/s^2), outside *tie*
  periods, in every period before the two runs' states *separate*;
* once the states have separated, the first two against the one-by-one simulator's own
  spread: the run itself, its runs from initial gaps changed by :data:`PERTURBATIONS`
  (1 µm, 1 nm, either sign; :func:`perturbed_runs`) and, for the Hybrid, its run with
  the batch's tie resolutions (:func:`tie_aligned_run`); the batched run's collision
  outcome must be among theirs and its min gap within their min gaps (+-1 cm).

A tie period is one in which the Switch's choice is decided by rounding: the MPC's speed
v_mpc equals one of the Switch's thresholds, min(v_safe, v_max) or v_max, to
:data:`TIE_TOL` (safeacc.core.switch).  Two cases occur: standing behind a stopped car (v_safe
= v_max = 0 and v_mpc is 0 in exact arithmetic, +-1e-17 m/s after rounding, with a sign
that depends even on DAQP's warm start), and the MPC at its speed bound (v_mpc = 32 m/s
= mpc.max_speed, the top level v_safe = 32 m/s).  There the proved Switch is
discontinuous in v_mpc (MPC, SAFE and VMAX requests differ), so that period's request
may differ between any two correct implementations.

The states separate at the first sample at which the gap, ego speed or ego acceleration
of the two runs differ by more than :data:`STATE_TOL`.  Afterwards their requests are
not comparable: a tie's different request moves the car differently, and some closed
loops amplify any difference (the MPC riding its speed bound behind a faster lead, all
ten speed constraints active, its requests jumping between 3 and -6 m/s^2).  How much
the one-by-one simulator disagrees with itself there is what :func:`perturbed_runs`
shows (and :func:`perturbation_horizon` counts).  A wrong
request shows up before the states separate (they separate because of it), and the
controller itself is compared over whole runs on the one-by-one's observations by the
replay test (tests/sim/batch/test_batch.py).  Ties and separations are counted, not hidden.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from safeacc.control.controllers import HybridController, MPCController
from safeacc.control.interface import MPCResult, Observation
from safeacc.core.config import Config
from safeacc.core.switch import MODE_NAMES
from safeacc.sim.batch.simulation import BatchResult
from safeacc.sim.scenarios import Scenario
from safeacc.sim.simulation import Trace, simulate
from safeacc.sim.world import World

GAP_TOL = 0.01
"""[m]: largest accepted difference of the min gaps."""
REQUEST_TOL = 1e-3
"""[m/s^2]: largest accepted difference of a request (outside ties, before separation)."""
TIE_TOL = 1e-9
"""[m/s]: v_mpc this close to a Switch threshold makes the period a tie."""
STATE_TOL = 1e-7
"""[m, m/s, m/s^2]: a state difference above this separates the runs."""
PERTURBATIONS = (1e-6, -1e-6, 1e-9, -1e-9)
"""[m]: changes of the initial gap of :func:`perturbed_runs`."""


@dataclass
class Agreement:
    """Differences between batched and one-by-one runs, accumulated over scenarios."""

    scenarios: int = 0
    collision_mismatches: list[int] = field(default_factory=list)
    """Scenario indices whose collision outcome differs."""
    max_gap_diff: float = 0.0
    """[m]: largest |min gap difference|."""
    gap_bad: list[int] = field(default_factory=list)
    """Scenario indices whose min gaps differ by more than GAP_TOL."""
    max_request_diff: float = 0.0
    """[m/s^2]: largest |request difference| of the compared periods."""
    periods: int = 0
    """Periods compared."""
    tie_periods: int = 0
    """Tie periods before separation (not compared)."""
    tie_request_diff: float = 0.0
    """[m/s^2]: largest |request difference| in a tie period."""
    separated: int = 0
    """Scenarios whose states separated (at any sample, the last one included)."""
    after_separation: int = 0
    """Periods after separation (not compared)."""
    separated_after_tie: int = 0
    """Separated scenarios with a tie period just before the separation (<= 3 periods)."""
    within_spread: int = 0
    """Separated scenarios whose collision outcome or min gap differs beyond the tolerance
    from the one-by-one run but lies within the one-by-one simulator's own spread."""
    mode_mismatches: int = 0
    """Compared or tie periods whose Switch mode differs."""
    max_state_diff: float = 0.0
    """Largest state difference before separation (gap [m], speed [m/s], accel [m/s^2])."""
    bad: list[tuple[int, int, float]] = field(default_factory=list)
    """(scenario, period, |request difference|) beyond REQUEST_TOL."""

    @property
    def ok(self) -> bool:
        """True when every criterion of the module docstring holds."""
        return not (self.collision_mismatches or self.bad or self.gap_bad)

    def add(
        self,
        i: int,
        trace: Trace,
        result: BatchResult,
        spread: Callable[[], list[Trace]] | None = None,
    ) -> None:
        """Compare scenario ``i`` of ``result`` (run with ``record=True``) with ``trace``;
        ``spread`` gives :func:`perturbed_runs` of the scenario, called only if the states
        separate and the outcome or min gap differs beyond the tolerance."""
        if result.record is None or result.length is None:
            raise ValueError("the batched run must be recorded (record=True)")
        self.scenarios += 1
        rec, n = result.record, int(result.length[i])
        collided, min_gap = bool(result.collided[i]), float(result.min_gap[i])
        gap_diff = abs(min_gap - float(trace.gap.min()))
        self.max_gap_diff = max(self.max_gap_diff, gap_diff)
        outcome_ok, gap_ok = collided == trace.collided, gap_diff <= GAP_TOL
        samples = min(n, trace.t.size)
        m = samples - 1  # commanded periods of both runs (the last row has no command)
        state = np.zeros(samples)
        for name in ("gap", "ego_speed", "ego_accel"):
            state = np.maximum(
                state, np.abs(rec[name][i, :samples] - getattr(trace, name)[:samples])
            )
        apart = np.flatnonzero(state > STATE_TOL)
        tie = ties(trace, m)
        if apart.size:  # also at the last sample: a tie in the last periods moves it alone
            self.separated += 1
            self.after_separation += m - int(apart[0])
            self.separated_after_tie += bool(tie[max(int(apart[0]) - 3, 0) : apart[0]].any())
            m = int(apart[0])  # the command of the period before moved the states apart
            tie = tie[:m]
            if not (outcome_ok and gap_ok) and spread is not None:
                runs = [trace, *spread()]
                gaps = [float(r.gap.min()) for r in runs]
                outcome_ok = collided in {r.collided for r in runs}
                gap_ok = min(gaps) - GAP_TOL <= min_gap <= max(gaps) + GAP_TOL
                self.within_spread += outcome_ok and gap_ok
        if not outcome_ok:
            self.collision_mismatches.append(i)
        if not gap_ok:
            self.gap_bad.append(i)
        before = int(apart[0]) if apart.size else samples
        if before:
            self.max_state_diff = max(self.max_state_diff, float(state[:before].max()))
        if m <= 0:
            return
        diff = np.abs(rec["accel_request"][i, :m] - trace.accel_request[:m])
        self.periods += int((~tie).sum())
        self.tie_periods += int(tie.sum())
        if tie.any():
            self.tie_request_diff = max(self.tie_request_diff, float(diff[tie].max()))
        plain = diff[~tie]
        if plain.size:
            self.max_request_diff = max(self.max_request_diff, float(plain.max()))
        for j in np.flatnonzero(~tie & (diff > REQUEST_TOL)):
            self.bad.append((i, int(j), float(diff[j])))
        names = np.array([MODE_NAMES[c] for c in rec["mode"][i, :m]])
        self.mode_mismatches += int((names != trace.mode[:m]).sum())

    def summary(self) -> dict[str, object]:
        """The figures, for reports."""
        return {
            "scenarios": self.scenarios,
            "collision_mismatches": len(self.collision_mismatches),
            "max_min_gap_diff_m": self.max_gap_diff,
            "periods_compared": self.periods,
            "max_request_diff_mps2": self.max_request_diff,
            "max_state_diff_before_separation": self.max_state_diff,
            "tie_periods": self.tie_periods,
            "max_request_diff_in_ties_mps2": self.tie_request_diff,
            "mode_mismatches": self.mode_mismatches,
            "separated_scenarios": self.separated,
            "separated_after_a_tie": self.separated_after_tie,
            "separated_within_one_by_one_spread": self.within_spread,
            "periods_after_separation": self.after_separation,
            "requests_beyond_tolerance": len(self.bad),
            "ok": self.ok,
        }


def ties(trace: Trace, periods: int) -> np.ndarray:
    """(periods,) bool: the one-by-one trace's tie periods (module docstring)."""
    v_mpc = trace.v_mpc[:periods]
    v_safe = trace.v_safe[:periods]
    v_max = trace.v_max[:periods]
    with np.errstate(invalid="ignore"):
        near = (np.abs(v_mpc - np.minimum(v_safe, v_max)) <= TIE_TOL) | (
            np.abs(v_mpc - v_max) <= TIE_TOL
        )
    return near & np.isfinite(v_mpc) & np.isfinite(v_safe)


def perturbed_runs(
    controller: str,
    scenario: Scenario,
    config: Config,
    world: World,
    changes: tuple[float, ...] = PERTURBATIONS,
) -> list[Trace]:
    """The one-by-one runs of ``scenario`` from its initial gap changed by each of
    ``changes`` [m]."""
    return [
        simulate(controller, replace(scenario, initial_gap=scenario.initial_gap + d), config, world)
        for d in changes
    ]


def perturbation_horizon(trace: Trace, perturbed: list[Trace]) -> int:
    """Commanded periods, from the start, over which the ``perturbed`` runs request within
    REQUEST_TOL of ``trace`` (outside ties): all of them when the one-by-one simulator
    reproduces its own run under those changes."""
    periods = trace.t.size - 1
    out = periods
    for other in perturbed:
        k = min(periods, other.t.size - 1)
        diff = np.abs(trace.accel_request[:k] - other.accel_request[:k])
        bad = (diff > REQUEST_TOL) & ~ties(trace, k) & ~ties(other, k)
        out = min(out, int(np.argmax(bad)) if bad.any() else k)
    return out


class _TieAligned:
    """The MPC of a Hybrid run, with v_mpc replaced by the batched run's in tie periods.

    Where the one-by-one MPC's v_mpc is within TIE_TOL of the batch's, it takes the
    batch's value: a change at rounding level that makes the Switch resolve the tie as
    the batch did (its thresholds, a level speed and v_max = 0 or W(d), are the same
    there).  Everything else is the one-by-one controller's.
    """

    def __init__(self, config: Config, v_mpc: np.ndarray) -> None:
        self.mpc = MPCController(config)
        self.v_mpc = v_mpc
        self.k = 0

    def reset(self) -> None:
        self.mpc.reset()
        self.k = 0

    def solve(self, obs: Observation) -> MPCResult:
        res = self.mpc.solve(obs)
        k, self.k = self.k, self.k + 1
        if k < self.v_mpc.size and res.ok and abs(res.v_mpc - self.v_mpc[k]) <= TIE_TOL:
            return res._replace(v_mpc=float(self.v_mpc[k]))
        return res


def tie_aligned_run(
    scenario: Scenario, config: Config, world: World, result: BatchResult, i: int
) -> Trace:
    """The one-by-one Hybrid run of ``scenario`` whose Switch resolves every tie as the
    batched run ``i`` of ``result`` (recorded) did (:class:`_TieAligned`)."""
    if result.record is None or result.length is None:
        raise ValueError("the batched run must be recorded (record=True)")
    v_mpc = result.record["v_mpc"][i, : int(result.length[i])]
    return simulate(HybridController(config, advanced=_TieAligned(config, v_mpc)), scenario,
                    config, world)  # fmt: skip
