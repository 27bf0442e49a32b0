"""The ``soc-feedback`` reward's SOC reference and end gain, and ``aecms-split-cs`` (its greedy
optimum): the measured stop regeneration, the end-window term, and the controller's rule and charge
sustenance."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hev_gym
from hev_gym.baselines.ecms_split import (
    ACTION_TYPE,
    AdaptiveSplitECMSPolicy,
    aecms_split_cs_settings,
)
from hev_gym.baselines.evaluate import run_episode
from hev_gym.envs import common
from hev_gym.envs.reward import END_WINDOW_FRAC, end_window_gain
from hev_gym.plant.core import load_params

ENV_ID = "hev_gym/PowerManager-v0"


def make(**kw):
    kw.setdefault("config", "C-3")
    kw.setdefault("cycle", "THESIS-URBAN")
    return gym.make(ENV_ID, **kw)


def test_end_window_gain():
    assert end_window_gain(1.0) == 0.0
    assert end_window_gain(END_WINDOW_FRAC) == 0.0
    assert end_window_gain(0.5 * END_WINDOW_FRAC) == pytest.approx(0.5)
    assert end_window_gain(0.0) == 1.0
    g = end_window_gain(np.array([1.0, 0.5 * END_WINDOW_FRAC, 0.0]))
    np.testing.assert_allclose(g, [0.0, 0.5, 1.0])


def test_stop_regen_is_the_powertrains_measured_stop():
    """The reference's R(v) comes from the plant: a stop returns more to C-3's two machines
    than to P-4's rear one, nothing to the conventional van, more from higher speeds; and R(v)
    is what a stop from v at the reference deceleration returns when simulated on its own."""
    c3 = make().unwrapped.settings.stop_regen
    p4 = make(config="P-4").unwrapped.settings.stop_regen
    conv = make(config="CONV").unwrapped.settings.stop_regen
    assert c3(0.0) == p4(0.0) == 0.0
    for v in (5.0, 14.0, 25.0, 33.3):
        assert c3(v) > 1.5 * p4(v) > 0.0 == conv(v)
    assert np.all(np.diff(c3.soc) >= 0.0) and c3(20.0) < c3(30.0)
    from hev_gym.plant.simulation import simulate

    a = common.REFERENCE_STOP_DECEL_MPS2
    v0 = 25.0
    speed = np.maximum(v0 - a * np.arange(int(np.ceil(v0 / a)) + 1), 0.0)
    stop = hev_gym.cycles.Cycle("stop", np.arange(speed.size, dtype=float), speed,
                                np.zeros(speed.size), "test")
    alone = simulate("C-3", stop, em_kw=16.0, soc_init=0.75)["delta_soc"]
    assert c3(v0) == pytest.approx(alone, rel=0.02)
    np.testing.assert_allclose(c3(np.array([0.0, v0])), [0.0, c3(v0)])


def test_stop_decel_sets_the_reference_stop():
    """``stop_decel_mps2`` is the reference stop's deceleration: from highway speed a harder
    stop returns less (the machines' power caps the regeneration), and the curve is the one
    ``stop_regen_curve`` measures at that deceleration; bad values are refused by name."""
    soft = make(stop_decel_mps2=0.8).unwrapped.settings
    hard = make(stop_decel_mps2=2.0).unwrapped.settings
    assert make().unwrapped.settings.stop_decel_mps2 == common.REFERENCE_STOP_DECEL_MPS2
    assert hard.stop_regen(33.3) < 0.8 * soft.stop_regen(33.3)
    direct = common.stop_regen_curve(hard.config, hard.em_kw, hard.params, None, 2.0)
    np.testing.assert_array_equal(hard.stop_regen.soc, direct.soc)
    for bad in (0.0, -1.0, float("nan"), "1.2", 50.0):
        with pytest.raises(ValueError, match="stop_decel_mps2"):
            make(stop_decel_mps2=bad)


def test_stop_regen_follows_the_parameters_and_its_cache_is_bounded(tmp_path, monkeypatch):
    monkeypatch.setattr(common, "_STOP_REGEN_CACHE", dict(common._STOP_REGEN_CACHE))
    base = make().unwrapped.settings
    p = tmp_path / "p.toml"
    p.write_text("[battery]\ncapacity_j = 9.36e6\n")
    bigger = make(params=str(p)).unwrapped.settings
    assert bigger.stop_regen(20.0) == pytest.approx(0.5 * base.stop_regen(20.0), rel=0.05)
    params = load_params(p)
    cache = common._STOP_REGEN_CACHE
    for k in range(300 - len(cache)):  # a full cache, then one more powertrain
        cache[("filler", float(k), None)] = base.stop_regen
    common.stop_regen_curve(base.config, 12.5, params)
    assert len(cache) <= 256
    assert (repr(base.config), 12.5, params, common.REFERENCE_STOP_DECEL_MPS2) in cache


def test_only_the_kinetic_family_has_a_reference_offset():
    assert make().unwrapped.reward_family.reference_offset(20.0) == 0.0
    fam = make(reward="soc-feedback").unwrapped.reward_family
    assert fam.reference_offset(20.0) == make().unwrapped.settings.stop_regen(20.0) > 0.0


def test_end_feedback_term_is_the_feedback_over_the_last_window():
    """``soc_end_feedback`` is 0 until the episode's last 30 % and then the ``soc_feedback``
    raw value times the window's gain, in the env's own info."""
    env = make(reward="soc-feedback", action_type=ACTION_TYPE,
               reward_weights={"soc_feedback": 1.0, "soc_end_feedback": 1.0})
    env.reset(seed=0)
    E = env.unwrapped._E
    seen_end = 0
    done, e = False, 0
    while not done:
        _, _, term, trunc, info = env.step(np.array([0.3], dtype=np.float32))
        done = term or trunc
        e += 1
        t = info["reward_terms"]
        g = end_window_gain((E - e) / E)
        assert t["soc_end_feedback"] == pytest.approx(t["soc_feedback"] * g, abs=1e-12)
        if e < (1.0 - END_WINDOW_FRAC) * E:
            assert t["soc_end_feedback"] == 0.0
        elif t["soc_feedback"] != 0.0:
            seen_end += 1
    assert seen_end > 10


def test_aecms_split_cs_rule():
    env = make(action_type=ACTION_TYPE)
    pol = AdaptiveSplitECMSPolicy.charge_sustaining(env)
    s0, kp, kp_end = aecms_split_cs_settings("C-3", 16.0)
    assert (pol.s, pol.kp, pol.kp_end, pol.name) == (s0, kp, kp_end, "aecms-split-cs")
    regen = env.unwrapped.settings.stop_regen
    soc, v, rem = np.array([0.75, 0.8]), np.array([10.0, 0.0]), np.array([1.0, 0.1])
    ref = 0.8 - regen(v)
    expect = s0 + (kp + kp_end * end_window_gain(rem)) * (ref - soc)
    np.testing.assert_allclose(pol.equivalence_factor(soc, v, rem), expect)
    assert AdaptiveSplitECMSPolicy(env).name == "aecms-split"
    with pytest.raises(hev_gym.errors.ParameterError, match="kp_end must be"):
        AdaptiveSplitECMSPolicy(env, kp_end=-1.0)


def test_aecms_split_cs_ends_charge_sustaining_where_aecms_split_does_not():
    """On NEDC (a training cycle) C-3's ``aecms-split`` ends above the band and
    ``aecms-split-cs`` inside it, for about the same fuel."""
    runs = {}
    for name, make_policy in (("plain", AdaptiveSplitECMSPolicy),
                              ("cs", AdaptiveSplitECMSPolicy.charge_sustaining)):
        env = make(cycle="NEDC", action_type=ACTION_TYPE)
        runs[name] = run_episode(env, make_policy(env))
    assert abs(runs["cs"]["delta_soc"]) <= 0.01 < abs(runs["plain"]["delta_soc"])
    assert runs["cs"]["charge_sustaining"] and not runs["plain"]["charge_sustaining"]
    assert abs(runs["cs"]["fuel_g"] - runs["plain"]["fuel_g"]) < 0.1 * runs["plain"]["fuel_g"]


def test_aecms_split_cs_drives_the_vector_env():
    venv = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
                        config="C-3", cycle="THESIS-URBAN", action_type=ACTION_TYPE)
    pol = AdaptiveSplitECMSPolicy.charge_sustaining(venv)
    obs, _ = venv.reset(seed=0)
    action, _ = pol.predict(obs)
    assert action.shape == (3, 1) and np.all(np.abs(action) <= 1.0)
    single = make(action_type=ACTION_TYPE)
    m = run_episode(single, AdaptiveSplitECMSPolicy.charge_sustaining(single))
    assert np.isfinite(m["delta_soc"])


def _zero_policy():
    class Zero:
        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            return np.zeros(1, dtype=np.float32), state
    return Zero()


@pytest.mark.parametrize("cycle", ["THESIS-HIGHWAY", "ECE-15"])
def test_feedback_action_zero_is_aecms_split_cs(cycle):
    """With ``equivalence_factor_feedback`` the action 0 drives exactly the adaptive ECMS of
    those gains: the episode of ``aecms-split-cs``, bit for bit."""
    env = make(cycle=cycle, action_type=ACTION_TYPE)
    cs = run_episode(env, AdaptiveSplitECMSPolicy.charge_sustaining(env))
    fed = make(cycle=cycle, action_type=ACTION_TYPE,
               equivalence_factor_feedback=aecms_split_cs_settings("C-3", 16.0))
    zero = run_episode(fed, _zero_policy())
    for k in ("fuel_g", "delta_soc", "battery_chemical_j", "trace_missed_s"):
        assert zero[k] == cs[k], k


def test_feedback_action_moves_s_around_the_centre():
    """-1 and 1 move s by half the range's width from the feedback centre, clipped to the
    range, with an authority fading to none over the end window; a larger action keeps more
    charge (a dearer battery)."""
    fb = (3.0, 10.0, 100.0)
    ends = {}
    for a in (-1.0, 0.0, 1.0):
        env = make(cycle="THESIS-HIGHWAY", action_type=ACTION_TYPE,
                   equivalence_factor_feedback=fb)
        env.reset(seed=0)
        for _ in range(120):
            env.step(np.array([a], dtype=np.float32))
        ends[a] = env.unwrapped._soc
    assert ends[-1.0] <= ends[0.0] <= ends[1.0] and ends[-1.0] < ends[1.0]
    s = env.unwrapped.settings
    v = 20.0
    soc = 0.8 - s.stop_regen(v) - 0.005  # 0.005 below the reference
    centre = 3.0 + 10.0 * 0.005  # far from the end: g = 0
    assert s.feedback_command(0.5, soc, 0.8, v, 0.9) == pytest.approx(centre)
    assert s.feedback_command(0.9, soc, 0.8, v, 0.9) == pytest.approx(centre + 1.2)
    assert s.feedback_command(0.25, soc, 0.8, v, 0.9) == pytest.approx(centre - 0.75)
    assert s.feedback_command(0.0, soc, 0.8, v, 0.9) == pytest.approx(centre - 1.5)
    assert s.feedback_command(0.5, 0.95, 0.8, v, 0.9) == 1.5  # clipped to the range
    half = 0.5 * END_WINDOW_FRAC  # g = 0.5: half the authority, a stiffer centre
    centre = 3.0 + (10.0 + 50.0) * 0.005
    assert s.feedback_command(0.75, soc, 0.8, v, half) == pytest.approx(centre + 0.375)
    assert s.feedback_command(1.0, soc, 0.8, v, 0.0) == pytest.approx(
        3.0 + 110.0 * 0.005)  # at the end: the feedback alone
    assert s.feedback_command(1.0, 0.5, 0.8, v, 0.9) == 4.5  # clipped to the range


@pytest.mark.parametrize("bad, match", [
    ((3.0, 10.0), "must be \\(s0, kp, kp_end\\)"),
    ((0.0, 10.0, 100.0), "s0 > 0"),
    ((3.0, -1.0, 100.0), "kp, kp_end >= 0"),
    ((3.0, 10.0, float("nan")), "kp_end must be a finite number"),
    ("aecms", "must be \\(s0, kp, kp_end\\)"),
])
def test_feedback_is_checked(bad, match):
    with pytest.raises(ValueError, match=match):
        make(action_type=ACTION_TYPE, equivalence_factor_feedback=bad)


def test_feedback_needs_the_equivalence_factor_action():
    with pytest.raises(ValueError, match="applies to action_type='equivalence_factor' only"):
        make(equivalence_factor_feedback=(3.0, 10.0, 100.0))
