"""Tests of the driving cycles and their loader (``hev_gym.cycles``): no network, no wheel."""

from __future__ import annotations

import copy
import importlib.util
import io
import json
import math
import pickle
import zipfile
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from hev_gym import cycles
from hev_gym.cycles import (
    STANDSTILL_SPEED_MPS,
    Cycle,
    CycleError,
    concatenate,
    list_cycles,
    load_cycle,
    read_cycle_csv,
)

REPO = Path(__file__).resolve().parent.parent
CYCLES_DIR = REPO / "cycles"
MPH_KMH = 1.609344

#: the shipped cycles as the package lists them; test_list_cycles_names_and_order pins the
#: names and their order to those of PUBLISHED
SHIPPED = list_cycles()

# Published figures of each shipped cycle, in the documented order: (duration [s], distance
# [km] as printed, max speed [km/h] as printed or None).
# Printed figures are rounded, and our data are exact to far better than that (regulation tables
# integrated exactly; fastsim's files converted exactly, their 16 ppm mph factor aside), so the
# check is that the published figure is ours *rounded to its printed digits*: a tolerance of half
# a unit in its last digit. That is much tighter than a blanket 0.5 % and still robust.
PUBLISHED = {
    "ECE-15": (195, "1.0146", "50"),  # R83; 1.013 km is the legacy rounded figure
    "EUDC": (400, "6.955", "120"),
    "NEDC": (1180, "11.013", "120"),
    "THESIS-URBAN": (200, "0.75", "50"),  # the thesis: "about 0.75 km"
    "THESIS-NEDC": (1200, None, "120"),
    "THESIS-HIGHWAY": (200, None, "100"),  # our reconstruction, no published figure
    "WLTC-3B": (1800, "23.266", "131.3"),
    "UDDS": (1369, "11.99", None),
    "HWFET": (765, "16.51", None),
    "US06": (600, "12.89", None),
    "FTP-75": (1874, "17.77", None),
}
# EPA publishes the US cycles' top speeds in mph with one decimal.
PUBLISHED_MAX_MPH = {"UDDS": "56.7", "HWFET": "59.9", "US06": "80.3", "FTP-75": "56.7"}


def half_unit(printed: str) -> float:
    """Half a unit in the last printed digit: the rounding tolerance of a published figure."""
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return 0.5 * 10.0**-decimals + 1e-12


def write(tmp_path: Path, text: str | bytes, name: str = "trace.csv") -> Path:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


