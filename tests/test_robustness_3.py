"""Robustness, third pass: each test covers a class of hostile input (docs/robustness.md
names the test of each row)."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

import hev_gym
from hev_gym.cli import main
from hev_gym.cycles import CycleError, load_cycle
from hev_gym.errors import ConfigError, HevGymError, ParameterError
from hev_gym.plant.powertrain import get_config
from tests.test_engine import MAP_TEXT as ENGINE_MAP_TEXT
from tests.test_robustness import listing

HERE = Path(__file__).resolve().parent
SHIPPED_AGENT = HERE.parent / "agents" / "pretrained" / "ema_gen" / "C-3_16kW_s0.zip"

MAP_TEXT = ENGINE_MAP_TEXT.split("\n", 1)[1]  # the ADVISOR excerpt without its comment line
TRQ_TEXT = (
    "speed_rad_s,max_torque_Nm,closed_throttle_torque_Nm\n"
    "94.2478,100,-20\n"
    "209.44,150,-50\n"
    "314.159,140,-90\n"
    "418.879,120,-130\n"
)


def _one_line_error(capsys, argv: list[str], *needles: str) -> str:
    """Run the CLI; it must exit 2 with one stderr line holding every needle."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


# ------------------------------------------------------------------ empty option values
@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["simulate", "--cycle", "THESIS-URBAN", "--params", ""], "parameter file name is empty"),
        (["simulate", "--cycle", "THESIS-URBAN", "--engine-map", "", "--engine-max-torque", ""],
         "engine-map CSV name is empty"),
        (["benchmark", "--quick", "--train-cycles", ""], "no cycles given"),
        (["benchmark", "--quick", "--test-cycles", ""], "no cycles given"),
        (["benchmark", "--quick", "--agents", ""], "--agents is empty"),
        (["sweep", "appendix-a", "--backend", "ray", "--address", ""], "--address is empty"),
    ],
    ids=["params", "engine-map", "train-cycles", "test-cycles", "agents", "address"],
)
def test_an_empty_option_value_is_an_error_not_the_default(capsys, tmp_path, argv, needle):
    """An empty value is never "not given": `--params ""` is not the default parameters,
    `--train-cycles ""` not the default set, `--agents ""` not the working directory."""
    if argv[0] in ("benchmark", "sweep"):
        argv = [*argv, "--out", str(tmp_path / "out")]
    t0 = time.perf_counter()
    _one_line_error(capsys, argv, needle)
    assert time.perf_counter() - t0 < 60  # refused before anything runs


# ------------------------------------------------------------------ sweeps
def test_a_sweep_removes_only_its_own_unfinished_cell_files(tmp_path):
    """A resumed sweep cleans up a killed process's temporary cell files, and only those: a
    user's file that merely looks temporary (`.x.tmp-1`) survives."""
    from hev_gym.atomic import temporary_name
    from hev_gym.experiments.sweep import build_sweep, run_sweep

    sweep = build_sweep("appendix-a", configs="C-3")
    cells = tmp_path / "cells"
    cells.mkdir()
    mine = cells / ".x.tmp-1"
    mine.write_text("the user's\n")
    also_mine = cells / f".{sweep.cells[0].id}.json.tmp-notapid"
    also_mine.write_text("the user's too\n")
    stale = temporary_name(cells / f"{sweep.cells[0].id}.json").with_name(
        f".{sweep.cells[0].id}.json.tmp-999999")
    stale.write_text("{half written")
    run_sweep(sweep, tmp_path)
    assert mine.read_text() == "the user's\n"
    assert also_mine.read_text() == "the user's too\n"
    assert not stale.exists()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens once closed


def test_an_unreachable_ray_address_is_refused_at_once(tmp_path):
    """`--address HOST:PORT` where no cluster listens: one line within seconds, not minutes of
    `ray.init` retries."""
    from hev_gym.experiments.sweep import build_sweep, run_sweep

    address = f"127.0.0.1:{_closed_port()}"
    t0 = time.perf_counter()
    with pytest.raises(ParameterError, match=f"--address {address}: no Ray cluster answers"):
        run_sweep(build_sweep("appendix-a", configs="C-3"), tmp_path, backend="ray",
                  address=address)
    assert time.perf_counter() - t0 < 15


