"""Configuration: typed dataclasses with the paper's defaults, loaded from TOML.

Every key, its unit and its default (paper section 2 unless said otherwise)::

    [vehicle]
    actuator_lag = 0.3      # s, tau of the first-order actuator lag a' = (u - a)/tau (eq. 3)
    max_accel = 3.0         # m/s^2, largest acceleration the vehicle can produce
    max_brake = 9.0         # m/s^2 (positive), largest deceleration the vehicle can produce
                            # (about 0.9 g, a passenger car on dry asphalt; the paper's 12)

    [control]
    period = 0.1            # s, control (sampling) period Delta of every controller
    tracking_gain = 2.0     # 1/s, gain k of the speed-tracking law u = k (v_target - v - a tau)
    decide = "python"       # the decision the controllers run: "python" (the proved function
                            # on floats) or "compiled" (its numba twin, generated from it)

    [safe]
    levels = [0, 4, 8, 12, 16, 20, 24, 28, 32]   # m/s, the automaton's speed levels
    nominal_accel = 3.0     # m/s^2, rate of A(v, v') in nominal conditions
    nominal_brake = 3.0     # m/s^2, rate of B(v, v') in nominal conditions
    emergency_brake = 8.0   # m/s^2, braking requested out of nominal conditions (v_max's b);
                            # at most uncertainty.brake_min (the paper's 12)
    vmax_model = "sampled"  # "sampled" (lag- and period-aware, default) or "ideal" (sqrt(2 b d))
    reading = "absolute"    # how Control(d, v_e - v_a) becomes a speed: "absolute",
                            # "closing" or "relative" (see safeacc.core.safe_controller)

    [mpc]
    horizon = 10            # steps, prediction horizon N
    gap_target = 20.0       # m, desired gap d_c
    weights = [50.0, 400.0, 1.0]  # Q = diag(gap error [1/m^2], speed error [s^2/m^2],
                                  # acceleration [s^4/m^2])
    input_weight = 1.0      # r, weight of the acceleration command [s^4/m^2]
    min_accel = -6.0        # m/s^2, lower bound of the MPC's acceleration command
    max_accel = 3.0         # m/s^2, upper bound of the MPC's acceleration command
    min_speed = 0.0         # m/s, lower bound of the predicted ego speed
    max_speed = 32.0        # m/s, upper bound of the predicted ego speed (road limit)
    solver = "daqp"         # QP solver: "daqp" (dual active set, default), "osqp" (ADMM)
                            # or "compiled" (numba active set, DAQP fallback)
    max_iter = 4000         # iteration limit per step (DAQP: working-set changes; OSQP: ADMM)
    eps_abs = 1e-6          # OSQP absolute tolerance (DAQP solves exactly: not used)
    eps_rel = 1e-6          # OSQP relative tolerance (not used by DAQP)
    rho_interval = 25       # OSQP iterations between rho updates (fixed: deterministic)

    [uncertainty]           # what the controller does not know exactly; all >= 0
    latency = 0.1           # s, sample of the measurements -> actuator receives the request
    gap_error = 0.5         # m, bound on |measured gap - true gap|
    ego_speed_error = 0.2   # m/s, bound on |measured ego speed - true ego speed|
    ego_accel_error = 0.5   # m/s^2, bound on |measured ego acceleration - true|
    lead_speed_error = 0.5  # m/s, bound on |measured lead speed - true lead speed|
    actuator_lag_min = 0.2  # s, range of the true actuator lag tau(t), which may change at
    actuator_lag_max = 0.5  # s  any time inside it; vehicle.actuator_lag (the MPC's) lies inside
    brake_min = 8.0         # m/s^2, the least deceleration the car delivers when braking up to
                            # it is requested (tyres, road); >= safe.emergency_brake: a car
                            # with ABS on a dry road (the paper's vehicle: 12); declare yours
    grade_min = 0.0         # the road's grade range, rise over run (+ uphill): a downhill of
    grade_max = 0.0         # x adds up to g x to the acceleration (realistic_brakes: +-0.06)
    lead_brake_max = 0.0    # m/s^2, the hardest the car ahead brakes; 0: no bound, it may
                            # stop dead (the paper); a bound >= safe.emergency_brake - the
                            # downhill's push credits its stopping distance (bounded_lead)

    [acc]                   # the driver-facing ACC: safeacc.core.acc_config lists its keys

:func:`validate` refuses a configuration that makes no sense (a zero or negative rate,
non-increasing levels, NaN, a horizon below 1, an emergency braking rate above what
the vehicle can brake or the car is declared to deliver, ...) with a :class:`ConfigError`
that names the key.  It checks the keys only: what the proved core derives from them, and
the checks on the derived parameters, are :meth:`safeacc.core.hybrid.DecisionParams.from_config`
(the one place the decision's parameters come from).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from safeacc.core.acc_config import ACCConfig, problems

VMAX_MODELS = ("sampled", "ideal")
READINGS = ("absolute", "closing", "relative")
MPC_SOLVERS = ("daqp", "osqp", "compiled")
DECIDE_PATHS = ("python", "compiled")
CONFIG_HELP = (
    "TOML configuration (default: the built-in defaults, with the declared uncertainty;"
    " examples/paper.toml is the paper's idealisation)"
)
"""The ``--config`` help of every command."""


class ConfigError(ValueError):
    """A configuration value is missing, malformed or inconsistent.

    ``key`` is the dotted TOML key (for example ``"safe.levels"``).
    """

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key


@dataclass(frozen=True)
class VehicleConfig:
    """The controlled vehicle (paper eq. 3)."""

    actuator_lag: float = 0.3
    """tau [s]: time constant of the actuator lag a' = (u - a) / tau."""
    max_accel: float = 3.0
    """[m/s^2]: largest acceleration the vehicle produces."""
    max_brake: float = 9.0
    """[m/s^2, positive]: largest deceleration the vehicle produces (the default: about
    0.9 g, a passenger car on dry asphalt; the paper's vehicle brakes at 12)."""


