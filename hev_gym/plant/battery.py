"""Battery pack behind a DC-DC converter (thesis §3.5–3.7, eq. 3.6–3.7, 6.33).

Sign convention: positive power is discharging (energy leaves the battery).

Two models share one interface:

* ``"ideal"`` (default, the thesis'): constant voltage, SOC = 1 - q/Q0, the terminal energy
  equals the stored energy change;
* ``"rint"``: open-circuit voltage and internal resistance vs SOC (our own parameters for a
  42 V, 1.3 kWh pack, shaped after measured NiMH module data); SOC counts charge, and the
  stored (chemical) energy change is OCV * I * dt, the I^2 R loss is reported separately.

The battery's part of a plant step (its power limits over a step, the SOC update) is
computed with the rest of the step in :mod:`hev_gym.plant.kernel` (``kernel.battery_step``
exposes it alone).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from hev_gym.errors import ParameterError
from hev_gym.params import check_choice, check_fraction, check_plausible, check_positive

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
        check_choice("battery", BATTERY_MODELS, model=self.model)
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


def ocv_and_resistance(params: BatteryParams, soc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open-circuit voltage [V] and resistance [ohm] (rint model) or the ideal constants."""
    if params.model == "ideal":
        return np.full_like(soc, params.nominal_voltage_v), np.zeros_like(soc)
    ocv = np.interp(soc, params.rint_soc, params.rint_ocv_v)
    res = np.interp(soc, params.rint_soc, params.rint_resistance_ohm)
    return ocv, res
