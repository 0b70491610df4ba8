"""The ``safeacc`` parser: cheap to build, its choices true to the modules, its bad-input
errors one line naming the file, with nothing overwritten."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from safeacc.cli import choices
from safeacc.cli.main import COMMANDS, build_parser, main

HEAVY = ("numpy", "scipy", "z3", "matplotlib", "ray", "can", "cantools", "osqp", "cma", "tqdm")
"""Top-level packages building the parser must not import (``safeacc --help`` < 1 s)."""


def _modules_after(code: str) -> set[str]:
    done = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys\nprint('\\n'.join(sys.modules))"],
        capture_output=True, text=True, check=True, timeout=120,
    )  # fmt: skip
    return set(done.stdout.split())


def test_building_the_parser_imports_no_command_work() -> None:
    loaded = _modules_after("from safeacc.cli.main import build_parser; build_parser()")
    assert not {m for m in loaded if m.split(".")[0] in HEAVY}
    work = {m for m in loaded if m.startswith("safeacc.") and not m.startswith("safeacc.cli")}
    # safeacc.learn.registration: the standard-library hook `import safeacc` installs
    # (the environment is registered once gymnasium is imported; nothing of it loads)
    light = {"safeacc.sim", "safeacc.sim.files", "safeacc.sim.jsonout"}
    assert work == light | {"safeacc.learn", "safeacc.learn.registration"}


def test_the_choices_are_the_modules_names() -> None:
    from safeacc.falsify import batch, campaign, families, worlds
    from safeacc.monitor import options
    from safeacc.sim import executors, scenarios, simulation

    assert tuple(simulation.CONTROLLERS) == choices.CONTROLLERS
    assert campaign.CONTROLLERS == choices.FALSIFIED
    assert tuple(families.FAMILIES) == choices.FAMILIES
    assert choices.BACKENDS == batch.BACKENDS
    assert choices.BATCHABLE == batch.BATCHABLE
    assert choices.BATCH_CHUNK == batch.BATCH_CHUNK
    assert choices.OBJECTIVES == campaign.OBJECTIVES
    assert choices.EXECUTORS == executors.KINDS
    assert choices.ADVANCED == options.ADVANCED
    assert choices.WORLDS == worlds.WORLDS
    assert choices.INITIAL_GAP == scenarios.INITIAL_GAP


def test_every_command_has_help(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    names = [c.__name__.rsplit(".", 1)[1].replace("_", "-") for c in COMMANDS]
    for name in names:
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([name, "--help"])
        assert exc.value.code == 0
        assert f"usage: safeacc {name}" in capsys.readouterr().out


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith("safeacc ") and len(out.split()) >= 2


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The one-line error ``argv`` gets (from argparse or from a handler), exit 2."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code  # type: ignore[assignment]
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


def test_config_naming_a_folder_or_a_binary_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _refused(["prove", "--config", str(tmp_path)], capsys)
    assert f"{tmp_path}: is a folder, not a TOML configuration" in err
    binary = tmp_path / "c.toml"
    binary.write_bytes(b"[a]\n\x00\x01")
    assert f"{binary}:2: a binary file" in _refused(["prove", "--config", str(binary)], capsys)
    err = _refused(["prove", "--config", "no-such-example"], capsys)
    assert "no such file, and no shipped example of that name" in err and "paper" in err


def test_a_shipped_example_by_name(tmp_path: Path) -> None:
    out = tmp_path / "proofs.json"
    assert main(["prove", "--config", "paper", "--only", "4a", "--json", str(out)]) == 0
    assert [r["number"] for r in json.loads(out.read_text())] == ["4a"]


def test_slow_adds_the_slow_obligations(tmp_path: Path) -> None:
    """``--slow`` proves D4b too (0.4 s on the paper's settings); without it D4b is not run."""
    out = tmp_path / "proofs.json"
    assert main(["prove", "--config", "paper", "--only", "D4", "--slow", "--json", str(out)]) == 0
    assert [(r["number"], r["status"]) for r in json.loads(out.read_text())] == [
        ("D4", "proved"), ("D4b", "proved"),
    ]  # fmt: skip
    assert main(["prove", "--config", "paper", "--only", "D4", "--json", str(out)]) == 0
    assert [r["number"] for r in json.loads(out.read_text())] == ["D4"]


def test_the_config_help_names_every_shipped_example() -> None:
    from importlib.resources import files as resources

    from safeacc.cli.common import CONFIG_HELP

    shipped = sorted(p.name[:-5] for p in (resources("safeacc.data") / "examples").iterdir()
                     if p.name.endswith(".toml"))  # fmt: skip
    listed = CONFIG_HELP.split("(")[1].split(";")[0].split(", ")
    assert listed == shipped


def test_out_naming_an_existing_file_is_left_alone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    taken = tmp_path / "taken"
    taken.write_text("keep me")
    for command in ("simulate", "evaluate", "falsify"):
        err = _refused([command, "--out", str(taken)], capsys)
        assert f"{taken}: exists and is not a folder (nothing was written)" in err
    err = _refused(["simulate", "--out", str(taken / "below")], capsys)
    assert f"{taken} is not a folder" in err
    err = _refused(["prove", "--json", str(tmp_path), "--only", "4a"], capsys)
    assert "is a folder, not a file name" in err
    assert taken.read_text() == "keep me"


def test_a_binary_or_huge_drive_cycle(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    binary = tmp_path / "cycle.csv"
    binary.write_bytes(bytes(range(256)) * 4)
    out = tmp_path / "out"
    argv = ["simulate", "--scenario", "csv", "--csv", str(binary), "--out", str(out)]
    assert f"{binary}:1: a binary file (a NUL byte)" in _refused(argv, capsys)
    huge = tmp_path / "huge.csv"
    with huge.open("w") as fh:
        fh.write("time_s,speed_mps\n")
        fh.writelines(f"{i},1.0\n" for i in range(2_000_000))
    argv = ["simulate", "--scenario", "csv", "--csv", str(huge), "--out", str(out)]
    assert "bytes, over the limit of 4,194,304 bytes" in _refused(argv, capsys)
    cycles = tmp_path / "cycles"
    cycles.mkdir()
    (cycles / "bad.csv").write_bytes(b"\x89PNG\r\n\x1a\n\x00")
    argv = ["evaluate", "--cycles", str(cycles), "--out", str(out)]
    assert f"{cycles / 'bad.csv'}:3: a binary file" in _refused(argv, capsys)
    assert not out.exists()


def test_bad_numbers_and_folders(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert "--workers: must be at least 1, got 0" in _refused(
        ["evaluate", "--workers", "0"], capsys
    )
    assert "--worst: expected an integer, got 'x'" in _refused(["falsify", "--worst", "x"], capsys)
    missing = tmp_path / "nothing"
    assert f"{missing}: no such folder" in _refused(["falsify", "--cycles", str(missing)], capsys)


def test_a_bad_executor_flag_leaves_no_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "results"
    err = _refused(["evaluate", "--address", "x", "--no-cycles", "--out", str(out)], capsys)
    assert "--address is for --executor ray only" in err
    assert not out.exists()


def test_world_inside_from_the_flags_is_the_declared_worst_world() -> None:
    """``--world inside`` is :meth:`World.inside`: the direction-dependent lag and the
    road (steepest downhill, tyres at brake_min) too; ``--true-lag`` makes it constant."""
    from safeacc.cli.common import world_from_args
    from safeacc.core.config import load_config
    from safeacc.sim.world import World
    from tests.conftest import REPO_ROOT

    config = load_config(REPO_ROOT / "examples" / "realistic_brakes.toml")
    args = build_parser().parse_args(["simulate", "--world", "inside"])
    assert world_from_args(args, config) == World.inside(config)
    args = build_parser().parse_args(["simulate", "--world", "inside", "--true-lag", "0.4"])
    w = world_from_args(args, config)
    assert w.lag is None and w.actuator_lag == 0.4 and w.road == World.inside(config).road
