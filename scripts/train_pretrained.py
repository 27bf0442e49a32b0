"""Train the shipped agents and install them in ``agents/pretrained/<track>/``.

    python scripts/train_pretrained.py --out runs/pretrained [--configs C-3,P-4] [--seeds 0,1,2]
        [--timesteps N] [--algo ppo] [--hyperparams FILE] [--jobs 2] [--install]

Each agent is one ``hev-gym train`` run (the exact command and the commit are recorded in the
agent file and in ``agents/pretrained/MANIFEST.md``); ``--install`` copies each finished
run's ``model.zip`` to ``agents/pretrained/<track>/<config>_<kW>kW_s<seed>.zip`` (the track of
the agent's ``action_type``: ``ema_gen`` or ``power_split``) and its learning curve beside it,
and rewrites that track's ``MANIFEST.md``. Then run the full benchmark on the shipped agents
and copy its ``agent_ranking.json`` to ``agents/pretrained/ranking.json``: ``hev-gym evaluate
--policy pretrained`` takes the agent it ranks first (docs/benchmark.md). Run it from a clean
checkout so that the recorded commit is exact (a dirty tree is recorded as ``<sha>+dirty``).
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "agents" / "pretrained"


def command(algo: str, config: str, em_kw: float, seed: int, timesteps: int,
            out: Path, hyperparams: str | None = None) -> list[str]:
    cmd = ["hev-gym", "train", "--algo", algo, "--config", config, "--em-kw", f"{em_kw:g}",
           "--cycles", "train", "--eval-cycles", "test", "--timesteps", str(timesteps),
           "--seed", str(seed), "--out", str(out), "--no-progress"]
    if hyperparams:
        cmd += ["--hyperparams", hyperparams]
    return cmd


def portable(command: str) -> str:
    """``command`` with its ``--out`` directory as ``<out>/NAME``: the machine's own path
    stays in the agent file, not in the repository's manifest."""
    args = shlex.split(command)
    for i, a in enumerate(args[:-1]):
        if a == "--out":
            args[i + 1] = f"<out>/{Path(args[i + 1]).name}"
    return shlex.join(args)


def manifest(rows: list[dict]) -> str:
    lines = [
        "# Pretrained agents: one track",
        "",
        "Written by `scripts/train_pretrained.py --install`. Each agent file also holds its",
        "command, commit, hyper-parameters and versions (`hev_gym_agent.json` inside the zip).",
        "`<out>`: the directory the runs were written to (the script's `--out`).",
        "",
        "| file | algo | config | kW | seed | steps | train wall time [s] | commit | command |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| `{r['file']}` | {r['algo']} | {r['config']} | {r['em_kw']:g} | {r['seed']} | "
            f"{r['timesteps']} | {r['wall_time_s']:.0f} | `{r['commit']}` | "
            f"`{portable(r['command'])}` |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/pretrained")
    ap.add_argument("--configs", default="C-3,P-4")
    ap.add_argument("--em-kw", type=float, default=16.0)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--timesteps", type=int, default=2_000_000)
    ap.add_argument("--algo", default="ppo")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--hyperparams", default=None,
                    help="a training configuration over the algorithm's shipped one, e.g. "
                         "agents/hyperparams/ppo-equivalence-factor.toml")
    ap.add_argument("--install", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    runs = [(c, int(s)) for c in args.configs.split(",") for s in args.seeds.split(",")]

    def one(run: tuple[str, int]) -> dict:
        config, seed = run
        d = out / f"{config}_{args.em_kw:g}kW_s{seed}"
        cmd = command(args.algo, config, args.em_kw, seed, args.timesteps, d, args.hyperparams)
        meta = None
        if (d / "run.json").exists():
            meta = json.loads((d / "run.json").read_text(encoding="utf-8"))
            if not (meta.get("completed") and meta["timesteps_done"] >= args.timesteps):
                cmd.append("--resume")  # finish a run that was interrupted
                meta = None
        if meta is None:  # (a completed run is installed as it is: its record stays its own)
            subprocess.run(cmd, check=True)
            meta = json.loads((d / "run.json").read_text(encoding="utf-8"))
        return {"dir": d, "config": config, "seed": seed, "algo": args.algo,
                "em_kw": args.em_kw, "timesteps": meta["timesteps_done"],
                "wall_time_s": meta.get("train_wall_time_s", meta.get("wall_time_s", 0.0)),
                "commit": meta["commit"],
                "command": meta["command"]}

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        rows = list(pool.map(one, runs))
    if args.install:
        from hev_gym.agents.artifact import agent_track, read_metadata

        by_track: dict[str, list[dict]] = {}
        for r in rows:
            track = agent_track(read_metadata(r["dir"] / "model.zip"))
            dest = PRETRAINED / track
            dest.mkdir(parents=True, exist_ok=True)
            stem = f"{r['config']}_{r['em_kw']:g}kW_s{r['seed']}"
            shutil.copyfile(r["dir"] / "model.zip", dest / f"{stem}.zip")
            shutil.copyfile(r["dir"] / "learning_curve.csv", dest / f"{stem}.curve.csv")
            r["file"] = f"{stem}.zip"
            by_track.setdefault(track, []).append(r)
        for track, track_rows in by_track.items():
            (PRETRAINED / track / "MANIFEST.md").write_text(manifest(track_rows),
                                                            encoding="utf-8")
    for r in rows:
        print(r["config"], r["seed"], r["timesteps"], r["commit"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
