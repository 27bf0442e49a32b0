"""Configurations: every built-in powertrain on every shipped cycle, the declarative specs,
users' TOML powertrains, and parameter validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hev_gym.cycles import Cycle, list_cycles, load_cycle
from hev_gym.errors import ConfigError, HevGymError, ParameterError
from hev_gym.plant import (
    Plant,
    PlantParams,
    batch_powertrains,
    get_config,
    list_configs,
    load_params,
    load_spec_file,
    simulate,
    simulate_batch,
)
from hev_gym.plant.battery import BatteryParams
from hev_gym.plant.core import ControlParams, params_from_mapping
from hev_gym.plant.fuel import FuelParams
from hev_gym.plant.gearbox import GearboxParams
from hev_gym.plant.powertrain import MachineSpec, PowertrainSpec
from hev_gym.plant.vehicle import VehicleParams

CONFIGS = list_configs()
CYCLES = list_cycles()
EXPECTED_CONFIGS = ["CONV", "P-1", "P-2", "P-3", "P-4", "SP-1", "SP-2", "SP-3", "C-1", "C-2", "C-3"]


def test_the_eleven_configurations_in_thesis_order():
    assert CONFIGS == EXPECTED_CONFIGS
    assert len(CYCLES) == 11


# --------------------------------------------------------------------------- all x all


@pytest.fixture(scope="module")
def all_runs():
    """All 11 configurations x all 11 shipped cycles in one padded batch (EMA 0.5, GEN 0.2)."""
    cycles = [load_cycle(c) for c in CYCLES]
    names = [cfg for _ in cycles for cfg in CONFIGS]
    per_vehicle = [cyc for cyc in cycles for _ in CONFIGS]
    plant = Plant(batch_powertrains(names, 16.0))
    res = simulate_batch(plant, per_vehicle, ema=0.5, gen=0.2)
    return cycles, names, per_vehicle, res


def test_every_configuration_on_every_cycle(all_runs):
    _, names, per_vehicle, res = all_runs
    assert res.size == len(CONFIGS) * len(CYCLES)
    assert res.configs == tuple(names)
    assert res.cycles == tuple(c.name for c in per_vehicle)
    for arr in (
        res.fuel_g,
        res.soc_final,
        res.distance_m,
        res.fuel_l_per_100km,
        res.soc_corrected_fuel_l_per_100km,
    ):
        assert np.all(np.isfinite(arr))
    assert np.all(res.fuel_g > 0)
    assert np.all(res.soc_min_seen >= 0.6 - 1e-12) and np.all(res.soc_max_seen <= 1.0 + 1e-12)
    assert np.all(res.soc_final >= res.soc_min_seen) and np.all(res.soc_final <= res.soc_max_seen)
    assert np.all(res.audit_relative_residual <= 1e-9)
    np.testing.assert_allclose(res.distance_m, [c.distance_m for c in per_vehicle], rtol=1e-12)
    np.testing.assert_array_equal(res.duration_s, [c.duration_s for c in per_vehicle])
    np.testing.assert_allclose(res.phase_seconds.sum(1), res.duration_s)
    np.testing.assert_allclose(res.mode_seconds.sum(1), res.duration_s)
    conv = np.array([n == "CONV" for n in names])
    np.testing.assert_array_equal(res.soc_final[conv], 0.8)  # no battery to use
    # every hybrid regenerates on every cycle; the van never does
    assert np.all(res.audit.regenerated_j[~conv] > 0) and np.all(res.audit.regenerated_j[conv] == 0)
    # plausible fuel figures for a 1.8 L diesel van: 4–15 L/100 km
    assert np.all((res.fuel_l_per_100km > 4) & (res.fuel_l_per_100km < 15))


@pytest.mark.parametrize(
    ("config", "cycle"), [("C-3", "NEDC"), ("P-1", "FTP-75"), ("CONV", "ECE-15")]
)
def test_padded_batch_equals_a_single_run(all_runs, config, cycle):
    _, names, per_vehicle, res = all_runs
    i = next(
        k
        for k, (n, c) in enumerate(zip(names, per_vehicle, strict=True))
        if n == config and c.name == cycle
    )
    one = simulate(config, cycle, em_kw=16.0, ema=0.5, gen=0.2)
    rec = res.record(i)
    for key in (
        "fuel_g",
        "soc_final",
        "distance_km",
        "duration_s",
        "trace_missed_s",
        "soc_corrected_fuel_g",
    ):
        assert rec[key] == pytest.approx(one[key], rel=1e-12, abs=1e-12), key
    for key, value in one["energy_j"].items():
        assert rec["energy_j"][key] == pytest.approx(value, rel=1e-9, abs=1e-6), key


def test_conventional_van_fuel_on_the_official_cycles(all_runs):
    """MODEL §9: the van's NEDC figure is 7.48 L/100 km in the thesis (urban part 8.78,
    extra-urban 6.72); ours must be within 15 % (Appendix-A summary check)."""
    _, names, per_vehicle, res = all_runs
    fuel = {
        c.name: res.fuel_l_per_100km[i]
        for i, (n, c) in enumerate(zip(names, per_vehicle, strict=True))
        if n == "CONV"
    }
    for cycle, thesis in (("NEDC", 7.48), ("ECE-15", 8.78), ("EUDC", 6.72)):
        assert abs(fuel[cycle] / thesis - 1) < 0.15, (cycle, fuel[cycle])
    assert fuel["ECE-15"] > fuel["NEDC"] > fuel["EUDC"]


# --------------------------------------------------------------------------- specs


def test_spec_properties_follow_model_md_section_4():
    spec = {c: get_config(c) for c in CONFIGS}
    assert not spec["CONV"].is_hybrid and spec["CONV"].battery_mass_kg == 0.0
    assert not spec["CONV"].engine_stop_at_standstill
    for c in CONFIGS[1:]:
        assert spec[c].is_hybrid and spec[c].battery_mass_kg == 200.0
        assert spec[c].engine_stop_at_standstill
    (p1,) = spec["P-1"].machines
    assert p1.position == "crank" and p1.engine_side and p1.speed_ratio == 1.0
    assert spec["P-2"].machines[0].position == "gearbox_input"
    assert not spec["P-2"].machines[0].engine_side
    assert spec["P-3"].machines[0].position == "gearbox_output"
    (p4,) = spec["P-4"].machines
    assert p4.position == "rear_axle" and p4.axle == "rear" and p4.speed_ratio == 5.0
    for sp, em_position in (
        ("SP-1", "gearbox_input"),
        ("SP-2", "gearbox_output"),
        ("SP-3", "rear_axle"),
    ):
        em, gen = spec[sp].machines
        assert em.position == em_position and em.can_assist and em.can_regenerate
        assert gen.role == "generator" and gen.position == "engine_geared"
        assert gen.speed_ratio == 0.5  # R_g = 2
        assert not gen.can_assist and not gen.can_regenerate  # generators cannot assist or brake
    assert [m.position for m in spec["C-1"].machines] == ["gearbox_input", "rear_axle"]
    assert [m.position for m in spec["C-2"].machines] == ["engine_geared", "rear_axle"]
    assert [m.position for m in spec["C-3"].machines] == ["gearbox_output", "rear_axle"]
    regen = {c: spec[c].regen_axles for c in CONFIGS}
    assert regen == {
        "CONV": (),
        "P-1": ("front",),
        "P-2": ("front",),
        "P-3": ("front",),
        "P-4": ("rear",),
        "SP-1": ("front",),
        "SP-2": ("front",),
        "SP-3": ("rear",),
        "C-1": ("front", "rear"),
        "C-2": ("front", "rear"),
        "C-3": ("front", "rear"),
    }
    # physics (MODEL §4): only a machine on the engine side of the open clutch charges at idle
    idle = {c for c in CONFIGS if spec[c].charges_at_idle}
    assert idle == {"P-1", "SP-1", "SP-2", "SP-3", "C-2"}
    for c in CONFIGS:
        assert spec[c].charges_at_idle == any(m.engine_side for m in spec[c].machines)


def test_config_names_are_case_insensitive_and_specs_pass_through():
    assert get_config("c-3") is get_config("C-3")
    spec = get_config("P-4")
    assert get_config(spec) is spec


def test_unknown_config_name_lists_the_valid_ones():
    with pytest.raises(ConfigError) as exc:
        get_config("C-9")
    msg = str(exc.value)
    assert "'C-9'" in msg
    for name in CONFIGS:
        assert name in msg
    with pytest.raises(ConfigError):
        batch_powertrains(["P-2", "Q-7"])


def test_batch_powertrains_rejects_bad_ratings():
    for bad in (0.0, -5.0, math.nan, math.inf):
        with pytest.raises(ParameterError):
            batch_powertrains(["C-3"], bad)
    with pytest.raises(ParameterError):
        batch_powertrains([], 16.0)


# --------------------------------------------------------------------------- user TOML

USER_TOML = """\
# a user's powertrain: one 30 kW machine on the rear axle, whatever --em-kw says
name = "REAR-30"
description = "rear axle machine, 30 kW"

