"""benchmarks.vec_env runs and reports every measurement (never timing values)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("gymnasium")

from benchmarks import vec_env


def test_tiny_run_reports_every_measurement(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "vec_env.json"
    argv = ["--single-steps", "30", "--vec-steps", "60", "--sizes", "2,3", "--json", str(out)]
    assert vec_env.main(argv) == 0
    result = json.loads(out.read_text())
    runs = [(r["env"], r["num_envs"], r["switch"]) for r in result["runs"]]
    assert runs == [(e, n, s) for s in (False, True)
                    for e, n in (("single", 1), ("vector", 2), ("vector", 3))]  # fmt: skip
    for r in result["runs"]:
        assert r["steps"] > 0 and {"wall_s", "cpu_s", "loadavg_start"} <= set(r)
        assert (r["env"] == "vector") == ("ratio_cpu" in r)
    assert "steps/cpu-s" in capsys.readouterr().out
