"""The [acc] section: defaults, TOML loading, refusals naming the key (safeacc.core.acc_config)."""

from __future__ import annotations

import pytest

from safeacc.core.acc_config import ACCConfig
from safeacc.core.config import Config, ConfigError, config_from_dict, load_config
from tests.conftest import REPO_ROOT


def test_defaults_follow_iso_15622() -> None:
    acc = Config().acc
    assert min(acc.time_gaps) >= 0.8
    assert any(1.5 <= g <= 2.2 for g in acc.time_gaps)
    assert acc.set_speed_min >= 7.0
    assert acc.comfort(25.0) == (2.0, 3.5, 2.5)
    assert acc.comfort(3.0) == (4.0, 5.0, 5.0)
    accel, brake, jerk = acc.comfort(12.5)
    assert (accel, brake, jerk) == pytest.approx((3.0, 4.25, 3.75))


def test_toml_section_is_read() -> None:
    cfg = config_from_dict({"acc": {"time_gaps": [1, 1.6], "time_gap_default": 1}})
    assert cfg.acc.time_gaps == (1.0, 1.6) and cfg.acc.time_gap(1) == 1.6


@pytest.mark.parametrize(
    ("values", "key"),
    [
        ({"time_gaps": [0.5, 1.8]}, "acc.time_gaps[0]"),
        ({"time_gaps": [1.0, 1.2]}, "acc.time_gaps"),
        ({"time_gap_default": 7}, "acc.time_gap_default"),
        ({"set_speed_min": 5.0}, "acc.set_speed_min"),
        ({"comfort_brake_high": 0.0}, "acc.comfort_brake_high"),
        ({"hysteresis": -1.0}, "acc.hysteresis"),
        ({"hold_brake": 20.0}, "acc.hold_brake"),
        ({"mpc_weights": [1.0, 2.0]}, "acc.mpc_weights"),
        ({"approach_gain": float("nan")}, "acc.approach_gain"),
        ({"no_such_key": 1}, "acc.no_such_key"),
    ],
)
def test_bad_values_are_refused_naming_the_key(values: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        config_from_dict({"acc": values})
    assert err.value.key == key


def test_examples_keep_the_default_acc_section() -> None:
    for path in sorted((REPO_ROOT / "examples").glob("*.toml")):
        cfg = load_config(path)
        if path.name != "acc.toml":
            assert cfg.acc == ACCConfig(), path.name
