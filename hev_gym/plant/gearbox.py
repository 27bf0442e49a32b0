"""5-speed manual gearbox, final drive and the shift schedule (docs/model.md, "Gearbox and
shifting").

Ford's ratios are not published; the defaults are the 1.9 TDI 5-speed's (documented stand-in).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from hev_gym.errors import ParameterError
from hev_gym.params import check_fraction, check_plausible, check_positive
from hev_gym.units import RADPS_PER_RPM


@dataclass(frozen=True)
class GearboxParams:
    """Gear ratios (engine speed / gearbox output speed), final drive and efficiencies.

    Shift schedule: the gearbox runs the lowest gear whose engine speed does not exceed
    ``upshift_rpm`` (i.e. it upshifts when the engine reaches it; thesis §7.3 "gear shifts
    usually take place between 2000 and 2500 rpm"), and the top gear above that. The schedule
    depends on vehicle speed only, so the same speed always gives the same gear (no hidden
    state), which keeps the plant a pure function and DP exact.
    """

    ratios: tuple[float, ...] = (3.78, 2.12, 1.35, 0.97, 0.76)
    final_drive: float = 3.24
    upshift_rpm: float = 2250.0
    gearbox_efficiency: float = 0.97  #: per pass through the gearbox (either direction)
    final_drive_efficiency: float = 0.97  #: per pass through the front differential
    rear_reduction_efficiency: float = 0.97  #: the rear machine's 5:1 reduction (§6.4.1)

    def __post_init__(self) -> None:
        try:
            ratios = tuple(float(r) for r in self.ratios)
        except (TypeError, ValueError):
            raise ParameterError(
                f"gearbox.ratios must be a list of positive numbers, got {self.ratios!r}"
            ) from None
        object.__setattr__(self, "ratios", ratios)
        if len(ratios) == 0 or any(not r > 0 for r in ratios):
            raise ParameterError(f"gearbox.ratios must be positive numbers, got {self.ratios!r}")
        if any(b >= a for a, b in pairwise(ratios)):
            raise ParameterError(
                f"gearbox.ratios must be strictly decreasing (1st gear first), got {ratios!r}"
            )
        check_positive("gearbox", final_drive=self.final_drive, upshift_rpm=self.upshift_rpm)
        check_fraction(
            "gearbox",
            open_low=True,
            gearbox_efficiency=self.gearbox_efficiency,
            final_drive_efficiency=self.final_drive_efficiency,
            rear_reduction_efficiency=self.rear_reduction_efficiency,
        )
        check_plausible("gearbox", self)

    @property
    def overall_ratios(self) -> np.ndarray:
        """Engine speed / wheel speed in each gear (gearbox x final drive)."""
        return np.asarray(self.ratios) * self.final_drive

    @property
    def upshift_wheel_speeds_radps(self) -> np.ndarray:
        """Wheel speed [rad/s] above which each gear (but the top one) upshifts."""
        return self.upshift_rpm * RADPS_PER_RPM / self.overall_ratios[:-1]

    def select_gear(self, wheel_speed_radps: np.ndarray) -> np.ndarray:
        """Gear index (0 = 1st) for each wheel speed, per the schedule above."""
        thresholds = self.upshift_wheel_speeds_radps
        return np.searchsorted(thresholds, wheel_speed_radps, side="left")
