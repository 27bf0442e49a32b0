"""DP (the protocol's reference: the full power split) is at most every baseline, on every
shipped cycle, for C-3 and P-4 at 16 kW, at equal final SOC (``percent_above_dp`` >= 0:
DP solved for the policy's own final SOC, final >= it). No tolerance: DP's cost is that of
a real trajectory of the plant (the forward simulation, replayed by the env), so it being
below a policy is a fact, not an estimate; refining DP's grid moves it down, not up, in
trend. The smallest margin measured is +0.2 % (P-4, THESIS-HIGHWAY, A-ECMS; docs/dp.md).
Where a policy misses more of the trace than DP it does less work and its fuel does not
compare; measured once (C-3 US06, the thesis' controller), and checked to be that case.
The full sweep is slow (22 cases, 253 s on this 2-core machine idle); the default run keeps two
strong baselines on the short cycles."""

from __future__ import annotations

import pytest

from hev_gym.baselines.evaluate import evaluate
from hev_gym.cycles import list_cycles

BASELINES = [("thesis", {}), ("thesis-auto", {}), ("rule", {}), ("bcs", {}), ("ecms", {}),
             ("aecms", {}), ("constant", {"ema": 0.5, "gen": 0.5}),
             ("constant", {"ema": 1.0, "gen": 0.25})]


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HEV_GYM_CACHE", str(tmp_path / "cache"))


def _check(policy, kw, config, cycle):
    r = evaluate(policy, config, 16.0, cycle, **kw)
    assert r["percent_above_dp"] is not None, r.get("dp_note")
    if r["percent_above_dp"] < 0.0 and r["trace_missed_s"] > r["dp_trace_missed_s"]:
        # the one exception measured: C-3 US06, the thesis' controller misses 43 s of the
        # trace (DP 8 s, those no control avoids) and so burns 0.14 % less than DP: less
        # work, not better control (docs/dp.md)
        assert (config, cycle, policy) == ("C-3", "US06", "thesis"), r
        return
    assert r["percent_above_dp"] >= 0.0, (policy, kw, config, cycle, r["percent_above_dp"])


@pytest.mark.parametrize("config", ["C-3", "P-4"])
@pytest.mark.parametrize(("policy", "cycle"), [("aecms", "THESIS-URBAN"), ("bcs", "ECE-15")])
def test_dp_at_most_strong_baselines_on_short_cycles(policy, cycle, config):
    """(ECMS on THESIS-URBAN for C-3: tests/test_evaluate.py.)"""
    _check(policy, {}, config, cycle)


@pytest.mark.slow
@pytest.mark.parametrize("cycle", list_cycles())
@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_dp_at_most_every_baseline_on_every_shipped_cycle(config, cycle):
    for policy, kw in BASELINES:
        _check(policy, kw, config, cycle)
