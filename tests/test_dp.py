"""Dynamic programming over the (EMA, GEN) grid (hev_gym.baselines.dp; docs/dp.md).

* the action-independent steps it skips are exactly action-independent, for every powertrain;
* on a tiny problem DP equals brute-force enumeration of every action sequence;
* DP beats every constant policy of its grid under the same final-SOC condition;
* refining the SOC grid changes the cost by less than docs/dp.md states, and the boundary-line
  method removes the plain grid's edge artefact;
* replaying the plan through hev_gym/PowerManager-v0 gives exactly the reported trajectory,
  and stable-baselines3's ``evaluate_policy`` runs it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import itertools
import re
import runpy
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import hev_gym
from hev_gym.baselines.dp import (
    ACTION_FREE,
    EMA_ONLY,
    FINAL_SOC_TOLERANCE,
    GEN_ONLY,
    DPInfeasibleError,
    DPPolicy,
    DPResult,
    action_dependence,
    action_levels,
    solve_dp,
    solve_dp_targets,
    targets_per_solve,
)
from hev_gym.cycles import Cycle
from hev_gym.envs.wrappers import action_index
from hev_gym.errors import ParameterError
from hev_gym.plant.simulation import SOC_CORRECTION_EFFICIENCY
from hev_gym.plant.stepper import CycleStepper

URBAN = "THESIS-URBAN"
ROOT = Path(__file__).resolve().parent.parent
#: a 6 s cycle with every phase: standstill, two accelerating, cruising, two braking steps
TINY = Cycle.from_speed_mps("TINY", [0.0, 0.0, 3.0, 6.0, 6.0, 3.0, 0.0])
TINY_EMA, TINY_GEN = (0.0, 0.5, 1.0), (0.0, 1.0)


@pytest.fixture(scope="module")
def urban_c3():
    return solve_dp("C-3", 16.0, URBAN, 0.8)


def run_env(policy: DPPolicy, env: gym.Env):
    """One episode of ``policy`` in ``env``: per-step SOC and fuel, the last info."""
    obs, info = env.reset(seed=0)
    soc, fuel = [info["soc"]], []
    while True:
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        soc.append(info["soc"])
        fuel.append(info["fuel_g"])
        if terminated or truncated:
            return np.array(soc), np.array(fuel), info


# ---------------------------------------------------------------------------- the grid


def test_action_levels_are_exact_in_float32():
    np.testing.assert_array_equal(action_levels("ema", 5), [0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_array_equal(action_levels("gen", 1), [0.0])
    fine = action_levels("ema", 41)
    assert fine.size == 41 and fine[0] == 0.0 and fine[-1] == 1.0
    np.testing.assert_array_equal(fine.astype(np.float32).astype(np.float64), fine)
    np.testing.assert_array_equal(action_levels("gen", [1.0, 0.2]), [np.float32(0.2), 1.0])
    for bad in (0, [], [1.5], [0.2, 0.2], True, ["x"]):
        with pytest.raises(ParameterError):
            action_levels("ema", bad)


@pytest.mark.parametrize("config", hev_gym.list_configs())
def test_skipped_actions_change_nothing(config):
    """What :func:`action_dependence` says a step does not depend on, it does not depend on
    (bitwise), at SOCs across the window including its bounds: DP evaluates each step only
    for the actions that matter."""
    cycle = hev_gym.load_cycle(URBAN)
    socs = np.array([0.6, 0.6 + 1e-9, 0.65, 0.8, 0.97, 1.0 - 1e-9, 1.0])
    levels = np.array([0.0, 0.3, 1.0])
    acts = np.array(list(itertools.product(levels, levels)))  # (EMA, GEN), 9 pairs
    steps = np.arange(cycle.n_samples - 1)
    s, a = (g.ravel() for g in np.meshgrid(np.arange(socs.size), np.arange(9), indexing="ij"))
    stepper = CycleStepper(config, 16.0, [cycle], num_vehicles=s.size)
    shape = (steps.size, socs.size, 3, 3)  # step, SOC, EMA, GEN
    out = {f: np.empty(shape) for f in ("soc", "fuel", "battery", "unmet")}
    for t in steps:  # every (SOC, action) pair of the step in one plant call
        r = stepper.step(np.zeros(s.size, int), np.full(s.size, t), socs[s], acts[a, 0],
                         acts[a, 1])
        for f, v in (("soc", r.soc_next), ("fuel", r.fuel_g),
                     ("battery", r.audit.battery_chemical_j), ("unmet", r.unmet_w)):
            out[f][t] = v.reshape(shape[1:])
    kind = action_dependence(stepper)
    assert set(np.unique(kind)) <= {ACTION_FREE, EMA_ONLY, GEN_ONLY}
    for name, v in out.items():
        free, ema_only, gen_only = kind == ACTION_FREE, kind == EMA_ONLY, kind == GEN_ONLY
        np.testing.assert_array_equal(v[free], np.broadcast_to(v[free][:, :, :1, :1],
                                                               v[free].shape), name)
        np.testing.assert_array_equal(v[ema_only], np.broadcast_to(v[ema_only][..., :1],
                                                                   v[ema_only].shape), name)
        np.testing.assert_array_equal(v[gen_only], np.broadcast_to(v[gen_only][:, :, :1],
                                                                   v[gen_only].shape), name)
    # and the kinds are not vacuous: the action they keep does change something
    if hev_gym.get_config(config).is_hybrid:
        mid = socs.size // 2
        assert np.any(np.ptp(out["fuel"][kind == EMA_ONLY][:, mid, :, 0], axis=1) > 0)
        assert np.any(np.ptp(out["fuel"][kind == GEN_ONLY][:, mid, 0, :], axis=1) > 0)


@pytest.mark.parametrize("config", hev_gym.list_configs())
@pytest.mark.parametrize("battery", ["ideal", "rint"])
def test_next_soc_rises_with_soc(config, battery):
    """The property the boundary lines and the reachable band rest on: for every step and
    action, the plant's next SOC is a non-decreasing function of SOC."""
    cycle = hev_gym.load_cycle(URBAN)
    socs = np.concatenate(([0.6, 0.6 + 1e-9], np.linspace(0.6, 1.0, 25)[1:-1], [1 - 1e-9, 1.0]))
    levels = np.array([0.0, 0.5, 1.0])
    acts = np.array(list(itertools.product(levels, levels)))
    steps = np.arange(cycle.n_samples - 1)
    a, s = (g.ravel() for g in np.meshgrid(np.arange(9), np.arange(socs.size), indexing="ij"))
    params = hev_gym.PlantParams(battery=hev_gym.plant.battery.BatteryParams(model=battery))
    stepper = CycleStepper(config, 16.0, [cycle], num_vehicles=s.size, params=params)
    nxt = np.empty((steps.size, 9, socs.size))
    for t in steps:  # every (action, SOC) pair of the step in one plant call
        r = stepper.step(np.zeros(s.size, int), np.full(s.size, t), socs[s], acts[a, 0],
                         acts[a, 1])
        nxt[t] = r.soc_next.reshape(9, socs.size)
    assert np.all(np.diff(nxt, axis=-1) >= -1e-15)


