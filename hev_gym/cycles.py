"""Driving cycles: the shipped regulation and thesis cycles, and a loader for users' CSV traces.

A :class:`Cycle` is a speed trace at 1 Hz starting at t = 0 s, with an optional road gradient, in
SI units. Shipped cycles are CSV files in ``cycles/`` (installed as ``hev_gym.cycles_data``),
rebuilt by ``scripts/build_cycles.py``; ``docs/cycles.md`` lists them with figures and provenance.

CSV format (shipped files and users' files alike)::

    # name: my-trace                (optional; also "# source: ..." and "# description: ...")
    # any other comment line
    time_s,speed_kmh,grade_percent
    0,0,0
    0.5,1.2,0.1
    ...

* Comment lines start with ``#``; blank lines are ignored; the first other line is the header.
* Time: exactly one of ``time_s``, ``time``, ``t`` (seconds). It must increase strictly; it need
  not start at 0 nor be 1 Hz: the trace is resampled by linear interpolation onto t0, t0 + 1 s, ...
  (up to the last whole second inside the trace) and shifted to start at 0; a trace sampled
  faster than 1 Hz is averaged over each second instead, and one sparser than a sample per
  ``MAX_SAMPLE_SPACING_S`` (60 s) is refused (a time column not in seconds).
* Speed at most ``MAX_SPEED_KMH`` (500 km/h): beyond is no road vehicle.
* Speed: exactly one of ``speed_kmh``, ``speed_mps``, ``speed_mph`` -- the unit is in the name.
* Grade (optional): ``grade_percent`` (100 * rise / run) or ``grade_rad`` (angle).

Problems raise :class:`CycleError`, whose message names the file line ("line N", counting every
line of the file from 1, comments included) and the column, and says what is valid.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import importlib.resources
import itertools
import math
import os
import re
from array import array
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from hev_gym.errors import HevGymError, one_line, shorten
from hev_gym.inputs import open_input
from hev_gym.units import KMH_PER_MPS, MPS_PER_KMH, MPS_PER_MPH

__all__ = [
    "MAX_FILE_BYTES",
    "MAX_SAMPLES",
    "MAX_SPEED_KMH",
    "STANDSTILL_SPEED_MPS",
    "Cycle",
    "CycleError",
    "concatenate",
    "list_cycles",
    "load_cycle",
    "read_cycle_csv",
]

STANDSTILL_SPEED_MPS = 0.01
"""Speeds at or below this [m/s] count as standstill (idle time, start/end checks)."""

JOIN_TOLERANCE_MPS = 1e-3
"""Largest speed step [m/s] accepted where two cycles are joined end to start."""

MAX_SAMPLES = 10_000_000
#: the widest median spacing of a trace's samples [s]: sparser is a time column not in seconds
MAX_SAMPLE_SPACING_S = 60.0
#: the highest speed a cycle may reach [km/h]: beyond what a road vehicle does is refused
MAX_SPEED_KMH = 500.0
"""Most data rows read from a CSV, and most 1 Hz samples in a loaded cycle (about 116 days)."""

#: the longest cell or column name a message quotes whole (a real one is far shorter)
QUOTED_CELL_CHARS = 40

MAX_LINE_BYTES = 65_536
"""Longest CSV line accepted; anything longer is not a cycle table."""

MAX_FILE_BYTES = 64 * 1024 * 1024
"""Largest CSV file read (64 MiB), refused before reading. A 1 Hz trace needs about 13 MB per
million samples (11.6 days), so this admits some 5 million samples -- two months at 1 Hz or six
days at 10 Hz -- read in about 10 s; longer traces are meant to be split or resampled."""

# Shipped cycles, in the documented order: European regulation, thesis, WLTP, US EPA.
_SHIPPED: tuple[str, ...] = (
    "ECE-15",
    "EUDC",
    "NEDC",
    "THESIS-URBAN",
    "THESIS-NEDC",
    "THESIS-HIGHWAY",
    "WLTC-3B",
    "UDDS",
    "HWFET",
    "US06",
    "FTP-75",
)

_TIME_COLUMNS = ("time_s", "time", "t")
_SPEED_COLUMNS = {"speed_kmh": MPS_PER_KMH, "speed_mps": 1.0, "speed_mph": MPS_PER_MPH}
_GRADE_COLUMNS = ("grade_percent", "grade_rad")
_VALID_COLUMNS = (
    f"time: one of {', '.join(_TIME_COLUMNS)} (seconds); "
    f"speed: one of {', '.join(_SPEED_COLUMNS)}; "
    f"optional grade: one of {', '.join(_GRADE_COLUMNS)}"
)
_META_RE = re.compile(r"^#\s*(name|source|description)\s*:\s*(.*?)\s*$", re.IGNORECASE)
_TIME_TOLERANCE_S = 1e-9  # so that e.g. 0.1 * 99 still counts as reaching 9.9 s


class CycleError(HevGymError):
    """A driving cycle could not be loaded or built; the message says what is wrong and valid.

    A ``ValueError`` (through :class:`hev_gym.errors.HevGymError`, the user-error base class).
    """


def _frozen_float_array(values: Any, what: str) -> np.ndarray:
    arr = np.array(values, dtype=np.float64)  # always a copy: callers cannot mutate our data
    if arr.ndim != 1:
        raise CycleError(f"{what} must be one-dimensional, got shape {arr.shape}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False, repr=False)
class Cycle:
    """A driving cycle: vehicle speed and road gradient against time, at 1 Hz from t = 0 s.

    Parameters
    ----------
    name : str
        Short name, e.g. ``"NEDC"``.
    time_s : numpy.ndarray
        Time stamps [s]: exactly 0, 1, 2, ..., n - 1 (n >= 2).
    speed_mps : numpy.ndarray
        Vehicle speed [m/s], finite and >= 0, one value per time stamp.
    grade_rad : numpy.ndarray
        Road gradient angle [rad], positive uphill, finite and within (-pi/2, pi/2).
    source : str
        Short provenance string.
    description : str, optional
        Longer free text.

    Notes
    -----
    The arrays are copied to float64 and made read-only, so a cycle can be shared safely (shipped
    cycles are cached). Derived figures are properties, never stored twice.
    """

    name: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    grade_rad: np.ndarray
    source: str
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise CycleError(f"cycle name must be a non-empty string, got {self.name!r}")
        time_s = _frozen_float_array(self.time_s, "time_s")
        speed = _frozen_float_array(self.speed_mps, "speed_mps")
        grade = _frozen_float_array(self.grade_rad, "grade_rad")
        n = time_s.size
        if n < 2:
            raise CycleError(f"cycle {self.name!r} has {n} sample(s); need at least 2")
        if speed.size != n or grade.size != n:
            raise CycleError(
                f"cycle {self.name!r}: time_s, speed_mps and grade_rad must have the same length, "
                f"got {n}, {speed.size}, {grade.size}"
            )
        if not np.array_equal(time_s, np.arange(n, dtype=np.float64)):
            raise CycleError(
                f"cycle {self.name!r}: time_s must be 0, 1, 2, ... (1 Hz from 0 s); "
                "use read_cycle_csv() to resample other traces"
            )
        if not np.all(np.isfinite(speed)) or np.any(speed < 0.0):
            k = int(np.flatnonzero(~(np.isfinite(speed) & (speed >= 0.0)))[0])
            raise CycleError(
                f"cycle {self.name!r}: speed_mps must be finite and >= 0; sample {k} "
                f"(t = {k} s) is {speed[k]}"
            )
        if np.any(speed > MAX_SPEED_KMH * MPS_PER_KMH):
            k = int(np.argmax(speed > MAX_SPEED_KMH * MPS_PER_KMH))
            raise CycleError(
                f"cycle {self.name!r}: sample {k} (t = {k} s) is {speed[k] * KMH_PER_MPS:.6g} "
                f"km/h; a road vehicle's speed must be <= {MAX_SPEED_KMH:g} km/h"
            )
        if not np.all(np.abs(grade) < math.pi / 2):  # also rejects NaN
            k = int(np.flatnonzero(~(np.abs(grade) < math.pi / 2))[0])
            raise CycleError(
                f"cycle {self.name!r}: grade_rad must be finite and within (-pi/2, pi/2); "
                f"sample {k} (t = {k} s) is {grade[k]}"
            )
        object.__setattr__(self, "time_s", time_s)
        object.__setattr__(self, "speed_mps", speed)
        object.__setattr__(self, "grade_rad", grade)

    @classmethod
    def from_speed_mps(
        cls,
        name: str,
        speed_mps: Sequence[float] | np.ndarray,
        grade_rad: Sequence[float] | np.ndarray | None = None,
        source: str = "synthetic",
        description: str = "",
    ) -> Cycle:
        """Build a cycle from a 1 Hz speed trace [m/s] (and gradient [rad], default flat)."""
        speed = np.asarray(speed_mps, dtype=np.float64)
        grade = np.zeros_like(speed) if grade_rad is None else grade_rad
        return cls(name, np.arange(speed.size, dtype=np.float64), speed, grade, source, description)

    # Derived figures -----------------------------------------------------------------------

    @property
    def n_samples(self) -> int:
        """Number of 1 Hz samples (duration_s + 1)."""
        return int(self.time_s.size)

    @property
    def duration_s(self) -> float:
        """Duration [s]: last time stamp minus the first (n_samples - 1)."""
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def speed_kmh(self) -> np.ndarray:
        """Speed [km/h] (a new array)."""
        return self.speed_mps * KMH_PER_MPS

    @property
    def distance_m(self) -> float:
        """Distance [m]: trapezoidal integral of speed, exact for the piecewise-linear trace."""
        v, dt = self.speed_mps, np.diff(self.time_s)
        return float(np.sum(0.5 * (v[1:] + v[:-1]) * dt))  # np.trapezoid needs numpy >= 2

    @property
    def distance_km(self) -> float:
        """Distance [km]."""
        return self.distance_m / 1000.0

    @property
    def max_speed_kmh(self) -> float:
        """Highest speed [km/h]."""
        return float(self.speed_mps.max()) * KMH_PER_MPS

    @property
    def mean_speed_kmh(self) -> float:
        """Mean speed over the whole duration, idling included [km/h]."""
        return self.distance_m / self.duration_s * KMH_PER_MPS

    @functools.cached_property
    def accel_mps2(self) -> np.ndarray:
        """Acceleration over each 1 s step [m/s^2], ``np.diff(speed) / dt``; length n - 1.

        Computed once and cached (read-only), as controllers read it every step.
        """
        accel = np.diff(self.speed_mps) / np.diff(self.time_s)
        accel.flags.writeable = False
        return accel

    @property
    def idle_fraction(self) -> float:
        """Fraction of the duration spent at standstill (both ends of a 1 s step at rest)."""
        still = self.speed_mps <= STANDSTILL_SPEED_MPS
        return float(np.count_nonzero(still[1:] & still[:-1])) / self.duration_s

    def info(self) -> dict[str, Any]:
        """Summary as a JSON-serialisable dict of plain ``str`` and ``float`` values."""
        return {
            "name": self.name,
            "duration_s": float(self.duration_s),
            "distance_km": float(self.distance_km),
            "max_speed_kmh": float(self.max_speed_kmh),
            "source": self.source,
            "description": self.description,
        }

    def repeat(self, n: int) -> Cycle:
        """``n`` back-to-back copies, named e.g. ``"NEDC x3"``; duration ``n * duration_s``.

        Each copy's first sample coincides with the previous copy's last one and is dropped, so
        the cycle must end at the speed it starts at (all shipped cycles start and end at rest).

        Raises
        ------
        CycleError
            If ``n`` is not a positive integer, or the cycle's end and start speeds differ.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise CycleError(f"repeat() needs a positive integer count, got {n!r}")
        n = int(n)
        if n * self.duration_s >= MAX_SAMPLES:
            raise CycleError(f"repeat({n}) of {self.name!r} would be {n * self.duration_s:g} s, "
                             f"more than the {MAX_SAMPLES} samples a cycle may have")
        if n == 1:
            return self
        return concatenate(
            [self] * n,
            name=f"{self.name} x{n}",
            source=self.source,
            description=f"{n} back-to-back copies of {self.name}. {self.description}".strip(),
        )

    def for_duration(self, duration_s: float) -> Cycle:
        """The cycle repeated back to back as often as needed and cut at exactly
        ``duration_s`` seconds (a whole number in [1, MAX_SAMPLES - 1]), as the env's
        ``duration_s`` is; named e.g. ``"ECE-15 (300 s)"``."""
        ok = (isinstance(duration_s, (int, float)) and not isinstance(duration_s, bool)
              and math.isfinite(duration_s) and 1 <= duration_s < MAX_SAMPLES
              and float(duration_s).is_integer())
        if not ok:
            raise CycleError(f"duration_s must be a whole number of seconds in [1, "
                             f"{MAX_SAMPLES - 1}], got {duration_s!r}")
        steps = int(duration_s)
        if steps == self.duration_s:
            return self
        reps = math.ceil(steps / self.duration_s)
        whole = self.repeat(reps) if reps > 1 else self
        return Cycle(f"{self.name} ({steps} s)", whole.time_s[: steps + 1],
                     whole.speed_mps[: steps + 1], whole.grade_rad[: steps + 1], self.source,
                     f"The first {steps} s of {whole.name}. {self.description}".strip())

    # Identity ------------------------------------------------------------------------------

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Cycle):
            return NotImplemented
        return (
            (self.name, self.source, self.description)
            == (other.name, other.source, other.description)
            and np.array_equal(self.time_s, other.time_s)
            and np.array_equal(self.speed_mps, other.speed_mps)
            and np.array_equal(self.grade_rad, other.grade_rad)
        )

    def __hash__(self) -> int:
        return hash((self.name, self.n_samples))

    def samples_sha256(self) -> str:
        """SHA-256 (hex) of the samples, speed and gradient: what a result computed on the
        cycle depends on (the name, source and description do not change it), so a key of
        cached or resumed results that changes whenever a trace file's contents do."""
        h = hashlib.sha256(np.ascontiguousarray(self.speed_mps).tobytes())
        h.update(np.ascontiguousarray(self.grade_rad).tobytes())
        return h.hexdigest()

    def __repr__(self) -> str:
        return (
            f"Cycle(name={self.name!r}, duration_s={self.duration_s:g}, "
            f"distance_km={self.distance_km:.4f}, max_speed_kmh={self.max_speed_kmh:.4g}, "
            f"source={self.source!r})"
        )

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Unpickled arrays come back writeable: freeze them again.
        for key, value in state.items():
            object.__setattr__(self, key, value)
        for value in state.values():
            if isinstance(value, np.ndarray):
                value.flags.writeable = False


