"""Closed-form physics of one plant step (docs/model.md), checked against hand computations.

Every expected number below is computed here from the parameter defaults (VehicleParams,
GearboxParams, BatteryParams, MachineSpec) and the equations of docs/model.md, never read back from
the code under test.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hev_gym.cycles import Cycle
from hev_gym.errors import ParameterError
from hev_gym.plant import (
    ControlParams,
    Plant,
    PlantParams,
    batch_powertrains,
    get_config,
    list_configs,
    simulate_batch,
)
from hev_gym.plant.battery import BatteryParams
from hev_gym.plant.core import ACCELERATING, BRAKING, CRUISING, MODE_LETTERS, STANDSTILL
from hev_gym.plant.gearbox import GearboxParams
from hev_gym.plant.vehicle import VehicleParams, ideal_front_brake_share

VP = VehicleParams()
GB = GearboxParams()
BP = BatteryParams()
G = VP.gravity_mps2
R = VP.wheel_radius_m
ETA_GB, ETA_FD, ETA_RD = (
    GB.gearbox_efficiency,
    GB.final_drive_efficiency,
    GB.rear_reduction_efficiency,
)
ETA_EM = 0.90  # MachineSpec default (MODEL §5)
ETA_CONV = BP.converter_efficiency
Q0 = BP.capacity_j
ALL = list_configs()
HYBRIDS = [c for c in ALL if c != "CONV"]
#: configurations whose machines are all on the wheel side of the clutch
WHEEL_SIDE_ONLY = ["P-2", "P-3", "P-4", "C-1", "C-3"]
#: configurations with a machine on the engine side that can brake (through the closed clutch)
ENGINE_SIDE_REGEN = ["P-1", "C-2"]


def mass_kg(config: str) -> float:
    """Vehicle mass by hand: curb + payload + occupants (+ 200 kg battery for hybrids)."""
    return 1450.0 + 200.0 + 140.0 + (200.0 if config != "CONV" else 0.0)


def aero_n(v: float) -> float:
    return 0.5 * 1.2 * 0.373 * 2.8 * v * v


def rolling_n(v: float, m: float, theta: float = 0.0) -> float:
    return (0.014371 + 1.5e-5 * v) * m * G * math.cos(theta)


def plant_for(configs, em_kw=16.0, **params) -> Plant:
    return Plant(batch_powertrains(list(configs), em_kw), PlantParams(**params) if params else None)


def idx(plant: Plant, name: str) -> int:
    return plant.powertrains.names.index(name)


def scheduled_gear(v_mean: float) -> int:
    return int(GB.select_gear(np.array([v_mean / R]))[0])


def m_eq_by_hand(config: str, gear: int) -> float:
    """M_eq (eq. 6.17): mass plus wheel, engine and rotor inertia reflected to the wheels."""
    overall = GB.ratios[gear] * GB.final_drive
    to_wheel = {  # machine speed / wheel speed, per position (clutch engaged)
        "crank": overall,
        "engine_geared": overall,
        "gearbox_input": overall,
        "gearbox_output": GB.final_drive,
        "rear_axle": 1.0,
    }
    rotating = 3.2 + 0.20 * overall**2
    for m in get_config(config).machines:
        rotating += m.rotor_inertia_kgm2 * (m.speed_ratio * to_wheel[m.position]) ** 2
    return mass_kg(config) + rotating / R**2


# --------------------------------------------------------------------------- defaults


def test_vehicle_defaults_are_model_md_section_2():
    assert VP.base_mass_kg == pytest.approx(1450.0 + 200.0 + 2 * 70.0)
    assert (VP.drag_coefficient, VP.frontal_area_m2, VP.air_density_kg_per_m3) == (0.373, 2.8, 1.2)
    assert (VP.rolling_coeff, VP.rolling_speed_coeff_s_per_m) == (0.014371, 1.5e-5)
    assert (VP.wheel_radius_m, VP.wheelbase_m, VP.front_static_load_share) == (0.314, 2.664, 0.58)
    assert VP.cg_height_m == 0.65
    assert GB.ratios == (3.78, 2.12, 1.35, 0.97, 0.76) and GB.final_drive == 3.24
    assert (BP.capacity_j, BP.soc_min, BP.soc_max, BP.converter_efficiency) == (
        4.68e6,
        0.6,
        1.0,
        0.95,
    )
    pl = plant_for(ALL)
    np.testing.assert_allclose(pl.mass_kg, [mass_kg(c) for c in ALL], rtol=0, atol=1e-9)


# --------------------------------------------------------------------------- road load


@pytest.mark.parametrize("v", [20.0, 7.5, 33.0])
def test_constant_speed_flat_wheel_power_by_hand(v):
    pl = plant_for(ALL)
    r = pl.step(0.8, v, v, 0.0, 0.0)
    expected = np.array([(aero_n(v) + rolling_n(v, mass_kg(c))) * v for c in ALL])
    np.testing.assert_allclose(r.wheel_power_w, expected, rtol=1e-12)
    if v == 20.0:  # the MODEL §2 defaults, as literal numbers (aero 250.656 N at 20 m/s)
        assert r.wheel_power_w[idx(pl, "CONV")] == pytest.approx(10163.786365, rel=1e-9)
        assert r.wheel_power_w[idx(pl, "C-3")] == pytest.approx(10739.279814, rel=1e-9)
    a = r.audit
    np.testing.assert_allclose(a.road_aero_j, aero_n(v) * v, rtol=1e-12)
    np.testing.assert_allclose(
        a.road_rolling_j, [rolling_n(v, mass_kg(c)) * v for c in ALL], rtol=1e-12
    )
    np.testing.assert_array_equal(a.road_inertia_j, 0.0)
    np.testing.assert_array_equal(a.road_grade_j, 0.0)
    np.testing.assert_allclose(a.road_load_j, expected, rtol=1e-12)
    assert np.all(r.phase == CRUISING)
    assert np.all(r.fuel_g > 0) and np.all(r.engine_on)
    # met: at most rounding residue (the forward flow may leave ~1e-12 W) and not "missed"
    assert np.all(a.unmet_demand_j <= 1e-12 * a.road_load_j)
    assert not np.any(r.missed)
    np.testing.assert_array_equal(r.soc_next, 0.8)  # EMA = GEN = 0 while cruising


def test_road_load_energy_scales_with_dt():
    pl = plant_for(["C-3"])
    r1, r2 = (
        pl.step(0.8, 20.0, 20.0, 0.0, 0.0, 0.0, 1.0),
        pl.step(0.8, 20.0, 20.0, 0.0, 0.0, 0.0, 2.0),
    )
    for name in ("road_aero_j", "road_rolling_j", "fuel_chemical_j", "driveline_loss_j"):
        np.testing.assert_allclose(getattr(r2.audit, name), 2 * getattr(r1.audit, name), rtol=1e-12)
    np.testing.assert_allclose(r2.fuel_g, 2 * r1.fuel_g, rtol=1e-12)


@pytest.mark.parametrize("slope", [0.03, -0.03])
def test_grade_term_is_m_g_sin_theta_v(slope):
    theta = math.atan(slope)
    v = 20.0
    pl = plant_for(["CONV", "P-4"])
    r = pl.step(0.8, v, v, 0.0, 0.0, theta)
    for c in ("CONV", "P-4"):
        i = idx(pl, c)
        m = mass_kg(c)
        grade_w = m * G * math.sin(theta) * v
        assert grade_w == pytest.approx(m * G * slope / math.sqrt(1 + slope**2) * v, rel=1e-12)
        assert r.audit.road_grade_j[i] == pytest.approx(grade_w, rel=1e-12)
        assert r.audit.road_rolling_j[i] == pytest.approx(rolling_n(v, m, theta) * v, rel=1e-12)
        total = (aero_n(v) + rolling_n(v, m, theta)) * v + grade_w
        assert r.wheel_power_w[i] == pytest.approx(total, rel=1e-12)
    if slope > 0:
        assert np.all(r.phase == CRUISING)
        assert r.wheel_power_w[0] > 20_000  # ~10.2 kW flat + 10.5 kW climbing for the van
    else:  # 3 % downhill at 20 m/s: the grade exceeds the road load, the van brakes
        assert np.all(r.phase == BRAKING)
        assert np.all(r.audit.friction_brake_j + r.audit.regenerated_j > 0)


def test_distance_of_20mps_for_2s_via_simulate_batch():
    cyc = Cycle.from_speed_mps("flat-20", [20.0, 20.0, 20.0])
    pl = plant_for(["CONV", "C-3"])
    res = simulate_batch(pl, cyc, 0.0, 0.0)
    np.testing.assert_allclose(res.distance_m, 40.0, rtol=1e-15)
    np.testing.assert_array_equal(res.duration_s, 2.0)
    one = pl.step(0.8, 20.0, 20.0, 0.0, 0.0)
    np.testing.assert_allclose(res.fuel_g, 2 * one.fuel_g, rtol=1e-12)
    np.testing.assert_allclose(res.audit.road_aero_j, 2 * aero_n(20.0) * 20.0, rtol=1e-12)
    l100 = 2 * one.fuel_g / 835.0 / (40.0 / 1e5)
    np.testing.assert_allclose(res.fuel_l_per_100km, l100, rtol=1e-12)


# --------------------------------------------------------------------------- inertia


@pytest.mark.parametrize("config", ["CONV", "P-1", "P-2", "P-3", "P-4", "SP-1", "C-2", "C-3"])
def test_equivalent_mass_by_hand(config):
    pl = plant_for([config])
    for gear in range(len(GB.ratios)):
        got = float(pl.equivalent_mass_kg(np.array([gear]))[0])
        assert got == pytest.approx(m_eq_by_hand(config, gear), rel=1e-12)
    # rotating parts add mass, most in first gear
    m1 = float(pl.equivalent_mass_kg(np.array([0]))[0])
    m5 = float(pl.equivalent_mass_kg(np.array([4]))[0])
    assert m1 > m5 > mass_kg(config)


@pytest.mark.parametrize(
    ("v0", "v1"), [(0.0, 1.5), (5.0, 6.0), (12.0, 12.8), (25.0, 24.0), (3.0, 0.0)]
)
def test_single_step_inertia_is_m_eq_a_v(v0, v1):
    pl = plant_for(ALL)
    dt = 1.0
    r = pl.step(0.8, v0, v1, 0.5, 0.2, 0.0, dt)
    v = 0.5 * (v0 + v1)
    a = (v1 - v0) / dt
    gear = scheduled_gear(v)
    m_eq = pl.equivalent_mass_kg(np.full(pl.size, gear))
    np.testing.assert_allclose(r.audit.road_inertia_j, m_eq * a * v * dt, rtol=1e-12)
    np.testing.assert_allclose(
        r.audit.road_inertia_j, [m_eq_by_hand(c, gear) * a * v * dt for c in ALL], rtol=1e-12
    )


def test_kinetic_energy_closes_over_symmetric_trace():
    """Accelerate, cruise, brake back down through the same speeds: each braking step has the
    mean speed (hence gear and M_eq) of one accelerating step, so the inertia work cancels."""
    up = [0.0, 0.0, 1.0, 2.5, 4.5, 7.0, 9.5, 12.0, 14.0, 16.0, 17.5, 18.5, 19.0]
    trace = up + [19.0] * 5 + up[::-1]
    cyc = Cycle.from_speed_mps("up-cruise-down", trace)
    pl = plant_for(ALL)
    res = simulate_batch(pl, cyc, 0.5, 0.2)
    # kinetic energy gained while accelerating, by hand: sum of M_eq(g) / 2 * (v1^2 - v0^2)
    gained = np.zeros(pl.size)
    for a, b in itertools.pairwise(up):
        if b > a:
            gear = scheduled_gear(0.5 * (a + b))
            gained += pl.equivalent_mass_kg(np.full(pl.size, gear)) * 0.5 * (b * b - a * a)
    assert np.all(gained > 0.5 * 1790 * 19.0**2)
    # step by step: positive part equals the hand figure; the total returns to ~0
    pos = np.zeros(pl.size)
    soc = np.full(pl.size, 0.8)
    for a, b in itertools.pairwise(trace):
        r = pl.step(soc, a, b, 0.5, 0.2)
        soc = r.soc_next
        pos += np.maximum(r.audit.road_inertia_j, 0.0)
    np.testing.assert_allclose(pos, gained, rtol=1e-12)
    assert np.all(np.abs(res.audit.road_inertia_j) <= 1e-9 * gained)


# --------------------------------------------------------------------------- braking

BRAKING_STEPS = [(20.0, 18.0), (10.0, 8.0), (30.0, 27.0), (3.0, 1.0), (1.5, 0.0), (35.0, 33.5)]
IDLING = ControlParams(engine_idles_when_braking=True)  # the thesis' Table 6.1
STOPPING = ControlParams(engine_idles_when_braking=False)


@pytest.mark.parametrize(("v0", "v1"), BRAKING_STEPS)
def test_braking_burns_at_most_idle_fuel(v0, v1):
    pl = plant_for(ALL, control=IDLING)
    eng = pl.engine
    dt = 1.0
    r = pl.step(0.8, v0, v1, 0.7, 0.4, 0.0, dt)
    assert np.all(r.phase == BRAKING)
    assert np.all(r.engine_torque_nm <= 0.0)
    assert np.all(r.audit.friction_brake_j >= 0.0)
    assert np.all(r.audit.regenerated_j >= 0.0)
    idle_g = eng.idle_fuel_gps * dt
    assert eng.idle_fuel_gps == pytest.approx(0.16)
    for c in ["CONV", *WHEEL_SIDE_ONLY, "SP-1", "SP-2", "SP-3"]:
        i = idx(pl, c)
        assert r.fuel_g[i] == pytest.approx(idle_g, rel=1e-12), c
        assert r.engine_on[i] and r.engine_speed_radps[i] == pytest.approx(eng.idle_speed_radps)
        assert r.engine_torque_nm[i] == 0.0
    for c in ENGINE_SIDE_REGEN:
        # the engine-side machine brakes through the closed clutch: the engine is motored with
        # fuel cut off (torque = -drag), or, declutched, it idles
        i = idx(pl, c)
        if r.engine_on[i]:
            assert r.fuel_g[i] == pytest.approx(idle_g, rel=1e-12), c
            assert r.engine_torque_nm[i] == 0.0
        else:
            assert r.fuel_g[i] == 0.0
            w = r.engine_speed_radps[i]
            assert w >= eng.idle_speed_radps
            assert r.engine_torque_nm[i] == pytest.approx(-float(eng.drag_torque_nm(w)), rel=1e-12)
    # the braking energy goes to the machines, the motored engine or the friction brakes
    np.testing.assert_allclose(
        r.audit.regenerated_j + r.audit.engine_braking_j + r.audit.friction_brake_j,
        -r.audit.road_load_j,
        rtol=1e-12,
    )
    i = idx(pl, "CONV")
    assert r.audit.regenerated_j[i] == 0.0
    assert r.audit.friction_brake_j[i] == pytest.approx(-r.audit.road_load_j[i], rel=1e-12)


def test_engine_at_high_speed_motored_when_p1_brakes():
    """At 20 -> 18 m/s the P-1 crank machine is above idle speed: it regenerates with the
    engine motored (fuel 0), as the module docstring says."""
    pl = plant_for(["P-1", "C-2"], control=IDLING)
    r = pl.step(0.8, 20.0, 18.0, 0.0, 0.0)
    np.testing.assert_array_equal(r.fuel_g, 0.0)
    np.testing.assert_array_equal(r.engine_on, False)
    assert np.all(r.soc_next > 0.8)


@pytest.mark.parametrize(("v0", "v1"), BRAKING_STEPS)
def test_braking_engine_stops_when_configured(v0, v1):
    pl = plant_for(ALL, control=STOPPING)
    r = pl.step(0.8, v0, v1, 0.0, 0.0)
    assert np.all(r.phase == BRAKING)
    for c in HYBRIDS:
        i = idx(pl, c)
        assert r.fuel_g[i] == 0.0, c
        assert not r.engine_on[i]
    i = idx(pl, "CONV")  # the conventional van has no stop-start: it idles
    assert r.fuel_g[i] == pytest.approx(0.16, rel=1e-12) and r.engine_on[i]


def test_regen_axle_shares_closed_form():
    """10 -> 8 m/s, 16 kW: P-4 is limited by the rear axle's share (eq. 4.14), P-3 by its
    machine envelope; friction takes the rest."""
    pl = plant_for(["P-3", "P-4"])
    r = pl.step(0.8, 10.0, 8.0, 0.0, 0.0)
    decel = 2.0
    share = 0.58 + 0.65 / 2.664 * decel / G
    assert float(ideal_front_brake_share(VP, np.array(decel))) == pytest.approx(share, rel=1e-12)
    brake = -r.audit.road_load_j
    # P-4: the rear machine (9 m/s -> 143 rad/s at 5:1, 16 kW) could take more than the axle's share
    i = idx(pl, "P-4")
    assert r.audit.regenerated_j[i] == pytest.approx((1 - share) * brake[i], rel=1e-12)
    assert r.machine_power_w[0, i] == pytest.approx(-(1 - share) * brake[i] * ETA_RD, rel=1e-12)
    assert r.audit.friction_brake_j[i] == pytest.approx(share * brake[i], rel=1e-12)
    # P-3: machine at 9/0.314*3.24 = 92.9 rad/s < base speed: 160 Nm x 92.9 rad/s
    i = idx(pl, "P-3")
    w_m = 9.0 / R * GB.final_drive
    p_max = 160.0 * w_m
    assert p_max < share * brake[i] * ETA_FD
    assert r.machine_speed_radps[0, i] == pytest.approx(w_m, rel=1e-12)
    assert r.machine_power_w[0, i] == pytest.approx(-p_max, rel=1e-12)
    assert r.audit.regenerated_j[i] == pytest.approx(p_max / ETA_FD, rel=1e-12)
    # battery: generated power x eta_e x eta_conv
    for i in range(2):
        stored = -r.machine_power_w[0, i] * ETA_EM * ETA_CONV
        assert (r.soc_next[i] - 0.8) * Q0 == pytest.approx(stored, rel=1e-9)


@pytest.mark.parametrize(("v0", "v1"), BRAKING_STEPS[:4])
@pytest.mark.parametrize("em_kw", [8.0, 16.0, 40.0])
def test_regen_only_on_axles_with_a_machine(v0, v1, em_kw):
    pl = plant_for(ALL, em_kw)
    r = pl.step(0.8, v0, v1, 0.0, 0.0)
    brake = -r.audit.road_load_j
    share = float(ideal_front_brake_share(VP, np.array((v0 - v1) / 1.0)))
    for c in ALL:
        i = idx(pl, c)
        spec = get_config(c)
        regen = r.audit.regenerated_j[i]
        axles = spec.regen_axles
        if not axles:
            assert regen == 0.0
        if axles == ("rear",):  # P-4, SP-3 (the SP generator cannot brake)
            assert regen <= (1 - share) * brake[i] * (1 + 1e-12), c
            assert regen > 0.0
        if axles == ("front",):
            assert regen <= share * brake[i] * (1 + 1e-12), c
        if c in ("P-4", "SP-3"):
            assert r.machine_power_w[0, i] < 0.0  # the rear machine
        if c in ("SP-1", "SP-2", "SP-3"):
            assert r.machine_power_w[1, i] == 0.0  # the generator never brakes
    # P-4 at 40 kW takes the whole rear share at these speeds (its envelope is larger)
    if em_kw == 40.0 and 10.0 <= v0 <= 20.0:
        i = idx(pl, "P-4")
        assert r.audit.regenerated_j[i] == pytest.approx((1 - share) * brake[i], rel=1e-12)
        i = idx(pl, "C-3")  # front and rear machines: less friction than either single axle
        assert r.audit.friction_brake_j[i] < r.audit.friction_brake_j[idx(pl, "P-4")]
        assert r.audit.friction_brake_j[i] < r.audit.friction_brake_j[idx(pl, "P-3")]


def test_regenerated_energy_is_the_machines_share_for_p1():
    pl = plant_for(["P-1"])
    r = pl.step(0.8, 20.0, 18.0, 0.0, 0.0)
    assert not r.engine_on[0] and r.engine_torque_nm[0] < 0  # motored engine, regen engaged
    machine_at_wheels = -r.machine_power_w[0, 0] / (ETA_GB * ETA_FD)  # 16000 / 0.9409 = 17005 J
    # actual: 24809.4 J (the extra 7804 J is engine drag, 38.6 N·m x 190.2 rad/s / 0.9409)
    assert r.audit.regenerated_j[0] == pytest.approx(machine_at_wheels, rel=1e-9)


# --------------------------------------------------------------------------- standstill


@pytest.mark.parametrize("dt", [1.0, 2.0])
def test_standstill_engine_stop_and_conventional_idle(dt):
    pl = plant_for(ALL)
    r = pl.step(0.8, 0.0, 0.0, 1.0, 0.0, 0.0, dt)
    assert np.all(r.phase == STANDSTILL)
    for c in HYBRIDS:
        i = idx(pl, c)
        assert r.fuel_g[i] == 0.0 and not r.engine_on[i], c
        assert MODE_LETTERS[r.mode[i]] == "O"
        assert r.soc_next[i] == 0.8
    i = idx(pl, "CONV")
    assert r.fuel_g[i] == pytest.approx(pl.engine.idle_fuel_gps * dt, rel=1e-12)
    assert r.fuel_g[i] == pytest.approx(0.16 * dt, rel=1e-12)
    assert MODE_LETTERS[r.mode[i]] == "I"
    assert r.engine_speed_radps[i] == pytest.approx(900 * math.pi / 30)
    np.testing.assert_array_equal(r.wheel_power_w, 0.0)
    np.testing.assert_array_equal(r.audit.road_load_j, 0.0)


def test_charge_at_idle_only_on_the_engine_side():
    pl = plant_for(ALL)
    r = pl.step(0.8, 0.0, 0.0, 0.0, 0.5)
    chargers = {c for c in ALL if get_config(c).charges_at_idle}
    assert chargers == {"P-1", "SP-1", "SP-2", "SP-3", "C-2"}
    idle = pl.engine.idle_speed_radps
    for c in ALL:
        i = idx(pl, c)
        if c in chargers:
            assert r.soc_next[i] > 0.8, c
            assert r.engine_on[i] and r.fuel_g[i] > 0.16
            assert MODE_LETTERS[r.mode[i]] == "G"
            gen_w = -r.machine_power_w[:, i].sum()
            assert r.engine_torque_nm[i] * r.engine_speed_radps[i] == pytest.approx(
                gen_w, rel=1e-12
            )
            assert (r.soc_next[i] - 0.8) * Q0 == pytest.approx(gen_w * ETA_EM * ETA_CONV, rel=1e-9)
        elif c == "CONV":
            assert r.soc_next[i] == 0.8 and r.fuel_g[i] == pytest.approx(0.16)
        else:  # P-2, P-3, P-4, C-1, C-3: nothing turns their machines at standstill
            assert r.soc_next[i] == 0.8 and r.fuel_g[i] == 0.0 and not r.engine_on[i], c
            np.testing.assert_array_equal(r.machine_power_w[:, i], 0.0)
    # P-1: the crank machine draws GEN x rated = 8 kW from the idling engine
    i = idx(pl, "P-1")
    assert r.machine_power_w[0, i] == pytest.approx(-8000.0, rel=1e-12)
    # SP-x / C-2: the engine-geared machine (R_g = 2) turns at idle / 2 = 47.1 rad/s, below its
    # base speed, so its envelope is 160 N·m x 47.1 rad/s = 7.54 kW < 8 kW
    for c in ("SP-1", "SP-2", "SP-3", "C-2"):
        i = idx(pl, c)
        assert -r.machine_power_w[:, i].sum() == pytest.approx(160.0 * idle / 2, rel=1e-12)


def test_charge_at_idle_can_be_switched_off():
    pl = plant_for(ALL, control=ControlParams(charge_at_idle=False))
    r = pl.step(0.8, 0.0, 0.0, 0.0, 1.0)
    np.testing.assert_array_equal(r.soc_next, 0.8)
    for c in HYBRIDS:
        assert r.fuel_g[idx(pl, c)] == 0.0


@pytest.mark.parametrize("em_kw", [8.0, 16.0])
def test_gen_draws_from_the_generator_alone_with_gen_source_generator(em_kw):
    """Cruising with GEN: "all" draws from every machine that can generate; "generator" from
    the series-parallel configurations' generator alone, and changes nothing elsewhere."""
    both = plant_for(ALL, em_kw)
    alone = plant_for(ALL, em_kw, control=ControlParams(gen_source="generator"))
    a, g = (pl.step(0.8, 15.0, 15.0, 0.0, 0.5) for pl in (both, alone))
    pt = both.powertrains
    for c in HYBRIDS:
        i = idx(both, c)
        generator = pt.present[:, i] & ~pt.can_assist[:, i]
        if c.startswith("SP-"):
            assert generator.sum() == 1, c
            k = int(np.flatnonzero(generator)[0])
            assert (a.machine_power_w[:, i] < 0).all(), c  # both generate
            assert g.machine_power_w[k, i] == a.machine_power_w[k, i] < 0, c
            np.testing.assert_array_equal(np.delete(g.machine_power_w[:, i], k), 0.0)
            assert 0.8 < g.soc_next[i] < a.soc_next[i] and g.fuel_g[i] < a.fuel_g[i], c
        else:
            assert not generator.any(), c
            for field in ("soc_next", "fuel_g", "machine_power_w"):
                np.testing.assert_array_equal(getattr(g, field)[..., i],
                                              getattr(a, field)[..., i])
    # at standstill GEN draws from the idle chargers, whatever gen_source: a crank machine
    # beside a generator elsewhere charges at idle, none of it curtailed
    from hev_gym.plant.powertrain import MachineSpec, PowertrainSpec

    spec = PowertrainSpec("X", machines=(MachineSpec("crank", name="EM"),
                                         MachineSpec("rear_axle", role="generator", name="GEN")))
    for source in ("all", "generator"):
        pl = Plant(batch_powertrains([spec], em_kw),
                   PlantParams(control=ControlParams(gen_source=source)))
        r = pl.step(0.8, 0.0, 0.0, 0.0, 0.5)
        assert r.soc_next[0] > 0.8 and r.gen_curtailed_w[0] == 0.0, source
    with pytest.raises(ParameterError, match=r"control.gen_source must be one of all, "
                                             r"generator, got 'motors'"):
        ControlParams(gen_source="motors")


