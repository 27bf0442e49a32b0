"""The thesis' smart controller (chapter 7), Fig. 6.16's mode schedules and constant policies.

* Tables 7.1-7.3: the committed CSV is what the extraction script reads from the thesis; it
  equals a hand-typed copy of the printed tables; every cell is picked by a point inside it and
  the band edges follow the documented reading (lower edge inclusive).
* The Power Manager decides at the start of an episode and every sampling period, holds
  (EMA, GEN) in between, and picks the cell of the SOC and window fuel it observes.
* stable-baselines3's ``evaluate_policy`` runs every controller; batched ``predict`` equals
  per-row ``predict``.
* The driving-mode recognition recognises every shipped cycle as docs/baselines.md says.
* Fig. 6.16's nine schedules: the letters are the thesis', the action sequences are distinct,
  and the ΔSOC / fuel orderings of Table 6.4 that hold on our plant hold.
"""

from __future__ import annotations

import csv
import importlib.util
import math
import os
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import hev_gym
from hev_gym.baselines import (
    ConstantPolicy,
    ModeSchedule,
    PowerManagerTable,
    ThesisAutoController,
    ThesisController,
)
from hev_gym.baselines import thesis as th
from hev_gym.envs.observation import Normaliser, observation_fields
from hev_gym.envs.sb3 import SB3VecEnv

REPO = Path(__file__).resolve().parent.parent
#: the thesis text, which is not in the repository: the tests that read it run when
#: $HEV_GYM_THESIS names it
THESIS = Path(os.environ["HEV_GYM_THESIS"]) if os.environ.get("HEV_GYM_THESIS") else None
needs_thesis = pytest.mark.skipif(THESIS is None or not THESIS.is_file(),
                                  reason="set HEV_GYM_THESIS to the thesis text (not shipped)")
CSV_PATH = REPO / "hev_gym" / "thesis_data" / "power_manager_tables.csv"
ENV_ID = "hev_gym/PowerManager-v0"


