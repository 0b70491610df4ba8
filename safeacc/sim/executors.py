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
  Every node needs safeacc installed (``pip install 'safeacc[ray]'``).  A large value
  that every item holds (a campaign's context with its drive cycles, in every chunk) is
  put in the object store once per ``map`` and sent to the tasks as a reference, not
  pickled into each task (:func:`shared_values`); each worker process unpickles it once.
"""

from __future__ import annotations

import dataclasses
import io
import os
import pickle
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from types import TracebackType
from typing import Any, Protocol, TypeVar

T = TypeVar("T")
R = TypeVar("R")

KINDS = ("local", "ray")
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
"""The environment variables that set the thread pools of numpy's BLAS and OpenMP."""


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """The environment for spawned workers: one BLAS / OpenMP thread each (the workers
    are the parallelism; their products are small), restored on exit."""
    saved = {n: os.environ.get(n) for n in BLAS_THREADS}
    os.environ.update(dict.fromkeys(BLAS_THREADS, "1"))
    try:
        yield
    finally:
        for n, v in saved.items():
            if v is None:
                os.environ.pop(n, None)
            else:
                os.environ[n] = v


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


SHARED_BYTES = 64 * 1024
"""A value every item holds that pickles to at least this many bytes is put once."""
_SHARED_CACHE: dict[str, Any] = {}
"""In a Ray worker: the shared values of the current ``map``, by object id."""


def _fields(item: object) -> list[Any]:
    """An item's direct parts: a dataclass's fields or a tuple's elements (else none)."""
    if dataclasses.is_dataclass(item) and not isinstance(item, type):
        return [getattr(item, f.name) for f in dataclasses.fields(item)]
    return list(item) if isinstance(item, tuple) else []


def shared_values(items: Sequence[Any]) -> list[Any]:
    """The values that every item holds as a direct part (the very same object) and that
    pickle to at least :data:`SHARED_BYTES`: a campaign's context in each of its chunks."""
    if not items:
        return []
    common = {id(v): v for v in _fields(items[0])}
    for item in items[1:]:
        held = {id(v) for v in _fields(item)}
        common = {k: v for k, v in common.items() if k in held}
        if not common:
            return []
    return [v for v in common.values() if len(pickle.dumps(v, protocol=5)) >= SHARED_BYTES]


def dumps_without(obj: object, shared: Sequence[Any]) -> bytes:
    """``obj`` pickled with every object of ``shared`` left out, as its index in it
    (pickle's persistent ids: :func:`loads_with` puts them back)."""
    index = {id(v): i for i, v in enumerate(shared)}
    buf = io.BytesIO()
    pickler = pickle.Pickler(buf, protocol=5)
    pickler.persistent_id = lambda o: index.get(id(o))  # type: ignore[method-assign]
    pickler.dump(obj)
    return buf.getvalue()


def loads_with(data: bytes, shared: Sequence[Any]) -> Any:
    """The inverse of :func:`dumps_without`."""
    unpickler = pickle.Unpickler(io.BytesIO(data))
    unpickler.persistent_load = lambda i: shared[i]  # type: ignore[method-assign]
    return unpickler.load()


def _apply_chunk(fn: Callable[[Any], Any], chunk: bytes, shared_refs: list[Any]) -> list[Any]:
    """What one Ray task runs: ``fn`` over a chunk of items (pickled by
    :func:`dumps_without`), the shared values fetched once per worker process."""
    import ray

    keys = [ref.hex() for ref in shared_refs]
    if any(k not in _SHARED_CACHE for k in keys):
        _SHARED_CACHE.clear()  # a new map: the previous one's values are not needed
        _SHARED_CACHE.update(zip(keys, ray.get(shared_refs), strict=True))
    return [fn(item) for item in loads_with(chunk, [_SHARED_CACHE[k] for k in keys])]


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
        shared = shared_values(items)
        # The references inside a list: Ray passes them as they are (a top-level one it
        # would resolve, and unpickle, for every task).
        refs = [self._ray.put(v) for v in shared]
        futures = [
            self._task.remote(fn_ref, dumps_without(list(items[i : i + size]), shared), refs)
            for i in range(0, len(items), size)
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