@dataclass(frozen=True)
class ControlConfig:
    """The control loop."""

    period: float = 0.1
    """Delta [s]: sampling period of every controller."""
    tracking_gain: float = 2.0
    """k [1/s]: gain of the speed-tracking law u = k (v_target - v - a tau) (see
    :mod:`safeacc.core.tracking`)."""
    decide: str = "python"
    """How the controllers and the batched simulators run
    :func:`safeacc.core.hybrid.decide`: "python" (the function itself, on floats or on
    arrays) or "compiled" (a numba twin generated from it by tracing, row by row in a
    batch, :mod:`safeacc.control.compiled_decide`; "python" where numba is not
    installed).  The monitor runs the function itself either way."""


@dataclass(frozen=True)
class SafeConfig:
    """The Safe Controller (paper section 2.2)."""

    levels: tuple[float, ...] = (0.0, 4.0, 8.0, 12.0, 16.0, 20.0, 24.0, 28.0, 32.0)
    """[m/s]: the automaton's speed levels v_0 = 0 < v_1 < ... < v_n."""
    nominal_accel: float = 3.0
    """[m/s^2]: rate of the accelerating function A(v, v') in nominal conditions."""
    nominal_brake: float = 3.0
    """[m/s^2]: rate of the braking function B(v, v') in nominal conditions."""
    emergency_brake: float = 8.0
    """b [m/s^2]: the deceleration requested out of nominal conditions (the emergency rule,
    v_max's braking, paper section 2.3); at most ``uncertainty.brake_min``, what the car is
    declared to deliver.  The default 8 m/s^2 is what a passenger car with ABS delivers on
    a dry road; the paper's 12 (``examples/paper.toml``) is beyond one on most roads."""
    vmax_model: str = "sampled"
    """"sampled" (safe for the lagged, sampled plant) or "ideal" (sqrt(2 b d))."""
    reading: str = "absolute"
    """How Control(d, v_e - v_a) becomes a target speed: "absolute", "closing" or
    "relative" (see :mod:`safeacc.core.safe_controller`)."""


