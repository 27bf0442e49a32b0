"""Training configurations: one TOML file per algorithm, defaults shipped in ``hyperparams/``.

A file holds the run's settings at the top level and the algorithm's stable-baselines3
keyword arguments under ``[model]`` (``[model.policy_kwargs]`` for the network); ``[env]``
adds env keyword arguments (observation options, reward weights). Unknown keys are errors,
and so are ``[model]`` keys the algorithm does not take::

    algo = "ppo"
    num_envs = 16
    [model]
    learning_rate = 3e-4
    [model.policy_kwargs]
    net_arch = [64, 64]

``hev-gym train --hyperparams FILE`` replaces the shipped file; a file need only hold what
it changes (missing keys keep the shipped defaults of its ``algo``).
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import inspect
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hev_gym.errors import ParameterError, one_line, shorten
from hev_gym.params import read_toml

__all__ = ["ALGOS", "DISCRETE_ALGOS", "TrainConfig", "algo_class", "load_train_config"]

#: algorithm name -> stable-baselines3 class name
ALGOS: dict[str, str] = {"ppo": "PPO", "sac": "SAC", "td3": "TD3", "dqn": "DQN"}
#: algorithms that act on the thesis tables' discrete action set
DISCRETE_ALGOS = frozenset({"dqn"})
#: env keyword arguments the training run sets itself (not allowed under [env])
_RUN_ENV_KEYS = frozenset({"config", "em_kw", "cycle", "soc_init", "soc_target", "render_mode"})


#: the most sub-envs of one training run's vector env (each holds its rollout buffer rows)
MAX_NUM_ENVS = 4096
#: the most ``cycle_speedups`` factors (each adds a copy of the training cycles)
MAX_CYCLE_SPEEDUPS = 8

@dataclass(frozen=True)
class TrainConfig:
    """One algorithm's training settings (see the module docstring)."""

    algo: str
    num_envs: int = 16
    soc_init: tuple[float, float] = (0.65, 0.95)
    reward_scale: float = 0.1
    soc_shaping: float = 0.0
    soc_target: float = 0.8
    eval_every_steps: int = 100_000
    checkpoint_every_steps: int = 100_000
    #: a baseline to clone before learning (agents/warm_start.py); "" for none
    warm_start: str = ""
    warm_start_socs: int = 5  #: initial SOCs per training cycle of the warm start
    warm_start_epochs: int = 30  #: least-squares passes over the warm start's steps
    #: also train on the training cycles time-compressed by each factor, those the powertrain
    #: follows (``hev_gym.agents.protocol.training_cycles``); () for the cycles alone
    cycle_speedups: tuple[float, ...] = ()
    env: Mapping[str, Any] = field(default_factory=dict)
    model: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ParameterError(f"unknown algo {self.algo!r}; valid: {', '.join(ALGOS)}")
        from hev_gym.params import MAX_TIMESTEPS, check_int

        check_int("num_envs", self.num_envs, 1, MAX_NUM_ENVS)  # the vector env's sub-envs
        for name in ("eval_every_steps", "checkpoint_every_steps"):
            check_int(name, getattr(self, name), 1, MAX_TIMESTEPS)
        check_int("warm_start_socs", self.warm_start_socs, 1, 100)
        check_int("warm_start_epochs", self.warm_start_epochs, 1, 10_000)
        lo_hi = tuple(self.soc_init)
        if len(lo_hi) != 2 or not all(isinstance(v, (int, float)) for v in lo_hi) \
                or not 0.0 <= lo_hi[0] <= lo_hi[1] <= 1.0:
            raise ParameterError(f"soc_init must be [low, high] in [0, 1], got {self.soc_init!r}")
        object.__setattr__(self, "soc_init", (float(lo_hi[0]), float(lo_hi[1])))
        speedups = self.cycle_speedups
        if not (isinstance(speedups, (list, tuple)) and len(speedups) <= MAX_CYCLE_SPEEDUPS
                and all(isinstance(k, (int, float)) and not isinstance(k, bool)
                        and math.isfinite(k) and 1.0 < k <= 2.0 for k in speedups)):
            raise ParameterError(
                f"cycle_speedups must be a list of at most {MAX_CYCLE_SPEEDUPS} factors in "
                f"(1, 2], got {speedups!r}")
        object.__setattr__(self, "cycle_speedups", tuple(float(k) for k in speedups))
        if not (isinstance(self.reward_scale, (int, float)) and math.isfinite(self.reward_scale)
                and self.reward_scale > 0):
            raise ParameterError(f"reward_scale must be a number > 0, got {self.reward_scale!r}")
        if not (isinstance(self.soc_shaping, (int, float)) and math.isfinite(self.soc_shaping)
                and self.soc_shaping >= 0):
            raise ParameterError(f"soc_shaping must be a number >= 0, got {self.soc_shaping!r}")
        if not (isinstance(self.soc_target, (int, float)) and 0.0 <= self.soc_target <= 1.0):
            raise ParameterError(f"soc_target must be a number in [0, 1], got {self.soc_target!r}")
        clash = sorted(set(self.env) & _RUN_ENV_KEYS)
        if clash:
            raise ParameterError(
                f"[env] must not set {', '.join(clash)}: the training run sets them "
                "(--config, --em-kw, --cycles; soc_init and soc_target at the top level)"
            )
        if self.discrete and self.env.get("action_type", "ema_gen") != "ema_gen":
            raise ParameterError(
                f"algo {self.algo!r} acts on the thesis' discrete (EMA, GEN) grid: [env] "
                f"action_type must be 'ema_gen', got {self.env['action_type']!r}"
            )
        _check_model_kwargs(self.algo, self.model, self.num_envs, _observation_size(self.env))
        if not isinstance(self.warm_start, str):
            raise ParameterError(f"warm_start must be a baseline's name or '', got "
                                 f"{self.warm_start!r}")
        if self.warm_start and self.algo != "ppo":
            raise ParameterError(f"warm_start clones a baseline into PPO's policy; algo is "
                                 f"{self.algo!r}")

    @property
    def discrete(self) -> bool:
        """Whether the agent acts on the thesis' 25 discrete actions."""
        return self.algo in DISCRETE_ALGOS

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["soc_init"] = list(self.soc_init)
        d["cycle_speedups"] = list(self.cycle_speedups)
        return d


