"""Robustness, second part: nothing lost, nothing absurd, everything bounded.

Each test exercises a class of ``docs/robustness.md``. The helpers of
``tests/test_robustness.py`` are reused.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hev_gym.atomic import MANIFEST, OutputError, atomic_write, output_dir, remove_output
from hev_gym.cli import main
from hev_gym.cycles import CycleError, read_cycle_csv
from hev_gym.errors import ParameterError
from hev_gym.plant.core import load_params
from tests.test_robustness import REPO, TRAIN_ARGS, _small_ppo, listing, one_line_error

USER_TEXT = "my notes, not hev-gym's\n"


def plant(*directories: Path) -> list[Path]:
    """A user's files in each directory: one of a name no command writes, and a PNG."""
    planted = []
    for d in directories:
        d.mkdir(parents=True, exist_ok=True)
        for name in ("NOTES.txt", "my_figure.png"):
            (d / name).write_text(USER_TEXT, encoding="utf-8")
            planted.append(d / name)
    return planted


def intact(planted: list[Path]) -> None:
    for p in planted:
        assert p.read_text(encoding="utf-8") == USER_TEXT, p


# ----------------------------------------------------------- the ownership rules (the API)
def test_atomic_write_never_overwrites_and_remove_output_never_removes_a_users_file(tmp_path):
    user = tmp_path / "report.md"
    user.write_text(USER_TEXT)
    with pytest.raises(OutputError, match=r"refusing to overwrite .*report\.md: hev-gym did "
                                          r"not write it"):
        atomic_write(user, "hev-gym's report")
    assert user.read_text() == USER_TEXT
    assert remove_output(user) is False and user.read_text() == USER_TEXT
    link = tmp_path / "link.md"  # a symlink is the user's too (its target is never touched)
    link.symlink_to(user)
    with pytest.raises(OutputError):
        atomic_write(link, "x")
    assert link.is_symlink() and user.read_text() == USER_TEXT
    # hev-gym's own file: overwritten, then removed, and gone from the manifest
    atomic_write(tmp_path / "summary.md", "s\n")  # (one more: the manifest stays)
    atomic_write(tmp_path / "results.csv", "a\n")
    atomic_write(tmp_path / "results.csv", "b\n")
    assert (tmp_path / "results.csv").read_text() == "b\n"
    assert remove_output(tmp_path / "results.csv") is True
    assert not (tmp_path / "results.csv").exists()
    assert "results.csv" not in (tmp_path / MANIFEST).read_text()
    (tmp_path / "results.csv").write_text(USER_TEXT)  # now a user's file of that name
    with pytest.raises(OutputError):
        atomic_write(tmp_path / "results.csv", "c\n")


@pytest.mark.parametrize("bad", ["file", "under a file", "empty"])
def test_out_that_is_not_a_directory_is_one_clear_line(tmp_path, capsys, bad):
    afile = tmp_path / "afile"
    afile.write_text(USER_TEXT)
    out = {"file": afile, "under a file": afile / "sub", "empty": ""}[bad]
    with pytest.raises(OutputError, match="is empty" if bad == "empty" else "is a file, not a "
                                                                         "directory"):
        output_dir(out)
    one_line_error(capsys, ["reproduce", "appendix-a", "--out", out],
                   "is empty" if bad == "empty" else "not a directory")
    assert afile.read_text() == USER_TEXT


# --------------------------------------------- every command with --out, files planted
def _benchmark_argv(out):
    return ["benchmark", "--quick", "--quiet", "--configs", "C-3", "--controllers", "thesis",
            "--train-cycles", "ECE-15", "--test-cycles", "EUDC", "--out", out]


