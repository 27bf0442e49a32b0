"""Calibrate the default engine model (``hev_gym.plant.engine.WillansEngine``).

Fits our own fuel-rate model for the van's 1.8 L, 55 kW, 175 N·m diesel (Ford Duratorq, whose
map is not published) to the measured VW 1.9 TDI map of NREL's ADVISOR library, prints the fit
report (markdown) and the coefficients to paste into ``hev_gym/plant/engine.py``, and writes the
report to ``docs/engine_calibration.md``. The reference files are read from a directory given on
the command line and are not part of the package; nothing here is needed at run time.

Usage::

    python experiments/calibrate_engine.py REFERENCE_DIR [--doc PATH | --no-doc]

``REFERENCE_DIR`` holds ADVISOR's ``FC_CI67_emis_fuel_map_gps.csv`` and
``FC_CI67_emis_max_trq.csv`` and the idle anchors ``idle_fuel_anchors.csv`` (they are not in
the repository). Needs scipy (``scipy.optimize.least_squares``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from hev_gym.plant.engine import MapEngine, WillansEngine  # noqa: E402
from hev_gym.units import RADPS_PER_RPM  # noqa: E402

FUEL_MAP = "FC_CI67_emis_fuel_map_gps.csv"
MAX_TORQUE = "FC_CI67_emis_max_trq.csv"
IDLE_ANCHORS = "idle_fuel_anchors.csv"

TORQUE_SCALE = 175.0 / 217.0  #: 175 N·m Duratorq / 217 N·m VW 1.9 TDI
IDLE_RPM = 900.0
MAX_RPM = 4500.0
MAP_TOP_RPM = 4400.0  #: last speed of the measured map
IDLE_FUEL_GPS = 0.16  #: thesis Table 6.1 and the measured map at 900 rpm, 0 N·m
RATED_POWER_W = 55_000.0
RATED_RPM = 4000.0
REF_RPM = 4000.0
REF_TORQUE_NM = 175.0
LHV_J_PER_G = 42_900.0
FIT_MARGIN = 1.05  #: fit up to 5 % above the full-load curve
ETA_MAX = 0.55  #: cap on the marginal efficiency of the Willans line (physical bound)
URBAN_BOX = (1000.0, 2600.0, 60.0)  #: rpm, rpm, N·m: low-speed light-load region of urban driving
URBAN_WEIGHT = 3.0
FULL_LOAD_TOL_NM = 0.5  #: breakpoint simplification tolerance of the full-load curve
FORCED_RPM = (IDLE_RPM, 1900.0, 3900.0, RATED_RPM, 4100.0, MAP_TOP_RPM)

#: operating points of the BSFC table (rpm, N·m)
BSFC_POINTS = (
    (1200, 50), (1500, 30), (1500, 80), (2000, 20), (2000, 60), (2000, 120), (2000, 170),
    (2500, 40), (2500, 100), (2500, 150), (3000, 80), (3000, 140), (3500, 100), (4000, 120),
)
#: grid nodes (rpm, VW torque-column index) copied as literals into tests/test_engine.py
GOLDEN_NODES = (
    (900, 0), (1000, 4), (1200, 8), (1500, 2), (1500, 12), (2000, 6),
    (2000, 20), (2000, 30), (2500, 10), (3000, 16), (3500, 8), (4000, 20),
)


# ---------------------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Reference:
    vw: MapEngine  #: the measured map as published (unscaled)
    ref: MapEngine  #: our 1.8 L reference: see build_reference()
    anchors: list[dict[str, str]]


def read_anchors(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as fh:
        lines = [ln for ln in fh if not ln.startswith("#")]
    return list(csv.DictReader(io.StringIO("".join(lines))))


def build_reference(ref_dir: Path) -> Reference:
    """The measured VW map and our 1.8 L reference derived from it.

    Torque axis, full-load and closed-throttle torque x 175/217. Fuel: the no-load column (fuel
    at zero torque: friction, pumping, auxiliaries, set by displacement, 1.8 vs 1.9 L) is kept,
    the load-dependent part ``fuel(w, T) - fuel(w, 0)`` is scaled by 175/217 like the torque, so
    the marginal efficiency at a given fraction of full load is the VW one and idle stays at the
    measured 0.16 g/s.
    """
    vw = MapEngine.from_csv(ref_dir / FUEL_MAP, ref_dir / MAX_TORQUE)  # our own loader
    if vw.torque_axis_nm[0] != 0.0:
        raise SystemExit("the reference map must start at 0 N·m")
    f = vw.fuel_map_gps
    noload = f[:, :1]
    ref = MapEngine(
        speed_axis_radps=vw.speed_axis_radps,
        torque_axis_nm=vw.torque_axis_nm * TORQUE_SCALE,
        fuel_map_gps=noload + TORQUE_SCALE * (f - noload),
        full_load_speed_radps=vw.full_load_speed_radps,
        full_load_torque_nm=vw.full_load_torque_nm * TORQUE_SCALE,
        drag_torque_nm_curve=vw.drag_torque_nm_curve * TORQUE_SCALE,
        idle_speed_radps=IDLE_RPM * RADPS_PER_RPM,
        max_speed_radps=MAP_TOP_RPM * RADPS_PER_RPM,
    )
    return Reference(vw=vw, ref=ref, anchors=read_anchors(ref_dir / IDLE_ANCHORS))


# ---------------------------------------------------------------------------------------------
# full-load and drag curves
# ---------------------------------------------------------------------------------------------


def simplify(x: np.ndarray, y: np.ndarray, tol: float, forced: np.ndarray) -> np.ndarray:
    """Indices of a subset of (x, y) whose linear interpolation stays within ``tol`` of y."""
    keep = set(np.flatnonzero(np.isin(x, forced)).tolist()) | {0, len(x) - 1}
    while True:
        k = sorted(keep)
        err = np.abs(np.interp(x, x[k], y[k]) - y)
        worst = int(np.argmax(err))
        if err[worst] <= tol:
            return np.array(k)
        keep.add(worst)


def full_load_curve(ref: MapEngine) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Breakpoints (rpm, N·m): the scaled VW curve, shaped for 55 kW at 4000 rpm, to 4500 rpm."""
    rpm = np.round(ref.full_load_speed_radps / RADPS_PER_RPM, 1)  # the file has whole rpm
    nm = ref.full_load_torque_nm.copy()
    sel = (rpm >= IDLE_RPM) & (rpm <= MAP_TOP_RPM)
    rpm, nm = rpm[sel], nm[sel]
    scaled_power = rpm * RADPS_PER_RPM * nm
    k = int(np.argmax(scaled_power))
    info = {
        "scaled_peak_nm": float(nm.max()),
        "scaled_peak_rpm": float(rpm[np.argmax(nm)]),
        "scaled_power_w": float(scaled_power[k]),
        "scaled_power_rpm": float(rpm[k]),
        "scaled_4000_nm": float(np.interp(RATED_RPM, rpm, nm)),
    }
    idx = simplify(rpm, nm, FULL_LOAD_TOL_NM, np.array(FORCED_RPM))
    bp_rpm, bp_nm = rpm[idx], nm[idx]
    # shaping: 55 kW at 4000 rpm (the scaled VW curve gives about 54 kW near 3900 rpm)
    bp_nm[bp_rpm == RATED_RPM] = RATED_POWER_W / (RATED_RPM * RADPS_PER_RPM)
    # extension to 4500 rpm along the governor droop of the last segment
    droop = (bp_nm[-1] - bp_nm[-2]) / (bp_rpm[-1] - bp_rpm[-2])
    bp_rpm = np.r_[bp_rpm, MAX_RPM]
    bp_nm = np.r_[bp_nm, bp_nm[-1] + droop * (MAX_RPM - MAP_TOP_RPM)]
    info["simplify_max_err_nm"] = float(
        np.max(np.abs(np.interp(rpm, bp_rpm, bp_nm) - nm)[rpm != RATED_RPM])
    )
    info["droop_nm_per_rpm"] = float(droop)
    return bp_rpm, np.round(bp_nm, 2), info


