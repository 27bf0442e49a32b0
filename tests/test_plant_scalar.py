"""The entry points of the one compiled plant step (hev_gym.plant.kernel) agree.

Random trajectories for every configuration, both battery models, both braking semantics and
every reading of EMA (``ControlParams.ema_reference``): each step of the one-vehicle path
(``ScalarStepper``, the single env's) is compared with the full batch step
(``CycleStepper.step``, ``Plant.apply``'s loop) on the same inputs; the lean batch step
(``CycleStepper.step_lean``, the vector env's) must equal ``step(full=False)`` bit for bit.
"""

from __future__ import annotations

import multiprocessing
import os

import numba
import numpy as np
import pytest

from hev_gym.cycles import load_cycle
from hev_gym.errors import ParameterError
from hev_gym.plant import Plant, PlantParams, batch_powertrains, kernel, list_configs
from hev_gym.plant.battery import BatteryParams
from hev_gym.plant.core import EMA_REFERENCES, ControlParams
from hev_gym.plant.engine import MapEngine, WillansEngine, default_engine
from hev_gym.plant.scalar import ScalarStepper
from hev_gym.plant.stepper import CycleStepper

CYCLES = [load_cycle(c) for c in ("THESIS-URBAN", "US06", "WLTC-3B")]
PARAMS = {
    "ideal": PlantParams(),
    "rint": PlantParams(battery=BatteryParams(model="rint")),
    "idling": PlantParams(control=ControlParams(engine_idles_when_braking=True)),
    # the readings of EMA other than the default (ControlParams.ema_reference)
    **{f"ema-{ref}": PlantParams(control=ControlParams(ema_reference=ref))
       for ref in EMA_REFERENCES if ref != "wheel"},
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
    """``ScalarStepper.step_power`` / ``step_split`` / ``power_limits`` equal the full batch
    steps (``Plant.apply_power`` / ``power_limits``): commands inside, at the ends of and beyond the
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


@pytest.mark.parametrize("params", list(PARAMS))
@pytest.mark.parametrize("config", list_configs())
def test_lean_batch_step_is_bit_identical_to_the_full_one(config, params):
    """``step_lean`` (the vector env's loop) and ``step(full=False)`` (the full steps' loop)
    agree to the last bit and dtype, both action types, SOCs at the window's bounds and
    inside it."""
    n = 600
    stepper = CycleStepper(config, 16.0, CYCLES, num_vehicles=n, params=PARAMS[params])
    rng = np.random.default_rng(abs(hash((config, params, "batch"))) % 2**32)
    bat = stepper.params.battery
    ci = rng.integers(len(CYCLES), size=n)
    t = np.array([rng.integers(stepper.n_steps[c]) for c in ci])
    soc = rng.choice([bat.soc_min, bat.soc_max, 0.5 * (bat.soc_min + bat.soc_max)], size=n)
    soc[: n // 2] = rng.uniform(bat.soc_min, bat.soc_max, n // 2)
    ema = rng.choice([0.0, 1.0, 0.5, 0.25], size=n)
    ema[: n // 2] = rng.uniform(size=n // 2)
    gen = rng.uniform(size=n)
    for split in (False, True):
        got = stepper.step_lean(ci, t, soc, ema, None if split else gen)
        ref = (stepper.step_split(ci, t, soc, ema, full=False) if split
               else stepper.step(ci, t, soc, ema, gen, full=False))
        want = {
            "soc_next": ref.soc_next, "fuel_g": ref.fuel_g, "phase": ref.phase,
            "mode": ref.mode, "gear": ref.gear, "missed": ref.missed,
            "battery_chemical_j": ref.audit.battery_chemical_j,
            "unmet_demand_j": ref.audit.unmet_demand_j,
        }
        assert set(want) == set(got._fields)
        for f, v in want.items():
            g = getattr(got, f)
            assert g.dtype == v.dtype, f
            np.testing.assert_array_equal(g, v, err_msg=f"{config} {params} split={split} {f}")


def _map_engine() -> MapEngine:
    """The default engine tabulated on a coarse grid (a measured map's kind of model)."""
    eng = default_engine()
    speeds = np.linspace(eng.idle_speed_radps, eng.max_speed_radps, 9)
    torques = np.linspace(0.0, eng.peak_torque_nm, 7)
    return MapEngine(
        speed_axis_radps=speeds,
        torque_axis_nm=torques,
        fuel_map_gps=eng.fuel_rate_gps(speeds[:, None], torques[None, :]),
        full_load_speed_radps=np.asarray(eng.full_load_speed_radps),
        full_load_torque_nm=np.asarray(eng.full_load_torque_nm),
        drag_torque_nm_curve=eng.drag_torque_nm(np.asarray(eng.full_load_speed_radps)),
    )


class _OtherEngine(WillansEngine):
    """An engine model the kernel does not know (a subclass may compute fuel its own way)."""


def test_an_engine_the_kernel_cannot_compile_is_refused():
    with pytest.raises(ParameterError, match="compiled plant step has no fuel model for "
                                             "_OtherEngine"):
        CycleStepper("P-2", 16.0, CYCLES, num_vehicles=2, engine=_OtherEngine())
    with pytest.raises(ParameterError, match="no fuel model for _OtherEngine"):
        Plant(batch_powertrains(["C-3"], 16.0), engine=_OtherEngine())


@pytest.mark.parametrize("engine", ["map"])
def test_engines_beyond_the_default(engine):
    """A map engine runs compiled: the one-vehicle and the batch steps equal the full
    steps."""
    eng = _map_engine()
    for config in ("P-2", "C-3"):
        one = CycleStepper(config, 16.0, CYCLES, num_vehicles=1, engine=eng)
        fast = ScalarStepper(one)
        rng = np.random.default_rng(7)
        soc = 0.8
        for t in range(200, 320):
            ema, gen = rng.uniform(size=2)
            ref = one.step(np.array([0]), np.array([t]), np.array([soc]),
                           np.array([ema]), np.array([gen]))
            got = fast.step(0, t, soc, ema, gen)
            for f in FIELDS:
                np.testing.assert_allclose(getattr(got, f), getattr(ref, f)[0],
                                           rtol=1e-12, atol=1e-9, err_msg=f"{engine} {f}")
            low, high = fast.power_limits(0, t, soc)
            ref_low, ref_high = one.power_limits(np.array([0]), np.array([t]), np.array([soc]))
            np.testing.assert_allclose([low, high], [ref_low[0], ref_high[0]], rtol=1e-12,
                                       atol=1e-9)
            soc = got.soc_next
        n = 300
        many = CycleStepper(config, 16.0, CYCLES, num_vehicles=n, engine=eng)
        ci = rng.integers(len(CYCLES), size=n)
        t = np.array([rng.integers(many.n_steps[c]) for c in ci])
        soc = rng.uniform(0.6, 1.0, n)
        ema, gen = rng.uniform(size=(2, n))
        got = many.step_lean(ci, t, soc, ema, gen)
        ref = many.step(ci, t, soc, ema, gen, full=False)
        np.testing.assert_array_equal(got.soc_next, ref.soc_next)
        np.testing.assert_array_equal(got.fuel_g, ref.fuel_g)
        np.testing.assert_array_equal(got.mode, ref.mode)


def _batch_inputs(stepper, n, seed):
    rng = np.random.default_rng(seed)
    ci = rng.integers(len(CYCLES), size=n)
    t = np.array([rng.integers(stepper.n_steps[c]) for c in ci])
    return ci, t, rng.uniform(0.6, 1.0, n), rng.uniform(size=n), rng.uniform(size=n)


def test_parallel_batch_equals_the_serial_one():
    """Batches of PARALLEL_MIN_VEHICLES or more step on numba's threads: bit-identical to the
    serial loop, whatever the thread count (numba.set_num_threads)."""
    n = kernel.PARALLEL_MIN_VEHICLES + 37
    stepper = CycleStepper("C-3", 16.0, CYCLES, num_vehicles=n)
    args = _batch_inputs(stepper, n, 3)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        serial = stepper.step_lean(*args)
        results = []
        for threads in range(2, numba.config.NUMBA_NUM_THREADS + 1):
            numba.set_num_threads(threads)
            results.append(stepper.step_lean(*args))
            results.append(stepper.step_lean(*args[:4]))  # the power split
            numba.set_num_threads(1)
            results.append(stepper.step_lean(*args[:4]))
    finally:
        numba.set_num_threads(before)
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread here")
    for k in range(0, len(results), 3):
        for a, b in zip(serial, results[k], strict=True):
            np.testing.assert_array_equal(a, b)
        for a, b in zip(results[k + 1], results[k + 2], strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork()")
def test_a_forked_child_steps_serially_without_hanging():
    """GNU OpenMP's threads do not survive fork(): after a parallel step in the parent, a
    forked child must still step a large batch (serially), not hang."""
    n = kernel.PARALLEL_MIN_VEHICLES
    stepper = CycleStepper("P-2", 16.0, CYCLES, num_vehicles=n)
    args = _batch_inputs(stepper, n, 4)
    want = stepper.step_lean(*args).soc_next.sum()
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()

    def child():
        queue.put(float(stepper.step_lean(*args).soc_next.sum()))

    proc = ctx.Process(target=child)
    proc.start()
    proc.join(timeout=120)
    if proc.is_alive():
        proc.kill()
        pytest.fail("the forked child hung stepping the batch")
    assert proc.exitcode == 0
    assert queue.get(timeout=10) == want


@pytest.mark.parametrize("params", ["ideal", "rint"])
@pytest.mark.parametrize("config", list_configs())
def test_candidates_equal_apply(config, params):
    """``Plant.candidates`` (ECMS' and DP's one compiled call over the candidate actions)
    gives what ``Plant.apply`` gives for each (observation, action) pair, and the kernel's
    power-split candidates what ``ScalarStepper.step_split`` gives."""
    p = PARAMS[params]
    rng = np.random.default_rng(abs(hash((config, params, "candidates"))) % 2**32)
    n = 24
    v0 = rng.choice([0.0, 2.0, rng.uniform(0, 35)], size=n) + rng.uniform(0, 5, n)
    v1 = np.maximum(v0 + rng.uniform(-3, 3, n), 0.0)
    v1[:3] = v0[:3]  # cruising
    obs = Plant(batch_powertrains([config] * n, 16.0), p)
    bat = p.battery
    soc = rng.uniform(bat.soc_min, bat.soc_max, n)
    soc[:2] = bat.soc_min, bat.soc_max
    ema = np.concatenate([np.repeat(np.linspace(0, 1, 9), 5), rng.uniform(0, 1, 4)])
    gen = np.concatenate([np.tile(np.linspace(0, 1, 5), 9), rng.uniform(0, 1, 4)])
    a = ema.size
    kin = obs.tabulate(obs.kinematics(v0, v1, 0.01, 1.0))
    got = obs.candidates(kin, soc, ema, gen, 1.0)
    every = Plant(batch_powertrains([config] * (n * a), 16.0), p)
    ref = every.apply(kin, np.repeat(soc, a), np.tile(ema, n), np.tile(gen, n), 1.0, full=False)
    for f, want in (("soc_next", ref.soc_next), ("fuel_g", ref.fuel_g), ("unmet_w", ref.unmet_w),
                    ("battery_chemical_j", ref.audit.battery_chemical_j),
                    ("battery_power_w", ref.battery_power_w)):
        np.testing.assert_array_equal(getattr(got, f), want.reshape(n, a), err_msg=f)
    stepper = CycleStepper(config, 16.0, CYCLES[:1], num_vehicles=1, params=p)
    fast = ScalarStepper(stepper)
    fractions = np.concatenate([[0.0, 1.0], rng.uniform(0, 1, 6)])
    out = [np.empty(fractions.size) for _ in range(5)]
    for t in rng.integers(0, stepper.n_steps[0], 10):
        s = float(rng.uniform(bat.soc_min, bat.soc_max))
        kernel.step_candidates(fast.kin, fast.par, np.array([fast.row(0, int(t))]),
                               np.array([s]), fractions, np.zeros(fractions.size),
                               kernel.COMMAND_FRACTION, *out)
        for i, frac in enumerate(fractions):
            one = fast.step_split(0, int(t), s, float(frac))
            assert (out[0][i], out[1][i], out[2][i], out[3][i], out[4][i]) == (
                one.soc_next, one.fuel_g, one.unmet_w, one.battery_chemical_j,
                one.battery_power_w)


def test_candidates_want_one_configuration_and_1d_actions():
    two = Plant(batch_powertrains(["C-3", "P-4"], 16.0))
    kin = two.kinematics(np.array([5.0, 5.0]), np.array([6.0, 6.0]))
    with pytest.raises(ParameterError, match="one configuration"):
        two.candidates(kin, [0.6, 0.6], [0.0, 1.0], [0.0, 0.0])
    one = Plant(batch_powertrains(["C-3"], 16.0))
    kin = one.kinematics(np.array([5.0]), np.array([6.0]))
    with pytest.raises(ParameterError, match="1-D"):
        one.candidates(kin, [0.6], [[0.0, 1.0]], [[0.0, 0.0]])
    with pytest.raises(ParameterError, match=r"of one length, got shapes \(2,\) and \(3,\)"):
        one.candidates(kin, [0.6], [0.0, 1.0], [0.0, 0.0, 0.0])
