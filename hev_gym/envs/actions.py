"""Checking an action's type before its values: real numbers only.

``np.asarray(action, dtype=float64)`` takes strings (``"0.5"``), drops the imaginary part of
complex numbers and raises ``TypeError`` for a dict; an action of any dtype but integer or
float is refused here with a ``ValueError`` before the env changes any state.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["as_real_array", "one_line"]


def one_line(value: Any) -> str:
    """``repr(value)`` on one line (a 2-D array's repr spans several), for error messages."""
    return " ".join(repr(value).split())[:200]


def as_real_array(action: Any, what: str = "action") -> np.ndarray:
    """``action`` as a float64 array; ``ValueError`` unless its elements are real numbers
    (integers or floats: not bool, complex, strings, dates, dicts or other objects)."""
    try:
        raw = np.asarray(action)
    except (TypeError, ValueError):  # ragged nested sequences
        raise ValueError(f"{what} must be an array of real numbers, got {action!r}") from None
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"{what} must be real numbers (integer or float), got dtype "
                         f"{raw.dtype} ({one_line(action)})")
    return raw.astype(np.float64, copy=False)
