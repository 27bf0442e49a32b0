"""The thesis' smart controller (chapter 7) and the mode schedules of its Fig. 6.16.

*Design of Smart Controllers for Hybrid Electric Vehicles* (METU), chapter 7, splits the
controller in three (Fig. 7.2):

* the **Book Keeper** keeps driving statistics (average speed, acceleration and deceleration,
  stop frequency, idle time, fuel consumption, gears). The env computes them
  (``book_keeper=True``, :mod:`hev_gym.envs.book_keeper`) and puts them in the observation;
* the **Power Manager** recognises the driving mode from them (interrupted, suburban, urban,
  highway, mixed) and, once per sampling period, picks a strategy -- (EMA, GEN) -- from a table
  keyed by the SOC band and the mean fuel consumption of the last sampling period (Tables
  7.1 urban/ECE, 7.2 highway, 7.3 NEDC, which the thesis calls "EUDC"). The thesis simulated
  the tables with the cycle known in advance, "bookkeeper algorithm along with the observers is
  not realized" (§7.3); :class:`ThesisController` is that controller, :class:`ThesisAutoController`
  adds the mode recognition the thesis described but did not build;
* the **HEV Commander** executes the strategy at every step: the plant does, with the thesis'
  gating (EMA while accelerating, GEN while cruising and at idle where a machine can charge,
  regeneration unless the battery is full, engine off at standstill). The controllers hold
  (EMA, GEN) between decisions and hand them to the env every step;
  :func:`commander_parameters` spells out the component states of §7.2.2 the plant executes.

:class:`ModeSchedule` plays the nine power-management cases of Fig. 6.16 (a mode letter per
segment of the thesis' 200 s urban cycle) as (EMA, GEN) actions.

Every reading of the thesis made here is listed, with its source, in ``docs/baselines.md``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from hev_gym.baselines.constant import as_batch, episode_starts, restore_shape
from hev_gym.envs.observation import FieldSpec, observation_fields
from hev_gym.envs.reader import ObservationReader, env_settings
from hev_gym.plant.core import ControlParams
from hev_gym.thesis_data import load_thesis_table

__all__ = [
    "DRIVING_MODES",
    "FIG_6_16",
    "FIG_6_16_SEGMENTS_S",
    "FIG_6_16_SOC_LEVEL",
    "MODE_TABLES",
    "TABLE_NAMES",
    "DrivingStatistics",
    "ModeSchedule",
    "ModeThresholds",
    "PowerManagerTable",
    "TableCell",
    "ThesisAutoController",
    "ThesisController",
    "commander_parameters",
    "load_power_manager_tables",
    "mode_letter_action",
    "power_manager_table",
    "recognise_driving_mode",
    "recognise_driving_modes",
]

# ---------------------------------------------------------------------------- the tables

#: the three tables by cycle key, in the thesis' order (Tables 7.1, 7.2, 7.3)
TABLE_NAMES = ("urban", "highway", "nedc")
_ALIASES = {
    "urban": "urban", "ece": "urban", "ece-15": "urban", "thesis-urban": "urban", "7.1": "urban",
    "highway": "highway", "thesis-highway": "highway", "7.2": "highway",
    "nedc": "nedc", "eudc": "nedc", "thesis-nedc": "nedc", "7.3": "nedc",
}


class TableCell(NamedTuple):
    """One cell of a power-manager table (as transcribed; fractions, L/100 km)."""

    soc_band: int  #: row index, 0 = 60-70 %
    fuel_band: int  #: column index, 0 = the lowest fuel band
    soc_low: float
    soc_high: float
    fuel_low_l_per_100km: float
    fuel_high_l_per_100km: float  #: ``inf`` for the last, open band (">= 12", ">= 8")
    ema: float
    gen: float


@dataclass(frozen=True, eq=False)
class PowerManagerTable:
    """One of the thesis' power-manager tables (7.1, 7.2 or 7.3), as transcribed.

    A cell is selected by the SOC band (rows) and the mean fuel consumption of the last
    sampling period (columns). Bands include their lower edge and exclude their upper one --
    the thesis' last column reads "≥ 12" (or "≥ 8"), so the column before it ends below 12 --
    and the same reading is applied to the SOC rows, the top row including SOC = 100 %.
    Values outside the printed bands use the nearest band: a SOC below 60 % the 60-70 % row
    (the plant's window is 0.6-1.0 by default, so it happens only with a wider window), a fuel
    consumption below 3 L/100 km in Tables 7.2/7.3 (which start at 3) their first column.

    :param name: the cycle key, ``"urban"``, ``"highway"`` or ``"nedc"``.
    :param table: the thesis' table number, ``"7.1"`` ...
    :param cells: the 16 cells, rows in SOC order, columns in fuel order.
    :param sampling_period_s: the thesis' sampling period for this table (§7.3: 1 h for urban
        and highway, 4 h for NEDC).
    """

    name: str
    table: str
    cells: tuple[TableCell, ...]
    sampling_period_s: float

    def __post_init__(self) -> None:
        rows = sorted({c.soc_band for c in self.cells})
        cols = sorted({c.fuel_band for c in self.cells})
        if len(self.cells) != len(rows) * len(cols):
            raise ValueError(f"table {self.table}: cells do not fill a grid")
        ema = np.full((len(rows), len(cols)), np.nan)
        gen = np.full_like(ema, np.nan)
        for c in self.cells:
            ema[c.soc_band, c.fuel_band] = c.ema
            gen[c.soc_band, c.fuel_band] = c.gen
        if np.isnan(ema).any():
            raise ValueError(f"table {self.table}: missing cells")
        soc_edges = [self._cell(i, 0).soc_low for i in rows] + [self._cell(rows[-1], 0).soc_high]
        fuel_edges = [self._cell(0, j).fuel_low_l_per_100km for j in cols]
        fuel_edges.append(self._cell(0, cols[-1]).fuel_high_l_per_100km)
        ema.setflags(write=False)
        gen.setflags(write=False)
        object.__setattr__(self, "_ema", ema)
        object.__setattr__(self, "_gen", gen)
        object.__setattr__(self, "soc_edges", tuple(soc_edges))
        object.__setattr__(self, "fuel_edges_l_per_100km", tuple(fuel_edges))

    def _cell(self, i: int, j: int) -> TableCell:
        for c in self.cells:
            if c.soc_band == i and c.fuel_band == j:
                return c
        raise KeyError((i, j))

    @property
    def ema(self) -> np.ndarray:
        """``(soc bands, fuel bands)`` EMA of every cell (read-only)."""
        return self._ema

    @property
    def gen(self) -> np.ndarray:
        """``(soc bands, fuel bands)`` GEN of every cell (read-only)."""
        return self._gen

    @property
    def shape(self) -> tuple[int, int]:
        return self._ema.shape

    def cell(self, soc: Any, fuel_l_per_100km: Any) -> tuple[Any, Any]:
        """``(soc band, fuel band)`` indices of the cell the thesis' logic picks (ints for
        scalars, int arrays for arrays); see the class docstring for the band edges."""
        s = np.asarray(soc, dtype=np.float64)
        f = np.asarray(fuel_l_per_100km, dtype=np.float64)
        if np.isnan(s).any() or np.isnan(f).any():
            raise ValueError("SOC and fuel consumption must not be NaN")
        # lower edges inclusive: a value on an inner edge belongs to the band above it
        i = np.searchsorted(np.asarray(self.soc_edges[1:-1]), s, side="right")
        j = np.searchsorted(np.asarray(self.fuel_edges_l_per_100km[1:-1]), f, side="right")
        if i.ndim == 0 and j.ndim == 0:
            return int(i), int(j)
        i, j = np.broadcast_arrays(i, j)
        return i, j

    def lookup(self, soc: Any, fuel_l_per_100km: Any) -> tuple[Any, Any]:
        """(EMA, GEN) of the cell for this SOC (fraction, 0-1) and mean fuel consumption
        [L/100 km] (floats for scalars, arrays for arrays)."""
        i, j = self.cell(soc, fuel_l_per_100km)
        if isinstance(i, int):
            return float(self._ema[i, j]), float(self._gen[i, j])
        return self._ema[i, j], self._gen[i, j]

    def __repr__(self) -> str:
        return (f"PowerManagerTable({self.name!r}, table {self.table}, "
                f"sampling_period_s={self.sampling_period_s:g})")


def _cells_from_rows(rows: Sequence[Mapping[str, Any]]) -> tuple[TableCell, ...]:
    soc_lows = sorted({r["soc_low"] for r in rows})
    fuel_lows = sorted({r["fuel_low_l_per_100km"] for r in rows})
    out = []
    for r in rows:
        high = r["fuel_high_l_per_100km"]
        out.append(TableCell(
            soc_band=soc_lows.index(r["soc_low"]),
            fuel_band=fuel_lows.index(r["fuel_low_l_per_100km"]),
            soc_low=r["soc_low"],
            soc_high=r["soc_high"],
            fuel_low_l_per_100km=r["fuel_low_l_per_100km"],
            fuel_high_l_per_100km=math.inf if high is None else high,
            ema=r["ema"],
            gen=r["gen"],
        ))
    return tuple(out)


@functools.lru_cache(maxsize=1)
def load_power_manager_tables() -> dict[str, PowerManagerTable]:
    """The thesis' three power-manager tables by cycle key (``hev_gym/thesis_data/
    power_manager_tables.csv``, transcribed by ``scripts/extract_power_manager_tables.py``)."""
    rows = load_thesis_table("power_manager_tables")
    out = {}
    for name in TABLE_NAMES:
        mine = [r for r in rows if r["cycle"] == name]
        periods = {r["sampling_period_h"] for r in mine}
        if len(periods) != 1:
            raise ValueError(f"table {name}: one sampling period expected, got {periods}")
        out[name] = PowerManagerTable(
            name=name,
            table=mine[0]["table"],
            cells=_cells_from_rows(mine),
            sampling_period_s=3600.0 * periods.pop(),
        )
    return out


def power_manager_table(name: str | PowerManagerTable) -> PowerManagerTable:
    """A table by cycle key (``"urban"``, ``"highway"``, ``"nedc"``), alias (``"ece"``,
    ``"eudc"``, a shipped thesis cycle's name) or number (``"7.1"``)."""
    if isinstance(name, PowerManagerTable):
        return name
    key = _ALIASES.get(str(name).strip().lower())
    if key is None:
        raise ValueError(
            f"unknown power-manager table {name!r}; valid: {', '.join(sorted(_ALIASES))}"
        )
    return load_power_manager_tables()[key]


# ---------------------------------------------------------------------------- mode recognition

#: the thesis' five driving modes, in its order (§7.2.2)
DRIVING_MODES = ("interrupted", "suburban", "urban", "highway", "mixed")
_MODE_INDEX = {m: k for k, m in enumerate(DRIVING_MODES)}

#: which table each driving mode uses (the thesis has tables for urban, highway and mixed
#: driving only; the other two take the table of the driving they resemble, docs/baselines.md)
MODE_TABLES: Mapping[str, str] = {
    "interrupted": "urban",
    "suburban": "nedc",
    "urban": "urban",
    "highway": "highway",
    "mixed": "nedc",
}


@dataclass(frozen=True)
class ModeThresholds:
    """The driving-mode recognition's thresholds (derivation: ``docs/baselines.md``).

    Applied in this order to the Book Keeper's window statistics:

    1. **interrupted** ("the vehicle stops at extended periods of time", loading and unloading):
       idle fraction >= ``interrupted_idle_frac`` and mean stop length >=
       ``interrupted_stop_s``;
    2. **urban** ("frequent stops, extended waiting periods, low average speed"): mean speed <
       ``urban_speed_kmh`` or stops per km >= ``urban_stops_per_km``;
    3. with fewer than ``open_road_stops_per_km`` stops per km ("occasional stops", "no stops
       usually"): **highway** if the mean speed >= ``highway_speed_kmh``, **suburban** if >=
       ``suburban_speed_kmh`` (the thesis' "average speed is higher than 35 km/h");
    4. **mixed** otherwise: stop density between the open road's and the city's, the
       signature of highway driving with entries to the city in window means.
    """

    interrupted_idle_frac: float = 0.5
    interrupted_stop_s: float = 60.0
    urban_speed_kmh: float = 25.0
    urban_stops_per_km: float = 2.0
    open_road_stops_per_km: float = 0.6
    suburban_speed_kmh: float = 35.0
    highway_speed_kmh: float = 55.0

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"ModeThresholds.{name} must be a finite number >= 0, got {v!r}")
        if self.suburban_speed_kmh > self.highway_speed_kmh:
            raise ValueError("suburban_speed_kmh must not exceed highway_speed_kmh")


