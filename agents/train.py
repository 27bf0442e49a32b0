"""Training an RL power manager on the native vector env (``hev-gym train``).

:func:`train` builds ``hev_gym/PowerManager-v0``'s numpy-batched vector env over the training
cycles (one drawn per episode, initial SOC drawn from the configuration's range), wraps it
for stable-baselines3 (:class:`hev_gym.envs.sb3.SB3VecEnv`; the thesis' 25 discrete actions
for DQN) and trains the algorithm with the shipped hyper-parameters
(``hev_gym/agents/hyperparams/<algo>.toml``, or a file of yours over them). The output
directory holds everything a run needs and produces:

=========================  ============================================================
``run.json``               what was asked (algo, powertrain, cycles, seed, settings),
                           the step count reached, the command and the commit
``model.zip``              the final agent (:mod:`hev_gym.agents.artifact`), written when
                           the run completes
``checkpoints/``           ``step_<N>.zip`` every ``checkpoint_every_steps`` steps (and
                           ``replay_buffer_<N>.pkl``, the replay buffer of SAC, TD3 and
                           DQN); ``latest.json`` names the newest *complete* checkpoint
                           and is written last (files it does not name are never loaded)
``learning_curve.csv``     every ``eval_every_steps``: each training and test cycle driven
                           once, deterministically, from SOC 0.8 (SOC-corrected fuel,
                           ΔSOC, charge sustenance), and ``wall_time_s``: the training's
                           wall-clock seconds so far (the curve's own evaluations not
                           counted; a resumed run continues the count)
``tensorboard/``           SB3's training scalars and the learning-curve figures
=========================  ============================================================

``resume=True`` continues a run up to ``timesteps`` in all (the step count continues; the
settings must be the same): an interrupted run from ``latest.json``, a finished one from its
``model.zip`` when no checkpoint is newer (SAC's, TD3's and DQN's replay buffer is not kept
with it: it starts empty and refills for ``learning_starts`` steps before the updates resume).
A run directory with neither is refused, never trained again from step 0. An interrupted run
(Ctrl-C) writes a checkpoint first.

``timesteps`` is rounded up to whole rollouts, as stable-baselines3 trains: ``num_envs`` x
``n_steps`` env steps for PPO, ``num_envs`` x ``train_freq`` for SAC, TD3 and DQN
(:func:`rollout_steps`). The same seed gives the same agent on the same machine (the
learner runs single-threaded; tested); a resumed run is reproducible too, but is not the
uninterrupted run's twin (the env restarts its episodes at the resume).
"""

from __future__ import annotations

import contextlib
import csv
import datetime as _dt
import inspect
import io
import json
import math
import os
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hev_gym.agents.artifact import Agent, one_torch_thread, read_metadata, save_agent
from hev_gym.agents.config import TrainConfig, algo_class, load_train_config
from hev_gym.agents.protocol import resolve_cycles, training_cycles
from hev_gym.atomic import atomic_replace, atomic_write, check_outputs, output_dir, remove_output
from hev_gym.errors import Interrupted, ParameterError
from hev_gym.plant.simulation import DEFAULT_SOC_INIT

__all__ = ["CURVE_FIELDS", "TrainResult", "TrainingInterrupted", "make_train_env",
           "rollout_steps", "train"]

ENV_ID = "hev_gym/PowerManager-v0"
EVAL_SOC_INIT = DEFAULT_SOC_INIT
CURVE_FIELDS = (
    "step", "set", "cycle", "soc_corrected_fuel_l_per_100km", "fuel_l_per_100km",
    "delta_soc", "charge_sustaining", "trace_missed_s", "wall_time_s",
)
#: run.json entries that must agree for --resume
_RUN_IDENTITY = ("algo", "config", "em_kw", "cycles", "eval_cycles", "seed", "train_config")


class TrainingInterrupted(Interrupted):
    """Training stopped by the user; a checkpoint was written (resume with ``resume=True``)."""


