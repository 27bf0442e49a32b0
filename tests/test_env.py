"""hev_gym/PowerManager-v0: API conformance, episode ends, observation, reward, metrics."""

from __future__ import annotations

import math
import pickle
import re
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import hev_gym
from hev_gym.cycles import Cycle
from hev_gym.envs import book_keeper as bkm
from hev_gym.envs.observation import (
    DOC_PREVIEW_LABEL,
    observation_fields,
    parse_observation_table,
    render_observation_table,
)
from hev_gym.envs.power_manager import PowerManagerEnv
from hev_gym.envs.reward import REWARD_FAMILIES, render_reward_table
from hev_gym.envs.wrappers import THESIS_ACTIONS, ThesisDiscreteActions, action_index
from hev_gym.errors import HevGymError
from hev_gym.plant.simulation import SOC_CORRECTION_EFFICIENCY
from hev_gym.plant.stepper import CycleStepper

ENV_ID = "hev_gym/PowerManager-v0"
URBAN = "THESIS-URBAN"  # 200 s
REGISTERED = sorted(k for k in gym.registry if k.startswith("hev_gym/"))
DOCS = Path(__file__).resolve().parent.parent / "docs" / "env.md"
SB3_ACTION_ADVICE = "We recommend you to use a symmetric and normalized Box action space"


def make(env_id=ENV_ID, **kw) -> gym.Env:
    kw.setdefault("cycle", URBAN)
    return gym.make(env_id, **kw)


def run_episode(env, actions=None, seed=0, options=None):
    """Steps until the episode ends; returns the list of step tuples."""
    env.reset(seed=seed, options=options)
    out = []
    k = 0
    while True:
        a = np.array([0.5, 0.3], np.float32) if actions is None else actions(k)
        step = env.step(a)
        out.append(step)
        k += 1
        if step[2] or step[3]:
            return out


