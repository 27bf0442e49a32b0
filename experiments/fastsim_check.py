"""Independent cross-check of the conventional van against NREL FASTSim 2.1.5.

    python -m hev_gym.experiments.fastsim_check --out DIR [--cycles UDDS HWFET]

Needs the ``validation`` extra (``pip install -e ".[validation]"``: ``fastsim==2.1.5``).
Writes ``DIR/fastsim_check.csv`` and ``DIR/fastsim_check.md`` (each atomically) and prints the
Markdown. Method and measured figures: ``docs/validation.md``.

Three runs per cycle, on the same 1 Hz trace (our cycle arrays are handed to FASTSim, so the
two codes see identical speeds):

* ``hev-gym`` -- CONV with the default parameters;
* ``hev-gym matched`` -- CONV with the two road-load terms FASTSim cannot express switched off:
  the speed-dependent rolling coefficient b (FASTSim has one constant ``wheel_rr_coef``) and the
  engine's rotating inertia reflected through the gear ratio (FASTSim's inertia term is the
  vehicle mass plus ``wheel_inertia_kg_m2 * num_wheels``, no gear-dependent part);
* ``FASTSim`` -- a FASTSim conventional vehicle given the van's mass (``veh_override_kg`` = curb
  + payload + occupants, 1790 kg), C_d, A_f, a, wheel radius, wheel inertia (3.2 kg·m² as 4 ×
  0.8), our gravity, a 55 kW diesel (``fc_eff_type = "Diesel"``, FASTSim's stock
  efficiency-vs-power curve), a constant driveline efficiency equal to ours (0.97 × 0.97), no
  auxiliary load (our plant has none), no power ramp-up limit.

The energy agreement (positive wheel energy, aero, rolling, total road load) is claimed between
``hev-gym matched`` and ``FASTSim``; the default run shows what b and the engine inertia add.
The fuel difference is split into engine output energy, mean engine efficiency and idle fuel,
and the two engines' efficiency against power is tabulated.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hev_gym.atomic import atomic_write, output_dir
from hev_gym.cycles import Cycle, load_cycle
from hev_gym.plant.core import PlantParams
from hev_gym.plant.engine import default_engine
from hev_gym.plant.simulation import simulate

CYCLES = ("UDDS", "HWFET")
#: the claimed agreement between ``hev-gym matched`` and FASTSim on the energies
ENERGY_TOLERANCE = 0.01
FASTSIM_VERSION = "2.1.5"
#: FASTSim's efficiency curve break points (fraction of rated power), its ``fc_pwr_out_perc``
CURVE_FRACTIONS = (0.005, 0.015, 0.04, 0.06, 0.10, 0.14, 0.20, 0.40, 0.60, 0.80, 1.00)

#: the energies compared [kJ], in table order
ENERGY_FIELDS = ("wheel_positive_kj", "aero_kj", "rolling_kj", "inertia_kj", "road_load_kj")
FIELDS = (
    "cycle", "model", "distance_km", "trace_missed_s", *ENERGY_FIELDS,
    "friction_brake_kj", "engine_output_kj", "fuel_kj", "mean_engine_efficiency",
    "idle_fuel_g", "fuel_g", "fuel_l_per_100km",
)


@dataclass(frozen=True)
class Run:
    cycle: str
    model: str
    distance_km: float
    trace_missed_s: float
    wheel_positive_kj: float  #: sum of positive wheel power x dt (tractive energy)
    aero_kj: float
    rolling_kj: float
    inertia_kj: float  #: signed: change of kinetic energy incl. the rotating parts modelled
    road_load_kj: float  #: aero + rolling + grade + inertia (signed; the net wheel work)
    friction_brake_kj: float
    engine_output_kj: float  #: crankshaft work, positive part
    fuel_kj: float  #: fuel chemical energy (our LHV)
    mean_engine_efficiency: float  #: engine output / fuel energy
    idle_fuel_g: float  #: fuel burnt at standstill
    fuel_g: float
    fuel_l_per_100km: float

    def row(self) -> dict[str, object]:
        return {f: getattr(self, f) for f in FIELDS}


# ------------------------------------------------------------------------- hev-gym side
def matched_params(params: PlantParams | None = None) -> PlantParams:
    """Our parameters with the two road-load terms FASTSim cannot express set to zero."""
    p = params or PlantParams()
    return replace(
        p, vehicle=replace(p.vehicle, rolling_speed_coeff_s_per_m=0.0), engine_inertia_kgm2=0.0
    )


def hev_gym_run(cycle: Cycle, params: PlantParams, model: str) -> Run:
    r = simulate("CONV", cycle, params=params, record=True)
    h, e = r["history"], r["energy_j"]
    dt = float(cycle.time_s[1] - cycle.time_s[0])
    wheel_w = np.asarray(h["wheel_power_w"])
    fuel_step = np.asarray(h["fuel_g"])
    standstill = np.asarray(h["speed_mps"]) <= 0.0
    fuel_j = e["fuel_chemical_j"]
    return Run(
        cycle=cycle.name,
        model=model,
        distance_km=r["distance_km"],
        trace_missed_s=r["trace_missed_s"],
        wheel_positive_kj=float(np.sum(np.maximum(wheel_w, 0.0)) * dt / 1e3),
        aero_kj=e["road_aero_j"] / 1e3,
        rolling_kj=e["road_rolling_j"] / 1e3,
        inertia_kj=e["road_inertia_j"] / 1e3,
        road_load_kj=e["road_load_j"] / 1e3,
        friction_brake_kj=e["friction_brake_j"] / 1e3,
        engine_output_kj=e["engine_output_j"] / 1e3,
        fuel_kj=fuel_j / 1e3,
        mean_engine_efficiency=e["engine_output_j"] / fuel_j,
        idle_fuel_g=float(np.sum(fuel_step[standstill])),
        fuel_g=r["fuel_g"],
        fuel_l_per_100km=r["fuel_l_per_100km"],
    )


# ------------------------------------------------------------------------- FASTSim side
def _fastsim():
    """Import fastsim (the ``validation`` extra) quietly: its import prints a pymoo hint."""
    saved = sys.stdout, sys.stderr
    sys.stdout = sys.stderr = io.StringIO()
    try:
        import fastsim
    finally:
        sys.stdout, sys.stderr = saved
    if fastsim.__version__ != FASTSIM_VERSION:
        raise RuntimeError(f"fastsim {FASTSIM_VERSION} expected, found {fastsim.__version__}")
    return fastsim


def willans_peak_efficiency() -> float:
    """Our engine's best brake efficiency over its whole map (a 400 x 400 grid)."""
    eng = default_engine()
    lhv = PlantParams().fuel.lhv_j_per_g
    w = np.linspace(eng.idle_speed_radps, eng.max_speed_radps, 400)[:, None]
    t = np.linspace(0.0, 1.0, 401)[None, 1:] * np.asarray(eng.max_torque_nm(w))
    return float(np.max(w * t / (np.asarray(eng.fuel_rate_gps(w, t)) * lhv)))


