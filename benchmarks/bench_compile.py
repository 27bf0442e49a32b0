"""What compiling the plant step costs on this machine, by what a process first does.

Runs, in a new process with an empty numba cache (``NUMBA_CACHE_DIR`` a new directory), then
in another with that cache filled, one after another: the first step of the default single
env, steps of the other action types, the vector env of 8 and of 4096 envs, ``simulate``
over ECE-15, and two small DP solves (power split, then (EMA, GEN)). Prints the seconds of
each (from an empty cache: what it compiles; from the filled one: the load), the process's
CPU time, and the number of compiled specialisations of the kernel's functions (numba
compiles one per distinct argument types; each costs about as much as its function's whole
step, since numba optimises a function together with the functions it calls).

``--tree DIR`` (repeatable) times the plant of that source tree instead (``hev_gym`` imported
from ``DIR``; the baselines, for the DP solves, come from the installed package), side by
side in one run, e.g. a ``git worktree`` of another commit. A script that prints figures,
not a timed test.

    python benchmarks/bench_compile.py [--tree DIR ...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile

PHASES = ("import", "first env step", "other action types", "vector envs", "simulate", "dp")

_CHILD = r"""
import json, resource, time
t0 = time.perf_counter()
marks = []
def mark(name):
    marks.append((name, time.perf_counter()))
import gymnasium as gym
import hev_gym
from hev_gym.plant import kernel
mark("import")
env = gym.make("hev_gym/PowerManager-v0")
env.reset(seed=0)
env.step(env.action_space.sample())
mark("first env step")
for action_type in ("power_split", "equivalence_factor"):
    env = gym.make("hev_gym/PowerManager-v0", action_type=action_type)
    env.reset(seed=0)
    env.step(env.action_space.sample())
mark("other action types")
from hev_gym.envs.vector import PowerManagerVectorEnv
for n in (8, 4096):
    venv = PowerManagerVectorEnv(num_envs=n)
    venv.reset(seed=0)
    venv.step(venv.action_space.sample())
mark("vector envs")
from hev_gym.cycles import load_cycle
from hev_gym.plant.simulation import simulate
simulate("C-3", load_cycle("ECE-15"), em_kw=16, ema=1.0, gen=0.0)
mark("simulate")
from hev_gym.baselines.dp import solve_dp
urban = load_cycle("THESIS-URBAN")
solve_dp("C-3", 16, urban, 0.8, soc_points=51, control="power_split", power_levels=11)
solve_dp("C-3", 16, urban, 0.8, soc_points=51, ema_levels=5, gen_levels=5)
mark("dp")
seconds, prev = {}, t0
for name, t in marks:
    seconds[name], prev = t - prev, t
ru = resource.getrusage(resource.RUSAGE_SELF)
specs = sum(len(getattr(v, "signatures", ()) or ()) for v in vars(kernel).values())
print(json.dumps({"seconds": seconds, "wall": time.perf_counter() - t0,
                  "cpu": ru.ru_utime + ru.ru_stime, "specialisations": specs,
                  "kernel": kernel.__file__}))
"""


def run(tree: str | None, cache: str) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "HEV_GYM_QUIET_COMPILE": "1"}
    env["HEV_GYM_CACHE"] = os.path.join(cache, "hev-gym")  # DP's results: solved every time
    if tree:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [tree, env.get("PYTHONPATH")]))
    # (cwd: the cache, so that ``python -c``'s first path entry is not a source tree)
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True,
                         text=True, check=True, cwd=cache)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", action="append", default=[],
                    help="time the plant of this source tree (repeatable; default: the "
                         "installed hev_gym)")
    args = ap.parse_args()
    trees = args.tree or [None]
    print(f"python {platform.python_version()}, {platform.machine()}, "
          f"{os.cpu_count()} cores; each column a new process, one after another")
    results = []
    for tree in trees:
        with tempfile.TemporaryDirectory(prefix="bench_compile_") as cache:
            results.append((tree or "installed", run(tree, cache), run(tree, cache)))
    head = " | ".join(f"{name}: empty cache | filled" for name, _, _ in results)
    print(f"\n| phase | {head} |")
    print("|---|" + "---|---|" * len(results))
    for phase in PHASES:
        cells = " | ".join(f"{cold['seconds'][phase]:.1f} | {warm['seconds'][phase]:.1f}"
                           for _, cold, warm in results)
        print(f"| {phase} [s] | {cells} |")
    for key, fmt in (("wall", "{:.1f}"), ("cpu", "{:.1f}"), ("specialisations", "{}")):
        cells = " | ".join(f"{fmt.format(cold[key])} | {fmt.format(warm[key])}"
                           for _, cold, warm in results)
        label = {"wall": "whole process [s]", "cpu": "CPU [s]",
                 "specialisations": "kernel specialisations"}[key]
        print(f"| {label} | {cells} |")
    for name, cold, _ in results:
        print(f"{name}: {cold['kernel']}")


if __name__ == "__main__":
    main()