def drag_fit(ref: MapEngine) -> tuple[tuple[float, float], float]:
    """(d1, d2) of drag = d1 x + d2 x^2, x = w / ref speed, least squares on the scaled curve."""
    x = ref.full_load_speed_radps / (REF_RPM * RADPS_PER_RPM)
    a = np.stack([x, x * x], axis=1)
    coef, *_ = np.linalg.lstsq(a, ref.drag_torque_nm_curve, rcond=None)
    d = (sig(coef[0]), sig(coef[1]))
    err = float(np.max(np.abs(a @ np.array(d) - ref.drag_torque_nm_curve)))
    return d, err


# ---------------------------------------------------------------------------------------------
# the fit
# ---------------------------------------------------------------------------------------------


def sig(value: float, digits: int = 8) -> float:
    """Round to ``digits`` significant digits (what is pasted into engine.py)."""
    return float(f"{value:.{digits}g}")


def model(p: np.ndarray, w: np.ndarray, t: np.ndarray):
    """Same equations as WillansEngine (checked after the fit): (fuel, no-load, Willans, 1/eta')."""
    a1, a2, b0, b1, b2, g00, g10, g20, g01, g11, g02 = p
    ws, ts = REF_RPM * RADPS_PER_RPM, REF_TORQUE_NM
    x, tau, xi = w / ws, t / ts, IDLE_RPM * RADPS_PER_RPM / ws
    noload = IDLE_FUEL_GPS + a1 * (x - xi) + a2 * (x * x - xi * xi)
    g = g00 + g10 * x + g20 * x * x + g01 * tau + g11 * x * tau + g02 * tau * tau
    willans = b0 + b1 * x + b2 * x * x + t * w / LHV_J_PER_G * g
    # marginal inverse efficiency of the Willans line: d(tau g)/d tau
    dg = g00 + g10 * x + g20 * x * x + 2 * (g01 + g11 * x) * tau + 3 * g02 * tau * tau
    return np.maximum(noload, willans), noload, willans, dg