def _csv_rows() -> list[dict[str, str]]:
    with CSV_PATH.open(encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _num(text: str) -> float:
    return math.inf if text == "" else float(text)


CELLS = [
    pytest.param(r, id=f"{r['table']}-soc{r['soc_low']}-fuel{r['fuel_low_l_per_100km']}")
    for r in _csv_rows()
]

# ---------------------------------------------------------------------------- the transcription

# The tables as printed (thesis §7.3), typed by hand: rows SOC 60-70, 70-80, 80-90, 90-100 %;
# columns the fuel bands; each cell "EMA/GEN" in percent.
PRINTED = {
    "urban": ((0, 3, 6, 12), (
        "0/75 0/50 0/50 0/50",
        "25/50 25/50 50/25 100/25",
        "50/25 50/25 100/25 100/0",
        "100/0 100/0 100/0 100/0",
    )),
    "highway": ((3, 5, 6, 8), (
        "0/75 0/50 0/50 0/100",
        "100/50 100/25 50/50 100/50",
        "100/0 100/0 50/0 50/0",
        "100/0 100/0 100/0 100/0",
    )),
    "nedc": ((3, 5, 6, 8), (
        "0/100 0/100 0/100 0/100",
        "0/50 0/50 0/50 0/50",
        "100/0 100/0 50/0 50/0",
        "100/0 100/0 100/0 100/0",
    )),
}


@needs_thesis
def test_extraction_script_reproduces_committed_csv(tmp_path):
    spec = importlib.util.spec_from_file_location(
        "extract_power_manager_tables", REPO / "scripts" / "extract_power_manager_tables.py"
    )
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main([str(THESIS), "--out-dir", str(tmp_path)]) == 0
    assert (tmp_path / CSV_PATH.name).read_bytes() == CSV_PATH.read_bytes()


def test_csv_equals_the_printed_tables():
    tables = th.load_power_manager_tables()
    assert list(tables) == ["urban", "highway", "nedc"]
    assert [t.table for t in tables.values()] == ["7.1", "7.2", "7.3"]
    for name, (fuel_lows, rows) in PRINTED.items():
        t = tables[name]
        assert t.soc_edges == (0.6, 0.7, 0.8, 0.9, 1.0)
        assert t.fuel_edges_l_per_100km == (*map(float, fuel_lows), math.inf)
        for i, row in enumerate(rows):
            for j, cell in enumerate(row.split()):
                ema, gen = (int(x) / 100 for x in cell.split("/"))
                assert (t.ema[i, j], t.gen[i, j]) == (ema, gen), (name, i, j)
    # §7.3: sampling every hour for urban and highway, every 4 hours for the NEDC ("EUDC")
    assert [t.sampling_period_s for t in tables.values()] == [3600.0, 3600.0, 14400.0]
    assert len(_csv_rows()) == 48


def test_table_lookup_by_alias():
    assert th.power_manager_table("ECE") is th.power_manager_table("7.1")
    assert th.power_manager_table("EUDC").name == "nedc"
    assert th.power_manager_table("THESIS-HIGHWAY").table == "7.2"
    with pytest.raises(ValueError, match="unknown power-manager table"):
        th.power_manager_table("wltc")


# ---------------------------------------------------------------------------- the cells


def _inside(row: dict[str, str]) -> tuple[float, float]:
    soc = 0.5 * (float(row["soc_low"]) + float(row["soc_high"]))
    lo, hi = float(row["fuel_low_l_per_100km"]), _num(row["fuel_high_l_per_100km"])
    fuel = lo + 5.0 if math.isinf(hi) else 0.5 * (lo + hi)
    return soc, fuel


@pytest.mark.parametrize("row", CELLS)
def test_every_cell_is_picked_inside_it(row):
    table = th.power_manager_table(row["cycle"])
    soc, fuel = _inside(row)
    expected = (float(row["ema"]), float(row["gen"]))
    assert table.lookup(soc, fuel) == expected
    # at its lower corner, and just below its upper edges (a band includes its lower edge)
    lo_soc, lo_fuel = float(row["soc_low"]), float(row["fuel_low_l_per_100km"])
    assert table.lookup(lo_soc, lo_fuel) == expected
    hi_soc = float(row["soc_high"])
    hi_fuel = _num(row["fuel_high_l_per_100km"])
    below_soc = hi_soc if hi_soc == 1.0 else math.nextafter(hi_soc, 0.0)
    below_fuel = 1e6 if math.isinf(hi_fuel) else math.nextafter(hi_fuel, 0.0)
    assert table.lookup(below_soc, below_fuel) == expected


@pytest.mark.parametrize("name", th.TABLE_NAMES)
def test_band_edges(name):
    t = th.power_manager_table(name)
    for i, edge in enumerate(t.soc_edges[1:-1], start=1):
        assert t.cell(edge, 4.0)[0] == i  # on an edge: the band above
        assert t.cell(math.nextafter(edge, 0.0), 4.0)[0] == i - 1
    for j, edge in enumerate(t.fuel_edges_l_per_100km[1:-1], start=1):
        assert t.cell(0.75, edge)[1] == j
        assert t.cell(0.75, math.nextafter(edge, 0.0))[1] == j - 1
    assert t.cell(1.0, 4.0)[0] == 3  # SOC 100 % is in the top row
    assert t.cell(0.55, 4.0)[0] == 0  # below 60 %: the lowest row
    assert t.cell(0.75, 0.0)[1] == 0  # below the first band (3 L/100 km in 7.2/7.3): first column
    assert t.cell(0.75, math.inf)[1] == 3
    with pytest.raises(ValueError, match="NaN"):
        t.lookup(float("nan"), 4.0)


def test_lookup_arrays():
    t = th.power_manager_table("highway")
    soc = np.array([0.65, 0.75, 0.85, 0.95, 0.75])
    fuel = np.array([9.0, 4.0, 7.0, 1.0, 5.0])
    ema, gen = t.lookup(soc, fuel)
    assert ema.tolist() == [0.0, 1.0, 0.5, 1.0, 1.0]
    assert gen.tolist() == [1.0, 0.5, 0.0, 0.0, 0.25]


def _observations(fields, **physical) -> np.ndarray:
    """Normalised observations ``(N, D)`` with the given fields set (others 0), through the
    env's own normaliser."""
    names = [n for f in fields for n in f.names()]
    n = len(next(iter(physical.values())))
    x = np.zeros((len(names), n))
    for k, v in physical.items():
        x[names.index(k)] = v
    return Normaliser(fields)(x)


@pytest.mark.parametrize("name", th.TABLE_NAMES)
def test_controller_picks_every_cell_from_observations(name):
    rows = [r for r in _csv_rows() if r["cycle"] == name]
    fields = observation_fields(book_keeper=True)
    inside = [_inside(r) for r in rows]
    obs = _observations(fields, soc=[s for s, _ in inside],
                        fuel_window_l_per_100km=[f for _, f in inside])
    ctrl = ThesisController(name, fields)
    actions, state = ctrl.predict(obs)
    expected = np.array([[float(r["ema"]), float(r["gen"])] for r in rows], dtype=np.float32)
    assert actions.dtype == np.float32 and actions.shape == (16, 2)
    np.testing.assert_array_equal(actions, expected)
    assert state.shape == (16, 4)


# ---------------------------------------------------------------------------- timing


def _run(env, ctrl, seed=0):
    """One episode through the predict protocol; per env step: (time_s, obs, action, state)."""
    obs, _ = env.reset(seed=seed)
    state, start, out, t = None, True, [], 0.0
    while True:
        action, state = ctrl.predict(obs, state=state, episode_start=np.array([start]))
        start = False
        out.append((t, obs, action, np.array(state)))
        obs, _, terminated, truncated, info = env.step(action)
        t = info["time_s"]
        if terminated or truncated:
            return out, info["episode_metrics"]


def test_sampling_period_hold_on_thesis_urban():
    period = 20.0
    env = gym.make(ENV_ID, config="C-3", em_kw=16, cycle="THESIS-URBAN", soc_init=0.72,
                   repetitions=2, **ThesisController.env_kwargs("urban", period))
    ctrl = ThesisController.for_env(env, "urban", sampling_period_s=period)
    assert ctrl.decision_interval_s == 1.0 and ctrl.sampling_period_s == period
    steps, _ = _run(env, ctrl)
    decisions = 0
    for k, (t, obs, action, state) in enumerate(steps):
        assert state[0] == t % period  # time since the last decision
        if t % period == 0:
            decisions += 1
            soc, fuel = float(obs[0]), float(obs[4]) * 40.0  # identity / [0, 40] L/100 km
            assert tuple(action) == ctrl.table.lookup(soc, fuel), t
        else:
            np.testing.assert_array_equal(action, steps[k - 1][2])  # held between decisions
    assert decisions == 20
    assert len({tuple(a) for _, _, a, _ in steps}) >= 2  # the decisions do change


def test_hold_equals_env_decision_interval():
    """Holding (EMA, GEN) for a period with 1 s env steps drives the plant exactly as an env
    that steps once per period."""
    kw = dict(config="P-4", em_kw=16, cycle="THESIS-URBAN", soc_init=0.75, repetitions=3,
              **ThesisController.env_kwargs("urban", 50.0))
    fine = gym.make(ENV_ID, **kw)
    coarse = gym.make(ENV_ID, decision_interval_s=50, **kw)
    _, m_fine = _run(fine, ThesisController.for_env(fine, "urban", 50.0))
    steps, m_coarse = _run(coarse, ThesisController.for_env(coarse, "urban", 50.0))
    assert len(steps) == 12
    for key in ("fuel_g", "soc_final", "battery_chemical_j"):
        assert m_fine[key] == pytest.approx(m_coarse[key], rel=1e-12, abs=1e-12)


def test_episode_start_resets_the_hold():
    fields = observation_fields(book_keeper=True)
    ctrl = ThesisController("urban", fields, decision_interval_s=1.0, sampling_period_s=3600)
    high = _observations(fields, soc=[0.95], fuel_window_l_per_100km=[5.0])[0]
    low = _observations(fields, soc=[0.65], fuel_window_l_per_100km=[5.0])[0]
    a, s = ctrl.predict(high)
    assert a.shape == (2,) and a.dtype == np.float32 and s.shape == (4,)
    assert tuple(a) == (1.0, 0.0)
    a, s = ctrl.predict(low, s, episode_start=False)
    assert tuple(a) == (1.0, 0.0)  # held: the hour is not over
    a, s = ctrl.predict(low, s, episode_start=True)
    assert tuple(a) == (0.0, 0.5)  # a new episode decides at once
    with pytest.raises(ValueError, match="state must be"):
        ctrl.predict(np.stack([low, low]), s)


def test_period_must_be_a_multiple_of_the_decision_interval():
    env = gym.make(ENV_ID, cycle="THESIS-URBAN", decision_interval_s=7, book_keeper=True)
    with pytest.raises(ValueError, match="whole multiple"):
        ThesisController.for_env(env, "urban", sampling_period_s=20)
    assert ThesisController.for_env(env, "urban", sampling_period_s=21).sampling_period_s == 21


def test_auto_needs_the_book_keeper():
    env = gym.make(ENV_ID, cycle="THESIS-URBAN")
    with pytest.raises(ValueError, match="book_keeper=True"):
        ThesisAutoController.for_env(env)
    ThesisController.for_env(env, "nedc")  # SOC and window fuel are core fields
    with pytest.raises(ValueError, match="observation has"):
        ThesisController("urban").predict(env.reset(seed=0)[0])


# ---------------------------------------------------------------------------- SB3 protocol


def _controllers(env):
    return [
        ConstantPolicy(0.5, 0.25),
        ThesisController.for_env(env, "urban", sampling_period_s=50),
        ThesisAutoController.for_env(env, sampling_period_s=50),
        ModeSchedule.for_env(env, 4),
    ]


def test_evaluate_policy_runs_every_controller():
    env = gym.make(ENV_ID, config="C-3", cycle="THESIS-URBAN", soc_init=0.8, book_keeper=True)
    for ctrl in _controllers(env):
        rewards, lengths = evaluate_policy(ctrl, Monitor(env), n_eval_episodes=2,
                                           return_episode_rewards=True)
        assert lengths == [200, 200], ctrl.name
        assert all(np.isfinite(rewards))
    venv = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
                        config="C-3", cycle="THESIS-URBAN", soc_init=(0.65, 0.95),
                        book_keeper=True)
    sb3 = SB3VecEnv(venv)
    for ctrl in _controllers(venv):
        rewards, lengths = evaluate_policy(ctrl, sb3, n_eval_episodes=3, warn=False,
                                           return_episode_rewards=True)
        assert lengths == [200, 200, 200], ctrl.name


