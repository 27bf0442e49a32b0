"""Soak test: the native vector env under random actions, every configuration and cycle.

Drives ``hev_gym/PowerManager-v0`` through ``gymnasium.make_vec(...,
vectorization_mode="vector_entry_point")``: one vector env per (configuration, action type)
-- every shipped configuration times every action type -- each with ``cycle=`` every
shipped cycle (each sub-env draws its cycle at every reset) and ``soc_init`` drawn over the
whole SOC window. Actions are random: every other step inside the action type's box (the
env's fast path), the others from the box widened by a quarter of its width on each side,
with 1 % of the entries at +-1000 (the clipping path). The budget is split evenly over the
(configuration, action type) pairs.

Checked at every step, on every sub-env:

* no NaN or infinite value in the observations, rewards or infos (nested ones included);
* every observation inside ``observation_space``;
* ``info["soc"]`` inside the battery's SOC window [soc_min, soc_max] (exactly: no tolerance).

The energy audit: the vector env runs the compiled plant step's lean loop (no audit), so every
plant step of the *audited* sub-envs (sub-env index ``i % check_audit_every == 0``, all
their episodes from first to last step) is replayed with ``full=True`` through a separate
:class:`~hev_gym.plant.stepper.CycleStepper` of the same powertrain, from the SOC, cycle,
step and applied action the env reported (``info["soc"]``, ``info["cycle"]``,
``info["action"]``). For every replayed step, ``|audit.residual_j()| <= 1e-9 *
audit.scale()`` (the plant tests' tolerance), and per episode ``|sum residual| <= 1e-9 *
sum scale``; the replay must also reproduce the env's next SOC, fuel and battery energy
(the lean loop and the full steps of the one compiled step agree; bit-exact in practice,
checked to 1e-12).

Writes a JSON record (atomically) and prints a summary; exits 1 if any check failed.

    nice -n 10 python scripts/soak.py --steps 100_000_000 --out soak.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import hev_gym  # (also registers the id)
from hev_gym.cycles import list_cycles
from hev_gym.envs.common import ACTION_TYPES
from hev_gym.plant.powertrain import list_configs

ENV_ID = "hev_gym/PowerManager-v0"
REPO = Path(__file__).resolve().parents[1]
EM_KW = 16.0  #: machine rating of every configuration [kW] (the env default)
#: relative tolerance of the energy audit (tests/test_plant_*.py use the same)
AUDIT_RTOL = 1e-9
#: replay vs env: next SOC, fuel [g] and battery energy [J], relative to max(1, |value|)
REPLAY_TOL = 1e-12
REPLAY_BATCH = 4096  # rows per full=True plant call
MAX_FAILURES_KEPT = 20


class _Pair:
    """One vector env (a configuration and an action type) and its audit replay."""

    def __init__(self, config: str, action_type: str, envs: int, seed: int, audit_every: int,
                 cycles: list[str]):
        self.config, self.action_type = config, action_type
        probe = gym.make_vec(ENV_ID, num_envs=1, vectorization_mode="vector_entry_point",
                             config=config, em_kw=EM_KW)
        self.soc_window = tuple(float(x) for x in probe.unwrapped.settings.soc_window)
        probe.close()
        self.env = gym.make_vec(
            ENV_ID, num_envs=envs, vectorization_mode="vector_entry_point",
            config=config, em_kw=EM_KW, cycle=cycles, action_type=action_type,
            soc_init=self.soc_window,
        )
        self.venv = self.env.unwrapped
        s = self.venv.settings
        self.cycle_names = [c.name for c in s.cycles]
        self.cycle_steps = np.array([c.n_samples - 1 for c in s.cycles], dtype=np.int64)
        self.n = envs
        self.split = ACTION_TYPES[action_type].command_mode is not None  # one value per env
        self.seed = seed
        self.audited = np.arange(envs) % audit_every == 0 if audit_every > 0 else np.zeros(
            envs, dtype=bool)
        self.replay = s.make_stepper(s.cycles, REPLAY_BATCH) if self.audited.any() else None
        self.space = self.env.single_observation_space
        # per sub-env state, from the infos only
        self.ci = np.zeros(envs, dtype=np.int64)
        self.e = np.zeros(envs, dtype=np.int64)
        self.soc = np.zeros(envs)
        self.uid = np.zeros(envs, dtype=np.int64)  # episode id of each sub-env's episode
        self.next_uid = 0
        self.buf: list[np.ndarray] = []
        self.buf_rows = 0

    def start(self, info: dict[str, Any], mask: np.ndarray) -> None:
        """Sub-envs ``mask`` begin an episode (``info`` is a reset info)."""
        idx = np.flatnonzero(mask)
        self.ci[idx] = [self.cycle_names.index(c) for c in info["cycle"][idx]]
        self.e[idx] = 0
        self.soc[idx] = info["soc"][idx]
        self.uid[idx] = self.next_uid + np.arange(idx.size)
        self.next_uid += idx.size


class Soak:
    """The run's counters and checks (see the module docstring)."""

    def __init__(self, audit_every: int) -> None:
        self.audit_every = audit_every
        self.env_steps = 0
        self.plant_steps = 0
        self.episodes = 0
        self.per_pair: dict[str, dict[str, int]] = {}
        self.cycle_episodes: dict[str, int] = {}
        self.nonfinite = 0
        self.out_of_space = 0
        self.soc_violations = 0
        self.max_soc_violation = 0.0
        self.soc_seen = [math.inf, -math.inf]
        self.clipped_actions = 0
        self.audited_steps = 0
        self.audited_episodes = 0
        self.audited_finished = 0
        self.max_audit_rel = 0.0
        self.max_episode_audit_rel = 0.0
        self.audit_failures = 0
        self.max_replay_diff = 0.0
        self.replay_failures = 0
        self.failures: list[dict[str, Any]] = []
        # per episode uid (global over pairs): sum of residuals and of scales
        self._ep_res: dict[tuple[str, int], list[float]] = {}

    def fail(self, **what: Any) -> None:
        if len(self.failures) < MAX_FAILURES_KEPT:
            self.failures.append({k: _plain(v) for k, v in what.items()})

    # ------------------------------------------------------------------ per step checks
    def check_step(self, p: _Pair, call: int, obs, reward, info) -> None:
        bad = _count_nonfinite(obs) + _count_nonfinite(reward) + _count_nonfinite_info(info)
        if bad:
            self.nonfinite += bad
            self.fail(check="finite", pair=p.config + "/" + p.action_type, call=call,
                      count=bad, seed=p.seed)
        lo, hi = p.space.low, p.space.high
        out = (obs < lo) | (obs > hi)
        if out.any():
            rows = np.flatnonzero(out.any(axis=1))
            self.out_of_space += rows.size
            self.fail(check="observation_space", pair=p.config + "/" + p.action_type,
                      call=call, sub_envs=rows[:5], seed=p.seed,
                      fields=np.flatnonzero(out[rows[0]]))
        soc = info["soc"]
        m = info["_soc"]
        s = soc[m]
        w_lo, w_hi = p.soc_window
        viol = np.maximum(np.maximum(w_lo - s, s - w_hi), 0.0)
        if s.size:
            self.soc_seen[0] = min(self.soc_seen[0], float(s.min()))
            self.soc_seen[1] = max(self.soc_seen[1], float(s.max()))
        if (viol > 0).any():
            self.soc_violations += int((viol > 0).sum())
            self.max_soc_violation = max(self.max_soc_violation, float(viol.max()))
            self.fail(check="soc_window", pair=p.config + "/" + p.action_type, call=call,
                      sub_envs=np.flatnonzero(m)[viol > 0][:5], soc=s[viol > 0][:5],
                      seed=p.seed)

    # ------------------------------------------------------------------ audit replay
    def record(self, p: _Pair, stepped: np.ndarray, info: dict[str, Any]) -> None:
        """Queue the audited sub-envs' step just taken for the full=True replay."""
        rows = np.flatnonzero(stepped & p.audited)
        if rows.size == 0:
            return
        t = p.e[rows] % p.cycle_steps[p.ci[rows]]
        act = info["action"][rows].astype(np.float64)
        gen = np.zeros(rows.size) if p.split else act[:, 1]
        block = np.stack([
            p.ci[rows].astype(np.float64), t.astype(np.float64), p.soc[rows], act[:, 0], gen,
            info["soc"][rows], info["fuel_g"][rows], info["battery_chemical_j"][rows],
            p.uid[rows].astype(np.float64),
        ])
        p.buf.append(block)
        p.buf_rows += rows.size
        if p.buf_rows >= REPLAY_BATCH:
            self.flush(p, final=False)

    def flush(self, p: _Pair, final: bool) -> None:
        if not p.buf:
            return
        data = np.concatenate(p.buf, axis=1)
        end = data.shape[1] if final else data.shape[1] // REPLAY_BATCH * REPLAY_BATCH
        p.buf = [data[:, end:]] if end < data.shape[1] else []
        p.buf_rows = data.shape[1] - end
        for a in range(0, end, REPLAY_BATCH):
            self._replay(p, data[:, a : a + REPLAY_BATCH])

    @staticmethod
    def _command_w(p: _Pair, ci, t, soc, action) -> np.ndarray:
        """The machine power command [W] the env applied for a learnable power-split action
        (``info["action"]``): the engine-share rule over the replay stepper's power limits,
        or the equivalence factor's ECMS choice (the one-vehicle entry point's; the replay
        then checks the rest of the step on the full steps)."""
        from hev_gym.plant import kernel
        from hev_gym.plant.commands import engine_share_command_w_array

        settings = p.venv.settings
        value = settings.action.command(settings.action.unit(action), settings)
        st = p.replay
        rows = st._row_of_sample[st._offset[ci] + t]
        if p.action_type == "engine_share":
            low, high = st.power_limits(ci, t, soc)
            return engine_share_command_w_array(low, high, value,
                                                st.kinematics_rows(rows).braking)
        a = st.kernel
        return np.array([kernel.ecms_command_one(a.kin, a.par, int(r), float(x), float(v))
                         for r, x, v in zip(rows, soc, value, strict=True)])

    def _replay(self, p: _Pair, d: np.ndarray) -> None:
        k = d.shape[1]
        if k < REPLAY_BATCH:  # pad to the replay plant's batch size with the first row
            d = np.concatenate([d, np.repeat(d[:, :1], REPLAY_BATCH - k, axis=1)], axis=1)
        ci, t = d[0].astype(np.int64), d[1].astype(np.int64)
        soc, ema, gen = d[2], d[3], d[4]
        if p.action_type in ("engine_share", "equivalence_factor"):
            r = p.replay.step_power(ci, t, soc, self._command_w(p, ci, t, soc, ema), full=True)
        elif p.split:
            r = p.replay.step_split(ci, t, soc, ema, full=True)
        else:
            r = p.replay.step(ci, t, soc, ema, gen, full=True)
        res = np.asarray(r.audit.residual_j())[:k]
        scale = np.asarray(r.audit.scale())[:k]
        rel = np.abs(res) / np.maximum(scale, np.finfo(float).tiny)
        self.audited_steps += k
        self.max_audit_rel = max(self.max_audit_rel, float(rel.max()))
        badly = np.abs(res) > AUDIT_RTOL * scale
        if badly.any():
            self.audit_failures += int(badly.sum())
            j = int(np.flatnonzero(badly)[0])
            self.fail(check="audit_step", pair=p.config + "/" + p.action_type,
                      cycle=p.cycle_names[ci[j]], t=t[j], soc=soc[j], ema=ema[j], gen=gen[j],
                      residual_j=res[j], scale_j=scale[j])
        diffs = []
        for got, want in ((r.soc_next, d[5]), (r.fuel_g, d[6]),
                          (r.audit.battery_chemical_j, d[7])):
            got = np.asarray(got)[:k]
            want = want[:k]
            diffs.append(np.abs(got - want) / np.maximum(1.0, np.abs(want)))
        diff = np.max(diffs, axis=0)
        self.max_replay_diff = max(self.max_replay_diff, float(diff.max()))
        if (diff > REPLAY_TOL).any():
            self.replay_failures += int((diff > REPLAY_TOL).sum())
            j = int(np.argmax(diff))
            self.fail(check="replay", pair=p.config + "/" + p.action_type,
                      cycle=p.cycle_names[ci[j]], t=t[j], soc=soc[j], ema=ema[j], gen=gen[j],
                      diff=diff[j])
        uid = d[8, :k].astype(np.int64)
        u, inv = np.unique(uid, return_inverse=True)
        sres = np.bincount(inv, weights=res, minlength=u.size)
        sscale = np.bincount(inv, weights=scale, minlength=u.size)
        for i, key in enumerate(u.tolist()):
            acc = self._ep_res.setdefault((p.config + "/" + p.action_type, key), [0.0, 0.0])
            acc[0] += sres[i]
            acc[1] += sscale[i]

    def close_episodes(self) -> None:
        """Per-episode audit over every audited episode (finished or cut by the budget)."""
        for key, (res, scale) in self._ep_res.items():
            rel = abs(res) / max(scale, np.finfo(float).tiny)
            self.max_episode_audit_rel = max(self.max_episode_audit_rel, rel)
            if abs(res) > AUDIT_RTOL * scale:
                self.audit_failures += 1
                self.fail(check="audit_episode", pair=key[0], episode=key[1], residual_j=res,
                          scale_j=scale)
        self.audited_episodes = len(self._ep_res)
        self._ep_res.clear()


