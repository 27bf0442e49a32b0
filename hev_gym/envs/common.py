"""What the single and the vector env share: argument checking, per-cycle tables, metrics.

Both envs are thin shells over :class:`hev_gym.plant.stepper.CycleStepper`: this module turns
their keyword arguments into an :class:`EnvSettings` (every check, with messages that name
what was wrong and what is valid), precomputes what the observation reads from the trace
(:class:`CycleTables`) and computes an episode's metrics (:func:`episode_metrics`) -- the same
code for floats (single env) and arrays (vector env).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from operator import add
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces

from hev_gym.cycles import JOIN_TOLERANCE_MPS, MAX_SAMPLES, Cycle, list_cycles, load_cycle
from hev_gym.envs.book_keeper import WINDOW_MODES, trace_increments
from hev_gym.envs.observation import (
    FieldSpec,
    Normaliser,
    ObservationIndex,
    field_names,
    observation_fields,
    observation_index,
    observation_space,
)
from hev_gym.envs.reward import (
    REWARD_FAMILIES,
    Interval,
    RewardContext,
    RewardFamily,
    StopRegenCurve,
    end_window_gain,
    feedback_equivalence_factor,
    make_reward,
)
from hev_gym.errors import ParameterError, one_line
from hev_gym.params import check_flag
from hev_gym.plant import kernel
from hev_gym.plant.core import PlantParams, load_params, params_from_mapping
from hev_gym.plant.engine import EngineModel, default_engine
from hev_gym.plant.powertrain import PowertrainSpec, check_em_kw, get_config
from hev_gym.plant.simulation import (
    CHARGE_SUSTAINING_TOLERANCE,
    DEFAULT_SOC_INIT,
    SOC_CORRECTION_EFFICIENCY,
    fuel_g_per_battery_j,
    soc_corrected_fuel_g,
)
from hev_gym.plant.stepper import CycleStepper

__all__ = [
    "ACTION_TYPES",
    "DEFAULTS",
    "OPTION_KEYS",
    "RENDER_MODES",
    "ActionType",
    "CycleTables",
    "EnvSettings",
    "EpisodeCycles",
    "EpisodeTotals",
    "Interval",
    "NormalisedTables",
    "episode_metrics",
    "full_load_fuel_gps",
    "parse_cycles",
    "parse_params",
    "parse_settings",
    "parse_soc_init",
    "stop_regen_curve",
    "write_time_fields",
]

#: the render modes every env accepts (``render()`` itself lives in hev_gym.envs.render)
RENDER_MODES = ("human", "rgb_array")
#: the keys ``reset(options=...)`` accepts
OPTION_KEYS = ("cycle", "soc_init")

#: every keyword argument and its default
DEFAULTS: dict[str, Any] = {
    "config": "C-3",
    "em_kw": 16.0,
    "cycle": "NEDC",
    "soc_init": DEFAULT_SOC_INIT,
    "decision_interval_s": 1,
    "repetitions": None,
    "duration_s": None,
    "reward": "charge-sustaining",
    "reward_weights": None,
    "soc_target": None,
    "soc_band": CHARGE_SUSTAINING_TOLERANCE,
    "charge_sustaining_tolerance": CHARGE_SUSTAINING_TOLERANCE,
    "fuel_window_s": 3600.0,
    "window_mode": "exponential",
    "book_keeper": False,
    "preview_s": 0,
    "terminate_on_soc_limit": False,
    "params": None,
    "engine": None,
    "render_mode": None,
    "action_type": "ema_gen",
    "equivalence_factor_range": (1.5, 4.5),
    "equivalence_factor_feedback": None,
    "stop_decel_mps2": None,
}


@dataclass(frozen=True)
class ActionType:
    """What an ``action_type`` is: its Box, and how the plant step reads it.

    The envs check and clip every action type alike as a value ``u`` in [0, 1] per element
    (``u = (a - low) / (high - low)``); :meth:`action` turns it back into the agent's units
    (the info's ``action``) and :meth:`command` into the value the compiled step takes.
    """

    name: str
    shape: tuple[int, ...]
    low: float
    high: float
    #: the kernel's command mode (hev_gym.plant.kernel.COMMAND_*); None: (EMA, GEN)
    command_mode: int | None
    meaning: str

    def unit(self, a):
        """The action in [0, 1] (floats or arrays)."""
        return a if self.low == 0.0 and self.high == 1.0 else (a - self.low) / (
            self.high - self.low)

    def action(self, u):
        """The action of ``u`` in [0, 1], in the agent's units."""
        return u if self.low == 0.0 and self.high == 1.0 else self.low + u * (
            self.high - self.low)

    def command(self, u, settings: EnvSettings):
        """The value of ``u`` the plant step takes (the fraction, the engine-share action,
        the equivalence factor; with ``settings.equivalence_factor_feedback`` the envs call
        :meth:`EnvSettings.feedback_command` instead)."""
        if self.name == "equivalence_factor":
            s_lo, s_hi = settings.equivalence_factor_range
            return s_lo + u * (s_hi - s_lo)
        return self.action(u)


#: what the action is: the thesis' (EMA, GEN); or the machine/engine power split itself, as
#: a fraction of the machines' feasible power range (Plant.power_limits), as the engine-share
#: action (hev_gym.plant.commands), or as the equivalence factor of an ECMS that resolves it
ACTION_TYPES: dict[str, ActionType] = {
    t.name: t for t in (
        ActionType("ema_gen", (2,), 0.0, 1.0, None, "(EMA, GEN)"),
        ActionType("power_split", (1,), 0.0, 1.0, kernel.COMMAND_FRACTION,
                   "the machine power fraction"),
        ActionType("engine_share", (1,), -1.0, 1.0, kernel.COMMAND_ENGINE_SHARE,
                   "the engine-share action"),
        ActionType("equivalence_factor", (1,), -1.0, 1.0, kernel.COMMAND_EQUIVALENCE,
                   "the equivalence factor"),
    )
}

_SOC_LIMIT_TOLERANCE = 1e-9  # SOC this close to a window bound has reached it


#: the reference stop of :func:`stop_regen_curve`: from 144 km/h (above every shipped
#: cycle's top speed but the 180 km/h of none), from SOC 0.7 (room for the charge it
#: returns), at a constant deceleration (the env's ``stop_decel_mps2``; default
#: :data:`REFERENCE_STOP_DECEL_MPS2`)
REFERENCE_STOP_SPEED_MPS = 40.0
REFERENCE_STOP_SOC_INIT = 0.7
#: the default deceleration of the reference stop: a causal controller does not know how hard
#: the trip's last stop will be, and a harder one returns less (the machines' and the
#: battery's power limits cap it). Chosen with ``python -m hev_gym.experiments.harder_cycles
#: --stop-decels ...`` on the training cycles and their time-compressed versions (docs/agents.md
#: "How far the charge sustenance carries")
REFERENCE_STOP_DECEL_MPS2 = 1.2
_STOP_REGEN_CACHE: dict[tuple, StopRegenCurve] = {}


def stop_regen_curve(config: PowertrainSpec, em_kw: float, params: PlantParams,
                     engine: EngineModel | None = None,
                     decel_mps2: float = REFERENCE_STOP_DECEL_MPS2) -> StopRegenCurve:
    """The SOC a stop returns to this powertrain's battery by the speed it starts from, for
    the ``soc-feedback`` reward's and ``aecms-split``'s reference (SOC_target − R(v)):
    measured on the plant over the reference stop (from :data:`REFERENCE_STOP_SPEED_MPS` at
    ``decel_mps2``) with the thesis' braking (EMA = GEN = 0). At a
    constant deceleration a stop from v is the reference stop's tail from v, so one run gives
    the whole curve: R(v) is the SOC gained from the moment the speed is v to the standstill.
    It counts what the machines, the axles and the battery take (at 1.2 m/s², C-3 16 kW: 0.032
    from 50 km/h, 0.123 from 120 km/h; P-4 16 kW, one machine on the rear axle: 0.012 and
    0.057).
    Computed once per powertrain and parameter set (about 0.1 s)."""
    key = (repr(config), float(em_kw), params, float(decel_mps2)) if engine is None else None
    if key is not None and key in _STOP_REGEN_CACHE:
        return _STOP_REGEN_CACHE[key]
    from hev_gym.plant.simulation import simulate

    v0, a = REFERENCE_STOP_SPEED_MPS, float(decel_mps2)
    speed = np.maximum(v0 - a * np.arange(math.ceil(v0 / a) + 1), 0.0)
    stop = Cycle("reference-stop", np.arange(speed.size, dtype=np.float64), speed,
                 np.zeros(speed.size), "hev_gym.envs.common.stop_regen_curve")
    soc = simulate(config, stop, em_kw=em_kw, ema=0.0, gen=0.0,
                   soc_init=REFERENCE_STOP_SOC_INIT, params=params, engine=engine,
                   record=True)["history"]["soc"]
    before = np.concatenate(([REFERENCE_STOP_SOC_INIT], soc))  # SOC when the speed is speed[k]
    gained = np.maximum(before[-1] - before, 0.0)
    curve = StopRegenCurve(speed[::-1].copy(), gained[::-1].copy())
    if key is not None:
        if len(_STOP_REGEN_CACHE) >= 256:  # bounded: a sweep over parameter sets
            _STOP_REGEN_CACHE.clear()
        _STOP_REGEN_CACHE[key] = curve
    return curve


@dataclass(frozen=True)
class EnvSettings:
    """The checked keyword arguments (see the env's docstring for their meaning)."""

    config: PowertrainSpec
    em_kw: float
    cycles: tuple[Cycle, ...]
    soc_init: tuple[float, float]  #: (low, high); low == high for a fixed value
    decision_steps: int  #: plant steps per env step
    repetitions: int | None
    duration_steps: int | None
    reward: str
    reward_weights: Mapping[str, float] | None
    soc_target: float | None
    soc_band: float
    charge_sustaining_tolerance: float
    fuel_window_s: float
    window_mode: str
    book_keeper: bool
    preview_s: int
    terminate_on_soc_limit: bool
    params: PlantParams
    engine: EngineModel | None
    render_mode: str | None
    dt_s: float = 1.0  #: plant step (every Cycle is 1 Hz)
    action_type: str = "ema_gen"  #: ACTION_TYPES
    #: the equivalence factors of the equivalence-factor action's ends (-1 and 1)
    equivalence_factor_range: tuple[float, float] = (1.5, 4.5)
    #: (s0, kp, kp_end): the equivalence-factor action corrects the adaptive ECMS of these
    #: gains (:meth:`feedback_command`); None: the action maps onto the range alone
    equivalence_factor_feedback: tuple[float, float, float] | None = None
    #: the deceleration of the reference stop R(v) is measured over (:attr:`stop_regen`)
    stop_decel_mps2: float = REFERENCE_STOP_DECEL_MPS2

    def feedback_command(self, u, soc, soc_target, speed_mps, remaining):
        """The equivalence factor of the action ``u`` (in [0, 1]) with
        ``equivalence_factor_feedback`` = (s0, kp, kp_end): the adaptive ECMS ``s0 + (kp +
        kp_end g) (SOC_ref - SOC)`` (SOC_ref = ``soc_target`` − :attr:`stop_regen`
        (``speed_mps``); g the end-window gain of ``remaining``, the episode's time still to
        run as a fraction of its duration) -- the ``soc-feedback`` reward's greedy optimum
        with those weights -- moved by the action by up to half the
        ``equivalence_factor_range``'s width times (1 − g), inside the range: over the
        episode's last 30 % the action's authority fades, so that the feedback alone brings
        the charge home (floats or arrays)."""
        s0, kp, kp_end = self.equivalence_factor_feedback
        s_lo, s_hi = self.equivalence_factor_range
        g = end_window_gain(remaining)
        centre = feedback_equivalence_factor(s0, kp, kp_end, soc,
                                             soc_target - self.stop_regen(speed_mps), remaining)
        return np.clip(centre + (u - 0.5) * (s_hi - s_lo) * (1.0 - g), s_lo, s_hi)

    def plant_command(self, u, soc, soc_target, speed_mps, remaining):
        """The value the plant step takes for a power-command action ``u`` (in [0, 1],
        ``ActionType.unit``) at a step that starts at ``soc`` and ``speed_mps`` with
        ``remaining`` of the episode still to run: :meth:`ActionType.command`, or
        :meth:`feedback_command` with ``equivalence_factor_feedback`` (floats or arrays)."""
        if self.equivalence_factor_feedback is None:
            return self.action.command(u, self)
        return self.feedback_command(u, soc, soc_target, speed_mps, remaining)

    @property
    def action(self) -> ActionType:
        return ACTION_TYPES[self.action_type]

    @property
    def fields(self) -> tuple[FieldSpec, ...]:
        return observation_fields(self.book_keeper, self.preview_s)

    @property
    def soc_window(self) -> tuple[float, float]:
        b = self.params.battery
        return b.soc_min, b.soc_max

    def episode_steps(self, cycle: Cycle) -> int:
        if self.duration_steps is not None:
            return self.duration_steps
        return (self.repetitions or 1) * (cycle.n_samples - 1)

    def soc_at_limit(self, soc):
        lo, hi = self.soc_window
        return (soc <= lo + _SOC_LIMIT_TOLERANCE) | (soc >= hi - _SOC_LIMIT_TOLERANCE)

    @cached_property
    def stop_regen(self) -> StopRegenCurve:
        """The SOC a stop returns to this powertrain's battery by the speed it starts from
        at :attr:`stop_decel_mps2` (:func:`stop_regen_curve`); held by the settings, since
        the equivalence-factor feedback reads it every step and the curve cache's key
        (the spec's repr) costs more than the step's plant."""
        return stop_regen_curve(self.config, self.em_kw, self.params, self.engine,
                                self.stop_decel_mps2)

    def make_reward(self, engine: EngineModel) -> RewardFamily:
        p = self.params
        ctx = RewardContext(
            dt_s=self.dt_s,
            fuel_g_per_battery_j=fuel_g_per_battery_j(p.fuel.lhv_j_per_g),
            soc_min=p.battery.soc_min,
            soc_max=p.battery.soc_max,
            full_load_fuel_gps=(full_load_fuel_gps(engine)
                                if REWARD_FAMILIES[self.reward].full_load_reference else None),
            soc_band=self.soc_band,
            lhv_j_per_g=p.fuel.lhv_j_per_g,
            stop_regen=(self.stop_regen if REWARD_FAMILIES[self.reward].kinetic_reference
                        else None),
        )
        return make_reward(self.reward, ctx, self.reward_weights)

    def make_stepper(self, cycles: Sequence[Cycle], num_vehicles: int) -> CycleStepper:
        return CycleStepper(
            self.config, self.em_kw, cycles, num_vehicles, self.params, self.engine
        )


def full_load_fuel_gps(engine: EngineModel) -> float:
    """The engine's highest fuel rate (full load over its speed range) [g/s]."""
    w = np.linspace(engine.idle_speed_radps, engine.max_speed_radps, 256)
    return float(np.max(engine.fuel_rate_gps(w, engine.max_torque_nm(w))))


# ---------------------------------------------------------------------------- checks


def _is_number(x: Any) -> bool:
    return not isinstance(x, bool) and isinstance(x, (int, float, np.integer, np.floating))


def _finite(name: str, x: Any) -> float:
    if not _is_number(x) or not math.isfinite(x):
        raise ParameterError(f"{name} must be a finite number, got {x!r}")
    return float(x)


def _whole_seconds(name: str, x: Any, dt_s: float, allow_none: bool = False) -> int | None:
    if x is None and allow_none:
        return None
    what = "a whole number of seconds >= 1 (the plant steps 1 s)"
    if not _is_number(x) or not math.isfinite(x) or x < dt_s or x / dt_s != round(x / dt_s):
        raise ParameterError(f"{name} must be {what}, got {x!r}")
    return round(x / dt_s)




def _load_one_cycle(c: Any) -> Cycle:
    if isinstance(c, Cycle):
        return c
    if isinstance(c, (str, os.PathLike)):
        return load_cycle(c)
    raise ParameterError(
        f"cycle must be a shipped cycle name ({', '.join(list_cycles())}), the path of a CSV "
        f"file, a hev_gym.Cycle, or a list of these; got {type(c).__name__} {c!r}"
    )


def parse_cycles(value: Any) -> tuple[Cycle, ...]:
    """The ``cycle`` argument as a non-empty tuple of cycles."""
    if isinstance(value, (list, tuple)):
        if not value:
            raise ParameterError("cycle: an empty list; give at least one cycle")
        return tuple(_load_one_cycle(c) for c in value)
    return (_load_one_cycle(value),)


def parse_soc_init(value: Any, params: PlantParams) -> tuple[float, float]:
    """``soc_init`` (a value, or a (low, high) range) as (low, high) inside the SOC window."""
    lo_w, hi_w = params.battery.soc_min, params.battery.soc_max
    window = f"the battery's SOC window [{lo_w:g}, {hi_w:g}]"
    if isinstance(value, (list, tuple, np.ndarray)):
        if len(value) != 2:
            raise ParameterError(f"soc_init: a range must be (low, high), got {value!r}")
        lo = _finite("soc_init low", value[0])
        hi = _finite("soc_init high", value[1])
        if lo > hi:
            raise ParameterError(f"soc_init range ({lo:g}, {hi:g}) has low > high")
    else:
        lo = hi = _finite("soc_init", value)
    if lo < lo_w or hi > hi_w:
        raise ParameterError(f"soc_init {value!r} must lie inside {window}")
    return lo, hi


def parse_params(value: Any) -> PlantParams:
    """``params`` (a PlantParams, a mapping of sections, a TOML path, or None) as PlantParams."""
    if value is None:
        return PlantParams()
    if isinstance(value, PlantParams):
        return value
    if isinstance(value, Mapping):
        return params_from_mapping(value, where="params")
    if isinstance(value, (str, os.PathLike)):
        return load_params(Path(value))
    raise ParameterError(
        "params must be a hev_gym.PlantParams, a dict of sections like {'battery': {...}} or "
        f"the path of a TOML parameter file; got {type(value).__name__}"
    )


#: the longest speed preview of the observation [s] (one value per second, per sub-env)
MAX_PREVIEW_S = 3600
#: the most plant steps of an episode (``duration_s``, or ``repetitions`` x the cycle): those
#: of the longest cycle a trace may hold (about 116 days at 1 Hz), the length
#: ``Cycle.for_duration`` and ``hev-gym evaluate --duration-s`` take too. The env repeats the
#: trace lazily, so the bound is not for memory: it keeps the episode's step counts and
#: distances exact in the int64 and float64 arrays that hold them.
MAX_EPISODE_STEPS = MAX_SAMPLES - 1


def parse_settings(**kwargs: Any) -> EnvSettings:
    """Check the env's keyword arguments (unknown ones are errors)."""
    unknown = sorted(set(kwargs) - set(DEFAULTS))
    if unknown:
        raise ParameterError(
            f"unknown argument(s) {', '.join(unknown)}; valid: {', '.join(DEFAULTS)}"
        )
    a = {**DEFAULTS, **kwargs}
    params = parse_params(a["params"])
    config = get_config(a["config"])
    em_kw = check_em_kw("em_kw", a["em_kw"])
    cycles = parse_cycles(a["cycle"])
    soc_init = parse_soc_init(a["soc_init"], params)
    dt = 1.0
    decision = _whole_seconds("decision_interval_s", a["decision_interval_s"], dt)
    if a["repetitions"] is not None and a["duration_s"] is not None:
        raise ParameterError(
            "give the episode length as repetitions=N (cycles back to back) or duration_s=T, "
            "not both"
        )
    reps = a["repetitions"]
    if reps is not None:
        most = min(MAX_EPISODE_STEPS // (c.n_samples - 1) for c in cycles)
        if isinstance(reps, bool) or not isinstance(reps, (int, np.integer)) or not (
                1 <= reps <= most):
            raise ParameterError(
                f"repetitions must be a whole number in [1, {most}] (an episode is at most "
                f"{MAX_EPISODE_STEPS} steps of {dt:g} s), got {one_line(reps)}")
    duration = _whole_seconds("duration_s", a["duration_s"], dt, allow_none=True)
    if duration is not None and duration > MAX_EPISODE_STEPS:
        raise ParameterError(f"duration_s must be a whole number of seconds in [1, "
                             f"{MAX_EPISODE_STEPS}] (about 116 days), got {a['duration_s']!r}")
    if a["reward"] not in REWARD_FAMILIES:
        raise ParameterError(f"unknown reward {a['reward']!r}; valid: {', '.join(REWARD_FAMILIES)}")
    soc_target = a["soc_target"]
    if soc_target is not None:
        soc_target = _finite("soc_target", soc_target)
        lo_w, hi_w = params.battery.soc_min, params.battery.soc_max
        if not lo_w <= soc_target <= hi_w:
            raise ParameterError(
                f"soc_target {soc_target:g} must lie inside the battery's SOC window "
                f"[{lo_w:g}, {hi_w:g}] (or None: the episode's initial SOC)"
            )
    soc_band = _finite("soc_band", a["soc_band"])
    tol = _finite("charge_sustaining_tolerance", a["charge_sustaining_tolerance"])
    if soc_band < 0 or tol < 0:
        raise ParameterError("soc_band and charge_sustaining_tolerance must be >= 0")
    window_s = _finite("fuel_window_s", a["fuel_window_s"])
    if window_s <= 0:
        raise ParameterError(f"fuel_window_s must be > 0 s, got {a['fuel_window_s']!r}")
    if a["window_mode"] not in WINDOW_MODES:
        raise ParameterError(
            f"window_mode must be one of {', '.join(WINDOW_MODES)}, got {a['window_mode']!r}"
        )
    if a["window_mode"] == "block" and window_s != round(window_s):
        raise ParameterError(
            f"a block window must be whole seconds, got fuel_window_s={window_s!r}")
    preview = a["preview_s"]
    if isinstance(preview, bool) or not isinstance(preview, (int, np.integer)) or not (
            0 <= preview <= MAX_PREVIEW_S):
        raise ParameterError(f"preview_s must be a whole number of seconds in [0, {MAX_PREVIEW_S}]"
                         f", got {preview!r}")
    engine = a["engine"]
    if engine is not None and not all(
        hasattr(engine, m) for m in ("fuel_rate_gps", "max_torque_nm", "idle_speed_radps")
    ):
        raise ParameterError(
            "engine must be an engine model (hev_gym.plant.engine.WillansEngine, MapEngine) or "
            f"None, got {type(engine).__name__}"
        )
    render_mode = a["render_mode"]
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ParameterError(
            f"render_mode must be None or one of {', '.join(RENDER_MODES)}, got {render_mode!r}"
        )
    if a["action_type"] not in ACTION_TYPES:
        raise ParameterError(
            f"action_type must be one of {', '.join(ACTION_TYPES)}, got {a['action_type']!r}"
        )
    if a["action_type"] in ("engine_share", "equivalence_factor") and engine is not None and (
        not kernel.supports(engine)
    ):
        raise ParameterError(
            f"action_type={a['action_type']!r} needs the compiled plant step, which has no "
            f"fuel model for {type(engine).__name__} (WillansEngine and MapEngine have one)"
        )
    ef = a["equivalence_factor_range"]
    if not (isinstance(ef, (list, tuple)) and len(ef) == 2):
        raise ParameterError(f"equivalence_factor_range must be (low, high), got {ef!r}")
    ef = (_finite("equivalence_factor_range low", ef[0]),
          _finite("equivalence_factor_range high", ef[1]))
    if not 0.0 < ef[0] < ef[1]:
        raise ParameterError(
            f"equivalence_factor_range must be (low, high) with 0 < low < high, got {ef!r}"
        )
    fb = a["equivalence_factor_feedback"]
    if fb is not None:
        if a["action_type"] != "equivalence_factor":
            raise ParameterError(
                "equivalence_factor_feedback applies to action_type='equivalence_factor' only; "
                f"action_type is {a['action_type']!r}"
            )
        if not (isinstance(fb, (list, tuple)) and len(fb) == 3):
            raise ParameterError(
                f"equivalence_factor_feedback must be (s0, kp, kp_end) or None, got {fb!r}")
        fb = tuple(_finite(f"equivalence_factor_feedback {k}", v)
                   for k, v in zip(("s0", "kp", "kp_end"), fb, strict=True))
        if not (fb[0] > 0.0 and fb[1] >= 0.0 and fb[2] >= 0.0):
            raise ParameterError(
                f"equivalence_factor_feedback must be (s0, kp, kp_end) with s0 > 0 and "
                f"kp, kp_end >= 0, got {fb!r}"
            )
    decel = a["stop_decel_mps2"]
    if decel is None:
        decel = REFERENCE_STOP_DECEL_MPS2
    decel = _finite("stop_decel_mps2", decel)
    if not 0.1 <= decel <= 10.0:
        raise ParameterError(f"stop_decel_mps2 must be in [0.1, 10] m/s² (or None: "
                         f"{REFERENCE_STOP_DECEL_MPS2:g}), got {decel!r}")
    settings = EnvSettings(
        stop_decel_mps2=decel,
        action_type=a["action_type"],
        equivalence_factor_range=ef,
        equivalence_factor_feedback=fb,
        config=config,
        em_kw=em_kw,
        cycles=cycles,
        soc_init=soc_init,
        decision_steps=decision,
        repetitions=None if reps is None else int(reps),
        duration_steps=duration,
        reward=a["reward"],
        reward_weights=a["reward_weights"],
        soc_target=soc_target,
        soc_band=soc_band,
        charge_sustaining_tolerance=tol,
        fuel_window_s=window_s,
        window_mode=a["window_mode"],
        book_keeper=check_flag("book_keeper", a["book_keeper"]),
        preview_s=int(preview),
        terminate_on_soc_limit=check_flag("terminate_on_soc_limit", a["terminate_on_soc_limit"]),
        params=params,
        engine=engine,
        render_mode=render_mode,
    )
    # weights: checked now, so that a typo fails at construction
    settings.make_reward(engine if engine is not None else default_engine())
    for c in cycles:
        check_cycle(settings, c)
    return settings


def check_cycle(settings: EnvSettings, cycle: Cycle) -> None:
    """A cycle driven more than once per episode must end at the speed it starts at."""
    n = cycle.n_samples - 1
    if settings.episode_steps(cycle) > n:
        jump = abs(float(cycle.speed_mps[-1]) - float(cycle.speed_mps[0]))
        if jump > JOIN_TOLERANCE_MPS:
            raise ParameterError(
                f"cycle {cycle.name!r} ends at {cycle.speed_mps[-1]:.4g} m/s but starts at "
                f"{cycle.speed_mps[0]:.4g} m/s: an episode of "
                f"{settings.episode_steps(cycle)} s repeats it, so it must end at the speed it "
                "starts at (trim or pad the trace, or make the episode one cycle long)"
            )


def parse_options(
    options: Mapping[str, Any] | None, settings: EnvSettings, vector: bool = False
):
    """``reset(options=...)``: (cycles or None, soc_init range or None). The vector env also
    takes ``reset_mask`` (checked by it)."""
    if options is None:
        return None, None
    if not isinstance(options, Mapping):
        raise ParameterError(f"options must be a dict, got {type(options).__name__}")
    valid = (*OPTION_KEYS, "reset_mask") if vector else OPTION_KEYS
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ParameterError(
            f"unknown reset option(s) {', '.join(unknown)}; valid: {', '.join(valid)}"
        )
    cycles = None
    if options.get("cycle") is not None:
        cycles = parse_cycles(options["cycle"])
        for c in cycles:
            check_cycle(settings, c)
    soc = None
    if options.get("soc_init") is not None:
        soc = parse_soc_init(options["soc_init"], settings.params)
    return cycles, soc


# ---------------------------------------------------------------------------- tables


class CycleTables:
    """What the observation reads from the traces, for every known cycle, end to end.

    Cycle ``c`` occupies entries ``off[c] ... off[c] + n[c]`` (its ``n + 1`` samples); the
    per-step arrays hold the step that *starts* at each sample (the end sample's entry is 0):
    ``speed`` [m/s], ``accel`` [m/s²], ``wheel_kw`` (the plant's demanded wheel power),
    ``cum_dist`` (distance from the cycle's start) [m], ``bk_rows`` ``(S, Q)`` (the Book
    Keeper's trace increments).
    Cycles are added (never removed) as ``reset(options={"cycle": ...})`` brings new ones.
    """

    def __init__(self, settings: EnvSettings) -> None:
        self.settings = settings
        self.cycles: list[Cycle] = []
        self._parts: dict[str, list[np.ndarray]] = {
            k: [] for k in ("speed", "accel", "wheel_kw", "cum_dist", "bk_rows")
        }
        ints: dict[str, list[int]] = {"n": [], "off": [], "episode_steps": []}
        floats: dict[str, list[float]] = {"dist": [], "episode_dist": [], "final_speed": []}
        self._ints, self._floats = ints, floats
        for c in settings.cycles:
            self.index_of(c)

    def index_of(self, cycle: Cycle) -> int:
        """The index of ``cycle``, adding it if it is new."""
        for i, c in enumerate(self.cycles):
            if c is cycle or c == cycle:
                return i
        self._add(cycle)
        return len(self.cycles) - 1

    def _add(self, cycle: Cycle) -> None:
        s = self.settings
        v = cycle.speed_mps
        n = v.size - 1
        dt = s.dt_s
        step_dist = 0.5 * (v[:-1] + v[1:]) * dt
        cum = np.concatenate(([0.0], np.cumsum(step_dist)))
        accel = np.zeros(n + 1)
        accel[:-1] = np.diff(v) / dt
        wheel_kw = np.zeros(n + 1)
        wheel_kw[:-1] = _wheel_power_w(s, cycle) * 1e-3
        e = s.episode_steps(cycle)
        reps, rest = divmod(e, n)
        self._parts["speed"].append(v)
        self._parts["accel"].append(accel)
        self._parts["wheel_kw"].append(wheel_kw)
        self._parts["cum_dist"].append(cum)
        self._parts["bk_rows"].append(
            trace_increments(v, dt, s.params.control.cruise_accel_threshold_mps2)
        )
        self._ints["off"].append(sum(self._ints["n"]) + len(self._ints["n"]))
        self._ints["n"].append(n)
        self._ints["episode_steps"].append(e)
        self._floats["dist"].append(float(cum[-1]))
        self._floats["episode_dist"].append(reps * float(cum[-1]) + float(cum[rest]))
        self._floats["final_speed"].append(float(v[n] if rest == 0 else v[rest]))
        self.cycles.append(cycle)
        for k, parts in self._parts.items():
            setattr(self, k, np.concatenate(parts))
        for k, vals in self._ints.items():
            setattr(self, k, np.array(vals, dtype=np.int64))
        for k, vals in self._floats.items():
            setattr(self, k, np.array(vals, dtype=np.float64))
        self.names = [c.name for c in self.cycles]
        self.n_list = list(self._ints["n"])


def _wheel_power_w(settings: EnvSettings, cycle: Cycle) -> np.ndarray:
    """The plant's demanded wheel power of every step of ``cycle`` [W] (it depends on the
    trace and the powertrain only, not on SOC or the action): the stepper's kinematics."""
    return settings.make_stepper([cycle], 1).kinematics_of(0).wheel_w


# ---------------------------------------------------------------------------- metrics


def episode_metrics(
    *,
    params: PlantParams,
    tolerance: float,
    fuel_g,
    battery_j,
    unmet_j,
    missed_steps,
    soc_init,
    soc_final,
    distance_m,
    duration_s,
    dt_s: float,
    episode_return,
    reward_terms: Mapping[str, Any],
) -> dict[str, Any]:
    """An episode's physical metrics (floats, or arrays of shape (N,)), as in
    :meth:`hev_gym.plant.simulation.SimulationResult.record`; ``episode_return`` is the sum of
    the rewards, ``reward_terms`` the episode's sums of each weighted term. The physical
    metrics do not depend on the reward."""
    fuel = params.fuel
    corrected = soc_corrected_fuel_g(fuel_g, battery_j, fuel.lhv_j_per_g)
    delta = soc_final - soc_init
    return {
        "fuel_g": fuel_g,
        "fuel_l_per_100km": fuel.l_per_100km(fuel_g, distance_m),
        "soc_corrected_fuel_g": corrected,
        "soc_corrected_fuel_l_per_100km": fuel.l_per_100km(corrected, distance_m),
        "soc_correction_efficiency": SOC_CORRECTION_EFFICIENCY,
        "soc_init": soc_init,
        "soc_final": soc_final,
        "delta_soc": delta,
        "charge_sustaining": abs(delta) <= tolerance,
        "charge_sustaining_tolerance": tolerance,
        "battery_chemical_j": battery_j,
        "unmet_demand_j": unmet_j,
        "trace_missed_s": missed_steps * dt_s,
        "distance_km": distance_m * 1e-3,
        "duration_s": duration_s,
        "reward": episode_return,
        "reward_terms": dict(reward_terms),
    }


@dataclass(frozen=True)
class NormalisedTables:
    """The trace-backed observation fields, normalised once per table (see
    :class:`hev_gym.envs.observation.Normaliser`)."""

    speed: np.ndarray  #: ``speed_mps`` at every sample
    accel: np.ndarray  #: ``accel_mps2`` of the step starting at every sample
    wheel: np.ndarray  #: ``wheel_power_kw`` of the step starting at every sample
    preview: np.ndarray  #: ``speed_preview_mps`` at every sample
    final_speed: np.ndarray  #: ``speed_mps`` at each cycle's episode end
    end_accel: float  #: ``accel_mps2`` at the episode end (no upcoming step: 0)
    end_wheel: float  #: ``wheel_power_kw`` at the episode end (0)

    #: the fields these tables fill (the Normaliser's ``prenormalised``)
    FIELDS = ("speed_mps", "accel_mps2", "wheel_power_kw", "speed_preview_mps")

    @classmethod
    def build(cls, normaliser: Any, tables: CycleTables, preview: bool) -> NormalisedTables:
        t = normaliser.table
        return cls(
            speed=t("speed_mps", tables.speed),
            accel=t("accel_mps2", tables.accel),
            wheel=t("wheel_power_kw", tables.wheel_kw),
            preview=t("speed_preview_mps", tables.speed) if preview else tables.speed[:0],
            final_speed=t("speed_mps", tables.final_speed),
            end_accel=float(t("accel_mps2", np.zeros(1))[0]),
            end_wheel=float(t("wheel_power_kw", np.zeros(1))[0]),
        )


#: the action: (EMA, GEN)
ACTION_SHAPE = (2,)


def init_common(env: Any, kwargs: dict[str, Any]) -> tuple[spaces.Box, spaces.Box]:
    """What the single and the vector env set up alike from the env arguments: settings,
    render mode, observation fields and names, normaliser, cycle tables. Returns the
    (single) observation and action spaces."""
    env.settings = s = parse_settings(**kwargs)
    env.render_mode = s.render_mode
    env.fields = s.fields
    #: the name of every observation element, in order
    env.observation_field_names = field_names(s.fields)
    env._normalise = Normaliser(s.fields, NormalisedTables.FIELDS)
    env._index = observation_index(s.fields)
    env._tables = CycleTables(s)
    t = s.action
    action_space = spaces.Box(t.low, t.high, t.shape, dtype=np.float32)
    return observation_space(s.fields), action_space


# ---------------------------------------------------------------------------- the step
# What both envs' step does alike, on floats (single env) or arrays of shape (N,) (vector
# env): the interval's sums, the episode's totals and the time-only fields of the
# observation (the reward of an interval is its family's RewardFamily.reward).


class EpisodeTotals:
    """An episode's running sums, for its metrics: floats (``num`` None: the single env) or
    arrays of shape (num,) (the vector env's sub-envs)."""

    def __init__(self, n_terms: int, num: int | None = None) -> None:
        self._n_terms = n_terms
        self._num = num
        self.clear()

    def clear(self, index: np.ndarray | None = None) -> None:
        """Zero the sums (of the sub-envs ``index`` only, if given)."""
        if index is not None:
            for x in (self.fuel_g, self.battery_j, self.unmet_j, self.missed_steps,
                      self.reward, *self.reward_terms):
                x[index] = 0
            return
        if self._num is None:
            self.fuel_g = self.battery_j = self.unmet_j = self.reward = 0.0
            self.missed_steps = 0
            self.reward_terms = [0.0] * self._n_terms
        else:
            n = self._num
            self.fuel_g, self.battery_j, self.unmet_j, self.reward = (
                np.zeros(n) for _ in range(4))
            self.missed_steps = np.zeros(n, dtype=np.int64)
            self.reward_terms = [np.zeros(n) for _ in range(self._n_terms)]

    def add(self, interval: Interval, reward, weighted_terms: Mapping[str, Any]) -> None:
        """Add one env step (``weighted_terms`` by name, in the order of the family's terms)."""
        self.fuel_g += interval.fuel_g
        self.battery_j += interval.battery_j
        self.unmet_j += interval.unmet_j
        self.missed_steps += interval.missed_steps
        self.reward += reward
        self.reward_terms = list(map(add, self.reward_terms, weighted_terms.values()))

    def metrics(self, settings: EnvSettings, term_names: Sequence[str], *, soc_init, soc_final,
                distance_m, duration_s) -> dict[str, Any]:
        """The episode's metrics (:func:`episode_metrics`)."""
        return episode_metrics(
            params=settings.params,
            tolerance=settings.charge_sustaining_tolerance,
            fuel_g=self.fuel_g,
            battery_j=self.battery_j,
            unmet_j=self.unmet_j,
            missed_steps=self.missed_steps,
            soc_init=soc_init,
            soc_final=soc_final,
            distance_m=distance_m,
            duration_s=duration_s,
            dt_s=settings.dt_s,
            episode_return=self.reward,
            reward_terms=dict(zip(term_names, self.reward_terms, strict=True)),
        )


class EpisodeCycles(NamedTuple):
    """Per sub-env (or per observation-table row) copies of its cycle's table entries."""

    n: np.ndarray  #: plant steps of one pass of the cycle
    off: np.ndarray  #: the cycle's first entry in the tables
    E: np.ndarray  #: plant steps of the episode
    ep_dist: np.ndarray  #: the episode's distance [m]
    cycle_dist: np.ndarray  #: one pass's distance [m]
    final_speed: np.ndarray  #: ``speed_mps`` at the episode's end, normalised
    has_dist: np.ndarray  #: ep_dist > 0
    all_have_dist: bool

    @classmethod
    def of(cls, tables: CycleTables, ntab: NormalisedTables, ci: np.ndarray) -> EpisodeCycles:
        """The entries of the cycles ``ci`` (table indices, an int array)."""
        ep_dist = tables.episode_dist[ci]
        has_dist = ep_dist > 0.0
        return cls(
            n=tables.n[ci], off=tables.off[ci], E=tables.episode_steps[ci], ep_dist=ep_dist,
            cycle_dist=tables.dist[ci], final_speed=ntab.final_speed[ci],
            has_dist=has_dist, all_have_dist=bool(has_dist.all()),
        )


def write_time_fields(x: np.ndarray, index: ObservationIndex, ntab: NormalisedTables,
                      tables: CycleTables, e, t, rep, c: EpisodeCycles) -> None:
    """The observation fields that depend on the episode's time only, physical (those of
    :data:`NormalisedTables.FIELDS` already normalised), into ``x`` (D, M): speed,
    acceleration and wheel power of the upcoming step, time and distance remaining, the
    preview; at the plant steps ``e`` (int arrays (M,); ``t = e % n``, ``rep = e // n``) of
    the cycles ``c`` (one per column: the sub-envs, or the rows of an observation table)."""
    E = c.E
    k = c.off + t
    np.take(ntab.speed, k, out=x[index.speed])
    np.take(ntab.accel, k, out=x[index.accel])
    np.take(ntab.wheel, k, out=x[index.wheel_power])
    ended = e >= E
    if ended.any():  # no upcoming step: the final speed, no acceleration, no demand
        x[index.speed, ended] = c.final_speed[ended]
        x[index.accel, ended] = ntab.end_accel
        x[index.wheel_power, ended] = ntab.end_wheel
    np.divide(E - e, E, out=x[index.time_remaining])
    covered = rep * c.cycle_dist
    covered += np.take(tables.cum_dist, k)
    left = x[index.distance_remaining]
    if c.all_have_dist:
        np.subtract(c.ep_dist, covered, out=left)
        np.divide(left, c.ep_dist, out=left)
    else:
        left[:] = 0.0
        np.divide(c.ep_dist - covered, c.ep_dist, out=left, where=c.has_dist)
    horizon = index.preview.stop - index.preview.start
    if horizon:
        ahead = e + np.arange(1, horizon + 1)[:, None]  # (H, M)
        x[index.preview] = ntab.preview[(ahead - 1) % c.n + 1 + c.off] * (ahead <= E)
