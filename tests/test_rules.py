"""The rule-based controller (eq. 2.1-2.9) and the baseline control strategy (§2.3.1.2)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hev_gym  # noqa: F401
from hev_gym.baselines.ecms import run_episode
from hev_gym.baselines.rules import BaselineControlStrategy, RuleBasedPolicy
from hev_gym.envs.reader import env_settings
from hev_gym.errors import ParameterError

ENV_ID = "hev_gym/PowerManager-v0"


def _env(**kw):
    return gym.make(ENV_ID, config="C-3", em_kw=16, cycle="THESIS-URBAN", **kw)


def _obs(env, soc, speed_mps, wheel_kw):
    """An observation with these physical values (the other fields 0), normalised with the
    env's own field specs."""
    obs = np.zeros(env.observation_space.shape, np.float32)
    i = 0
    for f in env_settings(env).fields:
        for name in f.names():
            value = {"soc": soc, "speed_mps": speed_mps, "wheel_power_kw": wheel_kw}.get(name)
            if value is not None:
                obs[i] = f.obs_low + (value - f.low) * (f.obs_high - f.obs_low) / (f.high - f.low)
            i += 1
    return obs


def test_rule_based_normal_mode_thresholds():
    env = _env()
    pol = RuleBasedPolicy(env, p_e_on_kw=6.0, p_m_a_kw=25.0)
    act = lambda p: pol.predict(_obs(env, 0.9, 10.0, p), None, [True])[0]  # noqa: E731
    np.testing.assert_allclose(act(5.0), [1.0, 0.0])  # eq. 2.1: motor only
    np.testing.assert_allclose(act(15.0), [0.0, 0.0])  # eq. 2.2: engine only
    np.testing.assert_allclose(act(40.0), [(40 - 25) / 40, 0.0], rtol=1e-6)  # eq. 2.3


def test_rule_based_charging_mode_hysteresis():
    env = _env()
    pol = RuleBasedPolicy(env, soc_low=0.7, soc_high=0.8, p_ch_kw=8.0)
    a, s = pol.predict(_obs(env, 0.69, 10.0, 15.0), None, [True])
    np.testing.assert_allclose(a, [0.0, 0.5])  # below soc_low: charge with P_ch / rated
    a, s = pol.predict(_obs(env, 0.75, 10.0, 15.0), s, [False])
    np.testing.assert_allclose(a, [0.0, 0.5])  # still charging inside the band
    a, s = pol.predict(_obs(env, 0.81, 10.0, 15.0), s, [False])
    np.testing.assert_allclose(a, [0.0, 0.0])  # left above soc_high
    a, _ = pol.predict(_obs(env, 0.75, 10.0, 15.0), s, [False])
    np.testing.assert_allclose(a, [0.0, 0.0])  # and stays out inside the band


def test_bcs_electric_launch_and_low_soc():
    env = _env()
    pol = BaselineControlStrategy(env, launch_speed_kmh=20.0, p_off_kw=4.0)
    np.testing.assert_allclose(pol.predict(_obs(env, 0.9, 3.0, 20.0))[0], [1.0, 0.0])
    np.testing.assert_allclose(pol.predict(_obs(env, 0.9, 15.0, 20.0))[0], [0.0, 0.0])
    np.testing.assert_allclose(pol.predict(_obs(env, 0.9, 15.0, 2.0))[0], [1.0, 0.0])
    np.testing.assert_allclose(pol.predict(_obs(env, 0.65, 3.0, 20.0))[0], [0.0, 0.5])


@pytest.mark.parametrize("cls", [RuleBasedPolicy, BaselineControlStrategy])
def test_runs_an_episode_and_batches(cls):
    env = _env()
    pol = cls(env)
    m = run_episode(env, pol)
    assert m["fuel_g"] > 0 and np.isfinite(m["soc_corrected_fuel_l_per_100km"])
    batch = np.stack([_obs(env, 0.9, 3.0, 5.0), _obs(env, 0.65, 15.0, 30.0)])
    acts, state = pol.predict(batch, None, [True, True])
    assert acts.shape == (2, 2) and len(state[0]) == 2
    for i in range(2):
        np.testing.assert_array_equal(acts[i], pol.predict(batch[i], None, [True])[0])


def test_bad_thresholds():
    env = _env()
    with pytest.raises(ParameterError):
        RuleBasedPolicy(env, p_e_on_kw=30.0, p_m_a_kw=10.0)
    with pytest.raises(ParameterError):
        RuleBasedPolicy(env, soc_low=0.9, soc_high=0.8)
