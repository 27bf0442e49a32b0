"""Choose ``aecms-split``'s ``(s0, kp)`` and ``aecms-split-cs``'s ``(s0, kp, kp_end)`` per
powertrain on the benchmark's training cycles.

    python experiments/tune_aecms_split.py [--configs C-3,P-4] [--em-kw 16]
        [--s0 2.6,2.7,...] [--kp 5,10,20,40,80] [--kp-end 0]
    python experiments/tune_aecms_split.py --kp 5,10 --kp-end 50,100,200     # aecms-split-cs

For every ``(s0, kp)`` of a small grid, one deterministic episode of
:class:`~hev_gym.baselines.ecms_split.AdaptiveSplitECMSPolicy` from SOC 0.8 on each cycle of
the *training* set (:data:`hev_gym.agents.protocol.TRAIN_CYCLES`; the test cycles are never
run here), scored by the evaluation protocol's ``percent_above_dp`` (fuel against the
power-split DP ending at the run's own final SOC). **Objective** (:func:`choose`): fuel, with the
charge held --

1. the candidates whose largest |ΔSOC| over the training cycles is at most
   :data:`HELD_DELTA_SOC` (0.05 of capacity: a controller that holds the charge, not one that
   drains or fills the battery; ``percent_above_dp`` compares at equal final SOC, so it does
   not reward draining by itself);
2. of those, the least mean ``percent_above_dp`` over the training set (ties: the smaller
   largest |ΔSOC|).

The benchmark's target for ``aecms-split`` is fuel (within 2 % of DP); the strict
charge-sustaining count (|ΔSOC| <= 0.01 on every cycle) is printed beside it: with the
kinetic SOC reference, C-3 holds all five training cycles inside 0.01 only with kp = 80, at
+4.0 % above DP. Prints the table of every candidate and the chosen pair per
powertrain; the chosen values are copied by hand into ``AECMS_SPLIT_SETTINGS``
(``baselines/ecms_split.py``).

With an end gain (``--kp-end`` above 0: ``aecms-split-cs``, whose feedback stiffens over the
episode's last 30 %) the objective is the strict one (:func:`choose_charge_sustaining`): of
the candidates that end every training cycle charge-sustaining (|ΔSOC| <= 0.01), the least
mean % above DP; the values go into ``AECMS_SPLIT_CS_SETTINGS``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from hev_gym.errors import ParameterError
from hev_gym.params import comma_list, comma_numbers
from hev_gym.plant.simulation import DEFAULT_SOC_INIT

#: the default grid: s0 around the bisection's charge-sustaining factors (C-3 2.7-2.95,
#: P-4 2.2-3.2 on the training cycles), kp from gentle to stiff
S0_GRID = (2.6, 2.7, 2.8, 2.9, 3.0, 3.1, 3.2)
KP_GRID = (5.0, 10.0, 20.0, 40.0, 80.0)
SOC_INIT = DEFAULT_SOC_INIT
#: the largest |ΔSOC| over the training cycles of a controller that holds the charge
HELD_DELTA_SOC = 0.05


def score(config: str, em_kw: float, s0: float, kp: float,
          cycles: Sequence[str], kp_end: float = 0.0) -> dict[str, Any]:
    """The candidate's runs on ``cycles``: per cycle ΔSOC, CS and % above DP, and the means."""
    import gymnasium as gym

    import hev_gym  # noqa: F401  (registers the env)
    from hev_gym.baselines.ecms_split import ACTION_TYPE, AdaptiveSplitECMSPolicy
    from hev_gym.baselines.evaluate import ENV_ID, percent_above_dp, run_episode
    from hev_gym.cycles import load_cycle

    per_cycle = {}
    for name in cycles:
        cyc = load_cycle(name)
        env = gym.make(ENV_ID, config=config, em_kw=em_kw, cycle=cyc, soc_init=SOC_INIT,
                       action_type=ACTION_TYPE)
        m = run_episode(env, AdaptiveSplitECMSPolicy(env, s0=s0, kp=kp, kp_end=kp_end))
        env.close()
        pct, _ = percent_above_dp(m, config, em_kw, cyc, SOC_INIT)
        per_cycle[name] = {"delta_soc": float(m["delta_soc"]),
                           "charge_sustaining": bool(m["charge_sustaining"]),
                           "percent_above_dp": float(pct)}
    vals = list(per_cycle.values())
    return {
        "s0": s0, "kp": kp, "kp_end": kp_end, "cycles": per_cycle,
        "cs": sum(v["charge_sustaining"] for v in vals),
        "mean_percent_above_dp": float(np.mean([v["percent_above_dp"] for v in vals])),
        "mean_abs_delta_soc": float(np.mean([abs(v["delta_soc"]) for v in vals])),
        "max_abs_delta_soc": float(np.max([abs(v["delta_soc"]) for v in vals])),
    }


