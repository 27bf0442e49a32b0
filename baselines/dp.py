"""Dynamic programming over the power split or the env's (EMA, GEN) grid: the optimum for a
known cycle.

The reference every other controller is measured against (docs/dp.md; the evaluation protocol of
docs/benchmark.md): for one powertrain, one cycle and one initial SOC, the (EMA, GEN) sequence
-- one action per 1 s plant step, from a grid of EMA levels × GEN levels -- that minimises the
fuel burnt (``objective="fuel"``, the default; thesis eq. 2.10) or the SOC-corrected fuel
(``"soc_corrected"``: fuel plus the net battery energy at ``SOC_CORRECTION_EFFICIENCY``, the
env's default reward), plus 1 g per kJ of traction the powertrain could not deliver (the env's
``violation`` weight), subject to a final-SOC constraint: ``final="ge"``, final SOC >=
``soc_target`` (default: the initial SOC), or ``"eq"``, within ``tolerance`` of it. docs/dp.md
gives the method, its measured accuracy and speed.

* **The env's plant.** Costs and next SOCs come from the env's plant
  (:class:`~hev_gym.plant.stepper.CycleStepper`: ``step`` for batches mixing steps, and its
  one-vehicle step over a step's actions, ``kernel.step_candidates``, for a step's own
  batch and the boundary lines' sweeps: the same numbers, tested); the optimal
  trajectory is simulated on the single env's one-vehicle step
  (:class:`~hev_gym.plant.scalar.ScalarStepper`), so replaying the actions through
  ``hev_gym/PowerManager-v0`` gives the reported fuel and SOC exactly. The forward pass, the
  cost-to-go between nodes and each step of the backward pass (every target's least cost
  over the actions, and its nodes) are compiled (:mod:`~hev_gym.baselines.dp_loops`).
* **State and grid.** SOC on ``soc_points`` evenly spaced points over the battery window;
  the cost-to-go is interpolated linearly in SOC.
* **Action-independent work is skipped, exactly.** The plant's gating (docs/model.md, "Phases")
  makes a step's outcome depend on EMA only while accelerating, on GEN only while cruising (and
  at standstill when an engine-side machine can charge at idle), and on neither while braking or
  standing (:func:`action_dependence`): each step is evaluated for its distinct actions only
  (``tests/test_dp.py`` checks that the skipped ones change nothing, for every powertrain).
* **Boundary-line method** (Sundström, Ambühl & Guzzella 2009). The final constraint makes the
  cost-to-go infinite below the lowest SOC from which it can still be met; interpolating
  across that edge on the grid cuts the feasible region by up to one grid cell per step, and
  the loss accumulates backwards. We compute that lowest SOC at every step exactly (the
  *lower boundary line*, kept by the most-charging action; for ``final="eq"`` also the
  *upper* one, kept by the least-charging action) with its exact cost-to-go, and interpolate
  only between these nodes and the grid points between them. ``boundary="none"`` is the
  plain grid, kept to show the artefact.
* **Reachable band.** Only SOCs reachable from the initial one are evaluated: at each step
  those between the trajectories of the least- and the most-charging action, with the two
  edges as evaluated nodes (about 40 % of the work on NEDC).
* **Forward pass.** The policy is the one-step look-ahead on the true plant from the actual
  SOC: at step ``t``, the action minimising (step cost + interpolated cost-to-go of the SOC it
  leads to). Its simulation is the reported trajectory and cost.

* **Power split** (``control="power_split"``): instead of the (EMA, GEN) grid, the machines'
  total shaft power at every step as ``power_levels`` fractions of its feasible range
  (``Plant.power_limits``; the plant's ``apply_split``), in every phase -- the full
  machine/engine split; replayed by the env's ``action_type="power_split"``. Where
  the battery's limits cannot bind, a step's outcome is the same at every SOC but for the
  battery's own step: the plant runs once per step and level there (exact, tested).

* **Several final SOCs at once** (:func:`solve_dp_targets`): the plant's outcomes do not
  depend on the final constraint, so one backward pass evaluates them once, at the union of
  the targets' points, for every target's cost-to-go; each result is :func:`solve_dp`'s.

    from hev_gym.baselines.dp import solve_dp, DPPolicy
    res = solve_dp("C-3", 16, "THESIS-URBAN", soc_init=0.8)
    res.fuel_l_per_100km, res.soc_final, res.compute_time_s
    policy = DPPolicy(res)
    env = policy.make_env()   # gymnasium.make("hev_gym/PowerManager-v0", ...) for the plan
"""

from __future__ import annotations

import inspect
import math
import os
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hev_gym.baselines import dp_loops
from hev_gym.cycles import Cycle, load_cycle
from hev_gym.envs.actions import one_line
from hev_gym.envs.common import episode_metrics, parse_params
from hev_gym.envs.observation import field_names, observation_fields
from hev_gym.envs.vector import MAX_NUM_ENVS
from hev_gym.errors import HevGymError, ParameterError
from hev_gym.plant import kernel
from hev_gym.plant.commands import engine_share_of_command
from hev_gym.plant.core import (
    ACCELERATING,
    BRAKING,
    CRUISING,
    STANDSTILL,
    Candidates,
    PlantParams,
    StepResult,
    candidate_steps,
)
from hev_gym.plant.engine import EngineModel
from hev_gym.plant.powertrain import (
    PowertrainSpec,
    check_em_kw,
    get_config,
)
from hev_gym.plant.scalar import ScalarStepper
from hev_gym.plant.simulation import (
    CHARGE_SUSTAINING_TOLERANCE,
    DEFAULT_SOC_INIT,
    fuel_g_per_battery_j,
)
from hev_gym.plant.stepper import CycleStepper

__all__ = [
    "ACTION_FREE",
    "BOUNDARY_METHODS",
    "CONTROLS",
    "EMA_ONLY",
    "FINAL_MODES",
    "FINAL_SOC_TOLERANCE",
    "GEN_ONLY",
    "OBJECTIVES",
    "POWER_SPLIT",
    "DPInfeasibleError",
    "DPPlan",
    "DPPolicy",
    "DPResult",
    "action_dependence",
    "action_levels",
    "plan_env_kwargs",
    "solve_dp",
    "solve_dp_targets",
    "targets_per_solve",
]

ENV_ID = "hev_gym/PowerManager-v0"
FINAL_MODES = ("ge", "eq")
OBJECTIVES = ("soc_corrected", "fuel")
BOUNDARY_METHODS = ("line", "none")
#: what DP decides: the env's (EMA, GEN) action grid, or the machine/engine power split
#: itself (the machines' total shaft power as a fraction of its feasible range at each step,
#: ``Plant.power_limits``; the env's ``action_type="power_split"``)
CONTROLS = ("ema_gen", "power_split")

#: next SOCs this far outside the feasible band still count as on its edge: rounding (the
#: batched and the scalar plant agree to ~1e-15 a step; a trajectory riding a boundary line
#: accumulates their difference). The final constraint holds up to this much (0.05 mJ).
FINAL_SOC_TOLERANCE = 1e-11
_ACCEPT_SOC = FINAL_SOC_TOLERANCE
#: a grid point this close to a boundary node is dropped (the node is exact)
_NODE_SOC = 1e-9
#: actions whose next SOC at a boundary differs by less than this are tied
_TIE_SOC = 1e-12
#: steps with at least this many (SOC, action) pairs get a plant call of their own
_OWN_CALL = 3000
_DEFAULT_BATCH = 16384
#: power split: answer the SOCs where the battery's limits cannot bind from one plant
#: evaluation per step and level (_Solver.prepare_battery_free; exact, tested)
_BATTERY_FREE_SHORTCUT = True
_MAX_SWEEPS = 60  # boundary-line sweeps (2 for the ideal battery, 7-10 for rint)

#: what a step's outcome depends on (codes of :func:`action_dependence`)
ACTION_FREE, EMA_ONLY, GEN_ONLY = 0, 1, 2
POWER_SPLIT = 3  #: (power-split control) the step's machine power range can be nonzero
_FIXED, _BY_EMA, _BY_GEN = ACTION_FREE, EMA_ONLY, GEN_ONLY


#: the finest grids solve_dp takes (the defaults: 401 SOC points, 25 or 41 actions); the
#: work and memory grow with their product (bounded with the cycle's length by
#: MAX_TARGETS_BYTES and MAX_OUTCOMES)
MAX_SOC_POINTS = 100_001
MAX_ACTIONS = 10_001
#: the most plant outcomes a solve holds at once, in two kinds of tables: one step's, its
#: SOC points x its action levels, and the boundary lines' sweeps, every step x its action
#: levels. An outcome takes 100-150 bytes with the arrays built around it (measured), about
#: 0.6 GiB at this bound; it admits the CLI's longest DP episode (DP_MAX_DURATION_S) and the
#: finest SOC grid at the default 41 levels.
MAX_OUTCOMES = 1 << 22
#: the most vehicles of one batched plant call (batch_size): a vector env's most sub-envs,
#: the same stepper state (about a GB)
MAX_BATCH_SIZE = MAX_NUM_ENVS


class DPInfeasibleError(HevGymError):
    """No action sequence of the grid meets the final-SOC constraint."""


