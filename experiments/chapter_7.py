"""The thesis' chapter 7 reproduced on our plant (``hev-gym reproduce chapter-7``).

What is run (thesis §7.3; every reading is listed in ``docs/chapter7.md``): C-3 and P-4 with
16 kW machines under the Power Manager (:class:`hev_gym.baselines.thesis.ThesisController`,
Tables 7.1 urban, 7.2 highway, 7.3 NEDC), starting at SOC 100 %, 8 h of the thesis' urban and
highway cycles (decisions every hour, 18 cycles) and three months (90 days of continuous
driving) of the thesis' NEDC (decisions every 4 h, 12 cycles); the conventional van on each
cycle; and the nine mode schedules of Fig. 6.16 on the urban cycle (Tables 6.1–6.4).

**Exact fast path.** Three months of NEDC are 7.8 million 1 s plant steps per configuration.
Within a sampling period the action (EMA, GEN) is constant, and with the ideal battery a
step's fuel and battery energy depend on the SOC only through the window: the assist and regen
gates (``soc > soc_min``, ``soc < soc_max``) and the per-step power limits
``(soc - soc_min)·Q0/dt`` and ``(soc_max - soc)·Q0/dt``. Inside an *interior*
``[soc_lo, soc_hi]`` -- the window shrunk by four times the largest electrical power the
machines can draw or return in one step -- none of them binds, so every step's outcome is the
one computed once per (cycle, EMA, GEN) (:meth:`CycleRunner.profile`; the profile is computed at
three SOCs across the interior and used only if they agree bit for bit). The SOC then follows
``soc_{t+1} = soc_t - ΔSOC_t``, which ``np.subtract.accumulate`` evaluates in the plant's order,
bit for bit; wherever the SOC leaves the interior the plant's own scalar step
(:class:`hev_gym.plant.scalar.ScalarStepper`, the env's engine) takes over. The decisions read
SOC and window fuel consumption through the env's float32 observation, so the cells picked are
the env's. ``tests/test_chapter_7.py`` proves the result equal to the env driven by the
controller step by step.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hev_gym.atomic import atomic_replace, atomic_write, check_outputs, output_dir
from hev_gym.cycles import Cycle, load_cycle
from hev_gym.errors import ParameterError
from hev_gym.plant.core import PlantParams
from hev_gym.plant.scalar import ScalarStepper
from hev_gym.plant.simulation import simulate
from hev_gym.plant.stepper import CycleStepper

CONFIGS = ("C-3", "P-4")
EM_KW = 16.0
#: the thesis' three chapter-7 cycles -> (our cycle, table, sampling period [s])
CYCLES = {
    "urban": ("THESIS-URBAN", "urban", 3600.0),
    "highway": ("THESIS-HIGHWAY", "highway", 3600.0),
    "nedc": ("THESIS-NEDC", "nedc", 4 * 3600.0),
}
SOC_INIT = 1.0
HOURS = 8.0  #: urban and highway runs
DAYS = 90.0  #: the NEDC run: "three months" of continuous driving
MAX_HOURS = 1000.0  #: the longest urban and highway runs accepted
MAX_DAYS = 365.0  #: the longest NEDC run accepted (a year)
#: SOC trace sampling of the outputs [s] (every step enters the lowest SOC of each period)
TRACE_DT_S = {"urban": 10.0, "highway": 10.0, "nedc": 300.0}
#: the window is shrunk by this many times the largest per-step electrical power (see above)
MARGIN_FACTOR = 4.0
#: segments remembered per runner (a 4 h NEDC segment holds ~350 kB)
MEMO_SEGMENTS = 64

# Tables 7.5 / 7.6 (NEDC cell use counts; rows SOC 60-70 ... 90-100 %, columns the fuel
# bands 3-5, 5-6, 6-8, >= 8 L/100 km), typed from the thesis; tests/test_chapter_7.py checks
# them against the thesis text.
THESIS_CELL_COUNTS = {
    "C-3": ((0, 0, 0, 0), (30, 285, 0, 0), (90, 1121, 0, 0), (24, 178, 0, 0)),
    "P-4": ((0, 0, 0, 0), (14, 58, 150, 0), (38, 204, 1143, 0), (20, 13, 88, 0)),
}
THESIS_CELL_TABLE = {"C-3": "7.5", "P-4": "7.6"}
# Table 6.4: case -> (fuel [L/100 km], ΔSOC per cycle [%], ΔSOC in 3 hours [%],
# time to discharge (charge, negative here) [h]); case 0 is the conventional van
THESIS_TABLE_6_4 = {
    0: (11.13, None, None, None),
    1: (3.18, -0.45, -24.3, 4.94),
    2: (3.86, -0.46, -24.84, 4.83),
    3: (5.5, -0.47, -25.38, 4.73),
    4: (4.47, -0.32, -17.28, 6.94),
    5: (6.82, -0.32, -17.28, 6.94),
    6: (8.43, -0.21, -11.34, 10.58),
    7: (9.0, -0.01, -0.54, 222.2),
    8: (14.14, 0.38, 20.52, -5.85),
    9: (11.13, 0.15, 8.1, -14.82),
}
#: the machine the thesis' Fig. 6.16 study ran (§6.4.1: P-4, "rated nominal power 12 kW")
MODE_STUDY_CONFIG = ("P-4", 12.0)
MODE_STUDY_SOC_INIT = 0.8
#: what Table 6.4's "ΔSOC in 3 hours" and "time to discharge" assume (54 cycles of 200 s; the
#: 40 % window 100 -> 60 %: 24.3 % in 3 h -> 40 / 24.3 * 3 = 4.94 h)
CYCLES_IN_3H = 54
WINDOW_PERCENT = 40.0


# ---------------------------------------------------------------------------- the fast path
@dataclass(frozen=True)
class Profile:
    """One cycle's per-step outcome at one constant (EMA, GEN), valid for any SOC in the
    interior: fuel [g] and the SOC decrement ``battery_chemical_j / Q0`` of each step."""

    fuel_g: np.ndarray
    chemical_j: np.ndarray
    dsoc: np.ndarray


@dataclass
class Segment:
    """Per-step outcome of a stretch of driving (arrays of its length)."""

    fuel_g: np.ndarray
    chemical_j: np.ndarray
    soc_next: np.ndarray
    cached_steps: int
    stepped_steps: int


class CycleRunner:
    """One vehicle on one cycle repeated end to end, at constant (EMA, GEN) per call.

    :meth:`run` gives exactly the plant steps of the env (``ScalarStepper``), using cached
    per-cycle profiles wherever the SOC stays in the interior (module docstring).
    """

    def __init__(
        self, config: str, em_kw: float, cycle: Cycle, params: PlantParams | None = None
    ) -> None:
        self.stepper = CycleStepper(config, em_kw, [cycle], 1, params)
        self.fast = ScalarStepper(self.stepper)
        self.params = self.stepper.params
        self.cycle = cycle
        self.dt_s = self.stepper.dt_s
        self.n = int(self.stepper.n_steps[0])
        v = cycle.speed_mps
        self.step_distance_m = 0.5 * (v[:-1] + v[1:]) * self.dt_s  # as the Book Keeper's
        self.cum_distance_m = np.concatenate(([0.0], np.cumsum(self.step_distance_m)))
        bat = self.params.battery
        self.capacity_j = bat.capacity_j
        pt = self.stepper.plant.powertrains
        kin = self.stepper.kinematics_of(0)
        # the largest electrical power the machines can exchange in a step (each at its
        # envelope, through its efficiency), bounding every request the SOC limits clip
        bound_w = sum(
            float(np.max(kin.m_pmax_w[k])) / float(pt.efficiency[k, 0])
            for k in range(pt.present.shape[0]) if pt.present[k, 0]
        )
        margin = MARGIN_FACTOR * bound_w * self.dt_s / (bat.capacity_j * bat.converter_efficiency)
        self.soc_lo = bat.soc_min + margin
        self.soc_hi = bat.soc_max - margin
        # the rint battery's OCV and resistance depend on the SOC: no profile is exact
        self.cacheable = bat.model == "ideal" and self.soc_lo < self.soc_hi
        self._profiles: dict[tuple[float, float], Profile | None] = {}
        # whole segments by their inputs: a run is a pure function of (position in the cycle,
        # SOC, action, length), and a limit cycle that saturates the SOC repeats them bit for bit
        self._segments: dict[tuple[int, float, float, float, int], Segment] = {}
        self.memo_hits = 0

    def _step_cycle(self, soc: float, ema: float, gen: float) -> tuple[np.ndarray, np.ndarray]:
        step = self.fast.step
        fuel = np.empty(self.n)
        chem = np.empty(self.n)
        for t in range(self.n):
            r = step(0, t, soc, ema, gen)  # the SOC held: the interior makes it irrelevant
            fuel[t] = r.fuel_g
            chem[t] = r.battery_chemical_j
        return fuel, chem

    def profile(self, ema: float, gen: float) -> Profile | None:
        """The cycle's profile at (EMA, GEN), or None if caching is not exact here."""
        key = (float(ema), float(gen))
        if key not in self._profiles:
            prof = None
            if self.cacheable:
                mid = 0.5 * (self.soc_lo + self.soc_hi)
                fuel, chem = self._step_cycle(mid, *key)
                # a certificate, not only the bound: the interior's edges give the same steps
                same = all(
                    np.array_equal(fuel, f) and np.array_equal(chem, c)
                    for f, c in (self._step_cycle(s, *key) for s in (self.soc_lo, self.soc_hi))
                )
                if same:
                    prof = Profile(fuel, chem, chem / self.capacity_j)
            self._profiles[key] = prof
        return self._profiles[key]

    def run(self, e0: int, soc0: float, ema: float, gen: float, steps: int) -> Segment:
        """``steps`` plant steps from step ``e0`` of the repeated cycle, starting at ``soc0``."""
        key = (e0 % self.n, float(soc0), float(ema), float(gen), int(steps))
        seg = self._segments.get(key)
        if seg is not None:
            self.memo_hits += 1
            return Segment(seg.fuel_g, seg.chemical_j, seg.soc_next, steps, 0)
        seg = self._run(e0, soc0, ema, gen, steps)
        if len(self._segments) >= MEMO_SEGMENTS:
            self._segments.pop(next(iter(self._segments)))
        self._segments[key] = seg
        return seg

    def _run(self, e0: int, soc0: float, ema: float, gen: float, steps: int) -> Segment:
        fuel = np.empty(steps)
        chem = np.empty(steps)
        soc_next = np.empty(steps)
        prof = self.profile(ema, gen)
        n = self.n
        step = self.fast.step
        i, soc = 0, float(soc0)
        cached = stepped = 0
        while i < steps:
            if prof is not None and self.soc_lo <= soc <= self.soc_hi:
                idx = (e0 + i + np.arange(steps - i)) % n
                trace = np.subtract.accumulate(np.concatenate(([soc], prof.dsoc[idx])))
                starts = trace[:-1]
                out = np.flatnonzero((starts < self.soc_lo) | (starts > self.soc_hi))
                m = int(out[0]) if out.size else steps - i
                fuel[i : i + m] = prof.fuel_g[idx[:m]]
                chem[i : i + m] = prof.chemical_j[idx[:m]]
                soc_next[i : i + m] = trace[1 : m + 1]
                i += m
                cached += m
                soc = float(trace[m])
                if i >= steps:
                    break
            # outside the interior: the plant's step, for at least one cycle's worth of steps
            end = min(steps, i + n)
            for j in range(i, end):
                r = step(0, (e0 + j) % n, soc, ema, gen)
                fuel[j] = r.fuel_g
                chem[j] = r.battery_chemical_j
                soc = r.soc_next
                soc_next[j] = soc
            stepped += end - i
            i = end
        return Segment(fuel, chem, soc_next, cached, stepped)

    def distance_m(self, e: int) -> float:
        """Distance after ``e`` steps of the repeated cycle (the env's ``_covered_m``)."""
        return (e // self.n) * float(self.cum_distance_m[-1]) + float(
            self.cum_distance_m[e % self.n]
        )


