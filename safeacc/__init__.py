"""safeacc: the hybrid collision-avoidance controller of Wang, Zheng, Zhang and Sifakis.

An MPC Controller for efficiency, a discrete Safe Controller for safety and a Switch
that takes the best of both while never exceeding the maximal safe speed v_max
("A hybrid controller for safe and efficient collision avoidance control").
SI units throughout: m, s, m/s, m/s^2.

The names below are imported on first use (PEP 562), so ``import safeacc.core.vmax``
(the prover, the monitor) loads the proved core alone, not the simulator and its
solvers.

The gymnasium environment ``safeacc/CarFollowing-v0`` (:mod:`safeacc.learn`) is
registered here if gymnasium is imported, else right after gymnasium is; ``import
safeacc`` itself never imports gymnasium (:mod:`safeacc.learn.registration`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from safeacc.control.controllers import HybridController, MPCController, SafeController
    from safeacc.control.interface import Command, Controller, Observation
    from safeacc.core.config import Config, ConfigError, config_from_dict, load_config, validate
    from safeacc.sim import scenarios
    from safeacc.sim.scenarios import Scenario, ScenarioError
    from safeacc.sim.simulation import Trace, simulate

_EXPORTS = {
    "Command": "safeacc.control.interface",
    "Config": "safeacc.core.config",
    "ConfigError": "safeacc.core.config",
    "Controller": "safeacc.control.interface",
    "HybridController": "safeacc.control.controllers",
    "MPCController": "safeacc.control.controllers",
    "Observation": "safeacc.control.interface",
    "SafeController": "safeacc.control.controllers",
    "Scenario": "safeacc.sim.scenarios",
    "ScenarioError": "safeacc.sim.scenarios",
    "Trace": "safeacc.sim.simulation",
    "config_from_dict": "safeacc.core.config",
    "load_config": "safeacc.core.config",
    "simulate": "safeacc.sim.simulation",
    "validate": "safeacc.core.config",
}
"""Public name -> the module that defines it."""

__all__ = [
    "Command",
    "Config",
    "ConfigError",
    "Controller",
    "HybridController",
    "MPCController",
    "Observation",
    "SafeController",
    "Scenario",
    "ScenarioError",
    "Trace",
    "config_from_dict",
    "load_config",
    "scenarios",
    "simulate",
    "validate",
]


def __getattr__(name: str) -> Any:
    if name == "scenarios":
        return importlib.import_module("safeacc.sim.scenarios")
    if name not in _EXPORTS:
        raise AttributeError(f"module 'safeacc' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


importlib.import_module("safeacc.learn.registration").when_gymnasium()