# ---------------------------------------------------------------------------- brute force


def brute_force(config: str, soc0: float):
    """Every one of the 6^6 action sequences of TINY, simulated with the plant: the cost of
    each under both objectives (with DP's default penalty of 1 g per kJ of unmet demand:
    TINY's 3 m/s² is more than P-4, or C-3 with an empty battery, can do), and its final
    SOC."""
    acts = np.array([(e, g) for e in TINY_EMA for g in TINY_GEN])
    n_steps = TINY.n_samples - 1
    seqs = np.array(list(itertools.product(range(len(acts)), repeat=n_steps)))
    n = len(seqs)
    stepper = CycleStepper(config, 16.0, [TINY], num_vehicles=n)
    soc, fuel, battery, unmet_kj = np.full(n, soc0), np.zeros(n), np.zeros(n), np.zeros(n)
    for t in range(n_steps):
        r = stepper.step(np.zeros(n, int), np.full(n, t), soc, acts[seqs[:, t], 0],
                         acts[seqs[:, t], 1])
        fuel += r.fuel_g
        battery += r.audit.battery_chemical_j
        unmet_kj += r.unmet_w * 1e-3
        soc = r.soc_next
    k = 1.0 / (SOC_CORRECTION_EFFICIENCY * stepper.params.fuel.lhv_j_per_g)
    return {"fuel": fuel + unmet_kj, "soc_corrected": fuel + k * battery + unmet_kj}, soc