# --------------------------------------------------------------------------- SOC window


def test_soc_at_max_no_regeneration_no_generation():
    pl = plant_for(ALL)
    r = pl.step(1.0, 20.0, 18.0, 0.0, 1.0)  # braking
    np.testing.assert_array_equal(r.audit.regenerated_j, 0.0)
    np.testing.assert_allclose(r.audit.friction_brake_j, -r.audit.road_load_j, rtol=1e-12)
    np.testing.assert_array_equal(r.soc_next, 1.0)
    np.testing.assert_array_equal(r.machine_power_w, 0.0)
    r = pl.step(1.0, 20.0, 20.0, 0.0, 1.0)  # cruising with GEN = 1
    np.testing.assert_array_equal(r.soc_next, 1.0)
    np.testing.assert_array_equal(r.battery_power_w, 0.0)
    hybrid = pl.powertrains.is_hybrid
    assert np.all(r.gen_curtailed_w[hybrid] > 0) and np.all(r.gen_curtailed_w[~hybrid] == 0)


def test_soc_just_below_max_charges_exactly_to_the_limit():
    soc = 1.0 - 1e-5  # room for 46.8 J only
    pl = plant_for(HYBRIDS)
    r = pl.step(soc, 20.0, 18.0, 0.0, 0.0)
    np.testing.assert_allclose(r.soc_next, 1.0, rtol=0, atol=1e-15)
    assert np.all(r.soc_next <= 1.0)
    np.testing.assert_allclose(-r.audit.battery_chemical_j, 1e-5 * Q0, rtol=1e-6)
    # the machines take what the battery can store (46.8 J / eta_e / eta_conv), no more
    np.testing.assert_allclose(-r.audit.machine_mech_j, 1e-5 * Q0 / ETA_EM / ETA_CONV, rtol=1e-6)