def assert_same(a, b, path=""):
    """Exact equality of nested step data (arrays: dtype, shape and values)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), (path, a.keys(), b.keys())
        for k in a:
            assert_same(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, path
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), path
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), path
    else:
        assert type(a) is type(b) and a == b, (path, a, b)


# ---------------------------------------------------------------------------- registration


def test_import_registers_the_id():
    assert ENV_ID in gym.registry
    assert REGISTERED == [ENV_ID]
    env = gym.make(ENV_ID, config="C-3", em_kw=16, cycle="NEDC")
    assert isinstance(env.unwrapped, PowerManagerEnv)
    assert env.unwrapped.settings.cycles[0].name == "NEDC"
    assert env.action_space == gym.spaces.Box(0.0, 1.0, (2,), np.float32)


@pytest.mark.parametrize("env_id", REGISTERED)
@pytest.mark.parametrize(
    "kw", [{}, {"cycle": URBAN, "book_keeper": True, "preview_s": 5, "decision_interval_s": 7}]
)
def test_gymnasium_check_env_no_warnings(env_id, kw):
    env = gym.make(env_id, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", REGISTERED)
def test_sb3_check_env(env_id):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(env_id, cycle=URBAN, book_keeper=True, preview_s=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(env.unwrapped, warn=False)
        # SB3 agents want actions in [-1, 1]: rescaled, every check passes without a warning
        rescaled = gym.wrappers.RescaleAction(env.unwrapped, np.float32(-1.0), np.float32(1.0))
        sb3_checker.check_env(rescaled, warn=True)
    # on the raw env, warn=True gives exactly one advice: SB3 prefers [-1, 1] to our [0, 1]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_checker.check_env(env.unwrapped, warn=True)
    assert [str(w.message)[: len(SB3_ACTION_ADVICE)] for w in caught] == [SB3_ACTION_ADVICE]


# ---------------------------------------------------------------------------- determinism, pickling


def _random_actions(seed):
    rng = np.random.default_rng(seed)
    return lambda k: rng.uniform(-0.2, 1.2, 2).astype(np.float32)


@pytest.mark.parametrize("env_id", REGISTERED)
def test_same_seed_same_trajectory(env_id):
    kw = {"cycle": [URBAN, "ECE-15"], "soc_init": (0.65, 0.95), "book_keeper": True,
          "preview_s": 4}
    a = run_episode(make(env_id, **kw), _random_actions(1), seed=11)
    b = run_episode(make(env_id, **kw), _random_actions(1), seed=11)
    assert_same(a, b)
    starts = {make(env_id, **kw).reset(seed=s)[1]["soc"] for s in range(5)}
    assert len(starts) == 5  # the seed draws the initial SOC


@pytest.mark.parametrize("env_id", REGISTERED)
def test_pickle_and_continue_identically(env_id):
    env = make(env_id, book_keeper=True, preview_s=3, cycle=[URBAN, "ECE-15"],
               soc_init=(0.7, 0.9))
    env.reset(seed=3)
    act = _random_actions(5)
    for k in range(57):
        env.step(act(k))
    clone = pickle.loads(pickle.dumps(env))
    for k in range(300):
        a = act(k)
        x, y = env.step(a), clone.step(a)
        assert_same(x, y)
        if x[2] or x[3]:
            assert_same(env.reset(), clone.reset())


@pytest.mark.parametrize("kw", [
    {"decision_interval_s": 7, "soc_init": 0.605, "terminate_on_soc_limit": True,
     "cycle": "US06", "em_kw": 40.0},
    {"book_keeper": True, "preview_s": 4, "window_mode": "block", "fuel_window_s": 20,
     "decision_interval_s": 3, "cycle": [URBAN, "ECE-15"], "repetitions": 2},
    {"duration_s": 333, "cycle": "ECE-15", "soc_init": (0.6, 0.9)},
])
def test_observation_table_gives_the_observations_built_per_step(kw, monkeypatch):
    """The per-cycle table of the time-only fields (PowerManagerEnv._obs_table_of_episode)
    changes no observation: the same trajectories without it (every observation built and
    normalised per step), off its grid too (a termination inside a decision interval)."""
    from hev_gym.envs import power_manager

    def trajectory():
        env = make(**kw)
        act = _random_actions(2)
        out = [env.reset(seed=4)]
        for k in range(400):
            out.append(env.step(act(k)))
            if out[-1][2] or out[-1][3]:
                out.append(env.reset(options={"cycle": "ECE-15"} if k % 2 else None))
        return out

    assert make(**kw).unwrapped._obs_table is not None
    with_table = trajectory()
    monkeypatch.setattr(power_manager, "_OBS_TABLE_MAX", 0)
    assert make(**kw).unwrapped._obs_table is None
    assert_same(trajectory(), with_table)
    if kw.get("terminate_on_soc_limit"):
        ends = [s[4]["time_s"] for s in with_table if len(s) == 5 and s[2]]
        assert ends and any(t % 7 for t in ends)  # a termination off the table's grid


# ---------------------------------------------------------------------------- episode ends


def test_truncation_exactly_at_the_cycle_end():
    env = make()  # THESIS-URBAN: 200 one-second steps
    env.reset(seed=0)
    for k in range(1, 201):
        _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        assert terminated is False
        assert truncated is (k == 200)
    assert info["time_s"] == 200.0
    assert info["episode_metrics"]["duration_s"] == 200.0
    with pytest.raises(ResetNeeded):
        env.step(np.array([1.0, 0.0], np.float32))
    env.reset()
    env.step(np.array([1.0, 0.0], np.float32))  # fine again


def test_step_before_reset_raises():
    with pytest.raises(ResetNeeded):
        PowerManagerEnv(cycle=URBAN).step(np.zeros(2, np.float32))


def test_long_decision_interval_runs_the_plant_steps_with_one_action():
    act = np.array([0.75, 0.5], np.float32)
    # 450 s of the 200 s cycle in decisions of 200 s: 200 + 200 + 50 plant steps
    long = make(decision_interval_s=200, duration_s=450)
    steps = run_episode(long, lambda k: act)
    assert [s[4]["time_s"] for s in steps] == [200.0, 400.0, 450.0]
    assert [s[3] for s in steps] == [False, False, True]
    fine = run_episode(make(duration_s=450), lambda k: act)
    assert len(fine) == 450
    m_long, m_fine = steps[-1][4]["episode_metrics"], fine[-1][4]["episode_metrics"]
    for key in ("fuel_g", "soc_final", "distance_km", "battery_chemical_j"):
        assert m_long[key] == pytest.approx(m_fine[key], rel=1e-12, abs=1e-9)
    fuel_fine = sum(s[4]["fuel_g"] for s in fine[:200])
    assert steps[0][4]["fuel_g"] == pytest.approx(fuel_fine, rel=1e-12)


def test_hourly_decisions_across_repetitions():
    # the thesis' power manager decides hourly; 1 h = 18 urban cycles
    env = make(decision_interval_s=3600, repetitions=18)
    steps = run_episode(env)
    assert len(steps) == 1 and steps[0][3] is True
    m = steps[0][4]["episode_metrics"]
    assert m["duration_s"] == 3600.0
    assert m["distance_km"] == pytest.approx(18 * hev_gym.load_cycle(URBAN).distance_km)


@pytest.mark.slow
def test_thesis_eight_hour_study():
    steps = run_episode(make(decision_interval_s=3600, repetitions=144))
    assert len(steps) == 8 and steps[-1][4]["time_s"] == 8 * 3600.0


def test_duration_and_repetitions():
    cyc = hev_gym.load_cycle(URBAN)
    env = make(duration_s=250)
    steps = run_episode(env)
    assert len(steps) == 250
    cum = np.concatenate(([0.0], np.cumsum(0.5 * (cyc.speed_mps[1:] + cyc.speed_mps[:-1]))))
    assert steps[-1][4]["episode_metrics"]["distance_km"] == pytest.approx(
        (cyc.distance_m + cum[50]) / 1e3)
    assert len(run_episode(make(repetitions=2))) == 400


def test_terminate_on_soc_limit():
    # motor-only from just above the window's bottom: SOC reaches 0.6 and the episode ends
    env = make(soc_init=0.605, terminate_on_soc_limit=True)
    steps = run_episode(env, lambda k: np.array([1.0, 0.0], np.float32))
    last = steps[-1]
    assert last[2] is True and last[3] is False and len(steps) < 200
    assert last[4]["soc"] == pytest.approx(0.6, abs=1e-9)
    assert last[4]["episode_metrics"]["soc_final"] == last[4]["soc"]
    # the default never terminates, and SOC never leaves the window
    steps = run_episode(make(soc_init=0.605), lambda k: np.array([1.0, 0.0], np.float32))
    assert len(steps) == 200 and not any(s[2] for s in steps)
    assert min(s[4]["soc"] for s in steps) >= 0.6 - 1e-12


# ---------------------------------------------------------------------------- arguments


def test_cycle_arguments_and_reset_options(tmp_path):
    ece = hev_gym.load_cycle("ECE-15")
    own = Cycle.from_speed_mps("MINE", [0, 2, 4, 4, 2, 0, 0])
    path = tmp_path / "trace.csv"
    path.write_text("time_s,speed_mps\n0,0\n1,3\n2,3\n3,0\n", encoding="utf-8")
    for cycle, n in ((own, 6), (str(path), 3), (path, 3), (ece, 195)):
        assert len(run_episode(make(cycle=cycle))) == n
    env = make()
    _, info = env.reset(seed=0, options={"cycle": "ECE-15", "soc_init": 0.7})
    assert info == {"cycle": "ECE-15", "soc": 0.7}
    n = 1
    while not env.step(np.zeros(2, np.float32))[3]:
        n += 1
    assert n == 195
    _, info = env.reset()  # options hold for one episode
    assert info == {"cycle": URBAN, "soc": 0.8}
    names = {make(cycle=[URBAN, ece]).reset(seed=s)[1]["cycle"] for s in range(8)}
    assert names == {URBAN, "ECE-15"}
    lo_hi = [make(soc_init=(0.7, 0.75)).reset(seed=s)[1]["soc"] for s in range(8)]
    assert all(0.7 <= s <= 0.75 for s in lo_hi) and len(set(lo_hi)) == 8


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"config": "X-9"}, r"unknown configuration 'X-9'; valid: .*C-3"),
        ({"em_kw": -1}, r"em_kw must be a number in \[0\.1, 1000\] kW .*got -1"),
        ({"em_kw": "big"}, r"em_kw must be a number in \[0\.1, 1000\] kW .*got 'big'"),
        ({"em_kw": 1e300}, r"em_kw must be a number in \[0\.1, 1000\] kW"),
        ({"cycle": 42}, r"cycle must be a shipped cycle name \(.*NEDC"),
        ({"cycle": []}, r"cycle: an empty list"),
        ({"cycle": "NOPE"}, r"unknown cycle 'NOPE'"),
        ({"soc_init": 0.5}, r"soc_init 0.5 must lie inside the battery's SOC window \[0.6, 1\]"),
        ({"soc_init": (0.9, 0.7)}, r"low > high"),
        ({"soc_init": (0.7, 0.8, 0.9)}, r"a range must be \(low, high\)"),
        ({"decision_interval_s": 0}, r"decision_interval_s must be a whole number of seconds"),
        ({"decision_interval_s": 1.5}, r"decision_interval_s must be a whole number"),
        ({"repetitions": 0}, r"repetitions must be a whole number in \[1, 49999\]"),
        ({"repetitions": 2, "duration_s": 300}, r"not both"),
        ({"duration_s": -3}, r"duration_s must be a whole number"),
        ({"reward": "nope"},
         r"unknown reward 'nope'; valid: charge-sustaining, soc-feedback, thesis-merit"),
        ({"reward_weights": {"fule": 1.0}}, r"unknown term\(s\) 'fule'.*valid: fuel, battery"),
        ({"reward_weights": {"fuel": float("nan")}}, r"must be a finite number"),
        ({"soc_target": 0.2}, r"soc_target 0.2 must lie inside"),
        ({"fuel_window_s": 0}, r"fuel_window_s must be > 0"),
        ({"window_mode": "sliding"}, r"window_mode must be one of exponential, block"),
        ({"window_mode": "block", "fuel_window_s": 10.5}, r"whole seconds"),
        ({"preview_s": -1}, r"preview_s must be a whole number"),
        ({"book_keeper": "yes"}, r"book_keeper must be True or False"),
        ({"render_mode": "ascii"}, r"render_mode must be None or one of human, rgb_array"),
        ({"params": 3}, r"params must be a hev_gym.PlantParams"),
        ({"params": {"battery": {"soc_min": 0.7, "bogus": 1}}}, r"bogus"),
        ({"colour": "red"}, r"unknown argument\(s\) colour; valid: config, em_kw"),
        ({"cycle": Cycle.from_speed_mps("UP", [0, 5, 10]), "repetitions": 2},
         r"ends at 10 m/s but starts at 0 m/s"),
    ],
)
def test_invalid_arguments_name_what_is_valid(kw, message):
    """Each is a user error (``HevGymError``, a ``ValueError``), as the README promises."""
    with pytest.raises(HevGymError, match=message):
        PowerManagerEnv(**{"cycle": URBAN, **kw})


def test_invalid_reset_options():
    env = PowerManagerEnv(cycle=URBAN)
    with pytest.raises(HevGymError,
                       match=r"unknown reset option\(s\) seed; valid: cycle, soc_init"):
        env.reset(options={"seed": 1})
    with pytest.raises(HevGymError, match="soc_init"):
        env.reset(options={"soc_init": 1.5})
    with pytest.raises(HevGymError, match="reset_mask"):  # a vector env option only
        env.reset(options={"reset_mask": np.ones(1, bool)})


def test_render_modes_accepted():
    assert PowerManagerEnv.metadata["render_modes"] == ["human", "rgb_array"]
    for mode in (None, "rgb_array", "human"):
        assert make(render_mode=mode).unwrapped.render_mode == mode


# ---------------------------------------------------------------------------- actions


def test_actions_are_clipped_and_reported():
    env = make()
    env.reset(seed=0)
    *_, info = env.step(np.array([1.5, -0.25], np.float32))
    assert info["action_clipped"] is True
    assert info["action"].dtype == np.float32
    np.testing.assert_array_equal(info["action"], [1.0, 0.0])
    *_, info = env.step(np.array([0.25, 1.0], np.float32))
    assert info["action_clipped"] is False
    np.testing.assert_array_equal(info["action"], [0.25, 1.0])
    # a clipped action is the same as the clipped value
    a = run_episode(make(), lambda k: np.array([7.0, -3.0], np.float32))
    b = run_episode(make(), lambda k: np.array([1.0, 0.0], np.float32))
    assert [s[0].tolist() for s in a] == [s[0].tolist() for s in b]
    assert [s[1] for s in a] == [s[1] for s in b]


@pytest.mark.parametrize(
    ("action", "message"),
    [
        ([np.nan, 0.5], "finite"),
        ([0.5, np.inf], "finite"),
        ([0.5, 0.5, 0.5], r"shape \(2,\)"),
        ([[0.5, 0.5]], r"shape \(2,\)"),
        (0.5, r"shape \(2,\)"),
    ],
)
def test_bad_actions_raise(action, message):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(np.array(action, np.float32))


def test_thesis_discrete_actions():
    env = ThesisDiscreteActions(make())
    assert env.action_space == gym.spaces.Discrete(25)
    assert THESIS_ACTIONS.shape == (25, 2)
    for i in range(25):
        ema, gen = THESIS_ACTIONS[i]
        assert (ema, gen) == (0.25 * (i // 5), 0.25 * (i % 5))
        assert action_index(float(ema), float(gen)) == i
    env.reset(seed=0)
    *_, info = env.step(23)
    np.testing.assert_array_equal(info["action"], [1.0, 0.75])
    *_, info = env.step(np.int64(1))
    np.testing.assert_array_equal(info["action"], [0.0, 0.25])
    for bad in (25, -1, 1.5, "3"):
        with pytest.raises(ValueError, match=r"0 \.\.\. 24"):
            env.step(bad)
    with pytest.raises(ValueError, match="one of"):
        action_index(0.3, 0.0)
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(ThesisDiscreteActions(make().unwrapped), warn=True)


# ---------------------------------------------------------------------------- observation


@pytest.mark.parametrize(("book_keeper", "preview_s"), [(False, 0), (True, 0), (False, 3),
                                                        (True, 7)])
def test_observation_table_agrees_with_the_space(book_keeper, preview_s):
    env = make(book_keeper=book_keeper, preview_s=preview_s).unwrapped
    rows = parse_observation_table(render_observation_table(env.fields))
    space = env.observation_space
    assert [r["name"] for r in rows] == env.observation_field_names
    assert space.shape == (len(rows),) and space.dtype == np.float32
    np.testing.assert_array_equal(space.low, [r["obs_low"] for r in rows])
    np.testing.assert_array_equal(space.high, [r["obs_high"] for r in rows])
    assert env.observation_field_names[:7] == [
        "soc", "speed_mps", "accel_mps2", "wheel_power_kw", "fuel_window_l_per_100km",
        "time_remaining_frac", "distance_remaining_frac"]


def test_normaliser_shortcuts_equal_its_full_paths_bit_for_bit():
    """The envs' per-element paths give the values of the Normaliser's full path for every
    element they cover, NaN and infinities included: column those of __call__ byte for byte
    (the vector env), writer the same numbers on Python floats (the single env)."""
    env = make(book_keeper=True, preview_s=2).unwrapped
    norm = env._normalise
    rng = np.random.default_rng(5)
    n = 64
    special = [0.0, -0.0, np.nan, np.inf, -np.inf, 1e-310, -1e-310, 1.0, -1.0]
    x = rng.normal(0.0, 30.0, (env.observation_space.shape[0], n))
    x[:, : len(special)] = special
    ix = env._index
    dynamic = [ix.soc, ix.fuel_window, *range(ix.book_keeper.start, ix.book_keeper.stop)]
    assert dynamic == [0, 4, *range(7, 16)]  # the elements that are not prenormalised
    full = x.copy()
    for j, ab, lo, hi in norm._rows:  # __call__'s arithmetic, kept in float64
        y = full[j]
        if ab is not None:
            y *= ab[0]
            y += ab[1]
        np.maximum(y, lo, out=y)
        np.minimum(y, hi, out=y)
    for j in dynamic:
        assert norm.column(j, x[j]).tobytes() == full[j].tobytes()
        got = []
        for v in x[j].tolist():
            one = [0.0] * (j + 1)
            norm.writer((j,))(one, (v,))
            got.append(one[j])
        np.testing.assert_array_equal(got, full[j])


def test_docstring_and_docs_show_the_generated_tables():
    table = render_observation_table(observation_fields(True, 1), preview_label=DOC_PREVIEW_LABEL)
    doc = PowerManagerEnv.__doc__
    md = DOCS.read_text(encoding="utf-8")
    for text in (doc, md):
        assert table in text
        assert render_reward_table() in text
    for section in ("## Description", "## Action Space", "## Observation Space", "## Rewards",
                    "## Starting State", "## Episode End", "## Arguments", "## Version History"):
        assert section in doc
    for arg in hev_gym.envs.common.DEFAULTS:
        assert f"| `{arg}` |" in doc
    # the documented table (every option on, H = 4) is the space of such an env
    rows = parse_observation_table(table, preview_size=4)
    env = make(book_keeper=True, preview_s=4).unwrapped
    assert [r["name"] for r in rows] == env.observation_field_names
    np.testing.assert_array_equal(env.observation_space.low, [r["obs_low"] for r in rows])
    np.testing.assert_array_equal(env.observation_space.high, [r["obs_high"] for r in rows])
    specs = {f.name: f for f in observation_fields(True, 4)}
    for r in rows:
        f = specs[re.sub(r"_\d+$", "", r["name"]) if r["name"] not in specs else r["name"]]
        assert (r["low"], r["high"], r["clipped"]) == (f.low, f.high, f.clipped)


def test_observations_stay_in_the_space_even_when_clipped():
    # a trace beyond every normalisation range: 70 m/s, +-7 m/s^2
    wild = Cycle.from_speed_mps("WILD", [0, 7, 14, 21, 28, 35, 42, 49, 56, 63, 70, 70, 63, 56,
                                         49, 42, 35, 28, 21, 14, 7, 0, 0, 0])
    for cycle in (wild, URBAN):
        env = make(cycle=cycle, book_keeper=True, preview_s=6, repetitions=2)
        obs, _ = env.reset(seed=0)
        assert obs in env.observation_space
        for step in run_episode(env, _random_actions(2)):
            assert step[0] in env.observation_space
            assert step[0].dtype == np.float32
    # clipping bites: the speed field saturates on the wild trace
    env = make(cycle=wild)
    env.reset(seed=0)
    speeds = [env.step(np.zeros(2, np.float32))[0][1] for _ in range(12)]
    assert max(speeds) == 1.0


def test_observation_fields_mean_what_they_say():
    cyc = hev_gym.load_cycle(URBAN)
    env = make(preview_s=3, book_keeper=True).unwrapped
    names = env.observation_field_names
    i = {n: names.index(n) for n in names}
    stepper = CycleStepper("C-3", 16.0, [cyc], 1)
    obs, _ = env.reset(seed=0)
    assert obs[i["time_remaining_frac"]] == 1.0 and obs[i["distance_remaining_frac"]] == 1.0
    soc = 0.8
    fuels = []
    for t in range(200):
        v0 = cyc.speed_mps[t]
        assert obs[i["speed_mps"]] == np.float32(v0 / 50.0)
        assert obs[i["accel_mps2"]] == np.float32((cyc.speed_mps[t + 1] - v0) / 5.0)
        for k in (1, 2, 3):
            ahead = cyc.speed_mps[t + k] / 50.0 if t + k <= 200 else 0.0
            assert obs[i[f"speed_preview_mps_{k}"]] == np.float32(ahead)
        r = stepper.step(np.zeros(1, np.int64), np.array([t]), np.array([soc]),
                         np.array([0.5]), np.array([0.5]))
        assert obs[i["wheel_power_kw"]] == np.float32(
            np.clip(r.wheel_power_w[0] / 1e3 / 150.0, -1, 1))
        obs, _, _, truncated, info = env.step(np.array([0.5, 0.5], np.float32))
        soc = float(r.soc_next[0])
        fuels.append(info["fuel_g"])
        assert info["soc"] == soc and obs[i["soc"]] == np.float32(soc)
        assert obs[i["time_remaining_frac"]] == np.float32((199 - t) / 200)
    assert truncated
    assert obs[i["distance_remaining_frac"]] == 0.0 and obs[i["time_remaining_frac"]] == 0.0
    # the window: sums discounted with time constant fuel_window_s (3600 s)
    w = np.exp(-np.arange(199, -1, -1) / 3600.0)
    dist = 0.5 * (cyc.speed_mps[1:] + cyc.speed_mps[:-1])
    l_per_100km = (w @ np.array(fuels)) / (w @ dist) / 835.0 * 1e5
    assert obs[i["fuel_window_l_per_100km"]] * 40.0 == pytest.approx(l_per_100km, rel=1e-6)
    stops = np.count_nonzero((cyc.speed_mps[:-1] > 0.01) & (cyc.speed_mps[1:] <= 0.01))
    assert obs[i["bk_stops_per_min"]] * 6.0 == pytest.approx(
        60 * (w @ ((cyc.speed_mps[:-1] > 0.01) & (cyc.speed_mps[1:] <= 0.01))) / w.sum(),
        rel=1e-6)
    assert stops == 3
    assert obs[i["bk_idle_time_frac"]] == pytest.approx(cyc.idle_fraction, abs=0.02)


# ---------------------------------------------------------------------------- reward, metrics


@pytest.mark.parametrize("reward", list(REWARD_FAMILIES))
def test_reward_is_the_sum_of_its_terms(reward):
    env = make(reward=reward)
    sums = dict.fromkeys(REWARD_FAMILIES[reward].terms, 0.0)
    total = 0.0
    for _, rew, _, _, info in run_episode(env, _random_actions(4)):
        terms = info["reward_terms"]
        assert list(terms) == list(REWARD_FAMILIES[reward].terms)
        acc = 0.0
        for v in terms.values():
            acc = acc + v
        assert acc == rew
        assert isinstance(rew, float)
        for k, v in terms.items():
            sums[k] += v
        total += rew
    m = info["episode_metrics"]
    assert m["reward"] == total
    assert m["reward_terms"] == pytest.approx(sums, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("reward", list(REWARD_FAMILIES))
def test_each_reward_formula_names_its_terms_in_order(reward):
    """weighted_terms() gives every term of the family, by name and in the order of
    ``terms`` (what info["reward_terms"] and the episode sums are keyed by), for the single
    env's floats and the vector env's arrays alike."""
    from hev_gym.envs.reward import Interval

    family = make(reward=reward).unwrapped.reward_family
    floats = Interval(1.0, 2e3, 5.0, 0, 1.6, 2, 0.79, 0, False, True, 0.0, 0.8)
    arrays = Interval(*(np.full(3, v, dtype=type(v) if isinstance(v, bool) else float)
                        for v in floats))
    for s in (floats, arrays):
        weighted = family.weighted_terms(s)
        assert tuple(weighted) == family.terms
        total, terms = family.reward(s)
        assert tuple(terms) == family.terms
        np.testing.assert_allclose(total, sum(terms.values()), rtol=1e-12)


@pytest.mark.parametrize("reward", list(REWARD_FAMILIES))
def test_each_reward_formula_is_written_once(reward):
    """A family's weighted_terms() is the only place its terms are written: a family whose
    weighted_terms() doubles every term doubles the single env's reward and info terms, their
    episode sums, and the vector env's rewards and terms (doubling is exact in binary)."""
    from hev_gym.envs.vector import PowerManagerVectorEnv

    kw = {"reward": reward, "cycle": "ECE-15", "decision_interval_s": 3}

    def doubled(family):
        class Doubled(type(family)):
            def weighted_terms(self, s):
                return {k: 2.0 * x for k, x in super().weighted_terms(s).items()}

        return Doubled(family.context, dict(zip(family.terms, family.weights, strict=True)))

    act = _random_actions(11)
    plain, twice = make(**kw), make(**kw)
    twice.unwrapped.reward_family = doubled(twice.unwrapped.reward_family)
    plain.reset(seed=1)
    twice.reset(seed=1)
    for k in range(100):
        a = act(k)
        _, r1, te, tr, i1 = plain.step(a)
        _, r2, _, _, i2 = twice.step(a)
        assert r2 == 2.0 * r1
        assert i2["reward_terms"] == {name: 2.0 * v for name, v in i1["reward_terms"].items()}
        if te or tr:
            m1, m2 = i1["episode_metrics"], i2["episode_metrics"]
            assert m2["reward"] == 2.0 * m1["reward"]
            assert m2["reward_terms"] == {k: 2.0 * v for k, v in m1["reward_terms"].items()}
            break
    else:
        pytest.fail("the episode did not end")
    envs, envs2 = PowerManagerVectorEnv(3, **kw), PowerManagerVectorEnv(3, **kw)
    envs2.reward_family = doubled(envs2.reward_family)
    envs.reset(seed=2)
    envs2.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.uniform(-0.1, 1.1, (3, 2))
        _, r1, _, _, i1 = envs.step(a)
        _, r2, _, _, i2 = envs2.step(a)
        np.testing.assert_array_equal(r2, 2.0 * r1)
        for name in envs.reward_terms:
            np.testing.assert_array_equal(i2["reward_terms"][name],
                                          2.0 * i1["reward_terms"][name])