@pytest.mark.parametrize(
    ("config", "soc0"),
    [("C-3", 0.8), ("P-1", 0.8), ("P-4", 0.8), ("SP-1", 0.7), ("C-3", 0.6005), ("P-4", 0.999)],
)
def test_tiny_problem_equals_brute_force(config, soc0):
    """DP's optimum is brute force's, under both final constraints and both objectives, and
    both agree on infeasibility (C-3 from 0.6005 cannot end within 0.002: braking alone
    charges more). DP's cost is that of a real action sequence, so never below brute force;
    it equals brute force once the SOC grid resolves the cost-to-go, which for a few-step
    problem is a staircase (a sequence becomes feasible at one SOC): at 3201 points here
    (1.25e-4 of SOC). At the default 401 points DP is above brute force in one of these
    24 cases, by 2.3 % (docs/dp.md)."""
    costs, soc_final = brute_force(config, soc0)
    for final, objective in itertools.product(("ge", "eq"), ("fuel", "soc_corrected")):
        tol = 0.002
        ok = soc_final >= soc0 if final == "ge" else np.abs(soc_final - soc0) <= tol
        best = float(np.where(ok, costs[objective], np.inf).min())
        for points in (401, 3201):
            kw = {"ema_levels": TINY_EMA, "gen_levels": TINY_GEN, "soc_points": points,
                  "final": final, "tolerance": tol, "objective": objective}
            if not ok.any():
                with pytest.raises(DPInfeasibleError):
                    solve_dp(config, 16.0, TINY, soc0, **kw)
                continue
            r = solve_dp(config, 16.0, TINY, soc0, **kw)
            assert r.cost_g >= best - 1e-9, (final, objective, points)
            if points == 3201:
                assert r.cost_g == pytest.approx(best, abs=1e-9), (final, objective)
            assert r.soc_final >= r.soc_init - FINAL_SOC_TOLERANCE if final == "ge" else (
                abs(r.delta_soc) <= tol + FINAL_SOC_TOLERANCE
            )


# ---------------------------------------------------------------------------- optimality


def constant_policies(config: str):
    """Every constant (EMA, GEN) of the 5 x 5 grid on the urban cycle from SOC 0.8."""
    ema = np.repeat(np.linspace(0.0, 1.0, 5), 5)
    gen = np.tile(np.linspace(0.0, 1.0, 5), 5)
    plant = hev_gym.Plant(hev_gym.batch_powertrains([config] * 25, 16.0))
    return hev_gym.simulate_batch(plant, hev_gym.load_cycle(URBAN), ema=ema, gen=gen,
                                  soc_init=0.8)


@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_dp_beats_every_constant_policy(config):
    """Under the same final-SOC condition, DP's optimum is at most every constant policy's
    (they are sequences of its grid). The objective must be the figure compared: minimising
    fuel with final SOC >= initial, DP ends at the initial SOC, while a constant policy that
    overcharges earns SOC-correction credit (C-3: EMA 25 %, GEN 100 % ends at +0.197 and
    4.95 L/100 km SOC-corrected, below the fuel-optimal plan's 5.21, docs/dp.md)."""
    const = constant_policies(config)
    d = const.delta_soc
    cases = [
        ("ge", "soc_corrected", d >= 0.0, const.soc_corrected_fuel_l_per_100km),
        ("eq", "soc_corrected", np.abs(d) <= 0.01, const.soc_corrected_fuel_l_per_100km),
        ("ge", "fuel", d >= 0.0, const.fuel_l_per_100km),
    ]
    for final, objective, feasible, figure in cases:
        assert feasible.any()
        r = solve_dp(config, 16.0, URBAN, 0.8, final=final, tolerance=0.01,
                     objective=objective)
        dp_figure = (r.soc_corrected_fuel_l_per_100km if objective == "soc_corrected"
                     else r.fuel_l_per_100km)
        assert dp_figure <= figure[feasible].min(), (final, objective)
        assert not r.missed.any()


