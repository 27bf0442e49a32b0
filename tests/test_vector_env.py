"""The native vector env: identical to N single envs, one plant call per plant step."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode, VectorEnv

import hev_gym  # noqa: F401  (registers the ids)
from hev_gym.envs.vector import PowerManagerVectorEnv
from hev_gym.envs.wrappers import ThesisDiscreteVectorActions
from hev_gym.errors import HevGymError

ENV_ID = "hev_gym/PowerManager-v0"
URBAN = "THESIS-URBAN"  # 200 s; ECE-15 is 195 s, so sub-envs on both drift apart


def make_vec(num_envs, mode="vector_entry_point", **kw):
    kw.setdefault("cycle", URBAN)
    return gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode=mode, **kw)


def assert_same(a, b, path=""):
    """Exact equality of nested step data (arrays: dtype, shape and values)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), (path, sorted(a.keys() ^ b.keys()))
        for k in a:
            assert_same(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), path
        assert (a.dtype, a.shape) == (b.dtype, b.shape), (path, a.dtype, b.dtype, a.shape)
        if a.dtype == object:
            assert list(a) == list(b), path
        else:
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), (path, a, b)
    else:
        assert type(a) is type(b) and a == b, (path, a, b)


def test_make_vec_gives_the_native_vector_env():
    envs = make_vec(3)
    assert isinstance(envs, PowerManagerVectorEnv) and isinstance(envs, VectorEnv)
    assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert envs.num_envs == 3
    assert envs.action_space.shape == (3, 2) and envs.action_space.dtype == np.float32
    assert envs.observation_space.shape == (3, 7)
    assert envs.single_observation_space == gym.make(ENV_ID, cycle=URBAN).observation_space
    with pytest.raises(ResetNeeded):
        envs.step(np.zeros((3, 2), np.float32))
    with pytest.raises(HevGymError, match="num_envs"):
        PowerManagerVectorEnv(num_envs=0)


CASES = {
    "default": {},
    "two cycles, SOC range": {"cycle": [URBAN, "ECE-15"], "soc_init": (0.62, 0.98)},
    "options": {"cycle": ["ECE-15", URBAN], "book_keeper": True, "preview_s": 4,
                "decision_interval_s": 7},
    "block window, merit": {"reward": "thesis-merit", "window_mode": "block",
                            "fuel_window_s": 30, "book_keeper": True, "duration_s": 333,
                            "decision_interval_s": 10},
    "SOC limit": {"soc_init": (0.6, 0.64), "terminate_on_soc_limit": True,
                  "cycle": [URBAN, "ECE-15"]},
}


@pytest.mark.parametrize("case", list(CASES))
def test_identical_to_single_envs(case):
    kw = CASES[case]
    n = 4
    native = make_vec(n, **kw)
    sync = make_vec(n, mode="sync", **kw)
    assert_same(native.reset(seed=5), sync.reset(seed=5))
    rng = np.random.default_rng(1)
    ends = 0
    for k in range(230):
        actions = rng.uniform(-0.1, 1.1, (n, 2)).astype(np.float32)
        if case == "SOC limit":
            actions[:, 0] = 1.0  # drain the battery
        a, b = native.step(actions), sync.step(actions)
        assert_same(a, b, f"step {k}")
        ends += int(np.sum(a[2] | a[3]))
    assert ends >= 1  # autoresets were exercised


@pytest.mark.parametrize("case", list(CASES))
def test_observation_table_gives_the_observations_built_per_step(case, monkeypatch):
    """The observation table of the fields that depend on the time only
    (PowerManagerVectorEnv._build_obs_table) changes nothing: the same trajectories with
    every observation built per step."""
    from hev_gym.envs import vector

    def trajectory():
        envs = make_vec(4, **CASES[case])
        out = [envs.reset(seed=5)]
        rng = np.random.default_rng(1)
        for k in range(230):
            actions = rng.uniform(-0.1, 1.1, (4, 2)).astype(np.float32)
            if case == "SOC limit":
                actions[:, 0] = 1.0  # drain the battery
            out.append(envs.step(actions))
            if k == 150:  # a cycle the env did not know yet: the table grows
                out.append(envs.reset(options={"cycle": "NEDC", "reset_mask": np.array(
                    [True, False, True, False])}))
        return envs, out

    envs, with_table = trajectory()
    assert envs._obs_table is not None
    monkeypatch.setattr(vector, "_OBS_TABLE_MAX", 0)
    envs, without = trajectory()
    assert envs._obs_table is None
    assert_same(without, with_table)


def test_seeds_derive_from_the_reset_seed():
    kw = {"cycle": [URBAN, "ECE-15"], "soc_init": (0.6, 1.0)}
    envs = make_vec(4, **kw)
    _, infos = envs.reset(seed=100)
    singles = [gym.make(ENV_ID, **kw).reset(seed=100 + i)[1] for i in range(4)]
    assert list(infos["cycle"]) == [s["cycle"] for s in singles]
    assert infos["soc"].tolist() == [s["soc"] for s in singles]
    _, infos = envs.reset(seed=[100, None, 102, 103])
    assert infos["soc"][2] == singles[2]["soc"]
    with pytest.raises(HevGymError, match="num_envs=4"):
        envs.reset(seed=[1, 2])


