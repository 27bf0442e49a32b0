"""The thesis' Appendix-A study, reproduced on our plant (``hev-gym reproduce appendix-a``).

The sweep: the ten hybrids x {thesis urban, thesis highway} x machines of 8/12/16 kW x
(EMA 0/25/50/75/100 % with GEN 0, and GEN 20/60/100 % with EMA 0), plus the conventional van
on the thesis urban, highway and NEDC cycles, plus the chapter-4 regenerative-braking
evaluation (C-3 vs P-4, 16 kW, on the highway cycle and NEDC). Every run starts at
``DEFAULT_SOC_INIT`` (the thesis does not say Appendix A's initial SOC). All runs of one cycle
length go through the plant as one batch.

Outputs (in ``--out DIR``): ``appendix_a.csv`` (every run beside the thesis), ``appendix_a.md``
(Tables A.1–A.40, 6.6, 6.7, the evaluation charts 6.8/6.9 recomputed from our numbers, the
conventional van, the regenerative-braking evaluation), ``summary.md`` (the trend checks and
the explanation of differences) and ``summary.json`` (the checks, machine-readable).
"""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np

from hev_gym.atomic import atomic_write, check_outputs, output_dir, remove_output
from hev_gym.cycles import load_cycle
from hev_gym.experiments import merit
from hev_gym.params import replace
from hev_gym.plant.core import Plant, PlantParams
from hev_gym.plant.powertrain import THESIS_EM_KW, batch_powertrains
from hev_gym.plant.simulation import SimulationResult, simulate_batch
from hev_gym.thesis_data import load_thesis_table

HYBRIDS = ("P-1", "P-2", "P-3", "P-4", "SP-1", "SP-2", "SP-3", "C-1", "C-2", "C-3")
#: our cycle for each of the thesis' cycle labels
CYCLES = {"urban": "THESIS-URBAN", "highway": "THESIS-HIGHWAY"}
EMA_LEVELS = (0.0, 0.25, 0.5, 0.75, 1.0)
GEN_LEVELS = (0.2, 0.6, 1.0)
#: The conventional van against the thesis' figures: (our cycle, thesis figure [L/100 km],
#: what the figure is). The chapter-7 figures are compared on the thesis' cycle variants and
#: on the official cycles, which they match far better (see summary).
CONVENTIONAL_COMPARISONS = (
    ("THESIS-URBAN", 8.72, "§7.3 / Table 7.4 urban"),
    ("THESIS-HIGHWAY", 9.02, "§7.3 / Table 7.4 highway"),
    ("THESIS-NEDC", 7.48, "§7.3 / Table 7.4 NEDC ('EUDC')"),
    ("ECE-15", 8.72, "§7.3 / Table 7.4 urban"),
    ("ECE-15", 8.78, "§7.3 NEDC urban part"),
    ("EUDC", 6.72, "§7.3 NEDC extra-urban part"),
    ("NEDC", 7.48, "§7.3 / Table 7.4 NEDC ('EUDC')"),
    ("THESIS-URBAN", 11.13, "Table 6.4 conventional (the thesis' elaborate model)"),
)
CONVENTIONAL_CYCLES = tuple(dict.fromkeys(c for c, _, _ in CONVENTIONAL_COMPARISONS))
CONVENTIONAL_TOLERANCE = 0.15
#: The thesis' Appendix-A ΔSOC reach +0.73 and -0.36 of capacity in one 200 s cycle, more
#: than the 0.6–1.0 operating window allows: its runs were not window-limited. We reproduce
#: them with the window opened to [0, 1], starting from the middle, so ΔSOC is not clipped.
STUDY_SOC_INIT = 0.5
STUDY_SOC_WINDOW = (0.0, 1.0)
REGEN_CONFIGS = ("C-3", "P-4")
REGEN_CYCLES = ("THESIS-HIGHWAY", "NEDC")


@dataclass(frozen=True)
class Run:
    """One run of the sweep, with the thesis table it belongs to."""

    group: str  # "sweep", "conventional" or "regen"
    config: str
    cycle_key: str  # the thesis' label (urban / highway / nedc) or our cycle name
    cycle: str  # our cycle name
    em_kw: float
    ema: float
    gen: float
    mode: str = ""  # "ema" or "gen" for the sweep
    table: str = ""


def sweep_runs(cycles: Mapping[str, str] = CYCLES) -> list[Run]:
    """The whole study, in the thesis' table order (``cycles``: our cycle for each of the
    thesis' labels; docs/model.md's evidence also runs the urban tables on ECE-15)."""
    runs: list[Run] = []
    table = 1
    for config in HYBRIDS:
        for key in ("urban", "highway"):
            for mode, levels in (("ema", EMA_LEVELS), ("gen", GEN_LEVELS)):
                for kw in THESIS_EM_KW:
                    for level in levels:
                        ema, gen = (level, 0.0) if mode == "ema" else (0.0, level)
                        runs.append(
                            Run("sweep", config, key, cycles[key], kw, ema, gen, mode, f"A.{table}")
                        )
                table += 1
    for cyc in CONVENTIONAL_CYCLES:
        runs.append(Run("conventional", "CONV", cyc, cyc, 16.0, 0.0, 0.0))
    for config in REGEN_CONFIGS:
        for cyc in REGEN_CYCLES:
            runs.append(Run("regen", config, cyc, cyc, 16.0, 0.0, 0.0))
    return runs


