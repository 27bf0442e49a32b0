"""Robustness: hostile inputs end in a clear error or a documented recovery.

Every row of the table in ``docs/robustness.md`` names its test; cases already proved elsewhere
(``test_cycles.py``, ``test_cli.py``, ``test_env.py``, ``test_agents.py``, ...) are named there
and not repeated here. Through the CLI a user error is one line on stderr, status 2, never a
traceback; through the Python API it is a specific :class:`hev_gym.errors.HevGymError` whose
message says what is wrong and what is valid. Nothing half-written is ever taken as complete.
"""

from __future__ import annotations

import errno
import json
import os
import random
import re
import shutil
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import hev_gym
from hev_gym import cycles
from hev_gym.atomic import MANIFEST, atomic_write
from hev_gym.cli import main
from hev_gym.cycles import CycleError, load_cycle, read_cycle_csv
from hev_gym.errors import ConfigError, HevGymError, ParameterError
from hev_gym.plant.core import load_params, params_from_mapping

ENV_ID = "hev_gym/PowerManager-v0"
REPO = Path(__file__).resolve().parent.parent


def one_line_error(capsys, argv, *fragments, code=2):
    """Run the CLI; assert a one-line ``hev-gym: error:`` and status ``code``; return it."""
    rc = main([str(a) for a in argv])
    _, err = capsys.readouterr()
    assert rc == code, err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hev-gym: error: "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def listing(directory):
    """The names in ``directory`` besides hev-gym's manifest of its outputs."""
    return sorted(p.name for p in Path(directory).iterdir() if p.name != MANIFEST)


def corrupt_in_place(path, keep=100):
    """Damage ``path`` as a failing disk would: bytes after ``keep`` zeroed in place, its
    size and modification time unchanged (so it is still the file hev-gym wrote)."""
    st = os.stat(path)
    with open(path, "r+b") as f:
        f.seek(keep)
        f.write(b"\0" * (st.st_size - keep))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


def enospc(path=None):
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), None if path is None else str(path))


# ------------------------------------------------------------------------- cycle files
def _garbage() -> bytes:
    return random.Random(6).randbytes(4096)


HOSTILE_CYCLES = {
    "empty": (b"", "empty file"),
    "header only": (b"time_s,speed_kmh\n", "no data rows"),
    "one row": (b"time_s,speed_kmh\n0,0\n", "only one data row"),
    "NaN speed": (b"time_s,speed_kmh\n0,0\n1,NaN\n2,0\n", "values must be finite numbers"),
    "negative speed": (b"time_s,speed_kmh\n0,0\n1,-3\n2,0\n", "negative speed -3"),
    "time goes back": (b"time_s,speed_kmh\n0,0\n2,5\n1,0\n", "time must be strictly increasing"),
    "duplicate time": (b"time_s,speed_kmh\n0,0\n1,5\n1,6\n2,0\n", "does not increase"),
    "UTF-16": ("time_s,speed_kmh\n0,0\n1,1\n".encode("utf-16"), "UTF-16 text, not UTF-8"),
    "Latin-1": ("# Fahrt über Land\ntime_s,speed_kmh\n0,0\n1,1\n".encode("latin-1"),
                "line 1 is not UTF-8 text (undecodable byte 0xfc"),
    "binary garbage": (_garbage(), "cycle"),
}


def _write_100_mb(path: Path) -> Path:
    row = b"0,0\n"
    with path.open("wb") as f:
        f.write(b"time_s,speed_kmh\n")
        chunk = row * (1 << 20)  # 4 MiB
        for _ in range(25):
            f.write(chunk)
    assert path.stat().st_size > 100 * 10**6
    return path


@pytest.mark.parametrize("case", list(HOSTILE_CYCLES))
def test_hostile_cycle_file_is_one_line_on_the_cli(tmp_path, capsys, case):
    data, fragment = HOSTILE_CYCLES[case]
    path = tmp_path / "trace.csv"
    path.write_bytes(data)
    line = one_line_error(capsys, ["simulate", "--cycle-file", path], str(path))
    assert fragment in line
    with pytest.raises(CycleError, match=re.escape(fragment)):
        load_cycle(path)


