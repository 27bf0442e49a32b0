"""Chapter 7: the fast Power Manager run equals the env stepped by the controller, the Power
Manager picks the cells the thesis' logic prescribes, and the command writes its files."""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest

from hev_gym.baselines.thesis import power_manager_table
from hev_gym.cli import main
from hev_gym.cycles import load_cycle
from hev_gym.experiments import chapter_7 as c7

#: the thesis text, which is not in the repository: the tests that read it run when
#: $HEV_GYM_THESIS names it
THESIS = Path(os.environ["HEV_GYM_THESIS"]) if os.environ.get("HEV_GYM_THESIS") else None


# ---------------------------------------------------------------------------- exactness
@pytest.mark.parametrize(
    ("config", "cycle", "table", "duration_s", "period_s", "soc_init"),
    [
        ("C-3", "THESIS-NEDC", "nedc", 86400.0, None, 1.0),  # the thesis' run, one day
        ("P-4", "THESIS-NEDC", "nedc", 86400.0, 3600.0, 0.85),
        ("P-4", "THESIS-URBAN", "urban", 8 * 3600.0, None, 1.0),
        ("C-3", "THESIS-HIGHWAY", "highway", 5 * 3600.0, 1800.0, 0.8),
    ],
)
def test_fast_run_equals_env_stepped_by_the_controller(
    config, cycle, table, duration_s, period_s, soc_init
):
    d = 600  # env decision interval: the periods are multiples of it
    fast = c7.run_power_manager(config, cycle, table, duration_s, period_s, soc_init,
                                trace_dt_s=d)
    ref = c7.run_power_manager_env(config, cycle, table, duration_s, period_s, soc_init,
                                   decision_interval_s=d)
    assert fast.cached_steps > 0  # the fast path was exercised
    assert [(t, e, g) for t, e, g in ref["decisions"]] == list(
        zip(fast.decision_time_s.tolist(), fast.ema.tolist(), fast.gen.tolist(), strict=True)
    )
    # the SOC after every env step, bit for bit
    np.testing.assert_array_equal(fast.trace_soc[1:], ref["soc"])
    m, r = fast.metrics(), ref["metrics"]
    assert m["soc_final"] == r["soc_final"]
    assert m["distance_km"] == pytest.approx(r["distance_km"], rel=1e-12)
    # fuel summed per period here, per env step there: equal to rounding
    assert m["fuel_g"] == pytest.approx(r["fuel_g"], rel=1e-12)
    assert m["battery_chemical_j"] == pytest.approx(r["battery_chemical_j"], rel=1e-9, abs=1e-3)


@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_segments_equal_the_scalar_plant_step_by_step(config):
    runner = c7.CycleRunner(config, 16.0, load_cycle("THESIS-NEDC"))
    tab = power_manager_table("nedc")
    rng = np.random.default_rng(7)
    socs = [0.6, 0.6005, runner.soc_lo, 0.75, 0.9, runner.soc_hi, 0.999, 1.0]
    for soc0 in socs:
        i, j = rng.integers(0, 4, size=2)
        ema, gen = float(tab.ema[i, j]), float(tab.gen[i, j])
        e0, steps = int(rng.integers(0, 3000)), 2500
        seg = runner.run(e0, soc0, ema, gen, steps)
        soc = soc0
        for k in range(steps):
            r = runner.fast.step(0, (e0 + k) % runner.n, soc, ema, gen)
            assert seg.fuel_g[k] == r.fuel_g and seg.chemical_j[k] == r.battery_chemical_j
            soc = r.soc_next
            assert seg.soc_next[k] == soc, (soc0, k)
        assert seg.cached_steps + seg.stepped_steps == steps
    assert runner.profile(1.0, 0.0) is not None  # the interior certificate held


def test_rint_battery_steps_every_step():
    from hev_gym.params import replace
    from hev_gym.plant.core import PlantParams

    p = PlantParams()
    p = replace(p, battery=replace(p.battery, model="rint"))
    runner = c7.CycleRunner("C-3", 16.0, load_cycle("THESIS-URBAN"), p)
    assert not runner.cacheable
    seg = runner.run(0, 0.8, 1.0, 0.0, 300)
    assert seg.cached_steps == 0 and seg.stepped_steps == 300


