"""Every reading of EMA measured against the thesis (docs/model.md, "What EMA is a fraction
of").

    python -m hev_gym.experiments.ema_readings [--out FILE] [--no-chapter-7] [--urban-cycle C]

For each value of ``control.ema_reference`` (:data:`hev_gym.plant.core.EMA_REFERENCES`): the
Appendix-A sweep's fidelity measures (:func:`hev_gym.experiments.appendix_a.fidelity`) and
Table 7.4's improvements over the conventional van from the chapter-7 Power Manager runs
(:func:`hev_gym.experiments.chapter_7.table_7_4_improvements`, about half a minute a reading).
Prints the Markdown table docs/model.md quotes (and writes it atomically to ``--out``).
``--urban-cycle ECE-15`` runs the urban tables on the official cycle instead of the thesis'
200 s profile (§6.4.2 names the "standard ECE-15"; Appendix C describes the profile).
"""

from __future__ import annotations

import argparse
from typing import Any

from hev_gym.atomic import atomic_write
from hev_gym.experiments import appendix_a, chapter_7
from hev_gym.params import replace
from hev_gym.plant.core import EMA_REFERENCES, PlantParams

TABLE_7_4_TOLERANCE_POINTS = 5.0


def _params(ref: str) -> PlantParams:
    p = PlantParams()
    return replace(p, control=replace(p.control, ema_reference=ref))


def measure(readings: tuple[str, ...] = EMA_REFERENCES, chapter_7_runs: bool = True,
            urban_cycle: str | None = None) -> dict[str, dict[str, Any]]:
    """``{reading: {"fidelity": ..., "table_7_4": [...] or None}}``."""
    cycles = dict(appendix_a.CYCLES)
    if urban_cycle is not None:
        cycles["urban"] = urban_cycle
    sweep = [r for r in appendix_a.sweep_runs(cycles) if r.group == "sweep"]
    out = {}
    for ref in readings:
        records, _ = appendix_a.run_sweep(sweep, appendix_a.study_params(_params(ref)))
        t74 = chapter_7.table_7_4_improvements(params=_params(ref)) if chapter_7_runs else None
        out[ref] = {"fidelity": appendix_a.fidelity(records), "table_7_4": t74}
    return out


def markdown(measured: dict[str, dict[str, Any]]) -> str:
    refs = list(measured)
    fid = {r: measured[r]["fidelity"] for r in refs}

    def row(label: str, cell, target: str = "–") -> list[str]:
        return [label, *[cell(fid[r], measured[r]) for r in refs], target]

    rows = []
    for key in appendix_a.CYCLES:
        rows.append(row(f"{key} cell error median / p90", lambda f, _m, k=key:
                        f"{100 * f['cell_error'][k]['median']:.1f} / "
                        f"{100 * f['cell_error'][k]['p90']:.1f} %", "median ≤ 10 %"))
        rows.append(row(f"{key} assisted cells (EMA > 0) median / p90", lambda f, _m, k=key:
                        f"{100 * f['assisted_cell_error'][k]['median']:.1f} / "
                        f"{100 * f['assisted_cell_error'][k]['p90']:.1f} %"))
        rows.append(row(f"{key} series saturating at the thesis' EMA (of 30)",
                        lambda f, _m, k=key: str(f["saturation_agrees"][k])))
    rows.append(row("first-step savings within 0.2 L/100 km (of 30)",
                    lambda f, _m: str(f["first_step_within_tolerance"]), "30"))
    rows.append(row("first-step growth 8 → 16 kW within 0.2 L/100 km (of 10)",
                    lambda f, _m: str(f["first_step_growth_within_tolerance"])))
    rows.append(row("P-2 first step 8 / 12 / 16 kW (thesis 1.02 / 1.40 / 1.90)", lambda f, _m:
                    " / ".join(f"{s['ours_l_per_100km']:.2f}" for s in f["first_step"]
                               if s["config"] == "P-2")))
    rows.append(row("Spearman 16 kW EMA 100 %, urban / highway", lambda f, _m:
                    f"{f['ranking_spearman']['urban']:.2f} / "
                    f"{f['ranking_spearman']['highway']:.2f}", "≥ 0.8"))
    if all(measured[r]["table_7_4"] for r in refs):
        rows.append(row("Table 7.4 improvements within ±5 points (of 6)", lambda _f, m: str(sum(
            abs(t["improvement_percent"] - t["thesis_improvement_percent"])
            <= TABLE_7_4_TOLERANCE_POINTS for t in m["table_7_4"])), "6"))
        for i, t in enumerate(measured[refs[0]]["table_7_4"]):
            rows.append(row(f"Table 7.4 {t['cycle']} {t['config']} improvement (thesis "
                            f"{t['thesis_improvement_percent']:g} %)", lambda _f, m, i=i:
                            f"{m['table_7_4'][i]['improvement_percent']:.1f} %"))
    return appendix_a._md_table(["measure (target)", *refs, "target"], rows) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", help="also write the Markdown table here")
    ap.add_argument("--no-chapter-7", action="store_true",
                    help="skip Table 7.4 (the chapter-7 runs)")
    ap.add_argument("--urban-cycle", help="our cycle for the urban tables (THESIS-URBAN)")
    args = ap.parse_args(argv)
    text = markdown(measure(chapter_7_runs=not args.no_chapter_7, urban_cycle=args.urban_cycle))
    print(text, end="")
    if args.out:
        atomic_write(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
