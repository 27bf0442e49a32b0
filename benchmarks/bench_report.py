"""The benchmark report's figures on this machine: their drawing time with the report's fixed
margins against matplotlib's constrained layout, side by side in one run.

Records the episodes the full benchmark draws (``hev_gym.experiments.benchmark``: each
track's shipped agent of the lowest seed and ``TRACE_CONTROLLERS``, on the trace cycles of
both sets, C-3 and P-4 at 16 kW, from SOC 0.8; no DP reference: the figures do not need
one), then builds every figure of the report (learning curves, SOC, power split, operating
points) and renders it to PNG as the report does, alternately as it is and with
``layout="constrained"`` set on the same figure before rendering; prints the best and the
median time of each, and the median ratio of adjacent runs (which share the machine's load).
A script that prints figures, not a timed test.

    python benchmarks/bench_report.py [--repeat N]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import hev_gym.agents  # noqa: F401  (registers agent:PATH with evaluate)
from hev_gym.agents.protocol import CYCLE_SETS
from hev_gym.baselines.evaluate import evaluate
from hev_gym.experiments import benchmark_report as report
from hev_gym.experiments.benchmark import SOC_INIT, TRACE_CONTROLLERS, _trace_cycle, find_agents
from hev_gym.experiments.trace import replay

CONFIGS = ("C-3", "P-4")
EM_KW = 16.0


def recorded_traces() -> tuple[dict, dict, dict[str, str]]:
    """The traces the benchmark draws by (config, set, controller), the agents by config, and
    the trace cycle of each set."""
    agents = find_agents(CONFIGS, EM_KW)
    cycles = {s: _trace_cycle(names, s) for s, names in CYCLE_SETS.items()}
    traces = {}
    for config in CONFIGS:
        first = {}
        for a in agents[config]:
            first.setdefault(a.track, a)
        drawn = [(a.controller, f"agent:{a.path}") for a in first.values()]
        drawn += [(c, c) for c in TRACE_CONTROLLERS]
        for set_name, cycle in cycles.items():
            for controller, policy in drawn:
                m = evaluate(policy, config, EM_KW, cycle, SOC_INIT, record=True,
                             with_dp=False)
                traces[(config, set_name, controller)] = replay(m["_episode"])
    return traces, agents, cycles


def figures(traces: dict, agents: dict, cycles: dict[str, str]) -> dict[str, Callable[[], Any]]:
    """Each figure's builder (a fresh figure a call), by name."""
    out = {}
    for config in CONFIGS:
        own = {k: v for k, v in traces.items() if k[0] == config}
        out[f"learning_curves_{config}"] = (
            lambda c=config: report.learning_curve_figure(c, agents[c])[0])
        out[f"soc_{config}"] = lambda c=config, t=own: report.soc_figure(c, t, cycles)
        out[f"power_split_{config}"] = lambda c=config, t=own: report.power_split_figure(
            c, t, cycles)
        out[f"operating_points_{config}"] = (
            lambda c=config, t=own: report.operating_points_figure(c, t, cycles))
    return out


def render_s(build, constrained: bool) -> float:
    t0 = time.perf_counter()
    fig = build()
    if constrained:
        fig.set_layout_engine("constrained")
    report._png(fig)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="renders of each figure each way (5)")
    args = ap.parse_args()
    import matplotlib

    print(f"python {platform.python_version()}, {platform.machine()}, matplotlib "
          f"{matplotlib.__version__}; {args.repeat} renders each way, alternately")
    builders = figures(*recorded_traces())
    for build in builders.values():  # (first use: fonts, caches)
        render_s(build, False)
    print("| figure | fixed margins [s], best / median | constrained layout [s], best / "
          "median | constrained / fixed (median of adjacent runs) |")
    print("|---|---|---|---|")
    totals = {False: 0.0, True: 0.0}
    for name, build in builders.items():
        t: dict[bool, list[float]] = {False: [], True: []}
        for i in range(args.repeat):
            for constrained in ((False, True) if i % 2 == 0 else (True, False)):
                t[constrained].append(render_s(build, constrained))
        for k in t:
            totals[k] += statistics.median(t[k])
        ratio = statistics.median(c / f for f, c in zip(t[False], t[True], strict=True))
        print(f"| {name} | {min(t[False]):.2f} / {statistics.median(t[False]):.2f} | "
              f"{min(t[True]):.2f} / {statistics.median(t[True]):.2f} | {ratio:.2f}x |")
    print(f"| all {len(builders)} (sum of medians) | {totals[False]:.2f} | {totals[True]:.2f} | "
          f"{totals[True] / totals[False]:.2f}x |")


if __name__ == "__main__":
    main()