def test_soc_at_min_no_assist():
    pl = plant_for(ALL)
    r0 = pl.step(0.6, 9.0, 9.5, 0.0, 0.0)
    r1 = pl.step(0.6, 9.0, 9.5, 1.0, 0.0)
    assert np.all(r1.phase == ACCELERATING)
    np.testing.assert_array_equal(r1.soc_next, 0.6)
    np.testing.assert_array_equal(r1.battery_power_w, 0.0)
    np.testing.assert_array_equal(r1.machine_power_w, 0.0)
    np.testing.assert_array_equal(r1.fuel_g, r0.fuel_g)  # the engine does it all, as with EMA 0
    assert np.all(r1.fuel_g > 0.16)


def test_soc_just_above_min_gives_only_what_is_left():
    soc = 0.6 + 1e-5  # 46.8 J above the floor
    pl = plant_for(HYBRIDS)
    r = pl.step(soc, 9.0, 9.5, 1.0, 0.0)
    assert np.all(r.soc_next >= 0.6)
    np.testing.assert_allclose(r.soc_next, 0.6, rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.audit.battery_chemical_j, 1e-5 * Q0, rtol=1e-6)
    assert np.all(r.fuel_g > 0.16)  # the engine covers the rest
    np.testing.assert_array_equal(r.unmet_w, 0.0)


