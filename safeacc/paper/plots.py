"""The paper's figures, drawn as it describes them (PNG, matplotlib's Agg backend).

One figure per figure caption of the paper's evaluation (sections 2.3 and 3.2, Annex
A), named after its LaTeX label (``velocity-plot.png``, ...): a 3 x 3 grid of A
(rows) x T (columns) subplots, in the paper's colours: Safe green, MPC orange, v_max
red, Hybrid purple, the lead blue, the braking onset as a dashed blue line; an x marks
a collision.  Also the single-run plot of ``safeacc simulate`` and the figures of the
sensitivity and robustness studies.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from safeacc.paper import robustness, sensitivity
from safeacc.paper.evaluate import AMPLITUDES, PERIODS
from safeacc.sim.simulation import Trace

COLOURS = {
    "safe": "tab:green",
    "mpc": "tab:orange",
    "hybrid": "tab:purple",
    "vmax": "tab:red",
    "lead": "tab:blue",
}
"""The paper's colours (its captions): Safe green, MPC orange, Hybrid purple, v_max red,
the lead blue."""
MODE_COLOURS = {"mpc": COLOURS["mpc"], "safe": COLOURS["safe"], "vmax": COLOURS["vmax"]}
NAMES = {"safe": "Safe", "mpc": "MPC", "hybrid": "Hybrid"}

TraceKey = tuple[str, str, float | None, float | None, float | None]
"""(controller, kind, amplitude, period, brake_rate)."""


@dataclass(frozen=True)
class PaperFigure:
    """One of the paper's figures: its label, its caption (quoted) and what it draws."""

    label: str
    caption: str
    controllers: tuple[str, ...]
    column: str
    """"ego_speed" or "gap"."""
    rate: float | None
    """Lead braking rate [m/s^2]; None: the nominal scenarios."""
    vmax: bool = False
    """Draw the MPC run's v_max (red)."""
    lead: bool = False
    """Draw the lead's speed (blue)."""

    @property
    def file(self) -> str:
        return f"{self.label}.png"

    @property
    def title(self) -> str:
        """What the figure shows, in words (its label is the paper's file name)."""
        what = "Ego speed" if self.column == "ego_speed" else "Gap to the lead"
        who = ", ".join(NAMES[c] for c in self.controllers)
        where = (
            "nominal scenarios (sinusoidal lead)"
            if self.rate is None
            else f"the lead brakes at {self.rate:g} m/s^2"
        )
        extra = " with v_max" if self.vmax else " with the lead's speed" if self.lead else ""
        return f"{what} of {who}{extra}: {where}"


_SM = ("safe", "mpc")
_HMS = ("hybrid", "mpc", "safe")
_BRAKE_SPEED = (
    "Speed of the ego vehicle for the Hybrid Controller (in purple), the MPC Controller "
    "(in orange) and the Safe Controller (in green) when the vehicle ahead brakes with rate "
)
_BRAKE_GAP = (
    "Relative distance for the Hybrid Controller (in purple), the MPC Controller (in "
    "orange) and the Safe Controller (in green) when the vehicle ahead brakes with rate "
)
FIGURES: tuple[PaperFigure, ...] = (
    PaperFigure(
        "velocity-plot",
        "Speed for the Safe Controller (in green), the MPC Controller (in orange) and the "
        "maximal speed v_max (in red) for nominal scenarios. Note the unsafe situations "
        "where v_mpc > v_max.",
        _SM, "ego_speed", None, vmax=True,
    ),
    PaperFigure(
        "distance-plot",
        "Relative distance for the Safe Controller (in green) and the MPC Controller (in "
        "orange) for nominal scenarios.",
        _SM, "gap", None,
    ),
    PaperFigure(
        "velocity-break-plot",
        "Speed for the Safe Controller (in green) and the MPC Controller (in orange) in "
        "out-of-nominal scenarios when the vehicle ahead suddenly brakes.",
        _SM, "ego_speed", 12.0,
    ),
    PaperFigure(
        "distance-break-plot",
        "Relative distance for the Safe Controller (in green) and the MPC Controller (in "
        "orange) when the vehicle ahead suddenly brakes at the moment indicated by the "
        "dashed blue line.",
        _SM, "gap", 12.0,
    ),
    PaperFigure(
        "combine-velocity-plot",
        "Speed for the Hybrid Controller (in purple), the MPC Controller (in orange), the "
        "Safe Controller (in green) when the speed of the vehicle ahead is a sinusoidal "
        "function (in blue).",
        _HMS, "ego_speed", None, lead=True,
    ),
    PaperFigure(
        "combine-distance-plot",
        "Relative distance for the Hybrid Controller (in purple), the MPC Controller (in "
        "orange) and the Safe Controller (in green) when the speed of the vehicle ahead is "
        "a sinusoidal function.",
        _HMS, "gap", None,
    ),
    PaperFigure("combine-velocity-break-plot", _BRAKE_SPEED + "12 m/s^2.", _HMS, "ego_speed", 12.0),
    PaperFigure("combine-distance-break-plot", _BRAKE_GAP + "12 m/s^2.", _HMS, "gap", 12.0),
    PaperFigure("combine-velocity-plot-m4", _BRAKE_SPEED + "4 m/s^2.", _HMS, "ego_speed", 4.0),
    PaperFigure("combine-distance-plot-m4", _BRAKE_GAP + "4 m/s^2.", _HMS, "gap", 4.0),
    PaperFigure(
        "combine-velocity-break-plot-m8", _BRAKE_SPEED + "8 m/s^2.", _HMS, "ego_speed", 8.0
    ),
    PaperFigure("combine-distance-break-plot-m8", _BRAKE_GAP + "8 m/s^2.", _HMS, "gap", 8.0),
)  # fmt: skip
"""Every figure of the paper's evaluation, in its order (Annex A last)."""


