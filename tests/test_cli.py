"""The ``hev-gym`` command line, in-process (fast) plus one run of the installed console script."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sysconfig

import pytest

from hev_gym.cli import main
from hev_gym.cycles import list_cycles, load_cycle
from hev_gym.plant import list_configs

SIM_KEYS = {
    "config",
    "cycle",
    "duration_s",
    "distance_km",
    "fuel_g",
    "fuel_l_per_100km",
    "soc_init",
    "soc_final",
    "delta_soc",
    "soc_corrected_fuel_l_per_100km",
    "trace_missed_s",
    "energy_j",
}
AUDIT_KEYS = {
    "fuel_chemical_j",
    "engine_output_j",
    "engine_loss_j",
    "machine_mech_j",
    "machine_elec_j",
    "machine_loss_j",
    "converter_loss_j",
    "battery_terminal_j",
    "battery_chemical_j",
    "battery_loss_j",
    "regenerated_j",
    "friction_brake_j",
    "clutch_slip_loss_j",
    "driveline_loss_j",
    "road_inertia_j",
    "road_aero_j",
    "road_rolling_j",
    "road_grade_j",
    "unmet_demand_j",
    "road_load_j",
    "losses_j",
    "residual_j",
}


def run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def run_json(capsys, *argv):
    rc, out, err = run(capsys, *argv)
    assert rc == 0, err
    assert err == ""
    return json.loads(out)


def assert_user_error(capsys, argv, *fragments):
    rc, out, err = run(capsys, *argv)
    assert rc == 2
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hev-gym: error: ")
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def check_simulation(rec, config, cycle):
    assert SIM_KEYS <= set(rec)
    assert rec["config"] == config and rec["cycle"] == cycle
    e = rec["energy_j"]
    assert AUDIT_KEYS <= set(e)
    scale = sum(abs(v) for k, v in e.items() if k not in ("road_load_j", "losses_j", "residual_j"))
    assert abs(e["residual_j"]) <= 1e-9 * scale
    sources = e["fuel_chemical_j"] + e["battery_chemical_j"]
    sinks = e["road_load_j"] - e["unmet_demand_j"] + e["friction_brake_j"] + e["losses_j"]
    assert sources - sinks == pytest.approx(e["residual_j"], abs=1e-6 * scale)
    assert rec["delta_soc"] == pytest.approx(rec["soc_final"] - rec["soc_init"], abs=1e-15)
    litres = rec["fuel_g"] / 835.0
    assert rec["fuel_l_per_100km"] == pytest.approx(litres / (rec["distance_km"] / 100), rel=1e-12)
    return e


# --------------------------------------------------------------------------- listings


def test_cycles_json(capsys):
    rows = run_json(capsys, "cycles", "--json")
    assert [r["name"] for r in rows] == list_cycles()
    assert len(rows) == 11
    for r in rows:
        assert {"name", "duration_s", "distance_km", "max_speed_kmh", "source"} <= set(r)
        cyc = load_cycle(r["name"])
        assert r["duration_s"] == cyc.duration_s
        assert r["distance_km"] == pytest.approx(cyc.distance_km, rel=1e-12)
        assert r["max_speed_kmh"] == pytest.approx(cyc.max_speed_kmh, rel=1e-12)
        assert isinstance(r["source"], str) and r["source"]
    by_name = {r["name"]: r for r in rows}
    assert by_name["NEDC"]["duration_s"] == 1180.0
    assert by_name["NEDC"]["distance_km"] == pytest.approx(11.013, abs=0.001)
    assert by_name["WLTC-3B"]["duration_s"] == 1800.0
    assert by_name["WLTC-3B"]["max_speed_kmh"] == pytest.approx(131.3, abs=0.05)


def test_cycles_table(capsys):
    rc, out, err = run(capsys, "cycles")
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert lines[0].split()[:2] == ["name", "duration_s"]
    assert len(lines) == 12 and lines[3].startswith("NEDC")


def test_configs_json(capsys):
    rows = run_json(capsys, "configs", "--json")
    assert [r["name"] for r in rows] == list_configs()
    assert len(rows) == 11
    by_name = {r["name"]: r for r in rows}
    assert by_name["CONV"]["machines"] == []
    assert by_name["P-4"]["machines"] == [
        {"name": "EM", "position": "rear_axle", "role": "motor_generator"}
    ]
    assert by_name["C-3"]["regen_axles"] == ["front", "rear"]
    assert {n for n, r in by_name.items() if r["charges_at_idle"]} == {
        "P-1",
        "SP-1",
        "SP-2",
        "SP-3",
        "C-2",
    }


def test_configs_table(capsys):
    rc, out, _ = run(capsys, "configs")
    assert rc == 0
    assert len(out.splitlines()) == 11 and "EM@rear_axle" in out


# --------------------------------------------------------------------------- simulate


def test_simulate_json(capsys):
    rec = run_json(
        capsys,
        "simulate",
        "--config",
        "C-3",
        "--cycle",
        "NEDC",
        "--em-kw",
        "16",
        "--ema",
        "1.0",
        "--gen",
        "0.0",
        "--json",
    )
    e = check_simulation(rec, "C-3", "NEDC")
    assert rec["duration_s"] == 1180.0
    assert rec["distance_km"] == pytest.approx(11.0132, abs=1e-3)
    assert (rec["em_kw"], rec["ema"], rec["gen"]) == (16.0, 1.0, 0.0)
    assert rec["soc_init"] == 0.8 and rec["soc_final"] < 0.8  # EMA 1 drains the battery
    assert 0.6 - 1e-12 <= rec["soc_final"]
    assert 2.0 < rec["fuel_l_per_100km"] < 10.0
    # drawing from the battery is charged as fuel: the corrected figure is higher
    assert rec["soc_corrected_fuel_l_per_100km"] > rec["fuel_l_per_100km"]
    assert e["regenerated_j"] > 0 and e["battery_loss_j"] == 0.0
    assert e["road_grade_j"] == 0.0


def test_simulate_text(capsys):
    rc, out, err = run(capsys, "simulate", "--config", "P-2", "--cycle", "ECE-15")
    assert rc == 0 and err == ""
    assert out.startswith("P-2 on ECE-15 (16 kW, EMA 0, GEN 0): ") and "L/100 km" in out


def test_simulate_cycle_file_and_soc_init(capsys, tmp_path):
    path = tmp_path / "trace.csv"
    rows = [(0, 0.0), (5, 0.0), (15, 36.0), (45, 36.0), (55, 0.0), (60, 0.0)]  # km/h
    with path.open("w", newline="") as f:
        f.write("# name: my-trace\n")
        w = csv.writer(f)
        w.writerow(["time_s", "speed_kmh"])
        w.writerows(rows)
    rec = run_json(
        capsys,
        "simulate",
        "--config",
        "P-4",
        "--cycle-file",
        str(path),
        "--soc-init",
        "0.9",
        "--ema",
        "0.5",
        "--gen",
        "0.3",
        "--json",
    )
    check_simulation(rec, "P-4", "my-trace")
    assert rec["duration_s"] == 60.0
    # 36 km/h = 10 m/s: 10 s ramp up (50 m) + 30 s cruise (300 m) + 10 s ramp down (50 m)
    assert rec["distance_km"] == pytest.approx(
        (10 * 10 / 2 + 30 * 10 + 10 * 10 / 2) / 1e3, rel=1e-12
    )
    assert rec["soc_init"] == 0.9


def test_simulate_cycle_file_with_grade(capsys, tmp_path):
    path = tmp_path / "hill.csv"
    path.write_text("time_s,speed_mps,grade_percent\n0,15,3\n10,15,3\n")
    rec = run_json(capsys, "simulate", "--config", "CONV", "--cycle-file", str(path), "--json")
    e = check_simulation(rec, "CONV", "hill")
    mass = 1790.0
    assert e["road_grade_j"] == pytest.approx(
        mass * 9.80665 * 0.03 / (1 + 0.03**2) ** 0.5 * 150, rel=1e-9
    )


def test_simulate_rint_battery(capsys):
    ideal = run_json(capsys, "simulate", "--cycle", "ECE-15", "--ema", "1", "--json")
    rint = run_json(
        capsys, "simulate", "--cycle", "ECE-15", "--ema", "1", "--battery", "rint", "--json"
    )
    check_simulation(rint, "C-3", "ECE-15")
    assert ideal["energy_j"]["battery_loss_j"] == 0.0
    assert rint["energy_j"]["battery_loss_j"] > 0.0
    assert rint["soc_final"] != ideal["soc_final"]


def test_simulate_params_override_file(capsys, tmp_path):
    params = tmp_path / "heavy.toml"
    params.write_text("[vehicle]\ncurb_mass_kg = 1750.0\n\n[battery]\nsoc_min = 0.5\n")
    base = run_json(capsys, "simulate", "--config", "CONV", "--cycle", "ECE-15", "--json")
    heavy = run_json(
        capsys,
        "simulate",
        "--config",
        "CONV",
        "--cycle",
        "ECE-15",
        "--params",
        str(params),
        "--json",
    )
    assert heavy["fuel_g"] > base["fuel_g"] * 1.03  # 300 kg more on 1790 kg
    assert heavy["energy_j"]["road_rolling_j"] == pytest.approx(
        base["energy_j"]["road_rolling_j"] * 2090 / 1790, rel=1e-9
    )
    # the wider SOC window of the override file admits --soc-init 0.55
    low = run_json(
        capsys,
        "simulate",
        "--soc-init",
        "0.55",
        "--cycle",
        "ECE-15",
        "--params",
        str(params),
        "--json",
    )
    assert low["soc_init"] == 0.55


def test_simulate_user_powertrain_file(capsys, tmp_path):
    spec = tmp_path / "rear30.toml"
    spec.write_text('name = "REAR-30"\n[[machine]]\nposition = "rear_axle"\nrated_power_kw = 30\n')
    rec = run_json(
        capsys, "simulate", "--config", str(spec), "--cycle", "ECE-15", "--ema", "1", "--json"
    )
    check_simulation(rec, "REAR-30", "ECE-15")
    p4 = run_json(
        capsys,
        "simulate",
        "--config",
        "P-4",
        "--em-kw",
        "30",
        "--cycle",
        "ECE-15",
        "--ema",
        "1",
        "--json",
    )
    assert rec["fuel_g"] == pytest.approx(p4["fuel_g"], rel=1e-12)


# --------------------------------------------------------------------------- user errors


def test_unknown_config(capsys):
    line = assert_user_error(capsys, ["simulate", "--config", "C-9"], "'C-9'")
    for name in list_configs():
        assert name in line


def test_unknown_cycle(capsys):
    line = assert_user_error(capsys, ["simulate", "--cycle", "NEDX"], "'NEDX'")
    for name in list_cycles():
        assert name in line


def test_bad_cycle_file_names_the_line(capsys, tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("# a comment\ntime_s,speed_kmh\n0,0\n1,10\n2,fast\n3,0\n")
    assert_user_error(
        capsys, ["simulate", "--cycle-file", str(path)], "line 5", "speed_kmh", "fast"
    )


def test_missing_cycle_file(capsys, tmp_path):
    assert_user_error(capsys, ["simulate", "--cycle-file", str(tmp_path / "nope.csv")], "not found")


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--ema", "1.5"], "ema"),
        (["--ema", "-0.1"], "ema"),
        (["--gen", "2"], "gen"),
        (["--soc-init", "0.3"], "soc_init"),
        (["--soc-init", "1.2"], "soc_init"),
        (["--em-kw", "0"], "--em-kw must be a number"),
        (["--em-kw", "nan"], "--em-kw must be a number"),
        (["--engine-map", "map.csv"], "--engine-max-torque"),
    ],
)
def test_bad_numbers(capsys, argv, fragment):
    assert_user_error(capsys, ["simulate", "--cycle", "ECE-15", *argv], fragment)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("[vehicle]\ncg_heigth_m = 0.7\n", "cg_heigth_m"),
        ("[vehicel]\ncg_height_m = 0.7\n", "vehicel"),
        ("[battery]\nsoc_min = 0.9\nsoc_max = 0.7\n", "soc_min"),
        ("[vehicle\n", "invalid TOML"),
        ("[battery]\nmodel = 'lead'\n", "lead"),
    ],
)
def test_bad_params_file(capsys, tmp_path, text, fragment):
    path = tmp_path / "p.toml"
    path.write_text(text)
    assert_user_error(capsys, ["simulate", "--cycle", "ECE-15", "--params", str(path)], fragment)


def test_missing_params_file(capsys, tmp_path):
    assert_user_error(capsys, ["simulate", "--params", str(tmp_path / "none.toml")], "not found")


def test_bad_powertrain_file(capsys, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('name = "U"\n[[machine]]\nposition = "roof"\n')
    assert_user_error(capsys, ["simulate", "--config", str(path)], "'roof'", "rear_axle")


def test_params_file_with_string_ratios(capsys, tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('[gearbox]\nratios = "abc"\n')
    assert_user_error(capsys, ["simulate", "--cycle", "ECE-15", "--params", str(path)], "ratios")


def test_standstill_only_cycle(capsys, tmp_path):
    path = tmp_path / "idle.csv"
    path.write_text("time_s,speed_kmh\n0,0\n1,0\n2,0\n3,0\n")
    rc, out, err = run(capsys, "simulate", "--config", "CONV", "--cycle-file", str(path), "--json")
    assert rc in (0, 2), err
    if rc == 0:
        json.loads(out)
    else:
        assert err.startswith("hev-gym: error: ") and "Traceback" not in err


# --------------------------------------------------------------------------- reproduce


def test_reproduce_appendix_a(appendix_a_reproduction):
    out_dir, out = appendix_a_reproduction  # `hev-gym reproduce appendix-a --out DIR`
    assert "490 runs" in out
    for name in ("appendix_a.csv", "appendix_a.md", "summary.md", "summary.json"):
        assert (out_dir / name).is_file(), name
        assert (out_dir / name).stat().st_size > 0
    with (out_dir / "appendix_a.csv").open(newline="") as f:
        rows = list(csv.reader(f))
    assert len(rows) == 491  # header + 490 runs
    header = rows[0]
    for col in ("config", "cycle", "em_kw", "ema", "gen", "fuel_l_per_100km", "audit_residual_j"):
        assert col in header
    i = header.index("audit_residual_j")
    assert all(abs(float(r[i])) < 1e-3 for r in rows[1:])
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["runs"] == 490
    checks = summary["checks"]
    assert isinstance(checks, list) and len(checks) >= 5
    for c in checks:
        assert isinstance(c["check"], str) and isinstance(c["holds"], bool)
    # the fidelity measures, default and thesis semantics of EMA side by side
    fid = summary["fidelity"]
    assert list(fid) == ["default (wheel)", "thesis semantics (rated-both)",
                         "thesis semantics of EMA and GEN (rated-both; GEN from the "
                         "generator, no idle charging)"]
    wheel, thesis, thesis_gen = fid.values()
    for f in (wheel, thesis, thesis_gen):
        assert set(f["cell_error"]) == {"urban", "highway"}
        assert len(f["first_step"]) == 30 and len(f["first_step_growth"]) == 10
        assert -1.0 <= f["ranking_spearman"]["urban"] <= 1.0
    # the wheel reading's first EMA step saves the same whatever the rating (the reproduction's
    # finding); the thesis semantics' grows with it
    step = {(r["config"], r["em_kw"]): r["ours_l_per_100km"] for r in wheel["first_step"]}
    assert step[("P-2", 16.0)] == pytest.approx(step[("P-2", 8.0)], abs=0.05)
    step = {(r["config"], r["em_kw"]): r["ours_l_per_100km"] for r in thesis["first_step"]}
    assert step[("P-2", 16.0)] > step[("P-2", 12.0)] > step[("P-2", 8.0)] + 0.5
    # GEN from the SP generators alone and no idle charging: the urban cells come closer
    urban = [f["cell_error"]["urban"] for f in (thesis, thesis_gen)]
    assert urban[1]["p90"] < urban[0]["p90"] and urban[1]["median"] < urban[0]["median"]
    assert thesis_gen["first_step"] == thesis["first_step"]  # (GEN 0: unchanged)
    assert "default and the thesis semantics" in (out_dir / "summary.md").read_text()


# --------------------------------------------------------------------------- console script


# the script installed with the interpreter running the tests (not whichever is first on PATH:
# a venv run without activating it would find another installation's)
_SCRIPT = shutil.which("hev-gym", path=sysconfig.get_path("scripts"))


@pytest.mark.skipif(_SCRIPT is None, reason="hev-gym console script not installed")
def test_installed_console_script():
    proc = subprocess.run(
        [_SCRIPT, "cycles", "--json"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)
    assert [r["name"] for r in rows] == list_cycles()
    bad = subprocess.run(
        [_SCRIPT, "simulate", "--config", "NOPE"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.startswith("hev-gym: error: ") and "Traceback" not in bad.stderr