# --------------------------------------------------------------------------- EMA / GEN


@pytest.mark.parametrize("config", ["P-2", "P-4", "C-3"])
def test_ema_one_is_motor_only_on_gentle_acceleration(config):
    pl = plant_for([config])
    r = pl.step(0.8, 9.0, 9.5, 1.0, 0.0)
    assert r.phase[0] == ACCELERATING
    assert r.fuel_g[0] == 0.0 and not r.engine_on[0]
    assert MODE_LETTERS[r.mode[0]] == "M"
    assert r.unmet_w[0] == 0.0 and not r.missed[0]
    # the battery pays the wheel work plus the path, machine and converter losses
    drawn = (0.8 - r.soc_next[0]) * Q0
    assert drawn == pytest.approx(r.audit.battery_terminal_j[0], rel=1e-9)
    assert drawn > r.wheel_power_w[0] / (ETA_GB * ETA_FD * ETA_EM) * 0.999
    assert drawn == pytest.approx(r.machine_power_w[:, 0].sum() / ETA_EM / ETA_CONV, rel=1e-9)


def test_partial_assist_closed_form():
    """EMA = 0.5 at 9 -> 9.5 m/s (the machines have capability to spare): they supply half the
    wheel power through their paths, the engine the other half."""
    pl = plant_for(["P-2", "P-4", "C-3"])
    r = pl.step(0.8, 9.0, 9.5, 0.5, 0.0)
    wheel = r.wheel_power_w
    assert np.all(r.phase == ACCELERATING)
    i = idx(pl, "P-2")  # gearbox input: through gearbox and final drive
    assert r.machine_power_w[0, i] == pytest.approx(0.5 * wheel[i] / (ETA_GB * ETA_FD), rel=1e-12)
    i = idx(pl, "P-4")  # rear reduction
    assert r.machine_power_w[0, i] == pytest.approx(0.5 * wheel[i] / ETA_RD, rel=1e-12)
    i = idx(pl, "C-3")  # two machines, split in proportion to what each can give
    m = r.machine_power_w[:, i]
    assert (m * ETA_FD).sum() == pytest.approx(0.5 * wheel[i], rel=1e-12)
    w_front = 9.25 / R * GB.final_drive  # 95.4 rad/s: constant torque, 160 N·m
    assert m[0] / m[1] == pytest.approx(160.0 * w_front / 16000.0, rel=1e-12)
    for i in range(3):  # the engine gives the other half (at the crank)
        engine_w = r.engine_torque_nm[i] * r.engine_speed_radps[i]
        assert engine_w == pytest.approx(0.5 * wheel[i] / (ETA_GB * ETA_FD), rel=1e-12)
        elec = r.machine_power_w[:, i].sum() / ETA_EM
        assert r.battery_power_w[i] == pytest.approx(elec / ETA_CONV, rel=1e-12)


