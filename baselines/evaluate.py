"""The evaluation protocol: one policy, one configuration, one cycle, metrics on one scale.

``evaluate(policy, ...)`` drives one deterministic episode of ``hev_gym/PowerManager-v0`` with
the named baseline (through its SB3-style ``predict``) and returns the env's episode metrics
plus ``percent_above_dp``: how much more fuel the policy used than the dynamic-programming
optimum over the full machine/engine power split (``solve_dp(control="power_split")``) on the
same configuration, cycle and initial SOC *ending with at least the policy's own final SOC*
(equal final-SOC conditions, so the raw fuels compare; DP is cached on disk, see
:func:`dp_reference`). It is below every (EMA, GEN) baseline on every shipped cycle for C-3
and P-4 (measured, docs/dp.md: by 0.2 % at the least, THESIS-HIGHWAY), which the
(EMA, GEN)-grid DP is not (some baselines come out below it, by up to 3.0 %:
docs/baselines.md); the power-split ECMS
(``ecms-split``, ``aecms-split``), which resolves the split over 41 levels plus the
engine-alone command, comes out up to about 1 % below it on the 200 s cycles: DP's
discretisation. ``percent_above_own_dp`` compares with DP over the policy's own action space
(its track, :data:`TRACKS`).
``hev-gym evaluate`` prints the same as JSON.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from hev_gym.cycles import Cycle, CycleError, load_cycle
from hev_gym.errors import ParameterError
from hev_gym.plant.powertrain import get_config
from hev_gym.plant.simulation import DEFAULT_SOC_INIT

ENV_ID = "hev_gym/PowerManager-v0"
#: the thesis' table for each shipped cycle (Tables 7.1 ECE/urban, 7.2 highway, 7.3 NEDC)
THESIS_TABLE_FOR_CYCLE = {
    "ECE-15": "urban",
    "THESIS-URBAN": "urban",
    "THESIS-HIGHWAY": "highway",
    "HWFET": "highway",
    "NEDC": "nedc",
    "THESIS-NEDC": "nedc",
}
#: DP of the protocol: the full power split (docs/dp.md gives its convergence and that it is
#: below every baseline on every shipped cycle for C-3 and P-4)
DP_GRID = {"soc_points": 401, "control": "power_split", "power_levels": 41}
#: the DP over each track's own action space (``percent_above_own_dp``): the power split's is
#: the protocol's; the (EMA, GEN) track's is the gated grid in 12.5 % x 25 % steps (not a
#: lower bound for continuous EMA and GEN: docs/dp.md)
OWN_DP_GRIDS: dict[str, dict[str, Any]] = {
    "power_split": DP_GRID,
    "ema_gen": {"soc_points": 401, "control": "ema_gen", "ema_levels": 9, "gen_levels": 5},
}
#: the longest episode the DP reference is solved for [s] (its cost-to-go table alone is
#: 3.2 kB per second on DP_GRID: 320 MB here)
DP_MAX_DURATION_S = 100_000.0


def _constant(env: gym.Env, cycle: Cycle, ema: float | None = None, gen: float | None = None,
              **_: Any):
    from hev_gym.baselines.constant import ConstantPolicy

    if ema is None or gen is None:
        raise ParameterError("policy 'constant' needs --ema and --gen (each in [0, 1])")
    return ConstantPolicy(ema, gen)


def _thesis(env: gym.Env, cycle: Cycle, table: str | None = None, **_: Any):
    from hev_gym.baselines.thesis import ThesisController

    return ThesisController.for_env(env, table=table or THESIS_TABLE_FOR_CYCLE.get(cycle.name,
                                                                                "nedc"))


def _thesis_auto(env: gym.Env, cycle: Cycle, **_: Any):
    from hev_gym.baselines.thesis import ThesisAutoController

    return ThesisAutoController.for_env(env)


def _dp(env: gym.Env, cycle: Cycle, dp_plan: Any = None, **_: Any):
    from hev_gym.baselines.dp import DPPolicy

    return DPPolicy(dp_plan)


def _ecms(env: gym.Env, cycle: Cycle, tuning_key: str | None = None, **_: Any):
    from hev_gym.baselines.ecms import factor_policies, tune_equivalence_factor

    make = factor_policies()  # (the steps tabulated once: for the tuning and the episode)
    # charge-sustaining on this very cycle
    s = _tuned_factor(tuning_key, lambda: tune_equivalence_factor(env, make_policy=make)[0])
    return make(env, s)


def _aecms(env: gym.Env, cycle: Cycle, **_: Any):
    from hev_gym.baselines.ecms import AdaptiveECMSPolicy

    return AdaptiveECMSPolicy(env)


def _ecms_split(env: gym.Env, cycle: Cycle, tuning_key: str | None = None, **_: Any):
    from hev_gym.baselines.ecms_split import SplitECMSPolicy, tune_split_equivalence_factor

    # charge-sustaining on this very cycle
    s = _tuned_factor(tuning_key, lambda: tune_split_equivalence_factor(env)[0])
    return SplitECMSPolicy(env, s)


def _aecms_split(env: gym.Env, cycle: Cycle, **_: Any):
    from hev_gym.baselines.ecms_split import AdaptiveSplitECMSPolicy

    return AdaptiveSplitECMSPolicy(env)  # the powertrain's (s0, kp): never the cycle's


def _aecms_split_cs(env: gym.Env, cycle: Cycle, **_: Any):
    from hev_gym.baselines.ecms_split import AdaptiveSplitECMSPolicy

    return AdaptiveSplitECMSPolicy.charge_sustaining(env)  # the powertrain's settings


def _env_kwargs_split(cycle: Cycle, **_: Any) -> dict[str, Any]:
    from hev_gym.baselines.ecms_split import ACTION_TYPE

    return {"action_type": ACTION_TYPE}


def _rule(env: gym.Env, cycle: Cycle, **_: Any):
    from hev_gym.baselines.rules import RuleBasedPolicy

    return RuleBasedPolicy(env)


def _bcs(env: gym.Env, cycle: Cycle, **_: Any):
    from hev_gym.baselines.rules import BaselineControlStrategy

    return BaselineControlStrategy(env)


def _env_kwargs_thesis(cycle: Cycle, table: str | None = None, **_: Any) -> dict[str, Any]:
    from hev_gym.baselines.thesis import ThesisController

    return ThesisController.env_kwargs(table or THESIS_TABLE_FOR_CYCLE.get(cycle.name, "nedc"))


def _env_kwargs_auto(cycle: Cycle, **_: Any) -> dict[str, Any]:
    from hev_gym.baselines.thesis import ThesisAutoController

    return ThesisAutoController.env_kwargs()


#: name -> (policy factory, extra env kwargs factory)
POLICIES: dict[str, tuple[Callable[..., Any], Callable[..., dict[str, Any]] | None]] = {
    "constant": (_constant, None),
    "thesis": (_thesis, _env_kwargs_thesis),
    "thesis-auto": (_thesis_auto, _env_kwargs_auto),
    "rule": (_rule, None),
    "bcs": (_bcs, None),
    "ecms": (_ecms, None),
    "aecms": (_aecms, None),
    "ecms-split": (_ecms_split, _env_kwargs_split),
    "aecms-split": (_aecms_split, _env_kwargs_split),
    "aecms-split-cs": (_aecms_split_cs, _env_kwargs_split),
    "dp": (_dp, None),
}
#: the policies that know the evaluated cycle in advance (not causal): DP plans over it, ECMS
#: and ECMS-split tune their factor on it, the thesis' controller runs the table chosen for it
#: (``thesis-auto`` recognises the driving mode instead)
KNOWS_CYCLE = frozenset({"dp", "ecms", "ecms-split", "thesis"})

#: the benchmark's tracks: the action space a controller decides in. ``ema_gen``: the thesis'
#: (EMA, GEN) action (EMA only while accelerating, GEN only while cruising); ``power_split``:
#: the machine/engine power split itself, set directly or through the engine-share or the
#: equivalence-factor action. Each track's own DP is the DP over that action space.
TRACKS: dict[str, str] = {
    "ema_gen": "the thesis' (EMA, GEN) action",
    "power_split": "the machine/engine power split",
}
#: the track of each env ``action_type``
ACTION_TYPE_TRACK: dict[str, str] = {
    "ema_gen": "ema_gen",
    "power_split": "power_split",
    "engine_share": "power_split",
    "equivalence_factor": "power_split",
}


class LoadedPolicy(NamedTuple):
    """What a :func:`register_policy_loader` loader returns for a policy name."""

    #: the controller (SB3's ``predict``)
    policy: Any
    #: the env keyword arguments its observation and action depend on (beyond config, em_kw,
    #: cycle and soc_init), e.g. those an agent was trained with
    env_kwargs: dict[str, Any]
    #: the file it was loaded from (``agent_file`` of the result), or None
    file: str | None = None


#: ``name -> (loader, usage)`` of the policies loaded from outside the baselines; a name
#: ending in ":" is a prefix (``agent:`` takes the path after it)
_LOADERS: dict[str, tuple[Callable[[str, str, float], LoadedPolicy], str]] = {}


def register_policy_loader(name: str, loader: Callable[[str, str, float], LoadedPolicy],
                           usage: str | None = None) -> None:
    """Make ``evaluate`` accept the policy ``name`` (a name ending in ":" accepts every name
    that starts with it), loaded by ``loader(policy, config, em_kw)``.

    The baselines are below the trained agents, so they never import them: ``hev_gym.agents``
    registers ``agent:PATH.zip`` and ``pretrained`` here when it is imported (``hev-gym
    evaluate`` imports it).

    :param usage: how the name is written in the list of valid policies (default ``name``).
    """
    if name in POLICIES:
        raise ValueError(f"{name!r} is a baseline; a loader cannot replace it")
    _LOADERS[name] = (loader, usage or name)


def policy_names() -> tuple[str, ...]:
    """Every policy ``evaluate`` accepts: the baselines, then the registered loaders' usages."""
    return (*POLICIES, *(usage for _, usage in _LOADERS.values()))