# ---------------------------------------------------------------------------- the logic
# Table 7.3 as printed (thesis §7.3), typed by hand: rows SOC 60-70 ... 90-100 %, columns
# fuel 3-5, 5-6, 6-8, >= 8 L/100 km; (EMA, GEN) in percent
PRINTED_7_3 = (
    ((0, 100), (0, 100), (0, 100), (0, 100)),
    ((0, 50), (0, 50), (0, 50), (0, 50)),
    ((100, 0), (100, 0), (50, 0), (50, 0)),
    ((100, 0), (100, 0), (100, 0), (100, 0)),
)
SOC_EDGES = (0.7, 0.8, 0.9)
FUEL_EDGES_7_3 = (5.0, 6.0, 8.0)


def _band(x: float, edges: tuple[float, ...]) -> int:
    return sum(x >= e for e in edges)


@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_power_manager_picks_the_cells_the_thesis_logic_prescribes(config):
    """Every decision of a run: the SOC now and the mean fuel consumption of the *previous*
    sampling period (none before the first) select the printed cell, recomputed here from
    the run's own period totals."""
    r = c7.run_power_manager(config, "THESIS-NEDC", "nedc", 3 * 86400.0, 3600.0)
    density = r.params.fuel.density_g_per_l
    for k in range(len(r.decision_time_s)):
        soc = r.soc_init if k == 0 else r.period_soc_end[k - 1]
        fuel = 0.0 if k == 0 else (
            r.period_fuel_g[k - 1] / density / (r.period_distance_m[k - 1] * 1e-3) * 100.0
        )
        assert r.decision_soc[k] == pytest.approx(soc, abs=1e-7)  # float32 observation
        assert r.decision_fuel_l_per_100km[k] == pytest.approx(fuel, rel=1e-6)
        i, j = _band(soc, SOC_EDGES), _band(fuel, FUEL_EDGES_7_3)
        assert (r.soc_band[k], r.fuel_band[k]) == (i, j)
        ema, gen = PRINTED_7_3[i][j]
        assert (r.ema[k], r.gen[k]) == (ema / 100.0, gen / 100.0)
    # the first decision at SOC 100 % with no fuel history: top row, first column
    assert (r.soc_band[0], r.fuel_band[0]) == (3, 0)
    assert r.cell_counts().sum() == len(r.decision_time_s) == 72


# ---------------------------------------------------------------------------- thesis numbers
def _thesis_lines() -> list[str]:
    if THESIS is None or not THESIS.is_file():
        pytest.skip("set HEV_GYM_THESIS to the thesis text (not shipped)")
    return THESIS.read_text(encoding="utf-8").splitlines()


def test_tables_7_5_7_6_transcription():
    lines = _thesis_lines()
    for config, table in c7.THESIS_CELL_TABLE.items():
        # the last match: the list of tables comes first
        start = [i for i, ln in enumerate(lines) if ln.startswith(f"Table {table} ")][-1]
        rows = []
        for ln in lines[start + 1 : start + 12]:
            m = re.match(r"(\d\d)% → (\d+)%\t(.*)$", ln)
            if m:
                rows.append(tuple(int(x) for x in m.group(3).split("\t")))
        assert tuple(rows[:4]) == c7.THESIS_CELL_COUNTS[config]
        assert sum(map(sum, rows[:4])) == 1728  # both tables: see docs/chapter7.md


def test_table_6_4_transcription():
    lines = _thesis_lines()
    start = [i for i, ln in enumerate(lines) if ln.startswith("Table 6.4.")][-1]
    seen = 0
    for ln in lines[start + 1 : start + 14]:
        m = re.match(r"Case (\d)\t[^\t]+\t([\d.]+)\t([-\d.]+)\t([-\d.]+)\t\(?([\d.]+)\)?", ln)
        if m:
            case = int(m.group(1))
            fuel, dsoc, d3, hours = c7.THESIS_TABLE_6_4[case]
            assert (fuel, dsoc, d3) == (float(m.group(2)), float(m.group(3)),
                                        float(m.group(4)))
            charging = "(" in ln
            assert hours == (-1 if charging else 1) * float(m.group(5))
            seen += 1
    assert seen == 9