@pytest.mark.parametrize(("v0", "v1"), [(9.0, 9.5), (5.0, 6.0), (20.0, 20.5), (1.0, 2.0)])
def test_ema_zero_never_uses_the_battery_while_accelerating(v0, v1):
    pl = plant_for(ALL)
    r = pl.step(0.8, v0, v1, 0.0, 0.7)
    assert np.all(r.phase == ACCELERATING)
    np.testing.assert_array_equal(r.battery_power_w, 0.0)
    np.testing.assert_array_equal(r.machine_power_w, 0.0)
    np.testing.assert_array_equal(r.soc_next, 0.8)
    assert not np.any(r.missed)
    assert np.all(r.unmet_w <= 1e-12 * r.wheel_power_w)  # rounding residue at most


def test_gen_while_cruising_closed_form():
    """P-4 cruising at 20 m/s with GEN = 0.5: the rear machine draws 8 kW; the engine gives
    the road load plus 8 kW / eta_rd back through final drive and gearbox."""
    pl = plant_for(["P-4", "CONV"])
    r0 = pl.step(0.8, 20.0, 20.0, 0.0, 0.0)
    r = pl.step(0.8, 20.0, 20.0, 0.0, 0.5)
    i = idx(pl, "P-4")
    assert r.machine_power_w[0, i] == pytest.approx(-8000.0, rel=1e-12)
    assert MODE_LETTERS[r.mode[i]] == "G"
    assert (r.soc_next[i] - 0.8) * Q0 == pytest.approx(8000.0 * ETA_EM * ETA_CONV, rel=1e-9)
    engine_w = r.engine_torque_nm[i] * r.engine_speed_radps[i]
    expected = (r.wheel_power_w[i] + 8000.0 / ETA_RD) / (ETA_FD * ETA_GB)
    assert engine_w == pytest.approx(expected, rel=1e-12)
    assert r.fuel_g[i] > r0.fuel_g[i]
    j = idx(pl, "CONV")  # nothing to generate with
    assert r.soc_next[j] == 0.8 and r.fuel_g[j] == r0.fuel_g[j]