def _loader(policy: str) -> Callable[[str, str, float], LoadedPolicy] | None:
    for name, (loader, _) in _LOADERS.items():
        if policy == name or (name.endswith(":") and policy.startswith(name)):
            return loader
    return None


def _unknown_policy(policy: Any) -> ParameterError:
    what = "policy must be a name, got" if not isinstance(policy, str) else "unknown policy"
    hint = "" if _LOADERS else ("; trained agents (agent:PATH.zip, pretrained) are accepted "
                                "once hev_gym.agents is imported")
    return ParameterError(f"{what} {policy!r}; valid: {', '.join(policy_names())}{hint}")


def _episode_cycle(cycle: str | os.PathLike[str] | Cycle, duration_s: float | None) -> Cycle:
    cyc = cycle if isinstance(cycle, Cycle) else load_cycle(cycle)
    if duration_s is None:
        return cyc
    try:
        return cyc.for_duration(duration_s)  # exact, as the env's duration_s
    except CycleError as exc:
        raise ParameterError(str(exc)) from None


def _cache_root() -> Path:
    """The evaluation's cache: ``$HEV_GYM_CACHE`` or ``~/.cache/hev-gym``."""
    return Path(os.environ.get("HEV_GYM_CACHE") or Path.home() / ".cache" / "hev-gym")


