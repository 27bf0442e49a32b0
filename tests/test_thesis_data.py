"""The transcribed thesis tables, the merit function eq. 6.35 and the evaluation charts 6.8/6.9.

Thesis inconsistencies pinned here (see also scripts/extract_thesis_tables.py):

* Tables 6.6/6.7 print "P-2" twice; the third row is P-3 (transcribed as P-3). With that fix the
  summaries equal the 16 kW EMA 100 % / GEN 100 % rows of Appendix A exactly: no exception.
* Table A.12 prints %GEN as 1 / 3 / 5 instead of 20 / 60 / 100 (transcribed as 0.2 / 0.6 / 1).
* Table 6.9, C-2, "Highway (SOC)" is printed 3.26; eq. 6.35 on the thesis' own data gives 3.2255
  under the reading that reproduces every other cell of both charts to within 0.005, and no
  Appendix-A row is consistent with both Table 6.8's 2.35 and Table 6.9's 3.26 for that cell.
  The printed Points of that row (29.75) is the sum of the printed cells, 3.26 included.
* Table 7.4: P-4 "Fuel Efficiency" is printed 9.7 % (highway) and 17 % (NEDC) where its own fuel
  figures give 9.87 % and 16.4 %.
"""

from __future__ import annotations

import importlib.util
import itertools
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from hev_gym.thesis_data import load_thesis_table

try:
    from hev_gym.experiments import merit as merit_mod
except ImportError:  # repository on PYTHONPATH, package not installed
    from experiments import merit as merit_mod  # type: ignore[no-redef]

evaluation_chart = merit_mod.evaluation_chart
merit = merit_mod.merit

REPO = Path(__file__).resolve().parent.parent
#: the thesis text, which is not in the repository: the tests that read it run when
#: $HEV_GYM_THESIS names it
THESIS = Path(os.environ["HEV_GYM_THESIS"]) if os.environ.get("HEV_GYM_THESIS") else None
needs_thesis = pytest.mark.skipif(THESIS is None or not THESIS.is_file(),
                                  reason="set HEV_GYM_THESIS to the thesis text (not shipped)")
DATA = REPO / "hev_gym" / "thesis_data"

CONFIGS = ["P-1", "P-2", "P-3", "SP-1", "SP-2", "SP-3", "C-1", "C-2", "C-3", "P-4"]
PERF = ("urban_fuel", "urban_soc", "highway_fuel", "highway_soc")
CHART_WEIGHTS = {"6.8": ((5, 5), (5, 5)), "6.9": ((7, 3), (3, 7))}

# Measured: max |recomputed - printed| over all chart cells (printed to 2 decimals) is 0.00502
# (the appendix inputs are themselves rounded to 5 significant digits); Points 0.01003.
CELL_TOL = 0.0055
POINTS_TOL = 0.011
# The one cell the thesis' own data do not reproduce (see module docstring).
UNREPRODUCIBLE = {("6.9", "C-2", "highway_soc"): (3.26, 3.2255)}


@pytest.fixture(scope="module")
def appendix():
    return load_thesis_table("appendix_a")


@pytest.fixture(scope="module")
def summary():
    return load_thesis_table("summary_6_6_6_7")


@pytest.fixture(scope="module")
def charts():
    return load_thesis_table("evaluation_charts")


@pytest.fixture(scope="module")
def reference():
    return {r["key"]: r for r in load_thesis_table("reference_figures")}


def _row(appendix, config, cycle, mode, em_kw, action):
    key = "ema" if mode == "ema" else "gen"
    hits = [
        r for r in appendix
        if (r["config"], r["cycle"], r["mode"], r["em_kw"]) == (config, cycle, mode, em_kw)
        and r[key] == action
    ]
    assert len(hits) == 1, (config, cycle, mode, em_kw, action, hits)
    return hits[0]


# --------------------------------------------------------------------------- appendix A


def test_row_counts(appendix, summary, charts, reference):
    assert len(appendix) == 10 * 2 * (15 + 9) == 480
    assert len(summary) == 20
    assert len(charts) == 20
    assert len(reference) == 20