# ------------------------------------------------------------------ engine maps
@pytest.mark.parametrize(
    ("curve", "needle"),
    [
        (TRQ_TEXT.replace("150,-50", "1e9,-50"), "torque 1e+09 Nm in the full-load curve"),
        (TRQ_TEXT.replace("-130", "-1e7"), "torque 1e+07 Nm in the full-load curve"),
        (TRQ_TEXT.replace("418.879,", "4000,"), "is the speed in rpm?"),
    ],
    ids=["max torque", "drag torque", "speed in rpm"],
)
def test_a_full_load_curve_beyond_a_road_engine_is_refused(tmp_path, curve, needle):
    """The fuel map's plausibility bounds hold for its full-load curve too (a 1e9 N·m engine is
    refused, not simulated)."""
    from hev_gym.plant.engine import EngineMapError, MapEngine

    (tmp_path / "map.csv").write_text(MAP_TEXT)
    (tmp_path / "trq.csv").write_text(curve)
    with pytest.raises(EngineMapError, match=needle.replace("+", r"\+").replace("?", r"\?")):
        MapEngine.from_csv(tmp_path / "map.csv", tmp_path / "trq.csv")


# ------------------------------------------------------------------ hyper-parameters
@pytest.mark.parametrize(
    ("net_arch", "needle"),
    [
        ([1_000_000, 1_000_000], "more than the 40,000,000"),
        ({"pi": [64], "vf": [100_000, 100_000]}, "more than the 40,000,000"),
        ([64, "x"], "must be a list of layer widths"),
        ([0], "must be a list of layer widths"),
    ],
    ids=["huge", "huge value net", "not a width", "zero"],
)
def test_a_network_that_cannot_be_allocated_is_refused(tmp_path, net_arch, needle):
    """`net_arch = [1e6, 1e6]` made torch try 4 TB and print its traceback."""
    pytest.importorskip("stable_baselines3")
    from hev_gym.agents.config import load_train_config

    (tmp_path / "hp.toml").write_text(
        "[model.policy_kwargs]\nnet_arch = " + json.dumps(net_arch).replace(":", " =")
        .replace('{"pi" =', "{pi =").replace(', "vf" =', ", vf =") + "\n")
    with pytest.raises(ParameterError, match=needle):
        load_train_config("ppo", tmp_path / "hp.toml")


# ------------------------------------------------------------------ agent files
def _rezipped(path: Path, meta: bytes) -> Path:
    with zipfile.ZipFile(SHIPPED_AGENT) as zin, zipfile.ZipFile(path, "w",
                                                                 zipfile.ZIP_DEFLATED) as zo:
        for item in zin.infolist():
            if item.filename != "hev_gym_agent.json":
                zo.writestr(item, zin.read(item.filename))
        zo.writestr("hev_gym_agent.json", meta)
    return path


def test_an_agent_path_that_is_not_a_regular_file_says_what_it_is(tmp_path):
    """`agent:/dev/zero` and a FIFO are named as what they are, not as "agent file not found"."""
    from hev_gym.agents.artifact import AgentFileError, read_metadata

    with pytest.raises(AgentFileError, match="/dev/zero is a device, not an agent file"):
        read_metadata("/dev/zero")
    fifo = tmp_path / "agent.zip"
    os.mkfifo(fifo)
    with pytest.raises(AgentFileError, match="is a FIFO"):
        read_metadata(fifo)


def test_agent_metadata_is_read_bounded_and_checked(tmp_path):
    """A metadata member of 300 MB (a zip bomb of a few hundred kB) is refused without being
    read; metadata of the wrong kinds is "damaged", not a suggestion to pass `--config 5`."""
    from hev_gym.agents.artifact import AgentFileError, read_metadata

    meta = json.loads(zipfile.ZipFile(SHIPPED_AGENT).read("hev_gym_agent.json"))
    bomb = _rezipped(tmp_path / "bomb.zip", b'{"a": "' + b" " * (2 << 20) + b'"}')
    with pytest.raises(AgentFileError, match="more than an agent's metadata"):
        read_metadata(bomb)
    for key, value in [("config", 5), ("em_kw", "sixteen"), ("env_kwargs", [1])]:
        bad = _rezipped(tmp_path / f"{key}.zip", json.dumps({**meta, key: value}).encode())
        with pytest.raises(AgentFileError, match=f"damaged \\({key} must be"):
            read_metadata(bad)
    assert read_metadata(SHIPPED_AGENT)["config"] == "C-3"


