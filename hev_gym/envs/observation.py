"""The observation: one list of field specs builds the space, the normalisation and the table.

Every observation field is a :class:`FieldSpec` (name, unit, the physical range that maps onto
the normalised range, description). :func:`observation_fields` lists the fields an env with
given options observes, :func:`observation_space` turns them into the ``Box``,
:class:`Normaliser` maps physical values onto it, :func:`observation_index` says where the envs
write each field, and :func:`render_observation_table` writes the table that the env's
docstring and ``docs/env.md`` show -- so the documentation cannot drift from the code.

The observation is ``float32``; each field is the linear map of its physical range
``[low, high]`` onto ``[0, 1]`` or ``[-1, 1]``. A final clip to the bounds makes sure the
observation always lies in the space: it changes a value only for the fields marked
*clipped* (quantities that can physically leave their normalisation range, e.g. the speed of a
trace faster than 180 km/h); for the others it only guards against rounding.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from gymnasium import spaces

__all__ = [
    "BOOK_KEEPER_FIELDS",
    "CORE_FIELDS",
    "DOC_PREVIEW_LABEL",
    "ElementWriter",
    "FieldSpec",
    "Normaliser",
    "ObservationIndex",
    "field_names",
    "observation_fields",
    "observation_index",
    "observation_space",
    "parse_observation_table",
    "preview_field",
    "render_observation_table",
]

_NORMS = {"[0, 1]": (0.0, 1.0), "[-1, 1]": (-1.0, 1.0)}


@dataclass(frozen=True)
class FieldSpec:
    """One observation field (or a block of ``size`` fields sharing a spec).

    :param name: field name, unit in the name (``speed_mps``); a block's fields are named
        ``{name}_1`` ... ``{name}_{size}``.
    :param unit: unit as printed in the table (``-`` for fractions).
    :param low, high: the physical values mapped onto the lower and upper bound.
    :param norm: the normalised range, ``"[0, 1]"`` or ``"[-1, 1]"``.
    :param description: one line for the table.
    :param clipped: True if the physical quantity can leave ``[low, high]``: the observation is
        then clipped to the bound (the description says when that happens).
    :param size: number of fields in the block (1 for a scalar field).
    :param option: the env argument that adds the field (empty: always present).
    :param block: a block of fields ``{name}_1`` ... ``{name}_{size}`` (any size, even 1).
    """

    name: str
    unit: str
    low: float
    high: float
    norm: str
    description: str
    clipped: bool = False
    size: int = 1
    option: str = ""
    block: bool = False

    def __post_init__(self) -> None:
        if self.norm not in _NORMS:
            raise ValueError(f"norm must be one of {', '.join(_NORMS)}, got {self.norm!r}")
        if not self.high > self.low:
            raise ValueError(f"field {self.name}: high must exceed low")
        if self.size < 1 or (self.size > 1 and not self.block):
            raise ValueError(f"field {self.name}: size must be 1, or >= 1 for a block")

    @property
    def obs_low(self) -> float:
        return _NORMS[self.norm][0]

    @property
    def obs_high(self) -> float:
        return _NORMS[self.norm][1]

    def names(self) -> list[str]:
        if not self.block:
            return [self.name]
        return [f"{self.name}_{k}" for k in range(1, self.size + 1)]


#: always observed, in this order
CORE_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("soc", "-", 0.0, 1.0, "[0, 1]",
              "battery state of charge (the plant keeps it inside its window, default 0.6-1.0)"),
    FieldSpec("speed_mps", "m/s", 0.0, 50.0, "[0, 1]",
              "vehicle speed now (start of the upcoming step); clipped above 180 km/h",
              clipped=True),
    FieldSpec("accel_mps2", "m/s²", -5.0, 5.0, "[-1, 1]",
              "acceleration of the upcoming 1 s step of the trace (0 at the episode end); "
              "clipped beyond ±5 m/s²", clipped=True),
    FieldSpec("wheel_power_kw", "kW", -150.0, 150.0, "[-1, 1]",
              "traction power demanded at the wheels in the upcoming step (road load × speed, "
              "negative when braking; 0 at the episode end); clipped beyond ±150 kW",
              clipped=True),
    FieldSpec("fuel_window_l_per_100km", "L/100 km", 0.0, 40.0, "[0, 1]",
              "mean fuel consumption over the recent window (`fuel_window_s`, the power "
              "manager's input, thesis §7.2); clipped above 40, which it reaches when fuel is "
              "burnt over (almost) no distance", clipped=True),
    FieldSpec("time_remaining_frac", "-", 0.0, 1.0, "[0, 1]",
              "time left in the episode, as a fraction of its duration"),
    FieldSpec("distance_remaining_frac", "-", 0.0, 1.0, "[0, 1]",
              "distance left in the episode, as a fraction of its distance (0 if it has none)"),
)

#: the Book Keeper's driving statistics over the window (``book_keeper=True``), in this order;
#: the order matches :meth:`hev_gym.envs.book_keeper.BookKeeper.statistics`
BOOK_KEEPER_FIELDS: tuple[FieldSpec, ...] = (
    FieldSpec("bk_mean_speed_mps", "m/s", 0.0, 50.0, "[0, 1]",
              "mean speed, stops included; clipped above 180 km/h", clipped=True),
    FieldSpec("bk_mean_accel_mps2", "m/s²", 0.0, 5.0, "[0, 1]",
              "mean acceleration of the accelerating steps (a > the plant's cruising "
              "threshold, 0.1 m/s²); clipped above 5 m/s²", clipped=True),
    FieldSpec("bk_accel_time_frac", "-", 0.0, 1.0, "[0, 1]",
              "fraction of the time spent accelerating"),
    FieldSpec("bk_mean_decel_mps2", "m/s²", 0.0, 5.0, "[0, 1]",
              "mean deceleration (magnitude) of the decelerating steps (a < -0.1 m/s²); "
              "clipped above 5 m/s²", clipped=True),
    FieldSpec("bk_decel_time_frac", "-", 0.0, 1.0, "[0, 1]",
              "fraction of the time spent decelerating"),
    FieldSpec("bk_stops_per_min", "1/min", 0.0, 6.0, "[0, 1]",
              "frequency of full stops (arrivals at standstill); clipped above 6 per minute",
              clipped=True),
    FieldSpec("bk_idle_time_frac", "-", 0.0, 1.0, "[0, 1]",
              "fraction of the time at standstill"),
    FieldSpec("bk_fuel_rate_gps", "g/s", 0.0, 5.0, "[0, 1]",
              "mean fuel rate; clipped above 5 g/s (the default engine's full load is 4.2)",
              clipped=True),
    FieldSpec("bk_gear_changes_per_min", "1/min", 0.0, 30.0, "[0, 1]",
              "frequency of gear changes while driving; clipped above 30 per minute",
              clipped=True),
)

#: how the docs show the preview's length
DOC_PREVIEW_LABEL = "H"


def preview_field(horizon_s: int) -> FieldSpec:
    """The speed preview block: the trace's speed 1, 2, ..., ``horizon_s`` seconds ahead."""
    return FieldSpec(
        "speed_preview_mps", "m/s", 0.0, 50.0, "[0, 1]",
        "speed of the trace k s ahead (k = 1 … H; 0 beyond the episode end); clipped above "
        "180 km/h", clipped=True, size=horizon_s, option="preview_s=H", block=True,
    )


