"""Independent runs spread over worker processes (the local sweeps and the benchmark).

Workers are *spawned*, not forked: numba's OpenMP threads and torch do not survive a fork.
Each result comes back as soon as its run ends, tagged with the run's index, so the caller
keeps its own order; an error in a run is raised in the caller, and what is still queued is
cancelled when the caller stops reading (an error, an interrupt, ``close()``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["MAX_WORKERS", "WORKERS_PER_CORE", "WorkerPool", "default_workers",
           "max_local_workers", "run_unordered", "serial_numba"]

#: the most CPUs a command asks of a Ray cluster (``--address``)
MAX_WORKERS = 1024
#: the most worker processes per core a command starts on this machine: the runs are
#: CPU-bound, so more only cost memory (each holds an interpreter and the plant, and for the
#: agents torch: about 0.5 GB)
WORKERS_PER_CORE = 4


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def max_local_workers() -> int:
    """The most worker processes a command starts on this machine (``--workers``):
    :data:`WORKERS_PER_CORE` per usable core."""
    return WORKERS_PER_CORE * default_workers()


def serial_numba() -> None:
    """A worker's initializer: the plant steps on one thread, as the processes are the
    parallelism (each on numba's threads would put twice the threads on the cores)."""
    import numba

    numba.set_num_threads(1)


class WorkerPool:
    """Worker processes kept for several rounds of runs (:meth:`unordered`): up to
    ``workers`` spawned processes, each started with ``initializer`` when a run finds no
    idle one (so no more than the rounds have runs at once) and reused by the next rounds,
    their imports and loaded code kept; with ``workers <= 1`` the runs go one after another
    in this process (without the initializer). Leaving the ``with`` block (or
    :meth:`close`) stops the workers."""

    def __init__(self, workers: int, initializer: Callable[[], None] | None = None) -> None:
        self.workers = workers
        self._initializer = initializer
        self._pool: Any = None

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def unordered(self, fn: Callable[..., Any],
                  args: Sequence[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
        """``(i, fn(*args[i]))`` for every run, as each finishes. ``fn`` and the arguments
        must pickle."""
        return self.unordered_calls([(fn, a) for a in args])

    def unordered_calls(self, calls: Sequence[tuple[Callable[..., Any], tuple[Any, ...]]],
                        ) -> Iterator[tuple[int, Any]]:
        """``(i, f(*a))`` for every ``(f, a)`` of ``calls``, as each finishes: runs of
        different functions in one round, so that no worker waits for the others' kind to
        end."""
        if self.workers <= 1 or not calls:
            for i, (fn, a) in enumerate(calls):
                yield i, fn(*a)
            return
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        if self._pool is None:  # (it starts a process only when no started one is idle)
            self._pool = ProcessPoolExecutor(max_workers=self.workers,
                                             mp_context=mp.get_context("spawn"),
                                             initializer=self._initializer)
        pending = {self._pool.submit(fn, *a): i for i, (fn, a) in enumerate(calls)}
        try:
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    i = pending.pop(fut)
                    yield i, fut.result()
        finally:
            for fut in pending:
                fut.cancel()


def run_unordered(fn: Callable[..., Any], args: Sequence[tuple[Any, ...]], workers: int,
                  initializer: Callable[[], None] | None = None) -> Iterator[tuple[int, Any]]:
    """``(i, fn(*args[i]))`` for every run, as each finishes: in ``workers`` spawned
    processes (each started with ``initializer``), or one after another in this process when
    ``workers <= 1`` (without the initializer); one round of a :class:`WorkerPool`."""
    with WorkerPool(workers, initializer) as pool:
        yield from pool.unordered(fn, args)