@dataclass(frozen=True)
class MPCConfig:
    """The MPC Controller (paper section 2.1, eq. 6-9)."""

    horizon: int = 10
    """N [steps]: prediction horizon."""
    gap_target: float = 20.0
    """d_c [m]: desired gap."""
    weights: tuple[float, float, float] = (50.0, 400.0, 1.0)
    """Q = diag(q_d, q_v, q_a): weights of gap error [1/m^2], speed error [s^2/m^2] and
    acceleration [s^4/m^2]."""
    input_weight: float = 1.0
    """r [s^4/m^2]: weight of the acceleration command."""
    min_accel: float = -6.0
    """[m/s^2]: lower bound of the acceleration command."""
    max_accel: float = 3.0
    """[m/s^2]: upper bound of the acceleration command."""
    min_speed: float = 0.0
    """[m/s]: lower bound of the predicted ego speed."""
    max_speed: float = 32.0
    """[m/s]: upper bound of the predicted ego speed."""
    solver: str = "daqp"
    """QP solver of the condensed program (safeacc.control.mpc): "daqp" (DAQP, a dual active-set
    method, warm-started from the previous working set; the default: faster and as
    reliable, README "Benchmarks"), "osqp" (OSQP, ADMM, with the fixed-rho retry; the
    reference the tests compare DAQP to) or "compiled" (a numba-compiled warm-started
    active set with DAQP as fallback, equal to DAQP up to rounding; DAQP alone where numba
    is missing; safeacc.control.compiled_qp)."""
    max_iter: int = 4000
    """Iteration limit per step: DAQP's working-set changes, or OSQP's ADMM iterations."""
    eps_abs: float = 1e-6
    """OSQP absolute tolerance (DAQP runs on fixed settings, safeacc.control.qp_solvers)."""
    eps_rel: float = 1e-6
    """OSQP relative tolerance (not used by DAQP)."""
    rho_interval: int = 25
    """OSQP iterations between step-size updates; fixed so runs repeat exactly."""


@dataclass(frozen=True)
class UncertaintyConfig:
    """What the controller does not know exactly: the bounds it declares and honours.

    The paper's idealisation (``examples/paper.toml``) is every error and the latency 0
    and the lag range the single point ``vehicle.actuator_lag``.  The defaults are a
    realistic passenger car (README, "Declared uncertainty").
    """

    latency: float = 0.1
    """[s]: largest delay from the instant the measurements are sampled to the instant
    the actuator receives the request computed from them; until then the previous
    request keeps acting.  May exceed the control period."""
    gap_error: float = 0.5
    """[m]: bound on |measured gap - true gap|."""
    ego_speed_error: float = 0.2
    """[m/s]: bound on |measured ego speed - true ego speed|."""
    ego_accel_error: float = 0.5
    """[m/s^2]: bound on |measured ego acceleration - true actuator acceleration|."""
    lead_speed_error: float = 0.5
    """[m/s]: bound on |measured lead speed - true lead speed|."""
    actuator_lag_min: float = 0.2
    """[s]: smallest possible true actuator lag tau.  The true lag tau(t) may change at
    any time inside [actuator_lag_min, actuator_lag_max] (apply and release at different
    rates, brakes and engine, temperature)."""
    actuator_lag_max: float = 0.5
    """[s]: largest possible true actuator lag tau."""
    brake_min: float = 8.0
    """[m/s^2]: the least deceleration the car delivers when it is asked for a deceleration
    up to this (the tyres' and the road's friction, brake fade); ``safe.emergency_brake``
    must not exceed it.  The default is a passenger car with ABS on a dry road (8; the
    paper's vehicle: 12); a wet road gives less: declare what yours delivers."""
    grade_min: float = 0.0
    """[1]: the steepest downhill, as rise over run (negative).  Gravity adds up to
    g * |grade_min| [m/s^2] to the car's acceleration (an upper bound: g sin(atan x) <= g x)."""
    grade_max: float = 0.0
    """[1]: the steepest uphill, as rise over run."""
    lead_brake_max: float = 0.0
    """[m/s^2]: the hardest the car ahead can brake, b_L; 0 (the default, the paper's
    world): no bound, the car ahead may stop dead at any moment (an accident ahead).  A
    bound credits the invariant with the car ahead's own stopping distance v_l^2 / (2
    b_L): while it brakes at most b_L, the point where it would stop never moves back
    (RSS's argument; obligation 5o), so the ego need only stop before that point.  It
    must be at least the ego's guaranteed braking rate ``safe.emergency_brake`` - g
    |grade_min|: a car ahead that brakes more gently than the ego lets a gap close before
    both stop, and the stopping points no longer tell (obligation 5p).  With a bound, the
    lead speed's error enters the safety decision (``examples/bounded_lead.toml``)."""


