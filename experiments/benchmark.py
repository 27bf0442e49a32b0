"""The benchmark (``hev-gym benchmark``): trained agents against every baseline and DP, in tracks.

Every cell is one run of the evaluation protocol,
:func:`hev_gym.baselines.evaluate.evaluate`: one deterministic episode of
``hev_gym/PowerManager-v0`` from SOC 0.8 on one configuration, machine rating and cycle, with
DP on the same problem ending at the run's own final SOC: over the power split
(``percent_above_dp``, the one optimum) and over the run's own action space
(``percent_above_own_dp``). The controllers fall into two **tracks**, by the action space they
decide in (:data:`hev_gym.baselines.evaluate.TRACKS`): the thesis' (EMA, GEN) action --
``thesis`` (the table for the cycle), ``thesis-auto`` (driving-mode recognition), the
rule-based controller, BCS, ECMS, A-ECMS and the (EMA, GEN) agents; its own DP is the (EMA,
GEN) grid's -- and the machine/engine power split -- ``ecms-split``, ``aecms-split``, DP
itself and the power-split agents; its own DP is the power-split DP. Each row also says
whether the controller knows the cycle in advance (``knows_cycle``: DP, ECMS and ECMS-split
are tuned on or planned over it, the thesis' table is chosen for it). The agents are every
seed found: the shipped ones in ``hev_gym/agents/pretrained/<track>/``, or a directory of
yours (flat or with track subdirectories), named ``<config>_<kW>kW_s<seed>.zip``; an agent's
track is that of the ``action_type`` in its metadata, and each track's agents are a
controller of their own (``agent-ema_gen``, ``agent-power_split``). The cycles are the
benchmark protocol's train and test sets (:mod:`hev_gym.agents.protocol`: agents train on the
modal cycles and are tested on measured transient ones they never saw).

Outputs (in ``out``; every file written to a temporary name and renamed, ``results.json``
last, so a file present is complete and a ``results.json`` present means the run finished):

======================  ======================================================================
``results.csv``         one row per controller x seed x configuration x cycle, every metric
``results.json``        the rows, the per-cycle seed statistics, the set summaries, the target
                        checks with their measured margins, the replay checks, run time,
                        versions
``report.md``           headline (the best causal controller and each track's agents), target
                        checks, per-cycle tables, figures
``report.html``         the same, self-contained (figures embedded, inline CSS, no network)
``headline.md``         the headline tables alone (for the README)
``agent_ranking.json``  every agent, ranked by mean % above DP over the training cycles
                        (copied to ``agents/pretrained/ranking.json``: ``--policy
                        pretrained``'s choice); written when agents ran
``figures/*.png``       learning curves, SOC traces, power split, engine operating points
======================  ======================================================================

``quick=True`` runs one training and one test cycle and each track's lowest seed (a few
minutes on a 2-core machine); the defaults run both sets in full.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as _dt
import io
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hev_gym.atomic import OutputError, atomic_write, check_outputs, output_dir, remove_output
from hev_gym.errors import ParameterError
from hev_gym.experiments import processes
from hev_gym.params import comma_list
from hev_gym.plant.simulation import DEFAULT_SOC_INIT

__all__ = [
    "CONTROLLERS",
    "DEFAULT_CONFIGS",
    "QUICK_CYCLES",
    "RESULT_FIELDS",
    "TARGETS",
    "AgentFile",
    "BenchmarkResult",
    "find_agents",
    "run_benchmark",
    "set_summaries",
    "target_checks",
]

#: the baselines, in the report's order before ranking
CONTROLLERS: tuple[str, ...] = ("thesis", "thesis-auto", "rule", "bcs", "ecms", "aecms",
                                 "ecms-split", "aecms-split", "aecms-split-cs", "dp")
#: the agents' controller names: ``agent-<track>`` (one per track found, e.g. ``agent-ema_gen``)
AGENT = "agent"


def agent_controller(track: str) -> str:
    """The benchmark's controller name of the agents of ``track``."""
    return f"{AGENT}-{track}"


def is_agent(controller: str) -> bool:
    return controller.startswith(f"{AGENT}-")

DEFAULT_CONFIGS: tuple[str, ...] = ("C-3", "P-4")
DEFAULT_EM_KW = 16.0
SOC_INIT = DEFAULT_SOC_INIT
#: --quick: one cycle of each set (the thesis' 200 s urban profile; US06, the shortest test
#: cycle, 600 s of aggressive measured driving)
QUICK_CYCLES: dict[str, tuple[str, ...]] = {"train": ("THESIS-URBAN",), "test": ("US06",)}
#: the cycle of each set whose traces are drawn, when the set has it (else its first cycle)
TRACE_CYCLES = {"train": "NEDC", "test": "WLTC-3B"}
#: the baselines whose runs take longest, the slowest first (tuned on the cycle: several
#: episodes each; DP: a solve on the cycle)
SLOWEST = ("ecms", "ecms-split", "dp")
#: baselines whose traces are drawn, after each track's agent of the lowest seed
TRACE_CONTROLLERS = ("dp", "thesis", "aecms-split")
#: the benchmark's targets: agent vs DP (SOC-corrected fuel, % above DP's) per set, and the
#: agent's least saving against the thesis' power manager on both sets [%]
TARGETS = {"dp": {"train": 5.0, "test": 8.0}, "thesis": 5.0}
SETS = ("train", "test")