def run_soak(steps: int = 100_000_000, envs: int = 512, seed: int = 0,
             check_audit_every: int = 1, configs: list[str] | None = None,
             cycles: list[str] | None = None, progress: bool = False) -> dict[str, Any]:
    """Run the soak; returns the record (printed by :func:`summary`).

    :param steps: env-steps in all (at least; split evenly over the pairs, whole batches).
    :param envs: sub-envs per vector env. Each vector env runs ``steps / (pairs * envs)``
        steps, which must be several times the longest episode (FTP-75, 1874 steps) for
        every cycle's episodes to end: 512 gives 8878 at 10^8 steps (4096 gave 1110, and
        the five cycles longer than that never finished an episode).
    :param check_audit_every: replay every K-th sub-env's steps with the audit (1: all of
        them, 0: none).
    :param configs, cycles: subsets (default: every shipped one; the tests use fewer).
    """
    configs = list_configs() if configs is None else configs
    cycles = list_cycles() if cycles is None else cycles
    pairs = [(c, a) for c in configs for a in ACTION_TYPES]
    calls = max(1, math.ceil(steps / (len(pairs) * envs)))
    soak = Soak(check_audit_every)
    commit = _commit()  # the code that runs (taken at the start: edits during a run don't count)
    t_start = time.perf_counter()
    for k, (config, action_type) in enumerate(pairs):
        t_pair = time.perf_counter()
        pair_seed = seed + k * envs
        p = _Pair(config, action_type, envs, pair_seed, check_audit_every, cycles)
        rng = np.random.default_rng([seed, k])
        obs, info = p.env.reset(seed=pair_seed)
        p.start(info, np.ones(envs, dtype=bool))
        soak.check_step(p, -1, obs, np.zeros(envs), info)
        space = p.env.single_action_space
        width = space.shape[0]
        low, span = space.low, space.high - space.low  # (float32; each type's own box)
        counts = {"env_steps": 0, "plant_steps": 0, "episodes": 0}
        for call in range(calls):
            if call % 2 == 0:
                a = low + span * rng.random((envs, width), dtype=np.float32)
            else:
                a = rng.uniform(low - 0.25 * span, low + 1.25 * span,
                                (envs, width)).astype(np.float32)
                wild = rng.random((envs, width)) < 0.01
                a[wild] = np.where(rng.random(int(wild.sum())) < 0.5, -1e3, 1e3)
            obs, reward, terminated, truncated, info = p.env.step(a)
            stepped = info.get("_action", np.zeros(envs, dtype=bool))
            soak.check_step(p, call, obs, reward, info)
            soak.clipped_actions += int(info["action_clipped"].sum()) if stepped.any() else 0
            soak.record(p, stepped, info)
            p.e[stepped] += 1
            p.soc[:] = info["soc"]
            n_stepped = int(stepped.sum())
            counts["env_steps"] += envs
            counts["plant_steps"] += n_stepped
            done = terminated | truncated
            if done.any():
                counts["episodes"] += int(done.sum())
                soak.audited_finished += int((done & p.audited).sum())
                for c in p.ci[done].tolist():
                    name = p.cycle_names[c]
                    soak.cycle_episodes[name] = soak.cycle_episodes.get(name, 0) + 1
                exp = p.cycle_steps[p.ci[done]]
                if not (np.all(truncated[done]) and np.all(p.e[done] == exp)):
                    soak.fail(check="episode_end", pair=config + "/" + action_type, call=call)
            if "_cycle" in info and info["_cycle"].any():
                p.start(info, info["_cycle"])
        soak.flush(p, final=True)
        p.env.close()
        counts["wall_s"] = round(time.perf_counter() - t_pair, 3)
        soak.per_pair[config + "/" + action_type] = counts
        soak.env_steps += counts["env_steps"]
        soak.plant_steps += counts["plant_steps"]
        soak.episodes += counts["episodes"]
        if progress:
            print(f"  {config:5s} {action_type:11s} {counts['env_steps']:>12,d} env-steps "
                  f"{counts['episodes']:>8,d} episodes {counts['wall_s']:8.1f} s", flush=True)
    soak.close_episodes()
    wall = time.perf_counter() - t_start
    ok = not (soak.nonfinite or soak.out_of_space or soak.soc_violations
              or soak.audit_failures or soak.replay_failures or soak.failures)
    audited_fraction = float(np.mean(np.arange(envs) % check_audit_every == 0)) if (
        check_audit_every > 0) else 0.0
    return {
        "ok": ok,
        "steps_requested": steps,
        "env_steps": soak.env_steps,
        "plant_steps": soak.plant_steps,
        "episodes_finished": soak.episodes,
        "num_envs": envs,
        "seed": seed,
        "em_kw": EM_KW,
        "configs": configs,
        "action_types": list(ACTION_TYPES),
        "cycles": cycles,
        "per_pair": soak.per_pair,
        "episodes_per_cycle": {c: soak.cycle_episodes.get(c, 0) for c in cycles},
        "cycles_without_finished_episode": [c for c in cycles
                                            if soak.cycle_episodes.get(c, 0) == 0],
        "wall_s": round(wall, 3),
        "env_steps_per_s": round(soak.env_steps / wall, 1),
        "nonfinite_count": soak.nonfinite,
        "observations_outside_space": soak.out_of_space,
        "soc_window_violations": soak.soc_violations,
        "max_soc_violation": soak.max_soc_violation,
        "soc_min_seen": soak.soc_seen[0],
        "soc_max_seen": soak.soc_seen[1],
        "clipped_actions": soak.clipped_actions,
        "audit": {
            "check_audit_every": check_audit_every,
            "audited_sub_env_fraction": audited_fraction,
            "audited_plant_steps": soak.audited_steps,
            "audited_episodes": soak.audited_episodes,
            "audited_episodes_finished": soak.audited_finished,
            "rtol": AUDIT_RTOL,
            "max_step_relative_residual": soak.max_audit_rel,
            "max_episode_relative_residual": soak.max_episode_audit_rel,
            "failures": soak.audit_failures,
            "max_replay_difference": soak.max_replay_diff,
            "replay_tolerance": REPLAY_TOL,
            "replay_failures": soak.replay_failures,
        },
        "failures": soak.failures,
        "machine": _machine(),
        "commit": commit,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


# ---------------------------------------------------------------------------- helpers


def _count_nonfinite(x: Any) -> int:
    a = np.asarray(x)
    if a.dtype.kind not in "fc":
        return 0
    return int(a.size - np.count_nonzero(np.isfinite(a)))


def _count_nonfinite_info(info: dict[str, Any]) -> int:
    bad = 0
    for v in info.values():
        bad += _count_nonfinite_info(v) if isinstance(v, dict) else _count_nonfinite(v)
    return bad


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _machine() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "gymnasium": gym.__version__,
        "hev_gym": hev_gym.__version__,
    }


