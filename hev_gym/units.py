"""Exact unit conversions, in one place.

Everything inside the plant is SI (m, s, kg, N, W, J, rad/s). Other units appear only at the
boundaries (cycle files, CLI output) and are converted here.
"""

from __future__ import annotations

import math

MPS_PER_KMH = 1.0 / 3.6
KMH_PER_MPS = 3.6
MPS_PER_MPH = 0.44704  # exact: 1 mile = 1609.344 m
RADPS_PER_RPM = math.pi / 30.0
RPM_PER_RADPS = 30.0 / math.pi
J_PER_KWH = 3.6e6
J_PER_WH = 3600.0
STANDARD_GRAVITY_MPS2 = 9.80665


def kmh_to_mps(speed_kmh):
    """Convert km/h to m/s."""
    return speed_kmh * MPS_PER_KMH


def mps_to_kmh(speed_mps):
    """Convert m/s to km/h."""
    return speed_mps * KMH_PER_MPS


def rpm_to_radps(speed_rpm):
    """Convert rev/min to rad/s."""
    return speed_rpm * RADPS_PER_RPM


def radps_to_rpm(speed_radps):
    """Convert rad/s to rev/min."""
    return speed_radps * RPM_PER_RADPS