def concatenate(
    cycles: Sequence[Cycle], name: str, source: str | None = None, description: str = ""
) -> Cycle:
    """Join cycles end to start into one, sharing each joint sample.

    Parameters
    ----------
    cycles : sequence of Cycle
        At least one cycle; each must start at the speed the previous one ends at (within
        ``JOIN_TOLERANCE_MPS``). At a joint the earlier cycle's last sample is kept.
    name : str
        Name of the result.
    source : str, optional
        Provenance; by default the distinct sources joined with ``" + "``.
    description : str, optional
        Free text.

    Returns
    -------
    Cycle
        Duration is the sum of the parts' durations.
    """
    cycles = list(cycles)
    if not cycles:
        raise CycleError("concatenate() needs at least one cycle")
    for k, (a, b) in enumerate(itertools.pairwise(cycles)):
        step = abs(float(a.speed_mps[-1]) - float(b.speed_mps[0]))
        if step > JOIN_TOLERANCE_MPS:
            raise CycleError(
                f"cannot join cycle {k} ({a.name!r}, ends at {a.speed_mps[-1] * KMH_PER_MPS:.4g} "
                f"km/h) to cycle {k + 1} ({b.name!r}, starts at "
                f"{b.speed_mps[0] * KMH_PER_MPS:.4g} km/h): speeds must match at the joint; trim "
                "or pad the trace so that it ends at the speed it starts at"
            )
    speed = np.concatenate([cycles[0].speed_mps, *(c.speed_mps[1:] for c in cycles[1:])])
    grade = np.concatenate([cycles[0].grade_rad, *(c.grade_rad[1:] for c in cycles[1:])])
    if source is None:
        source = " + ".join(dict.fromkeys(c.source for c in cycles))
    return Cycle(name, np.arange(speed.size, dtype=np.float64), speed, grade, source, description)