@dataclasses.dataclass
class Fit:
    params: np.ndarray
    n_points: int
    cost: float


def fit(ref: MapEngine) -> Fit:
    from scipy.optimize import least_squares  # calibration only: not a package dependency

    w_grid, t_grid = np.meshgrid(ref.speed_axis_radps, ref.torque_axis_nm, indexing="ij")
    tmax = np.interp(w_grid, ref.full_load_speed_radps, ref.full_load_torque_nm)
    rpm = w_grid / RADPS_PER_RPM
    sel = (rpm >= IDLE_RPM - 1e-6) & (t_grid <= FIT_MARGIN * tmax)
    w, t, f = w_grid[sel], t_grid[sel], ref.fuel_map_gps[sel]
    weight = 1.0 / f  # relative error: low fuel rates (idle, light load) count as much as high
    lo, hi, tq = URBAN_BOX
    weight = weight * np.where(
        (w >= lo * RADPS_PER_RPM) & (w <= hi * RADPS_PER_RPM) & (t <= tq), URBAN_WEIGHT, 1.0
    )
    # constraint points: the whole envelope (up to the fit margin), idle to max speed
    wc, tc = np.meshgrid(np.linspace(IDLE_RPM, MAX_RPM, 40) * RADPS_PER_RPM, np.linspace(0, 1, 30))
    tc = tc * FIT_MARGIN * np.interp(wc, ref.full_load_speed_radps, ref.full_load_torque_nm)
    wc, tc = wc.ravel(), tc.ravel()
    idle_w = np.array([IDLE_RPM * RADPS_PER_RPM])

    def residuals(p):
        m = model(p, w, t)[0]
        dg = model(p, wc, tc)[3]
        willans_idle = model(p, idle_w, np.zeros(1))[2]
        return np.concatenate([
            (m - f) * weight,
            10.0 * np.maximum(0.0, 1.0 / ETA_MAX - dg),  # marginal efficiency <= ETA_MAX
            100.0 * np.maximum(0.0, willans_idle - (IDLE_FUEL_GPS - 0.01)),  # idle on the floor
        ])

    best = None
    for b0 in (-0.1, 0.0, 0.1, 0.2):
        p0 = np.array([0.5, 0.5, b0, 0.0, 0.0, 2.3, 0.0, 0.0, 0.0, 0.0, 0.0])
        r = least_squares(residuals, p0, method="trf", x_scale="jac", max_nfev=20000)
        if best is None or r.cost < best.cost:
            best = r
    return Fit(params=np.array([sig(v) for v in best.x]), n_points=int(sel.sum()), cost=best.cost)


def engine_from(p: np.ndarray, bp_rpm, bp_nm, drag) -> WillansEngine:
    a1, a2, b0, b1, b2, *g = (float(v) for v in p)
    return WillansEngine(
        idle_speed_radps=IDLE_RPM * RADPS_PER_RPM,
        max_speed_radps=MAX_RPM * RADPS_PER_RPM,
        idle_fuel_gps=IDLE_FUEL_GPS,
        noload_coeffs_gps=(a1, a2),
        willans_offset_gps=(b0, b1, b2),
        inverse_efficiency=tuple(g),
        ref_speed_radps=REF_RPM * RADPS_PER_RPM,
        ref_torque_nm=REF_TORQUE_NM,
        full_load_speed_radps=tuple(float(r) * RADPS_PER_RPM for r in bp_rpm),
        full_load_torque_nm=tuple(float(v) for v in bp_nm),
        drag_coeffs_nm=drag,
        lhv_j_per_g=LHV_J_PER_G,
    )


# ---------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------


def bsfc(fuel_gps, speed_radps, torque_nm):
    """g/kWh; NaN where the power is not positive."""
    power = np.asarray(speed_radps * torque_nm, dtype=float)
    out = np.full(np.broadcast(fuel_gps, power).shape, np.nan)
    np.divide(fuel_gps * 3.6e6, power, out=out, where=power > 0)
    return out


def min_bsfc_on_grid(fuel, w, t, inside):
    b = np.where(inside & (t > 0), bsfc(fuel, w, t), np.inf)
    k = np.unravel_index(np.argmin(b), b.shape)
    return float(b[k]), float(w[k] / RADPS_PER_RPM), float(t[k])


