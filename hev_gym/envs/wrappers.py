"""Action wrappers: the thesis tables' discrete (EMA, GEN) set for DQN-type agents.

The thesis' Appendix A and power-manager tables (Tables 7.1-7.3) set EMA and GEN in steps of
25 %. :class:`ThesisDiscreteActions` offers that grid as ``Discrete(25)``:

    index = 5 * (EMA / 0.25) + (GEN / 0.25),   i.e.   EMA = 0.25 * (index // 5),
                                                      GEN = 0.25 * (index % 5)

| index | EMA | GEN |   | index | EMA | GEN |
|---|---|---|---|---|---|---|
| 0 | 0 | 0 | | 13 | 0.5 | 0.75 |
| 1 | 0 | 0.25 | | 14 | 0.5 | 1 |
| 2 | 0 | 0.5 | | 15 | 0.75 | 0 |
| 3 | 0 | 0.75 | | 16 | 0.75 | 0.25 |
| 4 | 0 | 1 | | 17 | 0.75 | 0.5 |
| 5 | 0.25 | 0 | | 18 | 0.75 | 0.75 |
| 6 | 0.25 | 0.25 | | 19 | 0.75 | 1 |
| 7 | 0.25 | 0.5 | | 20 | 1 | 0 |
| 8 | 0.25 | 0.75 | | 21 | 1 | 0.25 |
| 9 | 0.25 | 1 | | 22 | 1 | 0.5 |
| 10 | 0.5 | 0 | | 23 | 1 | 0.75 |
| 11 | 0.5 | 0.25 | | 24 | 1 | 1 |
| 12 | 0.5 | 0.5 | | | | |

:class:`ThesisDiscreteVectorActions` does the same for the vector env (``MultiDiscrete``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import VectorActionWrapper, VectorEnv
from gymnasium.vector.utils import batch_space

__all__ = [
    "LEVELS",
    "THESIS_ACTIONS",
    "ThesisDiscreteActions",
    "ThesisDiscreteVectorActions",
    "action_index",
]

#: the levels of EMA and of GEN
LEVELS = (0.0, 0.25, 0.5, 0.75, 1.0)
#: row ``i`` is the (EMA, GEN) of discrete action ``i``
THESIS_ACTIONS = np.array([(ema, gen) for ema in LEVELS for gen in LEVELS], dtype=np.float32)
THESIS_ACTIONS.flags.writeable = False


def action_index(ema: float, gen: float) -> int:
    """The discrete action of (``ema``, ``gen``), both one of :data:`LEVELS`."""
    if ema not in LEVELS or gen not in LEVELS:
        raise ValueError(f"EMA and GEN must each be one of {LEVELS}, got ({ema!r}, {gen!r})")
    return 5 * LEVELS.index(ema) + LEVELS.index(gen)


def _check_index(action: Any) -> int:
    if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
        a = np.asarray(action)
        if a.shape != () or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"the action must be an integer 0 ... 24, got {action!r}")
        action = int(a)
    if not 0 <= action < len(THESIS_ACTIONS):
        raise ValueError(f"the action must be an integer 0 ... 24, got {action!r}")
    return int(action)


class ThesisDiscreteActions(gym.ActionWrapper):
    """``Discrete(25)`` over the thesis' 25 % grid of (EMA, GEN) (see the module docstring)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.action_space = spaces.Discrete(len(THESIS_ACTIONS))

    def action(self, action: Any) -> np.ndarray:
        return THESIS_ACTIONS[_check_index(action)].copy()


class ThesisDiscreteVectorActions(VectorActionWrapper):
    """The vector version: ``MultiDiscrete([25] * N)``."""

    def __init__(self, env: VectorEnv) -> None:
        super().__init__(env)
        self.single_action_space = spaces.Discrete(len(THESIS_ACTIONS))
        self.action_space = batch_space(self.single_action_space, env.num_envs)

    def actions(self, actions: Any) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(
                f"actions must be {self.num_envs} integers 0 ... 24, got {actions!r}"
            )
        if a.min() < 0 or a.max() >= len(THESIS_ACTIONS):
            raise ValueError(f"actions must be integers 0 ... 24, got {actions!r}")
        return THESIS_ACTIONS[a]