@dataclass(frozen=True)
class Config:
    """The whole configuration; every field has the paper's default."""

    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    safe: SafeConfig = field(default_factory=SafeConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    acc: ACCConfig = field(default_factory=ACCConfig)

    def replace(self, **sections: Mapping[str, Any]) -> Config:
        """A copy with some keys changed, e.g. ``cfg.replace(safe={"vmax_model": "ideal"})``.

        The copy is validated; use :func:`dataclasses.replace` to build an invalid
        configuration on purpose (the proofs' negative controls do).
        """
        changed = {
            name: dataclasses.replace(getattr(self, name), **dict(values))
            for name, values in sections.items()
        }
        return validate(dataclasses.replace(self, **changed))


_SECTIONS = {
    "vehicle": VehicleConfig,
    "control": ControlConfig,
    "safe": SafeConfig,
    "mpc": MPCConfig,
    "uncertainty": UncertaintyConfig,
    "acc": ACCConfig,
}


def _finite(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(key, f"must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(key, f"must be finite, got {number!r}")
    return number


def _positive(key: str, value: Any) -> float:
    number = _finite(key, value)
    if number <= 0.0:
        raise ConfigError(key, f"must be positive, got {number!r}")
    return number


def _non_negative(key: str, value: Any) -> float:
    number = _finite(key, value)
    if number < 0.0:
        raise ConfigError(key, f"must be >= 0, got {number!r}")
    return number


def _integer(key: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(key, f"must be an integer, got {value!r}")
    if value < minimum:
        raise ConfigError(key, f"must be at least {minimum}, got {value!r}")
    return value


def _choice(key: str, value: Any, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ConfigError(key, f"must be one of {', '.join(allowed)}; got {value!r}")
    return str(value)


def _numbers(key: str, value: Any) -> tuple[float, ...]:
    if isinstance(value, str | bytes) or not hasattr(value, "__iter__"):
        raise ConfigError(key, f"must be a list of numbers, got {value!r}")
    return tuple(_finite(f"{key}[{i}]", x) for i, x in enumerate(value))


def validate(config: Config) -> Config:
    """Check every key of ``config``; return it, or raise :class:`ConfigError`."""
    v, c, s, m = config.vehicle, config.control, config.safe, config.mpc
    tau = _positive("vehicle.actuator_lag", v.actuator_lag)
    veh_accel = _positive("vehicle.max_accel", v.max_accel)
    veh_brake = _positive("vehicle.max_brake", v.max_brake)
    _positive("control.period", c.period)
    _positive("control.tracking_gain", c.tracking_gain)
    _choice("control.decide", c.decide, DECIDE_PATHS)
    del tau

    levels = _numbers("safe.levels", s.levels)
    if len(levels) < 2:
        raise ConfigError("safe.levels", "needs at least two levels (0 and one more)")
    if levels[0] != 0.0:
        raise ConfigError("safe.levels", f"must start at 0 m/s, got {levels[0]!r}")
    for i in range(1, len(levels)):
        if levels[i] <= levels[i - 1]:
            raise ConfigError(
                "safe.levels",
                f"must be strictly increasing; level {i} ({levels[i]}) <= "
                f"level {i - 1} ({levels[i - 1]})",
            )
    # The limit checks below read alike but each names its own keys and says in its own
    # words which bound is crossed; a shared helper would flatten the messages users see.
    nominal_accel = _positive("safe.nominal_accel", s.nominal_accel)
    nominal_brake = _positive("safe.nominal_brake", s.nominal_brake)
    emergency = _positive("safe.emergency_brake", s.emergency_brake)
    if nominal_accel > veh_accel:
        raise ConfigError(
            "safe.nominal_accel",
            f"{nominal_accel} m/s^2 is above vehicle.max_accel ({veh_accel} m/s^2)",
        )
    if emergency > veh_brake:
        raise ConfigError(
            "safe.emergency_brake",
            f"{emergency} m/s^2 is above what the vehicle can brake "
            f"(vehicle.max_brake = {veh_brake} m/s^2)",
        )
    if nominal_brake > emergency:
        raise ConfigError(
            "safe.nominal_brake",
            f"{nominal_brake} m/s^2 is above safe.emergency_brake ({emergency} m/s^2)",
        )
    _choice("safe.vmax_model", s.vmax_model, VMAX_MODELS)
    _choice("safe.reading", s.reading, READINGS)

    _integer("mpc.horizon", m.horizon, 1)
    _positive("mpc.gap_target", m.gap_target)
    weights = _numbers("mpc.weights", m.weights)
    if len(weights) != 3:
        raise ConfigError("mpc.weights", f"needs 3 weights (gap, speed, accel), got {len(weights)}")
    for i, w in enumerate(weights):
        if w < 0.0:
            raise ConfigError(f"mpc.weights[{i}]", f"must be non-negative, got {w!r}")
    _positive("mpc.input_weight", m.input_weight)
    lo = _finite("mpc.min_accel", m.min_accel)
    hi = _finite("mpc.max_accel", m.max_accel)
    if lo >= hi:
        raise ConfigError("mpc.min_accel", f"must be below mpc.max_accel ({hi}), got {lo}")
    if lo < -veh_brake:
        raise ConfigError(
            "mpc.min_accel", f"{lo} m/s^2 is beyond vehicle.max_brake ({veh_brake} m/s^2)"
        )
    if hi > veh_accel:
        raise ConfigError(
            "mpc.max_accel", f"{hi} m/s^2 is above vehicle.max_accel ({veh_accel} m/s^2)"
        )
    vlo = _finite("mpc.min_speed", m.min_speed)
    vhi = _finite("mpc.max_speed", m.max_speed)
    if vlo < 0.0:
        raise ConfigError("mpc.min_speed", f"must be non-negative, got {vlo}")
    if vlo >= vhi:
        raise ConfigError("mpc.min_speed", f"must be below mpc.max_speed ({vhi}), got {vlo}")
    _choice("mpc.solver", m.solver, MPC_SOLVERS)
    _integer("mpc.max_iter", m.max_iter, 1)
    _positive("mpc.eps_abs", m.eps_abs)
    _positive("mpc.eps_rel", m.eps_rel)
    _integer("mpc.rho_interval", m.rho_interval, 1)
    _validate_uncertainty(config)
    for key, message in problems(config.acc, vhi, emergency):
        raise ConfigError(key, message)
    return config


def _validate_uncertainty(config: Config) -> None:
    u = config.uncertainty
    for name in ("latency", "gap_error", "ego_speed_error", "ego_accel_error", "lead_speed_error"):
        _non_negative(f"uncertainty.{name}", getattr(u, name))
    delivered = _positive("uncertainty.brake_min", u.brake_min)
    b = config.safe.emergency_brake
    if b > delivered:
        raise ConfigError(
            "safe.emergency_brake",
            f"{b} m/s^2 exceeds what the car is declared to deliver "
            f"(uncertainty.brake_min = {delivered} m/s^2)",
        )
    down = _finite("uncertainty.grade_min", u.grade_min)
    up = _finite("uncertainty.grade_max", u.grade_max)
    if down > 0.0:
        raise ConfigError("uncertainty.grade_min", f"must be <= 0 (a downhill), got {down!r}")
    if up < 0.0:
        raise ConfigError("uncertainty.grade_max", f"must be >= 0 (an uphill), got {up!r}")
    push = downhill_push(u)
    rates = (("safe.nominal_brake", config.safe.nominal_brake), ("safe.emergency_brake", b))
    for key, rate in rates:
        if rate <= push:
            raise ConfigError(
                "uncertainty.grade_min",
                f"a downhill of {-down:g} adds up to {push:.3g} m/s^2, as much as {key} = "
                f"{rate} m/s^2 brakes: the car could not stop",
            )
    lead = _non_negative("uncertainty.lead_brake_max", u.lead_brake_max)
    if 0.0 < lead < b - push:
        raise ConfigError(
            "uncertainty.lead_brake_max",
            f"{lead} m/s^2 is below the ego's guaranteed braking rate (safe.emergency_brake "
            f"{b} m/s^2 less the downhill's {push:.3g}): a car ahead braking more gently "
            "than the ego could still be caught up before both stop; declare at least "
            f"{b - push:.3g}, or 0 (the car ahead may stop dead)",
        )
    lo = _positive("uncertainty.actuator_lag_min", u.actuator_lag_min)
    hi = _positive("uncertainty.actuator_lag_max", u.actuator_lag_max)
    tau = config.vehicle.actuator_lag
    if lo > hi:
        raise ConfigError(
            "uncertainty.actuator_lag_min", f"{lo} s is above uncertainty.actuator_lag_max ({hi} s)"
        )
    if not lo <= tau <= hi:
        raise ConfigError(
            "uncertainty.actuator_lag_max" if tau > hi else "uncertainty.actuator_lag_min",
            f"the range [{lo}, {hi}] s must contain vehicle.actuator_lag = {tau} s "
            "(the MPC's model value)",
        )


GRAVITY = 9.80665
"""g [m/s^2]: standard gravity."""


def downhill_push(u: UncertaintyConfig) -> float:
    """[m/s^2]: the most the road's grade adds to the car's acceleration, g * |grade_min|."""
    return GRAVITY * max(-u.grade_min, 0.0)


def uphill_drag(u: UncertaintyConfig) -> float:
    """[m/s^2]: the most the road's grade takes from the car's acceleration, g * grade_max."""
    return GRAVITY * max(u.grade_max, 0.0)


def _like(default: Any, item: Any) -> Any:
    """``item`` with TOML integers made floats where the default is a float (or floats)."""

    def num(x: Any) -> Any:
        return float(x) if isinstance(x, int) and not isinstance(x, bool) else x

    if isinstance(item, list):
        item = tuple(item)
    if isinstance(default, float):
        return num(item)
    if isinstance(default, tuple) and isinstance(item, tuple):
        return tuple(num(x) for x in item)
    return item


def config_from_dict(data: Mapping[str, Any]) -> Config:
    """Build and validate a :class:`Config` from a TOML-shaped mapping.

    Missing keys take their defaults; unknown sections or keys are refused, so a typo
    never silently falls back to a default.
    """
    sections: dict[str, Any] = {}
    for name, value in data.items():
        if name not in _SECTIONS:
            raise ConfigError(name, f"unknown section; expected one of {', '.join(_SECTIONS)}")
        if not isinstance(value, Mapping):
            raise ConfigError(name, "must be a table of keys")
        cls = _SECTIONS[name]
        defaults = cls()
        known = {f.name for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, item in value.items():
            if key not in known:
                raise ConfigError(
                    f"{name}.{key}", f"unknown key; expected one of {', '.join(sorted(known))}"
                )
            kwargs[key] = _like(getattr(defaults, key), item)
        sections[name] = cls(**kwargs)
    return validate(Config(**sections))


def read_toml(path: str | Path) -> dict[str, Any]:
    """The tables of a TOML file; :class:`ConfigError` naming the file if it is not TOML.

    Raises :class:`FileNotFoundError` when ``path`` does not exist.
    """
    import tomllib  # here, not at the top: the defaults (the monitor, the proofs) read no file

    path = Path(path)
    with path.open("rb") as fh:
        try:
            return tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(str(path), f"is not valid TOML: {exc}") from exc


def load_config(path: str | Path) -> Config:
    """Read a TOML file and return the validated :class:`Config`.

    Raises :class:`ConfigError` for a malformed or inconsistent file (naming the key),
    and :class:`FileNotFoundError` when ``path`` does not exist.
    """
    return config_from_dict(read_toml(path))