def test_batched_predict_equals_per_row_predict():
    venv = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point",
                        config="C-3", cycle="THESIS-URBAN", soc_init=(0.6, 1.0),
                        book_keeper=True, repetitions=2)
    rng = np.random.default_rng(0)
    obs, _ = venv.reset(seed=3)
    for ctrl in _controllers(venv):
        state = None
        starts = np.ones(4, dtype=bool)
        for _ in range(60):
            actions, new_state = ctrl.predict(obs, state, starts)
            assert actions.shape == (4, 2) and actions.dtype == np.float32
            for i in range(4):
                row_state = None if state is None else state[i]
                a, s = ctrl.predict(obs[i], row_state, starts[i])
                np.testing.assert_array_equal(a, actions[i])
                if new_state is not None:
                    np.testing.assert_array_equal(s, new_state[i])
            state = new_state
            starts = rng.random(4) < 0.05
            obs, *_ = venv.step(rng.random((4, 2)).astype(np.float32))


# ---------------------------------------------------------------------------- mode recognition

#: what docs/baselines.md documents for every shipped cycle
RECOGNISED = {
    "ECE-15": "urban",
    "THESIS-URBAN": "urban",
    "EUDC": "highway",
    "THESIS-HIGHWAY": "highway",
    "HWFET": "highway",
    "US06": "highway",
    "WLTC-3B": "suburban",
    "NEDC": "mixed",
    "THESIS-NEDC": "mixed",
    "UDDS": "mixed",
    "FTP-75": "mixed",
}


