"""Strict JSON output: non-finite floats are written as ``null``.

Python's ``json`` writes ``NaN`` and ``Infinity``, which strict parsers (jq, browsers,
most other languages) refuse.  safeacc's records hold such values by design: the last
row of a trace has no command (NaN), and ``min_ttc`` is infinite when the ego never
closes in.  Every JSON file and line safeacc writes goes through :func:`dumps`.
"""

from __future__ import annotations

import json
import math
from typing import Any


def strict(value: Any) -> Any:
    """``value`` with every non-finite float (also numpy's) replaced by None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict(v) for v in value]
    return value


def dumps(value: Any, indent: int | None = None) -> str:
    """Strict JSON text of ``value`` (see the module docstring)."""
    return json.dumps(strict(value), indent=indent, allow_nan=False)
