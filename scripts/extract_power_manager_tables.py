#!/usr/bin/env python3
"""Transcribe the thesis' power-manager tables (Tables 7.1-7.3) into one CSV file.

Usage::

    python scripts/extract_power_manager_tables.py [PATH/TO/thesis.txt] [--out-dir DIR]

The thesis text is the first argument, else ``$HEV_GYM_THESIS`` (it is not in the
repository). The output, ``hev_gym/thesis_data/power_manager_tables.csv``, is committed; running
this script must reproduce it byte for byte (``tests/test_baselines_thesis.py`` checks it when the
thesis text is available).

What the tables are (§7.3, after Fig. 7.6): for each of the three cycles the thesis simulated,
a 4 x 4 grid of power-management strategies, rows keyed by the battery's SOC band and columns by
the mean fuel consumption [l/100km] over the power manager's last sampling period; each cell gives
EMA ("EM assistance in percent of the demanded power at that instance") and GEN ("power
generation in percent of the rated power of the EMs").

* Table 7.1 "Power Manager Algorithm for ECE" -> ``cycle = urban`` (the thesis' urban cycle);
  fuel columns ``0 -> 3``, ``3 -> 6``, ``6 -> 12``, ``>= 12``.
* Table 7.2 "Power Manager Algorithm for Highway cycle" -> ``cycle = highway``; fuel columns
  ``3 -> 5``, ``5 -> 6``, ``6 -> 8``, ``>= 8`` (no column below 3 l/100km).
* Table 7.3 "Power Manager Algorithm for EUDC" -> ``cycle = nedc``: the thesis calls its NEDC
  (4 x urban + EUDC) "EUDC" (docs/cycles.md, THESIS-NEDC); the same fuel columns as Table 7.2.
* Rows, all three tables: SOC ``60% -> 70%``, ``70% -> 80%``, ``80% -> 90%``, ``90% -> 100%``.

Columns written (one row per cell, 48 rows; rows of a table in the thesis' order, SOC band then
fuel band):

* ``table`` (``7.1`` ...), ``cycle`` (``urban`` / ``highway`` / ``nedc``);
* ``soc_low``, ``soc_high``: the row's SOC band as fractions of capacity (printed in percent);
* ``fuel_low_l_per_100km``, ``fuel_high_l_per_100km``: the column's band as printed; the last
  column (``>= 12`` / ``>= 8``) has no upper bound (empty cell);
* ``ema``, ``gen``: the cell's strategy as fractions (printed in percent);
* ``sampling_period_h``: the power manager's sampling period for that cycle, from the §7.3 text
  ("For urban and highway cycles, the sampling is carried out in every hour (which corresponds to
  18 cycles); however, for EUDC, the sampling time is selected as 4 hours (12 cycles)").

How the band edges are read (inclusive / exclusive) is the controller's business and is
documented with it (``baselines/thesis.py``, ``docs/baselines.md``); the CSV keeps the printed
numbers only.

Checks made while transcribing (any failure is an error): three body captions, each followed by
one header row and four data rows of four cells; the header rows print ``l/100km`` (OCR: ``I/100km``
in Tables 7.2/7.3) and ``SOC``; the row labels and column bands are contiguous; every cell reads
``EMA = x% GEN = y%`` with x, y multiples of 25.
"""

from __future__ import annotations

import itertools
import re
import sys
from pathlib import Path

# the shared command line beside this file: on sys.path when run as a script, not when the
# tests load this file by its path
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _thesis_extract import Output
from _thesis_extract import main as _main

OUT_NAME = "power_manager_tables.csv"

#: (table number, body caption, cycle key)
TABLES = (
    ("7.1", "Table 7.1 Power Manager Algorithm for ECE.", "urban"),
    ("7.2", "Table 7.2 Power Manager Algorithm for Highway cycle.", "highway"),
    ("7.3", "Table 7.3 Power Manager Algorithm for EUDC.", "nedc"),
)

COLUMNS = [
    "table", "cycle", "soc_low", "soc_high", "fuel_low_l_per_100km", "fuel_high_l_per_100km",
    "ema", "gen", "sampling_period_h",
]

ARROW = "\u2192"  # →
GEQ = "\u2265"  # ≥
NUMBER = r"\d+(?:\.\d+)?"
_BAND = re.compile(rf"^({NUMBER}) {ARROW} ({NUMBER})$")
_OPEN = re.compile(rf"^{GEQ} ({NUMBER})$")
_SOC_BAND = re.compile(rf"^({NUMBER})% {ARROW} ({NUMBER})%$")
# a cell: "<i>EMA</i> = 0% <i>GEN</i> = 75%" (Table 7.1) or "$EMA = 0\%$ $GEN = 75\%$" (7.2, 7.3)
_TAGS = re.compile(r"</?i>|\$")
_CELL = re.compile(r"^EMA = (\d+)\\?% GEN = (\d+)\\?%$")


def _fraction(pct: str) -> str:
    """Percent (as printed) -> fraction as short text: '25' -> '0.25', '100' -> '1'."""
    return f"{int(pct) / 100:g}"


