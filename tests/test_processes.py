"""Worker processes (hev_gym.experiments.processes): rounds of runs on one pool."""

from __future__ import annotations

import multiprocessing
import os

import numba
import pytest

from hev_gym.experiments.processes import WorkerPool, run_unordered, serial_numba


def test_a_pool_keeps_its_workers_for_the_next_round():
    """Two rounds on one WorkerPool run on the same (at most ``workers``) spawned processes,
    each started with the initializer; every run's result comes back with its index."""
    with WorkerPool(2, serial_numba) as pool:
        first = dict(pool.unordered(os.getpid, [()] * 6))
        second = dict(pool.unordered(os.getpid, [()] * 6))
        threads = {n for _, n in pool.unordered(numba.get_num_threads, [()] * 4)}
        alive = {p.pid for p in multiprocessing.active_children()}
    assert sorted(first) == sorted(second) == list(range(6))
    # Which worker takes which run is the scheduler's choice (a worker that starts first
    # may take a whole round), so the check is on the processes, not on a round's share:
    # the first round's workers are still alive after the second, and no more were started.
    workers = set(first.values()) | set(second.values())
    assert 1 <= len(workers) <= 2 and os.getpid() not in workers
    assert workers <= alive
    assert threads == {1}  # (serial_numba in every worker)


def test_a_pool_starts_workers_as_its_rounds_need_them():
    """A round of one run starts one worker; a larger round later starts more, up to
    ``workers`` (the pool is not sized by its first round)."""
    before = {p.pid for p in multiprocessing.active_children()}  # (others' children)
    with WorkerPool(2) as pool:
        assert dict(pool.unordered(os.getpid, [()])).keys() == {0}
        assert len({p.pid for p in multiprocessing.active_children()} - before) == 1
        list(pool.unordered(os.getpid, [()] * 4))
        assert len({p.pid for p in multiprocessing.active_children()} - before) == 2


def test_one_worker_runs_in_this_process_and_errors_reach_the_caller():
    assert dict(run_unordered(os.getpid, [()] * 3, 1)) == dict.fromkeys(range(3), os.getpid())
    assert list(run_unordered(os.getpid, [], 2)) == []
    with pytest.raises(ValueError, match="invalid literal"), WorkerPool(2) as pool:
        list(pool.unordered(int, [("1",), ("x",)]))


def test_one_round_runs_calls_of_different_functions():
    """``unordered_calls``: each (function, arguments) of the round answered with its index,
    on the workers and in this process alike."""
    calls = [(int, ("7",)), (os.getpid, ()), (float, ("2.5",)), (divmod, (7, 2))]
    for workers in (2, 1):
        with WorkerPool(workers) as pool:
            got = dict(pool.unordered_calls(calls))
        assert sorted(got) == [0, 1, 2, 3]
        assert (got[0], got[2], got[3]) == (7, 2.5, (3, 1))
        assert (got[1] == os.getpid()) == (workers == 1)
