"""ECMS and adaptive ECMS (hev_gym.baselines.ecms)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import hev_gym  # noqa: F401
from hev_gym.baselines.ecms import (
    AdaptiveECMSPolicy,
    ECMSPolicy,
    run_episode,
    tune_equivalence_factor,
)
from hev_gym.errors import ParameterError
from hev_gym.plant.core import Plant
from hev_gym.plant.powertrain import batch_powertrains

ENV_ID = "hev_gym/PowerManager-v0"


def _env(config="C-3", cycle="THESIS-URBAN"):
    return gym.make(ENV_ID, config=config, em_kw=16, cycle=cycle, soc_init=0.8)


@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_tuned_ecms_is_charge_sustaining(config):
    env = _env(config)
    s, m = tune_equivalence_factor(env)
    assert m["charge_sustaining"], m["delta_soc"]
    assert 0.5 < s < 8.0


def test_equivalence_factor_moves_delta_soc_the_right_way():
    env = _env()
    low = run_episode(env, ECMSPolicy(env, 1.0))["delta_soc"]
    high = run_episode(env, ECMSPolicy(env, 5.0))["delta_soc"]
    assert low < 0.0 < high  # cheap battery drains it, dear battery charges it


def test_ecms_choice_is_the_grid_minimum():
    env = _env()
    pol = ECMSPolicy(env, 2.7, ema_levels=3, gen_levels=2)
    obs, _ = env.reset(seed=0)
    for _ in range(40):  # into the first acceleration
        obs, *_ = env.step(np.array([0.0, 0.0], np.float32))
    action, _ = pol.predict(obs)
    assert action.shape == (2,) and action.dtype == np.float32
    assert any(np.allclose(action, a) for a in pol.actions)
    # batched predict equals row-wise predict
    batch = np.stack([obs, obs])
    acts, _ = pol.predict(batch)
    np.testing.assert_array_equal(acts[0], action)
    np.testing.assert_array_equal(acts[1], action)



def _every_candidate_on_its_own(pol, obs):
    """ECMS' choice with each candidate's kinematics computed for it (one plant vehicle per
    (observation, action), no sharing): what ECMSPolicy.predict must choose."""
    r, dt, a = pol._reader, pol.settings.dt_s, len(pol.actions)
    soc, v0 = r.physical(obs, "soc"), r.physical(obs, "speed_mps")
    v1 = np.maximum(v0 + r.physical(obs, "accel_mps2") * dt, 0.0)
    s = pol.settings
    plant = Plant(batch_powertrains([s.config] * (len(obs) * a), s.em_kw), s.params, s.engine)
    kin = plant.kinematics(np.repeat(v0, a), np.repeat(v1, a), 0.0, dt)
    res = plant.apply(kin, np.repeat(soc, a), np.tile(pol.actions[:, 0], len(obs)),
                      np.tile(pol.actions[:, 1], len(obs)), dt, full=False)
    cost = (res.fuel_g + np.repeat(pol.equivalence_factor(soc), a)
            * res.audit.battery_chemical_j / pol._lhv)
    return pol.actions[cost.reshape(len(obs), a).argmin(axis=1)].astype(np.float32)


@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_shared_kinematics_choose_what_each_candidate_would(config):
    """The candidates share their observation's kinematics (Plant.apply on one vehicle's):
    over a whole episode, and for a batch of different observations, the actions are
    exactly those of computing every candidate's kinematics on its own."""
    env = _env(config)
    for pol in (ECMSPolicy(env, 2.7), AdaptiveECMSPolicy(env)):
        obs, _ = env.reset(seed=0)
        seen, done = [], False
        while not done:
            action, _ = pol.predict(obs)
            np.testing.assert_array_equal(action, _every_candidate_on_its_own(pol, obs[None])[0])
            seen.append(obs)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        batch = np.stack(seen[::20])
        np.testing.assert_array_equal(pol.predict(batch)[0],
                                      _every_candidate_on_its_own(pol, batch))



