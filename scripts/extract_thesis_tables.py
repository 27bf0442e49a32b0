#!/usr/bin/env python3
"""Transcribe the thesis' published numbers into machine-readable CSV files.

Usage::

    python scripts/extract_thesis_tables.py [PATH/TO/thesis.txt]

The thesis text is the first argument, else ``$HEV_GYM_THESIS``. It is not in the repository;
the CSV files written to ``hev_gym/thesis_data/`` are. Running this script must reproduce the
committed CSV files byte for byte (``git diff`` stays empty).

Outputs (all values are kept exactly as printed in the thesis, as text):

* ``appendix_a.csv`` -- every row of Tables A.1-A.40 (480 rows).
* ``summary_6_6_6_7.csv`` -- Tables 6.6 (urban) and 6.7 (highway), 16 kW machines.
* ``evaluation_charts.csv`` -- Tables 6.8 and 6.9 (the evaluation charts), with their weights.
* ``reference_figures.csv`` -- scalar figures of chapter 7 (conventional van, Table 7.4).

The "Δ SOC (%)" columns of Appendix A and Tables 6.6/6.7 are fractions of battery capacity
(docs/model.md, "Metrics": C-3, 16 kW, urban, GEN 100 % gives ≈ +22 % of Q0, printed 0.22467);
they are kept as printed and named ``delta_soc_fraction``.

Typos and inconsistencies of the thesis found while transcribing (recorded, not silently fixed):

* Appendix A captions: all forty captions name the configuration that the table number and the
  appendix ordering imply (P-1, P-2, P-3, SP-1, SP-2, SP-3, C-1, C-2, C-3, P-4, four tables each:
  urban EMA, urban GEN, highway EMA, highway GEN); the script asserts it. The typos are in the
  prose between the tables: before A.9 "related results for configuration P-2 are presented"
  (Tables A.9-A.12 are P-3); before A.25 "The related results for configuration SP-1 is presented
  in Tables A.25-A.28" (they are C-1); the SP-3 paragraph says "SP-1 has also the ability of
  regenerative braking", and the C-2 paragraph "enhances the fuel efficiency of C-1".
* Table A.12 (P-3, highway, GEN) prints its %GEN column as 1 / 3 / 5 instead of 20 / 60 / 100
  (every other GEN table prints 20 / 60 / 100; A.12's rows equal A.40's P-4 rows in fuel, so it is
  the same 20 / 60 / 100 sweep). The script maps 1, 3, 5 -> 0.2, 0.6, 1.0 for A.12 only.
* Tables A.16 and A.18 repeat their header line in the middle of the table (page break); skipped.
* Tables 6.6 and 6.7 label their third row "P-2" a second time; the row is P-3 (its numbers are
  those of Tables A.9-A.12, and the row order is that of the appendix with P-4 last). Fixed here.
* Table 6.8 / 6.9 titles say w1 = w2 = 0.5 and w1 = 0.7, w2 = 0.3; the text (eq. 6.35) says
  w1 + w2 = 10 and uses 5/5 and 7/3 (fuel columns) / 3/7 (SOC columns); the charts' 10-point column
  maxima follow from w1 + w2 = 10, which is what is recorded.
* Table 7.4's "Fuel Efficiency [%]" column against its own fuel figures, (conv - hev) / conv:
  C-3 urban 40.7 (printed 41), highway 18.4 (18.4), NEDC 26.7 (27); P-4 urban 32.7 (32.7),
  highway 9.87 (printed 9.7: should round to 9.9), NEDC 16.4 (printed 17: should round to 16).
  Kept as printed.
* Tables 6.6/6.7 equal the 16 kW EMA 100 % and GEN 100 % rows of Appendix A exactly (checked
  below; any mismatch is reported on stderr).
* The TOTAL row of Tables 6.8/6.9 (4, 1, 5, 10, 10, 10, 10, 50: the maximum points per column) is
  checked here but not written to the CSV, which holds one row per configuration.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

# the shared command line beside this file: on sys.path when run as a script, not when the
# tests load this file by its path
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _thesis_extract import Output
from _thesis_extract import main as _main

# Appendix ordering: four tables per configuration, in this order.
APPENDIX_CONFIGS = ["P-1", "P-2", "P-3", "SP-1", "SP-2", "SP-3", "C-1", "C-2", "C-3", "P-4"]
APPENDIX_KINDS = [("urban", "ema"), ("urban", "gen"), ("highway", "ema"), ("highway", "gen")]
EM_KW = (8, 12, 16)
EMA_PCT = (0, 25, 50, 75, 100)
GEN_PCT = (20, 60, 100)
# Table A.12 prints %GEN as 1 / 3 / 5 (typo); the sweep is 20 / 60 / 100 like every other table.
A12_PRINTED_GEN = {"1": 20, "3": 60, "5": 100}

# Tables 6.6/6.7 print "P-2" twice; the third row is P-3 (numbers of Tables A.9-A.12).
SUMMARY_CONFIGS = [*APPENDIX_CONFIGS[:3], "P-4", *APPENDIX_CONFIGS[3:9]]
CHART_CONFIGS = APPENDIX_CONFIGS  # Tables 6.8/6.9 order: P-1..C-3, then P-4.
CHART_WEIGHTS = {  # (w1_fuel, w2_fuel, w1_soc, w2_soc), section 6.4.2 after eq. 6.35
    "6.8": (5, 5, 5, 5),
    "6.9": (7, 3, 3, 7),
}

APPENDIX_COLUMNS = [
    "table", "config", "cycle", "mode", "em_kw", "ema", "gen",
    "fuel_l_per_100km", "delta_soc_fraction",
]
SUMMARY_COLUMNS = [
    "table", "cycle", "config", "ema_fuel_l_per_100km", "ema_delta_soc_fraction",
    "gen_fuel_l_per_100km", "gen_delta_soc_fraction",
]
CHART_COLUMNS = [
    "table", "config", "rgn_cap", "chrg_idle", "adapt", "urban_fuel", "urban_soc",
    "highway_fuel", "highway_soc", "points", "w1_fuel", "w2_fuel", "w1_soc", "w2_soc",
]
REFERENCE_COLUMNS = ["key", "value", "unit", "source"]

NUMBER = r"-?\d+(?:\.\d+)?"


def _fraction(pct: int) -> str:
    """Percent (integer) -> fraction as short text: 25 -> '0.25', 100 -> '1'."""
    return f"{pct / 100:g}"


def _section(lines: list[str], start: str, stop: str) -> list[str]:
    """Lines from the first line equal to ``start`` (stripped) up to the line equal to ``stop``."""
    stripped = [ln.strip() for ln in lines]
    i = stripped.index(start)
    j = stripped.index(stop, i + 1)
    return lines[i:j]


def _block_after(lines: list[str], caption_prefix: str) -> list[list[str]]:
    """Tab-split data rows following the body caption starting with ``caption_prefix``.

    The caption is the one in the body (not the list of tables, whose lines end in page numbers).
    Rows are taken until the first blank line after the first data row.
    """
    starts = [
        i for i, ln in enumerate(lines)
        if ln.startswith(caption_prefix) and not re.search(r"\.{3,}|\t\d+\s*$", ln)
    ]
    if len(starts) != 1:
        raise ValueError(f"expected one body caption {caption_prefix!r}, found {len(starts)}")
    rows: list[list[str]] = []
    for ln in lines[starts[0] + 1:]:
        if not ln.strip():
            if rows:
                break
            continue
        rows.append([c.strip() for c in ln.rstrip("\n").split("\t")])
    return rows


def parse_appendix_a(lines: list[str]) -> list[dict[str, str]]:
    appendix = _section(lines, "APPENDIX A", "APPENDIX B")
    caption_re = re.compile(r"^Table A\.(\d+) (.*)$")
    tables: list[tuple[int, str, list[list[str]]]] = []
    current: list[list[str]] | None = None
    for raw in appendix:
        ln = raw.rstrip("\n")
        m = caption_re.match(ln.strip())
        if m:
            current = []
            tables.append((int(m.group(1)), m.group(2), current))
            continue
        if current is None:
            continue
        cells = [c.strip() for c in ln.split("\t")]
        if len(cells) >= 3 and all(re.fullmatch(NUMBER, c) for c in cells[-3:]):
            if len(cells) == 4 and cells[0] == "":
                cells = cells[1:]
            if len(cells) == 3:
                current.append(["", *cells])
            elif len(cells) == 4 and re.fullmatch(r"\d+", cells[0]):
                current.append(cells)
            else:
                raise ValueError(f"unexpected data line in appendix: {ln!r}")
        elif ln.strip() and current and not ln.lstrip().startswith(("EM ", "EM\t")):
            # Prose after a table: stop collecting until the next caption.
            current = None
    assert [t[0] for t in tables] == list(range(1, 41)), [t[0] for t in tables]

    out: list[dict[str, str]] = []
    for number, caption, rows in tables:
        config = APPENDIX_CONFIGS[(number - 1) // 4]
        cycle, mode = APPENDIX_KINDS[(number - 1) % 4]
        # The caption must agree with the table number and ordering.
        m = re.search(r"config(?:uration|\.)\s+([A-Z]+-\d)", caption)
        assert m and m.group(1) == config, (number, caption)
        assert cycle in caption.lower(), (number, caption)
        if mode == "ema":
            assert "with EMA" in caption, (number, caption)
        else:
            assert caption.startswith("Generator mode operation"), (number, caption)
        pcts = EMA_PCT if mode == "ema" else GEN_PCT
        assert len(rows) == len(EM_KW) * len(pcts), (number, len(rows))
        em_kw = ""
        for k, (em, pct, fuel, dsoc) in enumerate(rows):
            if k % len(pcts) == 0:
                # EM power is printed only on the first row of each block.
                assert em == str(EM_KW[k // len(pcts)]), (number, k, em)
                em_kw = em
            else:
                assert em == "", (number, k, em)
            expected_pct = pcts[k % len(pcts)]
            if number == 12:
                printed = A12_PRINTED_GEN[pct]
            else:
                printed = int(pct)
            assert printed == expected_pct, (number, k, pct)
            out.append({
                "table": f"A.{number}",
                "config": config,
                "cycle": cycle,
                "mode": mode,
                "em_kw": em_kw,
                "ema": _fraction(expected_pct) if mode == "ema" else "",
                "gen": _fraction(expected_pct) if mode == "gen" else "",
                "fuel_l_per_100km": fuel,
                "delta_soc_fraction": dsoc,
            })
    assert len(out) == 10 * 2 * (15 + 9) == 480, len(out)
    return out


def parse_summaries(lines: list[str]) -> list[dict[str, str]]:
    out: list[dict[str, str]] = []
    for table, cycle, caption in (
        ("6.6", "urban", "Table 6.6 Critical results related with urban cruising."),
        ("6.7", "highway", "Table 6.7 Critical results related with highway cruising."),
    ):
        rows = _block_after(lines, caption)
        assert rows[0][0] == "Config.", rows[0]
        rows = rows[1:]
        printed = [r[0] for r in rows]
        # Printed: P-1, P-2, P-2 (sic, = P-3), P-4, SP-1, ..., C-3.
        assert printed == ["P-1", "P-2", "P-2", "P-4", "SP-1", "SP-2", "SP-3", "C-1", "C-2",
                           "C-3"], printed
        for config, r in zip(SUMMARY_CONFIGS, rows, strict=True):
            assert len(r) == 5 and all(re.fullmatch(NUMBER, c) for c in r[1:]), r
            out.append({
                "table": table,
                "cycle": cycle,
                "config": config,
                "ema_fuel_l_per_100km": r[1],
                "ema_delta_soc_fraction": r[2],
                "gen_fuel_l_per_100km": r[3],
                "gen_delta_soc_fraction": r[4],
            })
    assert len(out) == 20
    return out


def parse_charts(lines: list[str]) -> list[dict[str, str]]:
    out: list[dict[str, str]] = []
    for table, caption in (
        ("6.8", "Table 6.8 Hybrid Ford Connect Evaluation Chart"),
        ("6.9", "Table 6.9 Hybrid Ford Connect Evaluation Chart"),
    ):
        rows = _block_after(lines, caption)
        assert rows[0][0] == "Config.", rows[0]
        body, total = rows[1:-1], rows[-1]
        assert total == ["TOTAL", "4", "1", "5", "10", "10", "10", "10", "50"], total
        assert [r[0] for r in body] == CHART_CONFIGS, [r[0] for r in body]
        w = CHART_WEIGHTS[table]
        for r in body:
            assert len(r) == 9 and all(re.fullmatch(NUMBER, c) for c in r[1:]), r
            out.append(dict(zip(CHART_COLUMNS, [table, *r, *map(str, w)], strict=True)))
    assert len(out) == 20
    return out


def parse_reference(lines: list[str]) -> list[dict[str, str]]:
    text = "".join(lines)
    out: list[dict[str, str]] = []

    def add(key: str, value: str, unit: str, source: str) -> None:
        out.append({"key": key, "value": value, "unit": unit, "source": source})

    # §7.3: "mean fuel consumption of the conventional vehicle is as follows: - 8.72 [l/100km] for
    # ECE-15 cycle, - 9.02 [l/100km] for highway cycle and - 7.48 [l/100km] for EUDC".
    m = re.search(
        r"mean fuel consumption of the conventional vehicle is as follows:\s*"
        rf"- ({NUMBER}) \[l/100km\] for ECE-15 cycle,\s*"
        rf"- ({NUMBER}) \[l/100km\] for highway cycle and\s*"
        rf"- ({NUMBER}) \[l/100km\] for EUDC",
        text,
    )
    assert m, "conventional-van figures not found"
    src = "§7.3 (text after Fig. 7.6)"
    add("conventional_urban_ece_fuel", m.group(1), "L/100km", src)
    add("conventional_highway_fuel", m.group(2), "L/100km", src)
    add("conventional_nedc_fuel", m.group(3), "L/100km", src + "; the thesis calls NEDC 'EUDC'")
    m = re.search(
        rf"urban and the highway parts associated with the EUDC, the resulting figures are read "
        rf"as ({NUMBER}) \[l/100km\] and ({NUMBER}) \[l/100km\]",
        text,
    )
    assert m, "NEDC urban / extra-urban parts not found"
    add("conventional_nedc_urban_part_fuel", m.group(1), "L/100km", "§7.3 (text)")
    add("conventional_nedc_extra_urban_part_fuel", m.group(2), "L/100km", "§7.3 (text)")

    rows = _block_after(lines, "Table 7.4 Average Fuel Consumption for the simulated cases.")
    data = {r[0]: r[1:] for r in rows if r[0] in ("Urban (ECE)", "Highway", "Mixed (EUDC)")}
    assert len(data) == 3, rows
    for label, cyc in (("Urban (ECE)", "urban"), ("Highway", "highway"), ("Mixed (EUDC)", "nedc")):
        conv, c3, c3_pct, p4, p4_pct = data[label]
        for v in (conv, c3, c3_pct, p4, p4_pct):
            assert re.fullmatch(NUMBER, v), (label, v)
        src = f"Table 7.4 ({label})"
        add(f"table_7_4_conventional_{cyc}_fuel", conv, "L/100km", src)
        add(f"table_7_4_c3_{cyc}_fuel", c3, "L/100km", src)
        add(f"table_7_4_c3_{cyc}_improvement", c3_pct, "%", src)
        add(f"table_7_4_p4_{cyc}_fuel", p4, "L/100km", src)
        add(f"table_7_4_p4_{cyc}_improvement", p4_pct, "%", src)
    # Table 7.4's conventional column must agree with the §7.3 text.
    by_key = {r["key"]: r["value"] for r in out}
    for cyc, key in (("urban", "urban_ece"), ("highway", "highway"), ("nedc", "nedc")):
        assert by_key[f"table_7_4_conventional_{cyc}_fuel"] == by_key[f"conventional_{key}_fuel"]
    return out


def _check_summaries(appendix: list[dict[str, str]], summary: list[dict[str, str]]) -> list[str]:
    """Compare Tables 6.6/6.7 with the 16 kW EMA 100 % / GEN 100 % rows of Appendix A."""
    index = {
        (r["config"], r["cycle"], r["mode"], r["em_kw"], r["ema"] or r["gen"]): r for r in appendix
    }
    problems = []
    for s in summary:
        for mode in ("ema", "gen"):
            a = index[(s["config"], s["cycle"], mode, "16", "1")]
            if (a["fuel_l_per_100km"], a["delta_soc_fraction"]) != (
                s[f"{mode}_fuel_l_per_100km"], s[f"{mode}_delta_soc_fraction"]
            ):
                problems.append(f"Table {s['table']} {s['config']} {mode}: summary "
                                f"{s[f'{mode}_fuel_l_per_100km']}/{s[f'{mode}_delta_soc_fraction']}"
                                f" vs {a['table']} {a['fuel_l_per_100km']}/"
                                f"{a['delta_soc_fraction']}")
    return problems


def _outputs(lines: list[str]) -> list[Output]:
    appendix = parse_appendix_a(lines)
    summary = parse_summaries(lines)
    charts = parse_charts(lines)
    reference = parse_reference(lines)
    for problem in _check_summaries(appendix, summary):
        print("summary/appendix mismatch:", problem, file=sys.stderr)
    return [
        ("appendix_a.csv", appendix, APPENDIX_COLUMNS),
        ("summary_6_6_6_7.csv", summary, SUMMARY_COLUMNS),
        ("evaluation_charts.csv", charts, CHART_COLUMNS),
        ("reference_figures.csv", reference, REFERENCE_COLUMNS),
    ]


def main(argv: list[str] | None = None) -> int:
    return _main(__doc__.splitlines()[0], _outputs, argv)


if __name__ == "__main__":
    raise SystemExit(main())