# ---------------------------------------------------------------------------- power manager
class _ObservedValues:
    """SOC and window fuel consumption as the controller reads them from the env's float32
    observation (the same normalisation and de-normalisation code)."""

    def __init__(self) -> None:
        from hev_gym.envs.observation import Normaliser, observation_fields
        from hev_gym.envs.reader import ObservationReader

        fields = observation_fields(book_keeper=True)
        self._norm = Normaliser(fields)
        self._reader = ObservationReader(fields)
        self._soc = self._norm.start("soc")
        self._fuel = self._norm.start("fuel_window_l_per_100km")

    def __call__(self, soc: float, fuel_l_per_100km: float) -> tuple[float, float]:
        x = [0.0] * self._reader.dim
        x[self._soc] = soc
        x[self._fuel] = fuel_l_per_100km
        obs = self._norm(np.array(x)[:, None])  # (1, D)
        return (float(self._reader.physical(obs, "soc")[0]),
                float(self._reader.physical(obs, "fuel_window_l_per_100km")[0]))


def _window_fuel_l_per_100km(fuel_g: float, distance_m: float, params: PlantParams) -> float:
    """The Book Keeper's statistic (ScalarBookKeeper.statistics): the same operations."""
    scale = 1e5 / params.fuel.density_g_per_l
    if distance_m > 0.0:
        return fuel_g / distance_m * scale
    return math.inf if fuel_g > 0.0 else 0.0


