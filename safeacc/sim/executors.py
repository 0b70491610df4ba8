"""Where simulations run: local processes (default) or a Ray cluster, behind one interface.

``make_executor(kind, address=None, workers=None)`` returns a context manager whose
``map(fn, items, chunk=None)`` yields ``fn(item)`` for every item *in item order*, whatever order
the workers finish in, so a campaign's records do not depend on the executor or on
the number of workers.  ``fn`` must be a module-level function (it is pickled by
reference) and the items picklable.

* ``local``: :class:`concurrent.futures.ProcessPoolExecutor` with ``workers``
  processes (default: every core), items sent in chunks; ``workers=1`` runs in this
  process, with no pool.
* ``ray``: Ray tasks, one per chunk of items.  Without ``address`` a local Ray
  instance is started with ``workers`` CPUs (default: every core) and no dashboard,
  and stopped afterwards; with ``address`` (``"auto"``, ``"ray://host:10001"``, ...)
  the driver joins that cluster, which decides the parallelism, and leaves it running.
  Every node needs safeacc installed (``pip install 'safeacc[ray]'``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from types import TracebackType
from typing import Any, Protocol, TypeVar

T = TypeVar("T")
R = TypeVar("R")

KINDS = ("local", "ray")
RAY_OBJECT_STORE_BYTES = 256 * 1024 * 1024
"""Object store of a local Ray instance: results are small, so keep shared memory low."""


class ExecutorError(ValueError):
    """An executor cannot be made as asked (bad kind, workers or address; Ray missing)."""


class Executor(Protocol):
    """An ordered parallel map, used as a context manager."""

    workers: int
    """Parallel workers (for a joined Ray cluster: its CPUs)."""

    def __enter__(self) -> Executor: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    def map(
        self, fn: Callable[[T], R], items: Sequence[T], chunk: int | None = None
    ) -> Iterator[R]:
        """``fn(item)`` for each item, in item order; ``chunk`` items sent together
        (default :func:`chunk_size`)."""
        ...


def chunk_size(n_items: int, workers: int) -> int:
    """Items per chunk: about 16 chunks per worker, at most 8 items.

    A simulation takes 0.05-0.2 s and a chunk costs about a millisecond to send, so
    small chunks are cheap, and they keep the last chunks from idling a worker.
    """
    return max(1, min(8, n_items // (16 * workers)))


def _check_workers(workers: int | None) -> int:
    if workers is None:
        return os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ExecutorError(f"workers must be a positive integer, got {workers!r}")
    return workers


class LocalExecutor:
    """Local processes (see the module docstring)."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = _check_workers(workers)
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> LocalExecutor:
        if self.workers > 1:
            self._pool = ProcessPoolExecutor(max_workers=self.workers)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def map(
        self, fn: Callable[[T], R], items: Sequence[T], chunk: int | None = None
    ) -> Iterator[R]:
        if self._pool is None:
            if self.workers > 1:
                raise RuntimeError("LocalExecutor.map outside its with-block")
            return map(fn, items)
        size = chunk or chunk_size(len(items), self.workers)
        return self._pool.map(fn, items, chunksize=size)


def _apply_chunk(fn: Callable[[Any], Any], chunk: Sequence[Any]) -> list[Any]:
    """What one Ray task runs: ``fn`` over a chunk of items."""
    return [fn(item) for item in chunk]


class RayExecutor:
    """Ray tasks on a local instance or a cluster (see the module docstring)."""

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        self.address = address
        self.workers = _check_workers(workers)
        self._ray: Any = None
        self._task: Any = None
        self._started = False

    def __enter__(self) -> RayExecutor:
        try:
            import ray
        except ImportError:
            raise ExecutorError("--executor ray needs Ray: pip install 'safeacc[ray]'") from None
        if ray.is_initialized():
            pass  # a caller's instance: use it as it is, leave it running
        elif self.address is not None:
            ray.init(address=self.address, log_to_driver=False)
            self._started = True
        else:
            ray.init(
                num_cpus=self.workers,
                include_dashboard=False,
                log_to_driver=False,
                object_store_memory=RAY_OBJECT_STORE_BYTES,
            )
            self._started = True
        if self.address is not None:
            self.workers = max(int(ray.cluster_resources().get("CPU", 1)), 1)
        self._ray = ray
        self._task = ray.remote(_apply_chunk)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._ray is not None and self._started:
            self._ray.shutdown()  # stops our local instance; only disconnects from a cluster
        self._ray = self._task = None
        self._started = False

    def map(
        self, fn: Callable[[T], R], items: Sequence[T], chunk: int | None = None
    ) -> Iterator[R]:
        if self._ray is None:
            raise RuntimeError("RayExecutor.map outside its with-block")
        size = chunk or chunk_size(len(items), self.workers)
        fn_ref = self._ray.put(fn)
        futures = [
            self._task.remote(fn_ref, list(items[i : i + size])) for i in range(0, len(items), size)
        ]
        return self._ordered(futures)

    def _ordered(self, futures: list[Any]) -> Iterator[Any]:
        for future in futures:
            yield from self._ray.get(future)


def make_executor(
    kind: str = "local", address: str | None = None, workers: int | None = None
) -> Executor:
    """An executor: ``kind`` "local" (processes) or "ray"; ``address`` only for Ray."""
    if kind == "local":
        if address is not None:
            raise ExecutorError("--address is for --executor ray only")
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(address, workers)
    raise ExecutorError(f"unknown executor {kind!r}; expected one of {', '.join(KINDS)}")
