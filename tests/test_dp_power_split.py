"""DP over the full machine/engine power split (``solve_dp(control="power_split")``;
docs/dp.md) and the env's ``action_type="power_split"`` that replays it.

* on a tiny problem DP equals brute-force enumeration of every sequence of its levels;
* the battery-free shortcut of the backward pass changes nothing (bit for bit);
* refining the SOC grid and the power levels changes the cost by less than docs/dp.md states;
* the env replays the plan exactly; the split's optimum is at most the (EMA, GEN) grid's.
"""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest

import hev_gym
import hev_gym.baselines.dp as dp
from hev_gym.baselines.dp import (
    FINAL_SOC_TOLERANCE,
    POWER_SPLIT,
    DPInfeasibleError,
    DPPolicy,
    action_dependence,
    action_levels,
    solve_dp,
)
from hev_gym.cycles import Cycle
from hev_gym.plant.simulation import SOC_CORRECTION_EFFICIENCY
from hev_gym.plant.stepper import CycleStepper

URBAN = "THESIS-URBAN"
#: a 6 s cycle with every phase: standstill, two accelerating, cruising, two braking steps
TINY = Cycle.from_speed_mps("TINY", [0.0, 0.0, 3.0, 6.0, 6.0, 3.0, 0.0])
TINY_LEVELS = 4


def brute_force_split(config: str, soc0: float):
    """Every one of the 4^6 sequences of power-split levels on TINY, simulated with the
    batched plant: costs under both objectives (1 g per kJ unmet) and final SOCs."""
    levels = action_levels("power_levels", TINY_LEVELS)
    n_steps = TINY.n_samples - 1
    seqs = np.array(list(itertools.product(range(levels.size), repeat=n_steps)))
    n = len(seqs)
    stepper = CycleStepper(config, 16.0, [TINY], num_vehicles=n)
    soc, fuel, battery, unmet_kj = np.full(n, soc0), np.zeros(n), np.zeros(n), np.zeros(n)
    for t in range(n_steps):
        r = stepper.step_split(np.zeros(n, int), np.full(n, t), soc, levels[seqs[:, t]])
        fuel += r.fuel_g
        battery += r.audit.battery_chemical_j
        unmet_kj += r.unmet_w * 1e-3
        soc = r.soc_next
    k = 1.0 / (SOC_CORRECTION_EFFICIENCY * stepper.params.fuel.lhv_j_per_g)
    return {"fuel": fuel + unmet_kj, "soc_corrected": fuel + k * battery + unmet_kj}, soc


