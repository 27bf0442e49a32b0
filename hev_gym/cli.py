"""The ``hev-gym`` command line. User errors print one line and exit with status 2.

So do operating-system errors on the files a command reads or writes (disk full, permission
denied, a directory where a file should be): one line naming the file, status 2. Every output
file is written to a temporary name and renamed, so such a failure leaves no file that looks
complete (``docs/robustness.md``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports Ctrl-C


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage block): ``hev-gym X: error: ...; see --help``."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _join_negative_numbers(argv: list[str]) -> list[str]:
    """``--em-kw -inf`` / ``--soc-init -1e-3``: argparse takes a value that starts with '-'
    and is not a plain negative number for an option; joined as ``--em-kw=-inf`` it is a
    value (then refused by the option's own range check)."""
    out: list[str] = []
    for tok in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and tok.startswith("-"):
            try:
                float(tok)
            except ValueError:
                pass
            else:
                out[-1] = f"{out[-1]}={tok}"
                continue
        out.append(tok)
    return out


def _user_errors() -> tuple[type[BaseException], ...]:
    from hev_gym.cycles import CycleError
    from hev_gym.errors import HevGymError
    from hev_gym.plant.engine import EngineMapError

    return (HevGymError, CycleError, EngineMapError)


def _json_safe(obj: Any) -> Any:
    """``obj`` with every NaN or infinite float as None: JSON has no NaN (``null`` = no value)."""
    import math

    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def _print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(_json_safe(obj), indent=2, allow_nan=False) + "\n")


def _fmt(value: float | None, spec: str = ".3f", none: str = "n/a") -> str:
    """A figure for a text line; ``n/a`` when it has no value (None or NaN)."""
    import math

    if value is None or not math.isfinite(value):
        return none
    return format(value, spec)


def _negative_note(value: float | None) -> str:
    """The label of a SOC-corrected fuel below zero (a descent that charged the battery)."""
    return (" (negative by convention: the cycle charged the battery by more than the fuel "
            "burnt, and the SOC correction credits that charge as fuel saved)"
            ) if value is not None and value < 0 else ""


def _cmd_cycles(args: argparse.Namespace) -> int:
    from hev_gym.cycles import list_cycles, load_cycle

    infos = [load_cycle(name).info() for name in list_cycles()]
    if args.json:
        _print_json(infos)
        return 0
    print(f"{'name':<16}{'duration_s':>11}{'distance_km':>13}{'max_kmh':>9}  source")
    for i in infos:
        print(
            f"{i['name']:<16}{i['duration_s']:>11.0f}{i['distance_km']:>13.3f}"
            f"{i['max_speed_kmh']:>9.1f}  {i['source']}"
        )
    return 0


def _cmd_configs(args: argparse.Namespace) -> int:
    from hev_gym.plant.powertrain import get_config, list_configs

    rows = []
    for name in list_configs():
        spec = get_config(name)
        rows.append(
            {
                "name": spec.name,
                "description": spec.description,
                "machines": [
                    {"name": m.name, "position": m.position, "role": m.role} for m in spec.machines
                ],
                "regen_axles": list(spec.regen_axles),
                "charges_at_idle": spec.charges_at_idle,
            }
        )
    if args.json:
        _print_json(rows)
        return 0
    for r in rows:
        machines = ", ".join(f"{m['name']}@{m['position']}" for m in r["machines"]) or "none"
        print(f"{r['name']:<6} {machines:<45} {r['description']}")
    return 0


def _plant_options(args: argparse.Namespace):
    """(params, engine) from --params, --battery, --engine-map/--engine-max-torque."""
    from hev_gym.errors import ParameterError
    from hev_gym.params import replace
    from hev_gym.plant.core import PlantParams, load_params
    from hev_gym.plant.engine import MapEngine

    # `is not None`: an empty path is the reader's one-line error, never "no file"
    params = load_params(args.params) if args.params is not None else PlantParams()
    if args.battery:
        params = replace(params, battery=replace(params.battery, model=args.battery))
    engine = None
    if (args.engine_map is None) != (args.engine_max_torque is None):
        raise ParameterError("--engine-map and --engine-max-torque must be given together")
    if args.engine_map is not None:
        engine = MapEngine.from_csv(args.engine_map, args.engine_max_torque)
    return params, engine


def _cycle_arg(args: argparse.Namespace) -> str | Path:
    """--cycle NAME, or --cycle-file PATH: always a file (a Path), never a shipped name."""
    if args.cycle_file is not None:
        from hev_gym.cycles import CycleError

        if not args.cycle_file.strip():
            raise CycleError("--cycle-file is empty; give the path of a CSV file")
        return Path(args.cycle_file)
    return args.cycle