@dataclass(frozen=True)
class PowerManagerRun:
    """One Power Manager run: the decisions, the totals and a sampled SOC trace."""

    config: str
    cycle: str
    table: str
    em_kw: float
    soc_init: float
    duration_s: float
    sampling_period_s: float
    decision_time_s: np.ndarray
    decision_soc: np.ndarray  #: as observed (float32 of the SOC)
    decision_fuel_l_per_100km: np.ndarray  #: the last period's, as observed
    soc_band: np.ndarray
    fuel_band: np.ndarray
    ema: np.ndarray
    gen: np.ndarray
    period_fuel_g: np.ndarray
    period_distance_m: np.ndarray
    period_chemical_j: np.ndarray
    period_soc_end: np.ndarray
    period_soc_min: np.ndarray  #: the lowest SOC after any step of the period
    trace_time_s: np.ndarray
    trace_soc: np.ndarray
    fuel_g: float
    distance_m: float
    battery_chemical_j: float
    soc_final: float
    cached_steps: int
    stepped_steps: int
    compute_s: float
    params: PlantParams = field(repr=False)

    def cell_counts(self, shape: tuple[int, int] = (4, 4)) -> np.ndarray:
        """How often each table cell was picked (decisions)."""
        out = np.zeros(shape, dtype=np.int64)
        np.add.at(out, (self.soc_band, self.fuel_band), 1)
        return out

    def metrics(self) -> dict[str, Any]:
        """The env's episode metrics of the run (``hev_gym.envs.common.episode_metrics``)."""
        from hev_gym.envs.common import CHARGE_SUSTAINING_TOLERANCE, episode_metrics

        return episode_metrics(
            params=self.params, tolerance=CHARGE_SUSTAINING_TOLERANCE, fuel_g=self.fuel_g,
            battery_j=self.battery_chemical_j, unmet_j=0.0, missed_steps=0,
            soc_init=self.soc_init, soc_final=self.soc_final, distance_m=self.distance_m,
            duration_s=self.duration_s, dt_s=1.0, episode_return=0.0, reward_terms={},
        )

    def fuel_after_l_per_100km(self, start_s: float) -> float:
        """Mean fuel consumption of the periods starting at or after ``start_s``."""
        keep = self.decision_time_s >= start_s - 1e-9
        return self.params.fuel.l_per_100km(
            float(self.period_fuel_g[keep].sum()), float(self.period_distance_m[keep].sum())
        )


def run_power_manager(
    config: str,
    cycle: str | Cycle,
    table: str,
    duration_s: float,
    sampling_period_s: float | None = None,
    soc_init: float = SOC_INIT,
    em_kw: float = EM_KW,
    params: PlantParams | None = None,
    trace_dt_s: float = 60.0,
    runner: CycleRunner | None = None,
) -> PowerManagerRun:
    """The Power Manager over ``duration_s`` of ``cycle`` repeated, exactly as the env with
    :class:`~hev_gym.baselines.thesis.ThesisController` (``env_kwargs`` of the table: a block
    window of one sampling period) computes it.

    At the start and every ``sampling_period_s`` (default: the table's) the controller reads
    the SOC and the last completed period's mean fuel consumption (0 before the first
    period ends) and holds the table's (EMA, GEN) for the period.
    """
    from hev_gym.baselines.thesis import power_manager_table

    t0 = time.perf_counter()
    tab = power_manager_table(table)
    period_s = tab.sampling_period_s if sampling_period_s is None else float(sampling_period_s)
    cyc = cycle if isinstance(cycle, Cycle) else load_cycle(cycle)
    if runner is None:
        runner = CycleRunner(config, em_kw, cyc, params)
    dt = runner.dt_s
    total = round(duration_s / dt)
    period = round(period_s / dt)
    if total < 1 or period < 1 or abs(total * dt - duration_s) > 1e-6 * max(duration_s, 1.0):
        raise ParameterError(
            f"duration ({duration_s!r} s) and sampling period ({period_s!r} s) must be whole "
            f"numbers of {dt:g} s steps, > 0"
        )
    bat = runner.params.battery
    if not (bat.soc_min <= soc_init <= bat.soc_max):
        raise ParameterError(f"soc_init must lie in the battery window, got {soc_init!r}")
    trace_every = max(1, round(trace_dt_s / dt))
    observe = _ObservedValues()
    rows: dict[str, list[Any]] = {k: [] for k in (
        "time", "soc_obs", "fuel_obs", "i", "j", "ema", "gen", "fuel", "dist", "chem",
        "soc_end", "soc_min",
    )}
    trace_t: list[np.ndarray] = [np.zeros(1)]
    trace_s: list[np.ndarray] = [np.array([soc_init])]
    e, soc = 0, float(soc_init)
    window_fuel = 0.0  # no completed period yet: the env's window reads 0
    fuel_total = chem_total = 0.0
    cached = stepped = 0
    while e < total:
        soc_obs, fuel_obs = observe(soc, window_fuel)
        i, j = tab.cell(soc_obs, fuel_obs)
        # the controller's action is float32 (exact for the tables' quarter steps)
        ema = float(np.float32(tab.ema[i, j]))
        gen = float(np.float32(tab.gen[i, j]))
        steps = min(period, total - e)
        seg = runner.run(e, soc, ema, gen, steps)
        # the Book Keeper's block sums: sequential, from zero
        fuel_g = float(np.add.accumulate(seg.fuel_g)[-1])
        idx = (e + np.arange(steps)) % runner.n
        dist_m = float(np.add.accumulate(runner.step_distance_m[idx])[-1])
        chem_j = float(seg.chemical_j.sum())
        rows["time"].append(e * dt)
        rows["soc_obs"].append(soc_obs)
        rows["fuel_obs"].append(fuel_obs)
        rows["i"].append(i)
        rows["j"].append(j)
        rows["ema"].append(ema)
        rows["gen"].append(gen)
        rows["fuel"].append(fuel_g)
        rows["dist"].append(dist_m)
        rows["chem"].append(chem_j)
        ks = np.arange(steps)
        pick = (e + ks + 1) % trace_every == 0
        trace_t.append((e + ks[pick] + 1) * dt)
        trace_s.append(seg.soc_next[pick])
        fuel_total += fuel_g
        chem_total += chem_j
        cached += seg.cached_steps
        stepped += seg.stepped_steps
        e += steps
        soc = float(seg.soc_next[-1])
        rows["soc_end"].append(soc)
        rows["soc_min"].append(float(seg.soc_next.min()))
        window_fuel = _window_fuel_l_per_100km(fuel_g, dist_m, runner.params)
    return PowerManagerRun(
        config=config, cycle=cyc.name, table=tab.name, em_kw=float(em_kw),
        soc_init=float(soc_init), duration_s=total * dt, sampling_period_s=period * dt,
        decision_time_s=np.array(rows["time"]), decision_soc=np.array(rows["soc_obs"]),
        decision_fuel_l_per_100km=np.array(rows["fuel_obs"]),
        soc_band=np.array(rows["i"], dtype=np.int64), fuel_band=np.array(rows["j"], dtype=np.int64),
        ema=np.array(rows["ema"]), gen=np.array(rows["gen"]),
        period_fuel_g=np.array(rows["fuel"]), period_distance_m=np.array(rows["dist"]),
        period_chemical_j=np.array(rows["chem"]), period_soc_end=np.array(rows["soc_end"]),
        period_soc_min=np.array(rows["soc_min"]),
        trace_time_s=np.concatenate(trace_t), trace_soc=np.concatenate(trace_s),
        fuel_g=fuel_total, distance_m=runner.distance_m(total), battery_chemical_j=chem_total,
        soc_final=soc, cached_steps=cached, stepped_steps=stepped,
        compute_s=time.perf_counter() - t0, params=runner.params,
    )


