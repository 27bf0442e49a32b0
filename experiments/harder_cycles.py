"""Charge sustenance on harder versions of the training cycles: each training cycle driven
faster, time-compressed by a factor k (speeds x k, accelerations x k², resampled at 1 Hz).

    python -m hev_gym.experiments.harder_cycles [--policies aecms-split-cs] [--configs C-3]
        [--factors 1,1.1,1.2] [--cycles train] [--stop-decels 1,1.2] [--feedback 3,10,200]

A causal controller's final SOC on a cycle that ends with a stop is decided mostly by what
that stop regenerates. The controllers that hold the charge here (``aecms-split-cs``, the
power-split agents' feedback centre) count a stop from speed v as returning R(v), measured on
the powertrain's reference stop at the env's ``stop_decel_mps2`` (docs/env.md "Reward"); a
harder stop returns less, because the machines' and battery's power limits cap the
regeneration, and a causal controller does not know how hard the last stop will be. The
compressed cycles show how far an assumed deceleration carries, using the training cycles
only (the benchmark's test cycles are never read here). Prints one row per (reference
deceleration, policy, configuration, cycle, factor): ΔSOC, charge-sustaining (|ΔSOC| <=
0.01), SOC-corrected fuel and the seconds of trace the powertrain could not follow (a
compressed cycle can ask more than the van can give), then the charge-sustaining count per
(deceleration, policy, configuration) over the runs that followed the whole trace.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import numpy as np

from hev_gym.agents.protocol import compressed, resolve_cycles
from hev_gym.cycles import Cycle
from hev_gym.params import comma_list, comma_numbers
from hev_gym.plant.simulation import DEFAULT_SOC_INIT

SOC_INIT = DEFAULT_SOC_INIT
DEFAULT_FACTORS = (1.0, 1.1, 1.2)


class _CentreAction:
    """The equivalence-factor action 0: the feedback alone (an untrained power-split agent)."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros(1, dtype=np.float32), state


def _feedback_centre(config: str, em_kw: float, cycle: Cycle, feedback: tuple[float, ...],
                     env_options: dict) -> dict:
    """The metrics of one episode of the equivalence-factor action's feedback centre."""
    import gymnasium as gym

    from hev_gym.baselines.evaluate import ENV_ID, run_episode

    env = gym.make(ENV_ID, config=config, em_kw=em_kw, cycle=cycle, soc_init=SOC_INIT,
                   action_type="equivalence_factor", equivalence_factor_feedback=feedback,
                   reward="soc-feedback", **env_options)
    try:
        return run_episode(env, _CentreAction())
    finally:
        env.close()


def rows(policies: Sequence[str], configs: Sequence[str], cycles: Sequence[str],
         factors: Sequence[float], em_kw: float = 16.0,
         stop_decels: Sequence[float | None] = (None,),
         feedback: tuple[float, float, float] | None = None) -> list[dict]:
    """One deterministic episode per (reference stop deceleration, policy, configuration,
    cycle, factor) from SOC 0.8. ``stop_decels``: the env's ``stop_decel_mps2`` (None: its
    default). ``feedback`` (s0, kp, kp_end): also drive the equivalence-factor action's
    feedback centre with those gains (the action 0, what an untrained power-split agent
    does), as the policy ``centre``."""
    from hev_gym.baselines.evaluate import evaluate
    from hev_gym.cycles import load_cycle

    out = []
    names = list(policies) + (["centre"] if feedback is not None else [])
    for decel in stop_decels:
        options = {} if decel is None else {"stop_decel_mps2": decel}
        for policy in names:
            for config in configs:
                for name in cycles:
                    for k in factors:
                        cyc = compressed(load_cycle(name), k)
                        if policy == "centre":
                            m = _feedback_centre(config, em_kw, cyc, feedback, options)
                        else:
                            m = evaluate(policy, config, em_kw, cyc, SOC_INIT, with_dp=False,
                                         env_options=options)
                        out.append({"stop_decel_mps2": decel, "policy": policy,
                                    "config": config, "cycle": name,
                                    "factor": k, "max_speed_kmh": cyc.max_speed_kmh,
                                    "delta_soc": m["delta_soc"],
                                    "charge_sustaining": bool(m["charge_sustaining"]),
                                    "soc_corrected_fuel_l_per_100km":
                                        m["soc_corrected_fuel_l_per_100km"],
                                    "trace_missed_s": m["trace_missed_s"]})
    return out


