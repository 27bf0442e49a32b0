"""`hev-gym sweep`: cell files, resume after a kill, the local and Ray backends byte-identical."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from hev_gym.atomic import MANIFEST, OutputError
from hev_gym.cli import main
from hev_gym.errors import ParameterError
from hev_gym.experiments import sweep as sw
from tests.test_robustness import corrupt_in_place

SMALL_APPENDIX = {"configs": "C-3,P-4"}  # 4 cells of 24 runs
#: two baselines on two short cycles, no DP: 4 cells of a few seconds
SMALL_BENCHMARK = {"configs": "C-3", "train_cycles": "THESIS-URBAN", "test_cycles": "ECE-15",
                   "controllers": "rule,thesis", "with_dp": False}
TINY_PPO = ('algo = "ppo"\nnum_envs = 2\neval_every_steps = 10000\n'
            "checkpoint_every_steps = 10000\n[model]\nn_steps = 32\nbatch_size = 64\n"
            "n_epochs = 1\n")


def files_of(out):
    """Every output file that must not depend on the backend: path -> bytes."""
    paths = [out / "results.csv", out / "results.json", out / "sweep.json",
             *sorted(p for p in (out / "cells").glob("*") if p.name != MANIFEST)]
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in paths}


def leftovers(out):
    return sorted(p.name for p in out.rglob(".*tmp*"))


@pytest.fixture
def counted(monkeypatch):
    """Count the calls of a sweep's cell function; raise KeyboardInterrupt at call ``stop``."""
    originals = dict(sw.CELL_FUNCTIONS)

    def install(name, stop=None):
        real = originals[name]
        calls: list[str] = []

        def cell(params, out):
            if stop is not None and len(calls) + 1 == stop:
                raise KeyboardInterrupt
            calls.append(json.dumps(params, sort_keys=True))
            return real(params, out)

        monkeypatch.setitem(sw.CELL_FUNCTIONS, name, cell)
        return calls

    return install


def test_appendix_a_sweep_is_the_reproduced_study(tmp_path, appendix_a_reproduction):
    res = sw.run_sweep(sw.build_sweep("appendix-a"), tmp_path / "sweep")
    assert res.cells == 22 and len(res.computed) == 22 and not res.skipped
    rep, _ = appendix_a_reproduction  # `hev-gym reproduce appendix-a`
    assert (tmp_path / "sweep" / "results.csv").read_bytes() == \
        (rep / "appendix_a.csv").read_bytes()
    doc = json.loads((tmp_path / "sweep" / "results.json").read_text())
    assert doc["name"] == "appendix-a" and len(doc["rows"]) == 490
    manifest = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    assert [c["id"] for c in manifest["cells"]][-2:] == ["conventional", "regen"]
    assert len(list((tmp_path / "sweep" / "cells").glob("*.json"))) == 22


def test_kill_then_resume_redoes_no_finished_cell(tmp_path, counted):
    sweep = sw.build_sweep("appendix-a", **SMALL_APPENDIX)
    ref = tmp_path / "uninterrupted"
    sw.run_sweep(sweep, ref)

    out = tmp_path / "killed"
    calls = counted("appendix-a", stop=3)  # the third cell is "killed"
    with pytest.raises(sw.SweepInterrupted, match="2/4 cells done"):
        sw.run_sweep(sweep, out)
    assert len(calls) == 2
    done = sorted(p.stem for p in (out / "cells").glob("*.json"))
    assert done == sorted(c.id for c in sweep.cells[:2])
    assert not (out / "results.csv").exists() and not (out / "results.json").exists()
    assert not leftovers(out)
    log = json.loads((out / "run_log.json").read_text())["runs"]
    assert len(log) == 1 and not log[0]["completed"]

    calls = counted("appendix-a")
    res = sw.run_sweep(sweep, out)
    assert len(calls) == 2  # only the two unfinished cells
    assert set(res.computed) == {c.id for c in sweep.cells[2:]}
    assert set(res.skipped) == {c.id for c in sweep.cells[:2]}
    assert files_of(out) == files_of(ref)
    assert [r["completed"] for r in json.loads((out / "run_log.json").read_text())["runs"]] \
        == [False, True]

    calls = counted("appendix-a")  # a finished sweep: nothing recomputed, same files
    sw.run_sweep(sweep, out)
    assert calls == [] and files_of(out) == files_of(ref)