# 25 DP solves a configuration: C-3 in the default run, P-4 (slow) with -m slow; DP for a
# target SOC on P-4 stays in the default run (test_soc_target_sets_the_final_constraint)
@pytest.mark.parametrize("config", ["C-3", pytest.param("P-4", marks=pytest.mark.slow)])
def test_dp_at_a_policys_own_final_soc_beats_it(config):
    """The strict comparison: DP solved for a policy's own final SOC (``soc_target``, final
    SOC >= it, least fuel) uses no more fuel and no more SOC-corrected fuel than any constant
    policy of the grid (equal, up to rounding, where the policy is the only way to end that
    high)."""
    const = constant_policies(config)
    rounding = 1.0 + 1e-12
    for i in range(25):
        r = solve_dp(config, 16.0, URBAN, 0.8, soc_target=float(const.soc_final[i]))
        assert r.soc_final >= const.soc_final[i] - FINAL_SOC_TOLERANCE
        assert (r.soc_corrected_fuel_l_per_100km
                <= const.soc_corrected_fuel_l_per_100km[i] * rounding), i
        assert r.fuel_l_per_100km <= const.fuel_l_per_100km[i] * rounding, i


def test_soc_target_sets_the_final_constraint():
    r = solve_dp("C-3", 16.0, URBAN, 0.8, soc_target=0.85)
    assert r.soc_target == 0.85 and r.soc_final >= 0.85 - FINAL_SOC_TOLERANCE
    r = solve_dp("P-4", 16.0, URBAN, 0.8, soc_target=0.77, final="eq", tolerance=0.004)
    assert abs(r.soc_final - 0.77) <= 0.004 + FINAL_SOC_TOLERANCE
    assert r.env_kwargs()["soc_target"] == 0.77
    with pytest.raises(ParameterError, match="soc_target"):
        solve_dp("C-3", 16.0, TINY, 0.8, soc_target=1.2)


def test_result_is_consistent(urban_c3):
    r = urban_c3
    T = r.n_steps
    assert T == 200 and r.soc.shape == (T + 1,) and r.actions.shape == (T, 2)
    assert r.soc[0] == 0.8 and r.soc_final >= 0.8 - FINAL_SOC_TOLERANCE
    assert r.n_actions == 25 and r.soc_points == 401 and r.objective == "fuel"
    # the index is the thesis' discrete action (ThesisDiscreteActions) for the 5 x 5 grid
    for (ema, gen), i in zip(r.actions, r.action_index, strict=True):
        assert action_index(ema, gen) == i
    # a component that does not matter is held from the step before
    for t in range(1, T):
        for j in range(2):
            if not r.action_matters[t, j]:
                assert r.actions[t, j] == r.actions[t - 1, j]
    assert r.cost_g == pytest.approx(r.fuel_total_g)
    assert r.cost_g == pytest.approx(r.predicted_cost_g, rel=0.01)
    assert r.metrics["soc_final"] == r.soc_final
    assert set(r.timings_s) == {"setup", "boundary", "backward", "forward"}
    assert 0.0 < r.compute_time_s < 30.0
    assert not r.missed.any()
    # the trajectory lies inside the band DP evaluated: above the boundary line, between
    # the reachable edges; the final cost-to-go is inf below the target
    tol = FINAL_SOC_TOLERANCE
    assert np.all(r.soc >= r.soc_lower - tol)
    assert np.all((r.soc >= r.soc_reachable_low - tol) & (r.soc <= r.soc_reachable_high + tol))
    assert r.soc_reachable_low[0] == r.soc_reachable_high[0] == 0.8
    assert np.isinf(r.cost_to_go[-1][r.soc_grid < 0.8]).all()
    assert "C-3" in r.summary() and "401 SOC" in r.summary()


