"""The thesis' merit function (eq. 6.35) and its evaluation charts (Tables 6.8 and 6.9).

Section 6.4.2 of the thesis grades ten HEV configurations in seven columns: three static design
scores (regeneration capability, charging at idle, ease of adaptation, eq. 6.34) and four
performance scores computed with the merit function eq. 6.35 from the simplified-model simulations
of Appendix A (urban fuel, urban SOC, highway fuel, highway SOC). ``Points`` is the sum of the
seven columns.

How the performance columns are built (the paragraph after eq. 6.35, and what reproduces the
printed charts):

* **fuel column** of a cycle: the design's best (lowest) fuel consumption on that cycle is ``FC``
  and the ΔSOC of that same simulation is ``SOC``; weights ``w_fuel`` (5/5 in Table 6.8, 7/3 in
  Table 6.9);
* **SOC column** ("charge conservation"): the design's best (highest) ΔSOC on that cycle is
  ``SOC`` and the fuel consumption of that same simulation is ``FC``; weights ``w_soc`` (5/5 in
  Table 6.8, 3/7 in Table 6.9);
* the text says FC_min, FC_max, SOC_min and SOC_max are "found among all simulation data for 10 HEV
  designs". Every combination in ``READINGS`` was tried against the printed charts (see
  ``tests/test_thesis_data.py``). The reading that reproduces them (``THESIS_READING``) is:

  - the graded (FC, SOC) pair of a column is the **Table 6.6/6.7 entry** of the design: the best
    value among its 16 kW simulations, a tie (e.g. C-1 urban: 2.7973 L/100 km at 16 kW EMA 75 % and
    100 %, and at 12 kW EMA 100 %) going to the largest machine and largest EMA/GEN fraction
    (``tie="max_action"``; equivalently ``"last"`` in the thesis' row order, or ``"worst_other"``;
    picking among all machine sizes gives the same pairs under these tie rules);
  - the four bounds are taken **per chart column over the ten pairs graded in that column**
    (``bounds="selected"``): e.g. for "Urban (fuel)" FC_min = 2.6954 (C-2), FC_max = 3.6853
    (SP-3), SOC_min = -0.14164 (C-1), SOC_max = -0.053971 (SP-2).

  Max |recomputed - printed| under this reading: 0.005 in every cell (the charts print two
  decimals) except Table 6.9 C-2 "Highway (SOC)", printed 3.26, recomputed 3.2255 (a thesis
  inconsistency: no Appendix-A row gives both 6.8's 2.35 and 6.9's 3.26). Bounds over all 480
  simulations, over a cycle's rows (EMA and GEN together or apart) or over the twenty Table 6.6/6.7
  entries of a cycle miss by 4.0-4.5 points in their worst cell (6.4-11.3 in Points); the other tie
  rules (``"first"``, ``"best_other"``) miss the urban-fuel column by 0.86-1.80 points.

ΔSOC values are the thesis' "Δ SOC (%)" columns, which are fractions of capacity (docs/model.md,
"Metrics"); the
merit function is scale-free in SOC, so fractions and percent give the same points.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from hev_gym.thesis_data import load_thesis_table

__all__ = [
    "CHART_COLUMNS",
    "PERFORMANCE_COLUMNS",
    "READINGS",
    "STATIC_COLUMNS",
    "THESIS_READING",
    "evaluation_chart",
    "merit",
    "select_chart_inputs",
    "thesis_static_scores",
]

ArrayLike = npt.ArrayLike

STATIC_COLUMNS = ("rgn_cap", "chrg_idle", "adapt")
PERFORMANCE_COLUMNS = ("urban_fuel", "urban_soc", "highway_fuel", "highway_soc")
CHART_COLUMNS = (*STATIC_COLUMNS, *PERFORMANCE_COLUMNS, "points")

#: The reading of the rules after eq. 6.35 that reproduces Tables 6.8/6.9 (see module docstring).
THESIS_READING: dict[str, Any] = {"em_kw": 16.0, "tie": "max_action", "bounds": "selected"}

_TIES = ("max_action", "last", "first", "best_other", "worst_other")
_BOUNDS = ("selected", "selected_cycle", "pool_mode", "pool_cycle", "pool_all")

#: Readings tried against the printed charts: keyword arguments of :func:`evaluation_chart`, every
#: combination of ``em_kw`` (which simulations a design's best value is picked from: 16 kW only,
#: or all machine sizes), ``tie`` (which row wins when several share the best value) and
#: ``bounds`` (the rows over which FC_min, FC_max, SOC_min and SOC_max are taken).
READINGS: dict[str, dict[str, Any]] = {
    f"{'16kW' if em is not None else 'allkW'}/{tie}/{bounds}": {
        "em_kw": em, "tie": tie, "bounds": bounds
    }
    for em in (16.0, None)
    for tie in _TIES
    for bounds in _BOUNDS
}

_CYCLES = ("urban", "highway")


def merit(
    fc: ArrayLike,
    soc: ArrayLike,
    fc_min: ArrayLike,
    fc_max: ArrayLike,
    soc_min: ArrayLike,
    soc_max: ArrayLike,
    w1: ArrayLike,
    w2: ArrayLike,
) -> Any:
    r"""Merit function of the thesis, eq. 6.35, exactly as printed.

    .. math::

        J = w_1 \frac{FC_{max} - FC}{FC_{max} - FC_{min}}
            + w_2 \left(1 - \frac{SOC_{max} - SOC}{SOC_{max} - SOC_{min}}\right)

    Meaning of the bounds, as the printed formula and the printed charts require:

    * ``fc_min`` is the *best* (lowest) fuel consumption and ``fc_max`` the *worst* (highest) of
      the set being graded: the fuel term is 1 at ``fc == fc_min`` and 0 at ``fc == fc_max``;
    * ``soc_max`` is the numerically *largest* ΔSOC (the best charge conservation: most charge
      gained / least drawn) and ``soc_min`` the numerically *smallest* (the worst): the SOC term is
      1 at ``soc == soc_max`` and 0 at ``soc == soc_min``. The thesis' glossary under eq. 6.35 words
      it the other way round ("SOC_min: the best charge conservation"), which contradicts its own
      formula and charts; read it as "min/max of ΔSOC".

    So the best design scores ``w1 + w2`` (10 in the thesis, where w1 + w2 = 10) and the worst 0.
    Inputs are broadcast (numpy arrays welcome); no clipping is applied, so values outside the
    bounds give points outside [0, w1 + w2]. Units cancel (L/100 km, and ΔSOC as fraction or %).

    Returns a float for scalar inputs, else a float ndarray.

    Raises:
        ValueError: if ``fc_max == fc_min`` or ``soc_max == soc_min`` anywhere (the normalisation
            is undefined).
    """
    fc_a, soc_a = np.asarray(fc, dtype=float), np.asarray(soc, dtype=float)
    fc_lo, fc_hi = np.asarray(fc_min, dtype=float), np.asarray(fc_max, dtype=float)
    soc_lo, soc_hi = np.asarray(soc_min, dtype=float), np.asarray(soc_max, dtype=float)
    fc_span, soc_span = fc_hi - fc_lo, soc_hi - soc_lo
    if np.any(fc_span == 0.0) or np.any(soc_span == 0.0):
        raise ValueError("merit(): fc_max == fc_min or soc_max == soc_min; J is undefined")
    j = np.asarray(w1, dtype=float) * ((fc_hi - fc_a) / fc_span) + np.asarray(w2, dtype=float) * (
        1.0 - (soc_hi - soc_a) / soc_span
    )
    return float(j) if j.ndim == 0 else j


def _pick(rows: list[dict[str, Any]], key: str, best: str, other: str, tie: str) -> dict[str, Any]:
    """The row with the best ``key`` (``best`` is 'min' or 'max'), ties resolved by ``tie``."""
    values = [float(r[key]) for r in rows]
    target = min(values) if best == "min" else max(values)
    tied = [r for r, v in zip(rows, values, strict=True) if v == target]
    if tie == "max_action":
        return max(tied, key=_action_key)
    if tie == "last":
        return tied[-1]
    if tie == "first":
        return tied[0]
    other_best = "max" if other == "delta_soc_fraction" else "min"
    if tie == "worst_other":
        other_best = "min" if other_best == "max" else "max"
    pick = max if other_best == "max" else min
    return pick(tied, key=lambda r: float(r[other]))


def _action_key(row: Mapping[str, Any]) -> tuple[float, float]:
    """(machine rating, EMA or GEN fraction) of a row, for the ``max_action`` tie rule."""

    def num(v: Any) -> float:
        return 0.0 if v in (None, "") else float(v)

    return num(row.get("em_kw")), max(num(row.get("ema")), num(row.get("gen")))


def _em_kw_filled(results: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Rows as dicts with ``em_kw`` filled down (the thesis prints it on a block's first row)."""
    out: list[dict[str, Any]] = []
    em: Any = None
    for r in results:
        d = dict(r)
        if d.get("em_kw") in (None, ""):
            d["em_kw"] = em
        em = d["em_kw"]
        out.append(d)
    return out