def test_binary_garbage_names_the_line_and_says_what_is_valid(tmp_path):
    path = tmp_path / "garbage.csv"
    path.write_bytes(_garbage())
    with pytest.raises(CycleError) as exc:
        read_cycle_csv(path)
    msg = str(exc.value)
    assert re.search(r"line \d+", msg) and ("UTF-8" in msg or "valid columns" in msg), msg


def test_100_mb_cycle_file_is_refused_at_once(tmp_path, capsys, monkeypatch):
    path = _write_100_mb(tmp_path / "huge.csv")

    def no_reader(*_args, **_kwargs):
        raise AssertionError("the oversized file was opened for reading")

    with monkeypatch.context() as patch:  # decided on the size, before reading a line
        patch.setattr(os, "fdopen", no_reader)
        with pytest.raises(CycleError, match=r"the file is 104\.9 MB, larger than the 64 MiB"):
            read_cycle_csv(path)
    one_line_error(capsys, ["simulate", "--cycle-file", path], "split the trace")


def test_the_size_limit_keeps_long_legitimate_cycles(tmp_path, monkeypatch):
    # 2 days at 1 Hz (172 801 rows, ~2.6 MB): read, bit for bit
    n = 2 * 86_400 + 1
    speed = np.round(50 + 40 * np.sin(np.arange(n) / 300.0), 2)
    text = "time_s,speed_kmh\n" + "".join(f"{t},{v:g}\n" for t, v in enumerate(speed))
    path = tmp_path / "long.csv"
    path.write_text(text, encoding="utf-8")
    c = read_cycle_csv(path)
    assert c.n_samples == n and c.duration_s == n - 1
    np.testing.assert_array_equal(c.speed_kmh.round(2), speed)
    # the limit is the file size: at the limit a file reads, one byte over it does not
    size = path.stat().st_size
    assert size < cycles.MAX_FILE_BYTES
    monkeypatch.setattr(cycles, "MAX_FILE_BYTES", size)
    assert read_cycle_csv(path).n_samples == n
    monkeypatch.setattr(cycles, "MAX_FILE_BYTES", size - 1)
    with pytest.raises(CycleError, match="larger than"):
        read_cycle_csv(path)


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="needs /dev/zero")
def test_endless_device_is_refused():
    with pytest.raises(CycleError, match="/dev/zero is a device, not a cycle CSV"):
        read_cycle_csv("/dev/zero")  # refused before a byte is read


# ------------------------------------------------------------------------ unknown names
@pytest.mark.parametrize(
    ("argv", "fragments"),
    [
        (["simulate", "--config", "Z-9"], ["unknown configuration 'Z-9'", "C-3"]),
        (["simulate", "--cycle", "MARS"], ["unknown cycle 'MARS'", "NEDC"]),
        (["evaluate", "--policy", "magic"], ["unknown policy 'magic'", "thesis"]),
        (["evaluate", "--policy", "rule", "--config", "Z-9", "--no-dp"],
         ["unknown configuration 'Z-9'"]),
    ],
)
def test_unknown_names_on_the_cli(capsys, argv, fragments):
    one_line_error(capsys, argv, *fragments)