# ---------------------------------------------------------------------------- the grid


def relative_changes(costs):
    return [abs(b - a) / a for a, b in itertools.pairwise(costs)]


@pytest.mark.parametrize(
    ("config", "cycle", "levels", "bound"),
    [("C-3", URBAN, (5, 5), 0.01), ("P-4", URBAN, (5, 5), 0.01),
     ("C-3", "NEDC", (41, 1), 0.0005)],
)
def test_refining_the_grid_changes_the_cost_little(config, cycle, levels, bound):
    """SOC points 101 -> 201 -> 401: each refinement changes the optimal cost by less than
    the bound docs/dp.md states (1 % on the 200 s urban cycle, 0.05 % on NEDC)."""
    costs = [solve_dp(config, 16.0, cycle, 0.8, soc_points=p, ema_levels=levels[0],
                      gen_levels=levels[1]).cost_g for p in (101, 201, 401)]
    assert max(relative_changes(costs)) < bound, costs


def test_boundary_line_removes_the_grid_artefact():
    """On the plain grid the final constraint's edge is lost one cell at a time backwards:
    from 0.8 on NEDC the plan ends far above the initial SOC, at a higher cost, the more so
    the coarser the grid (and within 0.01 it finds no plan at all at 101-401 points). The
    boundary line ends at the initial SOC and its cost hardly moves with the grid."""
    line, none = {}, {}
    for p in (101, 201, 401):
        line[p] = solve_dp("C-3", 16.0, "NEDC", 0.8, soc_points=p, boundary="line")
        none[p] = solve_dp("C-3", 16.0, "NEDC", 0.8, soc_points=p, boundary="none")
    for p in line:
        assert line[p].soc_final - 0.8 < 1e-3
        assert line[p].cost_g < none[p].cost_g
        # the artefact: the plain grid's feasible region starts above the exact line
        assert np.all(none[p].soc_lower[:-1] >= line[p].soc_lower[:-1] - 1e-12)
    assert none[101].soc_final - 0.8 > 0.05
    assert relative_changes([none[p].cost_g for p in none])[0] > 0.01
    assert max(relative_changes([line[p].cost_g for p in line])) < 0.001
    with pytest.raises(DPInfeasibleError, match="boundary='line' does not"):
        solve_dp("C-3", 16.0, "NEDC", 0.8, soc_points=101, boundary="none", final="eq")


# ---------------------------------------------------------------------------- the env


@pytest.mark.parametrize(
    ("config", "kw"),
    [("C-3", {"ema_levels": 41, "gen_levels": 1}),  # levels not exact in decimal
     ("P-1", {"ema_levels": 3, "gen_levels": 3, "final": "eq", "tolerance": 0.005}),
     ("P-4", {"params": {"battery": {"model": "rint"}}})],
)
def test_replay_through_the_env_gives_the_reported_trajectory(config, kw):
    """DP's trajectory is its policy's forward simulation on the env's own plant, so the env
    replays it exactly: every step's SOC and fuel, and the episode metrics."""
    r = solve_dp(config, 16.0, URBAN, 0.75, **kw)
    policy = DPPolicy(r)
    soc, fuel, info = run_env(policy, policy.make_env(book_keeper=True, preview_s=3))
    np.testing.assert_array_equal(soc, r.soc)
    np.testing.assert_array_equal(fuel, r.fuel_g)
    metrics = info["episode_metrics"]
    for key, value in r.metrics.items():
        assert metrics[key] == value, key


