"""Plant speed on this machine (a script that prints figures; not a timed test).

Prints, in one process: ``simulate`` of one vehicle (C-3, 16 kW) over UDDS with the constant
action (EMA, GEN) = (1, 0) against the single env's episode with the same constant action
(both on the compiled plant step; the target: ``simulate`` at most 1.5x the env), batched
whole-cycle simulation of 4096 vehicles over UDDS (every configuration, random constant
actions; the target: at least 20 M vehicle-steps per second) and at smaller batch sizes, the
4096 on one thread (the cost of a vehicle-step on one core, and the most the threads could
give), and the Appendix-A sweep batched (compute time). Each figure is the median of
repetitions.

    python benchmarks/bench_plant.py [--quick]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import time

import gymnasium as gym
import numba
import numpy as np

import hev_gym
from hev_gym.cycles import load_cycle
from hev_gym.experiments.appendix_a import run_sweep, sweep_runs
from hev_gym.plant.core import Plant
from hev_gym.plant.powertrain import batch_powertrains, list_configs
from hev_gym.plant.simulation import simulate_batch

SIMULATE_VS_ENV_TARGET = 1.5
BATCH_TARGET = 20e6  # vehicle-steps per second, 4096 vehicles


def _median_time(fn, repeat: int) -> float:
    fn()  # warm-up (and numba's compilation)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _env_episode(env) -> None:
    env.reset(seed=0)
    action = np.array([1.0, 0.0], np.float32)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, no sweep")
    args = ap.parse_args()
    repeat = 3 if args.quick else 7
    print(f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; machine: "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}"
          f" ({numba.get_num_threads()} threads)")
    udds = load_cycle("UDDS")
    steps = len(udds.speed_mps) - 1

    sim = _median_time(lambda: hev_gym.simulate("C-3", udds, em_kw=16, ema=1, gen=0), repeat)
    env = gym.make("hev_gym/PowerManager-v0", config="C-3", em_kw=16.0, cycle="UDDS")
    ep = _median_time(lambda: _env_episode(env), repeat)
    env.close()
    ratio = sim / ep
    print(f"one vehicle (C-3, 16 kW, EMA 1, GEN 0) over UDDS ({steps} steps): simulate "
          f"{1e3 * sim:.2f} ms, the env's episode {1e3 * ep:.2f} ms: simulate / env = "
          f"{ratio:.2f} (target <= {SIMULATE_VS_ENV_TARGET}: "
          f"{'met' if ratio <= SIMULATE_VS_ENV_TARGET else 'NOT met'})")

    configs = list_configs()
    for n in (1, 64, 1024, 4096):
        names = [configs[i % len(configs)] for i in range(n)]
        p = Plant(batch_powertrains(names, 16.0))
        rng = np.random.default_rng(0)
        ema = rng.uniform(0, 1, n)
        gen = rng.uniform(0, 1, n)
        wall = _median_time(lambda p=p, ema=ema, gen=gen: simulate_batch(p, udds, ema, gen),
                            repeat)
        rate = n * steps / wall
        note = ""
        if n == 4096:
            note = (f" (target >= {BATCH_TARGET / 1e6:.0f} M: "
                    f"{'met' if rate >= BATCH_TARGET else 'NOT met'})")
        print(f"simulate_batch of {n:>5} vehicles ({len(configs)} configurations) over UDDS: "
              f"{1e3 * wall:.1f} ms, {rate / 1e6:.2f} M vehicle-steps per second{note}")
    # the same 4096 on one thread: what one core costs a vehicle-step, and so the most that
    # numba's thread count could give with every core free for it
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = _median_time(lambda p=p, ema=ema, gen=gen: simulate_batch(p, udds, ema, gen),
                           repeat)
    finally:
        numba.set_num_threads(threads)
    per_step = one / (n * steps)
    print(f"simulate_batch of {n:>5} vehicles on one thread (numba.set_num_threads(1)): "
          f"{1e3 * one:.1f} ms, {1e9 * per_step:.0f} ns per vehicle-step: at most "
          f"{threads / per_step / 1e6:.1f} M vehicle-steps per second on {threads} threads")

    if args.quick:
        return
    runs = sweep_runs()
    short = ("THESIS-URBAN", "THESIS-HIGHWAY")
    proper = [r for r in runs if r.cycle in short]
    for label, subset in (
        ("Appendix-A sweep on the 200 s thesis cycles (480 hybrid runs + CONV + regen)", proper),
        ("whole reproduction incl. the NEDC-length runs", runs),
    ):
        compute = [run_sweep(subset)[1] for _ in range(3)]
        print(f"{label}: {len(subset)} cycle runs batched, {statistics.median(compute):.3f} s "
              "compute (median of 3; cycle loading excluded)")


if __name__ == "__main__":
    main()