def test_damaged_cell_file_is_recomputed(tmp_path, counted):
    sweep = sw.build_sweep("appendix-a", **SMALL_APPENDIX)
    out = tmp_path / "s"
    sw.run_sweep(sweep, out)
    good = files_of(out)
    first = out / "cells" / f"{sweep.cells[0].id}.json"
    corrupt_in_place(first)  # damaged on disk: not a complete file
    (out / "results.csv").unlink()
    (out / "cells" / f".{first.name}.tmp-99999").write_text("{")  # a killed write
    calls = counted("appendix-a")
    sw.run_sweep(sweep, out)
    assert len(calls) == 1 and files_of(out) == good and not leftovers(out)


def test_local_pool_writes_the_same_bytes(tmp_path):
    sweep = sw.build_sweep("appendix-a", configs="C-3")
    sw.run_sweep(sweep, tmp_path / "seq")
    sw.run_sweep(sweep, tmp_path / "pool", workers=2)
    assert files_of(tmp_path / "seq") == files_of(tmp_path / "pool")


def test_benchmark_sweep_rows_are_the_protocol(tmp_path, monkeypatch):
    monkeypatch.setenv("HEV_GYM_CACHE", str(tmp_path / "cache"))
    from hev_gym.baselines.evaluate import evaluate

    sw.run_sweep(sw.build_sweep("benchmark", **SMALL_BENCHMARK), tmp_path / "b")
    rows = json.loads((tmp_path / "b" / "results.json").read_text())["rows"]
    assert [(r["set"], r["cycle"], r["controller"]) for r in rows] == [
        ("train", "THESIS-URBAN", "rule"), ("train", "THESIS-URBAN", "thesis"),
        ("test", "ECE-15", "rule"), ("test", "ECE-15", "thesis")]
    m = evaluate("rule", "C-3", 16.0, "ECE-15", 0.8, with_dp=False)
    assert rows[2]["soc_corrected_fuel_l_per_100km"] == m["soc_corrected_fuel_l_per_100km"]
    assert rows[2]["percent_better_than_thesis"] == pytest.approx(
        100 * (1 - rows[2]["soc_corrected_fuel_l_per_100km"]
               / rows[3]["soc_corrected_fuel_l_per_100km"]))
    assert "eval_time_s" not in rows[0]
    header = (tmp_path / "b" / "results.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["controller", "seed", "config"] and len(header) == len(rows[0])


def _train_sweep_with_a_killed_run(tmp_path, seeds: str, killed_seed: int):
    """A tiny train sweep of ``seeds`` into ``tmp_path / "t"``, where a killed sweep left
    the run directory of seed ``killed_seed``: (sweep, out, that run directory)."""
    pytest.importorskip("stable_baselines3")
    from hev_gym.atomic import atomic_write, output_dir

    hp = tmp_path / "ppo.toml"
    hp.write_text(TINY_PPO, encoding="utf-8")
    sweep = sw.build_sweep("train", seeds=seeds, timesteps=64, cycles="THESIS-URBAN",
                           eval_cycles="ECE-15", hyperparams=str(hp))
    out = tmp_path / "t"
    killed = output_dir(out / "runs" / f"ppo_C-3_16kW_s{killed_seed}", owner=sw.RUN_DIR_OWNER)
    atomic_write(killed / "run.json", "{}")
    return sweep, out, killed


def test_train_sweep_one_run_per_seed(tmp_path):
    sweep, out, _ = _train_sweep_with_a_killed_run(tmp_path, "0,1", 1)
    sw.run_sweep(sweep, out)
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [(r["seed"], r["set"], r["cycle"]) for r in rows] == [
        (0, "train", "THESIS-URBAN"), (0, "test", "ECE-15"),
        (1, "train", "THESIS-URBAN"), (1, "test", "ECE-15")]
    assert rows[0]["policy_sha256"] != rows[2]["policy_sha256"]
    assert (out / rows[0]["model"]).is_file()
    again = sw.run_sweep(sweep, out)
    assert again.computed == () and len(again.skipped) == 2


def _trace(path, peak_kmh):
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = "".join(f"{t},{min(peak_kmh, 3 * t, 3 * (60 - t))}\n" for t in range(61))
    path.write_text("time_s,speed_kmh\n" + rows, encoding="utf-8")
    return path


def test_a_cycle_file_changed_since_makes_its_cells_stale(tmp_path, counted):
    """Two trace files; after the first is edited, a resumed sweep computes its cells again
    (the second's are kept), and results.* are those of a sweep run afresh on the edited
    file."""
    d1, d2 = _trace(tmp_path / "d1" / "x.csv", 40), _trace(tmp_path / "d2" / "y.csv", 30)
    options = {**SMALL_BENCHMARK, "train_cycles": str(d1), "test_cycles": str(d2),
               "controllers": "rule"}
    out = tmp_path / "s"
    sw.run_sweep(sw.build_sweep("benchmark", **options), out)
    before = (out / "results.csv").read_bytes()
    _trace(d1, 45)
    sweep = sw.build_sweep("benchmark", **options)
    calls = counted("benchmark")
    res = sw.run_sweep(sweep, out)
    assert [json.loads(c)["cycle"] for c in calls] == [str(d1.resolve())]
    assert res.skipped == (sweep.cells[1].id,) and res.computed == (sweep.cells[0].id,)
    assert (out / "results.csv").read_bytes() != before
    fresh = tmp_path / "fresh"
    sw.run_sweep(sweep, fresh)
    assert files_of(out) == files_of(fresh)
    # a file edited while the sweep runs: its cell refuses to compute another trace's figures
    _trace(d1, 50)
    with pytest.raises(ParameterError, match=r"cycle file .*d1/x\.csv changed while"):
        sw.run_cell("benchmark", sweep.cells[0].params, str(out))


def test_cells_computed_by_another_hev_gym_are_computed_again(tmp_path, counted, monkeypatch):
    """A sweep resumed after an upgrade (or an edit of the checkout) reuses no cell the
    earlier code computed: each cell's parameters hold the code's digest."""
    out, code = tmp_path / "s", sw._code_digest
    monkeypatch.setattr(sw, "_code_digest", lambda: "0" * 64)  # (an earlier hev-gym)
    sw.run_sweep(sw.build_sweep("appendix-a", configs="C-3"), out)
    monkeypatch.setattr(sw, "_code_digest", code)
    sweep = sw.build_sweep("appendix-a", configs="C-3")
    assert {c.params[sw.CODE_DIGEST] for c in sweep.cells} == {sw._code_digest()} != {"0" * 64}
    calls, said = counted("appendix-a"), []
    res = sw.run_sweep(sweep, out, log=said.append)
    assert res.skipped == () and res.computed == tuple(c.id for c in sweep.cells)
    assert f"{len(sweep.cells)} finished cell(s) to run again: computed by another hev-gym" \
        in "\n".join(said)
    assert len(calls) == len(sweep.cells)
    assert sw.run_sweep(sweep, out).computed == ()  # (then resumed as usual)


def test_a_users_file_where_the_sweep_writes_is_refused_before_any_cell(tmp_path, counted):
    sweep = sw.build_sweep("appendix-a", configs="C-3")
    for name in ("sweep.json", "run_log.json", "results.csv", "results.json",
                 f"cells/{sweep.cells[1].id}.json"):
        out = tmp_path / name.replace("/", "_")
        (out / name).parent.mkdir(parents=True)
        (out / name).write_text("the user's\n")
        calls = counted("appendix-a")
        with pytest.raises(OutputError, match=f"refusing to overwrite .*{name}"):
            sw.run_sweep(sweep, out)
        assert calls == [], name
        assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")
                      if p.name != MANIFEST) == sorted({name, name.partition("/")[0]})
        assert (out / name).read_text() == "the user's\n"