# ------------------------------------------------------------------ powertrains
def test_two_machines_of_one_name_are_refused(tmp_path):
    spec = tmp_path / "dup.toml"
    spec.write_text('name = "X"\n[[machine]]\nname = "M"\nposition = "crank"\n'
                    '[[machine]]\nname = "M"\nposition = "rear_axle"\n')
    with pytest.raises(ConfigError, match="machine names must differ, got 'M'"):
        hev_gym.get_config(spec)


# ------------------------------------------------------------------ the Python API
@pytest.mark.parametrize(
    ("call", "needle"),
    [
        (lambda: hev_gym.Plant("C-3"), "powertrains must be a batch_powertrains"),
        (lambda: hev_gym.Plant(hev_gym.batch_powertrains(["C-3"], 16), params="x.toml"),
         "params must be a PlantParams"),
        (lambda: hev_gym.Plant(hev_gym.batch_powertrains(["C-3"], 16), engine="x"),
         "engine must be an engine model"),
        (lambda: hev_gym.simulate("C-3", "THESIS-URBAN", engine="diesel"),
         "engine must be an engine model"),
    ],
    ids=["powertrains", "params", "engine", "simulate engine"],
)
def test_plant_arguments_of_the_wrong_kind_are_refused(call, needle):
    """They raised AttributeError deep in the plant (or, for the engine, later)."""
    with pytest.raises(ParameterError, match=needle):
        call()


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"speed_start_mps": -10.0}, "speed_start_mps must be finite and >= 0"),
        ({"speed_end_mps": np.nan}, "speed_end_mps must be finite and >= 0"),
        ({"grade_rad": np.nan}, "grade_rad must be finite"),
        ({"grade_rad": 3.0}, "within"),
        ({"speed_start_mps": [10.0, 11.0]}, "one per vehicle"),
    ],
    ids=["negative speed", "NaN speed", "NaN grade", "steep grade", "shape"],
)
def test_plant_step_refuses_impossible_kinematics(kwargs, needle):
    """A negative speed, a NaN grade and a wrong shape are refused with a message of ours."""
    plant = hev_gym.Plant(hev_gym.batch_powertrains(["C-3"], 16))
    args = {"soc": 0.8, "speed_start_mps": 10.0, "speed_end_mps": 11.0, "ema": 0.5,
            "gen": 0.5, **kwargs}
    with pytest.raises(ParameterError, match=needle):
        plant.step(**args)


def test_a_vector_env_too_large_to_hold_is_refused():
    """`num_envs=10**9` tried to allocate 26 GB (MemoryError)."""
    import gymnasium as gym

    with pytest.raises(ValueError, match="at most 1,048,576"):
        gym.make_vec("hev_gym/PowerManager-v0", num_envs=10**9,
                     vectorization_mode="vector_entry_point")


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [({"ema_levels": 10**6}, "at most 10,001"), ({"ema_levels": 10**12}, "at most 10,001"),
     ({"ema_levels": 1000, "gen_levels": 1000}, "the action grid has 1,000,000 levels"),
     ({"soc_points": 10**9}, "at most 100,001")],
    ids=["ema levels", "absurd levels", "grid", "soc points"],
)
def test_dp_grids_are_bounded(kwargs, needle):
    """`ema_levels=10**6` ran for hours; 10**12 levels would not fit in memory."""
    from hev_gym.baselines import solve_dp

    with pytest.raises(ParameterError, match=needle):
        solve_dp("C-3", 16, "THESIS-URBAN", **kwargs)


def test_evaluate_takes_one_initial_soc():
    """A `(low, high)` range is refused: an evaluation starts from one SOC (the env would draw
    from a range)."""
    from hev_gym.baselines.evaluate import evaluate

    with pytest.raises(ParameterError, match="soc_init must be a number"):
        evaluate("rule", cycle="THESIS-URBAN", soc_init=(0.6, 0.9), with_dp=False)


