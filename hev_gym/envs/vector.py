"""The native vector env of ``hev_gym/PowerManager-v0``: N sub-envs, one plant call per step.

``gymnasium.make_vec("hev_gym/PowerManager-v0", num_envs=N,
vectorization_mode="vector_entry_point")`` returns a :class:`PowerManagerVectorEnv`. It
steps all N sub-envs with one :meth:`CycleStepper.step <hev_gym.plant.stepper.CycleStepper.step>`
call over ``num_vehicles=N`` per plant step; everything else is numpy over the batch (the only
Python loop is over the sub-envs that reset *and* need random draws -- several cycles or a
``soc_init`` range).

Semantics are those of N :class:`~hev_gym.envs.power_manager.PowerManagerEnv` in a
``gymnasium.vector.SyncVectorEnv`` -- observations, rewards, terminations, truncations and
infos are identical (the tests check it):

* **autoreset** ``AutoresetMode.NEXT_STEP`` (Gymnasium 1.x default): after a sub-env ends, the
  next :meth:`step` resets it (its action is ignored) and returns its first observation with
  reward 0 and terminated/truncated False, and its reset info;
* **seeds**: ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i`` (a list gives each its own
  seed; None leaves them random); each sub-env draws its cycles and initial SOCs from its own
  generator, at every (auto)reset, exactly as a single env does;
* **info**: a dict of arrays of shape (N,) (nested for ``reward_terms`` and
  ``episode_metrics``), each with its ``_key`` mask of the sub-envs that report it;
* ``reset(options=...)`` takes the single env's options for every sub-env reset, and
  ``options["reset_mask"]`` (bool array (N,)) resets only those sub-envs.

Sub-envs may drive different cycles (drawn from the ``cycle`` list); a decision interval
longer than one plant step runs that many plant calls, masking the sub-envs whose episode
ended inside it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, NamedTuple

import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hev_gym.envs.actions import as_real_array, one_line
from hev_gym.envs.book_keeper import FUEL_L_PER_100KM, BookKeeper
from hev_gym.envs.common import (
    ACTION_SHAPE,
    RENDER_MODES,
    EnvSettings,
    NormalisedTables,
    episode_metrics,
    init_common,
    parse_options,
)
from hev_gym.envs.reward import IntervalSums
from hev_gym.plant.core import STANDSTILL

__all__ = ["PowerManagerVectorEnv"]

_N_CORE = 7
_N_BK = 9
_FUEL_WINDOW = 4  # index of the core field fuel_window_l_per_100km
#: the largest observation table (_build_obs_table) [bytes]: 8 MB, about 300,000 rows of 7
#: fields; beyond, every observation is built per step
_OBS_TABLE_MAX = 1 << 23


class _Cycles(NamedTuple):
    """Per sub-env (or per observation-table row) copies of its cycle's table entries."""

    n: np.ndarray
    off: np.ndarray
    E: np.ndarray
    ep_dist: np.ndarray
    cycle_dist: np.ndarray
    final_speed: np.ndarray
    has_dist: np.ndarray
    all_have_dist: bool


def check_action(action: Any) -> np.ndarray:
    """``action`` as a float64 array of shape ``(..., 2)``; NaN, infinite values or a wrong
    last dimension raise ``ValueError``. Not clipped."""
    a = as_real_array(action)
    if a.shape[-1:] != ACTION_SHAPE:
        raise ValueError(
            f"action must have shape {ACTION_SHAPE} (EMA, GEN), got shape {a.shape}"
        )
    if not np.isfinite(a).all():
        raise ValueError(f"action must be finite (EMA, GEN in [0, 1]), got {one_line(action)}")
    return a


#: the most sub-envs of one vector env (2**20: about a GB of state; the benchmarks run 4096)
MAX_NUM_ENVS = 1 << 20


