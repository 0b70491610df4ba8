"""The runtime monitor's own settings (``[monitor]`` of the TOML file) and their loading.

Every key, its unit and its default::

    [monitor]
    advanced = "mpc"            # "mpc": the built-in MPC (own process); "can": AdvancedCommand
                                #    "learned": the learned policy (own process, as the MPC)
    mpc_budget = 0.03           # s, deadline of the advanced proposal after the tick
    send_budget = 0.04          # s, tick -> SpeedCommand handed to the bus (measured)
    actuation_delay = 0.01      # s, vehicle: SpeedCommand on the bus -> applied by the actuator
    command_timeout = 0.11      # s, vehicle: no valid SpeedCommand for this long -> brake at b
                                #    (default: control.period + 0.01)
    clock_error = 0.0005        # s, bound on |senders' time base - the monitor's clock|
    sensor_range = 150.0        # m, LeadObject Valid = 0 means "no object within this range"
    relative_speed_error = 0.3  # m/s, bound on the error of LeadObject.RelativeSpeed
                                #    (default: lead_speed_error - ego_speed_error)
    lead_max_accel = 8.0        # m/s^2, plausibility: the lead's largest acceleration
    lead_max_brake = 12.0       # m/s^2, plausibility: the lead's largest deceleration
    stale_periods = 3           # periods without a new input before a *Stale fault bit
    advanced_restart = 1.0      # s, an MPC worker busy this long is restarted
    barrier_timeout = 5.0       # s, lock-step only: longest wait for the period's frames
    history = 100000            # periods of PeriodRecord kept in memory
    profile = "e2e"             # "e2e", or "secoc": LeadObject/EgoState need a SecOC MAC frame
    key_file = "key.hex"        # secoc: the AES key, one line of hex digits (never logged)
    sender_window = 1.0         # s, two frames of a second sender within it: FaultSender
    recovery = 2.0              # s, FaultSender clears after this long without evidence
    second_lead = false         # a second range source (LeadCamera) is cross-checked
    second_gap_error = 0.5      # m, its Distance error (default: uncertainty.gap_error)
    second_relative_speed_error = 0.3  # m/s, its RelativeSpeed error (default: as the radar's)
    standby = false             # hot standby: decide every period, send only once the
                                #    primary's SpeedCommand stops (safeacc.monitor.standby)
    standby_delay = 0.01        # s, its tick after the primary's command is due: a later
                                #    one is taken over (default: command_timeout -
                                #    control.period, at most half a period)

**The latency budget.**  The decision (``safeacc.core.hybrid.decide``) assumes every
measurement reaches the actuator, as a request computed from it, within
``uncertainty.latency`` L of its sampling.  The monitor splits L into the age of a frame at
the tick (from its ``SampleTime``, whose clock may be off by ``clock_error``) and the
fixed path after the tick::

    path = send_budget + actuation_delay + (command_timeout - control.period)

(the last term: the vehicle keeps a request up to ``command_timeout`` after its arrival,
not just one period, when the next one is lost).  A frame that is older at the tick than
``L - clock_error - path`` is used with ``age`` = its excess, and the decision moves the
bounds forward by it (``safeacc.core.uncertainty.propagate``, obligation 7a; the accounting is
obligation 9b).  ``clock_error + path`` > L is refused: no frame would ever be on time.
With the defaults that is 60.5 ms, so a frame may be 39.5 ms old at the tick.

**Declared errors and the DBC.**  The monitor passes the frames' values to the decision as
they are; the decision honours the declared ``[uncertainty]`` errors.  A value on the bus
cannot be more exact than its DBC quantisation, so the monitor refuses to start (naming
the key) when ``uncertainty.gap_error``, ``ego_speed_error`` or ``ego_accel_error`` is
below half the DBC resolution of Distance, Speed or Accel, when ``relative_speed_error``
is below half that of RelativeSpeed, or when ``uncertainty.lead_speed_error`` is below
``ego_speed_error + relative_speed_error``.  On the bus the lead speed is Speed +
RelativeSpeed: the radar measures the relative speed, so the declared lead-speed error
is the sum of the ego's and the radar's; by default the radar's is what the declared
values leave, ``lead_speed_error - ego_speed_error``.

The plausibility thresholds (:mod:`safeacc.monitor.plausibility`) are derived from the declared
errors and lag range, ``relative_speed_error`` and the lead's acceleration class; the rest
of the file is the ordinary :mod:`safeacc.core.config` configuration.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from safeacc.can_bridge.dbc import signal
from safeacc.core.config import Config, ConfigError, config_from_dict, read_toml

if TYPE_CHECKING:
    from safeacc.can_bridge.secoc import Authenticator

ADVANCED = ("mpc", "can", "learned")
PROFILES = ("e2e", "secoc")
"""Input protection: E2E Profile 2 with the freshness epoch under the CRC, or that and a
SecOC MAC (:mod:`safeacc.can_bridge.secoc`)."""
COMMAND_JITTER = 0.01
"""[s]: the default command timeout is one control period plus this."""


def sensor_range_max() -> float:
    """[m]: the largest Distance the DBC carries (read when options are validated, so
    importing this module parses no DBC: :mod:`safeacc.can_bridge.dbc`)."""
    return float(signal("LeadObject", "Distance").maximum)


def half_step(message: str, name: str) -> float:
    """Half the DBC resolution of a signal: the smallest possible error of its value."""
    return signal(message, name).scale / 2.0


@dataclass(frozen=True)
class MonitorOptions:
    """Settings of :class:`monitor.Monitor` (SI units; see the module docstring)."""

    advanced: str = "mpc"
    """"mpc" (built-in MPC in a worker process), "can" (``AdvancedCommand`` frames) or
    "learned" (:class:`safeacc.control.learned.LearnedAdvanced` in the MPC's worker)."""
    mpc_budget: float = 0.03
    """[s]: the advanced proposal must be back this long after the tick, else the period
    goes without it (FaultMpc)."""
    send_budget: float = 0.04
    """[s]: bound on tick -> SpeedCommand handed to the bus; measured every period on the
    wall clock, FaultLatency when exceeded."""
    actuation_delay: float = 0.01
    """[s]: vehicle side: bound on SpeedCommand handed to the bus -> applied."""
    command_timeout: float | None = None
    """[s]: vehicle side: with no valid SpeedCommand for this long after the last, the
    vehicle brakes at safe.emergency_brake (the DBC's vehicle contract); ``None`` means
    ``control.period`` + 10 ms (one period plus the jitter of its arrival)."""
    clock_error: float = 0.0005
    """[s]: bound on the difference of the senders' time base and the monitor's clock."""
    sensor_range: float = 150.0
    """[m]: LeadObject Valid = 0 means no object within this distance (an empty road)."""
    relative_speed_error: float | None = None
    """[m/s]: bound on |RelativeSpeed - true lead speed + true ego speed|; ``None`` means
    ``uncertainty.lead_speed_error - uncertainty.ego_speed_error``."""
    lead_max_accel: float = 8.0
    """[m/s^2]: the lead's largest acceleration (plausibility class between two frames)."""
    lead_max_brake: float = 12.0
    """[m/s^2]: the lead's largest deceleration (plausibility; a harder stop is an
    isolated event, taken on the safe side, see :mod:`safeacc.monitor.plausibility`)."""
    stale_periods: int = 3
    """Control periods after which an input without a newer frame sets FaultLeadStale /
    FaultEgoStale / FaultAdvancedStale (and an AdvancedCommand is no longer used)."""
    advanced_restart: float = 1.0
    """[s]: an MPC worker still busy with one request after this long is restarted."""
    barrier_timeout: float = 5.0
    """[s]: lock-step only; longest wait for the frames of a period before running it."""
    history: int = 100_000
    """Number of :class:`safeacc.monitor.loop.PeriodRecord` kept (oldest dropped first)."""
    profile: str = "e2e"
    """"e2e" or "secoc" (:data:`PROFILES`): under "secoc" every LeadObject and EgoState
    needs a MAC frame that verifies with the key of ``key_file``."""
    key_file: str | None = None
    """The SecOC key file (one line of 32, 48 or 64 hex digits); required by "secoc"."""
    sender_window: float = 1.0
    """[s]: two frames of a second sender on one id within this long set FaultSender."""
    recovery: float = 2.0
    """[s]: FaultSender (and the other faults that hold) clear after this long without
    new evidence (hysteresis)."""

    second_lead: bool = False
    """A second, independent range source (``LeadCamera``) is cross-checked against
    LeadObject (:meth:`safeacc.monitor.loop.Monitor` step 2)."""
    second_gap_error: float | None = None
    """[m]: bound on the second source's Distance error; None: ``uncertainty.gap_error``."""
    second_relative_speed_error: float | None = None
    """[m/s]: bound on its RelativeSpeed error; None: the radar's (:meth:`rel_error`)."""

    standby: bool = False
    """Run as the hot standby of another monitor (:mod:`safeacc.monitor.standby`): decide
    every period, ticking a period and :meth:`standby_phase` after the primary's commands,
    send nothing while they come, take over at the first tick without one since the last."""
    standby_delay: float | None = None
    """[s]: a standby's phase after the primary's expected command: a primary command
    later than this is taken over (:meth:`standby_phase`); None: the vehicle's jitter
    allowance ``command_timeout - control.period``, at most half a period."""

    def second_errors(self, config: Config) -> tuple[float, float]:
        """[m], [m/s]: the second source's Distance and RelativeSpeed error bounds."""
        gap = (
            config.uncertainty.gap_error
            if self.second_gap_error is None
            else (self.second_gap_error)
        )
        rel = (
            self.rel_error(config)
            if self.second_relative_speed_error is None
            else (self.second_relative_speed_error)
        )
        return gap, rel

    def authenticator(self) -> Authenticator | None:
        """The SecOC profile's authenticator (the key read from ``key_file``), or None.

        Raises:
            ConfigError: the key file cannot be used (``monitor.key_file``).
        """
        if self.profile != "secoc":
            return None
        from safeacc.can_bridge.secoc import Authenticator, KeyFileError, load_key

        try:
            return Authenticator(load_key(self.key_file or ""))
        except KeyFileError as exc:
            raise ConfigError("monitor.key_file", str(exc)) from None

    def rel_error(self, config: Config) -> float:
        """[m/s]: the RelativeSpeed error bound for ``config``."""
        if self.relative_speed_error is None:
            u = config.uncertainty
            return u.lead_speed_error - u.ego_speed_error
        return self.relative_speed_error

    def timeout(self, config: Config) -> float:
        """[s]: the vehicle's command timeout for ``config``'s control period."""
        if self.command_timeout is None:
            return config.control.period + COMMAND_JITTER
        return self.command_timeout

    def standby_phase(self, config: Config) -> float:
        """[s]: how long after the primary's next SpeedCommand is due (a period after the
        last) a hot standby ticks (:mod:`safeacc.monitor.standby`): ``standby_delay``, by
        default the vehicle's jitter allowance ``command_timeout - control.period``, at
        most half a period: the tick comes when the vehicle would stop waiting, and once
        a period.  A longer delay takes a late primary over less often; the vehicle then
        brakes for longer before the standby's command (beyond its allowance)."""
        if self.standby_delay is not None:
            return self.standby_delay
        period = config.control.period
        return min(self.timeout(config) - period, 0.5 * period)

    def path(self, config: Config) -> float:
        """[s]: the fixed part of the latency after the tick (module docstring)."""
        return (
            self.send_budget + self.actuation_delay + (self.timeout(config) - config.control.period)
        )

    def allowance(self, config: Config) -> float:
        """[s]: how old a frame may be at the tick without being moved forward."""
        return config.uncertainty.latency - self.clock_error - self.path(config)


_POSITIVE = (
    "mpc_budget",
    "send_budget",
    "sensor_range",
    "lead_max_accel",
    "lead_max_brake",
    "advanced_restart",
    "barrier_timeout",
    "sender_window",
    "recovery",
)
_NON_NEGATIVE = ("actuation_delay", "clock_error")


def validate_options(options: MonitorOptions, config: Config) -> MonitorOptions:
    """Check ``options`` against ``config``; return them or raise :class:`ConfigError`.

    The key in the error is ``monitor.<name>``, or ``uncertainty.<name>`` for a declared
    error the bus cannot honour.
    """
    if options.advanced not in ADVANCED:
        raise ConfigError(
            "monitor.advanced", f"must be one of {', '.join(ADVANCED)}; got {options.advanced!r}"
        )
    if options.profile not in PROFILES:
        raise ConfigError(
            "monitor.profile", f"must be one of {', '.join(PROFILES)}; got {options.profile!r}"
        )
    if options.profile == "secoc" and not options.key_file:
        raise ConfigError("monitor.key_file", "the secoc profile needs a key file")
    if not isinstance(options.standby, bool):
        raise ConfigError("monitor.standby", f"must be true or false, got {options.standby!r}")
    if not isinstance(options.second_lead, bool):
        raise ConfigError(
            "monitor.second_lead", f"must be true or false, got {options.second_lead!r}"
        )
    for name in ("second_gap_error", "second_relative_speed_error"):
        value = getattr(options, name)
        if value is not None and not _positive_number(value):
            raise ConfigError(f"monitor.{name}", f"must be positive, got {value!r}")
    if options.key_file is not None and not isinstance(options.key_file, str):
        raise ConfigError("monitor.key_file", f"must be a path, got {options.key_file!r}")
    for name in ("stale_periods", "history"):
        value = getattr(options, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"monitor.{name}", f"must be an integer >= 1, got {value!r}")
    for name in _POSITIVE:
        value = getattr(options, name)
        if not _positive_number(value):
            raise ConfigError(f"monitor.{name}", f"must be positive, got {value!r}")
    for name in _NON_NEGATIVE:
        value = getattr(options, name)
        if not _number(value) or value < 0.0:
            raise ConfigError(f"monitor.{name}", f"must be >= 0, got {value!r}")
    period = config.control.period
    if options.mpc_budget >= options.send_budget:
        raise ConfigError(
            "monitor.mpc_budget",
            f"{options.mpc_budget} s leaves no time to decide and send within "
            f"monitor.send_budget = {options.send_budget} s",
        )
    if options.send_budget >= period:
        raise ConfigError(
            "monitor.send_budget", f"must be below control.period = {period} s, got "
            f"{options.send_budget}",
        )  # fmt: skip
    timeout = options.timeout(config)
    if not _number(timeout) or timeout < period:
        raise ConfigError(
            "monitor.command_timeout",
            f"{timeout!r} s is below control.period = {period} s: the vehicle would brake "
            "between two commands",
        )
    delay = options.standby_delay
    if delay is not None and not (_number(delay) and 0.0 < delay < period):
        raise ConfigError(
            "monitor.standby_delay",
            f"must be above 0 and below control.period = {period} s, got {delay!r}",
        )
    if options.standby and delay is None and not timeout > period:
        raise ConfigError(
            "monitor.command_timeout",
            f"{timeout!r} s leaves a hot standby no time to tick after the primary's "
            f"commands: it must exceed control.period = {period} s (or set "
            "monitor.standby_delay)",
        )
    most = sensor_range_max()
    if options.sensor_range > most:
        raise ConfigError(
            "monitor.sensor_range",
            f"{options.sensor_range} m is beyond what LeadObject.Distance carries ({most} m)",
        )
    if options.allowance(config) < 0.0:
        need = options.clock_error + options.path(config)
        raise ConfigError(
            "uncertainty.latency",
            f"{config.uncertainty.latency} s is below what the monitor needs after a sample "
            f"even for a frame of age 0, {need:.3f} s = clock_error + send_budget + "
            "actuation_delay + (command_timeout - control.period)",
        )
    _check_declared_errors(options, config)
    return options


def _check_declared_errors(options: MonitorOptions, config: Config) -> None:
    u = config.uncertainty
    for key, value, message, name in (
        ("uncertainty.gap_error", u.gap_error, "LeadObject", "Distance"),
        ("uncertainty.ego_speed_error", u.ego_speed_error, "EgoState", "Speed"),
        ("uncertainty.ego_accel_error", u.ego_accel_error, "EgoState", "Accel"),
    ):
        least = half_step(message, name)
        if value < least:
            raise ConfigError(
                key,
                f"{value} is below half the DBC resolution of {message}.{name} ({least}): "
                "a value on the bus cannot be that exact",
            )
    rel = options.rel_error(config)
    least = half_step("LeadObject", "RelativeSpeed")
    if not _number(rel) or rel < least:
        key = "monitor.relative_speed_error"
        if options.relative_speed_error is None:
            key = "uncertainty.lead_speed_error"
        raise ConfigError(
            key,
            f"leaves {rel!r} m/s for RelativeSpeed (lead_speed_error - ego_speed_error "
            f"unless monitor.relative_speed_error is set), below half its DBC resolution "
            f"({least}): a value on the bus cannot be that exact",
        )
    least = u.ego_speed_error + rel
    if u.lead_speed_error < least - 1e-12:
        raise ConfigError(
            "uncertainty.lead_speed_error",
            f"{u.lead_speed_error} m/s is below uncertainty.ego_speed_error + "
            f"monitor.relative_speed_error = {least:g} m/s: the lead speed is Speed + "
            "RelativeSpeed",
        )


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _positive_number(value: Any) -> bool:
    return _number(value) and value > 0.0


def options_from_dict(data: Mapping[str, Any], config: Config) -> MonitorOptions:
    """Build and validate :class:`MonitorOptions` from the ``[monitor]`` table.

    Unknown keys are refused (:class:`ConfigError` naming the key), so a typo never falls
    back to a default silently.  TOML integers are accepted where a float is expected.
    """
    known = {f.name: f for f in fields(MonitorOptions)}
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            raise ConfigError(
                f"monitor.{key}", f"unknown key; expected one of {', '.join(sorted(known))}"
            )
        default = known[key].default
        floating = isinstance(default, float) or key in (
            "command_timeout",
            "standby_delay",
            "relative_speed_error",
            "second_gap_error",
            "second_relative_speed_error",
        )
        if floating and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        values[key] = value
    return validate_options(MonitorOptions(**values), config)


def load(path: str | Path | None) -> tuple[Config, MonitorOptions]:
    """The safeacc configuration and the monitor options of a TOML file (defaults if None).

    Raises :class:`ConfigError` (malformed file, unknown or invalid key) and
    :class:`FileNotFoundError`.
    """
    if path is None:
        config = Config()
        return config, validate_options(MonitorOptions(), config)
    data = read_toml(path)
    section = data.pop("monitor", {})
    if not isinstance(section, Mapping):
        raise ConfigError("monitor", "must be a table of keys")
    config = config_from_dict(data)
    key = section.get("key_file")
    if isinstance(key, str) and key and not Path(key).is_absolute():
        section = {**section, "key_file": str(Path(path).parent / key)}  # beside the file
    return config, options_from_dict(section, config)
