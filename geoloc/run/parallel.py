"""Run a pipeline's per-item function serially, on threads of this process or on a Dask distributed cluster,
streaming results back.

- serial (default): items run in this process, in order, with the aligner the caller built;
- ``threads=N``: N items at a time on threads of this process, each thread with its own aligner built from the
  recipe and one torch / OpenCV compute thread (their kernels release the GIL, so N threads keep N cores busy,
  with no process to start and nothing to copy);
- ``workers=N``: a local cluster of N single-threaded worker processes (``distributed.LocalCluster``);
- ``scheduler=ADDRESS``: an existing Dask cluster. Its workers must import geoloc and see the data
  and output paths; start them with one thread each (``dask worker ADDRESS --nthreads 1``), since
  a worker process runs one geoloc task at a time (aligners are not assumed thread-safe).

A task is ``fn(aligner, item, *shared)``. Each worker process builds the aligner once, from a
:class:`Recipe` (the pipelines': name, config, device), and runs with one torch / OpenCV thread. Results are
yielded as they finish (``as_completed``) with at most ``window`` Dask tasks in flight, so the caller can
log each one as it arrives and a million-item run never sits in the scheduler at once. Items that take
less than ``BATCH_SECONDS`` travel in batches (one Dask task runs several), sized from the measured time
per item, so the scheduler's few milliseconds per task do not dominate cheap items; items of a second
or more travel one by one. Completion order is not item order: callers that need outputs identical to a
serial run sort by item index. A task that raises (or whose worker dies) yields its one-line error instead
of a value.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import itertools
import logging
import os
import threading
import time
from typing import Any, Callable, Iterable, Iterator, Protocol, runtime_checkable

from geoloc.errors import ConfigError
from geoloc.run.compute_threads import set_compute_threads

#: Dask tasks in flight per worker thread: enough to keep workers busy while results travel back.
IN_FLIGHT_PER_THREAD = 2
#: Target duration of one Dask task: cheaper items are batched up to this (and at most ``MAX_BATCH`` items).
BATCH_SECONDS = 0.25
MAX_BATCH = 1000


@runtime_checkable
class Recipe(Protocol):
    """What a worker needs to build a task's aligner (hashable, picklable): ``create()`` builds it there,
    ``check()`` raises at once for a recipe that cannot work (an unknown name, a bad config).
    :class:`geoloc.localization.cascade.AlignerSpec` is the pipelines' one."""

    def create(self): ...

    def check(self) -> None: ...


@dataclasses.dataclass(frozen=True)
class Done:
    """One finished item: its position in the input, and its value or a one-line error."""

    index: int
    value: Any = None
    error: str | None = None


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


# ------------------------------------------------------------------------------------------- worker side
_CACHE: dict[Recipe, Any] = {}
_CACHE_LOCK = threading.Lock()  # held while a task runs: one task at a time per worker process


def worker_aligner(spec: Recipe):
    """The aligner of ``spec`` in this process, built on first use (call with ``_CACHE_LOCK`` held); one compute
    thread per worker process (several workers share the cores)."""
    if spec not in _CACHE:
        set_compute_threads(1)
        _CACHE[spec] = spec.create()
        set_compute_threads(1)  # the aligner may have imported torch
    return _CACHE[spec]


def _warm(spec: Recipe) -> str:
    with _CACHE_LOCK:
        return worker_aligner(spec).name


def _batch(fn: Callable, spec: Recipe, items: list, shared: tuple) -> tuple[list[tuple[bool, Any]], float]:
    """``fn`` over a batch of items on a worker: ([(ok, value or one-line error)], seconds)."""
    with _CACHE_LOCK:
        aligner = worker_aligner(spec)
        t0 = time.perf_counter()
        out = []
        for item in items:
            try:
                out.append((True, fn(aligner, item, *shared)))
            except Exception as exc:  # one item's crash must not take its batch with it
                out.append((False, _one_line(exc)))
        return out, time.perf_counter() - t0


# ------------------------------------------------------------------------------------------- executors
def _recipe(aligner, why: str) -> Recipe:
    """``aligner`` when it is a :class:`Recipe`; a :class:`ConfigError` saying ``why`` a built one cannot do."""
    if not isinstance(aligner, Recipe):
        raise ConfigError(
            f"{why}: give its recipe, not a built aligner",
            hint="geoloc.localization.cascade.AlignerSpec.from_aligner(aligner)",
        )
    return aligner


