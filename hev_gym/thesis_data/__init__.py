"""The thesis' published numbers, transcribed (``scripts/extract_thesis_tables.py``,
``scripts/extract_power_manager_tables.py``): one CSV file per group of tables.

* ``appendix_a`` -- the simplified-model simulations of Appendix A (Tables A.1-A.40);
* ``summary_6_6_6_7`` -- Tables 6.6 (urban) and 6.7 (highway);
* ``evaluation_charts`` -- the evaluation charts, Tables 6.8 and 6.9;
* ``reference_figures`` -- scalar figures of chapter 7 (the conventional van, Table 7.4);
* ``power_manager_tables`` -- the power-manager tables 7.1-7.3 the thesis' controller runs
  (:mod:`hev_gym.baselines.thesis`).

They sit below every layer that reads them: the controller's tables are read by the baselines,
the others by the experiments that compare with the thesis.
"""

from __future__ import annotations

import csv
import io
from importlib import resources
from typing import Any

__all__ = ["load_thesis_table"]

_TEXT_COLUMNS = frozenset({"table", "config", "cycle", "mode", "key", "unit", "source"})


def load_thesis_table(name: str) -> list[dict[str, Any]]:
    """Read one of the transcribed thesis tables.

    Args:
        name: ``"appendix_a"``, ``"summary_6_6_6_7"``, ``"evaluation_charts"``,
            ``"reference_figures"`` or ``"power_manager_tables"`` (a trailing ``.csv`` is
            accepted).

    Returns:
        A list of dicts, one per CSV row. Text columns (``table``, ``config``, ``cycle``,
        ``mode``, ``key``, ``unit``, ``source``) stay strings (``table`` is e.g. ``"A.1"`` or
        ``"6.8"``); every other column is converted to float, empty cells to None.
    """
    filename = name if name.endswith(".csv") else f"{name}.csv"
    text = resources.files(__name__).joinpath(filename).read_text(encoding="utf-8")
    reader = csv.DictReader(io.StringIO(text))
    out: list[dict[str, Any]] = []
    for raw in reader:
        row: dict[str, Any] = {}
        for k, v in raw.items():
            if k in _TEXT_COLUMNS:
                row[k] = v
            elif v == "":
                row[k] = None
            else:
                row[k] = float(v)
        out.append(row)
    return out