def test_kinematics_are_kept_per_speeds_and_bounded(monkeypatch):
    """A step's kinematics are computed once per distinct speeds (the same object again for
    the same speeds) and no more than KINEMATICS_MEMO_SIZE are kept."""
    import hev_gym.baselines.ecms as ecms

    monkeypatch.setattr(ecms, "KINEMATICS_MEMO_SIZE", 3)
    env = _env()
    pol = ECMSPolicy(env, 2.7)
    plant = pol._plant(1)
    first = pol._kinematics(plant, np.array([5.0]), np.array([6.0]))
    assert pol._kinematics(plant, np.array([5.0]), np.array([6.0])) is first
    for v in (1.0, 2.0, 3.0, 4.0):
        pol._kinematics(plant, np.array([v]), np.array([v]))
        assert len(pol._kinematics_by_speeds) <= 3
    assert pol._kinematics(plant, np.array([5.0]), np.array([6.0])) is not first


@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_steps_of_the_env_cycles_are_tabulated_ahead_as_they_would_be_one_by_one(config,
                                                                                 monkeypatch):
    """The kinematics ECMS tabulates ahead for the env's cycles (all at once) are, for every
    step's speeds, bit for bit those it would compute from that one observation; an episode
    on those cycles finds every step there; without them it chooses the same actions."""
    import hev_gym.baselines.ecms as ecms

    env = gym.make(ENV_ID, config=config, em_kw=16, cycle=["THESIS-URBAN", "ECE-15"],
                   soc_init=0.8)
    pol = AdaptiveECMSPolicy(env)
    plant = pol._plant(1)
    assert len(pol._trace_steps) > 100
    for (b0, b1), table in list(pol._trace_steps.items())[::7]:
        v0, v1 = np.frombuffer(b0), np.frombuffer(b1)
        alone = plant.tabulate(plant.kinematics(v0, v1, 0.0, 1.0))
        np.testing.assert_array_equal(table.rows, alone.rows)
    metrics = [run_episode(env, pol)]
    assert not pol._kinematics_by_speeds  # nothing computed during the episode
    other = pol.with_factor(3.1)  # (what the tuner runs: the tables shared)
    assert other._trace_steps is pol._trace_steps and (other.s, pol.s) == (3.1, 2.7)
    env.reset(seed=0)
    obs = np.stack([env.step(np.array([0.5, 0.5], np.float32))[0] for _ in range(150)])
    fresh = AdaptiveECMSPolicy(env, 3.1)
    assert len({tuple(fresh.predict(o)[0]) for o in obs}) > 1  # (steps that differ)
    for o in obs:
        np.testing.assert_array_equal(other.predict(o)[0], fresh.predict(o)[0])
    monkeypatch.setattr(ecms, "TRACE_STEPS_MAX", 0)  # every step computed as it comes
    bare = AdaptiveECMSPolicy(env)
    assert not bare._trace_steps
    metrics.append(run_episode(env, bare))
    assert bare._kinematics_by_speeds
    for k in ("fuel_g", "soc_final", "battery_chemical_j"):
        assert metrics[0][k] == metrics[1][k], k


def test_adaptive_ecms_feedback_sign():
    env = _env()
    pol = AdaptiveECMSPolicy(env, s0=2.7, kp=20.0, soc_target=0.8)
    s = pol.equivalence_factor(np.array([0.7, 0.8, 0.9]))
    np.testing.assert_allclose(s, [4.7, 2.7, 0.7])  # low SOC makes battery energy dearer
    m = run_episode(env, pol)
    assert abs(m["delta_soc"]) < 0.05


def test_bad_arguments():
    env = _env()
    with pytest.raises(ParameterError):
        ECMSPolicy(env, float("nan"))
    with pytest.raises(ParameterError):
        ECMSPolicy(env, 2.0, ema_levels=0)
    with pytest.raises(ParameterError):
        AdaptiveECMSPolicy(env, kp=-1.0)