def fastsim_vehicle(params: PlantParams | None = None, peak_efficiency: float | None = None):
    """A FASTSim conventional vehicle with the van's parameters (see the module docstring);
    ``peak_efficiency`` scales FASTSim's stock diesel curve to that peak (its shape kept)."""
    fsim = _fastsim()
    p = params or PlantParams()
    v, gb = p.vehicle, p.gearbox
    eng = default_engine()
    veh = fsim.vehicle.Vehicle.from_vehdb(1)  # 2016 Toyota Corolla, a conventional template
    veh.scenario_name = "hev-gym CONV (Ford Tourneo Connect 1.8 L diesel van)"
    veh.veh_override_kg = v.base_mass_kg
    veh.drag_coef = v.drag_coefficient
    veh.frontal_area_m2 = v.frontal_area_m2
    veh.wheel_rr_coef = v.rolling_coeff
    veh.wheel_radius_m = v.wheel_radius_m
    veh.num_wheels = 4
    veh.wheel_inertia_kg_m2 = v.wheel_inertia_kgm2 / 4
    veh.fc_max_kw = eng.rated_power_w / 1e3
    veh.fc_eff_type = "Diesel"
    curve = np.array(fsim.params.fc_eff_map_diesel, dtype=float)
    if peak_efficiency is not None:
        curve = curve * (peak_efficiency / curve.max())
    veh.fc_eff_map = curve
    veh.fc_sec_to_peak_pwr = 1e-6  # our quasi-static engine has no power ramp-up
    veh.trans_eff = gb.gearbox_efficiency * gb.final_drive_efficiency
    veh.aux_kw = 0.0
    veh.stop_start = False
    veh.set_derived()
    return veh


