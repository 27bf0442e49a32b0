"""The learnable power-split action types (``action_type="engine_share"`` and
``"equivalence_factor"``; docs/env.md "Action types"): their rules, both checkers, the vector
env against N single envs, and DP plans replayed through them."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hev_gym
from hev_gym.baselines.dp import DPPolicy, solve_dp
from hev_gym.plant import commands
from hev_gym.plant.commands import (
    ENGINE_OFF_ACTION,
    engine_share_command_w,
    engine_share_of_command,
)
from hev_gym.plant.scalar import ScalarStepper
from hev_gym.plant.stepper import CycleStepper

ENV_ID = "hev_gym/PowerManager-v0"
NEW_TYPES = ("engine_share", "equivalence_factor")
URBAN = "THESIS-URBAN"


# ---------------------------------------------------------------------------- the rule
def test_engine_share_rule_by_regions():
    low, high = -30e3, 12e3
    assert engine_share_command_w(low, high, 0.0, False) == 0.0  # the engine alone
    assert engine_share_command_w(low, high, -1.0, False) == low
    assert engine_share_command_w(low, high, -0.5, False) == 0.5 * low
    assert engine_share_command_w(low, high, 0.25, False) == 0.5 * high
    for a in (ENGINE_OFF_ACTION, 0.7, 1.0):  # engine off: a region, not a point
        assert engine_share_command_w(low, high, a, False) == high
    # the engine's full load short of the demand: the neutral command is the least motoring
    assert engine_share_command_w(2e3, high, 0.0, False) == 2e3
    assert engine_share_command_w(2e3, high, -1.0, False) == 2e3
    # braking: all the regeneration from -0.5 up (the centre included), none at -1
    for a in (-ENGINE_OFF_ACTION, 0.0, 1.0):
        assert engine_share_command_w(-20e3, 0.0, a, True) == -20e3
    assert engine_share_command_w(-20e3, 0.0, -1.0, True) == 0.0
    assert engine_share_command_w(-20e3, 0.0, -0.75, True) == -10e3
    # standstill: charging at idle below 0 only
    assert engine_share_command_w(-5e3, 0.0, 0.3, False) == 0.0
    assert engine_share_command_w(-5e3, 0.0, -0.4, False) == -2e3


def test_engine_share_inverse_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        low = rng.uniform(-40e3, 5e3)
        high = max(low, rng.uniform(-1e3, 30e3))
        braking = bool(rng.integers(2)) and low < 0
        if braking:
            high = 0.0
        command = rng.uniform(low, high)
        a = engine_share_of_command(low, high, command, braking)
        assert -1.0 <= a <= 1.0
        back = engine_share_command_w(low, high, a, braking)
        assert back == pytest.approx(command, abs=1e-6 * max(1.0, abs(low), abs(high)))
    # the array form is the same rule
    lows, highs = np.array([-3e3, 1e3]), np.array([4e3, 9e3])
    np.testing.assert_array_equal(
        commands.engine_share_command_w_array(lows, highs, np.array([0.1, 0.6]), False),
        [engine_share_command_w(-3e3, 4e3, 0.1, False), 9e3],
    )


def test_engine_off_is_reachable_inside_the_box():
    """C-3 16 kW at SOC 0.8 from 5 to 6 m/s: every engine-share action from 0.5 on burns no
    fuel (the machines alone); on the power-split fraction only 1.0 exactly does."""
    cycle = hev_gym.Cycle.from_speed_mps("ACC", [5.0, 6.0])
    fast = ScalarStepper(CycleStepper("C-3", 16.0, [cycle], 1))
    for a in (0.5, 0.75, 0.99):
        assert fast.share_fn(fast.kin, fast.par, fast.row(0, 0), 0.8, a, 0.0)[1] == 0.0
    assert fast.step_split(0, 0, 0.8, 1.0).fuel_g == 0.0
    assert fast.step_split(0, 0, 0.8, 0.999).fuel_g > 0.1
    assert fast.share_fn(fast.kin, fast.par, fast.row(0, 0), 0.8, 0.0, 0.0)[1] > 0.1


@pytest.mark.parametrize("config", ["C-3", "P-4", "SP-2"])
def test_equivalence_factor_picks_the_least_equivalent_fuel(config):
    """Every step's chosen command is the least ``fuel + s battery / LHV`` among the 41 + 1
    candidates, evaluated one by one through the plant's power command."""
    cycle = hev_gym.load_cycle(URBAN)
    stepper = CycleStepper(config, 16.0, [cycle], 1)
    fast = ScalarStepper(stepper)
    lhv = stepper.params.fuel.lhv_j_per_g
    rng = np.random.default_rng(3)
    n = commands.ECMS_CANDIDATES
    for t in rng.choice(cycle.n_samples - 1, 40, replace=False):
        soc, s = rng.uniform(0.62, 0.98), rng.uniform(1.5, 4.5)
        low, high = fast.power_limits(0, int(t), soc)
        cands = [low + (j / (n - 1)) * (high - low) for j in range(n - 1)]
        cands += [high, min(max(0.0, low), high)]
        costs = []
        for cmd in cands:
            r = fast.step_power(0, int(t), soc, cmd)
            costs.append(r.fuel_g + s * r.battery_chemical_j / lhv)
        chosen = fast.ecms_command_w(0, int(t), soc, s)
        assert min(costs) == pytest.approx(
            costs[cands.index(chosen)] if chosen in cands else np.inf, abs=1e-12)
        r = fast.ecms_fn(fast.kin, fast.par, fast.row(0, int(t)), soc, s, 0.0)
        assert r[1] + s * r[9] / lhv == pytest.approx(min(costs), abs=1e-12)