def test_a_cell_file_the_sweep_did_not_write_is_refused_not_reused(tmp_path, counted):
    """A valid cell file of this sweep's id and parameters that the sweep did not write in
    this DIR (copied from another sweep's DIR, written by hand, or copied over a cell it
    wrote) is not taken as done: refused before any cell runs, and left as it is."""
    sweep = sw.build_sweep("appendix-a", configs="C-3")
    other = tmp_path / "other"
    sw.run_sweep(sweep, other)
    name = f"cells/{sweep.cells[0].id}.json"
    by_hand = json.loads((other / name).read_text())
    by_hand["result"] = []  # the right id and parameters, a made-up result
    for how in ("copied", "by hand", "copied over its own"):
        out = tmp_path / how.replace(" ", "_")
        if how == "copied over its own":
            sw.run_sweep(sweep, out)
        (out / "cells").mkdir(parents=True, exist_ok=True)
        if how == "by hand":
            (out / name).write_text(sw._dumps(by_hand))
        else:
            shutil.copy2(other / name, out / name)
        before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
        calls = counted("appendix-a")
        with pytest.raises(OutputError, match=f"refusing to overwrite .*{name}: .*; move it "
                                              "away or choose another --out"):
            sw.run_sweep(sweep, out)
        assert calls == [], how
        assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before, how