# ------------------------------------------------------------------ numba's cache
def test_no_writable_numba_cache_compiles_instead_of_failing(monkeypatch):
    """Run by a user who can write neither the package's `__pycache__` nor a home
    directory, `import hev_gym` died with numba's "no locator available" traceback."""
    import numba.core.caching

    from hev_gym.plant import jit

    def no_locator(py_func):
        raise RuntimeError(f"cannot cache function {py_func.__name__!r}: no locator available")

    monkeypatch.setattr(numba.core.caching, "FunctionCache", no_locator)
    with pytest.warns(RuntimeWarning, match="set NUMBA_CACHE_DIR"):
        assert jit._can_cache() is False
    monkeypatch.undo()
    assert jit._can_cache() is True
    assert issubclass(ParameterError, HevGymError)


# ------------------------------------------------------------------ sizes that multiply
@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [({"repeat": 2000, "soc_points": 100_001},
      "the cost-to-go table of 390,001 steps x 100,001 SOC points would take 290.6 GiB, more "
      "than the 1024 MiB a solve may hold; use at most 344 soc_points on this cycle"),
     ({"repeat": 2000}, "use at most 344 soc_points on this cycle, or a cycle of at most "
                        "334,706 steps"),
     ({"batch_size": 10**12}, "batch_size must be a whole number in [1, 1,048,576]"),
     ({"repeat": 2000, "soc_points": 3, "control": "power_split", "power_levels": 10_001},
      "390,000 steps x 10,001 action levels are 3,900,390,000 plant outcomes"),
     ({"soc_points": 100_001, "control": "power_split", "power_levels": 10_001},
      "100,001 SOC points x 10,001 action levels are 1,000,110,001 plant outcomes to hold at "
      "once, more than 4,194,304; use fewer soc_points or fewer power_levels")],
    ids=["table", "table at the default grid", "batch", "sweeps", "one step"],
)
def test_dp_memory_is_bounded_before_anything_is_allocated(kwargs, needle):
    """Each grid size had its own limit but not their product with the cycle: numpy's
    MemoryError (291 GiB at np.full, a bare one in the stepper for the batch)."""
    from hev_gym.baselines.dp import solve_dp, solve_dp_targets

    kwargs = dict(kwargs)
    cycle = hev_gym.load_cycle("ECE-15").repeat(kwargs.pop("repeat", 1))
    with pytest.raises(ParameterError, match=re.escape(needle)):
        solve_dp("C-3", 16, cycle, **kwargs)
    with pytest.raises(ParameterError, match=re.escape(needle)):
        solve_dp_targets("C-3", 16, cycle, 0.8, [0.8, 0.7], **kwargs)


def test_the_clis_longest_dp_episode_fits_the_dp_budget():
    """The CLI refuses DP episodes over DP_MAX_DURATION_S itself; every shorter one of the
    protocol's grids must then pass solve_dp's own bounds."""
    from hev_gym.baselines import dp
    from hev_gym.baselines.evaluate import DP_MAX_DURATION_S, OWN_DP_GRIDS

    cycle = hev_gym.load_cycle("ECE-15").for_duration(DP_MAX_DURATION_S)
    for grid in OWN_DP_GRIDS.values():
        power = grid["control"] == "power_split"
        levels = grid["power_levels"] if power else max(grid["ema_levels"], grid["gen_levels"])
        dp._check_size(cycle, grid["soc_points"], levels, "levels")


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [({"duration_s": 10**30}, "duration_s must be a whole number of seconds in [1, 9999999]"),
     ({"duration_s": 10_000_000.0}, "in [1, 9999999] (about 116 days), got 10000000.0"),
     ({"repetitions": 10**18}, "repetitions must be a whole number in [1, 51282] (an episode "
                               "is at most 9999999 steps")],
    ids=["duration 1e30", "duration just over", "repetitions 1e18"],
)
@pytest.mark.parametrize("vector", [False, True], ids=["env", "vector env"])
def test_an_episode_longer_than_a_cycle_may_be_is_refused(kwargs, needle, vector):
    """They passed the checks and overflowed int64 at reset (OverflowError "Python int too
    large to convert to C long")."""
    import gymnasium as gym

    kw = {"cycle": "ECE-15", **kwargs}
    with pytest.raises(ParameterError, match=re.escape(needle)):
        if vector:
            gym.make_vec("hev_gym/PowerManager-v0", num_envs=2,
                         vectorization_mode="vector_entry_point", **kw)
        else:
            gym.make("hev_gym/PowerManager-v0", **kw).reset(seed=0)