class DrivingStatistics(NamedTuple):
    """The Book Keeper's window statistics the recognition reads (floats or ``(N,)`` arrays)."""

    mean_speed_mps: Any
    stops_per_min: Any
    idle_time_frac: Any

    @property
    def mean_speed_kmh(self) -> Any:
        return np.asarray(self.mean_speed_mps) * 3.6

    @property
    def stops_per_km(self) -> Any:
        """Stops per km driven (``inf`` with stops but no distance, 0 with neither)."""
        v = np.asarray(self.mean_speed_mps, dtype=np.float64)
        s = np.asarray(self.stops_per_min, dtype=np.float64)
        km_per_min = v * 0.06
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(km_per_min > 0, s / np.where(km_per_min > 0, km_per_min, 1.0),
                           np.where(s > 0, np.inf, 0.0))
        return out

    @property
    def mean_stop_s(self) -> Any:
        """Mean length of a stop [s]: idle time per stop (``inf`` idling without an arrival
        at standstill in the window, 0 without idling)."""
        idle = np.asarray(self.idle_time_frac, dtype=np.float64)
        s = np.asarray(self.stops_per_min, dtype=np.float64)
        return np.where(s > 0, idle * 60.0 / np.where(s > 0, s, 1.0),
                        np.where(idle > 0, np.inf, 0.0))