def select_chart_inputs(
    results: Iterable[Mapping[str, Any]],
    *,
    em_kw: float | None = THESIS_READING["em_kw"],
    tie: str = THESIS_READING["tie"],
) -> dict[str, dict[str, dict[str, Any]]]:
    """The simulation row that enters each performance column, per configuration.

    Returns ``{config: {"urban_fuel": row, "urban_soc": row, "highway_fuel": row,
    "highway_soc": row}}``: for a fuel column the row with the lowest ``fuel_l_per_100km`` of that
    design on that cycle, for a SOC column the row with the highest ``delta_soc_fraction``.

    Args:
        results: Appendix-A-style rows (keys ``config``, ``cycle``, ``mode``, ``em_kw``,
            ``fuel_l_per_100km``, ``delta_soc_fraction``); values may be text or numbers.
        em_kw: pick only among simulations with this machine rating (None: all ratings).
        tie: rule when several rows share the best value: ``"max_action"`` (the largest machine,
            then the largest EMA or GEN fraction: the entries of Tables 6.6/6.7, what the thesis
            used), ``"last"`` / ``"first"`` (in input order), ``"best_other"`` (best value of
            the other quantity: highest ΔSOC among fuel ties, lowest fuel among ΔSOC ties),
            ``"worst_other"``.
    """
    if tie not in _TIES:
        raise ValueError(f"tie must be one of {_TIES}, got {tie!r}")
    rows = _em_kw_filled(results)
    if em_kw is not None:
        rows = [r for r in rows if r["em_kw"] not in (None, "") and float(r["em_kw"]) == em_kw]
    configs: list[str] = []
    for r in rows:
        if r["config"] not in configs:
            configs.append(r["config"])
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for config in configs:
        out[config] = {}
        for cycle in _CYCLES:
            pool = [r for r in rows if r["config"] == config and r["cycle"] == cycle]
            if not pool:
                raise ValueError(f"no {cycle} results for {config} (em_kw={em_kw})")
            out[config][f"{cycle}_fuel"] = _pick(
                pool, "fuel_l_per_100km", "min", "delta_soc_fraction", tie
            )
            out[config][f"{cycle}_soc"] = _pick(
                pool, "delta_soc_fraction", "max", "fuel_l_per_100km", tie
            )
    return out