def run_power_manager_env(
    config: str,
    cycle: str,
    table: str,
    duration_s: float,
    sampling_period_s: float | None = None,
    soc_init: float = SOC_INIT,
    em_kw: float = EM_KW,
    decision_interval_s: int = 1,
) -> dict[str, Any]:
    """The reference: the env driven by the controller, env step by env step (slow).

    Returns the decisions (time, EMA, GEN), the SOC after every env step and the episode
    metrics."""
    import gymnasium as gym

    import hev_gym  # noqa: F401  (registers the env)
    from hev_gym.baselines.thesis import ThesisController

    kwargs = ThesisController.env_kwargs(table, sampling_period_s)
    env = gym.make(
        "hev_gym/PowerManager-v0", config=config, em_kw=em_kw, cycle=cycle,
        duration_s=duration_s, soc_init=soc_init, decision_interval_s=decision_interval_s,
        **kwargs,
    )
    ctrl = ThesisController.for_env(env, table, sampling_period_s)
    obs, _ = env.reset()
    state = None
    start = True
    t = 0.0
    decisions, socs = [], []
    while True:
        action, state = ctrl.predict(obs, state, episode_start=start)
        if start or state[0] == 0.0:
            decisions.append((t, float(action[0]), float(action[1])))
        start = False
        obs, _, term, trunc, info = env.step(action)
        t = info["time_s"]
        socs.append(info["soc"])
        if term or trunc:
            break
    env.close()
    return {"decisions": decisions, "soc": np.array(socs), "metrics": info["episode_metrics"]}


# ---------------------------------------------------------------------------- Fig. 6.16
def mode_schedule_study(
    config: str = MODE_STUDY_CONFIG[0], em_kw: float = MODE_STUDY_CONFIG[1],
    soc_init: float = MODE_STUDY_SOC_INIT,
) -> list[dict[str, Any]]:
    """The nine cases of Fig. 6.16 (and the conventional van as case 0) on one thesis urban
    cycle through the env: per segment fuel rate, fuel consumption and ΔSOC (Tables
    6.1-6.3), per cycle the figures of Table 6.4. One record per (case, segment) plus a
    ``segment = -1`` record for the whole cycle."""
    import gymnasium as gym

    import hev_gym  # noqa: F401
    from hev_gym.baselines.evaluate import run_episode
    from hev_gym.baselines.thesis import FIG_6_16, FIG_6_16_SEGMENTS_S, ModeSchedule

    out: list[dict[str, Any]] = []
    for case in FIG_6_16:
        cfg = "CONV" if case == 0 else config
        env = gym.make("hev_gym/PowerManager-v0", config=cfg, em_kw=em_kw,
                       cycle="THESIS-URBAN", soc_init=soc_init)
        density = env.unwrapped.settings.params.fuel.density_g_per_l
        sched = ModeSchedule.for_env(env, case)
        steps: list[dict[str, Any]] = []
        run_episode(env, sched, record=steps)  # (one cycle, fixed initial SOC: no randomness)
        v = env.unwrapped.settings.cycles[0].speed_mps
        env.close()
        dist = 0.5 * (v[:-1] + v[1:])
        fuel_a = np.array([i["fuel_g"] for i in steps])
        soc_a = np.array([soc_init] + [i["soc"] for i in steps])
        bounds = list(FIG_6_16_SEGMENTS_S)
        for k in range(len(bounds) - 1):
            a, b = bounds[k], bounds[k + 1]
            f = float(fuel_a[a:b].sum())
            d = float(dist[a:b].sum())
            out.append({
                "case": case, "config": cfg, "segment": k, "start_s": a, "end_s": b,
                "letter": FIG_6_16[case][k], "fuel_g": f, "fuel_rate_gps": f / (b - a),
                "fuel_l_per_100km": (f / density / (d * 1e-3) * 100.0) if d > 0 else None,
                "delta_soc_percent": 100.0 * float(soc_a[b] - soc_a[a]),
            })
        f = float(fuel_a.sum())
        d = float(dist.sum())
        dsoc = 100.0 * float(soc_a[-1] - soc_a[0])
        rate_3h = dsoc * CYCLES_IN_3H
        out.append({
            "case": case, "config": cfg, "segment": -1, "start_s": 0, "end_s": bounds[-1],
            "letter": FIG_6_16[case], "fuel_g": f, "fuel_rate_gps": f / bounds[-1],
            "fuel_l_per_100km": f / density / (d * 1e-3) * 100.0,
            "delta_soc_percent": dsoc, "delta_soc_3h_percent": rate_3h,
            # hours to cross the window (positive: discharge, negative: charge, as printed)
            "time_to_window_h": (WINDOW_PERCENT / -rate_3h * 3.0) if case and rate_3h else None,
        })
    return out


def _spearman(a: Sequence[float], b: Sequence[float]) -> float:
    ra = np.argsort(np.argsort(a)).astype(float)
    rb = np.argsort(np.argsort(b)).astype(float)
    return float(np.corrcoef(ra, rb)[0, 1])


