"""Reading a PowerManager env from outside: its settings through any wrapper, and the physical
values of named fields of its observations.

Controllers that decide from the observation (the baselines, the chapter-7 study) find the
env's :class:`~hev_gym.envs.common.EnvSettings` with :func:`env_settings` and read the fields
they need by name with an :class:`ObservationReader` built from the settings' field specs
(:mod:`hev_gym.envs.observation`): the field layout is the env's, never a copy of it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hev_gym.envs.common import EnvSettings
from hev_gym.envs.observation import FieldSpec

__all__ = ["ObservationReader", "env_settings"]


def env_settings(env: Any) -> EnvSettings:
    """The :class:`EnvSettings` of a PowerManager env, its vector env, or a wrapper of either
    (Gymnasium wrappers, ``hev_gym.envs.sb3.SB3VecEnv``, SB3's ``DummyVecEnv`` of one)."""
    seen = []
    obj = env
    for _ in range(16):
        settings = getattr(obj, "settings", None)
        if isinstance(settings, EnvSettings):
            return settings
        seen.append(type(obj).__name__)
        nxt = None
        for attr in ("vector_env", "env", "unwrapped", "venv"):
            cand = getattr(obj, attr, None)
            if cand is not None and cand is not obj:
                nxt = cand
                break
        if nxt is None and hasattr(obj, "envs") and len(obj.envs) >= 1:
            nxt = obj.envs[0]
        if nxt is None:
            break
        obj = nxt
    raise ValueError(
        "not a hev_gym/PowerManager-v0 env (or a wrapper of one): found no EnvSettings "
        f"through {' -> '.join(seen)}"
    )


class ObservationReader:
    """Physical values of named observation fields, from the env's field specs."""

    def __init__(self, fields: Sequence[FieldSpec]) -> None:
        self.fields = tuple(fields)
        self._spec: dict[str, tuple[int, FieldSpec]] = {}
        i = 0
        for f in self.fields:
            for n in f.names():
                self._spec[n] = (i, f)
                i += 1
        self.dim = i

    def has(self, name: str) -> bool:
        return name in self._spec

    def physical(self, obs: np.ndarray, name: str) -> np.ndarray:
        """Column ``name`` of ``(N, D)`` normalised observations in physical units."""
        i, f = self._spec[name]
        y = obs[:, i]
        return f.low + (y - f.obs_low) * ((f.high - f.low) / (f.obs_high - f.obs_low))
