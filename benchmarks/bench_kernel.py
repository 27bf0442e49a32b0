"""The compiled plant step (hev_gym.plant.kernel) on this machine: cost per vehicle, threads,
the host's drift, and the first compilation.

Prints:

* the batch kernel at 4096 vehicles (``CycleStepper.step_lean``), all on one table row
  (sub-envs in step: every vehicle takes the same branches) and on random rows (out of step),
  on one thread and on numba's threads: ms per batch and ns per vehicle, min and median of
  repetitions;
* the native vector env at 4096 envs, one thread and numba's threads (where the batch step
  finds they pay: ``benchmarks/bench_threads.py`` compares the ways under load) alternating, six
  repetitions of 200 steps each (the spread shows how far this host drifts within a minute),
  in step (NEDC) and out of step (the five training cycles, random initial SOCs);
* the first compilation of the kernel (a fresh ``NUMBA_CACHE_DIR`` in a subprocess) and a
  second process loading it from that cache.

    python benchmarks/bench_kernel.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import gymnasium as gym
import numba
import numpy as np

import hev_gym  # noqa: F401  (registers hev_gym/PowerManager-v0)
from hev_gym.agents.protocol import TRAIN_CYCLES
from hev_gym.cycles import load_cycle
from hev_gym.plant.stepper import CycleStepper

N = 4096
# what a fresh process does before its first env step of each kind (single, vector on
# threads, power split): the kernel's entry points compile for these calls
_FIRST_USE = """
import time
t0 = time.perf_counter()
import gymnasium as gym, numpy as np, hev_gym
kw = dict(config="C-3", em_kw=16.0, cycle="NEDC")
env = gym.make("hev_gym/PowerManager-v0", **kw); env.reset(seed=0)
env.step(np.array([0.5, 0.5], np.float32))
for n, extra in ((2048, {}), (4, {"action_type": "power_split"})):
    v = gym.make_vec("hev_gym/PowerManager-v0", num_envs=n,
                     vectorization_mode="vector_entry_point", **kw, **extra)
    v.reset(seed=0)
    v.step(np.full((n, 1 if extra else 2), 0.5, np.float32))
print(time.perf_counter() - t0)
"""


def _timed(fn, calls: int, repeat: int) -> list[float]:
    """Seconds per call of ``fn``, one figure per repetition."""
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        out.append((time.perf_counter() - t0) / calls)
    return out


def _with_threads(threads: int, fn):
    before = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        return fn()
    finally:
        numba.set_num_threads(before)


def kernel_batch(repeat: int) -> None:
    stepper = CycleStepper("C-3", 16.0, [load_cycle("NEDC")], N)
    rng = np.random.default_rng(0)
    ci = np.zeros(N, np.int64)
    soc, ema, gen = rng.uniform(0.6, 1.0, N), rng.uniform(size=N), rng.uniform(size=N)
    rows = {"in step (one row)": np.full(N, 300),
            "out of step (random rows)": rng.integers(0, stepper.n_steps[0], N)}
    threads = numba.get_num_threads()
    for name, t in rows.items():
        def call(t=t):
            return stepper.step_lean(ci, t, soc, ema, gen)

        def measure(call=call):
            call()  # (the first call of a thread count launches its threads)
            return _timed(call, 200, repeat)

        for k in sorted({1, threads}):
            s = _with_threads(k, measure)
            lo, med = min(s), statistics.median(s)
            print(f"batch kernel, {N} vehicles, {name}, {k} thread(s): min {lo * 1e3:.3f} ms "
                  f"({lo / N * 1e9:.0f} ns/vehicle), median {med * 1e3:.3f} ms "
                  f"({med / N * 1e9:.0f} ns/vehicle)")


def _env_rates(kw: dict, repeat: int, steps: int, thread_counts: list[int]) -> dict:
    """env-steps/s of the 4096-env vector env, the thread counts alternating."""
    envs = gym.make_vec("hev_gym/PowerManager-v0", num_envs=N,
                        vectorization_mode="vector_entry_point", config="C-3", em_kw=16.0,
                        **kw)
    acts = np.random.default_rng(0).uniform(0, 1, (steps, N, 2)).astype(np.float32)
    envs.reset(seed=0)

    def run(count: int = steps) -> float:
        t0 = time.perf_counter()
        for i in range(count):
            envs.step(acts[i])
        return count * N / (time.perf_counter() - t0)

    for k in thread_counts:  # warm-up (the first parallel launch, caches)
        _with_threads(k, lambda: run(10))
    rates: dict[int, list[float]] = {k: [] for k in thread_counts}
    for _ in range(repeat):
        for k in thread_counts:
            rates[k].append(_with_threads(k, run))
    envs.close()
    return rates


def vector_drift(repeat: int, steps: int) -> None:
    thread_counts = sorted({1, numba.get_num_threads()})
    cases = {"in step (NEDC)": {"cycle": "NEDC"},
             f"out of step ({len(TRAIN_CYCLES)} training cycles)":
                 {"cycle": list(TRAIN_CYCLES), "soc_init": (0.6, 0.9)}}
    for name, kw in cases.items():
        for k, r in _env_rates(kw, repeat, steps, thread_counts).items():
            print(f"vector env, {N} envs, {name}, {k} thread(s): "
                  f"{min(r) / 1e6:.2f}-{max(r) / 1e6:.2f} M env-steps/s "
                  f"(median {statistics.median(r) / 1e6:.2f} M; "
                  + " ".join(f"{x / 1e6:.2f}" for x in r) + ")")


def first_compilation() -> None:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("first use, empty kernel cache (compiles)", "next process (cached)"):
            out = subprocess.run([sys.executable, "-c", _FIRST_USE], env=env, check=True,
                                 capture_output=True, text=True).stdout
            print(f"{label}: import + first single, vector (2048) and power-split steps "
                  f"{float(out.strip().splitlines()[-1]):.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, no compile run")
    args = parser.parse_args()
    print(f"numba {numba.__version__}, {numba.get_num_threads()} threads, "
          f"{os.cpu_count()} cores")
    kernel_batch(3 if args.quick else 7)
    vector_drift(2 if args.quick else 6, 50 if args.quick else 200)
    if not args.quick:
        first_compilation()


if __name__ == "__main__":
    main()