def mode_schedule_checks(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Trend checks of Table 6.4 on our numbers."""
    cyc = {r["case"]: r for r in records if r["segment"] == -1}
    cases = [c for c in sorted(cyc) if c > 0]
    checks = []
    ours_f = [cyc[c]["fuel_l_per_100km"] for c in cases]
    theirs_f = [THESIS_TABLE_6_4[c][0] for c in cases]
    rho = _spearman(ours_f, theirs_f)
    checks.append({"check": "fuel ranks of cases 1-9 correlate with the thesis' (Spearman > 0.7)",
                   "holds": rho > 0.7, "detail": f"Spearman rank correlation {rho:.2f}"})
    signs = []
    for c in cases:
        t = THESIS_TABLE_6_4[c][1]
        o = cyc[c]["delta_soc_percent"]
        # the thesis' case 7 is charge-neutral (-0.01 %): count |ΔSOC| < 0.05 % as neutral
        same = (abs(t) < 0.05 and abs(o) < 0.05) or (np.sign(o) == np.sign(t) and abs(t) >= 0.05)
        signs.append((c, same, o, t))
    bad = [f"case {c}: ours {o:+.2f} %, thesis {t:+.2f} %" for c, s, o, t in signs if not s]
    checks.append({"check": "ΔSOC per cycle has the thesis' sign in every case",
                   "holds": not bad, "detail": "; ".join(bad) if bad else "all nine cases"})
    conv = cyc[0]["fuel_l_per_100km"]
    lower = [c for c in cases if c != 8 and cyc[c]["fuel_l_per_100km"] <= conv + 1e-9]
    checks.append({
        "check": "every case but 8 (charging) uses no more fuel than the conventional van",
        "holds": len(lower) == 8,
        "detail": f"conventional {conv:.2f} L/100 km; at or below it: cases "
                  + ", ".join(map(str, lower)),
    })
    worst = max(cases, key=lambda c: cyc[c]["fuel_l_per_100km"])
    checks.append({"check": "case 8 (charging while driving) uses the most fuel",
                   "holds": worst == 8, "detail": f"most fuel: case {worst}"})
    return checks


# ---------------------------------------------------------------------------- the study
@dataclass(frozen=True)
class Study:
    """Everything ``reproduce`` reports."""

    runs: dict[tuple[str, str], PowerManagerRun]  #: (config, cycle key) -> run
    conventional: dict[str, float]  #: cycle key -> L/100 km
    modes: list[dict[str, Any]]
    compute_s: float
    hours: float
    days: float


def run_study(hours: float = HOURS, days: float = DAYS,
              params: PlantParams | None = None) -> Study:
    """All runs of the reproduction (``hours`` of urban and highway, ``days`` of NEDC), plus
    the NEDC with hourly decisions (``nedc-1h``: the thesis tried other sampling times)."""
    for name, v, top in (("hours", hours, MAX_HOURS), ("days", days, MAX_DAYS)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= top):
            raise ParameterError(f"--{name} must be a number in (0, {top:g}], got {v!r}")
    t0 = time.perf_counter()
    runs: dict[tuple[str, str], PowerManagerRun] = {}
    conventional: dict[str, float] = {}
    for key, (cycle_name, table, period_s) in CYCLES.items():
        cyc = load_cycle(cycle_name)
        duration = days * 86400.0 if key == "nedc" else hours * 3600.0
        duration = float(round(duration))
        conventional[key] = simulate("CONV", cyc, params=params)["fuel_l_per_100km"]
        for config in CONFIGS:
            runner = CycleRunner(config, EM_KW, cyc, params)
            runs[(config, key)] = run_power_manager(
                config, cyc, table, duration, period_s, params=params,
                trace_dt_s=TRACE_DT_S[key], runner=runner)
            if key == "nedc":
                runs[(config, "nedc-1h")] = run_power_manager(
                    config, cyc, table, duration, 3600.0, params=params,
                    trace_dt_s=TRACE_DT_S[key], runner=runner)
    modes = mode_schedule_study()
    return Study(runs, conventional, modes, time.perf_counter() - t0, float(hours), float(days))


def table_7_4_improvements(hours: float = HOURS, days: float = DAYS,
                           params: PlantParams | None = None) -> list[dict[str, Any]]:
    """Table 7.4 only (the Power Manager runs of :func:`run_study`, thesis sampling periods):
    fuel and improvement over the conventional van per (cycle, configuration), with ``params``
    (used for the side-by-side of EMA readings)."""
    thesis = _thesis_7_4()
    rows = []
    for key, (cycle_name, table, period_s) in CYCLES.items():
        cyc = load_cycle(cycle_name)
        duration = float(round(days * 86400.0 if key == "nedc" else hours * 3600.0))
        conv = simulate("CONV", cyc, params=params)["fuel_l_per_100km"]
        for config in CONFIGS:
            r = run_power_manager(config, cyc, table, duration, period_s, params=params,
                                  trace_dt_s=TRACE_DT_S[key],
                                  runner=CycleRunner(config, EM_KW, cyc, params))
            fuel = r.metrics()["fuel_l_per_100km"]
            rows.append({"cycle": key, "config": config, "fuel_l_per_100km": fuel,
                         "improvement_percent": 100.0 * (1.0 - fuel / conv),
                         "thesis_improvement_percent": thesis[(config, key, "improvement")]})
    return rows


def semantics_markdown(by_semantics: dict[str, list[dict[str, Any]]]) -> str:
    """Table 7.4's improvements for each reading of EMA, side by side."""
    labels = list(by_semantics)
    first = by_semantics[labels[0]]
    body = []
    for i, r in enumerate(first):
        cells = [f"{rows[i]['improvement_percent']:.1f} % "
                 f"({rows[i]['improvement_percent'] - r['thesis_improvement_percent']:+.1f})"
                 for rows in by_semantics.values()]
        body.append([r["cycle"], r["config"], f"{r['thesis_improvement_percent']:g} %", *cells])
    return "\n".join([
        "## Table 7.4's improvements for the default and the thesis semantics of EMA",
        "",
        "Improvement over our conventional van (points from the thesis'; target ±5). "
        "Readings: `control.ema_reference`, docs/model.md \"What EMA is a fraction of\".",
        "",
        _md_table(["cycle", "config", "thesis", *labels], body),
        "",
    ])


def _thesis_7_4() -> dict[tuple[str, str], float]:
    from hev_gym.thesis_data import load_thesis_table

    ref = {r["key"]: r["value"] for r in load_thesis_table("reference_figures")}
    out = {}
    for key in CYCLES:
        out[("CONV", key)] = ref[f"table_7_4_conventional_{key}_fuel"]
        for c in CONFIGS:
            tag = c.replace("-", "").lower()
            out[(c, key)] = ref[f"table_7_4_{tag}_{key}_fuel"]
            out[(c, key, "improvement")] = ref[f"table_7_4_{tag}_{key}_improvement"]
    return out


def table_7_4_rows(study: Study) -> list[dict[str, Any]]:
    """Table 7.4 ours beside the thesis, one row per (cycle, configuration)."""
    thesis = _thesis_7_4()
    rows = []
    for key in (*CYCLES, "nedc-1h"):
        base = "nedc" if key == "nedc-1h" else key
        conv = study.conventional[base]
        for c in CONFIGS:
            r = study.runs[(c, key)]
            m = r.metrics()
            fuel = m["fuel_l_per_100km"]
            rows.append({
                "cycle": key, "config": c, "our_cycle": r.cycle,
                "sampling_period_h": r.sampling_period_s / 3600.0,
                "duration_h": r.duration_s / 3600.0,
                "conventional_l_per_100km": conv,
                "thesis_conventional_l_per_100km": thesis[("CONV", base)],
                "fuel_l_per_100km": fuel,
                "thesis_fuel_l_per_100km": thesis[(c, base)],
                "difference_percent": 100.0 * (fuel / thesis[(c, base)] - 1.0),
                "improvement_percent": 100.0 * (1.0 - fuel / conv),
                "thesis_improvement_percent": thesis[(c, base, "improvement")],
                "second_half_l_per_100km": r.fuel_after_l_per_100km(0.5 * r.duration_s),
                "soc_corrected_l_per_100km": m["soc_corrected_fuel_l_per_100km"],
                "soc_final": r.soc_final,
                "soc_min_seen": float(min(r.period_soc_min.min(), r.soc_init)),
                "decisions": len(r.decision_time_s),
                "cached_steps": r.cached_steps, "stepped_steps": r.stepped_steps,
                "compute_s": r.compute_s,
            })
    return rows


def cell_use_rows(study: Study, key: str = "nedc") -> list[dict[str, Any]]:
    """Tables 7.5 / 7.6: counts and shares of each NEDC table cell, ours beside the thesis."""
    from hev_gym.baselines.thesis import power_manager_table

    tab = power_manager_table("nedc")
    rows = []
    for c in CONFIGS:
        ours = study.runs[(c, key)].cell_counts(tab.shape)
        theirs = np.array(THESIS_CELL_COUNTS[c])
        for i in range(tab.shape[0]):
            for j in range(tab.shape[1]):
                rows.append({
                    "config": c, "thesis_table": THESIS_CELL_TABLE[c], "runs": key,
                    "soc_low": tab.soc_edges[i], "soc_high": tab.soc_edges[i + 1],
                    "fuel_low_l_per_100km": tab.fuel_edges_l_per_100km[j],
                    "fuel_high_l_per_100km": tab.fuel_edges_l_per_100km[j + 1],
                    "ema": float(tab.ema[i, j]), "gen": float(tab.gen[i, j]),
                    "count": int(ours[i, j]), "share": float(ours[i, j] / ours.sum()),
                    "thesis_count": int(theirs[i, j]),
                    "thesis_share": float(theirs[i, j] / theirs.sum()),
                })
    return rows


def _fmt(x: Any, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{x:.{digits}f}"


def _md_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _band(lo: float, hi: float, pct: bool = False) -> str:
    if pct:
        return f"{lo * 100:.0f}–{hi * 100:.0f} %"
    return f"≥ {lo:g}" if math.isinf(hi) else f"{lo:g}–{hi:g}"


def summary_markdown(study: Study, figures: list[str], note: str = "") -> str:
    t74 = table_7_4_rows(study)
    lines = [
        "# Chapter 7 reproduced: the Power Manager on C-3 and P-4 (16 kW)",
        "",
        f"Runs: {study.hours:g} h of THESIS-URBAN and THESIS-HIGHWAY (decisions every hour), "
        f"{study.days:g} days of continuous THESIS-NEDC (decisions every 4 h; also every hour, "
        "`nedc-1h`), all from SOC 100 %, through the exact fast path of "
        "`hev_gym.experiments.chapter_7` (equal to the env stepped by the controller; "
        "`tests/test_chapter_7.py`). How the thesis is read: `docs/chapter7.md`.",
        "",
        f"**Compute time: {study.compute_s:.2f} s** for every run of this page "
        f"({sum(r['cached_steps'] + r['stepped_steps'] for r in t74):,} plant steps; "
        f"{sum(r['stepped_steps'] for r in t74):,} of them stepped one by one, the rest from "
        "cached cycle profiles and remembered periods).",
        "",
        "## Table 7.4: mean fuel consumption [L/100 km] over the whole run",
        "",
        _md_table(
            ["cycle", "config", "conv. ours", "conv. thesis", "ours", "thesis", "ours vs thesis",
             "improvement ours", "improvement thesis", "second half", "SOC-corrected",
             "final SOC", "lowest SOC"],
            [[r["cycle"], r["config"], _fmt(r["conventional_l_per_100km"]),
              _fmt(r["thesis_conventional_l_per_100km"]), _fmt(r["fuel_l_per_100km"]),
              _fmt(r["thesis_fuel_l_per_100km"]), f"{r['difference_percent']:+.1f} %",
              f"{r['improvement_percent']:.1f} %", f"{r['thesis_improvement_percent']:g} %",
              _fmt(r["second_half_l_per_100km"]), _fmt(r["soc_corrected_l_per_100km"]),
              _fmt(r["soc_final"], 3), _fmt(r["soc_min_seen"], 3)] for r in t74],
        ),
        "",
        "Improvement: 1 − HEV / conventional on the same cycle, ours against our conventional "
        "van. \"Second half\": the periods of the run's second half only (the equilibrium). "
        "SOC-corrected: net battery energy converted to fuel (SAE J1711 spirit).",
        "",
    ]
    for key, title in (("nedc", "decisions every 4 h, as the thesis"),
                       ("nedc-1h", "decisions every hour")):
        lines += [f"## Tables 7.5–7.6: NEDC table cells used ({title})", ""]
        cu = cell_use_rows(study, key)
        for c in CONFIGS:
            mine = [r for r in cu if r["config"] == c]
            cols = sorted({(r["fuel_low_l_per_100km"], r["fuel_high_l_per_100km"]) for r in mine})
            rows_ = sorted({(r["soc_low"], r["soc_high"]) for r in mine})
            body = []
            for s in rows_:
                cells = []
                for f in cols:
                    r = next(x for x in mine if (x["soc_low"], x["soc_high"]) == s
                             and (x["fuel_low_l_per_100km"], x["fuel_high_l_per_100km"]) == f)
                    cells.append(f"{r['count']} ({100 * r['share']:.0f} %) · thesis "
                                 f"{r['thesis_count']} ({100 * r['thesis_share']:.0f} %)")
                body.append([_band(*s, pct=True), *cells])
            n_ours = sum(r["count"] for r in mine)
            n_thesis = sum(r["thesis_count"] for r in mine)
            lines += [f"**{c}** (Table {THESIS_CELL_TABLE[c]}): {n_ours} decisions ours, "
                      f"{n_thesis} counted by the thesis. Cells: count (share).", "",
                      _md_table(["SOC \\ L/100 km", *[_band(*f) for f in cols]], body), ""]
    cyc = {r["case"]: r for r in study.modes if r["segment"] == -1}
    lines += [
        "## Fig. 6.16's mode schedules (Table 6.4 style; P-4 12 kW, one THESIS-URBAN cycle "
        f"from SOC {MODE_STUDY_SOC_INIT:g})",
        "",
        "Per-segment fuel rate, fuel consumption and ΔSOC (Tables 6.1–6.3) are in "
        "`mode_schedule_segments.csv`.",
        "",
        _md_table(
            ["case", "letters", "fuel ours", "fuel thesis", "ΔSOC/cycle ours [%]",
             "thesis [%]", "ΔSOC in 3 h ours [%]", "thesis [%]", "window crossed in ours [h]",
             "thesis [h]"],
            [[str(c), cyc[c]["letter"], _fmt(cyc[c]["fuel_l_per_100km"]),
              _fmt(THESIS_TABLE_6_4[c][0]), _fmt(cyc[c]["delta_soc_percent"]),
              _fmt(THESIS_TABLE_6_4[c][1]), _fmt(cyc[c].get("delta_soc_3h_percent")),
              _fmt(THESIS_TABLE_6_4[c][2]), _fmt(cyc[c].get("time_to_window_h")),
              _fmt(THESIS_TABLE_6_4[c][3])] for c in sorted(cyc)],
        ),
        "",
        "Case 0 is the conventional van. Hours to cross the 40 % window: positive discharging, "
        "negative charging (the thesis prints the charging ones in brackets).",
        "",
    ]
    for ch in mode_schedule_checks(study.modes):
        lines.append(f"* {'holds' if ch['holds'] else '**does not hold**'}: {ch['check']} "
                     f"— {ch['detail']}")
    lines += ["", "## Figures", ""]
    lines += [f"* `{f}`" for f in figures] if figures else [f"* {note}"]
    lines += ["", differences_markdown(study)]
    return "\n".join(lines) + "\n"


def differences_markdown(study: Study) -> str:
    """The explanation of the differences, with this run's figures."""
    t74 = {(r["config"], r["cycle"]): r for r in table_7_4_rows(study)}
    lows = [float(study.runs[(c, k)].period_soc_min.min()) for c in CONFIGS for k in CYCLES]
    lo_text = (f"{min(lows):.2f}" if max(lows) - min(lows) < 0.005
               else f"{min(lows):.2f}–{max(lows):.2f}")
    diff = ", ".join(f"{c} {t74[(c, k)]['difference_percent']:+.0f} %"
                     for k in CYCLES for c in CONFIGS)
    return f"""## Why our figures differ from the thesis'

* **The SOC swings across the whole window in one sampling period.** With 1 h (urban,
  highway) and 4 h (NEDC) between decisions, a charging cell (GEN 50–75 % of the machines'
  rating while cruising) fills the 1.3 kWh battery to 100 % within the period and an
  EMA 100 % cell drains it: the equilibrium is a two-cell limit cycle between SOC 100 % and
  a lowest SOC of {lo_text} (on NEDC the assist empties the window within a cycle and
  regeneration refills part of it by the cycle's end), the saw tooth of the thesis' Fig. 7.9
  with a larger amplitude. The thesis' Tables 7.5–7.6 spend most decisions in the 80–90 % row,
  so its SOC moved less than 10 % per period. Its battery, machine efficiency and the exact
  gating of GEN are not published; ours are in docs/model.md ("Battery", "Machines and where
  they sit", "Phases and the (EMA, GEN) action").
* **Ours vs the thesis, whole-run mean** (urban, highway, NEDC): {diff}. The charging periods
  burn fuel to refill the whole window, which costs most in urban driving, where the thesis
  shows its largest gain. The highway cycle is our reconstruction (docs/cycles.md), and our
  conventional van is much cheaper on it than the thesis' 9.02, which shrinks the improvement.
* **Conventional van.** Our engine is our own Willans model (the thesis used Ford's
  unpublished map); our van's figures on the thesis cycles are in the table.
* **Counts of Tables 7.5–7.6.** Both thesis tables sum to 1728 decisions; three months of
  continuous driving in 4 h periods are 540 (1728 would be 72 days of hourly decisions, or 288
  days of 4 h ones): the thesis does not say what it counted. Compare the shares.
* **The mode schedules** (Fig. 6.16) come from the thesis' elaborate Simulink model of P-4 with
  12 kW, which it abandoned; its ΔSOC per cycle is about a tenth of ours (its text: "the
  maximum power supplied by the motor only reached half of the rated one"), and our plant
  charges with GEN whenever the van cruises, so case 7 (G on three segments) gains charge.
  Table 6.4's "ΔSOC in 3 hours" is the per-cycle ΔSOC times 54, as the thesis computed it,
  even where that leaves the window.
"""


# ---------------------------------------------------------------------------- files
_atomic_write = atomic_write
#: every file ``reproduce`` writes (the figures only with matplotlib)
OUTPUT_FILES = ("table_7_4.csv", "cell_use.csv", "decisions.csv", "soc_traces.csv",
                "mode_schedules.csv", "mode_schedule_segments.csv", "summary.md",
                "summary.json", "soc_urban.png", "soc_highway.png", "soc_nedc.png",
                "soc_nedc-1h.png")


def _csv_text(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    fields = list(dict.fromkeys(k for r in rows for k in r))
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else ("" if v is None else v))
                    for k, v in r.items()})
    return buf.getvalue()