# Shipped cycles ----------------------------------------------------------------------------


def list_cycles() -> list[str]:
    """Names of the shipped cycles.

    Order: European regulation (ECE-15, EUDC, NEDC), the thesis' cycles (THESIS-URBAN,
    THESIS-NEDC, THESIS-HIGHWAY), WLTP (WLTC-3B), US EPA (UDDS, HWFET, US06, FTP-75).
    """
    return list(_SHIPPED)


def _normalise(name: str) -> str:
    # "nedc", "ece15", "Thesis_Urban", "ftp 75" all find their cycle.
    return re.sub(r"[^0-9A-Z]", "", name.upper())


_BY_KEY = {_normalise(name): name for name in _SHIPPED}


def _data_dir() -> Any:
    """The shipped CSV directory: the installed package, else the source tree's ``cycles/``."""
    try:
        return importlib.resources.files("hev_gym.cycles_data")
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "cycles"


@functools.cache
def _load_shipped(name: str) -> Cycle:
    resource = _data_dir().joinpath(f"{name.lower()}.csv")
    with importlib.resources.as_file(resource) as path:
        if not Path(path).is_file():
            raise CycleError(
                f"shipped cycle {name!r} is missing its data file {path}; reinstall hev-gym or "
                "run scripts/build_cycles.py"
            )
        return read_cycle_csv(path, name=name)