def algo_class(algo: str):
    """The stable-baselines3 class of ``algo`` (imports stable-baselines3)."""
    if algo not in ALGOS:
        raise ParameterError(f"unknown algo {algo!r}; valid: {', '.join(ALGOS)}")
    import stable_baselines3

    return getattr(stable_baselines3, ALGOS[algo])


def _check_model_kwargs(algo: str, model: Mapping[str, Any], num_envs: int = 1,
                        obs_size: int = 7) -> None:
    if not isinstance(model, Mapping):
        raise ParameterError(f"[model] must be a table, got {type(model).__name__}")
    # the class's signature, not __init__'s: it leaves out `self`
    params = inspect.signature(algo_class(algo)).parameters
    # set by the training run itself
    reserved = {"env", "seed", "tensorboard_log", "verbose", "device", "_init_setup_model"}
    valid = sorted(set(params) - reserved)
    unknown = sorted(set(model) - set(valid))
    if unknown:
        raise ParameterError(
            f"[model]: unknown or reserved {ALGOS[algo]} argument(s) {', '.join(unknown)}; "
            f"valid: {', '.join(valid)}"
        )
    kwargs = model.get("policy_kwargs", {})
    if isinstance(kwargs, Mapping) and "net_arch" in kwargs:
        _check_net_arch(kwargs["net_arch"])
    if isinstance(kwargs, Mapping) and "n_critics" in kwargs:
        _check_at_most("[model.policy_kwargs] n_critics", kwargs["n_critics"], MAX_CRITICS,
                       "each a Q network of net_arch")
    for key in BUFFER_KWARGS:
        if key in model:
            _check_buffer_kwargs(key, model[key])
    _check_buffers(algo, model, params, num_envs, obs_size)


