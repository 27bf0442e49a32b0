"""ECMS over the full power split: the env's equivalence-factor action.

With ``action_type="equivalence_factor"`` the env's compiled plant step resolves the
machine/engine power split itself: of 41 evenly spaced commands over the step's feasible range
and the engine-alone one, it applies the one of least ``fuel_g + s * battery_chemical_j /
LHV`` (``hev_gym.plant.kernel``). A controller over that action only sets ``s``; these two do
it by rule, with stable-baselines3's ``predict`` (the action in [-1, 1] that the env maps
linearly onto its ``equivalence_factor_range``):

* :class:`SplitECMSPolicy` (``ecms-split``): a constant ``s``. ``hev-gym evaluate`` tunes it on
  the evaluated cycle by a bracketing search until the episode ends charge-sustaining
  (:func:`tune_split_equivalence_factor`) -- **not causal**: it knows the cycle in advance.
* :class:`AdaptiveSplitECMSPolicy` (``aecms-split``): ``s = s0 + kp * (soc_ref - soc)``,
  causal: one ``(s0, kp)`` per powertrain (:data:`AECMS_SPLIT_SETTINGS`), chosen on the
  benchmark's *training* cycles only by ``experiments/tune_aecms_split.py``, never per
  evaluated cycle; :data:`AECMS_SPLIT_DEFAULT` for the powertrains without an entry.
* the same with an end gain (``aecms-split-cs``): ``s = s0 + (kp + kp_end g) (soc_ref -
  soc)``, g rising from 0 to 1 over the episode's last 30 % (the ``soc-feedback`` reward's
  :func:`~hev_gym.envs.reward.end_window_gain` of the observation's ``time_remaining_frac``):
  the feedback stiffens as the trip's end nears, so the episode ends charge-sustaining.
  Causal as ``aecms-split`` (the time remaining is in every agent's observation too);
  ``(s0, kp, kp_end)`` per powertrain in :data:`AECMS_SPLIT_CS_SETTINGS`, chosen on the
  training cycles.

docs/baselines.md has how they compare with DP.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from hev_gym.baselines.constant import as_batch
from hev_gym.baselines.ecms import tune_equivalence_factor
from hev_gym.envs.reader import ObservationReader, env_settings
from hev_gym.envs.reward import feedback_equivalence_factor
from hev_gym.errors import ParameterError
from hev_gym.plant.powertrain import get_config
from hev_gym.plant.simulation import CHARGE_SUSTAINING_TOLERANCE

__all__ = [
    "ACTION_TYPE",
    "AECMS_SPLIT_CS_DEFAULT",
    "AECMS_SPLIT_CS_SETTINGS",
    "AECMS_SPLIT_DEFAULT",
    "AECMS_SPLIT_SETTINGS",
    "AdaptiveSplitECMSPolicy",
    "SplitECMSPolicy",
    "aecms_split_cs_settings",
    "aecms_split_settings",
    "tune_split_equivalence_factor",
]

#: the env action type these policies drive
ACTION_TYPE = "equivalence_factor"

#: (s0, kp) of ``aecms-split`` per (configuration, machine rating [kW]): chosen by
#: ``python experiments/tune_aecms_split.py`` over s0 2.6-3.2 x kp 5-20 (with the stop
#: regeneration reference) on the benchmark's training cycles (ECE-15, EUDC, NEDC, THESIS-URBAN,
#: THESIS-HIGHWAY) from SOC 0.8: of the pairs that hold |dSOC| <= 0.05 on every training
#: cycle, the least mean % above the power-split DP (its docstring; the table is in
#: docs/baselines.md). No test cycle was run to choose them.
AECMS_SPLIT_SETTINGS: dict[tuple[str, float], tuple[float, float]] = {
    ("C-3", 16.0): (2.7, 5.0),
    ("P-4", 16.0): (2.9, 5.0),
}
#: (s0, kp) for every other powertrain: s0 the centre of the env's default
#: ``equivalence_factor_range`` (1.5, 4.5), near the constant factors that end the modal
#: cycles charge-sustaining for the shipped configurations (C-3 2.7-2.95, P-4 2.2-3.2); kp 20
#: per unit SOC (s moves by 0.2 per 0.01 of SOC)
AECMS_SPLIT_DEFAULT: tuple[float, float] = (3.0, 20.0)


#: (s0, kp, kp_end) of ``aecms-split-cs`` per (configuration, machine rating [kW]): chosen by
#: ``python experiments/tune_aecms_split.py --s0 2.6,2.8,3.0,3.2 --kp 5,10 --kp-end
#: 50,100,200,400`` on the training cycles: of the
#: triples that end every training cycle charge-sustaining (|dSOC| <= 0.01), the least mean %
#: above the power-split DP (docs/baselines.md). No test cycle was run to choose them.
AECMS_SPLIT_CS_SETTINGS: dict[tuple[str, float], tuple[float, float, float]] = {
    ("C-3", 16.0): (3.0, 10.0, 100.0),
    ("P-4", 16.0): (3.2, 10.0, 200.0),
}
#: (s0, kp, kp_end) for every other powertrain: ``AECMS_SPLIT_DEFAULT`` and the
#: ``soc-feedback`` reward's default end gain
AECMS_SPLIT_CS_DEFAULT: tuple[float, float, float] = (3.0, 20.0, 100.0)


def aecms_split_cs_settings(config: str, em_kw: float) -> tuple[float, float, float]:
    """``aecms-split-cs``'s ``(s0, kp, kp_end)`` for a powertrain (never a cycle's)."""
    key = (get_config(config).name, float(em_kw))
    return AECMS_SPLIT_CS_SETTINGS.get(key, AECMS_SPLIT_CS_DEFAULT)


def aecms_split_settings(config: str, em_kw: float) -> tuple[float, float]:
    """``aecms-split``'s ``(s0, kp)`` for a powertrain: its tuned entry, else the default.
    Depends on the powertrain only (never on a cycle)."""
    key = (get_config(config).name, float(em_kw))
    return AECMS_SPLIT_SETTINGS.get(key, AECMS_SPLIT_DEFAULT)


class SplitECMSPolicy:
    """ECMS over the power split with a constant equivalence factor ``s``.

    :param env: a PowerManager env made with ``action_type="equivalence_factor"`` (or a
        vector env / wrapper of one), whose observations it reads.
    :param s: the equivalence factor (dimensionless, > 0); the action is clipped to the env's
        ``equivalence_factor_range``.
    """

    def __init__(self, env: Any, s: float) -> None:
        settings = env_settings(env)
        if settings.action_type != ACTION_TYPE:
            raise ParameterError(
                f"{type(self).__name__} drives action_type={ACTION_TYPE!r}; this env has "
                f"action_type={settings.action_type!r} (make it with "
                f"action_type={ACTION_TYPE!r})"
            )
        if not (isinstance(s, (int, float)) and math.isfinite(s) and s > 0):
            raise ParameterError(f"s must be a finite number > 0, got {s!r}")
        self.s = float(s)
        self.settings = settings
        self._reader = ObservationReader(settings.fields)

    @property
    def name(self) -> str:
        return "ecms-split"

    def equivalence_factor(self, soc: np.ndarray, speed_mps: Any = 0.0) -> np.ndarray:
        return np.full(np.shape(soc), self.s)

    def action_of(self, s: np.ndarray) -> np.ndarray:
        """The env action (in [-1, 1]) that sets the equivalence factor ``s`` (clipped to the
        env's ``equivalence_factor_range``)."""
        lo, hi = self.settings.equivalence_factor_range
        u = np.clip((np.asarray(s, dtype=np.float64) - lo) / (hi - lo), 0.0, 1.0)
        return self.settings.action.action(u)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        obs, single = as_batch(observation, self._reader.dim)
        r = self._reader
        s = self.equivalence_factor(r.physical(obs, "soc"), r.physical(obs, "speed_mps"))
        action = self.action_of(s).astype(np.float32)[:, None]
        return (action[0] if single else action), state


class AdaptiveSplitECMSPolicy(SplitECMSPolicy):
    """A-ECMS over the power split: ``s = s0 + (kp + kp_end g) (soc_ref - soc)``, with the
    reference ``soc_ref = soc_target - R(v)`` counting the charge the vehicle's motion will
    return when it stops as held (R: ``EnvSettings.stop_regen``, the ``soc-feedback``
    reward's own; ``kinetic_reference=False``: ``soc_ref = soc_target``) and
    g the ``soc-feedback`` reward's end-window gain (0 until the episode's last 30 %, then up
    to 1 at its end). Without the kinetic reference the controller ends every cycle that
    finishes with a stop from speed high (C-3 NEDC +0.13); without the end gain (``kp_end =
    0``, ``aecms-split``) it holds the charge within a few per cent but ends where the
    feedback leaves it.

    :param s0, kp: default the powertrain's :func:`aecms_split_settings` (chosen on the
        training cycles, never on the evaluated one).
    :param kp_end: the end gain (default 0: ``aecms-split``; ``aecms-split-cs`` uses
        :func:`aecms_split_cs_settings`).
    :param soc_target: default the middle of the env's initial-SOC range.
    """

    def __init__(self, env: Any, s0: float | None = None, kp: float | None = None,
                 soc_target: float | None = None, kinetic_reference: bool = True,
                 kp_end: float = 0.0) -> None:
        settings = env_settings(env)
        d_s0, d_kp = aecms_split_settings(settings.config.name, settings.em_kw)
        super().__init__(env, d_s0 if s0 is None else s0)
        kp = d_kp if kp is None else kp
        for name, value in (("kp", kp), ("kp_end", kp_end)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ParameterError(f"{name} must be a finite number >= 0, got {value!r}")
        self.kp = float(kp)
        self.kp_end = float(kp_end)
        lo, hi = self.settings.soc_init
        self.soc_target = 0.5 * (lo + hi) if soc_target is None else float(soc_target)
        self.stop_regen = settings.stop_regen if kinetic_reference else None

    @classmethod
    def charge_sustaining(cls, env: Any) -> AdaptiveSplitECMSPolicy:
        """``aecms-split-cs``: the powertrain's :func:`aecms_split_cs_settings`."""
        settings = env_settings(env)
        s0, kp, kp_end = aecms_split_cs_settings(settings.config.name, settings.em_kw)
        return cls(env, s0=s0, kp=kp, kp_end=kp_end)

    @property
    def name(self) -> str:
        return "aecms-split-cs" if self.kp_end else "aecms-split"

    def equivalence_factor(self, soc: np.ndarray, speed_mps: Any = 0.0,
                           time_remaining_frac: Any = 1.0) -> np.ndarray:
        ref = self.soc_target - (0.0 if self.stop_regen is None
                                 else self.stop_regen(np.asarray(speed_mps, dtype=np.float64)))
        return feedback_equivalence_factor(self.s, self.kp, self.kp_end,
                                           np.asarray(soc, dtype=np.float64), ref,
                                           np.asarray(time_remaining_frac))

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        obs, single = as_batch(observation, self._reader.dim)
        r = self._reader
        s = self.equivalence_factor(r.physical(obs, "soc"), r.physical(obs, "speed_mps"),
                                    r.physical(obs, "time_remaining_frac"))
        action = self.action_of(s).astype(np.float32)[:, None]
        return (action[0] if single else action), state


def tune_split_equivalence_factor(env: gym.Env,
                                  tolerance: float = CHARGE_SUSTAINING_TOLERANCE,
                                  iterations: int = 14) -> tuple[float, dict]:
    """The constant ``s`` of :class:`SplitECMSPolicy` that ends ``env``'s episode
    charge-sustaining, by :func:`~hev_gym.baselines.ecms.tune_equivalence_factor`'s
    bracketing search over the env's ``equivalence_factor_range``. Reads the whole cycle: what it
    returns is not a causal controller's."""
    lo, hi = env_settings(env).equivalence_factor_range
    return tune_equivalence_factor(env, lo, hi, tolerance, iterations,
                                   make_policy=SplitECMSPolicy)
