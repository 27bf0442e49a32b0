"""Fixtures of the whole suite: a DP cache of the session's own, the compile notice silenced,
benchmarks in the test's process, and the one Appendix-A reproduction three modules read;
the plant step compiled once before the xdist workers start."""

from __future__ import annotations

import contextlib
import io

import pytest


def pytest_configure(config):
    """With xdist workers, compile the plant step into numba's cache first, its entry points
    split over processes side by side (:func:`hev_gym.plant.warmup.precompile`): else every
    worker compiles all of them at once, each several minutes of CPU time
    (``benchmarks/bench_compile.py``). A few seconds when the cache already holds them. Not
    in the workers themselves (they have ``workerinput``), nor without workers."""
    numprocesses = getattr(config.option, "numprocesses", None)
    if hasattr(config, "workerinput") or not numprocesses:
        return
    import os

    from hev_gym.plant import jit, warmup

    # (each warm-up process would print the notice into pytest's output; the session
    # fixture below silences it for the tests anyway)
    os.environ.setdefault(jit.QUIET_VARIABLE, "1")
    warmup.precompile()


@pytest.fixture(scope="session", autouse=True)
def _session_dp_cache(tmp_path_factory):
    """DP results cached for this session only (``HEV_GYM_CACHE``): no test reads or writes
    the user's ``~/.cache/hev-gym``, so a run computes the same, and takes as long, whatever
    is cached there. Tests that count or damage cache entries set a cache of their own."""
    mp = pytest.MonkeyPatch()
    mp.setenv("HEV_GYM_CACHE", str(tmp_path_factory.mktemp("hev-gym-cache")))
    yield
    mp.undo()


@pytest.fixture(scope="session", autouse=True)
def _quiet_compile():
    """The plant's compile notice silenced for the session and its subprocesses: on a cold
    numba cache it would land in the stderr of whichever test compiles first, and fail the
    tests that check stderr. tests/test_compile_notice.py checks it in processes of its own."""
    from hev_gym.plant import jit

    mp = pytest.MonkeyPatch()
    mp.setenv(jit.QUIET_VARIABLE, "1")
    yield
    mp.undo()


@pytest.fixture(scope="session", autouse=True)
def _benchmark_in_process():
    """Benchmarks run in the test's own process unless a test asks for workers: the suite
    already keeps the cores busy with its own (xdist) workers."""
    from hev_gym.experiments import processes

    mp = pytest.MonkeyPatch()
    mp.setattr(processes, "default_workers", lambda: 1)
    yield
    mp.undo()


@pytest.fixture(scope="session")
def appendix_a_reproduction(tmp_path_factory):
    """``hev-gym reproduce appendix-a`` run once for the session: (its output directory, what
    it printed). Tests read the files; none writes there."""
    from hev_gym.cli import main

    out = tmp_path_factory.mktemp("appendix-a") / "out"  # (the command creates it)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        rc = main(["reproduce", "appendix-a", "--out", str(out)])
    assert rc == 0, printed.getvalue()
    return out, printed.getvalue()
