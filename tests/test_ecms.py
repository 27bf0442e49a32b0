"""ECMS and adaptive ECMS (hev_gym.baselines.ecms)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hev_gym  # noqa: F401
from hev_gym.baselines.ecms import (
    AdaptiveECMSPolicy,
    ECMSPolicy,
    run_episode,
    tune_equivalence_factor,
)
from hev_gym.errors import ParameterError

ENV_ID = "hev_gym/PowerManager-v0"


def _env(config="C-3", cycle="THESIS-URBAN"):
    return gym.make(ENV_ID, config=config, em_kw=16, cycle=cycle, soc_init=0.8)


@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_tuned_ecms_is_charge_sustaining(config):
    env = _env(config)
    s, m = tune_equivalence_factor(env)
    assert m["charge_sustaining"], m["delta_soc"]
    assert 0.5 < s < 8.0


def test_equivalence_factor_moves_delta_soc_the_right_way():
    env = _env()
    low = run_episode(env, ECMSPolicy(env, 1.0))["delta_soc"]
    high = run_episode(env, ECMSPolicy(env, 5.0))["delta_soc"]
    assert low < 0.0 < high  # cheap battery drains it, dear battery charges it


def test_ecms_choice_is_the_grid_minimum():
    env = _env()
    pol = ECMSPolicy(env, 2.7, ema_levels=3, gen_levels=2)
    obs, _ = env.reset(seed=0)
    for _ in range(40):  # into the first acceleration
        obs, *_ = env.step(np.array([0.0, 0.0], np.float32))
    action, _ = pol.predict(obs)
    assert action.shape == (2,) and action.dtype == np.float32
    assert any(np.allclose(action, a) for a in pol.actions)
    # batched predict equals row-wise predict
    batch = np.stack([obs, obs])
    acts, _ = pol.predict(batch)
    np.testing.assert_array_equal(acts[0], action)
    np.testing.assert_array_equal(acts[1], action)


def test_adaptive_ecms_feedback_sign():
    env = _env()
    pol = AdaptiveECMSPolicy(env, s0=2.7, kp=20.0, soc_target=0.8)
    s = pol.equivalence_factor(np.array([0.7, 0.8, 0.9]))
    np.testing.assert_allclose(s, [4.7, 2.7, 0.7])  # low SOC makes battery energy dearer
    m = run_episode(env, pol)
    assert abs(m["delta_soc"]) < 0.05


def test_bad_arguments():
    env = _env()
    with pytest.raises(ParameterError):
        ECMSPolicy(env, float("nan"))
    with pytest.raises(ParameterError):
        ECMSPolicy(env, 2.0, ema_levels=0)
    with pytest.raises(ParameterError):
        AdaptiveECMSPolicy(env, kp=-1.0)


@pytest.mark.parametrize("config", ["C-3", "P-4"])
@pytest.mark.parametrize("cycle", ["THESIS-URBAN", "UDDS"])
def test_adaptive_ecms_holds_its_target_without_tuning(config, cycle):
    """What A-ECMS claims (docs/baselines.md): within ±0.02 of its target, one (s0, kp) for
    every cycle, on cycles whose last stop regenerates little; and what it does not: NEDC's
    final stop from 120 km/h leaves it well above (a causal controller cannot spend that
    charge beforehand)."""
    env = _env(config, cycle)
    m = run_episode(env, AdaptiveECMSPolicy(env))
    assert abs(m["delta_soc"]) <= 0.02, m["delta_soc"]


def test_adaptive_ecms_cannot_anticipate_the_last_deceleration():
    env = _env("C-3", "NEDC")
    m = run_episode(env, AdaptiveECMSPolicy(env))
    assert m["delta_soc"] > 0.05 and not m["charge_sustaining"]
