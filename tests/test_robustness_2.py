"""Robustness, second pass (issue 12): nothing lost, nothing absurd, everything bounded.

Each test exercises a class of ``docs/robustness.md`` (more than the issue's example). The
helpers of the first pass (``tests/test_robustness.py``) are reused.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hev_gym.atomic import MANIFEST, OutputError, atomic_write, output_dir, remove_output
from hev_gym.cli import main
from tests.test_robustness import TRAIN_ARGS, _small_ppo, one_line_error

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