def _cmd_simulate(args: argparse.Namespace) -> int:
    from hev_gym.cycles import load_cycle
    from hev_gym.plant.simulation import simulate

    params, engine = _plant_options(args)
    cycle = load_cycle(_cycle_arg(args))
    result = simulate(
        args.config,
        cycle,
        em_kw=args.em_kw,
        ema=args.ema,
        gen=args.gen,
        soc_init=args.soc_init,
        params=params,
        engine=engine,
    )
    if args.json:
        _print_json(result)
        return 0
    def per_100km(value: float | None) -> str:
        return _fmt(value, none="n/a (no distance)") + (" L/100 km" if value is not None else "")

    corrected = result["soc_corrected_fuel_l_per_100km"]
    print(
        f"{result['config']} on {result['cycle']} ({result['em_kw']:g} kW, EMA {result['ema']:g}, "
        f"GEN {result['gen']:g}): {result['fuel_g']:.1f} g, "
        f"{per_100km(result['fuel_l_per_100km'])}, "
        f"dSOC {result['delta_soc']:+.4f} ({result['delta_soc_percent']:+.2f} %), "
        f"SOC-corrected {per_100km(corrected)}{_negative_note(corrected)}, "
        f"trace missed {result['trace_missed_s']:g} s"
    )
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    import hev_gym.agents  # noqa: F401 (registers the agent policies: agent:PATH.zip, pretrained)
    from hev_gym.baselines.evaluate import evaluate
    from hev_gym.errors import ParameterError

    if args.policy != "constant" and (args.ema is not None or args.gen is not None):
        raise ParameterError(f"--ema and --gen apply to --policy constant only, not "
                             f"{args.policy!r}")  # never silently ignored
    if args.policy != "thesis" and args.table is not None:
        raise ParameterError(f"--table applies to --policy thesis only, not {args.policy!r}")

    result = evaluate(
        args.policy,
        config=args.config,
        em_kw=args.em_kw,
        cycle=_cycle_arg(args),
        soc_init=args.soc_init,
        duration_s=args.duration_s,
        ema=args.ema,
        gen=args.gen,
        table=args.table,
        with_dp=not args.no_dp,
    )
    if args.json:
        _print_json(result)
        return 0
    above = result.get("percent_above_dp")
    corrected = result["soc_corrected_fuel_l_per_100km"]
    print(
        f"{result['policy']} on {result['config']} {result['em_kw']:g} kW, {result['cycle']}: "
        f"{_fmt(corrected, none='n/a (no distance)')} L/100 km SOC-corrected"
        f"{_negative_note(corrected)} "
        f"({_fmt(result['fuel_l_per_100km'])} raw), dSOC {result['delta_soc']:+.4f}, "
        f"charge-sustaining {result['charge_sustaining']}"
        + (f", {above:+.1f} % above DP at the same final SOC" if above is not None else "")
        + (f"; DP: {result['dp_note']}" if result.get("dp_note") else "")
    )
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from hev_gym.errors import require_extra

    require_extra("train", "stable_baselines3", "torch")
    if args.progress:
        require_extra("train", "tqdm", "rich")
    if args.tensorboard:
        require_extra("train", "tensorboard")
    import shlex

    from hev_gym.agents.train import train


    result = train(
        args.algo, config=args.config, em_kw=args.em_kw, cycles=args.cycles,
        timesteps=args.timesteps, seed=args.seed, out=args.out, resume=args.resume,
        hyperparams=args.hyperparams, eval_cycles=args.eval_cycles, progress=args.progress,
        tensorboard=args.tensorboard, command=shlex.join(["hev-gym", *args.argv]),
        log=_log_line,
    )
    print(f"{args.algo} on {args.config} {args.em_kw:g} kW: {result.timesteps} steps in "
          f"{result.wall_time_s:.1f} s -> {result.model_path}")
    for r in result.final_curve:
        print(f"  {r['set']:<5} {r['cycle']:<15} {r['soc_corrected_fuel_l_per_100km']:7.3f} "
              f"L/100 km SOC-corrected, dSOC {r['delta_soc']:+.3f}")
    return 0


def _log_line(line: str) -> None:
    """Progress of a long command: one line on stderr, at once."""
    sys.stderr.write(line + "\n")
    sys.stderr.flush()


