"""The Switch (paper section 2.3): chooses between v_mpc, v_safe and v_max.

The paper's three rules, with v_safe <= v_max assumed::

    v = v_mpc    if v_safe <= v_mpc <= v_max
    v = v_safe   if v_mpc <= v_safe
    v = v_max    if v_mpc >= v_max

:func:`paper_rules` is exactly that.  Without the assumption (v_safe > v_max: the
nominal policy allows more than the gap can stop from) rule 2 would return v_safe
above v_max; :func:`switch`, the function the controllers run, guards against it by
using min(v_safe, v_max) in place of v_safe, and then reports mode VMAX because the
value came from v_max.  Proof obligation 4 shows both facts.
"""

from __future__ import annotations

from safeacc.core.numeric import FLOAT, Num, Ops

MPC, SAFE, VMAX = 0, 1, 2
"""Mode codes: which policy's speed the Switch chose."""

MODE_NAMES = ("mpc", "safe", "vmax")
"""Mode names by code."""


def paper_rules(v_mpc: Num, v_safe: Num, v_max: Num, ops: Ops = FLOAT) -> tuple[Num, Num]:
    """(target speed [m/s], mode code): the three rules, assuming v_safe <= v_max."""
    below = v_mpc <= v_safe
    above = v_mpc >= v_max
    value = ops.ite(below, v_safe, ops.ite(above, v_max, v_mpc))
    mode = ops.ite(below, SAFE, ops.ite(above, VMAX, MPC))
    return value, mode


def switch(v_mpc: Num, v_safe: Num, v_max: Num, ops: Ops = FLOAT) -> tuple[Num, Num]:
    """(target speed [m/s], mode code) with the guard: never above v_max, for any inputs."""
    capped = v_safe > v_max
    value, mode = paper_rules(v_mpc, ops.min(v_safe, v_max), v_max, ops)
    return value, ops.ite(ops.and_(capped, mode == SAFE), VMAX, mode)