def test_a_users_empty_manifest_in_a_run_dir_is_refused_not_removed(tmp_path, counted):
    """A run directory of an interrupted sweep holding a user's directory with an empty
    ``.hev-gym-outputs`` (was: both removed, as if hev-gym's): refused before any cell."""
    sweep, out, killed = _train_sweep_with_a_killed_run(tmp_path, "0", 0)
    (killed / "notes").mkdir()
    (killed / "notes" / MANIFEST).write_text("")
    calls = counted("train")
    with pytest.raises(OutputError, match=r"notes/\.hev-gym-outputs is not hev-gym's manifest"):
        sw.run_sweep(sweep, out)
    assert calls == [] and (killed / "notes" / MANIFEST).read_text() == ""


def test_a_sweep_dir_moved_elsewhere_still_resumes(tmp_path, counted):
    """Renamed, a DIR keeps its files (inode, size, time): its cells are still its own."""
    sweep = sw.build_sweep("appendix-a", configs="C-3")
    calls = counted("appendix-a", stop=2)
    with pytest.raises(sw.SweepInterrupted):
        sw.run_sweep(sweep, tmp_path / "a")
    (tmp_path / "a").rename(tmp_path / "b")
    calls = counted("appendix-a")
    res = sw.run_sweep(sweep, tmp_path / "b")
    assert len(calls) == 1 and res.skipped == (sweep.cells[0].id,)


def test_a_sweep_is_completed_only_once_its_results_are_written(tmp_path):
    import dataclasses

    def full_disk(rows):
        raise OSError(28, "No space left on device")

    sweep = sw.build_sweep("appendix-a", configs="C-3")
    out = tmp_path / "s"
    with pytest.raises(OSError, match="No space left"):
        sw.run_sweep(dataclasses.replace(sweep, csv=full_disk), out)
    assert not (out / "results.csv").exists()
    assert [r["completed"] for r in json.loads((out / "run_log.json").read_text())["runs"]] \
        == [False]
    sw.run_sweep(sweep, out)
    assert [r["completed"] for r in json.loads((out / "run_log.json").read_text())["runs"]] \
        == [False, True]