@dataclass(frozen=True)
class TrainResult:
    """What a completed run wrote."""

    out: Path
    model_path: Path
    timesteps: int
    wall_time_s: float
    final_curve: list[dict[str, Any]]


# ----------------------------------------------------------------------------- helpers
_atomic_write_text = atomic_write


def source_commit() -> str | None:
    """The git commit of the installed hev-gym source tree ("+dirty" if it has edits)."""
    root = Path(__file__).resolve().parents[1]
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], check=True,
                             capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], check=True, capture_output=True,
                               text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return sha + ("+dirty" if dirty else "")


def make_train_env(cfg: TrainConfig, config: str, em_kw: float, cycles: Sequence[Any]):
    """The SB3 ``VecEnv`` a run trains on: the native vector env over ``cycles`` (names or
    :class:`~hev_gym.cycles.Cycle` objects), the
    discrete thesis actions for DQN, the learner's reward (:func:`learner_reward`)."""
    import gymnasium as gym

    from hev_gym.envs.sb3 import SB3VecEnv
    from hev_gym.envs.wrappers import ThesisDiscreteVectorActions

    venv = gym.make_vec(ENV_ID, num_envs=cfg.num_envs, vectorization_mode="vector_entry_point",
                        config=config, em_kw=em_kw, cycle=list(cycles),
                        soc_init=cfg.soc_init, soc_target=cfg.soc_target, **dict(cfg.env))
    if cfg.discrete:
        venv = ThesisDiscreteVectorActions(venv)
    return _learner_reward_class()(SB3VecEnv(venv), cfg.reward_scale, cfg.soc_shaping,
                                   cfg.soc_target)


def soc_potential(soc: np.ndarray, soc_target: float, coefficient: float) -> np.ndarray:
    """Φ = −coefficient · (SOC − soc_target)², the shaping potential."""
    return -coefficient * (np.asarray(soc, dtype=np.float64) - soc_target) ** 2


def _learner_reward_class():
    from stable_baselines3.common.vec_env import VecEnvWrapper

    from hev_gym.envs.reader import ObservationReader, env_settings

    class LearnerReward(VecEnvWrapper):
        """The reward the learner sees: ``scale · (r + Φ(s') − Φ(s))``.

        Over an episode the extra terms telescope to Φ(s_T) − Φ(s_0) with Φ = −k (SOC −
        target)² (:func:`soc_potential`): a quadratic terminal penalty on ending away from
        the target SOC — the env's own charge-sustaining aim (its ``soc_target`` is the
        same) — handed out step by step as the SOC drifts, so the learner hears of it when
        it acts. (The discounted form ``γ Φ(s') − Φ(s)`` would keep the optimal policy
        exactly, but it pays ``(1 − γ) k (SOC − target)²`` per step for *being* away from
        the target, which on episodes of 1000–1900 steps taught our agents to drift.) It
        reads SOC from the observation by its field's name. The ``episode`` infos and
        the metrics keep the env's unscaled, unshaped returns.
        """

        def __init__(self, venv: Any, scale: float, coefficient: float,
                     soc_target: float) -> None:
            super().__init__(venv)
            reader = ObservationReader(env_settings(venv).fields)
            self._soc = lambda obs: reader.physical(np.atleast_2d(obs), "soc").astype(np.float64)
            self.scale = float(scale)
            self.coefficient = float(coefficient)
            self.soc_target = float(soc_target)
            self._phi = np.zeros(self.num_envs)

        def reset(self):
            obs = self.venv.reset()
            self._phi = soc_potential(self._soc(obs), self.soc_target, self.coefficient)
            return obs

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            r = rewards.astype(np.float64)
            if self.coefficient:
                soc_next = self._soc(obs)
                for i in np.flatnonzero(dones):  # the episode's last state, not the reset's
                    soc_next[i] = self._soc(infos[i]["terminal_observation"])[0]
                phi_next = soc_potential(soc_next, self.soc_target, self.coefficient)
                r += phi_next - self._phi
                # a new episode starts from the potential of its own first state
                self._phi = np.where(dones, soc_potential(self._soc(obs), self.soc_target,
                                                          self.coefficient), phi_next)
            return obs, (r * self.scale).astype(np.float32), dones, infos

    return LearnerReward


