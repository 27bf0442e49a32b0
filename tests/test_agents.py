"""The training pipeline: every algorithm on the vector env, agent files, resume,
repeatability, and the errors a user can cause."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from hev_gym.agents.artifact import (
    META_MEMBER,
    AgentFileError,
    load_agent,
    pretrained_path,
    read_metadata,
)
from hev_gym.agents.config import ALGOS, load_train_config
from hev_gym.agents.protocol import TEST_CYCLES, TRAIN_CYCLES, resolve_cycles
from hev_gym.agents.train import TrainingInterrupted, read_curve, train
from hev_gym.baselines.evaluate import evaluate
from hev_gym.cli import main
from hev_gym.errors import ParameterError

#: tiny budgets: two sub-envs, small rollouts and buffers
SMALL_MODEL = {
    "ppo": "n_steps = 64\nbatch_size = 64\nn_epochs = 1\n",
    "sac": "learning_starts = 50\nbuffer_size = 2000\nbatch_size = 32\n",
    "td3": "learning_starts = 50\nbuffer_size = 2000\nbatch_size = 32\n",
    "dqn": "learning_starts = 50\nbuffer_size = 2000\nbatch_size = 32\n",
}
SHORT = {"cycles": "THESIS-URBAN", "eval_cycles": "ECE-15", "progress": False,
         "tensorboard": False}


def small_hyperparams(tmp_path, algo, checkpoint_every=10_000, eval_every=10_000):
    p = tmp_path / f"{algo}.toml"
    p.write_text(
        f'algo = "{algo}"\nnum_envs = 2\ncheckpoint_every_steps = {checkpoint_every}\n'
        f"eval_every_steps = {eval_every}\n[model]\n{SMALL_MODEL[algo]}",
        encoding="utf-8",
    )
    return p


def params_of(model):
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


# ------------------------------------------------------------------------- protocol
def test_cycle_sets_are_disjoint_and_share_no_trace():
    from hev_gym.cycles import load_cycle

    assert not set(TRAIN_CYCLES) & set(TEST_CYCLES)
    assert {"HWFET", "US06", "FTP-75", "WLTC-3B"} <= set(TEST_CYCLES)
    # FTP-75 begins with UDDS: the two must be on the same side
    udds, ftp = load_cycle("UDDS"), load_cycle("FTP-75")
    assert np.array_equal(ftp.speed_mps[: udds.speed_mps.size], udds.speed_mps)
    assert "UDDS" in TEST_CYCLES and "FTP-75" in TEST_CYCLES


def test_resolve_cycles():
    assert resolve_cycles("train") == TRAIN_CYCLES
    assert resolve_cycles("nedc, udds") == ("NEDC", "UDDS")
    with pytest.raises(ParameterError, match="unknown cycle or cycle set 'NOPE'"):
        resolve_cycles("NEDC,NOPE")
    with pytest.raises(ParameterError, match="no cycles"):
        resolve_cycles(" , ")
    for typo in ("ECE-15,,NEDC", "ECE-15,NEDC,", ",ECE-15"):  # refused, never dropped
        with pytest.raises(ParameterError, match=r"comma-separated list .* is empty"):
            resolve_cycles(typo)


def test_resolve_cycles_takes_cycle_files(tmp_path, monkeypatch):
    """A cycle CSV file beside the shipped names, as an absolute path (a resumed run finds it
    from anywhere); a file that is missing or bad is refused at once, with the reader's
    message."""
    from hev_gym.cycles import CycleError, load_cycle

    (tmp_path / "mine.csv").write_text("time_s,speed_kmh\n0,0\n10,30\n20,0\n",
                                       encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    path = str(tmp_path / "mine.csv")
    assert resolve_cycles("NEDC,mine.csv") == ("NEDC", path)
    assert resolve_cycles(["mine.csv"]) == (path,)
    assert load_cycle(resolve_cycles("mine.csv")[0]).speed_mps.size == 21
    with pytest.raises(CycleError, match=r"missing\.csv"):
        resolve_cycles("NEDC,missing.csv")
    (tmp_path / "bad.csv").write_text("time_s,speed_kmh\n0,0\n0,-5\n", encoding="utf-8")
    with pytest.raises(CycleError, match="line 3"):
        resolve_cycles("bad.csv")
    with pytest.raises(ParameterError, match="or the path of a cycle CSV file"):
        resolve_cycles("MINE")
    # a run trains and draws its learning curve on it
    res = train("ppo", timesteps=64, out=tmp_path / "run", cycles="mine.csv",
                eval_cycles=f"ECE-15,{path}", hyperparams=small_hyperparams(tmp_path, "ppo"),
                progress=False, tensorboard=False)
    assert read_metadata(res.model_path)["train_cycles"] == [path]
    assert {r["cycle"] for r in read_curve(tmp_path / "run" / "learning_curve.csv")} >= {path}


# --------------------------------------------------------------------------- config
def test_shipped_hyperparameters_load_for_every_algo():
    for algo in ALGOS:
        cfg = load_train_config(algo)
        assert cfg.algo == algo and cfg.num_envs >= 1 and cfg.model["policy"] == "MlpPolicy"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('algo = "ppo"\nnum_envz = 4\n', "unknown key.*num_envz"),
        ('algo = "ppo"\n[model]\nlearning_rat = 0.1\n', "unknown or reserved PPO.*learning_rat"),
        ('algo = "ppo"\n[model]\nseed = 3\n', "reserved PPO argument.*seed"),
        ('algo = "ppo"\n[env]\nconfig = "P-4"\n', r"\[env\] must not set config"),
        ('algo = "sac"\n', "the file is for algo 'sac'"),
        ('algo = "ppo"\nnum_envs = 0\n', "num_envs must be an integer in \\[1, "),
        ('algo = "ppo"\nsoc_init = [0.9, 0.5]\n', "soc_init must be"),
        ("algo = \n", "invalid TOML"),
        ('algo = "ppo"\n[env]\nsoc_target = 0.7\n', r"\[env\] must not set soc_target"),
        ('algo = "ppo"\ncycle_speedups = [1.0]\n', r"cycle_speedups must be .* in \(1, 2\]"),
        ('algo = "ppo"\ncycle_speedups = 1.1\n', "cycle_speedups must be a list"),
        ('algo = "ppo"\ncycle_speedups = [1.1, 2.5]\n', "cycle_speedups must be"),
    ],
)
def test_bad_hyperparameter_files_are_clear_errors(tmp_path, text, message):
    p = tmp_path / "h.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(ParameterError, match=message):
        load_train_config("ppo", p)


def test_unknown_model_key_lists_only_the_algorithms_arguments(tmp_path):
    """The valid [model] keys are the SB3 class's own arguments, less those the run sets
    (and never the ``self`` of its ``__init__``)."""
    p = tmp_path / "h.toml"
    for key in ("foo", "self"):
        p.write_text(f'algo = "ppo"\n[model]\n{key} = 1\n', encoding="utf-8")
        with pytest.raises(ParameterError, match=f"unknown or reserved PPO argument.s. {key};"
                           ) as exc:
            load_train_config("ppo", p)
        valid = str(exc.value).split("valid: ")[1].split(", ")
        assert "n_steps" in valid and "stats_window_size" in valid
        assert not {"self", "env", "seed", "device", "_init_setup_model"} & set(valid)


@pytest.mark.parametrize(("algo", "model", "env", "message"), [
    ("ppo", "n_steps = 1000000000", "",
     r"\[model\] n_steps must be at most 1,973,790 \(the rollout buffer: n_steps x num_envs "
     r"\(32\) rows of 68 bytes, at most 4 GiB\), got 1000000000"),
    ("ppo", "batch_size = 1000000000000", "", r"\[model\] batch_size must be at most 63,161,283"),
    ("sac", "buffer_size = 1000000000000", "",
     r"\[model\] buffer_size must be at most 51,130,563 \(the replay buffer"),
    ("td3", "batch_size = 1000000000000", "", r"\[model\] batch_size must be at most 51,130,563"),
    ("dqn", "n_steps = 1000000000", "", r"\[model\] n_steps must be at most 524,288"),
    ("sac", "policy_kwargs = {n_critics = 1000000000}", "", "n_critics must be at most 64"),
    # the observation's size counts: a 3600 s speed preview makes each row 3599 floats longer
    ("ppo", "n_steps = 20000", "preview_s = 3600", r"n_steps must be at most 9,276 "),
])
def test_buffers_beyond_the_memory_budget_are_refused(tmp_path, algo, model, env, message):
    """[model] values that size an allocation are bounded by MAX_BUFFER_BYTES before SB3
    allocates (it would raise numpy's _ArrayMemoryError, or be killed filling the buffer)."""
    from hev_gym.agents.config import MAX_BUFFER_BYTES

    assert MAX_BUFFER_BYTES == 4 << 30
    p = tmp_path / "h.toml"
    p.write_text(f'algo = "{algo}"\n[env]\n{env}\n[model]\n{model}\n', encoding="utf-8")
    with pytest.raises(ParameterError, match=message):
        load_train_config(algo, p)
    # the shipped files, and values up to each bound, load
    load_train_config(algo)
    key, _, _value = model.partition(" = ")
    if key != "policy_kwargs":
        bound = int(message.split("at most ")[1].split(" ")[0].replace(",", ""))
        p.write_text(f'algo = "{algo}"\n[env]\n{env}\n[model]\n{key} = {bound}\n',
                     encoding="utf-8")
        assert load_train_config(algo, p).model[key] == bound


@pytest.mark.parametrize(("algo", "model", "message"), [
    ("ppo", "rollout_buffer_kwargs = {buffer_size = 1000000000000}",
     r"\[model\] rollout_buffer_kwargs: unknown or unsafe key\(s\) buffer_size; valid: none "),
    ("sac", "replay_buffer_kwargs = {buffer_size = 1000000000000, n_envs = 4096}",
     r"\[model\] replay_buffer_kwargs: unknown or unsafe key\(s\) buffer_size, n_envs; "
     r"valid: handle_timeout_termination "),
    # SB3 would replace it with [model] n_steps, or refuse it once the env is built
    ("td3", "n_steps = 3\nreplay_buffer_kwargs = {n_steps = 1000000000}",
     r"replay_buffer_kwargs: unknown or unsafe key\(s\) n_steps;"),
    ("dqn", "replay_buffer_kwargs = 5", r"\[model\] replay_buffer_kwargs must be a table, got 5"),
    ("sac", "replay_buffer_kwargs = {handle_timeout_termination = 1}",
     r"replay_buffer_kwargs.handle_timeout_termination must be true or false, got 1"),
])
def test_buffer_kwargs_hold_only_options_that_size_nothing(tmp_path, algo, model, message):
    """A buffer's size comes from the [model] values bounded by MAX_BUFFER_BYTES, not from
    its keyword arguments, which may hold only the options the algorithm does not set."""
    p = tmp_path / "h.toml"
    p.write_text(f'algo = "{algo}"\n[model]\n{model}\n', encoding="utf-8")
    with pytest.raises(ParameterError, match=message):
        load_train_config(algo, p)
    p.write_text(f'algo = "{algo}"\n[model]\nreplay_buffer_kwargs = '
                 '{handle_timeout_termination = false}\n', encoding="utf-8")
    if algo != "ppo":
        assert load_train_config(algo, p).model["replay_buffer_kwargs"] == {
            "handle_timeout_termination": False}


def test_dqn_needs_the_discrete_ema_gen_grid(tmp_path):
    p = tmp_path / "h.toml"
    p.write_text('algo = "dqn"\n[env]\naction_type = "power_split"\n', encoding="utf-8")
    with pytest.raises(ParameterError, match="action_type must be 'ema_gen'"):
        load_train_config("dqn", p)


def test_unknown_algo():
    with pytest.raises(ParameterError, match="unknown algo 'a2c'; valid: ppo, sac, td3, dqn"):
        load_train_config("a2c")


# ---------------------------------------------------------------------------- train
@pytest.mark.parametrize("algo", list(ALGOS))
def test_every_algorithm_trains_on_the_vector_env_and_evaluates(tmp_path, algo):
    out = tmp_path / "run"
    res = train(algo, timesteps=300, seed=1, out=out,
                hyperparams=small_hyperparams(tmp_path, algo), **SHORT)
    assert res.timesteps >= 300
    assert res.model_path == out / "model.zip" and res.model_path.is_file()
    meta = read_metadata(res.model_path)
    assert meta["algo"] == algo and meta["config"] == "C-3" and meta["em_kw"] == 16.0
    assert meta["action"] == ("thesis-discrete" if algo == "dqn" else "continuous")
    assert meta["train_cycles"] == ["THESIS-URBAN"] and meta["seed"] == 1
    run = json.loads((out / "run.json").read_text())
    assert run["completed"] and run["timesteps_done"] == res.timesteps
    # the learning curve: both sets at the final step
    curve = read_curve(out / "learning_curve.csv")
    final = {(r["set"], r["cycle"]) for r in curve if r["step"] == res.timesteps}
    assert final == {("train", "THESIS-URBAN"), ("test", "ECE-15")}
    # ... against the training's wall clock too: 0 at step 0, rising, within the run's time
    walls = [r["wall_time_s"] for r in curve]
    assert walls[0] >= 0.0 and walls == sorted(walls) and walls[-1] > walls[0]
    assert walls[-1] <= run["wall_time_s"] and meta["train_wall_time_s"] >= walls[-1]
    # the agent drives the plain env through the evaluation protocol
    m = evaluate(f"agent:{res.model_path}", cycle="THESIS-URBAN", with_dp=False)
    row = next(r for r in curve if r["step"] == res.timesteps and r["set"] == "train")
    assert m["soc_corrected_fuel_l_per_100km"] == pytest.approx(
        row["soc_corrected_fuel_l_per_100km"], rel=1e-12)
    agent = load_agent(res.model_path)
    action, _ = agent.predict(np.zeros((3, 7), dtype=np.float32))
    assert action.shape == (3, 2) and action.dtype == np.float32
    if algo == "dqn":  # the thesis' 25 % grid
        assert np.all(np.isin(action, [0.0, 0.25, 0.5, 0.75, 1.0]))
    else:  # bit for bit SB3's deterministic action (PPO's computed without its predict)
        assert (agent._mean_action is not None) == (algo == "ppo")
        obs = np.random.default_rng(1).uniform(-1.0, 1.0, (256, 7)).astype(np.float32)
        for batch in (obs, obs[0]):
            expected = np.asarray(agent.model.predict(batch, deterministic=True)[0],
                                  dtype=np.float32)
            np.testing.assert_array_equal(agent.predict(batch)[0], expected)


def test_same_seed_same_agent_other_seed_other_agent(tmp_path):
    hp = small_hyperparams(tmp_path, "ppo")
    models = [
        load_agent(train("ppo", timesteps=256, seed=s, out=tmp_path / f"r{i}", hyperparams=hp,
                         **SHORT).model_path).model
        for i, s in enumerate((7, 7, 8))
    ]
    a, b, c = (params_of(m) for m in models)
    assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
    assert not all(np.array_equal(a[k].numpy(), c[k].numpy()) for k in a)


def test_training_writes_nothing_outside_its_run_directory(tmp_path, monkeypatch):
    """SB3's default logger makes an SB3-<time> directory in the temp dir at every learn();
    the training gives it a logger of its own instead."""
    import tempfile

    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    train("ppo", timesteps=256, seed=1, out=tmp_path / "run",
          hyperparams=small_hyperparams(tmp_path, "ppo"), **SHORT)
    assert list(temp.iterdir()) == []


def test_resume_after_an_interruption_continues_the_step_count(tmp_path, monkeypatch):
    import hev_gym.agents.train as tr

    hp = small_hyperparams(tmp_path, "sac", checkpoint_every=100, eval_every=100)
    out = tmp_path / "run"
    real = tr.evaluate_model
    calls = {"n": 0}

    def interrupting(*args, **kwargs):  # Ctrl-C at the second learning-curve point
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(tr, "evaluate_model", interrupting)
    with pytest.raises(TrainingInterrupted, match="continue with --resume"):
        train("sac", timesteps=300, seed=0, out=out, hyperparams=hp, **SHORT)
    latest = json.loads((out / "checkpoints" / "latest.json").read_text())
    assert latest["steps"] >= 200 and (out / "checkpoints" / latest["file"]).is_file()
    assert (out / "checkpoints" / latest["replay_buffer"]).is_file()
    assert [p.name for p in (out / "checkpoints").glob("replay_buffer*")] == [
        latest["replay_buffer"]]
    assert not (out / "model.zip").exists()  # an interrupted run has no final model
    assert not json.loads((out / "run.json").read_text())["completed"]
    monkeypatch.setattr(tr, "evaluate_model", real)

    # resuming needs the same settings, and no fewer steps than the checkpoint's ...
    with pytest.raises(ParameterError, match="seed: run has 0, asked 5"):
        train("sac", timesteps=300, seed=5, out=out, hyperparams=hp, resume=True, **SHORT)
    with pytest.raises(ParameterError, match=f"checkpoint is at step {latest['steps']}; "
                                             "--resume continues it to --timesteps at or above"):
        train("sac", timesteps=latest["steps"] - 1, seed=0, out=out, hyperparams=hp,
              resume=True, **SHORT)
    # ... and continues from the checkpoint's step count to the total asked
    res = train("sac", timesteps=300, seed=0, out=out, hyperparams=hp, resume=True, **SHORT)
    assert res.timesteps >= 300
    model = load_agent(res.model_path).model
    assert model.num_timesteps == res.timesteps
    steps = sorted({r["step"] for r in read_curve(out / "learning_curve.csv")})
    assert steps[0] == 0 and steps[-1] == res.timesteps and len(steps) == len(set(steps))


def test_resume_of_a_finished_run_continues_from_its_model(tmp_path):
    """A run that finished before its first checkpoint resumes from its model.zip: the step
    count and the learning curve continue (never a new run from step 0 over the old one)."""
    hp = small_hyperparams(tmp_path, "ppo")  # rollouts of 2 x 64 steps, no checkpoint
    out = tmp_path / "r"
    first = train("ppo", timesteps=128, out=out, hyperparams=hp, **SHORT)
    assert not (out / "checkpoints").exists()
    curve = read_curve(out / "learning_curve.csv")
    lines = []
    res = train("ppo", timesteps=300, out=out, hyperparams=hp, resume=True, log=lines.append,
                **SHORT)
    assert lines == [f"resuming from the finished {first.model_path} (128 steps)",
                     "--timesteps 300 less the 128 done is not a multiple of one rollout "
                     "(2 envs x 64 steps): trains 384"]
    assert res.timesteps == 384 == load_agent(res.model_path).model.num_timesteps
    after = read_curve(out / "learning_curve.csv")
    assert after[:len(curve)] == curve  # the first run's rows, kept as they were
    assert sorted({r["step"] for r in after}) == [0, 128, 384]
    assert json.loads((out / "run.json").read_text())["timesteps_done"] == 384
    # a finished run is not trained again to fewer steps (nor rewritten)
    before = (out / "model.zip").read_bytes()
    with pytest.raises(ParameterError, match=r"holds a finished run of 384 steps; --resume "
                                             r"continues it to a larger --timesteps only "
                                             r"\(got 384\)"):
        train("ppo", timesteps=384, out=out, hyperparams=hp, resume=True, **SHORT)
    assert (out / "model.zip").read_bytes() == before
    # no checkpoint and no finished model (a run killed before its first checkpoint)
    (out / "model.zip").unlink()
    files = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(ParameterError, match=r"nothing to resume from in .*: no checkpoint "
                                             r"\(one is written every 10000 steps and on "
                                             r"Ctrl-C\) and no finished model\.zip"):
        train("ppo", timesteps=512, out=out, hyperparams=hp, resume=True, **SHORT)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == files


def test_resume_of_a_finished_off_policy_run_refills_its_replay_buffer(tmp_path):
    """model.zip has no replay buffer: the resumed SAC says so, and waits learning_starts
    steps from the resume before its updates, as at a run's start."""
    hp = small_hyperparams(tmp_path, "sac")  # learning_starts 50
    out = tmp_path / "r"
    train("sac", timesteps=100, out=out, hyperparams=hp, **SHORT)
    lines = []
    res = train("sac", timesteps=160, out=out, hyperparams=hp, resume=True, log=lines.append,
                **SHORT)
    assert lines == [f"resuming from the finished {out / 'model.zip'} (100 steps); its replay "
                     "buffer is not saved with it: it starts empty and refills for "
                     "learning_starts (50) steps before the updates resume"]
    model = load_agent(res.model_path).model
    assert model.num_timesteps == 160 and model.learning_starts == 150
    assert sorted({r["step"] for r in read_curve(out / "learning_curve.csv")}) == [0, 100, 160]


def test_run_directory_errors(tmp_path):
    hp = small_hyperparams(tmp_path, "ppo")
    with pytest.raises(ParameterError, match="nothing to resume"):
        train("ppo", timesteps=64, out=tmp_path / "none", hyperparams=hp, resume=True, **SHORT)
    train("ppo", timesteps=64, out=tmp_path / "r", hyperparams=hp, **SHORT)
    with pytest.raises(ParameterError, match="already holds a training run; pass --resume"):
        train("ppo", timesteps=64, out=tmp_path / "r", hyperparams=hp, **SHORT)


def test_resume_reads_a_run_recorded_before_a_setting_existed(tmp_path):
    """A run.json whose training configuration lacks a later setting holds its default: it
    resumes; a setting that differs, or one this version does not know, is refused."""
    import hev_gym.agents.train as tr

    hp = small_hyperparams(tmp_path, "ppo")
    out = tmp_path / "r"
    train("ppo", timesteps=64, out=out, hyperparams=hp, **SHORT)
    run_json = out / "run.json"
    run = json.loads(run_json.read_text())
    identity = {k: run[k] for k in tr._RUN_IDENTITY}
    older = json.loads(run_json.read_text())
    del older["train_config"]["cycle_speedups"]
    run_json.write_text(json.dumps(older))
    tr._check_resume(out, identity)
    asked = {**identity, "train_config": {**identity["train_config"], "cycle_speedups": [1.1]}}
    with pytest.raises(ParameterError, match="train_config: run has"):
        tr._check_resume(out, asked)
    newer = json.loads(run_json.read_text())
    newer["train_config"]["a_later_setting"] = 1
    run_json.write_text(json.dumps(newer))
    with pytest.raises(ParameterError, match="train_config: run has"):
        tr._check_resume(out, identity)
    for bad in ({"timesteps": 0}, {"seed": -1}, {"em_kw": float("nan")}):
        with pytest.raises(ParameterError):
            train("ppo", **{"timesteps": 64, "out": tmp_path / "x", **bad}, hyperparams=hp,
                  **SHORT)


# ------------------------------------------------------------------------ artifacts
def test_agent_file_errors(tmp_path):
    with pytest.raises(AgentFileError, match="agent file not found"):
        load_agent(tmp_path / "missing.zip")
    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(AgentFileError, match="not a readable agent file"):
        load_agent(junk)
    plain = tmp_path / "plain.zip"
    with zipfile.ZipFile(plain, "w") as z:
        z.writestr("data", "{}")
    with pytest.raises(AgentFileError, match="not an hev-gym agent"):
        load_agent(plain)
    damaged = tmp_path / "damaged.zip"
    with zipfile.ZipFile(damaged, "w") as z:
        z.writestr(META_MEMBER, '{"format": "hev-gym-agent/1", "algo": "ppo"}')
        z.writestr("data", "garbage")
    with pytest.raises(AgentFileError, match="cannot be loaded"):
        load_agent(damaged)


def test_agent_refuses_another_powertrain(tmp_path):
    res = train("ppo", timesteps=64, out=tmp_path / "r",
                hyperparams=small_hyperparams(tmp_path, "ppo"), **SHORT)
    with pytest.raises(ParameterError, match="trained for C-3 at 16 kW; pass --config C-3"):
        evaluate(f"agent:{res.model_path}", config="P-4", cycle="THESIS-URBAN", with_dp=False)
    with pytest.raises(ParameterError, match="trained for C-3 at 16 kW"):
        evaluate(f"agent:{res.model_path}", em_kw=8, cycle="THESIS-URBAN", with_dp=False)


def test_pretrained_for_an_unshipped_powertrain():
    with pytest.raises(ParameterError, match="no pretrained agent for SP-1 at 16 kW"):
        pretrained_path("SP-1", 16)


# ------------------------------------------------------------------------------ CLI
def test_cli_train_then_evaluate(tmp_path, capsys):
    hp = small_hyperparams(tmp_path, "ppo")
    out = tmp_path / "run"
    rc = main(["train", "--algo", "ppo", "--cycles", "THESIS-URBAN", "--eval-cycles",
               "ECE-15", "--timesteps", "128", "--out", str(out), "--hyperparams", str(hp),
               "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "THESIS-URBAN" in text and "model.zip" in text
    assert any((out / "tensorboard").rglob("events.out.tfevents.*"))
    assert json.loads((out / "run.json").read_text())["command"].startswith(
        "hev-gym train --algo ppo --cycles THESIS-URBAN")
    rc = main(["evaluate", "--policy", f"agent:{out / 'model.zip'}", "--cycle",
               "THESIS-URBAN", "--no-dp", "--json"])
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["policy"] == f"agent:{out / 'model.zip'}"


def test_cli_train_says_when_the_timesteps_are_rounded_up_to_whole_rollouts(tmp_path, capsys):
    hp = small_hyperparams(tmp_path, "ppo")  # rollouts of 2 x 64 steps
    argv = ["train", "--algo", "ppo", "--cycles", "THESIS-URBAN", "--eval-cycles", "ECE-15",
            "--hyperparams", str(hp), "--no-progress", "--no-tensorboard", "--out"]
    assert main([*argv, str(tmp_path / "a"), "--timesteps", "100"]) == 0
    out, err = capsys.readouterr()
    assert err == ("--timesteps 100 is less than one rollout (2 envs x 64 steps): trains 128\n")
    assert ": 128 steps in" in out
    assert main([*argv, str(tmp_path / "b"), "--timesteps", "256"]) == 0
    assert capsys.readouterr().err == ""  # whole rollouts: nothing to say
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "rounded up to whole rollouts: num_envs x n_steps for PPO" in help_text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["train", "--algo", "ppo", "--cycles", "MARS", "--out", "X"], "unknown cycle"),
        (["train", "--algo", "ppo", "--cycles", "ECE-15,,NEDC", "--out", "X"],
         "item 2 of the comma-separated list 'ECE-15,,NEDC' is empty"),
        (["train", "--algo", "ppo", "--eval-cycles", "ECE-15,", "--out", "X"],
         "item 2 of the comma-separated list 'ECE-15,' is empty"),
        (["evaluate", "--policy", "agent:"], "needs the path"),
        (["evaluate", "--policy", "agent:/no/such.zip"], "agent file not found"),
        (["evaluate", "--policy", "nope"], "unknown policy 'nope'"),
    ],
)
def test_cli_user_errors_are_one_line(tmp_path, capsys, argv, message):
    argv = [a if a != "X" else str(tmp_path / "x") for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1


def test_learner_reward_is_the_env_reward_plus_a_telescoping_potential():
    """The shaped return is the env's return + Φ(final SOC) − Φ(initial SOC); the episode
    infos keep the env's own return."""
    from hev_gym.agents.config import TrainConfig
    from hev_gym.agents.train import make_train_env, soc_potential

    k, scale = 5000.0, 0.5
    cfg = TrainConfig(algo="ppo", num_envs=3, soc_init=(0.7, 0.9), reward_scale=scale,
                      soc_shaping=k, soc_target=0.8)
    env = make_train_env(cfg, "C-3", 16.0, ["THESIS-URBAN"])
    env.seed(3)
    obs = env.reset()
    soc0 = obs[:, 0].astype(np.float64)
    assert np.ptp(soc0) > 0  # drawn per sub-env
    shaped = np.zeros(3)
    rng = np.random.default_rng(0)
    for _ in range(200):  # one 200 s cycle: every sub-env ends on the last step
        obs, r, dones, infos = env.step(rng.random((3, 2)).astype(np.float32))
        shaped += r.astype(np.float64) / scale
    assert dones.all()
    env_return = np.array([i["episode"]["r"] for i in infos])
    soc_end = np.array([i["terminal_observation"][0] for i in infos], dtype=np.float64)
    expected = env_return + soc_potential(soc_end, 0.8, k) - soc_potential(soc0, 0.8, k)
    np.testing.assert_allclose(shaped, expected, rtol=1e-4, atol=1e-3)
    assert not np.allclose(shaped, env_return)  # the potential did something
    env.close()


@pytest.mark.parametrize("path", sorted(
    (Path(__file__).parent.parent / "experiments" / "agent_variants").glob("*.toml")),
    ids=lambda p: p.name)
def test_every_agent_variant_file_loads(path):
    """docs/agents.md's rerunnable rows: each variant file is a valid training configuration
    (unknown keys and bad values are errors when it loads)."""
    cfg = load_train_config("ppo", path)
    assert cfg.algo == "ppo" and cfg.num_envs >= 1


def test_one_torch_thread_restores_the_thread_count_even_on_an_error():
    import torch

    from hev_gym.agents.artifact import one_torch_thread

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with pytest.raises(RuntimeError), one_torch_thread():
            assert torch.get_num_threads() == 1
            raise RuntimeError
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_cycle_speedups_add_the_compressed_training_cycles_the_powertrain_follows():
    """``cycle_speedups`` trains on the named cycles and each of them driven k times faster,
    leaving out those the powertrain cannot follow (C-3 misses part of EUDC at 1.2x)."""
    from hev_gym.agents.config import TrainConfig
    from hev_gym.agents.protocol import compressed, followed, training_cycles
    from hev_gym.agents.train import make_train_env
    from hev_gym.cycles import load_cycle

    assert followed("C-3", 16.0, compressed(load_cycle("ECE-15"), 1.2))
    assert not followed("C-3", 16.0, compressed(load_cycle("EUDC"), 1.2))
    cycles = training_cycles("C-3", 16.0, ["ECE-15", "EUDC"], (1.2,))
    assert cycles[:2] == ["ECE-15", "EUDC"] and [c.name for c in cycles[2:]] == ["ECE-15x1.2"]
    assert training_cycles("C-3", 16.0, ["ECE-15"]) == ["ECE-15"]
    cfg = TrainConfig(algo="ppo", num_envs=2, cycle_speedups=(1.2,))
    assert cfg.to_dict()["cycle_speedups"] == [1.2]
    venv = make_train_env(cfg, "C-3", 16.0, cycles)
    try:
        names = [c.name for c in venv.venv.vector_env.unwrapped.settings.cycles]
    finally:
        venv.close()
    assert names == ["ECE-15", "EUDC", "ECE-15x1.2"]
