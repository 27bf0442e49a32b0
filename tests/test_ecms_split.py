"""ECMS and A-ECMS over the power split (hev_gym.baselines.ecms_split): the predict protocol,
the causality of ``aecms-split``, ``ecms-split``'s tuning, and the tuning script's cycles."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hev_gym  # noqa: F401
from hev_gym.agents.protocol import TEST_CYCLES, TRAIN_CYCLES
from hev_gym.baselines.ecms import ECMSPolicy, tune_equivalence_factor
from hev_gym.baselines.ecms_split import (
    ACTION_TYPE,
    AECMS_SPLIT_DEFAULT,
    AECMS_SPLIT_SETTINGS,
    AdaptiveSplitECMSPolicy,
    SplitECMSPolicy,
    aecms_split_settings,
    tune_split_equivalence_factor,
)
from hev_gym.baselines.evaluate import run_episode
from hev_gym.errors import ParameterError

ENV_ID = "hev_gym/PowerManager-v0"


def _env(config="C-3", cycle="THESIS-URBAN", **kw):
    return gym.make(ENV_ID, config=config, em_kw=16, cycle=cycle, soc_init=0.8,
                    action_type=ACTION_TYPE, **kw)


def test_predict_protocol_and_the_action_of_s():
    env = _env()  # equivalence_factor_range (1.5, 4.5): s 3.0 is the action 0
    obs, _ = env.reset(seed=0)
    for s, want in ((3.0, 0.0), (1.5, -1.0), (4.5, 1.0), (2.25, -0.5), (9.0, 1.0)):
        action, state = SplitECMSPolicy(env, s).predict(obs)
        assert action.shape == (1,) and action.dtype == np.float32 and state is None
        assert action[0] == pytest.approx(want, abs=1e-6), s
        assert env.action_space.contains(action)
    pol = AdaptiveSplitECMSPolicy(env, s0=3.0, kp=20.0)
    batch = np.stack([obs, obs, obs])
    acts, _ = pol.predict(batch)
    assert acts.shape == (3, 1)
    np.testing.assert_array_equal(acts[0], pol.predict(obs)[0])
    # the env applies the s the policy meant: its info reports the action unclipped
    _, _, _, _, info = env.step(acts[0])
    assert not info["action_clipped"]


def test_adaptive_feedback_sign():
    env = _env()
    pol = AdaptiveSplitECMSPolicy(env, s0=3.0, kp=20.0, soc_target=0.8)
    np.testing.assert_allclose(pol.equivalence_factor(np.array([0.75, 0.8, 0.85])),
                               [4.0, 3.0, 2.0])  # low SOC makes battery energy dearer


def test_aecms_split_settings_depend_on_the_powertrain_only():
    """Causality: the same (s0, kp, target) whatever the evaluated cycle, so the same
    action for the same observation; the tuned entries, and the default elsewhere."""
    for config in ("C-3", "P-4"):
        pols = [AdaptiveSplitECMSPolicy(_env(config, cycle))
                for cycle in (*TRAIN_CYCLES[:2], *TEST_CYCLES[:2])]
        assert len({(p.s, p.kp, p.soc_target) for p in pols}) == 1
        assert (pols[0].s, pols[0].kp) == AECMS_SPLIT_SETTINGS[(config, 16.0)]
        obs, _ = _env(config).reset(seed=0)
        assert len({float(p.predict(obs)[0][0]) for p in pols}) == 1
    assert aecms_split_settings("P-1", 16) == AECMS_SPLIT_DEFAULT
    assert aecms_split_settings("C-3", 20) == AECMS_SPLIT_DEFAULT


def test_ecms_split_tuned_on_the_cycle_is_charge_sustaining():
    env = _env("P-4")
    s, m = tune_split_equivalence_factor(env)
    assert m["charge_sustaining"], m["delta_soc"]
    lo, hi = (1.5, 4.5)
    assert lo < s < hi
    again = run_episode(env, SplitECMSPolicy(env, s))
    assert again["delta_soc"] == pytest.approx(m["delta_soc"], abs=1e-12)


def test_one_tuner_for_both_ecms():
    """tune_equivalence_factor drives whichever controller make_policy builds."""
    env = _env()
    built = []

    def make(e, s):
        built.append(s)
        return SplitECMSPolicy(e, s)

    s, _ = tune_equivalence_factor(env, 1.5, 4.5, iterations=3, make_policy=make)
    assert built[0] == pytest.approx(3.0) and len(built) <= 3 and s in built
    with pytest.raises(ParameterError, match="make_policy"):
        tune_equivalence_factor(env, make_policy=make, ema_levels=3)
    with pytest.raises(ParameterError, match="low < high"):
        tune_equivalence_factor(env, 4.0, 2.0, make_policy=make)
    grid_env = gym.make(ENV_ID, config="C-3", em_kw=16, cycle="THESIS-URBAN")
    s, _ = tune_equivalence_factor(grid_env, iterations=2, ema_levels=3, gen_levels=2)
    assert isinstance(ECMSPolicy(grid_env, s), ECMSPolicy)


def test_bad_arguments_are_clear():
    with pytest.raises(ParameterError, match="action_type='equivalence_factor'"):
        SplitECMSPolicy(gym.make(ENV_ID, cycle="THESIS-URBAN"), 3.0)
    with pytest.raises(ParameterError, match="s must be"):
        SplitECMSPolicy(_env(), float("nan"))
    with pytest.raises(ParameterError, match="kp must be"):
        AdaptiveSplitECMSPolicy(_env(), kp=-1.0)


def test_the_tuning_script_runs_the_training_cycles_only(monkeypatch, capsys):
    """experiments/tune_aecms_split.py chooses (s0, kp) without reading a test cycle (DP is
    stubbed out here: what is checked is which cycles it loads, and its objective)."""
    import hev_gym.baselines.evaluate as evaluate
    import hev_gym.cycles as cycles
    from hev_gym.experiments import tune_aecms_split as script

    loaded = []
    real = cycles.load_cycle

    def spy(name, *a, **k):
        loaded.append(name)
        return real(name, *a, **k)

    monkeypatch.setattr(cycles, "load_cycle", spy)
    monkeypatch.setattr(evaluate, "percent_above_dp",
                        lambda m, *a, **k: (100.0 * m["fuel_l_per_100km"], {}))
    assert script.main(["--configs", "C-3", "--s0", "2.9,3.1", "--kp", "20"]) == 0
    assert set(loaded) == set(TRAIN_CYCLES) and not set(loaded) & set(TEST_CYCLES)
    out = capsys.readouterr().out
    assert "chosen for C-3 at 16 kW: s0 = " in out and out.count("**chosen**") == 1


def test_the_objective_is_fuel_with_the_charge_held():
    from hev_gym.experiments.tune_aecms_split import HELD_DELTA_SOC, choose

    def cand(cs, pct, dsoc):
        return {"cs": cs, "mean_percent_above_dp": pct, "max_abs_delta_soc": dsoc}

    drains = cand(0, -1.0, HELD_DELTA_SOC + 0.01)  # least fuel, but the charge not held
    held = cand(1, 0.3, 0.040)
    stiff = cand(5, 4.0, 0.009)  # every cycle charge-sustaining, at 4 % more fuel
    tie = cand(2, 0.3, 0.030)
    assert choose([drains, held, stiff]) is held
    assert choose([drains, held, stiff, tie]) is tie  # equal fuel: the smaller drift
    assert choose([drains]) is drains  # none holds it: the least fuel of all
