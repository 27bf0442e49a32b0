"""A trained agent's action time on this machine: ``Agent.predict`` against stable-baselines3's.

Drives one episode of each shipped agent of C-3 16 kW (seed 0 of each track) over NEDC to
collect its observations, then times, in turn one run at a time, stable-baselines3's
``model.predict(obs, deterministic=True)`` at torch's thread count, the same on one torch
thread, and :meth:`hev_gym.agents.artifact.Agent.predict` (one thread, the mean action
without ``predict``'s wrapping) on those observations, one observation a call as an
evaluation episode calls it, and checks that all give the same actions bit for bit. Prints
the best time of each per call and the median ratio to ``Agent.predict`` of adjacent runs
(which share the machine's load). A script that prints figures, not a timed test.

``--load`` prints instead what loading an agent costs a fresh process (a benchmark worker's,
``hev-gym evaluate``'s): for each shipped agent of C-3 16 kW, alternately, a new process
importing stable-baselines3 and then loading the file with
:func:`~hev_gym.agents.artifact.load_agent` (acting only, no optimizers) or with
stable-baselines3's own ``<Algorithm>.load``; the import and the load timed apart, best and
median of the runs.

    python benchmarks/bench_agent.py [--quick] [--load]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np

import hev_gym  # noqa: F401  (registers hev_gym/PowerManager-v0)
from hev_gym.agents.artifact import PRETRAINED, load_agent, one_torch_thread

ENV_ID = "hev_gym/PowerManager-v0"
CYCLE = "NEDC"
AGENTS = ("ema_gen/C-3_16kW_s0.zip", "power_split/C-3_16kW_s0.zip")


def episode_observations(agent) -> np.ndarray:
    """The observations of one deterministic episode of ``agent`` over :data:`CYCLE`."""
    env = gym.make(ENV_ID, config=agent.config, em_kw=agent.em_kw, cycle=CYCLE,
                   **agent.env_kwargs)
    obs, _ = env.reset(seed=0)
    seen = [obs]
    while True:
        action, _ = agent.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.close()
            return np.array(seen)
        seen.append(obs)


def time_per_call_s(predict, observations: np.ndarray) -> float:
    t0 = time.perf_counter()
    for obs in observations:
        predict(obs)
    return (time.perf_counter() - t0) / len(observations)


#: a fresh process: the import, then one load of the agent file argv[2] by argv[1]
_LOAD = """
import json, sys, time
t0 = time.perf_counter()
import stable_baselines3
from hev_gym.agents.artifact import load_agent, read_metadata
from hev_gym.agents.config import algo_class
t1 = time.perf_counter()
if sys.argv[1] == "load_agent":
    load_agent(sys.argv[2])
else:
    algo_class(read_metadata(sys.argv[2])["algo"]).load(sys.argv[2], device="cpu")
print(json.dumps({"import_s": t1 - t0, "load_s": time.perf_counter() - t1}))
"""


def load_times(runs: int) -> None:
    ways = ("load_agent", "stable-baselines3 load")
    print(f"python {platform.python_version()}, {platform.machine()}; {runs} fresh processes "
          "each way, alternately")
    print("| agent | way | import stable-baselines3 [s], best / median | load [s], best / "
          "median |")
    print("|---|---|---|---|")
    for name in AGENTS:
        times: dict[str, list[dict]] = {w: [] for w in ways}
        for i in range(runs):
            for way in ways if i % 2 == 0 else ways[::-1]:
                out = subprocess.run([sys.executable, "-c", _LOAD, way, str(PRETRAINED / name)],
                                     capture_output=True, text=True, check=True).stdout
                times[way].append(json.loads(out.splitlines()[-1]))
        for way in ways:
            cells = [f"{min(x[k] for x in times[way]):.2f} / "
                     f"{statistics.median(x[k] for x in times[way]):.2f}"
                     for k in ("import_s", "load_s")]
            print(f"| {name} | {way} | {cells[0]} | {cells[1]} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer runs (10 instead of 30; "
                    "--load: 3 instead of 7)")
    ap.add_argument("--load", action="store_true",
                    help="time loading an agent in a fresh process instead")
    args = ap.parse_args()
    if args.load:
        load_times(3 if args.quick else 7)
        return
    runs = 10 if args.quick else 30
    import torch

    print(f"python {platform.python_version()}, {platform.machine()}, torch "
          f"{torch.__version__} on {torch.get_num_threads()} threads; {runs} runs each over "
          f"one {CYCLE} episode's observations, one observation a call")
    print("| agent | observations | SB3 predict [us/call] | SB3 predict, one thread | "
          "Agent.predict | SB3 / Agent (median of adjacent runs) | SB3 one thread / Agent | "
          "same actions |")
    print("|---|---|---|---|---|---|---|---|")
    for name in AGENTS:
        agent = load_agent(PRETRAINED / name)
        observations = episode_observations(agent)

        def sb3(obs, model=agent.model):
            return np.asarray(model.predict(obs, deterministic=True)[0], np.float32)

        def sb3_one_thread(obs):
            with one_torch_thread():
                return sb3(obs)

        def ours(obs, agent=agent):
            return agent.predict(obs, deterministic=True)[0]

        same = all(np.array_equal(sb3(o), ours(o)) and np.array_equal(sb3_one_thread(o), ours(o))
                   for o in observations)
        times: dict[str, list[float]] = {"sb3": [], "sb3_1": [], "ours": []}
        for _ in range(runs):
            for key, predict in (("sb3", sb3), ("sb3_1", sb3_one_thread), ("ours", ours)):
                times[key].append(time_per_call_s(predict, observations))

        def ratio(key: str, times: dict[str, list[float]] = times) -> float:
            return statistics.median(a / b for a, b in zip(times[key], times["ours"],
                                                           strict=True))

        best = {k: f"{1e6 * min(v):.0f}" for k, v in times.items()}
        print(f"| {name} | {len(observations)} | {best['sb3']} | {best['sb3_1']} | "
              f"{best['ours']} | {ratio('sb3'):.2f}x | {ratio('sb3_1'):.2f}x | "
              f"{'yes' if same else 'NO'} |")


if __name__ == "__main__":
    main()