@pytest.mark.parametrize("config", ["C-3", "P-4"])
@pytest.mark.parametrize("cycle", ["THESIS-URBAN", "UDDS"])
def test_adaptive_ecms_holds_its_target_without_tuning(config, cycle):
    """What A-ECMS claims (docs/baselines.md): within ±0.02 of its target, one (s0, kp) for
    every cycle, on cycles whose last stop regenerates little; and what it does not: NEDC's
    final stop from 120 km/h leaves it well above (a causal controller cannot spend that
    charge beforehand)."""
    env = _env(config, cycle)
    m = run_episode(env, AdaptiveECMSPolicy(env))
    assert abs(m["delta_soc"]) <= 0.02, m["delta_soc"]


def test_adaptive_ecms_cannot_anticipate_the_last_deceleration():
    env = _env("C-3", "NEDC")
    m = run_episode(env, AdaptiveECMSPolicy(env))
    assert m["delta_soc"] > 0.05 and not m["charge_sustaining"]


class _OneStepEpisode:
    """An env whose episode is one step, its dSOC ``dsoc(s)`` of the action ``s`` (what
    :class:`_Constant` answers): the tuner's search without a plant."""

    def __init__(self, dsoc):
        self.dsoc = dsoc
        self.tried: list[float] = []

    def reset(self, seed=None):
        return np.zeros(1), {}

    def step(self, s):
        self.tried.append(s)
        d = float(self.dsoc(s))
        return np.zeros(1), 0.0, True, False, {
            "episode_metrics": {"delta_soc": d, "charge_sustaining": abs(d) <= 0.01}}


class _Constant:
    def __init__(self, env, s):
        self.s = s

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.s, state


def _bisection(dsoc, low=0.5, high=8.0, iterations=14, tolerance=0.01):
    """The tuner's former search (bisection): the episodes it needs and its closest dSOC."""
    best = None
    for n in range(1, iterations + 1):
        mid = 0.5 * (low + high)
        d = dsoc(mid)
        best = d if best is None or abs(d) < abs(best) else best
        if abs(d) <= 0.5 * tolerance:
            return n, d
        low, high = (mid, high) if d < 0 else (low, mid)
    return iterations, best


def _staircase(seed, steps, mean_step):
    """A monotone step function of s on [0.5, 8] crossing zero, like dSOC(s) over a
    discrete set of candidate actions: ``steps`` steps at random s, of random heights."""
    rng = np.random.default_rng(seed)
    edges = np.sort(rng.uniform(0.5, 8.0, steps))
    levels = np.cumsum(rng.exponential(mean_step, steps + 1))
    levels -= levels[rng.integers(2, steps - 1)] + rng.uniform(-0.004, 0.004)
    return lambda s: levels[np.searchsorted(edges, s)]


def _tune(dsoc, **kw):
    env = _OneStepEpisode(dsoc)
    s, m = tune_equivalence_factor(env, make_policy=_Constant, **kw)
    return env, s, m


@pytest.mark.parametrize(("steps", "mean_step"), [(12, 0.02), (200, 0.002)])
def test_tuner_succeeds_where_bisection_did(steps, mean_step):
    """On 200 staircases (few large steps; many small ones, as ECMS' dSOC(s) has), within
    the episode cap: charge-sustaining (|dSOC| <= tol / 2) wherever bisection was; on the
    fine ones in fewer episodes in all (the interpolation pays)."""
    ours = theirs = 0
    for seed in range(200):
        dsoc = _staircase(seed, steps, mean_step)
        n_bisect, d_bisect = _bisection(dsoc)
        env, s, m = _tune(dsoc)
        assert len(env.tried) <= 14
        assert m["delta_soc"] == dsoc(s)
        if abs(d_bisect) <= 0.005:
            assert abs(m["delta_soc"]) <= 0.005, seed
        ours, theirs = ours + len(env.tried), theirs + n_bisect
    if steps > 100:
        assert ours < 0.9 * theirs, (ours, theirs)


