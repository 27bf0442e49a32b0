"""Building frozen parameter dataclasses from plain mappings (TOML, JSON, keyword arguments).

Unknown keys are errors, never silently ignored: a typo such as ``cg_heigth_m`` must not fall
back to the default.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, TypeVar

from hev_gym.errors import ParameterError

T = TypeVar("T")


def field_names(cls: type) -> list[str]:
    """Names of the init fields of dataclass ``cls``."""
    return [f.name for f in dataclasses.fields(cls) if f.init]


def from_mapping(cls: type[T], values: Mapping[str, Any], where: str | None = None) -> T:
    """Build dataclass ``cls`` from ``values``; unknown keys raise :class:`ParameterError`."""
    where = where or cls.__name__
    if not isinstance(values, Mapping):
        got = type(values).__name__
        raise ParameterError(f"{where}: expected a table of parameters, got {got}")
    valid = field_names(cls)
    unknown = sorted(set(values) - set(valid))
    if unknown:
        raise ParameterError(
            f"{where}: unknown parameter(s) {', '.join(unknown)}; valid: {', '.join(valid)}"
        )
    return cls(**values)


def replace(obj: T, where: str | None = None, **changes: Any) -> T:
    """``dataclasses.replace`` with the unknown-key check of :func:`from_mapping`."""
    cls = type(obj)
    valid = field_names(cls)
    unknown = sorted(set(changes) - set(valid))
    if unknown:
        raise ParameterError(
            f"{where or cls.__name__}: unknown parameter(s) {', '.join(unknown)}; "
            f"valid: {', '.join(valid)}"
        )
    return dataclasses.replace(obj, **changes)


def check_positive(where: str, **values: float) -> None:
    """Raise ParameterError unless every value is a finite number > 0."""
    for name, value in values.items():
        if not _is_number(value) or not math.isfinite(value) or value <= 0:
            raise ParameterError(f"{where}.{name} must be a finite number > 0, got {value!r}")


def check_non_negative(where: str, **values: float) -> None:
    """Raise ParameterError unless every value is a finite number >= 0."""
    for name, value in values.items():
        if not _is_number(value) or not math.isfinite(value) or value < 0:
            raise ParameterError(f"{where}.{name} must be a finite number >= 0, got {value!r}")


def check_fraction(where: str, open_low: bool = False, **values: float) -> None:
    """Raise ParameterError unless every value lies in [0, 1] (or (0, 1] with open_low)."""
    for name, value in values.items():
        ok = _is_number(value) and math.isfinite(value) and value <= 1
        ok = ok and (value > 0 if open_low else value >= 0)
        if not ok:
            interval = "(0, 1]" if open_low else "[0, 1]"
            raise ParameterError(f"{where}.{name} must lie in {interval}, got {value!r}")


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)