def fastsim_run(
    cycle: Cycle,
    params: PlantParams | None = None,
    peak_efficiency: float | None = None,
    model: str = "FASTSim",
) -> Run:
    fsim = _fastsim()
    p = params or PlantParams()
    cyc = fsim.cycle.Cycle.from_dict({
        "time_s": np.asarray(cycle.time_s, float),
        "mps": np.asarray(cycle.speed_mps, float),
        "grade": np.tan(np.asarray(cycle.grade_rad, float)),
        "name": cycle.name,
    })
    sd = fsim.simdrive.SimDrive(cyc, fastsim_vehicle(p, peak_efficiency))
    sd.props.air_density_kg_per_m3 = p.vehicle.air_density_kg_per_m3
    sd.props.a_grav_mps2 = p.vehicle.gravity_mps2
    sd.sim_drive()
    dt = np.asarray(cyc.dt_s, float)
    whl_kw = np.asarray(sd.cyc_whl_kw_req, float)
    fuel_kj = float(np.sum(np.asarray(sd.fs_kwh_out_ach, float))) * 3.6e3
    fuel_g_step = np.asarray(sd.fs_kwh_out_ach, float) * 3.6e6 / p.fuel.lhv_j_per_g
    standstill = np.asarray(sd.mps_ach, float) <= 0.0
    dist_m = float(np.sum(np.asarray(sd.dist_m, float)))
    missed = np.abs(np.asarray(sd.mps_ach, float) - np.asarray(cycle.speed_mps, float)) > 0.01
    inertia_kj = float(np.sum((np.asarray(sd.accel_kw) + np.asarray(sd.cyc_tire_inertia_kw)) * dt))
    aero_kj = float(np.sum(np.asarray(sd.drag_kw) * dt))
    rolling_kj = float(np.sum(np.asarray(sd.rr_kw) * dt))
    grade_kj = float(np.sum(np.asarray(sd.ascent_kw) * dt))
    engine_kj = float(np.sum(np.asarray(sd.fc_kw_out_ach, float) * dt))
    fuel_g = float(np.sum(fuel_g_step))
    return Run(
        cycle=cycle.name,
        model=model,
        distance_km=dist_m / 1e3,
        trace_missed_s=float(np.sum(dt[missed])),
        wheel_positive_kj=float(np.sum(np.maximum(whl_kw, 0.0) * dt)),
        aero_kj=aero_kj,
        rolling_kj=rolling_kj,
        inertia_kj=inertia_kj,
        road_load_kj=aero_kj + rolling_kj + grade_kj + inertia_kj,
        friction_brake_kj=float(np.sum(np.asarray(sd.cyc_fric_brake_kw) * dt)),
        engine_output_kj=engine_kj,
        fuel_kj=fuel_kj,
        mean_engine_efficiency=engine_kj / fuel_kj,
        idle_fuel_g=float(np.sum(fuel_g_step[standstill])),
        fuel_g=fuel_g,
        fuel_l_per_100km=float(p.fuel.l_per_100km(fuel_g, dist_m)),
    )


# ------------------------------------------------------------------------- the comparison
def compare(cycles=CYCLES) -> list[Run]:
    """For each cycle: hev-gym (defaults), hev-gym matched, FASTSim, and FASTSim with its curve
    scaled to our engine's peak efficiency."""
    runs: list[Run] = []
    peak = willans_peak_efficiency()
    for name in cycles:
        cyc = load_cycle(name)
        runs.append(hev_gym_run(cyc, PlantParams(), "hev-gym"))
        runs.append(hev_gym_run(cyc, matched_params(), "hev-gym matched"))
        runs.append(fastsim_run(cyc))
        runs.append(fastsim_run(cyc, peak_efficiency=peak, model=f"FASTSim, peak η {peak:.3f}"))
    return runs


def relative_differences(runs: list[Run]) -> dict[tuple[str, str], dict[str, float]]:
    """(cycle, model) -> {field: (model - FASTSim) / FASTSim} for the energies and fuel."""
    fs = {r.cycle: r for r in runs if r.model == "FASTSim"}
    out = {}
    for r in runs:
        if r.model == "FASTSim":
            continue
        ref = fs[r.cycle]
        out[(r.cycle, r.model)] = {
            f: getattr(r, f) / getattr(ref, f) - 1.0
            for f in (*ENERGY_FIELDS[:3], "road_load_kj", "engine_output_kj",
                      "mean_engine_efficiency", "fuel_g")
        }
    return out


