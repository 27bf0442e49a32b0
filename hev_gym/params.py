"""Building frozen parameter dataclasses from plain mappings (TOML, JSON, keyword arguments).

Unknown keys are errors, never silently ignored: a typo such as ``cg_heigth_m`` must not fall
back to the default.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from hev_gym.errors import ParameterError, one_line

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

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
    defaults = {
        f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING
    }
    for key, value in values.items():
        if key in defaults:
            check_type_like(where, key, value, defaults[key])
    return cls(**values)


def check_type_like(where: str, name: str, value: Any, default: Any) -> None:
    """Raise ParameterError unless ``value`` has the kind of ``default`` (bool, number,
    string, or a sequence of numbers); ``None`` defaults accept anything."""
    if default is None:
        return
    if isinstance(default, bool):
        ok, kind = isinstance(value, bool), "true or false"
    elif isinstance(default, (int, float)):
        ok, kind = _is_number(value), "a number"
    elif isinstance(default, str):
        ok, kind = isinstance(value, str), "a string"
    elif isinstance(default, tuple) and default:  # () says nothing about the element type
        ok = isinstance(value, (list, tuple)) and all(_is_number(v) for v in value)
        kind = "a list of numbers"
    else:
        return
    if not ok:
        raise ParameterError(f"{where}.{name} must be {kind}, got {value!r}")


def check_bool(where: str, **values: Any) -> None:
    """Raise ParameterError unless every value is a bool."""
    for name, value in values.items():
        if not isinstance(value, bool):
            raise ParameterError(f"{where}.{name} must be true or false, got {value!r}")


def check_choice(where: str, choices: tuple[str, ...], **values: Any) -> None:
    """Raise ParameterError unless each value is one of ``choices``."""
    for name, value in values.items():
        if value not in choices:
            raise ParameterError(f"{where}.{name} must be one of {', '.join(choices)}, "
                                 f"got {value!r}")


def check_flag(name: str, value: Any) -> bool:
    """``value`` as a bool; ParameterError unless it is one (``True``, ``False`` or a numpy
    bool: not 1, "yes" or None)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{name} must be True or False, got {one_line(value)}")
    return bool(value)


def as_real_array(values: Any, what: str = "action",
                  error: type[Exception] = ValueError) -> np.ndarray:
    """``values`` as a float64 array; ``error`` unless its elements are real numbers
    (integers or floats: not bool, complex, strings, dates, dicts or other objects), which
    ``np.asarray(values, dtype=float64)`` would convert or drop the imaginary part of."""
    try:
        raw = np.asarray(values)
    except (TypeError, ValueError):  # ragged nested sequences
        raise error(f"{what} must be an array of real numbers, got {one_line(values)}") from None
    if raw.dtype.kind not in "iuf":
        raise error(f"{what} must be real numbers (integer or float), got dtype "
                    f"{raw.dtype} ({one_line(values)})")
    return raw.astype(np.float64, copy=False)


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


#: A machine's rating [low, high] in kW: a powertrain file's ``rated_power_kw`` and every
#: ``em_kw`` (:func:`hev_gym.plant.powertrain.check_em_kw`) alike. Road vehicles' traction
#: machines have tens to a few hundred kW, the thesis sweeps 8-32 kW; below 0.1 kW a machine
#: moves nothing, and a rating such as 1e-300 is a typo, not a design.
EM_KW_RANGE: tuple[float, float] = (0.1, 1000.0)