def test_every_shipped_cycle_is_documented():
    assert sorted(RECOGNISED) == sorted(hev_gym.list_cycles())


def _recognised_after_warmup(cycle, window_mode, hours=3):
    env = gym.make(ENV_ID, config="C-3", cycle=cycle, soc_init=0.9, duration_s=hours * 3600,
                   decision_interval_s=600, book_keeper=True, window_mode=window_mode,
                   fuel_window_s=3600.0)
    ctrl = ThesisAutoController.for_env(env)
    obs, _ = env.reset(seed=0)
    assert ctrl.recognise(obs) == [None]  # no statistics yet
    seen, t = set(), 0
    while True:
        obs, _, terminated, truncated, _ = env.step(np.array([0.5, 0.25], dtype=np.float32))
        t += 600
        if terminated or truncated:
            return seen
        if t >= 3600:  # after an hour's warm-up (the first complete block)
            seen.update(ctrl.recognise(obs))


@pytest.mark.parametrize("window_mode", ["block", "exponential"])
@pytest.mark.parametrize("cycle", sorted(RECOGNISED))
def test_shipped_cycle_recognised(cycle, window_mode):
    assert _recognised_after_warmup(cycle, window_mode) == {RECOGNISED[cycle]}


def test_interrupted_driving_is_recognised():
    """Loading and unloading: the thesis' urban cycle with every stop two minutes long."""
    v = np.asarray(hev_gym.load_cycle("THESIS-URBAN").speed_mps)
    parts, k = [], 0
    moving = v > 0
    while k < v.size:
        j = k
        while j < v.size and moving[j] == moving[k]:
            j += 1
        parts.append(np.zeros(120) if not moving[k] else v[k:j])
        k = j
    cyc = hev_gym.Cycle.from_speed_mps("LOADING", np.concatenate(parts))
    assert _recognised_after_warmup(cyc, "block") == {"interrupted"}