def choose(candidates: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The objective (module docstring): of the candidates that hold the charge within
    :data:`HELD_DELTA_SOC` on every training cycle (all of them, if none does), the least
    mean % above DP."""
    held = [c for c in candidates if c["max_abs_delta_soc"] <= HELD_DELTA_SOC] or list(
        candidates)
    return min(held, key=lambda c: (c["mean_percent_above_dp"], c["max_abs_delta_soc"]))


def choose_charge_sustaining(candidates: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The strict objective (module docstring): of the candidates charge-sustaining on every
    training cycle, the least mean % above DP; if none is, the most such cycles, then the
    smallest largest |ΔSOC|."""
    n = max(len(c["cycles"]) for c in candidates)
    every = [c for c in candidates if c["cs"] == n]
    if every:
        return min(every, key=lambda c: (c["mean_percent_above_dp"], c["max_abs_delta_soc"]))
    return min(candidates, key=lambda c: (-c["cs"], c["max_abs_delta_soc"]))


def _floats(text: str) -> tuple[float, ...]:
    """An argparse ``type``: comma-separated numbers."""
    try:
        return tuple(comma_numbers("the list", text))
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(argv: list[str] | None = None) -> int:
    from hev_gym.agents.protocol import TRAIN_CYCLES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", default="C-3,P-4")
    ap.add_argument("--em-kw", type=float, default=16.0)
    ap.add_argument("--s0", type=_floats, default=S0_GRID)
    ap.add_argument("--kp", type=_floats, default=KP_GRID)
    ap.add_argument("--kp-end", type=_floats, default=(0.0,),
                    help="end gains (aecms-split-cs); 0 alone: aecms-split")
    args = ap.parse_args(argv)
    strict = any(k > 0 for k in args.kp_end)
    t0 = time.perf_counter()
    for config in comma_list(args.configs):
        rows = [score(config, args.em_kw, s0, kp, TRAIN_CYCLES, kp_end)
                for s0 in args.s0 for kp in args.kp for kp_end in args.kp_end]
        best = choose_charge_sustaining(rows) if strict else choose(rows)
        print(f"\n{config}, {args.em_kw:g} kW, from SOC {SOC_INIT:g}; training cycles "
              f"{', '.join(TRAIN_CYCLES)} (% above power-split DP at the run's own final SOC "
              "/ ΔSOC)")
        print("| s0 | kp | kp_end | " + " | ".join(TRAIN_CYCLES) + " | CS | mean % above DP | "
              "max abs ΔSOC | |")
        print("|---" * (len(TRAIN_CYCLES) + 7) + "|")
        for r in rows:
            cells = [f"{r['cycles'][c]['percent_above_dp']:+.2f} / "
                     f"{r['cycles'][c]['delta_soc']:+.3f}" for c in TRAIN_CYCLES]
            mark = " **chosen**" if r is best else ""
            print(f"| {r['s0']:g} | {r['kp']:g} | {r['kp_end']:g} | " + " | ".join(cells)
                  + f" | {r['cs']}/{len(TRAIN_CYCLES)} | {r['mean_percent_above_dp']:+.3f}"
                  + f" | {r['max_abs_delta_soc']:.3f} |{mark} |")
        print(f"chosen for {config} at {args.em_kw:g} kW: s0 = {best['s0']:g}, "
              f"kp = {best['kp']:g}, kp_end = {best['kp_end']:g}")
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
