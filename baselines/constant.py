"""Constant (EMA, GEN) policies, and what every baseline controller shares.

Every controller of ``hev_gym.baselines`` implements stable-baselines3's prediction protocol
against ``hev_gym/PowerManager-v0``::

    actions, state = controller.predict(observation, state=None, episode_start=None,
                                        deterministic=True)

so ``stable_baselines3.common.evaluation.evaluate_policy``, our own evaluation loops and the
agents treat rule-based controllers and trained agents alike:

* ``observation``: one observation of shape ``(obs_dim,)`` or a batch ``(N, obs_dim)`` (a vector
  env, or SB3's ``DummyVecEnv``, which ``evaluate_policy`` wraps around a single env);
* ``actions``: ``float32`` of shape ``(2,)`` (EMA, GEN) or ``(N, 2)``, inside the action space
  ``[0, 1]²``;
* ``state``: whatever the controller needs to remember between calls (``None`` for the
  stateless ones); pass back what the previous call returned, as SB3 does for recurrent
  policies. ``episode_start`` (``(N,)`` bool) marks the rows whose episode starts with this
  observation: their state is reset;
* ``deterministic`` is accepted and ignored (these controllers are deterministic).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["ConstantPolicy", "as_batch", "episode_starts", "restore_shape"]


def as_batch(observation: Any, obs_dim: int | None = None) -> tuple[np.ndarray, bool]:
    """``observation`` as a float64 ``(N, obs_dim)`` array, and whether it was a single one.

    :param obs_dim: the expected observation length (checked when given).
    """
    obs = np.asarray(observation, dtype=np.float64)
    single = obs.ndim == 1
    if single:
        obs = obs[None, :]
    if obs.ndim != 2:
        raise ValueError(
            f"observation must have shape (obs_dim,) or (N, obs_dim), got shape {obs.shape}"
        )
    if obs_dim is not None and obs.shape[1] != obs_dim:
        raise ValueError(
            f"observation has {obs.shape[1]} fields, this controller reads {obs_dim} (build it "
            "from the env that produces the observations, e.g. Controller.for_env(env))"
        )
    return obs, single


def episode_starts(episode_start: Any, n: int, state: Any) -> np.ndarray:
    """``episode_start`` as an ``(n,)`` bool array; with neither ``episode_start`` nor a
    ``state`` every row starts an episode (the first call)."""
    if episode_start is None:
        return np.full(n, state is None)
    starts = np.asarray(episode_start, dtype=bool).reshape(-1)
    if starts.size == 1:
        return np.full(n, bool(starts[0]))
    if starts.size != n:
        raise ValueError(f"episode_start has {starts.size} entries for {n} observations")
    return starts


def restore_shape(actions: np.ndarray, single: bool) -> np.ndarray:
    """``(N, 2)`` actions as ``float32``, ``(2,)`` for a single observation."""
    out = np.asarray(actions, dtype=np.float32)
    return out[0] if single else out


def _fraction(name: str, x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number in [0, 1], got {x!r}")
    v = float(x)
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        raise ValueError(f"{name} must be in [0, 1], got {x!r}")
    return v


class ConstantPolicy:
    """The same (EMA, GEN) at every step: the thesis' Appendix-A study as a policy.

    :param ema: electric-motor assistance, 0-1 (fraction of the demanded wheel power the
        machines supply while accelerating).
    :param gen: generation rate, 0-1 (fraction of the machines' rated power drawn from the
        engine while cruising, and at standstill where a machine can charge at idle).

    Stateless: ``predict`` returns the ``state`` it was given.
    """

    def __init__(self, ema: float, gen: float) -> None:
        self.ema = _fraction("ema", ema)
        self.gen = _fraction("gen", gen)
        self._action = np.array([self.ema, self.gen], dtype=np.float32)

    @property
    def name(self) -> str:
        return f"constant-ema{self.ema:g}-gen{self.gen:g}"

    def __repr__(self) -> str:
        return f"ConstantPolicy(ema={self.ema:g}, gen={self.gen:g})"

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """(EMA, GEN) for every observation: ``(2,)`` or ``(N, 2)`` float32, and ``state``."""
        obs, single = as_batch(observation)
        actions = np.broadcast_to(self._action, (obs.shape[0], 2)).copy()
        return restore_shape(actions, single), state