def test_recognition_thresholds():
    mode = th.recognise_driving_mode
    kmh = 1 / 3.6

    def stats(v_kmh, stops_per_km, idle=0.1):
        return th.DrivingStatistics(v_kmh * kmh, stops_per_km * v_kmh / 60, idle)

    assert mode(th.DrivingStatistics(0.0, 0.0, 0.0)) is None
    assert mode(th.DrivingStatistics(0.0, 0.0, 1.0)) == "interrupted"  # standing all window
    assert mode(stats(10, 3, idle=0.6)) == "interrupted"  # 0.6 * 60 / 0.5 = 72 s a stop
    assert mode(stats(10, 3, idle=0.45)) == "urban"
    assert mode(stats(24.9, 0.1)) == "urban" and mode(stats(40, 2.0)) == "urban"
    assert mode(stats(40, 1.99)) == "mixed" and mode(stats(40, 0.6)) == "mixed"
    assert mode(stats(35, 0.59)) == "suburban" and mode(stats(54.9, 0.3)) == "suburban"
    assert mode(stats(55, 0.59)) == "highway"
    assert mode(stats(30, 0.1)) == "mixed"  # slow but open road: neither suburban nor urban
    custom = th.ModeThresholds(highway_speed_kmh=80.0)
    assert mode(stats(70, 0.2), custom) == "suburban"
    with pytest.raises(ValueError):
        th.ModeThresholds(urban_speed_kmh=-1.0)


def test_auto_controller_uses_the_recognised_modes_table():
    fields = observation_fields(book_keeper=True)
    ctrl = ThesisAutoController(fields, sampling_period_s=3600)
    kmh = 1 / 3.6
    # SOC 75 %, 5.5 L/100 km: urban (Table 7.1) -> (0.25, 0.5); highway (7.2) -> (1, 0.25);
    # mixed and suburban (7.3) -> (0, 0.5); interrupted (7.1) -> (0.25, 0.5)
    obs = _observations(
        fields,
        soc=[0.75] * 6,
        fuel_window_l_per_100km=[5.5] * 6,
        bk_mean_speed_mps=[15 * kmh, 70 * kmh, 33 * kmh, 45 * kmh, 10 * kmh, 0.0],
        bk_stops_per_min=[0.9, 0.2, 0.7, 0.25, 0.3, 0.0],
        bk_idle_time_frac=[0.4, 0.05, 0.2, 0.12, 0.7, 0.0],
    )
    actions, state = ctrl.predict(obs)
    assert ThesisAutoController.mode_of(state) == [
        "urban", "highway", "mixed", "suburban", "interrupted", "urban",  # last: no data yet
    ]
    assert actions.tolist() == [[0.25, 0.5], [1.0, 0.25], [0.0, 0.5], [0.0, 0.5],
                                [0.25, 0.5], [0.25, 0.5]]
    with pytest.raises(ValueError, match="mode_tables"):
        ThesisAutoController(fields, mode_tables={"urban": "urban"})


