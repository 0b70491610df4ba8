"""Scripted drivers for falsifying the ACC (issue 14): ``safeacc falsify --controller acc``.

Each scenario of a campaign gets its own driver, drawn from the scenario's (seed, index)
alone (:func:`driver`), so every executor and every number of workers sees the same
one: the main switch on at 0 s and set at 0.5 s (the driver engages at whatever speed the
scenario starts), then up to :data:`MAX_ACTIONS` actions at uniform instants: resume,
cancel, set speed up or down, a time-gap press, the accelerator held 0.2-6 s with a
demand of 0-3 m/s^2 (override) or the brake held with 0 to -8 m/s^2 (cancel); and half the
drivers switch the system off at some point after 20 s.  The ACC stack is
:class:`safeacc.acc.controller.ACCController` (the ISO 15622 machine, the driver's
references and the comfort layer over the proved decision); the record is the
falsifier's usual one (:func:`safeacc.falsify.campaign.run_job`).
"""

from __future__ import annotations

import numpy as np

from safeacc.acc.controller import Action, Script

CONTROLLER = "acc"
"""The falsifier's name of the ACC with a scripted driver."""
MAX_ACTIONS = 12
KINDS = ("set", "resume", "cancel", "speed_up", "speed_down", "gap_button", "gas", "brake")
"""The actions drawn after the engagement (:class:`safeacc.acc.controller.Action`)."""
PEDALS = {"gas": (0.0, 3.0), "brake": (-8.0, 0.0)}
"""[m/s^2]: the range of the driver's demand while a pedal is held."""
MAIN_OFF_AFTER = 20.0
"""[s]: a driver who switches the system off does so at a uniform instant after this."""


def driver(seed: int | None, index: int | None, duration: float) -> Script:
    """The scripted driver of scenario ``index`` of campaign ``seed`` over ``duration`` [s]
    (module docstring); deterministic in (seed, index)."""
    rng = np.random.default_rng([seed or 0, index or 0, 17])
    actions = [Action(0.0, "main_on"), Action(0.5, "set")]
    late = max(duration - 1.0, 1.0)
    for _ in range(int(rng.integers(0, MAX_ACTIONS + 1))):
        t = float(rng.uniform(1.0, late))
        kind = KINDS[int(rng.integers(len(KINDS)))]
        if kind in PEDALS:
            held, (lo, hi) = float(rng.uniform(0.2, 6.0)), PEDALS[kind]
            actions.append(Action(t, kind, held, float(rng.uniform(lo, hi))))
        else:
            actions.append(Action(t, kind))
    if rng.random() < 0.5 and duration > MAIN_OFF_AFTER:
        actions.append(Action(float(rng.uniform(MAIN_OFF_AFTER, duration)), "main_off"))
    return Script(tuple(actions))
