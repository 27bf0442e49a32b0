"""Compile every entry point of the plant step into numba's on-disk cache ahead of use.

A process compiles the plant step's entry points as it first calls them (several minutes of
CPU time for all of them, ``benchmarks/bench_compile.py``), and several processes
started on an empty cache at once each compile the same ones (the test suite's workers, a
first ``hev-gym benchmark``). :func:`precompile` splits the entry points into groups and
compiles each group in a process of its own, side by side, so each entry point is compiled
once; the processes started later load them from the cache.

    python -m hev_gym.plant.warmup [--serial]

Each group makes one tiny call of each of its entry points through the wrappers every caller
uses, so what lands in the cache is compiled for the argument types the callers pass.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np

__all__ = ["GROUPS", "precompile"]

_CONFIG = "C-3"  # any configuration: the compiled step does not depend on it
_EM_KW = 16.0


def _stepper(num_vehicles: int = 2):
    from hev_gym.cycles import load_cycle
    from hev_gym.plant.stepper import CycleStepper

    return CycleStepper(_CONFIG, _EM_KW, [load_cycle("ECE-15")], num_vehicles)


def _one_vehicle() -> None:
    """The single env's one-vehicle steps, of every action type, and their helpers."""
    from hev_gym.plant import commands, kernel
    from hev_gym.plant.scalar import ScalarStepper

    one = ScalarStepper(_stepper(1))
    for entry in ("step_fn", "split_fn", "share_fn", "ecms_fn"):
        getattr(one, entry)
    one.power_limits(0, 10, 0.7)
    one.step_power(0, 10, 0.7, 0.0)
    one.ecms_command_w(0, 10, 0.7, 2.9)
    levels, out = np.array([0.0, 0.5]), [np.empty(2) for _ in range(5)]  # (ECMS, DP)
    kernel.step_candidates(one.kin, one.par, np.zeros(1, np.int64), np.full(1, 0.7), levels,
                           np.zeros(2), kernel.MODE_EMA_GEN, *out)
    commands.engine_share_command_w_array(-1000.0, 1000.0, 0.5, False)
    commands.engine_share_of_command_array(-1000.0, 1000.0, 0.0, False)
    kernel.fuel_rate_gps(one.stepper.plant.engine, 200.0, 50.0)  # (the engine models')


def _batch():
    """A stepper of two vehicles and a step's (cycle index, sample, SOC) for each."""
    return (_stepper(), np.zeros(2, np.int64), np.full(2, 10, np.int64), np.full(2, 0.7))


def _vector() -> None:
    """The vector env's batch step, both ways (serial and on threads: one function)."""
    from hev_gym.plant import kernel

    stepper, idx, t, soc = _batch()
    stepper.step_lean(idx, t, soc, np.full(2, 0.5), np.zeros(2))
    stepper.step_lean(idx, t, soc, np.full(2, 0.5), command=kernel.COMMAND_FRACTION)


def _rows() -> None:
    """The full steps of a batch (``Plant.apply`` and its twins, DP; serial and on threads:
    one function), their power limits and the battery's part alone (DP's shortcut)."""
    from hev_gym.plant import kernel

    stepper, idx, t, soc = _batch()
    stepper.step(idx, t, soc, np.full(2, 0.5), np.zeros(2))
    stepper.power_limits(idx, t, soc)
    kernel.battery_step(stepper.kernel.par, soc, np.zeros(2))


def _cycles() -> None:
    """Whole cycles at a constant action (``simulate``, ``simulate_batch``)."""
    from hev_gym.cycles import load_cycle
    from hev_gym.plant.simulation import simulate

    simulate(_CONFIG, load_cycle("ECE-15"), em_kw=_EM_KW, ema=0.0, gen=0.0, record=True)


#: the entry points by group, in about equal parts of the compile time
GROUPS: dict[str, tuple[Callable[[], None], ...]] = {
    "one-vehicle+vector": (_one_vehicle, _vector),
    "rows+cycles": (_rows, _cycles),
}


def precompile(parallel: bool = True, verbose: bool = False) -> float:
    """Compile every entry point (:data:`GROUPS`) into numba's cache: each group in a new
    process of its own, side by side (``parallel=False``: one after another in this process);
    ``verbose``: the processes print each part's seconds. Returns the seconds it took (a few
    when the cache already holds them all)."""
    t0 = time.perf_counter()
    if not parallel:
        for group in GROUPS.values():
            for part in group:
                part()
        return time.perf_counter() - t0
    out = None if verbose else subprocess.DEVNULL
    procs = [subprocess.Popen([sys.executable, "-m", "hev_gym.plant.warmup", "--group", name],
                              stdout=out) for name in GROUPS]
    failed = [name for name, p in zip(GROUPS, procs, strict=True) if p.wait() != 0]
    if failed:
        raise RuntimeError(f"compiling the plant step failed in group(s) {', '.join(failed)}")
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--serial", action="store_true",
                    help="compile the groups one after another in this process")
    ap.add_argument("--group", choices=tuple(GROUPS), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.group is not None:
        for part in GROUPS[args.group]:
            t0 = time.perf_counter()
            part()
            print(f"  {part.__name__.strip('_')}: {time.perf_counter() - t0:.1f} s", flush=True)
        return 0
    seconds = precompile(not args.serial, verbose=True)
    print(f"hev-gym: the plant step is in numba's cache ({seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
