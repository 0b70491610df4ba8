"""What the wheel is built from (pyproject.toml): one top-level package, its data."""

from __future__ import annotations

import tomllib
from pathlib import Path

from setuptools import find_packages

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_only_safeacc_is_installed_at_the_top_level() -> None:
    find = PYPROJECT["tool"]["setuptools"]["packages"]["find"]
    packages = find_packages(str(ROOT), include=find["include"])
    assert {p.split(".")[0] for p in packages} == {"safeacc"}
    for sub in ("proofs", "monitor", "can_bridge", "data", "sim.batch"):
        assert f"safeacc.{sub}" in packages  # the linked folders too


def test_every_package_data_glob_finds_its_files() -> None:
    for package, globs in PYPROJECT["tool"]["setuptools"]["package-data"].items():
        folder = ROOT.joinpath(*package.split("."))
        for glob in globs:
            assert list(folder.glob(glob)), f"{package}: {glob} matches nothing"
    data = PYPROJECT["tool"]["setuptools"]["package-data"]["safeacc.data"]
    assert {"examples/*.toml", "drive_cycles/*.csv", "drive_cycles/README.md"} <= set(data)


def test_the_licences_ship() -> None:
    assert PYPROJECT["project"]["license"] == "Apache-2.0"
    for name in PYPROJECT["project"]["license-files"]:
        assert (ROOT / name).is_file()
    assert "Apache License" in (ROOT / "LICENSE").read_text()