# --------------------------------------------------------------------------- beyond the envelope


@pytest.mark.parametrize("dt", [1.0, 2.0])
def test_huge_acceleration_is_reported_not_clamped(dt):
    pl = plant_for(ALL)
    r = pl.step(0.8, 0.0, 30.0, 1.0, 0.0, 0.0, dt)
    v, a = 15.0, 30.0 / dt
    gear = scheduled_gear(v)
    expected = np.array(
        [(m_eq_by_hand(c, gear) * a + aero_n(v) + rolling_n(v, mass_kg(c))) * v for c in ALL]
    )
    np.testing.assert_allclose(r.wheel_power_w, expected, rtol=1e-12)  # the full demand
    np.testing.assert_allclose(r.audit.road_load_j, expected * dt, rtol=1e-12)
    assert np.all(r.missed)
    assert np.all(r.unmet_w > 0)
    np.testing.assert_allclose(r.audit.unmet_demand_j, r.unmet_w * dt, rtol=1e-15)
    assert np.all(np.abs(r.audit.residual_j()) <= 1e-9 * r.audit.scale())
    # the engine gives its full-load torque
    eng = pl.engine
    np.testing.assert_allclose(
        r.engine_torque_nm, eng.max_torque_nm(r.engine_speed_radps), rtol=1e-9
    )
    # hybrids top up with their machines at full power
    for c in HYBRIDS:
        i = idx(pl, c)
        spec = get_config(c)
        n_assist = sum(m.can_assist for m in spec.machines)
        assert r.machine_power_w[:, i].sum() == pytest.approx(16000.0 * n_assist, rel=1e-9), c


