"""Vehicle body: mass, road load (thesis eq. 4.1–4.3, 6.15–6.18; docs/model.md, "Step") and
the ideal front/rear brake distribution (thesis eq. 4.4–4.14).

Sign convention: a positive force or power at the wheels drives the vehicle forward; a
negative one must be absorbed (regenerative or friction braking).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from hev_gym.params import check_fraction, check_non_negative, check_plausible, check_positive
from hev_gym.units import STANDARD_GRAVITY_MPS2


@dataclass(frozen=True)
class VehicleParams:
    """The Ford Tourneo Connect van body (each default names its source).

    The battery pack's mass belongs to the powertrain (hybrids only), not to this class.
    """

    curb_mass_kg: float = 1450.0  #: thesis §6.4.2 "gross vehicle mass"
    payload_kg: float = 200.0  #: thesis §6.4.2
    occupants_kg: float = 140.0  #: driver + 1 passenger, 2 x 70 kg
    drag_coefficient: float = 0.373  #: thesis
    frontal_area_m2: float = 2.8  #: estimate from the 1.80 m x 1.81 m body (not in the thesis)
    air_density_kg_per_m3: float = 1.2
    rolling_coeff: float = 0.014371  #: a in eq. 4.1
    rolling_speed_coeff_s_per_m: float = 1.5e-5  #: b in eq. 4.1, read as SI (v in m/s)
    wheel_radius_m: float = 0.314  #: 205/65 R15 tyre
    wheelbase_m: float = 2.664
    front_static_load_share: float = 0.58  #: L_r / L; CG towards the front (§7.3)
    cg_height_m: float = 0.65  #: assumption
    wheel_inertia_kgm2: float = 3.2  #: all four wheels with hubs and brake discs (our estimate)
    gravity_mps2: float = STANDARD_GRAVITY_MPS2

    def __post_init__(self) -> None:
        check_positive(
            "vehicle",
            curb_mass_kg=self.curb_mass_kg,
            wheel_radius_m=self.wheel_radius_m,
            wheelbase_m=self.wheelbase_m,
            gravity_mps2=self.gravity_mps2,
        )
        check_non_negative(
            "vehicle",
            payload_kg=self.payload_kg,
            occupants_kg=self.occupants_kg,
            drag_coefficient=self.drag_coefficient,
            frontal_area_m2=self.frontal_area_m2,
            air_density_kg_per_m3=self.air_density_kg_per_m3,
            rolling_coeff=self.rolling_coeff,
            rolling_speed_coeff_s_per_m=self.rolling_speed_coeff_s_per_m,
            cg_height_m=self.cg_height_m,
            wheel_inertia_kgm2=self.wheel_inertia_kgm2,
        )
        check_plausible("vehicle", self)
        check_fraction("vehicle", front_static_load_share=self.front_static_load_share)

    @property
    def base_mass_kg(self) -> float:
        """Curb mass + payload + occupants [kg] (no battery pack)."""
        return self.curb_mass_kg + self.payload_kg + self.occupants_kg


class RoadLoad(NamedTuple):
    """Forces at the wheels [N] over one step; their sum is the traction force demanded."""

    inertia_n: np.ndarray  #: M_eq * dv/dt (translational + reflected rotating inertia)
    aero_n: np.ndarray  #: 1/2 rho Cd A v^2
    rolling_n: np.ndarray  #: (a + b v) M g cos(theta), zero at standstill
    grade_n: np.ndarray  #: M g sin(theta), zero at standstill (the brakes hold the van)

    @property
    def total_n(self) -> np.ndarray:
        return self.inertia_n + self.aero_n + self.rolling_n + self.grade_n


def road_load(
    vehicle: VehicleParams,
    mass_kg: np.ndarray,
    equivalent_mass_kg: np.ndarray,
    speed_mps: np.ndarray,
    accel_mps2: np.ndarray,
    grade_rad: np.ndarray,
) -> RoadLoad:
    """Road-load forces (eq. 6.15/6.16) at mean step speed ``speed_mps``.

    ``equivalent_mass_kg`` is M_eq of eq. 6.17 (mass plus reflected rotating inertia).
    """
    moving = speed_mps > 0.0
    g = vehicle.gravity_mps2
    inertia = equivalent_mass_kg * accel_mps2
    aero = 0.5 * vehicle.air_density_kg_per_m3 * vehicle.drag_coefficient
    aero = aero * vehicle.frontal_area_m2 * speed_mps * speed_mps
    rolling_coeff = vehicle.rolling_coeff + vehicle.rolling_speed_coeff_s_per_m * speed_mps
    rolling = np.where(moving, rolling_coeff * mass_kg * g * np.cos(grade_rad), 0.0)
    grade = np.where(moving, mass_kg * g * np.sin(grade_rad), 0.0)
    return RoadLoad(inertia, aero, rolling, grade)


def ideal_front_brake_share(vehicle: VehicleParams, decel_mps2: np.ndarray) -> np.ndarray:
    """Ideal brake distribution factor i = L_r/L + (h/L)(d/g) (eq. 4.14), clipped to [0, 1].

    ``decel_mps2`` is the vehicle's deceleration (positive when slowing down): load transfers
    to the front axle, which must then take the larger share of the braking force.
    """
    share = vehicle.front_static_load_share + (
        vehicle.cg_height_m / vehicle.wheelbase_m
    ) * (np.maximum(decel_mps2, 0.0) / vehicle.gravity_mps2)
    return np.clip(share, 0.0, 1.0)
