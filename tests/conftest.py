"""Fixtures of the whole suite: a DP cache of the session's own."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def _session_dp_cache(tmp_path_factory):
    """DP results cached for this session only (``HEV_GYM_CACHE``): no test reads or writes
    the user's ``~/.cache/hev-gym``, so a run computes the same, and takes as long, whatever
    is cached there. Tests that count or damage cache entries set a cache of their own."""
    mp = pytest.MonkeyPatch()
    mp.setenv("HEV_GYM_CACHE", str(tmp_path_factory.mktemp("hev-gym-cache")))
    yield
    mp.undo()
