"""What the benchmarks' tests share: one in-process ``--quick`` run, and the check of a
measured value."""

from __future__ import annotations

import contextlib
import io
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any


def run_quick(main: Callable[[list[str]], int], out: Path) -> tuple[dict[str, Any], str]:
    """``main(["--quick", "--json", OUT])`` in this process: (the JSON at ``out``, stdout)."""
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert main(["--quick", "--json", str(out)]) == 0
    return json.loads(out.read_text()), stdout.getvalue()


def positive(x: Any) -> bool:
    """A measured value: a finite number above 0."""
    return isinstance(x, int | float) and math.isfinite(x) and x > 0.0
