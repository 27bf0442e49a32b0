"""``hev_gym/PowerManager-v0``: choose (EMA, GEN) for a hybrid van driving a cycle.

The env is a thin shell over :class:`hev_gym.plant.stepper.CycleStepper`: it reads the cycle,
calls the plant once per plant step and assembles observation, reward and info. Its docstring
(the specification) is built at import, so that the observation and reward tables are the
ones the code uses.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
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
    NormalisedTables,
    episode_metrics,
    init_common,
    parse_options,
)
from hev_gym.envs.observation import (
    DOC_PREVIEW_LABEL,
    observation_fields,
    render_observation_table,
)
from hev_gym.envs.reward import REWARD_FAMILIES, render_reward_table
from hev_gym.plant.core import MODE_LETTERS, STANDSTILL
from hev_gym.plant.scalar import ScalarStepper

__all__ = ["ACTION_SHAPE", "DOC_TEMPLATE", "PowerManagerEnv"]

_N_CORE = 7  # core observation fields (observation.CORE_FIELDS)
_N_BK = 9  # Book Keeper fields (observation.BOOK_KEEPER_FIELDS)
_FUEL_WINDOW = 4  # index of the core field fuel_window_l_per_100km
_FLOAT32 = np.dtype(np.float32)
#: the largest observation table (_obs_table_of_episode) built per cycle [bytes] (4 MB: about
#: 29,000 rows of 7 fields, built in about 45 ms); longer episodes build every observation
#: per step
_OBS_TABLE_MAX = 1 << 22
_ARRAY_OBJECT_BYTES = 112  # the size of a row's view object (sys.getsizeof), on 64 bits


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
        self._weights = self.reward_family.weights
        self._bk = ScalarBookKeeper(s.fuel_window_s, s.window_mode, s.dt_s,
                                    s.params.fuel.density_g_per_l, statistics=s.book_keeper)
        self._preview_j = np.arange(1, s.preview_s + 1)
        # settings read by every step, as attributes (fewer lookups on the hot path)
        self._decision_steps = s.decision_steps
        self._dt = s.dt_s
        self._full_bk = s.book_keeper
        self._preview = s.preview_s > 0
        self._terminate_on_soc_limit = s.terminate_on_soc_limit
        # the action is a power command (one value, checked and clipped as EMA is)
        self._split = s.action.command_mode is not None
        self._step_reward = self.reward_family.step_reward
        self._kinetic = self.reward_family.kinetic_reference
        self._needs_reset = True
        self._render_history = None
        # the observation: per cycle, a table of the fields that depend on the time only
        # (_obs_table_of_episode); the others' normalisation, for _observe
        self._obs_tables: dict[int, list[np.ndarray] | None] = {}
        norm = self._normalise
        self._soc_affine = norm.affine(norm.start("soc"))
        self._fuel_affine = norm.affine(norm.start("fuel_window_l_per_100km"))
        self._bk_affine = [norm.affine(_N_CORE + i) for i in range(_N_BK)] if s.book_keeper else []
        self._init_episode(0, s.soc_init[0])

    # ------------------------------------------------------------------ plant
    def _build_plant(self) -> None:
        """The stepper over every known cycle, its scalar fast path, the normalised tables."""
        self._stepper = self.settings.make_stepper(self._tables.cycles, 1)
        # one vehicle: the scalar fast path (proved equal to the batched step in
        # tests/test_plant_scalar.py)
        self._fast = ScalarStepper(self._stepper)
        self._ntab = nt = NormalisedTables.build(
            self._normalise, self._tables, self.settings.preview_s > 0
        )
        # the tables a step reads, as Python lists: indexing a list is several times
        # cheaper than ndarray.item, and gives the same floats
        tb = self._tables
        self._lists = SimpleNamespace(
            speed=nt.speed.tolist(),
            accel=nt.accel.tolist(),
            wheel=nt.wheel.tolist(),
            cum_dist=tb.cum_dist.tolist(),
            bk_rows=tb.bk_rows.tolist(),
            bk_dist=tb.bk_rows[:, DIST].tolist(),
        )
        # the compiled plant step, called without a wrapper on the hot path: (kin, par, row,
        # soc, EMA or the power-split fraction, GEN) -> the fields of ScalarStep
        # (only this action type's entry point is read: each compiles when first read)
        f = self._fast
        step_fn = {"ema_gen": "step_fn", "power_split": "split_fn",
                   "engine_share": "share_fn", "equivalence_factor": "ecms_fn"}
        self._plant = (
            getattr(f, step_fn[self.settings.action_type]), f.kin, f.par, f.row_of_sample,
            f.offset,
        )

    def __getstate__(self) -> dict[str, Any]:
        # the stepper is rebuilt on unpickling (it is derived from the settings and cycles)
        state = self.__dict__.copy()
        for derived in ("_stepper", "_fast", "_plant", "_lists", "_obs_tables", "_obs_table"):
            del state[derived]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._build_plant()
        self._obs_tables = {}
        self._obs_table = self._obs_table_of_episode()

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
        self._n = int(tb.n[ci])
        self._off = int(tb.off[ci])
        self._E = int(tb.episode_steps[ci])
        self._episode = (self._n, self._off, self._E, ci)  # what step() reads, in one
        self._ep_dist = float(tb.episode_dist[ci])
        self._cycle_dist = float(tb.dist[ci])
        self._final_speed = float(self._ntab.final_speed[ci])
        self._e = 0
        self._soc = soc0
        self._soc0 = soc0
        target = self.settings.soc_target
        self._soc_target = soc0 if target is None else target
        self._fuel_g = 0.0
        self._battery_j = 0.0
        self._unmet_j = 0.0
        self._missed = 0
        self._term_sums = [0.0] * len(self._weights)
        self._return = 0.0
        self._bk.reset()
        self._obs_table = self._obs_table_of_episode()

    # ------------------------------------------------------------------ step
    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise ResetNeeded(
                "the episode has ended (or never started): call reset() before step()"
            )
        split = self._split
        if split:
            action = self._command_as_pair(as_real_array(action), action)
        # the action's float32 copy for the info, if it is the caller's float32 array
        # within the bounds (a copy: never the caller's array); else built from (ema, gen)
        applied = None
        if type(action) is np.ndarray and action.dtype is _FLOAT32 and (
            action.shape == ACTION_SHAPE
        ):  # the usual case (the action space's samples): tolist() gives the floats
            # np.asarray(..., float64) would
            ema, gen = action.tolist()
            applied = action
        elif type(action) is np.ndarray and action.shape == ACTION_SHAPE and (
            action.dtype.kind == "f"
        ):
            ema, gen = action.tolist()
        else:
            a = as_real_array(action)
            if a.shape != ACTION_SHAPE:
                raise ValueError(
                    f"action must have shape {ACTION_SHAPE} (EMA, GEN), got shape {a.shape}"
                )
            ema, gen = a.tolist()
        if 0.0 <= ema <= 1.0 and 0.0 <= gen <= 1.0:  # (NaN fails it too)
            clipped = False
        else:
            if not (math.isfinite(ema) and math.isfinite(gen)):
                raise ValueError(f"action must be finite (EMA, GEN in [0, 1]), got {action!r}")
            clipped = True
            applied = None
            ema = min(max(ema, 0.0), 1.0)
            gen = min(max(gen, 0.0), 1.0)
        e = e0 = self._e
        n, off, E, ci = self._episode  # (one attribute for four)
        if split:  # the command's value in [0, 1] as the plant step takes it
            unit = ema
            if self.settings.equivalence_factor_feedback is None:
                ema = self.settings.action.command(unit, self.settings)
            else:
                ema = float(self.settings.feedback_command(
                    unit, self._soc, self._soc_target, self._tables.speed.item(off + e % n),
                    (E - e) / E))
        d = self._decision_steps
        stop = e + d  # the plant steps of this env step: e ... stop - 1
        if stop > E:
            stop = E
        soc = self._soc
        bk = self._bk
        lists = self._lists
        full_bk = self._full_bk
        bk_rows = lists.bk_rows
        bk_dist = lists.bk_dist
        plant_step, kin, par, row_of_sample, offset = self._plant
        first_row = offset[ci]  # (the table row of sample t is row_of_sample[first_row + t])
        dt = self._dt
        history = self._render_history if self.render_mode is not None else None
        at_limit = self.settings.soc_at_limit if self._terminate_on_soc_limit else None
        fuel = battery = unmet = soc_sum = 0.0
        missed = 0
        terminated = False
        while e < stop:
            t = e % n
            (
                soc, f, phase, mode, _engine_on, _wheel_w, unmet_w, miss, _battery_w,
                battery_j, _regenerated_j, friction_j, gear, engine_w,
            ) = plant_step(kin, par, row_of_sample[first_row + t], soc, ema, gen)
            fuel += f
            battery += battery_j
            unmet += unmet_w * dt
            missed += miss
            soc_sum += soc
            if full_bk:
                bk.update(bk_rows[off + t], f, gear, phase != STANDSTILL)
            else:
                fuel_window = bk.update_fuel(bk_dist[off + t], f)
            e += 1
            if history is not None:
                history.record(
                    e * dt, self._tables.speed.item(off + t + 1), soc,
                    engine_w, sum(self._fast.machine_w.tolist()), friction_j / dt,
                )
            if at_limit is not None and at_limit(soc):
                terminated = True
                break
        # (mode: of the last plant step; there is at least one, e < E on entry)
        steps = e - e0
        self._e = e
        self._soc = soc
        truncated = e >= E and not terminated
        done = terminated or truncated

        target = self._soc_target
        if self._kinetic:  # the reward's reference counts the charge the motion returns
            target = target - self.reward_family.reference_offset(
                self._tables.speed.item(off + e % n))
        reward, terms = self._step_reward(
            self._term_sums, fuel, battery, unmet, soc_sum, steps, soc, target, done,
            (E - e) / E,
        )
        self._return += reward
        self._fuel_g += fuel
        self._battery_j += battery
        self._unmet_j += unmet
        self._missed += missed

        info: dict[str, Any] = {
            "action": applied.copy() if applied is not None
            else np.array((self.settings.action.action(unit),) if split else (ema, gen),
                          dtype=np.float32),
            "action_clipped": clipped,
            "soc": soc,
            "fuel_g": fuel,
            "battery_chemical_j": battery,
            "unmet_demand_j": unmet,
            "trace_missed_s": missed * dt,
            "mode": mode,
            "time_s": e * dt,
            "reward_terms": terms,
        }
        if done:
            self._needs_reset = True
            info["episode_metrics"] = self._metrics()
        rows = self._obs_table
        if rows is None or terminated:  # (a termination may stop off the table's grid)
            return self._observe(), reward, terminated, truncated, info
        # the observation: the fields that depend on e only from the episode's table (one row
        # copy instead of building, normalising and converting the list as _observe does);
        # the others normalised here as Normaliser.one does (Normaliser.affine)
        obs = rows[-(-e // d)].copy()  # (the row of e = ceil(e / d): e = 0, d, 2d, ... or E)
        a, b, lo, hi = self._soc_affine
        v = soc * a + b
        obs[0] = lo if v < lo else hi if v > hi else v
        if full_bk:
            self._write_statistics(obs)
        else:
            a, b, lo, hi = self._fuel_affine
            v = fuel_window * a + b  # (the Book Keeper's last update returned it)
            obs[_FUEL_WINDOW] = lo if v < lo else hi if v > hi else v
        return obs, reward, terminated, truncated, info

    # --- power-command action types (power_split, engine_share, equivalence_factor) ------
    def _command_as_pair(self, a: np.ndarray, action: Any) -> np.ndarray:
        """A power-command action, checked, as (u, 0) with u its value in [0, 1]
        (``ActionType.unit``): ``step`` then clips and reports it as it does EMA."""
        t = self.settings.action
        if a.shape != t.shape:
            raise ValueError(
                f"action must have shape {t.shape} ({t.meaning}, action_type={t.name!r}), "
                f"got shape {a.shape}"
            )
        if not math.isfinite(float(a[0])):
            raise ValueError(
                f"action must be finite (in [{t.low:g}, {t.high:g}]), got {action!r}"
            )
        return np.array((t.unit(a[0]), 0.0))

    def _metrics(self) -> dict[str, Any]:
        s = self.settings
        return episode_metrics(
            params=s.params,
            tolerance=s.charge_sustaining_tolerance,
            fuel_g=self._fuel_g,
            battery_j=self._battery_j,
            unmet_j=self._unmet_j,
            missed_steps=self._missed,
            soc_init=self._soc0,
            soc_final=self._soc,
            distance_m=self._covered_m(),
            duration_s=self._e * s.dt_s,
            dt_s=s.dt_s,
            episode_return=self._return,
            reward_terms=dict(zip(self.reward_terms, self._term_sums, strict=True)),
        )

    def _covered_m(self) -> float:
        e, n = self._e, self._n
        return (e // n) * self._cycle_dist + self._lists.cum_dist[self._off + e % n]

    # ------------------------------------------------------------------ observation
    def _observe(self) -> np.ndarray:
        """The observation, built and normalised field by field (at reset, and where step()
        has no table row: see there)."""
        if self._full_bk:
            stats = self._bk.statistics()
            x = self._physical(self._e, self._soc, stats[FUEL_L_PER_100KM], stats)
        else:
            x = self._physical(self._e, self._soc, self._bk.fuel_l_per_100km(), None)
        return self._normalise.one(x)

    def _write_statistics(self, obs: np.ndarray) -> None:
        """The window's fuel consumption and the Book Keeper's statistics into ``obs``,
        normalised as Normaliser.one does (``book_keeper=True``)."""
        stats = self._bk.statistics()
        a, b, lo, hi = self._fuel_affine
        v = stats[FUEL_L_PER_100KM] * a + b
        obs[_FUEL_WINDOW] = lo if v < lo else hi if v > hi else v
        normalised = []
        for x, (a, b, lo, hi) in zip(stats[:_N_BK], self._bk_affine, strict=True):
            v = x * a + b
            normalised.append(lo if v < lo else hi if v > hi else v)
        obs[_N_CORE : _N_CORE + _N_BK] = normalised

    def _physical(self, e: int, soc: float, fuel_window: float, stats: Any) -> list[float]:
        """The observation before normalisation at plant step ``e`` of the episode, with the
        given SOC, window fuel consumption and Book Keeper statistics (with
        ``book_keeper``)."""
        lists = self._lists
        n, off, E, _ = self._episode
        k = off + e % n
        ep = self._ep_dist
        if ep > 0.0:  # (_covered_m, inline)
            left = (ep - ((e // n) * self._cycle_dist + lists.cum_dist[k])) / ep
        else:
            left = 0.0
        if e < E:
            x = [soc, lists.speed[k], lists.accel[k], lists.wheel[k], fuel_window,
                 (E - e) / E, left]
        else:  # no upcoming step: the final speed, no acceleration, no demand
            nt = self._ntab
            x = [soc, self._final_speed, nt.end_accel, nt.end_wheel, fuel_window,
                 (E - e) / E, left]
        if self._full_bk:
            x += stats[:_N_BK]
        if self._preview:
            j = self._preview_j
            ahead = e + j
            x += (self._ntab.preview[(ahead - 1) % n + 1 + off] * (ahead <= E)).tolist()
        return x

    def _obs_table_of_episode(self) -> list[np.ndarray] | None:
        """The normalised observations at the plant steps e = 0, d, 2d, ... and E where the
        episode's env steps end (d: decision_steps), with SOC, window fuel consumption and
        Book Keeper statistics 0 (``_observe`` writes those): one row per env step of the
        episode, the same values as :meth:`_physical` and ``Normaliser.one`` give. Built once
        per cycle; None (every observation built per step) if it would be large."""
        ci = self._ci
        if ci not in self._obs_tables:
            d, E = self._decision_steps, self._E
            rows = -(-E // d) + 1
            table = None
            row_bytes = 4 * self.observation_space.shape[0] + _ARRAY_OBJECT_BYTES
            if rows * row_bytes <= _OBS_TABLE_MAX:
                zeros = [0.0] * _N_BK if self._full_bk else None
                one = self._normalise.one
                # a list of the 2-D array's rows (views): indexing a list and copying a view
                # is cheaper than making the view at every step
                table = list(np.array([
                    one(self._physical(min(j * d, E), 0.0, 0.0, zeros)) for j in range(rows)
                ]))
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
| 1 | GEN | while cruising (and at standstill where a machine can charge at idle), every generating machine draws this fraction of its rated power from the engine |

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

Invalid arguments raise `ValueError` naming what was wrong and what is valid.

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
