"""The soak test (``scripts/soak.py``): a tiny budget in the default run, 10^8 steps marked slow.

The tiny runs go through the script's own ``main``/``run_soak`` and check the record's
invariants; one test breaks the env on purpose to show that the checks can fail.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from hev_gym.cycles import list_cycles
from hev_gym.envs.common import ACTION_TYPES
from hev_gym.envs.vector import PowerManagerVectorEnv
from hev_gym.plant.powertrain import list_configs

REPO = Path(__file__).resolve().parent.parent


def _soak_module():
    spec = importlib.util.spec_from_file_location("soak", REPO / "scripts" / "soak.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


SOAK = _soak_module()


def _assert_clean(rec: dict) -> None:
    assert rec["ok"], rec["failures"]
    assert rec["failures"] == []
    assert rec["nonfinite_count"] == 0
    assert rec["observations_outside_space"] == 0
    assert rec["soc_window_violations"] == 0
    assert rec["max_soc_violation"] == 0.0
    assert 0.6 <= rec["soc_min_seen"] <= rec["soc_max_seen"] <= 1.0
    a = rec["audit"]
    assert a["failures"] == 0 and a["replay_failures"] == 0
    assert a["max_step_relative_residual"] <= a["rtol"] == 1e-9
    assert a["max_episode_relative_residual"] <= a["rtol"]
    assert a["max_replay_difference"] <= a["replay_tolerance"]


def test_tiny_soak_covers_every_config_action_type_and_cycle(tmp_path):
    out = tmp_path / "soak.json"
    assert SOAK.main(["--steps", "20000", "--envs", "8", "--seed", "3", "--out", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert not list(tmp_path.glob("*.tmp"))  # the atomic write left nothing behind
    _assert_clean(rec)
    assert rec["steps_requested"] == 20_000 <= rec["env_steps"]
    assert rec["configs"] == list_configs() and len(rec["configs"]) == 11
    assert rec["cycles"] == list_cycles()
    assert sorted(rec["per_pair"]) == sorted(
        f"{c}/{a}" for c in list_configs() for a in ACTION_TYPES
    )
    assert sum(p["env_steps"] for p in rec["per_pair"].values()) == rec["env_steps"]
    assert rec["clipped_actions"] > 0  # the clipping path ran
    a = rec["audit"]
    assert a["audited_sub_env_fraction"] == 1.0
    assert a["audited_plant_steps"] == rec["plant_steps"] == rec["env_steps"]  # no episode ended
    assert a["audited_episodes"] == len(rec["per_pair"]) * 8  # every pair, 8 sub-envs each
    assert rec["commit"]["sha"] is None or len(rec["commit"]["sha"]) == 40
    assert rec["machine"]["cpu_count"] >= 1 and rec["wall_s"] > 0


def test_tiny_soak_finishes_episodes_and_audits_each():
    rec = SOAK.run_soak(steps=8_000, envs=4, seed=1, configs=["P-2", "SP-3"],
                        cycles=["ECE-15", "THESIS-URBAN"])
    _assert_clean(rec)
    assert rec["episodes_finished"] >= 16
    assert sum(rec["episodes_per_cycle"].values()) == rec["episodes_finished"]
    assert rec["cycles_without_finished_episode"] == []
    a = rec["audit"]
    assert a["audited_episodes_finished"] == rec["episodes_finished"]
    # every plant step the env took was replayed (autoreset steps take none)
    assert a["audited_plant_steps"] == rec["plant_steps"] < rec["env_steps"]


def test_a_sample_of_sub_envs_is_audited():
    rec = SOAK.run_soak(steps=4_000, envs=8, configs=["C-3"], cycles=["ECE-15"],
                        check_audit_every=4)
    _assert_clean(rec)
    assert rec["audit"]["audited_sub_env_fraction"] == 0.25
    assert rec["audit"]["audited_plant_steps"] * 4 == rec["plant_steps"]


def test_the_checks_catch_a_broken_env(monkeypatch):
    step = PowerManagerVectorEnv.step
    calls = []

    def broken(self, actions):
        obs, reward, terminated, truncated, info = step(self, actions)
        calls.append(1)
        if len(calls) == 5:
            reward = reward.copy()
            reward[1] = np.nan
            info["soc"] = info["soc"].copy()
            info["soc"][2] = 1.25  # outside the window, and not what the plant computed
        return obs, reward, terminated, truncated, info

    monkeypatch.setattr(PowerManagerVectorEnv, "step", broken)
    rec = SOAK.run_soak(steps=400, envs=4, configs=["P-1"], cycles=["ECE-15"])
    assert not rec["ok"]
    assert rec["nonfinite_count"] == 1
    assert rec["soc_window_violations"] == 1
    assert rec["max_soc_violation"] == pytest.approx(0.25)
    assert rec["audit"]["replay_failures"] >= 1
    assert {"finite", "soc_window", "replay"} <= {f["check"] for f in rec["failures"]}


@pytest.mark.slow
def test_full_soak_of_10_to_the_8_env_steps(tmp_path):
    out = tmp_path / "soak.json"
    assert SOAK.main(["--out", str(out)]) == 0
    rec = json.loads(out.read_text())
    _assert_clean(rec)
    assert rec["env_steps"] >= 100_000_000
    assert rec["audit"]["audited_episodes_finished"] == rec["episodes_finished"]
    assert rec["cycles_without_finished_episode"] == []  # every cycle's episode end ran