def recognise_driving_modes(
    stats: DrivingStatistics, thresholds: ModeThresholds | None = None
) -> np.ndarray:
    """Driving-mode index into :data:`DRIVING_MODES` per row, -1 where the window holds no
    data yet (no distance and no idling: the start of an episode)."""
    th = ModeThresholds() if thresholds is None else thresholds
    v_kmh = np.atleast_1d(stats.mean_speed_kmh).astype(np.float64)
    idle = np.atleast_1d(np.asarray(stats.idle_time_frac, dtype=np.float64))
    per_km = np.atleast_1d(stats.stops_per_km)
    stop_s = np.atleast_1d(stats.mean_stop_s)
    mode = np.full(v_kmh.shape, _MODE_INDEX["mixed"], dtype=np.int64)
    open_road = per_km < th.open_road_stops_per_km
    mode = np.where(open_road & (v_kmh >= th.suburban_speed_kmh), _MODE_INDEX["suburban"], mode)
    mode = np.where(open_road & (v_kmh >= th.highway_speed_kmh), _MODE_INDEX["highway"], mode)
    urban = (v_kmh < th.urban_speed_kmh) | (per_km >= th.urban_stops_per_km)
    mode = np.where(urban, _MODE_INDEX["urban"], mode)
    interrupted = (idle >= th.interrupted_idle_frac) & (stop_s >= th.interrupted_stop_s)
    mode = np.where(interrupted, _MODE_INDEX["interrupted"], mode)
    no_data = (v_kmh <= 0.0) & (idle <= 0.0)
    return np.where(no_data, -1, mode)