def cache_dir() -> Path:
    """Where DP results are cached: ``dp/`` in ``$HEV_GYM_CACHE`` or ``~/.cache/hev-gym``."""
    return _cache_root() / "dp"


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """A digest of the code and data DP's results depend on: every file of the core package
    (plant, parameters, configurations, engine data) and of the baselines (DP). It keys the
    cache, so an upgrade, or an edited checkout, never reads an earlier code's optimum."""
    from hev_gym.provenance import source_digest

    return source_digest("hev_gym", "hev_gym.baselines")


def _cache_key(config: str, em_kw: float, cycle: Cycle, soc_init: float, *more: Any) -> str:
    """The cache's name for a problem (powertrain, cycle, initial SOC, ``more``) solved by
    this code (:func:`code_digest`)."""
    spec = get_config(config)
    h = hashlib.sha256(code_digest().encode())
    h.update(repr((spec, float(em_kw), float(soc_init), *more)).encode())
    h.update(cycle.samples_sha256().encode())
    return h.hexdigest()[:24]


def _dp_key(config: str, em_kw: float, cycle: Cycle, soc_init: float, soc_target: float,
            grid: dict[str, Any]) -> str:
    return _cache_key(config, em_kw, cycle, soc_init, round(float(soc_target), 9),
                      sorted(grid.items()))