def test_unknown_algo_on_the_cli_is_argparse_usage_not_a_traceback(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--algo", "a2c", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "Traceback" not in err
    assert "invalid choice: 'a2c'" in err.splitlines()[-1] and "ppo" in err.splitlines()[-1]


def test_unknown_names_through_the_api():
    from hev_gym.baselines.evaluate import evaluate
    from hev_gym.plant.powertrain import get_config

    with pytest.raises(ConfigError, match=r"unknown configuration 'Z-9'.*C-3"):
        get_config("Z-9")
    with pytest.raises(CycleError, match=r"unknown cycle 'MARS'; shipped cycles are: ECE-15"):
        load_cycle("MARS")
    with pytest.raises(HevGymError, match="unknown policy 'magic'"):
        evaluate("magic", with_dp=False)
    with pytest.raises(HevGymError, match="unknown configuration 'Z-9'"):
        gym.make(ENV_ID, config="Z-9")
    with pytest.raises(CycleError, match="unknown cycle 'MARS'"):
        gym.make(ENV_ID, cycle="MARS")


# --------------------------------------------------------------------------- parameters
BAD_PARAMS = {
    "negative mass": ("[vehicle]\ncurb_mass_kg = -1200.0\n",
                      "vehicle.curb_mass_kg must be a finite number > 0, got -1200.0"),
    "zero battery capacity": ("[battery]\ncapacity_j = 0\n",
                              "battery.capacity_j must be a finite number > 0, got 0"),
    "SOC window inverted": ("[battery]\nsoc_min = 0.9\nsoc_max = 0.6\n",
                            "soc_min=0.9 must be < soc_max=0.6"),
    "NaN mass": ("[vehicle]\ncurb_mass_kg = nan\n", "curb_mass_kg must be a finite number > 0"),
    "infinite capacity": ("[battery]\ncapacity_j = inf\n", "capacity_j must be a finite number"),
    "NaN SOC bound": ("[battery]\nsoc_min = nan\n", "battery.soc_min must lie in [0, 1]"),
    "string for a number": ("[vehicle]\ncurb_mass_kg = '1500'\n", "must be a number"),
    "unknown key": ("[vehicle]\nmass_kg = 1500.0\n",
                    "unknown parameter(s) mass_kg; valid: curb_mass_kg"),
    "unknown section": ("[motor]\nrating_kw = 16\n", "motor"),
    "not TOML": ("curb_mass_kg: 1500\n", "invalid TOML"),
    "not UTF-8": (b"[vehicle]\n# \xff\n", "is not UTF-8 text"),
}


@pytest.mark.parametrize("case", list(BAD_PARAMS))
def test_bad_parameter_file_on_the_cli_and_the_api(tmp_path, capsys, case):
    text, fragment = BAD_PARAMS[case]
    path = tmp_path / "params.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    one_line_error(capsys, ["simulate", "--cycle", "ECE-15", "--params", path], fragment)
    with pytest.raises(ParameterError, match=re.escape(fragment)):
        load_params(path)


@pytest.mark.parametrize(
    ("section", "values", "fragment"),
    [
        ("vehicle", {"curb_mass_kg": -1.0}, "curb_mass_kg must be a finite number > 0"),
        ("vehicle", {"curb_mass_kg": float("nan")}, "curb_mass_kg must be a finite number > 0"),
        ("battery", {"capacity_j": 0.0}, "capacity_j must be a finite number > 0"),
        ("battery", {"soc_min": 0.8, "soc_max": 0.8}, "must be < soc_max"),
    ],
)
def test_out_of_range_parameters_through_the_api(section, values, fragment):
    from hev_gym.plant.battery import BatteryParams
    from hev_gym.plant.vehicle import VehicleParams

    with pytest.raises(ParameterError, match=re.escape(fragment)):
        params_from_mapping({section: values})
    cls = {"vehicle": VehicleParams, "battery": BatteryParams}[section]
    with pytest.raises(ParameterError, match=re.escape(fragment)):  # the dataclass itself
        cls(**values)


# ------------------------------------------------------------------------------ actions
def test_refused_actions_leave_the_single_env_untouched():
    env = gym.make(ENV_ID, cycle="ECE-15")
    ref = gym.make(ENV_ID, cycle="ECE-15")
    env.reset(seed=3)
    ref.reset(seed=3)
    for bad, fragment in [
        (np.array([np.nan, 0.5], np.float32), "finite"),
        (np.array([0.5, -np.inf], np.float32), "finite"),
        (np.array([[0.5], [0.5]], np.float32), r"shape \(2,\)"),
        (np.zeros(0, np.float32), r"shape \(2,\)"),
        (np.array(["a", "b"]), "."),
    ]:
        with pytest.raises(ValueError, match=fragment):
            env.step(bad)
    good = np.array([0.5, 0.25], np.float32)
    a, b = env.step(good), ref.step(good)  # the refused steps changed nothing
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1:4] == b[1:4] and a[4]["soc"] == b[4]["soc"]


