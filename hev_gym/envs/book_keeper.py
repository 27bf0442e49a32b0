"""The Book Keeper: driving statistics over a recent window, O(1) per step (thesis §7.2).

The thesis' smart controller has a *Book Keeper* that "keeps track of the fuel consumption of
the vehicle while recording the velocity" -- average speed, average acceleration and
deceleration and their frequencies, the frequency of full stops, idle time, fuel
consumption, gear changes -- for the power manager to recognise the driving regime. The thesis
describes it but does not implement it (§7.3); this is our implementation.

Every statistic is a ratio of two running sums (distance / time, fuel / distance, ...), kept
for N vehicles at once in one ``(N, Q)`` array, so the update is a few numpy operations
whatever N is, with no history kept (:class:`BookKeeper`; :class:`ScalarBookKeeper` is its
one-vehicle twin in plain Python floats, for the single env's speed -- a test asserts that the
two agree exactly):

* ``window_mode="exponential"`` (default): discounted sums with time constant ``window_s``
  (each step's contribution decays by ``exp(-dt / window_s)`` per step). At the start of an
  episode the ratios are plain averages over the time driven so far.
* ``window_mode="block"``: the sums over the last *completed* block of ``window_s`` seconds
  (the thesis' "last sampling period"); until the first block completes, the current one.

What counts as what, per step of the trace (speeds ``v0 -> v1`` over ``dt``):

* accelerating: ``(v1 - v0) / dt > accel_threshold_mps2`` (the plant's cruising threshold,
  ``ControlParams.cruise_accel_threshold_mps2``); decelerating: ``< -accel_threshold_mps2``;
* a *stop*: arriving at standstill (``v0 > 0.01 m/s`` and ``v1 <= 0.01 m/s``,
  :data:`hev_gym.cycles.STANDSTILL_SPEED_MPS`); idle: both ends at standstill;
* a *gear change*: the plant's gear differs from the previous step's while driving in both.

The trace-only increments of every step are computed once per cycle
(:meth:`BookKeeper.trace_increments`); each step adds the fuel and gear change from the plant.
"""

from __future__ import annotations

import math

import numpy as np

from hev_gym.cycles import STANDSTILL_SPEED_MPS
from hev_gym.errors import ParameterError

__all__ = ["STATISTICS", "WINDOW_MODES", "BookKeeper", "ScalarBookKeeper"]

WINDOW_MODES = ("exponential", "block")

# the running sums (columns of the (N, Q) array)
TIME, DIST, FUEL, ACC_T, ACC_SUM, DEC_T, DEC_SUM, STOPS, IDLE, GEARCH = range(10)
N_SUMS = 10

#: the statistics, in the order of :meth:`BookKeeper.statistics` (and of the observation's
#: Book Keeper fields, then the window fuel consumption): (name, numerator, denominator, scale)
STATISTICS = (
    ("mean_speed_mps", DIST, TIME, 1.0),
    ("mean_accel_mps2", ACC_SUM, ACC_T, 1.0),
    ("accel_time_frac", ACC_T, TIME, 1.0),
    ("mean_decel_mps2", DEC_SUM, DEC_T, 1.0),
    ("decel_time_frac", DEC_T, TIME, 1.0),
    ("stops_per_min", STOPS, TIME, 60.0),
    ("idle_time_frac", IDLE, TIME, 1.0),
    ("fuel_rate_gps", FUEL, TIME, 1.0),
    ("gear_changes_per_min", GEARCH, TIME, 60.0),
    ("fuel_l_per_100km", FUEL, DIST, None),  # scale: 1e5 / fuel density
)
_NUM = np.array([s[1] for s in STATISTICS])
_DEN = np.array([s[2] for s in STATISTICS])
FUEL_L_PER_100KM = len(STATISTICS) - 1  #: index of the fuel consumption in the statistics



