"""Engine models: the calibrated default (WillansEngine) and a user's measured map (MapEngine).

Self-contained: maps are written to tmp_path; no data outside the repository is read.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hev_gym.errors import ParameterError
from hev_gym.plant.engine import (
    EngineMapError,
    EngineModel,
    MapEngine,
    WillansEngine,
    default_engine,
)

RPM = math.pi / 30.0
ENG = WillansEngine.default()

# Golden points: nodes of the calibration reference (the measured VW 1.9 TDI map, ADVISOR
# FC_CI67_emis, torque x 175/217, load-dependent fuel x 175/217; see docs/engine_calibration.md),
# as printed by experiments/calibrate_engine.py: (rpm, N·m, g/s).
GOLDEN = [
    (900, 0.0, 0.16),
    (1000, 21.8669, 0.2426),
    (1200, 43.734, 0.4781),
    (1500, 10.9335, 0.3161),
    (1500, 65.6009, 0.7758),
    (2000, 32.8004, 0.6555),
    (2000, 109.3347, 1.5829),
    (2000, 164.0024, 2.1958),
    (2500, 54.6674, 1.1761),
    (3000, 87.4677, 2.1519),
    (3500, 43.734, 1.8106),
    (4000, 109.3347, 3.6755),
]
#: fit error reported in docs/engine_calibration.md (whole map inside the full-load curve)
REPORTED_RMS_REL = 0.0361
REPORTED_MAX_REL = 0.160


def envelope_grid(engine, n_speed=120, n_torque=200):
    """(speed, torque) grid from idle to max speed, torque 0..full load at each speed."""
    w = np.linspace(engine.idle_speed_radps, engine.max_speed_radps, n_speed)[:, None]
    frac = np.linspace(0.0, 1.0, n_torque)[None, :]
    return w, frac * engine.max_torque_nm(w)


def bsfc_gpkwh(fuel_gps, speed_radps, torque_nm):
    return fuel_gps * 3.6e6 / (speed_radps * torque_nm)


# ---------------------------------------------------------------------------------------------
# the default engine
# ---------------------------------------------------------------------------------------------


def test_default_engine_is_the_willans_default_and_an_engine_model():
    assert default_engine() == ENG
    assert isinstance(ENG, EngineModel)
    assert ENG.idle_speed_radps == pytest.approx(900 * RPM)
    assert ENG.max_speed_radps == pytest.approx(4500 * RPM)


def test_peak_torque_175_near_2000_rpm():
    w = np.linspace(ENG.idle_speed_radps, ENG.max_speed_radps, 3601)
    t = ENG.max_torque_nm(w)
    k = int(np.argmax(t))
    assert t[k] == pytest.approx(175.0, abs=2.0)
    assert 1800 <= w[k] / RPM <= 2200
    assert ENG.peak_torque_nm == pytest.approx(t[k])


def test_rated_power_55_kw_near_4000_rpm():
    w = np.linspace(ENG.idle_speed_radps, ENG.max_speed_radps, 36001)
    p = w * ENG.max_torque_nm(w)
    k = int(np.argmax(p))
    assert p[k] == pytest.approx(55e3, rel=0.03)
    assert 3800 <= w[k] / RPM <= 4200
    assert ENG.rated_power_w == pytest.approx(p[k], rel=1e-6)
    assert ENG.rated_speed_radps == pytest.approx(w[k], rel=1e-3)


def test_full_load_is_zero_outside_the_speed_range_and_never_negative():
    w = np.array([-100.0, 0.0, 0.99 * ENG.idle_speed_radps, 1.01 * ENG.max_speed_radps, 1e6])
    np.testing.assert_array_equal(ENG.max_torque_nm(w), 0.0)
    inside = np.linspace(ENG.idle_speed_radps, ENG.max_speed_radps, 500)
    assert np.all(ENG.max_torque_nm(inside) > 0)


def test_idle_fuel_016_gps_at_900_rpm():
    assert ENG.idle_fuel_gps == pytest.approx(0.16, abs=0.005)
    assert float(ENG.fuel_rate_gps(900 * RPM, 0.0)) == pytest.approx(0.16, abs=0.005)


def test_min_bsfc_plausible_at_mid_speed_high_load():
    w, t = envelope_grid(ENG, 361, 400)
    t = t[:, 1:]  # no zero torque
    b = bsfc_gpkwh(ENG.fuel_rate_gps(w, t), w, t)
    k = np.unravel_index(np.argmin(b), b.shape)
    assert 200.0 <= b[k] <= 230.0
    assert 1500 <= w[k[0], 0] / RPM <= 2500
    assert t[k] >= 0.5 * float(ENG.max_torque_nm(w[k[0], 0]))
    # brake efficiency below 50 % everywhere (BSFC above 3.6e6 / (0.5 LHV))
    assert np.all(b > 3.6e6 / (0.5 * ENG.lhv_j_per_g))


def test_fuel_non_negative_and_finite_everywhere():
    w = np.linspace(-200.0, 1000.0, 301)[:, None]
    t = np.linspace(-500.0, 500.0, 401)[None, :]
    f = ENG.fuel_rate_gps(w, t)
    assert f.shape == (301, 401)
    assert np.all(np.isfinite(f)) and np.all(f >= 0.0)


def test_willans_fuel_is_the_class_docstring_formula():
    """The compiled fuel model (what ``fuel_rate_gps`` runs) against WillansEngine's
    docstring, written out here in plain Python."""
    a1, a2 = ENG.noload_coeffs_gps
    b0, b1, b2 = ENG.willans_offset_gps
    g00, g10, g20, g01, g11, g02 = ENG.inverse_efficiency
    xi = ENG.idle_speed_radps / ENG.ref_speed_radps
    rng = np.random.default_rng(3)
    w = rng.uniform(0.0, 1.2 * ENG.max_speed_radps, 400)
    t = rng.uniform(-20.0, 1.2 * ENG.peak_torque_nm, 400)
    got = ENG.fuel_rate_gps(w, t)
    for wk, tk, fk in zip(w, t, got, strict=True):
        wc = min(max(wk, ENG.idle_speed_radps), ENG.max_speed_radps)
        tc = min(max(tk, 0.0), ENG.peak_torque_nm)
        x, tau = wc / ENG.ref_speed_radps, tc / ENG.ref_torque_nm
        noload = ENG.idle_fuel_gps + a1 * (x - xi) + a2 * (x * x - xi * xi)
        willans = (b0 + b1 * x + b2 * x * x + tc * wc / ENG.lhv_j_per_g
                   * (g00 + g10 * x + g20 * x * x + g01 * tau + g11 * x * tau + g02 * tau * tau))
        assert fk == pytest.approx(max(noload, willans), rel=1e-12, abs=1e-14)


def test_fuel_at_or_below_zero_torque_is_the_no_load_rate():
    w = np.linspace(ENG.idle_speed_radps, ENG.max_speed_radps, 50)[:, None]
    noload = ENG.fuel_rate_gps(w, 0.0)
    t = np.array([-500.0, -50.0, -1e-9, 0.0])[None, :]
    np.testing.assert_array_equal(ENG.fuel_rate_gps(w, t), np.broadcast_to(noload, (50, 4)))
    _, tt = envelope_grid(ENG, 50, 100)
    assert np.all(ENG.fuel_rate_gps(w, tt) >= noload)
    assert np.all(noload > 0)


def test_fuel_monotone_in_torque_and_speed_inside_the_envelope():
    w, t = envelope_grid(ENG)
    f = ENG.fuel_rate_gps(w, t)
    assert np.all(np.diff(f, axis=1) >= 0.0)
    # strictly increasing above the light-load floor (about 7-18 N·m)
    above = t[:, 1:] > 25.0
    assert np.all(np.diff(f, axis=1)[above] > 0.0)
    # at a fixed torque, inside the envelope at both speeds
    ws = np.linspace(ENG.idle_speed_radps, ENG.max_speed_radps, 300)[:, None]
    ts = np.linspace(0.0, ENG.peak_torque_nm, 150)[None, :]
    fs = ENG.fuel_rate_gps(ws, ts)
    ok = ts <= ENG.max_torque_nm(ws)
    both = ok[1:] & ok[:-1]
    assert np.all(np.diff(fs, axis=0)[both] > 0.0)


def test_speeds_outside_the_range_use_the_nearest_end():
    for t in (0.0, 50.0):
        low = ENG.fuel_rate_gps(np.array([0.0, 50.0]), t)
        np.testing.assert_array_equal(low, ENG.fuel_rate_gps(ENG.idle_speed_radps, t))
        high = ENG.fuel_rate_gps(2 * ENG.max_speed_radps, t)
        assert high == ENG.fuel_rate_gps(ENG.max_speed_radps, t)


def test_drag_torque_positive_and_increasing_with_speed():
    w = np.linspace(ENG.idle_speed_radps, ENG.max_speed_radps, 400)
    d = ENG.drag_torque_nm(w)
    assert np.all(d > 0) and np.all(np.diff(d) > 0)
    assert float(ENG.drag_torque_nm(0.0)) == 0.0
    assert float(ENG.drag_torque_nm(-10.0)) == 0.0
    # the ADVISOR closed-throttle curve x 175/217: about 17 N·m at 900 rpm, 121 N·m at 4400 rpm
    assert float(ENG.drag_torque_nm(900 * RPM)) == pytest.approx(21.2199 * 175 / 217, rel=0.01)
    assert float(ENG.drag_torque_nm(4400 * RPM)) == pytest.approx(150.626 * 175 / 217, rel=0.01)


def test_golden_points_within_the_reported_fit_error():
    rpm, torque, ref = (np.array(c, dtype=float) for c in zip(*GOLDEN, strict=True))
    rel = ENG.fuel_rate_gps(rpm * RPM, torque) / ref - 1.0
    assert math.sqrt(np.mean(rel**2)) <= REPORTED_RMS_REL
    assert np.max(np.abs(rel)) <= REPORTED_MAX_REL


def test_willans_parameters_are_checked():
    with pytest.raises(ParameterError, match="full-load curve must run from idle"):
        dataclasses.replace(ENG, max_speed_radps=4000 * RPM)
    with pytest.raises(ParameterError, match="inverse_efficiency"):
        dataclasses.replace(ENG, inverse_efficiency=(1.0, 2.0))
    with pytest.raises(ParameterError, match="idle_speed_radps"):
        dataclasses.replace(ENG, idle_speed_radps=-1.0)
    with pytest.raises(ParameterError, match="Willans line lies above"):
        dataclasses.replace(ENG, willans_offset_gps=(1.0, 0.0, 0.0))
    with pytest.raises(ParameterError, match="negative drag"):
        dataclasses.replace(ENG, drag_coeffs_nm=(-1.0, 0.0))
    # a changed idle fuel is hit exactly
    assert dataclasses.replace(ENG, idle_fuel_gps=0.15).idle_fuel_gps == 0.15
    assert float(dataclasses.replace(ENG, idle_fuel_gps=0.15).fuel_rate_gps(900 * RPM, 0)) == (
        pytest.approx(0.15, abs=1e-12)
    )


# ---------------------------------------------------------------------------------------------
# broadcasting
# ---------------------------------------------------------------------------------------------


def small_map_engine(tmp_path) -> MapEngine:
    fuel, trq = write_map(tmp_path)
    return MapEngine.from_csv(fuel, trq)


@pytest.mark.parametrize("which", ["willans", "map"])
def test_broadcasting(which, tmp_path):
    eng = ENG if which == "willans" else small_map_engine(tmp_path)
    w0, t0 = 200.0, 60.0
    scalar = eng.fuel_rate_gps(w0, t0)
    assert np.shape(scalar) == ()
    for value in (scalar, eng.max_torque_nm(w0), eng.drag_torque_nm(w0)):
        assert np.shape(value) == () and not isinstance(value, np.ndarray)
    w = np.linspace(90.0, 400.0, 7)
    t = np.linspace(-10.0, 150.0, 5)
    assert eng.fuel_rate_gps(w, t0).shape == (7,)
    assert eng.fuel_rate_gps(w0, t).shape == (5,)
    grid = eng.fuel_rate_gps(w[:, None], t[None, :])
    assert grid.shape == (7, 5)
    for i in range(7):
        for j in range(5):
            assert grid[i, j] == pytest.approx(float(eng.fuel_rate_gps(w[i], t[j])), rel=1e-12)
    assert eng.fuel_rate_gps(np.full((2, 3, 4), w0), t0).shape == (2, 3, 4)
    assert eng.fuel_rate_gps([w0, w0], [t0, t0]).shape == (2,)
    assert float(scalar) == pytest.approx(float(eng.fuel_rate_gps([w0], [t0])[0]), rel=1e-15)
    assert eng.max_torque_nm(w[:, None] * np.ones((1, 3))).shape == (7, 3)
    assert eng.drag_torque_nm(w.reshape(7, 1)).shape == (7, 1)


def test_inputs_are_not_modified():
    w = np.array([100.0, 200.0, 600.0])
    t = np.array([-5.0, 50.0, 500.0])
    w0, t0 = w.copy(), t.copy()
    ENG.fuel_rate_gps(w, t)
    ENG.drag_torque_nm(w)
    np.testing.assert_array_equal(w, w0)
    np.testing.assert_array_equal(t, t0)


# ---------------------------------------------------------------------------------------------
# MapEngine
# ---------------------------------------------------------------------------------------------

# an excerpt of the ADVISOR export layout (FC_CI67_emis): comment line, corner header, rows
MAP_TEXT = (
    "# ADVISOR file FC_CI67_emis.m : Volkswagen 1.9L Turbo Diesel Engine f/ ORNL ; "
    "rows=speed, cols=torque\n"
    "speed_rad_s\\torque_Nm,0,50,100,150\n"
    "94.2478,0.16,0.50,0.90,1.30\n"
    "209.44,0.47,1.00,1.70,2.40\n"
    "314.159,0.91,1.70,2.60,3.40\n"
    "418.879,1.49,2.50,3.60,4.70\n"
)
TRQ_TEXT = (
    "speed_rad_s,speed_rpm,max_torque_Nm,closed_throttle_torque_Nm\n"
    "94.2478,900,100,-20\n"
    "209.44,2000,150,-50\n"
    "314.159,3000,140,-90\n"
    "418.879,4000,120,-130\n"
)
SPEEDS = np.array([94.2478, 209.44, 314.159, 418.879])
TORQUES = np.array([0.0, 50.0, 100.0, 150.0])
FUEL = np.array([
    [0.16, 0.50, 0.90, 1.30],
    [0.47, 1.00, 1.70, 2.40],
    [0.91, 1.70, 2.60, 3.40],
    [1.49, 2.50, 3.60, 4.70],
])


def write_map(tmp_path, map_text=MAP_TEXT, trq_text=TRQ_TEXT):
    fuel = tmp_path / "fuel_map_gps.csv"
    trq = tmp_path / "max_trq.csv"
    fuel.write_text(map_text, encoding="utf-8")
    trq.write_text(trq_text, encoding="utf-8")
    return fuel, trq


def test_map_engine_reads_the_advisor_layout(tmp_path):
    eng = small_map_engine(tmp_path)
    np.testing.assert_allclose(eng.speed_axis_radps, SPEEDS)
    np.testing.assert_allclose(eng.torque_axis_nm, TORQUES)
    np.testing.assert_allclose(eng.fuel_map_gps, FUEL)
    np.testing.assert_allclose(eng.full_load_torque_nm, [100, 150, 140, 120])
    np.testing.assert_allclose(eng.drag_torque_nm_curve, [20, 50, 90, 130])
    assert eng.idle_speed_radps == pytest.approx(SPEEDS[0])
    assert eng.max_speed_radps == pytest.approx(SPEEDS[-1])
    assert isinstance(eng, EngineModel)
    assert not eng.fuel_map_gps.flags.writeable


def test_map_engine_exact_at_nodes_and_linear_between(tmp_path):
    eng = small_map_engine(tmp_path)
    np.testing.assert_allclose(eng.fuel_rate_gps(SPEEDS[:, None], TORQUES[None, :]), FUEL,
                               rtol=0, atol=1e-12)
    # linear along each axis, bilinear inside a cell
    wm = 0.5 * (SPEEDS[1:] + SPEEDS[:-1])
    tm = 0.5 * (TORQUES[1:] + TORQUES[:-1])
    np.testing.assert_allclose(eng.fuel_rate_gps(SPEEDS[:, None], tm[None, :]),
                               0.5 * (FUEL[:, 1:] + FUEL[:, :-1]), atol=1e-12)
    np.testing.assert_allclose(eng.fuel_rate_gps(wm[:, None], TORQUES[None, :]),
                               0.5 * (FUEL[1:] + FUEL[:-1]), atol=1e-12)
    centre = 0.25 * (FUEL[1:, 1:] + FUEL[1:, :-1] + FUEL[:-1, 1:] + FUEL[:-1, :-1])
    np.testing.assert_allclose(eng.fuel_rate_gps(wm[:, None], tm[None, :]), centre, atol=1e-12)
    # a quarter of the way in speed, at a node in torque
    w = SPEEDS[1] + 0.25 * (SPEEDS[2] - SPEEDS[1])
    assert float(eng.fuel_rate_gps(w, 100.0)) == pytest.approx(1.70 + 0.25 * (2.60 - 1.70))


def test_map_engine_clamps_to_the_grid(tmp_path):
    eng = small_map_engine(tmp_path)
    np.testing.assert_allclose(eng.fuel_rate_gps(0.0, 50.0), 0.50)
    np.testing.assert_allclose(eng.fuel_rate_gps(1e4, 50.0), 2.50)
    np.testing.assert_allclose(eng.fuel_rate_gps(209.44, 1e4), 2.40)
    np.testing.assert_allclose(eng.fuel_rate_gps(209.44, [-100.0, 0.0]), [0.47, 0.47])
    assert eng.idle_fuel_gps == pytest.approx(0.16)


def test_map_engine_curves(tmp_path):
    eng = small_map_engine(tmp_path)
    np.testing.assert_allclose(eng.max_torque_nm(SPEEDS), [100, 150, 140, 120])
    assert float(eng.max_torque_nm(0.5 * (SPEEDS[0] + SPEEDS[1]))) == pytest.approx(125.0)
    np.testing.assert_array_equal(eng.max_torque_nm([0.0, 90.0, 420.0]), 0.0)
    assert eng.peak_torque_nm == pytest.approx(150.0)
    w = np.linspace(SPEEDS[0], SPEEDS[-1], 10001)
    assert eng.rated_power_w == pytest.approx(np.max(w * eng.max_torque_nm(w)), rel=1e-6)
    np.testing.assert_allclose(eng.drag_torque_nm(SPEEDS), [20, 50, 90, 130])
    assert float(eng.drag_torque_nm(0.0)) == 0.0
    assert float(eng.drag_torque_nm(0.5 * SPEEDS[0])) == pytest.approx(10.0)
    assert float(eng.drag_torque_nm(1e4)) == pytest.approx(130.0)


def test_map_engine_rpm_axes_scaling_and_optional_drag(tmp_path):
    map_rpm = MAP_TEXT.replace("speed_rad_s\\torque_Nm", "speed_rpm\\torque_Nm")
    for w, rpm in zip(SPEEDS, (900, 2000, 3000, 4000), strict=True):
        map_rpm = map_rpm.replace(f"\n{w:g},", f"\n{rpm},")
    trq = "speed_rpm,max_torque_Nm\n900,100\n2000,150\n3000,140\n4000,120\n"
    fuel_path, trq_path = write_map(tmp_path, map_rpm, trq)
    eng = MapEngine.from_csv(fuel_path, trq_path, torque_scale=0.5, fuel_scale=0.8,
                             idle_speed_radps=1000 * RPM)
    np.testing.assert_allclose(eng.speed_axis_radps, SPEEDS, rtol=1e-5)
    np.testing.assert_allclose(eng.torque_axis_nm, 0.5 * TORQUES)
    np.testing.assert_allclose(eng.fuel_map_gps, 0.8 * FUEL)
    np.testing.assert_allclose(eng.full_load_torque_nm, [50, 75, 70, 60])
    assert eng.idle_speed_radps == pytest.approx(1000 * RPM)
    assert float(eng.max_torque_nm(950 * RPM)) == 0.0  # below the chosen idle
    assert eng.drag_torque_nm_curve is None
    np.testing.assert_array_equal(eng.drag_torque_nm([0.0, 200.0, 400.0]), 0.0)


def test_map_engine_reproduces_a_sampled_model_at_nodes():
    w = np.linspace(ENG.idle_speed_radps, ENG.max_speed_radps, 13)
    t = np.linspace(0.0, 175.0, 11)
    grid = ENG.fuel_rate_gps(w[:, None], t[None, :])
    eng = MapEngine(w, t, grid, np.asarray(ENG.full_load_speed_radps),
                    np.asarray(ENG.full_load_torque_nm))
    np.testing.assert_allclose(eng.fuel_rate_gps(w[:, None], t[None, :]), grid, atol=1e-12)
    assert eng.rated_power_w == pytest.approx(ENG.rated_power_w)


def test_map_engine_checks_arrays():
    w, t = SPEEDS, TORQUES
    with pytest.raises(ParameterError, match="shape"):
        MapEngine(w, t, FUEL[:, :3], w, [1, 1, 1, 1])
    with pytest.raises(ParameterError, match=">= 0"):
        MapEngine(w, t, -FUEL, w, [1, 1, 1, 1])
    with pytest.raises(ParameterError, match="strictly increasing"):
        MapEngine(w[::-1], t, FUEL, w, [1, 1, 1, 1])
    with pytest.raises(ParameterError, match="cover"):
        MapEngine(w, t, FUEL, w, [1, 1, 1, 1], idle_speed_radps=50.0)


# ---------------------------------------------------------------------------------------------
# EngineMapError
# ---------------------------------------------------------------------------------------------

BAD_MAPS = {
    "empty": ("# only a comment\n", "empty file"),
    "corner": (MAP_TEXT.replace("speed_rad_s\\torque_Nm", "rows\\cols"), r":2: bad header cell"),
    "torque units": (
        MAP_TEXT.replace("speed_rad_s\\torque_Nm", "speed_rad_s\\torque_lbft"),
        r":2: bad header cell.*units",
    ),
    "speed units": (
        MAP_TEXT.replace("speed_rad_s\\torque_Nm", "speed_radps\\torque_Nm"),
        r":2: bad header cell.*rad/s or rpm",
    ),
    "one torque": ("speed_rad_s\\torque_Nm,0\n100,0.1\n200,0.2\n", r":1: header has 1 torque"),
    "header text": (MAP_TEXT.replace(",50,", ",fifty,"), r":2: column 3: expected a finite number"),
    "header order": (MAP_TEXT.replace(",50,100,", ",100,50,"), r":2: header torques must increase"),
    "text cell": (MAP_TEXT.replace("1.00,1.70", "1.00,abc"), r":4: column 4: expected a finite"),
    "nan cell": (MAP_TEXT.replace("1.00,1.70", "1.00,NaN"), r":4: column 4: .*'NaN'"),
    "inf cell": (MAP_TEXT.replace("1.00,1.70", "1.00,inf"), r":4: column 4: .*'inf'"),
    "empty cell": (MAP_TEXT.replace("1.00,1.70", "1.00,"), r":4: column 4: expected a finite"),
    "negative fuel": (MAP_TEXT.replace("1.00,1.70", "1.00,-0.1"), r":4: column 4: negative fuel"),
    "short row": (MAP_TEXT.replace("0.47,1.00,1.70,2.40", "0.47,1.00,1.70"), r":4: ragged row"),
    "long row": (MAP_TEXT.replace("1.70,2.60,3.40", "1.70,2.60,3.40,4"), r":5: ragged row"),
    "speed order": (MAP_TEXT.replace("314.159,", "200,"), r":5: speeds must increase"),
    "speed text": (MAP_TEXT.replace("314.159,", "fast,"), r":5: column 1: expected a finite"),
    "one row": ("speed_rad_s\\torque_Nm,0,10\n100,0.1,0.2\n", "1 data row"),
}
BAD_CURVES = {
    "empty": ("", "empty file"),
    "no speed": ("max_torque_Nm\n100\n150\n", r":1: bad header.*missing"),
    "no torque": ("speed_rad_s\n100\n150\n", r":1: bad header.*missing"),
    "unknown column": (
        TRQ_TEXT.replace("closed_throttle_torque_Nm", "boost_bar"), r":1: bad header.*boost_bar"
    ),
    "torque units": (TRQ_TEXT.replace("max_torque_Nm", "max_torque_lbft"), r":1: bad header"),
    "repeated": ("speed_rpm,speed_rpm,max_torque_Nm\n1,1,1\n2,2,2\n", r":1: bad header.*repeated"),
    "text cell": (TRQ_TEXT.replace(",150,", ",lots,"), r":3: column 3: expected a finite"),
    "nan cell": (TRQ_TEXT.replace(",150,", ",nan,"), r":3: column 3: .*'nan'"),
    "negative max": (TRQ_TEXT.replace(",150,", ",-150,"), r":3: column 3: negative full-load"),
    "positive drag": (TRQ_TEXT.replace(",-50", ",50"), r":3: column 4: positive closed-throttle"),
    "ragged": (TRQ_TEXT.replace(",-50\n", "\n"), r":3: ragged row"),
    "speed order": (TRQ_TEXT.replace("314.159,3000", "200,1909.86"), r":4: speed_rad_s must inc"),
    "rpm order": ("speed_rpm,max_torque_Nm\n1000,100\n900,110\n", r":3: speed_rpm must increase"),
    "rpm mismatch": (TRQ_TEXT.replace(",3000,", ",3100,"), r":4: speed_rad_s and speed_rpm"),
    "one row": ("speed_rpm,max_torque_Nm\n1000,100\n", "1 data row"),
}


@pytest.mark.parametrize("case", sorted(BAD_MAPS))
def test_bad_fuel_map_raises(case, tmp_path):
    text, message = BAD_MAPS[case]
    fuel, trq = write_map(tmp_path, map_text=text)
    with pytest.raises(EngineMapError, match=r"fuel_map_gps\.csv" + ".*" + message) as info:
        MapEngine.from_csv(fuel, trq)
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("case", sorted(BAD_CURVES))
def test_bad_full_load_curve_raises(case, tmp_path):
    text, message = BAD_CURVES[case]
    fuel, trq = write_map(tmp_path, trq_text=text)
    with pytest.raises(EngineMapError, match=r"max_trq\.csv" + ".*" + message):
        MapEngine.from_csv(fuel, trq)


@pytest.mark.parametrize("missing", ["fuel", "curve"])
def test_missing_file_raises(missing, tmp_path):
    fuel, trq = write_map(tmp_path)
    (fuel if missing == "fuel" else trq).unlink()
    name = "fuel_map_gps" if missing == "fuel" else "max_trq"
    with pytest.raises(EngineMapError, match=name + r"\.csv: file not found"):
        MapEngine.from_csv(fuel, trq)


def test_blank_lines_and_extra_comments_are_skipped(tmp_path):
    text = "# one\n# two\n\n" + MAP_TEXT.replace("\n209.44", "\n\n209.44") + "\n\n"
    fuel, trq = write_map(tmp_path, map_text=text)
    np.testing.assert_allclose(MapEngine.from_csv(fuel, trq).fuel_map_gps, FUEL)


def test_scales_must_be_positive(tmp_path):
    fuel, trq = write_map(tmp_path)
    with pytest.raises(ParameterError, match="torque_scale"):
        MapEngine.from_csv(fuel, trq, torque_scale=0.0)


# ---------------------------------------------------------------------------------------------
# properties
# ---------------------------------------------------------------------------------------------

FINITE = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(speed=FINITE, torque=FINITE)
def test_willans_fuel_non_negative_and_finite(speed, torque):
    f = ENG.fuel_rate_gps(speed, torque)
    assert np.isfinite(f) and f >= 0.0
    assert f >= ENG.fuel_rate_gps(speed, 0.0)
    d = ENG.drag_torque_nm(speed)
    assert np.isfinite(d) and d >= 0.0
    m = ENG.max_torque_nm(speed)
    assert np.isfinite(m) and m >= 0.0


MAP_FOR_PROPERTIES = MapEngine(SPEEDS, TORQUES, FUEL, SPEEDS, np.array([100.0, 150, 140, 120]),
                               np.array([20.0, 50, 90, 130]))


@settings(max_examples=300, deadline=None)
@given(speed=st.lists(FINITE, min_size=1, max_size=5), torque=FINITE)
def test_map_fuel_non_negative_and_finite(speed, torque):
    f = MAP_FOR_PROPERTIES.fuel_rate_gps(np.array(speed), torque)
    assert f.shape == (len(speed),)
    assert np.all(np.isfinite(f)) and np.all(f >= 0.0)
    assert np.all(np.isfinite(MAP_FOR_PROPERTIES.drag_torque_nm(np.array(speed))))
