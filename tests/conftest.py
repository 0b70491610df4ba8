"""Shared test set-up: hypothesis profiles, the drive-cycles folder, the paper's brakes.

Hypothesis profiles, chosen with the environment variable ``HYPOTHESIS_PROFILE``:

* ``default`` (used when the variable is unset): few examples, derandomized, so a local
  run is fast and repeats exactly;
* ``ci``: many more examples (still derandomized, so a CI failure reproduces locally with
  ``HYPOTHESIS_PROFILE=ci``).

The drive cycles (lead speed profiles, ``time_s,speed_mps``) live outside the repository
in ``../shared/data/drive-cycles`` relative to the repository root; the environment
variable ``SAFEACC_DRIVE_CYCLES`` points elsewhere.  Tests that need them take the
``drive_cycles`` fixture and are skipped, with the reason, when the folder is absent.
The data is never copied into the repository.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from safeacc.core.config import Config

REPO_ROOT = Path(__file__).resolve().parent.parent

PAPER_BRAKES = Config().replace(
    vehicle={"max_brake": 12.0}, safe={"emergency_brake": 12.0}, uncertainty={"brake_min": 12.0}
)
"""The defaults with the paper's vehicle (brakes at 12 m/s^2 delivered, section 2.3) in the
declared world: the defaults until 2026-12-24, for tests whose scenarios and figures are
built around the paper's brakes (the defaults now declare a car's, 8 m/s^2)."""

settings.register_profile(
    "default",
    max_examples=40,
    derandomize=True,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("ci", parent=settings.get_profile("default"), max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


def drive_cycles_dir() -> Path:
    """The drive-cycles folder: ``$SAFEACC_DRIVE_CYCLES``, else the 55 cycles the package
    ships (``safeacc/data/drive_cycles``, copied from ``../shared/data/drive-cycles``), so
    a clean clone runs every drive-cycle test."""
    override = os.environ.get("SAFEACC_DRIVE_CYCLES")
    if override:
        return Path(override)
    return REPO_ROOT / "safeacc" / "data" / "drive_cycles"


def drive_cycle_files() -> list[Path]:
    """Every ``*.csv`` of the drive-cycles folder (sorted), or [] when it is absent."""
    folder = drive_cycles_dir()
    return sorted(folder.glob("*.csv")) if folder.is_dir() else []


@pytest.fixture(scope="session")
def drive_cycles() -> Path:
    """The drive-cycles folder; skips the test when it is absent or holds no CSV."""
    folder = drive_cycles_dir()
    if not folder.is_dir():
        pytest.skip(
            f"drive cycles not found at {folder} (set SAFEACC_DRIVE_CYCLES to the folder "
            "of time_s,speed_mps CSVs)"
        )
    if not any(folder.glob("*.csv")):
        pytest.skip(f"no *.csv drive cycles in {folder}")
    return folder
