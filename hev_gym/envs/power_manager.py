"""``hev_gym/PowerManager-v0``: choose (EMA, GEN) for a hybrid van driving a cycle.

The env is a thin shell over :class:`hev_gym.plant.stepper.CycleStepper`: :meth:`step
<PowerManagerEnv.step>` checks the action, advances the plant through the decision interval
(:meth:`~PowerManagerEnv._run_plant`), then computes the reward, the info and the observation
in methods of those names. What it shares with the vector env (the interval's sums, the
reward, the episode's totals, the observation's time-only fields) is in
:mod:`hev_gym.envs.common`. Its docstring (the specification) is built at import, so that the
observation and reward tables are the ones the code uses.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import logger
from gymnasium.error import ResetNeeded

from hev_gym.envs.actions import as_real_array
from hev_gym.envs.book_keeper import DIST, FUEL_L_PER_100KM, ScalarBookKeeper
from hev_gym.envs.common import (
    ACTION_SHAPE,
    DEFAULTS,
    RENDER_MODES,
    EnvSettings,
    EpisodeCycles,
    EpisodeTotals,
    NormalisedTables,
    init_common,
    parse_options,
    write_time_fields,
)
from hev_gym.envs.observation import (
    DOC_PREVIEW_LABEL,
    observation_fields,
    render_observation_table,
)
from hev_gym.envs.reward import REWARD_FAMILIES, Interval, render_reward_table
from hev_gym.plant.core import MODE_LETTERS, STANDSTILL
from hev_gym.plant.scalar import PlantStep, ScalarStepper

__all__ = ["ACTION_SHAPE", "DOC_TEMPLATE", "PlantStep", "PowerManagerEnv"]

#: the largest observation table (_obs_table_of_episode) built per cycle [bytes] (4 MB: about
#: 150,000 rows of 7 fields); longer episodes build every observation per step
_OBS_TABLE_MAX = 1 << 22


#: a record (a NamedTuple class) from the tuple of its fields (``PlantStep._make`` without its
#: length check, for the records the step builds: one Python-level call fewer each)
_record = tuple.__new__
_FLOAT32 = np.dtype(np.float32)


class PowerManagerEnv(gym.Env[np.ndarray, np.ndarray]):
    # the docstring is DOC_TEMPLATE with the generated tables, set below the class
    metadata: ClassVar[dict[str, Any]] = {"render_modes": list(RENDER_MODES), "render_fps": 30}

    def __init__(self, **kwargs: Any) -> None:
        self.settings: EnvSettings
        self.observation_space, self.action_space = init_common(self, kwargs)
        s = self.settings
        self._build_plant()
        self.reward_family = s.make_reward(self._stepper.plant.engine)
        self.reward_terms = self.reward_family.terms
        self._totals = EpisodeTotals(len(self.reward_terms))
        self._bk = ScalarBookKeeper(s.fuel_window_s, s.window_mode, s.dt_s,
                                    s.params.fuel.density_g_per_l, statistics=s.book_keeper)
        # settings every step reads
        self._action_type = s.action
        self._dt = s.dt_s
        self._decision_steps = s.decision_steps
        self._at_soc_limit = s.soc_at_limit if s.terminate_on_soc_limit else None
        # the observation elements each step writes (the others come from _obs_table's rows)
        ix = self._index
        self._write_soc_and_fuel = self._normalise.writer((ix.soc, ix.fuel_window))
        self._write_statistics = self._normalise.writer(
            range(ix.book_keeper.start, ix.book_keeper.stop))
        self._needs_reset = True
        self._render_history = None
        # per cycle, the table of the observation's time-only fields (_obs_table_of_episode)
        self._obs_tables: dict[int, np.ndarray | None] = {}
        self._init_episode(0, s.soc_init[0])

    # ------------------------------------------------------------------ plant
    def _build_plant(self) -> None:
        """The stepper over every known cycle, its one-vehicle front, the normalised tables."""
        s = self.settings
        self._stepper = s.make_stepper(self._tables.cycles, 1)
        self._fast = f = ScalarStepper(self._stepper)
        self._ntab = NormalisedTables.build(self._normalise, self._tables, s.preview_s > 0)
        # the compiled plant step for this action type: (kin, par, row, soc, EMA or the power
        # command, GEN) -> the fields of PlantStep (only this entry point is read: each
        # compiles when first read)
        self._plant_step = getattr(f, {"ema_gen": "step_fn", "power_split": "split_fn",
                                       "engine_share": "share_fn",
                                       "equivalence_factor": "ecms_fn"}[s.action_type])
        # the Book Keeper's trace increments by table entry, as lists of Python floats (what
        # ScalarBookKeeper adds up)
        self._bk_rows = self._tables.bk_rows.tolist()
        self._bk_dist = self._tables.bk_rows[:, DIST].tolist()

    def __getstate__(self) -> dict[str, Any]:
        # the stepper is rebuilt on unpickling (it is derived from the settings and cycles)
        state = self.__dict__.copy()
        for derived in ("_stepper", "_fast", "_plant_step", "_bk_rows", "_bk_dist",
                        "_rows_of_sample", "_obs_tables", "_obs_table"):
            del state[derived]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._build_plant()
        self._rows_of_sample = self._kernel_rows(self._ci)
        self._obs_tables = {}
        self._obs_table = self._obs_table_of_episode()

    def _kernel_rows(self, ci: int) -> list[int]:
        """The compiled step's table row of each sample of the cycle ``ci`` (one pass)."""
        first = self._fast.offset[ci]
        return self._fast.row_of_sample[first : first + int(self._tables.n[ci])]

    # ------------------------------------------------------------------ reset
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        cycles, soc_range = parse_options(options, self.settings)
        if cycles is None:
            cycles = self.settings.cycles
        if soc_range is None:
            soc_range = self.settings.soc_init
        rng = self.np_random
        cycle = cycles[int(rng.integers(len(cycles)))] if len(cycles) > 1 else cycles[0]
        lo, hi = soc_range
        soc0 = float(rng.uniform(lo, hi)) if hi > lo else lo
        known = len(self._tables.cycles)
        ci = self._tables.index_of(cycle)
        if len(self._tables.cycles) != known:  # a new cycle: the stepper must know it
            self._build_plant()
        self._init_episode(ci, soc0)
        self._needs_reset = False
        if self.render_mode is not None:
            self._start_render_history(cycle.name)
        return self._observe(), {"cycle": cycle.name, "soc": soc0}

    def _start_render_history(self, cycle_name: str) -> None:
        """Record the episode for ``render()`` (only with a render mode: training pays
        nothing); the trace given for context is the whole episode's."""
        from hev_gym.envs.render import RenderHistory  # lazy: only when rendering

        s = self.settings
        samples = np.arange(self._E + 1)
        k = np.where(samples == 0, 0, (samples - 1) % self._n + 1) + self._off
        self._render_history = RenderHistory()
        self._render_history.start(
            samples * s.dt_s, self._tables.speed[k], self._soc, s.soc_window,
            f"{s.config.name} {s.em_kw:g} kW, {cycle_name}",
        )

    def _init_episode(self, ci: int, soc0: float) -> None:
        tb = self._tables
        self._ci = ci
        self._n = int(tb.n[ci])  # plant steps of one pass of the cycle
        self._off = int(tb.off[ci])  # the cycle's first entry in the tables
        self._E = int(tb.episode_steps[ci])  # plant steps of the episode
        self._rows_of_sample = self._kernel_rows(ci)
        self._ep_dist = float(tb.episode_dist[ci])
        self._cycle_dist = float(tb.dist[ci])
        self._e = 0  # plant steps into the episode
        self._soc = soc0
        self._soc0 = soc0
        target = self.settings.soc_target
        self._soc_target = soc0 if target is None else target
        self._totals.clear()
        self._bk.reset()
        #: the window's fuel consumption (ScalarBookKeeper.update_fuel returns it after each
        #: plant step; without book_keeper statistics)
        self._fuel_window = self._bk.fuel_l_per_100km()
        self._obs_table = self._obs_table_of_episode()

    # ------------------------------------------------------------------ step
    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise ResetNeeded(
                "the episode has ended (or never started): call reset() before step()"
            )
        command, gen, applied, clipped = self._checked_action(action)
        interval = self._run_plant(command, gen)
        reward, terms = self.reward_family.reward(interval)
        self._totals.add(interval, reward, terms)
        info = self._info(interval, applied, clipped, terms)
        if interval.done:
            self._needs_reset = True
        terminated = interval.terminated
        return (self._observation(interval), reward, terminated,
                interval.done and not terminated, info)

    def _checked_action(self, action: Any) -> tuple[float, float, np.ndarray, bool]:
        """The plant step's inputs for ``action`` -- (EMA, GEN), or the power command and 0
        for the power-command action types --, the applied action as the info reports it
        (float32, in the agent's units) and whether it was clipped. Values outside the action
        space are clipped to it; NaN, infinite values and a wrong shape raise ValueError."""
        kind = self._action_type
        pair = kind.command_mode is None  # (EMA, GEN)
        # (a float array as it is: tolist() gives its values as Python floats, float64's)
        if type(action) is np.ndarray and action.dtype.kind == "f":
            a = action
        else:
            a = as_real_array(action)
        if a.shape != kind.shape:
            what = "(EMA, GEN)" if pair else f"({kind.meaning}, action_type={kind.name!r})"
            raise ValueError(f"action must have shape {kind.shape} {what}, got shape {a.shape}")
        if pair:
            ema, gen = a.tolist()
            if 0.0 <= ema <= 1.0 and 0.0 <= gen <= 1.0:  # (NaN fails it too)
                # (a float32 action, the usual case, copied: cheaper than astype)
                return ema, gen, a.copy() if a.dtype is _FLOAT32 else a.astype(np.float32), False
            if not (math.isfinite(ema) and math.isfinite(gen)):
                raise ValueError(f"action must be finite (EMA, GEN in [0, 1]), got {action!r}")
            ema, gen = min(max(ema, 0.0), 1.0), min(max(gen, 0.0), 1.0)
            return ema, gen, np.array((ema, gen), dtype=np.float32), True
        # a power command: its value in [0, 1] inside the space (ActionType.unit)
        (u,) = a.tolist()
        u = kind.unit(u)
        clipped = not 0.0 <= u <= 1.0  # (NaN fails it too)
        if clipped:
            if not math.isfinite(u):
                raise ValueError(
                    f"action must be finite (in [{kind.low:g}, {kind.high:g}]), got {action!r}")
            u = min(max(u, 0.0), 1.0)
        remaining = (self._E - self._e) / self._E
        speed = self._tables.speed.item(self._off + self._e % self._n)
        command = float(self.settings.plant_command(u, self._soc, self._soc_target, speed,
                                                    remaining))
        return command, 0.0, np.array((kind.action(u),), dtype=np.float32), clipped

    def _run_plant(self, command: float, gen: float) -> Interval:
        """Advance the plant through this env step's plant steps (``decision_steps``; fewer
        where the episode ends or, with ``terminate_on_soc_limit``, SOC reaches its window's
        bound); the Book Keeper (and the render history) follow every plant step. Returns the
        interval's sums and where the episode stands after it (:class:`Interval`)."""
        f = self._fast
        plant_step, kin, par = self._plant_step, f.kin, f.par
        rows = self._rows_of_sample  # the kernel's table row of sample t: rows[t]
        bk, history = self._bk, self._render_history
        full_bk, bk_dist = bk.full, self._bk_dist
        n, off, dt = self._n, self._off, self._dt
        at_limit = self._at_soc_limit
        e = e0 = self._e
        stop = e + self._decision_steps
        if stop > self._E:
            stop = self._E
        soc = self._soc
        fuel = battery = unmet = soc_sum = 0.0
        missed = 0
        terminated = False
        while e < stop:  # (at least one plant step: e < E on entry)
            t = e % n
            r = _record(PlantStep, plant_step(kin, par, rows[t], soc, command, gen))
            soc = r.soc_next
            fuel += r.fuel_g
            battery += r.battery_chemical_j
            unmet += r.unmet_w * dt
            missed += r.missed
            soc_sum += soc
            if full_bk:
                bk.update(self._bk_rows[off + t], r.fuel_g, r.gear, r.phase != STANDSTILL)
            else:
                fuel_window = bk.update_fuel(bk_dist[off + t], r.fuel_g)
            e += 1
            if history is not None:
                history.record(
                    e * dt, self._tables.speed.item(off + t + 1), soc, r.engine_power_w,
                    sum(f.machine_w.tolist()), r.friction_brake_j / dt,
                )
            if at_limit is not None and at_limit(soc):
                terminated = True
                break
        self._e = e
        self._soc = soc
        if not full_bk:
            self._fuel_window = fuel_window
        E = self._E
        target = self._soc_target
        family = self.reward_family
        if family.kinetic_reference:  # the charge the motion still returns counts as held
            target = target - family.reference_offset(self._tables.speed.item(off + e % n))
        return _record(Interval, (fuel, battery, unmet, missed, soc_sum, e - e0, soc, r.mode,
                                  terminated, terminated or e >= E, (E - e) / E, target))

    def _info(self, interval: Interval, applied: np.ndarray, clipped: bool,
              terms: dict[str, float]) -> dict[str, Any]:
        dt = self._dt
        info: dict[str, Any] = {
            "action": applied,
            "action_clipped": clipped,
            "soc": interval.soc,
            "fuel_g": interval.fuel_g,
            "battery_chemical_j": interval.battery_j,
            "unmet_demand_j": interval.unmet_j,
            "trace_missed_s": interval.missed_steps * dt,
            "mode": interval.mode,
            "time_s": self._e * dt,
            "reward_terms": terms,
        }
        if interval.done:
            info["episode_metrics"] = self._metrics()
        return info

    def _metrics(self) -> dict[str, Any]:
        return self._totals.metrics(
            self.settings, self.reward_terms, soc_init=self._soc0, soc_final=self._soc,
            distance_m=self._covered_m(), duration_s=self._e * self.settings.dt_s,
        )

    def _covered_m(self) -> float:
        e, n = self._e, self._n
        return (e // n) * self._cycle_dist + float(self._tables.cum_dist[self._off + e % n])

    # ------------------------------------------------------------------ observation
    def _observation(self, interval: Interval) -> np.ndarray:
        """The observation after a step: the row of the episode's table of time-only fields
        (:meth:`_obs_table_of_episode`) with SOC and the window statistics written in, or
        built field by field (:meth:`_observe`) where there is no row -- a long episode
        without a table, or a termination inside a decision interval."""
        table = self._obs_table
        if table is None or interval.terminated:
            return self._observe()
        obs = table[-(-self._e // self._decision_steps)].copy()  # row ceil(e / d)
        # (_window_statistics' test inline, its call only with the statistics: the call
        # costs the per-step path measurably, benchmarks/bench_env.py --single-cpu)
        if self._bk.full:
            fuel_window, stats = self._window_statistics()
            self._write_statistics(obs, stats)
        else:  # (the window's fuel consumption as the last plant step's update returned it)
            fuel_window = self._fuel_window
        self._write_soc_and_fuel(obs, (self._soc, fuel_window))
        return obs

    def _observe(self) -> np.ndarray:
        """The observation, built and normalised field by field (at reset, and where
        :meth:`_observation` has no table row)."""
        e = np.array([self._e])
        x = self._physical(e, np.array([self._ci]), *self._window_statistics())
        x[self._index.soc] = self._soc
        return self._normalise(x)[0]

    def _window_statistics(self) -> tuple[float, list[float] | None]:
        """The window's fuel consumption and (with ``book_keeper``) the Book Keeper's
        statistics, in the order of the observation's fields."""
        if not self._bk.full:
            return self._fuel_window, None
        stats = self._bk.statistics()
        ix = self._index.book_keeper
        return stats[FUEL_L_PER_100KM], stats[: ix.stop - ix.start]

    def _physical(self, e: np.ndarray, ci: np.ndarray, fuel_window: float,
                  stats: list[float] | None) -> np.ndarray:
        """The observations before normalisation (D, M) at the plant steps ``e`` of the
        episodes of the cycles ``ci`` (arrays (M,)), with SOC 0 and the given window
        statistics."""
        tb = self._tables
        c = EpisodeCycles.of(tb, self._ntab, ci)
        x = np.zeros((self.observation_space.shape[0], e.size))
        ix = self._index
        x[ix.fuel_window] = fuel_window
        if stats is not None:
            x[ix.book_keeper] = np.array(stats)[:, None]
        write_time_fields(x, ix, self._ntab, tb, e, e % c.n, e // c.n, c)
        return x

    def _obs_table_of_episode(self) -> np.ndarray | None:
        """The normalised observations at the plant steps e = 0, d, 2d, ... and E where the
        episode's env steps end (d: decision_steps), with SOC, window fuel consumption and
        Book Keeper statistics 0 (:meth:`_observation` writes those): one row per env step
        of the episode, built by :meth:`_observe`'s code. Built once per cycle; None (every
        observation built per step) if it would be large."""
        ci = self._ci
        if ci not in self._obs_tables:
            d, E = self.settings.decision_steps, self._E
            rows = -(-E // d) + 1
            table = None
            if rows * 4 * self.observation_space.shape[0] <= _OBS_TABLE_MAX:
                e = np.minimum(np.arange(rows) * d, E)
                stats = [0.0] * (self._index.book_keeper.stop - self._index.book_keeper.start)
                table = self._normalise(self._physical(e, np.full(rows, ci), 0.0,
                                                       stats if self._bk.full else None))
            self._obs_tables[ci] = table
        return self._obs_tables[ci]

    # ------------------------------------------------------------------ render
    def render(self) -> Any:
        if self.render_mode is None:
            logger.warn(
                "You are calling render method without specifying any render mode. You can "
                "specify the render_mode at initialization, e.g. "
                'gymnasium.make("hev_gym/PowerManager-v0", render_mode="rgb_array")'
            )
            return None
        from hev_gym.envs.render import render_frame  # lazy: optional module

        return render_frame(self)


# ---------------------------------------------------------------------------- the docstring

DOC_TEMPLATE = """\
Choose the power-management action (EMA, GEN) of a hybrid van driving a cycle.

## Description

A quasi-static, backward-facing plant of the Ford Tourneo Connect van hybridised in one of
the thesis' ten ways (or the conventional van; `config`) follows a driving cycle second by
second (*Design of Smart Controllers for Hybrid Electric Vehicles*, METU; docs/model.md). The
agent plays the thesis' *power manager* (§7.2): every `decision_interval_s` seconds it sets
the electric-motor assistance EMA and the generation rate GEN, which the plant (the thesis'
*HEV commander*) executes for every 1 s plant step until the next decision -- one hour in the
thesis, e.g. `decision_interval_s=3600`. The trace is always followed as far as the
powertrain can: the action decides how the demand is split and how much charge is made, and
thereby fuel and SOC.

## Action Space

`Box(0, 1, (2,), float32)`: `(EMA, GEN)` with the thesis' meaning (§7.3; docs/model.md):

| index | name | meaning |
|---|---|---|
| 0 | EMA | while accelerating, the machines supply this fraction of the demanded wheel power |
| 1 | GEN | while cruising (and at standstill where a machine can charge at idle: the plant's `control.charge_at_idle`), every generating machine (`control.gen_source`) draws this fraction of its rated power from the engine |

With `action_type="power_split"` the action is instead the full machine/engine power split,
`Box(0, 1, (1,), float32)`: the machines' total shaft power at every plant step is this
fraction of the way from the low to the high end of its feasible range at that step and SOC
(`hev_gym.plant.Plant.power_limits`: 0 the most generating -- regenerating while braking,
charging at idle at standstill -- that the machines' envelope, the battery's window and the
engine's full load allow; 1 the most motoring, up to the machines meeting the demand alone
with the engine off), in every phase and without the gating below; the plant shares it among
the machines by a fixed rule (`Plant.apply_power`). The vector env offers it too (actions
`(N, 1)`); `hev_gym.baselines.dp` plans in it (`control="power_split"`).

Two more power-split action types are built for learning agents, each `Box(-1, 1, (1,),
float32)` with its centre a sensible controller (`hev_gym.plant.commands`):

* `action_type="engine_share"`: 0 is the engine alone meeting the demand; below 0 the
  machines generate (-1 the most the step allows), above 0 they assist, linearly up to the
  most motoring at 0.5; from 0.5 on the machines meet the demand alone with the engine off
  where they can (engine off is a quarter of the action space, not a point). While braking,
  everything from -0.5 up regenerates what the battery and the braked axles take; below, the
  regeneration falls to none at -1. At standstill, below 0 charges at idle.
* `action_type="equivalence_factor"`: the agent sets the equivalence factor `s` of an ECMS
  that the env resolves at every plant step: of 41 evenly spaced commands over the feasible
  range and the engine-alone one, the plant applies the one of least `fuel_g + s x
  battery_chemical_j / LHV`. The action maps linearly onto `equivalence_factor_range`
  (default (1.5, 4.5): 0 is s = 3.0, near the constant factors that end the modal cycles
  charge-sustaining for the shipped configurations: C-3 2.7-2.95, P-4 2.2-3.2). With
  `equivalence_factor_feedback=(s0, kp, kp_end)` the action corrects an adaptive ECMS
  instead: 0 is `s = s0 + (kp + kp_end g) (SOC_ref - SOC)` at the step's start (SOC_ref =
  `soc_target` − the SOC a stop from the current speed returns, g rising from 0 to 1 over
  the episode's last 30 %: the `soc-feedback` reward's greedy optimum with those weights,
  `aecms-split-cs`), and -1 / 1 move s by half the range's width times (1 - g) from there,
  inside the range: the action's authority fades over the last 30 %, where the feedback
  alone brings the charge home. An untrained policy starts as that charge-sustaining
  controller.

Braking regenerates whatever the action (unless SOC is at its maximum). Actions outside
[0, 1] are clipped (`info["action_clipped"]`, `info["action"]` is what was applied); NaN or
infinite values and a wrong shape raise `ValueError`. `hev_gym.envs.wrappers.ThesisDiscreteActions`
offers the thesis tables' discrete set (EMA and GEN in 25 % steps, `Discrete(25)`).

## Observation Space

A normalised `float32` `Box`; each field maps its physical range linearly onto its
normalised range. The fields, in order: the core fields (indices 0-6), then the Book Keeper's
driving statistics over the window (`book_keeper=True`, the next 9), then the speed preview
(`preview_s=H`, the next H); the indices below are those with every option on. A field marked
*clipped* is clipped to its bounds when the physical quantity leaves its range (the description
says when); the others always lie inside (a final clip only guards against rounding).

{observation_table}

The window statistics (`fuel_window_l_per_100km` and the `bk_` fields) are ratios of running
sums over the last `fuel_window_s` seconds (`window_mode="exponential"`: discounted with that
time constant; `"block"`: the last completed block, the thesis' "last sampling period"); see
`hev_gym.envs.book_keeper`. They restart with each episode.

## Rewards

The reward is the sum of named terms, each its raw value times a weight of the same name
(`reward_weights={{"fuel": 1.0, ...}}` overrides the defaults); `info["reward_terms"]` holds
every weighted term (they sum to the reward). `reward` chooses the family:

{reward_table}

`"soc-feedback"` is the adaptive ECMS cost as a reward: its step-by-step optimum holds the
charge, where the default's credit for stored energy (1/0.3078 = 3.25 g of fuel per g of
battery energy, more than charging costs at the margin) pays an agent to fill the battery.
The default, `"charge-sustaining"`, makes charge-sustaining fuel minimisation the task: fuel
plus the SOC-equivalent fuel of the battery energy used (summed over an episode, `fuel +
battery` is minus the SOC-corrected fuel, `SOC_CORRECTION_EFFICIENCY` = 0.3078), plus a
penalty for ending more than `soc_band` away from `soc_target` (default: the initial SOC),
plus a penalty for demand the powertrain could not meet. `"thesis-merit"` follows the
thesis' merit function (eq. 6.35) per plant step: normalised fuel saving and charge level,
weighted 0.5/0.5 (Table 6.8; Table 6.9 is 0.7/0.3). The physical metrics in `info` never
depend on the reward.

## Starting State

The cycle is `cycle` (a list: one drawn uniformly with `self.np_random` at each reset), from
its first second; SOC is `soc_init` (a `(low, high)` range: drawn uniformly); the Book
Keeper's statistics are empty. `reset(options={{"cycle": ..., "soc_init": ...}})` overrides
both for that episode only (the next reset without options returns to the arguments).

## Episode End

The driving task has no terminal state:

1. **Truncation**: the episode length is reached -- `repetitions` cycles back to back
   (default one cycle), or `duration_s` seconds of the trace repeated as often as needed.
   The step that reaches it returns `truncated=True` (its decision interval may be cut short:
   the last env step runs the remaining plant steps). Stepping again without `reset()`
   raises `gymnasium.error.ResetNeeded`.
2. **Termination** (only with `terminate_on_soc_limit=True`): SOC reaches a bound of the
   battery's window (`soc_min`, `soc_max`; an episode starting at a bound ends after its first
   plant step).

The plant keeps SOC inside its window by construction. Demand the powertrain cannot meet is
not an episode end: it is reported (`info["unmet_demand_j"]`, `info["trace_missed_s"]`) and
penalised (`violation`).

## Info

Every step: `action` (the applied, clipped action), `action_clipped`, `soc` (after the step),
`fuel_g`, `battery_chemical_j` (+ discharge), `unmet_demand_j` (traction energy not delivered;
`StepResult.unmet_w` x dt summed), `trace_missed_s` (plant seconds the trace was missed,
`StepResult.missed`), `mode` (thesis mode letter code of the last plant step, an index into
`hev_gym.plant.MODE_LETTERS` = "{mode_letters}"), `time_s` (episode time), `reward_terms`.
At reset: `cycle` (name), `soc`. At the episode's end also `episode_metrics`: `fuel_g`,
`fuel_l_per_100km`, `soc_corrected_fuel_g`, `soc_corrected_fuel_l_per_100km`,
`soc_correction_efficiency`, `soc_init`, `soc_final`, `delta_soc`, `charge_sustaining`,
`charge_sustaining_tolerance`, `battery_chemical_j`, `unmet_demand_j`, `trace_missed_s`,
`distance_km`, `duration_s`, `reward` (the episode's return) and `reward_terms` (each term's
sum). Per-distance figures are NaN for an episode without distance.

## Arguments

```python
>>> import gymnasium as gym
>>> import hev_gym
>>> env = gym.make("hev_gym/PowerManager-v0", config="C-3", em_kw=16, cycle="NEDC")
>>> obs, info = env.reset(seed=0)

```

| argument | default | description |
|---|---|---|
| `config` | `{config!r}` | powertrain: a name (`hev_gym.list_configs()`), a TOML path or a `PowertrainSpec` |
| `em_kw` | `{em_kw!r}` | machine rating [kW] |
| `cycle` | `{cycle!r}` | a shipped cycle name (`hev_gym.list_cycles()`), a CSV path, a `Cycle`, or a list of these (one drawn per episode) |
| `soc_init` | `{soc_init!r}` | initial SOC, or a `(low, high)` range drawn per episode; inside the battery's window |
| `decision_interval_s` | `{decision_interval_s!r}` | plant seconds per env step (same action); whole seconds >= 1 |
| `repetitions` | `{repetitions!r}` | episode = this many cycles back to back (None: 1) |
| `duration_s` | `{duration_s!r}` | episode = this many seconds of the repeated trace (instead of `repetitions`) |
| `reward` | `{reward!r}` | reward family: {reward_names} |
| `reward_weights` | `{reward_weights!r}` | weights overriding the family's defaults, by term name |
| `soc_target` | `{soc_target!r}` | SOC target of the `soc` term (None: the episode's initial SOC) |
| `soc_band` | `{soc_band!r}` | no `soc` penalty within this distance of the target |
| `charge_sustaining_tolerance` | `{charge_sustaining_tolerance!r}` | \\|ΔSOC\\| up to this counts as charge-sustaining in the metrics |
| `fuel_window_s` | `{fuel_window_s!r}` | the Book Keeper's window [s] |
| `window_mode` | `{window_mode!r}` | `"exponential"` or `"block"` |
| `book_keeper` | `{book_keeper!r}` | observe the Book Keeper's driving statistics |
| `preview_s` | `{preview_s!r}` | observe the trace's speed this many seconds ahead (H) |
| `terminate_on_soc_limit` | `{terminate_on_soc_limit!r}` | terminate when SOC reaches its window's bounds |
| `params` | `{params!r}` | plant parameters: a `PlantParams`, a dict of sections or a TOML path |
| `engine` | `{engine!r}` | engine model (default: the calibrated 1.8 L diesel) |
| `render_mode` | `{render_mode!r}` | None, "rgb_array" or "human" (`render()` draws with `hev_gym.envs.render`) |
| `action_type` | `{action_type!r}` | `"ema_gen"` (EMA, GEN), `"power_split"` (the machine power fraction), `"engine_share"` or `"equivalence_factor"` (see Action Space) |
| `equivalence_factor_range` | `{equivalence_factor_range!r}` | the equivalence factors of the `"equivalence_factor"` action's -1 and 1 |
| `equivalence_factor_feedback` | `{equivalence_factor_feedback!r}` | (s0, kp, kp_end): the `"equivalence_factor"` action corrects this adaptive ECMS (see Action Space); None: it sets s alone |
| `stop_decel_mps2` | `{stop_decel_mps2!r}` | the deceleration [m/s²] of the reference stop over which R(v), the SOC a stop from v returns, is measured (the `soc-feedback` reward's and the feedback's SOC_ref); None: `hev_gym.envs.common.REFERENCE_STOP_DECEL_MPS2` |

Invalid arguments raise `hev_gym.errors.ParameterError` (a `ValueError`) naming what was
wrong and what is valid.

## Vectorized environment

`gymnasium.make_vec("hev_gym/PowerManager-v0", num_envs=N,
vectorization_mode="vector_entry_point")` returns `hev_gym.envs.vector.PowerManagerVectorEnv`:
all N sub-envs in one plant call per plant step, next-step autoreset, identical to N single
envs seeded `seed, seed + 1, ...`.

## Version History

* v0: Initial version; the `engine_share` and `equivalence_factor` action types and the
  `soc-feedback` reward were added later (the defaults and every earlier option unchanged).
"""  # noqa: E501 (Markdown table rows)


def _docstring() -> str:
    doc_fields = observation_fields(book_keeper=True, preview_s=1)
    return DOC_TEMPLATE.format(
        observation_table=render_observation_table(doc_fields, preview_label=DOC_PREVIEW_LABEL),
        reward_table=render_reward_table(),
        reward_names=", ".join(f'`"{k}"`' for k in REWARD_FAMILIES),
        mode_letters=MODE_LETTERS,
        **DEFAULTS,
    )


PowerManagerEnv.__doc__ = _docstring()