def _check_window(window_s: float, window_mode: str, dt_s: float) -> int:
    """Validate the window; returns the block length in steps (0 for exponential)."""
    if window_mode not in WINDOW_MODES:
        raise ParameterError(
            f"window_mode must be one of {', '.join(WINDOW_MODES)}, got {window_mode!r}"
        )
    if not (isinstance(window_s, (int, float)) and math.isfinite(window_s) and window_s > 0):
        raise ParameterError(f"the window length must be a number of seconds > 0, got {window_s!r}")
    if window_mode == "exponential":
        return 0
    steps = window_s / dt_s
    if steps != round(steps):
        raise ParameterError(
            f"a block window must be a whole number of {dt_s:g} s steps, got {window_s!r} s"
        )
    return round(steps)


def trace_increments(speed_mps: np.ndarray, dt_s: float, accel_threshold_mps2: float) -> np.ndarray:
    """The trace's contribution of each step of a cycle, shape ``(n_steps + 1, Q)`` (the last
    row, for the end sample, is zero): time, distance, acceleration and deceleration time
    and sums, stops, idle time. Fuel and gear changes come from the plant."""
    v0, v1 = speed_mps[:-1], speed_mps[1:]
    a = (v1 - v0) / dt_s
    out = np.zeros((N_SUMS, speed_mps.size))
    rows = out[:, :-1]
    rows[TIME] = dt_s
    rows[DIST] = 0.5 * (v0 + v1) * dt_s
    acc = a > accel_threshold_mps2
    dec = a < -accel_threshold_mps2
    rows[ACC_T] = acc * dt_s
    rows[ACC_SUM] = np.where(acc, a, 0.0) * dt_s
    rows[DEC_T] = dec * dt_s
    rows[DEC_SUM] = np.where(dec, -a, 0.0) * dt_s
    still0 = v0 <= STANDSTILL_SPEED_MPS
    still1 = v1 <= STANDSTILL_SPEED_MPS
    rows[STOPS] = ~still0 & still1
    rows[IDLE] = (still0 & still1) * dt_s
    return np.ascontiguousarray(out.T)


