"""``hev-gym benchmark``: end to end on short cycles with tiny agents trained here, the
consistency of its files, the no-agents case, user errors, and the replay behind its traces."""

from __future__ import annotations

import base64
import csv
import json
import re
import shutil
import sys

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from hev_gym.agents.train import train
from hev_gym.cli import main
from hev_gym.experiments.benchmark import (
    CONTROLLERS,
    RESULT_FIELDS,
    TARGETS,
    agent_controller,
    csv_value,
    run_benchmark,
    set_summaries,
    stat,
    target_checks,
)

AGENT = agent_controller("ema_gen")
SPLIT_AGENT = agent_controller("power_split")

#: short cycles: the thesis' 200 s urban profile to train on, ECE-15 (195 s) to test on
CYCLES = ["--train-cycles", "THESIS-URBAN", "--test-cycles", "ECE-15"]
SEEDS = (0, 1)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One DP cache for the module (DP on these cycles is fast, but need not be repeated)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("HEV_GYM_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()


def _tiny_agent(root, seed, env_toml=""):
    hp = root / f"ppo{seed}{len(env_toml)}.toml"
    hp.write_text('algo = "ppo"\nnum_envs = 2\neval_every_steps = 64\n'
                  "checkpoint_every_steps = 10000\n[model]\nn_steps = 32\nbatch_size = 64\n"
                  "n_epochs = 1\n" + env_toml, encoding="utf-8")
    return train("ppo", timesteps=128, seed=seed, out=root / f"run{seed}{len(env_toml)}",
                 hyperparams=hp, cycles="THESIS-URBAN", eval_cycles="ECE-15", progress=False,
                 tensorboard=False)


@pytest.fixture(scope="module")
def agents_dir(tmp_path_factory):
    """Two tiny PPO agents for C-3 at 16 kW on the (EMA, GEN) action, named as the benchmark
    expects, at the top of the directory."""
    root = tmp_path_factory.mktemp("agents")
    out = root / "agents"
    out.mkdir()
    for seed in SEEDS:
        res = _tiny_agent(root, seed)
        shutil.copy(res.model_path, out / f"C-3_16kW_s{seed}.zip")
        shutil.copy(res.out / "learning_curve.csv", out / f"C-3_16kW_s{seed}.curve.csv")
    return out


@pytest.fixture(scope="module")
def two_tracks_dir(tmp_path_factory, agents_dir):
    """The layout of the shipped agents: ``ema_gen/`` (the two above) and ``power_split/``
    (a tiny agent on the equivalence-factor action, seed 0 like one of the others)."""
    root = tmp_path_factory.mktemp("tracks")
    shutil.copytree(agents_dir, root / "ema_gen")
    res = _tiny_agent(root, 0, '[env]\naction_type = "equivalence_factor"\n')
    (root / "power_split").mkdir()
    shutil.copy(res.model_path, root / "power_split" / "C-3_16kW_s0.zip")
    return root


@pytest.fixture(scope="module")
def quick_run(cache, agents_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "report"
    rc = main(["benchmark", "--quick", "--quiet", "--configs", "C-3", "--agents",
               str(agents_dir), "--out", str(out), *CYCLES])
    assert rc == 0
    return out


def read_csv(path):
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------------ end to end
def test_quick_benchmark_writes_every_file(quick_run):
    out = quick_run
    for name in ("report.md", "report.html", "headline.md", "results.csv", "results.json"):
        assert (out / name).is_file(), name
    figures = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert figures == ["learning_curves_C-3.png", "operating_points_C-3.png",
                       "power_split_C-3.png", "soc_C-3.png"]
    assert not list(out.glob(".*tmp*")) and not list((out / "figures").glob(".*tmp*"))
    doc = json.loads((out / "results.json").read_text())
    assert doc["settings"]["quick"] and doc["settings"]["sets"] == {
        "train": ["THESIS-URBAN"], "test": ["ECE-15"]}
    assert doc["hev_gym_version"] and doc["run_time_s"]["total"] > 0
    assert sorted(doc["figures"]) == figures
    # --quick: the lowest seed only; every baseline on every cycle
    assert [a["seed"] for a in doc["agents"]["C-3"]] == [0]
    ran = {(r["controller"], r["seed"], r["cycle"]) for r in doc["rows"]}
    expected = {(c, None, cyc) for c in ("thesis", "thesis-auto", "rule", "bcs", "ecms",
                                         "aecms", "ecms-split", "aecms-split",
                                         "aecms-split-cs", "dp")
                for cyc in ("THESIS-URBAN", "ECE-15")}
    assert set(CONTROLLERS) == {c for c, _, _ in expected}
    expected |= {(AGENT, 0, cyc) for cyc in ("THESIS-URBAN", "ECE-15")}
    assert ran == expected and len(doc["rows"]) == len(expected)
    # the report holds the headline, the checks and every figure
    md = (out / "report.md").read_text()
    head = (out / "headline.md").read_text()
    table = [ln for ln in head.splitlines() if ln.startswith("|")]
    assert table and all(ln in md for ln in table)
    assert f"{AGENT} (PPO, 1 seed)" in head
    for name in figures:
        assert f"(figures/{name})" in md
    assert "## Target checks" in md and ("PASS" in md or "MISS" in md)


def test_worker_processes_give_the_same_results(quick_run, cache, agents_dir, tmp_path,
                                                capsys):
    out = tmp_path / "pool"
    rc = main(["benchmark", "--quick", "--configs", "C-3", "--agents", str(agents_dir),
               "--out", str(out), "--workers", "2", *CYCLES])
    assert rc == 0
    progress = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("[")]
    one, two = (json.loads((d / "results.json").read_text()) for d in (quick_run, out))
    solves = [ln for ln in progress if ln.startswith("[DP ")]
    assert len(progress) - len(solves) == len(one["rows"])  # one line as each run ends
    # then one as the DP references of each (cycle, track) are solved: the quick set's two
    # cycles, each over the power split and the (EMA, GEN) grid
    assert len(solves) == 4 and all("final SOCs" in ln for ln in solves), solves

    def untimed(rows):
        return [{k: v for k, v in r.items() if k != "eval_time_s"} for r in rows]

    assert untimed(two["rows"]) == untimed(one["rows"])  # in the plan's order
    for key in ("summaries", "checks", "replay_checks", "figures"):
        assert two[key] == one[key], key
    for name in one["figures"]:  # the traces came back from the workers whole
        assert (out / "figures" / name).read_bytes() == (quick_run / "figures" / name
                                                          ).read_bytes()


def test_results_csv_matches_results_json(quick_run):
    doc = json.loads((quick_run / "results.json").read_text())
    rows = read_csv(quick_run / "results.csv")
    assert list(rows[0]) == list(RESULT_FIELDS)
    assert len(rows) == len(doc["rows"])
    for got, want in zip(rows, doc["rows"], strict=True):
        assert got == {k: csv_value(want[k]) for k in RESULT_FIELDS}


def test_html_is_self_contained(quick_run):
    text = (quick_run / "report.html").read_text()
    assert text.startswith("<!DOCTYPE html>") and "<style>" in text
    for ref in ("http://", "https://", "<link", "<script", "@import", "url(", "//cdn"):
        assert ref not in text, ref
    srcs = re.findall(r'src="([^"]*)"', text)
    assert len(srcs) == 4 and all(s.startswith("data:image/png;base64,") for s in srcs)
    for s in srcs:
        assert base64.b64decode(s.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert re.findall(r'href="([^"]*)"', text) == []


def test_target_checks_are_computed_from_the_table(quick_run):
    """Recompute every check from results.csv alone, with the benchmark's thresholds."""
    doc = json.loads((quick_run / "results.json").read_text())
    rows = read_csv(quick_run / "results.csv")
    fuel = {(r["controller"], r["cycle"]): float(r["soc_corrected_fuel_l_per_100km"])
            for r in rows}
    checks = {(c["set"], c["metric"]): c for c in doc["checks"]}
    assert len(doc["checks"]) == 6
    for set_name, cycles in doc["settings"]["sets"].items():
        agent = [r for r in rows if r["controller"] == AGENT and r["set"] == set_name]
        assert {r["cycle"] for r in agent} == set(cycles)
        vs_dp = [100 * (float(r["soc_corrected_fuel_l_per_100km"]) / fuel[("dp", r["cycle"])]
                        - 1) for r in agent]
        vs_thesis = [100 * (1 - float(r["soc_corrected_fuel_l_per_100km"])
                            / fuel[("thesis", r["cycle"])]) for r in agent]
        c = checks[(set_name, "percent_above_dp_soc_corrected")]
        assert c["measured"] == pytest.approx(np.mean(vs_dp), rel=1e-12, abs=1e-12)
        limit = TARGETS["dp"][set_name]
        assert c["margin"] == pytest.approx(limit - np.mean(vs_dp), abs=1e-12)
        assert c["status"] == ("PASS" if np.mean(vs_dp) <= limit else "MISS")
        c = checks[(set_name, "percent_better_than_thesis")]
        assert c["measured"] == pytest.approx(np.mean(vs_thesis), rel=1e-12, abs=1e-12)
        assert c["status"] == ("PASS" if np.mean(vs_thesis) >= TARGETS["thesis"] else "MISS")
        c = checks[(set_name, "charge_sustaining")]
        sustained = sum(r["charge_sustaining"] == "True" for r in agent)
        assert c["status"] == ("PASS" if sustained == len(agent) else "MISS")
        # each row's own relative columns agree with the fuels
        for r, v in zip(agent, vs_dp, strict=True):
            assert float(r["percent_above_dp_soc_corrected"]) == pytest.approx(v, abs=1e-12)
    md = (quick_run / "report.md").read_text()
    for c in doc["checks"]:
        assert f"| {c['config']} | {c['set']} | {c['check']} |" in md


def test_replays_reproduce_the_env(quick_run):
    doc = json.loads((quick_run / "results.json").read_text())
    got = {(r["controller"], r["cycle"]) for r in doc["replay_checks"]}
    assert got == {(c, cyc) for c in (AGENT, "dp", "thesis", "aecms-split")
                   for cyc in ("THESIS-URBAN", "ECE-15")}
    for r in doc["replay_checks"]:
        assert max(r["soc_max_rel"], r["step_fuel_max_rel"], r["total_fuel_rel"]) <= 1e-9, r


def test_every_row_says_its_track_and_both_dp_columns(quick_run):
    """Each row: its track, whether it knows the cycle, % above the power-split DP and above
    DP over its own action space (the (EMA, GEN) grid's for that track, re-solved at the
    run's own final SOC); the headline names the best causal controller of the table."""
    doc = json.loads((quick_run / "results.json").read_text())
    split = {"ecms-split", "aecms-split", "aecms-split-cs", "dp"}
    for r in doc["rows"]:
        c = r["controller"]
        assert r["track"] == ("power_split" if c in split else "ema_gen"), c
        assert r["knows_cycle"] is (c in ("dp", "ecms", "ecms-split", "thesis")), c
        if r["track"] == "power_split":
            assert r["percent_above_own_dp"] == r["percent_above_dp"]
        else:
            assert r["own_dp_fuel_l_per_100km"] > r["dp_fuel_l_per_100km"], c
            assert r["percent_above_own_dp"] == pytest.approx(
                100 * (r["fuel_l_per_100km"] / r["own_dp_fuel_l_per_100km"] - 1), abs=1e-9)
    means = {}
    for srow in doc["summaries"]:
        if srow["knows_cycle"] is False:
            means.setdefault(srow["controller"], []).append(srow["percent_above_dp"]["mean"])
    best = min(means, key=lambda c: np.mean(means[c]))
    head = (quick_run / "headline.md").read_text()
    label = f"{AGENT} (PPO, 1 seed)" if best == AGENT else best
    assert f"**Best causal controller**: {label} (" in head
    assert "**Best agent of each track** — (EMA, GEN): " in head and "power split: none" in head
    assert "| track | knows cycle |" in head and "% above own DP" in head


def test_agents_of_two_tracks(cache, two_tracks_dir, tmp_path):
    """Agents in track directories: each track's agents are a controller of their own, on
    their own action (the agent file's env_kwargs), ranked for --policy pretrained by the
    training cycles."""
    out = tmp_path / "r"
    res = run_benchmark(out, quick=True, configs=["C-3"], agents_dir=two_tracks_dir,
                        train_cycles="THESIS-URBAN", test_cycles="ECE-15",
                        controllers="dp")
    doc = json.loads((out / "results.json").read_text())
    assert res.n_agents == 2  # --quick: each track's lowest seed
    assert [(a["controller"], a["seed"], a["action_type"]) for a in doc["agents"]["C-3"]] == [
        (AGENT, 0, "ema_gen"), (SPLIT_AGENT, 0, "equivalence_factor")]
    rows = {(r["controller"], r["cycle"]): r for r in doc["rows"]}
    r = rows[(SPLIT_AGENT, "ECE-15")]
    assert r["track"] == "power_split" and r["percent_above_own_dp"] == r["percent_above_dp"]
    assert rows[(AGENT, "ECE-15")]["track"] == "ema_gen"
    assert {c["controller"] for c in doc["checks"]} == {AGENT, SPLIT_AGENT}
    head = (out / "headline.md").read_text()
    assert f"(EMA, GEN): {AGENT} (PPO, 1 seed)" in head
    assert f"power split: {SPLIT_AGENT} (PPO, equivalence_factor, 1 seed)" in head
    ranking = json.loads((out / "agent_ranking.json").read_text())
    files = [e["file"] for e in sorted(ranking["agents"], key=lambda e: e["rank"])]
    assert sorted(files) == ["ema_gen/C-3_16kW_s0.zip", "power_split/C-3_16kW_s0.zip"]
    train = {e["file"]: e["percent_above_dp"]["train"] for e in ranking["agents"]}
    assert train[files[0]] <= train[files[1]]  # by the training cycles
    for e in ranking["agents"]:
        want = rows[(AGENT if e["track"] == "ema_gen" else SPLIT_AGENT, "THESIS-URBAN")]
        assert e["percent_above_dp"]["train"] == pytest.approx(want["percent_above_dp"])


def test_an_agent_in_the_other_tracks_directory_is_refused(agents_dir, tmp_path, capsys):
    d = tmp_path / "agents" / "power_split"
    d.mkdir(parents=True)
    shutil.copy(agents_dir / "C-3_16kW_s0.zip", d / "C-3_16kW_s0.zip")
    rc = main(["benchmark", "--quick", "--quiet", "--configs", "C-3", "--agents",
               str(tmp_path / "agents"), "--out", str(tmp_path / "out")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "lies in the power_split track's directory but was trained for the ema_gen" in err
    assert err.count("\n") == 1


def test_every_seed_with_mean_and_spread(cache, agents_dir, tmp_path):
    res = run_benchmark(tmp_path / "r", configs=["C-3"], agents_dir=agents_dir,
                        train_cycles="THESIS-URBAN", test_cycles="ECE-15",
                        controllers="thesis,dp")
    doc = json.loads((tmp_path / "r" / "results.json").read_text())
    assert [a["seed"] for a in doc["agents"]["C-3"]] == list(SEEDS)
    assert res.n_agents == 2
    s = next(s for s in doc["summaries"] if s["controller"] == AGENT and s["set"] == "train")
    per_seed = [r["soc_corrected_fuel_l_per_100km"] for r in doc["rows"]
                if r["controller"] == AGENT and r["set"] == "train"]
    assert s["seeds"] == [0, 1] and s["runs"] == 2
    assert s["soc_corrected_fuel_l_per_100km"]["mean"] == pytest.approx(np.mean(per_seed))
    assert s["soc_corrected_fuel_l_per_100km"]["std"] == pytest.approx(np.std(per_seed, ddof=1))
    head = (tmp_path / "r" / "headline.md").read_text()
    assert f"{AGENT} (PPO, 2 seeds)" in head and " ± " in head


def test_without_the_train_extra_the_agents_are_left_out_with_a_note(cache, tmp_path,
                                                                    monkeypatch, capsys):
    """Without stable-baselines3 the shipped agents are not run (a note says why); the
    benchmark's own process only checks that it is installed (``load=False``), the workers
    import it."""
    from hev_gym.errors import MissingExtraError, require_extra

    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # find_spec: not installed
    with pytest.raises(MissingExtraError, match=r"\[train\] extra \(stable_baselines3"):
        require_extra("train", "torch", "stable_baselines3", load=False)
    out = tmp_path / "r"
    rc = main(["benchmark", "--quick", "--quiet", "--configs", "C-3", "--controllers",
               "thesis", "--workers", "1", "--out", str(out), *CYCLES])
    assert rc == 0
    doc = json.loads((out / "results.json").read_text())
    assert "the agents were not run" in doc["agents_note"] and "[train]" in doc["agents_note"]
    assert {r["controller"] for r in doc["rows"]} == {"thesis"}


# ------------------------------------------------------------------------- no agents
def test_no_agents_ranks_the_baselines(cache, tmp_path, monkeypatch, capsys):
    import hev_gym.agents.artifact as artifact

    empty = tmp_path / "none"
    empty.mkdir()
    monkeypatch.setattr(artifact, "PRETRAINED", empty)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # the `plot` extra missing, too
    out = tmp_path / "r"
    rc = main(["benchmark", "--quick", "--quiet", "--configs", "C-3", "--controllers",
               "thesis,rule,dp", "--out", str(out), *CYCLES])
    assert rc == 0
    assert "0 agent(s)" in capsys.readouterr().out
    md = (out / "report.md").read_text()
    assert "No trained agents were found" in md and "no agents found" in md
    assert "Figures unavailable: matplotlib is not installed" in md
    doc = json.loads((out / "results.json").read_text())
    assert doc["checks"] and all(c["status"] == "n/a" for c in doc["checks"])
    assert {r["controller"] for r in doc["rows"]} == {"thesis", "rule", "dp"}
    assert not (out / "figures").exists() or not list((out / "figures").glob("*.png"))
    head = (out / "headline.md").read_text()
    assert head.count("| thesis |") == 1 and head.count("| dp |") == 1


# ----------------------------------------------------------------------- user errors
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--configs", "X-9"], "unknown configuration 'X-9'"),
        (["--agents", "MISSING"], "not a directory"),
        (["--agents", "EMPTY"], "no agent named C-3_16kW_s<seed>.zip"),
        (["--controllers", "dp,magic"], "unknown controller(s) magic"),
        # the one rule of every comma-separated option: an empty item is a typo, refused
        (["--configs", "C-3,,P-4"], "item 2 of the comma-separated list 'C-3,,P-4' is empty"),
        (["--controllers", "dp,"], "item 2 of the comma-separated list 'dp,' is empty"),
        (["--train-cycles", "NEDC", "--test-cycles", "NEDC"], "in both the train and the test"),
        (["--test-cycles", "MARS"], "unknown cycle or cycle set 'MARS'"),
        (["--em-kw", "-3"], "--em-kw must be a number in [0.1, 1000] kW"),
        (["--workers", "0"], "--workers must be"),
        # a few processes per core at most: each holds an interpreter, the plant and torch
        (["--workers", "1024"], "--workers must be an integer in [1, "),
    ],
)
def test_user_errors_are_one_line(tmp_path, capsys, args, message):
    (tmp_path / "EMPTY").mkdir()
    (tmp_path / "EMPTY" / "model.zip").write_bytes(b"")
    args = [str(tmp_path / a) if a in ("MISSING", "EMPTY") else a for a in args]
    rc = main(["benchmark", "--quick", "--quiet", "--configs", "C-3", "--out",
               str(tmp_path / "out"), *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err and "Traceback" not in err and err.count("\n") == 1
    assert not (tmp_path / "out" / "results.json").exists()


def test_a_misnamed_agent_is_refused(agents_dir, tmp_path, capsys):
    d = tmp_path / "agents"
    d.mkdir()
    shutil.copy(agents_dir / "C-3_16kW_s0.zip", d / "P-4_16kW_s0.zip")
    rc = main(["benchmark", "--quick", "--quiet", "--configs", "P-4", "--agents", str(d),
               "--out", str(tmp_path / "out")])
    assert rc == 2
    assert "named for P-4 at 16 kW but was trained for C-3" in capsys.readouterr().err


# ------------------------------------------------------------------- summaries, checks
def _rows(agent_fuel, dp_fuel, thesis_fuel, cs=True):
    rows = []
    for set_name, cycles in (("train", ("A", "B")), ("test", ("C",))):
        for cyc in cycles:
            for seed, f in enumerate(agent_fuel[cyc]):
                rows.append({"controller": AGENT, "seed": seed, "config": "C-3",
                             "set": set_name, "cycle": cyc,
                             "soc_corrected_fuel_l_per_100km": f, "charge_sustaining": cs,
                             "constraint_violations": 0})
            for c, f in (("dp", dp_fuel[cyc]), ("thesis", thesis_fuel[cyc])):
                rows.append({"controller": c, "seed": None, "config": "C-3", "set": set_name,
                             "cycle": cyc, "soc_corrected_fuel_l_per_100km": f,
                             "charge_sustaining": True, "constraint_violations": 0})
    from hev_gym.experiments.benchmark import SUMMARY_METRICS, _fill_relative

    for r in rows:
        for m in SUMMARY_METRICS:
            r.setdefault(m, 0.0)
    _fill_relative(rows)
    return rows


def test_target_checks_pass_and_miss_at_their_thresholds():
    dp = {"A": 5.0, "B": 6.0, "C": 7.0}
    thesis = {"A": 6.0, "B": 7.0, "C": 8.0}
    # train: agent 3 % and 5 % above DP -> mean 4 % (inside 5 %); test: 9 % above (outside 8)
    agent = {"A": [5.15, 5.15], "B": [6.3, 6.3], "C": [7.63, 7.63]}
    checks = {(c["set"], c["metric"]): c
              for c in target_checks(set_summaries(_rows(agent, dp, thesis)), ["C-3"])}
    c = checks[("train", "percent_above_dp_soc_corrected")]
    assert c["measured"] == pytest.approx(4.0) and c["status"] == "PASS"
    assert c["margin"] == pytest.approx(1.0)
    c = checks[("test", "percent_above_dp_soc_corrected")]
    assert c["measured"] == pytest.approx(9.0) and c["status"] == "MISS"
    assert c["margin"] == pytest.approx(-1.0)
    c = checks[("test", "percent_better_than_thesis")]  # 1 - 7.63 / 8
    assert c["measured"] == pytest.approx(100 * (1 - 7.63 / 8)) and c["status"] == "MISS"
    assert checks[("train", "charge_sustaining")]["status"] == "PASS"
    bad = target_checks(set_summaries(_rows(agent, dp, thesis, cs=False)), ["C-3"])
    assert {c["status"] for c in bad if c["metric"] == "charge_sustaining"} == {"MISS"}


def test_spread_over_seeds():
    s = stat([1.0, 2.0, 4.0, None, float("nan")])
    assert s["n"] == 3 and s["mean"] == pytest.approx(7 / 3) and s["min"] == 1 and s["max"] == 4
    assert s["std"] == pytest.approx(np.std([1, 2, 4], ddof=1))
    assert stat([3.0])["std"] is None and stat([])["mean"] is None
    rows = _rows({"A": [5.0, 5.5], "B": [6.0, 6.5], "C": [7.0, 7.5]},
                 {"A": 5.0, "B": 6.0, "C": 7.0}, {"A": 6.0, "B": 7.0, "C": 8.0})
    s = next(s for s in set_summaries(rows) if s["controller"] == AGENT and s["set"] == "train")
    f = s["soc_corrected_fuel_l_per_100km"]
    assert f["mean"] == pytest.approx(5.75) and f["min"] == pytest.approx(5.5)
    assert f["max"] == pytest.approx(6.0) and s["runs"] == 4


# --------------------------------------------------------------------------- replay
@pytest.mark.parametrize(("action_type", "width"), [("ema_gen", 2), ("power_split", 1)])
def test_replay_reproduces_the_env_step_by_step(action_type, width):
    """Several plant steps per env step and a cycle repeated, in both action modes: the
    replay's SOC after every env step and fuel of every env step equal the env's (1e-9)."""
    import gymnasium as gym

    from hev_gym.baselines.evaluate import EpisodeRecord, run_episode
    from hev_gym.experiments.trace import replay, replay_error

    env = gym.make("hev_gym/PowerManager-v0", config="P-4", em_kw=12, cycle="THESIS-URBAN",
                   soc_init=0.7, decision_interval_s=7, duration_s=450,
                   action_type=action_type)
    rng = np.random.default_rng(3)

    class Random:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return rng.uniform(-0.2, 1.2, size=width).astype(np.float32), None  # some clipped

    steps: list = []
    m = run_episode(env, Random(), steps)
    rec = EpisodeRecord.from_steps(env, 0.7, steps)
    trace = replay(rec)
    assert trace.soc.size == 451 and rec.actions.shape == (len(steps), width)
    assert np.all((rec.actions >= 0) & (rec.actions <= 1))
    err = replay_error(trace, rec)
    assert max(err.values()) <= 1e-9, err
    assert trace.soc[-1] == pytest.approx(m["soc_final"], rel=1e-9)
    assert trace.fuel_g.sum() == pytest.approx(m["fuel_g"], rel=1e-9)
    # friction brakes only ever take power
    assert np.all(trace.friction_brake_w >= 0)
    # a record whose actions differ is caught
    wrong = EpisodeRecord(rec.settings, rec.cycle, rec.soc_init, 1.0 - rec.actions,
                          rec.time_s, rec.soc, rec.fuel_g)
    assert max(replay_error(replay(wrong), rec).values()) > 1e-6
