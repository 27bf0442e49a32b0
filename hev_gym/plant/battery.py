"""Battery pack behind a DC-DC converter (thesis §3.5–3.7, eq. 3.6–3.7, 6.33).

Sign convention: positive power is discharging (energy leaves the battery).

Two models share one interface:

* ``"ideal"`` (default, the thesis'): constant voltage, SOC = 1 - q/Q0, the terminal energy
  equals the stored energy change;
* ``"rint"``: open-circuit voltage and internal resistance vs SOC (our own parameters for a
  42 V, 1.3 kWh pack, shaped after measured NiMH module data); SOC counts charge, and the
  stored (chemical) energy change is OCV * I * dt, the I^2 R loss is reported separately.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from typing import NamedTuple

import numpy as np

from hev_gym.errors import ParameterError
from hev_gym.params import check_fraction, check_plausible, check_positive

BATTERY_MODELS = ("ideal", "rint")


@dataclass(frozen=True)
class BatteryParams:
    """The thesis' 42 V, 1300 Wh pack with a DC-DC converter to the 200 V link."""

    model: str = "ideal"
    capacity_j: float = 4.68e6  #: Q0 = 1300 Wh
    nominal_voltage_v: float = 42.0
    converter_efficiency: float = 0.95  #: eta_conv, both directions
    soc_min: float = 0.6  #: no electric assist below (Tables 7.1–7.3)
    soc_max: float = 1.0  #: no charging above
    #: rint model only: SOC breakpoints, open-circuit voltage [V] and resistance [ohm].
    #: Our own curve: the measured NiMH module shape, scaled to a 42 V nominal pack.
    rint_soc: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
    rint_ocv_v: tuple[float, ...] = (39.2, 41.1, 42.0, 42.3, 43.0, 44.5)
    rint_resistance_ohm: tuple[float, ...] = (0.020, 0.011, 0.010, 0.010, 0.011, 0.011)

    def __post_init__(self) -> None:
        if self.model not in BATTERY_MODELS:
            raise ParameterError(
                f"battery.model must be one of {', '.join(BATTERY_MODELS)}, got {self.model!r}"
            )
        check_positive(
            "battery", capacity_j=self.capacity_j, nominal_voltage_v=self.nominal_voltage_v
        )
        check_fraction("battery", open_low=True, converter_efficiency=self.converter_efficiency)
        check_fraction("battery", soc_min=self.soc_min, soc_max=self.soc_max)
        if not self.soc_min < self.soc_max:
            raise ParameterError(
                f"battery SOC window inverted: soc_min={self.soc_min} must be < "
                f"soc_max={self.soc_max}"
            )
        n = len(self.rint_soc)
        if n < 2 or len(self.rint_ocv_v) != n or len(self.rint_resistance_ohm) != n:
            raise ParameterError("battery.rint_* tables must have the same length (>= 2)")
        if any(b <= a for a, b in pairwise(self.rint_soc)):
            raise ParameterError("battery.rint_soc must be strictly increasing")
        if min(self.rint_ocv_v) <= 0 or min(self.rint_resistance_ohm) <= 0:
            raise ParameterError("battery.rint_ocv_v and rint_resistance_ohm must be > 0")
        check_plausible("battery", self)

    @property
    def capacity_ah(self) -> float:
        """Charge capacity [Ah] at the nominal voltage (rint model's SOC basis)."""
        return self.capacity_j / self.nominal_voltage_v / 3600.0


class BatteryStep(NamedTuple):
    """One step of the battery for a requested terminal power."""

    soc_next: np.ndarray
    terminal_j: np.ndarray  #: energy at the terminals (+ discharge)
    chemical_j: np.ndarray  #: stored energy given up (+ discharge), = -dSOC*Q0 for ideal
    loss_j: np.ndarray  #: internal (I^2 R) loss, >= 0; zero for the ideal model


def ocv_and_resistance(params: BatteryParams, soc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open-circuit voltage [V] and resistance [ohm] (rint model) or the ideal constants."""
    if params.model == "ideal":
        return np.full_like(soc, params.nominal_voltage_v), np.zeros_like(soc)
    ocv = np.interp(soc, params.rint_soc, params.rint_ocv_v)
    res = np.interp(soc, params.rint_soc, params.rint_resistance_ohm)
    return ocv, res


def terminal_power_limits_w(
    params: BatteryParams, soc: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """(max discharge >= 0, max charge >= 0) terminal power [W] for one step of ``dt_s``.

    These keep SOC inside [soc_min, soc_max] by construction (to first order for rint; the
    step itself clips the last few joules, see :func:`step_battery`) and, for rint, inside the
    matched-load power limit OCV^2 / 4R.
    """
    if params.model == "ideal":
        discharge = np.maximum(soc - params.soc_min, 0.0) * params.capacity_j / dt_s
        charge = np.maximum(params.soc_max - soc, 0.0) * params.capacity_j / dt_s
        return discharge, charge
    ocv, res = ocv_and_resistance(params, soc)
    q_as = params.capacity_ah * 3600.0
    i_dis = np.maximum(soc - params.soc_min, 0.0) * q_as / dt_s
    i_chg = np.maximum(params.soc_max - soc, 0.0) * q_as / dt_s
    # terminal power for a current I: P = OCV*I - I^2 R (discharge), P = -(OCV*I + I^2 R) (charge)
    i_peak = ocv / (2.0 * res)
    i_dis = np.minimum(i_dis, i_peak)
    discharge = np.maximum(ocv * i_dis - i_dis * i_dis * res, 0.0)
    charge = ocv * i_chg + i_chg * i_chg * res
    return discharge, charge


def step_battery(
    params: BatteryParams, soc: np.ndarray, terminal_power_w: np.ndarray, dt_s: float
) -> BatteryStep:
    """Advance SOC for a terminal power (must lie within :func:`terminal_power_limits_w`)."""
    terminal_j = terminal_power_w * dt_s
    if params.model == "ideal":
        soc_next = soc - terminal_j / params.capacity_j
        return BatteryStep(soc_next, terminal_j, terminal_j, np.zeros_like(soc))
    ocv, res = ocv_and_resistance(params, soc)
    # Solve P = OCV*I - R*I^2 for the current I (positive = discharge), smaller root.
    disc = np.maximum(ocv * ocv - 4.0 * res * terminal_power_w, 0.0)
    current_a = 2.0 * terminal_power_w / (ocv + np.sqrt(disc))
    chemical_j = ocv * current_a * dt_s
    loss_j = res * current_a * current_a * dt_s
    soc_next = soc - current_a * dt_s / (params.capacity_ah * 3600.0)
    # chemical - loss equals the terminal energy up to rounding; the energy audit checks it
    return BatteryStep(soc_next, terminal_j, chemical_j, loss_j)