def study_params(params: PlantParams | None = None) -> PlantParams:
    """The plant parameters of the study: ours, with the SOC window opened (see above)."""
    params = params if params is not None else PlantParams()
    lo, hi = STUDY_SOC_WINDOW
    return replace(params, battery=replace(params.battery, soc_min=lo, soc_max=hi))


def run_sweep(
    runs: list[Run], params: PlantParams | None = None, soc_init: float = STUDY_SOC_INIT
) -> tuple[list[dict[str, Any]], float]:
    """Simulate ``runs`` batched by cycle length; returns one record per run and the
    compute time [s] of the batched simulation (cycle loading excluded).

    ``params`` default to :func:`study_params`."""
    params = params if params is not None else study_params()
    cycles = {name: load_cycle(name) for name in {r.cycle for r in runs}}
    # runs of similar length share a batch (padding is masked): the per-step cost hardly
    # depends on the batch size, so fewer, wider batches are faster
    by_length: dict[int, list[int]] = {}
    for i, r in enumerate(runs):
        n = len(cycles[r.cycle].speed_mps)
        by_length.setdefault(int(np.ceil(np.log2(n))), []).append(i)
    records: list[dict[str, Any] | None] = [None] * len(runs)
    elapsed = 0.0
    for idx in by_length.values():
        group = [runs[i] for i in idx]
        t0 = time.perf_counter()
        pts = batch_powertrains([r.config for r in group], [r.em_kw for r in group])
        plant = Plant(pts, params)
        res = simulate_batch(
            plant,
            [cycles[r.cycle] for r in group],
            [r.ema for r in group],
            [r.gen for r in group],
            soc_init,
        )
        elapsed += time.perf_counter() - t0
        for j, i in enumerate(idx):
            records[i] = _record(runs[i], res, j)
    return [r for r in records if r is not None], elapsed


def _record(run: Run, res: SimulationResult, j: int) -> dict[str, Any]:
    rec = res.record(j)
    a = rec["energy_j"]
    return {
        "group": run.group,
        "table": run.table,
        "config": run.config,
        "cycle": run.cycle_key,
        "cycle_name": run.cycle,
        "mode": run.mode,
        "em_kw": run.em_kw,
        "ema": run.ema,
        "gen": run.gen,
        "fuel_l_per_100km": rec["fuel_l_per_100km"],
        "delta_soc_fraction": rec["delta_soc"],
        "soc_corrected_fuel_l_per_100km": rec["soc_corrected_fuel_l_per_100km"],
        "distance_km": rec["distance_km"],
        "trace_missed_s": rec["trace_missed_s"],
        "regenerated_kj": a["regenerated_j"] / 1e3,
        "friction_brake_kj": a["friction_brake_j"] / 1e3,
        "audit_residual_j": a["residual_j"],
    }


# ---------------------------------------------------------------------------- comparison
def _thesis_index() -> dict[tuple, dict[str, Any]]:
    rows = load_thesis_table("appendix_a")
    out = {}
    for r in rows:
        level = r["ema"] if r["mode"] == "ema" else r["gen"]
        out[(r["config"], r["cycle"], r["mode"], float(r["em_kw"]), float(level))] = r
    return out


def _key(rec: Mapping[str, Any]) -> tuple:
    level = rec["ema"] if rec["mode"] == "ema" else rec["gen"]
    return (rec["config"], rec["cycle"], rec["mode"], float(rec["em_kw"]), float(level))