def test_cli_sweep_and_its_user_errors(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["sweep", "appendix-a", "--configs", "C-3", "--out", str(out), "--quiet"]) == 0
    assert "2 cells (2 computed, 0 already done)" in capsys.readouterr().out
    for argv, msg in [
        (["sweep", "appendix-a", "--out", str(out)], "holds another sweep"),
        (["sweep", "appendix-a", "--configs", "X-9", "--out", str(tmp_path / "x")],
         "unknown hybrid"),
        (["sweep", "appendix-a", "--seeds", "1", "--out", str(tmp_path / "x")],
         "do not apply to sweep 'appendix-a'"),
        (["sweep", "appendix-a", "--address", "a:1", "--out", str(tmp_path / "x")],
         "--address applies to --backend ray only"),
        (["sweep", "appendix-a", "--workers", "0", "--out", str(tmp_path / "x")],
         "--workers must be"),
        (["sweep", "benchmark", "--controllers", "nope", "--out", str(tmp_path / "x")],
         "unknown controller"),
    ]:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1, err


# ---------------------------------------------------------------------------- Ray
@pytest.fixture(scope="module")
def ray_instance():
    """A local Ray instance of 2 CPUs for the module (the [distributed] extra)."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.parametrize("name, options", [("appendix-a", SMALL_APPENDIX),
                                           ("benchmark", SMALL_BENCHMARK)])
def test_ray_backend_writes_the_same_bytes_as_local(ray_instance, tmp_path, monkeypatch,
                                                    name, options):
    sweep = sw.build_sweep(name, **options)
    sw.run_sweep(sweep, tmp_path / "local")
    res = sw.run_sweep(sweep, tmp_path / "ray", backend="ray", workers=2)
    assert len(res.computed) == len(sweep.cells)
    assert files_of(tmp_path / "ray") == files_of(tmp_path / "local")
    assert not leftovers(tmp_path / "ray")
    log = json.loads((tmp_path / "ray" / "run_log.json").read_text())["runs"]
    assert log[-1]["backend"] == "ray" and log[-1]["completed"]
    assert ray_instance.is_initialized()  # an instance the sweep did not start is left up


def test_ray_backend_resumes_a_local_sweep(ray_instance, tmp_path, counted):
    sweep = sw.build_sweep("appendix-a", **SMALL_APPENDIX)
    sw.run_sweep(sweep, tmp_path / "ref")
    calls = counted("appendix-a", stop=2)
    with pytest.raises(sw.SweepInterrupted):
        sw.run_sweep(sweep, tmp_path / "s")
    assert len(calls) == 1
    res = sw.run_sweep(sweep, tmp_path / "s", backend="ray")
    assert len(res.skipped) == 1 and len(res.computed) == 3
    assert files_of(tmp_path / "s") == files_of(tmp_path / "ref")


def test_ray_backend_joins_a_running_instance_by_address(ray_instance, tmp_path):
    """A second driver (the CLI, in its own process) on the module's instance (--address)."""
    address = ray_instance.get_runtime_context().gcs_address
    sweep = sw.build_sweep("appendix-a", configs="C-3")
    sw.run_sweep(sweep, tmp_path / "local")
    proc = subprocess.run(
        [sys.executable, "-m", "hev_gym.cli", "sweep", "appendix-a", "--configs", "C-3",
         "--out", str(tmp_path / "ray"), "--backend", "ray", "--address", address, "--quiet"],
        capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "2 cells (2 computed" in proc.stdout
    assert files_of(tmp_path / "ray") == files_of(tmp_path / "local")
    log = json.loads((tmp_path / "ray" / "run_log.json").read_text())["runs"]
    assert log[-1]["address"] == address
    assert ray_instance.is_initialized()  # the instance it joined is still up
