"""Electric machines: the torque envelope (thesis eq. 3.2–3.3) and electrical efficiency
(eq. 3.4, 6.32), in both motoring and generating.

Sign convention: positive torque or mechanical power is motoring (drives the shaft, draws
electrical power); negative is generating.
"""

from __future__ import annotations

import numpy as np


def max_torque_nm(
    speed_radps: np.ndarray,
    rated_torque_nm: np.ndarray,
    base_speed_radps: np.ndarray,
    max_speed_radps: np.ndarray,
) -> np.ndarray:
    """Torque envelope of eq. 3.2: constant torque to the base speed, constant power to the
    maximum speed, nothing beyond. Symmetric for generating. All arguments broadcast."""
    speed = np.abs(speed_radps)
    constant_power = rated_torque_nm * base_speed_radps / np.maximum(speed, 1e-12)
    envelope = np.where(speed <= base_speed_radps, rated_torque_nm, constant_power)
    return np.where(speed <= max_speed_radps, envelope, 0.0)


def max_power_w(
    speed_radps: np.ndarray,
    rated_torque_nm: np.ndarray,
    base_speed_radps: np.ndarray,
    max_speed_radps: np.ndarray,
) -> np.ndarray:
    """Mechanical power limit [W] at ``speed_radps`` (the envelope times the speed)."""
    torque = max_torque_nm(speed_radps, rated_torque_nm, base_speed_radps, max_speed_radps)
    return torque * np.abs(speed_radps)


def electrical_power_w(mech_power_w: np.ndarray, efficiency: np.ndarray) -> np.ndarray:
    """DC-link power [W] for a mechanical power (positive = drawn from the link).

    Motoring draws mech / eta; generating delivers mech * eta (eq. 6.32 with eta_e).
    """
    return np.where(mech_power_w > 0.0, mech_power_w / efficiency, mech_power_w * efficiency)


def mech_power_for_electrical_w(elec_power_w: np.ndarray, efficiency: np.ndarray) -> np.ndarray:
    """Inverse of :func:`electrical_power_w`."""
    return np.where(elec_power_w > 0.0, elec_power_w * efficiency, elec_power_w / efficiency)