def _exists(name: str) -> bool:
    """Whether ``name`` names an existing file (False for a name the OS refuses, e.g. too
    long: it is no file's)."""
    try:
        return Path(name).exists()
    except (OSError, ValueError):
        return False


def load_cycle(name_or_path: str | os.PathLike[str]) -> Cycle:
    """Load a shipped cycle by name, or a CSV file by path.

    Parameters
    ----------
    name_or_path : str or os.PathLike
        A shipped name from :func:`list_cycles` -- case, hyphens, underscores and spaces do not
        matter (``"nedc"``, ``"ece15"``) -- or the path of a CSV file. A string that is a shipped
        name is taken as the name; ``os.PathLike`` objects are always paths.

    Returns
    -------
    Cycle
        Shipped cycles are cached and shared (they are immutable).

    Raises
    ------
    CycleError
        Unknown name (the message lists the valid names), missing file, or a bad CSV.
    """
    if isinstance(name_or_path, str):
        if not name_or_path.strip():
            raise CycleError(
                f"the cycle name is empty; shipped cycles are: {', '.join(_SHIPPED)}, or give "
                "the path of a CSV file"
            )
        key = _normalise(name_or_path)
        if key in _BY_KEY:
            return _load_shipped(_BY_KEY[key])
        looks_like_path = (
            name_or_path.lower().endswith((".csv", ".txt"))
            or any(sep in name_or_path for sep in ("/", "\\", os.sep))
            or _exists(name_or_path)
        )
        if not looks_like_path:
            raise CycleError(
                f"unknown cycle {one_line(name_or_path)}; shipped cycles are: "
                f"{', '.join(_SHIPPED)} (case-insensitive), or give the path of a CSV file"
            )
    elif not isinstance(name_or_path, os.PathLike):
        raise CycleError(
            f"load_cycle() takes a cycle name or a path, got {type(name_or_path).__name__}"
        )
    return read_cycle_csv(name_or_path)