def test_default_weights_and_overrides():
    env = make().unwrapped
    assert dict(zip(env.reward_terms, env.reward_family.weights, strict=True)) == {
        "fuel": 1.0, "battery": 1.0, "soc": 1000.0, "violation": 1.0}
    env = make(reward="thesis-merit", reward_weights={"fuel": 0.7, "soc": 0.3}).unwrapped
    assert env.reward_family.weights == (0.7, 0.3, 1.0)


def test_metrics_do_not_depend_on_the_reward():
    act = _random_actions(9)
    actions = [act(k) for k in range(200)]
    runs = [
        run_episode(make(**kw), lambda k: actions[k])
        for kw in ({}, {"reward_weights": {"fuel": 3.0, "soc": 0.0, "violation": 50.0}},
                   {"reward": "thesis-merit"}, {"reward": "thesis-merit", "soc_band": 0.2})
    ]
    physical = [
        {k: v for k, v in r[-1][4]["episode_metrics"].items() if not k.startswith("reward")}
        for r in runs
    ]
    for p in physical[1:]:
        assert_same(p, physical[0])
    for r in runs[1:]:
        assert [s[0].tolist() for s in r] == [s[0].tolist() for s in runs[0]]


def test_charge_sustaining_reward_prices_the_battery():
    steps = run_episode(make(), lambda k: np.array([1.0, 0.0], np.float32))
    m = steps[-1][4]["episode_metrics"]
    fuel_and_battery = sum(s[4]["reward_terms"]["fuel"] + s[4]["reward_terms"]["battery"]
                           for s in steps)
    assert fuel_and_battery == pytest.approx(-m["soc_corrected_fuel_g"], rel=1e-12)
    soc_terms = [s[4]["reward_terms"]["soc"] for s in steps]
    assert all(v == 0.0 for v in soc_terms[:-1])
    excess = max(abs(m["delta_soc"]) - 0.01, 0.0)
    assert soc_terms[-1] == pytest.approx(-1000.0 * excess)
    assert m["delta_soc"] < -0.01  # motor assistance drains the battery: penalised
    assert m["soc_correction_efficiency"] == SOC_CORRECTION_EFFICIENCY


