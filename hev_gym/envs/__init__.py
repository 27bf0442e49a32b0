"""Gymnasium environments over the hev-gym plant.

Importing ``hev_gym`` registers:

* ``hev_gym/PowerManager-v0`` -- :class:`~hev_gym.envs.power_manager.PowerManagerEnv`, with the
  native vector env :class:`~hev_gym.envs.vector.PowerManagerVectorEnv`
  (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``).

``docs/env.md`` is the user guide; the env's docstring is its specification.
"""

from __future__ import annotations

import gymnasium

from hev_gym.envs.book_keeper import BookKeeper
from hev_gym.envs.observation import FieldSpec, observation_fields, render_observation_table
from hev_gym.envs.power_manager import PowerManagerEnv
from hev_gym.envs.vector import PowerManagerVectorEnv
from hev_gym.envs.wrappers import ThesisDiscreteActions, ThesisDiscreteVectorActions

__all__ = [
    "ENV_IDS",
    "BookKeeper",
    "FieldSpec",
    "PowerManagerEnv",
    "PowerManagerVectorEnv",
    "ThesisDiscreteActions",
    "ThesisDiscreteVectorActions",
    "observation_fields",
    "render_observation_table",
]

#: every id this package registers
ENV_IDS = ("hev_gym/PowerManager-v0",)


def _register() -> None:
    if "hev_gym/PowerManager-v0" in gymnasium.registry:
        return
    gymnasium.register(
        id="hev_gym/PowerManager-v0",
        entry_point="hev_gym.envs.power_manager:PowerManagerEnv",
        vector_entry_point="hev_gym.envs.vector:PowerManagerVectorEnv",
        # episodes end by truncation inside the env (the cycle's end): no TimeLimit wrapper
        max_episode_steps=None,
    )


_register()