# CSV reading -------------------------------------------------------------------------------


class _Lines:
    """Decoded, non-comment lines of a binary file, tracking the file line number.

    Decoding line by line gives exact line numbers for bad bytes and keeps memory flat; comment
    lines before the header feed ``meta``.
    """

    def __init__(self, f: BinaryIO, label: str) -> None:
        self.f = f
        self.label = label
        self.lineno = 0
        self.meta: dict[str, list[str]] = {}
        self.header_seen = False

    def __iter__(self) -> Iterator[str]:
        while True:
            raw = self.f.readline(MAX_LINE_BYTES + 1)
            if not raw:
                return
            self.lineno += 1
            if len(raw) > MAX_LINE_BYTES:
                raise CycleError(
                    f"{self.label}: line {self.lineno} is longer than {MAX_LINE_BYTES} bytes; "
                    "this does not look like a cycle CSV"
                )
            if self.lineno == 1:
                if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
                    raise CycleError(
                        f"{self.label}: line 1: the file is UTF-16 text, not UTF-8; save it as "
                        "UTF-8 (e.g. 'CSV UTF-8')"
                    )
                raw = raw.removeprefix(b"\xef\xbb\xbf")  # byte-order mark from spreadsheets
            if b"\r" in raw.rstrip(b"\r\n"):
                raise CycleError(
                    f"{self.label}: line {self.lineno} holds a carriage return (CR) inside "
                    "the line: the file has classic-Mac CR-only line endings; save it with LF "
                    "or CRLF line endings"
                )
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise CycleError(
                    f"{self.label}: line {self.lineno} is not UTF-8 text (undecodable byte "
                    f"0x{raw[exc.start]:02x} at column {exc.start + 1}); save the file as UTF-8 "
                    "CSV"
                ) from None
            stripped = line.strip()
            if not stripped:
                continue
            if stripped.startswith("#"):
                match = _META_RE.match(stripped)
                if match and not self.header_seen:
                    self.meta.setdefault(match.group(1).lower(), []).append(match.group(2))
                continue
            yield line


