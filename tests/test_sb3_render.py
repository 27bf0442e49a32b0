"""stable-baselines3 on the native vector env (hev_gym.envs.sb3) and rendering."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("matplotlib")

from stable_baselines3 import PPO
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

import hev_gym  # noqa: F401
from hev_gym.envs.sb3 import SB3VecEnv

ENV_ID = "hev_gym/PowerManager-v0"
KW = {"cycle": ["THESIS-URBAN", "ECE-15"], "soc_init": (0.7, 0.9)}


def _native(n: int) -> SB3VecEnv:
    venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **KW)
    return SB3VecEnv(venv)


def test_adapter_equals_sb3_dummy_vec_env_over_single_envs():
    """Same seeds and actions: the adapter over the native vector env gives exactly what SB3's
    own DummyVecEnv over single envs gives, across episode ends (same-step resets)."""
    n = 3
    ours = _native(n)
    ref = DummyVecEnv([lambda: gym.make(ENV_ID, **KW) for _ in range(n)])
    ours.seed(7)
    ref.seed(7)
    o1, o2 = ours.reset(), ref.reset()
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(450):  # > two 200 s episodes: several resets inside step_wait
        a = rng.uniform(0, 1, (n, 2)).astype(np.float32)
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = ref.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_allclose(r1, r2, rtol=1e-6)
        np.testing.assert_array_equal(d1, d2)
        for k in np.flatnonzero(d1):
            ends += 1
            np.testing.assert_array_equal(
                i1[k]["terminal_observation"], i2[k]["terminal_observation"]
            )
            assert i1[k]["TimeLimit.truncated"] == i2[k]["TimeLimit.truncated"] is True
            assert i1[k]["episode"]["l"] in (195, 200)
            assert "fuel_l_per_100km" in i1[k]["episode_metrics"]
    assert ends >= 2 * n


def test_ppo_trains_on_the_native_vector_env():
    venv = _native(4)
    venv.seed(0)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, seed=0,
                device="cpu", verbose=0)
    model.set_logger(Logger(folder=None, output_formats=[]))  # (no SB3-<time> dir in the temp dir)
    model.learn(total_timesteps=512)
    assert model.num_timesteps >= 512
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (4, 2)
    assert venv.get_attr("num_envs") == [4] * 4


@pytest.mark.parametrize("mode", ["rgb_array", "human"])
def test_render_draws_the_episode_so_far(mode, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    import matplotlib

    matplotlib.use("Agg")
    env = gym.make(ENV_ID, cycle="THESIS-URBAN", render_mode=mode)
    env.reset(seed=0)
    for _ in range(60):
        env.step(np.array([1.0, 0.2], dtype=np.float32))
    frame = env.render()
    if mode == "rgb_array":
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        assert frame.std() > 0  # something was drawn
        history = env.unwrapped._render_history
        assert len(history) == 61  # the start and 60 plant steps
        assert np.all(np.diff(history.array("time_s")) == 1.0)
    else:
        assert frame is None
    env.close()


def test_no_render_history_without_a_render_mode():
    env = gym.make(ENV_ID, cycle="THESIS-URBAN")
    env.reset(seed=0)
    env.step(np.array([0.5, 0.0], dtype=np.float32))
    assert env.unwrapped._render_history is None
