"""The Appendix-A reproduction: the sweep is complete, and the thesis' trends hold on our plant.

These are golden checks of the study's findings (README, summary.md): if a plant change breaks
one, the change must say why in the CHANGELOG and the README figures must be updated.
"""

from __future__ import annotations

import pytest

from hev_gym.experiments import appendix_a, merit
from hev_gym.thesis_data import load_thesis_table


@pytest.fixture(scope="module")
def records():
    recs, compute_s = appendix_a.run_sweep(appendix_a.sweep_runs())
    assert compute_s > 0
    return recs


@pytest.fixture(scope="module")
def checks(records):
    return {c["check"]: c for c in appendix_a.trend_checks(records)}


def test_sweep_covers_every_thesis_row(records):
    thesis = load_thesis_table("appendix_a")
    ours = {appendix_a._key(r) for r in records if r["group"] == "sweep"}
    theirs = {
        (r["config"], r["cycle"], r["mode"], float(r["em_kw"]),
         float(r["ema"] if r["mode"] == "ema" else r["gen"]))
        for r in thesis
    }
    assert len(ours) == 480
    assert ours == theirs


def test_every_run_follows_its_trace_on_the_thesis_cycles_and_audit_closes(records):
    for r in records:
        if r["cycle_name"] in ("THESIS-URBAN", "THESIS-HIGHWAY"):
            assert r["trace_missed_s"] == 0, r
        assert abs(r["audit_residual_j"]) < 1e-3  # J, over a whole cycle of ~1e7 J


@pytest.mark.parametrize(
    "name",
    [
        "urban fuel falls with EMA (every configuration and size)",
        "urban fuel falls with machine size at EMA 100 %",
        "GEN raises both fuel and delta SOC (GEN 0 -> 20 -> 60 -> 100 %)",
        "every C configuration beats every P configuration in urban fuel at EMA 100 %, 8 kW",
        "every C configuration beats every P configuration in urban fuel at EMA 100 %, 12 kW",
        "every C configuration beats every P configuration in urban fuel at EMA 100 %, 16 kW",
        "C-3 regenerates more than P-4 on THESIS-HIGHWAY (thesis: about twice the charge)",
        "C-3 regenerates more than P-4 on NEDC (thesis: about twice the charge)",
    ],
)
def test_thesis_trend_holds(checks, name):
    assert checks[name]["holds"], checks[name]["detail"]


def test_conventional_van_matches_the_chapter_7_figures_on_the_official_cycles(records):
    conv = {r["cycle"]: r["fuel_l_per_100km"] for r in records if r["group"] == "conventional"}
    assert conv["ECE-15"] == pytest.approx(8.72, rel=0.02)
    assert conv["EUDC"] == pytest.approx(6.72, rel=0.02)
    assert conv["NEDC"] == pytest.approx(7.48, rel=0.02)
    # and within 5 % of the thesis' elaborate model on its own 200 s urban profile (Table 6.4)
    assert conv["THESIS-URBAN"] == pytest.approx(11.13, rel=0.05)


def test_c3_regenerates_about_twice_p4(records):
    regen = {(r["config"], r["cycle"]): r for r in records if r["group"] == "regen"}
    for cycle in appendix_a.REGEN_CYCLES:
        ratio = regen[("C-3", cycle)]["regenerated_kj"] / regen[("P-4", cycle)]["regenerated_kj"]
        assert 1.5 < ratio < 3.0
        # P-4 brakes the front axle with friction only, so it needs much more of it
        friction = {c: regen[(c, cycle)]["friction_brake_kj"] for c in ("C-3", "P-4")}
        assert friction["P-4"] > friction["C-3"]


def test_recomputed_evaluation_chart_ranks_c3_first(records):
    sweep = [r for r in records if r["group"] == "sweep"]
    chart = merit.evaluation_chart(appendix_a._as_thesis_rows(sweep))
    best = max(chart, key=lambda r: r["points"])
    assert best["config"] == "C-3"
    assert len(chart) == 10


def test_reproduce_writes_complete_files(appendix_a_reproduction):
    out, summary = appendix_a_reproduction  # appendix_a.reproduce, through the CLI
    assert "trend checks hold" in summary
    for name in ("appendix_a.csv", "appendix_a.md", "summary.md", "summary.json"):
        assert (out / name).stat().st_size > 0
    assert not list(out.glob(".*tmp*"))  # no temporary file left behind
    md = (out / "appendix_a.md").read_text(encoding="utf-8")
    for table in [f"A.{i}" for i in range(1, 41)] + ["6.6", "6.7", "6.8", "6.9"]:
        assert f"## Table {table}:" in md
