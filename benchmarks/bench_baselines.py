"""ECMS baselines' speed on this machine: the time of an episode and of the tuning.

For C-3 and P-4 at 16 kW from SOC 0.8 on each cycle (default the benchmark's training
cycles, ``hev_gym.agents.protocol.TRAIN_CYCLES``), prints the time of one episode of
``ECMSPolicy`` (the 9 x 5 (EMA, GEN) grid, ``ecms``) and of ``SplitECMSPolicy`` (the env's
power-split action, ``ecms-split``), both at s = 2.7 (the median of ``--repeat`` episodes,
the env's steps included), and the episodes and wall time of ``tune_equivalence_factor``
(what ``ecms`` runs before its episode) and ``tune_split_equivalence_factor``
(``ecms-split``'s), with the ``s`` each found and its dSOC. Episode counts are
deterministic; times are not.

    python benchmarks/bench_baselines.py [--quick] [--cycles NEDC,ECE-15] [--repeat N]
    python benchmarks/bench_baselines.py --compare-with DIR [--rounds N] [--quick]

``--compare-with DIR`` runs the same measurements with the hev-gym source tree in ``DIR``
and with this one, each in a child process, alternately (one run of each per round, the
order swapped every round), and prints each run's figures and the median over rounds of
the ratio DIR / this of adjacent runs (which share the machine's load; on a machine shared
with other jobs that is steadier than either run's times). ``DIR`` must import as
``hev_gym`` with ``PYTHONPATH=DIR``; for an unpacked ``git archive`` link the directories
the install maps into the package::

    git archive c75e001 | tar -x -C /tmp/old
    for d in baselines agents experiments; do ln -s ../$d /tmp/old/hev_gym/$d; done
    ln -s ../cycles /tmp/old/hev_gym/cycles_data
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

CONFIGS = ("C-3", "P-4")
EM_KW = 16.0
SOC_INIT = 0.8
S_TIMED = 2.7
QUICK_CYCLES = ("ECE-15", "THESIS-URBAN")


def _episode_s(env, policy, repeat: int) -> float:
    from hev_gym.baselines.evaluate import run_episode

    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        run_episode(env, policy)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _tuned(env, policy_class, low: float, high: float) -> dict:
    """``tune_equivalence_factor``'s episodes, wall time [s], s and dSOC over [low, high]."""
    from hev_gym.baselines.ecms import tune_equivalence_factor

    tried = []

    def make(e, s):
        tried.append(s)
        return policy_class(e, s)

    t0 = time.perf_counter()
    s, metrics = tune_equivalence_factor(env, low, high, make_policy=make)
    return {"episodes": len(tried), "wall_s": time.perf_counter() - t0, "s": s,
            "delta_soc": metrics["delta_soc"]}


def measure(cycles: list[str], repeat: int) -> dict:
    """Every figure of one run, with the hev_gym this process imports."""
    import gymnasium as gym

    import hev_gym
    from hev_gym.baselines.ecms import ECMSPolicy
    from hev_gym.baselines.ecms_split import SplitECMSPolicy
    from hev_gym.envs.reader import env_settings

    env_id = "hev_gym/PowerManager-v0"
    rows = []
    for config in CONFIGS:
        for cycle in cycles:
            kw = {"config": config, "em_kw": EM_KW, "cycle": cycle, "soc_init": SOC_INIT}
            env = gym.make(env_id, **kw)
            split_env = gym.make(env_id, action_type="equivalence_factor", **kw)
            lo, hi = env_settings(split_env).equivalence_factor_range
            ecms = ECMSPolicy(env, S_TIMED)
            split = SplitECMSPolicy(split_env, S_TIMED)
            _episode_s(env, ecms, 1)  # first use: compilation, caches
            _episode_s(split_env, split, 1)
            rows.append({
                "config": config, "cycle": cycle,
                "ecms_episode_s": _episode_s(env, ecms, repeat),
                "split_episode_s": _episode_s(split_env, split, repeat),
                # the tunings as evaluate.py runs them (ecms-split: over the env's range)
                "tune_ecms": _tuned(env, ECMSPolicy, 0.5, 8.0),
                "tune_split": _tuned(split_env, SplitECMSPolicy, lo, hi),
            })
    return {"hev_gym": str(Path(hev_gym.__file__).parent), "rows": rows}