[[machine]]
name = "EM-R"
position = "rear_axle"
role = "motor_generator"
rated_power_kw = 30
"""


def test_user_toml_powertrain_loads_and_simulates(tmp_path):
    path = tmp_path / "rear30.toml"
    path.write_text(USER_TOML, encoding="utf-8")
    spec = get_config(str(path))
    assert spec == load_spec_file(path)
    assert spec.name == "REAR-30" and spec.is_hybrid and spec.battery_mass_kg == 200.0
    (m,) = spec.machines
    assert (m.position, m.role, m.rated_power_kw, m.speed_ratio) == (
        "rear_axle",
        "motor_generator",
        30.0,
        5.0,
    )
    assert spec.regen_axles == ("rear",) and not spec.charges_at_idle
    pt = batch_powertrains([str(path), "P-4"], 8.0)
    assert pt.rated_power_w[0, 0] == 30_000.0  # its own rating wins over em_kw
    assert pt.rated_power_w[0, 1] == 8_000.0
    assert pt.rated_torque_nm[0, 0] == pytest.approx(300.0)  # 30 kW / 100 rad/s
    # the same machine as P-4 built at 30 kW: identical results
    cyc = load_cycle("THESIS-URBAN")
    res = simulate_batch(Plant(batch_powertrains([str(path), "P-4"], [16.0, 30.0])), cyc, 0.75, 0.2)
    assert res.configs == ("REAR-30", "P-4")
    np.testing.assert_allclose(res.fuel_g[0], res.fuel_g[1], rtol=1e-12)
    np.testing.assert_allclose(res.soc_final[0], res.soc_final[1], rtol=1e-12)
    assert res.audit_relative_residual[0] <= 1e-9
    out = simulate(str(path), "ECE-15", ema=1.0)
    assert out["config"] == "REAR-30" and out["fuel_g"] > 0 and out["delta_soc"] < 0


BAD_TOML = {
    "unknown-key": ('name = "U"\ncolour = "red"\n', ConfigError, ["colour", "description"]),
    "unknown-machine-key": (
        'name = "U"\n[[machine]]\nposition = "rear_axle"\nrated_powr_kw = 30\n',
        ParameterError,
        ["rated_powr_kw", "rated_power_kw", "position"],
    ),
    "unknown-position": (
        'name = "U"\n[[machine]]\nposition = "trunk"\n',
        ConfigError,
        ["'trunk'", "crank", "engine_geared", "gearbox_input", "gearbox_output", "rear_axle"],
    ),
    "unknown-role": (
        'name = "U"\n[[machine]]\nposition = "rear_axle"\nrole = "booster"\n',
        ConfigError,
        ["'booster'", "motor_generator", "generator"],
    ),
    "missing-position": (
        'name = "U"\n[[machine]]\nrole = "generator"\n',
        ConfigError,
        ["position"],
    ),
    "missing-name": ('description = "no name"\n', ConfigError, ["name"]),
    "three-machines": (
        'name = "U"\n' + '[[machine]]\nposition = "rear_axle"\n' * 3,
        ConfigError,
        ["at most 2", "3"],
    ),
    "machine-not-array": (
        'name = "U"\n[machine]\nposition = "rear_axle"\n',
        ConfigError,
        ["[[machine]]"],
    ),
    "invalid-toml": ('name = "U\n', ConfigError, ["invalid TOML"]),
    "bad-rating": (
        'name = "U"\n[[machine]]\nposition = "rear_axle"\nrated_power_kw = -3\n',
        ParameterError,
        ["rated_power_kw"],
    ),
    "unknown-thesis-key": (
        'name = "U"\n[thesis]\nfoo = 1\n',
        ParameterError,
        ["[thesis]", "foo", "regen_capability", "charge_at_idle", "adaptation_points"],
    ),
    "thesis-not-a-number": (
        'name = "U"\n[thesis]\nregen_capability = "lots"\n',
        ParameterError,
        ["[thesis].regen_capability must be a number", "'lots'"],
    ),
    "thesis-not-a-table": ('name = "U"\nthesis = 3\n', ParameterError, ["[thesis]", "table"]),
    # points are never negative; charging at idle is a yes or no, at most one point
    "thesis-negative-points": (
        'name = "U"\n[thesis]\nadaptation_points = -1\n',
        ParameterError,
        ["thesis-negative-points.toml [thesis].adaptation_points must be a finite number >= 0",
         "got -1"],
    ),
    "thesis-infinite-points": (
        'name = "U"\n[thesis]\nregen_capability = inf\n',
        ParameterError,
        ["[thesis].regen_capability must be a finite number >= 0, got inf"],
    ),
    "thesis-charge-at-idle-above-1": (
        'name = "U"\n[thesis]\ncharge_at_idle = 2\n',
        ParameterError,
        ["thesis-charge-at-idle-above-1.toml [thesis].charge_at_idle must lie in [0, 1], got 2"],
    ),
    "bad-efficiency": (
        'name = "U"\n[[machine]]\nposition = "rear_axle"\nefficiency = 1.2\n',
        ParameterError,
        ["efficiency"],
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_TOML))
def test_bad_powertrain_toml_is_a_user_error(tmp_path, case):
    text, error, fragments = BAD_TOML[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(error) as exc:
        get_config(str(path))
    msg = str(exc.value)
    for fragment in fragments:
        assert fragment in msg, (fragment, msg)
    assert isinstance(exc.value, HevGymError)


def test_missing_powertrain_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match="not found"):
        get_config(str(path))


def test_machines_typo_is_rejected(tmp_path):
    path = tmp_path / "typo.toml"
    path.write_text('name = "U"\n[[machines]]\nposition = "rear_axle"\n', encoding="utf-8")
    try:
        spec = get_config(str(path))
    except HevGymError as exc:  # the key is refused, named ...
        assert "machines" in str(exc)
        return
    # ... or honoured: never a powertrain silently without machines
    assert spec.is_hybrid and spec.machines[0].position == "rear_axle"


def test_non_boolean_engine_stop_is_rejected(tmp_path):
    path = tmp_path / "stop.toml"
    path.write_text(
        'name = "U"\nengine_stop_at_standstill = "false"\n[[machine]]\nposition = "rear_axle"\n',
        encoding="utf-8",
    )
    with pytest.raises(HevGymError, match="engine_stop_at_standstill"):
        get_config(str(path))


# --------------------------------------------------------------------------- parameters


@pytest.mark.parametrize(
    ("cls", "kwargs", "fragment"),
    [
        (VehicleParams, {"curb_mass_kg": -1450.0}, "curb_mass_kg"),
        (VehicleParams, {"curb_mass_kg": 0.0}, "curb_mass_kg"),
        (VehicleParams, {"payload_kg": -1.0}, "payload_kg"),
        (VehicleParams, {"wheel_radius_m": math.nan}, "wheel_radius_m"),
        (VehicleParams, {"front_static_load_share": 1.2}, "front_static_load_share"),
        (VehicleParams, {"cg_height_m": True}, "cg_height_m"),
        (BatteryParams, {"capacity_j": 0.0}, "capacity_j"),
        (BatteryParams, {"soc_min": 0.9, "soc_max": 0.7}, "soc_min"),
        (BatteryParams, {"soc_min": 0.7, "soc_max": 0.7}, "soc_max"),
        (BatteryParams, {"soc_max": 1.1}, "soc_max"),
        (BatteryParams, {"converter_efficiency": 0.0}, "converter_efficiency"),
        (BatteryParams, {"model": "lithium"}, "ideal"),
        (BatteryParams, {"rint_soc": (0.0, 0.5, 0.4, 0.6, 0.8, 1.0)}, "increasing"),
        (GearboxParams, {"ratios": (3.78, 3.78, 1.35)}, "decreasing"),
        (GearboxParams, {"ratios": (1.0, 2.0, 3.0)}, "decreasing"),
        (GearboxParams, {"ratios": ()}, "ratios"),
        (GearboxParams, {"gearbox_efficiency": 0.0}, "gearbox_efficiency"),
        (GearboxParams, {"final_drive_efficiency": 1.01}, "final_drive_efficiency"),
        (FuelParams, {"lhv_j_per_g": 0.0}, "lhv_j_per_g"),
        (ControlParams, {"cruise_accel_threshold_mps2": -0.1}, "cruise_accel_threshold_mps2"),
        (PlantParams, {"engine_inertia_kgm2": -0.2}, "engine_inertia_kgm2"),
    ],
)
def test_parameter_validation(cls, kwargs, fragment):
    with pytest.raises(ParameterError, match=fragment):
        cls(**kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"efficiency": 0.0},
        {"efficiency": 1.0001},
        {"speed_ratio": 0.0},
        {"rated_power_kw": 0.0},
        {"base_speed_radps": 700.0},  # above max_speed_radps (600)
        {"rotor_inertia_kgm2": -0.01},
    ],
)
def test_machine_validation(kwargs):
    with pytest.raises(ParameterError):
        MachineSpec(position="rear_axle", **kwargs)


def test_powertrain_validation():
    m = MachineSpec(position="rear_axle")
    with pytest.raises(ConfigError):
        PowertrainSpec(name="", machines=(m,))
    with pytest.raises(ParameterError):
        PowertrainSpec(name="X", machines=(m,), battery_mass_kg=-1.0)
    with pytest.raises(ConfigError, match="at most 2"):
        PowertrainSpec(name="X", machines=(m, m, m))


def test_params_from_mapping_overrides_and_defaults():
    p = params_from_mapping(
        {
            "vehicle": {"curb_mass_kg": 1600.0},
            "battery": {
                "model": "rint",
                "rint_soc": [0.0, 1.0],
                "rint_ocv_v": [40.0, 44.0],
                "rint_resistance_ohm": [0.01, 0.01],
            },
            "engine_inertia_kgm2": 0.3,
        }
    )
    assert p.vehicle.curb_mass_kg == 1600.0 and p.vehicle.payload_kg == 200.0
    assert p.battery.model == "rint" and p.battery.rint_soc == (0.0, 1.0)
    assert p.engine_inertia_kgm2 == 0.3
    assert p.gearbox == GearboxParams() and p.control == ControlParams()
    assert params_from_mapping({}) == PlantParams()


@pytest.mark.parametrize(
    ("data", "fragments"),
    [
        ({"vehicel": {"curb_mass_kg": 1.0}}, ["vehicel", "vehicle", "gearbox", "battery"]),
        ({"vehicle": {"cg_heigth_m": 0.7}}, ["cg_heigth_m", "cg_height_m", "curb_mass_kg"]),
        ({"battery": {"capacity_wh": 1300}}, ["capacity_wh", "capacity_j"]),
        ({"vehicle": 3}, ["vehicle"]),
        ({"battery": {"soc_min": 0.9, "soc_max": 0.7}}, ["soc_min"]),
        ({"gearbox": {"ratios": 3.5}}, ["gearbox"]),
    ],
)
def test_params_from_mapping_rejects_unknown_and_bad(data, fragments):
    with pytest.raises(ParameterError) as exc:
        params_from_mapping(data)
    for fragment in fragments:
        assert fragment in str(exc.value)


def test_load_params_file(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text("[vehicle]\ncg_height_m = 0.7\n[control]\ncharge_at_idle = false\n")
    p = load_params(good)
    assert p.vehicle.cg_height_m == 0.7 and p.control.charge_at_idle is False
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle]\ncg_heigth_m = 0.7\n")
    with pytest.raises(ParameterError, match="cg_heigth_m"):
        load_params(bad)
    section = tmp_path / "section.toml"
    section.write_text("[engine]\nidle_rpm = 800\n")
    with pytest.raises(ParameterError, match="engine"):
        load_params(section)
    broken = tmp_path / "broken.toml"
    broken.write_text("[vehicle\n")
    with pytest.raises(ParameterError, match="invalid TOML"):
        load_params(broken)
    with pytest.raises(ParameterError, match="not found"):
        load_params(tmp_path / "missing.toml")


def test_params_reject_non_boolean_switches():
    with pytest.raises(ParameterError, match="engine_idles_when_braking"):
        params_from_mapping({"control": {"engine_idles_when_braking": "false"}})


def test_params_reject_string_ratios():
    with pytest.raises(ParameterError, match="ratios"):
        params_from_mapping({"gearbox": {"ratios": "abc"}})


@pytest.mark.parametrize("loader", [load_params, load_spec_file])
def test_directory_instead_of_a_file_is_a_user_error(tmp_path, loader):
    d = tmp_path / "dir.toml"
    d.mkdir()
    with pytest.raises(HevGymError):
        loader(d)


# --------------------------------------------------------------------------- machine rating


def test_machine_rating_is_a_free_parameter():
    """C-3 on THESIS-URBAN, EMA 1, GEN 0: bigger machines cover more of the accelerating
    demand. At 16 kW the two machines already cover all of it on this 50 km/h cycle, so raw
    fuel saturates (equal at 16 and 32 kW); the extra regeneration still shows in SOC and in
    the SOC-corrected fuel, which keeps falling."""
    kw = [8.0, 16.0, 32.0]
    plant = Plant(batch_powertrains(["C-3"] * 3, kw))
    res = simulate_batch(plant, load_cycle("THESIS-URBAN"), ema=1.0, gen=0.0)
    np.testing.assert_array_equal(res.em_kw, kw)
    np.testing.assert_array_equal(plant.powertrains.rated_power_w[:, 2], [32e3, 32e3])
    fuel = res.fuel_g
    assert fuel[0] > 1.2 * fuel[1]  # 28.9 g vs 22.1 g
    assert fuel[1] >= fuel[2] * (1 - 1e-12)
    corrected = res.soc_corrected_fuel_l_per_100km
    assert corrected[0] > corrected[1] > corrected[2]
    assert res.soc_final[2] > res.soc_final[1] > 0.6
    a_seconds = res.mode_seconds[:, "OIMEARG".index("A")]  # engine + motor
    assert a_seconds[0] > 0 and a_seconds[1] == 0 and a_seconds[2] == 0
    assert np.all(res.trace_missed_s == 0)


def test_simulate_batch_validates_its_arguments():
    plant = Plant(batch_powertrains(["C-3", "P-2"], 16.0))
    cyc = Cycle.from_speed_mps("short", [0.0, 1.0, 2.0, 1.0, 0.0])
    with pytest.raises(ParameterError):
        simulate_batch(plant, [cyc, cyc, cyc])
    with pytest.raises(ParameterError, match="ema"):
        simulate_batch(plant, cyc, ema=1.5)
    with pytest.raises(ParameterError, match="soc_init"):
        simulate_batch(plant, cyc, soc_init=0.3)
    with pytest.raises(ParameterError, match="gen"):
        simulate_batch(plant, cyc, gen=[0.1, 0.2, 0.3])


def test_config_names_reads_a_commands_configs():
    """``--configs`` of the benchmark and the sweeps: one rule (config_names) -- names in any
    case, once each in their order, specs as given; an empty item, or none at all, is
    refused."""
    from hev_gym.plant.powertrain import config_names

    assert config_names(" c-3,C-3, p-4") == ["C-3", "P-4"]
    with pytest.raises(ParameterError, match=r"item 2 of the comma-separated list .* is empty"):
        config_names(" c-3, ,C-3,p-4,")
    assert config_names([get_config("P-4"), "c-3"]) == ["P-4", "C-3"]
    with pytest.raises(ParameterError, match=r"no configuration given \(e.g. --configs C-3\)"):
        config_names(" , ", example="C-3")
    with pytest.raises(ParameterError, match=r"\(e.g. --configs C-3,P-4\)"):
        config_names([])


@pytest.mark.parametrize(("thesis", "message"), [
    ({"charge_at_idle": 2}, r"powertrain 'X' \[thesis\]\.charge_at_idle must lie in \[0, 1\]"),
    ({"regen_capability": -1}, r"powertrain 'X' \[thesis\]\.regen_capability must be"),
    ({"foo": 1}, r"powertrain 'X' \[thesis\]: unknown parameter\(s\) foo; valid: "),
    ([1], r"powertrain 'X': thesis must be a mapping of regen_capability"),
])
def test_a_spec_built_in_python_has_its_thesis_columns_checked(thesis, message):
    """The ``[thesis]`` checks hold for a PowertrainSpec built directly, not only read."""
    from hev_gym.plant.powertrain import PowertrainSpec

    with pytest.raises(HevGymError, match=message):
        PowertrainSpec("X", thesis=thesis)