def stats(err, ref_vals):
    rel = err / ref_vals
    ka, kr = int(np.argmax(np.abs(err))), int(np.argmax(np.abs(rel)))
    return {
        "n": err.size,
        "rms": float(np.sqrt(np.mean(err**2))),
        "max": float(np.abs(err[ka])),
        "rrms": float(np.sqrt(np.mean(rel**2)) * 100),
        "rmax": float(np.abs(rel[kr]) * 100),
        "bias": float(np.mean(rel) * 100),
        "ka": ka,
        "kr": kr,
    }


def report(data: Reference, result: Fit, eng: WillansEngine, curve_info, drag_err) -> str:
    ref, vw = data.ref, data.vw
    out: list[str] = []
    p = out.append
    rpm_of = RADPS_PER_RPM

    w_grid, t_grid = np.meshgrid(ref.speed_axis_radps, ref.torque_axis_nm, indexing="ij")
    rpm_grid = w_grid / rpm_of
    inside = t_grid <= np.interp(w_grid, ref.full_load_speed_radps, ref.full_load_torque_nm) + 1e-9
    in_range = rpm_grid >= IDLE_RPM - 1e-6
    region = inside & in_range
    model_grid = eng.fuel_rate_gps(w_grid, t_grid)
    err = model_grid - ref.fuel_map_gps

    # consistency of the fit function with the shipped class
    unclamped = in_range & (t_grid <= eng.peak_torque_nm)
    same = np.max(np.abs(model(result.params, w_grid, t_grid)[0] - model_grid)[unclamped])
    assert same < 1e-12, same

    lo, hi, tq = URBAN_BOX
    regions = [
        ("whole map inside the full-load curve, 900–4400 rpm", region),
        (f"urban box {lo:.0f}–{hi:.0f} rpm, 0–{tq:.0f} N·m", region
         & (rpm_grid >= lo) & (rpm_grid <= hi) & (t_grid <= tq)),
        ("zero torque (no-load fuel), 900–4400 rpm", region & (t_grid == 0)),
        ("1100–4000 rpm", region & (rpm_grid >= 1100) & (rpm_grid <= 4000)),
        ("900–1000 rpm", region & (rpm_grid <= 1000)),
        ("4100–4400 rpm (governor droop)", region & (rpm_grid >= 4100)),
        ("800 rpm row (below idle; not fitted)", inside & ~in_range),
    ]
    whole = stats(err[region], ref.fuel_map_gps[region])

    p("# Engine model calibration\n")
    p("Generated by `experiments/calibrate_engine.py` (re-run it to refresh this page); the")
    p("coefficients are those shipped in `hev_gym/plant/engine.py` (`WillansEngine.default()`).\n")
    p("## Data\n")
    p("The van's engine is a 1.8 L, 55 kW (75 PS), 175 N·m diesel (Ford Duratorq). The thesis used")
    p("Ford's fuel map, which is not published, so we fit our own model to a measured public map")
    p("(NREL ADVISOR 2003 data library; the files are developers' reference material and are not")
    p("shipped):\n")
    p(f"* `{FUEL_MAP}`: VW 1.9 L TDI (66 kW), measured by ORNL, fuel rate [g/s] on "
      f"{vw.speed_axis_radps.size} speeds (800–4400 rpm) x {vw.torque_axis_nm.size} torques "
      f"(0–{vw.torque_axis_nm[-1]:.1f} N·m). ADVISOR's grid extends beyond the full-load curve.")
    p(f"* `{MAX_TORQUE}`: full-load and closed-throttle torque of the same engine (peak "
      f"{vw.peak_torque_nm:.1f} N·m).")
    p(f"* `{IDLE_ANCHORS}`: idle fuel rates from several sources (table below).\n")
    p(
        "**Scaling to 1.8 L / 175 N·m.** All torques (map axis, full-load and closed-throttle "
        f"curves) are multiplied by 175/217 = {TORQUE_SCALE:.4f}. Fuel: scaling the torque axis "
        "alone would leave the fuel of the bigger engine at 81 % of its torque (minimum BSFC "
        "263 g/kWh); ADVISOR scaling (fuel x 0.806 as well) keeps the BSFC but takes idle fuel "
        "down to 0.129 g/s, against 0.16 g/s in the thesis (Table 6.1) and in the measured map. "
        "We split the fuel: the no-load fuel `fuel(w, 0)` (friction, pumping, auxiliaries: set "
        "by displacement, 1.8 vs 1.9 L) is kept, and the load-dependent part "
        "`fuel(w, T) - fuel(w, 0)` is scaled by 175/217 with the torque, so the efficiency of "
        "the load part at a given fraction of full load is the VW one:\n"
    )
    p("    ref(w, T) = vw(w, 0) + 0.806 * (vw(w, T / 0.806) - vw(w, 0))\n")
    p("This reference is what the model is fitted to and what the errors below are measured")
    p("against.\n")
    vw_w, vw_t = np.meshgrid(vw.speed_axis_radps, vw.torque_axis_nm, indexing="ij")
    vb = min_bsfc_on_grid(vw.fuel_map_gps, vw_w, vw_t, vw_t <= vw.max_torque_nm(vw_w) + 1e-9)
    rb = min_bsfc_on_grid(ref.fuel_map_gps, w_grid, t_grid, region)
    p("| map | minimum BSFC inside the full-load curve (grid nodes) | idle fuel (900 rpm, 0 N·m) |")
    p("|---|---|---|")
    p(f"| VW 1.9 TDI as measured | {vb[0]:.1f} g/kWh at {vb[1]:.0f} rpm / {vb[2]:.0f} N·m | "
      f"{vw.fuel_rate_gps(IDLE_RPM * rpm_of, 0.0):.3f} g/s |")
    p(f"| torque axis x 0.806 only | {vb[0] / TORQUE_SCALE:.1f} g/kWh | "
      f"{vw.fuel_rate_gps(IDLE_RPM * rpm_of, 0.0):.3f} g/s |")
    p(f"| ADVISOR scaling (fuel x 0.806 too) | {vb[0]:.1f} g/kWh | "
      f"{TORQUE_SCALE * vw.fuel_rate_gps(IDLE_RPM * rpm_of, 0.0):.3f} g/s |")
    p(f"| **our 1.8 L reference** | {rb[0]:.1f} g/kWh at {rb[1]:.0f} rpm / {rb[2]:.0f} N·m | "
      f"{ref.fuel_rate_gps(IDLE_RPM * rpm_of, 0.0):.3f} g/s |\n")

    p("## Model\n")
    p("`WillansEngine`: a Willans line with a no-load floor. With x = w / (4000 rpm), tau = T / "
      "(175 N·m), w clamped to [900, 4500] rpm and T to [0, peak torque]:\n")
    p("    m_noload(w)    = 0.16 + a1 (x - x_idle) + a2 (x^2 - x_idle^2)                 [g/s]")
    p("    m_willans(w,T) = b0 + b1 x + b2 x^2 + (T w / LHV) (g00 + g10 x + g20 x^2")
    p("                                                     + g01 tau + g11 x tau + g02 tau^2)")
    p("    fuel_rate      = max(m_noload, m_willans)\n")
    p(
        "LHV = 42.9 MJ/kg (the field `lhv_j_per_g`, 42 900 J/g). `b0 + b1 x + b2 x^2` is the "
        "Willans line's zero-torque intercept (the fuel equivalent of friction and pumping), the "
        "bracket the inverse efficiency of the load part. The measured map is nearly flat at "
        "light load: its no-load fuel lies above the intercept of the line through the rest of "
        "the map (read literally, the first 10–15 N·m would have a marginal efficiency above 1 "
        "— most likely an artefact of how the map's zero-torque column was filled). The floor "
        "`m_noload` follows the measured no-load fuel, the line follows the rest with a "
        f"physical marginal efficiency (capped at {ETA_MAX} in the fit), and idle fuel is "
        "exactly 0.16 g/s. It is 11 fitted coefficients, evaluated with a few multiply-adds and "
        "one maximum.\n"
    )
    p(
        "**Fit.** `scipy.optimize.least_squares` (trust-region reflective, 4 starts) on the "
        f"{result.n_points} grid nodes of the reference map from 900 to 4400 rpm with torque "
        f"from 0 to {FIT_MARGIN:.2f} x the full-load torque; residuals are relative (weight "
        f"1 / fuel rate), x {URBAN_WEIGHT:.0f} in the urban box ({lo:.0f}–{hi:.0f} rpm, up to "
        f"{tq:.0f} N·m, where the thesis' urban cycle runs); penalties keep the Willans line's "
        f"marginal efficiency at or below {ETA_MAX} everywhere in the envelope and the line "
        "below the idle fuel at idle.\n"
    )
    names = ["a1", "a2", "b0", "b1", "b2", "g00", "g10", "g20", "g01", "g11", "g02"]
    p("| coefficient | " + " | ".join(names) + " |")
    p("|---" * (len(names) + 1) + "|")
    p("| value | " + " | ".join(f"{v:.6g}" for v in result.params) + " |\n")

    # marginal efficiency and the light-load knee
    wc, tc = np.meshgrid(np.linspace(IDLE_RPM, MAX_RPM, 200) * rpm_of, np.linspace(0, 1, 200))
    tc = tc * eng.max_torque_nm(wc)
    dg = model(result.params, wc, tc)[3]
    knees = []
    for r in (900, 1500, 2000, 3000, 4000):
        tt = np.linspace(0, 60, 6001)
        _, m0, mw, _ = model(result.params, np.full_like(tt, r * rpm_of), tt)
        knees.append(f"{r} rpm: {tt[np.argmax(mw >= m0)]:.1f} N·m")
    p(f"Marginal efficiency of the Willans line inside the full-load curve: {1 / dg.max():.2f} to "
      f"{1 / dg.min():.2f}. The fuel rate stays on the no-load floor up to ({', '.join(knees)}).\n")

    p("## Fit error\n")
    p("Model minus reference on the grid nodes inside the reference (scaled VW) full-load curve,")
    p("torque from 0. Relative errors are in % of the reference fuel rate.\n")
    p("| region | nodes | RMS [g/s] | max [g/s] | RMS [%] | max [%] | mean [%] |")
    p("|---|---|---|---|---|---|---|")
    for name, mask in regions:
        s = stats(err[mask], ref.fuel_map_gps[mask])
        p(f"| {name} | {s['n']} | {s['rms']:.4f} | {s['max']:.3f} | {s['rrms']:.2f} | "
          f"{s['rmax']:.1f} | {s['bias']:+.2f} |")
    ww, tt_ = w_grid[region], t_grid[region]
    p("")
    p(f"Largest absolute error {whole['max']:.3f} g/s at {ww[whole['ka']] / rpm_of:.0f} rpm / "
      f"{tt_[whole['ka']]:.0f} N·m; largest relative error {whole['rmax']:.1f} % at "
      f"{ww[whole['kr']] / rpm_of:.0f} rpm / {tt_[whole['kr']]:.0f} N·m. The measured map has "
      "features a smooth few-parameter model does not follow: a plateau at 800–1000 rpm and mid "
      "load (marginal efficiency there only about 0.2–0.3: the model is low), the flat first "
      "10–20 N·m (the model is a few % off around the knee), the flattening of the fuel rate "
      "near full load (the model is a few % high there) and the "
      "levelling-off of the no-load fuel in the governor droop above 4100 rpm (the model is "
      "high). Driving, the engine spends most of its time between 1100 and 4000 rpm (upshifts at "
      "2000–2500 rpm land above about 1100 rpm): there the errors are those of the 1100–4000 "
      "rpm row.\n")

    p("### BSFC at typical operating points\n")
    p("Reference interpolated bilinearly in the reference map.\n")
    p("| speed [rpm] | torque [N·m] | reference [g/kWh] | model [g/kWh] | error [g/kWh] |")
    p("|---|---|---|---|---|")
    for r, q in BSFC_POINTS:
        wq = r * rpm_of
        br = float(bsfc(ref.fuel_rate_gps(wq, q), wq, q))
        bm = float(bsfc(eng.fuel_rate_gps(wq, q), wq, q))
        p(f"| {r} | {q} | {br:.1f} | {bm:.1f} | {bm - br:+.1f} |")
    wd, td = np.meshgrid(np.linspace(IDLE_RPM, MAX_RPM, 361) * rpm_of, np.linspace(1, 180, 180),
                         indexing="ij")
    mb = min_bsfc_on_grid(eng.fuel_rate_gps(wd, td), wd, td, td <= eng.max_torque_nm(wd))
    p("")
    p(f"Minimum BSFC: reference {rb[0]:.1f} g/kWh at {rb[1]:.0f} rpm / {rb[2]:.0f} N·m (grid "
      f"nodes inside the full-load curve); model {mb[0]:.1f} g/kWh at {mb[1]:.0f} rpm / "
      f"{mb[2]:.0f} N·m (10 rpm x 1 N·m grid inside its full-load curve). Both maps have one "
      "efficient region, at full load near 1900 rpm. The thesis says its (unpublished) Ford map "
      "has efficient regions near 2000 rpm **and** 3500 rpm (thesis §5.2.2, Fig. 5.15); "
      "no public map we have shows the second one, so controllers tuned on this "
      "model will not find it.\n")

    p("## Idle fuel\n")
    p(f"Model: {eng.idle_fuel_gps:.4f} g/s at {IDLE_RPM:.0f} rpm and 0 N·m (exact: the floor is "
      f"pinned there; `idle_fuel_gps` is a parameter). Reference: "
      f"{ref.fuel_rate_gps(IDLE_RPM * rpm_of, 0.0):.3f} g/s.\n")
    p("| source | engine | speed [rpm] | fuel [g/s] | note |")
    p("|---|---|---|---|---|")
    for a in data.anchors:
        cells = (a["source"], a["engine"], a["speed_rpm"], a["fuel_g_per_s"], a["note"])
        p("| " + " | ".join(cells) + " |")
    p("")

    p("## Full-load and motoring curves\n")
    p(f"The VW curve x 175/217 peaks at {curve_info['scaled_peak_nm']:.1f} N·m at "
      f"{curve_info['scaled_peak_rpm']:.0f} rpm and gives at most "
      f"{curve_info['scaled_power_w'] / 1e3:.1f} kW at {curve_info['scaled_power_rpm']:.0f} rpm "
      f"({curve_info['scaled_4000_nm']:.1f} N·m, "
      f"{curve_info['scaled_4000_nm'] * RATED_RPM * rpm_of / 1e3:.1f} kW at 4000 rpm). To give the "
      "Duratorq's 55 kW at 4000 rpm, the 4000 rpm point is raised to "
      f"{RATED_POWER_W / (RATED_RPM * rpm_of):.2f} N·m (+"
      f"{(RATED_POWER_W / (RATED_RPM * rpm_of) / curve_info['scaled_4000_nm'] - 1) * 100:.1f} %); "
      "everything else is the scaled VW curve, reduced to the breakpoints below (linear "
      f"interpolation within {curve_info['simplify_max_err_nm']:.2f} N·m of it) and extended from "
      f"4400 to 4500 rpm along the governor droop ({curve_info['droop_nm_per_rpm'] * 100:.2f} N·m "
      "per 100 rpm). Max speed 4500 rpm (the measured map ends at 4400 rpm). Below idle and above "
      "max speed the full-load torque is 0.\n")
    p(f"Result: peak torque {eng.peak_torque_nm:.1f} N·m at "
      f"{eng.full_load_speed_radps[int(np.argmax(eng.full_load_torque_nm))] / rpm_of:.0f} rpm, "
      f"rated power {eng.rated_power_w / 1e3:.2f} kW at "
      f"{eng.rated_speed_radps / rpm_of:.0f} rpm.\n")
    p("| speed [rpm] | " + " | ".join(f"{w / rpm_of:.0f}" for w in eng.full_load_speed_radps)
      + " |")
    p("|---" * (len(eng.full_load_speed_radps) + 1) + "|")
    p("| torque [N·m] | " + " | ".join(f"{t:.1f}" for t in eng.full_load_torque_nm) + " |\n")
    d1, d2 = eng.drag_coeffs_nm
    p(f"Motoring (closed-throttle) torque: drag = {d1:.6g} x + {d2:.6g} x^2 N·m "
      f"(x = w / 4000 rpm), the ADVISOR closed-throttle curve x 175/217 (fit within "
      f"{drag_err:.2g} N·m): "
      + ", ".join(f"{r} rpm {float(eng.drag_torque_nm(r * rpm_of)):.1f} N·m"
                  for r in (1000, 2000, 3000, 4000)) + ".")
    xw = np.array([1000, 2000, 3000, 4000]) * rpm_of / (REF_RPM * rpm_of)
    b0, b1, b2 = eng.willans_offset_gps
    fr = (b0 + b1 * xw + b2 * xw * xw) * LHV_J_PER_G / np.array(
        [model(result.params, np.array([x * REF_RPM * rpm_of]), np.zeros(1))[3][0] for x in xw]
    ) / (xw * REF_RPM * rpm_of)
    s_vw = vw.full_load_speed_radps / vw.full_load_speed_radps[-1]
    advisor = 4.448 / 3.281 * 1.9 * 61.02 / 24 * (9 * s_vw**2 + 14 * s_vw)  # ft-lbf, in^3 formula
    formula_err = float(np.max(np.abs(advisor - vw.drag_torque_nm_curve)))
    ratio = np.array([float(eng.drag_torque_nm(x * REF_RPM * rpm_of)) for x in xw]) / fr
    p(f"That curve is not a measurement: it is ADVISOR's generic displacement formula (for the "
      f"1.9 L, 4.448/3.281 x 1.9 x 61.02/24 x (9 s^2 + 14 s) N·m with s = speed / 4400 rpm "
      f"reproduces it within {formula_err:.3f} N·m), large for a diesel (friction mean effective "
      f"pressure about {vw.drag_torque_nm_curve[-1] * 4 * math.pi / 1.9e-3 / 1e5:.0f} bar at "
      f"4400 rpm) and {ratio.min():.1f}–{ratio.max():.1f} times the friction implied by the "
      "Willans line's intercept and marginal efficiency ("
      + ", ".join(f"{t:.0f}" for t in fr) + " N·m at 1000/2000/3000/4000 rpm). We keep it as "
      "specified (it matters only for motoring with fuel cut-off) and note it here.\n")

    p(cycle_check(ref, eng))
    p("## Golden points (tests/test_engine.py)\n")
    p("Reference nodes copied as literals into the test, which checks that the model stays within")
    p("the fit error reported here:\n")
    p("| speed [rpm] | torque [N·m] | reference [g/s] | model [g/s] | error [%] |")
    p("|---|---|---|---|---|")
    gold = golden(ref)
    gerr = []
    for r, q, fref in gold:
        fm = float(eng.fuel_rate_gps(r * rpm_of, q))
        gerr.append((fm - fref) / fref)
        p(f"| {r} | {q:.4f} | {fref:.4f} | {fm:.4f} | {gerr[-1] * 100:+.1f} |")
    p("")
    p(f"RMS relative error on these {len(gold)} points: "
      f"{np.sqrt(np.mean(np.square(gerr))) * 100:.2f} % (whole map {whole['rrms']:.2f} %), max "
      f"{np.max(np.abs(gerr)) * 100:.1f} %.\n")
    return "\n".join(out)


