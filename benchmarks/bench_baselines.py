"""ECMS baselines' speed on this machine: the time of an episode and of the tuning.

For C-3 and P-4 at 16 kW from SOC 0.8 on each cycle (default the benchmark's training
cycles, ``hev_gym.agents.protocol.TRAIN_CYCLES``), prints the time of one episode of
``ECMSPolicy`` (the 9 x 5 (EMA, GEN) grid, ``ecms``) and of ``SplitECMSPolicy`` (the env's
power-split action, ``ecms-split``), both at s = 2.7, the env's steps included; and the
episodes and time of ``tune_equivalence_factor`` as ``ecms`` runs it before its episode
(s in [0.5, 8]) and as ``ecms-split`` does (over the env's ``equivalence_factor_range``),
with the ``s`` found and its dSOC. Times are the process's CPU time (``time.process_time``;
steadier than wall time when other jobs share the machine), medians of ``--repeat`` runs.
Episode counts are deterministic; times are not.

    python benchmarks/bench_baselines.py [--quick] [--cycles NEDC,ECE-15] [--repeat N]
    python benchmarks/bench_baselines.py --compare-with DIR [--repeat N] [--quick]

``--compare-with DIR`` measures the hev-gym source tree in ``DIR`` and this one side by side:
one child process each, asked for every figure in turn, alternately (the order swapped every
repetition), so that each pair of runs shares the machine's load; prints both medians and the
median ratio DIR / this of adjacent runs. ``DIR`` must import as ``hev_gym`` with
``PYTHONPATH=DIR``; for an unpacked ``git archive`` link the directories the install maps
into the package::

    old=$(mktemp -d); git archive REV | tar -x -C "$old"
    for d in baselines agents experiments; do ln -s ../$d "$old/hev_gym/$d"; done
    ln -s ../cycles "$old/hev_gym/cycles_data"
    python benchmarks/bench_baselines.py --compare-with "$old"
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
from typing import Any

CONFIGS = ("C-3", "P-4")
EM_KW = 16.0
SOC_INIT = 0.8
S_TIMED = 2.7
ECMS_RANGE = (0.5, 8.0)  # tune_equivalence_factor's defaults, as evaluate.py's ecms runs it
QUICK_CYCLES = ("ECE-15", "THESIS-URBAN")
FIGURES = ("ecms episode", "ecms-split episode", "ecms tuning", "ecms-split tuning")


class Runner:
    """Measures one figure at a time with the hev_gym this process imports."""

    def __init__(self) -> None:
        import hev_gym

        self.hev_gym = str(Path(hev_gym.__file__).parent)
        self._envs: dict[tuple[str, str, bool], Any] = {}

    def _env(self, config: str, cycle: str, split: bool):
        key = (config, cycle, split)
        if key not in self._envs:
            import gymnasium as gym

            from hev_gym.baselines.evaluate import run_episode

            kw = {"action_type": "equivalence_factor"} if split else {}
            env = gym.make("hev_gym/PowerManager-v0", config=config, em_kw=EM_KW, cycle=cycle,
                           soc_init=SOC_INIT, **kw)
            run_episode(env, self._policy(split)(env, S_TIMED))  # first use: compilation
            self._envs[key] = env
        return self._envs[key]

    @staticmethod
    def _policy(split: bool):
        from hev_gym.baselines.ecms import ECMSPolicy
        from hev_gym.baselines.ecms_split import SplitECMSPolicy

        return SplitECMSPolicy if split else ECMSPolicy

    def run(self, figure: str, config: str, cycle: str) -> dict[str, Any]:
        from hev_gym.baselines.ecms import tune_equivalence_factor
        from hev_gym.baselines.evaluate import run_episode
        from hev_gym.envs.reader import env_settings

        split = figure.startswith("ecms-split")
        env = self._env(config, cycle, split)
        policy = self._policy(split)
        out: dict[str, Any] = {}
        if figure.endswith("episode"):
            pol = policy(env, S_TIMED)
            t0 = time.process_time()
            run_episode(env, pol)
        else:
            low, high = env_settings(env).equivalence_factor_range if split else ECMS_RANGE
            tried = []

            def make(e, s):
                tried.append(s)
                return policy(e, s)

            t0 = time.process_time()
            s, metrics = tune_equivalence_factor(env, low, high, make_policy=make)
            out = {"episodes": len(tried), "s": s, "delta_soc": metrics["delta_soc"]}
        return {"cpu_s": time.process_time() - t0, **out}


def _jobs(cycles: list[str]) -> list[tuple[str, str, str]]:
    return [(f, c, cy) for c in CONFIGS for cy in cycles for f in FIGURES]


def _cells(runs: list[dict]) -> list[str]:
    """Median time, and for a tuning its (deterministic) episodes, s and dSOC."""
    r = runs[0]
    tune = ([str(r["episodes"]), f"{r['s']:.4f}", f"{r['delta_soc']:+.4f}"]
            if "episodes" in r else ["", "", ""])
    return [f"{statistics.median(x['cpu_s'] for x in runs):.3f}", *tune]


def measure(cycles: list[str], repeat: int) -> None:
    runner = Runner()
    print(f"hev_gym from {runner.hev_gym}")
    print("| config | cycle | figure | CPU time [s] | episodes | s | dSOC |")
    print("|---|---|---|---|---|---|---|")
    totals: dict[str, float] = {}
    for figure, config, cycle in _jobs(cycles):
        runs = [runner.run(figure, config, cycle) for _ in range(repeat)]
        print(f"| {' | '.join([config, cycle, figure, *_cells(runs)])} |")
        if "episodes" in runs[0]:
            n, t = totals.get(f"{figure} episodes", 0), totals.get(f"{figure} s", 0.0)
            totals[f"{figure} episodes"] = n + runs[0]["episodes"]
            totals[f"{figure} s"] = t + statistics.median(r["cpu_s"] for r in runs)
    for figure in FIGURES[2:]:
        print(f"total {figure}: {totals[f'{figure} episodes']} episodes, "
              f"{totals[f'{figure} s']:.1f} s")


class _Child:
    """A ``--serve`` process of this script with another hev_gym (``tree``) or this one."""

    def __init__(self, tree: str | None) -> None:
        env = dict(os.environ)
        if tree is not None:
            env["PYTHONPATH"] = os.pathsep.join(p for p in (tree, env.get("PYTHONPATH")) if p)
            env["NUMBA_CACHE_DIR"] = str(Path(tree) / ".numba_cache")  # its own compiled step
        self.proc = subprocess.Popen([sys.executable, __file__, "--serve"], env=env, cwd="/",
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.hev_gym = self._read()["hev_gym"]

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the child measuring {self!r} ended (see its error above)")
        return json.loads(line)

    def ask(self, figure: str, config: str, cycle: str) -> dict:
        self.proc.stdin.write(json.dumps([figure, config, cycle]) + "\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def serve() -> None:
    runner = Runner()
    print(json.dumps({"hev_gym": runner.hev_gym}), flush=True)
    for line in sys.stdin:
        print(json.dumps(runner.run(*json.loads(line))), flush=True)


def compare(other_tree: str, cycles: list[str], repeat: int) -> None:
    other, this = _Child(other_tree), _Child(None)
    print(f"other: hev_gym from {other.hev_gym}; this: hev_gym from {this.hev_gym}")
    jobs = _jobs(cycles)
    runs: dict[tuple, dict[str, list[dict]]] = {job: {"other": [], "this": []} for job in jobs}
    for i in range(repeat):
        for job in jobs:
            for name, child in ((("other", other), ("this", this)) if i % 2 == 0
                                else (("this", this), ("other", other))):
                runs[job][name].append(child.ask(*job))
    other.close()
    this.close()
    print(f"\nCPU time [s], median of {repeat} each; ratio other / this: the median of "
          "adjacent runs' (> 1: this tree is faster)")
    print("| config | cycle | figure | other | this | ratio | other: episodes, s, dSOC | "
          "this: episodes, s, dSOC |")
    print("|---|---|---|---|---|---|---|---|")
    ratios_by_figure: dict[str, list[list[float]]] = {f: [] for f in FIGURES}
    for (figure, config, cycle), r in runs.items():
        ratios = [o["cpu_s"] / t["cpu_s"] for o, t in zip(r["other"], r["this"], strict=True)]
        ratios_by_figure[figure].append(ratios)
        med = {k: statistics.median(x["cpu_s"] for x in r[k]) for k in r}
        tune = ["" if "episodes" not in r[k][0] else
                f"{r[k][0]['episodes']}, {r[k][0]['s']:.4f}, {r[k][0]['delta_soc']:+.4f}"
                for k in ("other", "this")]
        print(f"| {config} | {cycle} | {figure} | {med['other']:.3f} | {med['this']:.3f} | "
              f"{statistics.median(ratios):.2f} | {tune[0]} | {tune[1]} |")
    print("\n| figure | median ratio over the rows' | total episodes other / this |")
    print("|---|---|---|")
    for figure, per_row in ratios_by_figure.items():
        episodes = ""
        if "tuning" in figure:
            n = {k: sum(r[k][0]["episodes"] for (f, *_), r in runs.items() if f == figure)
                 for k in ("other", "this")}
            episodes = f"{n['other']} / {n['this']}"
        print(f"| {figure} | {statistics.median(statistics.median(x) for x in per_row):.2f} | "
              f"{episodes} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help=f"cycles {', '.join(QUICK_CYCLES)}, fewer repetitions")
    parser.add_argument("--cycles", help="comma-separated (default: the training cycles)")
    parser.add_argument("--repeat", type=int,
                        help="runs of each figure (default 3, --compare-with 5; --quick 1, 3)")
    parser.add_argument("--compare-with", metavar="DIR",
                        help="another hev-gym source tree, measured alternately with this one")
    parser.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:  # a child of --compare-with
        serve()
        return
    if args.cycles:
        cycles = args.cycles.split(",")
    elif args.quick:
        cycles = list(QUICK_CYCLES)
    else:
        from hev_gym.agents.protocol import TRAIN_CYCLES
        cycles = list(TRAIN_CYCLES)
    default_repeat = (3 if args.quick else 5) if args.compare_with else (1 if args.quick else 3)
    repeat = args.repeat or default_repeat
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}; {', '.join(CONFIGS)} at {EM_KW:g} kW from SOC "
          f"{SOC_INIT}; episodes at s = {S_TIMED}")
    if args.compare_with:
        compare(args.compare_with, cycles, repeat)
    else:
        measure(cycles, repeat)


if __name__ == "__main__":
    main()