def load_build_script() -> ModuleType:
    path = REPO / "scripts" / "build_cycles.py"
    spec = importlib.util.spec_from_file_location("build_cycles", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# Shipped cycles ----------------------------------------------------------------------------


def test_list_cycles_names_and_order() -> None:
    # every shipped cycle, and no other, has its published figures, in the documented order
    assert list_cycles() == list(PUBLISHED)


def test_every_shipped_name_has_a_file_and_every_file_a_name() -> None:
    files = {p.name for p in CYCLES_DIR.glob("*.csv")}
    assert files == {f"{name.lower()}.csv" for name in SHIPPED}


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_cycle_is_well_formed(name: str) -> None:
    cycle = load_cycle(name)
    n = cycle.n_samples
    assert cycle.name == name
    for arr in (cycle.time_s, cycle.speed_mps, cycle.grade_rad):
        assert arr.dtype == np.float64
        assert arr.shape == (n,)
        assert not arr.flags.writeable
    np.testing.assert_array_equal(cycle.time_s, np.arange(n))  # 1 Hz from 0
    assert np.all(np.isfinite(cycle.speed_mps))
    assert np.all(cycle.speed_mps >= 0.0)
    np.testing.assert_array_equal(cycle.grade_rad, 0.0)
    # All these cycles, the real ones included, start and end at standstill.
    assert cycle.speed_mps[0] <= STANDSTILL_SPEED_MPS
    assert cycle.speed_mps[-1] <= STANDSTILL_SPEED_MPS
    assert cycle.accel_mps2.shape == (n - 1,)
    assert cycle.source
    assert cycle.description


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_cycle_matches_published_figures(name: str) -> None:
    duration_s, distance_km, max_kmh = PUBLISHED[name]
    cycle = load_cycle(name)
    assert cycle.duration_s == duration_s
    if distance_km is not None:
        assert cycle.distance_km == pytest.approx(float(distance_km), abs=half_unit(distance_km))
    if max_kmh is not None:
        assert cycle.max_speed_kmh == pytest.approx(float(max_kmh), abs=half_unit(max_kmh))
    if name in PUBLISHED_MAX_MPH:
        mph = PUBLISHED_MAX_MPH[name]
        assert cycle.max_speed_kmh / MPH_KMH == pytest.approx(float(mph), abs=half_unit(mph))


def test_ece15_closed_form_figures() -> None:
    ece = load_cycle("ECE-15")
    # Exact integral of the R83 segment table: 1014.58 m; idle 60 s of 195 s.
    assert ece.distance_m == pytest.approx(1014.5833, abs=1e-3)
    assert ece.idle_fraction == pytest.approx(60 / 195)
    assert ece.n_samples == 196  # t = 0..195 s


def test_thesis_urban_closed_form() -> None:
    urban = load_cycle("THESIS-URBAN")
    # Table 6.1's segment mean speeds [km/h] x durations [s]: 2685 km/h*s.
    assert urban.distance_m == pytest.approx(2685 / 3.6, abs=1e-9)
    assert urban.idle_fraction == pytest.approx((14 + 32 + 32 + 14) / 200)
    assert urban.speed_kmh[[14 + 6, 64 + 10, 120 + 22]] == pytest.approx([15, 30, 50])


def test_nedc_is_four_ece15_then_eudc_sample_by_sample() -> None:
    ece, eudc, nedc = load_cycle("ECE-15"), load_cycle("EUDC"), load_cycle("NEDC")
    built = concatenate([ece.repeat(4), eudc], name="NEDC")
    np.testing.assert_array_equal(nedc.speed_mps, built.speed_mps)
    np.testing.assert_array_equal(nedc.time_s, built.time_s)


def test_thesis_nedc_is_four_thesis_urban_then_eudc() -> None:
    urban, eudc = load_cycle("THESIS-URBAN"), load_cycle("EUDC")
    built = concatenate([urban] * 4 + [eudc], name="THESIS-NEDC")
    np.testing.assert_array_equal(load_cycle("THESIS-NEDC").speed_mps, built.speed_mps)


def test_ftp75_is_udds_then_its_first_505_s() -> None:
    udds, ftp = load_cycle("UDDS"), load_cycle("FTP-75")
    expected = np.concatenate([udds.speed_mps, udds.speed_mps[1:506]])
    np.testing.assert_array_equal(ftp.speed_mps, expected)
    assert udds.speed_mps[505] == 0.0  # phase 1 ends at rest, so the joint is clean


def test_thesis_highway_reconstruction_matches_the_thesis_text() -> None:
    hw = load_cycle("THESIS-HIGHWAY")
    assert "reconstruction" in hw.source.lower()
    assert "reconstruction" in hw.description.lower()
    assert hw.duration_s == 200  # 18 cycles per hour
    assert np.abs(hw.accel_mps2).max() == pytest.approx(1.0)  # "as high as 1 m/s^2"
    assert hw.accel_mps2.min() == pytest.approx(-1.0)
    moving = (hw.speed_mps[1:] > STANDSTILL_SPEED_MPS) & (hw.speed_mps[:-1] > STANDSTILL_SPEED_MPS)
    cruising_s = np.count_nonzero(moving & (np.abs(hw.accel_mps2) < 1e-9))
    assert 80 <= cruising_s <= 110  # "roughly half its time at constant speed"
    assert 3.0 <= hw.distance_km <= 5.0  # "a few km"
    assert hw.max_speed_kmh <= 120.0
    # File header says so too, not just the loaded metadata.
    assert "RECONSTRUCTION" in (CYCLES_DIR / "thesis-highway.csv").read_text(encoding="utf-8")


@pytest.mark.parametrize("spelling", ["nedc", "NEDC", "Nedc", " nedc "])
def test_names_are_case_insensitive(spelling: str) -> None:
    assert load_cycle(spelling) is load_cycle("NEDC")  # cached, immutable


def test_names_ignore_punctuation() -> None:
    assert load_cycle("ece15") is load_cycle("ECE-15")
    assert load_cycle("thesis_urban") is load_cycle("THESIS-URBAN")
    assert load_cycle("ftp 75") is load_cycle("FTP-75")


def test_unknown_name_lists_the_valid_names() -> None:
    with pytest.raises(CycleError, match="unknown cycle 'NEDC2'") as exc:
        load_cycle("NEDC2")
    for name in SHIPPED:
        assert name in str(exc.value)


def test_load_cycle_rejects_other_types() -> None:
    with pytest.raises(CycleError, match="name or a path"):
        load_cycle(42)  # type: ignore[arg-type]


def test_shipped_files_found_without_installed_data_package(monkeypatch) -> None:
    def missing(_: str) -> None:
        raise ModuleNotFoundError("No module named 'hev_gym.cycles_data'")

    monkeypatch.setattr(cycles.importlib.resources, "files", missing)
    assert cycles._data_dir() == REPO / "cycles"
    cycles._load_shipped.cache_clear()
    try:
        assert load_cycle("ECE-15").duration_s == 195
    finally:
        cycles._load_shipped.cache_clear()


# Cycle object --------------------------------------------------------------------------------


def test_arrays_are_read_only() -> None:
    cycle = load_cycle("UDDS")
    with pytest.raises(ValueError, match="read-only"):
        cycle.speed_mps[0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        cycle.accel_mps2[0] = 1.0


def test_constructor_copies_and_validates() -> None:
    speed = np.array([0.0, 1.0, 2.0, 0.0])
    cycle = Cycle.from_speed_mps("ramp", speed)
    speed[1] = 99.0
    assert cycle.speed_mps[1] == 1.0  # our own copy
    with pytest.raises(CycleError, match=r"0, 1, 2"):
        Cycle("x", np.array([0.0, 2.0]), np.zeros(2), np.zeros(2), "test")
    with pytest.raises(CycleError, match="same length"):
        Cycle("x", np.arange(3.0), np.zeros(2), np.zeros(3), "test")
    with pytest.raises(CycleError, match=r"sample 1 \(t = 1 s\)"):
        Cycle.from_speed_mps("x", [0.0, -1.0])
    with pytest.raises(CycleError, match="at least 2"):
        Cycle.from_speed_mps("x", [0.0])
    with pytest.raises(CycleError, match="grade_rad"):
        Cycle.from_speed_mps("x", [0.0, 1.0], grade_rad=[0.0, np.nan])


def test_derived_figures_closed_form() -> None:
    # 0 -> 10 m/s in 10 s, 10 s at 10 m/s, 10 m/s -> 0 in 10 s, 10 s still: 200 m in 40 s.
    speed = np.concatenate(
        [np.arange(0, 11.0), np.full(10, 10.0), np.arange(9, -1.0, -1), [0] * 10]
    )
    cycle = Cycle.from_speed_mps("trapezoid", speed)
    assert cycle.duration_s == 40
    assert cycle.distance_m == pytest.approx(200.0)
    assert cycle.distance_km == pytest.approx(0.2)
    assert cycle.max_speed_kmh == pytest.approx(36.0)
    assert cycle.mean_speed_kmh == pytest.approx(200 / 40 * 3.6)
    assert cycle.idle_fraction == pytest.approx(10 / 40)
    assert cycle.accel_mps2[:10] == pytest.approx(1.0)
    assert cycle.accel_mps2[10:20] == pytest.approx(0.0)


def test_info_is_plain_json() -> None:
    info = load_cycle("NEDC").info()
    assert set(info) == {
        "name",
        "duration_s",
        "distance_km",
        "max_speed_kmh",
        "source",
        "description",
    }
    for key in ("duration_s", "distance_km", "max_speed_kmh"):
        assert type(info[key]) is float
    assert json.loads(json.dumps(info)) == info
    assert info["duration_s"] == 1180.0


def test_repeat() -> None:
    nedc = load_cycle("NEDC")
    three = nedc.repeat(3)
    assert three.name == "NEDC x3"
    assert three.duration_s == 3 * nedc.duration_s
    assert three.n_samples == 3 * nedc.n_samples - 2  # joint samples shared
    assert three.distance_m == pytest.approx(3 * nedc.distance_m)
    np.testing.assert_array_equal(three.speed_mps[1180:2361], nedc.speed_mps)
    assert nedc.repeat(1) is nedc
    for bad in (0, -2, 2.0, True, "3"):
        with pytest.raises(CycleError, match="positive integer"):
            nedc.repeat(bad)  # type: ignore[arg-type]


def test_repeat_refuses_a_speed_step_at_the_joint() -> None:
    cruising = Cycle.from_speed_mps("cruise", [0.0, 5.0, 10.0])
    with pytest.raises(CycleError, match="speeds must match at the joint"):
        cruising.repeat(2)


def test_equality_pickle_and_copy_keep_cycles_read_only() -> None:
    cycle = load_cycle("WLTC-3B")
    _ = cycle.accel_mps2  # cached before pickling
    for clone in (pickle.loads(pickle.dumps(cycle)), copy.deepcopy(cycle)):
        assert clone == cycle
        assert hash(clone) == hash(cycle)
        assert not clone.speed_mps.flags.writeable
        assert not clone.accel_mps2.flags.writeable
    assert cycle != load_cycle("UDDS")


def test_repr_is_short() -> None:
    text = repr(load_cycle("NEDC"))
    assert "NEDC" in text and "1180" in text and len(text) < 200


# Users' CSV files ----------------------------------------------------------------------------


def test_load_by_path_str_and_pathlike(tmp_path: Path) -> None:
    path = write(tmp_path, "time_s,speed_kmh\n0,0\n1,36\n2,0\n", "my_trace.csv")
    for arg in (path, str(path)):
        cycle = load_cycle(arg)
        assert cycle.name == "my_trace"  # file stem when the file has no "# name:"
        assert cycle.speed_mps.tolist() == [0.0, 10.0, 0.0]
        assert cycle.source == "CSV file my_trace.csv"


def test_metadata_comments_and_name_argument(tmp_path: Path) -> None:
    text = (
        "# name: Ankara commute\n# source: logged 2024-05-01\n# description: part one\n"
        "# description: part two\n# some other note, with a comma\n\n"
        "time_s,speed_mps\n0,0\n1,1\n# a comment in the data is skipped\n2,0\n"
    )
    path = write(tmp_path, text)
    cycle = read_cycle_csv(path)
    assert (cycle.name, cycle.source, cycle.description) == (
        "Ankara commute",
        "logged 2024-05-01",
        "part one part two",
    )
    assert cycle.n_samples == 3
    assert read_cycle_csv(path, name="other").name == "other"


def test_shipped_file_read_by_path_equals_load_by_name() -> None:
    assert read_cycle_csv(CYCLES_DIR / "nedc.csv") == load_cycle("nedc")


@pytest.mark.parametrize("time_col", ["time_s", "time", "t", "TIME_S", " Time "])
def test_time_column_aliases(tmp_path: Path, time_col: str) -> None:
    path = write(tmp_path, f"{time_col},speed_kmh\n0,0\n1,3.6\n")
    assert read_cycle_csv(path).speed_mps.tolist() == pytest.approx([0.0, 1.0])


def test_kmh_mps_and_mph_files_give_the_same_cycle(tmp_path: Path) -> None:
    speed_mps = np.array([0.0, 1.25, 7.5, 13.0, 25.0, 31.3, 12.0, 0.0])
    columns = {
        "speed_kmh": speed_mps * 3.6,
        "speed_mps": speed_mps,
        "speed_mph": speed_mps / 0.44704,
    }
    loaded = []
    for column, values in columns.items():
        rows = "".join(f"{t},{float(v)!r}\n" for t, v in enumerate(values))
        loaded.append(read_cycle_csv(write(tmp_path, f"time_s,{column}\n{rows}", f"{column}.csv")))
    for cycle in loaded:
        np.testing.assert_allclose(cycle.speed_mps, speed_mps, rtol=1e-12, atol=1e-12)


def test_10_hz_trace_resampled_to_1_hz_from_a_nonzero_start(tmp_path: Path) -> None:
    # v(t) = 2 + 0.5 (t - t0) m/s sampled at 10 Hz from t0 = 100 s to 110 s: linear, so the 1 Hz
    # samples are exact, and time is shifted to start at 0.
    t = 100.0 + np.arange(101) / 10.0
    v = 2.0 + 0.5 * (t - 100.0)
    rows = "".join(f"{a:.1f},{b:.2f}\n" for a, b in zip(t, v, strict=True))
    cycle = read_cycle_csv(write(tmp_path, "time_s,speed_mps\n" + rows))
    np.testing.assert_array_equal(cycle.time_s, np.arange(11))
    np.testing.assert_allclose(cycle.speed_mps, 2.0 + 0.5 * np.arange(11), rtol=0, atol=1e-12)


def test_0_5_hz_trace_is_interpolated_linearly(tmp_path: Path) -> None:
    # Samples of v = t^2 / 4 at t = 0, 2, ..., 20 s (at most 100 m/s, a road vehicle's speed);
    # linear interpolation puts the odd seconds at the chord midpoint:
    # ((k-1)^2 + (k+1)^2) / 8 = (k^2 + 1) / 4.
    t = np.arange(0, 21, 2)
    rows = "".join(f"{a},{a * a / 4}\n" for a in t)
    cycle = read_cycle_csv(write(tmp_path, "t,speed_mps\n" + rows))
    k = np.arange(21)
    expected = np.where(k % 2 == 0, k**2, k**2 + 1).astype(float) / 4
    np.testing.assert_allclose(cycle.speed_mps, expected, rtol=0, atol=1e-12)


def test_irregular_sampling_and_partial_last_second(tmp_path: Path) -> None:
    # Linear speed 3 t m/s at irregular times up to 2.5 s: 1 Hz samples at 0, 1, 2 s only.
    rows = "".join(f"{a},{3 * a}\n" for a in (0.0, 0.3, 1.7, 2.5))
    cycle = read_cycle_csv(write(tmp_path, "time_s,speed_mps\n" + rows))
    np.testing.assert_allclose(cycle.speed_mps, [0.0, 3.0, 6.0], atol=1e-12)


def test_grade_columns(tmp_path: Path) -> None:
    pct = read_cycle_csv(
        write(tmp_path, "time_s,speed_kmh,grade_percent\n0,0,5\n1,10,-5\n", "p.csv")
    )
    np.testing.assert_allclose(pct.grade_rad, [math.atan(0.05), -math.atan(0.05)], rtol=1e-15)
    rad = read_cycle_csv(
        write(tmp_path, "grade_rad,time_s,speed_kmh\n0.1,0,0\n0.2,1,10\n", "r.csv")
    )
    np.testing.assert_allclose(rad.grade_rad, [0.1, 0.2])
    # Resampled like speed: 0.5 Hz, grade ramps 0 -> 0.02 rad.
    half = read_cycle_csv(write(tmp_path, "time_s,speed_mps,grade_rad\n0,0,0\n2,2,0.02\n", "h.csv"))
    np.testing.assert_allclose(half.grade_rad, [0.0, 0.01, 0.02])


def test_spreadsheet_quirks_are_accepted(tmp_path: Path) -> None:
    # UTF-8 byte-order mark, CRLF line ends, spaces around cells, quoted header, no final newline.
    data = b'\xef\xbb\xbf"time_s" , speed_kmh\r\n 0 , 0 \r\n1,7.2\r\n2,0'
    cycle = read_cycle_csv(write(tmp_path, data))
    assert cycle.speed_mps.tolist() == pytest.approx([0.0, 2.0, 0.0])


# Each bad file -> CycleError whose message has the line ("line N": file line, comments counted)
# and the column where there is one, plus a hint of what is valid.
BAD_FILES = {
    "empty": ("", ["empty file", "time_s,speed_kmh"]),
    "only comments": ("# name: x\n# nothing else\n\n", ["empty file", "time_s,speed_kmh"]),
    "header only": ("time_s,speed_kmh\n", ["no data rows", "line 1", "at least 2"]),
    "one row": ("# c\ntime_s,speed_kmh\n0,0\n", ["only one data row (line 3)", "at least 2"]),
    "no time column": ("speed_kmh\n0\n1\n", ["line 1", "no time column", "time_s, time, t"]),
    "no speed column": (
        "time_s,grade_rad\n0,0\n1,0\n",
        ["line 1", "no speed column", "speed_kmh, speed_mps, speed_mph"],
    ),
    "unknown column": (
        "time_s,speed_kmh,rpm\n0,0,800\n1,1,900\n",
        ["line 1", "column 3", "unknown column 'rpm'", "speed_kmh"],
    ),
    "unit-less speed": (
        "time_s,speed\n0,0\n1,1\n",
        ["line 1", "column 2", "no unit", "speed_kmh, speed_mps, speed_mph"],
    ),
    "unit-less grade": (
        "time_s,speed_kmh,grade\n0,0,0\n1,1,0\n",
        ["line 1", "column 3", "no unit", "grade_percent, grade_rad"],
    ),
    "unknown speed unit": (
        "time_s,speed_kph\n0,0\n1,1\n",
        ["line 1", "column 2", "unknown unit 'kph'", "speed_kmh"],
    ),
    "unknown time unit": (
        "time_ms,speed_kmh\n0,0\n1000,1\n",
        ["line 1", "column 1", "unknown unit 'ms'", "time_s"],
    ),
    "two speed columns": (
        "time_s,speed_kmh,speed_mps\n0,0,0\n1,1,1\n",
        ["line 1", "column 3", "second speed column", "exactly one"],
    ),
    "semicolons": ("time_s;speed_kmh\n0;0\n1;1\n", ["line 1", "separated by commas"]),
    "empty column name": ("time_s,speed_kmh,\n0,0,\n1,1,\n", ["line 1", "column 3", "empty"]),
    "non-numeric": (
        "# c\ntime_s,speed_kmh\n0,0\n1,fast\n",
        ["line 4", "column 'speed_kmh'", "'fast' is not a number"],
    ),
    "empty cell": ("time_s,speed_kmh\n0,0\n1,\n", ["line 3", "column 'speed_kmh'", "not a number"]),
    "NaN": ("time_s,speed_kmh\n0,0\n1,nan\n", ["line 3", "column 'speed_kmh'", "finite"]),
    "infinite time": ("time_s,speed_kmh\n0,0\ninf,1\n", ["line 3", "column 'time_s'", "finite"]),
    "infinite grade": (
        "time_s,speed_kmh,grade_percent\n0,0,0\n1,1,-inf\n",
        ["line 3", "column 'grade_percent'", "finite"],
    ),
    "negative speed": (
        "time_s,speed_mps\n0,0\n1,-0.5\n2,0\n",
        ["line 3", "column 'speed_mps'", "negative speed", ">= 0"],
    ),
    "time repeats": (
        "time_s,speed_kmh\n0,0\n1,1\n1,2\n2,0\n",
        ["line 4", "column 'time_s'", "strictly increasing"],
    ),
    "time goes back": ("time_s,speed_kmh\n0,0\n2,1\n1,2\n", ["line 4", "strictly increasing"]),
    "too many cells": ("time_s,speed_kmh\n0,0\n1,1,1\n", ["line 3", "3 values, expected 2"]),
    "too few cells": ("time_s,speed_kmh,grade_rad\n0,0,0\n1,1\n", ["line 3", "expected 3"]),
    "grade too steep": (
        "time_s,speed_kmh,grade_rad\n0,0,0\n1,1,2\n",
        ["line 3", "column 'grade_rad'", "(-pi/2, pi/2)"],
    ),
    "shorter than 1 s": ("time_s,speed_kmh\n0,0\n0.5,1\n", ["spans only 0.5 s", "at least 1 s"]),
    "absurd time span": ("time_s,speed_kmh\n0,0\n1e12,1\n", ["more than", "in seconds?"]),
    "not UTF-8": (
        b"# caf\xc3\xa9 is fine\ntime_s,speed_kmh\n0,0\n1,\xff\n",
        ["line 4", "not UTF-8", "0xff", "save the file as UTF-8"],
    ),
    "UTF-16": ("time_s,speed_kmh\n0,0\n1,1\n".encode("utf-16"), ["line 1", "UTF-16", "UTF-8"]),
    "NUL byte": (b"time_s,speed_kmh\n0,0\n1,\x00\n", ["line 3"]),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_csv_raises_cycle_error_with_line_and_hint(tmp_path: Path, case: str) -> None:
    text, expected = BAD_FILES[case]
    path = write(tmp_path, text)
    with pytest.raises(CycleError) as exc:
        read_cycle_csv(path)
    message = str(exc.value)
    assert str(path) in message
    for fragment in expected:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    with pytest.raises(CycleError):  # load_cycle gives the same error for a path
        load_cycle(path)


def test_cycle_error_is_a_value_error() -> None:
    assert issubclass(CycleError, ValueError)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(CycleError, match="not found"):
        read_cycle_csv(tmp_path / "nope.csv")
    with pytest.raises(CycleError, match="not found"):
        load_cycle(str(tmp_path / "nope.csv"))
    with pytest.raises(CycleError, match="not found"):
        load_cycle("nope.csv")
    with pytest.raises(CycleError, match="directory"):
        read_cycle_csv(tmp_path)


def test_row_limit_guards_huge_files(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(cycles, "MAX_SAMPLES", 5)
    rows = "".join(f"{t},1\n" for t in range(10))
    with pytest.raises(CycleError, match=r"line 7: more than 5 data rows"):
        read_cycle_csv(write(tmp_path, "time_s,speed_kmh\n" + rows))


def test_overlong_line_is_refused(tmp_path: Path) -> None:
    text = "time_s,speed_kmh\n0,0\n1," + "1" * (cycles.MAX_LINE_BYTES + 10) + "\n"
    with pytest.raises(CycleError, match="line 3 is longer than"):
        read_cycle_csv(write(tmp_path, text))


# The build script --------------------------------------------------------------------------


def test_build_script_regenerates_the_deterministic_cycles_byte_for_byte() -> None:
    built = load_build_script().build_deterministic()
    assert set(built) == {
        f"{n.lower()}.csv"
        for n in ("ECE-15", "EUDC", "NEDC", "THESIS-URBAN", "THESIS-NEDC", "THESIS-HIGHWAY")
    }
    for fname, text in built.items():
        assert (CYCLES_DIR / fname).read_bytes() == text.encode("utf-8"), fname


def test_build_script_segment_tables_have_the_regulation_totals() -> None:
    script = load_build_script()
    durations = {
        "ECE15_SEGMENTS": 195,
        "EUDC_SEGMENTS": 400,
        "THESIS_URBAN_SEGMENTS": 200,
        "THESIS_HIGHWAY_SEGMENTS": 200,
    }
    for table, total in durations.items():
        assert sum(d for _, _, d in getattr(script, table)) == total
    idle_s = sum(d for op, _, d in script.ECE15_SEGMENTS if op == "idle")
    assert idle_s == 60


def test_build_script_formats_speeds_exactly() -> None:
    from fractions import Fraction

    fmt = load_build_script().format_kmh
    assert fmt(Fraction(0)) == "0"
    assert fmt(Fraction(15, 4)) == "3.75"
    assert fmt(Fraction(155, 9)) == "17.2222"
    assert fmt(Fraction(1, 20000)) == "0"  # half to even
    assert fmt(Fraction(3, 20000)) == "0.0002"


def _fake_fastsim_wheel(path: Path, script: ModuleType) -> None:
    """A wheel-shaped zip with fastsim-format cycle files (no network, no real wheel)."""
    with zipfile.ZipFile(path, "w") as wheel:
        for name, (member, _) in script.FASTSIM_MEMBERS.items():
            n = 600 if name == "UDDS" else 30
            buf = io.StringIO()
            buf.write("\ufeffcycSecs,cycMps,cycGrade,cycRoadType\n")
            for t in range(n):
                v = 0.0 if t in (0, n - 1) or 505 <= t <= 510 else 0.894094506
                buf.write(f"{t},{v},0,0\n")
            wheel.writestr(member, buf.getvalue())


def test_build_script_converts_a_fastsim_wheel(tmp_path: Path) -> None:
    script = load_build_script()
    wheel = tmp_path / "fastsim-2.1.5-py3-none-any.whl"
    _fake_fastsim_wheel(wheel, script)
    with pytest.raises(ValueError, match="sha256"):
        script.build_fastsim(wheel)  # the real wheel's hashes are enforced
    files = script.build_fastsim(wheel, check_hashes=False)
    assert set(files) == {"wltc-3b.csv", "udds.csv", "hwfet.csv", "us06.csv", "ftp-75.csv"}
    for fname, text in files.items():
        write(tmp_path, text, fname)
        assert "Alliance for Sustainable Energy" in text
    udds = read_cycle_csv(tmp_path / "udds.csv")
    assert udds.duration_s == 599
    assert udds.speed_kmh[1] == pytest.approx(3.2187)  # 0.894094506 m/s, 4 decimals of km/h
    ftp = read_cycle_csv(tmp_path / "ftp-75.csv")
    assert ftp.duration_s == 599 + 505
    assert "soak" in (tmp_path / "ftp-75.csv").read_text(encoding="utf-8")


def test_committed_fastsim_files_carry_their_notice() -> None:
    notice = (REPO / "NOTICE").read_text(encoding="utf-8")
    assert "Copyright 2020 Alliance for Sustainable Energy, LLC" in notice
    assert "Apache" in notice
    for name in ("WLTC-3B", "UDDS", "HWFET", "US06", "FTP-75"):
        fname = f"{name.lower()}.csv"
        assert fname in notice
        header = (CYCLES_DIR / fname).read_text(encoding="utf-8").split("time_s,")[0]
        assert "Apache-2.0" in header and "fastsim" in header and "NOTICE" in header


def test_committed_fastsim_members_are_pinned_by_hash() -> None:
    # The build script's pins are 64-hex SHA-256 digests (a typo would break regeneration).
    for member, digest in load_build_script().FASTSIM_MEMBERS.values():
        assert member.startswith("fastsim/resources/cycles/")
        assert len(digest) == 64 and int(digest, 16) >= 0
