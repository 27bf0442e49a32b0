"""A fresh install to its first env step: the install, the first step from an empty numba
cache (the plant step compiles) and from the warm cache.

1. ``python -m venv`` in a temporary directory and ``pip install`` of this repository into
   it (what a user's ``pip install hev-gym`` does; the dependencies come from the package
   index pip is configured with, so this figure depends on the network and pip's cache);
2. new processes of that venv, each ``import gymnasium, hev_gym``,
   ``gymnasium.make("hev_gym/PowerManager-v0")``, ``reset`` and one ``step``: ``--cold``
   of them with ``NUMBA_CACHE_DIR`` an empty directory each, then ``--warm`` with the first
   one's (now filled) cache.

Prints per run the process's wall time (interpreter start to exit), the time from the first
import to after the step, its CPU time (user + system, all threads: less sensitive than wall
time to other load on the machine) and whether hev-gym's compile notice was on stderr (with
the notice itself); then the load average before and after. ``--python PATH`` skips the
install and times an existing interpreter's hev_gym (e.g. a development venv; ``--tree DIR``
imports hev_gym from that source tree instead); ``--env vector`` times the 4096-env vector
env's first step instead of the single env's.

    python benchmarks/bench_first_use.py [--cold N] [--warm N] [--env single|vector]
                                         [--python PATH [--tree DIR]]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NOTICE = "hev-gym: compiling the plant step"

# the child prints: seconds from its first import to after the step, then its CPU seconds
_FIRST_STEP = """
import time
t0 = time.perf_counter()
import gymnasium as gym, hev_gym
{make}
e.reset(seed=0)
e.step(e.action_space.sample())
t1 = time.perf_counter()
import resource
u = resource.getrusage(resource.RUSAGE_SELF)
print(t1 - t0, u.ru_utime + u.ru_stime)
"""
_MAKE = {
    "single": 'e = gym.make("hev_gym/PowerManager-v0")',
    "vector": 'e = gym.make_vec("hev_gym/PowerManager-v0", num_envs=4096, '
              'vectorization_mode="vector_entry_point")',
}


def _timed(cmd: list[str], **kw) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, check=True, capture_output=True, text=True, **kw)
    return time.perf_counter() - t0, proc


def install(tmp: Path) -> tuple[str, float, float]:
    """A new venv with this repository installed: (its python, venv seconds, pip seconds)."""
    venv = tmp / "venv"
    t_venv, _ = _timed([sys.executable, "-m", "venv", str(venv)])
    python = str(venv / "bin" / "python")
    t_pip, _ = _timed([python, "-m", "pip", "install", "-q", str(ROOT)], cwd=tmp)
    return python, t_venv, t_pip


def first_step(python: str, cache_dir: Path, env_kind: str, tree: str | None) -> dict:
    """One process taking the first step with numba's cache in ``cache_dir``."""
    env = {k: v for k, v in os.environ.items() if k != "HEV_GYM_QUIET_COMPILE"}
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    if tree:
        env["PYTHONPATH"] = tree
    wall, proc = _timed([python, "-c", _FIRST_STEP.format(make=_MAKE[env_kind])],
                        cwd=cache_dir.parent, env=env)
    inside, cpu = (float(x) for x in proc.stdout.split())
    notice = [line for line in proc.stderr.splitlines() if line.startswith(NOTICE)]
    return {"wall_s": wall, "inside_s": inside, "cpu_s": cpu,
            "notice": notice[0] if notice else None}


def report(label: str, runs: list[dict]) -> None:
    for i, r in enumerate(runs):
        print(f"{label} {i + 1}: process {r['wall_s']:.1f} s wall, import to first step "
              f"{r['inside_s']:.1f} s, CPU {r['cpu_s']:.1f} s, notice "
              + (f"shown: {r['notice']!r}" if r["notice"] else "not shown"))
    if len(runs) > 1:
        print(f"{label}, median of {len(runs)}: process "
              f"{statistics.median(r['wall_s'] for r in runs):.1f} s wall, CPU "
              f"{statistics.median(r['cpu_s'] for r in runs):.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cold", type=int, default=1, help="runs from an empty cache (1)")
    parser.add_argument("--warm", type=int, default=3, help="runs from the warm cache (3)")
    parser.add_argument("--python", help="time this interpreter's hev_gym, no install")
    parser.add_argument("--tree", help="with --python: import hev_gym from this source tree "
                        "(PYTHONPATH), e.g. to compare two versions in one venv")
    parser.add_argument("--env", choices=sorted(_MAKE), default="single",
                        help="the single env (default) or the 4096-env vector env")
    args = parser.parse_args()
    if args.tree and not args.python:
        parser.error("--tree needs --python")
    if args.cold < 1 or args.warm < 0:
        parser.error("--cold must be >= 1 and --warm >= 0")
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if args.python:
            python = args.python
        else:
            python, t_venv, t_pip = install(tmp)
            print(f"install: python -m venv {t_venv:.1f} s, pip install . {t_pip:.1f} s")
        cold, warm = [], []
        for i in range(args.cold):
            cache = tmp / f"cache{i}"
            cache.mkdir()
            cold.append(first_step(python, cache, args.env, args.tree))
        for _ in range(args.warm):
            warm.append(first_step(python, tmp / "cache0", args.env, args.tree))
    report("empty cache", cold)
    report("warm cache", warm)
    load1 = os.getloadavg()
    print(f"{os.cpu_count()} cores; load average (1, 5, 15 min) before "
          + ", ".join(f"{x:.2f}" for x in load0) + ", after "
          + ", ".join(f"{x:.2f}" for x in load1))


if __name__ == "__main__":
    main()