def efficiency_curves() -> list[tuple[float, float, float, float]]:
    """Per FASTSim break point (fraction of 55 kW): (fraction, power kW, FASTSim efficiency,
    our Willans engine's best efficiency at that power over its speed range)."""
    fsim = _fastsim()
    eng = default_engine()
    rated = eng.rated_power_w
    speeds = np.linspace(eng.idle_speed_radps, eng.max_speed_radps, 2000)
    curve = np.interp(CURVE_FRACTIONS, fsim.params.fc_pwr_out_perc, fsim.params.fc_eff_map_diesel)
    lhv = PlantParams().fuel.lhv_j_per_g
    rows = []
    for frac, fs_eff in zip(CURVE_FRACTIONS, curve, strict=True):
        power = frac * rated
        torque = power / speeds
        t_max = np.asarray(eng.max_torque_nm(speeds))
        ok = torque <= t_max * 1.001  # within 0.1 %: the rated point itself lies on the grid edge
        torque = np.minimum(torque, t_max)
        fuel_gps = np.asarray(eng.fuel_rate_gps(speeds[ok], torque[ok]))
        eff = speeds[ok] * torque[ok] / (fuel_gps * lhv)
        rows.append((frac, power / 1e3, float(fs_eff), float(np.max(eff))))
    return rows


# ------------------------------------------------------------------------- files
def csv_text(runs: list[Run]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS, lineterminator="\n")
    w.writeheader()
    for r in runs:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.row().items()})
    return buf.getvalue()


def _pct(x: float) -> str:
    return f"{100.0 * x:+.3f} %"


def markdown(runs: list[Run]) -> str:
    diffs = relative_differences(runs)
    lines = [
        f"Conventional van (CONV) against NREL FASTSim {FASTSIM_VERSION}, same 1 Hz trace. "
        "Energies in kJ at the wheels; `inertia` is signed (≈ 0 over a cycle that starts and "
        "ends at rest); road load = aero + rolling + grade + inertia. Differences are against "
        "FASTSim.",
        "",
        "| cycle | model | km | positive wheel | aero | rolling | inertia | road load "
        "| engine out | mean η engine | idle fuel g | fuel g | L/100 km |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        lines.append(
            f"| {r.cycle} | {r.model} | {r.distance_km:.3f} | {r.wheel_positive_kj:.1f} "
            f"| {r.aero_kj:.1f} | {r.rolling_kj:.1f} | {r.inertia_kj:.2f} | {r.road_load_kj:.1f} "
            f"| {r.engine_output_kj:.1f} | {r.mean_engine_efficiency:.3f} "
            f"| {r.idle_fuel_g:.1f} | {r.fuel_g:.1f} | {r.fuel_l_per_100km:.2f} |"
        )
    lines += [
        "",
        "| cycle | model | Δ positive wheel | Δ aero | Δ rolling | Δ road load | Δ engine out "
        "| Δ mean η engine | Δ fuel |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (cycle, model), d in diffs.items():
        lines.append(
            f"| {cycle} | {model} | {_pct(d['wheel_positive_kj'])} | {_pct(d['aero_kj'])} "
            f"| {_pct(d['rolling_kj'])} | {_pct(d['road_load_kj'])} "
            f"| {_pct(d['engine_output_kj'])} | {_pct(d['mean_engine_efficiency'])} "
            f"| {_pct(d['fuel_g'])} |"
        )
    lines += [
        "",
        "Engine efficiency against power: FASTSim's stock diesel curve (a function of power "
        "alone) and our Willans engine's best efficiency at that power over its speed range.",
        "",
        "| fraction of 55 kW | kW | FASTSim η | hev-gym Willans best η |",
        "|---|---|---|---|",
    ]
    for frac, kw, fs_eff, our_eff in efficiency_curves():
        lines.append(f"| {frac:.3f} | {kw:.2f} | {fs_eff:.3f} | {our_eff:.3f} |")
    return "\n".join(lines) + "\n"


_atomic_write = atomic_write


def write(out: Path, cycles=CYCLES) -> tuple[list[Run], str]:
    """Run the comparison and write ``fastsim_check.csv`` and ``fastsim_check.md`` into ``out``."""
    runs = compare(cycles)
    md = markdown(runs)
    out = output_dir(out)
    _atomic_write(out / "fastsim_check.csv", csv_text(runs))
    _atomic_write(out / "fastsim_check.md", md)
    return runs, md


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m hev_gym.experiments.fastsim_check", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--out", type=Path, required=True, help="directory for the CSV and Markdown")
    ap.add_argument("--cycles", nargs="+", default=list(CYCLES))
    args = ap.parse_args(argv)
    try:
        _fastsim()
    except ImportError:
        print('fastsim is not installed: pip install -e ".[validation]"', file=sys.stderr)
        return 2
    _, md = write(args.out, args.cycles)
    print(md, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