CHECK_CYCLES = ("thesis-urban", "ECE-15", "EUDC", "NEDC", "thesis-highway", "WLTC-3b")


def cycle_check(ref: MapEngine, eng: WillansEngine) -> str:
    """Conventional van over the cycles: our model vs the reference map, in the project's plant."""
    lines = ["## Cycle check\n"]
    try:
        from hev_gym.plant.simulation import simulate

        rows = []
        for cycle in CHECK_CYCLES:
            model_l = simulate("CONV", cycle, engine=eng)["fuel_l_per_100km"]
            ref_l = simulate("CONV", cycle, engine=ref)["fuel_l_per_100km"]
            diff = (model_l / ref_l - 1) * 100
            rows.append(f"| {cycle} | {ref_l:.2f} | {model_l:.2f} | {diff:+.1f} |")
    except Exception as exc:  # optional section: the plant is developed alongside
        return "\n".join([*lines, f"Skipped: the plant could not be run ({exc!r}).\n"])
    lines += [
        "The conventional van (config CONV, default plant) over whole cycles, once with the model "
        "and once with the reference map itself (bilinear, its own scaled VW full-load curve to "
        "4400 rpm): the fit errors largely cancel over a cycle. Plant as of this run; the thesis' "
        "own figures (Ford map, its plant) are 8.72 (its urban cycle), 7.48 (NEDC) and 9.02 "
        "(its highway cycle) L/100 km.\n",
        "| cycle | reference map [L/100 km] | model [L/100 km] | difference [%] |",
        "|---|---|---|---|",
        *rows,
        "",
    ]
    return "\n".join(lines)