def usable_cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class SerialExecutor:
    """Items one after the other in this process (the default)."""

    distributed = False
    needs_recipe = False  # runs the aligner the caller built
    workers = 1

    def __init__(self):
        self._aligners: dict[Recipe, Any] = {}

    def aligner(self, spec: Recipe):
        if spec not in self._aligners:
            self._aligners[spec] = spec.create()
        return self._aligners[spec]

    def map(self, fn: Callable, items: Iterable, aligner, *shared) -> Iterator[Done]:
        """``fn(aligner, item, *shared)`` per item, in order; ``aligner`` is an aligner or a :class:`Recipe`."""
        al = self.aligner(aligner) if isinstance(aligner, Recipe) else aligner
        for i, item in enumerate(items):
            try:
                value = fn(al, item, *shared)
            except Exception as exc:  # one item's crash must not end the run (as on a cluster)
                yield Done(i, error=_one_line(exc))
            else:
                yield Done(i, value)

    def close(self) -> None:
        self._aligners.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ThreadExecutor:
    """``threads`` items at a time on threads of this process, yielded as they finish (at most ``window`` in
    flight). Every thread builds its own aligner from the recipe once and keeps it (aligners are not assumed
    thread-safe; the first thread gets the one :meth:`aligner` built), and the process runs with one torch /
    OpenCV compute thread while the executor is open, so the threads, not the kernels, share the cores."""

    distributed = False
    needs_recipe = True

    def __init__(self, threads: int, window: int | None = None):
        if threads < 1:
            raise ConfigError(f"--threads must be ≥ 1, got {threads}")
        self.workers = threads
        self._window = window or IN_FLIGHT_PER_THREAD * threads
        self._built: dict[Recipe, Any] = {}
        self._handed: set[Recipe] = set()
        self._lock = threading.Lock()
        self._local = threading.local()
        self._pool = concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix="geoloc-item")
        self._restore = set_compute_threads(1)

    def aligner(self, spec: Recipe):
        """The recipe's aligner, built now in this thread (so an unavailable one fails at once)."""
        with self._lock:
            if spec not in self._built:
                self._built[spec] = spec.create()
                set_compute_threads(1)  # the aligner may have imported torch
            return self._built[spec]

    def _thread_aligner(self, spec: Recipe):
        mine = self._local.__dict__.setdefault("aligners", {})
        if spec not in mine:
            with self._lock:
                first = spec not in self._handed
                self._handed.add(spec)
            mine[spec] = self._built[spec] if first else spec.create()
        return mine[spec]

    def map(self, fn: Callable, items: Iterable, aligner, *shared) -> Iterator[Done]:
        """``fn(aligner, item, *shared)`` per item on the threads, yielded as they finish; ``aligner`` is a
        :class:`Recipe` (a built aligner cannot be shared between threads)."""
        spec = _recipe(aligner, "a threaded run builds one aligner per thread")
        self.aligner(spec)

        def run(i: int, item) -> Done:
            try:
                return Done(i, fn(self._thread_aligner(spec), item, *shared))
            except Exception as exc:  # one item's crash must not end the run
                return Done(i, error=_one_line(exc))

        todo = enumerate(items)
        running = {self._pool.submit(run, i, item) for i, item in itertools.islice(todo, self._window)}
        try:
            while running:
                done, running = concurrent.futures.wait(running, return_when=concurrent.futures.FIRST_COMPLETED)
                for fut in done:
                    nxt = next(todo, None)
                    if nxt is not None:
                        running.add(self._pool.submit(run, *nxt))
                    yield fut.result()
        finally:
            # An interrupted run: the items not started are dropped, those running finish (their records are not
            # logged, so a resumed run redoes them).
            for fut in running:
                fut.cancel()
            concurrent.futures.wait(running)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._built.clear()
        self._restore()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class DaskExecutor:
    """Items on a Dask distributed cluster: a local one (``workers``) or an existing one (``scheduler``)."""

    distributed = True
    needs_recipe = True

    def __init__(
        self,
        workers: int | None = None,
        scheduler: str | None = None,
        window: int | None = None,
        timeout_s: float = 60.0,
    ):
        from distributed import Client, LocalCluster

        self.cluster = None
        try:
            if scheduler:
                self.client = Client(scheduler, timeout=timeout_s)
            else:
                self.cluster = LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
                self.client = Client(self.cluster, timeout=timeout_s)
            if scheduler:
                self.client.wait_for_workers(1, timeout=timeout_s)
        except OSError as exc:  # TimeoutError included: no scheduler at that address
            self.close()
            raise ConfigError(
                f"cannot reach the Dask scheduler {scheduler or '(local)'}: {_one_line(exc)}",
                hint="check --scheduler (e.g. tcp://host:8786) and that it has workers",
            ) from exc
        except BaseException:
            self.close()
            raise
        self._window = window

    @property
    def workers(self) -> int:
        return len(self.client.scheduler_info()["workers"])

    def _threads(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def warm(self, spec: Recipe) -> None:
        """Build the aligner on every worker now, so an unavailable aligner fails the run at once."""
        spec.check()
        addresses = list(self.client.scheduler_info()["workers"])
        futures = [
            self.client.submit(_warm, spec, workers=[a], allow_other_workers=False, pure=False) for a in addresses
        ]
        try:
            self.client.gather(futures)
        finally:
            self.client.cancel(futures)

    def map(self, fn: Callable, items: Iterable, aligner, *shared) -> Iterator[Done]:
        """``fn(aligner, item, *shared)`` per item on the workers, yielded as they finish."""
        from distributed import as_completed

        todo = enumerate(items)
        first = next(todo, None)
        if first is None:
            return
        todo = itertools.chain([first], todo)
        spec = _recipe(aligner, "a distributed run builds its aligner on the workers")
        self.warm(spec)
        (shared_f,) = self.client.scatter([tuple(shared)], broadcast=True, hash=False)
        window = self._window or IN_FLIGHT_PER_THREAD * self._threads()
        index: dict[str, list[int]] = {}
        pending = as_completed()
        size = 1  # items per Dask task, from the time per item measured so far

        def submit_next() -> None:
            batch = list(itertools.islice(todo, size))
            if batch:
                f = self.client.submit(_batch, fn, spec, [item for _, item in batch], shared_f, pure=False)
                index[f.key] = [i for i, _ in batch]
                pending.add(f)

        try:
            for _ in range(window):
                submit_next()
            for fut in pending:
                positions = index.pop(fut.key)
                try:
                    results, seconds = fut.result()
                    size = max(1, min(MAX_BATCH, int(BATCH_SECONDS * len(positions) / max(seconds, 1e-6))))
                except Exception as exc:  # the worker died (KilledWorker) or the batch could not run
                    results = [(False, _one_line(exc))] * len(positions)
                fut.release()
                submit_next()
                for i, (ok, value) in zip(positions, results):
                    yield Done(i, value) if ok else Done(i, error=value)
        finally:
            left = list(pending.futures)
            if left:
                self.client.cancel(left)
            shared_f.release()

    def close(self) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: ``threads=None`` runs this many items at a time at most (one per usable core up to it).
MAX_AUTO_THREADS = 8


def open_executor(workers: int | None = None, scheduler: str | None = None, threads: int | None = 1, **kwargs):
    """Serial by default (``threads`` 1); ``threads`` > 1: that many threads of this process (None: one per usable
    core, at most :data:`MAX_AUTO_THREADS`); a local Dask cluster of ``workers`` processes; or the cluster at
    ``scheduler`` (``threads`` None then means nothing; a number is refused).

    Use as a context manager, so the threads, the cluster and its worker processes are always shut down.
    """
    if workers is not None and scheduler:
        raise ConfigError(
            "give --workers or --scheduler, not both",
            hint="--workers N starts a local cluster; --scheduler ADDRESS joins an existing one",
        )
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be ≥ 1, got {workers}")
    if threads is not None and threads < 1:
        raise ConfigError(f"--threads must be ≥ 1, got {threads}")
    if workers is None and not scheduler:
        n = min(usable_cores(), MAX_AUTO_THREADS) if threads is None else threads
        return ThreadExecutor(n, **kwargs) if n > 1 else SerialExecutor()
    if threads not in (None, 1):
        raise ConfigError(
            "--threads runs items on this process: give it or --workers/--scheduler, not both",
            hint="a Dask worker runs one item at a time; start more workers instead",
        )
    return DaskExecutor(workers=workers, scheduler=scheduler, **kwargs)