def evaluate_model(model: Any, discrete: bool, config: str, em_kw: float,
                   cycles: dict[str, Sequence[str]], env_kwargs: dict[str, Any]
                   ) -> list[dict[str, Any]]:
    """Each cycle of each named set driven once, deterministically, from SOC 0.8."""
    import gymnasium as gym

    from hev_gym.baselines.evaluate import run_episode

    policy = Agent(model, {"action": "thesis-discrete" if discrete else "continuous"},
                   Path("."))
    rows = []
    for set_name, names in cycles.items():
        for name in names:
            env = gym.make(ENV_ID, config=config, em_kw=em_kw, cycle=name,
                           soc_init=EVAL_SOC_INIT, **env_kwargs)
            m = run_episode(env, policy)
            env.close()
            rows.append({
                "set": set_name, "cycle": name,
                "soc_corrected_fuel_l_per_100km": m["soc_corrected_fuel_l_per_100km"],
                "fuel_l_per_100km": m["fuel_l_per_100km"], "delta_soc": m["delta_soc"],
                "charge_sustaining": bool(m["charge_sustaining"]),
                "trace_missed_s": m["trace_missed_s"],
            })
    return rows


def read_curve(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``learning_curve.csv`` (numbers parsed)."""
    if not path.is_file():
        return []
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        out.append({
            **r, "step": int(r["step"]),
            **{k: float(r[k]) for k in ("soc_corrected_fuel_l_per_100km", "fuel_l_per_100km",
                                        "delta_soc", "trace_missed_s")},
            # (a curve without a wall_time_s column has none)
            "wall_time_s": float(r.get("wall_time_s") or "nan"),
            "charge_sustaining": r["charge_sustaining"] == "True",
        })
    return out


def _write_curve(path: Path, rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CURVE_FIELDS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") for k in CURVE_FIELDS})
    _atomic_write_text(path, buf.getvalue())


# --------------------------------------------------------------------------- callback
def _callback_class():
    from stable_baselines3.common.callbacks import BaseCallback

    class RunCallback(BaseCallback):
        """Checkpoints and the learning curve, at their step intervals."""

        def __init__(self, run: _Run) -> None:
            super().__init__()
            self.run = run

        def _on_step(self) -> bool:
            n = self.num_timesteps
            r = self.run
            if n >= r.next_eval:
                r.record_curve(self.model, n)
                r.next_eval = (n // r.cfg.eval_every_steps + 1) * r.cfg.eval_every_steps
            if n >= r.next_checkpoint:
                r.checkpoint(self.model)
                r.next_checkpoint = ((n // r.cfg.checkpoint_every_steps + 1)
                                     * r.cfg.checkpoint_every_steps)
            return True

    return RunCallback


class _Run:
    """One output directory: its files and the bookkeeping between them."""

    def __init__(self, out: Path, cfg: TrainConfig, identity: dict[str, Any]) -> None:
        self.out = out
        self.cfg = cfg
        self.identity = identity
        self.ckpt_dir = out / "checkpoints"
        self.curve_path = out / "learning_curve.csv"
        self.curve: list[dict[str, Any]] = []
        self.next_eval = 0
        self.next_checkpoint = cfg.checkpoint_every_steps
        # the training's wall clock: seconds before this process (a resumed run), the
        # process' start, and the time spent on the curve's evaluations (not counted)
        self.notes: dict[str, Any] = {}  #: what run.json reports besides the identity
        self.wall_before_s = 0.0
        self.started = time.perf_counter()
        self.eval_s = 0.0

    def wall_time_s(self) -> float:
        """Training wall-clock seconds so far, the curve's evaluations not counted."""
        return self.wall_before_s + time.perf_counter() - self.started - self.eval_s

    @property
    def off_policy(self) -> bool:
        return self.cfg.algo != "ppo"

    def latest(self) -> dict[str, Any] | None:
        p = self.ckpt_dir / "latest.json"
        if not p.is_file():
            return None
        try:
            latest = json.loads(p.read_text(encoding="utf-8"))
            ok = (self.ckpt_dir / latest["file"]).is_file()
        except (OSError, ValueError, KeyError, TypeError):
            ok = False
        if not ok:
            raise ParameterError(f"{p} is damaged or names a missing checkpoint; delete "
                                 f"{self.ckpt_dir} to start over")
        return latest

    def resume_source(self) -> dict[str, Any]:
        """What ``--resume`` loads: ``steps``, ``path`` and (off-policy) ``replay_buffer``.
        The newest complete checkpoint, or the finished ``model.zip`` where no checkpoint is
        as new (a run that finished before its first checkpoint, or past its last)."""
        latest = self.latest()
        final = self.out / "model.zip"
        if final.is_file():
            steps = read_metadata(final).get("timesteps")
            if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
                raise ParameterError(f"{final} records no step count; cannot resume from it")
            if latest is None or steps > latest["steps"]:
                return {"steps": steps, "path": final, "finished": True}
        if latest is None:
            raise ParameterError(
                f"nothing to resume from in {self.out}: no checkpoint (one is written every "
                f"{self.cfg.checkpoint_every_steps} steps and on Ctrl-C) and no finished "
                "model.zip; train without --resume into another --out, or delete "
                f"{self.out} to start over")
        return {"steps": latest["steps"], "path": self.ckpt_dir / latest["file"],
                "replay_buffer": (self.ckpt_dir / latest["replay_buffer"]
                                  if latest.get("replay_buffer") else None)}

    def checkpoint(self, model: Any) -> None:
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        n = int(model.num_timesteps)
        name = f"step_{n}.zip"
        save_agent(model, self.ckpt_dir / name, self.metadata(model, checkpoint=True))
        entry: dict[str, Any] = {"steps": n, "file": name}
        if self.off_policy:  # one buffer per step, so latest.json's model and buffer agree
            buffer = f"replay_buffer_{n}.pkl"
            tmp = self.ckpt_dir / f".replay_buffer.{os.getpid()}.tmp.pkl"
            try:
                model.save_replay_buffer(tmp)
                atomic_replace(tmp, self.ckpt_dir / buffer)
            finally:
                tmp.unlink(missing_ok=True)
            entry["replay_buffer"] = buffer
        _write_curve(self.curve_path, self.curve)
        _atomic_write_text(self.ckpt_dir / "latest.json", json.dumps(entry, indent=1))
        for old in self.ckpt_dir.glob("replay_buffer*.pkl"):  # only latest.json's is needed
            if old.name != entry.get("replay_buffer"):
                remove_output(old)  # only a buffer hev-gym wrote
        self.write_run_json(n, completed=False)

    def record_curve(self, model: Any, step: int) -> None:
        if any(r["step"] == step for r in self.curve):
            return
        ident = self.identity
        wall = self.wall_time_s()
        t0 = time.perf_counter()
        rows = evaluate_model(model, self.cfg.discrete, ident["config"], ident["em_kw"],
                              {"train": ident["cycles"], "test": ident["eval_cycles"]},
                              dict(self.cfg.env))
        self.eval_s += time.perf_counter() - t0
        for r in rows:
            r["step"] = step
            r["wall_time_s"] = round(wall, 3)
        self.curve.extend(rows)
        _write_curve(self.curve_path, self.curve)
        logger = getattr(model, "_logger", None)
        if logger is not None:
            for set_name in ("train", "test"):
                vals = [r["soc_corrected_fuel_l_per_100km"] for r in rows if r["set"] == set_name]
                if vals:
                    logger.record(f"eval_{set_name}/soc_corrected_fuel_l_per_100km",
                                  float(np.mean(vals)))

    def metadata(self, model: Any, checkpoint: bool = False) -> dict[str, Any]:
        import stable_baselines3
        import torch

        import hev_gym

        ident = self.identity
        return {
            "algo": ident["algo"], "config": ident["config"], "em_kw": ident["em_kw"],
            "env_kwargs": dict(self.cfg.env),
            "action": "thesis-discrete" if self.cfg.discrete else "continuous",
            "train_cycles": list(ident["cycles"]), "timesteps": int(model.num_timesteps),
            "seed": ident["seed"], "train_config": self.cfg.to_dict(),
            "command": ident.get("command"), "commit": ident.get("commit"),
            "checkpoint": checkpoint,
            "train_wall_time_s": round(self.wall_time_s(), 3),
            "versions": {"hev_gym": hev_gym.__version__, "stable_baselines3":
                         stable_baselines3.__version__, "torch": torch.__version__},
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        }

    def write_run_json(self, steps: int, completed: bool, **extra: Any) -> None:
        doc = {**self.identity, "timesteps_done": steps, "completed": completed,
               **self.notes, **extra}
        _atomic_write_text(self.out / "run.json", json.dumps(doc, indent=1))


def _same_setting(key: str, before: Any, now: Any) -> bool:
    """Whether a run's recorded identity entry is the one asked. A training configuration
    recorded before a setting existed holds that setting's default: it is compared completed."""
    if key == "train_config" and isinstance(before, dict) and before != now:
        try:
            return TrainConfig(**before).to_dict() == now
        except (TypeError, ParameterError):  # a setting this version does not know, or bad
            return False
    return before == now


def _check_resume(out: Path, identity: dict[str, Any]) -> dict[str, Any]:
    p = out / "run.json"
    try:
        prev = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ParameterError(f"nothing to resume in {out} (no run.json)") from None
    except (OSError, ValueError):
        raise ParameterError(f"{p} is damaged; cannot resume") from None
    diff = [k for k in _RUN_IDENTITY if not _same_setting(k, prev.get(k), identity[k])]
    if diff:
        detail = "; ".join(f"{k}: run has {prev.get(k)!r}, asked {identity[k]!r}" for k in diff)
        raise ParameterError(f"--resume must repeat the run's settings ({detail})")
    return prev


def rollout_steps(model: Any) -> tuple[int, str] | None:
    """The env steps ``model`` trains in whole units of, and how they are made up: one
    rollout (``num_envs`` x ``n_steps``) of an on-policy algorithm, ``num_envs`` x
    ``train_freq`` steps of an off-policy one; None for a ``train_freq`` counted in episodes
    (its steps are not known in advance)."""
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
    from stable_baselines3.common.type_aliases import TrainFrequencyUnit

    n_envs = int(model.n_envs)
    if isinstance(model, OnPolicyAlgorithm):
        per_env = int(model.n_steps)
    else:
        freq = model.train_freq
        if freq.unit != TrainFrequencyUnit.STEP:
            return None
        per_env = int(freq.frequency)
    steps = "step" if per_env == 1 else "steps"
    return n_envs * per_env, f"{n_envs} envs x {per_env} {steps}"


def _rounding_note(model: Any, timesteps: int, done: int) -> str | None:
    """The line that says ``timesteps`` trains more steps (whole rollouts), or None."""
    unit = rollout_steps(model)
    remaining = timesteps - done
    if unit is None or remaining <= 0 or remaining % unit[0] == 0:
        return None
    total = done + -(-remaining // unit[0]) * unit[0]
    asked = f"--timesteps {timesteps}" + (f" less the {done} done" if done else "")
    how = "is less than" if remaining < unit[0] else "is not a multiple of"
    return f"{asked} {how} one rollout ({unit[1]}): trains {total}"


# ------------------------------------------------------------------------------ train
def train(
    algo: str,
    config: str = "C-3",
    em_kw: float = 16.0,
    cycles: str | Sequence[str] = "train",
    timesteps: int = 1_000_000,
    seed: int = 0,
    out: str | Path = "runs/agent",
    *,
    resume: bool = False,
    hyperparams: str | Path | None = None,
    eval_cycles: str | Sequence[str] = "test",
    progress: bool = True,
    tensorboard: bool = True,
    command: str | None = None,
    overrides: dict[str, Any] | None = None,
    log: Callable[[str], None] | None = None,
) -> TrainResult:
    """Train ``algo`` (``ppo``, ``sac``, ``td3``, ``dqn``) on ``config`` at ``em_kw`` kW over
    ``cycles`` for ``timesteps`` env steps in all, rounded up to whole rollouts
    (:func:`rollout_steps`: ``num_envs`` x ``n_steps`` for PPO); see the module docstring for
    ``out`` and ``resume``.

    ``overrides`` replaces top-level settings of the configuration (e.g. ``{"num_envs": 4,
    "eval_every_steps": 500}`` for a short test run). ``log`` gets a line, before the
    training, when ``timesteps`` will be rounded up and when a resumed run continues from its
    finished ``model.zip``."""
    from hev_gym.params import MAX_SEED, MAX_TIMESTEPS, check_int
    from hev_gym.plant.powertrain import check_em_kw, get_config

    check_int("timesteps", timesteps, 1, MAX_TIMESTEPS)
    check_int("seed", seed, 0, MAX_SEED)
    em_kw = check_em_kw("em_kw", em_kw)
    cfg = load_train_config(algo, hyperparams)
    if overrides:
        values = {**cfg.to_dict(), **overrides}
        try:
            cfg = TrainConfig(**values)
        except TypeError as exc:
            raise ParameterError(f"unknown training setting: {exc}") from None
    train_cycles = resolve_cycles(cycles)
    test_cycles = resolve_cycles(eval_cycles) if eval_cycles else ()
    out = Path(out)
    identity = {
        "algo": algo, "config": get_config(config).name, "em_kw": float(em_kw),
        "cycles": list(train_cycles), "eval_cycles": list(test_cycles), "seed": seed,
        "train_config": cfg.to_dict(), "timesteps": timesteps,
        "command": command, "commit": source_commit(),
    }
    run = _Run(out, cfg, identity)
    source = None  # what a resumed run loads (_Run.resume_source)
    if resume:
        prev = _check_resume(out, identity)
        run.notes = {k: prev[k] for k in ("warm_start_steps", "warm_start_mse") if k in prev}
        source = run.resume_source()
        if (source.get("finished") or prev.get("completed")) and timesteps <= source["steps"]:
            raise ParameterError(
                f"{out} holds a finished run of {source['steps']} steps; --resume continues "
                f"it to a larger --timesteps only (got {timesteps})")
        if timesteps < source["steps"]:
            raise ParameterError(
                f"{out}'s checkpoint is at step {source['steps']}; --resume continues it to "
                f"--timesteps at or above that (got {timesteps})")
        run.curve = [r for r in read_curve(run.curve_path) if r["step"] <= source["steps"]]
        walls = [r["wall_time_s"] for r in run.curve if math.isfinite(r["wall_time_s"])]
        run.wall_before_s = max(walls, default=0.0)
    elif (out / "run.json").exists():
        raise ParameterError(f"{out} already holds a training run; pass --resume to continue "
                             "it, or choose another --out")
    out = output_dir(out)
    if not resume:  # a user's file of an output's name: refused before the training starts
        check_outputs(out, ("run.json", "model.zip", "learning_curve.csv",
                            "checkpoints/latest.json"))

    cls = algo_class(algo)
    env = make_train_env(cfg, identity["config"], em_kw,
                         training_cycles(identity["config"], em_kw, train_cycles,
                                         cfg.cycle_speedups))
    tb = str(out / "tensorboard") if tensorboard else None
    t0 = time.perf_counter()
    # one torch thread: repeatable (and, for these small networks, faster)
    with one_torch_thread(), contextlib.closing(env):
        if source is not None:
            model = cls.load(source["path"], env=env, device="cpu", tensorboard_log=tb)
            if source.get("replay_buffer"):
                model.load_replay_buffer(source["replay_buffer"])
            elif source.get("finished"):
                note = (f"resuming from the finished {source['path']} "
                        f"({model.num_timesteps} steps)")
                if run.off_policy:  # a replay buffer is saved with checkpoints only
                    # refilled before the updates resume, as at the start of a run
                    starts = dict(cfg.model).get(
                        "learning_starts",
                        inspect.signature(cls).parameters["learning_starts"].default)
                    model.learning_starts = int(model.num_timesteps) + int(starts)
                    note += (f"; its replay buffer is not saved with it: it starts empty and "
                             f"refills for learning_starts ({starts}) steps before the "
                             "updates resume")
                if log is not None:
                    log(note)
            # the resumed episodes restart from a seed of their own (reproducible)
            model.set_random_seed(seed + int(model.num_timesteps))
            env.seed(seed + int(model.num_timesteps))
        else:
            try:
                model = cls(env=env, seed=seed, tensorboard_log=tb, verbose=0, device="cpu",
                            **dict(cfg.model))
            except (AssertionError, ValueError, TypeError) as exc:  # SB3's checks of [model]
                raise ParameterError(f"[model] of the hyper-parameters: {exc}") from None
        if source is None and cfg.warm_start:
            from hev_gym.agents import warm_start

            data = warm_start.collect(cfg, identity["config"], em_kw, train_cycles,
                                      float(getattr(model, "gamma", 0.99)))
            errors = warm_start.fit(model, data, cfg.warm_start_epochs, seed)
            run.notes.update(warm_start_steps=len(data), warm_start_mse=errors)
        done = int(model.num_timesteps)
        # the curve's first point: the untrained (warm-started, or resumed) agent
        run.record_curve(model, done)
        run.next_eval = (done // cfg.eval_every_steps + 1) * cfg.eval_every_steps
        run.next_checkpoint = (done // cfg.checkpoint_every_steps + 1) * cfg.checkpoint_every_steps
        run.write_run_json(done, completed=False)
        remaining = timesteps - done
        note = _rounding_note(model, timesteps, done)
        if note is not None and log is not None:
            log(note)
        if tb is None:  # (SB3's own logger would leave an empty SB3-<time> dir in the temp dir)
            from stable_baselines3.common.logger import Logger

            model.set_logger(Logger(folder=None, output_formats=[]))
        if remaining > 0:
            try:
                model.learn(remaining, callback=_callback_class()(run),
                            reset_num_timesteps=source is None, tb_log_name=algo,
                            progress_bar=progress)
            except KeyboardInterrupt:
                run.checkpoint(model)
                raise TrainingInterrupted(
                    f"interrupted at step {model.num_timesteps}; checkpoint written — "
                    f"continue with --resume --out {out}"
                ) from None
        steps = int(model.num_timesteps)
        run.record_curve(model, steps)
        model_path = save_agent(model, out / "model.zip", run.metadata(model))
        wall = time.perf_counter() - t0
        run.write_run_json(steps, completed=True, wall_time_s=round(wall, 3),
                           train_wall_time_s=round(run.wall_time_s(), 3))
    final = [r for r in run.curve if r["step"] == steps]
    return TrainResult(out=out, model_path=model_path, timesteps=steps, wall_time_s=wall,
                       final_curve=final)