RESULT_FIELDS = (
    "controller", "seed", "config", "em_kw", "set", "cycle", "track", "knows_cycle",
    "soc_init", "soc_final",
    "delta_soc", "charge_sustaining", "soc_corrected_fuel_l_per_100km", "fuel_l_per_100km",
    "fuel_g", "soc_corrected_fuel_g", "distance_km", "duration_s", "trace_missed_s",
    "unmet_demand_j", "constraint_violations", "percent_above_dp", "dp_fuel_l_per_100km",
    "dp_soc_final", "dp_trace_missed_s", "percent_above_own_dp", "own_dp_fuel_l_per_100km",
    "own_dp_note", "percent_above_dp_soc_corrected",
    "percent_better_than_thesis", "dp_note", "agent_file", "eval_time_s",
)
#: the metrics the set summaries average (mean over the set's cycles, then over seeds)
SUMMARY_METRICS = (
    "soc_corrected_fuel_l_per_100km", "fuel_l_per_100km", "percent_above_dp",
    "percent_above_own_dp",
    "percent_above_dp_soc_corrected", "percent_better_than_thesis", "delta_soc",
)


@dataclass(frozen=True)
class AgentFile:
    """One trained agent found for the benchmark."""

    config: str
    em_kw: float
    seed: int
    path: Path
    metadata: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def algo(self) -> str:
        return str(self.metadata.get("algo", "?"))

    @property
    def track(self) -> str:
        """The benchmark track of the action it was trained with (its metadata)."""
        from hev_gym.agents.artifact import agent_track

        return agent_track(self.metadata)

    @property
    def action_type(self) -> str:
        return str(dict(self.metadata.get("env_kwargs") or {}).get("action_type", "ema_gen"))

    @property
    def controller(self) -> str:
        return agent_controller(self.track)


@dataclass(frozen=True)
class BenchmarkResult:
    """What :func:`run_benchmark` wrote and found."""

    out: Path
    files: tuple[Path, ...]
    checks: list[dict[str, Any]]
    summaries: list[dict[str, Any]]
    run_time_s: float
    n_agents: int


# ------------------------------------------------------------------------------ agents
def find_agents(configs: Sequence[str], em_kw: float,
                agents_dir: str | os.PathLike[str] | None = None) -> dict[str, list[AgentFile]]:
    """The agents of each configuration at ``em_kw`` kW, by track and seed: the shipped ones
    (``agents_dir=None``: ``hev_gym/agents/pretrained/<track>/``) or those in ``agents_dir``
    or its track subdirectories (``agents_dir/<track>/``), named
    ``<config>_<kW>kW_s<seed>.zip``. An agent's track is that of the ``action_type`` it was
    trained with (its metadata), whatever directory it lies in; a track directory holding
    an agent of the other track, or two agents of one track and seed, is an error.

    Each file's metadata is read and checked (an hev-gym agent, trained for that powertrain).
    A directory given that does not exist, or holds no agent for any of ``configs``, is an
    error; no shipped agent is not (the benchmark then ranks the baselines)."""
    from hev_gym.agents.artifact import (
        PRETRAINED,
        agent_files,
        agent_track,
        directory_track,
        read_metadata,
    )
    from hev_gym.plant.powertrain import get_config

    if agents_dir is not None and not str(agents_dir).strip():  # Path("") is the cwd
        raise ParameterError("--agents is empty; give a directory of agent files "
                             "(<config>_<kW>kW_s<seed>.zip)")
    directory = PRETRAINED if agents_dir is None else Path(agents_dir)
    if agents_dir is not None and not directory.is_dir():
        raise ParameterError(f"--agents {agents_dir}: not a directory")
    out: dict[str, list[AgentFile]] = {}
    for config in configs:
        name = get_config(config).name
        agents: list[AgentFile] = []
        seen: dict[tuple[str, int], Path] = {}
        for seed, path in agent_files(directory, name, em_kw):
            meta = read_metadata(path)
            if meta.get("config") != name or float(meta.get("em_kw", math.nan)) != float(em_kw):
                raise ParameterError(
                    f"{path} is named for {name} at {float(em_kw):g} kW but was trained for "
                    f"{meta.get('config')} at {meta.get('em_kw')} kW"
                )
            track, in_dir = agent_track(meta), directory_track(path)
            if in_dir is not None and in_dir != track:
                raise ParameterError(
                    f"{path} lies in the {in_dir} track's directory but was trained for the "
                    f"{track} track (action_type "
                    f"{dict(meta.get('env_kwargs') or {}).get('action_type', 'ema_gen')!r}); "
                    f"move it to {path.parent.parent / track}"
                )
            if (track, seed) in seen:
                raise ParameterError(
                    f"two {track} agents of seed {seed} for {name}: {seen[(track, seed)]} and "
                    f"{path}; keep one"
                )
            seen[(track, seed)] = path
            agents.append(AgentFile(name, float(em_kw), seed, path, meta))
        out[name] = sorted(agents, key=lambda a: (_track_order(a.track), a.seed))
    if agents_dir is not None and not any(out.values()):
        wanted = ", ".join(f"{c}_{float(em_kw):g}kW_s<seed>.zip" for c in out)
        present = sorted(p.relative_to(directory).as_posix()
                         for p in directory.glob("**/*.zip"))
        raise ParameterError(
            f"--agents {agents_dir}: no agent named {wanted} in it or its track directories "
            f"(found: {', '.join(present) or 'no .zip files'}); agents are written by "
            "`hev-gym train` (its model.zip), renamed to that pattern"
        )
    return out