def test_an_episode_as_long_as_a_cycle_may_be_is_taken():
    import gymnasium as gym

    for kw in ({"duration_s": 9_999_999}, {"repetitions": 51_282}):
        env = gym.make("hev_gym/PowerManager-v0", cycle="ECE-15", **kw)
        env.reset(seed=0)
        env.step(np.array([0.5, 0.5], dtype=np.float32))
        env.close()


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [({"ema": "0.5"}, "ema must be real numbers (integer or float), got dtype <U3 ('0.5')"),
     ({"gen": [True]}, "gen must be real numbers (integer or float), got dtype bool"),
     ({"soc_init": None}, "soc_init must be real numbers (integer or float), got dtype object"),
     ({"record": "yes"}, "record must be True or False, got 'yes'"),
     ({"record": 1}, "record must be True or False, got 1")],
    ids=["string ema", "bool gen", "None SOC", "string record", "int record"],
)
def test_simulate_takes_real_numbers_and_a_bool_as_the_env_does(kwargs, needle):
    """`simulate(ema="0.5")` and `record="yes"` are refused, as the env refuses string actions
    (numpy would convert the string; any truthy value would record)."""
    with pytest.raises(ParameterError, match=re.escape(needle)):
        hev_gym.simulate("C-3", "THESIS-URBAN", **kwargs)
    plant = hev_gym.Plant(hev_gym.batch_powertrains(["C-3"], 16))
    with pytest.raises(ParameterError, match=re.escape(needle)):
        hev_gym.simulate_batch(plant, hev_gym.load_cycle("THESIS-URBAN"), **kwargs)


@pytest.mark.parametrize(
    ("text", "needle"),
    [("time_s,speed_kmh\n0,0\n1," + "x" * 60_000 + "\n",
      "'" + "x" * 40 + "'… (60,000 characters) is not a number"),
     ("time_s,speed_kmh," + "y" * 60_000 + "\n0,0,0\n1,1,1\n",
      "unknown column '" + "y" * 40 + "'… (60,000 characters); valid columns are"),
     ("time_s,speed_kmh\n0,0\n1,-" + "0" * 60_000 + "3\n",
      "negative speed -" + "0" * 39 + "… (60,002 characters); speed must be >= 0")],
    ids=["cell", "column", "negative speed"],
)
def test_a_huge_cell_or_column_name_makes_a_short_message(tmp_path, text, needle):
    """The message quoted the whole cell or column name: 60,107 bytes on one line."""
    path = tmp_path / "huge.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(hev_gym.CycleError) as exc:
        hev_gym.load_cycle(path)
    assert needle in str(exc.value) and len(str(exc.value)) < 400, str(exc.value)[:500]


@pytest.mark.parametrize("cell", ["1_0", "١٠", "１０", "1,0", "0x10", "1e", "."])
def test_a_cycle_cell_is_an_ascii_decimal_number(tmp_path, cell):
    """`1_0` and Arabic-Indic `١٠` are not read as 10 km/h (Python's float takes underscores and
    any script's digits)."""
    path = tmp_path / "digits.csv"
    path.write_text(f'time_s,speed_kmh\n0,0\n1,"{cell}"\n', encoding="utf-8")
    with pytest.raises(hev_gym.CycleError, match=r"line 3, column 'speed_kmh': .* is not a "
                                                 r"number; write a plain decimal number"):
        hev_gym.load_cycle(path)


def test_plain_decimal_and_scientific_cells_are_read(tmp_path):
    path = tmp_path / "plain.csv"
    path.write_text("time_s,speed_kmh\n0,0\n1., +1.5e1 \n2,.5\n3,3E0\n", encoding="utf-8")
    kmh = hev_gym.load_cycle(path).speed_mps * 3.6
    np.testing.assert_allclose(kmh, [0.0, 15.0, 0.5, 3.0])