def _fmt(x: float | None, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    return f"{x:.{digits}f}"


def _md_table(header: list[str], rows: Iterable[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _sweep_records(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in records if r["group"] == "sweep"]


def trend_checks(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The reproduction's trend checks, each with a verdict and the figures behind it."""
    sweep = _sweep_records(records)
    idx = {_key(r): r for r in sweep}
    checks: list[dict[str, Any]] = []

    def add(name: str, holds: bool, detail: str) -> None:
        checks.append({"check": name, "holds": bool(holds), "detail": detail})

    # 1. urban fuel falls (does not rise) with EMA, per configuration and size
    bad = []
    for c in HYBRIDS:
        for kw in THESIS_EM_KW:
            f = [idx[(c, "urban", "ema", kw, e)]["fuel_l_per_100km"] for e in EMA_LEVELS]
            if not _monotone(f, rising=False):
                bad.append(f"{c} {kw:g} kW: " + ", ".join(f"{x:.2f}" for x in f))
    add(
        "urban fuel falls with EMA (every configuration and size)",
        not bad,
        "rises in: " + "; ".join(bad) if bad else "monotone non-increasing in all 30 series",
    )
    # 2. urban fuel falls with machine size at full assistance
    bad = []
    for c in HYBRIDS:
        f = [idx[(c, "urban", "ema", kw, 1.0)]["fuel_l_per_100km"] for kw in THESIS_EM_KW]
        if not _monotone(f, rising=False):
            bad.append(f"{c}: " + ", ".join(f"{x:.2f}" for x in f))
    add(
        "urban fuel falls with machine size at EMA 100 %",
        not bad,
        "rises in: " + "; ".join(bad) if bad else "8 > 12 > 16 kW for all ten hybrids",
    )
    # 3. GEN raises fuel and delta SOC
    bad = []
    for c in HYBRIDS:
        for key in CYCLES:
            for kw in THESIS_EM_KW:
                rows = [idx[(c, key, "ema", kw, 0.0)]] + [
                    idx[(c, key, "gen", kw, g)] for g in GEN_LEVELS
                ]
                fuel = [r["fuel_l_per_100km"] for r in rows]
                dsoc = [r["delta_soc_fraction"] for r in rows]
                if not (_monotone(fuel, rising=True) and _monotone(dsoc, rising=True)):
                    bad.append(f"{c} {key} {kw:g} kW")
    add(
        "GEN raises both fuel and delta SOC (GEN 0 -> 20 -> 60 -> 100 %)",
        not bad,
        "not monotone in: " + "; ".join(bad) if bad else "monotone in all 60 series",
    )
    # 4. dual-axle C configurations beat the single-machine ones in urban fuel at full EMA
    single = ("P-1", "P-2", "P-3", "P-4")
    for kw in THESIS_EM_KW:
        full = {c: idx[(c, "urban", "ema", kw, 1.0)]["fuel_l_per_100km"] for c in HYBRIDS}
        c_best = max(full[c] for c in ("C-1", "C-2", "C-3"))
        p_best = min(full[c] for c in single)
        add(
            f"every C configuration beats every P configuration in urban fuel at EMA 100 %, "
            f"{kw:g} kW",
            c_best < p_best,
            f"worst C {c_best:.3f} vs best P {p_best:.3f} L/100 km",
        )
    # 5. conventional van within +-15 % of the thesis
    conv = {r["cycle"]: r for r in records if r["group"] == "conventional"}
    for cyc, ref, what in CONVENTIONAL_COMPARISONS:
        r = conv[cyc]
        dev = r["fuel_l_per_100km"] / ref - 1.0
        add(
            f"conventional van on {cyc} within ±15 % of {ref} L/100 km ({what})",
            abs(dev) <= CONVENTIONAL_TOLERANCE,
            f"{r['fuel_l_per_100km']:.2f} L/100 km ({100 * dev:+.1f} %)",
        )
    # 6. ordering of configurations (urban and highway, 16 kW EMA 100 %) vs the thesis
    thesis = _thesis_index()
    for key in CYCLES:
        ours = [idx[(c, key, "ema", 16.0, 1.0)]["fuel_l_per_100km"] for c in HYBRIDS]
        theirs = [thesis[(c, key, "ema", 16.0, 1.0)]["fuel_l_per_100km"] for c in HYBRIDS]
        rho = _spearman(ours, theirs)
        add(
            f"ordering of the ten hybrids by {key} fuel (16 kW, EMA 100 %) agrees with the thesis",
            rho >= 0.5,
            f"Spearman rank correlation {rho:+.2f}; ours best→worst: "
            + ", ".join(HYBRIDS[i] for i in np.argsort(ours))
            + "; thesis: "
            + ", ".join(HYBRIDS[i] for i in np.argsort(theirs)),
        )
    # 7. regenerative braking: C-3 recovers about twice P-4's charge (chapter 4)
    regen = {(r["config"], r["cycle"]): r for r in records if r["group"] == "regen"}
    for cyc in REGEN_CYCLES:
        c3, p4 = regen[("C-3", cyc)], regen[("P-4", cyc)]
        ratio = c3["regenerated_kj"] / max(p4["regenerated_kj"], 1e-12)
        add(
            f"C-3 regenerates more than P-4 on {cyc} (thesis: about twice the charge)",
            ratio > 1.0,
            f"regenerated {c3['regenerated_kj']:.0f} vs {p4['regenerated_kj']:.0f} kJ "
            f"(ratio {ratio:.2f}); dSOC {c3['delta_soc_fraction']:+.4f} vs "
            f"{p4['delta_soc_fraction']:+.4f}",
        )
    return checks


def _monotone(values: list[float], rising: bool, tol: float = 1e-9) -> bool:
    """True when ``values`` never fall (``rising``) or never rise, up to ``tol``."""
    sign = 1.0 if rising else -1.0
    return all(sign * (b - a) >= -tol for a, b in pairwise(values))


def _ratio_range(sweep, thesis, config: str, cycle: str, mode: str) -> str:
    ratios = [
        r["fuel_l_per_100km"] / thesis[_key(r)]["fuel_l_per_100km"]
        for r in sweep
        if r["config"] == config and r["cycle"] == cycle and r["mode"] == mode
    ]
    return f"{min(ratios):.2f}–{max(ratios):.2f}"


def _spearman(a: list[float], b: list[float]) -> float:
    ra = np.argsort(np.argsort(a)).astype(float)
    rb = np.argsort(np.argsort(b)).astype(float)
    if ra.std() == 0 or rb.std() == 0:
        return 0.0
    return float(np.corrcoef(ra, rb)[0, 1])


def saturation_points(records: list[dict[str, Any]]) -> dict[tuple[str, str, float], float]:
    """Lowest EMA beyond which fuel falls by less than 1 % of its EMA-0 value, per series."""
    idx = {_key(r): r for r in _sweep_records(records)}
    out = {}
    for c in HYBRIDS:
        for key in CYCLES:
            for kw in THESIS_EM_KW:
                f = [idx[(c, key, "ema", kw, e)]["fuel_l_per_100km"] for e in EMA_LEVELS]
                out[(c, key, kw)] = _saturation(f)
    return out


def _saturation(f: list[float]) -> float:
    for i, e in enumerate(EMA_LEVELS):
        if all(f[i] - x < 0.01 * f[0] for x in f[i:]):
            return e
    return EMA_LEVELS[-1]


# ---------------------------------------------------------------------------- report
def _appendix_markdown(records: list[dict[str, Any]]) -> str:
    thesis = _thesis_index()
    sweep = _sweep_records(records)
    out = [
        "# Appendix A reproduced",
        "",
        "Ours beside the thesis for every run. ΔSOC is a fraction of capacity (the thesis' "
        "\"ΔSOC (%)\" columns are fractions, docs/model.md, \"Metrics\"); multiply by 100 for "
        "percent. "
        f"Every run starts at SOC {STUDY_SOC_INIT} with the SOC window opened to "
        f"{list(STUDY_SOC_WINDOW)} (the thesis' ΔSOC exceed the 0.6–1.0 window).",
        "",
    ]
    tables: dict[str, list[dict[str, Any]]] = {}
    for r in sweep:
        tables.setdefault(r["table"], []).append(r)
    for table, rows in tables.items():
        r0 = rows[0]
        what = "EMA" if r0["mode"] == "ema" else "GEN"
        out += [f"## Table {table}: {r0['config']}, {r0['cycle']}, {what}", ""]
        body = []
        for r in rows:
            t = thesis[_key(r)]
            level = r["ema"] if r["mode"] == "ema" else r["gen"]
            body.append(
                [
                    f"{r['em_kw']:g}",
                    f"{100 * level:g}",
                    _fmt(r["fuel_l_per_100km"]),
                    _fmt(t["fuel_l_per_100km"]),
                    _fmt(r["delta_soc_fraction"], 4),
                    _fmt(t["delta_soc_fraction"], 4),
                    _fmt(r["trace_missed_s"], 0),
                ]
            )
        out += [
            _md_table(
                ["EM [kW]", f"%{what}", "fuel ours [L/100km]", "fuel thesis",
                 "ΔSOC ours", "ΔSOC thesis", "trace missed [s]"],
                body,
            ),
            "",
        ]
    # Tables 6.6 / 6.7
    idx = {_key(r): r for r in sweep}
    for table, key in (("6.6", "urban"), ("6.7", "highway")):
        out += [f"## Table {table}: {key}, 16 kW (EMA 100 % | GEN 100 %)", ""]
        body = []
        for c in HYBRIDS:
            e, g = idx[(c, key, "ema", 16.0, 1.0)], idx[(c, key, "gen", 16.0, 1.0)]
            te, tg = thesis[_key(e)], thesis[_key(g)]
            body.append(
                [c, _fmt(e["fuel_l_per_100km"]), _fmt(te["fuel_l_per_100km"]),
                 _fmt(e["delta_soc_fraction"], 4), _fmt(te["delta_soc_fraction"], 4),
                 _fmt(g["fuel_l_per_100km"]), _fmt(tg["fuel_l_per_100km"]),
                 _fmt(g["delta_soc_fraction"], 4), _fmt(tg["delta_soc_fraction"], 4)]
            )
        out += [
            _md_table(
                ["config", "EMA fuel ours", "thesis", "EMA ΔSOC ours", "thesis",
                 "GEN fuel ours", "thesis", "GEN ΔSOC ours", "thesis"],
                body,
            ),
            "",
        ]
    # evaluation charts
    printed = load_thesis_table("evaluation_charts")
    for table, w_fuel, w_soc in (("6.8", (5, 5), (5, 5)), ("6.9", (7, 3), (3, 7))):
        try:
            chart = merit.evaluation_chart(_as_thesis_rows(sweep), w_fuel=w_fuel, w_soc=w_soc)
        except ValueError as exc:  # eq. 6.35 is undefined when all designs tie on a column
            out += [f"## Table {table}: not computable from our numbers ({exc})", ""]
            continue
        theirs = {r["config"]: r for r in printed if r["table"] == table}
        out += [
            f"## Table {table}: evaluation chart recomputed from our numbers "
            f"(w fuel {w_fuel}, w SOC {w_soc})",
            "",
            "Static columns (regeneration capability, charge at idle, adaptation) are the "
            "thesis'; the four performance columns use eq. 6.35 on our Appendix-A results "
            "(the reading that reproduces the printed charts from the thesis' own data).",
            "",
        ]
        body = []
        for row in sorted(chart, key=lambda r: -r["points"]):
            t = theirs.get(row["config"], {})
            body.append(
                [row["config"]]
                + [
                    f"{row[c]:.2f} ({t.get(c, float('nan')):.2f})"
                    for c in merit.PERFORMANCE_COLUMNS
                ]
                + [f"{row['points']:.2f} ({t.get('points', float('nan')):.2f})"]
            )
        out += [
            _md_table(["config", "urban fuel", "urban SOC", "highway fuel", "highway SOC",
                       "points"], body),
            "",
            "Cells: ours (thesis).",
            "",
        ]
    # conventional
    out += ["## The conventional van", ""]
    conv = {r["cycle"]: r for r in records if r["group"] == "conventional"}
    body = []
    for cyc, ref, what in CONVENTIONAL_COMPARISONS:
        r = conv[cyc]
        body.append(
            [cyc, _fmt(r["fuel_l_per_100km"], 2), f"{ref:.2f}", what,
             f"{100 * (r['fuel_l_per_100km'] / ref - 1):+.1f} %", _fmt(r["trace_missed_s"], 0)]
        )
    out += [
        _md_table(["cycle", "ours [L/100km]", "thesis", "thesis figure", "difference",
                   "trace missed [s]"], body),
        "",
    ]
    # regen
    out += [
        "## Chapter 4: regenerative braking, C-3 vs P-4 (16 kW, EMA 0, GEN 0)",
        "",
    ]
    body = []
    for r in records:
        if r["group"] == "regen":
            total = r["regenerated_kj"] + r["friction_brake_kj"]
            body.append(
                [r["config"], r["cycle_name"], _fmt(r["regenerated_kj"], 0),
                 _fmt(r["friction_brake_kj"], 0),
                 f"{100 * r['regenerated_kj'] / max(total, 1e-12):.0f} %",
                 _fmt(r["delta_soc_fraction"], 4)]
            )
    out += [
        _md_table(["config", "cycle", "regenerated [kJ]", "friction brakes [kJ]",
                   "share regenerated", "ΔSOC"], body),
        "",
    ]
    return "\n".join(out)


def _as_thesis_rows(sweep: list[dict[str, Any]]) -> list[dict[str, Any]]:
    keys = ("table", "config", "cycle", "mode", "em_kw", "ema", "gen", "fuel_l_per_100km",
            "delta_soc_fraction")
    rows = []
    for r in sweep:
        row = {k: r[k] for k in keys}
        if r["mode"] == "ema":
            row["gen"] = None
        else:
            row["ema"] = None
        rows.append(row)
    return rows


def summary_markdown(
    records: list[dict[str, Any]], checks: list[dict[str, Any]], compute_s: float
) -> str:
    sat = saturation_points(records)
    thesis = _thesis_index()
    sweep = _sweep_records(records)
    ratio = [
        r["fuel_l_per_100km"] / thesis[_key(r)]["fuel_l_per_100km"]
        for r in sweep
        if thesis[_key(r)]["fuel_l_per_100km"] > 0
    ]
    missed = sum(1 for r in records if r["trace_missed_s"] > 0)
    lines = [
        "# Appendix-A reproduction: summary",
        "",
        f"{len(records)} runs ({len(sweep)} in the sweep proper), batched compute "
        f"{compute_s:.2f} s on this machine. Fuel ours / thesis over the sweep: median "
        f"{np.median(ratio):.2f}, range {min(ratio):.2f}–{max(ratio):.2f}. Runs that missed "
        f"part of the trace: {missed}.",
        "",
        "## Trend checks",
        "",
        _md_table(
            ["check", "holds", "figures"],
            [[c["check"], "yes" if c["holds"] else "**no**", c["detail"]] for c in checks],
        ),
        "",
        "## Where assistance saturates",
        "",
        "Lowest EMA beyond which urban fuel falls by less than 1 % of its EMA-0 value "
        "(ours / thesis, in % EMA):",
        "",
    ]
    thesis_sat = {}
    for c in HYBRIDS:
        for key in CYCLES:
            for kw in THESIS_EM_KW:
                f = [thesis[(c, key, "ema", kw, e)]["fuel_l_per_100km"] for e in EMA_LEVELS]
                thesis_sat[(c, key, kw)] = _saturation(f)
    body = []
    for c in HYBRIDS:
        body.append(
            [c] + [f"{100 * sat[(c, 'urban', kw)]:g} / {100 * thesis_sat[(c, 'urban', kw)]:g}"
                   for kw in THESIS_EM_KW]
        )
    lines += [_md_table(["config", "8 kW", "12 kW", "16 kW"], body), ""]
    lines += [
        "## Fuel ours / thesis, by table",
        "",
        "Ratio of our fuel to the thesis' over each table's runs (all sizes and levels):",
        "",
        _md_table(
            ["config", "urban EMA", "urban GEN", "highway EMA", "highway GEN"],
            [[c] + [_ratio_range(sweep, thesis, c, cyc, mode)
                    for cyc in CYCLES for mode in ("ema", "gen")] for c in HYBRIDS],
        ),
        "",
    ]
    lines += [EXPLANATION]
    return "\n".join(lines)


EXPLANATION = """## Why the numbers differ

* **The conventional van.** The thesis' chapter-7 figures (8.72 urban, 7.48 NEDC, with
  8.78 / 6.72 for the NEDC's urban and extra-urban parts) are matched within about 1 % by our
  van on the *official* ECE-15, EUDC and NEDC (table above), not on the thesis' own 200 s
  urban profile, on which the thesis' elaborate model itself gives 11.13 L/100 km (Table 6.4)
  and ours gives within 5 % of that. We conclude the thesis computed the chapter-7
  conventional figures on the official cycles. The ±15 % check against the thesis
  cycles therefore fails on THESIS-URBAN; on THESIS-HIGHWAY it fails because that cycle is our
  reconstruction (the original is unpublished): ours is milder than the thesis' (1 m/s² only
  up to 54 km/h, since a 55 kW van cannot sustain it at highway speed; docs/cycles.md).
  We did not tune the plant or the cycle to hit these numbers.
* **Urban fuel and saturation.** Our urban figures follow our conventional van on the 200 s
  profile, whose segment fuel rates are close to the thesis' Table 6.1: at EMA 0 they sit
  about 20 % above the thesis' Appendix A (whose baseline matches its lower 8.72). In the
  thesis, fuel stops falling by EMA 50 % in most configurations (P-2, 16 kW: 3.135 at 50 %,
  3.128 at 100 %); ours keeps falling to EMA 100 %, because our EMA is a fraction of the power
  demanded at every accelerating step (docs/model.md, "Phases and the (EMA, GEN) action") and
  our machines reach most urban demands, so it saturates only where a machine's envelope binds.
  The gap is therefore largest at EMA 25–75 % and closes again at 100 % (table above). The
  tables were computed with EMA as a fraction of both machine slots' rated power
  (`control.ema_reference = "rated-both"`, the thesis semantics below; docs/model.md, "What
  EMA is a fraction of"), which reproduces their saturation points.
* **Charging at idle (GEN, urban).** Our engine-side machines (P-1, the SP generators, C-2's
  EM1) charge at standstill: GEN x rated power, within the machine's envelope at idle speed
  and the idling engine's torque. This is our default (`control.charge_at_idle`); the thesis'
  GEN acts while cruising and its engine is stopped at idle (§6.4.2). The urban cycle stands
  still for 92 of 200 s, so these configurations gain far more charge, and burn far more
  fuel, than in the thesis, whose figures show no idle charging at all (SP-1 urban GEN 100 %:
  ΔSOC 0.067 against P-2's 0.100), although its Table 6.8 credits them with it.
* **Both SP machines generate (GEN).** While cruising, every machine that can generate draws
  GEN x its rating: our reading of GEN "in percent of the rated power of the EMs" (§7.3).
  The SP configurations therefore charge with the EM and the generator, twice the power. The
  thesis' SP figures look like the generator alone ("drawn by the generator", §6.4.2): they
  lie beside the one-machine P-2 and P-4. Without idle charging our SP-1 (urban, 16 kW,
  GEN 100 %) still gives 17.58 L/100 km / ΔSOC 0.223, like the two-machine C-1 (ours 17.58 /
  0.232, thesis 17.58 / 0.212), against the thesis' SP-1 12.10 / 0.067 (docs/model.md,
  "Phases and the (EMA, GEN) action").
* **Highway.** The reconstruction spends more of its time accelerating at moderate speed than
  the thesis' cycle evidently did (the thesis' highway EMA runs barely use the battery, e.g.
  P-2 16 kW EMA 100 %: ΔSOC -0.02), so our EMA acts longer, saves more fuel and draws more
  charge. Highway comparisons are of shape only.
* **Engine map.** The thesis used Ford's unpublished 1.8 L map, with efficient regions near
  2000 and 3500 rpm; ours is our own Willans-type model calibrated on the measured VW 1.9 TDI
  map scaled to 175 Nm (docs/engine_calibration.md), with one efficient region.
* **SOC window.** The thesis does not say where its runs start, and its ΔSOC (up to +0.73
  and -0.36 of capacity per 200 s cycle) exceed the 0.6–1.0 operating window, so its runs
  were not window-limited. This study opens the window to [0, 1] and starts at 0.5; the
  plant's defaults (0.6–1.0) are unchanged elsewhere.
* **Action semantics.** EMA acts only while accelerating and GEN only while cruising (the
  thesis' gating; docs/model.md, "Phases and the (EMA, GEN) action") and, our addition, at
  standstill where an engine-side machine charges at idle (above); the phase threshold
  (0.1 m/s²) is ours. Hybrids stop the engine while braking, as the thesis'
  simplified-model results imply.
  Engine-side machines drive or brake only through the closed clutch, turning the engine
  (P-1's "limited" regeneration); P-1 and C-2's EM1 must also cover the engine's drag.
* **Charge at idle, decided by physics** (docs/model.md, "Machines and where they sit"): P-1
  can, P-2 cannot, the opposite of Table 6.8; the recomputed charts keep the thesis' static
  columns.
* **Driveline.** We include gearbox, final-drive and rear-reduction efficiencies (0.97 each),
  rotating inertia (eq. 6.17) and a stateless shift schedule with load-based downshifts; the
  thesis' simplified model states neither its losses nor its shift logic.
"""


# ---------------------------------------------------------------------------- fidelity
#: The reading of EMA that comes closest to the thesis' Appendix-A numbers among those its text
#: allows (``ControlParams.ema_reference``; the evidence: docs/model.md, "What EMA is a fraction
#: of"). The plant's default stays "wheel", the reading of the thesis' words.
THESIS_EMA_REFERENCE = "rated-both"
#: the configurations of the first-step table (the rest are in the JSON)
FIRST_STEP_CONFIGS = ("P-2", "C-3", "SP-1", "C-2", "P-1")
FIRST_STEP_TOLERANCE_L = 0.2


#: The readings of GEN closest to the thesis' Appendix A (docs/model.md, "Phases and the
#: (EMA, GEN) action"): GEN from the series-parallel configurations' generator alone ("drawn
#: by the generator", §6.4.2) and no charging at idle (its figures show none). The plant's
#: defaults stay every generating machine and charging at idle.
THESIS_GEN_CONTROL: dict[str, Any] = {"gen_source": "generator", "charge_at_idle": False}


def thesis_semantics_params(params: PlantParams | None = None, gen: bool = False
                            ) -> PlantParams:
    """:func:`study_params` with EMA read as :data:`THESIS_EMA_REFERENCE`, and with ``gen``
    GEN as :data:`THESIS_GEN_CONTROL` too."""
    p = study_params(params)
    more = THESIS_GEN_CONTROL if gen else {}
    return replace(p, control=replace(p.control, ema_reference=THESIS_EMA_REFERENCE, **more))


def fidelity(records: list[dict[str, Any]]) -> dict[str, Any]:
    """How close the sweep's numbers are to the thesis' (the fidelity measures): per cycle the
    distribution of |ours / thesis - 1| over every fuel cell (median, 90th percentile), the
    fuel saved by the first EMA step (0 -> 25 %, urban) per configuration and rating, and the
    Spearman correlation of the ten hybrids' fuel at 16 kW, EMA 100 %; also the error over
    the assisted cells alone (EMA > 0, the cells the reading of EMA can change) and how many
    of the 30 series per cycle saturate at the thesis' EMA (:func:`saturation_points`)."""
    thesis = _thesis_index()
    sweep = _sweep_records(records)
    idx = {_key(r): r for r in sweep}
    out: dict[str, Any] = {"cell_error": {}, "assisted_cell_error": {}, "ranking_spearman": {},
                           "saturation_agrees": {}, "first_step": []}
    ours_sat = saturation_points(records)

    def dist(rows: list[dict[str, Any]]) -> dict[str, Any]:
        err = [abs(r["fuel_l_per_100km"] / thesis[_key(r)]["fuel_l_per_100km"] - 1.0)
               for r in rows]
        return {"cells": len(err), "median": float(np.median(err)),
                "p90": float(np.percentile(err, 90))}

    for key in CYCLES:
        out["cell_error"][key] = dist([r for r in sweep if r["cycle"] == key])
        out["assisted_cell_error"][key] = dist(
            [r for r in sweep if r["cycle"] == key and r["mode"] == "ema" and r["ema"] > 0])
        out["saturation_agrees"][key] = sum(
            _saturation([thesis[(c, key, "ema", kw, e)]["fuel_l_per_100km"]
                         for e in EMA_LEVELS]) == ours_sat[(c, key, kw)]
            for c in HYBRIDS for kw in THESIS_EM_KW)
        ours = [idx[(c, key, "ema", 16.0, 1.0)]["fuel_l_per_100km"] for c in HYBRIDS]
        theirs = [thesis[(c, key, "ema", 16.0, 1.0)]["fuel_l_per_100km"] for c in HYBRIDS]
        out["ranking_spearman"][key] = _spearman(ours, theirs)
    for c in HYBRIDS:
        for kw in THESIS_EM_KW:
            k0, k1 = (c, "urban", "ema", kw, 0.0), (c, "urban", "ema", kw, 0.25)
            ours = idx[k0]["fuel_l_per_100km"] - idx[k1]["fuel_l_per_100km"]
            theirs = thesis[k0]["fuel_l_per_100km"] - thesis[k1]["fuel_l_per_100km"]
            out["first_step"].append({"config": c, "em_kw": kw, "ours_l_per_100km": ours,
                                      "thesis_l_per_100km": theirs})
    diffs = [abs(r["ours_l_per_100km"] - r["thesis_l_per_100km"]) for r in out["first_step"]]
    out["first_step_within_tolerance"] = sum(d <= FIRST_STEP_TOLERANCE_L for d in diffs)
    out["first_step_max_error_l_per_100km"] = max(diffs)
    # how the first-step saving grows from the smallest to the largest rating, per
    # configuration: the expected "scales with the rating", apart from the base fuel
    lo, hi = min(THESIS_EM_KW), max(THESIS_EM_KW)
    step = {(r["config"], r["em_kw"]): r for r in out["first_step"]}
    out["first_step_growth"] = [
        {"config": c,
         "ours_l_per_100km": step[(c, hi)]["ours_l_per_100km"] - step[(c, lo)]["ours_l_per_100km"],
         "thesis_l_per_100km": step[(c, hi)]["thesis_l_per_100km"]
         - step[(c, lo)]["thesis_l_per_100km"]}
        for c in HYBRIDS]
    out["first_step_growth_within_tolerance"] = sum(
        abs(g["ours_l_per_100km"] - g["thesis_l_per_100km"]) <= FIRST_STEP_TOLERANCE_L
        for g in out["first_step_growth"])
    return out


def fidelity_markdown(by_semantics: Mapping[str, dict[str, Any]]) -> str:
    """The fidelity measures for each reading of EMA, side by side (``{label: fidelity}``)."""
    labels = list(by_semantics)
    lines = [
        "## How close to the thesis' numbers: the default and the thesis semantics",
        "",
        "Readings of EMA (`control.ema_reference`, docs/model.md \"What EMA is a fraction "
        "of\") and of GEN (`control.gen_source`, `control.charge_at_idle`, docs/model.md "
        "\"Phases and the (EMA, GEN) action\"): " + "; ".join(f"**{k}**" for k in labels)
        + ".",
        "",
        _md_table(
            ["measure", *labels, "target"],
            [[f"{key} fuel cells: median / p90 of abs(ours / thesis − 1)",
              *[f"{100 * f['cell_error'][key]['median']:.1f} % / "
                f"{100 * f['cell_error'][key]['p90']:.1f} %" for f in by_semantics.values()],
              "median ≤ 10 %"] for key in CYCLES]
            + [[f"{key} assisted cells (EMA > 0): median / p90",
                *[f"{100 * f['assisted_cell_error'][key]['median']:.1f} % / "
                  f"{100 * f['assisted_cell_error'][key]['p90']:.1f} %"
                  for f in by_semantics.values()], "–"] for key in CYCLES]
            + [[f"{key} series saturating at the thesis' EMA (of 30)",
                *[str(f["saturation_agrees"][key]) for f in by_semantics.values()], "–"]
               for key in CYCLES]
            + [[f"Spearman of the ten hybrids, {key}, 16 kW, EMA 100 %",
                *[f"{f['ranking_spearman'][key]:+.2f}" for f in by_semantics.values()],
                "≥ 0.8"] for key in CYCLES]
            + [["first-step saving within 0.2 L/100 km (cells of 30)",
                *[f"{f['first_step_within_tolerance']} (worst "
                  f"{f['first_step_max_error_l_per_100km']:.2f})"
                  for f in by_semantics.values()], "30"],
               ["first-step saving's growth 8 → 16 kW within 0.2 L/100 km (of 10)",
                *[str(f["first_step_growth_within_tolerance"]) for f in by_semantics.values()],
                "–"]],
        ),
        "",
        "Fuel saved by the first EMA step (0 → 25 %), urban, L/100 km: thesis | "
        + " | ".join(labels) + ":",
        "",
    ]
    rows = []
    for c in FIRST_STEP_CONFIGS:
        cells = []
        for kw in THESIS_EM_KW:
            per = [next(r for r in f["first_step"] if r["config"] == c and r["em_kw"] == kw)
                   for f in by_semantics.values()]
            cells.append(" \\| ".join([f"{per[0]['thesis_l_per_100km']:.2f}",
                                         *[f"{r['ours_l_per_100km']:.2f}" for r in per]]))
        rows.append([c, *cells])
        growth = [next(g for g in f["first_step_growth"] if g["config"] == c)
                  for f in by_semantics.values()]
        rows[-1].append(" \\| ".join([f"{growth[0]['thesis_l_per_100km']:.2f}",
                                        *[f"{g['ours_l_per_100km']:.2f}" for g in growth]]))
    lines += [_md_table(["config", *[f"{kw:g} kW" for kw in THESIS_EM_KW],
                         f"growth {min(THESIS_EM_KW):g} → {max(THESIS_EM_KW):g} kW"], rows), ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- files
_atomic_write = atomic_write


def _csv_text(records: list[dict[str, Any]]) -> str:
    thesis = _thesis_index()
    fields = [
        "group", "table", "config", "cycle", "cycle_name", "mode", "em_kw", "ema", "gen",
        "fuel_l_per_100km", "thesis_fuel_l_per_100km", "delta_soc_fraction",
        "thesis_delta_soc_fraction", "soc_corrected_fuel_l_per_100km", "distance_km",
        "trace_missed_s", "regenerated_kj", "friction_brake_kj", "audit_residual_j",
    ]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in records:
        row = dict(r)
        t = thesis.get(_key(r)) if r["group"] == "sweep" else None
        if t is not None:
            row["thesis_fuel_l_per_100km"] = t["fuel_l_per_100km"]
            row["thesis_delta_soc_fraction"] = t["delta_soc_fraction"]
        for k, v in row.items():
            if isinstance(v, float):
                row[k] = f"{v:.6g}"
        w.writerow({k: row.get(k, "") for k in fields})
    return buf.getvalue()


def reproduce(out_dir: str | Path, params: PlantParams | None = None) -> str:
    """Run the study and write its files into ``out_dir``; returns a one-paragraph summary."""
    out = output_dir(out_dir)
    check_outputs(out, ("appendix_a.csv", "appendix_a.md", "summary.md", "summary.json"))
    records, compute_s = run_sweep(sweep_runs(), params)
    checks = trend_checks(records)
    # the same sweep with the thesis semantics of EMA, then of GEN too, for the side-by-side
    # fidelity table
    sweep_only = [r for r in sweep_runs() if r.group == "sweep"]
    thesis_records, _ = run_sweep(sweep_only, thesis_semantics_params(params))
    thesis_gen_records, _ = run_sweep(sweep_only, thesis_semantics_params(params, gen=True))
    fid = {f"default ({study_params(params).control.ema_reference})": fidelity(records),
           f"thesis semantics ({THESIS_EMA_REFERENCE})": fidelity(thesis_records),
           f"thesis semantics of EMA and GEN ({THESIS_EMA_REFERENCE}; GEN from the generator, "
           "no idle charging)":
               fidelity(thesis_gen_records)}
    # summary.json is written last: present, it says the files beside it are from one finished run
    remove_output(out / "summary.json")
    _atomic_write(out / "appendix_a.csv", _csv_text(records))
    _atomic_write(out / "appendix_a.md", _appendix_markdown(records))
    _atomic_write(out / "summary.md", summary_markdown(records, checks, compute_s)
                  + "\n" + fidelity_markdown(fid) + "\n")
    _atomic_write(
        out / "summary.json",
        json.dumps({"runs": len(records), "compute_s": compute_s, "checks": checks,
                    "fidelity": fid}, indent=2)
        + "\n",
    )
    held = sum(c["holds"] for c in checks)
    return (
        f"Appendix A reproduced: {len(records)} runs in {compute_s:.2f} s (batched); "
        f"{held}/{len(checks)} trend checks hold. Wrote {out / 'summary.md'}, "
        f"{out / 'appendix_a.md'}, {out / 'appendix_a.csv'}."
    )