def test_a_dearer_battery_keeps_more_charge():
    ends = []
    for a in (-0.6, -0.2, 0.2, 0.6):
        env = gym.make(ENV_ID, config="C-3", cycle=URBAN, action_type="equivalence_factor")
        env.reset(seed=0)
        done = False
        while not done:
            _, _, te, tr, info = env.step(np.array([a], np.float32))
            done = te or tr
        ends.append(info["soc"])
    assert ends == sorted(ends) and ends[0] < ends[-1]


# ---------------------------------------------------------------------------- the envs
@pytest.mark.parametrize("action_type", NEW_TYPES)
def test_spaces_and_checkers(action_type):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(ENV_ID, cycle=URBAN, book_keeper=True, preview_s=3, action_type=action_type)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
        sb3_checker.check_env(env.unwrapped, warn=True)  # symmetric Box: no advice at all


@pytest.mark.parametrize("action_type", NEW_TYPES)
def test_actions_clipped_and_checked(action_type):
    env = gym.make(ENV_ID, config="P-4", cycle=URBAN, action_type=action_type)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.5], np.float32))
    assert info["action_clipped"] is True
    np.testing.assert_array_equal(info["action"], [1.0])
    _, _, _, _, info = env.step(np.array([-0.25], np.float32))
    assert info["action_clipped"] is False
    np.testing.assert_array_equal(info["action"], np.array([-0.25], np.float32))
    with pytest.raises(ValueError, match=f"action_type='{action_type}'"):
        env.step(np.array([0.5, 0.5], np.float32))
    with pytest.raises(ValueError, match=r"finite \(in \[-1, 1\]\)"):
        env.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError, match="equivalence_factor_range"):
        gym.make(ENV_ID, action_type=action_type, equivalence_factor_range=(3.0, 2.0))


@pytest.mark.parametrize("action_type", ("power_split", *NEW_TYPES, "equivalence_feedback"))
def test_vector_env_equals_single_envs(action_type):
    """The vector env steps exactly as N single envs with every power-split action type
    (observations, rewards, flags, infos' actions; next-step autoreset), clipping
    included; ``equivalence_feedback``: the equivalence factor around its feedback centre."""
    n = 3
    kw = {"config": "C-3", "em_kw": 16, "cycle": ["THESIS-URBAN", "ECE-15"],
          "action_type": action_type, "reward": "soc-feedback"}
    if action_type == "equivalence_feedback":
        kw.update(action_type="equivalence_factor", equivalence_factor_feedback=(3.0, 10.0, 100.0))
    venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    singles = [gym.make(ENV_ID, **kw) for _ in range(n)]
    obs, _ = venv.reset(seed=5)
    np.testing.assert_array_equal(obs, np.stack([e.reset(seed=5 + i)[0]
                                                 for i, e in enumerate(singles)]))
    rng = np.random.default_rng(1)
    done = np.zeros(n, dtype=bool)
    for _ in range(450):  # past two episode ends
        a = rng.uniform(-1.2, 1.2, (n, 1)).astype(np.float32)  # (power_split's box: [0, 1])
        obs, rew, term, trunc, info = venv.step(a)
        for i, env in enumerate(singles):
            if done[i]:
                o, r, te, tr = env.reset()[0], 0.0, False, False
            else:
                o, r, te, tr, inf = env.step(a[i])
                np.testing.assert_array_equal(inf["action"], info["action"][i])
            np.testing.assert_array_equal(o, obs[i])
            assert r == rew[i] and te == term[i] and tr == trunc[i]
        done = term | trunc


def test_an_engine_without_a_compiled_model_is_refused_clearly():
    class MyEngine(hev_gym.plant.engine.WillansEngine):
        pass

    for action_type in NEW_TYPES:
        with pytest.raises(ValueError, match="compiled plant step, which has no fuel model "
                                             "for MyEngine"):
            gym.make(ENV_ID, cycle=URBAN, engine=MyEngine(), action_type=action_type)


@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_dp_plan_replays_as_engine_share(config):
    """A power-split DP plan, expressed as engine-share actions, replays through the env to
    the plan's trajectory (float32 rounding of the action aside)."""
    r = solve_dp(config, 16.0, URBAN, 0.75, control="power_split")
    policy = DPPolicy(r, action_type="engine_share")
    env = policy.make_env()
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    obs, _ = env.reset(seed=0)
    soc, fuel = [], []
    done = False
    while not done:
        action, _ = policy.predict(obs)
        obs, _, te, tr, info = env.step(action)
        soc.append(info["soc"])
        fuel.append(info["fuel_g"])
        done = te or tr
    np.testing.assert_allclose(soc, r.soc[1:], rtol=0, atol=1e-6)
    assert sum(fuel) == pytest.approx(r.fuel_total_g, rel=1e-4)
