"""Dynamic programming speed and grid convergence on this machine (docs/dp.md).

Prints the time of :func:`hev_gym.baselines.dp.solve_dp` for C-3 16 kW from SOC 0.8
(final SOC >= initial, fuel objective) on NEDC and THESIS-URBAN at 401 SOC points: the full
machine/engine power split at 41 levels (``control="power_split"``) and three (EMA, GEN)
action grids: 41 EMA levels x GEN 0 (41 control levels), 9 EMA x 5 GEN (45) and the thesis'
5 x 5 (25); the median of repetitions, with its parts (setup, boundary lines, backward pass,
forward pass) and the plant evaluations. The target: under 2 s on NEDC at >= 401 SOC
points x >= 41 control levels. ``--convergence`` adds the cost against the SOC grid
(101 ... 1601 points) with the boundary-line method and the plain grid. ``--targets``
times :func:`~hev_gym.baselines.dp.solve_dp_targets` on 12 final SOCs (0.755 ... 0.81, as the
benchmark's runs end) against ``solve_dp`` called for each, alternately, on the benchmark's
two DP grids (the power split, 9 x 5), after checking that the results are the same.

    python benchmarks/bench_dp.py [--quick] [--convergence] [--targets] [--repeat N]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from hev_gym.baselines.dp import DPInfeasibleError, solve_dp, solve_dp_targets

TARGET_S = 2.0
#: (EMA levels, GEN levels), or ("split", power levels)
GRIDS = (("split", 41), (41, 1), (9, 5), (5, 5))


def _grid_kw(ema, gen) -> dict:
    if ema == "split":
        return {"control": "power_split", "power_levels": gen}
    return {"ema_levels": ema, "gen_levels": gen}


def _grid_name(ema, gen) -> str:
    return f"power split, {gen} levels" if ema == "split" else f"{ema} x {gen}"


def _timed(cycle: str, ema: int, gen: int, soc_points: int, repeat: int):
    runs = [solve_dp("C-3", 16.0, cycle, 0.8, soc_points=soc_points, **_grid_kw(ema, gen))
            for _ in range(repeat)]
    times = [r.compute_time_s for r in runs]
    best = runs[int(np.argsort(times)[len(times) // 2])]  # the median run
    return statistics.median(times), best


def speed(cycles: tuple[str, ...], grids, soc_points: int, repeat: int) -> None:
    print(f"DP time, C-3 16 kW, SOC 0.8, final >= initial, {soc_points} SOC points "
          f"(median of {repeat})")
    print("| cycle | EMA x GEN levels (or power split) | control levels | time [s] | "
          "setup / boundary / backward / forward [s] | plant evaluations | fuel [L/100 km] | "
          "vs 2 s |")
    print("|---|---|---|---|---|---|---|---|")
    for cycle in cycles:
        for ema, gen in grids:
            t, r = _timed(cycle, ema, gen, soc_points, repeat)
            parts = " / ".join(f"{r.timings_s[k]:.3f}"
                               for k in ("setup", "boundary", "backward", "forward"))
            verdict = "under" if t < TARGET_S else "OVER"
            print(f"| {cycle} | {_grid_name(ema, gen)} | {r.n_actions} | {t:.2f} | {parts} | "
                  f"{r.plant_evaluations:,} | {r.fuel_l_per_100km:.4f} | {verdict} |")


def convergence(points=(101, 201, 401, 801, 1601)) -> None:
    print("\nOptimal cost [g] against the SOC grid (final >= initial from 0.8, fuel "
          "objective; relative change to the previous grid in brackets)")
    print("| config | cycle | levels | boundary | " + " | ".join(f"{p}" for p in points) + " |")
    print("|---|---|---|---|" + "---|" * len(points))
    for config in ("C-3", "P-4"):
        for cycle, (ema, gen) in (
            ("THESIS-URBAN", (5, 5)), ("THESIS-URBAN", (41, 1)), ("THESIS-URBAN", ("split", 41)),
            ("NEDC", (5, 5)), ("NEDC", (41, 1)), ("NEDC", ("split", 41)),
        ):
            for boundary in ("line", "none"):
                cells, prev = [], None
                for p in points:
                    try:
                        c = solve_dp(config, 16.0, cycle, 0.8, soc_points=p,
                                     boundary=boundary, **_grid_kw(ema, gen)).cost_g
                    except DPInfeasibleError:
                        cells.append("infeasible")
                        prev = None
                        continue
                    change = "" if prev is None else f" ({100 * (c - prev) / prev:+.2f} %)"
                    cells.append(f"{c:.3f}{change}")
                    prev = c
                print(f"| {config} | {cycle} | {_grid_name(ema, gen)} | {boundary} | "
                      + " | ".join(cells) + " |")


#: final SOCs like those of the benchmark's runs on one cycle (from 0.8)
TARGETS = tuple(round(0.755 + 0.005 * k, 3) for k in range(12))


def targets_together(cycles: tuple[str, ...], repeat: int) -> None:
    print(f"\n{len(TARGETS)} final SOCs ({TARGETS[0]} ... {TARGETS[-1]}), C-3 16 kW from 0.8, "
          f"401 SOC points: solve_dp_targets against solve_dp for each, alternately "
          f"({repeat} times each; medians)")
    print("| cycle | grid | together [s] | one by one [s] | ratio | same results |")
    print("|---|---|---|---|---|---|")
    for cycle in cycles:
        for ema, gen in (("split", 41), (9, 5)):
            kw = _grid_kw(ema, gen)
            together, alone, same = [], [], True
            for _ in range(repeat):
                t0 = time.perf_counter()
                many = solve_dp_targets("C-3", 16.0, cycle, 0.8, TARGETS, **kw)
                together.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                each = [solve_dp("C-3", 16.0, cycle, 0.8, soc_target=x, **kw) for x in TARGETS]
                alone.append(time.perf_counter() - t0)
                same &= all(np.array_equal(a.cost_to_go, b.cost_to_go, equal_nan=True)
                            and np.array_equal(a.actions, b.actions)
                            for a, b in zip(many, each, strict=True))
            t, a = statistics.median(together), statistics.median(alone)
            print(f"| {cycle} | {_grid_name(ema, gen)} | {t:.2f} | {a:.2f} | {a / t:.2f}x | "
                  f"{'yes' if same else 'NO'} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="THESIS-URBAN only, one run")
    ap.add_argument("--convergence", action="store_true", help="add the grid table")
    ap.add_argument("--targets", action="store_true",
                    help="only the final SOCs solved together against one by one")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}\n")
    if args.targets:
        targets_together(("THESIS-URBAN",) if args.quick else ("NEDC", "WLTC-3B"),
                         1 if args.quick else args.repeat)
        return
    if args.quick:
        speed(("THESIS-URBAN",), ((5, 5), ("split", 41)), 101, 1)
        return
    speed(("NEDC", "THESIS-URBAN"), GRIDS, 401, args.repeat)
    if args.convergence:
        convergence()


if __name__ == "__main__":
    main()