def action_levels(name: str, levels: int | Sequence[float]) -> np.ndarray:
    """Action levels as float64 values that are exact in float32 (the env's action dtype).

    :param levels: a count ``n`` (``n`` evenly spaced levels over [0, 1]; ``1`` means the
        single level 0) or the values themselves (in [0, 1], distinct).
    """
    if isinstance(levels, (bool, np.bool_)):
        raise ParameterError(f"{name}: expected a count or a list of levels, got {levels!r}")
    if isinstance(levels, (int, np.integer)):
        if not 1 <= levels <= MAX_ACTIONS:
            raise ParameterError(f"{name}: need at least 1 level and at most {MAX_ACTIONS:,}, "
                                 f"got {levels}")
        values = np.linspace(0.0, 1.0, int(levels)) if levels > 1 else np.zeros(1)
    else:
        try:
            values = np.asarray(levels, dtype=np.float64)
        except (TypeError, ValueError):
            raise ParameterError(f"{name}: levels must be numbers, got {levels!r}") from None
        if values.ndim != 1 or values.size < 1:
            raise ParameterError(f"{name}: give a count or a non-empty list of levels")
        if not np.all(np.isfinite(values)) or values.min() < 0.0 or values.max() > 1.0:
            raise ParameterError(f"{name}: levels must lie in [0, 1], got {levels!r}")
    # the env receives float32 actions: plan with exactly the values it will apply
    values = np.sort(values.astype(np.float32).astype(np.float64))
    if np.any(np.diff(values) <= 0.0):
        raise ParameterError(f"{name}: levels must be distinct (in float32), got {levels!r}")
    return values


def action_dependence(
    stepper: CycleStepper, cycle_index: int = 0, control: str = "ema_gen"
) -> np.ndarray:
    """What each step of a cycle's outcome depends on, from its kinematics (the plant's
    gating, docs/model.md "Phases"): :data:`EMA_ONLY` while accelerating,
    :data:`GEN_ONLY` while cruising and, if an engine-side machine can charge at idle (and
    ``charge_at_idle``), at standstill;
    :data:`ACTION_FREE` otherwise (braking regenerates whatever the action). Shape (n_steps,).

    ``control="power_split"``: :data:`POWER_SPLIT` where the machine power command's range
    (``Plant.power_limits``) can be nonzero -- traction steps of a hybrid, braking steps with
    regeneration, standstill with an idle charger -- and :data:`ACTION_FREE` elsewhere.
    """
    kin = stepper.kinematics_of(cycle_index)
    pt = stepper.plant.powertrains
    idle_charger = bool((pt.present & pt.engine_side & pt.can_generate)[:, 0].any())
    kind = np.full(kin.wheel_w.shape, ACTION_FREE, dtype=np.int64)
    if control == "power_split":
        machines = bool((pt.present & (pt.can_assist | pt.can_generate))[:, 0].any())
        if machines:
            kind[kin.traction] = POWER_SPLIT
        kind[kin.braking & (kin.regen_mech_w.sum(axis=0) > 0.0)] = POWER_SPLIT
        if idle_charger and stepper.params.control.charge_at_idle:
            kind[kin.standstill] = POWER_SPLIT
        return kind
    kind[kin.accelerating] = EMA_ONLY
    kind[kin.cruising] = GEN_ONLY
    if idle_charger and stepper.params.control.charge_at_idle:
        kind[kin.standstill] = GEN_ONLY
    return kind


# ---------------------------------------------------------------------------- the result


@dataclass(frozen=True, eq=False)
class DPResult:
    """The optimal trajectory of :func:`solve_dp` (arrays over the T plant steps).

    The trajectory is the forward simulation of the DP policy on the plant, so
    ``fuel_g``, ``soc`` and the metrics are those the env reports when the actions are
    replayed (:class:`DPPolicy`); ``predicted_cost_g`` is the interpolated cost-to-go at the
    initial SOC, the grid's own estimate of the same figure.
    """

    config: PowertrainSpec
    em_kw: float
    cycle: Cycle
    soc_init: float
    soc_target: float  #: the final constraint's reference (default: ``soc_init``)
    final: str
    tolerance: float | None  #: ``final="eq"`` only
    objective: str
    unmet_cost_g_per_kj: float
    boundary: str
    ema_levels: tuple[float, ...]  #: () for ``control="power_split"``
    gen_levels: tuple[float, ...]  #: () for ``control="power_split"``
    soc_grid: np.ndarray  #: (P,) SOC grid over the battery window
    #: (T, 2) (EMA, GEN) applied at each step, or (T, 1) the power-split fraction (exact
    #: in float32)
    actions: np.ndarray
    #: (T,) index ``i_ema * len(gen_levels) + i_gen`` (power split: into ``power_levels``)
    action_index: np.ndarray
    #: (T, 2) whether EMA / GEN changes the step's outcome; a component that does not is
    #: held at its previous value (the first level before any decision)
    action_matters: np.ndarray
    soc: np.ndarray  #: (T + 1,) SOC at each sample
    fuel_g: np.ndarray  #: (T,) fuel burnt in each step
    battery_chemical_j: np.ndarray  #: (T,) stored energy given up (+ discharge)
    step_cost_g: np.ndarray  #: (T,) the objective's cost of each step, penalty included [g]
    unmet_demand_j: np.ndarray  #: (T,) traction energy the powertrain could not deliver
    missed: np.ndarray  #: (T,) bool, the powertrain could not follow the trace
    #: (T + 1, P) on the grid [g]; inf where infeasible, nan where not evaluated (outside the
    #: band between the boundary lines and the reachable SOCs)
    cost_to_go: np.ndarray
    #: (T + 1,) the feasible band: boundary lines (``"line"``), or the lowest and highest
    #: grid points with a finite cost-to-go (``"none"``)
    soc_lower: np.ndarray
    soc_upper: np.ndarray
    #: (T + 1,) the SOCs reachable from the initial one (``"line"``; the window for ``"none"``)
    soc_reachable_low: np.ndarray
    soc_reachable_high: np.ndarray
    cost_to_go_lower: np.ndarray  #: (T + 1,) exact cost-to-go on the lower line (nan: none)
    cost_to_go_upper: np.ndarray  #: (T + 1,) exact cost-to-go on the upper line (nan: none)
    predicted_cost_g: float  #: interpolated cost-to-go at the initial SOC
    params: PlantParams
    engine: EngineModel | None
    timings_s: Mapping[str, float]  #: setup, boundary, backward, forward
    plant_evaluations: int  #: (SOC, action, step) triples evaluated by the batched plant
    batch_size: int  #: vehicles per batched plant call
    control: str = "ema_gen"  #: :data:`CONTROLS`
    #: the power-split fractions of the grid (``control="power_split"``; () otherwise)
    power_levels: tuple[float, ...] = ()
    #: (T,) the machines' total shaft power applied [W] (+ motoring; power split only)
    machine_power_w: np.ndarray | None = None

    # ------------------------------------------------------------------ sizes
    @property
    def n_steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def soc_points(self) -> int:
        return int(self.soc_grid.size)

    @property
    def n_actions(self) -> int:
        """Control levels: the number of (EMA, GEN) pairs of the grid (power split: of
        fractions)."""
        if self.control == "power_split":
            return len(self.power_levels)
        return len(self.ema_levels) * len(self.gen_levels)

    @property
    def compute_time_s(self) -> float:
        return float(sum(self.timings_s.values()))

    # ------------------------------------------------------------------ totals
    @property
    def cost_g(self) -> float:
        """The objective over the cycle [g] (fuel or SOC-corrected fuel, plus the unmet-demand
        penalty)."""
        return _running_sum(self.step_cost_g)

    @property
    def fuel_total_g(self) -> float:
        """Fuel over the cycle [g] (summed step by step, as the env does)."""
        return _running_sum(self.fuel_g)

    @property
    def soc_final(self) -> float:
        return float(self.soc[-1])

    @property
    def delta_soc(self) -> float:
        return self.soc_final - self.soc_init

    @property
    def distance_m(self) -> float:
        v = self.cycle.speed_mps
        return float(np.cumsum(0.5 * (v[:-1] + v[1:]))[-1])  # as the env sums it

    @property
    def metrics(self) -> dict[str, Any]:
        """The env's ``episode_metrics`` for this trajectory (without the reward keys)."""
        m = episode_metrics(
            params=self.params,
            tolerance=CHARGE_SUSTAINING_TOLERANCE,
            fuel_g=self.fuel_total_g,
            battery_j=_running_sum(self.battery_chemical_j),
            unmet_j=_running_sum(self.unmet_demand_j),
            missed_steps=int(self.missed.sum()),
            soc_init=self.soc_init,
            soc_final=self.soc_final,
            distance_m=self.distance_m,
            duration_s=float(self.n_steps),
            dt_s=1.0,
            episode_return=0.0,
            reward_terms={},
        )
        del m["reward"], m["reward_terms"]
        return m

    @property
    def fuel_l_per_100km(self) -> float:
        return float(self.metrics["fuel_l_per_100km"])

    @property
    def soc_corrected_fuel_g(self) -> float:
        return float(self.metrics["soc_corrected_fuel_g"])

    @property
    def soc_corrected_fuel_l_per_100km(self) -> float:
        return float(self.metrics["soc_corrected_fuel_l_per_100km"])

    def env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``gymnasium.make(ENV_ID, ...)`` for the env this plan is for
        (:func:`plan_env_kwargs`)."""
        return plan_env_kwargs(self.config, self.em_kw, self.cycle, self.soc_init,
                               self.soc_target, self.control, self.params, self.engine)

    def engine_share_actions(self) -> np.ndarray:
        """(T, 1) the plan as the env's ``action_type="engine_share"`` actions (float32): each
        step's applied machine power command as the engine-share action that gives it at the
        plan's SOC (:func:`hev_gym.plant.commands.engine_share_of_command`); power-split plans
        only. Replayed, they follow the plan to float32 rounding of the action."""
        if self.control != "power_split" or self.machine_power_w is None:
            raise ValueError("engine_share_actions() needs a plan of control='power_split'")
        stepper = CycleStepper(self.config, self.em_kw, [self.cycle], 1, self.params,
                               self.engine)
        fast = ScalarStepper(stepper)
        braking = stepper.kinematics_of(0).braking
        out = np.empty((self.n_steps, 1), dtype=np.float32)
        for e in range(self.n_steps):
            low, high = fast.power_limits(0, e, float(self.soc[e]))
            out[e, 0] = engine_share_of_command(low, high, float(self.machine_power_w[e]),
                                                bool(braking[e]))
        return out

    def summary(self) -> str:
        """One line: grid, cost, fuel, final SOC, time."""
        grid = (
            f"{len(self.power_levels)} power-split levels" if self.control == "power_split"
            else f"{len(self.ema_levels)} EMA x {len(self.gen_levels)} GEN "
            f"({self.n_actions} actions)"
        )
        return (
            f"DP {self.config.name} {self.em_kw:g} kW {self.cycle.name}: "
            f"{self.soc_points} SOC x {grid}, final {self.final}: "
            f"{self.soc_corrected_fuel_l_per_100km:.4f} L/100 km SOC-corrected "
            f"({self.fuel_l_per_100km:.4f} raw), SOC {self.soc_init:.4f} -> {self.soc_final:.4f}, "
            f"{self.compute_time_s:.3f} s"
        )


def _running_sum(x: np.ndarray) -> float:
    """Left-to-right sum (the env accumulates step by step; np.sum pairs, and differs in
    the last bits)."""
    return float(sum(x.tolist()))


# ---------------------------------------------------------------------------- the policy


def _time_field() -> tuple[int, float, float, float, float]:
    """Index and normalisation of the observation's ``time_remaining_frac`` (a core field,
    at the same index whatever the env's options)."""
    fields = observation_fields()
    index = field_names(fields).index("time_remaining_frac")
    spec = next(f for f in fields if f.name == "time_remaining_frac")
    return index, spec.low, spec.high, spec.obs_low, spec.obs_high