def _jsonable(obj: Any) -> Any:
    """JSON has no infinity (the open last fuel band): None; numpy scalars as Python's."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (np.integer, np.bool_)):
        return obj.item()
    return obj


def _decision_rows(study: Study) -> list[dict[str, Any]]:
    rows = []
    for (c, key), r in study.runs.items():
        for k in range(len(r.decision_time_s)):
            rows.append({
                "config": c, "cycle": key, "time_h": r.decision_time_s[k] / 3600.0,
                "soc": r.decision_soc[k], "last_period_l_per_100km":
                    r.decision_fuel_l_per_100km[k],
                "soc_band": int(r.soc_band[k]), "fuel_band": int(r.fuel_band[k]),
                "ema": r.ema[k], "gen": r.gen[k],
                "period_l_per_100km": r.params.fuel.l_per_100km(
                    r.period_fuel_g[k], r.period_distance_m[k]),
                "soc_end": r.period_soc_end[k], "soc_min": r.period_soc_min[k],
            })
    return rows


def _trace_rows(study: Study) -> list[dict[str, Any]]:
    return [
        {"config": c, "cycle": key, "time_h": t / 3600.0, "soc": s}
        for (c, key), r in study.runs.items()
        for t, s in zip(r.trace_time_s.tolist(), r.trace_soc.tolist(), strict=True)
    ]


def write_figures(study: Study, out: Path) -> tuple[list[str], str]:
    """SOC equilibrium traces as PNGs (matplotlib, the ``plot`` extra); returns the file
    names, or none and a one-line note when matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return [], "matplotlib is not installed (pip install 'hev-gym[plot]'): no figures written"
    names = []
    for key, title in (("urban", "THESIS-URBAN, 8 h"), ("highway", "THESIS-HIGHWAY, 8 h"),
                       ("nedc", "THESIS-NEDC, three months"),
                       ("nedc-1h", "THESIS-NEDC, hourly decisions")):
        fig, axes = plt.subplots(1, 2 if key.startswith("nedc") else 1, figsize=(11, 3.6),
                                 squeeze=False)
        for c in CONFIGS:
            r = study.runs[(c, key)]
            t_h = r.trace_time_s / 3600.0
            if key.startswith("nedc"):  # months: the SOC at each decision
                axes[0, 0].plot(r.decision_time_s / 86400.0, r.decision_soc, lw=0.8,
                                marker=".", ms=2, label=c)
            else:
                axes[0, 0].plot(t_h, r.trace_soc, lw=0.8, label=c)
            if key.startswith("nedc"):
                keep = t_h <= 48.0
                axes[0, 1].plot(t_h[keep], r.trace_soc[keep], lw=0.8, label=c)
        axes[0, 0].set_xlabel("time [days] (SOC at each decision)" if key.startswith("nedc")
                              else "time [h]")
        if key.startswith("nedc"):
            axes[0, 1].set_xlabel("time [h] (first two days)")
        for ax in axes[0]:
            ax.set_ylabel("SOC")
            ax.set_ylim(0.55, 1.02)
            ax.grid(alpha=0.3)
            ax.legend(loc="lower right")
        fig.suptitle(f"SOC under the Power Manager, {title}")
        fig.tight_layout()
        name = f"soc_{key}.png"
        tmp = out / f".{name}.tmp-{os.getpid()}.png"
        fig.savefig(tmp, dpi=110)
        plt.close(fig)
        atomic_replace(tmp, out / name)
        names.append(name)
    return names, ""