# ------------------------------------------------------------------ files a command owns
def test_benchmark_refuses_a_users_figure_before_any_run(tmp_path, capsys, monkeypatch):
    """A user's file of a figure's name is refused before any run, and before any figure is
    drawn."""
    pytest.importorskip("matplotlib")
    pytest.importorskip("stable_baselines3")  # (the shipped agents: their learning curves)
    monkeypatch.setenv("HEV_GYM_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "paper"
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "soc_C-3.png").write_text("the user's\n")
    argv = ["benchmark", "--quick", "--quiet", "--configs", "C-3", "--controllers", "rule",
            "--train-cycles", "ECE-15", "--test-cycles", "THESIS-URBAN", "--out", str(out)]
    _one_line_error(capsys, argv, "refusing to overwrite", "soc_C-3.png")
    assert listing(out) == ["figures"] and listing(out / "figures") == ["soc_C-3.png"]
    assert (out / "figures" / "soc_C-3.png").read_text() == "the user's\n"
    assert not (tmp_path / "cache").exists()  # refused before the runs (each caches its DP)


def test_benchmark_checks_every_figure_name_it_draws():
    """The names checked before the runs are the names of the figures drawn after them."""
    from hev_gym.experiments import benchmark_report

    doc = {"settings": {"configs": ["C-3", "P-4"],
                        "trace_cycles": {"train": "ECE-15", "test": "UDDS"}}}
    traces = {("C-3", "train", "thesis"): None}
    jobs = benchmark_report.figure_jobs(doc, {"C-3": [], "P-4": ["an agent"]}, traces)
    assert [name for name, _, _ in jobs] == benchmark_report.figure_names(
        ["C-3", "P-4"], ["P-4"], ["C-3"]) == [
        "soc_C-3.png", "power_split_C-3.png", "operating_points_C-3.png",
        "learning_curves_P-4.png"]


def _not_a_manifest(directory: Path, kind: str) -> None:
    """A file of the manifest's name in ``directory`` that is not hev-gym's manifest."""
    manifest = directory / ".hev-gym-outputs"
    if kind == "user's notes":
        manifest.write_text("my notes\n")
    elif kind == "binary":
        manifest.write_bytes(b"\xff\xfe\x00x")
    elif kind == "empty":  # (e.g. touched: hev-gym never leaves an empty manifest)
        manifest.write_text("")
    elif kind == "cut short":  # its last line without the newline every entry ends with
        manifest.write_text("/created-by hev-gym\nresults.csv\t1234\t56\t17")
    elif kind == "FIFO":
        os.mkfifo(manifest)
    elif kind == "directory":
        manifest.mkdir()
    else:  # a symbolic link to a (valid) manifest elsewhere: never followed
        (directory.parent / "elsewhere").write_text("/created-by hev-gym\n")
        manifest.symlink_to(directory.parent / "elsewhere")


MANIFEST_KINDS = ["user's notes", "binary", "empty", "cut short", "FIFO", "directory",
                  "symbolic link"]


@pytest.mark.parametrize("kind", MANIFEST_KINDS)
def test_a_manifest_that_is_not_hev_gyms_is_refused_before_anything_is_written(tmp_path,
                                                                               kind):
    """A user's file of the manifest's name is not appended to, a FIFO does not hang the
    command, and a directory fails before the first output is written."""
    from hev_gym.atomic import OutputError, atomic_write, output_dir

    out = tmp_path / "out"
    out.mkdir()
    _not_a_manifest(out, kind)
    before = sorted(p.name for p in out.iterdir())
    # (a reader on the FIFO, so that a write into it fails the test instead of hanging it)
    reader = os.open(out / ".hev-gym-outputs", os.O_RDONLY | os.O_NONBLOCK) \
        if kind == "FIFO" else None
    try:
        for write in (lambda: output_dir(out), lambda: atomic_write(out / "a.csv", "x\n")):
            with pytest.raises(OutputError,
                               match=r"\.hev-gym-outputs is not hev-gym's manifest"):
                write()
    finally:
        if reader is not None:
            os.close(reader)
    assert sorted(p.name for p in out.iterdir()) == before
    if kind == "user's notes":
        assert (out / ".hev-gym-outputs").read_text() == "my notes\n"
    if kind == "empty":  # (was: taken as hev-gym's, and appended to)
        assert (out / ".hev-gym-outputs").read_text() == ""
    if kind == "symbolic link":
        assert (tmp_path / "elsewhere").read_text() == "/created-by hev-gym\n"