def _track_order(track: str) -> int:
    from hev_gym.baselines.evaluate import TRACKS

    return list(TRACKS).index(track)


def agent_controllers(agents: Sequence[AgentFile]) -> list[str]:
    """The agent controllers of ``agents`` (one per track), in the tracks' order."""
    return list(dict.fromkeys(a.controller for a in agents))


# ------------------------------------------------------------------------------- stats
def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def stat(values: Sequence[Any]) -> dict[str, Any]:
    """Mean, sample standard deviation (None for one value), min, max and count of the
    finite numbers in ``values`` (all None when there are none)."""
    vals = [float(v) for v in values if _finite(v)]
    if not vals:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    a = np.asarray(vals)
    return {
        "mean": float(a.mean()),
        "std": float(a.std(ddof=1)) if a.size > 1 else None,
        "min": float(a.min()),
        "max": float(a.max()),
        "n": int(a.size),
    }


def _fill_relative(rows: list[dict[str, Any]]) -> None:
    """Each row's SOC-corrected fuel against DP's and the thesis' on the same cycle [%]."""
    ref: dict[tuple, dict[str, float]] = {}
    for r in rows:
        if r["controller"] in ("dp", "thesis"):
            ref.setdefault((r["config"], r["cycle"]), {})[r["controller"]] = \
                r["soc_corrected_fuel_l_per_100km"]
    for r in rows:
        f = r["soc_corrected_fuel_l_per_100km"]
        refs = ref.get((r["config"], r["cycle"]), {})
        dp, thesis = refs.get("dp"), refs.get("thesis")
        r["percent_above_dp_soc_corrected"] = (
            100.0 * (f / dp - 1.0) if _finite(dp) and _finite(f) and dp > 0 else None)
        r["percent_better_than_thesis"] = (
            100.0 * (1.0 - f / thesis) if _finite(thesis) and _finite(f) and thesis > 0
            else None)


