"""The paper's figures: one per caption, its layout and colours (on short real runs)."""

from __future__ import annotations

from pathlib import Path

import matplotlib.colors as mcolors
import matplotlib.pyplot as plt
import pytest

from safeacc import Config, simulate
from safeacc.paper import plots, robustness, sensitivity
from safeacc.paper.evaluate import AMPLITUDES, BRAKE_RATES, CONTROLLER_NAMES, PERIODS, describe
from safeacc.sim import scenarios
from safeacc.sim.simulation import Trace

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def traces() -> list[Trace]:
    """Every controller on every scenario of the grid, 2 s long (braking at 1 s)."""
    out = []
    for a in AMPLITUDES:
        for t in PERIODS:
            scs = [scenarios.sinusoid(a, t, duration=2.0)] + [
                scenarios.sudden_brake(a, t, r, brake_time=1.0, duration=2.0) for r in BRAKE_RATES
            ]
            out += [simulate(c, sc, Config()) for sc in scs for c in CONTROLLER_NAMES]
    return out


def _hex(colour: str) -> str:
    return mcolors.to_hex(colour)


def test_one_figure_per_caption_in_the_papers_colours(traces: list[Trace]) -> None:
    by_key = {plots.key(tr): tr for tr in traces}
    spec = {f.label: f for f in plots.FIGURES}
    fig = plots.draw_paper_figure(spec["velocity-plot"], by_key)
    axes = fig.axes
    assert len(axes) == 9 and axes[0].get_title() == "A = 6 m/s, T = 10 s"
    assert axes[8].get_title() == "A = 12 m/s, T = 30 s"
    lines = {ln.get_label(): _hex(ln.get_color()) for ln in axes[0].get_lines()}
    assert lines == {"Safe": _hex("tab:green"), "MPC": _hex("tab:orange"),
                     "v_max (MPC run)": _hex("tab:red")}  # fmt: skip
    plt.close(fig)
    fig = plots.draw_paper_figure(spec["combine-velocity-plot"], by_key)
    lines = {ln.get_label(): _hex(ln.get_color()) for ln in fig.axes[4].get_lines()}
    assert lines == {"lead": _hex("tab:blue"), "Hybrid": _hex("tab:purple"),
                     "MPC": _hex("tab:orange"), "Safe": _hex("tab:green")}  # fmt: skip
    plt.close(fig)
    fig = plots.draw_paper_figure(spec["combine-distance-break-plot"], by_key)
    onset = [ln for ln in fig.axes[0].get_lines() if ln.get_label() == "braking onset"]
    assert len(onset) == 1 and onset[0].get_linestyle() == "--"
    assert _hex(onset[0].get_color()) == _hex("tab:blue") and onset[0].get_xdata()[0] == 1.0
    assert fig.axes[0].get_ylabel() == "distance [m]"
    plt.close(fig)


def test_a_paper_figure_is_written_as_png(traces: list[Trace], tmp_path: Path) -> None:
    spec = plots.FIGURES[-1]
    plots.paper_figure(spec, {plots.key(tr): tr for tr in traces}, tmp_path / spec.file)
    assert (tmp_path / spec.file).read_bytes()[:8] == PNG
    assert {f.rate for f in plots.FIGURES} == {None, 4.0, 8.0, 12.0}


@pytest.mark.slow
def test_paper_figures_writes_every_label(traces: list[Trace], tmp_path: Path) -> None:
    written = plots.paper_figures(traces, tmp_path)
    assert [f.label for f in written] == [f.label for f in plots.FIGURES]
    for f in written:
        assert (tmp_path / f.file).read_bytes()[:8] == PNG


def test_study_figures_are_written(tmp_path: Path) -> None:
    cfg = Config()
    records = [
        {"study": j.study, "variant": j.variant, "controller": j.controller, "reading": "absolute",
         "scenario": describe(j.scenario),
         "metrics": {"collided": j.scenario.amplitude == 12.0, "collision_time": 40.0}}
        for j in sensitivity.build_jobs(cfg)
    ]  # fmt: skip
    plots.sensitivity_figure(sensitivity.summarise(cfg, records), tmp_path / "s.png")
    rob = [
        {"study": j.study, "variant": j.variant, "controller": j.controller, "reading": "absolute",
         "scenario": describe(j.scenario),
         "metrics": {"performance": 0.99, "occupancy": 0.05, "comfort": 0.5, "min_gap": 3.0,
                     "time_share": {"mpc": 0.5, "safe": 0.4, "vmax": 0.1}, "collided": False}}
        for j in robustness.build_jobs(cfg)
    ]  # fmt: skip
    plots.robustness_figure(robustness.summarise(rob), tmp_path / "r.png")
    assert (tmp_path / "s.png").read_bytes()[:8] == PNG
    assert (tmp_path / "r.png").read_bytes()[:8] == PNG
