"""The FASTSim cross-check (experiments/fastsim_check.py, docs/validation.md): the experiment
runs and writes its table, and the matched van's wheel and road-load energies agree with
NREL FASTSim 2.1.5 within 1 %. Needs the ``validation`` extra; skipped without it."""

from __future__ import annotations

import csv

import pytest

pytest.importorskip("fastsim")

from hev_gym.experiments import fastsim_check as fc


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("fastsim_check")
    assert fc.main(["--out", str(out)]) == 0
    with open(out / "fastsim_check.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    return out, rows, fc.compare()


def test_writes_csv_and_markdown(result):
    out, rows, runs = result
    assert {(r["cycle"], r["model"]) for r in rows} == {(r.cycle, r.model) for r in runs}
    assert len(rows) == 4 * len(fc.CYCLES)
    md = (out / "fastsim_check.md").read_text(encoding="utf-8")
    for cycle in fc.CYCLES:
        assert f"| {cycle} | FASTSim |" in md and f"| {cycle} | hev-gym matched |" in md
    assert not list(out.glob(".*tmp*"))  # atomic writes leave no temporary files


@pytest.mark.parametrize("cycle", fc.CYCLES)
def test_matched_energies_agree_within_one_percent(result, cycle):
    _, _, runs = result
    d = fc.relative_differences(runs)[(cycle, "hev-gym matched")]
    for field in ("wheel_positive_kj", "aero_kj", "rolling_kj", "road_load_kj"):
        assert abs(d[field]) <= fc.ENERGY_TOLERANCE, (field, d[field])


@pytest.mark.parametrize("cycle", fc.CYCLES)
def test_same_trace_followed(result, cycle):
    _, _, runs = result
    mine = {r.model: r for r in runs if r.cycle == cycle}
    assert mine["FASTSim"].trace_missed_s == 0.0
    assert mine["hev-gym matched"].trace_missed_s == 0.0
    assert mine["FASTSim"].distance_km == pytest.approx(mine["hev-gym"].distance_km, rel=1e-9)


@pytest.mark.parametrize("cycle", fc.CYCLES)
def test_fuel_difference_is_the_engine_model(result, cycle):
    """Same wheel work: the fuel ratio is the engine output ratio over the efficiency ratio,
    and the efficiency ratio dominates (FASTSim's curve is more efficient at part load)."""
    _, _, runs = result
    mine = {r.model: r for r in runs if r.cycle == cycle}
    ours, fs = mine["hev-gym matched"], mine["FASTSim"]
    ratio = (ours.engine_output_kj / fs.engine_output_kj) / (
        ours.mean_engine_efficiency / fs.mean_engine_efficiency
    )
    assert ours.fuel_g / fs.fuel_g == pytest.approx(ratio, rel=1e-9)
    assert abs(ours.engine_output_kj / fs.engine_output_kj - 1.0) < 0.02
    assert ours.mean_engine_efficiency < fs.mean_engine_efficiency
