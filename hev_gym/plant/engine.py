"""Engine models: fuel rate, full-load and motoring (drag) torque of the combustion engine.

The van's 1.8 L, 55 kW, 175 Nm diesel (Ford Duratorq) ran on Ford's own fuel map, which is not
published (thesis §5.2.2; docs/model.md, "Engine"). We ship our own model instead,
:class:`WillansEngine`, calibrated by ``experiments/calibrate_engine.py`` against the measured
VW 1.9 TDI map of NREL's ADVISOR library (the fit, the data and its errors are in
``docs/engine_calibration.md``). A user may load any measured map instead with
:meth:`MapEngine.from_csv`.

Conventions (both models):

* SI inside: speeds in rad/s, torques in N·m, powers in W, fuel rates in g/s. Units are in the
  names.
* Every method takes scalars or numpy arrays of any shape and broadcasts them; nothing loops over
  elements in Python. Scalars in give numpy scalars out.
* ``fuel_rate_gps`` is the fuel rate of a **fuelled** engine. Torque <= 0 gives the no-load fuel
  rate at that speed, and the result is never below it nor negative. Whether the engine is
  fuelled at all -- off, or motored with fuel cut-off (then the crankshaft sees
  ``-drag_torque_nm``) -- is the plant's decision, not the engine's.
* Speeds outside ``[idle_speed_radps, max_speed_radps]`` are evaluated at the nearest end of that
  range by ``fuel_rate_gps`` (the plant must keep the engine inside it; below idle the clutch
  slips), and ``max_torque_nm`` is 0 there. NaN in gives NaN out.
* ``drag_torque_nm`` is the motoring torque as a **positive magnitude** (fuel cut-off, the
  engine being dragged by the driveline).
"""

from __future__ import annotations

import csv
import itertools
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from hev_gym.errors import HevGymError, ParameterError
from hev_gym.params import check_non_negative, check_positive
from hev_gym.units import RADPS_PER_RPM

__all__ = [
    "EngineMapError",
    "EngineModel",
    "MapEngine",
    "WillansEngine",
    "default_engine",
]


class EngineMapError(HevGymError):
    """A measured engine map file is missing or malformed (a ``ValueError``)."""


@runtime_checkable
class EngineModel(Protocol):
    """What the plant needs from an engine (see the module docstring for the conventions)."""

    @property
    def idle_speed_radps(self) -> float:
        """Idle speed [rad/s]; the lowest speed at which the engine runs."""
        ...

    @property
    def max_speed_radps(self) -> float:
        """Highest allowed speed [rad/s] (rev limit of the full-load curve)."""
        ...

    @property
    def idle_fuel_gps(self) -> float:
        """Fuel rate [g/s] at idle speed and zero torque."""
        ...

    @property
    def rated_power_w(self) -> float:
        """Maximum of ``max_torque_nm(w) * w`` over the speed range [W]."""
        ...

    def max_torque_nm(self, speed_radps):
        """Full-load torque [N·m] (>= 0); 0 outside ``[idle, max]`` speed."""
        ...

    def drag_torque_nm(self, speed_radps):
        """Motoring (closed-throttle, fuel cut-off) friction torque [N·m], a positive magnitude."""
        ...

    def fuel_rate_gps(self, speed_radps, torque_nm):
        """Fuel rate [g/s] of the fuelled engine (>= no-load rate >= 0)."""
        ...


# ---------------------------------------------------------------------------------------------
# our own model
# ---------------------------------------------------------------------------------------------

_RPM = RADPS_PER_RPM

# Calibrated by experiments/calibrate_engine.py (see docs/engine_calibration.md); paste its output
# here when re-fitting. Full-load curve: the VW 1.9 TDI curve with torque x 175/217, the 4000 rpm
# point raised so that 55 kW is reached at 4000 rpm, extended to 4500 rpm along the governor droop.
_FULL_LOAD_RPM = (
    900.0, 1200.0, 1600.0, 1900.0, 2800.0, 3600.0, 3900.0, 4000.0, 4100.0, 4400.0, 4500.0,
)
_FULL_LOAD_NM = (98.31, 123.37, 162.24, 175.12, 159.8, 141.87, 132.72, 131.3, 116.95, 83.2, 71.96)