# ---------------------------------------------------------------------------- commander


def test_commander_parameters():
    c3 = hev_gym.plant.powertrain.get_config("C-3")
    p = th.commander_parameters(c3, ema=1.0, gen=0.0, soc=0.9)
    assert p["em_assistance_mode"] == "ON while accelerating"
    assert p["battery_charging_mode"] == "OFF" and p["regenerative_braking"] == "ON"
    assert p["ice_state"].startswith("OFF when idle")
    full = th.commander_parameters(c3, ema=0.0, gen=0.5, soc=1.0)
    assert full["regenerative_braking"] == "OFF" and full["battery_charging_mode"] == "OFF"
    empty = th.commander_parameters(c3, ema=1.0, gen=0.0, soc=0.6)
    assert empty["em_assistance_mode"] == "OFF"
    sp1 = th.commander_parameters(hev_gym.plant.powertrain.get_config("SP-1"), 0.0, 0.5, 0.7)
    assert sp1["ice_state"] == "ON (charges at idle)"
    assert sp1["battery_charging_mode"] == "ON at constant speed, ON at idle"
    assert sp1["battery_charging_source"] == "ALL"
    # the plant read as the thesis' Appendix A: the generator alone, no charging at idle
    from hev_gym.plant.core import ControlParams

    alone = th.commander_parameters(hev_gym.plant.powertrain.get_config("SP-1"), 0.0, 0.5, 0.7,
                                    control=ControlParams(gen_source="generator",
                                                          charge_at_idle=False))
    assert alone["battery_charging_source"] == "generator only"
    assert alone["battery_charging_mode"] == "ON at constant speed"
    assert alone["ice_state"].startswith("OFF when idle")
    conv = th.commander_parameters(hev_gym.plant.powertrain.get_config("CONV"), 0.0, 0.0, 0.8)
    assert conv["ice_state"] == "ON (idles at stops)" and conv["em_states"] == {}


# ---------------------------------------------------------------------------- Fig. 6.16


@needs_thesis
def test_fig_6_16_letters_are_the_thesis():
    text = THESIS.read_text(encoding="utf-8")
    end = text.index("\nFig. 6.16 Nine Different Operating Modes.\n")  # the body caption
    fig = text[text.rindex("\n\tSOC\t", 0, end):end]
    rows = {}
    for line in fig.splitlines():
        cells = line.split("\t")
        m = re.fullmatch(r"Case (\d)", cells[0])
        key = int(m.group(1)) if m else (0 if cells[0] == "Conventional" else None)
        if key is not None:
            rows[key] = ("".join(cells[1:16]), cells[16])
    assert {k: v[0] for k, v in rows.items()} == dict(th.FIG_6_16)
    assert {k: v[1] for k, v in rows.items()} == dict(th.FIG_6_16_SOC_LEVEL)


def test_fig_6_16_segments_follow_thesis_urban():
    v = np.asarray(hev_gym.load_cycle("THESIS-URBAN").speed_mps)
    b = th.FIG_6_16_SEGMENTS_S
    for k, phase in enumerate(th._SEGMENT_PHASES):
        seg = v[b[k]:b[k + 1] + 1]
        dv = np.diff(seg)
        assert {"idle": np.all(seg == 0), "accel": np.all(dv > 0), "cruise": np.all(dv == 0),
                "decel": np.all(dv < 0)}[phase], (k, phase)


def _schedule_run(config, em_kw, case, soc_init=0.8):
    env = gym.make(ENV_ID, config=config, em_kw=em_kw, cycle="THESIS-URBAN", soc_init=soc_init)
    steps, metrics = _run(env, ModeSchedule.for_env(env, case))
    return np.array([a for _, _, a, _ in steps]), metrics