def plan_env_kwargs(config: Any, em_kw: float, cycle: Cycle, soc_init: float,
                    soc_target: float, control: str, params: PlantParams | None = None,
                    engine: EngineModel | None = None) -> dict[str, Any]:
    """Keyword arguments of ``gymnasium.make(ENV_ID, ...)`` for the env a DP plan of this
    problem is for: one drive of its cycle, one action per second, the plan's action type
    (``control``), and its ``soc_target``, the reward's reference (None: the defaults'
    parameters and engine)."""
    return {
        "config": config,
        "em_kw": em_kw,
        "cycle": cycle,
        "soc_init": soc_init,
        "soc_target": soc_target,
        "decision_interval_s": 1,
        "params": params,
        "engine": engine,
        **({"action_type": "power_split"} if control == "power_split" else {}),
    }


@dataclass(frozen=True)
class DPPlan:
    """What :class:`DPPolicy` replays, without the rest of a :class:`DPResult`: the plan's
    actions and the ``gymnasium.make`` keyword arguments of the env it is for (how the
    evaluation's DP cache keeps a plan)."""

    actions: np.ndarray  #: (T, 2) (EMA, GEN), or (T, 1) the power-split fraction
    env: Mapping[str, Any]

    @property
    def n_steps(self) -> int:
        return int(self.actions.shape[0])

    def env_kwargs(self) -> dict[str, Any]:
        return dict(self.env)


