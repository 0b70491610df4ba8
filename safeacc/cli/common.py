"""What the ``safeacc`` commands share: the configuration, scenario, world and bus flags,
and the checks of the files they name.

Building the parser imports the standard library and :mod:`safeacc.cli.choices` only;
the scenarios, the world, python-can and the MPC are imported inside the functions that
use them, so ``safeacc --help`` stays fast (``tests/cli/test_parser.py``).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from safeacc.cli import choices
from safeacc.sim import files

if TYPE_CHECKING:
    from safeacc.core.config import Config
    from safeacc.sim.scenarios import Scenario
    from safeacc.sim.world import World

LOG_FORMAT = "ts=%(asctime)s level=%(levelname)s logger=%(name)s %(message)s"
MAX_CONFIG_BYTES = files.MIB
"""The largest configuration file read (the examples are 1-3 kB)."""
CONFIG_HELP = (
    "TOML configuration: a file, or the name of a shipped example (acc, bounded_lead, "
    "fast, fine_levels, paper, realistic_brakes, relative_reading; paper is the paper's "
    "idealisation, fast the compiled paths). Default: the built-in defaults, with the "
    "declared uncertainty"
)
"""The ``--config`` help of every command."""


def _checked(check: Callable[[Path], Path]) -> Callable[[str], Path]:
    """An argparse ``type`` running ``check``: its :class:`safeacc.sim.files.InputError`
    becomes the parser's one-line error."""

    def convert(text: str) -> Path:
        try:
            return check(Path(text))
        except files.InputError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def _config_file(path: Path) -> Path:
    """``path`` if it names a readable configuration file, else the shipped example of
    that name (:func:`safeacc.data.example`)."""
    if not path.exists():
        from safeacc import data

        shipped = data.example(str(path))
        if shipped is not None:
            return shipped
        raise files.InputError(
            f"{path}: no such file, and no shipped example of that name (the examples: "
            f"{', '.join(data.examples())})"
        )
    files.read_text(path, "a TOML configuration", MAX_CONFIG_BYTES)
    return path


config_file = _checked(_config_file)
"""The ``type`` of ``--config``."""
output_folder = _checked(files.check_output_folder)
"""The ``type`` of ``--out FOLDER``: refuses an existing file (left as it is)."""
output_file = _checked(files.check_output_file)
"""The ``type`` of an output file flag (``prove --json OUT``)."""


