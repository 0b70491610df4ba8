"""The safeacc runtime monitor on CAN: a Simplex-style guard around the MPC.

The monitor reads ``LeadObject`` and ``EgoState`` from the bus, runs the Hybrid
Controller's decision (``safeacc.control.controllers.SafeController.decide``, the function the
simulator runs and the proofs verify) with the built-in MPC or an external advanced
controller's ``AdvancedCommand``, and sends ``SpeedCommand`` and ``MonitorStatus`` every
control period, never with a target above v_max, whatever arrives on the bus and whatever
the advanced controller does (it runs in its own process, :mod:`safeacc.monitor.advanced`).

Public API:

* :class:`Monitor` (``safeacc.monitor.loop``) with ``start()``, ``stop()`` and ``with``;
  :class:`MonitorOptions` (``safeacc.monitor.options``);
* :class:`LockstepClock` / :class:`WallClock` (``safeacc.monitor.clock``);
* :func:`run_bus_sim` / :class:`BusSim` / :func:`bus_world` (``safeacc.monitor.bus_sim``): a
  scenario on the bus, and the world at the declared bounds for it;
* :func:`shadow` (``safeacc.monitor.shadow``): the monitor on a recorded bus log.

Names are imported on first use, so ``import safeacc.cli.monitor`` (done by every ``safeacc``
command) does not load python-can and the MPC.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Monitor": "safeacc.monitor.loop",
    "MonitorStats": "safeacc.monitor.loop",
    "PeriodRecord": "safeacc.monitor.loop",
    "MonitorOptions": "safeacc.monitor.options",
    "LockstepClock": "safeacc.monitor.clock",
    "WallClock": "safeacc.monitor.clock",
    "BusSim": "safeacc.monitor.bus_sim",
    "BusSimError": "safeacc.monitor.bus_sim",
    "BusErrors": "safeacc.monitor.bus_sim",
    "bus_world": "safeacc.monitor.bus_sim",
    "run_bus_sim": "safeacc.monitor.bus_sim",
    "shadow": "safeacc.monitor.shadow",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'monitor' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
