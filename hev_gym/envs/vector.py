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
from typing import Any, ClassVar

import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hev_gym.envs.actions import as_real_array, one_line
from hev_gym.envs.book_keeper import FUEL_L_PER_100KM, BookKeeper
from hev_gym.envs.common import (
    RENDER_MODES,
    EnvSettings,
    EpisodeCycles,
    EpisodeTotals,
    NormalisedTables,
    init_common,
    parse_options,
    write_time_fields,
)
from hev_gym.envs.reward import Interval
from hev_gym.errors import ParameterError
from hev_gym.plant.core import STANDSTILL

__all__ = ["PowerManagerVectorEnv"]

#: the largest observation table (_build_obs_table) [bytes]: 8 MB, about 300,000 rows of 7
#: fields; beyond, every observation is built per step
_OBS_TABLE_MAX = 1 << 23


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
            raise ParameterError(f"num_envs must be a whole number >= 1 and at most "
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
        self._totals = EpisodeTotals(len(self.reward_terms), n)
        #: the sub-envs whose episode ended in the last step: the next step resets them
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
        built by the code that builds them per step (``write_time_fields``, the Normaliser), so the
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
        c = EpisodeCycles.of(tb, self._ntab, ci)
        x = np.zeros((dim, ci.size))
        write_time_fields(x, self._index, self._ntab, tb, e, e % c.n, e // c.n, c)
        # each row one opaque item (np.take gathers items of this size faster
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
                raise ParameterError(
                    f"seed: a list of seeds must have num_envs={n} entries, got {len(seeds)}"
                )
        mask = np.ones(n, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise ParameterError(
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
        self._totals.clear(idx)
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
        self._cycles = c = EpisodeCycles.of(self._tables, self._ntab, self._ci)
        self._n, self._off, self._E, self._cycle_dist = c.n, c.off, c.E, c.cycle_dist
        self._obs_row0 = self._obs_first[self._ci]  # (the observation table's rows)

    # ------------------------------------------------------------------ step
    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._needs_reset:
            raise ResetNeeded("call reset() before step()")
        command, gen, applied, clipped = self._checked_actions(actions)
        # the sub-envs whose episode ended in the last step take no step: they reset now
        # (next-step autoreset), their actions ignored
        auto = self._autoreset
        any_auto = bool(auto.any())
        stepped = ~auto
        interval = self._run_plant(command, gen, stepped)
        if any_auto:  # nothing of theirs counts
            interval = _zeroed(interval, auto)
        reward, terms = self.reward_family.reward(interval)
        terminated, done = interval.terminated, interval.done
        truncated = done & ~terminated
        if any_auto:
            reward[auto] = 0.0
        self._totals.add(interval, reward, terms)
        reset_info = self._reset_envs(np.flatnonzero(auto)) if any_auto else None
        infos = self._infos(interval, applied, clipped, terms, done, stepped, reset_info)
        self._autoreset = done.copy()
        return self._observe(), reward, terminated, truncated, infos

    def _checked_actions(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
        """The plant step's inputs for ``actions`` -- EMA and GEN, or the power command and
        None for the power-command action types (contiguous float64 arrays (N,)) --, the
        applied actions as the info reports them (float32, in the agent's units) and which
        were clipped. Values outside the action space are clipped to it; NaN, infinite values
        and a wrong shape raise ValueError."""
        n = self.num_envs
        s = self.settings
        kind = s.action
        pair = kind.command_mode is None  # (EMA, GEN)
        a = as_real_array(actions, "actions")
        if a.shape != (n, *kind.shape):
            what = ("one (EMA, GEN) per sub-env" if pair else
                    f"one {kind.meaning[4:]} per sub-env, action_type={kind.name!r}")
            raise ValueError(
                f"actions must have shape ({n}, {kind.shape[0]}) ({what}), got {a.shape}")
        u = kind.unit(a)  # each element in [0, 1] inside the space
        if 0.0 <= u.min() and u.max() <= 1.0:  # (NaN fails it too)
            within, clipped = u, np.zeros(n, dtype=bool)
        else:
            if not np.isfinite(u).all():
                bounds = "EMA, GEN in [0, 1]" if pair else f"in [{kind.low:g}, {kind.high:g}]"
                raise ValueError(f"action must be finite ({bounds}), got {one_line(actions)}")
            within = np.clip(u, 0.0, 1.0)
            clipped = ((u < 0.0) | (u > 1.0)).any(axis=1)
        inputs = within.T.copy()  # (one row per input: contiguous, as the plant step takes)
        if pair:
            ema, gen = inputs
            return ema, gen, within.astype(np.float32), clipped
        (u,) = inputs
        e, E = self._e, self._E
        command = s.plant_command(u, self._soc, self._soc_target,
                                  self._tables.speed[self._off + self._t], (E - e) / E)
        return command, None, kind.action(u)[:, None].astype(np.float32), clipped

    def _run_plant(self, command: np.ndarray, gen: np.ndarray | None,
                   stepped: np.ndarray) -> Interval:
        """Advance the sub-envs through this env step's plant steps (``decision_steps``;
        fewer for a sub-env whose episode ends or, with ``terminate_on_soc_limit``, whose SOC
        reaches its window's bound); the Book Keeper follows every plant step. The first plant
        step runs for every sub-env, those that reset in this step too (``~stepped``: their
        results are discarded, cheaper than masking every sum); the later ones mask the
        sub-envs that are no longer live."""
        s = self.settings
        mode_of_command = s.action.command_mode
        e, t, rep, soc = self._e, self._t, self._rep, self._soc
        bk = self._bk
        terminated = np.zeros(self.num_envs, dtype=bool)
        for j in range(s.decision_steps):
            live = None if j == 0 else stepped & (e < self._E) & ~terminated
            if live is not None and not live.any():
                break
            r = self._stepper.step_lean(self._ci, t, soc, command, gen, mode_of_command)
            trace_rows = np.take(self._bk_rows, self._off + t, axis=0)
            driving = r.phase != STANDSTILL if bk.full else None  # (for gear changes)
            if live is None:  # the first plant step: the interval's sums start
                soc[:] = r.soc_next
                fuel, battery, unmet = r.fuel_g, r.battery_chemical_j, r.unmet_demand_j
                missed = r.missed.astype(np.int64)
                soc_sum = soc.copy()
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
        E = self._E
        done = terminated | ((e >= E) & stepped)
        target = self._soc_target
        family = self.reward_family
        if family.kinetic_reference:  # the charge the motion still returns counts as held
            target = target - family.reference_offset(self._tables.speed[self._off + t])
        return Interval(fuel, battery, unmet, missed, soc_sum, steps, soc, mode, terminated,
                        done, (E - e) / E, target)

    def _infos(self, interval: Interval, applied: np.ndarray, clipped: np.ndarray,
               terms: dict[str, np.ndarray], done: np.ndarray, stepped: np.ndarray,
               reset_info: dict[str, Any] | None) -> dict[str, Any]:
        """The step's infos as a ``SyncVectorEnv`` of single envs assembles them: each key
        with its ``_key`` mask of the sub-envs that report it (the stepped ones; the sub-envs
        that reset report their reset info)."""
        n = self.num_envs
        if reset_info is not None and not stepped.any():  # every sub-env just reset
            return reset_info
        dt = self.settings.dt_s
        auto = ~stepped

        def masked(values: dict[str, Any]) -> dict[str, Any]:
            out: dict[str, Any] = {}
            for key, v in values.items():
                out[key] = v
                out[f"_{key}"] = stepped.copy()
            return out

        time_s = self._e * dt
        any_auto = reset_info is not None
        if any_auto:
            time_s[auto] = 0.0
            applied[auto] = 0.0
            clipped = clipped & stepped
        infos = masked({
            "action": applied,
            "action_clipped": clipped,
            "fuel_g": interval.fuel_g,
            "battery_chemical_j": interval.battery_j,
            "unmet_demand_j": interval.unmet_j,
            "trace_missed_s": interval.missed_steps * dt,
            "mode": interval.mode,
            "time_s": time_s,
            "reward_terms": masked({
                name: np.where(stepped, v, 0.0) if any_auto else v
                for name, v in terms.items()
            }),
        })
        infos["soc"], infos["_soc"] = interval.soc.copy(), stepped.copy()
        if reset_info is not None:
            infos["cycle"], infos["_cycle"] = reset_info["cycle"], reset_info["_cycle"]
            infos["_soc"] = np.ones(n, dtype=bool)
        if done.any():
            infos["episode_metrics"] = self._metrics(done)
            infos["_episode_metrics"] = done.copy()
        return infos

    def _metrics(self, done: np.ndarray) -> dict[str, Any]:
        covered = self._rep * self._cycle_dist + self._tables.cum_dist[self._off + self._t]
        m = self._totals.metrics(
            self.settings, self.reward_terms, soc_init=self._soc0, soc_final=self._soc,
            distance_m=covered, duration_s=self._e * self.settings.dt_s,
        )
        return _masked(m, done, self.num_envs)

    # ------------------------------------------------------------------ observation
    def _observe(self) -> np.ndarray:
        ix = self._index
        norm = self._normalise
        if self._bk.full:
            stats = self._bk.statistics()
            fuel_window = stats[:, FUEL_L_PER_100KM]
        else:
            fuel_window = self._bk.fuel_l_per_100km()
        bk_fields = range(ix.book_keeper.start, ix.book_keeper.stop)  # (stats' first columns)
        table = self._obs_table
        if table is None:  # every field built and normalised here
            x = self._x  # (D, N)
            x[ix.soc] = self._soc
            x[ix.fuel_window] = fuel_window
            if bk_fields:
                x[ix.book_keeper] = stats[:, : len(bk_fields)].T
            write_time_fields(x, ix, self._ntab, self._tables, self._e, self._t, self._rep,
                              self._cycles)
            return norm(x)
        # the fields that depend on the time only: the sub-envs' rows of the table (one
        # gather instead of building, normalising and transposing them); the others
        # normalised here as the Normaliser does (Normaliser.column)
        # (a fresh (N, D) float32 array: the gathered rows seen as floats)
        obs = np.take(table, self._obs_row0 + self._e).view(np.float32).reshape(self.num_envs, -1)
        obs[:, ix.soc] = norm.column(ix.soc, self._soc)
        obs[:, ix.fuel_window] = norm.column(ix.fuel_window, fuel_window)
        for i, j in enumerate(bk_fields):
            obs[:, j] = norm.column(j, stats[:, i])
        return obs


def _zeroed(interval: Interval, index: np.ndarray) -> Interval:
    """``interval`` with the sums of the sub-envs ``index`` (a bool mask) zeroed (in place:
    its arrays are this step's own)."""
    for x in (interval.fuel_g, interval.battery_j, interval.unmet_j, interval.missed_steps,
              interval.soc_sum, interval.mode):
        x[index] = 0
    return interval._replace(steps=np.where(index, 0, interval.steps))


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