def input_folder(text: str) -> Path:
    """The ``type`` of a folder to read (``--cycles``)."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{path}: no such folder")
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path}: is not a folder")
    return path


def count(minimum: int) -> Callable[[str], int]:
    """The ``type`` of an integer flag of at least ``minimum`` (``--n``, ``--workers``)."""

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    return convert


def add_config_flag(p: argparse.ArgumentParser, help: str = CONFIG_HELP) -> None:
    """``--config FILE|EXAMPLE`` (:func:`config_file`)."""
    p.add_argument("--config", type=config_file, metavar="FILE|EXAMPLE", help=help)


def config_from_args(args: argparse.Namespace) -> Config:
    """``--config FILE``, or the built-in defaults."""
    from safeacc.core.config import Config, load_config

    return load_config(args.config) if args.config else Config()


def add_scenario_flags(p: argparse.ArgumentParser) -> None:
    """The scenario flags shared by ``simulate`` and ``bus-sim``."""
    g = p.add_argument_group("scenario")
    g.add_argument(
        "--scenario", choices=("sinusoid", "sudden-brake", "csv"), default="sudden-brake"
    )
    g.add_argument("--amplitude", type=float, default=12.0, help="A [m/s] (default 12)")
    g.add_argument("--period", type=float, default=30.0, help="T [s] (default 30)")
    g.add_argument("--brake-rate", type=float, default=12.0, help="[m/s^2] (default 12)")
    g.add_argument("--brake-time", type=float, default=None, help="[s] (default 1.25 T)")
    g.add_argument("--duration", type=float, default=None, help="[s] (scenario default)")
    g.add_argument(
        "--csv", type=Path, help="lead speed profile (time_s,speed_mps) for --scenario csv"
    )  # checked by safeacc.sim.scenarios.from_csv: bounded, errors name the file and line
    g.add_argument(
        "--instant-stop",
        type=float,
        default=None,
        metavar="T",
        help="the lead stops dead at T seconds (an accident)",
    )
    g.add_argument(
        "--initial-gap", type=float, default=choices.INITIAL_GAP,
        help=f"[m] (default {choices.INITIAL_GAP:g})",
    )  # fmt: skip
    g.add_argument("--initial-speed", type=float, default=0.0, help="ego speed at start [m/s]")
    g.add_argument(
        "--scenario-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="replay a scenario file of safeacc falsify (overrides the flags above)",
    )


def add_world_flags(p: argparse.ArgumentParser) -> None:
    """The flags of the simulated world (what differs from the controller's model), shared
    by ``simulate`` and ``bus-sim`` (:mod:`safeacc.sim.world`)."""
    g = p.add_argument_group("world (default: the controller's model itself)")
    g.add_argument(
        "--world", choices=("model", "inside"), default="model",
        help="'inside': the worst world the declared [uncertainty] admits (every error "
        "biased at its bound, the lag applying at the fastest and releasing at the slowest "
        "declared, the full latency, the steepest downhill, tyres at brake_min); flags below "
        "override it (--true-lag: a constant lag)",
    )  # fmt: skip
    g.add_argument("--true-lag", type=float, default=None, help="true actuator lag tau [s]")
    g.add_argument("--latency", type=float, default=None, help="sample -> actuator delay [s]")
    g.add_argument("--latency-model", choices=("fixed", "random"), default=None)
    g.add_argument(
        "--sensor-error", choices=("none", "uniform", "bias", "adversarial"), default=None,
        help="kind of the measurement error (bounds below)",
    )  # fmt: skip
    g.add_argument("--gap-error", type=float, default=None, help="[m]")
    g.add_argument("--speed-error", type=float, default=None, help="ego speed [m/s]")
    g.add_argument("--accel-error", type=float, default=None, help="ego accel [m/s^2]")
    g.add_argument("--lead-speed-error", type=float, default=None, help="[m/s]")
    g.add_argument("--world-seed", type=int, default=0, help="seed of noise and delays")


def world_from_args(args: argparse.Namespace, config: Config) -> World:
    """The world the flags of :func:`add_world_flags` describe; ``ScenarioError`` names a
    bad value."""
    from safeacc.sim.scenarios import ScenarioError
    from safeacc.sim.world import SensorError, World

    base = World.inside(config) if args.world == "inside" else World()
    s = base.sensor
    sensor = {
        "kind": args.sensor_error if args.sensor_error is not None else s.kind,
        "gap": args.gap_error if args.gap_error is not None else s.gap,
        "ego_speed": args.speed_error if args.speed_error is not None else s.ego_speed,
        "ego_accel": args.accel_error if args.accel_error is not None else s.ego_accel,
        "lead_speed": args.lead_speed_error if args.lead_speed_error is not None else s.lead_speed,
        "seed": args.world_seed,
    }
    try:
        constant = args.true_lag is not None
        return World(
            actuator_lag=args.true_lag if constant else base.actuator_lag,
            lag=None if constant else base.lag,  # inside: the direction-dependent lag
            road=base.road,
            latency=args.latency if args.latency is not None else base.latency,
            latency_model=args.latency_model or base.latency_model,
            latency_seed=args.world_seed,
            sensor=SensorError(**sensor),
        )
    except ValueError as exc:
        raise ScenarioError(f"world: {exc}") from None


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario the flags of :func:`add_scenario_flags` describe."""
    from safeacc.sim import scenarios
    from safeacc.sim.scenarios import ScenarioError

    if args.scenario_file is not None:
        from safeacc.falsify.report import read_scenario_file

        return read_scenario_file(args.scenario_file).spec.scenario()
    start = {"initial_gap": args.initial_gap, "initial_ego_speed": args.initial_speed}
    if args.scenario == "sinusoid":
        extra = {"duration": args.duration} if args.duration else {}
        sc: Scenario = scenarios.sinusoid(args.amplitude, args.period, **extra, **start)
    elif args.scenario == "sudden-brake":
        sc = scenarios.sudden_brake(
            args.amplitude,
            args.period,
            args.brake_rate,
            args.brake_time,
            duration=args.duration,
            **start,
        )
    else:
        if args.csv is None:
            raise ScenarioError("--scenario csv needs --csv PATH")
        sc = scenarios.from_csv(args.csv, **start)
    if args.instant_stop is not None:
        sc = scenarios.with_instant_stop(sc, args.instant_stop)
    return sc


def format_metrics(m: dict[str, object]) -> str:
    """One line per metric, for the terminal."""
    lines = []
    for k, v in m.items():
        if isinstance(v, dict):
            v = ", ".join(f"{a} {b:.1%}" for a, b in v.items())
        elif isinstance(v, float):
            v = f"{v:.3f}"
        lines.append(f"  {k:22s} {v}")
    return "\n".join(lines)


def bus_flags(p: argparse.ArgumentParser) -> None:
    """The bus, configuration and logging flags of ``monitor`` and ``bus-sim``."""
    g = p.add_argument_group("CAN bus (python-can conventions; unset: can.rc, CAN_* env, files)")
    g.add_argument("--interface", help="python-can interface, e.g. socketcan, virtual")
    g.add_argument("--channel", help="channel, e.g. vcan0")
    g.add_argument("--bitrate", type=int, default=None, help="[bit/s]")
    add_config_flag(
        p,
        "TOML configuration (a file or a shipped example's name), with an optional [monitor] table",
    )
    p.add_argument(
        "--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="DEBUG logs one line per period",
    )  # fmt: skip


def mpc_fault_flag(p: argparse.ArgumentParser) -> None:
    """``--mpc-fault`` of ``monitor`` and ``bus-sim``."""
    p.add_argument(
        "--mpc-fault", action="append", default=[], metavar="KIND[=S][:FIRST[:LAST]]",
        help="make the monitor's MPC misbehave on calls FIRST..LAST (safeacc.monitor.faults: "
        "mpc-slow, mpc-hang, mpc-gil, mpc-fail, mpc-raise), repeatable",
    )  # fmt: skip


def solver_factory(
    args: argparse.Namespace, config: Any, advanced: str = "mpc", acc: bool = False
) -> Any:
    """The monitor's solver factory (the MPC, or the learned policy for ``advanced`` =
    "learned") with the ``--mpc-fault`` wrappers (ValueError if bad); with ``acc`` on the
    ACC's MPC configuration (the driver's references, safeacc.monitor.driver)."""
    from safeacc.monitor.advanced import default_factory
    from safeacc.monitor.faults import parse_solver

    if acc:
        from safeacc.monitor.driver import acc_mpc_config

        config = acc_mpc_config(config)
    factory: Any = default_factory(advanced, config)
    for spec in args.mpc_fault:
        factory = parse_solver(spec, factory)
    return factory


def setup_logging(level: str) -> None:
    """Structured log lines (:data:`LOG_FORMAT`) on stderr at ``level``."""
    logging.basicConfig(level=level, format=LOG_FORMAT, stream=sys.stderr, force=True)


def open_bus_or_none(args: argparse.Namespace, command: str, **kwargs: Any) -> Any:
    """The bus (``kwargs`` to ``can.Bus``, e.g. ``can_filters``), or None after printing
    why it cannot be opened."""
    from safeacc.can_bridge import BusError, open_bus

    try:
        return open_bus(args.interface, args.channel, args.bitrate, **kwargs)
    except BusError as exc:
        print(f"safeacc {command}: error: {exc}", file=sys.stderr)
        return None
