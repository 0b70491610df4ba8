"""Configuration: the paper's defaults, TOML loading and validation errors naming the key."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

import safeacc
from safeacc import Config, ConfigError, config_from_dict, load_config, validate


def test_defaults_are_the_papers_values_with_a_real_cars_brakes() -> None:
    c = Config()
    assert c.vehicle.actuator_lag == 0.3
    assert c.vehicle.max_accel == 3.0
    # a passenger car with ABS on a dry road, not the paper's 12 m/s^2 (examples/paper.toml)
    assert (c.vehicle.max_brake, c.safe.emergency_brake, c.uncertainty.brake_min) == (9, 8, 8)
    assert c.control.period == 0.1
    assert c.safe.levels == (0.0, 4.0, 8.0, 12.0, 16.0, 20.0, 24.0, 28.0, 32.0)
    assert c.safe.nominal_accel == 3.0
    assert c.safe.nominal_brake == 3.0
    assert c.mpc.horizon == 10
    assert c.mpc.gap_target == 20.0
    assert c.mpc.weights == (50.0, 400.0, 1.0)
    assert c.mpc.input_weight == 1.0
    assert c.safe.vmax_model in ("sampled", "ideal")
    assert c.safe.reading in ("absolute", "closing", "relative")
    assert validate(c) is c


def test_public_names() -> None:
    assert safeacc.Config is Config
    assert safeacc.ConfigError is ConfigError
    assert safeacc.load_config is load_config
    assert issubclass(ConfigError, ValueError)


def _toml_value(v: object) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _to_toml(config: Config) -> str:
    lines = []
    for section in dataclasses.fields(config):
        lines.append(f"[{section.name}]")
        for f in dataclasses.fields(getattr(config, section.name)):
            lines.append(
                f"{f.name} = {_toml_value(getattr(getattr(config, section.name), f.name))}"
            )
        lines.append("")
    return "\n".join(lines)


def test_load_config_round_trip_of_defaults(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text(_to_toml(Config()))
    assert load_config(path) == Config()


def test_load_config_round_trip_of_changed_values(tmp_path: Path) -> None:
    changed = Config().replace(
        vehicle={"actuator_lag": 0.5, "max_brake": 10.0},
        control={"period": 0.05},
        safe={
            "levels": (0.0, 5.0, 10.0, 15.0),
            "emergency_brake": 7.0,
            "vmax_model": "ideal",
            "reading": "closing",
        },
        mpc={"horizon": 12, "gap_target": 25.0, "weights": (10.0, 100.0, 2.0)},
    )
    path = tmp_path / "c.toml"
    path.write_text(_to_toml(changed))
    loaded = load_config(path)
    assert loaded == changed
    assert loaded != Config()


def test_load_config_partial_file_keeps_defaults(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[mpc]\nhorizon = 15\n")
    c = load_config(path)
    assert c.mpc.horizon == 15
    assert c.vehicle == Config().vehicle
    assert c.safe == Config().safe
    # Integers in TOML are fine where a float is expected; lists become tuples.
    path.write_text("[safe]\nlevels = [0, 4, 8]\nnominal_brake = 2\n")
    c = load_config(path)
    assert tuple(c.safe.levels) == (0, 4, 8)
    assert c.safe.nominal_brake == 2


def test_load_config_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_config(tmp_path / "absent.toml")


BAD: list[tuple[str, str]] = [
    # (TOML text, key the error must name)
    ("[vehicle]\nactuator_lag = 0\n", "vehicle.actuator_lag"),
    ("[vehicle]\nactuator_lag = -0.3\n", "vehicle.actuator_lag"),
    ("[vehicle]\nmax_accel = 0.0\n", "vehicle.max_accel"),
    ("[vehicle]\nmax_brake = -12.0\n", "vehicle.max_brake"),
    ("[vehicle]\nmax_brake = nan\n", "vehicle.max_brake"),
    ("[vehicle]\nmax_brake = inf\n", "vehicle.max_brake"),
    ("[control]\nperiod = 0\n", "control.period"),
    ("[control]\nperiod = nan\n", "control.period"),
    ("[control]\ntracking_gain = -1.0\n", "control.tracking_gain"),
    ('[control]\nperiod = "0.1"\n', "control.period"),
    ("[control]\nperiod = true\n", "control.period"),
    ("[safe]\nnominal_accel = 0\n", "safe.nominal_accel"),
    ("[safe]\nnominal_brake = -3\n", "safe.nominal_brake"),
    ("[safe]\nemergency_brake = 0\n", "safe.emergency_brake"),
    ("[safe]\nemergency_brake = 13.0\n", "safe.emergency_brake"),
    ("[vehicle]\nmax_brake = 7.5\n", "safe.emergency_brake"),
    ("[safe]\nlevels = [0, 4, 4, 8]\n", "safe.levels"),
    ("[safe]\nlevels = [0, 8, 4]\n", "safe.levels"),
    ("[safe]\nlevels = [1, 4, 8]\n", "safe.levels"),
    ("[safe]\nlevels = [0]\n", "safe.levels"),
    ("[safe]\nlevels = 4\n", "safe.levels"),
    ('[safe]\nlevels = "0, 4"\n', "safe.levels"),
    ("[safe]\nlevels = [0, nan, 8]\n", "safe.levels[1]"),
    ('[safe]\nlevels = [0, "4", 8]\n', "safe.levels[1]"),
    ('[safe]\nvmax_model = "exact"\n', "safe.vmax_model"),
    ("[safe]\nvmax_model = 1\n", "safe.vmax_model"),
    ('[safe]\nreading = "both"\n', "safe.reading"),
    ('[control]\ndecide = "numba"\n', "control.decide"),
    ("[mpc]\nhorizon = 0\n", "mpc.horizon"),
    ("[mpc]\nhorizon = -3\n", "mpc.horizon"),
    ("[mpc]\nhorizon = 10.0\n", "mpc.horizon"),
    ("[mpc]\nhorizon = 2.5\n", "mpc.horizon"),
    ('[mpc]\nhorizon = "10"\n', "mpc.horizon"),
    ("[mpc]\ngap_target = 0\n", "mpc.gap_target"),
    ("[mpc]\nweights = [50, 400]\n", "mpc.weights"),
    ("[mpc]\nweights = [50, -1, 1]\n", "mpc.weights[1]"),
    ("[mpc]\nweights = [50, nan, 1]\n", "mpc.weights[1]"),
    ("[mpc]\ninput_weight = 0\n", "mpc.input_weight"),
    ("[mpc]\nmin_accel = 3.0\n", "mpc.min_accel"),
    ("[mpc]\nmin_accel = -13.0\n", "mpc.min_accel"),
    ("[mpc]\nmax_accel = 4.0\n", "mpc.max_accel"),
    ("[mpc]\nmin_speed = -1.0\n", "mpc.min_speed"),
    ("[mpc]\nmin_speed = 40.0\n", "mpc.min_speed"),
    ("[mpc]\nmax_iter = 0\n", "mpc.max_iter"),
    ("[mpc]\neps_abs = 0\n", "mpc.eps_abs"),
    ("[mpc]\nrho_interval = 0\n", "mpc.rho_interval"),
    ("[uncertainty]\nlead_brake_max = 7.9\n", "uncertainty.lead_brake_max"),
    ("[uncertainty]\nlead_brake_max = -10.0\n", "uncertainty.lead_brake_max"),
    ("[uncertainty]\nlead_brake_max = inf\n", "uncertainty.lead_brake_max"),
    ("[uncertainty]\nlead_brake_max = 7.4\ngrade_min = -0.06\n", "uncertainty.lead_brake_max"),
    ("[vehicles]\nmax_brake = 12.0\n", "vehicles"),
    ("[vehicle]\nmax_break = 12.0\n", "vehicle.max_break"),
    ("[mpc]\nhorizon_steps = 10\n", "mpc.horizon_steps"),
    ("vehicle = 3\n", "vehicle"),
]


@pytest.mark.parametrize(("text", "key"), BAD, ids=[k + ":" + t.split("\n")[1] for t, k in BAD])
def test_validation_error_names_the_key(tmp_path: Path, text: str, key: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.key == key
    assert key in str(info.value)


def test_bad_toml_is_a_config_error_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("[vehicle\nmax_brake = = 3\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in info.value.key
    assert "TOML" in str(info.value)


def test_config_from_dict_and_replace_validate() -> None:
    assert config_from_dict({}) == Config()
    with pytest.raises(ConfigError) as info:
        config_from_dict({"mpc": {"horizon": 0}})
    assert info.value.key == "mpc.horizon"
    with pytest.raises(ConfigError) as info:
        Config().replace(safe={"emergency_brake": 20.0})
    assert info.value.key == "safe.emergency_brake"
    # dataclasses.replace builds an invalid config on purpose; validate() refuses it.
    bad = dataclasses.replace(
        Config(), control=dataclasses.replace(Config().control, period=math.nan)
    )
    with pytest.raises(ConfigError) as info:
        validate(bad)
    assert info.value.key == "control.period"


def test_config_is_frozen() -> None:
    c = Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.vehicle.max_brake = 1.0  # type: ignore[misc]


def test_a_lead_brake_bound_must_cover_the_egos_braking_rate() -> None:
    """b_L >= b - g |grade_min| (obligation 5p), or 0 for a car ahead that may stop dead."""
    assert Config().uncertainty.lead_brake_max == 0.0
    assert Config().replace(uncertainty={"lead_brake_max": 8.0}).uncertainty.lead_brake_max == 8.0
    downhill = {"grade_min": -0.06, "lead_brake_max": 7.5}  # 8 - 9.80665 * 0.06 = 7.41
    assert Config().replace(uncertainty=downhill).uncertainty.lead_brake_max == 7.5
    with pytest.raises(ConfigError, match=r"below the ego's guaranteed braking rate"):
        Config().replace(uncertainty={"lead_brake_max": 7.99})