def _cmd_benchmark(args: argparse.Namespace) -> int:
    import shlex

    from hev_gym.experiments.benchmark import run_benchmark

    result = run_benchmark(
        args.out, quick=args.quick, configs=args.configs, em_kw=args.em_kw,
        agents_dir=args.agents, train_cycles=args.train_cycles, test_cycles=args.test_cycles,
        controllers=args.controllers, command=shlex.join(["hev-gym", *args.argv]),
        log=None if args.quiet else _log_line, workers=args.workers,
    )
    counts: dict[str, int] = {}
    for c in result.checks:
        counts[c["status"]] = counts.get(c["status"], 0) + 1
    checks = ", ".join(f"{n} {s}" for s, n in sorted(counts.items())) or "none"
    print(f"benchmark: {result.n_agents} agent(s), {len(result.summaries)} set summaries, "
          f"target checks {checks}, {result.run_time_s:.0f} s -> {result.out / 'report.md'}, "
          f"{result.out / 'report.html'}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from hev_gym.errors import ParameterError

    out = Path(args.out)
    if args.study == "chapter-7":
        from hev_gym.experiments import chapter_7

        summary = chapter_7.reproduce(
            out,
            hours=chapter_7.HOURS if args.hours is None else args.hours,
            days=chapter_7.DAYS if args.days is None else args.days,
        )
    else:
        if args.hours is not None or args.days is not None:
            raise ParameterError("--hours and --days apply to chapter-7 only")
        from hev_gym.experiments import appendix_a

        summary = appendix_a.reproduce(out)
    print(summary)
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from hev_gym.experiments.sweep import build_sweep, run_sweep


    sweep = build_sweep(
        args.name, configs=args.configs, quick=args.quick or None, em_kw=args.em_kw,
        train_cycles=args.train_cycles, test_cycles=args.test_cycles,
        controllers=args.controllers, with_dp=False if args.no_dp else None, algo=args.algo,
        seeds=args.seeds, timesteps=args.timesteps, cycles=args.cycles,
        eval_cycles=args.eval_cycles, hyperparams=args.hyperparams,
    )
    result = run_sweep(sweep, args.out, backend=args.backend, workers=args.workers,
                       address=args.address, log=None if args.quiet else _log_line)
    print(f"sweep {result.name}: {result.cells} cells ({len(result.computed)} computed, "
          f"{len(result.skipped)} already done), {result.wall_time_s:.1f} s "
          f"({args.backend}) -> {result.out / 'results.csv'}, {result.out / 'results.json'}")
    return 0


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand. Only ``evaluate``'s help names the policies, which takes
    importing the baselines: that happens for ``command`` ``"evaluate"`` or None (any), so
    another command loads only what it runs."""
    parser = _Parser(
        prog="hev-gym",
        description="Quasi-static HEV plant, driving cycles and the thesis' studies.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    parser.subcommands = sub.choices  # (their parsers, for an error in one's arguments)

    p = sub.add_parser("cycles", help="list the shipped driving cycles")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.set_defaults(func=_cmd_cycles)

    p = sub.add_parser("configs", help="list the built-in powertrain configurations")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p.set_defaults(func=_cmd_configs)

    p = sub.add_parser("simulate", help="one vehicle over one cycle with constant (EMA, GEN)")
    p.add_argument("--config", default="C-3", help="configuration name or .toml file (C-3)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--cycle", default="NEDC", help="shipped cycle name (NEDC)")
    src.add_argument(
        "--cycle-file", help="a CSV cycle file (time_s + speed_kmh|speed_mps|speed_mph)"
    )
    p.add_argument("--em-kw", type=float, default=16.0, help="machine rating [kW] (16)")
    p.add_argument("--ema", type=float, default=0.0, help="electric-motor assistance 0-1 (0)")
    p.add_argument("--gen", type=float, default=0.0, help="generation rate 0-1 (0)")
    p.add_argument("--soc-init", type=float, default=0.8, help="initial SOC 0.6-1.0 (0.8)")
    p.add_argument("--params", help="TOML file of plant parameter overrides")
    p.add_argument("--battery", choices=("ideal", "rint"), help="battery model (ideal)")
    p.add_argument("--engine-map", help="measured fuel map CSV [g/s] (speed x torque)")
    p.add_argument("--engine-max-torque", help="full-load curve CSV for --engine-map")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_simulate)

    if command in (None, "evaluate"):
        from hev_gym.baselines.evaluate import POLICIES

        baselines = ", ".join(POLICIES)
    else:
        baselines = "a baseline"
    p = sub.add_parser("evaluate", help="one policy on one configuration and cycle, vs DP")
    p.add_argument("--policy", required=True, metavar="NAME",
                   help=f"{baselines}, pretrained (the benchmark's best shipped "
                        "agent for the powertrain), or "
                        "agent:PATH.zip (an agent of `hev-gym train`)")
    p.add_argument("--config", default="C-3", help="configuration name or .toml file (C-3)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--cycle", default="NEDC", help="shipped cycle name (NEDC)")
    src.add_argument("--cycle-file", help="a CSV cycle file")
    p.add_argument("--em-kw", type=float, default=16.0, help="machine rating [kW] (16)")
    p.add_argument("--soc-init", type=float, default=0.8, help="initial SOC (0.8)")
    p.add_argument("--duration-s", type=float, help="episode length: the cycle repeated")
    p.add_argument("--ema", type=float, help="EMA of --policy constant")
    p.add_argument("--gen", type=float, help="GEN of --policy constant")
    p.add_argument("--table", choices=("urban", "highway", "nedc"),
                   help="the thesis table (--policy thesis; default by cycle)")
    p.add_argument("--no-dp", action="store_true", help="skip the DP reference")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("train", help="train an RL power manager (the [train] extra)")
    p.add_argument("--algo", required=True, choices=("ppo", "sac", "td3", "dqn"))
    p.add_argument("--config", default="C-3", help="configuration name (C-3)")
    p.add_argument("--em-kw", type=float, default=16.0, help="machine rating [kW] (16)")
    p.add_argument("--cycles", default="train",
                   help="training cycles: a set (train, test), or cycle names and paths of cycle "
                   "CSV files, comma-separated (train)")
    p.add_argument("--eval-cycles", default="test",
                   help="held-out cycles of the learning curve: a set, names or CSV files (test)")
    p.add_argument("--timesteps", type=int, default=1_000_000,
                   help="env steps in all, counting those before a --resume, rounded up "
                        "to whole rollouts: num_envs x n_steps for PPO, num_envs x train_freq "
                        "for SAC, TD3, DQN (1000000)")
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its latest checkpoint, or from its "
                        "finished model.zip if that is newer")
    p.add_argument("--hyperparams", help="TOML file over the shipped hyper-parameters")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar")
    p.add_argument("--no-tensorboard", dest="tensorboard", action="store_false",
                   help="no TensorBoard log")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("benchmark", help="agents vs the baselines and DP on the benchmark "
                                         "cycles; writes a Markdown and an HTML report")
    p.add_argument("--quick", action="store_true",
                   help="one train and one test cycle, the agents' lowest seed (minutes)")
    p.add_argument("--out", default="results/benchmark",
                   help="report directory (results/benchmark)")
    p.add_argument("--configs", default="C-3,P-4", help="configurations, comma-separated "
                                                        "(C-3,P-4)")
    p.add_argument("--em-kw", type=float, default=16.0, help="machine rating [kW] (16)")
    p.add_argument("--agents", metavar="DIR", help="benchmark the agents in DIR or its track "
                   "directories DIR/ema_gen/, DIR/power_split/ "
                   "(<config>_<kW>kW_s<seed>.zip) instead of the shipped ones")
    p.add_argument("--train-cycles", help="replace the train set (a set name, or cycle names "
                   "and CSV files)")
    p.add_argument("--test-cycles", help="replace the test set (a set name, or cycle names and "
                   "CSV files)")
    p.add_argument("--controllers", help="baselines to run, comma-separated (all: thesis, "
                   "thesis-auto, rule, bcs, ecms, aecms, ecms-split, aecms-split, aecms-split-cs, "
                   "dp)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--workers", type=int, default=None,
                   help="processes the runs are spread over (one per core; 1: in this "
                        "process, one after another; at most 4 per core)")
    p.set_defaults(func=_cmd_benchmark)

    p = sub.add_parser("reproduce", help="reproduce a study of the thesis")
    p.add_argument("study", choices=("appendix-a", "chapter-7"), help="which study")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--hours", type=float,
                   help="chapter-7: hours of urban and highway driving (8)")
    p.add_argument("--days", type=float,
                   help="chapter-7: days of continuous NEDC driving (90, three months)")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("sweep", help="run a named sweep cell by cell, locally or on Ray; "
                                     "resumable (docs/sweeps.md)")
    p.add_argument("name", choices=("appendix-a", "benchmark", "train"), help="which sweep")
    p.add_argument("--out", required=True, help="sweep directory (run again to resume)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local processes, or Ray (the [distributed] extra) (local)")
    p.add_argument("--address", help="ray: the cluster to join (default: a local instance)")
    p.add_argument("--workers", type=int, default=1,
                   help="local: processes; ray: CPUs of the local instance (1; at most 4 "
                        "per core here)")
    p.add_argument("--configs", help="appendix-a: hybrids (all); benchmark: configurations "
                                     "(C-3,P-4); train: configurations (C-3)")
    p.add_argument("--em-kw", type=float, help="benchmark, train: machine rating [kW] (16)")
    p.add_argument("--quick", action="store_true",
                   help="benchmark: one train and one test cycle")
    p.add_argument("--train-cycles", help="benchmark: replace the train set")
    p.add_argument("--test-cycles", help="benchmark: replace the test set")
    p.add_argument("--controllers", help="benchmark: baselines, comma-separated (all)")
    p.add_argument("--no-dp", action="store_true",
                   help="benchmark: skip the DP reference of each run")
    p.add_argument("--algo", choices=("ppo", "sac", "td3", "dqn"), help="train: (ppo)")
    p.add_argument("--seeds", help="train: seeds, comma-separated (0,1,2)")
    p.add_argument("--timesteps", type=int, help="train: env steps per run, rounded up to "
                   "whole rollouts as `hev-gym train` rounds them (16384)")
    p.add_argument("--cycles", help="train: training cycles (train)")
    p.add_argument("--eval-cycles", help="train: learning-curve cycles (test)")
    p.add_argument("--hyperparams", help="train: TOML file over the shipped hyper-parameters")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=_cmd_sweep)
    return parser


def _error(message: object, code: int = EXIT_USER_ERROR) -> int:
    """Print ``hev-gym: error: <message>`` as one line on stderr; return ``code``."""
    text = " ".join(str(message).split()) or type(message).__name__
    try:
        sys.stderr.write(f"hev-gym: error: {text}\n")
        sys.stderr.flush()
    except (OSError, AttributeError):  # stderr closed too: the status still says it
        pass
    return code


def _stdout_gone() -> None:
    """After a broken pipe: point stdout at /dev/null, so Python's exit flush is quiet."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, AttributeError, ValueError):
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """The ``hev-gym`` command. User errors: one line on stderr, status 2; Ctrl-C: one line,
    status 130; a closed stdout: refused (status 2) before anything runs."""
    try:
        return _main(argv)
    except KeyboardInterrupt:  # anywhere: while importing, parsing or running
        return _error("interrupted (Ctrl-C); every file written so far is complete, and no "
                      "completion marker says this run finished — run the command again",
                      EXIT_INTERRUPTED)


def _main(argv: Sequence[str] | None) -> int:
    raw = list(sys.argv[1:] if argv is None else argv)
    # ("": no subcommand named, so only the top-level help can be printed, which names none
    # of the policies)
    parser = build_parser(next((a for a in raw if not a.startswith("-")), ""))
    args, extra = parser.parse_known_args(_join_negative_numbers(raw))
    if extra:  # the subcommand's own usage error, which points at its --help
        from hev_gym.errors import shorten

        parser.subcommands[args.command].error(
            f"unrecognized arguments: {shorten(' '.join(extra))}")
    args.argv = raw  # recorded by `train`
    if sys.stdout is None or getattr(sys.stdout, "closed", False):
        return _error("standard output is closed, so the result could not be printed; "
                      "redirect it to a file or to /dev/null instead of closing it")
    try:
        if getattr(args, "em_kw", None) is not None:  # (refused naming the option, as typed)
            from hev_gym.plant.powertrain import check_em_kw

            check_em_kw("--em-kw", args.em_kw)
        if getattr(args, "out", None) is not None:
            from hev_gym.atomic import output_dir

            if not args.out.strip():
                output_dir(args.out)  # refuses, with the one line of every --out
        rc = int(args.func(args) or 0)
        sys.stdout.flush()  # a full disk or closed pipe behind stdout is an error, not silence
        return rc
    except _user_errors() as exc:
        return _error(exc, int(getattr(exc, "exit_code", EXIT_USER_ERROR)))
    except BrokenPipeError:  # e.g. piped into `head`: the reader has what it wanted
        _stdout_gone()
        return 0
    except OSError as exc:  # disk full, permission denied, ...: the file and the reason
        where = f" ({exc.filename})" if exc.filename else ""
        return _error(f"{exc.strerror or exc}{where}")
    except ValueError as exc:  # a value refused by numpy, gymnasium or the env's own checks
        return _error(exc)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