@dataclass(frozen=True)
class WillansEngine:
    """Willans-type fuel-rate model with a no-load floor (our default 1.8 L diesel).

    With ``x = w / ref_speed_radps`` and ``tau = T / ref_torque_nm``, the speed ``w`` clamped to
    ``[idle_speed_radps, max_speed_radps]`` and the torque ``T`` to ``[0, peak full-load torque]``::

        m_noload(w)    = idle_fuel_gps + a1 (x - x_idle) + a2 (x^2 - x_idle^2)          [g/s]
        m_willans(w,T) = b0 + b1 x + b2 x^2
                         + (T w / lhv_j_per_g) (g00 + g10 x + g20 x^2
                                                + g01 tau + g11 x tau + g02 tau^2)
        fuel_rate      = max(m_noload, m_willans)

    ``m_willans`` is a Willans line: ``b0 + b1 x + b2 x^2`` is its zero-torque intercept (the fuel
    equivalent of friction and pumping) and the bracket is the inverse of the (speed- and
    load-dependent) efficiency of the load part; its marginal efficiency stays within about
    0.35-0.55 inside the full-load curve. ``m_noload`` is the fuel rate of the unloaded engine,
    which the measured map shows above the Willans line's intercept: at light load (below about
    7-18 N·m) the fuel rate stays at the no-load floor, as in the measured map. The floor makes
    ``fuel_rate_gps(w, 0) == m_noload(w)``, so idle fuel is exactly ``idle_fuel_gps``.

    The load part is energy: changing ``lhv_j_per_g`` changes its fuel mass, not its efficiency.

    :param idle_speed_radps: idle speed (900 rpm).
    :param max_speed_radps: highest speed (4500 rpm; the measured map ends at 4400 rpm, the last
        100 rpm follow the governor droop of the full-load curve).
    :param idle_fuel_gps: fuel rate at idle speed and zero torque (0.16 g/s, thesis Table 6.1
        and the measured VW map).
    :param noload_coeffs_gps: ``(a1, a2)`` [g/s].
    :param willans_offset_gps: ``(b0, b1, b2)`` [g/s].
    :param inverse_efficiency: ``(g00, g10, g20, g01, g11, g02)`` [-].
    :param ref_speed_radps: speed normalisation (4000 rpm).
    :param ref_torque_nm: torque normalisation (175 N·m).
    :param full_load_speed_radps: breakpoints of the full-load curve, from idle to max speed.
    :param full_load_torque_nm: full-load torque at those breakpoints, linearly interpolated.
    :param drag_coeffs_nm: ``(d1, d2)``: motoring torque ``d1 x + d2 x^2`` [N·m] (speed clamped
        to ``[0, max_speed_radps]``); the ADVISOR closed-throttle curve of the same engine,
        scaled like the torque.
    :param lhv_j_per_g: lower heating value of the fuel [J/g] (diesel 42.9 MJ/kg; the plant's
        fuel constants live in ``hev_gym.plant.fuel``).
    """

    idle_speed_radps: float = 900.0 * _RPM
    max_speed_radps: float = 4500.0 * _RPM
    idle_fuel_gps: float = 0.16
    noload_coeffs_gps: tuple[float, float] = (0.28185703, 1.2090759)
    willans_offset_gps: tuple[float, float, float] = (0.20676249, -0.84910355, 1.9656924)
    inverse_efficiency: tuple[float, float, float, float, float, float] = (
        3.274154, -2.2993453, 0.89226363, -0.025170494, 0.7952165, -0.34857848,
    )
    ref_speed_radps: float = 4000.0 * _RPM
    ref_torque_nm: float = 175.0
    full_load_speed_radps: tuple[float, ...] = tuple(r * _RPM for r in _FULL_LOAD_RPM)
    full_load_torque_nm: tuple[float, ...] = _FULL_LOAD_NM
    drag_coeffs_nm: tuple[float, float] = (67.21824, 39.283301)
    lhv_j_per_g: float = 42_900.0

    def __post_init__(self) -> None:
        where = "WillansEngine"
        check_positive(
            where,
            idle_speed_radps=self.idle_speed_radps,
            max_speed_radps=self.max_speed_radps,
            ref_speed_radps=self.ref_speed_radps,
            ref_torque_nm=self.ref_torque_nm,
            lhv_j_per_g=self.lhv_j_per_g,
        )
        check_non_negative(where, idle_fuel_gps=self.idle_fuel_gps)
        if self.max_speed_radps <= self.idle_speed_radps:
            raise ParameterError(f"{where}: max_speed_radps must exceed idle_speed_radps")
        for name, n in (
            ("noload_coeffs_gps", 2),
            ("willans_offset_gps", 3),
            ("inverse_efficiency", 6),
            ("drag_coeffs_nm", 2),
        ):
            value = getattr(self, name)
            if len(value) != n or not all(_finite_number(v) for v in value):
                raise ParameterError(f"{where}.{name} must be {n} finite numbers, got {value!r}")
        _check_curve(
            where, self.full_load_speed_radps, self.full_load_torque_nm,
            self.idle_speed_radps, self.max_speed_radps,
        )
        x = np.linspace(0.0, self.max_speed_radps / self.ref_speed_radps, 65)
        d1, d2 = self.drag_coeffs_nm
        if np.any(x * (d1 + d2 * x) < 0.0):
            raise ParameterError(f"{where}.drag_coeffs_nm give a negative drag torque")
        # the two zero-torque lines of the class docstring: the no-load floor must be >= 0
        # over the speed range (so that fuel >= 0 everywhere), and the Willans line's intercept
        # at most the idle fuel at idle
        a1, a2 = self.noload_coeffs_gps
        b0, b1, b2 = self.willans_offset_gps
        xi = self.idle_speed_radps / self.ref_speed_radps
        xs = np.linspace(self.idle_speed_radps, self.max_speed_radps, 65) / self.ref_speed_radps
        if np.any(self.idle_fuel_gps + a1 * (xs - xi) + a2 * (xs * xs - xi * xi) < 0.0):
            raise ParameterError(f"{where}: the no-load fuel rate is negative in the speed range")
        if b0 + b1 * xi + b2 * xi * xi > self.idle_fuel_gps:
            raise ParameterError(
                f"{where}: the Willans line lies above idle_fuel_gps at idle; idle fuel would not "
                "be idle_fuel_gps"
            )

    @classmethod
    def default(cls) -> WillansEngine:
        """The calibrated 1.8 L, 55 kW, 175 N·m diesel (see ``docs/engine_calibration.md``)."""
        return cls()

    # -- the model -------------------------------------------------------------------------

    def fuel_rate_gps(self, speed_radps, torque_nm):
        """Fuel rate [g/s] of the fuelled engine; broadcasts; always >= the no-load rate >= 0.

        Computed by the compiled plant step's own fuel model
        (:func:`hev_gym.plant.kernel.fuel_rate_gps`)."""
        from hev_gym.plant import kernel  # (the kernel imports this module)

        return kernel.fuel_rate_gps(self, speed_radps, torque_nm)

    def max_torque_nm(self, speed_radps):
        """Full-load torque [N·m]: the breakpoints linearly interpolated; 0 outside [idle, max]."""
        return np.interp(
            speed_radps, self.full_load_speed_radps, self.full_load_torque_nm, left=0.0, right=0.0
        )

    def drag_torque_nm(self, speed_radps):
        """Motoring torque [N·m] (positive magnitude); constant above max speed, 0 at standstill."""
        d1, d2 = self.drag_coeffs_nm
        x = np.clip(speed_radps, 0.0, self.max_speed_radps)
        x = x / self.ref_speed_radps
        return x * (d2 * x + d1)

    # -- derived ----------------------------------------------------------------------------

    @property
    def peak_torque_nm(self) -> float:
        """Highest full-load torque [N·m]."""
        return max(self.full_load_torque_nm)

    @property
    def rated_power_w(self) -> float:
        """Maximum power of the full-load curve [W]."""
        return _max_power(self.full_load_speed_radps, self.full_load_torque_nm)[0]

    @property
    def rated_speed_radps(self) -> float:
        """Speed of the maximum power [rad/s]."""
        return _max_power(self.full_load_speed_radps, self.full_load_torque_nm)[1]