def test_benchmark_keeps_the_users_files_and_removes_only_its_own_figures(
        tmp_path, capsys, monkeypatch):
    pytest.importorskip("matplotlib")
    import hev_gym.agents.artifact as artifact

    empty = tmp_path / "no-agents"
    empty.mkdir()
    monkeypatch.setattr(artifact, "PRETRAINED", empty)
    monkeypatch.setenv("HEV_GYM_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "paper"
    planted = plant(out, out / "figures")
    # a user's file of the agents' ranking's name: with no agent to rank, kept
    (out / "agent_ranking.json").write_text(USER_TEXT)
    planted.append(out / "agent_ranking.json")
    assert main([str(a) for a in _benchmark_argv(out)]) == 0
    capsys.readouterr()
    intact(planted)
    doc = json.loads((out / "results.json").read_text())
    assert doc["figures"] and all((out / "figures" / f).is_file() for f in doc["figures"])
    # a figure of an earlier run that this run does not draw: hev-gym's, so removed
    atomic_write(out / "figures" / "stale_from_before.png", b"png")
    assert main([str(a) for a in _benchmark_argv(out)]) == 0
    capsys.readouterr()
    assert not (out / "figures" / "stale_from_before.png").exists()
    intact(planted)
    # a user's file where the report goes: refused at once, before any run, and kept
    (out / "report.md").unlink()
    (out / "report.md").write_text(USER_TEXT)
    one_line_error(capsys, _benchmark_argv(out), "refusing to overwrite", "report.md")
    intact([*planted, out / "report.md"])
    assert (out / "results.json").is_file()  # the earlier, complete run is left as it was


def test_benchmark_with_agents_refuses_a_users_ranking_file_before_any_run(tmp_path, capsys,
                                                                           monkeypatch):
    pytest.importorskip("stable_baselines3")
    monkeypatch.setenv("HEV_GYM_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "paper"
    out.mkdir()
    (out / "agent_ranking.json").write_text(USER_TEXT)  # the shipped agents are ranked there
    one_line_error(capsys, _benchmark_argv(out), "refusing to overwrite", "agent_ranking.json")
    intact([out / "agent_ranking.json"])
    assert not (tmp_path / "cache").exists()  # refused before the runs (each caches its DP)
    assert listing(out) == ["agent_ranking.json"]


@pytest.mark.parametrize("study", ["appendix-a", "chapter-7"])
def test_reproduce_keeps_the_users_files(tmp_path, capsys, study):
    extra = ["--hours", "0.5", "--days", "0.05"] if study == "chapter-7" else []
    out = tmp_path / "o"
    planted = plant(out)
    assert main(["reproduce", study, "--out", str(out), *extra]) == 0
    capsys.readouterr()
    intact(planted)
    assert (out / "summary.json").is_file()
    assert main(["reproduce", study, "--out", str(out), *extra]) == 0  # its own: rewritten
    capsys.readouterr()
    (out / "summary.md").unlink()
    (out / "summary.md").write_text(USER_TEXT)
    one_line_error(capsys, ["reproduce", study, "--out", out, *extra], "refusing to overwrite",
                   "summary.md")
    intact([*planted, out / "summary.md"])


def test_train_keeps_the_users_files(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    hp = _small_ppo(tmp_path, checkpoint_every=64, eval_every=10_000)
    out = tmp_path / "run"
    planted = plant(out, out / "checkpoints")
    argv = ["train", "--algo", "ppo", "--timesteps", "128", "--out", out, "--hyperparams", hp,
            *TRAIN_ARGS]
    assert main([str(a) for a in argv]) == 0
    capsys.readouterr()
    intact(planted)
    assert (out / "model.zip").is_file()
    # a user's model.zip in a fresh run directory: refused before training, kept
    other = tmp_path / "other"
    other.mkdir()
    (other / "model.zip").write_text(USER_TEXT)
    one_line_error(capsys, [*argv[:6], other, *argv[7:]], "refusing to overwrite", "model.zip")
    assert (other / "model.zip").read_text() == USER_TEXT
    assert not (other / "run.json").exists()


def test_sweep_keeps_the_users_files_and_refuses_a_users_run_directory(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from hev_gym.experiments import sweep as sw

    out = tmp_path / "S"
    planted = plant(out, out / "cells", out / "runs")
    assert main(["sweep", "appendix-a", "--configs", "C-3", "--out", str(out / "a"),
                 "--quiet"]) == 0
    capsys.readouterr()
    planted += plant(out / "a", out / "a" / "cells")
    assert main(["sweep", "appendix-a", "--configs", "C-3", "--out", str(out / "a"),
                 "--quiet"]) == 0  # resumed: all cells done, results rewritten
    capsys.readouterr()
    intact(planted)

    # a run directory the user made with `hev-gym train` (their notes inside)
    hp = _small_ppo(tmp_path, checkpoint_every=10_000, eval_every=10_000)
    users_run = out / "runs" / "ppo_C-3_16kW_s0"
    assert main(["train", "--algo", "ppo", "--timesteps", "64", "--out", str(users_run),
                 "--hyperparams", str(hp), *TRAIN_ARGS]) == 0
    capsys.readouterr()
    planted += plant(users_run)
    before = {p: p.read_bytes() for p in users_run.rglob("*") if p.is_file()}
    argv = ["sweep", "train", "--seeds", "0", "--timesteps", "64", "--cycles", "THESIS-URBAN",
            "--eval-cycles", "ECE-15", "--hyperparams", hp, "--out", out, "--quiet"]
    one_line_error(capsys, argv, "was not made by this sweep", "ppo_C-3_16kW_s0")
    assert {p: p.read_bytes() for p in users_run.rglob("*") if p.is_file()} == before

    # a run directory of an interrupted sweep with a user's file put into it: refused, kept
    out2 = tmp_path / "S2"
    killed = output_dir(out2 / "runs" / "ppo_C-3_16kW_s0", owner=sw.RUN_DIR_OWNER)
    atomic_write(killed / "run.json", "{}")
    planted += plant(killed)
    one_line_error(capsys, [*argv[:-3], "--out", out2, "--quiet"], "files hev-gym did not write",
                   "NOTES.txt")
    intact(planted)
    assert not (killed / "run.json").exists()  # the sweep's own leftovers are cleared


# ------------------------------------------ user errors at the CLI: one line, status 2
def _descent(tmp_path, grade_percent=-8.0):
    path = tmp_path / "descent.csv"
    rows = "".join(f"{t},{min(50, 2 * t) if t < 190 else 0},{grade_percent}\n" for t in range(200))
    path.write_text("time_s,speed_kmh,grade_percent\n" + rows)
    return path


def _standstill(tmp_path):
    path = tmp_path / "still.csv"
    path.write_text("time_s,speed_kmh\n" + "".join(f"{t},0\n" for t in range(60)))
    return path


EVAL = ["evaluate", "--policy", "rule", "--cycle", "ECE-15", "--no-dp"]
CLI_ERRORS = {
    "SOC below the window": ([*EVAL, "--soc-init", "0.59"], "SOC window [0.6, 1]"),
    "SOC NaN": ([*EVAL, "--soc-init", "nan"], "finite"),
    "SOC -inf": ([*EVAL, "--soc-init", "-inf"], "soc_init"),
    "rating zero": ([*EVAL, "--em-kw", "0"], "--em-kw must be a number"),
    "rating -inf": (["simulate", "--em-kw", "-inf"], "[0.1, 1000] kW"),
    "rating 1e300": (["simulate", "--em-kw", "1e300"], "[0.1, 1000] kW"),
    "EMA 1.5": (["evaluate", "--policy", "constant", "--ema", "1.5", "--gen", "0", "--no-dp"],
                "ema must be in [0, 1]"),
    "not a number": (["simulate", "--ema", "x"], "invalid float value: 'x'"),
    "duration 1e9": ([*EVAL, "--duration-s", "1e9"], "[1, 9999999]"),
    "duration 0.5": ([*EVAL, "--duration-s", "0.5"], "whole number of seconds"),
    "duration too long for DP": (["evaluate", "--policy", "rule", "--duration-s", "1e6"],
                                 "--no-dp"),
    "hours 1e7": (["reproduce", "chapter-7", "--out", "{tmp}/c7", "--hours", "1e7"],
                  "--hours must be a number in (0, 1000]"),
    "days 1e6": (["reproduce", "chapter-7", "--out", "{tmp}/c7", "--days", "1e6"],
                 "--days must be a number in (0, 365]"),
    "hours NaN": (["reproduce", "chapter-7", "--out", "{tmp}/c7", "--hours", "nan"], "--hours"),
    "workers 0": (["sweep", "appendix-a", "--workers", "0", "--out", "{tmp}/s"],
                  "--workers must be"),
    "workers 4096": (["sweep", "appendix-a", "--workers", "4096", "--out", "{tmp}/s"],
                     "--workers must be an integer in [1, "),
    "seeds -1": (["sweep", "train", "--seeds", "-1", "--out", "{tmp}/s"], "--seeds"),
    "seeds not a number": (["sweep", "train", "--seeds", "0,x", "--out", "{tmp}/s"], "'x'"),
    "seeds 2**32": (["sweep", "train", "--seeds", "4294967296", "--out", "{tmp}/s"],
                    "[0, 2147483647]"),
    "empty cycle name": (["simulate", "--cycle", ""], "cycle name is empty"),
    "empty cycle file": (["simulate", "--cycle-file", ""], "--cycle-file is empty"),
    "empty --out": (["reproduce", "appendix-a", "--out", ""], "--out is empty"),
    "agent: a directory": ([*EVAL[:2], "agent:{tmp}", "--no-dp"], "is a directory"),
}


@pytest.mark.parametrize("case", list(CLI_ERRORS))
def test_every_user_error_at_the_cli_is_one_line_and_status_2(tmp_path, capsys, case):
    argv, fragment = CLI_ERRORS[case]
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if argv[0] == "simulate" and "not a number" == case:  # argparse's own error: one line
        with pytest.raises(SystemExit) as exc:
            main(argv)
        err = capsys.readouterr().err
        assert exc.value.code == 2 and len(err.splitlines()) == 1 and fragment in err, err
        return
    one_line_error(capsys, argv, fragment)


def test_train_seed_and_steps_out_of_range_are_one_line(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    base = ["train", "--algo", "ppo", "--out", tmp_path / "r", *TRAIN_ARGS]
    one_line_error(capsys, [*base, "--seed", "4294967296"], "seed", "[0, 2147483647]")
    one_line_error(capsys, [*base, "--seed", "-1"], "seed")
    one_line_error(capsys, [*base, "--timesteps", "0"], "timesteps", "[1, 1000000000]")
    assert not (tmp_path / "r").exists()


def test_pretrained_policy_with_a_soc_outside_the_window_is_one_line(capsys):
    pytest.importorskip("stable_baselines3")
    one_line_error(capsys, ["evaluate", "--policy", "pretrained", "--soc-init", "0.5",
                            "--cycle", "ECE-15", "--no-dp"], "SOC window")


# --------------------------------------------- figures without a value; JSON always valid
def _strict_json(text):
    def no_constant(name):
        raise AssertionError(f"invalid JSON constant {name}")
    return json.loads(text, parse_constant=no_constant)


def test_a_cycle_that_never_moves_gives_valid_json_with_null(tmp_path, capsys):
    still = _standstill(tmp_path)
    for argv in (["evaluate", "--policy", "rule", "--cycle-file", still, "--json"],
                 ["simulate", "--cycle-file", still, "--json"]):
        assert main([str(a) for a in argv]) == 0
        doc = _strict_json(capsys.readouterr().out)
        assert doc["fuel_l_per_100km"] is None and doc["soc_corrected_fuel_l_per_100km"] is None
    assert main(["evaluate", "--policy", "rule", "--cycle-file", str(still)]) == 0
    out = capsys.readouterr().out
    assert "n/a (no distance)" in out and "nan" not in out.lower()


def test_a_descent_has_no_percentage_above_dp_and_a_labelled_negative_figure(tmp_path, capsys):
    descent = _descent(tmp_path)
    assert main(["evaluate", "--policy", "rule", "--cycle-file", str(descent), "--json"]) == 0
    doc = _strict_json(capsys.readouterr().out)
    assert doc["percent_above_dp"] is None and "DP burns no fuel" in doc["dp_note"]
    assert main(["simulate", "--cycle-file", str(descent), "--gen", "1"]) == 0
    out = capsys.readouterr().out
    corrected = float(re.search(r"SOC-corrected (-?[\d.]+) L/100 km", out).group(1))
    assert corrected < 0 and "negative by convention" in out


def test_json_safe_turns_every_non_finite_float_into_null():
    from hev_gym.cli import _json_safe

    doc = {"a": float("nan"), "b": [1.0, float("inf"), {"c": -float("inf")}], "d": "nan", "e": 2}
    assert _json_safe(doc) == {"a": None, "b": [1.0, None, {"c": None}], "d": "nan", "e": 2}


# ------------------------------------------------------------- Ctrl-C and a closed stdout
CTRL_C_AT = {
    "appendix-a": (["reproduce", "appendix-a", "--out", "{out}"],
                   "hev_gym.experiments.appendix_a", "run_sweep", "summary.json"),
    "chapter-7": (["reproduce", "chapter-7", "--out", "{out}", "--hours", "0.5", "--days",
                   "0.05"], "hev_gym.experiments.chapter_7", "mode_schedule_study",
                  "summary.json"),
    "benchmark": (["benchmark", "--quick", "--quiet", "--configs", "C-3", "--controllers",
                   "thesis", "--train-cycles", "ECE-15", "--test-cycles", "EUDC", "--out",
                   "{out}"], "hev_gym.baselines.evaluate", "evaluate", "results.json"),
    "simulate": (["simulate", "--cycle", "ECE-15"], "hev_gym.plant.simulation", "simulate_batch",
                 None),
    "while parsing": (["cycles"], "hev_gym.cli", "build_parser", None),
}


@pytest.mark.parametrize("case", list(CTRL_C_AT))
def test_ctrl_c_anywhere_is_one_line_and_status_130(tmp_path, capsys, monkeypatch, case):
    import importlib

    argv, module, name, marker = CTRL_C_AT[case]
    out = tmp_path / "o"

    def ctrl_c(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(importlib.import_module(module), name, ctrl_c)
    monkeypatch.setenv("HEV_GYM_CACHE", str(tmp_path / "cache"))
    one_line_error(capsys, [a.replace("{out}", str(out)) for a in argv], "interrupted (Ctrl-C)",
                   code=130)
    if marker:
        assert not (out / marker).exists()
        assert not list(out.rglob(".*tmp*"))


def test_a_closed_stdout_is_an_error_not_silence(capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdout", None)
    rc = main(["cycles"])
    err = capsys.readouterr().err
    assert rc == 2 and "standard output is closed" in err and len(err.splitlines()) == 1


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_stdout_is_one_line_and_status_2():
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "hev_gym.cli", "cycles"], stdout=full,
                              stderr=subprocess.PIPE, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == ["hev-gym: error: No space left on device"]


# ------------------------------------------------------------ bounded, regular input files
def _readers(tmp_path):
    """(argv with {f} for the file, the reader's name in messages) for every file option."""
    good_map = tmp_path / "map.csv"
    good_map.write_text("speed_rad_s\\torque_Nm,0,100,200\n80,0.2,0.8,1.5\n400,1.0,3.0,6.0\n")
    good_torque = tmp_path / "torque.csv"
    good_torque.write_text("speed_rad_s,max_torque_Nm\n80,150\n400,200\n")
    return {
        "--params": (["simulate", "--cycle", "ECE-15", "--params", "{f}"], "parameter file"),
        "--config": (["simulate", "--cycle", "ECE-15", "--config", "{f}"], "powertrain file"),
        "--engine-map": (["simulate", "--cycle", "ECE-15", "--engine-map", "{f}",
                          "--engine-max-torque", str(good_torque)], "engine-map CSV"),
        "--engine-max-torque": (["simulate", "--cycle", "ECE-15", "--engine-map",
                                 str(good_map), "--engine-max-torque", "{f}"],
                                "engine-map CSV"),
        "--cycle-file": (["simulate", "--cycle-file", "{f}"], "cycle CSV"),
        "--hyperparams": (["sweep", "train", "--hyperparams", "{f}", "--out",
                           str(tmp_path / "sw")], "hyper-parameter file"),
    }


def _hostile_file(tmp_path, kind, suffix):
    import os

    path = tmp_path / f"hostile{suffix}"
    if kind == "FIFO":
        os.mkfifo(path)
    elif kind == "directory":
        path.mkdir()
    elif kind == "symlink to /dev/zero":
        path.symlink_to("/dev/zero")
    elif kind == "oversized":
        with path.open("wb") as f:
            f.truncate(65 << 20)  # sparse: larger than every reader's limit, no disk used
    return path


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="needs /dev/zero")
@pytest.mark.parametrize("kind", ["FIFO", "directory", "symlink to /dev/zero", "oversized"])
@pytest.mark.parametrize("option", ["--params", "--config", "--engine-map",
                                    "--engine-max-torque", "--cycle-file", "--hyperparams"])
def test_every_file_reader_refuses_non_regular_and_oversized_files(tmp_path, capsys, option,
                                                                   kind):
    argv, what = _readers(tmp_path)[option]
    suffix = ".csv" if "csv" in what.lower() else ".toml"
    path = _hostile_file(tmp_path, kind, suffix)
    expected = {"FIFO": "is a FIFO", "directory": "is a directory",
                "symlink to /dev/zero": "is a device", "oversized": "larger than"}[kind]
    t0 = time.perf_counter()
    line = one_line_error(capsys, [a.replace("{f}", str(path)) for a in argv], expected)
    assert time.perf_counter() - t0 < 30  # refused, not read (a FIFO would hang for ever)
    assert what in line or kind == "oversized" or kind == "directory"


@pytest.mark.parametrize("encoding", ["utf-8-sig", "CR line endings"])
def test_parameter_files_with_a_bom_or_cr_line_endings_are_read(tmp_path, capsys, encoding):
    text = "[vehicle]\ncurb_mass_kg = 1700\n"
    path = tmp_path / "p.toml"
    if encoding == "utf-8-sig":
        path.write_text(text, encoding="utf-8-sig")
    else:
        path.write_bytes(text.replace("\n", "\r").encode())
    params = load_params(path)
    assert params.vehicle.curb_mass_kg == 1700


def test_cr_only_cycle_file_says_so(tmp_path, capsys):
    path = tmp_path / "mac.csv"
    path.write_bytes(b"time_s,speed_kmh\r0,0\r1,5\r2,0\r")
    one_line_error(capsys, ["simulate", "--cycle-file", path], "CR-only line endings")


def test_an_explicit_cycle_file_is_always_a_file_never_a_shipped_name(tmp_path, capsys,
                                                                       monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in ("NEDC", "udds", "ECE-15"):
        (tmp_path / name).write_text("time_s,speed_kmh\n" + "".join(
            f"{t},{min(30, t)}\n" for t in range(61)))
        for arg in (name, f"./{name}"):
            assert main(["simulate", "--cycle-file", arg, "--json"]) == 0
            assert _strict_json(capsys.readouterr().out)["duration_s"] == 60.0
    one_line_error(capsys, ["simulate", "--cycle-file", "WLTC-3B"], "not found")


# ------------------------------------------------------- non-physical input is refused
@pytest.mark.parametrize(("text", "fragment"), [
    ("[control]\nstandstill_speed_mps = 1000\n", "control.standstill_speed_mps = 1000"),
    ("[control]\nstandstill_speed_mps = 5\n", "plausible range [0, 0.1]"),
    ("[control]\ncruise_accel_threshold_mps2 = 50\n", "cruise_accel_threshold_mps2"),
    ("[vehicle]\ncurb_mass_kg = 1e9\n", "curb_mass_kg"),
    ("[vehicle]\nwheel_radius_m = 31.4\n", "wheel_radius_m"),  # cm for m
    ("[vehicle]\ngravity_mps2 = 0.5\n", "gravity_mps2"),
    ("[gearbox]\nupshift_rpm = 1e6\n", "upshift_rpm"),
    ("[gearbox]\nratios = [300.0, 2.0]\n", "gearbox.ratios = 300.0"),
    ("[battery]\ncapacity_j = 1.3\n", "capacity_j"),  # kWh for J
    ("[fuel]\ndensity_g_per_l = 0.835\n", "density_g_per_l"),  # kg/L for g/L
    ("[fuel]\nlhv_j_per_g = 42.9e9\n", "lhv_j_per_g"),
])
def test_parameters_outside_their_plausible_range_are_refused(tmp_path, capsys, text, fragment):
    path = tmp_path / "p.toml"
    path.write_text(text)
    one_line_error(capsys, ["simulate", "--cycle", "ECE-15", "--params", path], fragment,
                   "plausible range")
    with pytest.raises(ParameterError, match="plausible range"):
        load_params(path)


def test_every_plausible_range_holds_the_defaults_and_refuses_beyond_it():
    import dataclasses

    from hev_gym.params import PLAUSIBLE_RANGES
    from hev_gym.plant.core import PlantParams, params_from_mapping

    p = PlantParams()
    seen = set()
    for key, (low, high) in PLAUSIBLE_RANGES.items():
        section, name = key.split(".")
        if section in ("machine", "plant"):
            continue
        default = getattr(getattr(p, section), name)
        values = default if isinstance(default, tuple) else (default,)
        assert all(low <= v <= high for v in values), key
        too_big = high * 10 + 1
        bad = [too_big] * len(values) if isinstance(default, tuple) else too_big
        if section == "gearbox" and name == "ratios":
            bad = [too_big, *default[1:]]
        with pytest.raises(ParameterError, match=re.escape(key)):
            params_from_mapping({section: {name: bad}})
        seen.add(section)
    assert seen == {f.name for f in dataclasses.fields(p)} - {"engine_inertia_kgm2"}


def test_a_powertrain_with_an_absurd_machine_ratio_is_refused(tmp_path, capsys):
    spec = (REPO / "hev_gym" / "configs" / "c-3.toml").read_text()
    path = tmp_path / "mine.toml"
    path.write_text(spec.replace('name = "C-3"', 'name = "MINE"').replace(
        'position = "rear_axle"', 'position = "rear_axle"\nspeed_ratio = 1e300'))
    one_line_error(capsys, ["simulate", "--config", path], "speed_ratio = 1e+300",
                   "plausible range")


def test_a_users_powertrain_named_as_a_built_in_is_refused_unless_it_is_that_one(tmp_path,
                                                                                 capsys):
    spec = (REPO / "hev_gym" / "configs" / "c-3.toml").read_text()
    same, other = tmp_path / "same.toml", tmp_path / "other.toml"
    same.write_text(spec)
    other.write_text(spec.replace('position = "rear_axle"',
                                  'position = "rear_axle"\nspeed_ratio = 2.0'))
    assert main(["simulate", "--cycle", "ECE-15", "--config", str(same)]) == 0
    capsys.readouterr()
    one_line_error(capsys, ["simulate", "--cycle", "ECE-15", "--config", other],
                   "name = 'C-3' is a built-in configuration's")


GOOD_TORQUE = "speed_rad_s,max_torque_Nm\n80,150\n400,200\n"
MAPS = {
    "all zero": ("speed_rad_s\\torque_Nm,0,100,200\n80,0,0,0\n400,0,0,0\n", "every fuel rate is 0"),
    "fuel falls with torque": ("speed_rad_s\\torque_Nm,0,100,200\n80,0.2,0.8,0.5\n"
                               "400,1,3,6\n", "fuel rate falls from 0.8 to 0.5"),
    "rpm under a rad/s header": ("speed_rad_s\\torque_Nm,0,100,200\n800,0.2,0.8,1.5\n"
                                 "4000,1,3,6\n", "is the speed axis in rpm"),
    "torque in Nmm": ("speed_rad_s\\torque_Nm,0,100000,200000\n80,0.2,0.8,1.5\n400,1,3,6\n",
                      "Nm on the header"),
    "fuel in mg/s": ("speed_rad_s\\torque_Nm,0,100,200\n80,200,800,1500\n400,1000,3000,6000\n",
                     "is it in g/s"),
}


@pytest.mark.parametrize("case", list(MAPS))
def test_implausible_engine_maps_are_refused(tmp_path, capsys, case):
    text, fragment = MAPS[case]
    fuel, torque = tmp_path / "map.csv", tmp_path / "torque.csv"
    fuel.write_text(text)
    torque.write_text(GOOD_TORQUE)
    one_line_error(capsys, ["simulate", "--cycle", "ECE-15", "--engine-map", fuel,
                            "--engine-max-torque", torque], fragment)


def test_a_plausible_engine_map_is_accepted(tmp_path, capsys):
    fuel, torque = tmp_path / "map.csv", tmp_path / "torque.csv"
    fuel.write_text("speed_rad_s\\torque_Nm,0,100,200\n80,0.2,0.8,1.5\n400,1.0,3.0,6.0\n")
    torque.write_text(GOOD_TORQUE)
    assert main(["simulate", "--cycle", "ECE-15", "--engine-map", str(fuel),
                 "--engine-max-torque", str(torque), "--json"]) == 0
    assert _strict_json(capsys.readouterr().out)["fuel_g"] > 0


@pytest.mark.parametrize("speed", ["1e300", "1000", "501"])
def test_speeds_beyond_a_road_vehicle_are_refused(tmp_path, capsys, speed):
    from hev_gym.cycles import MAX_SPEED_KMH, Cycle

    path = tmp_path / "fast.csv"
    path.write_text(f"time_s,speed_kmh\n0,0\n1,{speed}\n2,0\n")
    one_line_error(capsys, ["simulate", "--cycle-file", path], "line 3", "<= 500 km/h")
    with pytest.raises(CycleError, match="<= 500 km/h"):
        Cycle("x", np.arange(3.0), [0.0, float(speed) / 3.6, 0.0], np.zeros(3), "test")
    mph = tmp_path / "mph.csv"
    mph.write_text("time_s,speed_mph\n0,0\n1,320\n2,0\n")  # 515 km/h
    one_line_error(capsys, ["simulate", "--cycle-file", mph], "<= 500 km/h")
    ok = Cycle("x", np.arange(3.0), [0.0, MAX_SPEED_KMH / 3.6, 0.0], np.zeros(3), "test")
    assert ok.max_speed_kmh == pytest.approx(MAX_SPEED_KMH)


def test_a_10_hz_noisy_trace_is_averaged_per_second(tmp_path):
    from hev_gym.plant.simulation import simulate

    rng = np.random.default_rng(12)
    t = np.round(np.arange(0, 600.05, 0.1), 1)
    clean = np.where((t > 5) & (t < 595), 40 + 20 * np.sin(t / 30), 0.0)
    noisy = np.maximum(clean + np.where(clean > 0, rng.normal(0, 3, t.size), 0), 0)
    path = tmp_path / "gps.csv"
    path.write_text("time_s,speed_kmh\n" + "".join(f"{a:.1f},{v:.4f}\n"
                                                    for a, v in zip(t, noisy, strict=True)))
    cyc = read_cycle_csv(path)
    assert cyc.n_samples == 601
    # each second is the mean of the trace over that second: the noise averages out
    k = np.arange(7, 594)  # inside the trip (its start and stop are steps of the test data)
    averaged = np.abs(cyc.speed_kmh[k] - np.interp(k, t, clean))
    point = np.abs(np.interp(k, t, noisy) - np.interp(k, t, clean))  # what sampling kept
    assert averaged.std() < 0.5 * point.std() and averaged.max() < 4.5
    # the fuel is that of the same data averaged per second by the user, and well below that
    # of the data point-sampled at 1 Hz (every tenth row), whose noise is all acceleration
    def one_hz(name, values):
        p = tmp_path / name
        p.write_text("time_s,speed_kmh\n" + "".join(f"{a},{v:.4f}\n" for a, v in
                                                     enumerate(values)))
        return simulate("CONV", read_cycle_csv(p))["fuel_g"]

    bins = np.clip(np.round(t), 0, 600).astype(int)
    f_binned = one_hz("binned.csv", np.bincount(bins, noisy) / np.bincount(bins))
    f_point = one_hz("point.csv", noisy[::10])
    f_loaded = simulate("CONV", cyc)["fuel_g"]
    assert abs(f_loaded / f_binned - 1) < 0.02 < f_point / f_loaded - 1
    # distance is kept (the integral of the trace)
    distance_m = np.sum(0.5 * (noisy[1:] + noisy[:-1]) * np.diff(t)) / 3.6
    assert cyc.distance_m == pytest.approx(distance_m, rel=2e-3)


def test_duration_s_is_exact_as_the_envs(capsys):
    for seconds in (300, 195, 100, 1):
        assert main(["evaluate", "--policy", "rule", "--cycle", "ECE-15", "--duration-s",
                     str(seconds), "--no-dp", "--json"]) == 0
        assert _strict_json(capsys.readouterr().out)["duration_s"] == float(seconds)


# ------------------------------------------------- silently ignored or inconsistent input
@pytest.mark.parametrize(("argv", "fragment"), [
    (["--policy", "thesis", "--ema", "0.5"], "--ema and --gen apply to --policy constant"),
    (["--policy", "rule", "--gen", "0.5"], "--ema and --gen apply to --policy constant"),
    (["--policy", "constant", "--ema", "0.5", "--gen", "0", "--table", "urban"],
     "--table applies to --policy thesis"),
    (["--policy", "ecms", "--table", "nedc"], "--table applies to --policy thesis"),
])
def test_options_that_would_be_ignored_are_refused(capsys, argv, fragment):
    one_line_error(capsys, ["evaluate", "--cycle", "ECE-15", "--no-dp", *argv], fragment)


def test_sweep_configs_are_case_insensitive_as_everywhere():
    from hev_gym.experiments import sweep as sw

    a = sw.build_sweep("appendix-a", configs="c-3,p-4")
    b = sw.build_sweep("appendix-a", configs="C-3,P-4")
    assert [c.id for c in a.cells] == [c.id for c in b.cells]


BAD_ACTIONS = {
    "complex": np.array([0.5 + 1j, 0.0]),
    "string": np.array(["0.5", "0.5"]),
    "string list": ["0.5", "0.1"],
    "datetime64": np.array(["2020-01-01", "2020-01-02"], dtype="datetime64[D]"),
    "dict": {"ema": 0.5, "gen": 0.0},
    "bool": np.array([True, False]),
    "ragged": [[0.5], [0.1, 0.2]],
}


@pytest.mark.parametrize("case", list(BAD_ACTIONS))
def test_actions_that_are_not_real_numbers_are_value_errors(case):
    import gymnasium as gym

    env = gym.make("hev_gym/PowerManager-v0", cycle="ECE-15")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="real numbers"):
        env.step(BAD_ACTIONS[case])
    venv = gym.make_vec("hev_gym/PowerManager-v0", num_envs=2,
                        vectorization_mode="vector_entry_point", cycle="ECE-15")
    venv.reset(seed=0)
    bad = BAD_ACTIONS[case]
    with pytest.raises(ValueError, match=r"real numbers|shape"):
        venv.step([bad, bad] if not isinstance(bad, np.ndarray) else np.stack([bad, bad]))


@pytest.mark.parametrize(("name", "value"), [("soc", [2.0]), ("soc", [np.nan]), ("ema", [np.nan]),
                                             ("gen", [-0.1]), ("ema", [1.5])])
def test_plant_step_refuses_values_outside_0_1(name, value):
    from hev_gym.plant.core import Plant
    from hev_gym.plant.powertrain import batch_powertrains

    plant = Plant(batch_powertrains(["C-3"]))
    kw = {"soc": [0.8], "ema": [0.0], "gen": [0.0], name: value}
    with pytest.raises(ParameterError, match=f"{name} must lie in"):
        plant.step(kw["soc"], [0.0], [1.0], kw["ema"], kw["gen"])


def test_simulate_with_a_list_of_ratings_is_a_clear_error():
    from hev_gym.plant.simulation import simulate

    with pytest.raises(ParameterError, match=r"em_kw must be a number in \[0\.1, 1000\] kW"):
        simulate("C-3", "ECE-15", em_kw=[8, 16])


@pytest.mark.parametrize("em_kw", ["16", True, 16 + 0j, None, [16, "8"], [[16], [8, 4]]])
def test_a_rating_that_is_not_a_real_number_is_refused_as_the_env_refuses_it(em_kw):
    """``simulate`` and ``batch_powertrains`` took ``em_kw="16"`` or ``True`` as a number."""
    import gymnasium as gym

    from hev_gym.plant.powertrain import batch_powertrains
    from hev_gym.plant.simulation import simulate

    with pytest.raises(ParameterError, match=r"em_kw must be one number or 2 \(one per "
                                             r"powertrain\) in \[0\.1, 1000\] kW, got"):
        batch_powertrains(["C-3", "P-4"], em_kw)
    if not isinstance(em_kw, list):
        for call in (lambda: simulate("C-3", "ECE-15", em_kw=em_kw),
                     lambda: gym.make("hev_gym/PowerManager-v0", em_kw=em_kw)):
            with pytest.raises(ParameterError, match=r"em_kw must be a number in \[0\.1, "):
                call()


@pytest.mark.parametrize("kw", [1e-300, 0.05, float(np.nextafter(0.1, 0.0))])
def test_a_rating_below_a_machine_files_minimum_is_refused_everywhere(tmp_path, capsys, kw):
    """em_kw has the range of a powertrain file's rated_power_kw: one constant, and one check
    (check_em_kw) behind every entry point that takes a rating."""
    import gymnasium as gym

    from hev_gym.baselines.dp import solve_dp, solve_dp_targets
    from hev_gym.cycles import load_cycle
    from hev_gym.params import EM_KW_RANGE, PLAUSIBLE_RANGES
    from hev_gym.plant.powertrain import (
        MAX_EM_KW,
        MIN_EM_KW,
        batch_powertrains,
        spec_from_mapping,
    )
    from hev_gym.plant.simulation import simulate
    from hev_gym.plant.stepper import CycleStepper

    assert PLAUSIBLE_RANGES["machine.rated_power_kw"] == EM_KW_RANGE == (MIN_EM_KW, MAX_EM_KW)
    message = r"em_kw must be a number in \[0\.1, 1000\] kW"
    calls = {
        "env": lambda: gym.make("hev_gym/PowerManager-v0", config="C-3", em_kw=kw),
        "simulate": lambda: simulate("C-3", "ECE-15", em_kw=kw),
        "batch": lambda: batch_powertrains(["C-3", "P-4"], [16.0, kw]),
        "stepper": lambda: CycleStepper("C-3", kw, [load_cycle("ECE-15")]),
        "dp": lambda: solve_dp("C-3", kw, "ECE-15"),
        "dp targets": lambda: solve_dp_targets("C-3", kw, "ECE-15", 0.8, [0.8]),
    }
    for name, call in calls.items():
        with pytest.raises(ParameterError, match=message):
            call()
            pytest.fail(f"{name} took em_kw={kw!r}")
    with pytest.raises(ParameterError, match=r"rated_power_kw = .* plausible range \[0\.1, 1000\]"):
        spec_from_mapping({"name": "U", "machine": [{"position": "rear_axle",
                                                     "rated_power_kw": kw}]})
    for argv in (["simulate"], ["evaluate", "--policy", "rule", "--no-dp"],
                 ["train", "--algo", "ppo", "--out", tmp_path / "t"],
                 ["benchmark", "--out", tmp_path / "b"],
                 ["sweep", "benchmark", "--out", tmp_path / "s"]):
        one_line_error(capsys, [*argv, "--em-kw", repr(kw)], "must be a number in [0.1, 1000] kW")
    # the minimum is a rating, as in a powertrain file
    assert batch_powertrains(["C-3"], MIN_EM_KW).rated_power_w[0, 0] == 100.0


# ------------------------------------- inputs that would crash, hang or exhaust memory
def test_probe_finds_are_clear_errors(tmp_path, capsys):
    from hev_gym.baselines.evaluate import evaluate
    from hev_gym.cycles import load_cycle
    from hev_gym.plant.simulation import simulate

    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")  # not a RecursionError
    one_line_error(capsys, ["simulate", "--params", deep], "nested too deeply")
    ms = tmp_path / "ms.csv"  # time in milliseconds: read as seconds, a 16 h crawl
    ms.write_text("time_s,speed_kmh\n" + "".join(f"{t * 1000},{min(30, t)}\n" for t in range(60)))
    one_line_error(capsys, ["simulate", "--cycle-file", ms], "not milliseconds")
    with pytest.raises(CycleError, match="more than the 10000000 samples"):
        load_cycle("ECE-15").repeat(10**9)  # not a MemoryError
    with pytest.raises(ParameterError, match="params must be a PlantParams"):
        simulate("C-3", "ECE-15", params="x")  # not an AttributeError
    with pytest.raises(ParameterError, match="policy must be a name"):
        evaluate(None)  # not an AttributeError


def test_a_vector_env_error_message_is_one_line():
    import gymnasium as gym

    venv = gym.make_vec("hev_gym/PowerManager-v0", num_envs=2,
                        vectorization_mode="vector_entry_point", cycle="ECE-15")
    venv.reset(seed=0)
    for bad in (np.full((2, 2), np.nan), np.zeros((2, 2), complex)):
        with pytest.raises(ValueError) as exc:
            venv.step(bad)
        assert "\n" not in str(exc.value)


@pytest.mark.parametrize(("text", "fragment"), [
    ("num_envs = 1000000000\n", "num_envs must be an integer in [1, 4096]"),  # not 26 GiB
    ("[model]\nn_steps = -1\n", "[model] of the hyper-parameters"),  # not SB3's AssertionError
    # not numpy's _ArrayMemoryError (a rollout buffer of 2 TiB)
    ("[model]\nn_steps = 1000000000\n", "[model] n_steps must be at most 1,973,790"),
])
def test_hyperparameters_sb3_would_choke_on_are_one_line(tmp_path, capsys, text, fragment):
    pytest.importorskip("stable_baselines3")
    hp = tmp_path / "hp.toml"
    hp.write_text(text)
    one_line_error(capsys, ["train", "--algo", "ppo", "--timesteps", "64", "--hyperparams", hp,
                            "--out", tmp_path / "r", *TRAIN_ARGS], fragment)
