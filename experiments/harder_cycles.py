"""Charge sustenance on harder versions of the training cycles: each training cycle driven
faster, time-compressed by a factor k (speeds x k, accelerations x k², resampled at 1 Hz).

    python -m hev_gym.experiments.harder_cycles [--policies aecms-split-cs] [--configs C-3]
        [--factors 1,1.1,1.2] [--cycles train]

A causal controller's final SOC on a cycle that ends with a stop is decided mostly by what
that stop regenerates. The controllers that hold the charge here (``aecms-split-cs``, the
power-split agents' feedback centre) count a stop from speed v as returning R(v), measured on
the powertrain's reference stop at 1 m/s² (docs/env.md "Reward"); a harder stop returns
less, because the machines' and battery's power limits cap the regeneration. The compressed
cycles show how far that assumption carries, using the training cycles only (the benchmark's
test cycles are never read here). Prints one row per (policy, configuration, cycle, factor):
ΔSOC, charge-sustaining (|ΔSOC| <= 0.01), SOC-corrected fuel and the seconds of trace the
powertrain could not follow (a compressed cycle can ask more than the van can give).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import numpy as np

from hev_gym.cycles import Cycle

SOC_INIT = 0.8
DEFAULT_FACTORS = (1.0, 1.1, 1.2)


def compressed(cycle: Cycle, factor: float) -> Cycle:
    """``cycle`` driven ``factor`` times faster: the speed at time t is factor x the original
    speed at time factor x t (the same distance in 1/factor of the time), sampled at 1 Hz."""
    if not factor >= 1.0:
        raise ValueError(f"factor must be >= 1 (a harder cycle), got {factor!r}")
    if factor == 1.0:
        return cycle
    n = int(np.floor(cycle.time_s[-1] / factor)) + 1
    speed = factor * np.interp(np.arange(n) * factor, cycle.time_s, cycle.speed_mps)
    grade = np.interp(np.arange(n) * factor, cycle.time_s, cycle.grade_rad)
    return Cycle.from_speed_mps(f"{cycle.name}x{factor:g}", speed, grade,
                                source=f"{cycle.name} time-compressed by {factor:g}")


def rows(policies: Sequence[str], configs: Sequence[str], cycles: Sequence[str],
         factors: Sequence[float], em_kw: float = 16.0) -> list[dict]:
    """One deterministic episode per (policy, configuration, cycle, factor) from SOC 0.8."""
    from hev_gym.baselines.evaluate import evaluate
    from hev_gym.cycles import load_cycle

    out = []
    for policy in policies:
        for config in configs:
            for name in cycles:
                for k in factors:
                    cyc = compressed(load_cycle(name), k)
                    m = evaluate(policy, config, em_kw, cyc, SOC_INIT, with_dp=False)
                    out.append({"policy": policy, "config": config, "cycle": name,
                                "factor": k, "max_speed_kmh": cyc.max_speed_kmh,
                                "delta_soc": m["delta_soc"],
                                "charge_sustaining": bool(m["charge_sustaining"]),
                                "soc_corrected_fuel_l_per_100km":
                                    m["soc_corrected_fuel_l_per_100km"],
                                "trace_missed_s": m["trace_missed_s"]})
    return out


def _list(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def main(argv: list[str] | None = None) -> int:
    from hev_gym.agents.protocol import resolve_cycles

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", default="aecms-split-cs",
                    help="comma-separated `hev-gym evaluate --policy` names")
    ap.add_argument("--configs", default="C-3")
    ap.add_argument("--em-kw", type=float, default=16.0)
    ap.add_argument("--cycles", default="train", help="a set name or comma-separated cycles")
    ap.add_argument("--factors", default=",".join(f"{k:g}" for k in DEFAULT_FACTORS))
    args = ap.parse_args(argv)
    try:
        try:
            factors = [float(x) for x in _list(args.factors)]
        except ValueError:
            raise ValueError(f"--factors must be comma-separated numbers >= 1, got "
                             f"{args.factors!r}") from None
        t0 = time.perf_counter()
        table = rows(_list(args.policies), _list(args.configs), resolve_cycles(args.cycles),
                     factors, args.em_kw)
    except ValueError as exc:  # ParameterError and CycleError are ValueErrors
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("| policy | config | cycle | factor | max km/h | ΔSOC | CS | SOC-corr. L/100 km "
          "| missed s |")
    print("|---" * 9 + "|")
    for r in table:
        print(f"| {r['policy']} | {r['config']} | {r['cycle']} | {r['factor']:g} | "
              f"{r['max_speed_kmh']:.0f} | {r['delta_soc']:+.3f} | "
              f"{'yes' if r['charge_sustaining'] else 'no'} | "
              f"{r['soc_corrected_fuel_l_per_100km']:.3f} | {r['trace_missed_s']:g} |")
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
