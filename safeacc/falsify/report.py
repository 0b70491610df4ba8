"""A falsification campaign's outputs: summary, records, histogram, replayable worst cases.

``write(campaign, out, ...)`` writes into ``out``:

* ``summary.json``: ``{"campaign": {...}, "controllers": {NAME: {...}}}``; per
  controller ``scenarios``, ``collisions``, ``collision_rate``, ``ci95`` (the 95 %
  Clopper-Pearson interval of the collision probability, random mode only), ``min_gap``
  (the smallest over the campaign [m]; <= 0 after a collision), min-gap quantiles,
  the same counts ``inside_invariant`` and ``outside_invariant`` (cut-ins that put the
  ego at or above v_max, and leads braking beyond a declared ``lead_brake_max``),
  per-family counts, and the worst-case files;
* ``records.npz``: every run's record as columns, per controller
  (:func:`safeacc.falsify.batch.save_records`, read back by
  :func:`~safeacc.falsify.batch.load_records`; identical whatever the executor);
* ``min_gap_hist.png``: the distribution of the smallest gap per controller;
* ``worst/NAME-RANK.json``: the worst runs as scenario files that ``safeacc simulate
  --scenario-file FILE --controller NAME`` replays to the same outcome.  A controller run
  on the batched simulator has its worst runs replayed one by one (``safeacc.simulate``)
  here: the file's outcome is the one-by-one run's (what a replay reproduces bit for bit),
  the batched run's is kept beside it, and the summary's ``worst_replays`` compares the two.

Every figure is computed from the records as columns
(:class:`safeacc.falsify.batch.Records`), so a summary of a million runs takes seconds.

Why Clopper-Pearson (scipy's ``binomtest(...).proportion_ci(method="exact")``): the
interval that matters is the upper bound on a collision rate that is 0 or close to it,
and Clopper-Pearson's coverage is at least the nominal 95 % for every n and rate, where
Wilson's holds only on average and falls below it for rates close to 0 (Brown, Cai and
DasGupta, "Interval estimation for a binomial proportion", Statistical Science 16, 2001).
With 0 collisions in n runs its upper bound is 1 - 0.025^(1/n), about 3.7 / n.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy.stats import binomtest

from safeacc.core.config import Config, config_from_dict
from safeacc.falsify.batch import Records, save_records
from safeacc.falsify.campaign import Campaign, Job, run_job, worst
from safeacc.falsify.families import ScenarioSpec
from safeacc.sim import jsonout
from safeacc.sim.scenarios import ScenarioError

CONFIDENCE = 0.95
FILE_FORMAT = "safeacc-scenario"
FILE_VERSION = 1
RECORDS = "records.npz"
"""The records' file in a campaign's folder."""
HIST_RANGE = (-2.0, 60.0)
"""[m]: the histogram's range; smaller (collisions) and larger gaps go to the end bins."""