def test_an_empty_manifest_is_never_removed_as_hev_gyms(tmp_path):
    """A user's empty ``.hev-gym-outputs`` in a subdirectory of a directory hev-gym clears
    (a sweep's run directory) was taken as hev-gym's manifest and removed with its
    directory; it is refused and kept."""
    from hev_gym.atomic import MANIFEST, OutputError, atomic_write, output_dir, remove_owned_tree

    run = output_dir(tmp_path / "run", owner="hev-gym sweep")
    atomic_write(run / "run.json", "{}")
    (run / "notes").mkdir()
    (run / "notes" / MANIFEST).write_text("")
    with pytest.raises(OutputError, match=r"notes/\.hev-gym-outputs is not hev-gym's "
                                          r"manifest .*\(it is empty\)"):
        remove_owned_tree(run)
    assert (run / "notes" / MANIFEST).read_text() == ""


def test_a_directory_emptied_of_hev_gyms_files_keeps_no_empty_manifest(tmp_path):
    """hev-gym's own directories stay usable: the manifest goes with the last file it lists
    (an empty one would be refused), and an interrupted run's tree is still cleared."""
    from hev_gym.atomic import (
        MANIFEST,
        atomic_write,
        output_dir,
        owned,
        remove_output,
        remove_owned_tree,
    )

    figures = tmp_path / "out" / "figures"
    figures.mkdir(parents=True)
    atomic_write(figures / "a.png", b"png")
    assert remove_output(figures / "a.png") and not (figures / MANIFEST).exists()
    atomic_write(figures / "a.png", b"png")  # written again, then overwritten
    atomic_write(figures / "a.png", b"png 2")
    assert owned(figures / "a.png")

    run = output_dir(tmp_path / "run", owner="hev-gym sweep")
    atomic_write(run / "run.json", "{}")
    (run / "checkpoints").mkdir()
    atomic_write(run / "checkpoints" / "latest.json", "{}")
    assert remove_owned_tree(run) == [] and not run.exists()