def test_mode_schedule_study_trends():
    recs = c7.mode_schedule_study()
    cyc = {r["case"]: r for r in recs if r["segment"] == -1}
    assert sorted(cyc) == list(range(10))
    # the per-segment figures add up to the cycle's
    for case, whole in cyc.items():
        segs = [r for r in recs if r["case"] == case and r["segment"] >= 0]
        assert len(segs) == 15
        assert sum(s["fuel_g"] for s in segs) == pytest.approx(whole["fuel_g"])
        assert sum(s["delta_soc_percent"] for s in segs) == pytest.approx(
            whole["delta_soc_percent"], abs=1e-9)
    checks = {c["check"]: c for c in c7.mode_schedule_checks(recs)}
    for name, c in checks.items():
        if "sign" not in name:  # case 7's sign differs (docs/chapter7.md)
            assert c["holds"], c


# ---------------------------------------------------------------------------- the command
def test_reproduce_short_horizon_writes_every_file(tmp_path, capsys):
    rc = main(["reproduce", "chapter-7", "--out", str(tmp_path), "--hours", "2",
               "--days", "1"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "Chapter 7 reproduced in" in out
    names = {p.name for p in tmp_path.iterdir()}
    expected = {"summary.md", "summary.json", "table_7_4.csv", "cell_use.csv",
                "decisions.csv", "soc_traces.csv", "mode_schedules.csv",
                "mode_schedule_segments.csv"}
    assert expected <= names
    assert not [n for n in names if ".tmp-" in n]
    pytest.importorskip("matplotlib")
    assert {"soc_urban.png", "soc_highway.png", "soc_nedc.png"} <= names
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["hours"] == 2 and data["days"] == 1
    rows = {(r["config"], r["cycle"]): r for r in data["table_7_4"]}
    assert rows[("C-3", "nedc")]["decisions"] == 6
    assert rows[("C-3", "urban")]["thesis_fuel_l_per_100km"] == 5.17
    assert all(math.isfinite(r["fuel_l_per_100km"]) for r in data["table_7_4"])
    text = (tmp_path / "summary.md").read_text()
    assert "Table 7.4" in text and "Tables 7.5–7.6" in text and "Compute time" in text
    # Table 7.4's improvements for the default and the thesis semantics of EMA
    sem = data["table_7_4_by_semantics"]
    assert list(sem) == ["default (wheel)", "thesis semantics (rated-both)"]
    assert [len(v) for v in sem.values()] == [6, 6]
    assert sem["default (wheel)"][0]["improvement_percent"] == pytest.approx(
        rows[("C-3", "urban")]["improvement_percent"])
    assert "default and the thesis semantics of EMA" in text


@pytest.mark.parametrize("argv", [["--hours", "0"], ["--days", "-1"], ["--days", "nan"]])
def test_reproduce_bad_horizon_is_a_user_error(tmp_path, capsys, argv):
    rc = main(["reproduce", "chapter-7", "--out", str(tmp_path), *argv])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("hev-gym: error:") and err.count("\n") == 1


def test_horizon_options_only_for_chapter_7(tmp_path, capsys):
    rc = main(["reproduce", "appendix-a", "--out", str(tmp_path), "--hours", "1"])
    assert rc == 2
    assert "chapter-7" in capsys.readouterr().err


@pytest.mark.slow
def test_full_reproduction_under_a_minute(tmp_path):
    import time

    t0 = time.perf_counter()
    c7.reproduce(tmp_path, compare_semantics=False)  # the study alone is timed
    assert time.perf_counter() - t0 < 60.0
    data = json.loads((tmp_path / "summary.json").read_text())
    rows = {(r["config"], r["cycle"]): r for r in data["table_7_4"]}
    assert rows[("C-3", "nedc")]["decisions"] == 540
    # C-3's second machine beats P-4 on every cycle, as in the thesis
    for key in ("urban", "highway", "nedc"):
        assert rows[("C-3", key)]["fuel_l_per_100km"] < rows[("P-4", key)]["fuel_l_per_100km"]