def test_refused_actions_leave_the_vector_env_untouched():
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                        cycle="ECE-15")
    ref = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                       cycle="ECE-15")
    envs.reset(seed=3)
    ref.reset(seed=3)
    for bad, fragment in [
        (np.full(4, 0.5, np.float32), r"shape \(2, 2\)"),
        (np.full((2, 3), 0.5, np.float32), r"shape \(2, 2\)"),
        (np.array([[0.5, 0.5], [np.nan, 0.5]], np.float32), "finite"),
        (np.array([[np.inf, 0.5], [0.5, 0.5]], np.float32), "finite"),
    ]:
        with pytest.raises(ValueError, match=fragment):
            envs.step(bad)
    good = np.full((2, 2), 0.5, np.float32)
    a, b = envs.step(good), ref.step(good)
    for x, y in zip(a[:4], b[:4], strict=True):
        np.testing.assert_array_equal(x, y)


def test_discrete_actions_out_of_range_are_refused():
    from hev_gym.envs.wrappers import ThesisDiscreteActions, ThesisDiscreteVectorActions

    env = ThesisDiscreteActions(gym.make(ENV_ID, cycle="ECE-15"))
    env.reset(seed=0)
    for bad in (25, -1, 2.5, np.nan):
        with pytest.raises(ValueError, match=r"integer 0 \.\.\. 24"):
            env.step(bad)
    venv = ThesisDiscreteVectorActions(gym.make_vec(
        ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", cycle="ECE-15"))
    venv.reset(seed=0)
    for bad in (np.array([0, 25]), np.array([0.5, 1.0]), np.array([1, 2, 3])):
        with pytest.raises(ValueError, match=r"0 \.\.\. 24|shape"):
            venv.step(bad)


# ----------------------------------------------------------------------- agent files
def _agent_copy(tmp_path) -> Path:
    from hev_gym.agents.artifact import PRETRAINED

    src = sorted(PRETRAINED.glob("*/*.zip"))[0]  # agents/pretrained/<track>/
    return Path(shutil.copy(src, tmp_path / "agent.zip"))


def _rewrite_meta(path: Path, raw: bytes, compress=zipfile.ZIP_STORED) -> Path:
    from hev_gym.agents.artifact import META_MEMBER

    out = path.with_name("rewritten.zip")
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            if item.filename != META_MEMBER:
                dst.writestr(item, src.read(item.filename))
        dst.writestr(META_MEMBER, raw, compress_type=compress)
    return out


def _flip_deflated_meta(path: Path) -> Path:
    """The metadata member deflated, then its compressed bytes overwritten (CRC kept)."""
    from hev_gym.agents.artifact import META_MEMBER

    with zipfile.ZipFile(path) as z:
        raw = z.read(META_MEMBER)
    out = _rewrite_meta(path, raw, zipfile.ZIP_DEFLATED)
    with zipfile.ZipFile(out) as z:
        info = z.getinfo(META_MEMBER)
    data = bytearray(out.read_bytes())
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    data[start:start + info.compress_size] = b"\xff" * info.compress_size
    out.write_bytes(bytes(data))
    return out


def _truncate(fraction):
    def cut(p):
        p.write_bytes(p.read_bytes()[: int(p.stat().st_size * fraction)])
        return p
    return cut


#: a truncated agent is unreadable, or (cut past stable-baselines3's own central directory,
#: which the appended metadata member leaves in the middle of the file) lacks its metadata
TRUNCATED = "is not a readable agent file|not an hev-gym agent, or a truncated one"
AGENT_DAMAGE = {
    "truncated to 100 bytes": (_truncate(0.0005), TRUNCATED),
    "truncated to half": (_truncate(0.5), TRUNCATED),
    "truncated by one byte": (_truncate(0.99999), TRUNCATED),
    "random bytes": (lambda p: (p.write_bytes(random.Random(1).randbytes(5000)), p)[1],
                     "is not a readable agent file"),
    "zip without metadata": (
        lambda p: (zipfile.ZipFile(p, "w").close(), p)[1], "not an hev-gym agent"),
    "metadata not JSON": (lambda p: _rewrite_meta(p, b"{algo: ppo"), "is damaged"),
    "metadata not an object": (lambda p: _rewrite_meta(p, b"[1, 2]"), "is damaged"),
    "metadata not UTF-8": (lambda p: _rewrite_meta(p, b"\xff\xfe{}"), "is damaged"),
    "metadata of another format": (
        lambda p: _rewrite_meta(p, json.dumps({"format": "x/9"}).encode()),
        "unknown agent format 'x/9'"),
    "metadata bytes corrupted": (_flip_deflated_meta, "is not a readable agent file"),
    "metadata names no algorithm": (
        lambda p: _rewrite_meta(p, json.dumps({"format": "hev-gym-agent/1"}).encode()),
        "hev_gym_agent.json is damaged (no 'algo' entry)"),
}


@pytest.mark.parametrize("case", list(AGENT_DAMAGE))
def test_damaged_agent_file_on_the_api_and_the_cli(tmp_path, capsys, case):
    from hev_gym.agents.artifact import AgentFileError, read_metadata

    damage, fragment = AGENT_DAMAGE[case]
    path = damage(_agent_copy(tmp_path))
    fragment = fragment if case.startswith("truncated") else re.escape(fragment)
    with pytest.raises(AgentFileError, match=fragment):
        if case == "metadata names no algorithm":
            pytest.importorskip("stable_baselines3")
            from hev_gym.agents.artifact import load_agent

            load_agent(path)
        else:
            read_metadata(path)
    if case != "metadata names no algorithm" or "stable_baselines3" in sys.modules:
        line = one_line_error(capsys, ["evaluate", "--policy", f"agent:{path}", "--no-dp",
                                       "--cycle", "ECE-15"], str(path))
        assert re.search(fragment, line), line


def test_save_agent_disk_full_leaves_no_file(tmp_path, monkeypatch):
    from hev_gym.agents.artifact import save_agent

    class HalfWriter:  # model.save that fills the disk half-way
        def save(self, path):
            Path(path).write_bytes(b"PK\x03\x04 half")
            raise enospc(path)

    target = tmp_path / "agents" / "model.zip"
    with pytest.raises(OSError) as exc:
        save_agent(HalfWriter(), target, {"algo": "ppo"})
    assert exc.value.errno == errno.ENOSPC
    assert list(target.parent.iterdir()) == []

    class Writer:
        def save(self, path):
            with zipfile.ZipFile(path, "w") as z:
                z.writestr("data", "{}")

    atomic_write(target, b"the previous agent")  # hev-gym's own earlier file
    real = os.replace

    def full(src, dst):
        raise enospc(dst)

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(OSError):
        save_agent(Writer(), target, {"algo": "ppo"})
    monkeypatch.setattr(os, "replace", real)
    assert target.read_bytes() == b"the previous agent"  # the old file, whole
    assert listing(target.parent) == ["model.zip"]


# --------------------------------------------------------------------- training
def _small_ppo(tmp_path, checkpoint_every, eval_every):
    p = tmp_path / "ppo.toml"
    p.write_text(f'algo = "ppo"\nnum_envs = 2\ncheckpoint_every_steps = {checkpoint_every}\n'
                 f"eval_every_steps = {eval_every}\n[model]\nn_steps = 32\nbatch_size = 64\n"
                 "n_epochs = 1\n", encoding="utf-8")
    return p


TRAIN_ARGS = ["--cycles", "THESIS-URBAN", "--eval-cycles", "ECE-15", "--no-progress",
              "--no-tensorboard"]


def test_ctrl_c_during_train_checkpoints_and_resume_finishes(tmp_path, capsys, monkeypatch):
    pytest.importorskip("stable_baselines3")
    import hev_gym.agents.train as tr

    hp = _small_ppo(tmp_path, checkpoint_every=64, eval_every=10_000)
    out = tmp_path / "run"
    argv = ["train", "--algo", "ppo", "--timesteps", "256", "--out", out, "--hyperparams", hp,
            *TRAIN_ARGS]
    real = tr._Run.checkpoint

    pressed = []

    def ctrl_c_after_first(self, model):
        real(self, model)
        if not pressed:
            pressed.append(model.num_timesteps)
            raise KeyboardInterrupt  # as if Ctrl-C came right after the first checkpoint

    monkeypatch.setattr(tr._Run, "checkpoint", ctrl_c_after_first)
    line = one_line_error(capsys, argv, "interrupted at step", "--resume", code=130)
    assert str(out) in line
    latest = json.loads((out / "checkpoints" / "latest.json").read_text())
    assert (out / "checkpoints" / latest["file"]).is_file()
    assert not (out / "model.zip").exists()
    assert not json.loads((out / "run.json").read_text())["completed"]
    monkeypatch.setattr(tr._Run, "checkpoint", real)

    assert main([str(a) for a in argv]) == 2  # no --resume: the run directory is refused
    assert "pass --resume" in capsys.readouterr().err
    assert main([str(a) for a in [*argv, "--resume"]]) == 0
    capsys.readouterr()
    run = json.loads((out / "run.json").read_text())
    assert run["completed"] and run["timesteps_done"] >= 256
    assert (out / "model.zip").is_file()


def test_a_checkpoint_not_named_by_latest_json_is_never_taken(tmp_path, monkeypatch):
    """A crash after ``step_N.zip`` is written but before ``latest.json`` names it: resume
    takes the checkpoint before, even if step_N.zip is torn."""
    pytest.importorskip("stable_baselines3")
    import stable_baselines3

    import hev_gym.agents.train as tr

    hp = _small_ppo(tmp_path, checkpoint_every=64, eval_every=10_000)
    out = tmp_path / "run"
    kw = {"cycles": "THESIS-URBAN", "eval_cycles": "ECE-15", "progress": False,
          "tensorboard": False, "hyperparams": hp, "out": out}
    real_write = tr._atomic_write_text
    seen = []

    def crash_at_second_latest(path, text):
        if path.name == "latest.json":
            seen.append(text)
            if len(seen) == 2:
                raise enospc(path)  # the disk fills between the checkpoint and latest.json
        real_write(path, text)

    monkeypatch.setattr(tr, "_atomic_write_text", crash_at_second_latest)
    with pytest.raises(OSError):
        tr.train("ppo", timesteps=512, **kw)
    monkeypatch.setattr(tr, "_atomic_write_text", real_write)
    ckpt = out / "checkpoints"
    latest = json.loads((ckpt / "latest.json").read_text())
    second = json.loads(seen[1])["file"]
    assert latest["file"] != second and (ckpt / second).is_file()
    assert not list(ckpt.glob(".*tmp*")) and not list(out.glob(".*tmp*"))
    corrupt_in_place(ckpt / second)  # and torn, too

    loaded = []
    real_load = stable_baselines3.PPO.load.__func__

    def spy(cls, path, *a, **k):
        loaded.append(Path(path).name)
        return real_load(cls, path, *a, **k)

    monkeypatch.setattr(stable_baselines3.PPO, "load", classmethod(spy))
    res = tr.train("ppo", timesteps=512, resume=True, **kw)
    assert loaded == [latest["file"]]
    assert res.timesteps >= 512


def test_damaged_latest_json_is_a_clear_error(tmp_path):
    pytest.importorskip("stable_baselines3")
    from hev_gym.agents.train import train

    hp = _small_ppo(tmp_path, checkpoint_every=64, eval_every=10_000)
    kw = {"cycles": "THESIS-URBAN", "eval_cycles": "ECE-15", "progress": False,
          "tensorboard": False, "hyperparams": hp, "out": tmp_path / "run"}
    train("ppo", timesteps=64, **kw)
    (tmp_path / "run" / "checkpoints" / "latest.json").write_text('{"file": "step_9')
    with pytest.raises(ParameterError, match=r"latest\.json is damaged or names a missing "
                                             r"checkpoint; delete"):
        train("ppo", timesteps=128, resume=True, **kw)


# ----------------------------------------------------------------- disk full on results
def _fill_disk_at(monkeypatch, name):
    """``os.replace`` onto ``name`` fails with ENOSPC (the temporary file was written)."""
    real = os.replace

    def replace(src, dst):
        if Path(dst).name == name:
            raise enospc(src)
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)


def test_disk_full_in_appendix_a_is_one_line_and_leaves_no_complete_marker(
        tmp_path, capsys, monkeypatch):
    out = tmp_path / "a"
    out.mkdir()
    atomic_write(out / "summary.json", '{"runs": 999}')  # an earlier run's
    _fill_disk_at(monkeypatch, "summary.md")
    one_line_error(capsys, ["reproduce", "appendix-a", "--out", out],
                   "No space left on device")
    assert not (out / "summary.json").exists()  # nothing says these files are complete
    assert not (out / "summary.md").exists()
    assert not list(out.glob(".*tmp*"))


def test_disk_full_mid_write_keeps_the_previous_file_whole(tmp_path, monkeypatch):
    from hev_gym.experiments import appendix_a, benchmark

    real = Path.write_text

    def half(self, data, *a, **k):
        real(self, data[: len(data) // 2], *a, **k)
        raise enospc(self)

    for write in (appendix_a._atomic_write, benchmark._atomic_write):
        target = tmp_path / "results.json"
        atomic_write(target, "previous, complete")  # an earlier run's

        monkeypatch.setattr(Path, "write_text", half)
        with pytest.raises(OSError):
            write(target, '{"a": 1, "b": 2}')
        monkeypatch.setattr(Path, "write_text", real)
        assert target.read_text() == "previous, complete"
        assert listing(tmp_path) == ["results.json"]


def test_disk_full_in_the_benchmark_is_one_line_and_no_results_json(
        tmp_path, capsys, monkeypatch):
    import hev_gym.agents.artifact as artifact

    empty = tmp_path / "no-agents"
    empty.mkdir()
    monkeypatch.setattr(artifact, "PRETRAINED", empty)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # no figures: faster
    monkeypatch.setenv("HEV_GYM_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "bench"
    out.mkdir()
    atomic_write(out / "results.json", '{"format": "hev-gym-benchmark/1"}')  # an earlier run's
    _fill_disk_at(monkeypatch, "report.html")
    one_line_error(capsys, ["benchmark", "--quick", "--quiet", "--configs", "C-3",
                            "--controllers", "thesis", "--train-cycles", "ECE-15",
                            "--test-cycles", "EUDC", "--out", out],
                   "No space left on device")
    assert not (out / "results.json").exists()
    assert not (out / "report.html").exists()
    assert not list(out.glob(".*tmp*"))


# ------------------------------------------------------------------- safe parsing
CODE_DIRS = ("hev_gym", "agents", "experiments")
UNSAFE = re.compile(
    r"(?<![\w.])(eval|exec)\s*\("  # eval(...) / exec(...), not model.eval()
    r"|\bpickle\.loads?\b|\bcloudpickle\b|\bmarshal\.loads?\b|\bshelve\b"
    r"|\byaml\.(unsafe_)?load\b|allow_pickle\s*=\s*True|\btorch\.load\b"
)


def test_no_eval_and_no_pickle_for_data():
    """Parameter, cycle, config and agent-metadata files are parsed as data (tomllib, csv,
    json). The one pickle in the package is stable-baselines3's replay buffer of an off-policy
    checkpoint (``load_replay_buffer``), read back from the run's own directory on --resume;
    agent zips are loaded by stable-baselines3 itself (docs/robustness.md)."""
    hits, buffer_loads = [], []
    for d in CODE_DIRS:
        for py in sorted((REPO / d).rglob("*.py")):
            rel = py.relative_to(REPO).as_posix()
            for k, line in enumerate(py.read_text(encoding="utf-8").splitlines(), 1):
                code = line.split("#", 1)[0]
                if UNSAFE.search(code):
                    hits.append(f"{rel}:{k}: {line.strip()}")
                if "load_replay_buffer" in code:
                    buffer_loads.append(rel)
    assert hits == []
    assert buffer_loads == ["agents/train.py"]
    assert UNSAFE.search("x = eval(s)") and UNSAFE.search("pickle.load(f)")
    assert not UNSAFE.search("model.policy.eval()")
    assert hev_gym.__file__.startswith(str(REPO / "hev_gym"))  # the tree scanned is the one run
