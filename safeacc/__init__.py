"""safeacc: the hybrid collision-avoidance controller of Wang, Zheng, Zhang and Sifakis.

An MPC Controller for efficiency, a discrete Safe Controller for safety and a Switch
that takes the best of both while never exceeding the maximal safe speed v_max
("A hybrid controller for safe and efficient collision avoidance control").
SI units throughout: m, s, m/s, m/s^2.
"""

from safeacc.control.controllers import HybridController, MPCController, SafeController
from safeacc.control.interface import Command, Controller, Observation
from safeacc.core.config import Config, ConfigError, config_from_dict, load_config, validate
from safeacc.sim import scenarios
from safeacc.sim.scenarios import Scenario, ScenarioError
from safeacc.sim.simulation import Trace, simulate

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
