"""Reading a PowerManager env from outside: its settings through any wrapper, and the physical
values of named fields of its observations.

Controllers that decide from the observation (the baselines, the chapter-7 study) find the
env's :class:`~hev_gym.envs.common.EnvSettings` with :func:`env_settings` and read the fields
they need by name with an :class:`ObservationReader` built from the settings' field specs
(:mod:`hev_gym.envs.observation`): the field layout is the env's, never a copy of it.
:func:`trace_observations` gives, before an episode, what its observations will show of the
trace.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hev_gym.envs.common import (
    CycleTables,
    EnvSettings,
    EpisodeCycles,
    NormalisedTables,
    write_time_fields,
)
from hev_gym.envs.observation import FieldSpec, Normaliser, observation_index
from hev_gym.errors import ParameterError

__all__ = ["ObservationReader", "env_settings", "trace_observations"]

#: the most samples :func:`trace_observations` tabulates (about 30 MB of observations)
TRACE_OBSERVATIONS_MAX = 1 << 20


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
    raise ParameterError(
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


def trace_observations(settings: EnvSettings) -> np.ndarray:
    """The observations' time-only fields at every sample of one pass of each of the
    settings' cycles, end to end: ``float32`` ``(S, D)``, S the samples of all cycles, with
    SOC, the window's fuel consumption and the Book Keeper's statistics 0 -- written by the
    envs' own code, so a row's speed and acceleration are, to the bit, those of the
    observation at that sample. A controller that computes something per step of the trace
    it reads from the observation (ECMS: the step's kinematics) can compute it for all steps
    at once before the episode.

    Refused (``ValueError``) for cycles of more than :data:`TRACE_OBSERVATIONS_MAX` samples
    in all.
    """
    tables = CycleTables(settings)
    if tables.speed.size > TRACE_OBSERVATIONS_MAX:
        raise ParameterError(f"trace_observations: {tables.speed.size:,} samples, more than "
                         f"{TRACE_OBSERVATIONS_MAX:,}")
    normalise = Normaliser(settings.fields, NormalisedTables.FIELDS)
    ntab = NormalisedTables.build(normalise, tables, settings.preview_s > 0)
    cycle_index = np.repeat(np.arange(len(tables.cycles)), tables.n + 1)
    e = np.concatenate([np.arange(n + 1) for n in tables.n_list])
    cycles = EpisodeCycles.of(tables, ntab, cycle_index)
    x = np.zeros((ObservationReader(settings.fields).dim, e.size))
    write_time_fields(x, observation_index(settings.fields), ntab, tables, e, e % cycles.n,
                      e // cycles.n, cycles)
    return normalise(x)
