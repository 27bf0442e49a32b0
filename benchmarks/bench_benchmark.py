"""The benchmark's own run time on this machine: ``hev-gym benchmark`` in one process and on
worker processes, side by side in one run.

Runs :func:`hev_gym.experiments.benchmark.run_benchmark` (``--quick`` by default, ``--full``
for the whole benchmark) with the shipped agents, alternately with ``workers=1`` and
``workers=N`` (default: one per core), each into a temporary directory, and prints each
run's wall time split into the runs and the report (figures included), the sum of the runs'
own times by controller, and the median ratio of adjacent runs (which share the machine's
load). With a warm DP cache (the default: a temporary cache filled by an untimed run first)
it times what a repeated benchmark costs; ``--cold`` gives every timed run an empty cache of
its own (what a first benchmark costs: every DP reference solved). A script that prints
figures, not a timed test.

    python benchmarks/bench_benchmark.py [--full] [--cold] [--rounds R] [--workers N]
"""

from __future__ import annotations

import argparse
import collections
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

from hev_gym.experiments.benchmark import run_benchmark
from hev_gym.experiments.processes import default_workers


def timed_run(out: Path, cache: Path, quick: bool, workers: int) -> dict:
    os.environ["HEV_GYM_CACHE"] = str(cache)
    t0 = time.perf_counter()
    res = run_benchmark(out, quick=quick, workers=workers)
    wall = time.perf_counter() - t0
    import json

    doc = json.loads((res.out / "results.json").read_text(encoding="utf-8"))
    by_controller: dict[str, float] = collections.defaultdict(float)
    for row in doc["rows"]:
        by_controller[row["controller"]] += row["eval_time_s"]
    return {"wall": wall, "runs": doc["run_time_s"]["runs"],
            "report": doc["run_time_s"]["report"], "rows": len(doc["rows"]),
            "by_controller": dict(by_controller)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="the whole benchmark (not --quick)")
    ap.add_argument("--cold", action="store_true", help="an empty DP cache for every run")
    ap.add_argument("--rounds", type=int, default=2, help="runs of each (2)")
    ap.add_argument("--workers", type=int, default=default_workers(),
                    help="the worker processes compared with one process (one per core)")
    args = ap.parse_args()
    quick = not args.full
    print(f"python {platform.python_version()}, {platform.machine()}, "
          f"{default_workers()} cores usable; benchmark {'--quick' if quick else 'full'}, "
          f"DP cache {'empty for each run' if args.cold else 'warm'}, shipped agents")
    with tempfile.TemporaryDirectory(prefix="bench_benchmark_") as tmp:
        root = Path(tmp)
        shared = root / "cache"
        if not args.cold:
            timed_run(root / "warm-up", shared, quick, args.workers)
        print("| run | workers | rows | wall [s] | runs [s] | report [s] | "
              "slowest controllers (sum of their runs' own seconds) |")
        print("|---|---|---|---|---|---|---|")
        walls: dict[int, list[float]] = {1: [], args.workers: []}
        k = 0
        for _ in range(args.rounds):
            for workers in (1, args.workers):
                k += 1
                cache = root / f"cache{k}" if args.cold else shared
                r = timed_run(root / f"run{k}", cache, quick, workers)
                walls[workers].append(r["wall"])
                top = sorted(r["by_controller"].items(), key=lambda kv: -kv[1])[:4]
                print(f"| {k} | {workers} | {r['rows']} | {r['wall']:.1f} | {r['runs']:.1f} | "
                      f"{r['report']:.1f} | "
                      + ", ".join(f"{c} {s:.0f}" for c, s in top) + " |")
    ratios = [a / b for a, b in zip(walls[1], walls[args.workers], strict=True)]
    print(f"wall time, 1 worker / {args.workers} workers: median {statistics.median(ratios):.2f}x "
          f"({', '.join(f'{x:.2f}' for x in ratios)})")


if __name__ == "__main__":
    main()
