"""Plant speed on this machine (a script that prints figures; not a timed test).

Prints: one vehicle over NEDC (wall time, simulated seconds per wall second), the whole
Appendix-A sweep batched (compute time), and batched throughput (vehicle-steps per second) at
several batch sizes. Each figure is the median of several repetitions.

    python benchmarks/bench_plant.py
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import numpy as np

from hev_gym.cycles import load_cycle
from hev_gym.experiments.appendix_a import run_sweep, sweep_runs
from hev_gym.plant.core import Plant
from hev_gym.plant.powertrain import batch_powertrains, list_configs
from hev_gym.plant.simulate import simulate_batch


def _median_time(fn, repeat: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    nedc = load_cycle("NEDC")
    plant = Plant(batch_powertrains(["C-3"], 16.0))
    wall = _median_time(lambda: simulate_batch(plant, nedc, 0.5, 0.2), repeat=5)
    print(f"one vehicle (C-3, 16 kW) over NEDC ({nedc.duration_s:.0f} s): {1e3 * wall:.1f} ms "
          f"wall, {nedc.duration_s / wall:,.0f} simulated s per wall s")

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

    configs = list_configs()
    for n in (1, 64, 1024, 4096):
        names = [configs[i % len(configs)] for i in range(n)]
        p = Plant(batch_powertrains(names, 16.0))
        rng = np.random.default_rng(0)
        ema = rng.uniform(0, 1, n)
        gen = rng.uniform(0, 1, n)
        wall = _median_time(lambda p=p, ema=ema, gen=gen: simulate_batch(p, nedc, ema, gen), 3)
        steps = n * (len(nedc.speed_mps) - 1)
        print(f"batch of {n:>5} vehicles over NEDC: {wall:.3f} s, "
              f"{steps / wall:,.0f} vehicle-steps per second")


if __name__ == "__main__":
    main()
