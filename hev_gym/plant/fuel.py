"""Fuel properties and conversions (docs/model.md, "Metrics"): diesel by default."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hev_gym.params import check_plausible, check_positive


@dataclass(frozen=True)
class FuelParams:
    """Diesel: density 0.835 kg/L, lower heating value 42.9 MJ/kg, 3.16 g CO2 per g fuel."""

    density_g_per_l: float = 835.0
    lhv_j_per_g: float = 42_900.0
    co2_g_per_g: float = 3.16  #: complete combustion of diesel (C12H23-like), ~2.64 kg/L

    def __post_init__(self) -> None:
        check_positive(
            "fuel",
            density_g_per_l=self.density_g_per_l,
            lhv_j_per_g=self.lhv_j_per_g,
            co2_g_per_g=self.co2_g_per_g,
        )
        check_plausible("fuel", self)

    def litres(self, fuel_g):
        """Fuel mass [g] to volume [L]."""
        return fuel_g / self.density_g_per_l

    def l_per_100km(self, fuel_g, distance_m):
        """Fuel consumption [L/100 km] for ``fuel_g`` over ``distance_m``; NaN for no distance."""
        return _per_distance(self.litres(fuel_g) * 1e5, distance_m)

    def co2_g_per_km(self, fuel_g, distance_m):
        """CO2 [g/km] for ``fuel_g`` over ``distance_m``; NaN for no distance."""
        return _per_distance(fuel_g * self.co2_g_per_g * 1e3, distance_m)


def _per_distance(amount, distance_m):
    """``amount / distance_m``, NaN where the distance is not positive (no warning)."""
    amount, distance = np.broadcast_arrays(np.asarray(amount, float), np.asarray(distance_m, float))
    out = np.full(amount.shape, np.nan)
    np.divide(amount, distance, out=out, where=distance > 0)
    return out if out.ndim else float(out)