def test_evaluate_policy_runs_the_plan():
    """With the env's default reward as its objective (SOC-corrected fuel, final SOC within
    the reward's band, unmet demand at the violation weight), DP's cost is minus the return
    the env pays the replayed plan."""
    r = solve_dp("P-4", 16.0, URBAN, 0.8, objective="soc_corrected", final="eq",
                 tolerance=0.01)
    policy = DPPolicy(r)
    _, _, info = run_env(policy, policy.make_env())
    assert info["episode_metrics"]["reward"] == pytest.approx(-r.cost_g, rel=1e-12)
    rewards, lengths = evaluate_policy(policy, Monitor(policy.make_env()), n_eval_episodes=2,
                                       return_episode_rewards=True)
    assert lengths == [200, 200]
    np.testing.assert_allclose(rewards, -r.cost_g, rtol=1e-6)  # Monitor rounds to 1e-6
    # two sub-envs at once, each reading its own step from its observation
    venv = DummyVecEnv([lambda: Monitor(policy.make_env())] * 2)
    mean, _ = evaluate_policy(policy, venv, n_eval_episodes=4)
    assert mean == pytest.approx(-r.cost_g, rel=1e-6)


def test_unmet_demand_is_penalised():
    """Left free, unmet demand is a way to save fuel: the plan runs the battery flat before
    US06's hard accelerations and misses the trace for 35 s. At the env's violation weight it
    misses only the 8 s no action avoids (C-3 misses 8 s with EMA = GEN = 0, more with any
    constant policy that assists)."""
    free = solve_dp("C-3", 16.0, "US06", 0.8, unmet_cost_g_per_kj=0.0)
    paid = solve_dp("C-3", 16.0, "US06", 0.8)
    assert free.missed.sum() > 20 and free.fuel_total_g < paid.fuel_total_g
    assert paid.missed.sum() == hev_gym.simulate("C-3", "US06", em_kw=16.0, ema=0.0, gen=0.0,
                                                 soc_init=0.8)["trace_missed_steps"]


def test_predict_protocol(urban_c3):
    policy = DPPolicy(urban_c3)
    env = policy.make_env()
    obs, _ = env.reset()
    action, state = policy.predict(obs, state=None, episode_start=np.array([True]))
    assert action.shape == (2,) and action.dtype == np.float32 and state is None
    assert env.action_space.contains(action)
    np.testing.assert_array_equal(action, urban_c3.actions[0].astype(np.float32))
    batch, _ = policy.predict(np.stack([obs, obs]), deterministic=True)
    assert batch.shape == (2, 2)
    with pytest.raises(ValueError, match="observations"):
        policy.predict(np.zeros(3))
    with pytest.raises(ValueError, match="fixed by the plan"):
        policy.make_env(repetitions=2)


# ---------------------------------------------------------------------------- several targets
def assert_same_result(a: DPResult, b: DPResult) -> None:
    """Every field of two results equal, bit for bit (the work's accounting aside)."""
    for f in dataclasses.fields(DPResult):
        if f.name in ("timings_s", "plant_evaluations"):
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        elif f.name in ("config", "cycle"):
            assert x.name == y.name, f.name
        elif f.name in ("params", "engine"):
            assert repr(x) == repr(y), f.name
        else:
            assert x == y, f.name


@pytest.mark.parametrize(
    ("control", "cycle", "final"),
    [("ema_gen", URBAN, "ge"), ("power_split", "ECE-15", "ge"), ("ema_gen", URBAN, "eq"),
     ("power_split", URBAN, "eq")],
)
def test_final_socs_solved_together_equal_each_solved_alone(control, cycle, final):
    """solve_dp_targets evaluates the plant once for all its targets (their bands' union),
    and each result is solve_dp's for that target, bit for bit -- an infeasible one the same
    error."""
    targets = [0.8, 0.7, 0.7812345678, 0.85, 0.6]
    kw = {"control": control, "final": final, "tolerance": 0.001}
    together = solve_dp_targets("C-3", 16.0, cycle, 0.8, targets, **kw)
    assert len(together) == len(targets)
    alone_evaluations = together_evaluations = 0
    for x, r in zip(targets, together, strict=True):
        try:
            alone = solve_dp("C-3", 16.0, cycle, 0.8, soc_target=x, **kw)
        except DPInfeasibleError as exc:
            assert isinstance(r, DPInfeasibleError) and str(r) == str(exc)
            continue
        assert isinstance(r, DPResult) and r.soc_target == x
        assert_same_result(r, alone)
        alone_evaluations += alone.plant_evaluations
        together_evaluations += r.plant_evaluations
    assert together_evaluations < 0.6 * alone_evaluations