def test_steep_grade_at_speed_is_reported():
    theta = math.atan(0.30)
    pl = plant_for(ALL)
    r = pl.step(0.8, 20.0, 20.0, 0.0, 0.0, theta)
    for c in ALL:
        i = idx(pl, c)
        m = mass_kg(c)
        assert r.audit.road_grade_j[i] == pytest.approx(m * G * math.sin(theta) * 20.0, rel=1e-12)
    assert np.all(r.missed) and np.all(r.unmet_w > 10_000)
    np.testing.assert_allclose(r.audit.unmet_demand_j, r.unmet_w, rtol=1e-15)
    delivered = (
        r.audit.engine_output_j
        + r.audit.machine_mech_j
        - r.audit.clutch_slip_loss_j
        - r.audit.driveline_loss_j
    )
    np.testing.assert_allclose(delivered + r.audit.unmet_demand_j, r.audit.road_load_j, rtol=1e-12)
    # even with EMA = 0 (cruising) the hybrids' machines top up: they miss by less than CONV
    # would with the hybrid's mass
    for c in HYBRIDS:
        assert r.battery_power_w[idx(pl, c)] > 0


def test_audit_closes_at_creeping_speed_below_standstill_threshold():
    pl = plant_for(["CONV", "P-2"])
    r = pl.step(0.8, 0.0, 1.9e-6, 0.0, 0.0)  # mean 0.95e-6 m/s: standstill
    assert np.all(r.phase == STANDSTILL)
    # actual residual: CONV -2.40e-4 J (scale 1.37e4 J), P-2 -2.66e-4 J (scale 2.66e-4 J)
    assert np.all(np.abs(r.audit.residual_j()) <= 1e-9 * r.audit.scale())
