"""Properties of the plant step that must hold for any input (Hypothesis), and the
"same code steps one or N vehicles" guarantee."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hev_gym.cycles import load_cycle
from hev_gym.errors import ParameterError
from hev_gym.plant import (
    EnergyAudit,
    Plant,
    PlantParams,
    StepResult,
    batch_powertrains,
    list_configs,
    simulate_batch,
)
from hev_gym.plant.battery import BatteryParams, ocv_and_resistance
from hev_gym.plant.core import BRAKING, STANDSTILL
from hev_gym.plant.machine import max_power_w

CONFIGS = list_configs()
IDEAL = PlantParams()
RINT = PlantParams(battery=BatteryParams(model="rint"))
#: speeds are 0 or at least this; creeping speeds around the standstill threshold have a
#: closed-form test of their own (test_plant_closed_form.py), and are drawn here too
MIN_MOVING_MPS = 1e-9
LOSS_TERMS = (
    "engine_loss_j",
    "machine_loss_j",
    "converter_loss_j",
    "battery_loss_j",
    "clutch_slip_loss_j",
    "driveline_loss_j",
)


def _snap(v: float) -> float:
    v = min(max(v, 0.0), 40.0)
    return 0.0 if v < MIN_MOVING_MPS else v


soc_values = st.one_of(st.just(0.6), st.just(1.0), st.floats(0.6, 1.0))
fractions = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0))
speeds = st.one_of(st.just(0.0), st.floats(MIN_MOVING_MPS, 40.0))


@st.composite
def vehicles(draw):
    v0 = draw(speeds)
    v1 = _snap(v0 + draw(st.one_of(st.just(0.0), st.floats(-4.0, 4.0))))
    return {
        "config": draw(st.sampled_from(CONFIGS)),
        "em_kw": draw(st.floats(4.0, 40.0)),
        "soc": draw(soc_values),
        "v0": v0,
        "v1": v1,
        "ema": draw(fractions),
        "gen": draw(fractions),
        "grade": draw(st.one_of(st.just(0.0), st.floats(-0.1, 0.1))),
    }


batches = st.lists(vehicles(), min_size=1, max_size=10)


def _step(rows, params):
    plant = Plant(
        batch_powertrains([r["config"] for r in rows], [r["em_kw"] for r in rows]), params
    )
    col = {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0] if k != "config"}
    res = plant.step(col["soc"], col["v0"], col["v1"], col["ema"], col["gen"], col["grade"], 1.0)
    return plant, col, res


def _check_common(plant: Plant, col, r: StepResult) -> None:
    bat = plant.params.battery
    a = r.audit
    assert np.all(np.isfinite(r.fuel_g)) and np.all(r.fuel_g >= 0.0)
    for f in EnergyAudit._fields:
        assert np.all(np.isfinite(getattr(a, f))), f
    assert np.all(r.soc_next >= bat.soc_min - 1e-12)
    assert np.all(r.soc_next <= bat.soc_max + 1e-12)
    # relative closure of the energy audit, per vehicle
    assert np.all(np.abs(a.residual_j()) <= 1e-9 * a.scale())
    assert np.all(a.friction_brake_j >= 0.0)
    assert np.all(a.regenerated_j >= 0.0)
    assert np.all(a.unmet_demand_j >= 0.0)
    for f in LOSS_TERMS:
        assert np.all(getattr(a, f) >= -1e-9), f
    # power balance at the wheels: the demand, less what was not met, plus the friction brakes,
    # is what the powertrain delivered (engine + machines - clutch slip - driveline)
    delivered = a.engine_output_j + a.machine_mech_j - a.clutch_slip_loss_j - a.driveline_loss_j
    np.testing.assert_allclose(
        a.road_load_j - a.unmet_demand_j + a.friction_brake_j,
        delivered,
        rtol=0,
        atol=1e-9 * float(np.max(a.scale())) + 1e-9,
    )
    # the chain of links: each loss is the difference of its two sides
    np.testing.assert_allclose(a.fuel_chemical_j - a.engine_output_j, a.engine_loss_j, atol=1e-6)
    np.testing.assert_allclose(a.machine_elec_j - a.machine_mech_j, a.machine_loss_j, atol=1e-6)
    np.testing.assert_allclose(
        a.battery_terminal_j - a.machine_elec_j, a.converter_loss_j, atol=1e-6
    )
    np.testing.assert_allclose(
        a.battery_chemical_j - a.battery_terminal_j, a.battery_loss_j, atol=1e-6
    )
    # fuel only when fuelled; a fuelled engine burns at least its idle rate
    eng = plant.engine
    assert np.all(r.fuel_g[~r.engine_on] == 0.0)
    assert np.all(r.fuel_g[r.engine_on] >= eng.idle_fuel_gps * (1 - 1e-12))
    # machines stay inside their envelopes; absent machines do nothing; generators never motor
    pt = plant.powertrains
    env = max_power_w(
        r.machine_speed_radps, pt.rated_torque_nm, pt.base_speed_radps, pt.max_speed_radps
    )
    assert np.all(np.abs(r.machine_power_w) <= env * (1 + 1e-9) + 1e-9)
    assert np.all(r.machine_power_w[~pt.present] == 0.0)
    assert np.all(r.machine_power_w[pt.present & ~pt.can_assist] <= 0.0)
    # braking: the engine never drives, the battery is never drained, the energy goes to the
    # machines, the motored engine or the friction brakes
    braking = r.phase == BRAKING
    assert np.all(r.engine_torque_nm[braking] <= 0.0)
    assert np.all(r.battery_power_w[braking] <= 1e-9)
    np.testing.assert_allclose(
        (a.regenerated_j + a.engine_braking_j + a.friction_brake_j)[braking],
        -a.road_load_j[braking],
        rtol=1e-9,
        atol=1e-9,
    )
    # standstill: nothing at the wheels
    still = r.phase == STANDSTILL
    assert np.all(a.friction_brake_j[still] == 0.0) and np.all(r.unmet_w[still] == 0.0)
    # a missed step has unmet demand, and the audit carries it
    assert np.all(r.unmet_w[r.missed] > 0.0)
    np.testing.assert_allclose(a.unmet_demand_j, r.unmet_w * 1.0, rtol=1e-15)


@settings(max_examples=60, deadline=None)
@given(batches)
def test_step_invariants_ideal_battery(rows):
    plant, col, r = _step(rows, IDEAL)
    _check_common(plant, col, r)
    bat = plant.params.battery
    a = r.audit
    # the ideal battery: stored energy given up == -dSOC x Q0, no internal loss
    np.testing.assert_allclose(
        a.battery_chemical_j, (col["soc"] - r.soc_next) * bat.capacity_j, rtol=1e-9, atol=1e-6
    )
    np.testing.assert_array_equal(a.battery_loss_j, 0.0)
    np.testing.assert_allclose(a.battery_terminal_j, r.battery_power_w * 1.0, rtol=1e-15)
    # no machines, no battery
    conv = ~plant.powertrains.is_hybrid
    assert np.all(r.soc_next[conv] == col["soc"][conv])


@settings(max_examples=50, deadline=None)
@given(batches)
def test_step_invariants_rint_battery(rows):
    plant, col, r = _step(rows, RINT)
    _check_common(plant, col, r)
    bat = plant.params.battery
    a = r.audit
    assert np.all(a.battery_loss_j >= 0.0)
    # SOC counts charge: the stored energy is OCV x charge, dSOC x Q0 is V_nom x charge
    ocv, _ = ocv_and_resistance(bat, col["soc"])
    np.testing.assert_allclose(
        a.battery_chemical_j,
        (col["soc"] - r.soc_next) * bat.capacity_j * ocv / bat.nominal_voltage_v,
        rtol=1e-9,
        atol=1e-6,
    )
    # the loss is I^2 R: with power flowing it is strictly positive
    flowing = np.abs(a.battery_terminal_j) > 1.0
    assert np.all(a.battery_loss_j[flowing] > 0.0)


# --------------------------------------------------------------------------- one or N


@st.composite
def trajectories(draw):
    n = draw(st.integers(1, 6))
    steps = draw(st.integers(1, 6))
    configs = draw(st.lists(st.sampled_from(CONFIGS), min_size=n, max_size=n))
    em_kw = draw(st.lists(st.floats(4.0, 40.0), min_size=n, max_size=n))
    soc0 = draw(st.lists(soc_values, min_size=n, max_size=n))
    v = [draw(st.lists(speeds, min_size=n, max_size=n))]
    actions = []
    for _ in range(steps):
        dv = draw(st.lists(st.floats(-4.0, 4.0), min_size=n, max_size=n))
        v.append([_snap(a + b) for a, b in zip(v[-1], dv, strict=True)])
        actions.append(
            (
                draw(st.lists(fractions, min_size=n, max_size=n)),
                draw(st.lists(fractions, min_size=n, max_size=n)),
                draw(st.lists(st.floats(-0.1, 0.1), min_size=n, max_size=n)),
            )
        )
    battery = draw(st.sampled_from(["ideal", "rint"]))
    return configs, em_kw, soc0, np.array(v), actions, battery


def _assert_same(big: StepResult, i: int, one: StepResult) -> None:
    for f in StepResult._fields:
        if f == "audit":
            for g in EnergyAudit._fields:
                np.testing.assert_allclose(
                    getattr(big.audit, g)[i],
                    getattr(one.audit, g)[0],
                    rtol=1e-12,
                    atol=0,
                    err_msg=g,
                )
            continue
        x, y = getattr(big, f), getattr(one, f)
        x, y = x[..., i], y[..., 0]
        if x.ndim == 1 and x.shape != y.shape:
            # machine arrays: a batch has a row per machine slot of its largest powertrain;
            # the rows a vehicle does not use hold zeros
            np.testing.assert_array_equal(x[y.shape[0]:], 0.0, err_msg=f)
            x = x[: y.shape[0]]
        if x.dtype.kind in "biu":
            np.testing.assert_array_equal(x, y, err_msg=f)
        else:
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=0, err_msg=f)


@settings(max_examples=40, deadline=None)
@given(trajectories())
def test_batched_equals_single(traj):
    configs, em_kw, soc0, v, actions, battery = traj
    params = PlantParams(battery=BatteryParams(model=battery))
    n = len(configs)
    big = Plant(batch_powertrains(configs, em_kw), params)
    singles = [Plant(batch_powertrains([configs[i]], em_kw[i]), params) for i in range(n)]
    soc_big = np.array(soc0, dtype=float)
    soc_one = [np.array([s], dtype=float) for s in soc0]
    for t, (ema, gen, grade) in enumerate(actions):
        rb = big.step(soc_big, v[t], v[t + 1], np.array(ema), np.array(gen), np.array(grade), 1.0)
        for i in range(n):
            ro = singles[i].step(
                soc_one[i],
                v[t, i : i + 1],
                v[t + 1, i : i + 1],
                np.array(ema[i : i + 1]),
                np.array(gen[i : i + 1]),
                np.array(grade[i : i + 1]),
                1.0,
            )
            _assert_same(rb, i, ro)
            soc_one[i] = ro.soc_next
        soc_big = rb.soc_next


def test_scalars_broadcast_like_arrays():
    plant = Plant(batch_powertrains(["C-3", "P-1", "CONV"], 12.0))
    a = plant.step(0.75, 10.0, 11.0, 0.5, 0.3, 0.02, 1.0)
    b = plant.step(
        np.full(3, 0.75),
        np.full(3, 10.0),
        np.full(3, 11.0),
        np.full(3, 0.5),
        np.full(3, 0.3),
        np.full(3, 0.02),
        1.0,
    )
    for f in ("soc_next", "fuel_g", "wheel_power_w", "machine_power_w", "battery_power_w"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))



def test_histories_beyond_the_memory_bound_are_refused_before_the_run(monkeypatch):
    from hev_gym.plant import simulation as sim
    plant = Plant(batch_powertrains(["C-3"] * 64, 16.0))
    udds = load_cycle("UDDS")  # 1369 steps: (13 + 2 + 1) x 1369 x 64 x 8 B = 10.7 MiB
    monkeypatch.setattr(sim, "MAX_HISTORY_BYTES", 10 << 20)
    with pytest.raises(ParameterError, match=r"record=True for 64 vehicles over 1369 steps "
                       r"would keep 0\.0 GiB .* more than the 0\.00976562 GiB allowed; "
                       r"record fewer vehicles or shorter cycles, or pass record=False"):
        simulate_batch(plant, udds, 0.5, 0.5, record=True)
    assert simulate_batch(plant, udds, 0.5, 0.5).history is None  # (no history: no bound)
    monkeypatch.setattr(sim, "MAX_HISTORY_BYTES", 11 << 20)  # just enough
    assert simulate_batch(plant, udds, 0.5, 0.5, record=True).history["soc"].shape == (1369, 64)

@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_kinematics_of_fewer_vehicles_are_shared(config):
    """Plant.apply on the kinematics of R vehicles for a batch of R x m of one configuration
    (vehicle i on kin's vehicle i // m), or on their StepTable, equals it on the whole batch's
    own kinematics, bit for bit (ECMS tries m actions on each step this way); any other width
    is an error."""
    rng = np.random.default_rng(3)
    r, m = 4, 6
    v0 = np.array([0.0, 5.0, 14.0, 30.0])
    v1 = np.array([0.0, 6.5, 13.0, 29.0])  # standstill, accelerating, braking, cruising
    soc = rng.uniform(0.45, 0.85, r * m)
    ema, gen = rng.uniform(0, 1, r * m), rng.uniform(0, 1, r * m)
    few = Plant(batch_powertrains([config] * r, 16.0))
    batch = Plant(batch_powertrains([config] * (r * m), 16.0))
    own = batch.kinematics(np.repeat(v0, m), np.repeat(v1, m), 0.01, 1.0)
    for rows in (slice(None), slice(1, 2)):  # R = 4 and R = 1
        kin = few.kinematics(v0, v1, 0.01, 1.0)
        kin = type(kin)(*[np.asarray(f)[..., rows] for f in kin])
        share = r * m // np.shape(kin.wheel_w)[-1]
        pick = np.arange(r * m) // share + (rows.start or 0)
        ref_kin = batch.kinematics(v0[pick], v1[pick], 0.01, 1.0) if share != m else own
        # the kinematics themselves, tabulated once (Plant.tabulate), and a table's row
        for steps in (kin, few.tabulate(kin),
                      *([few.tabulate(few.kinematics(v0, v1, 0.01, 1.0))[1]]
                        if rows.start == 1 else [])):
            for step in ("apply", "apply_split"):
                args = (soc, ema, gen) if step == "apply" else (soc, ema)
                shared = getattr(batch, step)(steps, *args, 1.0)
                ref = getattr(batch, step)(ref_kin, *args, 1.0)
                for f in StepResult._fields:
                    a, b = getattr(shared, f), getattr(ref, f)
                    if isinstance(a, EnergyAudit):
                        for g in EnergyAudit._fields:
                            np.testing.assert_array_equal(getattr(a, g), getattr(b, g),
                                                          err_msg=g)
                    else:
                        np.testing.assert_array_equal(a, b, err_msg=f)
            np.testing.assert_array_equal(batch.power_limits(steps, soc, 1.0),
                                          batch.power_limits(ref_kin, soc, 1.0))
    five_plant = Plant(batch_powertrains([config] * 5, 16.0))
    five = five_plant.kinematics(1.0, 2.0)
    for wrong in (five, five_plant.tabulate(five)):
        with pytest.raises(ParameterError, match="dividing 24"):
            batch.apply(wrong, soc, ema, gen)
    with pytest.raises(IndexError, match="step 5 of a StepTable of 5"):
        five_plant.tabulate(five)[5]
    one = Plant(batch_powertrains([config], 16.0)).kinematics(5.0, 6.0)
    with pytest.raises(ParameterError, match="one configuration"):  # not shared across two
        Plant(batch_powertrains(["C-3", "P-4"] * 2, 16.0)).apply(one, 0.8, 0.5, 0.5)


# --------------------------------------------------------------------------- whole cycles


@pytest.mark.parametrize("battery", ["ideal", "rint"])
def test_whole_cycle_audit_closes_for_every_configuration(battery):
    params = PlantParams(battery=BatteryParams(model=battery))
    nedc, wltc = load_cycle("NEDC"), load_cycle("WLTC-3B")
    plant = Plant(batch_powertrains(CONFIGS * 2, 16.0), params)
    cycles = [nedc] * len(CONFIGS) + [wltc] * len(CONFIGS)  # padded batch, two lengths
    res = simulate_batch(plant, cycles, ema=0.5, gen=0.5)
    assert res.size == 22
    assert np.all(res.audit_relative_residual <= 1e-9)
    assert np.all(np.abs(res.audit.residual_j()) <= 1e-9 * res.audit.scale())
    assert np.all(np.isfinite(res.fuel_g)) and np.all(res.fuel_g > 0)
    np.testing.assert_allclose(res.duration_s[:11], nedc.duration_s)
    np.testing.assert_allclose(res.duration_s[11:], wltc.duration_s)
    np.testing.assert_allclose(res.distance_m[:11], nedc.distance_m, rtol=1e-12)
    np.testing.assert_allclose(res.distance_m[11:], wltc.distance_m, rtol=1e-12)
    np.testing.assert_allclose(res.phase_seconds.sum(1), res.duration_s)
    np.testing.assert_allclose(res.mode_seconds.sum(1), res.duration_s)
    bat = params.battery
    assert np.all(res.soc_min_seen >= bat.soc_min - 1e-12)
    assert np.all(res.soc_max_seen <= bat.soc_max + 1e-12)
    if battery == "ideal":
        np.testing.assert_allclose(
            res.audit.battery_chemical_j,
            (res.soc_init - res.soc_final) * bat.capacity_j,
            rtol=1e-9,
            atol=1e-3,
        )
    else:
        hybrid = plant.powertrains.is_hybrid
        assert np.all(res.audit.battery_loss_j[hybrid] > 0)


# --------------------------------------------------------------------------- power split


commands = st.one_of(
    st.tuples(st.just("fraction"), fractions),
    st.tuples(st.just("watts"), st.one_of(st.just(0.0), st.floats(-80e3, 80e3))),
)


@settings(max_examples=60, deadline=None)
@given(batches, st.data(), st.sampled_from(["ideal", "rint"]))
def test_power_split_step_invariants(rows, data, battery):
    """``Plant.apply_power``: every invariant of the (EMA, GEN) step (audit closes to 1e-9,
    SOC inside its window, envelopes, braking and standstill balances), and the command is
    limited to ``power_limits`` -- never silently: ``command_limited_w`` is what was cut,
    zero for a command inside the range; the machines' shaft powers add up to the applied
    command (engine-side machines driving alone may add the engine's drag, motoring it)."""
    params = IDEAL if battery == "ideal" else RINT
    plant = Plant(
        batch_powertrains([r["config"] for r in rows], [r["em_kw"] for r in rows]), params
    )
    col = {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0] if k != "config"}
    kin = plant.kinematics(col["v0"], col["v1"], col["grade"], 1.0)
    low, high = plant.power_limits(kin, col["soc"], 1.0)
    assert np.all(low <= high)
    kinds, values = zip(*[data.draw(commands) for _ in rows], strict=True)
    is_fraction = np.array([k == "fraction" for k in kinds])
    values = np.array(values, dtype=float)
    command = np.where(is_fraction, low + values * (high - low), values)
    r = plant.apply_power(kin, col["soc"], command, 1.0)
    _check_common(plant, col, r)
    applied = command - r.command_limited_w
    assert np.all(applied >= low - 1e-9) and np.all(applied <= high + 1e-9)
    inside = (command >= low) & (command <= high)
    assert np.all(r.command_limited_w[inside] == 0.0)
    assert np.all(np.abs(r.command_limited_w[~inside]) > 0.0)
    total = r.machine_power_w.sum(0)
    motored = (r.engine_torque_nm < 0.0) & (r.phase != BRAKING)
    np.testing.assert_allclose(total[~motored], applied[~motored], rtol=1e-9, atol=1e-6)
    assert np.all(total[motored] >= applied[motored] - 1e-6)


def test_power_split_range_closed_form():
    """P-4 16 kW at 10 m/s, +0.3 m/s^2: the range's top is the rear machine meeting the
    whole demand through its reduction (engine off, no fuel, mode M); its bottom is the
    machine's envelope as a generator (the engine, far from full load, drives the rest);
    a command beyond the top is cut to it and reported."""
    from hev_gym.plant.core import MODE_M

    plant = Plant(batch_powertrains(["P-4"], 16.0))
    kin = plant.kinematics(9.85, 10.15, 0.0, 1.0)
    low, high = plant.power_limits(kin, 0.8, 1.0)
    eta_rd = plant.params.gearbox.rear_reduction_efficiency
    assert high[0] == pytest.approx(kin.wheel_w[0] / eta_rd, rel=1e-12)
    assert high[0] < kin.m_pmax_w[0, 0]  # the demand, not the envelope, binds
    assert low[0] == pytest.approx(-kin.m_pmax_w[0, 0], rel=1e-12)
    r = plant.apply_power(kin, 0.8, high + 5e3, 1.0)
    assert r.command_limited_w[0] == pytest.approx(5e3, rel=1e-9)
    assert not r.engine_on[0] and r.fuel_g[0] == 0.0 and r.mode[0] == MODE_M
    assert r.unmet_w[0] == pytest.approx(0.0, abs=1e-6)
    r = plant.apply_power(kin, 0.8, low, 1.0)
    assert r.engine_on[0] and r.command_limited_w[0] == 0.0
    assert r.machine_power_w[0, 0] == pytest.approx(low[0], rel=1e-12)
    # at the window's bottom the battery gives nothing: no motoring
    low_b, high_b = plant.power_limits(kin, plant.params.battery.soc_min, 1.0)
    assert high_b[0] == 0.0 and low_b[0] == pytest.approx(low[0])
