"""How an action becomes the machines' power command: the rules the envs' power-split action
types use, written once for one vehicle's floats.

The functions are compiled (numba) so that the compiled plant step (:mod:`hev_gym.plant.kernel`)
calls them in its loop; they take Python floats too, and
:func:`engine_share_command_w_array` and :func:`engine_share_of_command_array` apply them to
numpy arrays element by element (for plans, tests and plots, not the hot path).

The *engine-share* action ``a`` in [-1, 1] (``action_type="engine_share"``) is built so that
a learning agent meets a sensible controller wherever it starts (docs/env.md, "Action
types"):

* **traction** (accelerating or cruising): ``a = 0`` is the *neutral* command, the engine
  alone meeting the demand (machine power 0, or the least the machines must add where the
  engine's full load falls short, clipped to the feasible range); ``a < 0`` generates, ``-1``
  the most the step allows; ``0 < a < ENGINE_OFF_ACTION`` assists, linearly up to the most
  motoring; ``a >= ENGINE_OFF_ACTION`` is the most motoring -- the machines alone meeting the
  demand with the engine off where they can. Engine off is a region of the action space (a
  quarter of it), not a point.
* **braking**: regeneration up to what the battery and the braked axles take for every
  ``a >= -ENGINE_OFF_ACTION`` (the centre included, so it need not be learnt); below, it falls
  linearly to none at ``a = -1`` (friction brakes only), so that it can still be refused.
* **standstill**: ``a < 0`` charges at idle (where the configuration can), a fraction ``-a``
  of the most; ``a >= 0`` none.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hev_gym.plant.jit import JIT_OPTIONS

_JIT = JIT_OPTIONS  #: (kernel.py takes them from here too)


#: the engine-share action from which the machines meet the demand alone (engine off)
ENGINE_OFF_ACTION = 0.5

#: the power-split candidates the equivalence-factor action's ECMS evaluates per step: this
#: many evenly spaced commands over the feasible range, both ends included, plus the neutral
#: command (the engine alone)
ECMS_CANDIDATES = 41


@njit(**_JIT)
def neutral_command_w(low_w: float, high_w: float) -> float:
    """The command nearest to 0 W inside ``[low_w, high_w]``: the engine alone meeting the
    demand, or what the machines must add where it cannot."""
    return min(max(0.0, low_w), high_w)


@njit(**_JIT)
def engine_share_command_w(low_w: float, high_w: float, action: float, braking: bool) -> float:
    """The machine power command [W] (+ motoring) of the engine-share ``action`` (in [-1, 1])
    at a step whose feasible command range is ``[low_w, high_w]``
    (:meth:`~hev_gym.plant.core.Plant.power_limits`); see the module docstring."""
    if braking:  # low_w: the most regeneration (<= 0), high_w: 0
        take = (action + 1.0) / (1.0 - ENGINE_OFF_ACTION)
        return low_w * min(max(take, 0.0), 1.0)
    neutral = neutral_command_w(low_w, high_w)
    if action < 0.0:
        return neutral - action * (low_w - neutral)
    if action >= ENGINE_OFF_ACTION:
        return high_w
    return neutral + (action / ENGINE_OFF_ACTION) * (high_w - neutral)


@njit(**_JIT)
def engine_share_of_command(low_w: float, high_w: float, command_w: float,
                            braking: bool) -> float:
    """The engine-share action that gives ``command_w`` (inverse of
    :func:`engine_share_command_w`; the most motoring maps to 1, no regeneration while
    braking to -1, a zero-width range to 0)."""
    command_w = min(max(command_w, low_w), high_w)
    if braking:
        if low_w >= 0.0:
            return 0.0
        if command_w <= low_w:  # all of it (the centre)
            return 0.0
        return command_w / low_w * (1.0 - ENGINE_OFF_ACTION) - 1.0
    neutral = neutral_command_w(low_w, high_w)
    if command_w < neutral:
        return -(neutral - command_w) / (neutral - low_w)
    if command_w >= high_w:
        return 1.0 if high_w > neutral else 0.0
    return ENGINE_OFF_ACTION * (command_w - neutral) / (high_w - neutral)


#: the rules over numpy arrays (element by element; the same source as the compiled step)
engine_share_command_w_array = np.vectorize(engine_share_command_w, otypes=[np.float64])
engine_share_of_command_array = np.vectorize(engine_share_of_command, otypes=[np.float64])