def test_every_block_present(appendix):
    blocks = {}
    for r in appendix:
        blocks.setdefault((r["config"], r["cycle"], r["mode"], r["em_kw"]), []).append(r)
    expected = set(itertools.product(CONFIGS, ("urban", "highway"), ("ema", "gen"), (8, 12, 16)))
    assert set(blocks) == expected
    for (_, _, mode, _), rows in blocks.items():
        if mode == "ema":
            assert [r["ema"] for r in rows] == [0.0, 0.25, 0.5, 0.75, 1.0]
            assert all(r["gen"] is None for r in rows)
        else:
            assert [r["gen"] for r in rows] == [0.2, 0.6, 1.0]
            assert all(r["ema"] is None for r in rows)
        assert all(isinstance(r["fuel_l_per_100km"], float) for r in rows)
        assert all(isinstance(r["delta_soc_fraction"], float) for r in rows)


def test_table_numbering(appendix):
    kinds = [("urban", "ema"), ("urban", "gen"), ("highway", "ema"), ("highway", "gen")]
    for r in appendix:
        n = int(r["table"].removeprefix("A."))
        assert r["config"] == CONFIGS[(n - 1) // 4]
        assert (r["cycle"], r["mode"]) == kinds[(n - 1) % 4]
    assert sorted({r["table"] for r in appendix}, key=lambda t: int(t[2:])) == [
        f"A.{n}" for n in range(1, 41)
    ]


@pytest.mark.parametrize(
    ("table", "config", "cycle", "mode", "em_kw", "action", "fuel", "dsoc"),
    [
        ("A.1", "P-1", "urban", "ema", 16, 1.0, 3.1244, -0.073036),
        ("A.1", "P-1", "urban", "ema", 8, 0.0, 6.4643, -0.0088395),
        ("A.4", "P-1", "highway", "gen", 16, 1.0, 11.521, 0.73192),
        ("A.3", "P-1", "highway", "ema", 12, 0.0, 9.0457, 0.0),
        ("A.12", "P-3", "highway", "gen", 8, 0.2, 9.7459, 0.095608),  # printed "%GEN 1"
        ("A.16", "SP-1", "highway", "gen", 12, 0.2, 9.7468, 0.095626),  # after repeated header
        ("A.27", "C-1", "highway", "ema", 12, 0.25, 8.8272, 0.1024),
        ("A.34", "C-3", "urban", "gen", 16, 1.0, 17.469, 0.22467),
        ("A.40", "P-4", "highway", "gen", 16, 0.6, 11.531, 0.30848),
    ],
)
def test_spot_values(appendix, table, config, cycle, mode, em_kw, action, fuel, dsoc):
    r = _row(appendix, config, cycle, mode, em_kw, action)
    assert r["table"] == table
    assert r["fuel_l_per_100km"] == fuel
    assert r["delta_soc_fraction"] == dsoc


def test_em_kw_on_every_row():
    # The thesis prints the EM power only on a block's first row; the CSV fills it on every row.
    text = (DATA / "appendix_a.csv").read_text(encoding="utf-8").splitlines()
    header = text[0].split(",")
    i = header.index("em_kw")
    assert all(line.split(",")[i] in ("8", "12", "16") for line in text[1:])


# --------------------------------------------------------------------------- Tables 6.6/6.7


def test_summary_tables_equal_16kw_full_action_rows(appendix, summary):
    assert [r["config"] for r in summary if r["table"] == "6.6"] == [
        "P-1", "P-2", "P-3", "P-4", "SP-1", "SP-2", "SP-3", "C-1", "C-2", "C-3"
    ]
    assert {(r["table"], r["cycle"]) for r in summary} == {("6.6", "urban"), ("6.7", "highway")}
    for s in summary:
        for mode in ("ema", "gen"):
            a = _row(appendix, s["config"], s["cycle"], mode, 16, 1.0)
            assert s[f"{mode}_fuel_l_per_100km"] == a["fuel_l_per_100km"], (s, a)
            assert s[f"{mode}_delta_soc_fraction"] == a["delta_soc_fraction"], (s, a)


def test_summary_p3_row_is_not_p2(summary):
    # The printed Table 6.6 says "P-2" on its third row too; its numbers are P-3's (Table A.9).
    rows = {r["config"]: r for r in summary if r["table"] == "6.6"}
    assert rows["P-2"]["ema_fuel_l_per_100km"] == 3.1278
    assert rows["P-3"]["ema_fuel_l_per_100km"] == 3.529
    assert rows["P-3"]["ema_delta_soc_fraction"] == -0.05452


# --------------------------------------------------------------------------- merit, eq. 6.35


def test_merit_best_and_worst():
    b = dict(fc_min=2.0, fc_max=4.0, soc_min=-0.2, soc_max=0.3)
    assert merit(2.0, 0.3, **b, w1=5, w2=5) == pytest.approx(10.0)
    assert merit(2.0, 0.3, **b, w1=7, w2=3) == pytest.approx(10.0)
    assert merit(4.0, -0.2, **b, w1=7, w2=3) == pytest.approx(0.0)
    assert merit(2.0, -0.2, **b, w1=7, w2=3) == pytest.approx(7.0)  # best fuel, worst SOC
    assert merit(4.0, 0.3, **b, w1=7, w2=3) == pytest.approx(3.0)  # worst fuel, best SOC
    assert merit(3.0, 0.05, **b, w1=5, w2=5) == pytest.approx(5.0)  # mid-points
    assert isinstance(merit(3.0, 0.05, **b, w1=5, w2=5), float)


def test_merit_exactly_as_printed():
    fc, soc = 3.1244, -0.073036
    fmin, fmax, smin, smax = 2.6954, 3.6853, -0.14164, -0.053971
    expected = 5 * (fmax - fc) / (fmax - fmin) + 5 * (1 - (smax - soc) / (smax - smin))
    assert merit(fc, soc, fmin, fmax, smin, smax, 5, 5) == pytest.approx(expected, abs=1e-12)
    assert merit(fc, soc, fmin, fmax, smin, smax, 5, 5) == pytest.approx(6.75, abs=0.005)


def test_merit_vectorised_and_scale_free():
    fc = np.array([2.0, 3.0, 4.0])
    soc = np.array([0.3, 0.05, -0.2])
    j = merit(fc, soc, 2.0, 4.0, -0.2, 0.3, 5, 5)
    assert isinstance(j, np.ndarray) and j.shape == (3,)
    np.testing.assert_allclose(j, [10.0, 5.0, 0.0])
    # ΔSOC as a fraction or in percent gives the same points.
    np.testing.assert_allclose(merit(fc, 100 * soc, 2.0, 4.0, -20.0, 30.0, 5, 5), j)
    np.testing.assert_allclose(merit(fc, soc, 2.0, 4.0, -0.2, 0.3, np.array([7, 3, 5]), 3), [
        10.0, 1.5 + 1.5, 0.0
    ])


def test_merit_degenerate_bounds():
    with pytest.raises(ValueError, match="undefined"):
        merit(3.0, 0.1, 3.0, 3.0, 0.0, 1.0, 5, 5)
    with pytest.raises(ValueError, match="undefined"):
        merit(3.0, 0.1, 2.0, 3.0, 0.1, 0.1, 5, 5)


# --------------------------------------------------------------------------- Tables 6.8/6.9


def _chart_errors(appendix, charts, table, **reading):
    w_fuel, w_soc = CHART_WEIGHTS[table]
    got = {r["config"]: r for r in evaluation_chart(appendix, w_fuel, w_soc, **reading)}
    return {
        (table, p["config"], col): got[p["config"]][col] - p[col]
        for p in charts if p["table"] == table
        for col in (*PERF, "points")
    }, got


def test_chart_weights_recorded(charts):
    for r in charts:
        w = (r["w1_fuel"], r["w2_fuel"], r["w1_soc"], r["w2_soc"])
        assert w == ((5, 5, 5, 5) if r["table"] == "6.8" else (7, 3, 3, 7))


def test_printed_points_are_sum_of_printed_columns(charts):
    cols = ("rgn_cap", "chrg_idle", "adapt", *PERF)
    for r in charts:
        assert sum(r[c] for c in cols) == pytest.approx(r["points"], abs=0.005), r


@pytest.mark.parametrize("table", ["6.8", "6.9"])
def test_evaluation_chart_reproduces_thesis(appendix, charts, table):
    errors, got = _chart_errors(appendix, charts, table)
    assert [r["config"] for r in got.values()] == CONFIGS
    printed = {r["config"]: r for r in charts if r["table"] == table}
    for (t, config, col), err in errors.items():
        if (t, config, col) in UNREPRODUCIBLE:
            thesis, ours = UNREPRODUCIBLE[(t, config, col)]
            assert printed[config][col] == thesis
            assert got[config][col] == pytest.approx(ours, abs=5e-5)
            continue
        if col == "points":
            if (t, config, "highway_soc") in UNREPRODUCIBLE:
                # Off by exactly the unreproducible cell's discrepancy (plus rounding).
                assert abs(err + 3.26 - 3.2255) <= POINTS_TOL
                continue
            assert abs(err) <= POINTS_TOL, (config, col, err)
        else:
            assert abs(err) <= CELL_TOL, (config, col, err)
    # Static columns and the Points sum.
    for config, r in got.items():
        for col in ("rgn_cap", "chrg_idle", "adapt"):
            assert r[col] == printed[config][col]
        assert r["points"] == pytest.approx(
            sum(r[c] for c in ("rgn_cap", "chrg_idle", "adapt", *PERF)), abs=1e-12
        )


def test_chart_ranking_matches_thesis(appendix, charts):
    # The thesis' conclusion: C-3 first in both charts; P-4 best of the single-EM designs in 6.8.
    for table, (w_fuel, w_soc) in CHART_WEIGHTS.items():
        got = evaluation_chart(appendix, w_fuel, w_soc)
        ours = sorted(got, key=lambda r: -r["points"])
        printed = sorted((r for r in charts if r["table"] == table), key=lambda r: -r["points"])
        assert [r["config"] for r in ours] == [r["config"] for r in printed]
        assert ours[0]["config"] == "C-3"


def test_thesis_reading_is_the_best_reading(appendix, charts):
    """Every reading in READINGS, scored by its max abs error over both charts' four columns."""
    scores = {}
    for name, reading in merit_mod.READINGS.items():
        worst = 0.0
        for table in CHART_WEIGHTS:
            errors, _ = _chart_errors(appendix, charts, table, **reading)
            worst = max(
                worst,
                max(abs(e) for k, e in errors.items()
                    if k[2] != "points" and k not in UNREPRODUCIBLE),
            )
        scores[name] = worst
    thesis = scores["16kW/max_action/selected"]
    assert thesis <= CELL_TOL
    assert merit_mod.READINGS["16kW/max_action/selected"] == merit_mod.THESIS_READING
    # Readings that reproduce the charts are the thesis reading's equivalents on this data
    # (ties resolved towards the largest action); every other reading misses by > 0.5 point.
    ok = {n for n, s in scores.items() if s <= CELL_TOL}
    assert ok == {
        f"{em}/{tie}/selected" for em in ("16kW", "allkW")
        for tie in ("max_action", "last", "worst_other")
    }
    assert all(s > 0.5 for n, s in scores.items() if n not in ok)
    # Bounds over all 480 simulations ("all simulation data", read literally) are far off.
    assert scores["16kW/max_action/pool_all"] > 4.0


def test_select_chart_inputs_are_summary_entries(appendix, summary):
    chosen = merit_mod.select_chart_inputs(appendix)
    for s in summary:
        c = chosen[s["config"]]
        fuel, soc = c[f"{s['cycle']}_fuel"], c[f"{s['cycle']}_soc"]
        assert (fuel["fuel_l_per_100km"], fuel["delta_soc_fraction"]) == (
            s["ema_fuel_l_per_100km"], s["ema_delta_soc_fraction"])
        assert (soc["fuel_l_per_100km"], soc["delta_soc_fraction"]) == (
            s["gen_fuel_l_per_100km"], s["gen_delta_soc_fraction"])


def test_evaluation_chart_custom_static_and_text_input(appendix):
    # Text values (as read by csv) and em_kw only on a block's first row are accepted.
    text_rows = []
    for r in appendix:
        d = {k: ("" if v is None else str(v)) for k, v in r.items()}
        text_rows.append(d)
    static = {c: {"rgn_cap": 0, "chrg_idle": 0, "adapt": 0} for c in CONFIGS}
    got = evaluation_chart(text_rows, static=static)
    ref = evaluation_chart(appendix)
    for a, b in zip(got, ref, strict=True):
        for col in PERF:
            assert a[col] == pytest.approx(b[col])
        assert a["points"] == pytest.approx(sum(a[c] for c in PERF))
    with pytest.raises(ValueError, match="bounds"):
        evaluation_chart(appendix, bounds="nonsense")
    with pytest.raises(ValueError, match="tie"):
        evaluation_chart(appendix, tie="nonsense")


# --------------------------------------------------------------------------- reference figures


def test_reference_figures(reference):
    expect = {
        "conventional_urban_ece_fuel": 8.72,
        "conventional_highway_fuel": 9.02,
        "conventional_nedc_fuel": 7.48,
        "conventional_nedc_urban_part_fuel": 8.78,
        "conventional_nedc_extra_urban_part_fuel": 6.72,
        "table_7_4_c3_urban_fuel": 5.17,
        "table_7_4_c3_highway_fuel": 7.36,
        "table_7_4_c3_nedc_fuel": 5.48,
        "table_7_4_p4_urban_fuel": 5.87,
        "table_7_4_p4_highway_fuel": 8.13,
        "table_7_4_p4_nedc_fuel": 6.25,
        "table_7_4_c3_urban_improvement": 41.0,
        "table_7_4_c3_highway_improvement": 18.4,
        "table_7_4_c3_nedc_improvement": 27.0,
        "table_7_4_p4_urban_improvement": 32.7,
        "table_7_4_p4_highway_improvement": 9.7,
        "table_7_4_p4_nedc_improvement": 17.0,
    }
    for key, value in expect.items():
        assert reference[key]["value"] == value, key
        assert reference[key]["source"]
        assert reference[key]["unit"] in ("L/100km", "%")


def test_table_7_4_improvements_consistent(reference):
    # Printed improvements vs (conv - hev) / conv from the printed fuel figures. Exceptions in the
    # thesis itself: P-4 highway printed 9.7 (computed 9.87), P-4 NEDC printed 17 (computed 16.4).
    exceptions = {("p4", "highway"): 9.87, ("p4", "nedc"): 16.44}
    for cfg, cyc in itertools.product(("c3", "p4"), ("urban", "highway", "nedc")):
        conv = reference[f"table_7_4_conventional_{cyc}_fuel"]["value"]
        hev = reference[f"table_7_4_{cfg}_{cyc}_fuel"]["value"]
        printed = reference[f"table_7_4_{cfg}_{cyc}_improvement"]["value"]
        computed = 100 * (conv - hev) / conv
        if (cfg, cyc) in exceptions:
            assert computed == pytest.approx(exceptions[(cfg, cyc)], abs=0.01)
            assert abs(computed - printed) > 0.1
        else:
            assert computed == pytest.approx(printed, abs=0.35)  # printed to 0-1 decimals


# --------------------------------------------------------------------------- the extraction script


def test_load_thesis_table_types():
    rows = load_thesis_table("evaluation_charts.csv")
    assert rows[0]["table"] == "6.8" and isinstance(rows[0]["table"], str)
    assert isinstance(rows[0]["points"], float)
    ref = load_thesis_table("reference_figures")
    assert all(isinstance(r["key"], str) and isinstance(r["unit"], str) for r in ref)


@needs_thesis
def test_extraction_script_reproduces_committed_csvs(tmp_path):
    spec = importlib.util.spec_from_file_location(
        "extract_thesis_tables", REPO / "scripts" / "extract_thesis_tables.py"
    )
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main([str(THESIS), "--out-dir", str(tmp_path)]) == 0
    for name in ("appendix_a", "summary_6_6_6_7", "evaluation_charts", "reference_figures"):
        assert (tmp_path / f"{name}.csv").read_bytes() == (DATA / f"{name}.csv").read_bytes()



@pytest.mark.parametrize("name", ["extract_thesis_tables", "extract_power_manager_tables"])
def test_extraction_scripts_share_one_command_line(tmp_path, capsys, monkeypatch, name):
    """Both transcriptions run the command line of ``scripts/_thesis_extract.py`` over their
    own ``_outputs``: the thesis text from the argument or $HEV_GYM_THESIS, each output written
    into ``--out-dir`` and named on stdout (runs without the thesis: a stand-in transcription)."""
    monkeypatch.setattr("sys.path", list(sys.path))  # the script puts scripts/ on it
    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.delenv("HEV_GYM_THESIS", raising=False)
    with pytest.raises(SystemExit) as exc:
        mod.main([])
    assert exc.value.code == 2
    assert "give the path of the thesis text" in capsys.readouterr().err

    read = []
    monkeypatch.setattr(mod, "_outputs", lambda lines: read.append(lines) or [
        ("a.csv", [{"x": "1", "y": "Δ"}], ["x", "y"]), ("b.csv", [], ["z"])])
    thesis = tmp_path / "thesis.txt"
    thesis.write_text("one\ntwo\n", encoding="utf-8")
    monkeypatch.setenv("HEV_GYM_THESIS", str(thesis))
    out = tmp_path / "out"
    assert mod.main(["--out-dir", str(out)]) == 0
    assert read == [["one\n", "two\n"]]
    assert (out / "a.csv").read_bytes() == "x,y\n1,Δ\n".encode()
    assert (out / "b.csv").read_bytes() == b"z\n"
    assert capsys.readouterr().out.splitlines() == [f"wrote {out / 'a.csv'} (1 rows)",
                                                    f"wrote {out / 'b.csv'} (0 rows)"]