#: The plausible range [low, high] of each plant parameter ("section.field", SI units as in
#: the name): a value outside it is refused (:func:`check_plausible`), not simulated. Wide
#: enough for any road vehicle, narrow enough to catch a wrong unit (rpm for rad/s, km/h for
#: m/s) or a typo; docs/robustness.md lists them. One row per field: a new field adds a row.
PLAUSIBLE_RANGES: dict[str, tuple[float, float]] = {
    "vehicle.curb_mass_kg": (300.0, 50_000.0),
    "vehicle.payload_kg": (0.0, 30_000.0),
    "vehicle.occupants_kg": (0.0, 5_000.0),
    "vehicle.drag_coefficient": (0.0, 2.0),
    "vehicle.frontal_area_m2": (0.0, 15.0),
    "vehicle.air_density_kg_per_m3": (0.0, 2.0),
    "vehicle.rolling_coeff": (0.0, 0.1),
    "vehicle.rolling_speed_coeff_s_per_m": (0.0, 0.01),
    "vehicle.wheel_radius_m": (0.1, 1.5),
    "vehicle.wheelbase_m": (0.5, 15.0),
    "vehicle.cg_height_m": (0.0, 4.0),
    "vehicle.wheel_inertia_kgm2": (0.0, 200.0),
    "vehicle.gravity_mps2": (9.7, 9.9),
    "gearbox.ratios": (0.2, 20.0),
    "gearbox.final_drive": (1.0, 20.0),
    "gearbox.upshift_rpm": (500.0, 10_000.0),
    "battery.capacity_j": (1e4, 1e10),
    "battery.nominal_voltage_v": (1.0, 1500.0),
    "battery.rint_ocv_v": (0.1, 2000.0),
    "battery.rint_resistance_ohm": (1e-5, 10.0),
    "fuel.density_g_per_l": (500.0, 1100.0),
    "fuel.lhv_j_per_g": (1e4, 1.5e5),
    "fuel.co2_g_per_g": (0.0, 4.0),
    "control.cruise_accel_threshold_mps2": (0.0, 2.0),
    "control.standstill_speed_mps": (0.0, 0.1),
    "plant.engine_inertia_kgm2": (0.0, 5.0),
    "machine.speed_ratio": (0.05, 50.0),
    "machine.rated_power_kw": EM_KW_RANGE,
    "machine.base_speed_radps": (1.0, 3000.0),
    "machine.max_speed_radps": (1.0, 3000.0),
    "machine.rotor_inertia_kgm2": (0.0, 5.0),
}


def check_plausible(section: str, obj: Any, where: str | None = None) -> None:
    """Raise ParameterError if a field of dataclass ``obj`` with a row ``section.field`` in
    :data:`PLAUSIBLE_RANGES` (each element, for a tuple) lies outside its range."""
    for f in dataclasses.fields(obj):
        bounds = PLAUSIBLE_RANGES.get(f"{section}.{f.name}")
        value = getattr(obj, f.name)
        if bounds is None or value is None:
            continue
        low, high = bounds
        for x in value if isinstance(value, (tuple, list)) else (value,):
            if _is_number(x) and not low <= x <= high:  # NaN fails too
                raise ParameterError(
                    f"{where or section}.{f.name} = {x!r} is outside its plausible range "
                    f"[{low:g}, {high:g}]; check the value and its unit (the name says it)")


#: seeds accepted everywhere: numpy takes [0, 2**32), and a resumed training run seeds its
#: episodes with seed + steps done (at most MAX_TIMESTEPS)
MAX_SEED = 2**31 - 1
#: env steps of one training run (the shipped agents: 10**6)
MAX_TIMESTEPS = 10**9


def check_int(name: str, value: Any, low: int, high: int) -> int:
    """``value`` as an int; ParameterError unless it is an integer in [low, high]."""
    if isinstance(value, str):
        try:
            value = int(value.strip())
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ParameterError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    return value


def comma_list(text: str) -> list[str]:
    """The items of a comma-separated command-line list, stripped; ``[]`` for a list with no
    item (each command then says what it needs). An empty item beside others
    (``ECE-15,,NEDC``, a trailing comma) is a ParameterError: it is a typo, never dropped."""
    items = [x.strip() for x in text.split(",")]
    if not any(items):
        return []
    if not all(items):
        where = next(i for i, item in enumerate(items, 1) if not item)
        raise ParameterError(f"item {where} of the comma-separated list {text!r} is empty; "
                             "separate the items by single commas, with none at either end")
    return items


def comma_numbers(name: str, text: str, what: str = "numbers") -> list[float]:
    """The numbers of a comma-separated command-line list (:func:`comma_list`); a
    ParameterError naming option ``name`` and ``what`` it takes for anything else."""
    try:
        return [float(x) for x in comma_list(text)]
    except ValueError:
        raise ParameterError(f"{name} must be comma-separated {what}, got {text!r}") from None


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def read_toml(path: str | Path, what: str, error: type[Exception]) -> dict[str, Any]:
    """Parse a TOML file (safely: tomllib, no code); every problem is a one-line ``error``
    naming the file (``what``: e.g. "parameter file"). The file must be a regular file of at
    most :data:`hev_gym.inputs.MAX_TEXT_FILE_BYTES` (:func:`hev_gym.inputs.read_text_input`)."""
    from hev_gym.inputs import read_text_input

    text = read_text_input(path, what, error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {path}: invalid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{what} {path}: invalid TOML: nested too deeply") from None
