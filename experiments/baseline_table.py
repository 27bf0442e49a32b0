"""The baselines' results table: SOC-corrected fuel and % above DP, per configuration and cycle.

    python -m hev_gym.experiments.baseline_table [--out FILE.md] [--configs C-3 P-4]
        [--cycles NEDC WLTC-3B ...]

Every cell is :func:`hev_gym.baselines.evaluate.evaluate` (one deterministic episode from SOC
0.8; DP on the same problem, cached). Prints and writes a Markdown table.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hev_gym.baselines.evaluate import evaluate

POLICIES = ("thesis", "thesis-auto", "rule", "bcs", "ecms", "aecms", "dp")
CONFIGS = ("C-3", "P-4")
CYCLES = ("NEDC", "WLTC-3B", "UDDS", "HWFET", "THESIS-URBAN", "THESIS-HIGHWAY", "THESIS-NEDC")


def table(configs=CONFIGS, cycles=CYCLES, policies=POLICIES, em_kw: float = 16.0) -> str:
    lines = [
        f"SOC-corrected fuel [L/100 km] (% above DP; ΔSOC), {em_kw:g} kW, from SOC 0.8. "
        "% above DP: the policy's fuel against DP's least fuel ending at the policy's own "
        "final SOC, over the full machine/engine power split (401 SOC points × 41 levels); "
        "the `dp` column is that DP's own plan (final SOC >= initial).",
        "",
        "| config | cycle | " + " | ".join(policies) + " |",
        "|---|---|" + "---|" * len(policies),
    ]
    for config in configs:
        for cycle in cycles:
            cells = []
            for policy in policies:
                r = evaluate(policy, config, em_kw, cycle)
                above = r["percent_above_dp"]
                above_text = "n/a" if above is None else f"{above:+.1f} %"
                cells.append(
                    f"{r['soc_corrected_fuel_l_per_100km']:.3f} "
                    f"({above_text}; {r['delta_soc']:+.3f})"
                )
            lines.append(f"| {config} | {cycle} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="write the Markdown table here too")
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS))
    parser.add_argument("--cycles", nargs="+", default=list(CYCLES))
    args = parser.parse_args()
    t0 = time.perf_counter()
    text = table(args.configs, args.cycles)
    print(text)
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.out:
        from hev_gym.atomic import atomic_write

        atomic_write(Path(args.out), text)


if __name__ == "__main__":
    main()