class BookKeeper:
    """Driving statistics of N vehicles over a recent window.

    :param num: N, the number of vehicles.
    :param window_s: window length (time constant for ``"exponential"``) [s], > 0.
    :param window_mode: ``"exponential"`` or ``"block"`` (see the module docstring).
    :param dt_s: plant step [s].
    :param fuel_density_g_per_l: to express fuel consumption in L/100 km.
    :param statistics: keep every statistic; False keeps only what the window's fuel
        consumption needs (distance and fuel: cheaper).

    :attr:`columns` lists the sums kept (indices of the trace increments' columns);
    :meth:`update` takes the trace increments of those columns only.
    """

    trace_increments = staticmethod(trace_increments)

    def __init__(
        self,
        num: int,
        window_s: float,
        window_mode: str = "exponential",
        dt_s: float = 1.0,
        fuel_density_g_per_l: float = 835.0,
        statistics: bool = True,
    ) -> None:
        self.block_steps = _check_window(window_s, window_mode, dt_s)
        self.num = num
        self.window_mode = window_mode
        self.window_s = float(window_s)
        self.dt_s = float(dt_s)
        self.decay = math.exp(-self.dt_s / self.window_s)
        self.full = bool(statistics)
        #: the sums kept, as column indices of :func:`trace_increments`
        self.columns = tuple(range(N_SUMS)) if self.full else (DIST, FUEL)
        self._dist = self.columns.index(DIST)
        self._fuel = self.columns.index(FUEL)
        self._scale = np.array(
            [1e5 / fuel_density_g_per_l if s[3] is None else s[3] for s in STATISTICS]
        )
        self._l_per_100km = 1e5 / fuel_density_g_per_l
        q = len(self.columns)
        self.sums = np.zeros((num, q))
        self.prev_gear = np.full(num, -1, dtype=np.int64)  # -1: not driving
        if window_mode == "block":
            self.published = np.zeros((num, q))
            self.have_published = np.zeros(num, dtype=bool)
            self.count = np.zeros(num, dtype=np.int64)

    def reset(self, index: np.ndarray | slice | None = None) -> None:
        """Forget the statistics of the vehicles ``index`` (all by default)."""
        if index is None:
            index = slice(None)
        self.sums[index] = 0.0
        self.prev_gear[index] = -1
        if self.window_mode == "block":
            self.published[index] = 0.0
            self.have_published[index] = False
            self.count[index] = 0

    def update(
        self,
        trace_rows: np.ndarray,
        fuel_g: np.ndarray,
        gear: np.ndarray,
        driving: np.ndarray,
        mask: np.ndarray | None = None,
    ) -> None:
        """Add one plant step.

        :param trace_rows: ``(N, len(columns))``, this step's rows of :func:`trace_increments`
            (the :attr:`columns` kept).
        :param fuel_g: ``(N,)`` fuel burnt in the step.
        :param gear: ``(N,)`` the plant's gear index.
        :param driving: ``(N,)`` bool, the vehicle moved in the step (phase not standstill).
        :param mask: ``(N,)`` bool, only these vehicles stepped (default: all).
        """
        s = self.sums
        if mask is None:
            if self.block_steps == 0:
                s *= self.decay
            s += trace_rows
            s[:, self._fuel] += fuel_g
            if self.full:
                s[:, GEARCH] += driving & (gear != self.prev_gear) & (self.prev_gear >= 0)
                self.prev_gear = np.where(driving, gear, -1)
            if self.block_steps:
                self.count += 1
                self._publish_full()
            return
        # some vehicles did not step: update only the others
        inc = trace_rows.copy()
        inc[:, self._fuel] += fuel_g
        if self.full:
            inc[:, GEARCH] += driving & (gear != self.prev_gear) & (self.prev_gear >= 0)
            self.prev_gear = np.where(mask, np.where(driving, gear, -1), self.prev_gear)
        if self.block_steps == 0:
            s *= np.where(mask, self.decay, 1.0)[:, None]
        s += np.where(mask[:, None], inc, 0.0)
        if self.block_steps:
            self.count += mask
            self._publish_full()

    def _publish_full(self) -> None:
        full = self.count >= self.block_steps
        if full.any():
            self.published[full] = self.sums[full]
            self.sums[full] = 0.0
            self.count[full] = 0
            self.have_published |= full

    def window_sums(self) -> np.ndarray:
        """``(N, len(columns))`` the sums the statistics are taken over."""
        if self.block_steps:
            return np.where(self.have_published[:, None], self.published, self.sums)
        return self.sums

    def statistics(self) -> np.ndarray:
        """``(N, len(STATISTICS))`` the statistics, in the order of :data:`STATISTICS`.

        A ratio with nothing in its denominator is 0 (e.g. the mean acceleration before any
        accelerating step), except the fuel consumption per distance, which is ``inf`` when fuel
        was burnt over no distance (the observation clips it to its upper bound).
        """
        if not self.full:
            raise ParameterError(
                "this BookKeeper keeps the fuel consumption only (statistics=False)")
        s = self.window_sums()
        num = s[:, _NUM]
        den = s[:, _DEN]
        out = np.zeros_like(num)
        np.divide(num, den, out=out, where=den > 0.0)
        out *= self._scale
        f = FUEL_L_PER_100KM
        out[(den[:, f] <= 0.0) & (num[:, f] > 0.0), f] = np.inf
        return out

    def fuel_l_per_100km(self) -> np.ndarray:
        """``(N,)`` the window's fuel consumption (the last of :meth:`statistics`)."""
        s = self.window_sums()
        fuel, dist = s[:, self._fuel], s[:, self._dist]
        driven = dist > 0.0
        if driven.all():  # (once every vehicle has driven: a plain division)
            out = fuel / dist
            out *= self._l_per_100km
            return out
        out = np.zeros(self.num)
        np.divide(fuel, dist, out=out, where=driven)
        out *= self._l_per_100km
        out[(dist <= 0.0) & (fuel > 0.0)] = np.inf
        return out


