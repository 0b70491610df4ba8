"""An interrupted random campaign resumes from its checkpoint to the uninterrupted result."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pytest

from safeacc.cli.main import main
from safeacc.core.config import Config
from safeacc.falsify import campaign
from safeacc.falsify.batch import Records, load_records, save_records
from safeacc.falsify.campaign import random_campaign
from safeacc.falsify.checkpoint import CheckpointError
from safeacc.falsify.families import PARAMETRIC, Context
from safeacc.sim.executors import LocalExecutor

CTX = Context(Config())
T = TypeVar("T")
R = TypeVar("R")


class Interrupted:
    """A one-process executor that is interrupted (Ctrl-C) after ``after`` results."""

    workers = 1

    def __init__(self, after: int) -> None:
        self.left = after

    def map(
        self, fn: Callable[[T], R], items: Sequence[T], chunk: int | None = None
    ) -> Iterator[R]:
        for item in items:
            if self.left == 0:
                raise KeyboardInterrupt
            self.left -= 1
            yield fn(item)


def _run(executor: Any, **kw: Any) -> campaign.Campaign:
    return random_campaign(
        ["hybrid", "cth"], 23, 5, CTX, executor, PARAMETRIC, progress=False, chunk=10, **kw
    )


def test_an_interrupted_campaign_resumes_to_the_same_records(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(campaign, "SINGLE_CHUNK", 4)
    whole = _run(LocalExecutor(1))
    folder = tmp_path / "checkpoint"
    # hybrid (batched, chunks of 10), then cth (one by one, chunks of 4): interrupted in
    # the third batched chunk, resumed and interrupted in cth's second chunk
    for after in (2, 1 + 5):
        with pytest.raises(KeyboardInterrupt):
            _run(Interrupted(after), checkpoint=folder, resume=after > 2)
    kept = sorted(p.name for p in folder.glob("*.npz"))
    assert kept == [*(f"batch-{a:09d}.npz" for a in (0, 10, 20)), "single-000000000.npz"]
    resumed = _run(Interrupted(23 - 4), checkpoint=folder, resume=True)  # what is left only
    assert resumed.records == whole.records
    assert (resumed.resumed, whole.resumed) == (23 + 4, 0)  # hybrid's 23, cth's first 4
    assert [s.index for s in resumed.specs["cth"]] == list(range(23))
    assert isinstance(resumed.records["cth"], Records)


def test_a_checkpoint_of_another_campaign_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "checkpoint"
    with pytest.raises(CheckpointError, match="no checkpoint to resume"):
        _run(LocalExecutor(1), checkpoint=folder, resume=True)
    with pytest.raises(KeyboardInterrupt):
        _run(Interrupted(1), checkpoint=folder)
    with pytest.raises(CheckpointError, match=r"another campaign .*differs in seed"):
        random_campaign(
            ["hybrid", "cth"], 23, 6, CTX, LocalExecutor(1), PARAMETRIC, progress=False,
            chunk=10, checkpoint=folder, resume=True,
        )  # fmt: skip


def test_records_round_trip_through_npz(tmp_path: Path) -> None:
    camp = _run(LocalExecutor(1))
    path = tmp_path / "records.npz"
    save_records(path, {c: Records.concat([r]) for c, r in camp.records.items()})  # type: ignore[list-item]
    back = load_records(path)
    assert list(back) == ["hybrid", "cth"] and back == camp.records
    with np.load(path, allow_pickle=False) as z:
        assert "hybrid/min_gap" in z.files


def test_falsify_resume_on_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    flags = ["--world", "model", "--controller", "hybrid", "--controller", "idm", "--n", "12",
             "--seed", "3",
             "--no-cycles", "--families", "sinusoid,cut_in", "--workers", "1", "--quiet",
             "--batch-size", "5", "--worst", "2"]  # fmt: skip
    assert main(["falsify", *flags, "--out", str(tmp_path / "whole")]) == 0
    out = tmp_path / "resumed"
    with pytest.raises(KeyboardInterrupt):  # what `falsify` would have run, interrupted
        random_campaign(
            ["hybrid", "idm"], 12, 3, CTX, Interrupted(2), ["sinusoid", "cut_in"],
            progress=False, chunk=5, checkpoint=out / "checkpoint",
        )  # fmt: skip
    capsys.readouterr()
    assert main(["falsify", *flags, "--out", str(out), "--resume"]) == 0
    assert "(and 10 read from the checkpoint)" in capsys.readouterr().out  # hybrid's 2 x 5
    assert not (out / "checkpoint").exists()
    whole = json.loads((tmp_path / "whole" / "summary.json").read_text())
    resumed = json.loads((out / "summary.json").read_text())
    assert resumed["controllers"] == whole["controllers"]
    assert load_records(out / "records.npz") == load_records(tmp_path / "whole" / "records.npz")
    capsys.readouterr()
    assert main(["falsify", "--search", "--resume", "--out", str(out)]) == 2
    assert "a search cannot resume" in capsys.readouterr().err
