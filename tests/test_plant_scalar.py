"""The scalar fast path (hev_gym.plant.scalar) equals the batched plant step.

Random trajectories for every configuration, both battery models and both braking semantics:
each step of the scalar path is compared with the batched ``Plant.apply`` on the same inputs.
"""

from __future__ import annotations

import numpy as np
import pytest

from hev_gym.cycles import load_cycle
from hev_gym.plant import PlantParams, list_configs
from hev_gym.plant.battery import BatteryParams
from hev_gym.plant.core import ControlParams
from hev_gym.plant.scalar import ScalarStepper
from hev_gym.plant.stepper import CycleStepper

CYCLES = [load_cycle(c) for c in ("THESIS-URBAN", "US06", "WLTC-3B")]
PARAMS = {
    "ideal": PlantParams(),
    "rint": PlantParams(battery=BatteryParams(model="rint")),
    "idling": PlantParams(control=ControlParams(engine_idles_when_braking=True)),
}
FIELDS = ("soc_next", "fuel_g", "phase", "mode", "engine_on", "wheel_power_w", "unmet_w",
          "missed", "battery_power_w", "gear")


@pytest.mark.parametrize("params", list(PARAMS))
@pytest.mark.parametrize("config", list_configs())
def test_scalar_step_equals_batched_step(config, params):
    stepper = CycleStepper(config, 16.0, CYCLES, num_vehicles=1, params=PARAMS[params])
    fast = ScalarStepper(stepper)
    rng = np.random.default_rng(abs(hash((config, params))) % 2**32)
    bat = stepper.params.battery
    for _ in range(2):  # two random trajectories, 120 steps each, SOC carried along
        c = int(rng.integers(len(CYCLES)))
        t0 = int(rng.integers(0, stepper.n_steps[c] - 120))
        soc = float(rng.choice([bat.soc_min, bat.soc_max, rng.uniform(bat.soc_min, bat.soc_max)]))
        for t in range(t0, t0 + 120):
            ema, gen = (float(x) for x in rng.choice([0.0, 1.0, rng.uniform()], size=2))
            ref = stepper.step(np.array([c]), np.array([t]), np.array([soc]),
                               np.array([ema]), np.array([gen]))
            got = fast.step(c, t, soc, ema, gen)
            for f in FIELDS:
                np.testing.assert_allclose(
                    getattr(got, f), getattr(ref, f)[0], rtol=1e-12, atol=1e-9,
                    err_msg=f"{config} {params} {f} at cycle {c} t {t}",
                )
            a = ref.audit
            np.testing.assert_allclose(got.battery_chemical_j, a.battery_chemical_j[0],
                                       rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(got.regenerated_j, a.regenerated_j[0],
                                       rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(got.friction_brake_j, a.friction_brake_j[0],
                                       rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(got.machine_power_w, ref.machine_power_w[:, 0],
                                       rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(
                got.engine_power_w,
                ref.engine_speed_radps[0] * ref.engine_torque_nm[0],
                rtol=1e-9, atol=1e-6,
            )
            soc = got.soc_next


def test_lean_apply_equals_full_apply_on_what_it_computes():
    """``full=False`` (the vector env's mode) computes the same numbers as the full step."""
    stepper = CycleStepper("C-2", 16.0, CYCLES, num_vehicles=256)
    rng = np.random.default_rng(1)
    ci = rng.integers(len(CYCLES), size=256)
    t = np.array([rng.integers(stepper.n_steps[c]) for c in ci])
    soc = rng.uniform(0.6, 1.0, 256)
    ema, gen = rng.uniform(size=(2, 256))
    full = stepper.step(ci, t, soc, ema, gen)
    lean = stepper.step(ci, t, soc, ema, gen, full=False)
    for f in full._fields:
        if getattr(lean, f) is None or f == "audit":
            continue
        np.testing.assert_array_equal(getattr(lean, f), getattr(full, f)[...], err_msg=f)
    for g in lean.audit._fields:
        if getattr(lean.audit, g) is not None:
            np.testing.assert_array_equal(getattr(lean.audit, g), getattr(full.audit, g), g)


@pytest.mark.parametrize("params", list(PARAMS))
@pytest.mark.parametrize("config", list_configs())
def test_scalar_power_split_equals_batched(config, params):
    """``ScalarStepper.step_power`` / ``step_split`` / ``power_limits`` equal the batched
    ``Plant.apply_power`` / ``power_limits``: commands inside, at the ends of and beyond the
    feasible range, SOCs at the window's bounds and inside it."""
    stepper = CycleStepper(config, 16.0, CYCLES, num_vehicles=1, params=PARAMS[params])
    fast = ScalarStepper(stepper)
    rng = np.random.default_rng(abs(hash((config, params, "split"))) % 2**32)
    bat = stepper.params.battery
    for _ in range(2):
        c = int(rng.integers(len(CYCLES)))
        t0 = int(rng.integers(0, stepper.n_steps[c] - 120))
        soc = float(rng.choice([bat.soc_min, bat.soc_max, rng.uniform(bat.soc_min, bat.soc_max)]))
        for t in range(t0, t0 + 120):
            args = (np.array([c]), np.array([t]), np.array([soc]))
            low, high = stepper.power_limits(*args)
            got_low, got_high = fast.power_limits(c, t, soc)
            np.testing.assert_allclose([got_low, got_high], [low[0], high[0]],
                                       rtol=1e-12, atol=1e-9)
            if rng.uniform() < 0.5:
                frac = float(rng.choice([0.0, 1.0, rng.uniform()]))
                ref = stepper.step_split(*args, np.array([frac]))
                got = fast.step_split(c, t, soc, frac)
            else:  # raw watts, often outside the range: limited the same way
                cmd = float(rng.uniform(-60e3, 60e3))
                ref = stepper.step_power(*args, np.array([cmd]))
                got = fast.step_power(c, t, soc, cmd)
            for f in FIELDS:
                np.testing.assert_allclose(
                    getattr(got, f), getattr(ref, f)[0], rtol=1e-12, atol=1e-9,
                    err_msg=f"{config} {params} {f} at cycle {c} t {t}",
                )
            a = ref.audit
            for f in ("battery_chemical_j", "regenerated_j", "friction_brake_j"):
                np.testing.assert_allclose(getattr(got, f), getattr(a, f)[0],
                                           rtol=1e-12, atol=1e-9, err_msg=f)
            np.testing.assert_allclose(got.machine_power_w, ref.machine_power_w[:, 0],
                                       rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(
                got.engine_power_w, ref.engine_speed_radps[0] * ref.engine_torque_nm[0],
                rtol=1e-9, atol=1e-6,
            )
            soc = got.soc_next
