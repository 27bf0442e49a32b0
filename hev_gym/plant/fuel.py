"""Fuel properties and conversions (MODEL.md §3): diesel by default."""

from __future__ import annotations

from dataclasses import dataclass

from hev_gym.params import check_positive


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

    def litres(self, fuel_g):
        """Fuel mass [g] to volume [L]."""
        return fuel_g / self.density_g_per_l

    def l_per_100km(self, fuel_g, distance_m):
        """Fuel consumption [L/100 km] for ``fuel_g`` over ``distance_m``."""
        return self.litres(fuel_g) / (distance_m / 1e5)

    def co2_g_per_km(self, fuel_g, distance_m):
        return fuel_g * self.co2_g_per_g / (distance_m / 1e3)
