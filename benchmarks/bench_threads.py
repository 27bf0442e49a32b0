"""The 4096-env vector env on numba's threads against its serial step, with and without
another process keeping a core busy, in one run.

The script starts its own busy process (``--busy`` of them, a ``multiprocessing`` spinner
pinned to no core) and switches it on and off. For each case it alternates, ``--repeat``
times, ``--steps`` env steps each of:

* ``serial``: ``numba.set_num_threads(1)`` -- the serial plant step;
* ``threads``: the default -- numba's threads where they make the step faster
  (``hev_gym.plant.kernel.run_batch``, which times both ways as it runs);
* ``always threads``: every step split evenly between the threads, whatever the load (what
  the default's timing avoids; ``--no-always`` leaves it out).

Prints, per case, each way's median env-steps/s with the spread (min-max), its ratio to the
serial median, the median of the per-repetition ratios (each repetition's figures are taken
seconds apart, so this one drifts least with the machine's other load), and the share of
steps the default ran on threads; then the load average. Other processes on the machine
(not just the spinner) move these figures: compare ways within one run.

    python benchmarks/bench_threads.py [--repeat N] [--steps N] [--busy N] [--out-of-step]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
import time
from unittest import mock

import gymnasium as gym
import numba
import numpy as np

import hev_gym  # noqa: F401  (registers hev_gym/PowerManager-v0)
from hev_gym.agents.protocol import TRAIN_CYCLES
from hev_gym.plant import kernel

N = 4096


def _spin(on) -> None:
    """Keep one core busy while ``on`` is set."""
    while True:
        on.wait()
        for _ in range(100_000):
            pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7, help="alternations per case (7)")
    parser.add_argument("--steps", type=int, default=300, help="env steps per figure (300)")
    parser.add_argument("--busy", type=int, default=1, help="busy processes to start (1)")
    parser.add_argument("--out-of-step", action="store_true",
                        help="the five training cycles, random initial SOCs (else NEDC)")
    parser.add_argument("--no-always", action="store_true",
                        help="leave out the always-threads way")
    args = parser.parse_args()
    if args.repeat < 1 or args.steps < 1 or args.busy < 0:
        parser.error("--repeat and --steps must be >= 1, --busy >= 0")
    threads = numba.get_num_threads()
    if threads < 2:
        parser.error("numba has one thread here (NUMBA_NUM_THREADS): nothing to compare")

    ctx = multiprocessing.get_context("spawn")
    on = ctx.Event()
    spinners = [ctx.Process(target=_spin, args=(on,), daemon=True) for _ in range(args.busy)]
    for p in spinners:
        p.start()

    kw = ({"cycle": list(TRAIN_CYCLES), "soc_init": (0.6, 0.9)} if args.out_of_step
          else {"cycle": "NEDC"})
    envs = gym.make_vec("hev_gym/PowerManager-v0", num_envs=N,
                        vectorization_mode="vector_entry_point", config="C-3", em_kw=16.0, **kw)
    actions = np.random.default_rng(0).uniform(0, 1, (args.steps, N, 2)).astype(np.float32)
    envs.reset(seed=0)

    def run(way: str, steps: int = args.steps) -> float:
        numba.set_num_threads(1 if way == "serial" else threads)
        always = mock.patch.object(kernel._ThreadChoice, "use_threads", lambda self, n: True)
        try:
            if way == "always threads":
                always.start()
            t0 = time.perf_counter()
            for i in range(steps):
                envs.step(actions[i])
            return steps * N / (time.perf_counter() - t0)
        finally:
            if way == "always threads":
                always.stop()
            numba.set_num_threads(threads)

    ways = ["serial", "threads"] + ([] if args.no_always else ["always threads"])
    for way in ways:  # warm-up: the threads' launch, caches
        run(way, 20)
    print(f"numba {numba.__version__}, threading layer {numba.threading_layer()}, {threads} "
          f"threads, {os.cpu_count()} cores; vector env {N} envs, C-3 16 kW, "
          + ("5 training cycles, out of step" if args.out_of_step else "NEDC, in step")
          + f"; {args.repeat} x {args.steps} steps per way, alternating")
    load0 = os.getloadavg()
    for busy in ([True, False] if args.busy else [False]):
        (on.set if busy else on.clear)()
        time.sleep(0.5)
        rates: dict[str, list[float]] = {w: [] for w in ways}
        before = _calls(envs)
        for _ in range(args.repeat):
            for way in ways:
                rates[way].append(run(way))
        share = _share_since(envs, before)
        serial = statistics.median(rates["serial"])
        label = f"{args.busy} busy process(es)" if busy else "no busy process"
        print(f"{label}:")
        for way, r in rates.items():
            med = statistics.median(r)
            paired = statistics.median(x / s for x, s in zip(r, rates["serial"], strict=True))
            extra = "" if way != "threads" or share is None else (
                f"; {100 * share:.0f}% of its steps on threads")
            print(f"  {way:>14}: {med / 1e6:.2f} M env-steps/s ({min(r) / 1e6:.2f}-"
                  f"{max(r) / 1e6:.2f}), {med / serial:.2f}x serial (paired median "
                  f"{paired:.2f}x){extra}")
    on.clear()
    for p in spinners:
        p.kill()
    load1 = os.getloadavg()
    print("load average (1, 5, 15 min) before " + ", ".join(f"{x:.2f}" for x in load0)
          + ", after " + ", ".join(f"{x:.2f}" for x in load1))


def _calls(envs) -> tuple[int, int]:
    """(batch steps the default way chose for, of them on threads) so far in ``envs``."""
    stepper = getattr(envs, "_stepper", None)
    choices = list(getattr(getattr(stepper, "kernel", None), "scratch", {}).values())
    return sum(c.calls for c in choices), sum(c.threaded_calls for c in choices)


def _share_since(envs, before) -> float | None:
    """The share of the default way's steps on threads since ``before``."""
    (calls0, threaded0), (calls1, threaded1) = before, _calls(envs)
    return (threaded1 - threaded0) / (calls1 - calls0) if calls1 > calls0 else None


if __name__ == "__main__":
    main()