def reproduce(out_dir: str | Path, hours: float = HOURS, days: float = DAYS,
              params: PlantParams | None = None, compare_semantics: bool = True) -> str:
    """Run the study and write its files into ``out_dir``; returns a short summary. With
    ``compare_semantics`` Table 7.4 is also run with the thesis semantics of EMA
    (``appendix_a.THESIS_EMA_REFERENCE``) and both are reported side by side."""
    from hev_gym.experiments.appendix_a import THESIS_EMA_REFERENCE
    from hev_gym.params import replace

    out = output_dir(out_dir)
    check_outputs(out, OUTPUT_FILES)  # a user's file of these names: refused before the run
    study = run_study(hours, days, params)
    semantics = None
    if compare_semantics:
        base = params if params is not None else PlantParams()
        thesis_params = replace(base, control=replace(
            base.control, ema_reference=THESIS_EMA_REFERENCE))
        semantics = {
            f"default ({base.control.ema_reference})": [
                {k: r[k] for k in ("cycle", "config", "fuel_l_per_100km",
                                   "improvement_percent", "thesis_improvement_percent")}
                for r in table_7_4_rows(study) if r["cycle"] != "nedc-1h"],
            f"thesis semantics ({THESIS_EMA_REFERENCE})":
                table_7_4_improvements(hours, days, thesis_params),
        }
    t74 = table_7_4_rows(study)
    cells = cell_use_rows(study, "nedc") + cell_use_rows(study, "nedc-1h")
    figures, note = write_figures(study, out)
    _atomic_write(out / "table_7_4.csv", _csv_text(t74))
    _atomic_write(out / "cell_use.csv", _csv_text(cells))
    _atomic_write(out / "decisions.csv", _csv_text(_decision_rows(study)))
    _atomic_write(out / "soc_traces.csv", _csv_text(_trace_rows(study)))
    _atomic_write(out / "mode_schedules.csv",
                  _csv_text([r for r in study.modes if r["segment"] == -1]))
    _atomic_write(out / "mode_schedule_segments.csv",
                  _csv_text([r for r in study.modes if r["segment"] >= 0]))
    checks = mode_schedule_checks(study.modes)
    _atomic_write(out / "summary.md", summary_markdown(study, figures, note)
                  + ("\n" + semantics_markdown(semantics) if semantics else ""))
    _atomic_write(out / "summary.json", json.dumps(_jsonable({
        "compute_s": study.compute_s, "hours": study.hours, "days": study.days,
        "table_7_4": t74, "cell_use": cells, "mode_schedule_checks": checks,
        "figures": figures, "figures_note": note, "table_7_4_by_semantics": semantics,
    }), indent=2, allow_nan=False) + "\n")
    fuel = {(r["config"], r["cycle"]): r["fuel_l_per_100km"] for r in t74}
    return (
        f"Chapter 7 reproduced in {study.compute_s:.2f} s: C-3 "
        + "/".join(f"{fuel[('C-3', k)]:.2f}" for k in CYCLES) + ", P-4 "
        + "/".join(f"{fuel[('P-4', k)]:.2f}" for k in CYCLES)
        + " L/100 km (urban/highway/NEDC; thesis 5.17/7.36/5.48, 5.87/8.13/6.25). "
        + (note + ". " if note else "")
        + f"Wrote {out / 'summary.md'} and CSV, JSON"
        + (", PNG" if figures else "") + " files."
    )