def golden(ref: MapEngine) -> list[tuple[int, float, float]]:
    rpm = ref.speed_axis_radps / RADPS_PER_RPM
    out = []
    for r, j in GOLDEN_NODES:
        i = int(np.argmin(np.abs(rpm - r)))
        torque, fuel = float(ref.torque_axis_nm[j]), float(ref.fuel_map_gps[i, j])
        out.append((r, round(torque, 4), round(fuel, 4)))
    return out


def paste_block(eng: WillansEngine, bp_rpm, gold) -> str:
    g = ", ".join(repr(v) for v in eng.inverse_efficiency)
    return "\n".join([
        "# --- paste into hev_gym/plant/engine.py ---",
        f"_FULL_LOAD_RPM = {tuple(float(r) for r in bp_rpm)!r}",
        f"_FULL_LOAD_NM = {tuple(eng.full_load_torque_nm)!r}",
        f"noload_coeffs_gps = {tuple(eng.noload_coeffs_gps)!r}",
        f"willans_offset_gps = {tuple(eng.willans_offset_gps)!r}",
        f"inverse_efficiency = ({g})",
        f"drag_coeffs_nm = {tuple(eng.drag_coeffs_nm)!r}",
        f"golden points for tests/test_engine.py (rpm, N·m, g/s): {gold!r}",
    ])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("reference_dir", type=Path,
                        help="the directory of the measured map files (see above)")
    parser.add_argument("--doc", type=Path, default=REPO / "docs" / "engine_calibration.md")
    parser.add_argument("--no-doc", action="store_true", help="do not write the markdown report")
    args = parser.parse_args(argv)
    data = build_reference(args.reference_dir)
    bp_rpm, bp_nm, curve_info = full_load_curve(data.ref)
    drag, drag_err = drag_fit(data.ref)
    result = fit(data.ref)
    eng = engine_from(result.params, bp_rpm, bp_nm, drag)
    text = report(data, result, eng, curve_info, drag_err)
    print(text)
    print(paste_block(eng, bp_rpm, golden(data.ref)))
    shipped = WillansEngine.default()
    print("shipped WillansEngine.default() " + ("matches this fit" if shipped == eng else
          "DIFFERS from this fit: paste the block above into hev_gym/plant/engine.py"))
    if not args.no_doc:
        args.doc.parent.mkdir(parents=True, exist_ok=True)
        args.doc.write_text(text + "\n", encoding="utf-8")
        print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