def observation_fields(book_keeper: bool = False, preview_s: int = 0) -> tuple[FieldSpec, ...]:
    """The observed fields, in order: the core fields, then the Book Keeper's statistics (if
    ``book_keeper``), then the speed preview (if ``preview_s`` > 0)."""
    fields = list(CORE_FIELDS)
    if book_keeper:
        fields += [_with_option(f, "book_keeper=True") for f in BOOK_KEEPER_FIELDS]
    if preview_s > 0:
        fields.append(preview_field(preview_s))
    return tuple(fields)


class ObservationIndex(NamedTuple):
    """Where an observation holds each field the envs write (from its field specs,
    :func:`observation_index`): element indices, and slices for the blocks."""

    soc: int
    speed: int
    accel: int
    wheel_power: int
    fuel_window: int
    time_remaining: int
    distance_remaining: int
    #: the Book Keeper's statistics, in the order of ``BOOK_KEEPER_FIELDS`` (empty without
    #: ``book_keeper``)
    book_keeper: slice
    #: the speed preview, 1 ... H s ahead (empty without ``preview_s``)
    preview: slice


def observation_index(fields: Sequence[FieldSpec]) -> ObservationIndex:
    """The :class:`ObservationIndex` of the observation made of ``fields``
    (:func:`observation_fields`)."""
    where: dict[str, slice] = {}
    i = 0
    for f in fields:
        where[f.name] = slice(i, i + f.size)
        i += f.size
    book_keeper = [where[f.name] for f in BOOK_KEEPER_FIELDS if f.name in where]
    return ObservationIndex(
        soc=where["soc"].start,
        speed=where["speed_mps"].start,
        accel=where["accel_mps2"].start,
        wheel_power=where["wheel_power_kw"].start,
        fuel_window=where["fuel_window_l_per_100km"].start,
        time_remaining=where["time_remaining_frac"].start,
        distance_remaining=where["distance_remaining_frac"].start,
        book_keeper=(slice(book_keeper[0].start, book_keeper[-1].stop) if book_keeper
                     else slice(i, i)),
        preview=where.get(preview_field(1).name, slice(i, i)),
    )


