"""Environment speed on this machine, side by side with CartPole-v1 in one process.

Prints: single-env ``step()`` throughput of ``hev_gym/PowerManager-v0`` and ``CartPole-v1``
(both through ``gymnasium.make``, the same loop, actions drawn beforehand); the native vector
env's env-steps per second at 64, 1024 and 4096 envs (numba's threads from 1024, as the env
runs by default); and stable-baselines3 PPO training steps per second on our env and on
CartPole (same hyper-parameters). Figures are medians of repetitions; a script that prints
figures, not a timed test.

    python benchmarks/bench_env.py [--quick]
    python benchmarks/bench_env.py --single-cpu [--quick]
    python benchmarks/bench_env.py --vector-4096 [--quick]
    python benchmarks/bench_env.py --make [--quick]

``--single-cpu`` prints only the single-env comparison, timed in CPU time of the process's
thread (``time.thread_time``) over 40 (``--quick``: 20) runs of 1000 steps each, the two envs
alternately one run at a time: the best time of each, and the median ratio of adjacent runs
(which share the machine's load; on a machine shared with other jobs both are steadier than
a median of wall-clock times).

``--make`` prints only the time of ``gymnasium.make`` of the env on one cycle and on the five
training cycles (what every evaluation, tuning and benchmark row pays once): min and median of
20 (``--quick``: 10) repetitions, alternately, in the process's CPU time. To compare two trees,
run it in each (``PYTHONPATH=DIR``; see ``benchmarks/bench_baselines.py`` for a tree unpacked
from ``git archive``).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time

import gymnasium as gym
import numba
import numpy as np

import hev_gym  # noqa: F401  (registers hev_gym/PowerManager-v0)
from hev_gym.agents.protocol import TRAIN_CYCLES

ENV_ID = "hev_gym/PowerManager-v0"
ENV_KWARGS = {"config": "C-3", "em_kw": 16.0, "cycle": "NEDC"}


def _single_env_rate(env: gym.Env, actions, steps: int, repeat: int) -> float:
    """Median env steps per second of ``env.step`` over ``steps`` steps."""
    rates = []
    env.reset(seed=0)
    for _ in range(repeat):
        t0 = time.perf_counter()
        for i in range(steps):
            _, _, terminated, truncated, _ = env.step(actions[i])
            if terminated or truncated:
                env.reset()
        rates.append(steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def _single_env_cpu_us(env: gym.Env, actions, runs: int) -> float:
    """The best CPU time of the thread per ``env.step`` [us] over ``runs`` runs of 1000
    steps (``actions``: 1000 of them)."""
    env.reset(seed=0)
    best = math.inf
    for _ in range(runs):
        t0 = time.thread_time()
        for i in range(1000):
            _, _, terminated, truncated, _ = env.step(actions[i])
            if terminated or truncated:
                env.reset()
        best = min(best, time.thread_time() - t0)
    return best * 1e3


def _single_env_cpu(runs: int) -> None:
    rng = np.random.default_rng(0)
    ours = gym.make(ENV_ID, **ENV_KWARGS)
    ours_actions = rng.uniform(0, 1, (1000, 2)).astype(np.float32)
    cart = gym.make("CartPole-v1")
    cart_actions = rng.integers(0, 2, 1000).tolist()
    _single_env_cpu_us(ours, ours_actions, 2)  # warm-up
    _single_env_cpu_us(cart, cart_actions, 2)
    cart_us, ours_us = [], []
    for _ in range(runs):  # alternately, one run each: a pair shares the machine's load
        cart_us.append(_single_env_cpu_us(cart, cart_actions, 1))
        ours_us.append(_single_env_cpu_us(ours, ours_actions, 1))
    pair = sorted(c / o for c, o in zip(cart_us, ours_us, strict=True))
    q1, median, q3 = (pair[int(f * (len(pair) - 1))] for f in (0.25, 0.5, 0.75))
    print(f"single env step (gymnasium.make), thread CPU time, best of {runs} x 1000 steps: "
          f"{ENV_ID} {min(ours_us):.2f} us, CartPole-v1 {min(cart_us):.2f} us; ratio of the "
          f"best {min(cart_us) / min(ours_us):.2f}x, of adjacent runs median {median:.2f}x "
          f"(quartiles {q1:.2f}-{q3:.2f}) (target >= 1.0x)")


def _vector_rate(num_envs: int, steps: int, repeat: int, **kwargs) -> float:
    envs = gym.make_vec(
        ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
        **{**ENV_KWARGS, **kwargs},
    )
    rng = np.random.default_rng(0)
    actions = rng.uniform(0, 1, (steps, num_envs, 2)).astype(np.float32)
    envs.reset(seed=0)
    rates = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for i in range(steps):
            envs.step(actions[i])
        rates.append(steps * num_envs / (time.perf_counter() - t0))
    envs.close()
    return statistics.median(rates)


def _ppo_rate(env_fn, timesteps: int) -> float:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import Logger

    vec = make_vec_env(env_fn, n_envs=1, seed=0)
    model = PPO("MlpPolicy", vec, n_steps=1024, batch_size=64, seed=0, device="cpu", verbose=0)
    model.set_logger(Logger(folder=None, output_formats=[]))  # (no SB3-<time> dir in the temp dir)
    model.learn(total_timesteps=1024)  # warm-up (torch initialisation)
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps, reset_num_timesteps=False)
    return timesteps / (time.perf_counter() - t0)


def _make_times(repeat: int) -> None:
    cases = {"UDDS": dict(ENV_KWARGS, cycle="UDDS"),
             "the 5 training cycles": dict(ENV_KWARGS, cycle=list(TRAIN_CYCLES))}
    for kw in cases.values():  # (first use: loading the compiled step, reading the cycles)
        gym.make(ENV_ID, **kw)
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeat):
        for name, kw in cases.items():
            t0 = time.process_time()
            gym.make(ENV_ID, **kw)
            times[name].append(time.process_time() - t0)
    for name, t in times.items():
        print(f"gymnasium.make({ENV_ID}, {name}): min {min(t) * 1e3:.1f} ms, median "
              f"{statistics.median(t) * 1e3:.1f} ms ({repeat} runs, CPU time)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--single-cpu", action="store_true",
                        help="only the single env against CartPole-v1, in thread CPU time")
    parser.add_argument("--vector-4096", action="store_true",
                        help="only the 4096-env vector env (in step, numba's threads)")
    parser.add_argument("--make", action="store_true",
                        help="only the time of gymnasium.make (env construction)")
    args = parser.parse_args()
    if args.make:
        _make_times(10 if args.quick else 20)
        return
    if args.single_cpu:
        _single_env_cpu(20 if args.quick else 40)
        return
    if args.vector_4096:
        vsteps = max(20, 200_000 // 4096) if args.quick else max(50, 1_000_000 // 4096)
        rate = _vector_rate(4096, vsteps, 3 if args.quick else 5)
        print(f"native vector env, 4096 envs: {rate:,.0f} env-steps/s (target >= 5,000,000)")
        return
    repeat = 3 if args.quick else 5
    steps = 20_000 if args.quick else 50_000
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}, numpy {np.__version__}, gymnasium {gym.__version__}")

    rng = np.random.default_rng(0)
    ours = gym.make(ENV_ID, **ENV_KWARGS)
    ours_actions = rng.uniform(0, 1, (steps, 2)).astype(np.float32)
    cart = gym.make("CartPole-v1")
    cart_actions = rng.integers(0, 2, steps).tolist()
    # interleave the two to share the machine's state fairly
    r_ours, r_cart = [], []
    for _ in range(repeat):
        r_cart.append(_single_env_rate(cart, cart_actions, steps, 1))
        r_ours.append(_single_env_rate(ours, ours_actions, steps, 1))
    ours_rate, cart_rate = statistics.median(r_ours), statistics.median(r_cart)
    print(f"single env step (gymnasium.make): {ENV_ID} {ours_rate:,.0f} steps/s "
          f"({1e6 / ours_rate:.1f} us), CartPole-v1 {cart_rate:,.0f} steps/s "
          f"({1e6 / cart_rate:.1f} us); ratio {ours_rate / cart_rate:.2f}x (target >= 1.0x)")

    # PPO before the vector env: the 4096-env runs leave the process slower for a while
    # (numba's thread pool, hundreds of MB just freed), which would be charged to whichever
    # learner ran next; three interleaved runs each, medians
    timesteps = 4096 if args.quick else 16_384
    r_ours, r_cart = [], []
    for _ in range(3):
        r_ours.append(_ppo_rate(lambda: gym.make(ENV_ID, **ENV_KWARGS), timesteps))
        r_cart.append(_ppo_rate(lambda: gym.make("CartPole-v1"), timesteps))
    ours_ppo, cart_ppo = statistics.median(r_ours), statistics.median(r_cart)
    print(f"SB3 PPO training ({timesteps} steps, MlpPolicy, n_steps 1024, 1 env): ours "
          f"{ours_ppo:,.0f} steps/s, CartPole {cart_ppo:,.0f} steps/s; ratio "
          f"{ours_ppo / cart_ppo:.2f}x (target >= 0.9x)")

    for n in (64, 1024, 4096):
        vsteps = max(20, 200_000 // n) if args.quick else max(50, 1_000_000 // n)
        rate = _vector_rate(n, vsteps, repeat)
        print(f"native vector env, {n:>4} envs: {rate:,.0f} env-steps/s"
              + (" (target >= 5,000,000 at 4096)" if n == 4096 else ""))
    # The sub-envs above start together on one cycle and stay in step (every sub-env takes
    # the same branch of the plant step); on the five training cycles with random initial
    # SOCs they drift apart, and the compiled plant step pays for the mixed branches.
    vsteps = 50 if args.quick else 250
    rate = _vector_rate(4096, vsteps, repeat, cycle=list(TRAIN_CYCLES), soc_init=(0.6, 0.9))
    print(f"native vector env, 4096 envs on the {len(TRAIN_CYCLES)} training cycles, "
          f"out of step: {rate:,.0f} env-steps/s")
    # and on one thread (numba.set_num_threads(1)): what the threads add
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        vsteps = max(20, 200_000 // 4096) if args.quick else max(50, 1_000_000 // 4096)
        rate = _vector_rate(4096, vsteps, repeat)
    finally:
        numba.set_num_threads(threads)
    print(f"native vector env, 4096 envs, serial plant step (1 of {threads} threads): "
          f"{rate:,.0f} env-steps/s")


if __name__ == "__main__":
    main()