def _commit() -> dict[str, Any]:
    """HEAD of the repository and whether tracked files differ from it."""
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], check=True,
                              capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain",
                                "--untracked-files=no"], check=True, capture_output=True,
                               text=True).stdout.strip() != ""
    except (OSError, subprocess.CalledProcessError):
        return {"sha": None, "dirty": None}
    return {"sha": head, "dirty": dirty}


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write ``obj`` to ``path`` through a temporary file in the same folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def summary(rec: dict[str, Any]) -> str:
    a = rec["audit"]
    lines = [
        f"soak {'PASSED' if rec['ok'] else 'FAILED'}: {rec['env_steps']:,d} env-steps "
        f"({rec['plant_steps']:,d} plant steps), {rec['episodes_finished']:,d} episodes, "
        f"{len(rec['configs'])} configs x {len(rec['action_types'])} action types x "
        f"{len(rec['cycles'])} cycles, {rec['num_envs']} envs",
        f"  wall {rec['wall_s']:.1f} s, {rec['env_steps_per_s']:,.0f} env-steps/s",
        f"  non-finite values {rec['nonfinite_count']}, observations outside the space "
        f"{rec['observations_outside_space']}, SOC window violations "
        f"{rec['soc_window_violations']} (max {rec['max_soc_violation']:.3g}; SOC seen "
        f"[{rec['soc_min_seen']:.6f}, {rec['soc_max_seen']:.6f}]), clipped actions "
        f"{rec['clipped_actions']:,d}",
        f"  audit: {a['audited_sub_env_fraction']:.2%} of the sub-envs (every "
        f"{a['check_audit_every']}), {a['audited_plant_steps']:,d} plant steps in "
        f"{a['audited_episodes']:,d} episodes ({a['audited_episodes_finished']:,d} finished) "
        f"replayed with full=True; max relative residual per step "
        f"{a['max_step_relative_residual']:.3g}, per episode "
        f"{a['max_episode_relative_residual']:.3g} (tolerance {a['rtol']:g}); failures "
        f"{a['failures']}; replay vs env max difference {a['max_replay_difference']:.3g}",
    ]
    if rec["cycles_without_finished_episode"]:
        lines.append("  note: no episode of " + ", ".join(rec["cycles_without_finished_episode"])
                     + " ended (driven, but the budget per vector env is shorter than them)")
    for f in rec["failures"][:5]:
        lines.append(f"  FAILURE {f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000_000,
                        help="env-steps in all (split evenly over the config/action pairs)")
    parser.add_argument("--envs", type=int, default=512,
                        help="sub-envs per vector env (fewer: longer runs, every cycle ends)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="write the record here (JSON)")
    parser.add_argument("--check-audit-every", type=int, default=1,
                        help="replay every K-th sub-env with the audit (0: none, 1: all)")
    parser.add_argument("--configs", nargs="+", default=None, help="(default: all)")
    args = parser.parse_args(argv)
    rec = run_soak(args.steps, args.envs, args.seed, args.check_audit_every, args.configs,
                   progress=True)
    rec["command"] = " ".join(["python", "scripts/soak.py", *(argv or sys.argv[1:])])
    if args.out is not None:
        write_json_atomic(args.out, rec)
    print(summary(rec))
    return 0 if rec["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