def cycle_stats(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each track's agents' spread over seeds on each cycle (mean, std, min, max per
    metric)."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        if is_agent(r["controller"]):
            groups.setdefault((r["controller"], r["config"], r["set"], r["cycle"]),
                              []).append(r)
    out = []
    for (controller, config, set_name, cycle), rs in groups.items():
        out.append({
            "controller": controller, "track": rs[0].get("track"),
            "config": config, "set": set_name, "cycle": cycle,
            "seeds": [r["seed"] for r in rs],
            **{m: stat([r[m] for r in rs]) for m in SUMMARY_METRICS},
            "charge_sustaining": sum(bool(r["charge_sustaining"]) for r in rs),
            "constraint_violations": sum(int(r["constraint_violations"]) for r in rs),
            "runs": len(rs),
        })
    return out


def set_summaries(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per configuration, set and controller: each metric's mean over the set's cycles,
    computed per seed, then its statistics over the seeds (baselines: one "seed");
    charge-sustaining runs and constraint violations counted over all runs."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["config"], r["set"], r["controller"]), []).append(r)
    out = []
    for (config, set_name, controller), rs in groups.items():
        by_seed: dict[Any, list[dict[str, Any]]] = {}
        for r in rs:
            by_seed.setdefault(r["seed"], []).append(r)
        entry: dict[str, Any] = {
            "config": config, "set": set_name, "controller": controller,
            "track": rs[0].get("track"), "knows_cycle": rs[0].get("knows_cycle"),
            "seeds": [s for s in by_seed if s is not None],
            "cycles": sorted({r["cycle"] for r in rs}),
        }
        for m in SUMMARY_METRICS:
            per_seed = []
            for srows in by_seed.values():
                vals = [r[m] for r in srows]
                # a seed's mean only over every cycle of the set (else it is not comparable)
                per_seed.append(float(np.mean(vals)) if all(_finite(v) for v in vals) else None)
            entry[m] = stat(per_seed)
            entry[m]["missing"] = sum(v is None for v in per_seed)
        entry["charge_sustaining"] = sum(bool(r["charge_sustaining"]) for r in rs)
        entry["constraint_violations"] = sum(int(r["constraint_violations"]) for r in rs)
        entry["runs"] = len(rs)
        out.append(entry)
    return out


def _summary(summaries, config, set_name, controller) -> dict[str, Any] | None:
    for s in summaries:
        if (s["config"], s["set"], s["controller"]) == (config, set_name, controller):
            return s
    return None


def target_checks(summaries: list[dict[str, Any]], configs: Sequence[str]) -> list[dict[str, Any]]:
    """The benchmark's targets for the agents, per configuration, from the set summaries:

    * SOC-corrected fuel within 5 % of DP's on the training cycles and 8 % on the test cycles
      (mean over the set's cycles of the % above DP's charge-sustaining SOC-corrected fuel,
      averaged over seeds);
    * at least 5 % less SOC-corrected fuel than the thesis' power manager on both sets;
    * charge-sustaining on every cycle of both sets (every seed).

    ``status`` is PASS or MISS from the measured value, or n/a (with the reason) when the
    agents or a reference are missing; ``margin`` is how far inside (+) or outside (-) the
    target the measurement is, in the target's unit."""
    checks: list[dict[str, Any]] = []
    for config in configs:
        # every track's agents are checked (the same targets); none found: one n/a set
        found = list(dict.fromkeys(s["controller"] for s in summaries
                                   if s["config"] == config and is_agent(s["controller"])))
        for controller in found or [None]:
            checks += _agent_checks(summaries, config, controller)
    return checks


def _agent_checks(summaries, config, controller) -> list[dict[str, Any]]:
    checks: list[dict[str, Any]] = []
    who = controller or AGENT
    for set_name in SETS:
        agent = _summary(summaries, config, set_name, controller) if controller else None
        have_set = any(s["config"] == config and s["set"] == set_name for s in summaries)
        if not have_set:
            continue
        limit = TARGETS["dp"][set_name]
        checks.append(_check(
            config, set_name, f"{who} within {limit:g} % of DP",
            "percent_above_dp_soc_corrected", agent, f"<= {limit:g} %", limit, "le",
            has_ref=_summary(summaries, config, set_name, "dp") is not None, ref="dp",
        ))
        better = TARGETS["thesis"]
        checks.append(_check(
            config, set_name, f"{who} at least {better:g} % better than thesis",
            "percent_better_than_thesis", agent, f">= {better:g} %", better, "ge",
            has_ref=_summary(summaries, config, set_name, "thesis") is not None,
            ref="thesis",
        ))
        entry: dict[str, Any] = {
            "config": config, "set": set_name, "check": f"{who} charge-sustaining",
            "metric": "charge_sustaining", "target": "every run",
        }
        if agent is None:
            entry.update(status="n/a", measured=None, margin=None, detail="no agents")
        else:
            k, n = agent["charge_sustaining"], agent["runs"]
            entry.update(status="PASS" if k == n else "MISS", measured=k / n,
                         margin=k - n, detail=f"{k}/{n} runs (seeds x cycles)")
        checks.append(entry)
    for c in checks:
        c["controller"] = controller
    return checks


def _check(config, set_name, name, metric, agent, target, limit, sense, has_ref, ref):
    entry: dict[str, Any] = {"config": config, "set": set_name, "check": name,
                             "metric": metric, "target": target}
    if agent is None:
        entry.update(status="n/a", measured=None, margin=None, detail="no agents")
        return entry
    if not has_ref:
        entry.update(status="n/a", measured=None, margin=None,
                     detail=f"the {ref} controller was not run")
        return entry
    s = agent[metric]
    if s["mean"] is None or s["missing"]:
        entry.update(status="n/a", measured=None, margin=None,
                     detail=f"{metric} missing for {s['missing']} seed(s)")
        return entry
    measured = s["mean"]
    margin = limit - measured if sense == "le" else measured - limit
    worst = s["max"] if sense == "le" else s["min"]
    detail = f"mean over {s['n']} seed(s)"
    if s["n"] > 1:
        detail += f"; worst seed {worst:+.2f} %, std {s['std']:.2f}"
    off = agent["runs"] - agent["charge_sustaining"]
    if off:
        detail += f"; {off}/{agent['runs']} runs not charge-sustaining (compared SOC-corrected)"
    entry.update(status="PASS" if margin >= 0 else "MISS", measured=measured, margin=margin,
                 detail=detail)
    return entry


# --------------------------------------------------------------------------------- run
def _resolve_sets(quick: bool, train_cycles, test_cycles) -> dict[str, tuple[str, ...]]:
    from hev_gym.agents.protocol import CYCLE_SETS, resolve_cycles
    from hev_gym.cycles import load_cycle

    base = QUICK_CYCLES if quick else CYCLE_SETS
    sets = {
        "train": resolve_cycles(train_cycles) if train_cycles is not None else base["train"],
        "test": resolve_cycles(test_cycles) if test_cycles is not None else base["test"],
    }
    both = sorted(set(sets["train"]) & set(sets["test"]))
    if both:
        raise ParameterError(f"cycle(s) {', '.join(both)} in both the train and the test set")
    # the rows name a cycle by its name (a file's: its stem), so two may not share one
    named: dict[str, list[str]] = {}
    for c in (*sets["train"], *sets["test"]):
        named.setdefault(load_cycle(c).name, []).append(c)
    for name, cycles in named.items():
        if len(cycles) > 1:
            raise ParameterError(
                f"cycles {' and '.join(cycles)} are both named {name!r}, which the results "
                "could not tell apart; rename a cycle file")
    return sets


def _resolve_controllers(controllers) -> tuple[str, ...]:
    if controllers is None:
        return CONTROLLERS
    names = comma_list(controllers) if isinstance(controllers, str) \
        else [str(c) for c in controllers]
    names = [c for c in names if c]
    bad = [c for c in names if c not in CONTROLLERS]
    if bad or not names:
        raise ParameterError(
            f"unknown controller(s) {', '.join(bad) or '(none given)'}; valid: "
            f"{', '.join(CONTROLLERS)} (the agents are always run when found)"
        )
    return tuple(dict.fromkeys(names))


def _trace_cycle(set_cycles: Sequence[str], set_name: str) -> str:
    pref = TRACE_CYCLES[set_name]
    return pref if pref in set_cycles else set_cycles[0]


def _row(controller: str, seed: int | None, agent: AgentFile | None, config: str,
         em_kw: float, set_name: str, m: dict[str, Any], secs: float) -> dict[str, Any]:
    row = {k: m.get(k) for k in RESULT_FIELDS}
    row.update(controller=controller, seed=seed, config=config, em_kw=float(em_kw),
               set=set_name, agent_file=str(agent.path) if agent else None,
               eval_time_s=round(secs, 3))
    row["charge_sustaining"] = bool(row["charge_sustaining"])
    row["constraint_violations"] = int(row["constraint_violations"])
    for k, v in row.items():  # numpy scalars -> Python numbers
        if isinstance(v, np.generic):
            row[k] = v.item()
    return row


@dataclass(frozen=True)
class _Run:
    """One run of the benchmark's plan: a controller (an agent, or a baseline's name) on one
    configuration and cycle; ``record``: replay it through the plant (its traces are drawn)."""

    config: str
    em_kw: float
    set_name: str
    cycle: str
    controller: str
    agent: AgentFile | None
    record: bool = False


def _evaluate_run(run: _Run) -> tuple[dict[str, Any], float, Any, dict[str, float] | None]:
    """The evaluation of ``run`` (in this process or a worker): its metrics, its seconds,
    and with ``record`` its replay through the plant and the replay's error against the
    env's own reports (else None, None)."""
    import hev_gym.agents  # noqa: F401  (registers agent:PATH with evaluate; a worker's first)
    from hev_gym.baselines.evaluate import evaluate
    from hev_gym.experiments.trace import replay, replay_error

    policy = f"agent:{run.agent.path}" if run.agent else run.controller
    t0 = time.perf_counter()
    # DP at the run's own final SOC comes after every run (_dp_group)
    m = evaluate(policy, run.config, run.em_kw, run.cycle, SOC_INIT, record=run.record,
                 with_dp=False)
    secs = time.perf_counter() - t0
    if not run.record:
        return m, secs, None, None
    episode = m.pop("_episode")
    trace = replay(episode)
    return m, secs, trace, replay_error(trace, episode)


def _rows(plan: Sequence[_Run], done: Sequence[Any], em_kw: float) -> list[dict[str, Any]]:
    """The results' rows, in the plan's order, from each run's metrics as they are now."""
    rows = []
    for run, result in zip(plan, done, strict=True):
        assert result is not None
        agent = run.agent
        rows.append(_row(run.controller, agent.seed if agent else None, agent, run.config,
                         em_kw, run.set_name, result[0], result[1]))
    return rows


def _traces(plan: Sequence[_Run], done: Sequence[Any]) -> dict[tuple[str, str, str], Any]:
    """The recorded runs' traces by (configuration, set, controller)."""
    return {(run.config, run.set_name, run.controller): result[2]
            for run, result in zip(plan, done, strict=True)
            if result is not None and result[2] is not None}


def _dp_group(config: str, em_kw: float, cycle: str, track: str,
              targets: Sequence[float]) -> tuple[list[Any], float]:
    """DP over ``track``'s action space ending at each of ``targets`` on one problem, solved
    together (``dp_references``; in this process or a worker): the metrics (or the
    infeasibility) of each, and the seconds it took."""
    from hev_gym.baselines.evaluate import dp_references
    from hev_gym.cycles import load_cycle

    t0 = time.perf_counter()
    refs = dp_references(config, em_kw, load_cycle(cycle), SOC_INIT, targets, track=track)
    answers = [ref if isinstance(ref, Exception) else
               {k: v for k, v in ref.items() if not k.startswith("_")} for ref in refs]
    return answers, time.perf_counter() - t0


def run_benchmark(
    out: str | os.PathLike[str] = "results/benchmark",
    *,
    quick: bool = False,
    configs: Sequence[str] = DEFAULT_CONFIGS,
    em_kw: float = DEFAULT_EM_KW,
    agents_dir: str | os.PathLike[str] | None = None,
    train_cycles: str | Sequence[str] | None = None,
    test_cycles: str | Sequence[str] | None = None,
    controllers: str | Sequence[str] | None = None,
    command: str | None = None,
    log: Callable[[str], None] | None = None,
    workers: int | None = None,
) -> BenchmarkResult:
    """Run the benchmark and write its report into ``out`` (see the module docstring).

    :param quick: one cycle of each set (:data:`QUICK_CYCLES`) and each configuration's agent
        of the lowest seed in each track.
    :param configs: powertrains (names); agents are looked up for each.
    :param agents_dir: a directory of agents ``<config>_<kW>kW_s<seed>.zip`` (at its top or
        in its track subdirectories) to benchmark instead of the shipped ones.
    :param train_cycles, test_cycles: replace a set (a set name or comma-separated cycles).
    :param controllers: a subset of :data:`CONTROLLERS` (default all).
    :param log: called with one line per run (progress), in the order the runs finish.
    :param workers: processes the runs are spread over (default: one per core this process
        may use; 1 runs them one after another in this process). The results are the same
        for any number: each run is deterministic and independent of the others.
    """
    from hev_gym.agents.train import source_commit
    from hev_gym.baselines.evaluate import (
        DP_GRID,
        OWN_DP_GRIDS,
        TRACKS,
        compare_with_dp,
        dp_tracks,
    )
    from hev_gym.cycles import load_cycle
    from hev_gym.experiments import benchmark_report
    from hev_gym.params import check_int
    from hev_gym.plant.powertrain import check_em_kw, config_names

    t_start = time.perf_counter()
    say = log or (lambda _line: None)
    workers = processes.default_workers() if workers is None else workers
    check_int("--workers", workers, 1, processes.max_local_workers())
    em_kw = check_em_kw("--em-kw", em_kw)
    configs = config_names(configs)
    sets = _resolve_sets(quick, train_cycles, test_cycles)
    baselines = _resolve_controllers(controllers)
    agents = find_agents(configs, em_kw, agents_dir)
    if quick:  # each track's lowest seed
        agents = {c: [a for i, a in enumerate(found)
                      if all(b.track != a.track for b in found[:i])]
                  for c, found in agents.items()}
    agents_note = None
    if any(agents.values()):
        from hev_gym.errors import MissingExtraError, require_extra

        try:
            require_extra("train", "stable_baselines3", "torch", load=False)  # (workers')
        except MissingExtraError as exc:
            if agents_dir is not None:  # asked for explicitly: an error
                raise
            agents_note = f"the agents were not run: {exc}"
            agents = {c: [] for c in agents}
    out = output_dir(out)
    trace_cycles = {s: _trace_cycle(sets[s], s) for s in SETS}
    plan = []
    for config in configs:
        for set_name in SETS:
            for cycle in sets[set_name]:
                for a in agents[config]:
                    plan.append(_Run(config, float(em_kw), set_name, cycle, a.controller, a))
                for c in baselines:
                    plan.append(_Run(config, float(em_kw), set_name, cycle, c, None))
    for k, run in enumerate(plan):  # replayed and drawn: each track's lowest seed, TRACE_*
        first_seed = run.agent is not None and run.agent is next(
            a for a in agents[run.config] if a.track == run.agent.track)
        if run.cycle == trace_cycles[run.set_name] and (run.controller in TRACE_CONTROLLERS
                                                        or first_seed):
            plan[k] = dataclasses.replace(run, record=True)
    # a user's file of these names: refused before the runs
    check_outputs(out, (*REPORT_FILES, RANKING_FILE) if any(agents.values()) else REPORT_FILES)
    if benchmark_report.figures_unavailable() is None:
        fig_dir = out / "figures"
        if os.path.lexists(fig_dir) and not fig_dir.is_dir():
            raise OutputError(f"{fig_dir} is not a directory, so the report's figures cannot "
                              "be written there; move it away or choose another --out")
        check_outputs(fig_dir, benchmark_report.figure_names(
            configs, [c for c in configs if agents[c]], {run.config for run in plan
                                                          if run.record}))
    # the slowest runs start first, and the others from the longest cycle down, so that no
    # worker is left with a long one at the end while the others idle; the rows keep the
    # plan's order
    cycles = {c: load_cycle(c) for c in {run.cycle for run in plan}}

    def cost_rank(k: int) -> tuple[int, float]:
        run = plan[k]
        slow = SLOWEST.index(run.controller) if run.controller in SLOWEST else len(SLOWEST)
        return slow, -cycles[run.cycle].duration_s

    started = sorted(range(len(plan)), key=cost_rank)
    done: list[tuple[dict[str, Any], float, Any, dict[str, float] | None] | None] = \
        [None] * len(plan)
    # one pool of workers for the runs and then the figures (their imports, loaded code)
    with processes.WorkerPool(workers, processes.serial_numba) as pool:
        for n, (j, result) in enumerate(pool.unordered(
                _evaluate_run, [(plan[k],) for k in started]), 1):
            i = started[j]
            done[i] = result
            run, (m, secs, _, _) = plan[i], result
            label = f"{run.controller} s{run.agent.seed}" if run.agent else run.controller
            say(f"[{n}/{len(plan)}] {run.config} {run.cycle:<15} {label:<12} "
                f"{m['soc_corrected_fuel_l_per_100km']:7.3f} L/100 km SOC-corrected, "
                f"SOC {m['soc_final']:.4f}  ({secs:.1f} s)")
        # the figures need only the runs (their traces, and their own metrics' summaries)
        traces = _traces(plan, done)
        fig_doc = {"settings": {"configs": configs, "trace_cycles": trace_cycles,
                                "sets": {k: list(v) for k, v in sets.items()}},
                   "summaries": set_summaries(_rows(plan, done, em_kw))}
        figure_note = benchmark_report.figures_unavailable()
        fig_jobs = [] if figure_note else benchmark_report.figure_jobs(fig_doc, agents, traces)
        # DP at every run's own final SOC (the protocol's power split and the run's own
        # track): the final SOCs of one problem solved together, the longest cycles first
        wanted: dict[tuple[str, float, str, str], set[float]] = {}
        for run, result in zip(plan, done, strict=True):
            assert result is not None
            m = result[0]
            for track in dp_tracks(m["track"]):
                wanted.setdefault((run.config, run.em_kw, run.cycle, track), set()).add(
                    float(m["soc_final"]))
        groups = sorted(wanted, key=lambda g: -cycles[g[2]].duration_s * len(wanted[g]))
        targets = [sorted(wanted[g]) for g in groups]
        # the figures are drawn among the solves of about their length (after the longer
        # half), so that no worker idles at the end of the round; each call is tagged with
        # what it is (a DP group or a figure) and its index there
        tagged: list[tuple[str, int, Callable[..., Any], tuple[Any, ...]]] = [
            ("dp", j, _dp_group, (*g, x))
            for j, (g, x) in enumerate(zip(groups, targets, strict=True))]
        half = (len(tagged) + 1) // 2
        tagged[half:half] = [("figure", k, benchmark_report.draw_figure, fig_jobs[k][2])
                             for k in benchmark_report.drawing_order(fig_jobs)]
        references: dict[tuple[str, float, str], dict[tuple[str, float], Any]] = {}
        drawn: list[Any] = [None] * len(fig_jobs)
        n = 0
        for i, result in pool.unordered_calls([(fn, a) for _, _, fn, a in tagged]):
            kind, j = tagged[i][:2]
            if kind == "figure":
                drawn[j] = result
                continue
            answers, secs = result
            config, kw, cycle, track = groups[j]
            refs = references.setdefault((config, kw, cycle), {})
            refs.update(zip(((track, x) for x in targets[j]), answers, strict=True))
            n += 1
            say(f"[DP {n}/{len(groups)}] {config} {cycle:<15} {track:<12} "
                f"{len(answers)} final SOCs  ({secs:.1f} s)")
        for run, result in zip(plan, done, strict=True):
            assert result is not None
            compare_with_dp(result[0], run.config, run.em_kw, cycles[run.cycle], SOC_INIT,
                            references=references[(run.config, run.em_kw, run.cycle)])
        rows = _rows(plan, done, em_kw)
        replay_checks = [
            {"config": run.config, "cycle": run.cycle, "controller": run.controller,
             "seed": run.agent.seed if run.agent else None, **result[3]}
            for run, result in zip(plan, done, strict=True)
            if result is not None and result[2] is not None]
        _fill_relative(rows)
        summaries = set_summaries(rows)
        checks = target_checks(summaries, configs)
        eval_s = time.perf_counter() - t_start

        import hev_gym

        meta = {
            "format": "hev-gym-benchmark/1",
            "hev_gym_version": hev_gym.__version__,
            "commit": source_commit(),
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "command": command,
            "settings": {
                "quick": bool(quick), "configs": configs, "em_kw": float(em_kw),
                "soc_init": SOC_INIT, "sets": {k: list(v) for k, v in sets.items()},
                "controllers": [*dict.fromkeys(c for a in agents.values()
                                               for c in agent_controllers(a)), *baselines],
                "tracks": dict(TRACKS),
                "agents_source": str(agents_dir) if agents_dir is not None else "pretrained",
                "dp_grid": dict(DP_GRID), "own_dp_grids": {k: dict(v) for k, v in
                                                           OWN_DP_GRIDS.items()},
                "trace_cycles": trace_cycles, "targets": TARGETS,
            },
            "agents": {c: [{"seed": a.seed, "path": str(a.path), "algo": a.algo,
                            "track": a.track, "action_type": a.action_type,
                            "controller": a.controller,
                            "timesteps": a.metadata.get("timesteps"),
                            "train_cycles": a.metadata.get("train_cycles"),
                            "commit": a.metadata.get("commit")} for a in agents[c]]
                       for c in configs},
            "agents_note": agents_note,
        }
        doc = {
            **meta,
            "rows": rows,
            "cycle_stats": cycle_stats(rows),
            "summaries": summaries,
            "checks": checks,
            "replay_checks": replay_checks,
        }
        # results.json is written last and says the run finished: an earlier run's must not vouch
        # for this run's report files if writing them fails (e.g. the disk fills up)
        remove_output(out / "results.json")
        written = benchmark_report.write_report(
            out, doc, agents, traces,
            drawn=None if figure_note else benchmark_report.collect_figures(fig_jobs, drawn))
    ranking_path = out / RANKING_FILE
    if any(agents.values()):
        from hev_gym.agents.artifact import PRETRAINED

        root = PRETRAINED if agents_dir is None else Path(agents_dir)
        ranking = agent_ranking(rows, agents, root)
        ranking.update(commit=meta["commit"], created_utc=meta["created_utc"],
                       sets=meta["settings"]["sets"], quick=bool(quick))
        _atomic_write(ranking_path, json.dumps(ranking, indent=1, allow_nan=False) + "\n")
        written.append(ranking_path)
    else:
        remove_output(ranking_path)  # an earlier run's (a user's file of that name stays)
    total = time.perf_counter() - t_start
    doc["run_time_s"] = {"total": round(total, 3), "runs": round(eval_s, 3),
                         "report": round(total - eval_s, 3)}
    doc["figures"] = [p.name for p in written if p.suffix == ".png"]
    results = out / "results.json"
    _atomic_write(results, json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return BenchmarkResult(out=out, files=(*written, results), checks=checks,
                           summaries=summaries, run_time_s=total,
                           n_agents=sum(len(a) for a in agents.values()))


# ------------------------------------------------------------------------------- files
_atomic_write = atomic_write
#: the agents ranked (copied to ``agents/pretrained/ranking.json`` it is ``hev-gym evaluate
#: --policy pretrained``'s choice: hev_gym.agents.artifact.pretrained_path)
RANKING_FILE = "agent_ranking.json"


def agent_ranking(rows: list[dict[str, Any]], agents: dict[str, list[AgentFile]],
                  root: Path) -> dict[str, Any]:
    """Every agent file, per powertrain, ranked by its mean ``percent_above_dp`` over the
    *training* cycles (the test cycles choose nothing: their mean is reported, not used);
    an agent without a value on every training cycle ranks last. ``file`` is relative to
    ``root`` (the agents' directory)."""
    from hev_gym.agents.artifact import FORMAT as AGENT_FORMAT

    entries = []
    for config, found in agents.items():
        ranked = []
        for a in found:
            means = {}
            for set_name in SETS:
                vals = [r["percent_above_dp"] for r in rows
                        if r["agent_file"] == str(a.path) and r["set"] == set_name]
                means[set_name] = (float(np.mean(vals)) if vals and all(_finite(v)
                                                                       for v in vals) else None)
            try:
                file = a.path.relative_to(root).as_posix()
            except ValueError:
                file = str(a.path)
            ranked.append({"config": config, "em_kw": a.em_kw, "file": file, "track": a.track,
                           "action_type": a.action_type, "algo": a.algo, "seed": a.seed,
                           "percent_above_dp": means})
        ranked.sort(key=lambda e: (e["percent_above_dp"]["train"] is None,
                                   e["percent_above_dp"]["train"] or 0.0))
        for k, e in enumerate(ranked, 1):
            e["rank"] = k
        entries += ranked
    return {"format": "hev-gym-agent-ranking/1", "agent_format": AGENT_FORMAT,
            "key": "mean percent_above_dp over the training cycles", "agents": entries}


#: the files of a report besides its figures (``figures/*.png``)
REPORT_FILES = ("results.json", "results.csv", "report.md", "headline.md", "report.html")


def csv_value(v: Any) -> str:
    """How ``results.csv`` writes a value (None as empty; floats in full precision)."""
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def rows_csv(rows: list[dict[str, Any]], fields: Sequence[str]) -> str:
    """``rows`` as CSV text with the columns ``fields`` (missing entries empty; see
    :func:`csv_value`)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(fields)
    for r in rows:
        w.writerow([csv_value(r.get(k)) for k in fields])
    return buf.getvalue()


def results_csv(rows: list[dict[str, Any]]) -> str:
    return rows_csv(rows, RESULT_FIELDS)