def _with_option(f: FieldSpec, option: str) -> FieldSpec:
    return dataclasses.replace(f, option=option)


def field_names(fields: Sequence[FieldSpec]) -> list[str]:
    """Names of every observation element, in order (blocks expanded)."""
    return [name for f in fields for name in f.names()]


def _expanded(fields: Sequence[FieldSpec], attr: str) -> np.ndarray:
    return np.array([getattr(f, attr) for f in fields for _ in range(f.size)], dtype=np.float64)


def observation_space(fields: Sequence[FieldSpec]) -> spaces.Box:
    """The normalised ``float32`` Box of ``fields``."""
    low = _expanded(fields, "obs_low").astype(np.float32)
    high = _expanded(fields, "obs_high").astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


class Normaliser:
    """Physical values -> normalised observations: ``clip(x * scale + offset, low, high)``.

    Fields named in ``prenormalised`` are filled by the env with already normalised values
    (read from tables normalised once with :meth:`table`, e.g. the trace's speed); the others
    are normalised here. Call it with a ``(D, N)`` array (field-major, as the vector env fills
    it) to get ``(N, D)`` ``float32`` observations, or use :meth:`one` with a list of D floats
    (the single env): both do the same float64 arithmetic, then round to float32, so they agree
    exactly -- as numbers: a zero lying on a clip bound may come out as -0.0 from one and +0.0
    from the other (numpy's ``maximum``/``minimum`` and Python's comparisons pick a different
    one of two equal zeros).
    """

    def __init__(self, fields: Sequence[FieldSpec], prenormalised: Sequence[str] = ()) -> None:
        low, high = _expanded(fields, "low"), _expanded(fields, "high")
        olo, ohi = _expanded(fields, "obs_low"), _expanded(fields, "obs_high")
        scale = (ohi - olo) / (high - low)
        offset = olo - low * scale
        self._start = {}
        i = 0
        for f in fields:
            self._start[f.name] = i
            i += f.size
        self._constants = {
            f.name: (float(scale[self._start[f.name]]), float(offset[self._start[f.name]]),
                     float(olo[self._start[f.name]]), float(ohi[self._start[f.name]]))
            for f in fields
        }
        todo = np.ones(i, dtype=bool)
        for f in fields:
            if f.name in prenormalised:
                todo[self._start[f.name] : self._start[f.name] + f.size] = False
        # (row, scale, offset, low, high) of every element to normalise; an identity map
        # (scale 1, offset 0) is skipped, the clip never is
        self._rows = []
        for j in np.flatnonzero(todo):
            a, b = float(scale[j]), float(offset[j])
            self._rows.append((int(j), None if (a, b) == (1.0, 0.0) else (a, b),
                               float(olo[j]), float(ohi[j])))
        self._element = {j: (ab, lo, hi) for j, ab, lo, hi in self._rows}

    def table(self, name: str, values: np.ndarray) -> np.ndarray:
        """``values`` of field ``name`` normalised and clipped (for prenormalised fields)."""
        a, b, lo, hi = self._constants[name]
        return np.minimum(np.maximum(values * a + b, lo), hi)

    def start(self, name: str) -> int:
        """Index of the first element of field ``name``."""
        return self._start[name]

    def writer(self, indices: Sequence[int]) -> ElementWriter:
        """The :class:`ElementWriter` of the elements ``indices`` (not prenormalised)."""
        return ElementWriter(tuple((j, *self._element[j]) for j in indices))

    def column(self, j: int, values: np.ndarray) -> np.ndarray:
        """Element ``j`` (not prenormalised) of N observations, ``values`` (N,) float64,
        normalised as :meth:`__call__` does it (the same operations): a new float64 array."""
        for i, ab, lo, hi in self._rows:
            if i == j:
                if ab is None:
                    y = np.maximum(values, lo)
                else:
                    y = values * ab[0]
                    y += ab[1]
                    np.maximum(y, lo, out=y)
                np.minimum(y, hi, out=y)
                return y
        raise ValueError(f"element {j} is prenormalised (or out of range)")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for j, ab, lo, hi in self._rows:
            y = x[j]
            if ab is not None:
                y *= ab[0]
                y += ab[1]
            np.maximum(y, lo, out=y)
            np.minimum(y, hi, out=y)
        out = np.empty(x.shape[::-1], dtype=np.float32)
        out[...] = x.T
        return out