#: the most memory each buffer sized by [model] may take: PPO's rollout buffer (n_steps x
#: num_envs rows), an off-policy algorithm's replay buffer (buffer_size rows), one minibatch
#: (batch_size rows) and its n-step returns (batch_size x n_steps, off-policy). The shipped
#: files' buffers take 1 MB (PPO) and 25 MB (SAC, TD3, DQN).
MAX_BUFFER_BYTES = 4 << 30
#: the most critics (Q networks) of SAC's and TD3's policy (SB3's default: 2)
MAX_CRITICS = 64
#: bytes per buffer row beside the observation's float32s: the action (at most two
#: elements, int64 for DQN's discrete one) and PPO's six float32 scalars (reward, return,
#: episode start, value, log-probability, advantage), or a replay buffer's three (reward,
#: done, timeout)
_ACTION_BYTES = 2 * 8
#: the n-step returns of an off-policy algorithm (its [model] n_steps > 1): index, reward and
#: mask arrays of batch_size x n_steps elements per update, about this many bytes per element
_N_STEP_BYTES = 32


#: what [model] replay_buffer_kwargs and rollout_buffer_kwargs may hold: the options of SB3's
#: buffers that the algorithm does not pass itself, each true or false, none sizing anything.
#: The buffers' sizes come from the [model] values bounded below (buffer_size, n_steps x
#: num_envs); a key the algorithm passes too would be SB3's TypeError only once the env is
#: built, and another buffer class's keys are not known here.
BUFFER_KWARGS: dict[str, tuple[str, ...]] = {
    "replay_buffer_kwargs": ("handle_timeout_termination",),
    "rollout_buffer_kwargs": (),
}


def _check_buffer_kwargs(key: str, value: Any) -> None:
    """Refuse a ``[model] key`` table (:data:`BUFFER_KWARGS`) with a key it may not hold."""
    if value is None:  # SB3's default: no options
        return
    allowed = BUFFER_KWARGS[key]
    if not isinstance(value, Mapping):
        raise ParameterError(f"[model] {key} must be a table, got {one_line(value)}")
    unknown = sorted(set(map(str, value)) - set(allowed))
    if unknown:
        raise ParameterError(
            f"[model] {key}: unknown or unsafe key(s) {shorten(', '.join(unknown))}; valid: "
            f"{', '.join(allowed) or 'none'} (the algorithm sets the buffer's size and its "
            "other arguments from [model])")
    for name, option in value.items():
        if not isinstance(option, bool):
            raise ParameterError(f"[model] {key}.{name} must be true or false, got "
                                 f"{one_line(option)}")


def _observation_size(env: Mapping[str, Any]) -> int:
    """The observation elements of an env with the [env] options ``env`` (its speed preview
    and Book Keeper's statistics; an invalid option counts as absent: the env refuses it)."""
    from hev_gym.envs.observation import observation_fields

    preview = env.get("preview_s", 0)
    if isinstance(preview, bool) or not isinstance(preview, int) or preview < 0:
        preview = 0
    elif preview:
        from hev_gym.envs.common import MAX_PREVIEW_S

        preview = min(preview, MAX_PREVIEW_S)
    return sum(f.size for f in observation_fields(env.get("book_keeper") is True, preview))


