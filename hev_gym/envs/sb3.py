"""stable-baselines3 on the native vector env: an SB3 ``VecEnv`` over a Gymnasium vector env.

SB3 wants the old convention: a sub-env that ends is reset *in the same* ``step_wait`` (its
first observation returned, the final one in ``info["terminal_observation"]``). The native
vector env autoresets on the *next* step (Gymnasium 1.x); this adapter resets finished sub-envs
at once with ``reset(options={"reset_mask": done})``, so no step is wasted, and adds the
``"episode"`` and ``"TimeLimit.truncated"`` infos SB3's logger and evaluation read::

    import gymnasium as gym
    from stable_baselines3 import PPO
    from hev_gym.envs.sb3 import SB3VecEnv

    venv = SB3VecEnv(gym.make_vec("hev_gym/PowerManager-v0", num_envs=8,
                                  vectorization_mode="vector_entry_point"))
    PPO("MlpPolicy", venv).learn(10_000)

Requires the ``[train]`` extra (stable-baselines3).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices


class SB3VecEnv(VecEnv):
    """Wrap a Gymnasium ``VectorEnv`` that supports ``reset(options={"reset_mask": mask})``
    (``hev_gym``'s native vector env does) as a stable-baselines3 ``VecEnv``."""

    def __init__(self, vector_env: Any) -> None:
        self.vector_env = vector_env
        super().__init__(
            vector_env.num_envs,
            vector_env.single_observation_space,
            vector_env.single_action_space,
        )
        self._actions: np.ndarray | None = None
        self._seed: int | list[int] | None = None
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(self.num_envs, dtype=np.int64)
        self._t0 = time.time()

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        obs, _ = self.vector_env.reset(seed=self._seed)
        self._seed = None  # a seed applies to the next reset only (SB3's convention)
        self._returns[:] = 0.0
        self._lengths[:] = 0
        return obs

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        if seed is None:
            return [None] * self.num_envs
        self._seed = int(seed)
        return [int(seed) + i for i in range(self.num_envs)]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.vector_env.step(self._actions)
        dones = terminated | truncated
        self._returns += rewards
        self._lengths += 1
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            idx = np.flatnonzero(dones)
            metrics = info.get("episode_metrics")
            for i in idx:
                d = infos[i]
                d["terminal_observation"] = obs[i].copy()
                d["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                d["episode"] = {
                    "r": float(self._returns[i]),
                    "l": int(self._lengths[i]),
                    "t": round(time.time() - self._t0, 6),
                }
                if metrics is not None:
                    d["episode_metrics"] = _row(metrics, i)
            reset_obs, _ = self.vector_env.reset(options={"reset_mask": dones})
            obs = np.where(dones[:, None], reset_obs, obs)
            self._returns[idx] = 0.0
            self._lengths[idx] = 0
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.vector_env.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.vector_env, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.vector_env, attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        result = getattr(self.vector_env, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def _indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices


def _row(metrics: dict[str, Any], i: int) -> dict[str, Any]:
    """Sub-env ``i``'s entry of a vector info dict (nested dicts of arrays)."""
    out = {}
    for key, value in metrics.items():
        if key.startswith("_"):
            continue
        if isinstance(value, dict):
            out[key] = _row(value, i)
        else:
            item = value[i]
            out[key] = item.item() if hasattr(item, "item") else item
    return out