def _print_run(run: dict, label: str = "") -> None:
    print(f"\n{label}hev_gym from {run['hev_gym']}")
    print("| config | cycle | ecms episode [s] | ecms-split episode [s] | ecms tuning: "
          "episodes / [s] / s / dSOC | ecms-split tuning: episodes / [s] / s / dSOC |")
    print("|---|---|---|---|---|---|")
    for r in run["rows"]:
        tunes = [f"{t['episodes']} / {t['wall_s']:.2f} / {t['s']:.4f} / {t['delta_soc']:+.4f}"
                 for t in (r["tune_ecms"], r["tune_split"])]
        print(f"| {r['config']} | {r['cycle']} | {r['ecms_episode_s']:.3f} | "
              f"{r['split_episode_s']:.4f} | {tunes[0]} | {tunes[1]} |")
    tot = {k: sum(r[k]["episodes"] for r in run["rows"]) for k in ("tune_ecms", "tune_split")}
    wall = {k: sum(r[k]["wall_s"] for r in run["rows"]) for k in ("tune_ecms", "tune_split")}
    print(f"total: ecms tuning {tot['tune_ecms']} episodes, {wall['tune_ecms']:.1f} s; "
          f"ecms-split tuning {tot['tune_split']} episodes, {wall['tune_split']:.1f} s")


def _figures(run: dict) -> dict[str, float]:
    """The times of a run by name, for the ratios."""
    out = {}
    for r in run["rows"]:
        key = f"{r['config']} {r['cycle']}"
        out[f"{key}: ecms episode"] = r["ecms_episode_s"]
        out[f"{key}: ecms-split episode"] = r["split_episode_s"]
        out[f"{key}: ecms tuning"] = r["tune_ecms"]["wall_s"]
        out[f"{key}: ecms-split tuning"] = r["tune_split"]["wall_s"]
    out["all: ecms tuning"] = sum(r["tune_ecms"]["wall_s"] for r in run["rows"])
    out["all: ecms-split tuning"] = sum(r["tune_split"]["wall_s"] for r in run["rows"])
    return out


def _child(tree: str | None, cycles: list[str], repeat: int) -> dict:
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([tree, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        env["NUMBA_CACHE_DIR"] = str(Path(tree) / ".numba_cache")  # its own compiled step
    cmd = [sys.executable, __file__, "--json", "--cycles", ",".join(cycles),
           "--repeat", str(repeat)]
    done = subprocess.run(cmd, env=env, cwd="/", capture_output=True, text=True, check=True)
    return json.loads(done.stdout.splitlines()[-1])


def compare(other: str, cycles: list[str], repeat: int, rounds: int) -> None:
    runs: dict[str, list[dict]] = {"other": [], "this": []}
    for i in range(rounds):
        order = ("other", "this") if i % 2 == 0 else ("this", "other")
        for which in order:
            run = _child(other if which == "other" else None, cycles, repeat)
            runs[which].append(run)
            _print_run(run, f"round {i + 1}, {which}: ")
    print(f"\nratio {other} / this: median over {rounds} rounds of adjacent runs "
          "(> 1: this tree is faster)")
    print("| figure | median ratio | per round |")
    print("|---|---|---|")
    per_round = [(_figures(o), _figures(t))
                 for o, t in zip(runs["other"], runs["this"], strict=True)]
    for name in per_round[0][0]:
        ratios = [o[name] / t[name] for o, t in per_round]
        print(f"| {name} | {statistics.median(ratios):.2f} | "
              f"{', '.join(f'{x:.2f}' for x in ratios)} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help=f"cycles {', '.join(QUICK_CYCLES)}, one episode timed, 2 rounds")
    parser.add_argument("--cycles", help="comma-separated (default: the training cycles)")
    parser.add_argument("--repeat", type=int, help="episodes timed per figure (default 3)")
    parser.add_argument("--compare-with", metavar="DIR",
                        help="another hev-gym source tree, run alternately with this one")
    parser.add_argument("--rounds", type=int, help="--compare-with rounds (default 3)")
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.cycles:
        cycles = args.cycles.split(",")
    elif args.quick:
        cycles = list(QUICK_CYCLES)
    else:
        from hev_gym.agents.protocol import TRAIN_CYCLES
        cycles = list(TRAIN_CYCLES)
    repeat = args.repeat or (1 if args.quick else 3)
    if args.json:  # a child of --compare-with
        print(json.dumps(measure(cycles, repeat)))
        return
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}; {', '.join(CONFIGS)} at {EM_KW:g} kW from SOC "
          f"{SOC_INIT}; episodes timed at s = {S_TIMED} (median of {repeat})")
    if args.compare_with:
        compare(args.compare_with, cycles, repeat, args.rounds or (2 if args.quick else 3))
    else:
        _print_run(measure(cycles, repeat))


if __name__ == "__main__":
    main()