def _check_at_most(key: str, value: Any, bound: int, why: str) -> None:
    """Refuse a number ``value`` of ``key`` above ``bound`` (other values are SB3's to check)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value > bound:
        raise ParameterError(f"{key} must be at most {bound:,} ({why}), got {value!r}")


def _check_buffers(algo: str, model: Mapping[str, Any], params: Mapping[str, Any],
                   num_envs: int, obs_size: int) -> None:
    """Refuse [model] values whose buffers would take more than :data:`MAX_BUFFER_BYTES`,
    before SB3 allocates them."""
    def given(key: str) -> Any:  # the file's value, or SB3's default
        return model.get(key, params[key].default if key in params else None)

    def count(key: str) -> int:  # as a factor of another bound (SB3 refuses a bad one)
        v = given(key)
        return int(v) if isinstance(v, (int, float)) and not isinstance(v, bool) \
            and 1 <= v <= MAX_BUFFER_BYTES else 1

    budget = f"{MAX_BUFFER_BYTES / 2**30:g} GiB"
    if algo == "ppo":
        row = 4 * obs_size + _ACTION_BYTES + 6 * 4
        _check_at_most("[model] n_steps", given("n_steps"), MAX_BUFFER_BYTES // (row * num_envs),
                       f"the rollout buffer: n_steps x num_envs ({num_envs}) rows of {row} bytes, "
                       f"at most {budget}")
        _check_at_most("[model] batch_size", given("batch_size"), MAX_BUFFER_BYTES // row,
                       f"a minibatch: rows of {row} bytes, at most {budget}")
        return
    row = 2 * 4 * obs_size + _ACTION_BYTES + 3 * 4
    _check_at_most("[model] buffer_size", given("buffer_size"), MAX_BUFFER_BYTES // row,
                   f"the replay buffer: rows of {row} bytes, at most {budget}")
    _check_at_most("[model] batch_size", given("batch_size"), MAX_BUFFER_BYTES // row,
                   f"a sampled minibatch: rows of {row} bytes, at most {budget}")
    _check_at_most("[model] n_steps", given("n_steps"),
                   MAX_BUFFER_BYTES // (_N_STEP_BYTES * count("batch_size")),
                   f"the n-step returns of a minibatch of batch_size {count('batch_size')}: "
                   f"{_N_STEP_BYTES} bytes per step of each, at most {budget}")


#: the most weights between the hidden layers of one network (net_arch): 4e7 (160 MB of
#: float32, before the optimizer's copies); the shipped agents' [64, 64] have 4096
MAX_NET_WEIGHTS = 40_000_000


def _check_net_arch(net_arch: Any) -> None:
    """Refuse a ``net_arch`` that is not layer widths (integers >= 1) or whose network
    could not be allocated (more than :data:`MAX_NET_WEIGHTS`), before torch tries."""
    nets = net_arch.values() if isinstance(net_arch, Mapping) else [net_arch]
    for widths in nets:
        if not isinstance(widths, (list, tuple)) or not all(
                isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in widths):
            raise ParameterError(f"[model.policy_kwargs] net_arch must be a list of layer "
                                 f"widths (integers >= 1) or a table of such lists, got "
                                 f"{net_arch!r}")
        weights = sum(a * b for a, b in itertools.pairwise(widths))
        if weights > MAX_NET_WEIGHTS or max(widths, default=0) > MAX_NET_WEIGHTS:
            raise ParameterError(f"[model.policy_kwargs] net_arch {list(widths)} has "
                                 f"{weights:,} weights between its layers, more than the "
                                 f"{MAX_NET_WEIGHTS:,} a network may have here")


def _shipped(algo: str) -> dict[str, Any]:
    res = importlib.resources.files("hev_gym.agents").joinpath("hyperparams", f"{algo}.toml")
    with importlib.resources.as_file(res) as path:
        return read_toml(path, "hyper-parameter file", ParameterError)


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k),
                                                                           Mapping) else v
    return out


def load_train_config(algo: str, path: str | Path | None = None) -> TrainConfig:
    """The shipped configuration of ``algo``, with the file ``path`` (if given) over it."""
    if algo not in ALGOS:
        raise ParameterError(f"unknown algo {algo!r}; valid: {', '.join(ALGOS)}")
    values = _shipped(algo)
    if path is not None:
        over = read_toml(path, "hyper-parameter file", ParameterError)
        if over.get("algo", algo) != algo:
            raise ParameterError(
                f"{path}: the file is for algo {over['algo']!r}, but --algo is {algo!r}"
            )
        values = _merge(values, over)
    valid = [f.name for f in dataclasses.fields(TrainConfig)]
    unknown = sorted(set(values) - set(valid))
    if unknown:
        where = path or f"hyperparams/{algo}.toml"
        raise ParameterError(
            f"{where}: unknown key(s) {', '.join(unknown)}; valid: {', '.join(valid)}"
        )
    return TrainConfig(**values)
