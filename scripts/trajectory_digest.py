"""Bit-exact digests of env trajectories, to check that a speed-up changed nothing.

Steps the single env and the native vector env with random actions (some outside [0, 1], so
clipping is exercised) over several configurations, cycles and options, and hashes every
observation, reward, termination, truncation and info (keys, dtypes, shapes and bytes).

    python scripts/trajectory_digest.py --write ref.json   # before a change
    python scripts/trajectory_digest.py --check ref.json   # after it: every case must match
"""

from __future__ import annotations

import argparse
import hashlib
import json
import struct
import sys

import gymnasium as gym
import numpy as np

import hev_gym  # noqa: F401  (registers the id)

ENV_ID = "hev_gym/PowerManager-v0"

CASES: dict[str, dict] = {
    "default C-3 NEDC": {"config": "C-3", "em_kw": 16.0, "cycle": "NEDC"},
    "P-2 urban bk preview": {"config": "P-2", "cycle": "THESIS-URBAN", "book_keeper": True,
                             "preview_s": 5},
    "SP-1 two cycles soc range": {"config": "SP-1", "cycle": ["ECE-15", "THESIS-URBAN"],
                                  "soc_init": (0.62, 0.98)},
    "P-4 merit block decision": {"config": "P-4", "cycle": ["UDDS", "ECE-15"],
                                 "reward": "thesis-merit", "window_mode": "block",
                                 "fuel_window_s": 30, "book_keeper": True, "duration_s": 333,
                                 "decision_interval_s": 10},
    "C-1 soc limit": {"config": "C-1", "soc_init": (0.6, 0.64),
                      "terminate_on_soc_limit": True, "cycle": ["US06", "ECE-15"]},
    "conv WLTC": {"config": "CONV", "cycle": "WLTC-3B", "book_keeper": True},
    "P-1 rint repetitions": {"config": "P-1", "cycle": "ECE-15", "repetitions": 3,
                             "params": {"battery": {"model": "rint"}}, "preview_s": 3},
    "SP-3 hwfet weights decision": {"config": "SP-3", "em_kw": 30.0, "cycle": "HWFET",
                                    "reward_weights": {"soc": 50.0}, "decision_interval_s": 3,
                                    "soc_target": 0.7},
    "C-2 ftp75 bk exp": {"config": "C-2", "cycle": "FTP-75", "book_keeper": True,
                         "fuel_window_s": 120.0},
    "P-3 us06 soc low": {"config": "P-3", "cycle": "US06", "soc_init": 0.6,
                         "terminate_on_soc_limit": True, "em_kw": 40.0},
}


def _feed(h, x) -> None:
    if isinstance(x, dict):
        h.update(b"{")
        for k in sorted(x):
            h.update(str(k).encode())
            _feed(h, x[k])
        h.update(b"}")
    elif isinstance(x, (list, tuple)):
        h.update(b"[")
        for v in x:
            _feed(h, v)
        h.update(b"]")
    elif isinstance(x, np.ndarray):
        h.update(f"{x.dtype.str}{x.shape}".encode())
        if x.dtype == object:
            _feed(h, x.tolist())
        else:
            h.update(np.ascontiguousarray(x).tobytes())
    elif isinstance(x, (bool, np.bool_)):
        h.update(b"T" if x else b"F")
    elif isinstance(x, (int, np.integer)):
        h.update(f"i{type(x).__name__}{int(x)}".encode())
    elif isinstance(x, (float, np.floating)):
        h.update(f"f{type(x).__name__}".encode() + struct.pack("<d", float(x)))
    elif x is None:
        h.update(b"N")
    elif isinstance(x, str):
        h.update(b"s" + x.encode())
    else:
        raise TypeError(f"cannot hash {type(x)}")


def single_digest(kw: dict, steps: int, seed: int) -> str:
    env = gym.make(ENV_ID, **kw)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    _feed(h, env.reset(seed=seed))
    for i in range(steps):
        a = rng.uniform(-0.15, 1.15, 2).astype(np.float32)
        if i % 97 == 5:  # plain lists and float64 arrays are actions too
            a = a.tolist() if i % 2 else a.astype(np.float64)
        out = env.step(a)
        _feed(h, out)
        if out[2] or out[3]:
            _feed(h, env.reset())
    env.close()
    return h.hexdigest()


def vector_digest(kw: dict, num_envs: int, steps: int, seed: int) -> str:
    envs = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **kw)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    _feed(h, envs.reset(seed=seed))
    for i in range(steps):
        a = rng.uniform(-0.15, 1.15, (num_envs, 2)).astype(np.float32)
        if i % 3:  # most steps inside [0, 1] (the fast path)
            a = np.clip(a, 0.0, 1.0)
        _feed(h, envs.step(a))
    envs.close()
    return h.hexdigest()


def digests(steps: int) -> dict[str, str]:
    out = {}
    for k, (name, kw) in enumerate(CASES.items()):
        out[f"single {name}"] = single_digest(kw, steps, seed=k)
        out[f"vector {name}"] = vector_digest(kw, 5, max(steps // 4, 50), seed=100 + k)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", help="write the digests to this JSON file")
    group.add_argument("--check", help="compare with the digests in this JSON file")
    parser.add_argument("--steps", type=int, default=3000, help="single-env steps per case")
    args = parser.parse_args(argv)
    if args.write:
        got = digests(args.steps)
        with open(args.write, "w") as f:
            json.dump({"steps": args.steps, "digests": got}, f, indent=1)
            f.write("\n")
        print(f"wrote {len(got)} digests")
        return 0
    with open(args.check) as f:
        ref = json.load(f)
    got = digests(ref["steps"])
    bad = [k for k in ref["digests"] if ref["digests"][k] != got.get(k)]
    for k in ref["digests"]:
        print(("OK  " if k not in bad else "DIFF") + f" {k}")
    print("all identical" if not bad else f"{len(bad)} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