def key(trace: Trace) -> TraceKey:
    s = trace.scenario
    return (trace.controller, s.kind, s.amplitude, s.period, s.brake_rate)


def _mark_collision(ax: Axes, trace: Trace, y: np.ndarray, colour: str) -> None:
    if trace.collided:
        ax.plot(trace.t[-1], y[-1], "x", color=colour, markersize=9, mew=2)


def plot_trace(trace: Trace, path: Path) -> None:
    """Speed (with v_max and the chosen mode), gap and acceleration of one run."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax = axes[0]
    t = trace.t
    for mode, colour in MODE_COLOURS.items():
        mask = trace.mode == mode
        if mask.any():
            ax.fill_between(
                t, 0, 1, where=mask, color=colour, alpha=0.12, step="post",
                transform=ax.get_xaxis_transform(), label=f"mode {mode}",
            )  # fmt: skip
    ax.plot(t, trace.lead_speed, color=COLOURS["lead"], label="lead speed")
    ax.plot(t, trace.ego_speed, color="k", label="ego speed")
    if np.isfinite(trace.v_max).any():
        ax.plot(t, np.minimum(trace.v_max, 40.0), color=COLOURS["vmax"], ls="--", label="v_max")
    ax.set_ylabel("speed [m/s]")
    ax.legend(loc="upper right", fontsize=7, ncol=3)
    axes[1].plot(t, trace.gap, color="k")
    _mark_collision(axes[1], trace, trace.gap, "r")
    axes[1].set_ylabel("gap [m]")
    axes[2].plot(t, trace.ego_accel, color="k", label="ego acceleration")
    axes[2].step(t, trace.accel_request, where="post", color="tab:gray", lw=0.8, label="request")
    axes[2].set_ylabel("accel [m/s^2]")
    axes[2].set_xlabel("time [s]")
    axes[2].legend(loc="upper right", fontsize=7)
    fig.suptitle(
        f"{trace.controller}: {trace.scenario.name}" + (" (collision)" if trace.collided else "")
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _panel(ax: Axes, spec: PaperFigure, traces: Mapping[str, Trace]) -> None:
    first = traces[spec.controllers[0]]
    top = 0.0
    if spec.lead:
        ax.plot(first.t, first.lead_speed, color=COLOURS["lead"], lw=1, label="lead")
    for name in reversed(spec.controllers):  # the first named is drawn on top
        tr = traces[name]
        y = getattr(tr, spec.column)
        ax.plot(tr.t, y, color=COLOURS[name], lw=1, label=NAMES[name])
        _mark_collision(ax, tr, y, COLOURS[name])
        top = max(top, float(np.nanmax(y)))
    if spec.vmax:
        mpc = traces["mpc"]
        ax.plot(mpc.t, mpc.v_max, color=COLOURS["vmax"], lw=1, label="v_max (MPC run)")
        unsafe = mpc.ego_speed > mpc.v_max
        ax.fill_between(
            mpc.t, 0, 1, where=unsafe, color=COLOURS["vmax"], alpha=0.15,
            transform=ax.get_xaxis_transform(), label="v_mpc > v_max",
        )  # fmt: skip
        ax.set_ylim(0.0, 1.25 * top)
    brake_time = getattr(first.scenario, "brake_time", None)
    if spec.rate is not None and brake_time is not None:
        ax.axvline(brake_time, color=COLOURS["lead"], ls="--", lw=1, label="braking onset")


def draw_paper_figure(spec: PaperFigure, traces: Mapping[TraceKey, Trace]) -> Figure:
    """``spec`` drawn from the traces of its scenarios (keyed by :func:`key`)."""
    kind = "nominal" if spec.rate is None else "out_of_nominal"
    fig, axes = plt.subplots(3, 3, figsize=(13, 9), sharex="col")
    for i, a in enumerate(AMPLITUDES):
        for j, t in enumerate(PERIODS):
            ax = axes[i, j]
            sel = {c: traces[(c, kind, a, t, spec.rate)] for c in spec.controllers}
            _panel(ax, spec, sel)
            ax.set_title(f"A = {a:g} m/s, T = {t:g} s", fontsize=9)
            if j == 0:
                ax.set_ylabel("speed [m/s]" if spec.column == "ego_speed" else "distance [m]")
            if i == 2:
                ax.set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{spec.title} (the paper's Fig. {spec.label}; x = collision)", fontsize=10)
    fig.tight_layout()
    return fig


def paper_figure(spec: PaperFigure, traces: Mapping[TraceKey, Trace], path: Path) -> None:
    """Draw ``spec`` (:func:`draw_paper_figure`) into the PNG ``path``."""
    fig = draw_paper_figure(spec, traces)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def paper_figures(traces: Sequence[Trace], out: Path) -> list[PaperFigure]:
    """Write every figure of :data:`FIGURES` into ``out``; return them."""
    by_key = {key(tr): tr for tr in traces}
    for spec in FIGURES:
        paper_figure(spec, by_key, out / spec.file)
    return list(FIGURES)


def robustness_figure(rows: Sequence[robustness.Row], path: Path) -> None:
    """The price of robustness: each configuration's change of the nominal means against
    the idealisation (per cent; the MPC share in percentage points), Safe and Hybrid."""
    labels = list(dict.fromkeys(r.label for r in rows))
    base = {r.controller: r for r in rows if r.label == robustness.IDEALISATION}

    def change(x: float, ref: float) -> float:
        return 100.0 * (x - ref) / abs(ref) if np.isfinite(x) and np.isfinite(ref) and ref else 0.0

    panels: tuple[tuple[str, Callable[[robustness.Row, robustness.Row], float]], ...] = (
        ("performance M_p change [%]", lambda r, b: change(r.performance, b.performance)),
        ("occupancy M_o change [%]", lambda r, b: change(r.occupancy, b.occupancy)),
        ("comfort M_c change [%]", lambda r, b: change(r.comfort, b.comfort)),
        (
            "MPC time share change [points]",
            lambda r, b: 100.0 * (r.shares["mpc"] - b.shares["mpc"]),
        ),
    )
    fig, axes = plt.subplots(len(panels), 1, figsize=(11, 2.3 * len(panels)), sharex=True)
    x = np.arange(len(labels))
    for ax, (title, get) in zip(axes, panels, strict=True):
        for k, c in enumerate(robustness.CONTROLLERS):
            by = {r.label: get(r, base[c]) for r in rows if r.controller == c and c in base}
            ax.bar(x + (k - 0.5) * 0.4, [by.get(lb, np.nan) for lb in labels], 0.4,
                   color=COLOURS[c], label=NAMES[c])  # fmt: skip
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title(title, fontsize=9)
    axes[-1].set_xticks(x, labels, rotation=20, ha="right", fontsize=8)
    axes[0].legend(fontsize=8)
    fig.suptitle("the price of each uncertainty bound: nominal means against the idealisation",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


SWEPT = ("u_min", "onset", "lag", "plant_lag", "lead_accel")
"""The one-at-a-time parameters of the sensitivity study, one panel each."""


def sensitivity_figure(rows: Sequence[sensitivity.Row], path: Path) -> None:
    """MPC collisions per lead braking rate against each swept assumption (one panel
    each; dotted: the paper's counts)."""
    shades = {4.0: "tab:cyan", 8.0: "tab:blue", 12.0: "navy"}
    params = [p for p in dict.fromkeys(r.variant.parameter for r in rows) if p in SWEPT]
    fig, axes = plt.subplots(1, len(params), figsize=(3.3 * len(params), 3.6), sharey=True)
    for ax, param in zip(np.atleast_1d(axes), params, strict=True):
        sel = [r for r in rows if r.variant.parameter == param]
        x = np.arange(len(sel))
        for rate, colour in shades.items():
            ax.plot(x, [r.counts[rate] for r in sel], "o-", color=colour, label=f"{rate:g} m/s^2")
            ax.axhline(sensitivity.PAPER_COUNTS[rate], color=colour, ls=":", lw=1)
        ax.set_xticks(x, [r.variant.value.split(" (")[0] for r in sel], rotation=45,
                      ha="right", fontsize=7)  # fmt: skip
        ax.set_title(param, fontsize=9)
        ax.set_ylim(-0.3, 9.3)
    first = np.atleast_1d(axes)[0]
    first.set_ylabel("MPC collisions of 9")
    first.legend(fontsize=7)
    fig.suptitle(
        "MPC collisions per lead braking rate as each assumption varies (dotted: the paper's)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