def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The exact (Clopper-Pearson) interval of a binomial rate, ``k`` events in ``n``."""
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="exact")
    return float(ci.low), float(ci.high)


def _counts(collided: np.ndarray, with_ci: bool) -> dict[str, Any]:
    n, k = int(collided.size), int(collided.sum())
    out: dict[str, Any] = {"scenarios": n, "collisions": k}
    if with_ci:
        out["ci95"] = list(clopper_pearson(k, n)) if n else None
    return out


def columns(records: Sequence[Mapping[str, Any]], families: Sequence[str]) -> Records:
    """``records`` as columns (as they are, for a batched controller's)."""
    if isinstance(records, Records):
        return records
    if not records:
        raise ValueError("a controller without records")
    return Records.from_rows(str(records[0]["controller"]), records, families)


def controller_summary(
    records: Sequence[Mapping[str, Any]], families: Sequence[str], random_mode: bool
) -> dict[str, Any]:
    """The summary object of one controller (see the module docstring)."""
    cols = columns(records, families)
    gaps, hit, outside = cols.min_gap, cols.collided, cols.outside_invariant
    out = _counts(hit, random_mode)
    out["collision_rate"] = out["collisions"] / out["scenarios"]
    if not random_mode:
        out["ci95"] = None  # search runs are not a sample of any population
    out["min_gap"] = float(gaps.min())
    out["min_gap_quantiles"] = {f"p{q:g}": float(np.quantile(gaps, q / 100.0)) for q in (1, 5, 50)}
    out["min_gap_inside_invariant"] = float(gaps[~outside].min()) if (~outside).any() else None
    out["inside_invariant"] = _counts(hit[~outside], random_mode)
    out["outside_invariant"] = _counts(hit[outside], False)
    out["families"] = {}
    for fam in families:
        if fam not in cols.families:
            continue
        sub = cols.family == cols.families.index(fam)
        if sub.any():
            out["families"][fam] = _counts(hit[sub], False) | {"min_gap": float(gaps[sub].min())}
    return out


def scenario_file(
    spec: ScenarioSpec, config: Config, record: Mapping[str, Any], campaign: Mapping[str, Any]
) -> dict[str, Any]:
    """The JSON object of a replayable scenario file."""
    return {
        "format": FILE_FORMAT,
        "version": FILE_VERSION,
        "spec": spec.to_json(),
        "config": dataclasses.asdict(config),
        "outcome": {
            "controller": record["controller"],
            "collided": record["collided"],
            "collision_time": record["collision_time"],
            "min_gap": record["min_gap"],
            "outside_invariant": record["outside_invariant"],
        },
        "campaign": dict(campaign),
    }


@dataclasses.dataclass(frozen=True)
class ScenarioFile:
    """A scenario file read back."""

    spec: ScenarioSpec
    config: Config
    outcome: dict[str, Any] | None


def read_scenario_file(path: str | Path) -> ScenarioFile:
    """Read a scenario file; :class:`ScenarioError` naming the file and what is wrong."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{path}: not JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FILE_FORMAT:
        raise ScenarioError(f'{path}: not a {FILE_FORMAT} file (no "format": "{FILE_FORMAT}")')
    if data.get("version") != FILE_VERSION:
        raise ScenarioError(f"{path}: version {data.get('version')!r}, expected {FILE_VERSION}")
    try:
        spec = ScenarioSpec.from_json(data["spec"])
    except KeyError:
        raise ScenarioError(f'{path}: no "spec"') from None
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    config = config_from_dict(data.get("config", {}))
    return ScenarioFile(spec, config, data.get("outcome"))


def plot_min_gaps(records: Mapping[str, Records], path: Path) -> None:
    """Histograms of the smallest gap per controller (shared x axis, log counts), runs
    inside the invariant stacked under those outside it (a cut-in, a lead beyond b_L)."""
    names = list(records)
    fig, axes = plt.subplots(
        len(names), 1, figsize=(8, 1.3 + 1.3 * len(names)), sharex=True, squeeze=False
    )
    lo, hi = HIST_RANGE
    bins = np.arange(lo, hi + 0.5, 0.5)
    for ax, name in zip(axes[:, 0], names, strict=True):
        cols = records[name]
        outside = cols.outside_invariant
        ax.hist(
            [np.clip(cols.min_gap[group], lo, hi) for group in (~outside, outside)],
            bins=bins,
            stacked=True,
            color=["tab:blue", "0.7"],
            label=["inside the invariant", "outside it (a cut-in, a lead beyond b_L)"],
            log=True,
        )
        ax.axvline(0.0, color="tab:red", lw=0.8)
        ax.set_ylabel("runs", fontsize=8)
        hits_in = int(cols.collided[~outside].sum())
        hits_out = int(cols.collided[outside].sum())
        ax.set_title(
            f"{name}: {hits_in} collisions in {int((~outside).sum())} runs inside the "
            f"invariant, {hits_out} in {int(outside.sum())} outside",
            fontsize=9,
            loc="left",
        )
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel(
        f"smallest gap of a run [m] (<= 0: collision; clipped to [{lo:g}, {hi:g}])"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write(
    camp: Campaign,
    out: Path,
    config: Config,
    meta: Mapping[str, Any],
    n_worst: int = 5,
) -> dict[str, Any]:
    """Write every output of ``camp`` into ``out``; return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "worst").mkdir(exist_ok=True)
    for old in (out / "worst").glob("*.json"):  # a previous campaign's worst cases
        old.unlink()
    random_mode = camp.mode == "random"
    campaign = {
        "mode": camp.mode,
        "seed": camp.seed,
        "families": list(camp.families),
        "controllers": list(camp.controllers),
        "objective": camp.objective,
        "ci_method": "Clopper-Pearson (exact), 95 %" if random_mode else None,
    } | dict(meta)
    summary: dict[str, Any] = {"campaign": campaign, "controllers": {}}
    cols = {c: columns(camp.records[c], camp.families) for c in camp.controllers}
    save_records(out / RECORDS, cols)
    for c in camp.controllers:
        batched = camp.backends.get(c) == "batch"
        entry = controller_summary(cols[c], camp.families, random_mode)
        entry["backend"] = "batch" if batched else "single"
        files, replays = [], []
        for rank, i in enumerate(worst(cols[c], n_worst), start=1):
            name = f"worst/{c}-{rank}.json"
            file_meta = {"mode": camp.mode, "seed": camp.seed, "rank": rank}
            spec, rec = camp.specs[c][i], cols[c][i]
            if batched:  # replay one by one: the file holds what `safeacc simulate` gives
                single = run_job(Job(c, config, spec))
                doc = scenario_file(spec, config, single, file_meta)
                doc["batch_outcome"] = {k: rec[k] for k in ("collided", "min_gap")}
                replays.append(_replay_entry(name, rec, single))
            else:
                doc = scenario_file(spec, config, rec, file_meta)
            (out / name).write_text(jsonout.dumps(doc, indent=1))
            files.append(name)
        entry["worst"] = files
        if batched:
            entry["worst_replays"] = replays
            entry["worst_replay_collision_mismatches"] = sum(
                1 for r in replays if r["collided_batch"] != r["collided_one_by_one"]
            )
        summary["controllers"][c] = entry
    (out / "summary.json").write_text(jsonout.dumps(summary, indent=1))
    plot_min_gaps(cols, out / "min_gap_hist.png")
    return summary


def _replay_entry(name: str, batch: Mapping[str, Any], single: Mapping[str, Any]) -> dict[str, Any]:
    """A worst case's batched run against its one-by-one replay (gaps in m)."""
    return {
        "file": name,
        "collided_batch": batch["collided"],
        "collided_one_by_one": single["collided"],
        "min_gap_batch": batch["min_gap"],
        "min_gap_one_by_one": single["min_gap"],
        "min_gap_difference": abs(float(batch["min_gap"]) - float(single["min_gap"])),
        "outside_invariant_one_by_one": single["outside_invariant"],
    }
