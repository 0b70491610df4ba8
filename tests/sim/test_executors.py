"""Executors: ordered maps on local processes and on a local Ray instance."""

from __future__ import annotations

import dataclasses
import pickle
import time

import numpy as np
import pytest

from safeacc.core.config import Config
from safeacc.falsify.campaign import random_campaign
from safeacc.falsify.families import PARAMETRIC, Context
from safeacc.sim.executors import (
    LocalExecutor,
    RayExecutor,
    chunk_size,
    dumps_without,
    loads_with,
    make_executor,
    shared_values,
)


def slow_square(i: int) -> int:
    """Later items finish first, so an unordered map would return them first."""
    time.sleep(0.002 * (20 - i % 20))
    return i * i


def test_local_map_keeps_item_order_on_any_number_of_workers() -> None:
    items = list(range(60))
    expected = [i * i for i in items]
    for workers in (1, 2):
        with make_executor("local", workers=workers) as ex:
            assert ex.workers == workers
            assert list(ex.map(slow_square, items)) == expected


def test_chunks_balance_the_workers() -> None:
    assert chunk_size(10, 2) == 1
    assert chunk_size(4000, 2) == 8
    assert chunk_size(160, 2) == 5


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown executor 'dask'"):
        make_executor("dask")
    with pytest.raises(ValueError, match="--address is for --executor ray only"):
        make_executor("local", address="auto")
    with pytest.raises(ValueError, match="workers must be a positive integer"):
        make_executor("local", workers=0)
    with pytest.raises(RuntimeError, match="outside its with-block"):
        LocalExecutor(2).map(slow_square, [1])
    with pytest.raises(RuntimeError, match="outside its with-block"):
        RayExecutor(workers=1).map(slow_square, [1])


@pytest.mark.slow
def test_ray_gives_the_records_of_the_local_executor() -> None:
    ctx = Context(Config())
    names = ["safe", "cth"]
    with make_executor("local", workers=1) as ex:
        local = random_campaign(names, 10, 3, ctx, ex, PARAMETRIC, progress=False)
    # (Ray workers import functions by module: a test module's are not importable there.)
    with make_executor("ray", workers=2) as ex:
        remote = random_campaign(names, 10, 3, ctx, ex, PARAMETRIC, progress=False)
    import ray

    assert not ray.is_initialized()  # the local instance was stopped
    assert remote.records == local.records
    assert remote.specs == local.specs


@pytest.mark.slow
def test_evaluate_gives_the_same_records_on_ray_and_local_processes() -> None:
    """``safeacc evaluate --executor ray``: the same records as local processes (a slice
    of the paper's grid, every controller kind, a local Ray instance)."""
    from safeacc.core.config import Config
    from safeacc.paper import baseline_study, evaluate
    from safeacc.sim import jsonout

    config = Config()
    jobs = [j for j in evaluate.build_jobs(config, readings=False)[::12]]
    jobs += baseline_study.build_jobs(config)[::18]
    with make_executor("local", workers=2) as ex:
        local = [r.record() for r in evaluate.run_all(jobs, progress=False, mapper=ex.map)]
    with make_executor("ray", workers=2) as ex:
        remote = [r.record() for r in evaluate.run_all(jobs, progress=False, mapper=ex.map)]
    assert len(local) == len(jobs) >= 10
    assert jsonout.dumps(remote) == jsonout.dumps(local)  # NaN != NaN: compare the JSON


@dataclasses.dataclass(frozen=True)
class _Item:
    context: object
    index: int


def test_a_large_value_every_item_holds_is_sent_once() -> None:
    """Ray's map puts the shared context once: each chunk's payload leaves it out (by
    reference) and gets the very same object back."""
    big = {"cycles": np.arange(100_000, dtype=float)}  # 800 kB pickled
    small = (1.0, 2.0)
    items = [_Item(big, i) for i in range(50)]
    assert shared_values(items) == [big]
    assert shared_values([_Item(small, i) for i in range(3)]) == []  # too small to bother
    assert shared_values([*items, _Item({"cycles": big["cycles"].copy()}, 50)]) == []
    assert shared_values([]) == []
    payload = dumps_without(items[:8], [big])
    assert len(payload) < 2_000 < len(pickle.dumps(items[:8]))
    back = loads_with(payload, [big])
    assert back == items[:8] and all(item.context is big for item in back)