def thesis_static_scores() -> dict[str, dict[str, float]]:
    """Rgn.Cap., Chrg.(Idle) and Adapt. per configuration, as printed in Table 6.8."""
    return {
        r["config"]: {c: r[c] for c in STATIC_COLUMNS}
        for r in load_thesis_table("evaluation_charts")
        if r["table"] == "6.8"
    }


def evaluation_chart(
    results: Iterable[Mapping[str, Any]],
    w_fuel: Sequence[float] = (5, 5),
    w_soc: Sequence[float] = (5, 5),
    static: Mapping[str, Mapping[str, float]] | None = None,
    *,
    em_kw: float | None = THESIS_READING["em_kw"],
    tie: str = THESIS_READING["tie"],
    bounds: str = THESIS_READING["bounds"],
) -> list[dict[str, Any]]:
    """Recompute an evaluation chart (Tables 6.8/6.9) from Appendix-A-style results.

    Args:
        results: rows with the ``appendix_a.csv`` columns (text or numbers), for any set of
            configurations, both cycles.
        w_fuel: ``(w1, w2)`` of eq. 6.35 for the fuel columns (Table 6.8: 5/5; Table 6.9: 7/3).
        w_soc: ``(w1, w2)`` for the SOC (charge-conservation) columns (6.8: 5/5; 6.9: 3/7).
        static: ``{config: {"rgn_cap": .., "chrg_idle": .., "adapt": ..}}``; default: the thesis'
            Table 6.8 scores (a KeyError for a configuration the thesis does not grade).
        em_kw, tie: see :func:`select_chart_inputs`.
        bounds: rows over which FC_min/FC_max/SOC_min/SOC_max are taken, per cycle:
            ``"selected"`` -- the ten (FC, SOC) pairs entering that chart column (thesis reading);
            ``"selected_cycle"`` -- the twenty pairs of both columns of that cycle (Tables 6.6/6.7);
            ``"pool_mode"`` -- all simulations of that cycle in the mode (EMA/GEN) of the column's
            selected rows; ``"pool_cycle"`` -- all simulations of that cycle; ``"pool_all"`` -- all
            simulations of both cycles. Pools respect ``em_kw``.

    Returns:
        One dict per configuration (input order) with ``config``, the three static columns, the
        four performance columns and ``points`` (sum of the seven), unrounded.
    """
    if bounds not in _BOUNDS:
        raise ValueError(f"bounds must be one of {_BOUNDS}, got {bounds!r}")
    rows = _em_kw_filled(results)
    if em_kw is not None:
        rows = [r for r in rows if r["em_kw"] not in (None, "") and float(r["em_kw"]) == em_kw]
    chosen = select_chart_inputs(rows, em_kw=em_kw, tie=tie)
    configs = list(chosen)
    if static is None:
        static = thesis_static_scores()

    def pairs(rs: Iterable[Mapping[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
        rs = list(rs)
        return (
            np.array([float(r["fuel_l_per_100km"]) for r in rs]),
            np.array([float(r["delta_soc_fraction"]) for r in rs]),
        )

    scores: dict[str, dict[str, float]] = {c: {} for c in configs}
    for column in PERFORMANCE_COLUMNS:
        cycle, kind = column.split("_")
        w1, w2 = w_fuel if kind == "fuel" else w_soc
        sel = [chosen[c][column] for c in configs]
        if bounds == "selected":
            pool = sel
        elif bounds == "selected_cycle":
            pool = [chosen[c][f"{cycle}_{k}"] for c in configs for k in ("fuel", "soc")]
        elif bounds == "pool_mode":
            modes = {r["mode"] for r in sel}
            pool = [r for r in rows if r["cycle"] == cycle and r["mode"] in modes]
        elif bounds == "pool_cycle":
            pool = [r for r in rows if r["cycle"] == cycle]
        else:
            pool = rows
        pool_fc, pool_soc = pairs(pool)
        fc, soc = pairs(sel)
        j = merit(fc, soc, pool_fc.min(), pool_fc.max(), pool_soc.min(), pool_soc.max(), w1, w2)
        for c, v in zip(configs, np.atleast_1d(j), strict=True):
            scores[c][column] = float(v)

    chart: list[dict[str, Any]] = []
    for c in configs:
        row: dict[str, Any] = {"config": c}
        row.update({k: float(static[c][k]) for k in STATIC_COLUMNS})
        row.update(scores[c])
        row["points"] = float(sum(row[k] for k in (*STATIC_COLUMNS, *PERFORMANCE_COLUMNS)))
        chart.append(row)
    return chart