def default_engine() -> WillansEngine:
    """The project's default engine: :meth:`WillansEngine.default`."""
    return WillansEngine.default()


# ---------------------------------------------------------------------------------------------
# a user's measured map
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MapEngine:
    """A measured fuel map on a rectilinear speed x torque grid, with its full-load curve.

    ``fuel_rate_gps`` interpolates the map bilinearly. The speed is clamped to the engine's
    range ``[idle_speed_radps, max_speed_radps]`` and to the grid, the torque to
    ``[max(0, first torque of the grid), last torque of the grid]``: outside the grid the value
    at its edge is used (no extrapolation), and torque <= 0 gives the zero-torque column when the
    grid has one. The result is >= 0 because the map is (checked at construction). Torques above
    the full-load curve are not rejected here: the plant limits the torque with
    ``max_torque_nm``.

    ``max_torque_nm`` interpolates the full-load curve linearly and is 0 outside
    ``[idle_speed_radps, max_speed_radps]``. ``drag_torque_nm`` interpolates the closed-throttle
    curve (as a positive magnitude) linearly from 0 at standstill, constant beyond its last
    speed; without a closed-throttle curve it is 0 (the engine is then assumed to motor freely,
    which a user should avoid by giving the curve).

    Arrays are converted to read-only float arrays. Build from files with :meth:`from_csv`.

    :param speed_axis_radps: grid speeds, strictly increasing (n).
    :param torque_axis_nm: grid torques, strictly increasing (m).
    :param fuel_map_gps: fuel rate [g/s] (n, m), finite and >= 0.
    :param full_load_speed_radps: speeds of the full-load curve, strictly increasing.
    :param full_load_torque_nm: full-load torque, >= 0.
    :param drag_torque_nm_curve: motoring torque magnitude at ``full_load_speed_radps`` (>= 0),
        or ``None``.
    :param idle_speed_radps: idle speed; default: first speed of the full-load curve.
    :param max_speed_radps: highest speed; default: last speed of the full-load curve.
    """

    speed_axis_radps: np.ndarray
    torque_axis_nm: np.ndarray
    fuel_map_gps: np.ndarray
    full_load_speed_radps: np.ndarray
    full_load_torque_nm: np.ndarray
    drag_torque_nm_curve: np.ndarray | None = None
    idle_speed_radps: float | None = None
    max_speed_radps: float | None = None

    def __post_init__(self) -> None:
        where = "MapEngine"

        def frozen(name: str, ndim: int) -> np.ndarray:
            arr = np.array(getattr(self, name), dtype=float)
            if arr.ndim != ndim or not np.all(np.isfinite(arr)):
                raise ParameterError(f"{where}.{name} must be a finite {ndim}-D array")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
            return arr

        s = frozen("speed_axis_radps", 1)
        t = frozen("torque_axis_nm", 1)
        f = frozen("fuel_map_gps", 2)
        fs = frozen("full_load_speed_radps", 1)
        ft = frozen("full_load_torque_nm", 1)
        for name, axis in (("speed_axis_radps", s), ("torque_axis_nm", t)):
            if axis.size < 2 or np.any(np.diff(axis) <= 0):
                raise ParameterError(f"{where}.{name} must have >= 2 strictly increasing values")
        if f.shape != (s.size, t.size):
            raise ParameterError(
                f"{where}.fuel_map_gps has shape {f.shape}, expected {(s.size, t.size)}"
            )
        if np.any(f < 0):
            raise ParameterError(f"{where}.fuel_map_gps must be >= 0")
        if t[-1] <= 0:
            raise ParameterError(f"{where}.torque_axis_nm must reach positive torques")
        if fs.size < 2 or np.any(np.diff(fs) <= 0) or fs.shape != ft.shape or np.any(ft < 0):
            raise ParameterError(
                f"{where}: full-load curve needs >= 2 strictly increasing speeds and torques >= 0"
            )
        if self.drag_torque_nm_curve is not None:
            d = frozen("drag_torque_nm_curve", 1)
            if d.shape != fs.shape or np.any(d < 0):
                raise ParameterError(
                    f"{where}.drag_torque_nm_curve must match the full-load speeds and be >= 0"
                )
        idle = float(fs[0]) if self.idle_speed_radps is None else float(self.idle_speed_radps)
        top = float(fs[-1]) if self.max_speed_radps is None else float(self.max_speed_radps)
        check_positive(where, idle_speed_radps=idle, max_speed_radps=top)
        if top <= idle:
            raise ParameterError(f"{where}: max_speed_radps must exceed idle_speed_radps")
        if idle < fs[0] or top > fs[-1]:
            raise ParameterError(
                f"{where}: the full-load curve ({fs[0]:.6g}..{fs[-1]:.6g} rad/s) must cover "
                f"idle_speed_radps..max_speed_radps ({idle:.6g}..{top:.6g} rad/s)"
            )
        object.__setattr__(self, "idle_speed_radps", idle)
        object.__setattr__(self, "max_speed_radps", top)

    # -- loading ---------------------------------------------------------------------------

    @classmethod
    def from_csv(
        cls,
        fuel_map_path: str | Path,
        max_torque_path: str | Path,
        *,
        torque_scale: float = 1.0,
        fuel_scale: float = 1.0,
        idle_speed_radps: float | None = None,
        max_speed_radps: float | None = None,
    ) -> MapEngine:
        """Load a fuel map and its full-load curve from CSV files (ADVISOR-export layout).

        Fuel map: any number of ``#`` comment lines, a header ``speed_rad_s\\torque_Nm,t1,t2,...``
        (or ``speed_rpm\\torque_Nm``; rpm is converted), then one row ``speed,fuel1,fuel2,...``
        per speed, fuel rates in g/s. Full-load curve: a header naming ``speed_rad_s`` and/or
        ``speed_rpm``, ``max_torque_Nm`` and optionally ``closed_throttle_torque_Nm`` (<= 0:
        negative numbers are drag), then one row per speed. Blank lines are skipped. Anything
        else raises :class:`EngineMapError` naming the file and line.

        :param torque_scale: multiplies every torque (map axis, full-load and closed-throttle
            curves). Alone it changes the BSFC by ``1 / torque_scale``; to scale an engine by
            displacement (ADVISOR style) pass the same ``fuel_scale``.
        :param fuel_scale: multiplies every fuel rate.
        """
        check_positive("MapEngine.from_csv", torque_scale=torque_scale, fuel_scale=fuel_scale)
        from hev_gym.inputs import check_name

        for p in (fuel_map_path, max_torque_path):  # (Path("") would be the working directory)
            check_name(p, "engine-map CSV", EngineMapError)
        speed, torque, fuel = _read_fuel_map(Path(fuel_map_path))
        fl_speed, fl_torque, ct_torque = _read_max_torque(Path(max_torque_path))
        drag = None if ct_torque is None else -ct_torque * torque_scale
        return cls(
            speed_axis_radps=speed,
            torque_axis_nm=torque * torque_scale,
            fuel_map_gps=fuel * fuel_scale,
            full_load_speed_radps=fl_speed,
            full_load_torque_nm=fl_torque * torque_scale,
            drag_torque_nm_curve=drag,
            idle_speed_radps=idle_speed_radps,
            max_speed_radps=max_speed_radps,
        )

    # -- the model -------------------------------------------------------------------------

    def fuel_rate_gps(self, speed_radps, torque_nm):
        """Fuel rate [g/s], bilinear in the map with clamping (see the class docstring), by the
        compiled plant step's own fuel model (:func:`hev_gym.plant.kernel.fuel_rate_gps`)."""
        from hev_gym.plant import kernel  # (the kernel imports this module)

        return kernel.fuel_rate_gps(self, speed_radps, torque_nm)

    def max_torque_nm(self, speed_radps):
        """Full-load torque [N·m], linear in the curve, 0 outside ``[idle, max]`` speed."""
        w = np.asarray(speed_radps, dtype=float)
        torque = np.interp(w, self.full_load_speed_radps, self.full_load_torque_nm)
        inside = (w >= self.idle_speed_radps) & (w <= self.max_speed_radps)
        return np.where(inside, torque, 0.0)[()]  # [()]: a scalar for a scalar

    def drag_torque_nm(self, speed_radps):
        """Motoring torque magnitude [N·m]: linear from 0 at standstill through the curve."""
        w = np.clip(speed_radps, 0.0, None)
        if self.drag_torque_nm_curve is None:
            return w * 0.0
        speeds, drags = self.full_load_speed_radps, self.drag_torque_nm_curve
        if speeds[0] > 0:
            speeds, drags = np.r_[0.0, speeds], np.r_[0.0, drags]
        return np.interp(w, speeds, drags)

    # -- derived ----------------------------------------------------------------------------

    @property
    def idle_fuel_gps(self) -> float:
        """Fuel rate [g/s] at idle speed and zero torque."""
        return float(self.fuel_rate_gps(self.idle_speed_radps, 0.0))

    @property
    def peak_torque_nm(self) -> float:
        """Highest full-load torque in the speed range [N·m]."""
        return float(np.max(self._curve_in_range()[1]))

    @property
    def rated_power_w(self) -> float:
        """Maximum power of the full-load curve in the speed range [W]."""
        return _max_power(*self._curve_in_range())[0]

    @property
    def rated_speed_radps(self) -> float:
        """Speed of the maximum power [rad/s]."""
        return _max_power(*self._curve_in_range())[1]

    def _curve_in_range(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.idle_speed_radps, self.max_speed_radps
        fs = self.full_load_speed_radps
        speeds = np.unique(np.r_[lo, fs[(fs > lo) & (fs < hi)], hi])
        return speeds, np.interp(speeds, fs, self.full_load_torque_nm)


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def _finite_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _check_curve(where, speeds, torques, idle, top) -> None:
    ok = (
        len(speeds) >= 2
        and len(speeds) == len(torques)
        and all(_finite_number(v) for v in (*speeds, *torques))
    )
    if not ok:
        raise ParameterError(f"{where}: the full-load curve needs >= 2 finite (speed, torque)")
    if any(b <= a for a, b in itertools.pairwise(speeds)) or min(torques) < 0:
        raise ParameterError(
            f"{where}: full-load speeds must increase strictly and torques be >= 0"
        )
    ends = (speeds[0], idle), (speeds[-1], top)
    if not all(math.isclose(a, b, rel_tol=1e-9) for a, b in ends):
        raise ParameterError(
            f"{where}: the full-load curve must run from idle_speed_radps to max_speed_radps, "
            f"got {speeds[0]!r}..{speeds[-1]!r}"
        )


def _max_power(speeds, torques) -> tuple[float, float]:
    """(max of T*w, its speed) over a piecewise-linear torque curve, exactly."""
    w = np.asarray(speeds, dtype=float)
    t = np.asarray(torques, dtype=float)
    cand_w = [w]
    slope = np.diff(t) / np.diff(w)
    with np.errstate(divide="ignore", invalid="ignore"):
        # on a segment T = t0 + k (w - w0), dP/dw = t0 - k w0 + 2 k w = 0
        w_star = (slope * w[:-1] - t[:-1]) / (2.0 * slope)
    inside = (slope < 0) & (w_star > w[:-1]) & (w_star < w[1:])
    cand_w.append(w_star[inside])
    ws = np.concatenate(cand_w)
    p = ws * np.interp(ws, w, t)
    k = int(np.argmax(p))
    return float(p[k]), float(ws[k])


# ---------------------------------------------------------------------------------------------
# CSV parsing (csv module only; numbers through float(), nothing evaluated)
# ---------------------------------------------------------------------------------------------


#: the largest engine-map or full-load CSV read (a 1000 x 1000 map is ~10 MB)
MAX_MAP_FILE_BYTES = 16 << 20


def _rows(path: Path):
    """Yield (line number, cells) of the non-comment, non-blank lines of ``path``."""
    import io

    from hev_gym.inputs import open_input

    if not os.path.lexists(path):
        raise EngineMapError(f"{path}: file not found")
    raw = open_input(path, "engine-map CSV", EngineMapError, MAX_MAP_FILE_BYTES)
    with io.TextIOWrapper(raw, encoding="utf-8-sig", newline="") as handle:
        reader = csv.reader(handle)
        try:
            for cells in reader:
                cells = [c.strip() for c in cells]
                if not any(cells) or cells[0].startswith("#"):
                    continue
                yield reader.line_num, cells
        except (csv.Error, UnicodeDecodeError) as exc:
            raise EngineMapError(
                f"{path}:{reader.line_num}: not a readable CSV file ({exc})"
            ) from None


def _number(path: Path, line: int, column: int, text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
        bad = True
    else:
        bad = not math.isfinite(value)
    if bad:
        raise EngineMapError(
            f"{path}:{line}: column {column}: expected a finite number ({what}), got {text!r}"
        )
    return value


def _check_increasing(path: Path, lines: list[int], values: list[float], what: str) -> None:
    for k in range(1, len(values)):
        if values[k] <= values[k - 1]:
            raise EngineMapError(
                f"{path}:{lines[k]}: {what} must increase strictly, got {values[k]!r} "
                f"after {values[k - 1]!r}"
            )


_MAP_CORNERS = {"speed_rad_s\\torque_nm": 1.0, "speed_rpm\\torque_nm": RADPS_PER_RPM}


def _read_fuel_map(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = _rows(path)
    try:
        header_line, header = next(rows)
    except StopIteration:
        raise EngineMapError(
            f"{path}: empty file; expected a header 'speed_rad_s\\torque_Nm,<torques...>'"
        ) from None
    corner = header[0].lower().replace(" ", "")
    if corner not in _MAP_CORNERS:
        raise EngineMapError(
            f"{path}:{header_line}: bad header cell {header[0]!r}; expected "
            "'speed_rad_s\\torque_Nm' or 'speed_rpm\\torque_Nm' (units: speed in rad/s or rpm, "
            "torque in Nm)"
        )
    speed_factor = _MAP_CORNERS[corner]
    if len(header) < 3:
        raise EngineMapError(
            f"{path}:{header_line}: header has {len(header) - 1} torque value(s); expected >= 2"
        )
    torque = [
        _number(path, header_line, c + 1, text, "torque [Nm] in the header")
        for c, text in enumerate(header[1:], start=1)
    ]
    _check_increasing(path, [header_line] * len(torque), torque, "header torques")
    speeds: list[float] = []
    lines: list[int] = []
    fuel: list[list[float]] = []
    for line, cells in rows:
        if len(cells) != len(header):
            raise EngineMapError(
                f"{path}:{line}: ragged row with {len(cells)} cells; expected {len(header)} "
                "(a speed and one fuel rate per header torque)"
            )
        speeds.append(_number(path, line, 1, cells[0], "speed"))
        row = [
            _number(path, line, c + 1, text, "fuel rate [g/s]")
            for c, text in enumerate(cells[1:], start=1)
        ]
        for c, value in enumerate(row, start=2):
            if value < 0:
                raise EngineMapError(
                    f"{path}:{line}: column {c}: negative fuel rate {value!r}; expected >= 0 g/s"
                )
        fuel.append(row)
        lines.append(line)
    if len(speeds) < 2:
        raise EngineMapError(f"{path}: {len(speeds)} data row(s); expected >= 2 speeds")
    _check_increasing(path, lines, speeds, "speeds")
    speed_radps, torque_nm, fuel_gps = (np.asarray(speeds) * speed_factor, np.asarray(torque),
                                        np.asarray(fuel))
    _check_map_plausible(path, lines, speed_radps, torque_nm, fuel_gps, corner)
    return speed_radps, torque_nm, fuel_gps


#: plausibility of a measured map: the largest engine speed [rad/s] (14 300 rpm), torque [Nm]
#: and fuel rate [g/s] of a road vehicle's engine
MAP_MAX_SPEED_RADPS = 1500.0
MAP_MAX_TORQUE_NM = 5000.0
MAP_MAX_FUEL_GPS = 200.0


def _check_axes(path: Path, speed: np.ndarray, torque: np.ndarray, where: str,
                rpm_hint: str) -> None:
    """Refuse a speed or torque beyond a road engine's (a wrong unit), in the fuel map or
    its full-load curve."""
    if speed[-1] > MAP_MAX_SPEED_RADPS:
        raise EngineMapError(f"{path}: speed {speed[-1]:g} rad/s is beyond a road engine's "
                             f"{MAP_MAX_SPEED_RADPS:g} rad/s{rpm_hint}")
    if np.max(np.abs(torque)) > MAP_MAX_TORQUE_NM:
        raise EngineMapError(f"{path}: torque {np.max(np.abs(torque)):g} Nm {where} is "
                             f"beyond a road engine's {MAP_MAX_TORQUE_NM:g} Nm (is it in Nm?)")


def _check_map_plausible(path: Path, lines: list[int], speed: np.ndarray, torque: np.ndarray,
                         fuel: np.ndarray, corner: str) -> None:
    """Refuse a map no engine has: an axis beyond a road engine's (a wrong unit), no fuel at
    all, or fuel that falls as torque rises at a fixed speed."""
    _check_axes(path, speed, torque, "on the header",
                " (is the speed axis in rpm? then head it 'speed_rpm\\torque_Nm')"
                if corner.startswith("speed_rad_s") else "")
    if fuel.max() > MAP_MAX_FUEL_GPS:
        raise EngineMapError(f"{path}: fuel rate {fuel.max():g} g/s is beyond a road engine's "
                             f"{MAP_MAX_FUEL_GPS:g} g/s (is it in g/s?)")
    if not np.any(fuel > 0):
        raise EngineMapError(f"{path}: every fuel rate is 0; an engine burns fuel to give "
                             "torque (rates in g/s, > 0 under load)")
    falls = np.diff(fuel, axis=1) < 0
    if np.any(falls):
        i, j = np.argwhere(falls)[0]
        raise EngineMapError(
            f"{path}:{lines[i]}: the fuel rate falls from {fuel[i, j]:g} to {fuel[i, j + 1]:g} "
            f"g/s as torque rises from {torque[j]:g} to {torque[j + 1]:g} Nm at a fixed speed; "
            "fuel must not decrease with torque (columns are torques, rows speeds)")


_CURVE_COLUMNS = ("speed_rad_s", "speed_rpm", "max_torque_nm", "closed_throttle_torque_nm")


def _read_max_torque(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    rows = _rows(path)
    expected = "speed_rad_s and/or speed_rpm, max_torque_Nm[, closed_throttle_torque_Nm]"
    try:
        header_line, header = next(rows)
    except StopIteration:
        raise EngineMapError(f"{path}: empty file; expected a header with {expected}") from None
    names = [h.lower() for h in header]
    unknown = [h for h, n in zip(header, names, strict=True) if n not in _CURVE_COLUMNS]
    duplicate = len(set(names)) != len(names)
    if unknown or duplicate or "max_torque_nm" not in names or not (
        "speed_rad_s" in names or "speed_rpm" in names
    ):
        problem = f"unknown column(s) {unknown}" if unknown else "missing or repeated columns"
        raise EngineMapError(
            f"{path}:{header_line}: bad header ({problem}); expected {expected} "
            "(speed in rad/s or rpm, torque in Nm)"
        )
    col = {n: k for k, n in enumerate(names)}
    data: dict[str, list[float]] = {n: [] for n in names}
    lines: list[int] = []
    for line, cells in rows:
        if len(cells) != len(header):
            raise EngineMapError(
                f"{path}:{line}: ragged row with {len(cells)} cells; expected {len(header)}"
            )
        for n, k in col.items():
            data[n].append(_number(path, line, k + 1, cells[k], n))
        if data["max_torque_nm"][-1] < 0:
            raise EngineMapError(
                f"{path}:{line}: column {col['max_torque_nm'] + 1}: negative full-load torque; "
                "expected >= 0 Nm"
            )
        if "closed_throttle_torque_nm" in col and data["closed_throttle_torque_nm"][-1] > 0:
            raise EngineMapError(
                f"{path}:{line}: column {col['closed_throttle_torque_nm'] + 1}: positive "
                "closed-throttle torque; expected <= 0 Nm (drag is negative)"
            )
        lines.append(line)
    if len(lines) < 2:
        raise EngineMapError(f"{path}: {len(lines)} data row(s); expected >= 2 speeds")
    if "speed_rad_s" in col:
        speed = np.asarray(data["speed_rad_s"])
        if "speed_rpm" in col:
            rpm = np.asarray(data["speed_rpm"]) * RADPS_PER_RPM
            bad = np.flatnonzero(~np.isclose(speed, rpm, rtol=1e-3, atol=1e-6))
            if bad.size:
                raise EngineMapError(
                    f"{path}:{lines[bad[0]]}: speed_rad_s and speed_rpm disagree; expected "
                    "speed_rad_s = speed_rpm * pi / 30"
                )
        name = "speed_rad_s"
    else:
        speed = np.asarray(data["speed_rpm"]) * RADPS_PER_RPM
        name = "speed_rpm"
    _check_increasing(path, lines, list(speed), name)
    closed = data.get("closed_throttle_torque_nm")
    _check_axes(path, speed, np.asarray([*data["max_torque_nm"], *(closed or [])]),
                "in the full-load curve",
                " (is the speed in rpm? then name the column speed_rpm)"
                if name == "speed_rad_s" else "")
    return (
        speed,
        np.asarray(data["max_torque_nm"]),
        None if closed is None else np.asarray(closed),
    )