@pytest.mark.parametrize(
    ("targets", "kw", "message"),
    [([], {}, "1 to 64 SOCs"), ([0.8] * 65, {}, "1 to 64 SOCs, got 65"),
     ("0.8", {}, "a sequence of SOCs"), (np.zeros((2, 2)), {}, "a 1-D array"),
     ([0.8, 1.5], {}, "soc_target 1.5 must lie inside"),
     ([0.8], {"soc_target": 0.7}, "unknown option(s) soc_target"),
     ([0.8], {"levels": 3}, "unknown option(s) levels")],
)
def test_solve_dp_targets_refuses_bad_arguments(targets, kw, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        solve_dp_targets("C-3", 16.0, TINY, 0.8, targets, **kw)


def test_solve_dp_targets_bounds_its_memory():
    """On a long cycle fewer targets are taken at once: their cost-to-go tables stay within
    MAX_TARGETS_BYTES (refused before anything is solved)."""
    long = Cycle.from_speed_mps("LONG", np.zeros(20_001))
    assert targets_per_solve(20_000, 401) == 16
    for many in ([0.8] * 17, np.full(17, 0.8)):  # (a 1-D array is a sequence of SOCs too)
        with pytest.raises(ParameterError, match=r"1 to 16 SOCs on this cycle and SOC grid"):
            solve_dp_targets("C-3", 16.0, long, 0.8, many)


# ---------------------------------------------------------------------------- errors


def test_infeasible_constraint_is_a_clear_error():
    # regeneration while braking alone takes the urban cycle from 0.6 above 0.601
    with pytest.raises(DPInfeasibleError, match=r"within 0\.001 of the initial 0\.6"):
        solve_dp("C-3", 16.0, URBAN, 0.6, final="eq", tolerance=0.001)


@pytest.mark.parametrize(
    "kw",
    [{"final": "le"}, {"final": "eq", "tolerance": 0.0}, {"objective": "co2"},
     {"boundary": "grid"}, {"soc_points": 2}, {"soc_points": 40.5}, {"soc_init": 0.5},
     {"em_kw": -1.0}, {"ema_levels": 0}, {"batch_size": 0}, {"cycle": 3},
     {"unmet_cost_g_per_kj": -1.0}],
)
def test_bad_arguments_are_parameter_errors(kw):
    args = {"config": "C-3", "cycle": TINY, **kw}
    with pytest.raises(ParameterError):
        solve_dp(**args)


def test_conventional_van_sustains_charge_trivially():
    r = solve_dp("CONV", 16.0, URBAN, 0.7)
    assert np.all(r.soc == 0.7) and r.cost_g > 0


# ---------------------------------------------------------------------------- benchmark


def test_benchmark_script_runs(monkeypatch):
    out = io.StringIO()
    monkeypatch.setattr(sys, "argv", ["bench_dp.py", "--quick"])
    with contextlib.redirect_stdout(out):
        runpy.run_path(str(ROOT / "benchmarks" / "bench_dp.py"), run_name="__main__")
    text = out.getvalue()
    assert "THESIS-URBAN" in text and "SOC points" in text
    out = io.StringIO()
    monkeypatch.setattr(sys, "argv", ["bench_dp.py", "--targets", "--quick"])
    with contextlib.redirect_stdout(out):
        runpy.run_path(str(ROOT / "benchmarks" / "bench_dp.py"), run_name="__main__")
    rows = [ln for ln in out.getvalue().splitlines() if ln.startswith("| THESIS-URBAN")]
    assert len(rows) == 2 and all(ln.endswith("| yes |") for ln in rows), rows
