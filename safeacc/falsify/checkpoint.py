"""A random campaign's checkpoint: its finished chunks, so an interrupted campaign resumes.

The folder holds ``campaign.json`` (what the campaign is: controllers, n, seed,
families, backend, chunk, digests of the configuration and the drive cycles) and one
``PHASE-START.npz`` per finished chunk (:func:`safeacc.falsify.batch.save_records`;
PHASE "batch" for the batched controllers, "single" for the one-by-one ones). A chunk is
written whole or not at all (a temporary name, then a rename), and a random campaign's
scenario i depends on (seed, i) alone, so the resumed campaign computes the chunks not
yet written and ends with the records, and the summary, of an uninterrupted one.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from safeacc.falsify.batch import Records, load_records, save_records
from safeacc.falsify.families import Context
from safeacc.sim.files import InputError

FORMAT = "safeacc-falsify-checkpoint/1"
KEY_FILE = "campaign.json"


class CheckpointError(InputError):
    """There is no checkpoint to resume, or it is of another campaign."""


def campaign_key(
    controllers: Sequence[str],
    n: int,
    seed: int,
    ctx: Context,
    families: Sequence[str],
    backend: str,
    chunk: int,
) -> dict[str, Any]:
    """What a checkpoint must match to be resumed (JSON-able)."""
    return {
        "format": FORMAT,
        "controllers": list(controllers),
        "n": n,
        "seed": seed,
        "families": list(families),
        "backend": backend,
        "chunk": chunk,
        "config_sha256": hashlib.sha256(repr(ctx.config).encode()).hexdigest(),
        "cycles_sha256": hashlib.sha256(repr(ctx.cycles).encode()).hexdigest(),
        "world_sha256": hashlib.sha256(repr(ctx.world).encode()).hexdigest(),
    }


class Checkpoint:
    """The checkpoint folder of one campaign (module docstring)."""

    def __init__(self, folder: Path, key: Mapping[str, Any], resume: bool) -> None:
        """Open ``folder`` for the campaign ``key``: with ``resume``, the checkpoint there
        (:class:`CheckpointError` if there is none or it differs); without, a new one (a
        previous campaign's checkpoint is removed)."""
        self.folder = folder
        key_file = folder / KEY_FILE
        if resume:
            if not key_file.is_file():
                raise CheckpointError(f"{folder}: no checkpoint to resume (no {KEY_FILE})")
            saved = json.loads(key_file.read_text())
            differs = [k for k in key if saved.get(k) != key[k]]
            if differs:
                raise CheckpointError(
                    f"{key_file}: the checkpoint is of another campaign (it differs in "
                    f"{', '.join(differs)}): run with the interrupted campaign's flags"
                )
        else:
            if folder.exists():
                shutil.rmtree(folder)
            folder.mkdir(parents=True)
            key_file.write_text(json.dumps(dict(key), indent=1) + "\n")

    def _path(self, phase: str, start: int) -> Path:
        return self.folder / f"{phase}-{start:09d}.npz"

    def done(self, phase: str, chunk: int) -> dict[int, dict[str, Records]]:
        """The finished chunks of ``phase``, first index -> records per controller: the
        chunks 0, ``chunk``, 2 ``chunk``, ... up to the first one missing."""
        parts: dict[int, dict[str, Records]] = {}
        start = 0
        while self._path(phase, start).is_file():
            parts[start] = load_records(self._path(phase, start))
            start += chunk
        return parts

    def save(self, phase: str, start: int, records: Mapping[str, Records]) -> None:
        """Keep the finished chunk of ``phase`` that begins at scenario ``start``."""
        save_records(self._path(phase, start), records, compress=False)