def test_metrics_match_simulate_for_a_constant_action():
    ref = hev_gym.simulate("C-3", URBAN, em_kw=16, ema=0.5, gen=0.25, soc_init=0.8)
    steps = run_episode(make(config="C-3", em_kw=16),
                        lambda k: np.array([0.5, 0.25], np.float32))
    m = steps[-1][4]["episode_metrics"]
    for key in ("fuel_g", "fuel_l_per_100km", "soc_corrected_fuel_g",
                "soc_corrected_fuel_l_per_100km", "soc_init", "soc_final", "delta_soc",
                "distance_km", "duration_s", "trace_missed_s"):
        assert m[key] == pytest.approx(ref[key], rel=1e-12, abs=1e-12), key
    assert m["charge_sustaining"] is ref["charge_sustaining"]
    assert m["charge_sustaining_tolerance"] == ref["charge_sustaining_tolerance"]
    assert m["battery_chemical_j"] == pytest.approx(ref["energy_j"]["battery_chemical_j"])
    assert m["unmet_demand_j"] == pytest.approx(ref["energy_j"]["unmet_demand_j"], abs=1e-6)


@pytest.mark.parametrize("ema, gen", [(0.125, 0.375), (0.25, 0.25), (0.5, 0.875)])
def test_env_and_simulate_soc_corrected_fuel_agree_to_the_bit(ema, gen):
    """One SOC-correction rule: the env's episode metric and ``simulate``'s agree exactly."""
    ref = hev_gym.simulate("C-3", URBAN, em_kw=16, ema=ema, gen=gen, soc_init=0.8)
    steps = run_episode(make(config="C-3", em_kw=16),
                        lambda k: np.array([ema, gen], np.float32))
    m = steps[-1][4]["episode_metrics"]
    assert (m["fuel_g"], m["battery_chemical_j"]) == (
        ref["fuel_g"], ref["energy_j"]["battery_chemical_j"])
    assert m["soc_corrected_fuel_g"] == ref["soc_corrected_fuel_g"]