def recognise_driving_mode(
    stats: DrivingStatistics, thresholds: ModeThresholds | None = None
) -> str | None:
    """The driving mode (a name of :data:`DRIVING_MODES`) of one set of statistics, or None
    without data."""
    k = int(recognise_driving_modes(stats, thresholds)[0])
    return None if k < 0 else DRIVING_MODES[k]


# ---------------------------------------------------------------------------- the controllers

# state columns: time since the last decision [s], the held EMA and GEN, the table (or mode)
# index of the last decision
_ELAPSED, _EMA, _GEN, _WHICH = range(4)
_STATE_DIM = 4
_TOL_S = 1e-9


def _check_period(sampling_period_s: float, decision_interval_s: float) -> tuple[float, float]:
    p, d = float(sampling_period_s), float(decision_interval_s)
    if not (math.isfinite(d) and d > 0):
        raise ValueError(f"decision_interval_s must be > 0, got {decision_interval_s!r}")
    if not (math.isfinite(p) and p > 0):
        raise ValueError(f"sampling_period_s must be > 0, got {sampling_period_s!r}")
    k = p / d
    if k < 1 - 1e-12 or abs(k - round(k)) > 1e-9:
        raise ValueError(
            f"sampling_period_s ({p:g} s) must be a whole multiple of the env's decision "
            f"interval ({d:g} s): the power manager decides at the start of an env step"
        )
    return p, d