@pytest.mark.parametrize(
    ("config", "soc0"), [("C-3", 0.8), ("P-1", 0.8), ("P-4", 0.8), ("P-4", 0.999)]
)
def test_tiny_problem_equals_brute_force(config, soc0):
    """Power-split DP's optimum is brute force's, under both final constraints and both
    objectives; never below it (its cost is a real sequence's); equal at 3201 SOC points."""
    costs, soc_final = brute_force_split(config, soc0)
    for final, objective in itertools.product(("ge", "eq"), ("fuel", "soc_corrected")):
        tol = 0.002
        ok = soc_final >= soc0 if final == "ge" else np.abs(soc_final - soc0) <= tol
        best = float(np.where(ok, costs[objective], np.inf).min())
        for points in (401, 3201):
            kw = {"control": "power_split", "power_levels": TINY_LEVELS, "soc_points": points,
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


@pytest.mark.parametrize("battery", ["ideal", "rint"])
def test_battery_free_shortcut_is_exact(monkeypatch, battery):
    """The backward pass's shortcut (the plant once per step and level where the battery's
    limits cannot bind, ``step_battery`` for the other SOCs) gives the cost-to-go and the
    plan of the plant evaluated everywhere, bit for bit."""
    kw = {"control": "power_split", "params": {"battery": {"model": battery}}}
    fast = solve_dp("C-3", 16.0, URBAN, 0.8, **kw)
    monkeypatch.setattr(dp, "_BATTERY_FREE_SHORTCUT", False)
    slow = solve_dp("C-3", 16.0, URBAN, 0.8, **kw)
    np.testing.assert_array_equal(fast.cost_to_go, slow.cost_to_go)
    np.testing.assert_array_equal(fast.actions, slow.actions)
    assert fast.plant_evaluations < slow.plant_evaluations / 3


def test_action_dependence_power_split():
    """Every traction step of a hybrid depends on the split, braking ones where the machines
    regenerate, standstill ones only with an idle charger; the van has nothing to split."""
    cyc = hev_gym.load_cycle(URBAN)
    for config, idle in (("C-3", False), ("P-1", True), ("CONV", None)):
        stepper = CycleStepper(config, 16.0, [cyc])
        kin = stepper.kinematics_of(0)
        kind = action_dependence(stepper, control="power_split")
        if idle is None:
            assert np.all(kind != POWER_SPLIT)
            continue
        assert np.all(kind[kin.traction] == POWER_SPLIT)
        assert np.all((kind[kin.standstill] == POWER_SPLIT) == idle)
        regen = kin.regen_mech_w.sum(0) > 0
        assert np.all(kind[kin.braking & regen] == POWER_SPLIT)


# ---------------------------------------------------------------------------- the grid


def relative_changes(costs):
    return [abs(b - a) / a for a, b in itertools.pairwise(costs)]


@pytest.mark.parametrize(
    ("config", "cycle", "bound"),
    [("C-3", URBAN, 0.015), ("P-4", URBAN, 0.015), ("C-3", "NEDC", 0.0005)],
)
def test_refining_the_grid_changes_the_cost_little(config, cycle, bound):
    """SOC points 101 -> 201 -> 401 and power levels 21 -> 41 (at 401 points): each
    refinement changes the power-split optimum by less than docs/dp.md states."""
    costs = [solve_dp(config, 16.0, cycle, 0.8, control="power_split",
                      soc_points=p).cost_g for p in (101, 201, 401)]
    assert max(relative_changes(costs)) < bound, costs
    coarse = solve_dp(config, 16.0, cycle, 0.8, control="power_split", power_levels=21)
    assert abs(coarse.cost_g - costs[-1]) / costs[-1] < bound, (coarse.cost_g, costs[-1])


@pytest.mark.parametrize("config", ["C-3", "P-4"])
def test_power_split_is_at_most_the_action_grid(config):
    """The split's 41 fractions reach operating points the gated (EMA, GEN) grid cannot
    (machines and engine at once while cruising, less regeneration, generation while
    accelerating): its optimum is lower on the urban cycle, at the same final condition."""
    grid = solve_dp(config, 16.0, URBAN, 0.8)
    split = solve_dp(config, 16.0, URBAN, 0.8, control="power_split")
    assert split.cost_g < grid.cost_g
    assert split.soc_final >= 0.8 - FINAL_SOC_TOLERANCE


# ---------------------------------------------------------------------------- the env


def run_env(policy: DPPolicy, env: gym.Env):
    obs, info = env.reset(seed=0)
    soc, fuel, actions = [info["soc"]], [], []
    while True:
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        soc.append(info["soc"])
        fuel.append(info["fuel_g"])
        actions.append(info["action"])
        if terminated or truncated:
            return np.array(soc), np.array(fuel), np.array(actions), info


@pytest.mark.parametrize(
    ("config", "kw"),
    [("C-3", {}),
     ("P-1", {"power_levels": 9, "final": "eq", "tolerance": 0.005}),
     ("P-4", {"params": {"battery": {"model": "rint"}}, "objective": "soc_corrected"})],
)
def test_replay_through_the_env_gives_the_reported_trajectory(config, kw):
    """The env's ``action_type="power_split"`` replays the plan exactly: every step's SOC,
    fuel and applied fraction, and the episode metrics."""
    r = solve_dp(config, 16.0, URBAN, 0.75, control="power_split", **kw)
    policy = DPPolicy(r)
    env = policy.make_env(book_keeper=True)
    assert env.action_space == gym.spaces.Box(0.0, 1.0, (1,), np.float32)
    soc, fuel, actions, info = run_env(policy, env)
    np.testing.assert_array_equal(soc, r.soc)
    np.testing.assert_array_equal(fuel, r.fuel_g)
    np.testing.assert_array_equal(actions, r.actions.astype(np.float32))
    metrics = info["episode_metrics"]
    for key, value in r.metrics.items():
        assert metrics[key] == value, key


def test_env_power_split_action_checks():
    env = gym.make("hev_gym/PowerManager-v0", config="P-4", cycle=URBAN,
                   action_type="power_split")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.5], np.float32))
    assert info["action_clipped"] is True
    np.testing.assert_array_equal(info["action"], [1.0])
    with pytest.raises(ValueError, match="machine power fraction"):
        env.step(np.array([0.5, 0.5], np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError, match="action_type"):
        gym.make("hev_gym/PowerManager-v0", action_type="torque")
    venv = gym.make_vec("hev_gym/PowerManager-v0", num_envs=2,
                        vectorization_mode="vector_entry_point", action_type="power_split")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 1\)"):
        venv.step(np.full((2, 2), 0.5, np.float32))


@pytest.mark.parametrize("config", ["C-3", "P-1", "P-4"])
@pytest.mark.parametrize("battery", ["ideal", "rint"])
def test_next_soc_rises_with_soc(config, battery):
    """What the boundary lines and the reachable band rest on: the extreme fractions' (0 the
    most charging, 1 the least) next SOC is a non-decreasing function of SOC at every step.
    The intermediate ones' is too, except within ~0.007 of ``soc_max``: there the range's low
    end is the battery's charge limit, which moves with SOC, and a motoring command at a
    fraction below ~0.27 of the range then falls faster with SOC than SOC rises (measured:
    by 3e-11 per 1e-9; docs/dp.md). It only costs interpolation accuracy there: the lines
    and the band use the extremes, and the reported trajectory is the plant's."""
    cycle = hev_gym.load_cycle(URBAN)
    socs = np.concatenate(([0.6, 0.6 + 1e-9, 0.601, 0.603], np.linspace(0.6, 1.0, 25)[1:-1],
                           [0.997, 0.999, 1 - 1e-9, 1.0]))
    levels = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    steps = np.arange(cycle.n_samples - 1)
    t, a, s = (g.ravel() for g in np.meshgrid(steps, np.arange(levels.size),
                                              np.arange(socs.size), indexing="ij"))
    params = hev_gym.PlantParams(battery=hev_gym.plant.battery.BatteryParams(model=battery))
    stepper = CycleStepper(config, 16.0, [cycle], num_vehicles=t.size, params=params)
    r = stepper.step_split(np.zeros(t.size, int), t, socs[s], levels[a])
    nxt = r.soc_next.reshape(steps.size, levels.size, socs.size)
    rises = np.diff(nxt, axis=-1) >= -1e-15
    assert np.all(rises[:, [0, -1], :])
    inner = (socs[:-1] >= 0.601) & (socs[1:] <= 0.99)
    assert np.all(rises[:, :, inner])