def test_unmet_demand_is_reported_and_penalised():
    # a conventional van on a trace it cannot follow: 0 -> 40 m/s in 5 s
    hard = Cycle.from_speed_mps("HARD", [0, 8, 16, 24, 32, 40, 40, 30, 20, 10, 0])
    steps = run_episode(make(config="CONV", cycle=hard))
    missed = [s[4]["trace_missed_s"] for s in steps]
    assert sum(missed) > 0
    m = steps[-1][4]["episode_metrics"]
    assert m["trace_missed_s"] == sum(missed)
    assert m["unmet_demand_j"] > 0
    assert m["reward_terms"]["violation"] == pytest.approx(-m["unmet_demand_j"] / 1e3)


# ---------------------------------------------------------------------------- Book Keeper


def test_book_keeper_closed_form():
    # 10 s at rest, 0 -> 10 m/s in 5 s, 10 s at 10 m/s, 10 -> 0 in 5 s, 10 s at rest
    v = np.array([0.0] * 11 + [2, 4, 6, 8, 10] + [10] * 10 + [8, 6, 4, 2, 0] + [0] * 10)
    rows = bkm.trace_increments(v, 1.0, 0.1)
    assert rows.shape == (v.size, bkm.N_SUMS)
    bk = bkm.BookKeeper(1, window_s=1e12, window_mode="exponential")  # ~ no decay
    scalar = bkm.ScalarBookKeeper(window_s=1e12)
    for k in range(v.size - 1):
        driving = v[k] + v[k + 1] > 0
        bk.update(rows[k : k + 1], np.array([0.5]), np.array([0]), np.array([driving]))
        scalar.update(rows[k].tolist(), 0.5, 0, bool(driving))
    stats = dict(zip([s[0] for s in bkm.STATISTICS], bk.statistics()[0], strict=True))
    duration = v.size - 1
    distance = 25 + 100 + 25
    assert stats["mean_speed_mps"] == pytest.approx(distance / duration)
    assert stats["mean_accel_mps2"] == pytest.approx(2.0)
    assert stats["accel_time_frac"] == pytest.approx(5 / duration)
    assert stats["mean_decel_mps2"] == pytest.approx(2.0)
    assert stats["decel_time_frac"] == pytest.approx(5 / duration)
    assert stats["stops_per_min"] == pytest.approx(60 / duration)
    assert stats["idle_time_frac"] == pytest.approx(20 / duration)
    assert stats["fuel_rate_gps"] == pytest.approx(0.5)
    assert stats["fuel_l_per_100km"] == pytest.approx(0.5 * duration / 835 / distance * 1e5)
    assert stats["gear_changes_per_min"] == 0.0
    assert scalar.statistics() == bk.statistics()[0].tolist()


