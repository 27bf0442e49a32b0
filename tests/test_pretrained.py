"""The shipped agents' layout (one directory per benchmark track), its package data, and which
agent ``--policy pretrained`` takes."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import sys
import zipfile
from pathlib import Path, PurePosixPath

import numpy as np
import pytest

from hev_gym.agents import artifact
from hev_gym.agents.artifact import (
    META_MEMBER,
    PRETRAINED,
    RANKING,
    agent_track,
    load_agent,
    pretrained_path,
    pretrained_paths,
    read_metadata,
)
from hev_gym.baselines.evaluate import TRACKS

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_agents_lie_in_their_tracks_directory_with_a_true_manifest():
    assert not list(PRETRAINED.glob("*.zip"))  # none outside a track directory
    zips = sorted(PRETRAINED.glob("**/*.zip"))
    assert zips, "no shipped agent"
    for p in zips:
        assert p.parent.name in TRACKS and p.parent.parent == PRETRAINED, p
        assert agent_track(read_metadata(p)) == p.parent.name, p
        assert p.with_name(f"{p.stem}.curve.csv").is_file(), p
    for track in TRACKS:
        d = PRETRAINED / track
        here = sorted(p.name for p in d.glob("*.zip")) if d.is_dir() else []
        if not here:
            continue
        listed = re.findall(r"^\| `([^`]+\.zip)` \|", (d / "MANIFEST.md").read_text(),
                            flags=re.M)
        assert sorted(listed) == here, track
        # each command's output directory as <out>/NAME: no path of the training machine
        commands = re.findall(r"\| `(hev-gym train [^`]+)` \|$", (d / "MANIFEST.md").read_text(),
                              flags=re.M)
        assert len(commands) == len(here), track
        for c in commands:
            out = shlex.split(c)[shlex.split(c).index("--out") + 1]
            assert out.startswith("<out>/") and "/" not in out[len("<out>/"):], c
    # the existing (EMA, GEN) agents are the thesis track
    assert [p.name for p in pretrained_paths("C-3", 16, track="ema_gen")] == [
        f"C-3_16kW_s{s}.zip" for s in (0, 1, 2)]


def test_the_shipped_ranking_names_shipped_agents():
    path = PRETRAINED / RANKING
    if not path.is_file():
        pytest.skip("no ranking shipped: --policy pretrained takes the fallback rule")
    doc = json.loads(path.read_text())
    assert doc["format"] == "hev-gym-agent-ranking/1" and not doc["quick"]
    for e in doc["agents"]:
        assert (PRETRAINED / e["file"]).is_file(), e["file"]
        assert not Path(e["file"]).is_absolute()
    for config in {e["config"] for e in doc["agents"]}:
        ranks = sorted(e["rank"] for e in doc["agents"] if e["config"] == config)
        assert ranks == list(range(1, len(ranks) + 1))


def test_package_data_covers_every_shipped_file():
    if sys.version_info >= (3, 11):
        import tomllib
    else:
        import tomli as tomllib
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = data["tool"]["setuptools"]["package-data"]["hev_gym.agents"]
    for p in PRETRAINED.glob("**/*"):
        if p.is_dir():
            continue
        rel = PurePosixPath(p.relative_to(ROOT / "agents").as_posix())
        assert any(len(PurePosixPath(pat).parts) == len(rel.parts) and rel.match(pat)
                   for pat in patterns), rel


def _with_action_type(src: Path, dest: Path, action_type: str) -> Path:
    """A copy of agent file ``src`` whose metadata says it was trained on ``action_type``
    (enough for the layout's rules; its model is not loaded)."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item)
            if item.filename == META_MEMBER:
                meta = json.loads(raw)
                meta.setdefault("env_kwargs", {})["action_type"] = action_type
                raw = json.dumps(meta).encode()
            zout.writestr(item, raw)
    return dest


@pytest.fixture()
def layout(tmp_path, monkeypatch):
    """ema_gen/ with seeds 0 and 1 (copies of the shipped agents), power_split/ seed 0."""
    root = tmp_path / "pretrained"
    for seed in (0, 1):
        (root / "ema_gen").mkdir(parents=True, exist_ok=True)
        shutil.copy(PRETRAINED / "ema_gen" / f"C-3_16kW_s{seed}.zip",
                    root / "ema_gen" / f"C-3_16kW_s{seed}.zip")
    _with_action_type(PRETRAINED / "ema_gen" / "C-3_16kW_s0.zip",
                      root / "power_split" / "C-3_16kW_s0.zip", "equivalence_factor")
    monkeypatch.setattr(artifact, "PRETRAINED", root)
    return root


def _rank(root: Path, files: list[str]) -> None:
    (root / RANKING).write_text(json.dumps({"agents": [
        {"config": "C-3", "em_kw": 16.0, "file": f, "rank": k}
        for k, f in enumerate(files, 1)]}))


def test_pretrained_prefers_the_ranking_then_the_power_split_track(layout):
    rel = lambda p: p.relative_to(layout).as_posix()  # noqa: E731
    assert [rel(p) for p in artifact.pretrained_paths("C-3", 16)] == [
        "ema_gen/C-3_16kW_s0.zip", "ema_gen/C-3_16kW_s1.zip", "power_split/C-3_16kW_s0.zip"]
    # no ranking: the power-split track's lowest seed
    assert rel(pretrained_path("C-3", 16)) == "power_split/C-3_16kW_s0.zip"
    # a ranking of exactly what is shipped: its first
    _rank(layout, ["ema_gen/C-3_16kW_s1.zip", "power_split/C-3_16kW_s0.zip",
                   "ema_gen/C-3_16kW_s0.zip"])
    assert rel(pretrained_path("C-3", 16)) == "ema_gen/C-3_16kW_s1.zip"
    # stale (an agent shipped since is not ranked): the fallback rule
    _rank(layout, ["ema_gen/C-3_16kW_s1.zip", "ema_gen/C-3_16kW_s0.zip"])
    assert rel(pretrained_path("C-3", 16)) == "power_split/C-3_16kW_s0.zip"
    (layout / RANKING).write_text("{not json")
    assert rel(pretrained_path("C-3", 16)) == "power_split/C-3_16kW_s0.zip"
    # no power-split agent: the (EMA, GEN) track's lowest seed
    shutil.rmtree(layout / "power_split")
    (layout / RANKING).unlink()
    assert rel(pretrained_path("C-3", 16)) == "ema_gen/C-3_16kW_s0.zip"


def test_evaluate_pretrained_drives_the_chosen_agent(layout, tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    from hev_gym.baselines.evaluate import evaluate

    monkeypatch.setenv("HEV_GYM_CACHE", str(tmp_path / "cache"))
    _rank(layout, ["ema_gen/C-3_16kW_s1.zip", "power_split/C-3_16kW_s0.zip",
                   "ema_gen/C-3_16kW_s0.zip"])
    r = evaluate("pretrained", "C-3", 16, "THESIS-URBAN", with_dp=False)
    assert r["agent_file"] == str(layout / "ema_gen" / "C-3_16kW_s1.zip")
    assert r["track"] == "ema_gen" and r["knows_cycle"] is False


@pytest.mark.parametrize("track", ["ema_gen", "power_split"])
def test_shipped_agent_acts_as_sb3_predict_bit_for_bit(track):
    agent = load_agent(PRETRAINED / track / "C-3_16kW_s0.zip")
    obs = np.random.default_rng(3).uniform(-1.0, 1.0, (64, 7)).astype(np.float32)
    for batch in (obs, obs[0], obs[:1], obs.astype(np.float64), obs[5].tolist()):
        expected = np.asarray(agent.model.predict(np.asarray(batch), deterministic=True)[0],
                              dtype=np.float32)
        np.testing.assert_array_equal(agent.predict(batch)[0], expected)
    # a shape the network cannot take gets stable-baselines3's own error
    with pytest.raises(ValueError, match="Unexpected observation shape"):
        agent.predict(np.zeros(14, dtype=np.float32))


def test_an_agent_file_is_loaded_once_per_process_until_it_changes(tmp_path):
    """load_policy keeps the agents it loaded (a benchmark's worker drives each on many
    cycles) and loads a file again once it has changed."""
    shipped = artifact.pretrained_paths("C-3", 16.0)[0]
    path = tmp_path / shipped.name
    shutil.copyfile(shipped, path)
    first = artifact.load_policy(f"agent:{path}", "C-3", 16.0).policy
    assert artifact.load_policy(f"agent:{path}", "C-3", 16.0).policy is first
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    again = artifact.load_policy(f"agent:{path}", "C-3", 16.0).policy
    assert again is not first and again.path == path


def test_an_agent_is_loaded_to_act_without_its_optimizers():
    """load_agent gives the network stable-baselines3's own load gives, without building the
    optimizers (which import torch._dynamo: checked in a fresh process); using one says how
    to load the file for training."""
    import subprocess

    from stable_baselines3 import PPO

    path = PRETRAINED / "power_split" / "C-3_16kW_s0.zip"
    agent = load_agent(path)
    ours, theirs = agent.model.policy.state_dict(), PPO.load(path, device="cpu").policy.state_dict()
    assert ours.keys() == theirs.keys()
    assert all(np.array_equal(ours[k].numpy(), theirs[k].numpy()) for k in ours)
    with pytest.raises(AttributeError, match=r"'zero_grad'.*<Algorithm>\.load\(path\) to train"):
        agent.model.policy.optimizer.zero_grad()
    probe = (f"import sys, numpy as np\nfrom hev_gym.agents.artifact import load_agent\n"
             f"agent = load_agent({str(path)!r})\nagent.predict(np.zeros(7, np.float32))\n"
             f"print('torch._dynamo' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, cwd=ROOT.parent)
    assert out.stdout.split() == ["False"], out