class _PeriodicPowerManager:
    """The Power Manager's timing: decide at the start of an episode and every sampling
    period, hold (EMA, GEN) in between. Subclasses implement :meth:`_decide`."""

    def __init__(
        self,
        fields: Sequence[FieldSpec],
        sampling_period_s: float,
        decision_interval_s: float,
    ) -> None:
        self._reader = ObservationReader(fields)
        for name in self._required_fields():
            if not self._reader.has(name):
                raise ValueError(
                    f"{type(self).__name__} reads the observation field {name!r}, which these "
                    "observations do not have (make the env with book_keeper=True)"
                )
        self.sampling_period_s, self.decision_interval_s = _check_period(
            sampling_period_s, decision_interval_s
        )

    @staticmethod
    def _required_fields() -> tuple[str, ...]:
        return ("soc", "fuel_window_l_per_100km")

    @property
    def observation_dim(self) -> int:
        return self._reader.dim

    def initial_state(self, n: int = 1) -> np.ndarray:
        """A state for ``n`` rows that makes the next call decide."""
        st = np.zeros((n, _STATE_DIM))
        st[:, _ELAPSED] = np.nan
        return st

    def _state_rows(self, state: Any, n: int, single: bool) -> np.ndarray:
        if state is None:
            return self.initial_state(n)
        st = np.array(state, dtype=np.float64)
        if single and st.ndim == 1:
            st = st[None, :]
        if st.shape != (n, _STATE_DIM):
            raise ValueError(
                f"state must be what the previous predict() returned (shape ({n}, {_STATE_DIM}) "
                f"for {n} observations), got shape {st.shape}"
            )
        return st

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(EMA, GEN) for each observation, and the state to pass to the next call.

        The first call of an episode (``episode_start`` True, or no ``state``) decides; later
        calls add the env's decision interval to the time since the last decision and decide
        again when it reaches the sampling period, holding (EMA, GEN) otherwise.

        :returns: ``(actions, state)``: float32 ``(2,)`` or ``(N, 2)``; float64 ``(4,)`` or
            ``(N, 4)`` (time since the last decision [s], the held EMA and GEN, and the index
            of the table or driving mode of the last decision).
        """
        obs, single = as_batch(observation, self._reader.dim)
        n = obs.shape[0]
        starts = episode_starts(episode_start, n, state)
        st = self._state_rows(state, n, single)
        fresh = starts | np.isnan(st[:, _ELAPSED])
        elapsed = np.where(fresh, 0.0, st[:, _ELAPSED] + self.decision_interval_s)
        decide = fresh | (elapsed >= self.sampling_period_s - _TOL_S)
        elapsed[decide] = 0.0
        if decide.any():
            ema, gen, which = self._decide(obs[decide])
            st[decide, _EMA] = ema
            st[decide, _GEN] = gen
            st[decide, _WHICH] = which
        st[:, _ELAPSED] = elapsed
        actions = restore_shape(st[:, [_EMA, _GEN]], single)
        return actions, (st[0] if single else st)

    def _decide(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _soc_fuel(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = self._reader
        return r.physical(obs, "soc"), r.physical(obs, "fuel_window_l_per_100km")


class ThesisController(_PeriodicPowerManager):
    """The thesis' Power Manager with one table (7.1, 7.2 or 7.3), as the thesis simulated
    it: the driving cycle known in advance (§7.3), the HEV Commander being the plant.

    Every ``sampling_period_s`` (1 h for the urban and highway tables, 4 h for the NEDC one,
    §7.3) it reads the SOC and the mean fuel consumption over the env's window
    (``fuel_window_l_per_100km``) from the observation and looks (EMA, GEN) up in the table;
    it holds them until the next decision. For the thesis' "mean fuel consumption of the
    vehicle in the sampling period" make the env's window that period:
    ``gymnasium.make("hev_gym/PowerManager-v0", ..., **ThesisController.env_kwargs("urban"))``
    (``window_mode="block"``, ``fuel_window_s`` = the period).

    :param table: a :class:`PowerManagerTable` or its name (``"urban"``, ``"highway"``,
        ``"nedc"``; see :func:`power_manager_table`).
    :param fields: the env's observation fields (``env.unwrapped.fields``); default: the
        observation with ``book_keeper=True`` and no preview.
    :param decision_interval_s: the env's ``decision_interval_s`` (seconds per ``predict``).
    :param sampling_period_s: default: the table's.

    Use :meth:`for_env` to take ``fields`` and ``decision_interval_s`` from an env.
    """

    def __init__(
        self,
        table: str | PowerManagerTable = "urban",
        fields: Sequence[FieldSpec] | None = None,
        decision_interval_s: float = 1.0,
        sampling_period_s: float | None = None,
    ) -> None:
        self.table = power_manager_table(table)
        period = self.table.sampling_period_s if sampling_period_s is None else sampling_period_s
        if fields is None:
            fields = observation_fields(book_keeper=True)
        super().__init__(fields, period, decision_interval_s)

    @classmethod
    def for_env(
        cls, env: Any, table: str | PowerManagerTable = "urban",
        sampling_period_s: float | None = None,
    ) -> ThesisController:
        """The controller for the observations of ``env`` (a PowerManager env, its vector env
        or a wrapper of either)."""
        s = env_settings(env)
        return cls(table, s.fields, s.decision_steps * s.dt_s, sampling_period_s)

    @staticmethod
    def env_kwargs(table: str | PowerManagerTable = "urban",
                   sampling_period_s: float | None = None) -> dict[str, Any]:
        """Env arguments that make the observed window the thesis' last sampling period."""
        t = power_manager_table(table)
        period = t.sampling_period_s if sampling_period_s is None else float(sampling_period_s)
        return {"book_keeper": True, "window_mode": "block", "fuel_window_s": period}

    @property
    def name(self) -> str:
        return f"thesis-{self.table.name}"

    def __repr__(self) -> str:
        return (f"ThesisController(table={self.table.name!r}, "
                f"sampling_period_s={self.sampling_period_s:g}, "
                f"decision_interval_s={self.decision_interval_s:g})")

    def _decide(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        soc, fuel = self._soc_fuel(obs)
        ema, gen = self.table.lookup(soc, fuel)
        return ema, gen, np.full(soc.shape, TABLE_NAMES.index(self.table.name))


class ThesisAutoController(_PeriodicPowerManager):
    """"thesis-auto": the Power Manager with the Book Keeper's driving-mode recognition,
    which the thesis described (§7.2.2) but did not implement.

    At each decision it recognises the driving mode from the window statistics in the
    observation (mean speed, stop frequency, idle fraction; :func:`recognise_driving_modes`,
    thresholds :class:`ModeThresholds`), takes that mode's table (:data:`MODE_TABLES`) and looks
    (EMA, GEN) up as :class:`ThesisController` does. Before the window holds any data (the
    first decision of an episode) it uses ``initial_mode``.

    :param fields: the env's observation fields; must include the Book Keeper's
        (``book_keeper=True``).
    :param decision_interval_s: the env's ``decision_interval_s``.
    :param sampling_period_s: one period for every table (default 1 h, the thesis' period for
        urban and highway driving; its 4 h for NEDC was an experiment on the sampling rate).
    :param thresholds: the recognition's thresholds.
    :param mode_tables: table name per driving mode (default :data:`MODE_TABLES`).
    :param initial_mode: the mode assumed before there are statistics (default urban: the van
        "is mostly used in urban transportation", §7.3).
    """

    def __init__(
        self,
        fields: Sequence[FieldSpec] | None = None,
        decision_interval_s: float = 1.0,
        sampling_period_s: float = 3600.0,
        thresholds: ModeThresholds | None = None,
        mode_tables: Mapping[str, str | PowerManagerTable] | None = None,
        initial_mode: str = "urban",
    ) -> None:
        if fields is None:
            fields = observation_fields(book_keeper=True)
        super().__init__(fields, sampling_period_s, decision_interval_s)
        self.thresholds = ModeThresholds() if thresholds is None else thresholds
        chosen = dict(MODE_TABLES if mode_tables is None else mode_tables)
        missing = sorted(set(DRIVING_MODES) - set(chosen))
        if missing or set(chosen) - set(DRIVING_MODES):
            raise ValueError(
                f"mode_tables must map exactly the driving modes {', '.join(DRIVING_MODES)}"
                + (f"; missing {', '.join(missing)}" if missing else "")
            )
        self.mode_tables = {m: power_manager_table(chosen[m]) for m in DRIVING_MODES}
        if initial_mode not in DRIVING_MODES:
            raise ValueError(
                f"initial_mode must be one of {', '.join(DRIVING_MODES)}, got {initial_mode!r}"
            )
        self.initial_mode = initial_mode

    @staticmethod
    def _required_fields() -> tuple[str, ...]:
        return ("soc", "fuel_window_l_per_100km", "bk_mean_speed_mps", "bk_stops_per_min",
                "bk_idle_time_frac")

    @classmethod
    def for_env(cls, env: Any, **kwargs: Any) -> ThesisAutoController:
        """The controller for the observations of ``env``; keyword arguments as the class'."""
        s = env_settings(env)
        return cls(s.fields, s.decision_steps * s.dt_s, **kwargs)

    @staticmethod
    def env_kwargs(sampling_period_s: float = 3600.0) -> dict[str, Any]:
        """Env arguments that make the observed window the last sampling period."""
        return {"book_keeper": True, "window_mode": "block",
                "fuel_window_s": float(sampling_period_s)}

    @property
    def name(self) -> str:
        return "thesis-auto"

    def __repr__(self) -> str:
        return (f"ThesisAutoController(sampling_period_s={self.sampling_period_s:g}, "
                f"decision_interval_s={self.decision_interval_s:g})")

    def statistics(self, observation: Any) -> DrivingStatistics:
        """The Book Keeper's statistics in an observation (``(N,)`` arrays)."""
        obs, _ = as_batch(observation, self._reader.dim)
        r = self._reader
        return DrivingStatistics(
            r.physical(obs, "bk_mean_speed_mps"),
            r.physical(obs, "bk_stops_per_min"),
            r.physical(obs, "bk_idle_time_frac"),
        )

    def recognise(self, observation: Any) -> list[str | None]:
        """The driving mode each observation's statistics show (None: no data yet)."""
        modes = recognise_driving_modes(self.statistics(observation), self.thresholds)
        return [None if k < 0 else DRIVING_MODES[k] for k in modes]

    @staticmethod
    def mode_of(state: Any) -> list[str]:
        """The driving mode of the last decision, per row of a state ``predict`` returned."""
        st = np.atleast_2d(np.asarray(state, dtype=np.float64))
        return [DRIVING_MODES[int(k)] for k in st[:, _WHICH]]

    def _decide(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        soc, fuel = self._soc_fuel(obs)
        modes = recognise_driving_modes(self.statistics(obs), self.thresholds)
        modes = np.where(modes < 0, _MODE_INDEX[self.initial_mode], modes)
        ema = np.empty(soc.shape)
        gen = np.empty(soc.shape)
        for k, m in enumerate(DRIVING_MODES):
            rows = modes == k
            if rows.any():
                ema[rows], gen[rows] = self.mode_tables[m].lookup(soc[rows], fuel[rows])
        return ema, gen, modes


# ---------------------------------------------------------------------------- HEV commander


def commander_parameters(
    config: Any, ema: float, gen: float, soc: float, soc_min: float = 0.6, soc_max: float = 1.0,
    control: ControlParams | None = None,
) -> dict[str, Any]:
    """The HEV Commander's control parameters (§7.2.2) for a strategy, as the plant executes
    them: a description, for logs and documentation (the plant needs only EMA and GEN).

    :param config: the powertrain (a ``hev_gym.plant.powertrain.PowertrainSpec``, e.g.
        ``env.unwrapped.settings.config``).
    :param ema, gen: the strategy.
    :param soc: the battery's state of charge; ``soc_min``, ``soc_max`` its window.
    :param control: the plant's :class:`~hev_gym.plant.core.ControlParams` (default its
        defaults): whether machines charge at idle, and which GEN draws from.
    """
    control = ControlParams() if control is None else control
    machines = tuple(config.machines)
    idle_charge = (control.charge_at_idle and bool(config.charges_at_idle) and gen > 0
                   and soc < soc_max)
    # (gen_source "generator": a powertrain with a generator charges from it alone)
    generator_alone = (control.gen_source == "generator"
                       and any(not m.can_assist for m in machines))
    assist = ema > 0 and soc > soc_min and any(m.can_assist for m in machines)
    charging = gen > 0 and soc < soc_max and bool(machines)
    if not machines:
        ice = "ON (idles at stops)"
    elif idle_charge:
        ice = "ON (charges at idle)"
    elif bool(config.engine_stop_at_standstill):
        ice = "OFF when idle" + ("; OFF while the machines drive alone" if assist else "")
    else:
        ice = "ON"
    em_states = {}
    for m in machines:
        if not m.can_assist:
            em_states[m.name] = "generator only" if charging else "OFF"
        elif assist:
            em_states[m.name] = "ON (motor and generator)"
        else:
            em_states[m.name] = "generator only"
    sources = []
    if charging:
        if any(m.can_assist for m in machines) and not generator_alone:
            sources.append("motors")
        if any(not m.can_assist for m in machines):
            sources.append("generator")
    when = []
    if charging:
        when.append("ON at constant speed")
        if idle_charge:
            when.append("ON at idle")
    return {
        "ice_state": ice,
        "em_states": em_states,
        "generator_state": (
            ("ON" if charging else "OFF") if any(not m.can_assist for m in machines) else "none"
        ),
        "regenerative_braking": "ON" if soc < soc_max and machines else "OFF",
        "em_assistance_mode": "ON while accelerating" if assist else "OFF",
        "battery_charging_mode": ", ".join(when) if when else "OFF",
        "battery_charging_source": (
            "ALL" if len(sources) == 2 else (f"{sources[0]} only" if sources else "NONE")
        ),
        "em_assistance_rate": float(ema),
        "power_generation_rate": float(gen),
    }


# ---------------------------------------------------------------------------- Fig. 6.16

#: segment boundaries of the thesis' 200 s urban cycle, s (Fig. 6.16 / Table 6.1 columns):
#: idle, 0->15 km/h, 15, ->0, idle, 0->30, 30, ->0, idle, 0->50, 50, ->30, 30, ->0, idle
FIG_6_16_SEGMENTS_S = (0, 14, 20, 28, 32, 64, 74, 82, 88, 120, 142, 154, 162, 174, 186, 200)
#: what the cycle does in each segment
_SEGMENT_PHASES = ("idle", "accel", "cruise", "decel", "idle", "accel", "cruise", "decel",
                   "idle", "accel", "cruise", "decel", "cruise", "decel", "idle")

#: the mode letter per segment of each case of Fig. 6.16 (0: the conventional van's row)
FIG_6_16: Mapping[int, str] = {
    0: "IEEIIEEIIEEIEII",
    1: "OMMROMMROAERMRO",
    2: "OMMROMAROAERARO",
    3: "IMMRIMARIAARARI",
    4: "OMMROAMROAERERO",
    5: "IMMRIAMRIAERERI",
    6: "IAERIAERIAERERI",
    7: "OAGROAGROAGRGRO",
    8: "IGGRIGGRIEGRGRI",
    9: "IEERIEERIEERERI",
}
#: the charge level Fig. 6.16 gives each case
FIG_6_16_SOC_LEVEL: Mapping[int, str] = {
    0: "N/A", 1: "Very High", 2: "High", 3: "High", 4: "Medium-High", 5: "Medium-High",
    6: "Medium", 7: "Low-Medium", 8: "Very Low", 9: "Low",
}

#: the nominal GEN that keeps the engine running at standstill for "I" (see mode_letter_action)
IDLE_GEN = 0.01


def mode_letter_action(letter: str, idle_gen: float = IDLE_GEN) -> tuple[float, float]:
    """(EMA, GEN) that asks the plant for a Fig. 6.16 mode letter (justification:
    ``docs/baselines.md``).

    M motor only -> (1, 0); A dual powered -> (0.5, 0); E engine only -> (0, 0); G charging
    while driving -> (0, 1); R regenerative braking, O engine off -> (0, 0) (the plant
    regenerates on every braking step and stops a hybrid's engine at standstill); I engine
    idle -> (0, ``idle_gen``): the plant runs a hybrid's engine at standstill only to charge at
    idle, so a nominal GEN keeps it running where a machine can charge at idle (on the other
    configurations the engine stays off).
    """
    table = {"M": (1.0, 0.0), "A": (0.5, 0.0), "E": (0.0, 0.0), "G": (0.0, 1.0),
             "R": (0.0, 0.0), "O": (0.0, 0.0), "I": (0.0, float(idle_gen))}
    try:
        return table[letter]
    except KeyError:
        raise ValueError(f"unknown mode letter {letter!r}; valid: {', '.join(table)}") from None


class ModeSchedule:
    """One of the nine power-management cases of Fig. 6.16 on the thesis' 200 s urban cycle
    (``THESIS-URBAN``): a mode letter per segment, played as (EMA, GEN) actions
    (:func:`mode_letter_action`).

    Stateless: the time in the cycle comes from the observation's ``time_remaining_frac``
    and the episode length (exact to well below a second for episodes up to ~10⁶ s; the
    observation is float32). Episodes may repeat the cycle (``repetitions``).

    :param case: 1-9 (0 plays the conventional van's row).
    :param episode_s: the env's episode length [s].
    :param fields: the env's observation fields (default: ``book_keeper=True``).
    :param decision_interval_s: the env's decision interval; every segment boundary must fall
        on a decision (1 or 2 s).
    :param idle_gen: GEN for the "I" letter.
    """

    cycle_s = FIG_6_16_SEGMENTS_S[-1]

    def __init__(
        self,
        case: int,
        episode_s: float,
        fields: Sequence[FieldSpec] | None = None,
        decision_interval_s: float = 1.0,
        idle_gen: float = IDLE_GEN,
    ) -> None:
        if isinstance(case, bool) or case not in FIG_6_16:
            raise ValueError(f"case must be one of {', '.join(map(str, FIG_6_16))}, got {case!r}")
        self.case = int(case)
        self.letters = FIG_6_16[self.case]
        if not (math.isfinite(episode_s) and episode_s > 0):
            raise ValueError(f"episode_s must be > 0, got {episode_s!r}")
        self.episode_s = float(episode_s)
        d = float(decision_interval_s)
        if not all(abs(b / d - round(b / d)) < 1e-9 for b in FIG_6_16_SEGMENTS_S):
            raise ValueError(
                f"decision_interval_s={d:g} s: every segment boundary of Fig. 6.16 "
                f"({FIG_6_16_SEGMENTS_S}) must fall on a decision (use 1 or 2 s)"
            )
        self.decision_interval_s = d
        if not (0.0 <= idle_gen <= 1.0):
            raise ValueError(f"idle_gen must be in [0, 1], got {idle_gen!r}")
        self.idle_gen = float(idle_gen)
        self._reader = ObservationReader(
            observation_fields(book_keeper=True) if fields is None else fields
        )
        if not self._reader.has("time_remaining_frac"):
            raise ValueError("the observations must have the field time_remaining_frac")
        self._actions = np.array(
            [mode_letter_action(c, self.idle_gen) for c in self.letters], dtype=np.float64
        )
        self._inner = np.asarray(FIG_6_16_SEGMENTS_S[1:-1], dtype=np.float64)

    @classmethod
    def for_env(cls, env: Any, case: int, idle_gen: float = IDLE_GEN) -> ModeSchedule:
        """The schedule for the observations of ``env``, whose cycle must be the 200 s
        THESIS-URBAN (``repetitions`` welcome)."""
        s = env_settings(env)
        if len(s.cycles) != 1 or s.cycles[0].duration_s != cls.cycle_s:
            names = ", ".join(c.name for c in s.cycles)
            raise ValueError(
                f"Fig. 6.16's schedules are defined on the 200 s THESIS-URBAN cycle; the env "
                f"drives {names}"
            )
        cycle = s.cycles[0]
        return cls(case, s.episode_steps(cycle) * s.dt_s, s.fields, s.decision_steps * s.dt_s,
                   idle_gen)

    @property
    def name(self) -> str:
        return f"fig6.16-case{self.case}"

    def __repr__(self) -> str:
        return f"ModeSchedule(case={self.case}, letters={self.letters!r})"

    @property
    def actions(self) -> np.ndarray:
        """``(15, 2)`` (EMA, GEN) of each segment."""
        return self._actions.copy()

    def segment(self, time_in_cycle_s: Any) -> Any:
        """Segment index (0-14) of a time in the cycle [s]."""
        return np.searchsorted(self._inner, np.asarray(time_in_cycle_s, dtype=np.float64),
                               side="right")

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """The (EMA, GEN) of the segment each observation's time falls in; ``state`` is
        returned unchanged."""
        obs, single = as_batch(observation, self._reader.dim)
        remaining = self._reader.physical(obs, "time_remaining_frac")
        t = np.rint((1.0 - remaining) * self.episode_s) % self.cycle_s
        return restore_shape(self._actions[self.segment(t)], single), state
