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
from hev_gym.plant.core import Plant
from hev_gym.plant.powertrain import batch_powertrains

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



def _every_candidate_on_its_own(pol, obs):
    """ECMS' choice with each candidate's kinematics computed for it (one plant vehicle per
    (observation, action), no sharing): what ECMSPolicy.predict must choose."""
    r, dt, a = pol._reader, pol.settings.dt_s, len(pol.actions)
    soc, v0 = r.physical(obs, "soc"), r.physical(obs, "speed_mps")
    v1 = np.maximum(v0 + r.physical(obs, "accel_mps2") * dt, 0.0)
    s = pol.settings
    plant = Plant(batch_powertrains([s.config] * (len(obs) * a), s.em_kw), s.params, s.engine)
    kin = plant.kinematics(np.repeat(v0, a), np.repeat(v1, a), 0.0, dt)
    res = plant.apply(kin, np.repeat(soc, a), np.tile(pol.actions[:, 0], len(obs)),
                      np.tile(pol.actions[:, 1], len(obs)), dt, full=False)
    cost = (res.fuel_g + np.repeat(pol.equivalence_factor(soc), a)
            * res.audit.battery_chemical_j / pol._lhv)
    return pol.actions[cost.reshape(len(obs), a).argmin(axis=1)].astype(np.float32)


@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_shared_kinematics_choose_what_each_candidate_would(config):
    """The candidates share their observation's kinematics (Plant.apply on one vehicle's):
    over a whole episode, and for a batch of different observations, the actions are
    exactly those of computing every candidate's kinematics on its own."""
    env = _env(config)
    for pol in (ECMSPolicy(env, 2.7), AdaptiveECMSPolicy(env)):
        obs, _ = env.reset(seed=0)
        seen, done = [], False
        while not done:
            action, _ = pol.predict(obs)
            np.testing.assert_array_equal(action, _every_candidate_on_its_own(pol, obs[None])[0])
            seen.append(obs)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        batch = np.stack(seen[::20])
        np.testing.assert_array_equal(pol.predict(batch)[0],
                                      _every_candidate_on_its_own(pol, batch))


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
