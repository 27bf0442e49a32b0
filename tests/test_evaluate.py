"""The evaluation protocol (hev_gym.baselines.evaluate) and ``hev-gym evaluate``."""

from __future__ import annotations

import json

import pytest

from hev_gym.baselines.evaluate import (
    POLICIES,
    cache_dir,
    dp_reference,
    dp_references,
    evaluate,
)
from hev_gym.cli import main
from hev_gym.cycles import Cycle
from hev_gym.errors import ParameterError

KEYS = ("config", "cycle", "duration_s", "distance_km", "fuel_g", "fuel_l_per_100km",
        "soc_init", "soc_final", "delta_soc", "soc_corrected_fuel_l_per_100km",
        "charge_sustaining", "charge_sustaining_tolerance", "trace_missed_s",
        "constraint_violations", "percent_above_dp", "track", "knows_cycle",
        "percent_above_own_dp")


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HEV_GYM_CACHE", str(tmp_path / "cache"))


@pytest.mark.parametrize("policy", list(POLICIES))
def test_every_policy_evaluates_with_the_protocol_metrics(policy):
    r = evaluate(policy, "C-3", 16.0, "THESIS-URBAN", ema=0.5, gen=0.0)
    for k in KEYS:
        assert k in r, k
    assert r["cycle"] == "THESIS-URBAN" and r["duration_s"] == 200.0
    assert r["constraint_violations"] == 0
    if policy == "dp":
        # the charge-sustaining DP plan against DP solved for its own final SOC: equal up to
        # DP's discretisation (measured a few tenths of a percent on this 200 s cycle)
        assert abs(r["percent_above_dp"]) < 1.0
        assert r["charge_sustaining"]
    elif r["track"] == "ema_gen":  # DP over the power split at equal final SOC is below
        assert r["percent_above_dp"] >= 0.0
    else:  # the env's ECMS resolves the split finer than DP's 41 levels (it adds the
        # engine-alone command): about 2 % below on this short cycle (aecms-split), DP's
        # discretisation
        assert r["percent_above_dp"] >= -2.5
    assert r["track"] == ("power_split" if policy in ("dp", "ecms-split", "aecms-split",
                                                      "aecms-split-cs")
                          else "ema_gen")
    assert r["knows_cycle"] is (policy in ("dp", "ecms", "ecms-split", "thesis"))
    if r["track"] == "power_split":  # its own DP is the power-split DP
        assert r["percent_above_own_dp"] == r["percent_above_dp"]
    else:  # the (EMA, GEN)-grid DP: a different, higher optimum
        assert r["own_dp_fuel_l_per_100km"] > r["dp_fuel_l_per_100km"]
        assert r["percent_above_own_dp"] < r["percent_above_dp"]
    json.dumps(r)


def test_dp_reference_is_cached_and_reused():
    a = evaluate("constant", "P-4", 16.0, "THESIS-URBAN", ema=1.0, gen=0.0)
    files = list(cache_dir().glob("*.json"))
    assert len(files) == 2  # the power-split DP and the policy's own, the (EMA, GEN) grid's
    b = evaluate("constant", "P-4", 16.0, "THESIS-URBAN", ema=1.0, gen=0.0)
    assert a == b
    assert not list(cache_dir().glob(".*tmp"))  # no half-written entry left


def test_the_dp_policy_replays_its_cached_plan(monkeypatch):
    import hev_gym.baselines.dp as dp

    solved = evaluate("dp", "P-4", 16.0, "THESIS-URBAN")
    plans = list(cache_dir().glob("*.plan.npy"))  # its plan's, and its reference's at its
    assert len(plans) == len(list(cache_dir().glob("*.json"))) == 2  # own final SOC

    def no_solve(*_a, **_k):
        raise AssertionError("solved again")

    monkeypatch.setattr(dp, "solve_dp_targets", no_solve)
    assert evaluate("dp", "P-4", 16.0, "THESIS-URBAN") == solved
    for path in plans:  # a damaged plan is solved afresh, not replayed
        path.write_bytes(b"damaged")
    with pytest.raises(AssertionError, match="solved again"):
        evaluate("dp", "P-4", 16.0, "THESIS-URBAN")
    monkeypatch.undo()
    assert evaluate("dp", "P-4", 16.0, "THESIS-URBAN") == solved
    assert not list(cache_dir().glob(".*tmp"))


def test_ecms_tuning_is_cached(monkeypatch):
    import hev_gym.baselines.ecms as ecms

    tuned = evaluate("ecms", "P-4", 16.0, "THESIS-URBAN", with_dp=False)
    (entry,) = (cache_dir().parent / "tuning").glob("*.json")

    def no_tuning(*_a, **_k):
        raise AssertionError("tuned again")

    monkeypatch.setattr(ecms, "tune_equivalence_factor", no_tuning)
    assert evaluate("ecms", "P-4", 16.0, "THESIS-URBAN", with_dp=False) == tuned
    with pytest.raises(AssertionError, match="tuned again"):  # another cycle: its own
        evaluate("ecms", "P-4", 16.0, "ECE-15", with_dp=False)
    with pytest.raises(AssertionError, match="tuned again"):  # no cache: tuned
        evaluate("ecms", "P-4", 16.0, "THESIS-URBAN", with_dp=False, use_cache=False)
    entry.write_text("{damaged", encoding="utf-8")
    with pytest.raises(AssertionError, match="tuned again"):  # a damaged entry: tuned
        evaluate("ecms", "P-4", 16.0, "THESIS-URBAN", with_dp=False)
    monkeypatch.undo()
    assert evaluate("ecms", "P-4", 16.0, "THESIS-URBAN", with_dp=False) == tuned
    assert not list(entry.parent.glob(".*tmp"))