def test_a_manifest_entry_written_in_part_is_an_error(tmp_path, monkeypatch):
    """A short write of a manifest entry (a full disk) raises, naming the manifest, rather
    than leaving a cut line behind in silence."""
    import hev_gym.atomic as atomic

    atomic.atomic_write(tmp_path / "a", "1")
    real_write = os.write

    def short(fd, data):
        return real_write(fd, data[: len(data) // 2])

    monkeypatch.setattr(atomic.os, "write", short)
    with pytest.raises(OSError, match=r"wrote part of an entry only .*/\.hev-gym-outputs'"):
        atomic.atomic_write(tmp_path / "b", "2")


def test_a_new_manifest_is_never_seen_empty(tmp_path, monkeypatch):
    """A manifest appears with its first entry in it (an empty one is refused, and a sweep's
    workers read the manifest while another writes); one created by another process in the
    meantime is appended to."""
    import hev_gym.atomic as atomic

    seen = []
    real_link = os.link

    def link(src, dst):
        seen.append(Path(dst).exists())  # (nothing at the manifest's name until it is whole)
        if len(seen) == 2:  # another process creates it first
            Path(dst).write_text(atomic._stamp(tmp_path / "b" / "x") + "\n")
        return real_link(src, dst)

    monkeypatch.setattr(atomic.os, "link", link)
    (tmp_path / "a").mkdir()
    atomic.atomic_write(tmp_path / "a" / "x", "1")
    assert seen == [False] and atomic.owned(tmp_path / "a" / "x")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "x").write_text("theirs")
    atomic.atomic_write(tmp_path / "b" / "y", "2")
    assert atomic.owned(tmp_path / "b" / "x") and atomic.owned(tmp_path / "b" / "y")
    assert sorted(p.name for p in tmp_path.glob("*/.*")) == [atomic.MANIFEST] * 2


def test_a_file_system_without_hard_links_still_gets_a_manifest(tmp_path, monkeypatch):
    """vfat and some network file systems refuse os.link: the entry is appended instead."""
    import hev_gym.atomic as atomic

    def no_links(src, dst):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(atomic.os, "link", no_links)
    atomic.atomic_write(tmp_path / "x", "1")
    atomic.atomic_write(tmp_path / "y", "2")
    assert atomic.owned(tmp_path / "x") and atomic.owned(tmp_path / "y")
    assert sorted(p.name for p in tmp_path.iterdir()) == [atomic.MANIFEST, "x", "y"]


@pytest.mark.parametrize("kind", MANIFEST_KINDS)
def test_reproduce_refuses_a_manifest_that_is_not_hev_gyms_in_one_line(tmp_path, kind):
    out = tmp_path / "A2"
    out.mkdir()
    _not_a_manifest(out, kind)
    # in a process of its own: a command that opened the FIFO would wait forever
    proc = subprocess.run([sys.executable, "-m", "hev_gym.cli", "reproduce", "appendix-a",
                           "--out", str(out)], capture_output=True, text=True, timeout=120,
                          check=False)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert f"{out / '.hev-gym-outputs'} is not hev-gym's manifest" in lines[0]
    assert sorted(p.name for p in out.iterdir()) == [".hev-gym-outputs"]


# ------------------------------------------------------------------ messages
def test_a_huge_cycle_name_or_path_makes_a_short_message():
    """A name the OS refuses as a file name (too long) is an unknown cycle; a path of that
    length is quoted cut short."""
    for name in ("x" * 5000, "x" * 5000 + ".csv"):
        with pytest.raises(CycleError) as exc:
            load_cycle(name)
        assert len(str(exc.value)) < 500 and "(5,0" in str(exc.value)


def test_a_machine_tables_error_names_the_file_once(tmp_path):
    path = tmp_path / "van.toml"
    path.write_text('name = "X"\n[[machine]]\nposition = "rear_axle"\nbar = 1\n',
                    encoding="utf-8")
    with pytest.raises(HevGymError) as exc:
        get_config(str(path))
    assert str(exc.value).count(str(path)) == 1
    assert str(exc.value).startswith(f"{path} machine 1: unknown parameter(s) bar")


@pytest.mark.parametrize("argv", [["simulate", "--foo"], ["cycles", "extra"]])
def test_an_unknown_argument_points_at_the_subcommands_help(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"hev-gym {argv[0]}: error: unrecognized arguments: {argv[1]} "
                   f"(see hev-gym {argv[0]} --help)")


def test_two_benchmark_cycles_of_one_name_are_refused(tmp_path, capsys):
    """The results name a cycle by its name (a file's: its stem): two of one name, or a file
    named as a shipped cycle, could not be told apart there."""
    text = "time_s,speed_kmh\n0,0\n10,30\n20,50\n30,0\n40,0\n"
    for d in ("d1", "d2"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "x.csv").write_text(text, encoding="utf-8")
    (tmp_path / "ECE-15.csv").write_text(text, encoding="utf-8")
    for train, test, name in ((f"{tmp_path}/d1/x.csv,{tmp_path}/d2/x.csv", "US06", "x"),
                              ("ECE-15", f"{tmp_path}/ECE-15.csv", "ECE-15")):
        assert main(["benchmark", "--out", str(tmp_path / "out"), "--configs", "C-3",
                     "--controllers", "rule", "--train-cycles", train,
                     "--test-cycles", test]) == 2
        err = capsys.readouterr().err
        assert f"are both named {name!r}" in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.parametrize(("toml", "message"), [
    ('[control]\ngen_source = "gen"\n', "control.gen_source must be one of all, generator"),
    ("[battery]\nsoc_min = 0.9\nsoc_max = 0.5\n", "battery SOC window inverted"),
])
def test_a_parameter_files_own_checks_name_the_file(tmp_path, capsys, toml, message):
    """A section's checks (a choice, a window) name the file, as its key checks do."""
    path = tmp_path / "p.toml"
    path.write_text(toml, encoding="utf-8")
    line = _one_line_error(capsys, ["simulate", "--params", str(path)], message)
    assert f"{path}: " in line