class ElementWriter:
    """Writes Python floats into given elements of one observation, normalised as
    :class:`Normaliser` does it, in Python floats (``min(max(...))`` written as comparisons:
    the single env's per-step path; the elements' constants looked up once, by
    :meth:`Normaliser.writer`). A clip-only element is only compared, so signed zeros and NaN
    pass through as the Normaliser's ``maximum``/``minimum`` give them (up to the sign of a
    zero lying on a bound, see :class:`Normaliser`)."""

    __slots__ = ("_elements",)

    def __init__(self, elements: tuple[tuple[int, tuple[float, float] | None, float, float],
                                       ...]) -> None:
        self._elements = elements  #: (index, (scale, offset) or None, low, high) of each

    def __call__(self, out: np.ndarray, values: Sequence[float]) -> None:
        """``out[j] = `` each of ``values`` normalised as the writer's element ``j`` (one value
        per element, in order)."""
        i = 0  # (indexing values: a third cheaper than zip on the single env's step)
        for j, scale_offset, lo, hi in self._elements:
            value = values[i]
            i += 1
            if scale_offset is not None:
                value = value * scale_offset[0] + scale_offset[1]
            out[j] = lo if value < lo else hi if value > hi else value


# ---------------------------------------------------------------------------- the table

_HEADER = (
    "| index | name | unit | physical min | physical max | normalised to | clipped | "
    "description |"
)


def _num(x: float) -> str:
    return f"{x:g}".replace("-", "−")


def render_observation_table(
    fields: Sequence[FieldSpec], preview_label: str | None = None
) -> str:
    """The observation table (Markdown): one row per field, a block on one row.

    :param preview_label: show blocks with this symbolic length (e.g. ``"H"``) instead of
        their concrete size.
    """
    rows = [_HEADER, "|---|---|---|---|---|---|---|---|"]
    i = 0
    for f in fields:
        if not f.block:
            index, name = str(i), f"`{f.name}`"
        else:
            last = f"{i}+{preview_label}−1" if preview_label else str(i + f.size - 1)
            end = preview_label if preview_label else str(f.size)
            index, name = f"{i} … {last}", f"`{f.name}_1` … `{f.name}_{end}`"
        desc = f.description + (f" (only with `{f.option}`)" if f.option else "")
        rows.append(
            f"| {index} | {name} | {f.unit} | {_num(f.low)} | {_num(f.high)} | {f.norm} | "
            f"{'yes' if f.clipped else 'no'} | {desc} |"
        )
        i += f.size
    return "\n".join(rows)


def parse_observation_table(table: str, preview_size: int | None = None) -> list[dict]:
    """Read a table written by :func:`render_observation_table` back into one dict per
    observation element (``name``, ``unit``, ``low``, ``high``, ``obs_low``, ``obs_high``,
    ``clipped``); a block row is expanded to ``preview_size`` elements when it is symbolic.
    Used by the tests to check that the documented table and the space agree."""
    out: list[dict] = []
    for line in table.strip().splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        name, unit, lo, hi, norm, clipped = cells[1:7]
        names = [n.strip().strip("`") for n in name.split("…")]
        if len(names) == 1:
            expanded = names
        else:
            base = names[0].rsplit("_", 1)[0]
            end = names[1].rsplit("_", 1)[1]
            size = preview_size if not end.isdigit() else int(end)
            if size is None:
                raise ValueError(f"row {name}: give preview_size for a symbolic block")
            expanded = [f"{base}_{k}" for k in range(1, size + 1)]
        olo, ohi = _NORMS[norm]
        for n in expanded:
            out.append({
                "name": n,
                "unit": unit,
                "low": float(lo.replace("−", "-")),
                "high": float(hi.replace("−", "-")),
                "obs_low": olo,
                "obs_high": ohi,
                "clipped": clipped == "yes",
            })
    return out