def test_dp_cache_entries_are_keyed_by_the_code(monkeypatch):
    """Another code (an upgrade, an edited checkout) never reads this code's optimum."""
    from hev_gym.baselines import evaluate as ev

    cycle = ev._episode_cycle("THESIS-URBAN", None)
    key = ev._dp_key("P-4", 16.0, cycle, 0.8, 0.8, ev.DP_GRID)
    assert ev._dp_key("P-4", 16.0, cycle, 0.8, 0.8, ev.DP_GRID) == key
    digest = ev.code_digest()
    assert len(digest) == 64 and ev.code_digest() == digest
    monkeypatch.setattr(ev, "code_digest", lambda: "0" * 64)
    assert ev._dp_key("P-4", 16.0, cycle, 0.8, 0.8, ev.DP_GRID) != key


def test_user_errors():
    with pytest.raises(ParameterError, match="valid: constant"):
        evaluate("nope")
    with pytest.raises(ParameterError, match="--ema and --gen"):
        evaluate("constant")
    with pytest.raises(ParameterError, match="duration_s"):
        evaluate("thesis", duration_s=-5, with_dp=False)


def test_cli_evaluate_json(capsys):
    assert main(["evaluate", "--policy", "thesis", "--config", "C-3", "--em-kw", "16",
                 "--cycle", "THESIS-URBAN", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    for k in KEYS:
        assert k in r
    assert main(["evaluate", "--policy", "constant", "--cycle", "THESIS-URBAN"]) == 2
    assert "--ema and --gen" in capsys.readouterr().err


def test_power_split_track_policies_run_on_the_equivalence_factor_action():
    r = evaluate("aecms-split", "C-3", 16.0, "THESIS-URBAN", with_dp=False, record=True)
    assert r["_episode"].settings.action_type == "equivalence_factor"
    assert r["track"] == "power_split" and not r["knows_cycle"]
    assert "percent_above_own_dp" not in r  # no DP asked for


def test_duration_repeats_the_cycle():
    r = evaluate("thesis-auto", "C-3", 16.0, "THESIS-URBAN", duration_s=400, with_dp=False)
    assert r["duration_s"] == 400.0
    assert "percent_above_dp" not in r


def test_env_options_reach_the_env_and_may_not_set_the_problem():
    base = evaluate("aecms-split-cs", "C-3", 16.0, "EUDC", with_dp=False)
    hard = evaluate("aecms-split-cs", "C-3", 16.0, "EUDC", with_dp=False,
                    env_options={"stop_decel_mps2": 2.0})
    assert hard["delta_soc"] > base["delta_soc"] + 0.005  # counts less charge returned
    with pytest.raises(ParameterError, match="env_options may not set config, cycle"):
        evaluate("aecms-split-cs", env_options={"cycle": "UDDS", "config": "P-4"})


def test_dp_references_solve_in_chunks_as_one_by_one(monkeypatch):
    """Final SOCs more than one solve takes (here 2, by the memory bound) are solved in
    chunks, each answer in its target's place; an infeasible target is its error, not a
    failure of the others; each equals dp_reference's one by one."""
    import hev_gym.baselines.dp as dp

    cycle = Cycle.from_speed_mps("SHORT", [0.0, 0.0, 3.0, 6.0, 6.0, 6.0, 3.0, 0.0])
    per_target = cycle.n_samples * 401 * 8
    monkeypatch.setattr(dp, "MAX_TARGETS_BYTES", 2 * per_target)
    assert dp.targets_per_solve(cycle.n_samples - 1, 401) == 2
    targets = [0.8, 0.7999, 0.9, 0.79, 0.8001]  # 0.9: more than 7 s can charge
    refs = dp_references("C-3", 16.0, cycle, 0.8, targets, use_cache=False, track="ema_gen")
    for x, ref in zip(targets, refs, strict=True):
        try:
            alone = dp_reference("C-3", 16.0, cycle, 0.8, x, use_cache=False, track="ema_gen")
        except dp.DPInfeasibleError as exc:
            assert isinstance(ref, dp.DPInfeasibleError) and str(ref) == str(exc)
            continue
        assert ref == {k: v for k, v in alone.items() if k != "_result"}
    assert any(isinstance(ref, Exception) for ref in refs)


def test_a_cache_write_that_fails_leaves_no_file_behind(tmp_path, monkeypatch):
    import hev_gym.baselines.evaluate as ev

    def full_disk(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ev.os, "replace", full_disk)
    ev._write_cache(tmp_path / "dp" / "key.json", b"{}")  # (no error: the cache is optional)
    assert list((tmp_path / "dp").iterdir()) == []
