"""``benchmarks.monitor_latency --start``: the figures and their same-run baselines (the
structure only: wall-clock figures are never asserted)."""

from __future__ import annotations

import pytest

from benchmarks import monitor_latency


def test_start_times_spawn_the_monitor_and_both_baselines() -> None:
    r = monitor_latency.start_times(1)
    assert r["runs"] == 1
    for key in ("import_s", "start_s", "first_command_s", "first_decided_s",
                "baseline_python_s", "baseline_can_send_s"):  # fmt: skip
        assert r[key]["median"] == r[key]["max"] > 0.0
    assert set(r["cpu_s"]) == {"monitor", "python", "can_send"}
    assert all(v["median"] > 0.0 for v in r["cpu_s"].values())
    first = r["first_command_s"]["median"]
    assert r["first_command_over_python"] == pytest.approx(first / r["baseline_python_s"]["median"])
    assert r["first_command_over_can_send"] == pytest.approx(
        first / r["baseline_can_send_s"]["median"]
    )
