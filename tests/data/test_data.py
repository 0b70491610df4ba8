"""The data shipped inside the package (safeacc.data)."""

from __future__ import annotations

from pathlib import Path

from safeacc import data
from safeacc.core.config import load_config
from safeacc.sim.scenarios import from_csv

REPO = Path(__file__).resolve().parents[2]


def test_the_drive_cycles_and_their_attribution() -> None:
    folder = data.drive_cycles()
    cycles = sorted(folder.glob("*.csv"))
    assert len(cycles) == 55
    readme = (folder / "README.md").read_text()
    assert "Apache License 2.0" in readme and "FASTSim" in readme
    assert "safeacc/data/drive_cycles" in (REPO / "NOTICE").read_text()
    for path in cycles:
        assert from_csv(path).duration > 0.0


def test_the_examples_are_the_repository_examples() -> None:
    shipped = data.examples()
    assert sorted(shipped) == sorted(p.stem for p in (REPO / "examples").glob("*.toml"))
    for name, path in shipped.items():
        assert path.read_bytes() == (REPO / "examples" / f"{name}.toml").read_bytes()
        load_config(path)
    assert data.example("paper") == data.example("paper.toml") == shipped["paper"]
    assert data.example("nonesuch") is None
    assert data.example("../examples/paper") is None
