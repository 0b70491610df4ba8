"""The data shipped inside the package, found through :mod:`importlib.resources`.

* ``examples/``: the example configurations (``examples/*.toml`` of the repository, the
  same files; ``safeacc/data/examples`` links to them in a checkout), so an installed
  copy can prove and evaluate them: ``safeacc evaluate --config paper``.
* ``drive_cycles/``: the 55 lead speed profiles (``time_s,speed_mps``, 1 Hz) with their
  attribution (``drive_cycles/README.md``: NREL FASTSim's cycle resources, Apache
  License 2.0, converted to SI units), the default of ``safeacc evaluate`` and
  ``safeacc falsify``.

This module imports the standard library only, so any layer may use it.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

EXAMPLE_SUFFIX = ".toml"


class DataError(RuntimeError):
    """The package's data cannot be read from where it is installed."""


def _folder(name: str) -> Path:
    """The shipped folder ``name`` as a filesystem path."""
    # An installed wheel and a checkout are plain directories; a zip import (which no
    # installer of this package produces) has no filesystem path to hand to readers.
    root = resources.files(__package__)
    if not isinstance(root, Path):
        raise DataError(f"safeacc's data is not on the filesystem ({root}); install it unzipped")
    folder = root / name
    if not folder.is_dir():
        raise DataError(f"safeacc's data folder {folder} is missing: reinstall safeacc")
    return folder


def drive_cycles() -> Path:
    """The folder of the shipped drive cycles (``*.csv``, ``README.md``)."""
    return _folder("drive_cycles")


def examples() -> dict[str, Path]:
    """The shipped example configurations: name (file stem) -> path, sorted by name."""
    return {p.stem: p for p in sorted(_folder("examples").glob(f"*{EXAMPLE_SUFFIX}"))}


def example(name: str) -> Path | None:
    """The shipped example configuration called ``name`` (``paper`` or ``paper.toml``),
    or None when there is none."""
    stem = name.removesuffix(EXAMPLE_SUFFIX)
    if "/" in stem or "\\" in stem:
        return None
    return examples().get(stem)
