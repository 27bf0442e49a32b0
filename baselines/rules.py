"""The thesis' literature strategies (§2.3.1) as (EMA, GEN) policies.

* :class:`RuleBasedPolicy` — the power-threshold controller of eq. 2.1–2.9: *normal mode*
  (motor only below ``P_e_on``, engine only up to ``P_m_a``, the machines supply the excess
  above ``P_m_a``), *charging mode* (below ``soc_low``, until ``soc_high``: the engine adds
  ``P_ch`` for the machines to charge with, motor only still below ``P_e_on``), and *braking
  mode* (regeneration up to the machines' capacity — the plant does that by itself).
* :class:`BaselineControlStrategy` (BCS, §2.3.1.2) — electric launch below a speed, the
  engine off below an "off" power envelope, the machines assisting beyond the engine's
  envelope (the plant's top-up), and charging from the engine when SOC is low.

In (EMA, GEN) terms: "machines supply x of the demand" is EMA = x (it acts while accelerating,
docs/model.md "Phases"); "the engine adds P_ch to charge" is GEN = P_ch / rated power (it acts
while cruising and at standstill). Both keep a per-env charging-mode flag as their
``state`` (hysteresis), reset on ``episode_start``. Thresholds are parameters; the defaults
are our choices for the 55 kW van, documented in docs/baselines.md.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hev_gym.baselines.constant import as_batch, episode_starts
from hev_gym.envs.reader import ObservationReader, env_settings
from hev_gym.errors import ParameterError


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise ParameterError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


class _SOCHysteresisPolicy:
    """Shared: reading the observation, the charging-mode flag with hysteresis."""

    def __init__(self, env: Any, soc_low: float, soc_high: float) -> None:
        settings = env_settings(env)
        self.settings = settings
        self._reader = ObservationReader(settings.fields)
        lo, hi = settings.soc_window
        if not (lo <= soc_low < soc_high <= hi):
            raise ParameterError(
                f"need soc_window low {lo} <= soc_low < soc_high <= {hi}, "
                f"got soc_low={soc_low!r}, soc_high={soc_high!r}"
            )
        self.soc_low, self.soc_high = float(soc_low), float(soc_high)
        self.rated_kw = float(settings.em_kw)

    def _charging(self, soc: np.ndarray, state: Any, episode_start: Any) -> np.ndarray:
        n = soc.shape[0]
        start = episode_starts(episode_start, n, state)
        prev = np.zeros(n, bool) if state is None else np.asarray(state[0], bool).copy()
        prev[start] = False
        # enter below soc_low, leave above soc_high
        return np.where(prev, soc < self.soc_high, soc < self.soc_low)

    def _read(self, observation: Any):
        obs, single = as_batch(observation, self._reader.dim)
        r = self._reader
        return (obs, single, r.physical(obs, "soc"), r.physical(obs, "speed_mps"),
                r.physical(obs, "wheel_power_kw"))


class RuleBasedPolicy(_SOCHysteresisPolicy):
    """Eq. 2.1–2.9 (see the module docstring).

    :param p_e_on_kw: below this wheel power the machines drive alone (eq. 2.1, 2.5).
    :param p_m_a_kw: above this the machines supply the excess (eq. 2.3).
    :param p_ch_kw: the engine's extra power for charging in charging mode (eq. 2.6).
    :param soc_low, soc_high: charging mode hysteresis.
    """

    def __init__(self, env: Any, p_e_on_kw: float = 6.0, p_m_a_kw: float = 25.0,
                 p_ch_kw: float | None = None, soc_low: float = 0.70,
                 soc_high: float = 0.80) -> None:
        super().__init__(env, soc_low, soc_high)
        self.p_e_on_kw = _positive("p_e_on_kw", p_e_on_kw)
        self.p_m_a_kw = _positive("p_m_a_kw", p_m_a_kw)
        if self.p_m_a_kw < self.p_e_on_kw:
            raise ParameterError("p_m_a_kw must be >= p_e_on_kw")
        self.p_ch_kw = 0.5 * self.rated_kw if p_ch_kw is None else _positive("p_ch_kw", p_ch_kw)

    @property
    def name(self) -> str:
        return "rule"

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        _, single, soc, _, p_kw = self._read(observation)
        charging = self._charging(soc, state, episode_start)
        motor_only = p_kw <= self.p_e_on_kw
        excess = np.where(p_kw > self.p_m_a_kw, (p_kw - self.p_m_a_kw) / np.maximum(p_kw, 1e-9),
                          0.0)
        ema = np.where(motor_only, 1.0, np.where(charging, 0.0, excess))
        gen = np.where(charging & ~motor_only, min(self.p_ch_kw / self.rated_kw, 1.0), 0.0)
        action = np.stack([ema, gen], axis=1).astype(np.float32)
        return (action[0] if single else action), (charging,)


class BaselineControlStrategy(_SOCHysteresisPolicy):
    """BCS (§2.3.1.2, see the module docstring).

    :param launch_speed_kmh: electric launch below this speed.
    :param p_off_kw: below this wheel power the engine is off (the "off torque envelope").
    :param p_ch_kw: the engine's extra power for charging when SOC is low.
    :param soc_low, soc_high: low-SOC (charging) hysteresis.
    """

    def __init__(self, env: Any, launch_speed_kmh: float = 20.0, p_off_kw: float = 4.0,
                 p_ch_kw: float | None = None, soc_low: float = 0.70,
                 soc_high: float = 0.80) -> None:
        super().__init__(env, soc_low, soc_high)
        self.launch_speed_mps = _positive("launch_speed_kmh", launch_speed_kmh) / 3.6
        self.p_off_kw = _positive("p_off_kw", p_off_kw)
        self.p_ch_kw = 0.5 * self.rated_kw if p_ch_kw is None else _positive("p_ch_kw", p_ch_kw)

    @property
    def name(self) -> str:
        return "bcs"

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        _, single, soc, speed, p_kw = self._read(observation)
        low = self._charging(soc, state, episode_start)
        electric = ~low & ((speed < self.launch_speed_mps) | (p_kw < self.p_off_kw))
        ema = np.where(electric, 1.0, 0.0)
        gen = np.where(low, min(self.p_ch_kw / self.rated_kw, 1.0), 0.0)
        action = np.stack([ema, gen], axis=1).astype(np.float32)
        return (action[0] if single else action), (low,)