def test_autoreset_next_step():
    envs = make_vec(2, cycle=["ECE-15"], repetitions=1)
    obs0, _ = envs.reset(seed=0)
    a = np.full((2, 2), 0.5, np.float32)
    for k in range(1, 196):
        obs, reward, terminated, truncated, infos = envs.step(a)
        assert truncated.tolist() == [k == 195] * 2 and not terminated.any()
    assert infos["_episode_metrics"].tolist() == [True, True]
    assert infos["episode_metrics"]["duration_s"].tolist() == [195.0, 195.0]
    obs, reward, terminated, truncated, infos = envs.step(a)  # the autoreset step
    assert_same(obs, obs0)
    assert reward.tolist() == [0.0, 0.0]
    assert not terminated.any() and not truncated.any()
    assert list(infos["cycle"]) == ["ECE-15", "ECE-15"]
    assert set(infos) == {"cycle", "_cycle", "soc", "_soc"}  # reset infos only, as in sync
    assert infos["_soc"].tolist() == [True, True]
    *_, infos = envs.step(a)  # and on it goes
    assert infos["_fuel_g"].all() and infos["time_s"].tolist() == [1.0, 1.0]


def test_one_plant_call_per_plant_step():
    envs = make_vec(8, cycle=[URBAN, "ECE-15"], decision_interval_s=5)
    envs.reset(seed=0)
    calls = []
    real = envs._stepper.step_lean

    def counting(*args, **kwargs):
        calls.append(args[0].shape)
        return real(*args, **kwargs)

    envs._stepper.step_lean = counting
    for _ in range(10):
        envs.step(np.full((8, 2), 0.5, np.float32))
    assert len(calls) == 50 and set(calls) == {(8,)}


def test_actions_are_checked_and_clipping_reported():
    envs = make_vec(3)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
        envs.step(np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="finite"):
        envs.step(np.array([[0.5, np.nan], [0.5, 0.5], [0.5, 0.5]], np.float32))
    with pytest.raises(ValueError, match="finite"):
        envs.step(np.array([[0.5, 0.5], [np.inf, 0.5], [0.5, 0.5]], np.float32))
    *_, infos = envs.step(np.array([[0.5, 1.5], [0.5, 0.5], [-1, 0.5]], np.float32))
    assert infos["action_clipped"].tolist() == [True, False, True]
    np.testing.assert_array_equal(infos["action"], [[0.5, 1.0], [0.5, 0.5], [0.0, 0.5]])


def test_reset_mask_and_reset_options():
    kw = {"cycle": [URBAN, "ECE-15"], "soc_init": (0.7, 0.9)}
    envs, sync = make_vec(3, **kw), make_vec(3, mode="sync", **kw)
    assert_same(envs.reset(seed=1), sync.reset(seed=1))
    a = np.full((3, 2), 0.4, np.float32)
    for _ in range(20):
        assert_same(envs.step(a), sync.step(a))
    mask = np.array([False, True, False])
    assert_same(envs.reset(options={"reset_mask": mask.copy()}),
                sync.reset(options={"reset_mask": mask.copy()}))
    for _ in range(5):
        assert_same(envs.step(a), sync.step(a))
    opts = {"cycle": "NEDC", "soc_init": 0.75}  # a cycle the env did not know yet
    assert_same(envs.reset(seed=2, options=dict(opts)), sync.reset(seed=2, options=dict(opts)))
    for _ in range(5):
        assert_same(envs.step(a), sync.step(a))
    with pytest.raises(HevGymError, match="reset_mask"):
        envs.reset(options={"reset_mask": np.zeros(3, bool)})


def test_observations_in_space_and_fresh():
    envs = make_vec(5, cycle=[URBAN, "ECE-15"], book_keeper=True, preview_s=3)
    obs, _ = envs.reset(seed=0)
    rng = np.random.default_rng(0)
    previous = None
    for _ in range(210):
        obs, reward, _, _, infos = envs.step(rng.uniform(0, 1, (5, 2)).astype(np.float32))
        assert obs in envs.observation_space
        assert obs.dtype == np.float32 and obs.flags.c_contiguous
        assert reward.dtype == np.float64
        if previous is not None:
            assert not np.shares_memory(obs, previous[0])
            assert not np.shares_memory(infos["fuel_g"], previous[1]["fuel_g"])
        previous = (obs, infos)


def test_pickle_and_continue_identically():
    envs = make_vec(3, cycle=[URBAN, "ECE-15"], soc_init=(0.7, 0.9), book_keeper=True)
    envs.reset(seed=4)
    rng = np.random.default_rng(2)
    actions = rng.uniform(0, 1, (260, 3, 2)).astype(np.float32)
    for a in actions[:60]:
        envs.step(a)
    clone = pickle.loads(pickle.dumps(envs))
    for a in actions[60:]:
        assert_same(envs.step(a), clone.step(a))


def test_thesis_discrete_vector_actions():
    envs = ThesisDiscreteVectorActions(make_vec(3))
    assert envs.action_space == gym.spaces.MultiDiscrete([25, 25, 25])
    envs.reset(seed=0)
    *_, infos = envs.step(np.array([0, 13, 24]))
    np.testing.assert_array_equal(infos["action"], [[0, 0], [0.5, 0.75], [1, 1]])
    with pytest.raises(ValueError, match=r"0 \.\.\. 24"):
        envs.step(np.array([0, 25, 1]))