@pytest.mark.parametrize("mode", ["exponential", "block"])
def test_scalar_and_batched_book_keepers_agree(mode):
    rng = np.random.default_rng(0)
    v = np.abs(rng.normal(8, 6, 400)) * (rng.uniform(size=400) > 0.2)
    rows = bkm.trace_increments(v, 1.0, 0.1)
    n = 3
    batched = bkm.BookKeeper(n, 60.0, mode)
    scalars = [bkm.ScalarBookKeeper(60.0, mode) for _ in range(n)]
    fuel_only = bkm.BookKeeper(n, 60.0, mode, statistics=False)
    scalar_fuel = bkm.ScalarBookKeeper(60.0, mode, statistics=False)
    sums_shape = batched.sums.shape
    for k in range(v.size - 1):
        fuel = rng.uniform(0, 2, n)
        gear = rng.integers(0, 5, n)
        driving = rng.uniform(size=n) > 0.3
        mask = rng.uniform(size=n) > 0.2 if k % 3 else None
        batched.update(rows[[k] * n], fuel, gear, driving, mask)
        fuel_only.update(rows[[k] * n][:, list(fuel_only.columns)], fuel, gear, driving, mask)
        for j, s in enumerate(scalars):
            if mask is None or mask[j]:
                s.update(rows[k].tolist(), float(fuel[j]), int(gear[j]), bool(driving[j]))
        if mask is None or mask[0]:
            window = scalar_fuel.update_fuel(float(rows[k, bkm.DIST]), float(fuel[0]))
            assert window == scalar_fuel.fuel_l_per_100km()  # (what update_fuel returns)
        stats = batched.statistics()
        for j, s in enumerate(scalars):
            assert s.statistics() == stats[j].tolist()
        assert fuel_only.fuel_l_per_100km()[0] == scalar_fuel.fuel_l_per_100km()
        np.testing.assert_array_equal(fuel_only.fuel_l_per_100km(), stats[:, -1])
    assert batched.sums.shape == sums_shape  # O(1) memory: nothing grows
    for d, f, expected in ((0.0, 0.0, 0.0), (0.0, 1.0, math.inf), (10.0, 1.0, 1e4 / 835)):
        assert bkm.ScalarBookKeeper(60.0, mode, statistics=False).update_fuel(d, f) == expected


