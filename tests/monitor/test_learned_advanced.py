"""The runtime monitor with the learned policy as its advanced controller
(``[monitor] advanced = "learned"``, ``safeacc monitor --advanced learned``): the policy
runs in the MPC's worker process and the monitor's Switch guards it (issue 18)."""

from __future__ import annotations

import dataclasses

import pytest

from safeacc.control.learned import LearnedAdvanced
from safeacc.core.config import ConfigError
from safeacc.monitor import MonitorOptions
from safeacc.monitor.advanced import default_factory
from safeacc.monitor.options import validate_options
from safeacc.sim.scenarios import sudden_brake
from tests.monitor.test_loop import CONFIG, check_invariants, run


def test_learned_is_an_advanced_option_and_its_factory_builds_the_policy() -> None:
    options = validate_options(MonitorOptions(advanced="learned"), CONFIG)
    assert options.advanced == "learned"
    assert isinstance(default_factory("learned", CONFIG)(), LearnedAdvanced)
    with pytest.raises(ConfigError, match=r"monitor\.advanced"):
        validate_options(dataclasses.replace(options, advanced="neural"), CONFIG)


def test_the_monitor_drives_with_the_learned_policy_safely() -> None:
    r = run(sudden_brake(6.0, 10.0, 8.0, duration=25.0),
            options=MonitorOptions(advanced="learned"))  # fmt: skip
    check_invariants(r)
    assert r.stats.advanced_busy == 0
    assert r.modes()["MPC"] > 0  # the learned proposals were taken in some periods