def _body_rows(lines: list[str], caption: str) -> list[list[str]]:
    """Tab-split rows after the body caption (the list of tables' entry ends in a page number);
    up to the first blank line after the first row."""
    starts = [i for i, ln in enumerate(lines) if ln.strip() == caption]
    if len(starts) != 1:
        raise ValueError(f"expected one body caption {caption!r}, found {len(starts)}")
    rows: list[list[str]] = []
    for ln in lines[starts[0] + 1:]:
        if not ln.strip():
            if rows:
                break
            continue
        rows.append([c.strip() for c in ln.rstrip("\n").split("\t")])
    return rows


def _fuel_bands(header: list[str], table: str) -> list[tuple[str, str]]:
    label = _TAGS.sub("", header[0])
    if not re.search(r"[lI]/100km", label) or "SOC" not in label:
        raise ValueError(f"Table {table}: unexpected header label {header[0]!r}")
    bands: list[tuple[str, str]] = []
    for cell in header[1:]:
        m = _BAND.match(cell)
        if m:
            bands.append((m.group(1), m.group(2)))
            continue
        m = _OPEN.match(cell)
        if not m:
            raise ValueError(f"Table {table}: unexpected fuel band {cell!r}")
        bands.append((m.group(1), ""))
    if len(bands) != 4 or bands[-1][1] != "" or any(b[1] == "" for b in bands[:-1]):
        raise ValueError(f"Table {table}: expected three closed bands and one open, got {bands}")
    for (_, hi), (lo, _) in itertools.pairwise(bands):
        if hi != lo:
            raise ValueError(f"Table {table}: fuel bands are not contiguous: {bands}")
    return bands


def _cell(text: str, table: str) -> tuple[str, str]:
    flat = re.sub(r"\s+", " ", _TAGS.sub("", text)).strip()
    m = _CELL.match(flat)
    if not m:
        raise ValueError(f"Table {table}: unreadable cell {text!r}")
    ema, gen = m.groups()
    for v in (ema, gen):
        if int(v) % 25 or int(v) > 100:
            raise ValueError(f"Table {table}: EMA/GEN {v}% is not a multiple of 25 in 0-100")
    return ema, gen


def sampling_periods_h(text: str) -> dict[str, str]:
    """The power manager's sampling period per cycle key, hours, from the §7.3 text."""
    flat = re.sub(r"\s+", " ", text)
    m = re.search(
        r"For urban and highway cycles, the sampling is carried out in every hour \(which "
        r"corresponds to (\d+) cycles\); however, for EUDC, the sampling time is selected as "
        r"(\d+) hours \((\d+) cycles\)",
        flat,
    )
    if not m:
        raise ValueError("sampling periods (§7.3) not found")
    urban_cycles, nedc_hours, nedc_cycles = (int(g) for g in m.groups())
    # consistency: 18 cycles of the 200 s urban cycle are an hour; 12 of the 1200 s NEDC are 4 h
    if urban_cycles * 200 != 3600 or nedc_cycles * 1200 != nedc_hours * 3600:
        raise ValueError(f"sampling periods inconsistent with the cycle lengths: {m.groups()}")
    return {"urban": "1", "highway": "1", "nedc": str(nedc_hours)}


def parse_power_manager_tables(lines: list[str]) -> list[dict[str, str]]:
    periods = sampling_periods_h("".join(lines))
    out: list[dict[str, str]] = []
    for table, caption, cycle in TABLES:
        rows = _body_rows(lines, caption)
        if len(rows) != 5 or any(len(r) != 5 for r in rows):
            raise ValueError(f"Table {table}: expected a header and 4 rows of 5 cells, got {rows}")
        bands = _fuel_bands(rows[0], table)
        previous_high = None
        for r in rows[1:]:
            m = _SOC_BAND.match(r[0])
            if not m:
                raise ValueError(f"Table {table}: unexpected SOC band {r[0]!r}")
            soc_lo, soc_hi = m.groups()
            if previous_high is not None and soc_lo != previous_high:
                raise ValueError(f"Table {table}: SOC bands are not contiguous at {r[0]!r}")
            previous_high = soc_hi
            for (fuel_lo, fuel_hi), text in zip(bands, r[1:], strict=True):
                ema, gen = _cell(text, table)
                out.append({
                    "table": table,
                    "cycle": cycle,
                    "soc_low": _fraction(soc_lo),
                    "soc_high": _fraction(soc_hi),
                    "fuel_low_l_per_100km": fuel_lo,
                    "fuel_high_l_per_100km": fuel_hi,
                    "ema": _fraction(ema),
                    "gen": _fraction(gen),
                    "sampling_period_h": periods[cycle],
                })
        if previous_high != "100":
            raise ValueError(f"Table {table}: the SOC bands end at {previous_high}%, not 100%")
    assert len(out) == 3 * 16, len(out)
    return out


def _outputs(lines: list[str]) -> list[Output]:
    return [(OUT_NAME, parse_power_manager_tables(lines), COLUMNS)]


def main(argv: list[str] | None = None) -> int:
    return _main(__doc__.splitlines()[0], _outputs, argv)


if __name__ == "__main__":
    raise SystemExit(main())