class PowerManagerVectorEnv(VectorEnv):
    """N sub-envs of :class:`~hev_gym.envs.power_manager.PowerManagerEnv` in one batch.

    :param num_envs: N.
    :param kwargs: the single env's arguments (shared by every sub-env).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": list(RENDER_MODES),
        "render_fps": 30,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(self, num_envs: int = 1, **kwargs: Any) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or not (
            1 <= num_envs <= MAX_NUM_ENVS
        ):
            raise ValueError(f"num_envs must be a whole number >= 1 and at most "
                             f"{MAX_NUM_ENVS:,} (each sub-env holds state of its own), got "
                             f"{num_envs!r}")
        self.num_envs = int(num_envs)
        self.settings: EnvSettings
        self.single_observation_space, self.single_action_space = init_common(self, kwargs)
        s = self.settings
        # the action is a power command (one value per sub-env, checked and clipped as EMA)
        self._split = s.action.command_mode is not None
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        n = self.num_envs
        self._bk = BookKeeper(n, s.fuel_window_s, s.window_mode, s.dt_s,
                              s.params.fuel.density_g_per_l, statistics=s.book_keeper)
        self._trace_rows = np.empty((n, len(self._bk.columns)))  # each plant step's, for it
        self._preview_j = np.arange(1, s.preview_s + 1)[:, None]
        self._build_plant()
        self.reward_family = s.make_reward(self._stepper.plant.engine)
        self.reward_terms = self.reward_family.terms
        self._x = np.zeros((self.single_observation_space.shape[0], n))  # physical, (D, N)
        self._rngs: list[np.random.Generator | None] = [None] * n
        # per sub-env episode state
        self._ci = np.zeros(n, dtype=np.int64)
        self._e = np.zeros(n, dtype=np.int64)  # plant steps into the episode
        self._t = np.zeros(n, dtype=np.int64)  # the next step's sample in its cycle (e % n)
        self._rep = np.zeros(n, dtype=np.int64)  # completed cycle repetitions (e // n)
        self._soc = np.zeros(n)
        self._soc0 = np.zeros(n)
        self._soc_target = np.zeros(n)
        self._fuel_g = np.zeros(n)
        self._battery_j = np.zeros(n)
        self._unmet_j = np.zeros(n)
        self._missed = np.zeros(n, dtype=np.int64)
        self._term_sums = np.zeros((len(self.reward_terms), n))
        self._return = np.zeros(n)
        self._autoreset = np.zeros(n, dtype=bool)
        self._needs_reset = True
        self._gather_cycle_data()

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        del state["_stepper"], state["_obs_table"]  # (rebuilt on unpickling)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._build_plant()

    def _build_plant(self) -> None:
        """The stepper over every known cycle (for all sub-envs), the normalised tables and
        the Book Keeper's columns of the trace increments."""
        self._stepper = self.settings.make_stepper(self._tables.cycles, self.num_envs)
        self._ntab = NormalisedTables.build(
            self._normalise, self._tables, self.settings.preview_s > 0
        )
        self._bk_rows = np.ascontiguousarray(self._tables.bk_rows[:, list(self._bk.columns)])
        self._build_obs_table()

    def _build_obs_table(self) -> None:
        """The normalised observation at every plant step e = 0 ... E of every known cycle's
        episode with SOC, window fuel consumption and Book Keeper statistics 0 (``_observe``
        writes those), rows ``_obs_first[c] + e``: the fields that depend on the time only,
        built by the code that builds them per step (``_time_fields``, the Normaliser), so the
        same values. None if it would be large (every observation is then built per step)."""
        tb = self._tables
        rows = tb.episode_steps + 1
        self._obs_first = np.concatenate(([0], np.cumsum(rows)[:-1]))
        dim = self.single_observation_space.shape[0]
        if int(rows.sum()) * dim * 4 > _OBS_TABLE_MAX:
            self._obs_table = None
            return
        ci = np.repeat(np.arange(len(tb.cycles)), rows)
        e = np.arange(ci.size) - self._obs_first[ci]
        c = self._cycles_of(ci)
        x = np.zeros((dim, ci.size))
        self._time_fields(x, e, e % c.n, e // c.n, c)
        # each row one opaque item (np.take gathers items of this size several times faster
        # than the rows of a 2-D float32 array)
        self._obs_table = self._normalise(x).view(np.dtype((np.void, 4 * dim))).ravel()

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        n = self.num_envs
        super().reset(seed=seed if isinstance(seed, (int, np.integer)) else None)
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(
                    f"seed: a list of seeds must have num_envs={n} entries, got {len(seeds)}"
                )
        mask = np.ones(n, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({n},) with at least "
                    f"one True, got {options['reset_mask']!r}"
                )
        cycles, soc_range = parse_options(options, self.settings, vector=True)
        idx = np.flatnonzero(mask)
        for i in idx:
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i] = seeding.np_random(seeds[i])[0]
        infos = self._reset_envs(idx, cycles, soc_range)
        self._autoreset[idx] = False
        self._needs_reset = False
        return self._observe(), infos

    def _reset_envs(self, idx: np.ndarray, cycles=None, soc_range=None) -> dict[str, Any]:
        """Start new episodes in the sub-envs ``idx``; returns their reset infos."""
        s = self.settings
        cycles = s.cycles if cycles is None else cycles
        lo, hi = s.soc_init if soc_range is None else soc_range
        known = len(self._tables.cycles)
        table_index = np.array([self._tables.index_of(c) for c in cycles], dtype=np.int64)
        if len(self._tables.cycles) != known:  # new cycles: the stepper must know them
            self._build_plant()
        if len(cycles) > 1 or hi > lo:
            pick = np.zeros(idx.size, dtype=np.int64)
            soc0 = np.full(idx.size, lo)
            for j, i in enumerate(idx):  # each sub-env draws from its own generator
                rng = self._rngs[i]
                if rng is None:
                    rng = self._rngs[i] = seeding.np_random(None)[0]
                if len(cycles) > 1:
                    pick[j] = rng.integers(len(cycles))
                if hi > lo:
                    soc0[j] = rng.uniform(lo, hi)
            self._ci[idx] = table_index[pick]
        else:
            self._ci[idx] = table_index[0]
            soc0 = np.full(idx.size, lo)
        self._e[idx] = 0
        self._t[idx] = 0
        self._rep[idx] = 0
        self._soc[idx] = soc0
        self._soc0[idx] = soc0
        self._soc_target[idx] = soc0 if s.soc_target is None else s.soc_target
        self._fuel_g[idx] = 0.0
        self._battery_j[idx] = 0.0
        self._unmet_j[idx] = 0.0
        self._missed[idx] = 0
        self._term_sums[:, idx] = 0.0
        self._return[idx] = 0.0
        self._bk.reset(idx)
        self._gather_cycle_data()
        n = self.num_envs
        names = np.full(n, None, dtype=object)
        names[idx] = [self._tables.names[c] for c in self._ci[idx]]
        soc_info = np.zeros(n)
        soc_info[idx] = soc0
        mask = np.zeros(n, dtype=bool)
        mask[idx] = True
        return {"cycle": names, "_cycle": mask, "soc": soc_info, "_soc": mask.copy()}

    def _gather_cycle_data(self) -> None:
        """Per sub-env copies of its cycle's table entries (after a change of cycle)."""
        self._cycles = c = self._cycles_of(self._ci)
        self._n, self._off, self._E, self._cycle_dist = c.n, c.off, c.E, c.cycle_dist
        self._obs_row0 = self._obs_first[self._ci]  # (the observation table's rows)

    def _cycles_of(self, ci: np.ndarray) -> _Cycles:
        tb = self._tables
        ep_dist = tb.episode_dist[ci]
        has_dist = ep_dist > 0.0
        return _Cycles(
            n=tb.n[ci], off=tb.off[ci], E=tb.episode_steps[ci], ep_dist=ep_dist,
            cycle_dist=tb.dist[ci], final_speed=self._ntab.final_speed[ci],
            has_dist=has_dist, all_have_dist=bool(has_dist.all()),
        )

    # ------------------------------------------------------------------ step
    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._needs_reset:
            raise ResetNeeded("call reset() before step()")
        n = self.num_envs
        a = actions if isinstance(actions, np.ndarray) else as_real_array(actions, "actions")
        split = self._split
        kind = self.settings.action
        if split:  # (u,) per sub-env (ActionType.unit), checked and clipped like EMA, GEN 0
            if a.shape != (n, *kind.shape):
                raise ValueError(
                    f"actions must have shape ({n}, 1) (one {kind.meaning[4:]} per "
                    f"sub-env, action_type={kind.name!r}), got {a.shape}"
                )
            a = np.concatenate([kind.unit(as_real_array(a, "actions")), np.zeros((n, 1))],
                               axis=1)
        if a.shape != (n, *ACTION_SHAPE):
            raise ValueError(
                f"actions must have shape ({n}, 2) (one (EMA, GEN) per sub-env), got {a.shape}"
            )
        # the range test on the caller's array (float32 from the action space: half the
        # bytes), the float64 copy after it (float32 -> float64 is exact)
        if a.dtype.kind == "f" and 0.0 <= a.min() and a.max() <= 1.0:  # (NaN fails it too)
            clipped = np.zeros(n, dtype=bool)
            # the applied action, as the info reports it (a copy: never the caller's array)
            action_info = a.astype(np.float32)
            ema, gen = a.T.astype(np.float64, order="C")  # (one pass; contiguous rows)
        else:
            a = check_action(a)
            c = np.clip(a, 0.0, 1.0)
            clipped = (c != a).any(axis=1)
            action_info = c.astype(np.float32)
            ema, gen = c.T.copy()
        e, t, rep, soc = self._e, self._t, self._rep, self._soc
        command = ema
        if split:  # the command's value as the plant step takes it; the info in agent units
            if self.settings.equivalence_factor_feedback is None:
                command = kind.command(ema, self.settings)
            else:
                command = self.settings.feedback_command(
                    ema, soc, self._soc_target, self._tables.speed[self._off + t],
                    (self._E - e) / self._E)
            action_info = kind.action(ema)[:, None].astype(np.float32)

        s = self.settings
        auto = self._autoreset
        any_auto = bool(auto.any())
        stepped = ~auto

        # The first plant step runs for every sub-env, those that ended last step too: their
        # results are discarded and they are reset below (cheaper than masking every sum).
        rows = self._bk_rows
        bk = self._bk
        terminated = np.zeros(n, dtype=bool)
        for j in range(s.decision_steps):
            if j == 0:
                live = None  # no masking
            else:
                live = stepped & (e < self._E) & ~terminated
                if not live.any():
                    break
            r = self._stepper.step_lean(self._ci, t, soc, command, None if split else gen,
                                        kind.command_mode)
            driving = r.phase != STANDSTILL if bk.full else None  # (gear changes only)
            # (into a buffer: the Book Keeper adds them at once; mode="clip": the indices are
            # in range, and "raise" with out= would copy through a temporary)
            trace_rows = np.take(rows, self._off + t, axis=0, out=self._trace_rows, mode="clip")
            if live is None:
                soc[:] = r.soc_next
                # (the step's arrays are fresh and used nowhere else: no copies)
                fuel = r.fuel_g
                battery = r.battery_chemical_j
                unmet = r.unmet_demand_j
                # a sum over the plant steps, or zeroed below for the sub-envs that reset: a
                # copy; else the plant's array, and SOC itself (read only)
                several = s.decision_steps > 1 or any_auto
                missed = r.missed.astype(np.int64) if several else r.missed
                soc_sum = soc.copy() if several else soc
                steps = 1
                mode = r.mode
                e += 1
                t += 1
                bk.update(trace_rows, r.fuel_g, r.gear, driving)
            else:
                np.copyto(soc, r.soc_next, where=live)
                fuel += np.where(live, r.fuel_g, 0.0)
                battery += np.where(live, r.battery_chemical_j, 0.0)
                unmet += np.where(live, r.unmet_demand_j, 0.0)
                missed += r.missed & live
                soc_sum += np.where(live, soc, 0.0)
                steps = steps + live
                e += live
                t += live
                np.copyto(mode, r.mode, where=live)
                bk.update(trace_rows, r.fuel_g, r.gear, driving, mask=live)
            wrapped = t == self._n  # the cycle repeats: the next step is its first
            if wrapped.any():
                t[wrapped] = 0
                rep += wrapped
            if s.terminate_on_soc_limit:
                terminated |= s.soc_at_limit(soc) & (stepped if live is None else live)
        truncated = e >= self._E
        if any_auto:
            truncated &= stepped
        if s.terminate_on_soc_limit:
            truncated &= ~terminated
        done = terminated | truncated
        if any_auto:  # the sub-envs that reset take no step: nothing of theirs counts
            for x in (fuel, battery, unmet, soc_sum, missed, mode):
                x[auto] = 0
            steps = np.where(auto, 0, steps)

        target = self._soc_target
        if self.reward_family.kinetic_reference:  # as the single env: the charge the
            # motion still returns counts as held
            target = target - self.reward_family.reference_offset(
                self._tables.speed[self._off + t])
        weighted = self.reward_family.weighted_terms(
            IntervalSums(fuel, battery, unmet, soc_sum, steps, soc, target, done,
                         (self._E - e) / self._E)
        )
        reward = np.add(weighted[0], 0.0)  # (0.0 + the first term, a fresh array)
        for v in weighted[1:]:
            reward += v
        self._term_sums += weighted  # (every term at once: the shipped families give a 2-D array)
        if any_auto:
            reward[auto] = 0.0
        self._return += reward
        self._fuel_g += fuel
        self._battery_j += battery
        self._unmet_j += unmet
        self._missed += missed
        reset_info = self._reset_envs(np.flatnonzero(auto)) if any_auto else None

        # infos, as a SyncVectorEnv of single envs assembles them
        if any_auto:
            action_info[auto] = 0.0
        if reset_info is not None and not stepped.any():  # every sub-env just reset
            self._autoreset = done.copy()
            return self._observe(), reward, terminated, truncated, reset_info
        # every "_key" mask is a row of one fresh array (one copy of stepped for all keys)
        m = iter(np.repeat(stepped[None], 10 + len(self.reward_terms), axis=0))
        time_s = e * s.dt_s
        if any_auto:
            time_s[auto] = 0.0
        terms: dict[str, Any] = {}
        for name, v in zip(self.reward_terms, weighted, strict=True):
            terms[name] = np.where(stepped, v, 0.0) if any_auto else v
            terms[f"_{name}"] = next(m)
        infos: dict[str, Any] = {
            "action": action_info, "_action": next(m),
            "action_clipped": clipped & stepped if any_auto else clipped,
            "_action_clipped": next(m),
            "fuel_g": fuel, "_fuel_g": next(m),
            "battery_chemical_j": battery, "_battery_chemical_j": next(m),
            "unmet_demand_j": unmet, "_unmet_demand_j": next(m),
            "trace_missed_s": missed * s.dt_s, "_trace_missed_s": next(m),
            "mode": mode, "_mode": next(m),
            "time_s": time_s, "_time_s": next(m),
            "reward_terms": terms, "_reward_terms": next(m),
        }
        if reset_info is not None:
            infos["cycle"], infos["_cycle"] = reset_info["cycle"], reset_info["_cycle"]
            infos["soc"], infos["_soc"] = soc.copy(), np.ones(n, dtype=bool)
        else:
            infos["soc"], infos["_soc"] = soc.copy(), next(m)
        if done.any():
            infos["episode_metrics"] = self._metrics(done)
            infos["_episode_metrics"] = done.copy()
        self._autoreset = done.copy()
        return self._observe(), reward, terminated, truncated, infos

    def _metrics(self, done: np.ndarray) -> dict[str, Any]:
        s = self.settings
        e = self._e
        covered = self._rep * self._cycle_dist + self._tables.cum_dist[self._off + self._t]
        m = episode_metrics(
            params=s.params,
            tolerance=s.charge_sustaining_tolerance,
            fuel_g=self._fuel_g,
            battery_j=self._battery_j,
            unmet_j=self._unmet_j,
            missed_steps=self._missed,
            soc_init=self._soc0,
            soc_final=self._soc,
            distance_m=covered,
            duration_s=e * s.dt_s,
            dt_s=s.dt_s,
            episode_return=self._return,
            reward_terms=dict(zip(self.reward_terms, self._term_sums, strict=True)),
        )
        return _masked(m, done, self.num_envs)

    # ------------------------------------------------------------------ observation
    def _observe(self) -> np.ndarray:
        table = self._obs_table
        norm = self._normalise
        full_bk = self.settings.book_keeper
        if table is None:  # every field built and normalised here
            x = self._x  # (D, N)
            x[0] = self._soc
            if full_bk:
                stats = self._bk.statistics()
                x[_FUEL_WINDOW] = stats[:, FUEL_L_PER_100KM]
                x[_N_CORE : _N_CORE + _N_BK] = stats[:, :_N_BK].T
            else:
                x[_FUEL_WINDOW] = self._bk.fuel_l_per_100km()
            self._time_fields(x, self._e, self._t, self._rep, self._cycles)
            return norm(x)
        # the fields that depend on the time only: the sub-envs' rows of the table (one
        # gather instead of building, normalising and transposing them); the others
        # normalised here as the Normaliser does (Normaliser.column)
        # (a fresh (N, D) float32 array: the gathered rows seen as floats)
        obs = np.take(table, self._obs_row0 + self._e).view(np.float32).reshape(self.num_envs, -1)
        obs[:, 0] = norm.column(0, self._soc)
        if full_bk:
            stats = self._bk.statistics()
            obs[:, _FUEL_WINDOW] = norm.column(_FUEL_WINDOW, stats[:, FUEL_L_PER_100KM])
            for i in range(_N_BK):
                obs[:, _N_CORE + i] = norm.column(_N_CORE + i, stats[:, i])
        else:
            obs[:, _FUEL_WINDOW] = norm.column(_FUEL_WINDOW, self._bk.fuel_l_per_100km())
        return obs

    def _time_fields(self, x: np.ndarray, e, t, rep, c: _Cycles) -> None:
        """The fields that depend on the episode's time only, physical, into ``x`` (D, M):
        speed, acceleration and wheel power of the upcoming step, time and distance remaining,
        the preview; of the plant steps ``e`` (``t = e % n``, ``rep = e // n``) of the
        cycles ``c`` (one per column: the sub-envs, or the observation table's rows)."""
        nt = self._ntab
        E = c.E
        k = c.off + t
        np.take(nt.speed, k, out=x[1])
        np.take(nt.accel, k, out=x[2])
        np.take(nt.wheel, k, out=x[3])
        ended = e >= E
        if ended.any():  # no upcoming step: the final speed, no acceleration, no demand
            x[1, ended] = c.final_speed[ended]
            x[2, ended] = nt.end_accel
            x[3, ended] = nt.end_wheel
        np.divide(E - e, E, out=x[5])
        covered = rep * c.cycle_dist
        covered += np.take(self._tables.cum_dist, k)
        if c.all_have_dist:
            np.subtract(c.ep_dist, covered, out=x[6])
            np.divide(x[6], c.ep_dist, out=x[6])
        else:
            x[6] = 0.0
            np.divide(c.ep_dist - covered, c.ep_dist, out=x[6], where=c.has_dist)
        if self.settings.preview_s:
            i = _N_CORE + (_N_BK if self.settings.book_keeper else 0)
            j = self._preview_j  # (H, 1)
            ahead = e + j
            idx = (ahead - 1) % c.n + 1 + c.off
            x[i:] = nt.preview[idx] * (ahead <= E)


def _masked(values: dict[str, Any], mask: np.ndarray, n: int) -> dict[str, Any]:
    """``values`` (arrays or scalars, nested dicts) as info arrays: zero where ``mask`` is
    False, each with its ``_key`` mask (as ``VectorEnv._add_info`` builds them)."""
    out: dict[str, Any] = {}
    for key, v in values.items():
        if isinstance(v, dict):
            out[key] = _masked(v, mask, n)
        else:
            arr = np.broadcast_to(np.asarray(v), (n,))
            if arr.dtype == np.bool_:
                out[key] = arr & mask
            else:
                out[key] = np.where(mask, arr, 0.0).astype(np.float64)
        out[f"_{key}"] = mask.copy()
    return out