class ScalarBookKeeper:
    """:class:`BookKeeper` for one vehicle in plain Python floats (the same arithmetic in the
    same order, so the results are identical; it is faster for one vehicle).

    With ``statistics=True`` call :meth:`update` with the step's whole row of trace
    increments; with ``statistics=False`` call :meth:`update_fuel` with its distance.
    """

    def __init__(
        self,
        window_s: float,
        window_mode: str = "exponential",
        dt_s: float = 1.0,
        fuel_density_g_per_l: float = 835.0,
        statistics: bool = True,
    ) -> None:
        self.block_steps = _check_window(window_s, window_mode, dt_s)
        self.window_mode = window_mode
        self.full = bool(statistics)
        self.decay = math.exp(-float(dt_s) / float(window_s))
        self._scale = [1e5 / fuel_density_g_per_l if s[3] is None else s[3] for s in STATISTICS]
        self._pairs = [(s[1], s[2]) for s in STATISTICS]
        self._l_per_100km = self._scale[FUEL_L_PER_100KM]
        self.reset()

    def reset(self) -> None:
        self.sums = [0.0] * N_SUMS
        self.prev_gear = -1
        self.published: list[float] | None = None
        self.count = 0

    def update(self, trace_row: list[float], fuel_g: float, gear: int, driving: bool) -> None:
        """Add one plant step (``trace_row``: this step's row of trace increments)."""
        if self.block_steps == 0:
            d = self.decay
            s = [x * d + r for x, r in zip(self.sums, trace_row, strict=True)]
        else:
            s = [x + r for x, r in zip(self.sums, trace_row, strict=True)]
        s[FUEL] += fuel_g
        s[GEARCH] += driving and gear != self.prev_gear and self.prev_gear >= 0
        self.prev_gear = gear if driving else -1
        self._close(s)

    def update_fuel(self, distance_m: float, fuel_g: float) -> float:
        """Add one plant step, distance and fuel only (``statistics=False``); returns the
        window's fuel consumption after it (:meth:`fuel_l_per_100km`, which the single env
        observes: one call fewer per step)."""
        s = self.sums
        if self.block_steps:
            s[DIST] = s[DIST] + distance_m
            s[FUEL] = s[FUEL] + 0.0 + fuel_g
            self._close(list(s))
            return self.fuel_l_per_100km()
        d = self.decay
        dist = s[DIST] = s[DIST] * d + distance_m
        fuel = s[FUEL] = s[FUEL] * d + 0.0 + fuel_g
        # (fuel_l_per_100km, inline: nothing is published in the exponential mode)
        if dist > 0.0:
            return fuel / dist * self._l_per_100km
        return math.inf if fuel > 0.0 else 0.0

    def _close(self, s: list[float]) -> None:
        if self.block_steps:
            self.count += 1
            if self.count >= self.block_steps:
                self.published = s
                s = [0.0] * N_SUMS
                self.count = 0
        self.sums = s

    def statistics(self) -> list[float]:
        """The statistics, in the order of :data:`STATISTICS`."""
        s = self.sums if self.published is None else self.published
        out = []
        for (i, j), scale in zip(self._pairs, self._scale, strict=True):
            den = s[j]
            out.append(s[i] / den * scale if den > 0.0 else 0.0)
        if s[DIST] <= 0.0 and s[FUEL] > 0.0:
            out[FUEL_L_PER_100KM] = math.inf
        return out

    def fuel_l_per_100km(self) -> float:
        s = self.sums if self.published is None else self.published
        if s[DIST] > 0.0:
            return s[FUEL] / s[DIST] * self._l_per_100km
        return math.inf if s[FUEL] > 0.0 else 0.0