@dataclass(frozen=True)
class _Columns:
    n: int
    time: int
    speed: int
    speed_scale: float  # to m/s
    grade: int | None
    grade_is_percent: bool
    names: tuple[str, ...]


def _parse_header(row: list[str], line: int, label: str) -> _Columns:
    names = tuple(cell.strip() for cell in row)
    time = speed = grade = None
    speed_scale = 1.0
    grade_is_percent = False
    where = f"{label}: line {line} (header)"
    if len(names) == 1 and any(sep in names[0] for sep in (";", "\t", "|")):
        raise CycleError(
            f"{where}: one column {_quoted(names[0])}; columns must be separated by commas, "
            "e.g. 'time_s,speed_kmh'"
        )
    for j, raw_name in enumerate(names):
        col = raw_name.lower()
        at = f"{where}, column {j + 1}"
        if col in _TIME_COLUMNS:
            if time is not None:
                raise CycleError(
                    f"{at}: second time column {_quoted(raw_name)} (first was "
                    f"{_quoted(names[time])}); "
                    f"give exactly one of {', '.join(_TIME_COLUMNS)}"
                )
            time = j
        elif col in _SPEED_COLUMNS:
            if speed is not None:
                raise CycleError(
                    f"{at}: second speed column {_quoted(raw_name)} (first was "
                    f"{_quoted(names[speed])}); give exactly one of "
                    f"{', '.join(_SPEED_COLUMNS)}"
                )
            speed, speed_scale = j, _SPEED_COLUMNS[col]
        elif col in _GRADE_COLUMNS:
            if grade is not None:
                raise CycleError(
                    f"{at}: second grade column {_quoted(raw_name)} (first was "
                    f"{_quoted(names[grade])}); give at most one of "
                    f"{', '.join(_GRADE_COLUMNS)}"
                )
            grade, grade_is_percent = j, col == "grade_percent"
        elif col in ("speed", "grade"):
            valid = _SPEED_COLUMNS if col == "speed" else _GRADE_COLUMNS
            raise CycleError(
                f"{at}: column {_quoted(raw_name)} has no unit; put the unit in its name: "
                f"one of {', '.join(valid)}"
            )
        elif col.startswith(("speed_", "grade_", "time_")):
            stem, unit = col.split("_", 1)
            valid = {
                "speed": tuple(_SPEED_COLUMNS),
                "grade": _GRADE_COLUMNS,
                "time": _TIME_COLUMNS,
            }[stem]
            raise CycleError(
                f"{at}: unknown unit {_quoted(unit)} in column {_quoted(raw_name)}; valid "
                f"{stem} columns: {', '.join(valid)}"
            )
        elif not col:
            raise CycleError(f"{at}: empty column name; valid columns are {_VALID_COLUMNS}")
        else:
            raise CycleError(
                f"{at}: unknown column {_quoted(raw_name)}; valid columns are {_VALID_COLUMNS}"
            )
    if time is None or speed is None:
        missing = "time" if time is None else "speed"
        valid = _TIME_COLUMNS if time is None else tuple(_SPEED_COLUMNS)
        raise CycleError(
            f"{where}: no {missing} column in {one_line(list(names))}; add one of "
            f"{', '.join(valid)}"
        )
    return _Columns(len(names), time, speed, speed_scale, grade, grade_is_percent, names)


def _quoted(text: str) -> str:
    """A cell or column name as a message quotes it (:data:`QUOTED_CELL_CHARS`)."""
    return one_line(text, QUOTED_CELL_CHARS)


def _shown(cell: str) -> str:
    """A number's cell as a message shows it, unquoted (:data:`QUOTED_CELL_CHARS`)."""
    return shorten(cell.strip(), QUOTED_CELL_CHARS)


#: a number as a cycle CSV writes it: ASCII digits, an optional sign, decimal point and
#: exponent. ``float`` alone would also take ``1_0`` (10), other scripts' digits (``١٠``)
#: and ``nan``/``inf`` words.
_NUMBER_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_NON_FINITE = frozenset({"nan", "inf", "infinity"})


