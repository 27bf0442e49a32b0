"""ECMS over the full power split: the env's equivalence-factor action.

With ``action_type="equivalence_factor"`` the env's compiled plant step resolves the
machine/engine power split itself: of 41 evenly spaced commands over the step's feasible range
and the engine-alone one, it applies the one of least ``fuel_g + s * battery_chemical_j /
LHV`` (``hev_gym.plant.kernel``). A controller over that action only sets ``s``; these two do
it by rule, with stable-baselines3's ``predict`` (the action in [-1, 1] that the env maps
linearly onto its ``equivalence_factor_range``):

* :class:`SplitECMSPolicy` (``ecms-split``): a constant ``s``. ``hev-gym evaluate`` tunes it on
  the evaluated cycle by bisection until the episode ends charge-sustaining
  (:func:`tune_split_equivalence_factor`) -- **not causal**: it knows the cycle in advance.
* :class:`AdaptiveSplitECMSPolicy` (``aecms-split``): ``s = s0 + kp * (soc_target - soc)``,
  causal: one ``(s0, kp)`` per powertrain (:data:`AECMS_SPLIT_SETTINGS`), chosen on the
  benchmark's *training* cycles only by ``experiments/tune_aecms_split.py``, never per
  evaluated cycle; :data:`AECMS_SPLIT_DEFAULT` for the powertrains without an entry.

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
from hev_gym.errors import ParameterError
from hev_gym.plant.powertrain import get_config
from hev_gym.plant.simulate import CHARGE_SUSTAINING_TOLERANCE

__all__ = [
    "ACTION_TYPE",
    "AECMS_SPLIT_DEFAULT",
    "AECMS_SPLIT_SETTINGS",
    "AdaptiveSplitECMSPolicy",
    "SplitECMSPolicy",
    "aecms_split_settings",
    "tune_split_equivalence_factor",
]

#: the env action type these policies drive
ACTION_TYPE = "equivalence_factor"

#: (s0, kp) of ``aecms-split`` per (configuration, machine rating [kW]): chosen by
#: ``python experiments/tune_aecms_split.py`` over s0 2.6-3.2 x kp 5-80 (with the kinetic SOC
#: reference) on the benchmark's training cycles (ECE-15, EUDC, NEDC, THESIS-URBAN,
#: THESIS-HIGHWAY) from SOC 0.8: of the pairs that hold |dSOC| <= 0.05 on every training
#: cycle, the least mean % above the power-split DP (its docstring; the table is in
#: docs/baselines.md). No test cycle was run to choose them.
AECMS_SPLIT_SETTINGS: dict[tuple[str, float], tuple[float, float]] = {
    ("C-3", 16.0): (2.7, 5.0),
    ("P-4", 16.0): (3.1, 5.0),
}
#: (s0, kp) for every other powertrain: s0 the centre of the env's default
#: ``equivalence_factor_range`` (1.5, 4.5), near the constant factors that end the modal
#: cycles charge-sustaining for the shipped configurations (C-3 2.7-2.95, P-4 2.2-3.2); kp 20
#: per unit SOC (s moves by 0.2 per 0.01 of SOC)
AECMS_SPLIT_DEFAULT: tuple[float, float] = (3.0, 20.0)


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
    """A-ECMS over the power split: ``s = s0 + kp * (soc_ref - soc)``, with the reference
    ``soc_ref = soc_target - κ v²`` counting the charge the vehicle's motion will return when
    it stops as held (κ: ``EnvSettings.kinetic_soc_per_mps2``, the ``soc-feedback`` reward's
    own; ``kinetic_reference=False``: ``soc_ref = soc_target``). Without it the controller
    ends every cycle that finishes with a stop from speed high (C-3 NEDC +0.13).

    :param s0, kp: default the powertrain's :func:`aecms_split_settings` (chosen on the
        training cycles, never on the evaluated one).
    :param soc_target: default the middle of the env's initial-SOC range.
    """

    def __init__(self, env: Any, s0: float | None = None, kp: float | None = None,
                 soc_target: float | None = None, kinetic_reference: bool = True) -> None:
        settings = env_settings(env)
        d_s0, d_kp = aecms_split_settings(settings.config.name, settings.em_kw)
        super().__init__(env, d_s0 if s0 is None else s0)
        kp = d_kp if kp is None else kp
        if not (isinstance(kp, (int, float)) and math.isfinite(kp) and kp >= 0):
            raise ParameterError(f"kp must be a finite number >= 0, got {kp!r}")
        self.kp = float(kp)
        lo, hi = self.settings.soc_init
        self.soc_target = 0.5 * (lo + hi) if soc_target is None else float(soc_target)
        self.kinetic = settings.kinetic_soc_per_mps2 if kinetic_reference else 0.0

    @property
    def name(self) -> str:
        return "aecms-split"

    def equivalence_factor(self, soc: np.ndarray, speed_mps: Any = 0.0) -> np.ndarray:
        ref = self.soc_target - self.kinetic * np.square(speed_mps)
        return self.s + self.kp * (ref - np.asarray(soc, dtype=np.float64))


def tune_split_equivalence_factor(env: gym.Env,
                                  tolerance: float = CHARGE_SUSTAINING_TOLERANCE,
                                  iterations: int = 14) -> tuple[float, dict]:
    """The constant ``s`` of :class:`SplitECMSPolicy` that ends ``env``'s episode
    charge-sustaining, by :func:`~hev_gym.baselines.ecms.tune_equivalence_factor`'s
    bisection over the env's ``equivalence_factor_range``. Reads the whole cycle: what it
    returns is not a causal controller's."""
    lo, hi = env_settings(env).equivalence_factor_range
    return tune_equivalence_factor(env, lo, hi, tolerance, iterations,
                                   make_policy=SplitECMSPolicy)