def test_tuner_on_a_smooth_dsoc_needs_few_episodes():
    dsoc = lambda s: 0.04 * (s - 2.718)  # noqa: E731
    env, _, m = _tune(dsoc)
    assert abs(m["delta_soc"]) <= 0.005 and len(env.tried) == 3, env.tried
    assert _bisection(dsoc)[0] == 5


@pytest.mark.parametrize("iterations", [1, 2, 3, 7, 14, 30])
def test_tuner_never_runs_more_episodes_than_iterations(iterations):
    env, s, _ = _tune(lambda s: -0.02 if s < 2.8 else 0.03, iterations=iterations)
    assert len(env.tried) == iterations  # no s within the tolerance: it runs them all
    assert s in env.tried


def test_tuner_returns_the_closest_when_none_is_within_tolerance():
    """dSOC jumps across the band (-0.02 -> +0.03 at s = 2.8): the closest end found, not
    charge-sustaining, and the bracket closes on the jump at least as fast as bisection
    two episodes earlier would (ITP's bound with TUNING_SLACK_EPISODES = 2)."""
    def dsoc(s):
        return -0.02 if s < 2.8 else 0.03

    env, s, m = _tune(dsoc)
    assert m["delta_soc"] == -0.02 and not m["charge_sustaining"]
    assert s < 2.8 and min(abs(dsoc(x)) for x in env.tried) == 0.02
    for k in range(1, len(env.tried) + 1):
        lo = max([0.5] + [x for x in env.tried[:k] if x < 2.8])
        hi = min([8.0] + [x for x in env.tried[:k] if x >= 2.8])
        assert hi - lo <= 7.5 / 2.0 ** (k - 2) + 1e-12, (k, lo, hi)


def test_tuner_bracket_bound_holds_when_interpolation_is_misled():
    """A tiny dSOC above the root and a large one below draw the interpolated s to the high
    end every time; the projection still shrinks the bracket (bound of the test above)."""
    def dsoc(s):
        return -1.0 if s < 1.0 else 1e-6

    env, _, _ = _tune(dsoc, tolerance=1e-9)
    assert len(env.tried) == 14
    for k in range(1, 15):
        lo = max([0.5] + [x for x in env.tried[:k] if x < 1.0])
        hi = min([8.0] + [x for x in env.tried[:k] if x >= 1.0])
        assert hi - lo <= 7.5 / 2.0 ** (k - 2) + 1e-12, (k, lo, hi)


def test_tuner_arguments():
    env = _OneStepEpisode(lambda s: s - 3.0)
    for kw, match in (({"iterations": 0}, "iterations"), ({"iterations": 2.5}, "iterations"),
                      ({"tolerance": 0.0}, "tolerance"), ({"low": 3.0, "high": 3.0}, "low <")):
        with pytest.raises(ParameterError, match=match):
            tune_equivalence_factor(env, make_policy=_Constant, **kw)


def test_evaluate_ecms_tabulates_its_steps_once(monkeypatch):
    """``evaluate("ecms")`` builds one policy (its steps' tables) for the tuning and the
    episode, and drives the factor it tuned."""
    from hev_gym.baselines import ecms
    from hev_gym.baselines.evaluate import evaluate

    built = []
    init = ecms.ECMSPolicy.__init__

    def counted(self, *args, **kwargs):
        built.append(args[1] if len(args) > 1 else kwargs.get("s"))
        init(self, *args, **kwargs)

    monkeypatch.setattr(ecms.ECMSPolicy, "__init__", counted)
    m = evaluate("ecms", "C-3", 16, "ECE-15", 0.8, with_dp=False, use_cache=False)
    assert len(built) == 1 and m["charge_sustaining"]
    env = _env(cycle="ECE-15")
    s, _ = tune_equivalence_factor(env)
    assert m["fuel_g"] == run_episode(env, ECMSPolicy(env, s))["fuel_g"]