def test_nine_schedules():
    runs = {k: _schedule_run("P-4", 12, k) for k in range(1, 10)}  # the §6.4.1 vehicle
    actions = {k: r[0] for k, r in runs.items()}
    assert len({a.tobytes() for a in actions.values()}) == 9
    for k, a in actions.items():  # each segment's letter, every second of it
        sched = ModeSchedule(k, 200.0)
        for t in range(200):
            seg = int(sched.segment(t))
            assert tuple(a[t]) == th.mode_letter_action(th.FIG_6_16[k][seg]), (k, t)
    dsoc = {k: r[1]["delta_soc"] for k, r in runs.items()}
    fuel = {k: r[1]["fuel_l_per_100km"] for k, r in runs.items()}
    # Table 6.4: case 1 uses the battery most (2 and 3 tie with it here: motor-only and dual
    # cruising are not executable under the thesis' gating, EMA acts while accelerating only;
    # the engine cannot idle without charging, so I = O on a P-4); case 8 charges most
    assert dsoc[1] == pytest.approx(dsoc[2], abs=1e-12) == pytest.approx(dsoc[3], abs=1e-12)
    assert dsoc[4] == pytest.approx(dsoc[5], abs=1e-12)
    assert min(dsoc, key=dsoc.get) in (1, 2, 3) and max(dsoc, key=dsoc.get) == 8
    assert dsoc[3] < dsoc[4] < dsoc[6] < dsoc[9] < dsoc[8]
    assert dsoc[6] < dsoc[7] < dsoc[8]
    assert dsoc[1] < 0 < dsoc[9]  # discharging cases vs the engine-only one
    assert fuel[1] < fuel[4] < fuel[6] < fuel[9] < fuel[8] and fuel[6] < fuel[7] < fuel[8]


def test_engine_idle_costs_fuel_where_the_engine_can_idle():
    """On P-1 (a crank machine, so the engine can run at standstill) "I" idles the engine:
    cases 3 and 5 burn more than cases 2 and 4, as in Table 6.4."""
    fuel = {k: _schedule_run("P-1", 16, k)[1]["fuel_l_per_100km"] for k in (2, 3, 4, 5)}
    assert fuel[3] > fuel[2] and fuel[5] > fuel[4]
    assert fuel[2] < fuel[4] < fuel[3] < fuel[5]  # the thesis' order of these four


def test_schedule_time_from_the_observation_over_repetitions():
    env = gym.make(ENV_ID, cycle="THESIS-URBAN", repetitions=3, decision_interval_s=2)
    sched = ModeSchedule.for_env(env, 7)
    assert sched.episode_s == 600.0
    steps, _ = _run(env, sched)
    assert len(steps) == 300
    for t, _, a, _ in steps:
        assert tuple(a) == th.mode_letter_action(sched.letters[int(sched.segment(t % 200))])
    with pytest.raises(ValueError, match="THESIS-URBAN"):
        ModeSchedule.for_env(gym.make(ENV_ID, cycle="ECE-15"), 1)
    with pytest.raises(ValueError, match="segment boundary"):
        ModeSchedule(1, 200.0, decision_interval_s=4)
    with pytest.raises(ValueError, match="case must be"):
        ModeSchedule(10, 200.0)


# ---------------------------------------------------------------------------- constant


def test_constant_policy():
    p = ConstantPolicy(0.25, 1)
    a, s = p.predict(np.zeros(16, dtype=np.float32))
    assert a.dtype == np.float32 and a.tolist() == [0.25, 1.0] and s is None
    a, s = p.predict(np.zeros((3, 16)), state="kept")
    assert a.shape == (3, 2) and s == "kept"
    assert p.name == "constant-ema0.25-gen1"
    for bad in (-0.1, 1.5, float("nan"), True, "1"):
        with pytest.raises(ValueError):
            ConstantPolicy(bad, 0.0)


def test_table_is_read_only():
    t: PowerManagerTable = th.power_manager_table("urban")
    with pytest.raises(ValueError):
        t.ema[0, 0] = 1.0