def summary(table: Sequence[dict]) -> list[dict]:
    """Per (reference stop deceleration, policy, configuration): the charge-sustaining runs
    among those whose powertrain followed the whole trace (a run that missed some of it was
    beyond what the van can do, and its end says nothing of the reference), of how many."""
    groups: dict[tuple, list[int]] = {}
    for r in table:
        g = groups.setdefault((r["stop_decel_mps2"], r["policy"], r["config"]), [0, 0])
        if r["trace_missed_s"] == 0:
            g[0] += r["charge_sustaining"]
            g[1] += 1
    return [{"stop_decel_mps2": d, "policy": p, "config": c, "charge_sustaining": cs,
             "followed": n} for (d, p, c), (cs, n) in groups.items()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policies", default="aecms-split-cs",
                    help="comma-separated `hev-gym evaluate --policy` names")
    ap.add_argument("--configs", default="C-3")
    ap.add_argument("--em-kw", type=float, default=16.0)
    ap.add_argument("--cycles", default="train", help="a set name or comma-separated cycles")
    ap.add_argument("--factors", default=",".join(f"{k:g}" for k in DEFAULT_FACTORS))
    ap.add_argument("--stop-decels", default="",
                    help="comma-separated reference stop decelerations [m/s²] to compare "
                         "(the env's stop_decel_mps2; default: its default)")
    ap.add_argument("--feedback", default="",
                    help="s0,kp,kp_end: also drive the equivalence-factor action's feedback "
                         "centre with these gains (policy 'centre')")
    args = ap.parse_args(argv)
    try:
        factors = comma_numbers("--factors", args.factors, "numbers >= 1")
        decels = comma_numbers("--stop-decels", args.stop_decels) or [None]
        feedback = comma_numbers("--feedback", args.feedback) or None
        if feedback is not None and len(feedback) != 3:
            raise ValueError(f"--feedback must be s0,kp,kp_end, got {args.feedback!r}")
        t0 = time.perf_counter()
        table = rows(comma_list(args.policies), comma_list(args.configs),
                     resolve_cycles(args.cycles),
                     factors, args.em_kw, decels, None if feedback is None else tuple(feedback))
    except ValueError as exc:  # ParameterError and CycleError are ValueErrors
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("| stop decel. m/s² | policy | config | cycle | factor | max km/h | ΔSOC | CS "
          "| SOC-corr. L/100 km | missed s |")
    print("|---" * 10 + "|")
    for r in table:
        d = r["stop_decel_mps2"]
        print(f"| {'default' if d is None else f'{d:g}'} | "
              f"{r['policy']} | {r['config']} | {r['cycle']} | {r['factor']:g} | "
              f"{r['max_speed_kmh']:.0f} | {r['delta_soc']:+.3f} | "
              f"{'yes' if r['charge_sustaining'] else 'no'} | "
              f"{r['soc_corrected_fuel_l_per_100km']:.3f} | {r['trace_missed_s']:g} |")
    print()
    print("| stop decel. m/s² | policy | config | CS of the runs that followed the trace |")
    print("|---" * 4 + "|")
    for g in summary(table):
        d = g["stop_decel_mps2"]
        print(f"| {'default' if d is None else f'{d:g}'} | {g['policy']} | {g['config']} | "
              f"{g['charge_sustaining']} / {g['followed']} |")
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
