"""The compiled full step (kernel.step_rows: energy audit, speeds, torques) equals the numpy
plant's StepResult on random steps of every configuration and parameter set."""

from __future__ import annotations

import numpy as np
import pytest

from hev_gym.plant import kernel, list_configs
from hev_gym.plant.core import EnergyAudit
from hev_gym.plant.stepper import CycleStepper
from tests.test_plant_scalar import CYCLES, PARAMS

N = 400


def _compare(ref, out, machines, power):
    o = {"soc_next": kernel.O_SOC_NEXT, "fuel_g": kernel.O_FUEL_G, "phase": kernel.O_PHASE,
         "mode": kernel.O_MODE, "gear": kernel.O_GEAR, "engine_on": kernel.O_ENGINE_ON,
         "battery_power_w": kernel.O_BATTERY_W, "wheel_power_w": kernel.O_WHEEL_W,
         "unmet_w": kernel.O_UNMET_W, "missed": kernel.O_MISSED,
         "engine_speed_radps": kernel.O_REC + kernel.F_ENGINE_SPEED,
         "engine_torque_nm": kernel.O_REC + kernel.F_ENGINE_TORQUE,
         "gen_curtailed_w": kernel.O_REC + kernel.F_GEN_CURTAILED,
         "command_limited_w": kernel.O_REC + kernel.F_COMMAND_LIMITED}
    for f, j in o.items():
        np.testing.assert_allclose(out[j], getattr(ref, f), rtol=1e-9, atol=1e-6, err_msg=f)
    for i, f in enumerate(EnergyAudit._fields):
        np.testing.assert_allclose(out[kernel.O_REC + kernel.F_AUDIT + i],
                                   getattr(ref.audit, f), rtol=1e-9, atol=1e-6, err_msg=f)
    for f, j in (("machine_power_w", kernel.MACHINE_POWER),
                 ("machine_torque_nm", kernel.MACHINE_TORQUE),
                 ("machine_speed_radps", kernel.MACHINE_SPEED)):
        np.testing.assert_allclose(machines[j], getattr(ref, f), rtol=1e-9, atol=1e-6,
                                   err_msg=f)


@pytest.mark.parametrize("params", list(PARAMS))
@pytest.mark.parametrize("config", list_configs())
def test_full_step_equals_numpy_plant(config, params):
    st = CycleStepper(config, 16.0, CYCLES, num_vehicles=N, params=PARAMS[params])
    rng = np.random.default_rng(abs(hash((config, params))) % 2**32)
    bat = st.params.battery
    ci = rng.integers(len(CYCLES), size=N)
    t = np.array([rng.integers(st.n_steps[c]) for c in ci])
    soc = rng.choice([bat.soc_min, bat.soc_max, 0.8], size=N)
    soc = np.where(rng.uniform(size=N) < 0.5, rng.uniform(bat.soc_min, bat.soc_max, N), soc)
    ema, gen = rng.choice([0.0, 1.0, 0.5], size=(2, N))
    ema = np.where(rng.uniform(size=N) < 0.5, rng.uniform(size=N), ema)
    a = st.kernel
    rows = a.row_of_sample[st._offset[ci] + t]
    group = np.zeros(N, np.int64)
    out, machines = kernel.step_rows(a.kin, a.par[None], group, rows, soc, ema, gen,
                                     kernel.MODE_EMA_GEN)
    _compare(st.step(ci, t, soc, ema, gen), out, machines, False)
    low, high = st.power_limits(ci, t, soc)
    command = low - 2000.0 + rng.uniform(size=N) * (high - low + 4000.0)
    out, machines = kernel.step_rows(a.kin, a.par[None], group, rows, soc, command, command,
                                     kernel.COMMAND_POWER_W)
    _compare(st.step_power(ci, t, soc, command), out, machines, True)
    out, machines = kernel.step_rows(a.kin, a.par[None], group, rows, soc, ema, ema,
                                     kernel.COMMAND_FRACTION)
    _compare(st.step_split(ci, t, soc, ema), out, machines, True)