def _write_cache(path: Path, data: bytes) -> None:
    """``data`` into the cache file ``path``, atomically; an unwritable cache is no error
    (it is an optimisation)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)  # (a full disk: no half-written file left behind)


def _tuned_factor(tuning_key: str | None, tune: Callable[[], float]) -> float:
    """The equivalence factor ``tune()`` finds (a tuning on the cycle: several episodes),
    from the cache when ``tuning_key`` names an entry, kept there otherwise (None: no cache).
    The tuning is deterministic, so a repeated evaluation reads what it would compute."""
    if tuning_key is None:
        return tune()
    path = _cache_root() / "tuning" / f"{tuning_key}.json"
    try:
        s = json.loads(path.read_text(encoding="utf-8"))["equivalence_factor"]
        if isinstance(s, float) and math.isfinite(s):
            return s
    except (OSError, ValueError, KeyError, TypeError):
        pass  # none yet, or a damaged entry: tuned afresh
    s = float(tune())
    _write_cache(path, json.dumps({"equivalence_factor": s}).encode())
    return s


def dp_reference(config: str, em_kw: float, cycle: Cycle, soc_init: float,
                 soc_target: float | None = None, use_cache: bool = True,
                 track: str = "power_split", plan: bool = False) -> dict[str, Any]:
    """DP's metrics on this problem: the least fuel that ends at SOC >= ``soc_target``
    (default the initial SOC), from the cache when present (written atomically). ``track``:
    the action space DP plans over (:data:`OWN_DP_GRIDS`; default the power split, the
    protocol's optimum). ``plan=True`` adds ``"_plan"``, the plan's actions and env
    (:class:`~hev_gym.baselines.dp.DPPlan`, cached beside the metrics) for replaying it;
    ``"_result"``, the whole :class:`~hev_gym.baselines.dp.DPResult`, is there when it was
    solved rather than read.

    Called with a policy's own final SOC this is the strict equal-final-SOC comparison: the
    two then end with the same charge, so their raw fuel compares directly.

    :raises DPInfeasibleError: DP over that action space cannot end there.
    """
    target = float(soc_init if soc_target is None else soc_target)
    (ref,) = _references(config, em_kw, cycle, soc_init, [target], use_cache, track, plan,
                         keep_results=True)
    if isinstance(ref, Exception):
        raise ref
    return ref


def dp_references(config: str, em_kw: float, cycle: Cycle, soc_init: float,
                  soc_targets: Sequence[float], use_cache: bool = True,
                  track: str = "power_split", plan: bool = False) -> list[Any]:
    """:func:`dp_reference` for each of ``soc_targets`` (without ``"_result"``): those not
    cached are solved together (:func:`~hev_gym.baselines.dp.solve_dp_targets`, the plant
    evaluated once for each :func:`~hev_gym.baselines.dp.targets_per_solve` of them; the same
    results as one by one). Each entry is the metrics, or the ``DPInfeasibleError`` that
    :func:`dp_reference` would raise."""
    return _references(config, em_kw, cycle, soc_init, soc_targets, use_cache, track, plan,
                       keep_results=False)


def _references(config, em_kw, cycle, soc_init, soc_targets, use_cache, track, plan,
                keep_results: bool) -> list[Any]:
    from hev_gym.baselines.dp import (
        DPPlan,
        plan_env_kwargs,
        solve_dp_targets,
        targets_per_solve,
    )

    if track not in OWN_DP_GRIDS:
        raise ParameterError(f"unknown track {track!r}; valid: {', '.join(OWN_DP_GRIDS)}")
    grid = OWN_DP_GRIDS[track]
    targets = [float(x) for x in soc_targets]
    out: list[Any] = [None] * len(targets)
    paths = [cache_dir() / f"{_dp_key(config, em_kw, cycle, soc_init, x, grid)}.json"
             for x in targets]
    for i, path in enumerate(paths):
        if use_cache:
            out[i] = _cached_reference(path, plan, lambda x=targets[i]: plan_env_kwargs(
                config, em_kw, cycle, soc_init, x, grid["control"]))
    todo = [i for i, ref in enumerate(out) if ref is None]
    per_solve = targets_per_solve(cycle.n_samples - 1, grid["soc_points"])
    for a in range(0, len(todo), per_solve):
        chunk = todo[a : a + per_solve]
        results = solve_dp_targets(config, em_kw, cycle, soc_init, [targets[i] for i in chunk],
                                   final="ge", objective="fuel", **grid)
        for i, result in zip(chunk, results, strict=True):
            if isinstance(result, Exception):
                out[i] = result
                continue
            metrics = {k: v for k, v in result.metrics.items() if _jsonable(v)}
            actions = result.actions.astype(np.float32)  # what DPPolicy replays
            if use_cache:  # the plan first: metrics present vouch for it
                buf = io.BytesIO()
                np.save(buf, actions, allow_pickle=False)
                _write_cache(paths[i].with_suffix(".plan.npy"), buf.getvalue())
                _write_cache(paths[i], json.dumps(metrics, indent=1).encode())
            if keep_results:
                metrics["_result"] = result
            if plan:
                metrics["_plan"] = DPPlan(actions, plan_env_kwargs(
                    config, em_kw, cycle, soc_init, targets[i], grid["control"]))
            out[i] = metrics
    return out


def _cached_reference(path: Path, plan: bool, env: Callable[[], dict[str, Any]]):
    """The metrics cached at ``path`` (with ``plan``, its plan beside them, for the env
    ``env()``), or None where there are none (or a damaged entry: it is recomputed)."""
    from hev_gym.baselines.dp import DPPlan

    plan_path = path.with_suffix(".plan.npy")
    if not path.is_file() or (plan and not plan_path.is_file()):
        return None
    try:
        metrics = json.loads(path.read_text(encoding="utf-8"))
        if plan:
            actions = np.load(plan_path, allow_pickle=False)
            if actions.shape[0] != round(metrics["duration_s"]):
                raise ValueError("a plan of another length")
            metrics["_plan"] = DPPlan(actions, env())
        return metrics
    except (OSError, ValueError, KeyError):
        return None


def _dp_summary(exc: Exception) -> str:
    """A DP infeasibility without solve_dp's hints (options the evaluation does not have)."""
    return getattr(exc, "summary", str(exc))


def _percent_above(fuel: float | None, dp_fuel: float | None) -> float | None:
    """100 (fuel / dp_fuel - 1), or None where it has no value (no DP fuel, no distance)."""
    if fuel is None or dp_fuel is None or not (math.isfinite(fuel) and math.isfinite(dp_fuel)
                                               and dp_fuel > 0):
        return None
    return 100.0 * (fuel / dp_fuel - 1.0)


def _jsonable(v: Any) -> bool:
    try:
        json.dumps(v)
    except (TypeError, ValueError):
        return False
    return True


def percent_above_dp(metrics: dict[str, Any], config: str, em_kw: float, cycle: Cycle,
                     soc_init: float, *, track: str = "power_split",
                     use_cache: bool = True,
                     references: Mapping[tuple[str, float], Any] | None = None,
                     ) -> tuple[float, dict[str, Any]]:
    """How much more fuel an episode (its ``metrics``) used than DP over ``track``'s action
    space ending at the episode's own final SOC [%] (None where it has no value: DP burns no
    fuel, or the cycle does not move), and DP's metrics. ``references``: DP's answers
    already known (:func:`dp_references`), by (track, final SOC); solved or read from the
    cache otherwise.

    :raises DPInfeasibleError: DP over that action space cannot end there."""
    target = float(metrics["soc_final"])
    ref = (references or {}).get((track, target))
    if ref is None:
        ref = dp_reference(config, em_kw, cycle, soc_init, soc_target=target,
                           use_cache=use_cache, track=track)
    elif isinstance(ref, Exception):
        raise ref
    return _percent_above(metrics["fuel_l_per_100km"], ref["fuel_l_per_100km"]), ref


def dp_tracks(track: str) -> tuple[str, ...]:
    """The DP references a run of ``track`` is compared with: the protocol's (power split)
    and its own action space's."""
    return tuple(dict.fromkeys(("power_split", track)))


def compare_with_dp(out: dict[str, Any], config: str, em_kw: float, cycle: Cycle,
                    soc_init: float, *, use_cache: bool = True,
                    references: Mapping[tuple[str, float], Any] | None = None) -> None:
    """Add to ``out``, what :func:`evaluate` with ``with_dp=False`` returned for this problem
    (its arguments; ``cycle`` the episode's), its comparison with DP ending at its own final
    SOC, over the power split and over its track's own action space (:func:`dp_tracks`):
    ``percent_above_dp``, ``percent_above_own_dp``, DP's fuel and final SOC, or a note where a
    DP has no solution. ``references`` as for :func:`percent_above_dp`."""
    # DP ending at the policy's own final SOC: equal charge, so raw fuel compares
    ref = _against_dp(out, config, em_kw, cycle, soc_init, use_cache, "power_split", "",
                      references)
    if out["track"] == "power_split":  # the track's own DP is the protocol's
        out["percent_above_own_dp"] = out["percent_above_dp"]
        out["own_dp_fuel_l_per_100km"] = out.get("dp_fuel_l_per_100km")
        if "dp_note" in out:
            out["own_dp_note"] = out["dp_note"]
    else:
        _against_dp(out, config, em_kw, cycle, soc_init, use_cache, out["track"], "own_",
                    references)
    if ref is not None:
        out["dp_soc_final"] = float(ref["soc_final"])
        # DP follows the trace wherever the powertrain can (its unmet-demand penalty);
        # a policy that misses more of it does less work, and its fuel is not comparable
        out["dp_trace_missed_s"] = float(ref["trace_missed_s"])


def _against_dp(out: dict[str, Any], config: str, em_kw: float,
                cyc: Cycle, soc_init: float, use_cache: bool, track: str,
                prefix: str, references: Mapping[tuple[str, float], Any] | None = None,
                ) -> dict[str, Any] | None:
    """Fill ``out[...percent_above_(own_)dp]`` and ``out[prefix + "dp_fuel_l_per_100km"]``
    (:func:`percent_above_dp` over ``track``), or ``prefix + "dp_note"`` when that DP has no
    solution; returns DP's metrics (None if infeasible)."""
    from hev_gym.baselines.dp import DPInfeasibleError

    key = "percent_above_own_dp" if prefix else "percent_above_dp"
    try:
        out[key], ref = percent_above_dp(out, config, em_kw, cyc, soc_init, track=track,
                                         use_cache=use_cache, references=references)
    except DPInfeasibleError as exc:  # e.g. a continuous action reached a charge the
        out[key] = None  # grid cannot: said, not hidden
        out[f"{prefix}dp_note"] = f"no DP reference: {_dp_summary(exc)}"
        return None
    out[f"{prefix}dp_fuel_l_per_100km"] = float(ref["fuel_l_per_100km"])
    if out[key] is None:
        out[f"{prefix}dp_note"] = ("DP burns no fuel on this cycle (it does not move, or it "
                                   "descends): a percentage above DP has no value")
    return ref


@dataclass(frozen=True)
class EpisodeRecord:
    """What an episode applied, env step by env step (``evaluate(..., record=True)``): enough
    to replay it through the plant (:mod:`hev_gym.experiments.trace`).

    ``actions`` (S, A) is ``info["action"]`` (the applied, clipped (EMA, GEN), or the
    power-split fraction with ``action_type="power_split"``); ``time_s``,
    ``soc`` and ``fuel_g`` (S,) are ``info``'s episode time, SOC and fuel after each env step;
    ``settings`` are the env's (plant parameters, engine, decision interval)."""

    settings: Any
    cycle: Cycle
    soc_init: float
    actions: np.ndarray
    time_s: np.ndarray
    soc: np.ndarray
    fuel_g: np.ndarray

    @classmethod
    def from_steps(cls, env: gym.Env, soc_init: float,
                   steps: list[dict[str, Any]]) -> EpisodeRecord:
        """The record of an episode of ``env`` (one cycle) from ``run_episode``'s ``record``."""
        settings = env.unwrapped.settings
        (cycle,) = settings.cycles
        return cls(
            settings=settings, cycle=cycle, soc_init=float(soc_init),
            actions=np.array([s["action"] for s in steps], dtype=np.float64).reshape(
                len(steps), -1),
            time_s=np.array([s["time_s"] for s in steps], dtype=np.float64),
            soc=np.array([s["soc"] for s in steps], dtype=np.float64),
            fuel_g=np.array([s["fuel_g"] for s in steps], dtype=np.float64),
        )


def run_episode(env: gym.Env, policy: Any,
                record: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """One deterministic episode of ``policy`` (SB3 ``predict``) on ``env``, from
    ``reset(seed=0)``; returns the env's episode metrics. ``record``, if given, receives
    each step's ``info`` (without the episode metrics)."""
    obs, _ = env.reset(seed=0)
    state, start = None, np.array([True])
    while True:
        action, state = policy.predict(obs, state, start, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        start = np.array([False])
        if record is not None:
            record.append({k: v for k, v in info.items() if k != "episode_metrics"})
        if terminated or truncated:
            return info["episode_metrics"]


def evaluate(
    policy: str,
    config: str = "C-3",
    em_kw: float = 16.0,
    cycle: str | os.PathLike[str] | Cycle = "NEDC",
    soc_init: float = DEFAULT_SOC_INIT,
    duration_s: float | None = None,
    *,
    ema: float | None = None,
    gen: float | None = None,
    table: str | None = None,
    with_dp: bool = True,
    use_cache: bool = True,
    record: bool = False,
    env_options: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Drive one deterministic episode with ``policy`` and return its metrics (JSON-able).

    ``env_options``: further env keyword arguments, applied last (e.g. ``stop_decel_mps2``;
    not ``config``, ``em_kw``, ``cycle`` or ``soc_init``, which are arguments here).
    ``record=True`` adds ``"_episode"``, an :class:`EpisodeRecord` of the actions applied
    (not JSON-able; for replaying the episode through the plant)."""
    loaded = None
    if not isinstance(policy, str):
        raise _unknown_policy(policy)
    if policy not in POLICIES:
        loader = _loader(policy)
        if loader is None:
            raise _unknown_policy(policy)
        loaded = loader(policy, config, em_kw)
    from hev_gym.baselines.dp import _number

    # one initial SOC (the env would take a (low, high) range and draw from it)
    soc_init = _number("soc_init", soc_init)
    if policy == "constant" and (ema is None or gen is None):
        raise ParameterError("policy 'constant' needs --ema and --gen (each in [0, 1])")
    cyc = _episode_cycle(cycle, duration_s)
    if (with_dp or policy == "dp") and cyc.duration_s > DP_MAX_DURATION_S:
        raise ParameterError(
            f"the DP reference takes episodes of at most {DP_MAX_DURATION_S:g} s (its memory "
            f"grows with the episode), this one is {cyc.duration_s:g} s; shorten it, or pass "
            "--no-dp (with_dp=False)")
    if loaded is not None:
        make_policy, extra_env = (lambda *a, **k: loaded.policy), None
    else:
        make_policy, extra_env = POLICIES[policy]
    env_options = dict(env_options or {})
    own = sorted({"config", "em_kw", "cycle", "soc_init"} & set(env_options))
    if own:
        raise ParameterError(f"env_options may not set {', '.join(own)}: pass them as "
                             "evaluate's own arguments")
    opts = {"ema": ema, "gen": gen, "table": table,
            "tuning_key": _cache_key(config, em_kw, cyc, soc_init, policy,
                                     *sorted(env_options.items())) if use_cache
            else None}
    env_kwargs = {"config": config, "em_kw": em_kw, "cycle": cyc, "soc_init": soc_init}
    if extra_env is not None:
        env_kwargs.update(extra_env(cyc, **opts))
    if loaded is not None:  # e.g. the observation options an agent was trained with
        env_kwargs.update(loaded.env_kwargs)
    env_kwargs.update(env_options)
    if policy == "dp":  # the charge-sustaining optimum itself (ends at SOC >= initial)
        from hev_gym.baselines.dp import DPInfeasibleError

        try:
            dp_plan = dp_reference(config, em_kw, cyc, soc_init, use_cache=use_cache,
                                   plan=True)["_plan"]
        except DPInfeasibleError as exc:
            raise DPInfeasibleError(f"{_dp_summary(exc)}; the evaluation's DP grid is fixed "
                                    "(DP_GRID): try another --soc-init or cycle") from None
        opts["dp_plan"] = dp_plan
        env_kwargs.update(dp_plan.env_kwargs())
    env = gym.make(ENV_ID, **env_kwargs)
    controller = make_policy(env, cyc, **opts)
    steps: list[dict[str, Any]] | None = [] if record else None
    m = run_episode(env, controller, steps)
    env.close()
    track = ACTION_TYPE_TRACK[env.unwrapped.settings.action_type]
    out: dict[str, Any] = {
        "policy": policy,
        "config": get_config(config).name,
        "em_kw": float(em_kw),
        "cycle": cyc.name,
        "track": track,
        "knows_cycle": policy in KNOWS_CYCLE,
        **{k: v for k, v in m.items() if _jsonable(v)},
        # steps the powertrain could not follow the trace (SOC cannot leave its window)
        "constraint_violations": round(m["trace_missed_s"] / float(cyc.time_s[1] - cyc.time_s[0])),
    }
    if loaded is not None and loaded.file is not None:
        out["agent_file"] = loaded.file  # which file (``pretrained``: the one chosen)
    if with_dp:
        compare_with_dp(out, config, em_kw, cyc, soc_init, use_cache=use_cache)
    if steps is not None:
        out["_episode"] = EpisodeRecord.from_steps(env, m["soc_init"], steps)
    return out