def test_book_keeper_block_window_reports_the_last_completed_block():
    bk = bkm.ScalarBookKeeper(window_s=10, window_mode="block")
    row = [0.0] * bkm.N_SUMS
    row[bkm.TIME], row[bkm.DIST] = 1.0, 10.0
    for k in range(25):
        bk.update(row, 1.0 if k < 10 else 2.0, 0, True)
        if k == 5:
            assert bk.statistics()[7] == 1.0  # first block still running: the current one
    assert bk.statistics()[7] == 2.0  # the block of steps 10-19
    with pytest.raises(ValueError, match="whole number"):
        bkm.BookKeeper(1, 10.5, "block")
    with pytest.raises(ValueError, match="window_mode"):
        bkm.BookKeeper(1, 10, "sliding")


@pytest.mark.parametrize("kw", [
    {"book_keeper": True, "preview_s": 3, "cycle": [URBAN, "ECE-15"]},
    {"cycle": "ECE-15", "repetitions": 2},
    {"cycle": "ECE-15", "duration_s": 150},
])
def test_trace_observations_are_the_observations_time_only_fields(kw):
    """trace_observations: row ``off[c] + t`` holds, to the bit, the speed, acceleration,
    wheel power and preview of every observation the env gives at sample t of cycle c (the
    fields an ECMS reads ahead), whatever the episode's length; SOC and fuel are 0."""
    from hev_gym.envs.reader import env_settings, trace_observations

    env = make(**kw)
    table = trace_observations(env_settings(env))
    u = env.unwrapped
    ix = u._index
    trace = [ix.speed, ix.accel, ix.wheel_power, *range(ix.preview.start, ix.preview.stop)]
    off = np.concatenate(([0], np.cumsum(u._tables.n + 1)[:-1]))
    assert table.dtype == np.float32 and table.shape == (off[-1] + u._tables.n[-1] + 1,
                                                         u.observation_space.shape[0])
    assert not table[:, ix.soc].any()
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        c = u._tables.names.index(info["cycle"])
        for k in range(10_000):
            t = k % u._tables.n[c]
            if k < u._E:  # (at the episode's end the upcoming step is none)
                np.testing.assert_array_equal(obs[trace], table[off[c] + t, trace])
            obs, _, term, trunc, _ = env.step(np.array([0.5, 0.3], np.float32))
            if term or trunc:
                break