def _number(cell: str, line: int, column: str, label: str) -> float:
    text = cell.strip()
    if _NUMBER_RE.fullmatch(text):
        value = float(text)
        if math.isfinite(value):
            return value
    elif text.lower().lstrip("+-") not in _NON_FINITE:
        raise CycleError(
            f"{label}: line {line}, column {column!r}: {_quoted(text)} is not a number; "
            "write a plain decimal number such as 12.5, -3 or 1e3 (ASCII digits, no "
            "underscores or separators)"
        )
    raise CycleError(
        f"{label}: line {line}, column {column!r}: {_quoted(text)} is not "
        "allowed; values must be finite numbers"
    )


def read_cycle_csv(path: str | os.PathLike[str], name: str | None = None) -> Cycle:
    """Read a cycle CSV (format in the module docstring), resampled to 1 Hz from t = 0.

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file (UTF-8).
    name : str, optional
        Name of the cycle; by default the file's ``# name:`` comment, else the file name stem.

    Returns
    -------
    Cycle
        Speed [m/s] and grade [rad] linearly interpolated onto t0, t0 + 1, ... s (t0 = the first
        time stamp) up to the last whole second inside the trace, then shifted to start at 0.
        ``source`` and ``description`` come from ``# source:`` / ``# description:`` comments.

    Raises
    ------
    CycleError
        File not found or unreadable, not UTF-8, empty or fewer than 2 data rows, missing,
        unknown, unit-less or duplicate columns, wrong number of cells, non-numeric, NaN or
        infinite cells, negative speed, time not strictly increasing, fewer than 2 samples at
        1 Hz, more than ``MAX_SAMPLES`` rows or samples, or a file larger than
        ``MAX_FILE_BYTES``. The message names the line and column.
    """
    p = Path(path)
    label = str(p)
    # a regular file (no FIFO or device, which would hang or never end) of MAX_FILE_BYTES at most
    f = open_input(p, "cycle CSV", CycleError, MAX_FILE_BYTES,
                   "; split the trace or resample it to 1 Hz")
    with f:
        lines = _Lines(f, label)
        t_raw, v_raw, g_raw = array("d"), array("d"), array("d")
        columns: _Columns | None = None
        header_line = last_line = 0
        reader = csv.reader(lines)
        while True:
            try:
                row = next(reader)
            except StopIteration:
                break
            except csv.Error as exc:
                raise CycleError(f"{label}: line {lines.lineno}: malformed CSV ({exc})") from None
            line = lines.lineno
            if columns is None:
                columns = _parse_header(row, line, label)
                header_line = line
                lines.header_seen = True
                continue
            if len(row) != columns.n:
                raise CycleError(
                    f"{label}: line {line}: {len(row)} values, expected {columns.n} "
                    f"({', '.join(columns.names)})"
                )
            if len(t_raw) >= MAX_SAMPLES:
                raise CycleError(
                    f"{label}: line {line}: more than {MAX_SAMPLES} data rows; "
                    "split the trace or lower its sampling rate"
                )
            t = _number(row[columns.time], line, columns.names[columns.time], label)
            v = _number(row[columns.speed], line, columns.names[columns.speed], label)
            if v < 0.0:
                raise CycleError(
                    f"{label}: line {line}, column {columns.names[columns.speed]!r}:"
                    f" negative speed {_shown(row[columns.speed])}; speed must be "
                    ">= 0 (reversing is not modelled)"
                )
            if v * columns.speed_scale > MAX_SPEED_KMH * MPS_PER_KMH:
                raise CycleError(
                    f"{label}: line {line}, column {columns.names[columns.speed]!r}: speed "
                    f"{_shown(row[columns.speed])} is {v * columns.speed_scale * KMH_PER_MPS:.6g}"
                    f" km/h; a road vehicle's speed must be <= {MAX_SPEED_KMH:g} km/h (is "
                    "the unit in the column name right?)"
                )
            if t_raw and not t > t_raw[-1]:
                raise CycleError(
                    f"{label}: line {line}, column {columns.names[columns.time]!r}: time "
                    f"{_shown(row[columns.time])} s does not increase (previous row: "
                    f"{t_raw[-1]:g} s); time must be strictly increasing"
                )
            last_line = line
            t_raw.append(t)
            v_raw.append(v * columns.speed_scale)
            if columns.grade is not None:
                g = _number(row[columns.grade], line, columns.names[columns.grade], label)
                g = math.atan(g / 100.0) if columns.grade_is_percent else g
                if not abs(g) < math.pi / 2:
                    raise CycleError(
                        f"{label}: line {line}, column "
                        f"{columns.names[columns.grade]!r}: grade {g} rad is not "
                        "within (-pi/2, pi/2)"
                    )
                g_raw.append(g)

    if columns is None:
        raise CycleError(
            f"{label}: empty file (no header row); expected a header such as "
            "'time_s,speed_kmh' followed by at least 2 data rows"
        )
    if len(t_raw) < 2:
        got = "no data rows" if not t_raw else f"only one data row (line {last_line})"
        raise CycleError(
            f"{label}: {got} after the header on line {header_line}; need at least 2 samples"
        )
    time_in = np.frombuffer(t_raw, dtype=np.float64)
    speed_in = np.frombuffer(v_raw, dtype=np.float64)
    grade_in = np.frombuffer(g_raw, dtype=np.float64) if columns.grade is not None else None
    speed, grade = _resample_1hz(time_in, speed_in, grade_in, label)

    meta = lines.meta
    cycle_name = name or (meta["name"][0] if meta.get("name") else None) or p.stem
    source = " ".join(meta.get("source", [])) or f"CSV file {p.name}"
    description = " ".join(meta.get("description", []))
    return Cycle(
        cycle_name, np.arange(speed.size, dtype=np.float64), speed, grade, source, description
    )


