"""Gymnasium environments over the hev-gym plant.

Importing ``hev_gym`` registers:

* ``hev_gym/PowerManager-v0`` -- :class:`~hev_gym.envs.power_manager.PowerManagerEnv`, with the
  native vector env :class:`~hev_gym.envs.vector.PowerManagerVectorEnv`
  (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``).

``docs/env.md`` is the user guide; the env's docstring is its specification.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import gymnasium

from hev_gym.lazy import lazy_exports

# the environments load the compiled plant step (numba) when first used: registering them
# needs only their entry points' names
__getattr__, __dir__ = lazy_exports(__name__, {
    "BookKeeper": "hev_gym.envs.book_keeper",
    "FieldSpec": "hev_gym.envs.observation",
    "observation_fields": "hev_gym.envs.observation",
    "render_observation_table": "hev_gym.envs.observation",
    "PowerManagerEnv": "hev_gym.envs.power_manager",
    "PowerManagerVectorEnv": "hev_gym.envs.vector",
    "ThesisDiscreteActions": "hev_gym.envs.wrappers",
    "ThesisDiscreteVectorActions": "hev_gym.envs.wrappers",
})

if TYPE_CHECKING:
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