class DPPolicy:
    """Replays a :class:`DPResult` (or a :class:`DPPlan`) through ``hev_gym/PowerManager-v0``
    (stable-baselines3's ``predict`` protocol, so ``evaluate_policy`` works).

    The step is read from the observation's ``time_remaining_frac`` = (E - e) / E: the policy
    is stateless and works in vector envs (each sub-env at its own step) and across resets.
    The env must be the one the plan is for: :meth:`make_env` (same powertrain, cycle,
    initial SOC and parameters, one cycle per episode, ``decision_interval_s=1``).
    """

    def __init__(self, result: DPResult | DPPlan, action_type: str | None = None) -> None:
        """``action_type="engine_share"`` replays a power-split plan as engine-share actions
        (:meth:`DPResult.engine_share_actions`); None: the plan's own actions."""
        self.result = result
        if action_type not in (None, "engine_share"):
            raise ValueError(f"action_type must be None or 'engine_share', got {action_type!r}")
        if action_type is not None and not isinstance(result, DPResult):
            raise ValueError("action_type='engine_share' needs the whole DPResult (its SOC "
                             "and machine powers), not a DPPlan")
        self.action_type = action_type
        self._actions = (result.engine_share_actions() if action_type == "engine_share"
                         else result.actions.astype(np.float32))
        self._index, lo, hi, olo, ohi = _time_field()
        self._scale = (hi - lo) / (ohi - olo)
        self._low, self._olo = lo, olo

    def step_of(self, observation: np.ndarray) -> np.ndarray:
        """The plant step ``e`` each observation is at (0 at reset)."""
        obs = np.asarray(observation, dtype=np.float64)
        frac = (obs[..., self._index] - self._olo) * self._scale + self._low
        n = self.result.n_steps
        return np.clip(np.rint((1.0 - frac) * n).astype(np.int64), 0, n - 1)

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The planned (EMA, GEN) for each observation (shape (2,) or (n_envs, 2));
        ``state`` is returned unchanged, ``episode_start`` and ``deterministic`` are not
        needed (the plan is deterministic and the step comes from the observation)."""
        obs = np.asarray(observation)
        if obs.ndim not in (1, 2) or obs.shape[-1] <= self._index:
            raise ValueError(
                f"expected observations of hev_gym/PowerManager-v0 (shape (D,) or (n, D)), "
                f"got shape {obs.shape}"
            )
        return self._actions[self.step_of(obs)], state

    def make_env(self, **kwargs: Any):
        """``gymnasium.make("hev_gym/PowerManager-v0", ...)`` for this plan; ``kwargs`` add
        options that leave the dynamics alone (``reward``, ``book_keeper``, ``preview_s``,
        ``render_mode``, ...)."""
        import gymnasium as gym

        fixed = {*self.result.env_kwargs(), "repetitions", "duration_s",
                 "terminate_on_soc_limit"}
        clash = sorted(fixed & set(kwargs))
        if clash:
            raise ValueError(
                f"{', '.join(clash)}: fixed by the plan (it is for one drive of its cycle, "
                "from its initial SOC, one action per second)"
            )
        env_kwargs = self.result.env_kwargs()
        if self.action_type is not None:
            env_kwargs["action_type"] = self.action_type
        return gym.make(ENV_ID, **env_kwargs, **kwargs)


# ---------------------------------------------------------------------------- the solver


def _cycle(value: str | os.PathLike[str] | Cycle) -> Cycle:
    if isinstance(value, Cycle):
        return value
    if isinstance(value, (str, os.PathLike)):
        return load_cycle(value)
    raise ParameterError(f"cycle must be a name, a CSV path or a hev_gym.Cycle, got {value!r}")


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    return float(value)


def solve_dp(
    config: str | PowertrainSpec = "C-3",
    em_kw: float = 16.0,
    cycle: str | os.PathLike[str] | Cycle = "NEDC",
    soc_init: float = DEFAULT_SOC_INIT,
    *,
    soc_target: float | None = None,
    ema_levels: int | Sequence[float] = 5,
    gen_levels: int | Sequence[float] = 5,
    soc_points: int = 401,
    final: str = "ge",
    tolerance: float = CHARGE_SUSTAINING_TOLERANCE,
    objective: str = "fuel",
    unmet_cost_g_per_kj: float = 1.0,
    boundary: str = "line",
    params: PlantParams | Mapping[str, Any] | str | os.PathLike[str] | None = None,
    engine: EngineModel | None = None,
    batch_size: int | None = None,
    control: str = "ema_gen",
    power_levels: int | Sequence[float] = 41,
) -> DPResult:
    """The optimal (EMA, GEN) sequence over ``cycle`` by dynamic programming.

    :param config, em_kw, cycle, soc_init, params, engine: the env's arguments of the same
        names (one cycle, driven once).
    :param ema_levels, gen_levels: the action grid (:func:`action_levels`); default the
        thesis' 25 % steps (5 x 5 = 25 actions). Control levels = the product.
    :param soc_points: SOC grid points over the battery window (>= 3).
    :param soc_target: the final constraint's reference SOC (default ``soc_init``); e.g. a
        policy's own final SOC, to compare it with DP at equal final SOC.
    :param final: ``"ge"`` (final SOC >= ``soc_target``) or ``"eq"`` (``|final -
        soc_target| <= tolerance``); both up to :data:`FINAL_SOC_TOLERANCE` (rounding).
    :param tolerance: the ``"eq"`` band [fraction of capacity], > 0; ignored for ``"ge"``.
    :param objective: ``"soc_corrected"`` (fuel + net battery energy / (0.3078 LHV), the
        env's charge-sustaining reward) or ``"fuel"`` (fuel only, thesis eq. 2.10).
    :param unmet_cost_g_per_kj: added to the cost per kJ of traction the powertrain could
        not deliver (default 1, the env's ``violation`` weight), so that the optimum follows
        the trace where it can instead of saving fuel by missing it (running the battery
        flat before a hard acceleration); 0 leaves unmet demand free.
    :param boundary: ``"line"`` (the boundary-line method) or ``"none"`` (plain grid).
    :param batch_size: vehicles per ``CycleStepper.step`` call for the steps evaluated in
        batches (default 16384); steps with many (SOC, action) pairs get calls of their own.
    :param control: ``"ema_gen"`` (the env's (EMA, GEN) grid: ``ema_levels`` x
        ``gen_levels``) or ``"power_split"`` (the machine/engine power split itself: at each
        step the machines' total shaft power is ``power_levels`` fractions of its feasible
        range ``Plant.power_limits`` -- 0 the most generating, 1 the most motoring -- as the
        env's ``action_type="power_split"`` takes it; ``ema_levels`` and ``gen_levels``
        are then unused).
    :param power_levels: the power-split fractions (:func:`action_levels`; default 41,
        2.5 % of the range apart).
    :raises DPInfeasibleError: no action sequence of the grid meets the final constraint.
    """
    t_setup = time.perf_counter()
    problem = _problem(
        config, em_kw, cycle, soc_init, ema_levels=ema_levels, gen_levels=gen_levels,
        soc_points=soc_points, final=final, tolerance=tolerance, objective=objective,
        unmet_cost_g_per_kj=unmet_cost_g_per_kj, boundary=boundary, params=params,
        engine=engine, batch_size=batch_size, control=control, power_levels=power_levels)
    target = problem["soc0"] if soc_target is None else _target("soc_target", soc_target,
                                                                 problem["params"].battery)
    (result,) = _solve(problem, [target], time.perf_counter() - t_setup)
    if isinstance(result, DPInfeasibleError):
        raise result
    return result


#: the most final SOCs :func:`solve_dp_targets` solves together, and the most memory the
#: cost-to-go tables of a solve ((steps + 1) x soc_points floats for each final SOC) may take
#: together: :func:`solve_dp` needs one to fit, :func:`solve_dp_targets` takes as many
#: targets at once as fit (:func:`targets_per_solve`)
MAX_TARGETS = 64
MAX_TARGETS_BYTES = 1 << 30


def _table_bytes(n_steps: int, soc_points: int) -> int:
    """The bytes of one final SOC's cost-to-go table."""
    return (n_steps + 1) * soc_points * 8


def targets_per_solve(n_steps: int, soc_points: int) -> int:
    """How many final SOCs :func:`solve_dp_targets` takes at once for a cycle of ``n_steps``
    plant steps on ``soc_points`` SOC points (:data:`MAX_TARGETS`, fewer on long cycles:
    :data:`MAX_TARGETS_BYTES`); at least 1 (a problem whose one table does not fit is
    refused before: :func:`solve_dp`)."""
    return max(1, min(MAX_TARGETS, MAX_TARGETS_BYTES // _table_bytes(n_steps, soc_points)))


def _check_size(cycle: Cycle, soc_points: int, levels: int, what: str) -> None:
    """ParameterError unless a solve of ``cycle`` on ``soc_points`` SOC points and ``levels``
    action levels a step (``what`` names their option) fits :data:`MAX_TARGETS_BYTES` and
    :data:`MAX_OUTCOMES`."""
    n_steps = cycle.n_samples - 1
    need = _table_bytes(n_steps, soc_points)
    if need > MAX_TARGETS_BYTES:
        most = MAX_TARGETS_BYTES // (8 * (n_steps + 1))
        raise ParameterError(
            f"the cost-to-go table of {n_steps + 1:,} steps x {soc_points:,} SOC points would "
            f"take {need / 2**30:.1f} GiB, more than the {MAX_TARGETS_BYTES >> 20} MiB a "
            f"solve may hold; use at most {most:,} soc_points on this cycle"
            + ("" if most >= 3 else " (none fits: shorten the cycle)")
            + f", or a cycle of at most {MAX_TARGETS_BYTES // (8 * soc_points) - 1:,} steps")
    for count, name in ((soc_points, "SOC points"), (n_steps, "steps")):
        if count * levels > MAX_OUTCOMES:
            raise ParameterError(
                f"{count:,} {name} x {levels:,} action levels are {count * levels:,} plant "
                f"outcomes to hold at once, more than {MAX_OUTCOMES:,}; use fewer "
                f"{'soc_points' if name == 'SOC points' else 'steps (a shorter cycle)'} or "
                f"fewer {what}")


def solve_dp_targets(
    config: str | PowertrainSpec,
    em_kw: float,
    cycle: str | os.PathLike[str] | Cycle,
    soc_init: float,
    soc_targets: Sequence[float],
    **options: Any,
) -> list[DPResult | DPInfeasibleError]:
    """:func:`solve_dp` for each final-constraint reference SOC of ``soc_targets``, the plant
    evaluated once for all of them: the targets differ only in the final band, and the plant's
    outcome at a (step, SOC, action) does not depend on it. Each result is the one
    ``solve_dp(config, em_kw, cycle, soc_init, soc_target=x, **options)`` returns, bit for bit
    (tested), or the :class:`DPInfeasibleError` it would raise; in the targets' order. At
    most :func:`targets_per_solve` targets (64; fewer on cycles of more than 5,000 steps).

    :param options: :func:`solve_dp`'s keyword arguments but ``soc_target``.
    ``timings_s`` and ``plant_evaluations`` give each result its own work and an equal share
    of the work done for all.
    """
    t_setup = time.perf_counter()
    unknown = sorted(set(options) - set(_OPTIONS))
    if unknown:
        raise ParameterError(f"unknown option(s) {', '.join(unknown)}; valid: "
                             f"{', '.join(_OPTIONS)}")
    problem = _problem(config, em_kw, cycle, soc_init, **{**_OPTIONS, **options})
    if isinstance(soc_targets, np.ndarray) and soc_targets.ndim == 1:
        soc_targets = soc_targets.tolist()
    if isinstance(soc_targets, (str, bytes)) or not isinstance(soc_targets, Sequence):
        raise ParameterError("soc_targets must be a sequence of SOCs (a list, a tuple or a "
                             f"1-D array), got {one_line(soc_targets)}")
    most = targets_per_solve(problem["cycle"].n_samples - 1, problem["n_soc"])
    if not 1 <= len(soc_targets) <= most:
        limit = "" if most == MAX_TARGETS else (
            f" on this cycle and SOC grid (each keeps a cost-to-go table, at most "
            f"{MAX_TARGETS_BYTES >> 20} MiB in all)")
        raise ParameterError(f"soc_targets must hold 1 to {most} SOCs{limit}, got "
                             f"{len(soc_targets)}")
    bat = problem["params"].battery
    targets = [_target("soc_target", x, bat) for x in soc_targets]
    return _solve(problem, targets, time.perf_counter() - t_setup)


#: solve_dp's options after soc_target, with their defaults (solve_dp_targets' **options)
_OPTIONS = {name: p.default for name, p in inspect.signature(solve_dp).parameters.items()
            if p.kind is inspect.Parameter.KEYWORD_ONLY and name != "soc_target"}


def _target(name: str, value: Any, bat: Any) -> float:
    target = _number(name, value)
    if not bat.soc_min <= target <= bat.soc_max:
        raise ParameterError(
            f"{name} {target:g} must lie inside the battery's SOC window "
            f"[{bat.soc_min:g}, {bat.soc_max:g}]"
        )
    return target


def _problem(config, em_kw, cycle, soc_init, *, ema_levels, gen_levels, soc_points, final,
             tolerance, objective, unmet_cost_g_per_kj, boundary, params, engine, batch_size,
             control, power_levels) -> dict[str, Any]:
    """solve_dp's arguments but the target, checked: the _Solver's keyword arguments."""
    spec = get_config(config)
    em_kw = check_em_kw("em_kw", em_kw)
    cyc = _cycle(cycle)
    plant_params = parse_params(params)
    bat = plant_params.battery
    soc0 = _number("soc_init", soc_init)
    if not bat.soc_min <= soc0 <= bat.soc_max:
        raise ParameterError(
            f"soc_init {soc0:g} must lie inside the battery's SOC window "
            f"[{bat.soc_min:g}, {bat.soc_max:g}]"
        )
    if final not in FINAL_MODES:
        raise ParameterError(f"final must be one of {', '.join(FINAL_MODES)}, got {final!r}")
    tol: float | None = None
    if final == "eq":
        tol = _number("tolerance", tolerance)
        if tol <= 0:
            raise ParameterError(f"tolerance must be > 0 for final='eq', got {tolerance!r}")
    if objective not in OBJECTIVES:
        raise ParameterError(
            f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}"
        )
    unmet_cost = _number("unmet_cost_g_per_kj", unmet_cost_g_per_kj)
    if unmet_cost < 0:
        raise ParameterError(f"unmet_cost_g_per_kj must be >= 0, got {unmet_cost_g_per_kj!r}")
    if boundary not in BOUNDARY_METHODS:
        raise ParameterError(
            f"boundary must be one of {', '.join(BOUNDARY_METHODS)}, got {boundary!r}"
        )
    if isinstance(soc_points, bool) or not isinstance(soc_points, (int, np.integer)):
        raise ParameterError(f"soc_points must be a whole number >= 3, got {soc_points!r}")
    if not 3 <= soc_points <= MAX_SOC_POINTS:
        raise ParameterError(f"soc_points must be >= 3 and at most {MAX_SOC_POINTS:,}, got "
                             f"{soc_points}")
    if control not in CONTROLS:
        raise ParameterError(f"control must be one of {', '.join(CONTROLS)}, got {control!r}")
    power = control == "power_split"
    if power:
        # the solver's first action component carries the fraction, the second is unused
        ema = action_levels("power_levels", power_levels)
        gen = np.zeros(1)
    else:
        ema = action_levels("ema_levels", ema_levels)
        gen = action_levels("gen_levels", gen_levels)
    if ema.size * gen.size > MAX_ACTIONS:  # the work grows with steps x SOC points x this
        raise ParameterError(f"the action grid has {ema.size * gen.size:,} levels, more than "
                             f"{MAX_ACTIONS:,}; use fewer ema_levels, gen_levels or power_levels")
    size = _DEFAULT_BATCH if batch_size is None else batch_size
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not (
            1 <= size <= MAX_BATCH_SIZE):
        raise ParameterError(f"batch_size must be a whole number in [1, {MAX_BATCH_SIZE:,}] "
                             f"(vehicles per plant call), got {one_line(batch_size)}")
    # the most action levels of one step: EMA's while accelerating, GEN's while cruising
    levels, what = ((ema.size, "power_levels") if power
                    else (max(ema.size, gen.size), "ema_levels or gen_levels"))
    _check_size(cyc, int(soc_points), levels, what)

    return {
        "spec": spec, "em_kw": em_kw, "cycle": cyc, "soc0": soc0, "ema": ema, "gen": gen,
        "n_soc": int(soc_points), "final": final, "tol": tol, "objective": objective,
        "unmet_cost": unmet_cost, "boundary": boundary, "params": plant_params,
        "engine": engine, "batch_size": int(size), "power": power,
    }


def _solve(problem: dict[str, Any], targets: Sequence[float],
           setup_s: float) -> list[DPResult | DPInfeasibleError]:
    """Solve ``problem`` for each final-constraint reference of ``targets`` (one backward
    pass for all: :func:`_backward`)."""
    t0 = time.perf_counter()
    solvers = [_Solver(soc_target=targets[0], **problem)]
    for x in targets[1:]:
        solvers.append(_Solver(soc_target=x, stepper=solvers[0].stepper, **problem))
    n = len(solvers)
    setup = (setup_s + time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    solvers[0].reachable_band()  # from the initial SOC: the same for every target
    for other in solvers[1:]:
        other.r_lo, other.r_hi = solvers[0].r_lo.copy(), solvers[0].r_hi.copy()
    band = (time.perf_counter() - t0) / n
    lines = []
    for solver in solvers:
        t0 = time.perf_counter()
        solver.boundary_lines()
        lines.append(time.perf_counter() - t0)
    shared_before = solvers[0].evaluations
    t0 = time.perf_counter()
    _backward(solvers)
    backward = (time.perf_counter() - t0) / n
    shared = (solvers[0].evaluations - shared_before) // n
    solvers[0].evaluations = shared_before
    out: list[DPResult | DPInfeasibleError] = []
    for solver, line_s in zip(solvers, lines, strict=True):
        t0 = time.perf_counter()
        try:
            traj = solver.forward()
        except DPInfeasibleError as exc:
            out.append(exc)
            continue
        timings = {"setup": setup, "boundary": band + line_s, "backward": backward,
                   "forward": time.perf_counter() - t0}
        out.append(solver.result(traj, timings, solver.evaluations + shared))
    return out


class _Solver:
    """The state of one DP run (see :func:`solve_dp`)."""

    def __init__(self, *, spec, em_kw, cycle, soc0, soc_target, ema, gen, n_soc, final, tol,
                 objective, unmet_cost, boundary, params, engine, batch_size, power=False,
                 stepper: CycleStepper | None = None) -> None:
        self.M = batch_size
        self.power = power  # control="power_split": ema holds the fractions
        self._mode = kernel.COMMAND_FRACTION if power else kernel.MODE_EMA_GEN
        self.stepper = stepper or CycleStepper(spec, em_kw, [cycle], batch_size, params,
                                               engine)
        self.cycle, self.objective, self.unmet_cost = cycle, objective, unmet_cost
        self.plant_params = params  # (as given: the result's)
        self.params = self.stepper.params
        bat = self.params.battery
        self.soc_min, self.soc_max = bat.soc_min, bat.soc_max
        self.soc0, self.soc_target = soc0, soc_target
        self.ema, self.gen = ema, gen
        self.final, self.tol, self.boundary = final, tol, boundary
        self.k_battery = (
            fuel_g_per_battery_j(self.params.fuel.lhv_j_per_g)
            if objective == "soc_corrected" else 0.0
        )
        self.k_unmet = unmet_cost * self.stepper.dt_s * 1e-3  # g per W of a step
        self.grid = np.linspace(self.soc_min, self.soc_max, n_soc)
        self.grid[0], self.grid[-1] = self.soc_min, self.soc_max
        self.T = T = int(self.stepper.n_steps[0])
        self.evaluations = 0
        self.evaluations_free = 0  # (SOC, action, step) triples answered by kernel.battery_step
        self._ci = np.zeros(batch_size, dtype=np.int64)
        self.spec, self.em_kw, self.engine = spec, em_kw, engine
        self._flat = None
        # the single env's one-vehicle step, and the table row of every step
        self._fast = ScalarStepper(self.stepper)
        self._rows = np.array([self._fast.row(0, t) for t in range(T)], dtype=np.int64)

        # what each step's outcome depends on, from its kinematics
        kin = self.stepper.kinematics_of(0)
        self.phase = np.select(
            [kin.braking, kin.accelerating, kin.cruising], [BRAKING, ACCELERATING, CRUISING],
            STANDSTILL,
        )
        if power:
            # the fraction rides in the EMA slot: the steps it matters at are _BY_EMA
            dep = action_dependence(self.stepper, control="power_split")
            self.kind = np.where(dep == POWER_SPLIT, _BY_EMA, _FIXED)
        else:
            self.kind = action_dependence(self.stepper)
        # each kind's classes of actions: (ema, gen) applied, and the levels they stand for
        self.class_ema = {
            _FIXED: ema[:1], _BY_EMA: ema, _BY_GEN: np.full(gen.size, ema[0]),
        }
        self.class_gen = {
            _FIXED: gen[:1], _BY_EMA: np.full(ema.size, gen[0]), _BY_GEN: gen,
        }
        self._kin = kin

        # the final band
        if final == "ge":
            lo_t, hi_t = soc_target, self.soc_max
        else:
            lo_t = max(soc_target - tol, self.soc_min)
            hi_t = min(soc_target + tol, self.soc_max)
        self.target = (lo_t, hi_t)
        nan = np.full(T + 1, np.nan)
        self.lo = np.full(T + 1, self.soc_min)
        self.hi = np.full(T + 1, self.soc_max)
        self.lo[T], self.hi[T] = lo_t, hi_t
        self.J_lo, self.J_hi = nan.copy(), nan.copy()
        # the cost-to-go on the grid (nan: not evaluated, outside the reachable band)
        self.J = np.full((T + 1, n_soc), np.nan if boundary == "line" else np.inf)
        self.J[T] = np.where((self.grid >= lo_t) & (self.grid <= hi_t), 0.0, np.inf)

    def result(self, traj: dict[str, np.ndarray], timings: dict[str, float],
               evaluations: int) -> DPResult:
        """The :class:`DPResult` of this solve, from its forward pass ``traj``."""
        power, ema, gen = self.power, self.ema, self.gen
        return DPResult(
            config=self.spec,
            em_kw=self.em_kw,
            cycle=self.cycle,
            soc_init=self.soc0,
            soc_target=self.soc_target,
            final=self.final,
            tolerance=self.tol,
            objective=self.objective,
            unmet_cost_g_per_kj=self.unmet_cost,
            boundary=self.boundary,
            ema_levels=() if power else tuple(ema.tolist()),
            gen_levels=() if power else tuple(gen.tolist()),
            control="power_split" if power else "ema_gen",
            power_levels=tuple(ema.tolist()) if power else (),
            soc_grid=self.grid,
            cost_to_go=self.J,
            soc_lower=self.lo,
            soc_upper=self.hi,
            soc_reachable_low=self.r_lo,
            soc_reachable_high=self.r_hi,
            cost_to_go_lower=self.J_lo,
            cost_to_go_upper=self.J_hi,
            predicted_cost_g=self.predicted_cost(),
            params=self.plant_params,
            engine=self.engine,
            timings_s=timings,
            plant_evaluations=evaluations,
            batch_size=self.M,
            **traj,
        )

    # ------------------------------------------------------------------ plant calls
    def step_cost(self, r: StepResult) -> np.ndarray:
        """The objective's cost of each step [g] (:meth:`cost`)."""
        return self.cost(r.fuel_g, r.audit.battery_chemical_j, r.unmet_w)

    def cost(self, fuel_g: np.ndarray, battery_chemical_j: np.ndarray,
             unmet_w: np.ndarray) -> np.ndarray:
        """The objective's cost of steps [g] (arrays broadcast together): fuel (+ battery
        energy's fuel equivalent) + the unmet-demand penalty; the terms of nonzero weight
        only, as the compiled forward pass computes it for one step
        (``dp_loops._step_cost``; their agreement is tested through the env's reward)."""
        cost = fuel_g
        if self.k_battery:
            cost = cost + battery_chemical_j * self.k_battery
        if self.k_unmet:
            cost = cost + unmet_w * self.k_unmet
        return cost

    def n_classes(self, t: int) -> int:
        return self.class_ema[int(self.kind[t])].size

    def evaluate(self, t, soc, ema, gen) -> tuple[np.ndarray, np.ndarray]:
        """(next SOC, step cost) of flat arrays of triples, in padded batches of M."""
        n = t.size
        nxt = np.empty(n)
        cost = np.empty(n)
        M = self.M
        for a in range(0, n, M):
            b = min(a + M, n)
            args = [x[a:b] for x in (t, soc, ema, gen)]
            if b - a < M:  # pad with copies of the first triple
                args = [np.concatenate([x, np.full(M - x.size, x[0])]) for x in args]
            if self.power:
                r = self.stepper.step_split(self._ci, args[0], args[1], args[2])
            else:
                r = self.stepper.step(self._ci, *args)
            nxt[a:b] = r.soc_next[: b - a]
            cost[a:b] = self.step_cost(r)[: b - a]
        self.evaluations += n
        return nxt, cost

    def _one_per_step(self):
        """The layout of every class of every step at one SOC per step (the sweeps'): each
        step's class count and start, and for each kind its steps and their classes'
        positions."""
        if self._flat is None:
            counts = np.array([self.n_classes(t) for t in range(self.T)])
            starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
            kinds = []
            for k in (_FIXED, _BY_EMA, _BY_GEN):
                steps = np.flatnonzero(self.kind == k)
                if steps.size:
                    kinds.append((k, steps,
                                  starts[steps][:, None] + np.arange(self.class_ema[k].size)))
            self._flat = (counts, starts, kinds)
        return self._flat

    def sweep_evaluate(self, estimates: Sequence[np.ndarray]):
        """Next SOCs and costs of every class of every step at one SOC per step, for each
        array of per-step SOCs in ``estimates``: each kind's steps in one call
        (:meth:`candidates`)."""
        counts, _, kinds = self._one_per_step()
        n = int(counts.sum())
        out = []
        for est in estimates:
            nxt, fuel, unmet, chem = (np.empty(n) for _ in range(4))
            for k, steps, at in kinds:
                c = self.candidates(k, steps, est[steps])
                nxt[at], fuel[at], unmet[at] = c.soc_next, c.fuel_g, c.unmet_w
                chem[at] = c.battery_chemical_j
            self.evaluations += n
            out.append((nxt, self.cost(fuel, chem, unmet), np.repeat(est, counts)))
        return out

    def _triples(self, steps: Sequence[int], socs: Sequence[np.ndarray]):
        """Flat (t, soc, ema, gen) for every class of each step at its SOCs (class-major)."""
        ts, ss, es, gs = [], [], [], []
        for t, s in zip(steps, socs, strict=True):
            k = int(self.kind[t])
            nc, ns = self.class_ema[k].size, s.size
            ts.append(np.full(nc * ns, t, dtype=np.int64))
            ss.append(np.tile(s, nc))
            es.append(np.repeat(self.class_ema[k], ns))
            gs.append(np.repeat(self.class_gen[k], ns))
        return tuple(np.concatenate(x) for x in (ts, ss, es, gs))

    # ------------------------------------------------------------------ boundary lines
    def boundary_lines(self) -> None:
        """Lower (most-charging) and upper (least-charging) boundary lines and their exact
        cost-to-go, by fixed-point sweeps over all steps at once."""
        if self.boundary != "line":
            return
        lo_t, hi_t = self.target
        lines = []
        if lo_t > self.soc_min:
            lines.append(("lower", lo_t))
        if hi_t < self.soc_max:
            lines.append(("upper", hi_t))
        if not lines:
            return
        T = self.T
        counts, starts, _ = self._one_per_step()
        mid = np.full(T, 0.5 * (self.soc_min + self.soc_max))
        est = {name: mid.copy() for name, _ in lines}
        for _ in range(_MAX_SWEEPS):
            evaluated = self.sweep_evaluate([est[name] for name, _ in lines])
            done = True
            results = {}
            for (name, target), (nxt, cost, s) in zip(lines, evaluated, strict=True):
                delta = nxt - s
                reduce = np.maximum if name == "lower" else np.minimum
                best = reduce.reduceat(delta, starts)
                line = self._recurse_line(name, target, best)
                new = np.clip(line[:T], self.soc_min, self.soc_max)
                if not np.allclose(new, est[name], rtol=0.0, atol=1e-14):
                    done = False
                results[name] = (line, nxt, cost)
                est[name] = new
            if done:
                break
        else:  # pragma: no cover - the sweeps converge in a few steps for both batteries
            raise RuntimeError("the boundary lines did not converge")
        for name, _ in lines:
            line, nxt, cost = results[name]
            self._set_line(name, line, nxt, cost, counts, starts)

    def _recurse_line(self, name: str, target: float, best: np.ndarray) -> np.ndarray:
        """The line from the per-step best SOC change (evaluated at the current estimate):
        s(t) = s(t+1) - best(t), clamped to the window (inf / -inf: infeasible)."""
        lo, hi = self.soc_min, self.soc_max
        T = self.T
        line = np.empty(T + 1)
        line[T] = target
        s = target
        best_l = best.tolist()
        for t in range(T - 1, -1, -1):
            if name == "lower":
                if s <= lo:  # anything reaches the window's bottom
                    s = lo
                else:
                    s = max(s - best_l[t], lo)
                    if s > hi:
                        line[: t + 1] = np.inf
                        break
            else:
                if s >= hi:
                    s = hi
                else:
                    s = min(s - best_l[t], hi)
                    if s < lo:
                        line[: t + 1] = -np.inf
                        break
            line[t] = s
        return line

    def _set_line(self, name, line, nxt, cost, counts, starts) -> None:
        T = self.T
        J_line = np.full(T + 1, np.nan)
        J_line[T] = 0.0
        lower = name == "lower"
        for t in range(T - 1, -1, -1):
            s = line[t]
            if not np.isfinite(s):
                break
            on_edge = s > self.soc_min if lower else s < self.soc_max
            if not on_edge:
                break  # clamped at the window's edge: the grid carries it from here on
            seg = slice(starts[t], starts[t] + counts[t])
            f = nxt[seg]
            tied = f >= line[t + 1] - _TIE_SOC if lower else f <= line[t + 1] + _TIE_SOC
            J_line[t] = float(cost[seg][tied].min()) + J_line[t + 1]
        if lower:
            self.lo, self.J_lo = line, J_line
        else:
            self.hi, self.J_hi = line, J_line

    # ------------------------------------------------------------------ reachable band
    def reachable_band(self) -> None:
        """The SOCs reachable from the initial one: at each step, between the trajectories
        of the least- and the most-charging action (the plant's next SOC rises with SOC for
        every action), by fixed-point sweeps over all steps at once. States outside it are
        never visited: the backward pass evaluates only the band (and the feasible part of
        it), with its edges as exact nodes."""
        T = self.T
        self.r_lo = np.full(T + 1, self.soc_min)
        self.r_hi = np.full(T + 1, self.soc_max)
        if self.boundary != "line":
            return
        _, starts, _ = self._one_per_step()
        est = {"low": np.full(T, self.soc0), "high": np.full(T, self.soc0)}
        lines = {}
        for _ in range(_MAX_SWEEPS):
            evaluated = self.sweep_evaluate(list(est.values()))
            done = True
            for name, (nxt, _, s) in zip(list(est), evaluated, strict=True):
                delta = nxt - s
                reduce = np.minimum if name == "low" else np.maximum
                best = reduce.reduceat(delta, starts).tolist()
                line = [self.soc0]
                r = self.soc0
                for t in range(T):
                    r = min(max(r + best[t], self.soc_min), self.soc_max)
                    line.append(r)
                lines[name] = np.array(line)
                if not np.allclose(lines[name][:T], est[name], rtol=0.0, atol=1e-14):
                    done = False
                est[name] = lines[name][:T]
            if done:
                break
        else:  # pragma: no cover - converges in a few sweeps for both batteries
            raise RuntimeError("the reachable band did not converge")
        self.r_lo, self.r_hi = lines["low"], lines["high"]

    def plan_points(self) -> None:
        """For every step: the SOCs to evaluate (``_points[t]``), and how the interpolation
        nodes are made of them (``_edges[t]``, ``_edge_values[t]``: as
        :func:`~hev_gym.baselines.dp_loops.backward_step` takes them). ``"line"``: the band
        between the boundary lines and the reachable edges; an edge is a line node (exact
        cost-to-go from the boundary line), an evaluated node (a reachable edge) or the
        window's bound (a grid point). ``"none"``: the whole grid. (The tests on the bounds
        are computed for all steps at once, as Python's ``max`` and ``min`` of two numbers
        and the grid's comparisons would give them step by step.)"""
        T, g = self.T, self.grid
        self._edges = edges = np.zeros((T, 4), dtype=np.int64)  # lower, upper, first, count
        self._edge_values = values = np.zeros((T, 4))  # lower SOC, cost; upper SOC, cost
        if self.boundary == "none":
            self._points = [g] * T
            edges[:, 3] = g.size
            return
        lo, hi, rl, rh = self.lo[:T], self.hi[:T], self.r_lo[:T], self.r_hi[:T]
        a = np.where(rl > lo, rl, lo)  # max(lo, rl)
        b = np.where(rh < hi, rh, hi)  # min(hi, rh)
        with np.errstate(invalid="ignore"):
            empty = ~(np.isfinite(a) & np.isfinite(b)) | (a > b + _ACCEPT_SOC)
            lower_eval = rl > lo + _NODE_SOC
            lower_line = ~lower_eval & (lo > self.soc_min) & np.isfinite(self.J_lo[:T])
            upper_eval = rh < hi - _NODE_SOC
            upper_line = ~upper_eval & (hi < self.soc_max) & np.isfinite(self.J_hi[:T])
            single = ~empty & (b - a <= _NODE_SOC)  # a single point (e.g. the first steps)
            # the grid points inside: (g > a + node) or (g >= a), (g < b - node) or (g <= b)
            first = np.where(lower_eval | lower_line,
                             np.searchsorted(g, a + _NODE_SOC, "right"), np.searchsorted(g, a))
            end = np.where(upper_eval | upper_line,
                           np.searchsorted(g, b - _NODE_SOC), np.searchsorted(g, b, "right"))
        edges[:, 0] = np.where(lower_eval, dp_loops.EVAL_NODE,
                               np.where(lower_line, dp_loops.LINE_NODE, dp_loops.NO_NODE))
        edges[:, 1] = np.where(upper_eval, dp_loops.EVAL_NODE,
                               np.where(upper_line, dp_loops.LINE_NODE, dp_loops.NO_NODE))
        edges[:, 2] = first
        edges[:, 3] = np.maximum(end - first, 0)
        values[:, 0] = np.where(lower_eval, rl, lo)
        values[:, 1] = self.J_lo[:T]
        values[:, 2] = np.where(upper_eval, rh, hi)
        values[:, 3] = self.J_hi[:T]
        # a single point: its one node the lower edge, else the upper, else the point
        # itself, evaluated
        no_lower = single & (edges[:, 0] == dp_loops.NO_NODE)
        edges[no_lower, 0] = edges[no_lower, 1]
        values[no_lower, :2] = values[no_lower, 2:]
        alone = no_lower & (edges[:, 0] == dp_loops.NO_NODE)
        edges[alone, 0] = dp_loops.EVAL_NODE
        values[alone, 0] = a[alone]
        edges[single, 1:] = (dp_loops.NO_NODE, 0, 0)
        edges[empty] = (dp_loops.NO_NODE, dp_loops.NO_NODE, 0, 0)  # nothing feasible
        lower_soc = (edges[:, 0] == dp_loops.EVAL_NODE).tolist()
        upper_soc = (edges[:, 1] == dp_loops.EVAL_NODE).tolist()
        self._points = []
        for t, (f, n) in enumerate(edges[:, 2:].tolist()):
            socs = [g[f:f + n]]
            if lower_soc[t]:
                socs.insert(0, values[t, :1])
            if upper_soc[t]:
                socs.append(values[t, 2:3])
            self._points.append(np.concatenate(socs) if len(socs) > 1 else socs[0])

    def keep_nodes(self, node_x: np.ndarray, node_j: np.ndarray,
                   node_start: np.ndarray) -> None:
        """The backward pass's interpolation nodes of every step (those of step t from
        ``node_start[t]`` to ``node_start[t + 1]``), and from them the cost-to-go on the grid
        ``J``."""
        self.node_x, self.node_j, self.node_start = node_x, node_j, node_start
        dp_loops.grid_costs(node_j, node_start, self._edges, self.J)

    def terminal_nodes(self) -> tuple[np.ndarray, np.ndarray]:
        """Nodes of the final cost-to-go: 0 inside the final band, inf outside."""
        g = self.grid
        lo_t, hi_t = self.target
        if self.boundary == "none":
            return g, self.J[self.T]
        inside = np.ones(g.size, dtype=bool)
        inside &= (g > lo_t + _NODE_SOC) if lo_t > self.soc_min else (g >= lo_t)
        inside &= (g < hi_t - _NODE_SOC) if hi_t < self.soc_max else (g <= hi_t)
        xs = [g[inside]]
        if lo_t > self.soc_min:
            xs.insert(0, np.array([lo_t]))
        if hi_t < self.soc_max:
            xs.append(np.array([hi_t]))
        node_x = np.concatenate(xs)
        return node_x, np.zeros(node_x.size)

    # ------------------------------------------------------------------ cost-to-go
    def nodes(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Interpolation nodes (SOC, cost-to-go) of step t."""
        a, b = self.node_start[t], self.node_start[t + 1]
        return self.node_x[a:b], self.node_j[a:b]

    @staticmethod
    def interp(x: np.ndarray, xs: np.ndarray, js: np.ndarray) -> np.ndarray:
        """Cost-to-go at SOCs ``x`` (1-D): linear between nodes, inf outside them (or next
        to an infeasible node; :mod:`~hev_gym.baselines.dp_loops`)."""
        return dp_loops.values(x, xs, js, _ACCEPT_SOC)

    def evaluate_step(self, t: int, socs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(next SOC, step cost), shape (classes, len(socs)), of every class of step ``t``:
        the one-vehicle step at each SOC for each class (:meth:`candidates`). Power split:
        from :meth:`prepare_battery_free` where the battery's limits cannot bind."""
        if t in self._free:
            return self._evaluate_step_free(t, socs)
        return self._evaluate_step_full(t, socs)

    def battery_free(self, t: np.ndarray, socs: np.ndarray) -> np.ndarray:
        """Where (power split) the battery could take or give every machine's whole
        envelope at step ``t[i]`` and SOC ``socs[i]``: its limits then bind nowhere in the
        step (``Plant._split``, the engine motored by its machines), so machine powers,
        fuel and terminal power are the same at every such SOC of the step, and only the
        battery's own step depends on SOC."""
        pt = self.stepper.plant.powertrains
        present, eff = pt.present[:, :1], pt.efficiency[:, :1]
        pmax = self._kin.m_pmax_w[:, t]
        need_dis = np.where(present, pmax / eff, 0.0).sum(0)
        need_chg = np.where(present, pmax * eff, 0.0).sum(0)
        _, _, link_dis, link_chg = kernel.battery_step(self.stepper.kernel.par,
                                                       np.require(socs, np.float64, ["C", "W"]))
        margin = 1.0 + 1e-6  # against rounding in the sums compared
        return (
            (socs > self.soc_min) & (socs < self.soc_max)
            & (link_dis >= need_dis * margin + 1e-6)
            & (link_chg >= need_chg * margin + 1e-6)
        )

    def prepare_battery_free(self, steps: Sequence[int], points: Sequence[np.ndarray]) -> None:
        """Power split, exactly: for each of ``steps`` with at least two battery-free SOCs
        (:meth:`battery_free`), the plant at the first of them for every level -- all steps
        in one call (:meth:`candidates`) before the backward pass, so that the pass only
        runs the battery's own step (``kernel.battery_step``, the plant's last stage) for
        the others: bit for bit the plant's answer (tested against
        ``_BATTERY_FREE_SHORTCUT = False``)."""
        self._free = {}
        chosen, refs = [], []
        for t in steps:
            socs = points[t]
            free = self.battery_free(np.full(socs.size, t), socs)
            if free.sum() >= 2:
                chosen.append(t)
                refs.append(float(socs[int(np.argmax(free))]))
                self._free[t] = free
        if not chosen:
            return
        nc = self.class_ema[_BY_EMA].size
        c = self.candidates(_BY_EMA, np.array(chosen, dtype=np.int64), np.array(refs))
        out = {"fuel_g": c.fuel_g.ravel(), "battery_power_w": c.battery_power_w.ravel(),
               "unmet_w": c.unmet_w.ravel()}
        self.evaluations += c.fuel_g.size
        # the SOCs that are not battery-free (near the window's bounds): the plant, also
        # for all steps at once
        others = [points[t][~self._free[t]] for t in chosen]
        with_others = [i for i, o in enumerate(others) if o.size]
        run: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        if with_others:
            nxt, cost = self.evaluate(*self._triples([chosen[i] for i in with_others],
                                                     [others[i] for i in with_others]))
            a = 0
            for i in with_others:
                m = nc * others[i].size
                run[i] = (nxt[a : a + m].reshape(nc, -1), cost[a : a + m].reshape(nc, -1))
                a += m
        for i, t in enumerate(chosen):
            seg = slice(i * nc, (i + 1) * nc)
            free = self._free[t]
            self._free[t] = (free, out["fuel_g"][seg], out["battery_power_w"][seg],
                             out["unmet_w"][seg], run.get(i))

    def _evaluate_step_free(self, t: int, socs: np.ndarray):
        """:meth:`evaluate_step` from the step's reference evaluation
        (:meth:`prepare_battery_free`) and the plant at the SOCs that are not battery-free."""
        free, fuel, term_w, unmet, run = self._free.pop(t)
        at = np.broadcast_to(socs[free][None, :], (fuel.size, int(free.sum())))
        soc_next, chemical_j, _, _ = kernel.battery_step(self.stepper.kernel.par, at,
                                                         term_w[:, None])
        cost = self.cost(fuel[:, None], chemical_j, unmet[:, None])
        nc = fuel.size
        nxt = np.empty((nc, socs.size))
        out_cost = np.empty((nc, socs.size))
        nxt[:, free], out_cost[:, free] = soc_next, cost
        if run is not None:
            nxt[:, ~free], out_cost[:, ~free] = run
        self.evaluations_free += nc * int(free.sum())
        return nxt, out_cost

    def _evaluate_step_full(self, t: int, socs: np.ndarray):
        """:meth:`evaluate_step` on the plant for every SOC."""
        k = int(self.kind[t])
        c = self.candidates(k, np.full(socs.size, t), socs)
        self.evaluations += c.soc_next.size
        return c.soc_next.T, self.cost(c.fuel_g, c.battery_chemical_j, c.unmet_w).T

    def candidates(self, kind: int, steps: np.ndarray, socs: np.ndarray) -> Candidates:
        """Step ``steps[i]`` from SOC ``socs[i]`` under every class of ``kind``, each field
        (len(steps), classes), in one call of the one-vehicle step (``kernel.step_candidates``:
        the numbers of the full batch steps, tested)."""
        a = self.class_ema[kind]
        b = np.zeros(a.size) if self.power else self.class_gen[kind]
        return candidate_steps(self._fast.kin, self._fast.par, self._rows[steps],
                               np.require(socs, np.float64, ["C"]), a, b, self._mode)

    def node_counts(self, final: int) -> np.ndarray:
        """How many interpolation nodes each step has (:meth:`plan_points`), then ``final``
        (the final cost-to-go's)."""
        lower, upper, _, count = self._edges.T
        inner = (lower != dp_loops.NO_NODE).astype(np.int64) + (upper != dp_loops.NO_NODE)
        return np.append(inner + count, final)

    def evaluations_backward(self, points: Sequence[np.ndarray]):
        """(t, SOCs, next SOC, step cost) for t = T-1 ... 0: the plant at ``points[t]``
        (next SOC and cost None where there are none). A step with many (SOC, action) pairs
        is one plant call of its own (:meth:`evaluate_step`); steps with few are evaluated
        lazily in batches of whole steps of one phase (so each call skips the other phases'
        blocks)."""
        T = self.T
        size = [self.n_classes(t) * points[t].size for t in range(T)]
        small = np.array([0 < n < _OWN_CALL for n in size], dtype=bool)
        self._free: dict = {}
        if self.power and _BATTERY_FREE_SHORTCUT:
            self.prepare_battery_free(
                [t for t in range(T) if size[t] >= _OWN_CALL and self.kind[t] == _BY_EMA],
                points,
            )
        queues = {p: deque(int(t) for t in np.flatnonzero(small & (self.phase == p))[::-1])
                  for p in (STANDSTILL, BRAKING, ACCELERATING, CRUISING)}
        cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for t in range(T - 1, -1, -1):
            socs = points[t]
            if size[t] == 0:
                yield t, socs, None, None
                continue
            if not small[t]:
                nxt, cost = self.evaluate_step(t, socs)
            else:
                if t not in cache:
                    q = queues[int(self.phase[t])]
                    steps, total = [], 0
                    while q and (not steps or total + size[q[0]] <= self.M):
                        steps.append(q.popleft())
                        total += size[steps[-1]]
                    nxt, cost = self.evaluate(*self._triples(steps, [points[s] for s in steps]))
                    a = 0
                    for s in steps:
                        m = points[s].size
                        cache[s] = (nxt[a : a + size[s]].reshape(-1, m),
                                    cost[a : a + size[s]].reshape(-1, m))
                        a += size[s]
                nxt, cost = cache.pop(t)
            yield t, socs, nxt, cost

    def end_backward(self) -> None:
        if self.boundary == "none":
            finite = np.isfinite(self.J)
            any_f = finite.any(axis=1)
            P = self.grid.size
            first = np.where(any_f, finite.argmax(axis=1), 0)
            last = np.where(any_f, P - 1 - finite[:, ::-1].argmax(axis=1), 0)
            self.lo = np.where(any_f, self.grid[first], np.inf)
            self.hi = np.where(any_f, self.grid[last], -np.inf)

    def predicted_cost(self) -> float:
        xs, js = self.nodes(0)
        return float(self.interp(np.array([self.soc0]), xs, js)[0])

    # ------------------------------------------------------------------ forward
    def forward(self) -> dict[str, np.ndarray]:
        """The DP policy simulated on the env's one-vehicle step from the initial SOC, every
        step's candidate actions tried and the least in step cost plus cost-to-go taken
        (:func:`~hev_gym.baselines.dp_loops.forward_pass`)."""
        T = self.T
        fast = self._fast
        kinds = (_FIXED, _BY_EMA, _BY_GEN)
        level_a = np.concatenate([self.class_ema[k] for k in kinds])
        level_b = (np.zeros(level_a.size) if self.power
                   else np.concatenate([self.class_gen[k] for k in kinds]))
        count = np.array([self.class_ema[k].size for k in kinds])
        start = np.concatenate(([0], np.cumsum(count)[:-1]))
        node_x, node_j, node_start = self.node_x, self.node_j, self.node_start
        width = max(int(count.max()), int(np.diff(node_start).max()))
        rows = self._rows
        chosen = np.empty(T, dtype=np.int64)
        soc = np.empty(T + 1)
        fuel, battery, step_cost, unmet, machine_w = (np.empty(T) for _ in range(5))
        missed = np.zeros(T, dtype=bool)
        failed = dp_loops.forward_pass(
            fast.kin, fast.par, rows, self.kind.astype(np.int64), level_a, level_b, start,
            count, self._mode, self.soc0,
            node_x, node_j, node_start, float(self.k_battery), float(self.k_unmet),
            _ACCEPT_SOC, self.stepper.dt_s, np.empty((9, width)), np.arange(width), chosen,
            soc, fuel, battery, step_cost, unmet, missed, machine_w)
        if failed >= 0:
            raise self._infeasible(int(failed), float(soc[failed]))
        # the held components: each the level last chosen where it mattered (the first
        # level before)
        i_ema = _held(self.kind == _BY_EMA, chosen)
        if self.power:
            matters = (self.kind == _BY_EMA)[:, None]
            actions = self.ema[i_ema][:, None]
            index = i_ema
        else:
            i_gen = _held(self.kind == _BY_GEN, chosen)
            matters = np.stack([self.kind == _BY_EMA, self.kind == _BY_GEN], axis=1)
            actions = np.stack([self.ema[i_ema], self.gen[i_gen]], axis=1)
            index = i_ema * self.gen.size + i_gen
        s = float(soc[T])
        self._check_final(s)
        return {
            "actions": actions,
            "action_index": index,
            "action_matters": matters,
            "soc": soc,
            "fuel_g": fuel,
            "battery_chemical_j": battery,
            "step_cost_g": step_cost,
            "unmet_demand_j": unmet,
            "missed": missed,
            "machine_power_w": machine_w if self.power else None,
        }

    def _check_final(self, s: float) -> None:
        lo, hi = self.target
        ok = lo - 2 * _ACCEPT_SOC <= s <= hi + 2 * _ACCEPT_SOC
        if not ok:  # pragma: no cover - guaranteed by the boundary lines
            raise RuntimeError(f"DP trajectory ends at SOC {s!r}, violating final={self.final!r}")

    def _infeasible(self, t: int, s: float) -> DPInfeasibleError:
        ref = "the initial " if self.soc_target == self.soc0 else ""
        want = (
            f"a final SOC >= {ref}{self.soc_target:g}" if self.final == "ge" else
            f"a final SOC within {self.tol:g} of {ref}{self.soc_target:g}"
        )
        where = f" from SOC {self.soc0:g}" if t == 0 else f" (from SOC {s:.6g} at step {t})"
        hint = (
            " The plain grid (boundary='none') loses feasible states at its edge; "
            "boundary='line' does not." if self.boundary == "none" else
            " Regeneration is forced while braking and charging is limited by the action "
            "grid: widen the tolerance, use final='ge', or add GEN levels."
        )
        grid = (f"{self.ema.size} power-split levels" if self.power else
                f"{self.ema.size} EMA x {self.gen.size} GEN levels")
        summary = (f"no action sequence of the grid ({grid}) reaches {want} on cycle "
                   f"{self.stepper.cycles[0].name!r}{where}")
        err = DPInfeasibleError(f"{summary}.{hint}")
        err.summary = summary  # without the hint of solve_dp's options (the CLI has none)
        return err


def _held(where: np.ndarray, chosen: np.ndarray) -> np.ndarray:
    """At each step, ``chosen`` at the last step (this one included) where ``where`` holds;
    0 before the first."""
    last = np.where(where, np.arange(where.size), -1)
    np.maximum.accumulate(last, out=last)
    return np.where(last >= 0, chosen[np.maximum(last, 0)], 0)


def _backward(solvers: Sequence[_Solver]) -> None:
    """The backward pass of solvers of one problem that differ only in the final band: the
    first evaluates the plant at the union of their points, step by step, and each takes the
    columns of its own points (a subset: the grid points of its band and the reachable
    band's edges, which every target shares), all in one compiled call a step
    (:func:`~hev_gym.baselines.dp_loops.backward_step`)."""
    lead = solvers[0]
    T, S = lead.T, len(solvers)
    for solver in solvers:
        solver.plan_points()
    if S == 1:
        points = lead._points
    else:
        points = [_union([solver._points[t] for solver in solvers]) for t in range(T)]
    # every target's points in one array, and its nodes in another, by (target, step)
    own_x = np.concatenate([p for solver in solvers for p in solver._points])
    own_n = np.array([[p.size for p in solver._points] for solver in solvers])
    own_start = _offsets(own_n)
    terminal = [solver.terminal_nodes() for solver in solvers]
    node_n = np.array([solver.node_counts(x.size)
                       for solver, (x, _) in zip(solvers, terminal, strict=True)])
    node_start = _offsets(node_n)
    node_x, node_j = np.empty(int(node_n.sum())), np.empty(int(node_n.sum()))
    for s, (x, j) in enumerate(terminal):
        node_x[node_start[s, T]:node_start[s, T + 1]] = x
        node_j[node_start[s, T]:node_start[s, T + 1]] = j
    edges = np.stack([solver._edges for solver in solvers])
    edge_values = np.stack([solver._edge_values for solver in solvers])
    most = max(int(own_n.max()), 1)
    cols, values = np.empty(most, dtype=np.int64), np.empty(most)
    slopes = np.empty(max(int(node_n.max()), 1))
    nothing = np.empty((0, 0))
    for t, socs, nxt, cost in lead.evaluations_backward(points):
        if nxt is None:
            nxt = cost = nothing
        dp_loops.backward_step(t, nxt, cost, socs, edges, edge_values, own_x, own_start,
                               lead.grid, node_x, node_j, node_start, _ACCEPT_SOC, cols,
                               values, slopes)
    for s, solver in enumerate(solvers):
        a, b = node_start[s, 0], node_start[s, T + 1]
        solver.keep_nodes(node_x[a:b], node_j[a:b], node_start[s] - a)
        solver.end_backward()


def _offsets(counts: np.ndarray) -> np.ndarray:
    """For counts (S, K) of consecutive blocks in one array: the start of every block and
    of the one after it, (S, K + 1) (a row's last is the next row's first)."""
    S, K = counts.shape
    flat = np.concatenate(([0], np.cumsum(counts.ravel())))
    return flat[np.arange(S)[:, None] * K + np.arange(K + 1)]


def _union(points: Sequence[np.ndarray]) -> np.ndarray:
    """The sorted union of sorted SOC arrays."""
    return np.unique(np.concatenate(points))