def _resample_1hz(
    time_s: np.ndarray, speed_mps: np.ndarray, grade_rad: np.ndarray | None, label: str
) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation onto t0, t0 + 1, ... (shifted to 0); grade defaults to 0."""
    rel = time_s - time_s[0]
    span_s = float(rel[-1])
    if span_s + _TIME_TOLERANCE_S < 1.0:
        raise CycleError(
            f"{label}: the trace spans only {span_s:g} s; need at least 1 s (2 samples at 1 Hz)"
        )
    n = math.floor(span_s + _TIME_TOLERANCE_S) + 1
    if n > MAX_SAMPLES:
        raise CycleError(
            f"{label}: the trace spans {span_s:g} s, more than {MAX_SAMPLES} samples "
            "at 1 Hz; is the time column in seconds?"
        )
    spacing_s = float(np.median(np.diff(rel)))
    if spacing_s > MAX_SAMPLE_SPACING_S:
        raise CycleError(
            f"{label}: the samples are {spacing_s:g} s apart (median); a driving trace is "
            f"sampled every {MAX_SAMPLE_SPACING_S:g} s or more often — is the time column in "
            "seconds (not milliseconds)?"
        )
    grid = np.arange(n, dtype=np.float64)
    if rel.size == n and np.array_equal(rel, grid):
        speed = speed_mps.copy()  # already 1 Hz: keep the values bit for bit
        grade = np.zeros(n) if grade_rad is None else grade_rad.copy()
    elif float(np.median(np.diff(rel))) < 1.0 - _TIME_TOLERANCE_S:
        # faster than 1 Hz (a 10 Hz logger, GPS noise): each second is the mean of the trace
        # over that second, not one point of it, so noise is not taken as acceleration
        speed = _second_means(rel, speed_mps, n)
        grade = np.zeros(n) if grade_rad is None else _second_means(rel, grade_rad, n)
    else:
        speed = np.interp(grid, rel, speed_mps)
        grade = np.zeros(n) if grade_rad is None else np.interp(grid, rel, grade_rad)
    return speed, grade


def _second_means(rel: np.ndarray, y: np.ndarray, n: int) -> np.ndarray:
    """The mean of the linear interpolant of ``y`` over [k - 0.5, k + 0.5] (within the trace)
    for k = 0 ... n - 1; the first and last samples stay point values (a trace that starts
    and ends at rest still does)."""
    span = float(rel[-1])
    dt = np.diff(rel)
    area = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * dt)])
    slope = np.diff(y) / dt

    def integral(t: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(rel, t, side="right") - 1, 0, rel.size - 2)
        h = t - rel[i]
        return area[i] + y[i] * h + 0.5 * slope[i] * h * h

    k = np.arange(n, dtype=np.float64)
    a, b = np.clip(k - 0.5, 0.0, span), np.clip(k + 0.5, 0.0, span)
    out = (integral(b) - integral(a)) / (b - a)
    out[0], out[-1] = np.interp([0.0, k[-1]], rel, y)
    return np.maximum(out, 0.0) if np.all(y >= 0) else out
